//! One control cycle in the stack's own vocabulary, for any number of joints: a sensor sample in,
//! a motor command and the controller state out. The real-time process, the lockstep process and
//! `flexjoint simulate` all call [`ControlCycle::run`], which is why lockstep reproduces
//! `simulate` bit for bit.
//!
//! Every joint runs the paper's [`TorqueController`] (PD, eq. 11, + DOB, Fig. 4). What sets the
//! desired torques is the outer loop ([`OuterLoop`]):
//! - the paper's joint: its reference (a step or eq. 12's tracking sine, `[scenario]`);
//! - an arm: gravity compensation from the controller's own model of the URDF, plus the torque
//!   step of `scenario.arm_step_joint` ([`crate::arm`]);
//! - an arm's `free` scenario: no control law at all (zero motor torque: the plant's physics check).
//!
//! **The rules of a cycle, one for every joint count.**
//! - A sample that is implausible (non-finite, absurd) or of another number of joints is not used:
//!   every joint holds its last safe output, flagged `INPUT_REJECTED`, and the sample is counted.
//!   (The real-time loop never passes one on; lockstep answers every sample.) Holding, not zero
//!   torque: zero would drop a floating arm (docs/FAULTS.md).
//! - The first plausible sample (of a run, or after [`ControlCycle::restart`]) sets every DOB to
//!   its steady state for the measured torque and the motor torque the plant holds the joint
//!   with: none for the paper's joint (at rest, hanging, before any command or under its
//!   watchdog), tau_i / n_i for an arm (held in its pose by its motors at the start and braked
//!   after a stale sensor, docs/ARM.md §7). So d_hat starts at its steady value instead of a
//!   transient from zero; at rest with tau = 0 this is the cold start, so `simulate` and lockstep
//!   are unchanged by it.
//! - A retune (live tuning) is staged joint by joint and takes effect at once, at a cycle boundary
//!   ([`ControlCycle::stage`], [`ControlCycle::apply_staged`]).
//!
//! Allocation-free after construction: [`ControlCycle::run`], [`ControlCycle::prepare_next`],
//! [`ControlCycle::stale_command`], the staging of a retune.

use crate::arm::{GravityCompensation, motor_torque_limits_nm, nominal_link_inertias_kgm2};
use crate::torque::{ControlInput, ControlOutput, Desired, TorqueController};
use flexjoint_arm::ArmModel;
use flexjoint_common::config::{ArmScenario, Config, ControlMode};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MAX_JOINTS, MotorCommand, SampleCheck, command_flags,
};

/// What the controller reads from one sensor sample: N entries per slice, joint 1 first.
#[derive(Debug, Clone, Copy)]
pub struct JointsInput<'a> {
    /// Scenario time of the sample [s].
    pub t_s: f64,
    /// Measured joint torques [Nm].
    pub tau_nm: &'a [f64],
    /// Link angles q [rad] (for an arm's gravity model).
    pub link_angle_rad: &'a [f64],
    /// Link velocities q' [rad/s].
    pub link_velocity_rad_s: &'a [f64],
    /// Motor velocities theta' (motor side) [rad/s].
    pub motor_velocity_rad_s: &'a [f64],
}

impl<'a> JointsInput<'a> {
    /// The first `n` joints of sample `s`.
    pub fn of(s: &'a JointSensorSample, n: usize) -> Self {
        Self {
            t_s: s.sim_time_s,
            tau_nm: &s.tau_nm[..n],
            link_angle_rad: &s.link_angle_rad[..n],
            link_velocity_rad_s: &s.link_velocity_rad_s[..n],
            motor_velocity_rad_s: &s.motor_velocity_rad_s[..n],
        }
    }
}

/// What sets every joint's desired torque (module docs).
#[derive(Debug, Clone)]
pub enum OuterLoop {
    /// The paper's reference (`scenario.reference`), inside each joint's controller.
    Reference,
    /// An arm's gravity compensation (+ step).
    Gravity(Box<GravityCompensation>),
    /// No control law: zero motor torque (an arm's `free` scenario).
    Free,
}

/// How joint i's torque controller is made from a config: the paper's joint from the config
/// itself; an arm's from `Config::arm_joint_config` with its nominal link inertia and its motor's
/// torque bound (the URDF's effort / n). Kept so that a retuned config builds the same joints
/// (the companion thread does it, without the arm's model).
#[derive(Debug, Clone, PartialEq)]
pub enum JointSpecs {
    /// The paper's one joint (`[joint]`, `[controller]`).
    Paper,
    /// An arm's joints: (Jn,i [kg m^2], motor torque bound [Nm]) per joint.
    Arm(Vec<(f64, f64)>),
}

