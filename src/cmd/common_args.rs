//! Arguments shared by the commands that run a scenario.

use anyhow::Result;
use clap::Args;
use flexjoint_common::config::{Config, ConfigError, ControlMode, Reference};
use std::path::PathBuf;

/// `--config`, `--scenario`, `--mode`, `--duration`: the config file plus its common overrides.
#[derive(Debug, Clone, Args)]
pub struct ScenarioArgs {
    /// TOML config file (defaults: the paper's Table 1; see `flexjoint config show`).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Reference to follow [default: from the config, `step`].
    #[arg(long, value_enum)]
    pub scenario: Option<Reference>,
    /// Control law [default: from the config, `pd+dob`].
    #[arg(long, value_enum)]
    pub mode: Option<ControlMode>,
    /// Run length in seconds [default: from the config, 10].
    #[arg(long, value_name = "S", allow_hyphen_values = true)]
    pub duration: Option<f64>,
}

/// Apply an `--instance NAME` override to a loaded config (validated like the config key).
pub fn with_instance(mut cfg: Config, name: Option<&String>) -> Result<Config, ConfigError> {
    if let Some(name) = name {
        cfg.instance = flexjoint_common::config::InstanceName::new(name)?;
    }
    Ok(cfg)
}

impl ScenarioArgs {
    /// Load the config, apply the overrides, validate again.
    pub fn load(&self) -> Result<Config, ConfigError> {
        let mut cfg = Config::load(self.config.as_deref())?;
        if let Some(s) = self.scenario {
            cfg.scenario.reference = s;
        }
        if let Some(m) = self.mode {
            cfg.controller.mode = m;
        }
        if let Some(d) = self.duration {
            cfg.scenario.duration_s = d;
        }
        cfg.validate()?;
        warn_about(&cfg);
        Ok(cfg)
    }
}

impl ScenarioArgs {
    /// [`ScenarioArgs::load`] for the processes of the stack (launch, the roles, the bridge, the
    /// benchmarks): the plant and the controller are built once (an `[arm]` config checked against
    /// its URDF: readable, as many joints as `[[arm.joint]]` tables, initial angles inside the
    /// joint limits), exit 2 naming the key.
    pub fn load_stack(&self) -> anyhow::Result<Config> {
        let cfg = self.load()?;
        flexjoint_sim::setup::check(&cfg)?;
        Ok(cfg)
    }
}

/// Print the config's warnings (settings that validate but cannot work as meant) on stderr.
pub fn warn_about(cfg: &Config) {
    for w in cfg.warnings() {
        errln!("flexjoint: WARNING: {w}");
    }
}

/// The stability rule on the gains (docs/FAULTS.md, "Who may move the joints"): every joint's
/// linearised torque loop stable with a delay margin of at least `controller.min_delay_margin_s`.
/// For what commands the joints (launch, the controller) a refusal is a bad config (exit 2); a
/// config the analysis cannot model (`torque_rate_source = "filtered_difference"`) is warned about
/// loudly and runs unchecked.
pub fn check_gains(cfg: &Config) -> Result<(), flexjoint_sim::SetupError> {
    use flexjoint_sim::{SetupError, analysis::UnsafeLoop};
    match flexjoint_sim::analysis::check_config_stability(cfg) {
        Err(SetupError::UnsafeLoop(UnsafeLoop::NotAnalysable(why))) => {
            errln!(
                "flexjoint: WARNING: the gains are not checked for stability ({why}): they may destabilise the joints"
            );
            Ok(())
        }
        r => r,
    }
}
