//! A run's verdict under its own config: the rules of [`flexjoint_common::verdict`], with this
//! config's loop analysis (its delay margin) and its simulation (its tracking) as the figures a
//! run is held to. One place, for `launch`, the logger's `verdict` metadata and `report RUN`.

use crate::analysis::stack_delay_margin_s;
use flexjoint_common::config::Config;
use flexjoint_common::verdict::{ConfigFigures, Evidence, Reference};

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
    figures(cfg).evidence(cfg)
}

/// The figures of `cfg` that take computing: the delay margin and the reference (a whole
/// `simulate` of the scenario: 0.08 s for the paper's joint's 60 s, 0.6 s for the Panda's 10 s).
pub fn figures(cfg: &Config) -> ConfigFigures {
    ConfigFigures { delay_margin_us: stack_delay_margin_s(cfg).map(|d| d * 1e6), reference: reference(cfg) }
}

/// [`figures`] computed on a thread of their own while a run goes on, for a lockstep run, whose
/// CPUs idle between the hand-offs: after it, the reference `simulate` would add as much wall
/// time as the run's own compute (issue #29). Not for a real-time run, whose CPUs it would load.
#[derive(Debug)]
pub struct FiguresInBackground(std::thread::JoinHandle<ConfigFigures>);

impl FiguresInBackground {
    /// Start computing the figures of `cfg`.
    pub fn start(cfg: &Config) -> Self {
        let cfg = cfg.clone();
        Self(std::thread::spawn(move || figures(&cfg)))
    }

    /// Wait for them (the same as [`figures`]; computed here if the thread panicked).
    pub fn finish(self, cfg: &Config) -> ConfigFigures {
        self.0.join().unwrap_or_else(|_| figures(cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_figures_computed_meanwhile_equal_the_figures_computed_in_place() {
        let cfg = Config::default();
        let here = figures(&cfg);
        let there = FiguresInBackground::start(&cfg).finish(&cfg);
        assert!(here.delay_margin_us.is_some() && here.reference.is_some());
        assert_eq!(here, there, "the analysis and simulate are deterministic, on any thread");
    }
}
