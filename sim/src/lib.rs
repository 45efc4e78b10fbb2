//! `flexjoint simulate`: plant and controller stepped in lockstep, in one process, deterministic
//! and much faster than real time. For studies, and as the reference the multi-process lockstep
//! run must reproduce bit for bit.
//!
//! Per control period k (t_k = k T):
//! 1. the plant's sensors are read at t_k → sensor sample k;
//! 2. the controller answers it → command k (the same [`ControlCycle::run`] as the process);
//! 3. the plant integrates [t_k, t_k + T) with command k held (zero-order hold), or, with a
//!    configured delay d, switches to command k at t_k + d.
//!
//! One row is recorded per control sample, taken before the plant advances.
#![warn(missing_docs)]

pub mod analysis;
pub mod arm;

use flexjoint_common::config::Config;
use flexjoint_common::metrics::{TrackingAccumulator, TrackingMetrics};
use flexjoint_common::samples::MotorCommand;
use flexjoint_controller::ControlCycle;
use flexjoint_plant_sim::PlantSim;

/// One control sample of a run. Serialised (`flexjoint simulate --csv`), the field names are the
/// CSV columns: `t_s,tau_d_nm,tau_d_rate_nm_s,tau_nm,tau_rate_nm_s,e_nm,u_nm,d_hat_nm,tau_m_nm,
/// q_rad,theta_m_over_n_rad,rho_m_nm`, the torque columns the same as the controller's trace.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SimRow {
    /// Scenario time [s].
    pub t_s: f64,
    /// tau_d [Nm].
    #[serde(rename = "tau_d_nm")]
    pub tau_d: f64,
    /// tau_d' [Nm/s].
    #[serde(rename = "tau_d_rate_nm_s")]
    pub tau_d_rate: f64,
    /// Measured tau [Nm].
    #[serde(rename = "tau_nm")]
    pub tau: f64,
    /// tau' used by the controller [Nm/s].
    #[serde(rename = "tau_rate_nm_s")]
    pub tau_rate: f64,
    /// e = tau_d - tau [Nm].
    #[serde(rename = "e_nm")]
    pub e: f64,
    /// PD (+FF) output [Nm].
    #[serde(rename = "u_nm")]
    pub u: f64,
    /// DOB estimate [Nm].
    #[serde(rename = "d_hat_nm")]
    pub d_hat: f64,
    /// Motor torque command [Nm].
    #[serde(rename = "tau_m_nm")]
    pub tau_m: f64,
    /// Link angle q [rad].
    #[serde(rename = "q_rad")]
    pub q: f64,
    /// Motor angle on the link side, theta_m / n [rad].
    #[serde(rename = "theta_m_over_n_rad")]
    pub theta_m_over_n: f64,
    /// Motor-side disturbance torque rho_m(t) (its motor-torque equivalent for `lumped`) [Nm].
    #[serde(rename = "rho_m_nm")]
    pub rho_m: f64,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// One row per control sample.
    pub rows: Vec<SimRow>,
    /// Metrics over the rows.
    pub metrics: TrackingMetrics,
    /// Why the plant stopped itself, if it did (the run ends there).
    pub safety_stop: Option<String>,
}

/// Run the configured scenario to its end (or to a safety stop).
pub fn simulate(cfg: &Config) -> SimResult {
    let mut plant = PlantSim::new(cfg);
    let mut cycle = ControlCycle::new(cfg);
    let period = cfg.timing.period_s;
    let n = plant.joint().model().n;
    // Delay d = m T + r: over [t_k, t_k + r) command k - m - 1 acts, over [t_k + r, t_k + T)
    // command k - m. Commands before the first are zero torque.
    let delay_periods = (cfg.scenario.command_delay_s / period + 1e-9).floor() as usize;
    let remainder_s = (cfg.scenario.command_delay_s - delay_periods as f64 * period).max(0.0);
    let mut history = vec![MotorCommand::default(); delay_periods + 2];
    let cycles = cfg.cycles() as usize;
    let mut rows = Vec::with_capacity(cycles);
    let mut safety_stop = None;
    for k in 0..cycles {
        let sample = plant.sense(0);
        let x = *plant.joint().state();
        let rho_m = plant.joint().disturbance_equiv_nm();
        let (cmd, st) = cycle.run(&sample, 0);
        rows.push(SimRow {
            t_s: sample.sim_time_s,
            tau_d: st.tau_d_nm,
            tau_d_rate: st.tau_d_rate_nm_s,
            tau: st.tau_nm,
            tau_rate: st.tau_rate_nm_s,
            e: st.e_nm,
            u: st.u_nm,
            d_hat: st.d_hat_nm,
            tau_m: st.tau_m_nm,
            q: x.q,
            theta_m_over_n: x.theta_m / n,
            rho_m,
        });
        let len = history.len();
        history[k % len] = cmd;
        let current = history[(k + len - delay_periods) % len];
        if delay_periods == 0 && remainder_s == 0.0 {
            plant.apply(&cmd, 0);
            plant.advance(period);
        } else {
            let previous =
                if k > delay_periods { history[(k + len - delay_periods - 1) % len] } else { MotorCommand::default() };
            let current = if k >= delay_periods { current } else { MotorCommand::default() };
            plant.apply(&previous, 0);
            plant.advance(remainder_s);
            plant.apply(&current, 0);
            plant.advance(period - remainder_s);
        }
        if let Some(stop) = plant.safety_stop() {
            safety_stop = Some(format!("safety stop at t = {:.3} s: {stop}", plant.joint().time_s()));
            break;
        }
    }
    let metrics = metrics_of(&rows, cfg);
    SimResult { rows, metrics, safety_stop }
}

/// The standard metrics of a set of rows under a config.
pub fn metrics_of(rows: &[SimRow], cfg: &Config) -> TrackingMetrics {
    let mut acc = TrackingAccumulator::for_run(cfg);
    for r in rows {
        acc.push(r.t_s, r.e, r.tau_m);
    }
    acc.finish()
}
