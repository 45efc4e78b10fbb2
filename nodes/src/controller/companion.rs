//! The controller's companion: a normal-priority thread next to the real-time loop that does the
//! work the loop must not do — the once-per-second [`TimingSummary`] and the validation of live
//! parameter changes.
//!
//! Why a thread: a percentile of an HdrHistogram walks its count array (tens of microseconds for
//! the loop's 1 ns .. 10 s, 3-digit histograms); done in the 1 kHz SCHED_FIFO thread once per
//! second, that one cycle in a thousand *is* the execution time's p99.9. Validating a parameter
//! change clones and checks the whole config (it allocates) and rebuilding the DOB evaluates a
//! matrix exponential. So the loop only pushes small records ([`ToCompanion`]) into a wait-free
//! single-producer single-consumer ring (`rtrb`: no lock, no allocation, no system call), and the
//! companion, pinned to the logger's CPU, hands back finished results ([`ToLoop`]) through a
//! second ring: a summary to publish, fully built [`TorqueController`]s to stage joint by joint and
//! swap in together at a cycle boundary, a reply, a parameter state and a `/log` line to publish. The loop publishes
//! them (one loan each); iceoryx2's ports stay in the loop's thread. A full ring drops the record
//! and counts it ([`CompanionLink::dropped`]): the loop never waits for the companion.
//!
//! The run's own histograms (the end-of-run report, the `.hgrm` files) stay in the loop thread
//! and are not touched by this: the summary is a live view, the report is the record.
//!
//! Parameter changes ([`flexjoint_common::params`]): a request is checked against the newest
//! accepted config with the one value replaced, exactly as a config file is; a refusal is replied
//! with the reason (naming the key) and logged as a warning; an accepted change rebuilds the
//! joints it touches (one joint for `arm.joint[i].kp`, every joint for a `[controller]` key), is
//! applied by the loop at a cycle boundary, then replied, published as the new [`ParameterState`]
//! and logged as an INFO line naming the key, the old and new value and the cycle it took effect.

use flexjoint_arm::ArmModel;
use flexjoint_common::clock::{monotonic_ns, sleep_until_ns};
use flexjoint_common::config::Config;
use flexjoint_common::params::{self, ParamKey, ParamValue};
use flexjoint_common::samples::{
    LogEvent, LogLevel, ParameterReply, ParameterRequest, ParameterState, TimingSummary, param_key, param_status,
};
use flexjoint_common::timing::{Percentiles, new_histogram};
use flexjoint_controller::JointSpecs;
use flexjoint_controller::torque::TorqueController;
use flexjoint_rt::session::{RtReport, pin_current_thread};
use flexjoint_sim::analysis::{self, UnsafeLoop};
use rtrb::{Consumer, Producer, RingBuffer};
use std::io::Write as _;
use std::thread::JoinHandle;

/// What one cycle tells the summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleRecord {
    /// Wake-up latency of the cycle [ns].
    pub wake_latency_ns: u64,
    /// Execution time [ns]; None when no command was computed from a new sample.
    pub exec_ns: Option<u64>,
    /// Tracking error of the cycle [Nm]; None when there was none.
    pub e_nm: Option<f64>,
    /// Sensor age of the command: published − the sample's stamp [ns] (the controller's measure of
    /// the loop delay; the plant sees it a hand-off later); None when no command was computed.
    pub sensor_age_ns: Option<u64>,
    /// Cycles run so far (this one included).
    pub cycles: u64,
    /// Periods skipped so far.
    pub missed_periods: u64,
}

/// The loop → the companion.
#[derive(Debug, Clone, Copy)]
pub enum ToCompanion {
    /// One cycle's timing.
    Cycle(CycleRecord),
    /// A parameter change request, as received.
    Request(ParameterRequest),
    /// The change of `request_id` runs from `cycle` on.
    Applied {
        /// The request.
        request_id: u64,
        /// The first cycle with the new parameters: the seq of its command.
        cycle: u64,
    },
}

