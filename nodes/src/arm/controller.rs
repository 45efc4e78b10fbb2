//! `flexjoint controller` for an `[arm]` config: the paper's PD (+ DOB) on every joint with
//! gravity compensation from the controller's own model of the URDF
//! ([`ArmController`](flexjoint_controller::ArmController), docs/ARM.md §7), at 1 kHz.
//!
//! The loops are the one-joint controller's (`crate::controller::stack_loop`, written once for
//! both stacks through its `StackCycle` trait), on the same runner and rules:
//! pinned, SCHED_FIFO, memory locked, absolute-deadline sleep on the plant's grid (first sample
//! fixes t0, wake at t_k + phase offset), a bounded wait for a late sample, zero torque on every
//! joint when the sensor is stale, the run ended when the plant falls silent, missed periods
//! skipped and counted, every refused loan counted. The cycle: newest `/arm/sensor` sample →
//! N joint controllers (gravity as predicted for this sample) → `/arm/command` (loan, in place)
//! → notify → `/arm/controller/state` → the next sample's gravity g(q + T q') by RNEA
//! (`ArmController::prepare_next`: off the sample-to-command path). It allocates nothing but
//! iceoryx2's one `Rc` per loan
//! (`tests/cycle_allocations.rs` counts both for N = 7). The companion thread makes the live
//! `/controller/timing` summary, as for one joint.
//!
//! Live parameter changes are refused with a reason: the tunable keys are the one-joint
//! controller's, and an arm's per-joint keys are not tunable yet.

use crate::controller::companion::{self, CompanionLink, ToLoop};
use crate::controller::stack_loop::{self, StackCycle};
use crate::controller::{
    ControllerError, ControllerOptions, ControllerRun, CycleProbe, LoopHistograms, LoopRules, LoopState,
    refuse_parameter_requests, send_counted,
};
use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::config::Config;
use flexjoint_common::metrics::TrackingAccumulator;
use flexjoint_common::report::{ControllerEnd, ControllerReport, ControllerTiming, RtSettings, RunMode};
use flexjoint_common::samples::{
    ArmCommand, ArmControllerState, ArmSensorSample, ParameterReply, ParameterRequest, SampleCheck, TimingSummary,
    command_flags, sensor_status,
};
use flexjoint_common::timing::Percentiles;
use flexjoint_controller::{ArmController, ArmInput};
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, port_qos};
use flexjoint_rt::runner::MonotonicClock;
use flexjoint_rt::session::RtSession;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

/// Why a parameter change is refused in an arm run.
const ARM_NO_TUNING: &str = "parameter change refused: live tuning is not available for an [arm] run yet (edit the [[arm.joint]] tables and restart)";

/// The services behind [`Ports`], kept alive with them.
struct ArmServices {
    _data: (services::PubSub<ArmSensorSample>, services::PubSub<ArmCommand>, services::PubSub<ArmControllerState>),
    _timing: services::PubSub<TimingSummary>,
    _events: (services::EventService, services::EventService),
    _params: (services::PubSub<ParameterRequest>, services::PubSub<ParameterReply>),
}

/// The arm controller's ports.
struct Ports {
    sensor_sub: Subscriber<ipc::Service, ArmSensorSample, ()>,
    command_pub: Publisher<ipc::Service, ArmCommand, ()>,
    state_pub: Publisher<ipc::Service, ArmControllerState, ()>,
    timing_pub: Publisher<ipc::Service, TimingSummary, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    param_requests: Subscriber<ipc::Service, ParameterRequest, ()>,
    param_replies: Publisher<ipc::Service, ParameterReply, ()>,
    failures: Cell<u64>,
    commands_published: Cell<u64>,
    _services: ArmServices,
    _node: services::StackNode,
}

