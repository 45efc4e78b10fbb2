//! The recorded topics: the one list of the channels a run's record holds (the MCAP's channel
//! names, the live view's, the Zenoh bridge's key suffixes, the `zenoh.topics` config values).
//!
//! One stack for any number of joints: the same seven topics for the paper's joint and for an
//! arm (every joint in one sample, `crate::samples`).

/// The recorded topics, in channel order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `/joint/sensor`.
    Sensor = 0,
    /// `/motor/command`.
    Command = 1,
    /// `/controller/state`.
    ControllerState = 2,
    /// `/plant/truth`.
    PlantTruth = 3,
    /// `/controller/timing`.
    Timing = 4,
    /// `/log`.
    Log = 5,
    /// `/controller/parameters`.
    Parameters = 6,
}

/// Number of topics.
pub const TOPICS: usize = 7;

impl Topic {
    /// Every topic, in channel order.
    pub const ALL: [Topic; TOPICS] = [
        Topic::Sensor,
        Topic::Command,
        Topic::ControllerState,
        Topic::PlantTruth,
        Topic::Timing,
        Topic::Log,
        Topic::Parameters,
    ];

    /// The MCAP channel (topic) name.
    pub fn channel(self) -> &'static str {
        match self {
            Topic::Sensor => "/joint/sensor",
            Topic::Command => "/motor/command",
            Topic::ControllerState => "/controller/state",
            Topic::PlantTruth => "/plant/truth",
            Topic::Timing => "/controller/timing",
            Topic::Parameters => "/controller/parameters",
            Topic::Log => "/log",
        }
    }

    /// The topic whose MCAP channel is `name` (e.g. `/joint/sensor`).
    pub fn from_channel(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.channel() == name)
    }

    /// The channel name without its leading '/': the key suffix under `flexjoint/<instance>/` on
    /// Zenoh (`joint/sensor`, ..., `log`).
    pub fn key_suffix(self) -> &'static str {
        &self.channel()[1..]
    }
}
