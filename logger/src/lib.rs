//! The MCAP logger: records every topic of an instance to one MCAP file that Foxglove opens as is.
//!
//! Not built yet (issue 5): `flexjoint logger` says so and exits non-zero.
#![warn(missing_docs)]