impl Ports {
    fn open(instance: &Instance) -> Result<(Self, EventLog), ControllerError> {
        let node = instance.create_node("controller")?;
        let log = EventLog::open(&node, "controller")?;
        let sensor = services::open_arm_sensor(&node)?;
        let command = services::open_arm_command(&node)?;
        if services::publisher_count(&command) > 0 {
            let owners = services::publisher_owners(&node, &command).join(", ");
            return Err(ControllerError::SecondCommander { instance: instance.name().to_owned(), owners });
        }
        let state = services::open_arm_controller_state(&node)?;
        let timing = services::open_controller_timing(&node)?;
        let sensor_ev = services::open_sensor_event(&node)?;
        let command_ev = services::open_command_event(&node)?;
        let requests = services::open_parameter_requests(&node)?;
        let replies = services::open_parameter_replies(&node)?;
        let ports = Self {
            sensor_sub: services::subscriber(&sensor, "arm sensor subscriber", Some(port_qos::LOOP_INPUT))?,
            command_pub: services::publisher(&command, "arm command publisher")?,
            state_pub: services::publisher(&state, "arm state publisher")?,
            timing_pub: services::publisher(&timing, "timing publisher")?,
            notifier: services::notifier(&command_ev, "command notifier")?,
            listener: services::listener(&sensor_ev, "sensor listener")?,
            param_requests: services::subscriber(&requests, "parameter request subscriber", None)?,
            param_replies: services::publisher(&replies, "parameter reply publisher")?,
            failures: Cell::new(0),
            commands_published: Cell::new(0),
            _services: ArmServices {
                _data: (sensor, command, state),
                _timing: timing,
                _events: (sensor_ev, command_ev),
                _params: (requests, replies),
            },
            _node: node,
        };
        Ok((ports, log))
    }

    /// Connect to the peers now, not lazily inside the first cycle's sends (see the one-joint
    /// controller's `connect_peers`).
    fn connect_peers(&self) {
        let _ = self.command_pub.update_connections();
        let _ = self.state_pub.update_connections();
        let _ = self.timing_pub.update_connections();
        let _ = self.notifier.update_connections();
    }

    /// Every sample received since the last call, counted into `st`; the newest usable one.
    #[inline]
    fn newest_sensor(&self, st: &mut LoopState) -> Option<ArmSensorSample> {
        let mut newest = None;
        while let Ok(Some(s)) = self.sensor_sub.receive() {
            st.saw(s.header().publisher_id().value(), s.seq);
            if s.is_plausible() || s.status_bits().has(sensor_status::SHUTDOWN) {
                newest = Some(*s);
            } else {
                st.rejected += 1;
            }
        }
        newest
    }

    /// Loan, write, send; the loans taken (0 or 1), a refusal counted.
    #[inline]
    fn send<T: Copy + std::fmt::Debug + ZeroCopySend>(&self, port: &Publisher<ipc::Service, T, ()>, value: T) -> u64 {
        send_counted(port, value, &self.failures)
    }

    /// Command (then notify the plant) and state; the loans taken.
    #[inline]
    fn publish(&self, cmd: &ArmCommand, state: &ArmControllerState) -> u64 {
        let before = self.failures.get();
        let mut loans = self.send(&self.command_pub, *cmd);
        if self.failures.get() == before {
            self.commands_published.set(self.commands_published.get() + 1);
        }
        if self.notifier.notify().is_err() {
            self.fail();
        }
        loans += self.send(&self.state_pub, *state);
        loans
    }

    /// Refuse every pending parameter request, saying why; the loans taken.
    fn refuse_requests(&self, why: &str) -> u64 {
        refuse_parameter_requests(&self.param_requests, &self.param_replies, why, &self.failures)
    }

    #[inline]
    fn fail(&self) {
        self.failures.set(self.failures.get() + 1);
    }
}

/// The control law and what it feeds: one cycle's work, allocation-free.
struct ArmCycle {
    ctl: ArmController,
    n: usize,
    seq: u64,
    /// Joint (0-based) whose error the live summary and `metrics` follow.
    chosen: usize,
    /// Scenario `free`: no control, zero motor torque (the plant's physics check).
    free: bool,
    metrics: Vec<TrackingAccumulator>,
}

