//! A run's verdict under its own config: the rules of [`flexjoint_common::verdict`], with this
//! config's loop analysis (its delay margin) and its simulation (its tracking) as the figures a
//! run is held to. One place, for `launch`, the logger's `verdict` metadata and `report RUN`.

use crate::analysis::stack_delay_margin_s;
use flexjoint_common::config::Config;
use flexjoint_common::verdict::{Evidence, Reference};

/// What `simulate` gives for `cfg`: the tracking a run of it is compared with (None if the
/// simulation does not run to its end or has no tracking: an arm's scenario `free`).
pub fn reference(cfg: &Config) -> Option<Reference> {
    let sim = crate::simulate(cfg).ok()?;
    if sim.safety_stop.is_some() {
        return None;
    }
    sim.metrics.rms_e.map(|rms_e_nm| Reference { rms_e_nm })
}

/// The evidence `cfg` contributes: period, watchdog, the controller's CPU, the delay margin and
/// the simulated reference; the caller adds the run's reports, losses and failures.
pub fn evidence<'a>(cfg: &Config) -> Evidence<'a> {
    Evidence {
        period_s: cfg.timing.period_s,
        command_watchdog_s: cfg.plant.command_watchdog_s,
        controller_cpu: cfg.realtime.controller_cpu,
        delay_margin_us: stack_delay_margin_s(cfg).map(|d| d * 1e6),
        reference: reference(cfg),
        ..Default::default()
    }
}