/// The companion → the loop: things to publish or to swap in. Every variant is held inline, not
/// boxed (the loop must not free memory), so the enum is as large as a parameter state of 32 joints
/// (880 bytes); the ring holds 64 of them.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)]
pub enum ToLoop {
    /// Publish on `/controller/timing`.
    Summary(TimingSummary),
    /// Stage this controller for joint `joint`; with `last`, swap every staged one in at this
    /// cycle boundary (bumplessly), set the outer loop's step to `step_nm`, then say `Applied`.
    /// Held inline, not boxed: the loop must not free memory either.
    Retune {
        /// The request.
        request_id: u64,
        /// The joint (0-based).
        joint: usize,
        /// The last joint of this change.
        last: bool,
        /// Built from the accepted config.
        controller: TorqueController,
        /// `scenario.step_nm` of the accepted config (an arm's outer loop holds the step).
        step_nm: f64,
    },
    /// Publish to the requester.
    Reply(ParameterReply),
    /// Publish as the parameters in force.
    State(ParameterState),
    /// Publish on the events topic (already printed by the companion).
    Log(LogEvent),
}

/// The loop delay a live change is held to is measured from this cycle on: the first cycles of a
/// run touch cold shared memory and pages (their sensor age is up to ~1 ms on this machine), a
/// start-up cost, not the loop's delay.
const START_CYCLES: u64 = 100;
/// Cycles measured before their p99.9 counts (below 1000 a p99.9 is just the sample's maximum);
/// until then a change is held to `controller.min_delay_margin_s` alone.
const MIN_DELAY_SAMPLES: u64 = 1000;

/// Records the companion may lag behind by (4 s at 1 kHz) before the loop drops one.
const RECORD_RING: usize = 4096;

/// The loop thread's end of the two rings.
#[derive(Debug)]
pub struct CompanionLink {
    to_companion: Producer<ToCompanion>,
    from_companion: Consumer<ToLoop>,
    dropped: u64,
}

impl CompanionLink {
    /// Hand one record to the companion (never blocks; a full ring drops and counts it).
    #[inline]
    pub fn push(&mut self, r: ToCompanion) {
        if self.to_companion.push(r).is_err() {
            self.dropped += 1;
        }
    }

    /// The next result of the companion, if one is ready.
    #[inline]
    pub fn ready(&mut self) -> Option<ToLoop> {
        self.from_companion.pop().ok()
    }