impl ArmCycle {
    /// The control law's view of sample `s` (its first `n` joints).
    #[inline]
    fn input(s: &ArmSensorSample, n: usize) -> ArmInput<'_> {
        ArmInput {
            t_s: s.sim_time_s,
            tau_nm: &s.tau_nm[..n],
            link_angle_rad: &s.link_angle_rad[..n],
            link_velocity_rad_s: &s.link_velocity_rad_s[..n],
            motor_velocity_rad_s: &s.motor_velocity_rad_s[..n],
        }
    }

    /// One cycle on sample `s`: the command and the state, stamped `stamp_ns`.
    #[inline]
    fn run(&mut self, s: &ArmSensorSample, stamp_ns: u64) -> (ArmCommand, ArmControllerState) {
        let n = self.n;
        let seq = self.seq;
        self.seq += 1;
        let mut cmd = ArmCommand {
            seq,
            sensor_seq: s.seq,
            stamp_ns,
            joint_count: n as u64,
            mode: self.ctl.mode().code(),
            ..Default::default()
        };
        let mut st =
            ArmControllerState { seq, sensor_seq: s.seq, stamp_ns, joint_count: n as u64, ..Default::default() };
        if self.free {
            st.tau_nm[..n].copy_from_slice(&s.tau_nm[..n]);
            return (cmd, st);
        }
        if s.joints() != n || !s.is_plausible() {
            // A sample of another arm, or with a non-finite or absurd value (the real-time loop
            // never passes one on; lockstep answers every sample): never acted on; zero torque,
            // flagged.
            cmd.flags = command_flags::INPUT_REJECTED;
            st.flags = cmd.flags;
            return (cmd, st);
        }
        let out = self.ctl.step(&Self::input(s, n));
        for (i, o) in out.iter().enumerate() {
            cmd.tau_m_nm[i] = o.tau_m;
            cmd.flags |= o.flags;
            st.tau_d_nm[i] = o.tau_d;
            st.tau_nm[i] = o.tau;
            st.e_nm[i] = o.e;
            st.u_nm[i] = o.u;
            st.d_hat_nm[i] = o.d_hat;
            st.tau_m_nm[i] = o.tau_m;
        }
        st.gravity_nm[..n].copy_from_slice(self.ctl.gravity_nm());
        st.flags = cmd.flags;
        (cmd, st)
    }

    /// Feed the per-joint metrics with a cycle's state (after publishing: not the loop's latency);
    /// a cycle whose input was rejected does not count.
    #[inline]
    fn record(&mut self, sim_time_s: f64, st: &ArmControllerState) {
        if self.free || st.flags & command_flags::INPUT_REJECTED != 0 {
            return;
        }
        for (i, m) in self.metrics.iter_mut().enumerate() {
            m.push(sim_time_s, st.e_nm[i], st.tau_m_nm[i]);
        }
    }

    /// Zero torque on every joint, flagged STALE_SENSOR (the sensor is stale).
    fn stale_command(&mut self, last_sensor_seq: u64, stamp_ns: u64) -> (ArmCommand, ArmControllerState) {
        let seq = self.seq;
        self.seq += 1;
        let flags = command_flags::STALE_SENSOR;
        let n = self.n as u64;
        let cmd = ArmCommand {
            seq,
            sensor_seq: last_sensor_seq,
            stamp_ns,
            joint_count: n,
            mode: self.ctl.mode().code(),
            flags,
            ..Default::default()
        };
        let st = ArmControllerState {
            seq,
            sensor_seq: last_sensor_seq,
            stamp_ns,
            joint_count: n,
            flags,
            ..Default::default()
        };
        (cmd, st)
    }
}