impl JointSpecs {
    /// The specs of the joints of `cfg`'s `[arm]`, whose model (the controller's own) is `model`.
    pub fn arm(cfg: &Config, model: &ArmModel) -> Self {
        let jn = nominal_link_inertias_kgm2(cfg, model);
        let limits = motor_torque_limits_nm(cfg, cfg.controller.motor_torque_limit_nm, model);
        JointSpecs::Arm(jn.into_iter().zip(limits).collect())
    }

    /// Joints N.
    pub fn joints(&self) -> usize {
        match self {
            JointSpecs::Paper => 1,
            JointSpecs::Arm(j) => j.len(),
        }
    }

    /// Joint `i`'s torque controller under `cfg` (allocates nothing but the controller's own
    /// construction: the DOB's discretisation).
    pub fn build(&self, cfg: &Config, i: usize) -> TorqueController {
        match self {
            JointSpecs::Paper => TorqueController::new(cfg),
            JointSpecs::Arm(j) => {
                let (jn, limit) = j[i];
                let mut c = cfg.arm_joint_config(i, jn, jn);
                // The plant's bound on this motor (the URDF's effort / n): the DOB must know what
                // the motor can give, or it integrates a torque that never arrives.
                c.controller.motor_torque_limit_nm = limit;
                TorqueController::new(&c)
            }
        }
    }

    /// Every joint's torque controller under `cfg`.
    pub fn build_all(&self, cfg: &Config) -> Vec<TorqueController> {
        (0..self.joints()).map(|i| self.build(cfg, i)).collect()
    }
}

/// The joints' torque controllers, their outer loop, and the bookkeeping of commands.
#[derive(Debug, Clone)]
pub struct ControlCycle {
    joints: Vec<TorqueController>,
    specs: JointSpecs,
    outer: OuterLoop,
    /// Per joint, for an arm: the gear ratio n_i, the plant holding the joint with tau_i / n_i at a
    /// (re)start (the paper's joint: None, no holding torque).
    holding_ratio: Option<Vec<f64>>,
    out: Vec<ControlOutput>,
    staged: Vec<Option<TorqueController>>,
    seq: u64,
    rejected_samples: u64,
    saturated_commands: u64,
    retunes: u64,
    started: bool,
    /// The last answer, written in place: only the header and the first N joints change from
    /// cycle to cycle, the rest of the samples' 32 slots stays zero (no 2.7 KB memset per cycle).
    command: MotorCommand,
    state: ControllerState,
}

impl ControlCycle {
    /// The controller of the paper's joint (`[joint]`, `[controller]`, `[scenario]`'s reference).
    pub fn paper(cfg: &Config) -> Self {
        Self::with(cfg, JointSpecs::Paper, OuterLoop::Reference, None)
    }

    /// The controller of `cfg`'s `[arm]`, `model` being the controller's own rigid-body model of
    /// the URDF (gravity set): gravity compensation (no control law in scenario `free`). Computes
    /// each joint's nominal link inertia and discretises every DOB.
    ///
    /// Panics if `cfg` has no `[arm]` or `model` has another number of joints than
    /// `[[arm.joint]]` tables (the setup, `flexjoint_sim::setup`, checks both first with errors
    /// naming the key).
    pub fn arm(cfg: &Config, model: ArmModel) -> Self {
        let arm = cfg.arm.as_ref().expect("an arm's controller needs a config with [arm]");
        assert_eq!(arm.joints.len(), model.dof(), "the model and [[arm.joint]] disagree on the joint count");
        let specs = JointSpecs::arm(cfg, &model);
        let outer = match cfg.scenario.arm_scenario {
            ArmScenario::Free => OuterLoop::Free,
            ArmScenario::GravityComp
            | ArmScenario::Hold
            | ArmScenario::JointMove
            | ArmScenario::CartesianHold
            | ArmScenario::CartesianMove => OuterLoop::Gravity(Box::new(GravityCompensation::new(cfg, model))),
        };
        let ratios = arm.joints.iter().map(|j| j.gear_ratio).collect();
        Self::with(cfg, specs, outer, Some(ratios))
    }

