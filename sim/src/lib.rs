//! `flexjoint simulate`: plant and controller stepped in lockstep, in one process, deterministic
//! and much faster than real time. For studies, and as the reference the multi-process lockstep
//! run must reproduce bit for bit. One loop for any number of joints: the paper's joint and an
//! arm are the plant and controller of their config ([`setup`]).
//!
//! Per control period k (t_k = k T):
//! 1. the plant's sensors are read at t_k → sensor sample k (every joint);
//! 2. the controller answers it → command k (the same [`ControlCycle::run`] as the process), and
//!    prepares what it can for sample k + 1 (an arm's predicted gravity), as the process does once
//!    its command is out;
//! 3. the plant integrates [t_k, t_k + T) with command k held (zero-order hold), in RK4 steps of
//!    `plant.integration_step_s`, checking its safety limits after every step, or, with a
//!    configured delay d, switches to command k at t_k + d.
//!
//! One row is recorded per control sample: the sample, the controller's state, and the plant's
//! truth taken after the command was applied (an arm's coupling torque is the one under the
//! command just computed), before the plant advances.
//!
//! [`ControlCycle::run`]: flexjoint_controller::ControlCycle::run
#![warn(missing_docs)]

pub mod analysis;
pub mod arm;
pub mod replay;
pub mod setup;
pub mod verdict;

use flexjoint_common::config::{Config, ControlMode};
use flexjoint_common::metrics::{TrackingAccumulator, TrackingMetrics, WINDOW_START_S, WINDOW_TOLERANCE_S};
use flexjoint_common::samples::MotorCommand;
use serde::Serialize;
pub use setup::SetupError;

/// The traces of a run: one entry per control sample and joint, row-major (`q_rad[k * n + i]` is
/// joint i at sample k).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    /// Joints N.
    pub n: usize,
    /// Gear ratios n_i (for theta_i / n_i).
    pub gear_ratio: Vec<f64>,
    /// Sample times [s].
    pub t_s: Vec<f64>,
    /// Link angles q [rad].
    pub q_rad: Vec<f64>,
    /// Link velocities q' [rad/s].
    pub dq_rad_s: Vec<f64>,
    /// Motor angles theta (motor side) [rad].
    pub theta_rad: Vec<f64>,
    /// Motor velocities theta' [rad/s].
    pub dtheta_rad_s: Vec<f64>,
    /// Measured joint torques [Nm].
    pub tau_nm: Vec<f64>,
    /// Desired joint torques [Nm] (0 in `free`).
    pub tau_d_nm: Vec<f64>,
    /// Desired joint torque rates [Nm/s].
    pub tau_d_rate_nm_s: Vec<f64>,
    /// Joint torque rates the D term used [Nm/s].
    pub tau_rate_nm_s: Vec<f64>,
    /// Tracking errors tau_d - tau [Nm].
    pub e_nm: Vec<f64>,
    /// PD (+ FF) outputs [Nm].
    pub u_nm: Vec<f64>,
    /// DOB estimates [Nm] (0 in `pd` and `free`).
    pub d_hat_nm: Vec<f64>,
    /// Motor torque commands [Nm] (0 in `free`).
    pub tau_m_nm: Vec<f64>,
    /// Load torques on the motor shafts rho_m (their motor-torque equivalent) [Nm].
    pub rho_m_nm: Vec<f64>,
    /// What each DOB estimates: the input-equivalent disturbance (`PlantTruth`) [Nm].
    pub d_nm: Vec<f64>,
    /// Coupling torques from the other links' motion [Nm] (0 for one joint).
    pub coupling_nm: Vec<f64>,
    /// Total energy (links, motors, springs, gravity, the contact plane's spring) [J], one per
    /// sample.
    pub energy_j: Vec<f64>,
    /// An arm: the tip columns below are recorded (and written to the CSV).
    pub arm: bool,
    /// The tip's position (the origin of the tip link's frame, URDF root frame) [m], three per
    /// sample (x, y, z).
    pub tip_m: Vec<f64>,
    /// The controller's tip reference [m], three per sample (0 without an impedance scenario).
    pub tip_ref_m: Vec<f64>,
    /// The magnitude of the contact plane's force on the tip [N], one per sample.
    pub f_contact_n: Vec<f64>,
}