/// Run the arm's controller process until the plant ends the run (or a signal, or `max_cycles`).
/// `probe` sees every cycle (the allocation test counts with it).
pub fn run(
    cfg: &Config,
    opts: &ControllerOptions,
    probe: &mut impl CycleProbe,
) -> Result<ControllerRun, ControllerError> {
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let (model, _) = flexjoint_sim::arm::load_arm(cfg).map_err(|e| ControllerError::ArmSetup(e.to_string()))?;
    let ctl = ArmController::new(cfg, model);
    let n = ctl.dof();
    let chosen = ctl.arm_step().map_or(0, |s| s.joint);
    let free = cfg.scenario.arm_scenario == flexjoint_common::config::ArmScenario::Free;
    let mut cycle =
        ArmCycle { ctl, n, seq: 0, chosen, free, metrics: (0..n).map(|_| TrackingAccumulator::for_run(cfg)).collect() };
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let (ports, mut log) = Ports::open(&instance)?;
    let mut hist = LoopHistograms::new();
    // SAFETY: gettid has no preconditions.
    let tid = unsafe { libc::gettid() } as i64;
    let mut companion = None;
    if !opts.lockstep {
        match companion::spawn(cfg, cfg.realtime.logger_cpu, 1_000_000_000) {
            Ok((link, thread)) => {
                for r in &thread.rt.refusals {
                    log.warn(&format!("companion thread: {r}"));
                }
                companion = Some((link, thread));
            }
            Err(e) => log.warn(&format!("no companion thread ({e}): no live /controller/timing")),
        }
        rt.enter_loop(cfg.realtime.controller_cpu, Some(cfg.realtime.controller_priority));
        for r in &rt.report().refusals {
            log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
        log.info(&format!("loop thread tid {tid}: arm of {n} joints, {}; {}", cycle.ctl.mode(), rt.report()));
    } else {
        log.info(&format!("lockstep mode, arm of {n} joints, {}", cycle.ctl.mode()));
    }
    let mut st = LoopState::default();
    let mut body = ArmBody { io: &ports, cycle: &mut cycle };
    let end = if opts.lockstep {
        stack_loop::run_lockstep(opts, &mut body, &mut st, probe)?
    } else {
        let rules = LoopRules::new(cfg, opts);
        let companion = companion.as_mut().map(|c| (&mut c.0, &mut log));
        stack_loop::run_realtime(rules, &MonotonicClock, &mut body, &mut st, &mut hist, companion, probe)?
    };
    let summary_records_dropped = companion.as_ref().map_or(0, |c| c.0.dropped());
    if let Some((link, thread)) = companion {
        drop(link);
        thread.join();
    }
    if let ControllerEnd::PlantSilent(secs) = end {
        log.error(&format!("plant silent for {secs} s: sensor samples stopped without a SHUTDOWN sample"));
    }
    if let ControllerEnd::Signal(_) | ControllerEnd::CycleLimit | ControllerEnd::PlantSilent(_) = end {
        let cmd = ArmCommand {
            seq: cycle.seq,
            stamp_ns: monotonic_ns(),
            joint_count: n as u64,
            flags: command_flags::SHUTDOWN,
            ..Default::default()
        };
        ports.send(&ports.command_pub, cmd);
        if ports.notifier.notify().is_err() {
            ports.fail();
        }
    }
    if ports.failures.get() > 0 {
        log.warn(&format!(
            "{} loans/sends/notifications were refused by iceoryx2 during the run",
            ports.failures.get()
        ));
    }
    log.info(&format!(
        "run ended ({end:?}): {} cycles, {} commands, {} missed periods, {} overruns, {} rejected samples",
        st.cycles,
        ports.commands_published.get(),
        st.missed,
        st.overruns,
        st.rejected
    ));
    let joints: Vec<_> = cycle.metrics.iter().map(TrackingAccumulator::finish).collect();
    let report = ControllerReport {
        mode: RunMode::of(opts.lockstep),
        end,
        control_mode: cycle.ctl.mode().to_string(),
        timing: ControllerTiming {
            cycles: st.cycles,
            commands: ports.commands_published.get(),
            missed_periods: st.missed,
            overruns: st.overruns,
            late_samples: st.late_samples,
            cycles_without_new_sample: st.no_new_sample,
            sensor_seq_gaps: st.gaps.gaps(),
            rejected_samples: st.rejected,
            publish_failures: ports.failures.get(),
            wake_latency: Percentiles::of(&hist.wake_latency),
            period: Percentiles::of(&hist.period),
            exec: Percentiles::of(&hist.exec),
            sensor_age: Percentiles::of(&hist.sensor_age),
        },
        stale_cycles: st.stale_cycles,
        summary_records_dropped,
        metrics: joints[chosen],
        joints,
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
        tid,
    };
    Ok(ControllerRun { report, histograms: hist, trace: Vec::new() })
}

/// The arm for the loops of `crate::controller::stack_loop`: its ports and its cycle.
struct ArmBody<'a> {
    io: &'a Ports,
    cycle: &'a mut ArmCycle,
}