    fn with(cfg: &Config, specs: JointSpecs, outer: OuterLoop, holding_ratio: Option<Vec<f64>>) -> Self {
        let n = specs.joints();
        Self {
            joints: specs.build_all(cfg),
            specs,
            outer,
            holding_ratio,
            out: vec![ControlOutput::default(); n],
            staged: vec![None; n],
            seq: 0,
            rejected_samples: 0,
            saturated_commands: 0,
            retunes: 0,
            started: false,
            command: MotorCommand::default(),
            state: ControllerState::default(),
        }
    }

    /// Joints N.
    pub fn joints(&self) -> usize {
        self.joints.len()
    }

    /// How the joints' controllers are built (for a retune off the loop).
    pub fn specs(&self) -> &JointSpecs {
        &self.specs
    }

    /// Joint i's controller (its nominal plant, last output).
    pub fn joint(&self, i: usize) -> &TorqueController {
        &self.joints[i]
    }

    /// The control mode (the same on every joint).
    pub fn mode(&self) -> ControlMode {
        self.joints[0].mode()
    }

    /// Whether a control law runs (false in an arm's `free` scenario).
    pub fn controls(&self) -> bool {
        !matches!(self.outer, OuterLoop::Free)
    }

    /// The outer loop.
    pub fn outer(&self) -> &OuterLoop {
        &self.outer
    }

    /// The nominal link inertias Jn,i of the joints' DOBs [kg m^2].
    pub fn nominal_link_inertias_kgm2(&self) -> Vec<f64> {
        match &self.specs {
            JointSpecs::Paper => Vec::new(),
            JointSpecs::Arm(j) => j.iter().map(|(jn, _)| *jn).collect(),
        }
    }

    /// The gravity compensation of the last cycle [Nm] (empty without an arm model).
    pub fn gravity_nm(&self) -> &[f64] {
        match &self.outer {
            OuterLoop::Gravity(g) => g.gravity_nm(),
            _ => &[],
        }
    }

    /// The last outputs, one per joint.
    pub fn outputs(&self) -> &[ControlOutput] {
        &self.out
    }

    /// Sensor samples rejected so far.
    pub fn rejected_samples(&self) -> u64 {
        self.rejected_samples
    }

    /// Commands issued so far with a joint at its motor torque limit (`SATURATED`).
    pub fn saturated_commands(&self) -> u64 {
        self.saturated_commands
    }

    /// Commands issued so far.
    pub fn commands_issued(&self) -> u64 {
        self.seq
    }

    /// Stage joint `i`'s controller built from changed parameters, to be swapped in by
    /// [`Self::apply_staged`]. Allocation-free (the controller was built elsewhere, off the
    /// real-time thread).
    pub fn stage(&mut self, i: usize, controller: TorqueController) {
        if let Some(slot) = self.staged.get_mut(i) {
            *slot = Some(controller);
        }
    }

    /// Swap every staged controller in, bumplessly ([`TorqueController::retune`]), all at this
    /// cycle boundary. Allocation-free.
    pub fn apply_staged(&mut self) {
        for (j, s) in self.joints.iter_mut().zip(self.staged.iter_mut()) {
            if let Some(c) = s.take() {
                j.retune(c);
            }
        }
        self.retunes += 1;
    }

    /// Retunes applied so far ([`Self::apply_staged`] calls): a run retuned live is not the
    /// config's run.
    pub fn retunes(&self) -> u64 {
        self.retunes
    }

    /// The height of the torque step (`scenario.step_nm`, tuned live) where the outer loop holds
    /// it (an arm's gravity compensation; the paper's reference is inside each joint's
    /// controller, retuned with it).
    pub fn set_step_nm(&mut self, step_nm: f64) {
        if let OuterLoop::Gravity(g) = &mut self.outer {
            g.set_step_nm(step_nm);
        }
    }

    /// Start over bumplessly at the next sample (after the plant held its safe state for a while:
    /// a stale sensor, a controller restart).
    pub fn restart(&mut self) {
        self.started = false;
        if let OuterLoop::Gravity(g) = &mut self.outer {
            g.forget_prediction();
        }
    }

    /// After the command of the last cycle has gone out: the work for the next sample that can be
    /// done now (an arm's predicted gravity, `crate::arm`). Allocation-free.
    pub fn prepare_next(&mut self) {
        if let OuterLoop::Gravity(g) = &mut self.outer {
            g.prepare_next();
        }
    }