/// The arm's tip columns of the CSV, after the per-joint ones.
pub const TIP_COLUMNS: [&str; 7] =
    ["ee_x_m", "ee_y_m", "ee_z_m", "ee_ref_x_m", "ee_ref_y_m", "ee_ref_z_m", "f_contact_n"];

/// One column of the CSV: its name (with the joint's number after the base for N > 1:
/// `tau2_nm`; without it for the paper's one joint: `tau_nm`) and what it reads.
struct Column {
    base: &'static str,
    unit: &'static str,
    value: fn(&Trace, usize) -> f64,
}

/// The per-joint columns, in order. For one joint the first eleven are the paper's columns as
/// they always were (`t_s,tau_d_nm,...,rho_m_nm`); the rest follow.
const COLUMNS: [Column; 16] = [
    Column { base: "tau_d", unit: "_nm", value: |t, j| t.tau_d_nm[j] },
    Column { base: "tau_d_rate", unit: "_nm_s", value: |t, j| t.tau_d_rate_nm_s[j] },
    Column { base: "tau", unit: "_nm", value: |t, j| t.tau_nm[j] },
    Column { base: "tau_rate", unit: "_nm_s", value: |t, j| t.tau_rate_nm_s[j] },
    Column { base: "e", unit: "_nm", value: |t, j| t.e_nm[j] },
    Column { base: "u", unit: "_nm", value: |t, j| t.u_nm[j] },
    Column { base: "d_hat", unit: "_nm", value: |t, j| t.d_hat_nm[j] },
    Column { base: "tau_m", unit: "_nm", value: |t, j| t.tau_m_nm[j] },
    Column { base: "q", unit: "_rad", value: |t, j| t.q_rad[j] },
    Column { base: "theta_m_over_n", unit: "_rad", value: |t, j| t.theta_rad[j] / t.gear_ratio[j % t.n] },
    Column { base: "rho_m", unit: "_nm", value: |t, j| t.rho_m_nm[j] },
    Column { base: "dq", unit: "_rad_s", value: |t, j| t.dq_rad_s[j] },
    Column { base: "theta", unit: "_rad", value: |t, j| t.theta_rad[j] },
    Column { base: "dtheta", unit: "_rad_s", value: |t, j| t.dtheta_rad_s[j] },
    Column { base: "d", unit: "_nm", value: |t, j| t.d_nm[j] },
    Column { base: "coupling", unit: "_nm", value: |t, j| t.coupling_nm[j] },
];