    /// Records dropped because the companion fell 4 s behind.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// The companion thread; stops when the [`CompanionLink`] is dropped (then [`Companion::join`]).
#[derive(Debug)]
pub struct Companion {
    handle: Option<JoinHandle<()>>,
    /// Whether pinning it to its CPU was granted (a refusal is harmless: it runs at normal
    /// priority either way, but it is reported).
    pub rt: RtReport,
}

impl Companion {
    /// Wait for the companion to finish (after the link was dropped).
    pub fn join(mut self) {
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// Start the companion on `cpu`, summarising every `interval_ns`, with the run's config (the base
/// of parameter changes), how its joints' controllers are built (`specs`, the loop's own) and, for
/// an arm, its rigid-body model (the stability rule linearises each joint with it). The results
/// are handed to the loop, the first being the initial [`ParameterState`].
pub fn spawn(
    cfg: &Config,
    specs: JointSpecs,
    arm: Option<ArmModel>,
    cpu: usize,
    interval_ns: u64,
) -> std::io::Result<(CompanionLink, Companion)> {
    let (to_tx, to_rx) = RingBuffer::new(RECORD_RING);
    let (from_tx, from_rx) = RingBuffer::new(64);
    let (rt_tx, rt_rx) = std::sync::mpsc::channel();
    let cfg = cfg.clone();
    let handle = std::thread::Builder::new().name("fj-companion".into()).spawn(move || {
        let mut rt = RtReport::default();
        pin_current_thread(cpu, &mut rt);
        let _ = rt_tx.send(rt);
        Worker::new(cfg, specs, arm, to_rx, from_tx, interval_ns).run();
    })?;
    let rt = rt_rx.recv().unwrap_or_default();
    Ok((
        CompanionLink { to_companion: to_tx, from_companion: from_rx, dropped: 0 },
        Companion { handle: Some(handle), rt },
    ))
}

/// A change accepted and handed to the loop, waiting for it to be applied.
struct Pending {
    request_id: u64,
    candidate: Config,
    key: ParamKey,
    old: ParamValue,
}

struct Worker {
    cfg: Config,
    specs: JointSpecs,
    /// The arm's model, for the stability rule (None: the paper's joint).
    arm: Option<ArmModel>,
    /// The poses the rule checks the arm at, found once at the start (`analysis::rule_poses`: no
    /// live change moves them); None for the paper's joint, or if they could not be found (each
    /// change then finds them again, and is refused with the reason).
    poses: Option<Vec<analysis::RulePose>>,
    /// Sensor age of every command so far [ns]: the loop delay a change must tolerate.
    loop_delay: hdrhistogram::Histogram<u64>,
    pending: Vec<Pending>,
    rx: Consumer<ToCompanion>,
    tx: Producer<ToLoop>,
    interval_ns: u64,
    state_seq: u64,
    /// The last change applied: (request id, key code, joint, cycle).
    last_change: (u64, u64, u64, u64),
}

impl Worker {
    fn new(
        cfg: Config,
        specs: JointSpecs,
        arm: Option<ArmModel>,
        rx: Consumer<ToCompanion>,
        tx: Producer<ToLoop>,
        interval_ns: u64,
    ) -> Self {
        let last_change = (0, param_key::KEY_NONE, 0, 0);
        let loop_delay = new_histogram();
        let poses = arm.as_ref().and_then(|m| analysis::rule_poses(&cfg, m).ok());
        Self { cfg, specs, arm, poses, loop_delay, pending: Vec::new(), rx, tx, interval_ns, state_seq: 0, last_change }
    }

    /// Every joint's loop of `cfg` at every pose the rule checks (the poses found at the start).
    fn loops(&self, cfg: &Config) -> Result<Vec<analysis::ArmJointLoop>, UnsafeLoop> {
        match (&self.arm, &self.poses) {
            (Some(model), Some(poses)) => Ok(analysis::arm_joint_loops_at_poses(cfg, model, poses)),
            _ => analysis::joint_loops_of(cfg, self.arm.as_ref()),
        }
    }

    /// The stability rule on a change from `base` to `candidate` touching `joints` (docs/FAULTS.md):
    /// each touched joint's torque loop stable, and stable for every loop delay up to
    /// `controller.min_delay_margin_s` or the p99.9 of the sensor age measured so far (from
    /// [`START_CYCLES`] on, once [`MIN_DELAY_SAMPLES`] are in), whichever is larger — unless its delay margin was already below that and the change does not lower it (a
    /// retune that makes a thin loop safer is let through). A config the analysis cannot model is
    /// refused (a live change must be shown safe).
    fn check_stability(&self, base: &Config, candidate: &Config, joints: &[usize]) -> Result<(), UnsafeLoop> {
        if !candidate.runs_control_law() {
            return Ok(());
        }
        let floor_s = candidate.controller.min_delay_margin_s;
        let measured_s =
            (self.loop_delay.len() >= MIN_DELAY_SAMPLES).then(|| self.loop_delay.value_at_quantile(0.999) as f64 / 1e9);
        let (required_s, why) = match measured_s {
            Some(m) if m > floor_s => (m, format!("measured loop delay p99.9, {} cycles", self.loop_delay.len())),
            _ => (floor_s, "controller.min_delay_margin_s".to_owned()),
        };
        let (new, old) = (self.loops(candidate)?, self.loops(base)?);
        // Joint i's loops at every pose the rule checks.
        let of = |loops: &[analysis::ArmJointLoop], i: usize| {
            loops.iter().filter(|l| l.joint == i).cloned().collect::<Vec<_>>()
        };
        for &i in joints {
            let verdict = analysis::check_loops(&of(&new, i), candidate.controller.mode, required_s, &why);
            let Err(UnsafeLoop::MarginTooSmall { margin_us, .. }) = &verdict else {
                verdict?;
                continue;
            };
            // Below the requirement: allowed only if the loop had less margin before (or none).
            match analysis::check_loops(&of(&old, i), base.controller.mode, required_s, &why) {
                Err(UnsafeLoop::MarginTooSmall { margin_us: before_us, .. }) if *margin_us >= before_us => {}
                Err(UnsafeLoop::Unstable { .. }) => {}
                _ => return verdict,
            }
        }
        Ok(())
    }

    /// Hand a result to the loop. Its ring holds 64; if the loop has not taken them (it takes
    /// every one each cycle), wait a little — this thread may wait, the loop never does.
    fn send(&mut self, mut m: ToLoop) {
        for _ in 0..100 {
            match self.tx.push(m) {
                Ok(()) => return,
                Err(rtrb::PushError::Full(back)) => m = back,
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    fn state(&mut self, request_id: u64, status: u64, (key, joint): (u64, u64), applied_cycle: u64) -> ParameterState {
        self.state_seq += 1;
        ParameterState {
            seq: self.state_seq - 1,
            stamp_ns: monotonic_ns(),
            request_id,
            status,
            key,
            joint,
            applied_cycle,
            ..params::state_of(&self.cfg)
        }
    }

    fn log(&mut self, level: LogLevel, text: &str) {
        // Printed here, off the loop; the loop only publishes the finished event.
        // Never a panic on a write error (a closed pipe, a full disk under the run's log).
        let _ = writeln!(std::io::stderr(), "controller: {}{text}", level.tag());
        self.send(ToLoop::Log(LogEvent::new(0, monotonic_ns(), level, "controller", text).at(file!(), line!())));
    }

    fn request(&mut self, r: &ParameterRequest) {
        let base = self.pending.last().map_or(&self.cfg, |p| &p.candidate);
        let key = r.key_str().to_owned();
        let value = r.value();
        // The joints a change touches: its own for a joint's key, every one else.
        let touched = |k: &ParamKey| -> Vec<usize> {
            match k.joint {
                Some(i) => vec![i],
                None => (0..self.specs.joints()).collect(),
            }
        };
        let checked = params::with_change(base, &key, &value).and_then(|(candidate, k)| {
            self.check_stability(base, &candidate, &touched(&k))
                .map(|()| (candidate, k))
                .map_err(|e| params::ParamError::Invalid(format!("`{key}` = {value}: {e}")))
        });
        match checked {
            Ok((candidate, k)) => {
                let old = k.get(base);
                let joints = touched(&k);
                let built: Vec<(usize, TorqueController)> =
                    joints.iter().map(|&i| (i, self.specs.build(&candidate, i))).collect();
                let step_nm = candidate.scenario.step_nm;
                self.pending.push(Pending { request_id: r.request_id, candidate, key: k, old });
                let count = built.len();
                for (m, (joint, controller)) in built.into_iter().enumerate() {
                    let last = m + 1 == count;
                    self.send(ToLoop::Retune { request_id: r.request_id, joint, last, controller, step_nm });
                }
            }
            Err(e) => {
                let text = format!("parameter change refused: {e}");
                self.send(ToLoop::Reply(ParameterReply::new(r.request_id, param_status::STATUS_REJECTED, 0, &text)));
                self.log(LogLevel::Warning, &text);
            }
        }
    }

    fn applied(&mut self, request_id: u64, cycle: u64) {
        let Some(i) = self.pending.iter().position(|p| p.request_id == request_id) else { return };
        let p = self.pending.remove(i);
        let new = p.key.get(&p.candidate);
        self.cfg = p.candidate;
        let key = (p.key.tunable.code, p.key.state_joint());
        self.last_change = (request_id, key.0, key.1, cycle);
        let text = format!("parameter {}: {} -> {} from cycle {cycle}", p.key, p.old, new);
        self.send(ToLoop::Reply(ParameterReply::new(request_id, param_status::STATUS_APPLIED, cycle, &text)));
        let state = self.state(request_id, param_status::STATUS_APPLIED, key, cycle);
        self.send(ToLoop::State(state));
        self.log(LogLevel::Info, &text);
    }

    /// The values in force, with the last change applied.
    fn in_force(&mut self) -> ToLoop {
        let (request_id, key, joint, cycle) = self.last_change;
        ToLoop::State(self.state(request_id, param_status::STATUS_IN_FORCE, (key, joint), cycle))
    }

    fn run(mut self) {
        let initial = self.in_force();
        self.send(initial);
        let mut wake = new_histogram();
        let mut exec = new_histogram();
        let mut summary = TimingSummary::default();
        let (mut sum_e2, mut n_e) = (0.0f64, 0u64);
        // Drain 50 times per second: a parameter change waits at most 20 ms for the companion,
        // and the ring never holds more than 20 ms of records.
        let step = 20_000_000u64.min(self.interval_ns);
        let mut next_summary = monotonic_ns() + self.interval_ns;
        let mut next_drain = monotonic_ns() + step;
        loop {
            sleep_until_ns(next_drain);
            next_drain += step;
            let abandoned = self.rx.is_abandoned();
            while let Ok(m) = self.rx.pop() {
                match m {
                    ToCompanion::Cycle(r) => {
                        wake.saturating_record(r.wake_latency_ns);
                        if let Some(x) = r.exec_ns {
                            exec.saturating_record(x);
                        }
                        if let Some(d) = r.sensor_age_ns
                            && r.cycles > START_CYCLES
                        {
                            self.loop_delay.saturating_record(d);
                        }
                        if let Some(e) = r.e_nm {
                            sum_e2 += e * e;
                            n_e += 1;
                        }
                        summary.cycles = r.cycles;
                        summary.missed_periods = r.missed_periods;
                    }
                    ToCompanion::Request(r) => self.request(&r),
                    ToCompanion::Applied { request_id, cycle } => self.applied(request_id, cycle),
                }
            }
            if abandoned {
                return;
            }
            let now = monotonic_ns();
            if now < next_summary {
                continue;
            }
            while next_summary <= now {
                next_summary += self.interval_ns;
            }
            let (w, x) = (Percentiles::of(&wake), Percentiles::of(&exec));
            summary.stamp_ns = now;
            summary.wake_p50_ns = w.p50_ns;
            summary.wake_p99_ns = w.p99_ns;
            summary.wake_max_ns = w.max_ns;
            summary.exec_p99_ns = x.p99_ns;
            summary.exec_max_ns = x.max_ns;
            summary.rms_e_nm = if n_e > 0 { (sum_e2 / n_e as f64).sqrt() } else { 0.0 };
            (sum_e2, n_e) = (0.0, 0);
            self.send(ToLoop::Summary(summary));
            summary.seq += 1;
            let state = self.in_force();
            self.send(state);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn next(link: &mut CompanionLink, what: &str, pick: impl Fn(&ToLoop) -> bool) -> ToLoop {
        let deadline = monotonic_ns() + 5_000_000_000;
        loop {
            if let Some(m) = link.ready()
                && pick(&m)
            {
                return m;
            }
            assert!(monotonic_ns() < deadline, "no {what} within 5 s");
            std::thread::sleep(std::time::Duration::from_millis(2));
        }
    }

    #[test]
    fn summary_of_known_records() {
        let (mut link, companion) = spawn(&Config::default(), JointSpecs::Paper, None, 0, 50_000_000).unwrap();
        // 100 cycles: wake latency 1..=100 us, exec 2 us on even cycles, e = +-3 Nm.
        for i in 1..=100u64 {
            link.push(ToCompanion::Cycle(CycleRecord {
                wake_latency_ns: i * 1000,
                exec_ns: (i % 2 == 0).then_some(2000),
                e_nm: Some(if i % 2 == 0 { 3.0 } else { -3.0 }),
                sensor_age_ns: None,
                cycles: i,
                missed_periods: i / 10,
            }));
        }
        let ToLoop::Summary(s) = next(&mut link, "summary", |m| matches!(m, ToLoop::Summary(_))) else {
            unreachable!()
        };
        assert_eq!((s.seq, s.cycles, s.missed_periods), (0, 100, 10));
        // HdrHistogram at 3 significant digits: within 0.1 %.
        assert!((s.wake_p50_ns as f64 - 50_000.0).abs() <= 50.0, "{s:?}");
        assert!((s.wake_max_ns as f64 - 100_000.0).abs() <= 100.0, "{s:?}");
        assert!((s.exec_max_ns as f64 - 2000.0).abs() <= 2.0, "{s:?}");
        assert!((s.rms_e_nm - 3.0).abs() < 1e-12, "{s:?}");
        assert_eq!(link.dropped(), 0);
        drop(link);
        companion.join();
    }

    #[test]
    fn a_full_ring_drops_and_counts_never_blocks() {
        // No companion draining it: the ring fills, and the loop's side drops and counts.
        let (to_companion, _rx) = RingBuffer::new(RECORD_RING);
        let (_tx, from_companion) = RingBuffer::new(4);
        let mut link = CompanionLink { to_companion, from_companion, dropped: 0 };
        let r = CycleRecord {
            wake_latency_ns: 1,
            exec_ns: None,
            e_nm: None,
            sensor_age_ns: None,
            cycles: 1,
            missed_periods: 0,
        };
        for _ in 0..RECORD_RING + 10 {
            link.push(ToCompanion::Cycle(r));
        }
        assert_eq!(link.dropped(), 10);
    }

    #[test]
    fn a_change_is_validated_built_applied_then_replied_published_and_logged() {
        let cfg = Config::default();
        let (mut link, companion) = spawn(&cfg, JointSpecs::Paper, None, 0, 3_600_000_000_000).unwrap();
        let ToLoop::State(initial) = next(&mut link, "initial state", |m| matches!(m, ToLoop::State(_))) else {
            unreachable!()
        };
        assert_eq!((initial.status, initial.kp), (param_status::STATUS_IN_FORCE, cfg.controller.kp));

        link.push(ToCompanion::Request(ParameterRequest::new(7, "controller.kp", &ParamValue::Number(3.0))));
        let ToLoop::Retune { request_id, joint, last, controller, .. } =
            next(&mut link, "retune", |m| matches!(m, ToLoop::Retune { .. }))
        else {
            unreachable!()
        };
        assert_eq!((request_id, joint, last), (7, 0, true));
        assert_eq!(controller.mode(), cfg.controller.mode);
        link.push(ToCompanion::Applied { request_id: 7, cycle: 1234 });
        let ToLoop::Reply(r) = next(&mut link, "reply", |m| matches!(m, ToLoop::Reply(_))) else { unreachable!() };
        assert_eq!((r.request_id, r.status, r.applied_cycle), (7, param_status::STATUS_APPLIED, 1234));
        assert_eq!(r.message_str(), "parameter controller.kp: 1 -> 3 from cycle 1234");
        let ToLoop::State(s) = next(&mut link, "state", |m| matches!(m, ToLoop::State(_))) else { unreachable!() };
        assert_eq!((s.kp, s.key, s.applied_cycle, s.request_id), (3.0, param_key::KEY_KP, 1234, 7));
        let ToLoop::Log(e) = next(&mut link, "log line", |m| matches!(m, ToLoop::Log(_))) else { unreachable!() };
        assert_eq!((e.level(), e.text_str()), (Some(LogLevel::Info), r.message_str()));

        // Refused: NaN, named; nothing to swap in.
        link.push(ToCompanion::Request(ParameterRequest::new(8, "controller.kp", &ParamValue::Number(f64::NAN))));
        let ToLoop::Reply(r) = next(&mut link, "refusal", |m| matches!(m, ToLoop::Reply(_))) else { unreachable!() };
        assert_eq!((r.request_id, r.status), (8, param_status::STATUS_REJECTED));
        assert!(r.message_str().contains("controller.kp"), "{}", r.message_str());
        let ToLoop::Log(e) = next(&mut link, "warning", |m| matches!(m, ToLoop::Log(_))) else { unreachable!() };
        assert_eq!(e.level(), Some(LogLevel::Warning));
        assert!(link.ready().is_none(), "a refused change builds nothing");
        drop(link);
        companion.join();
    }

    /// The stability rule (issue #25): a finite gain that makes the loop unstable is refused with
    /// the figures, whatever door it came through (they all send this request); once the run has
    /// measured a loop delay above a joint's margin, a change that lowers the margin further is
    /// refused against the measurement, and one that raises it is let through.
    #[test]
    fn a_change_that_would_destabilise_the_loop_is_refused_with_the_figures() {
        let cfg = Config::default();
        let (mut link, companion) = spawn(&cfg, JointSpecs::Paper, None, 0, 3_600_000_000_000).unwrap();
        next(&mut link, "initial state", |m| matches!(m, ToLoop::State(_)));
        let refused = |link: &mut CompanionLink, id: u64| {
            let ToLoop::Reply(r) = next(link, "reply", |m| matches!(m, ToLoop::Reply(r) if r.request_id == id)) else {
                unreachable!()
            };
            assert_eq!(r.status, param_status::STATUS_REJECTED, "{}", r.message_str());
            r.message_str().to_owned()
        };
        link.push(ToCompanion::Request(ParameterRequest::new(1, "controller.kp", &ParamValue::Number(1e308))));
        let m = refused(&mut link, 1);
        assert!(
            m.contains("`controller.kp` = 1e308") && m.contains("joint: the torque loop is unstable under pd+dob"),
            "{m}"
        );
        link.push(ToCompanion::Request(ParameterRequest::new(2, "controller.kd_s", &ParamValue::Number(0.0))));
        assert!(refused(&mut link, 2).contains("is unstable"));

        // The run measures a loop delay of 0.95 ms, beyond the default gains' 858 us margin.
        let margin_us = |kp: f64| {
            let mut c = cfg.clone();
            c.controller.kp = kp;
            analysis::analyze(&c, c.controller.mode).unwrap().delay_margin_s.unwrap() * 1e6
        };
        assert!(margin_us(1.0) < 950.0 && margin_us(1.5) < margin_us(1.0) && margin_us(0.5) > margin_us(1.0));
        // (the first START_CYCLES are not counted: 1000 measured)
        for i in 1..=1000 + START_CYCLES {
            link.push(ToCompanion::Cycle(CycleRecord {
                wake_latency_ns: 10_000,
                exec_ns: Some(2_000),
                e_nm: Some(0.0),
                sensor_age_ns: Some(950_000),
                cycles: i,
                missed_periods: 0,
            }));
        }
        link.push(ToCompanion::Request(ParameterRequest::new(3, "controller.kp", &ParamValue::Number(1.5))));
        let m = refused(&mut link, 3);
        assert!(m.contains("below the 950 us required (measured loop delay p99.9, 1000 cycles)"), "{m}");
        assert!(m.len() < flexjoint_common::samples::PARAM_MESSAGE_LEN, "the reply holds it whole: {m}");
        // A lower kp raises the margin: let through although still below the measurement.
        link.push(ToCompanion::Request(ParameterRequest::new(4, "controller.kp", &ParamValue::Number(0.5))));
        let ToLoop::Retune { request_id, .. } = next(&mut link, "retune", |m| matches!(m, ToLoop::Retune { .. }))
        else {
            unreachable!()
        };
        assert_eq!(request_id, 4);
        drop(link);
        companion.join();
    }

    /// An arm: a joint's own key rebuilds that joint only; a `[controller]` key every joint, all
    /// swapped in at one boundary (the last one says so); a joint the arm lacks is refused.
    #[test]
    fn an_arm_change_rebuilds_the_joints_it_touches() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/two-link.toml");
        let cfg = Config::from_file(&path).unwrap();
        let specs = JointSpecs::Arm(vec![(0.5, 0.2), (0.08, 0.2)]);
        let arm = flexjoint_sim::setup::load_arm(&cfg).unwrap().0;
        let (mut link, companion) = spawn(&cfg, specs, Some(arm), 0, 3_600_000_000_000).unwrap();
        next(&mut link, "initial state", |m| matches!(m, ToLoop::State(_)));
        let retunes = |link: &mut CompanionLink| {
            let mut got = Vec::new();
            loop {
                let ToLoop::Retune { joint, last, .. } = next(link, "retune", |m| matches!(m, ToLoop::Retune { .. }))
                else {
                    unreachable!()
                };
                got.push(joint);
                if last {
                    return got;
                }
            }
        };
        link.push(ToCompanion::Request(ParameterRequest::new(1, "arm.joint[2].kp", &ParamValue::Number(0.4))));
        assert_eq!(retunes(&mut link), [1], "joint 2 only");
        link.push(ToCompanion::Applied { request_id: 1, cycle: 10 });
        let ToLoop::State(s) = next(&mut link, "state", |m| matches!(m, ToLoop::State(_))) else { unreachable!() };
        assert_eq!((s.key, s.joint, s.joint_kp[1], s.joint_kp[0]), (param_key::KEY_JOINT_KP, 2, 0.4, 0.2));
        link.push(ToCompanion::Request(ParameterRequest::new(2, "controller.kd_s", &ParamValue::Number(6e-4))));
        assert_eq!(retunes(&mut link), [0, 1], "every joint");
        link.push(ToCompanion::Request(ParameterRequest::new(3, "arm.joint[3].kp", &ParamValue::Number(0.4))));
        let ToLoop::Reply(r) = next(&mut link, "refusal", |m| matches!(m, ToLoop::Reply(r) if r.request_id == 3))
        else {
            unreachable!()
        };
        assert!(
            r.status == param_status::STATUS_REJECTED && r.message_str().contains("arm.joint[3].kp"),
            "{}",
            r.message_str()
        );
        drop(link);
        companion.join();
    }
}