    /// The control law on one sample's joints: every joint's output (`tau_m` is the command). A
    /// sample with a non-finite link angle is not used: every joint repeats its last output,
    /// flagged `INPUT_REJECTED` (a non-finite torque or velocity is handled per joint by
    /// [`TorqueController::step_to`]). Allocation-free.
    pub fn step(&mut self, x: &JointsInput<'_>) -> &[ControlOutput] {
        let n = self.joints.len();
        assert!(
            x.tau_nm.len() == n
                && x.link_angle_rad.len() == n
                && x.link_velocity_rad_s.len() == n
                && x.motor_velocity_rad_s.len() == n,
            "JointsInput slices must have {n} entries"
        );
        if !x.link_angle_rad.iter().all(|q| q.is_finite()) {
            self.hold();
            return &self.out;
        }
        if !self.started {
            for (i, (c, &tau)) in self.joints.iter_mut().zip(x.tau_nm).enumerate() {
                if tau.is_finite() {
                    c.reset_holding(tau, self.holding_ratio.as_ref().map_or(0.0, |r| tau / r[i]));
                }
            }
            self.started = true;
        }
        let input = |i: usize| ControlInput {
            t_s: x.t_s,
            tau_nm: x.tau_nm[i],
            motor_velocity_rad_s: x.motor_velocity_rad_s[i],
            link_velocity_rad_s: x.link_velocity_rad_s[i],
        };
        match &mut self.outer {
            OuterLoop::Reference => {
                for (i, (o, c)) in self.out.iter_mut().zip(&mut self.joints).enumerate() {
                    *o = c.step(&input(i));
                }
            }
            OuterLoop::Gravity(g) => {
                let tau_d = g.desired(x);
                for (i, (o, c)) in self.out.iter_mut().zip(&mut self.joints).enumerate() {
                    *o = c.step_to(&input(i), Desired { tau: tau_d[i], rate: 0.0, accel: 0.0 });
                }
            }
            OuterLoop::Free => {
                for (o, &tau) in self.out.iter_mut().zip(x.tau_nm) {
                    *o = ControlOutput { tau, ..Default::default() };
                }
            }
        }
        &self.out
    }

    /// Every joint repeats its last safe output, flagged `INPUT_REJECTED`; no prediction is made.
    fn hold(&mut self) {
        for (o, c) in self.out.iter_mut().zip(&self.joints) {
            *o = *c.last_output();
            o.flags |= command_flags::INPUT_REJECTED;
        }
        if let OuterLoop::Gravity(g) = &mut self.outer {
            g.forget_prediction();
        }
    }

    /// Compute the answer to one sensor sample (module docs for the rules): the motor command and
    /// the controller state, held by the cycle until the next call. The scenario time is the
    /// sample's `sim_time_s`. Allocation-free.
    #[inline]
    pub fn run(&mut self, s: &JointSensorSample, stamp_ns: u64) -> (&MotorCommand, &ControllerState) {
        let n = self.joints.len();
        if s.joint_count == n as u64 && s.is_plausible() {
            self.step(&JointsInput::of(s, n));
        } else {
            self.rejected_samples += 1;
            self.hold();
        }
        let seq = self.seq;
        self.seq += 1;
        let mode = self.mode().code();
        let (cmd, st) = (&mut self.command, &mut self.state);
        (cmd.seq, cmd.sensor_seq, cmd.stamp_ns, cmd.joint_count, cmd.mode) = (seq, s.seq, stamp_ns, n as u64, mode);
        (st.seq, st.sensor_seq, st.stamp_ns, st.joint_count) = (seq, s.seq, stamp_ns, n as u64);
        let mut flags = 0;
        for (i, o) in self.out.iter().enumerate() {
            cmd.tau_m_nm[i] = o.tau_m;
            flags |= o.flags;
            st.tau_d_nm[i] = o.tau_d;
            st.tau_d_rate_nm_s[i] = o.tau_d_rate;
            st.tau_nm[i] = o.tau;
            st.tau_rate_nm_s[i] = o.tau_rate;
            st.e_nm[i] = o.e;
            st.u_nm[i] = o.u;
            st.d_hat_nm[i] = o.d_hat;
            st.tau_m_nm[i] = o.tau_m;
        }
        (cmd.flags, st.flags) = (flags, flags);
        self.saturated_commands += u64::from(flags & command_flags::SATURATED != 0);
        match &self.outer {
            OuterLoop::Gravity(g) => {
                st.gravity_nm[..n].copy_from_slice(g.gravity_nm());
                let r = g.impedance().map_or_else(nalgebra::Vector3::zeros, |i| i.tip_ref_m());
                (st.tip_ref_x_m, st.tip_ref_y_m, st.tip_ref_z_m) = (r.x, r.y, r.z);
            }
            OuterLoop::Reference | OuterLoop::Free => st.gravity_nm[..n].fill(0.0),
        }
        (&self.command, &self.state)
    }