impl StackCycle for ArmBody<'_> {
    type Sample = ArmSensorSample;
    type Output = (ArmCommand, ArmControllerState);

    #[inline]
    fn newest_sensor(&mut self, st: &mut LoopState) -> Option<ArmSensorSample> {
        self.io.newest_sensor(st)
    }
    #[inline]
    fn next_sensor(&mut self, st: &mut LoopState) -> Option<ArmSensorSample> {
        let sample = self.io.sensor_sub.receive().ok().flatten()?;
        st.saw(sample.header().publisher_id().value(), sample.seq);
        Some(*sample)
    }
    #[inline]
    fn stamp_ns(s: &ArmSensorSample) -> u64 {
        s.stamp_ns
    }
    #[inline]
    fn is_shutdown(s: &ArmSensorSample) -> bool {
        s.status_bits().has(sensor_status::SHUTDOWN)
    }
    fn connect_peers(&mut self) {
        self.io.connect_peers();
    }
    #[inline]
    fn compute(&mut self, s: &ArmSensorSample, now_ns: u64) -> Self::Output {
        self.cycle.run(s, now_ns)
    }
    #[inline]
    fn publish(
        &mut self,
        (cmd, mut state): Self::Output,
        s: &ArmSensorSample,
        wake_ns: u64,
        exec_ns: u64,
    ) -> (u64, f64) {
        state.wake_latency_ns = wake_ns;
        state.exec_ns = exec_ns;
        let loans = self.io.publish(&cmd, &state);
        // The command is out: the next sample's gravity, then the bookkeeping.
        self.cycle.ctl.prepare_next();
        self.cycle.record(s.sim_time_s, &state);
        (loans, state.e_nm[self.cycle.chosen])
    }
    fn stale(&mut self, last_seq: u64, now_ns: u64) -> u64 {
        let (cmd, state) = self.cycle.stale_command(last_seq, now_ns);
        let loans = self.io.publish(&cmd, &state);
        self.cycle.ctl.restart();
        loans
    }
    fn after_cycle(&mut self, companion: Option<(&mut CompanionLink, &mut EventLog)>, now_ns: u64) -> u64 {
        let mut loans = self.io.refuse_requests(ARM_NO_TUNING);
        if let Some((link, log)) = companion {
            while let Some(m) = link.ready() {
                loans += match m {
                    ToLoop::Summary(mut summary) => {
                        summary.stamp_ns = now_ns;
                        self.io.send(&self.io.timing_pub, summary)
                    }
                    ToLoop::Log(e) => log.publish_prepared(e),
                    // The one-joint parameters are not this run's: not published, never retuned
                    // (no request is ever handed to the companion).
                    ToLoop::State(_) | ToLoop::Reply(_) | ToLoop::Retune { .. } => 0,
                };
            }
        }
        loans
    }
    fn refuse_requests(&mut self, why: &str) -> u64 {
        self.io.refuse_requests(why)
    }
    fn wait_for_sensor(&mut self, timeout: Duration) {
        let _ = self.io.listener.timed_wait(|_| {}, timeout);
    }
}