impl Trace {
    fn with_capacity(n: usize, gear_ratio: Vec<f64>, samples: usize) -> Self {
        let v = || Vec::with_capacity(samples * n);
        Self {
            n,
            gear_ratio,
            t_s: Vec::with_capacity(samples),
            q_rad: v(),
            dq_rad_s: v(),
            theta_rad: v(),
            dtheta_rad_s: v(),
            tau_nm: v(),
            tau_d_nm: v(),
            tau_d_rate_nm_s: v(),
            tau_rate_nm_s: v(),
            e_nm: v(),
            u_nm: v(),
            d_hat_nm: v(),
            tau_m_nm: v(),
            rho_m_nm: v(),
            d_nm: v(),
            coupling_nm: v(),
            energy_j: Vec::with_capacity(samples),
            arm: false,
            tip_m: Vec::new(),
            tip_ref_m: Vec::new(),
            f_contact_n: Vec::new(),
        }
    }
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }
    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }
    /// Joint i's entries of one trace, over the samples.
    pub fn joint<'a>(&self, trace: &'a [f64], i: usize) -> impl Iterator<Item = f64> + 'a {
        let n = self.n;
        trace.iter().skip(i).step_by(n).copied()
    }
    /// Joint i's row k as the paper's joint's columns.
    pub fn row(&self, k: usize, i: usize) -> SimRow {
        let j = k * self.n + i;
        SimRow {
            t_s: self.t_s[k],
            tau_d: self.tau_d_nm[j],
            tau_d_rate: self.tau_d_rate_nm_s[j],
            tau: self.tau_nm[j],
            tau_rate: self.tau_rate_nm_s[j],
            e: self.e_nm[j],
            u: self.u_nm[j],
            d_hat: self.d_hat_nm[j],
            tau_m: self.tau_m_nm[j],
            q: self.q_rad[j],
            theta_m_over_n: self.theta_rad[j] / self.gear_ratio[i],
            rho_m: self.rho_m_nm[j],
        }
    }
    /// Joint i's rows, every sample.
    pub fn rows(&self, i: usize) -> Vec<SimRow> {
        (0..self.len()).map(|k| self.row(k, i)).collect()
    }
    /// The CSV header: `t_s`, then per joint the [`COLUMNS`] ([`joint_column`]: `tau_d2_nm`, ...;
    /// for one joint without the number: `tau_d_nm`, ...).
    pub fn csv_header(&self) -> Vec<String> {
        let mut h = vec!["t_s".to_owned()];
        for i in 0..self.n {
            h.extend(COLUMNS.iter().map(|c| joint_column(c.base, c.unit, i, self.n)));
        }
        if self.arm {
            h.extend(TIP_COLUMNS.iter().map(|c| (*c).to_owned()));
        }
        h
    }
    /// Row k of the CSV, in the order of [`Self::csv_header`].
    pub fn csv_row(&self, k: usize) -> Vec<f64> {
        let mut r = Vec::with_capacity(1 + COLUMNS.len() * self.n);
        r.push(self.t_s[k]);
        for i in 0..self.n {
            r.extend(COLUMNS.iter().map(|c| (c.value)(self, k * self.n + i)));
        }
        if self.arm {
            r.extend_from_slice(&self.tip_m[3 * k..3 * k + 3]);
            r.extend_from_slice(&self.tip_ref_m[3 * k..3 * k + 3]);
            r.push(self.f_contact_n[k]);
        }
        r
    }
}

/// The CSV column of quantity `base` (unit suffix `unit`, e.g. `_nm`) of joint `i` (0-based) of
/// `n`: `tau_nm` for the paper's one joint, `tau3_nm` for an arm's joint 3 — the names of
/// `simulate --csv` and `controller --trace`.
pub fn joint_column(base: &str, unit: &str, i: usize, n: usize) -> String {
    if n == 1 { format!("{base}{unit}") } else { format!("{base}{}{unit}", i + 1) }
}

/// One control sample of one joint, in the paper's vocabulary (`flexjoint reproduce` draws these).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SimRow {
    /// Scenario time [s].
    pub t_s: f64,
    /// tau_d [Nm].
    pub tau_d: f64,
    /// tau_d' [Nm/s].
    pub tau_d_rate: f64,
    /// Measured tau [Nm].
    pub tau: f64,
    /// tau' used by the controller [Nm/s].
    pub tau_rate: f64,
    /// e = tau_d - tau [Nm].
    pub e: f64,
    /// PD (+FF) output [Nm].
    pub u: f64,
    /// DOB estimate [Nm].
    pub d_hat: f64,
    /// Motor torque command [Nm].
    pub tau_m: f64,
    /// Link angle q [rad].
    pub q: f64,
    /// Motor angle on the link side, theta_m / n [rad].
    pub theta_m_over_n: f64,
    /// Motor-side disturbance torque rho_m(t) (its motor-torque equivalent for `lumped`) [Nm].
    pub rho_m: f64,
}