    /// The last answer ([`Self::run`] or [`Self::stale_command`]), until the next call.
    pub fn last(&self) -> (&MotorCommand, &ControllerState) {
        (&self.command, &self.state)
    }

    /// Record the last answer's wake-up latency and execution time in its state (the process
    /// knows them only once the cycle has run).
    pub fn set_timing(&mut self, wake_latency_ns: u64, exec_ns: u64) {
        (self.state.wake_latency_ns, self.state.exec_ns) = (wake_latency_ns, exec_ns);
    }

    /// The safe command while the sensor is stale: zero motor torque on every joint, flagged
    /// `STALE_SENSOR` (the plant's request for its safe state), and the matching controller state
    /// (so the state stream has one entry per command), every joint's values zero.
    #[inline]
    pub fn stale_command(&mut self, last_sensor_seq: u64, stamp_ns: u64) -> (&MotorCommand, &ControllerState) {
        let seq = self.seq;
        self.seq += 1;
        let (flags, n) = (command_flags::STALE_SENSOR, self.joints.len().min(MAX_JOINTS) as u64);
        self.command = MotorCommand {
            seq,
            sensor_seq: last_sensor_seq,
            stamp_ns,
            joint_count: n,
            mode: self.mode().code(),
            flags,
            ..Default::default()
        };
        self.state =
            ControllerState { seq, sensor_seq: last_sensor_seq, stamp_ns, joint_count: n, flags, ..Default::default() };
        (&self.command, &self.state)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::per_joint;

    /// One cycle's answer, copied out of the cycle (which holds it until its next call).
    fn answer(c: &mut ControlCycle, s: &JointSensorSample, stamp_ns: u64) -> (MotorCommand, ControllerState) {
        let (cmd, st) = c.run(s, stamp_ns);
        (*cmd, *st)
    }

    fn sample(seq: u64, tau: f64) -> JointSensorSample {
        JointSensorSample { seq, joint_count: 1, tau_nm: per_joint(&[tau]), ..Default::default() }
    }

    #[test]
    fn implausible_sample_repeats_the_last_command_flagged() {
        let mut c = ControlCycle::paper(&Config::default());
        let (good, _) = answer(&mut c, &sample(0, 0.2), 1);
        let (bad, st) = answer(&mut c, &sample(1, f64::INFINITY), 2);
        assert_eq!(bad.tau_m_nm, good.tau_m_nm);
        assert!(bad.flag_bits().has(command_flags::INPUT_REJECTED) && st.flags == bad.flags);
        assert_eq!((bad.seq, bad.sensor_seq, c.rejected_samples()), (1, 1, 1));
        // A sample of another number of joints: the same.
        let (two, _) = answer(&mut c, &JointSensorSample { joint_count: 2, ..sample(2, 0.2) }, 3);
        assert!(two.flag_bits().has(command_flags::INPUT_REJECTED) && two.tau_m_nm == good.tau_m_nm);
        assert_eq!((two.joint_count, c.rejected_samples()), (1, 2));
    }

    #[test]
    fn a_staged_retune_waits_for_the_boundary() {
        let cfg = Config::default();
        let mut c = ControlCycle::paper(&cfg);
        answer(&mut c, &sample(0, 0.2), 1);
        let mut faster = cfg.clone();
        faster.controller.kp = 3.0;
        c.stage(0, c.specs().build(&faster, 0));
        let (before, _) = answer(&mut c, &sample(1, 0.2), 2);
        let mut reference = ControlCycle::paper(&cfg);
        answer(&mut reference, &sample(0, 0.2), 1);
        assert_eq!(before, answer(&mut reference, &sample(1, 0.2), 2).0, "staged only: nothing changed yet");
        c.apply_staged();
        let (after, st) = answer(&mut c, &sample(2, 0.2), 3);
        let (old, old_st) = answer(&mut reference, &sample(2, 0.2), 3);
        assert!((st.u_nm[0] - old_st.u_nm[0] - 2.0 * old_st.e_nm[0]).abs() < 1e-12, "kp 3 from this cycle on");
        assert_ne!(after.tau_m_nm, old.tau_m_nm);
    }
}