/// One joint's metrics over the metrics window (0.5 s ≤ t < end): the tracking metrics every
/// command reports (one definition, `flexjoint_common::metrics`), and what only a simulation has.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct JointMetrics {
    /// Joint, 1 ..= N.
    pub joint: usize,
    /// e, tau_m, the tone.
    #[serde(flatten)]
    pub tracking: TrackingMetrics,
    /// RMS of the coupling torque [Nm].
    pub rms_coupling: f64,
    /// max |coupling torque| [Nm].
    pub max_abs_coupling: f64,
    /// max |q'| [rad/s].
    pub max_abs_dq: f64,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct SimResult {
    /// Control law.
    pub mode: ControlMode,
    /// The scenario's name (`Config::scenario_name`: the paper's reference, an arm's scenario).
    pub scenario: &'static str,
    /// The joints' names (`joint` for the paper's joint; the URDF's, chain order).
    pub joint_names: Vec<String>,
    /// The nominal link inertias an arm's DOBs use [kg m^2] (empty for the paper's joint).
    pub nominal_link_inertias_kgm2: Vec<f64>,
    /// The traces.
    pub trace: Trace,
    /// The metrics of the joint the summaries follow (`Config::summary_joint`).
    pub metrics: TrackingMetrics,
    /// Every joint's metrics.
    pub joint_metrics: Vec<JointMetrics>,
    /// Why the plant stopped itself, if it did (the run ends there).
    pub safety_stop: Option<String>,
}

/// Run the configured scenario to its end (or to a safety stop).
pub fn simulate(cfg: &Config) -> Result<SimResult, SetupError> {
    let mut plant = setup::plant(cfg)?;
    let mut cycle = setup::control_cycle(cfg)?;
    let joint_names = setup::joint_names(cfg)?;
    let n = plant.joints();
    let gear_ratio = cfg.gear_ratios();
    let period = cfg.timing.period_s;
    // Delay d = m T + r: over [t_k, t_k + r) command k - m - 1 acts, over [t_k + r, t_k + T)
    // command k - m. Commands before the first hold the plant's initial torques.
    let delay_periods = (cfg.scenario.command_delay_s / period + 1e-9).floor() as usize;
    let remainder_s = (cfg.scenario.command_delay_s - delay_periods as f64 * period).max(0.0);
    let mut history = vec![None::<MotorCommand>; delay_periods + 2];
    let cycles = cfg.cycles() as usize;
    let mut tr = Trace::with_capacity(n, gear_ratio, cycles);
    tr.arm = cfg.arm.is_some();
    let mut safety_stop = None;
    for k in 0..cycles {
        // The sample and the answer live in the plant and the cycle until their next call: record
        // them before the plant moves on.
        let sample = plant.sense(0);
        let (cmd, st) = cycle.run(sample, 0);
        tr.t_s.push(sample.sim_time_s);
        tr.tau_nm.extend_from_slice(&sample.tau_nm[..n]);
        tr.tau_d_nm.extend_from_slice(&st.tau_d_nm[..n]);
        tr.tau_d_rate_nm_s.extend_from_slice(&st.tau_d_rate_nm_s[..n]);
        tr.tau_rate_nm_s.extend_from_slice(&st.tau_rate_nm_s[..n]);
        tr.e_nm.extend_from_slice(&st.e_nm[..n]);
        tr.u_nm.extend_from_slice(&st.u_nm[..n]);
        tr.d_hat_nm.extend_from_slice(&st.d_hat_nm[..n]);
        tr.tau_m_nm.extend_from_slice(&st.tau_m_nm[..n]);
        if tr.arm {
            tr.tip_ref_m.extend_from_slice(&[st.tip_ref_x_m, st.tip_ref_y_m, st.tip_ref_z_m]);
        }
        let cmd = *cmd;
        // As the controller process does once its command is out.
        cycle.prepare_next();
        let len = history.len();
        history[k % len] = Some(cmd);
        let delayed = delay_periods > 0 || remainder_s > 0.0;
        if delayed {
            let previous = if k > delay_periods { history[(k + len - delay_periods - 1) % len] } else { None };
            if let Some(c) = previous {
                plant.apply(&c, 0);
            }
        } else {
            plant.apply(&cmd, 0);
        }
        let truth = plant.truth(0);
        tr.q_rad.extend_from_slice(&truth.q_rad[..n]);
        tr.dq_rad_s.extend_from_slice(&truth.q_rate_rad_s[..n]);
        tr.theta_rad.extend_from_slice(&truth.theta_m_rad[..n]);
        tr.dtheta_rad_s.extend_from_slice(&truth.theta_m_rate_rad_s[..n]);
        tr.rho_m_nm.extend_from_slice(&truth.disturbance_nm[..n]);
        tr.d_nm.extend_from_slice(&truth.disturbance_equiv_nm[..n]);
        tr.coupling_nm.extend_from_slice(&truth.coupling_nm[..n]);
        tr.energy_j.push(truth.energy_j);
        if tr.arm {
            tr.tip_m.extend_from_slice(&[truth.tip_x_m, truth.tip_y_m, truth.tip_z_m]);
            let f = [truth.contact_force_x_n, truth.contact_force_y_n, truth.contact_force_z_n];
            tr.f_contact_n.push(f.iter().map(|x| x * x).sum::<f64>().sqrt());
        }
        if delayed {
            plant.advance(remainder_s);
            if k >= delay_periods
                && let Some(c) = history[(k + len - delay_periods) % len]
            {
                plant.apply(&c, 0);
            }
            plant.advance(period - remainder_s);
        } else {
            plant.advance(period);
        }
        if let Some(stop) = plant.safety_stop() {
            safety_stop = Some(format!("safety stop at t = {:.3} s: {stop}", plant.time_s()));
            break;
        }
    }
    let joint_metrics = joint_metrics(&tr, cfg, cycle.controls());
    Ok(SimResult {
        mode: cfg.controller.mode,
        scenario: cfg.scenario_name(),
        joint_names,
        nominal_link_inertias_kgm2: if cycle.controls() { cycle.nominal_link_inertias_kgm2() } else { Vec::new() },
        metrics: joint_metrics.get(cfg.summary_joint()).map_or_else(TrackingMetrics::default, |m| m.tracking),
        joint_metrics,
        trace: tr,
        safety_stop,
    })
}

/// Every joint's metrics of a trace under `cfg`, over 0.5 s ≤ t < end (no tracking metrics when
/// no control law ran: an arm's `free` scenario).
pub fn joint_metrics(tr: &Trace, cfg: &Config, controlled: bool) -> Vec<JointMetrics> {
    joint_metrics_from(tr, cfg, controlled, WINDOW_START_S)
}

/// [`joint_metrics`]' coupling and velocity figures over `t0_s` ≤ t < end (a sample within 1 ns
/// before `t0_s` counts); the tracking metrics are the standard window's.
pub fn joint_metrics_from(tr: &Trace, cfg: &Config, controlled: bool, t0_s: f64) -> Vec<JointMetrics> {
    let n = tr.n;
    let first = tr.t_s.iter().position(|&t| t >= t0_s - WINDOW_TOLERANCE_S).unwrap_or(tr.len());
    let samples = (tr.len() - first) as f64;
    (0..n)
        .map(|i| {
            let mut m = JointMetrics { joint: i + 1, ..Default::default() };
            let mut acc = TrackingAccumulator::for_run(cfg);
            if controlled {
                for k in 0..tr.len() {
                    let j = k * n + i;
                    acc.push(tr.t_s[k], tr.e_nm[j], tr.tau_m_nm[j]);
                }
                m.tracking = acc.finish();
            }
            let mut sc = 0.0;
            for k in first..tr.len() {
                let j = k * n + i;
                let c = tr.coupling_nm[j];
                sc += c * c;
                m.max_abs_coupling = m.max_abs_coupling.max(c.abs());
                m.max_abs_dq = m.max_abs_dq.max(tr.dq_rad_s[j].abs());
            }
            if samples > 0.0 {
                m.rms_coupling = (sc / samples).sqrt();
            }
            m
        })
        .collect()
}

/// The standard metrics of a set of rows under a config.
pub fn metrics_of(rows: &[SimRow], cfg: &Config) -> TrackingMetrics {
    let mut acc = TrackingAccumulator::for_run(cfg);
    for r in rows {
        acc.push(r.t_s, r.e, r.tau_m);
    }
    acc.finish()
}
