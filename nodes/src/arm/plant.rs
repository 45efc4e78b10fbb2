//! `flexjoint plant-sim` for an `[arm]` config: the simulated N-joint arm (`flexjoint_sim::arm`:
//! the reduced flexible-joint model, RK4, URDF limits) behind `/arm/sensor` and `/arm/command`.
//!
//! It behaves as the one-joint plant does (`crate::plant`): real time on a 1 ms `timerfd` grid,
//! a command applied at its real arrival instant (zero-order hold from then), one commander, the
//! command watchdog (the motor brakes on every joint `plant.command_watchdog_s` after the last
//! command, in simulated time: zero torque, shafts held, the arm kept up by its springs; the same
//! brakes for a command flagged `STALE_SENSOR`, the controller's zero torque when it has lost the
//! sensor), safety stops (the config's angle and velocity bounds and the URDF's joint limits); or
//! lockstep, sample k answered by command k. Its last sample carries SHUTDOWN.
//!
//! Each tick also publishes the ground truth (`/arm/plant/truth`): the state, the applied
//! torques, the loads, the total energy and the coupling torques each joint's DOB has to reject.

use crate::plant::{Commander, PlantError, PlantOptions, PlantRun, STAMP_RING, answers_recent_sample, wait_for_peers};
use flexjoint_common::clock::{NS_PER_S, monotonic_ns};
use flexjoint_common::config::Config;
use flexjoint_common::report::{PlantEnd, PlantReport, PlantTiming, RtSettings, RunMode};
use flexjoint_common::samples::{
    ArmCommand, ArmPlantTruth, ArmSensorSample, LogLevel, SampleCheck, SeqGaps, command_flags, sensor_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::{Percentiles, new_histogram};
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, port_qos};
use flexjoint_rt::runner::Grid;
use flexjoint_rt::session::RtSession;
use flexjoint_rt::wakeup::{PeriodicTimer, wait_tick_or_event};
use flexjoint_sim::arm::{ArmPlant, ArmReading, load_arm};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::cell::Cell;
use std::time::Duration;

/// The arm, its sample counter and what it remembers of the commands.
struct SimulatedArm {
    plant: ArmPlant,
    n: usize,
    seq: u64,
    status: u64,
    cmd_seq: u64,
    loop_delay_ns: u64,
    rejected: u64,
    // Scratch (allocated once).
    tau: Vec<f64>,
    sensed: ArmReading,
    coupling: Vec<f64>,
    loads: Vec<f64>,
}

impl SimulatedArm {
    fn new(plant: ArmPlant) -> Self {
        let n = plant.dof();
        Self {
            plant,
            n,
            seq: 0,
            status: 0,
            cmd_seq: u64::MAX,
            loop_delay_ns: 0,
            rejected: 0,
            tau: vec![0.0; n],
            sensed: ArmReading::zeros(n),
            coupling: vec![0.0; n],
            loads: vec![0.0; n],
        }
    }

    fn set(&mut self, bit: u64, on: bool) {
        if on {
            self.status |= bit;
        } else {
            self.status &= !bit;
        }
    }

    /// The sensor sample and the ground truth now, stamped `stamp_ns`; the next one gets seq + 1.
    fn sense(&mut self, stamp_ns: u64) -> (ArmSensorSample, ArmPlantTruth) {
        let n = self.n;
        self.set(sensor_status::SAFETY_STOP, self.plant.safety_stop().is_some());
        self.plant.read_torques(&mut self.tau);
        self.plant.read_sensors(&mut self.sensed);
        self.plant.motor_loads(&mut self.loads);
        if self.plant.coupling_torques(&mut self.coupling).is_err() {
            self.coupling.fill(f64::NAN);
        }
        let energy_j = self.plant.energy_j();
        let t = self.plant.time_s();
        let x = self.plant.state();
        let mut s = ArmSensorSample {
            seq: self.seq,
            stamp_ns,
            sim_time_s: t,
            joint_count: n as u64,
            status: self.status,
            ..Default::default()
        };
        let r = &self.sensed;
        s.tau_nm[..n].copy_from_slice(&r.tau_nm);
        s.motor_angle_rad[..n].copy_from_slice(&r.motor_angle_rad);
        s.motor_velocity_rad_s[..n].copy_from_slice(&r.motor_velocity_rad_s);
        s.link_angle_rad[..n].copy_from_slice(&r.link_angle_rad);
        s.link_velocity_rad_s[..n].copy_from_slice(&r.link_velocity_rad_s);
        let mut truth = ArmPlantTruth {
            seq: self.seq,
            stamp_ns,
            sim_time_s: t,
            joint_count: n as u64,
            status: self.status,
            cmd_seq: self.cmd_seq,
            loop_delay_ns: self.loop_delay_ns,
            energy_j,
            ..Default::default()
        };
        truth.q_rad[..n].copy_from_slice(&x.q_rad);
        truth.q_rate_rad_s[..n].copy_from_slice(&x.q_dot_rad_per_s);
        truth.theta_rad[..n].copy_from_slice(&x.theta_rad);
        truth.theta_rate_rad_s[..n].copy_from_slice(&x.theta_dot_rad_per_s);
        truth.tau_true_nm[..n].copy_from_slice(&self.tau);
        truth.tau_m_applied_nm[..n].copy_from_slice(self.plant.applied_torques());
        truth.disturbance_nm[..n].copy_from_slice(&self.loads);
        truth.coupling_nm[..n].copy_from_slice(&self.coupling);
        self.seq += 1;
        (s, truth)
    }

    /// Take a command: false (counted, COMMAND_REJECTED set, previous torques kept) if it is
    /// implausible or for another number of joints.
    fn apply(&mut self, c: &ArmCommand, loop_delay_ns: u64) -> bool {
        if !(c.is_plausible() && c.joint_count as usize == self.n) {
            self.rejected += 1;
            self.set(sensor_status::COMMAND_REJECTED, true);
            return false;
        }
        self.set(sensor_status::COMMAND_REJECTED, false);
        if c.flag_bits().has(command_flags::STALE_SENSOR) {
            // The controller has lost the sensor: the arm's safe state, the watchdog's (its zero
            // torque would let a floating arm fall), until a command with a measurement comes.
            self.plant.engage_brakes();
        } else {
            self.plant.apply(&c.tau_m_nm[..self.n]);
        }
        self.cmd_seq = c.seq;
        self.loop_delay_ns = loop_delay_ns;
        true
    }

    /// Integrate to plant time `t_s` with the applied torques held (no-op if not ahead).
    fn advance_to(&mut self, t_s: f64) {
        let dt = t_s - self.plant.time_s();
        if dt > 1e-12 {
            self.plant.advance(dt);
        }
    }

    fn max_abs_applied_nm(&self) -> f64 {
        self.plant.applied_torques().iter().fold(0.0, |m, t| m.max(t.abs()))
    }
}

/// The command watchdog in simulated time: with no command for `bound_s`, the motor brakes from
/// exactly then until the next command (zero motor torque, shafts held: the arm stays up on its
/// springs; with zero torque alone a floating arm falls onto its limits).
struct Watchdog {
    bound_s: f64,
    last_command_s: Option<f64>,
    tripped_at_s: Option<f64>,
    trips: u64,
    longest_s: f64,
}

impl Watchdog {
    /// Integrate to `t_s`, tripping on the way if the bound runs out; true if it tripped now.
    fn advance_to(&mut self, arm: &mut SimulatedArm, t_s: f64) -> bool {
        let mut tripped = false;
        if let (Some(last), None) = (self.last_command_s, self.tripped_at_s) {
            let expiry = last + self.bound_s;
            if t_s > expiry {
                arm.advance_to(expiry);
                arm.plant.engage_brakes();
                arm.set(sensor_status::WATCHDOG_SAFE_TORQUE, true);
                self.tripped_at_s = Some(expiry);
                self.trips += 1;
                tripped = true;
            }
        }
        arm.advance_to(t_s);
        tripped
    }

    /// A command arrived at plant time `t_s`; true if it cleared a trip.
    fn command(&mut self, arm: &mut SimulatedArm, t_s: f64) -> bool {
        self.last_command_s = Some(t_s);
        match self.tripped_at_s.take() {
            Some(at) => {
                self.longest_s = self.longest_s.max(t_s - at);
                arm.set(sensor_status::WATCHDOG_SAFE_TORQUE, false);
                true
            }
            None => false,
        }
    }
}

struct Ports {
    sensor_pub: Publisher<ipc::Service, ArmSensorSample, ()>,
    truth_pub: Publisher<ipc::Service, ArmPlantTruth, ()>,
    command_sub: Subscriber<ipc::Service, ArmCommand, ()>,
    command_svc: services::PubSub<ArmCommand>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    failures: Cell<u64>,
}

impl Ports {
    /// Publish a sample and its truth (loan API), then wake the controller; refusals counted.
    fn publish(&self, s: &ArmSensorSample, truth: &ArmPlantTruth) {
        let send = |ok: bool| u64::from(!ok);
        let failed = send(self.sensor_pub.loan_uninit().is_ok_and(|x| x.write_payload(*s).send().is_ok()))
            + send(self.truth_pub.loan_uninit().is_ok_and(|x| x.write_payload(*truth).send().is_ok()))
            + send(self.notifier.notify().is_ok());
        self.failures.set(self.failures.get() + failed);
    }
}

#[derive(Default)]
struct Stats {
    commander: Commander,
    published: u64,
    applied: u64,
    missed_ticks: u64,
    gaps: SeqGaps,
    max_abs_applied_nm: f64,
}

/// Run the arm's plant process until the scenario ends (see the module docs).
pub fn run(cfg: &Config, opts: &PlantOptions) -> Result<PlantRun, PlantError> {
    let mut rt = if opts.lockstep {
        RtSession::none()
    } else {
        RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us())
    };
    let setup = |e: flexjoint_sim::arm::ArmSetupError| PlantError::ArmSetup(e.to_string());
    let (model, joints) = load_arm(cfg).map_err(setup)?;
    let mut arm = SimulatedArm::new(ArmPlant::new(cfg, model, joints).map_err(setup)?);
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let node = instance.create_node("plant-sim")?;
    let mut log = EventLog::open(&node, "plant-sim")?;
    let sensor_svc = services::open_arm_sensor(&node)?;
    let truth_svc = services::open_arm_plant_truth(&node)?;
    let command_svc = services::open_arm_command(&node)?;
    let sensor_ev = services::open_sensor_event(&node)?;
    let command_ev = services::open_command_event(&node)?;
    let ports = Ports {
        sensor_pub: services::publisher(&sensor_svc, "arm sensor publisher")?,
        truth_pub: services::publisher(&truth_svc, "arm truth publisher")?,
        command_sub: services::subscriber(&command_svc, "arm command subscriber", Some(port_qos::LOOP_INPUT))?,
        notifier: services::notifier(&sensor_ev, "sensor notifier")?,
        listener: services::listener(&command_ev, "command listener")?,
        command_svc,
        failures: Cell::new(0),
    };
    if !opts.lockstep {
        rt.enter_loop(cfg.realtime.plant_cpu, (cfg.realtime.plant_priority > 0).then_some(cfg.realtime.plant_priority));
        for r in &rt.report().refusals {
            log.warn(&format!("{r}; timing figures of this run are not real-time figures"));
        }
    }
    wait_for_peers(opts, || services::subscriber_count(&sensor_svc), || services::publisher_count(&ports.command_svc))?;
    services::connect(&ports.sensor_pub, "arm sensor publisher")?;
    services::connect(&ports.truth_pub, "arm truth publisher")?;

    let mut hist = (new_histogram(), new_histogram());
    let mut stats = Stats::default();
    let mut watchdog = Watchdog {
        bound_s: cfg.plant.command_watchdog_s,
        last_command_s: None,
        tripped_at_s: None,
        trips: 0,
        longest_s: 0.0,
    };
    log.info(&format!(
        "scenario started: arm of {} joints, {} mode, {} s, {}",
        arm.n,
        if opts.lockstep { "lockstep" } else { "real-time" },
        cfg.scenario.duration_s,
        if opts.lockstep { "no real-time settings".to_owned() } else { rt.report().to_string() }
    ));
    let end = if opts.lockstep {
        run_lockstep(cfg, opts, &ports, &mut arm, &mut stats)?
    } else {
        run_realtime(cfg, &ports, &mut arm, &mut stats, &mut watchdog, &mut hist, &mut log)?
    };
    arm.set(sensor_status::SHUTDOWN, true);
    let stamp = monotonic_ns();
    let (last, truth) = arm.sense(stamp);
    ports.publish(&last, &truth);

    if watchdog.trips > 0 {
        log.warn(&format!(
            "command watchdog tripped {} times: motor brakes engaged while no command came for {:.1} ms",
            watchdog.trips,
            cfg.plant.command_watchdog_s * 1e3
        ));
    }
    if ports.failures.get() > 0 {
        log.warn(&format!(
            "{} loans/sends/notifications were refused by iceoryx2 during the run",
            ports.failures.get()
        ));
    }
    if stats.commander.foreign > 0 {
        log.warn(&format!(
            "rejected {} commands from a second command publisher (one actuator, one commander)",
            stats.commander.foreign
        ));
    }
    match &end {
        PlantEnd::SafetyStop(reason) => log.error(&format!("safety stop: {reason}; zero motor torque")),
        other => log.info(&format!(
            "run ended ({other:?}): {} samples, {} commands applied, {} rejected, {} missed ticks",
            stats.published, stats.applied, arm.rejected, stats.missed_ticks
        )),
    }
    let report = PlantReport {
        mode: RunMode::of(opts.lockstep),
        timing: PlantTiming {
            samples_published: stats.published,
            commands_applied: stats.applied,
            commands_rejected: arm.rejected,
            publish_failures: ports.failures.get(),
            missed_ticks: stats.missed_ticks,
            command_seq_gaps: stats.gaps.gaps(),
            loop_delay: Percentiles::of(&hist.0),
            end,
        },
        commands_from_second_publisher: stats.commander.foreign,
        watchdog_trips: watchdog.trips,
        longest_watchdog_safe_torque_ms: watchdog.longest_s * 1e3,
        max_abs_applied_torque_nm: stats.max_abs_applied_nm,
        tick_latency: Percentiles::of(&hist.1),
        rt: if opts.lockstep { RtSettings::lockstep() } else { rt.report().settings() },
    };
    Ok(PlantRun { report, loop_delay: hist.0, tick_latency: hist.1 })
}

/// The real-time loop: ticks on the timer's grid, commands at their arrival (module docs).
fn run_realtime(
    cfg: &Config,
    ports: &Ports,
    arm: &mut SimulatedArm,
    stats: &mut Stats,
    watchdog: &mut Watchdog,
    (loop_delay, tick_latency): &mut (Histogram<u64>, Histogram<u64>),
    log: &mut EventLog,
) -> Result<PlantEnd, PlantError> {
    let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
    let tripped_text = format!(
        "command watchdog: no command for {:.1} ms; motor brakes engaged on every joint (zero torque, shafts held) until commands resume",
        cfg.plant.command_watchdog_s * 1e3
    );
    let cycles = cfg.cycles();
    // SAFETY: the listener outlives this function; its descriptor never changes.
    let event_fd = unsafe { ports.listener.file_descriptor().native_handle() };
    let t0 = (monotonic_ns() / 1_000_000 + 2) * 1_000_000;
    let timer = PeriodicTimer::new(t0, period_ns).map_err(PlantError::Timer)?;
    let sim_s = |t_ns: u64| (t_ns - t0) as f64 / NS_PER_S as f64;
    let mut grid = Grid::after(t0, 0, period_ns, t0 - 1);
    let mut stamps = [0u64; STAMP_RING];
    let end = loop {
        let w = wait_tick_or_event(&timer, event_fd);
        if let Some(sig) = termination_requested() {
            break PlantEnd::Signal(sig);
        }
        if w.event {
            let _ = ports.listener.try_wait(|_| {});
            let arrival = monotonic_ns();
            let mut newest = None;
            while let Ok(Some(c)) = ports.command_sub.receive() {
                let publisher = c.header().publisher_id().value();
                stats.gaps.saw(publisher, c.seq);
                if stats.commander.admits(publisher, &ports.command_svc) {
                    newest = Some(*c);
                }
            }
            if let Some(cmd) = newest {
                if cmd.flag_bits().has(command_flags::SHUTDOWN) {
                    break PlantEnd::ControllerShutdown;
                }
                if grid.next_ns() > t0 && watchdog.advance_to(arm, sim_s(arrival.max(grid.next_ns() - period_ns))) {
                    log.publish_quiet(LogLevel::Warning, &tripped_text);
                }
                let delay = arrival.saturating_sub(stamps[(cmd.sensor_seq % STAMP_RING as u64) as usize]);
                if arm.apply(&cmd, delay) {
                    if watchdog.command(arm, arm.plant.time_s()) {
                        log.publish_quiet(LogLevel::Info, "commands resumed (watchdog cleared)");
                    }
                    if answers_recent_sample(cmd.sensor_seq, cmd.flags, stats.published) {
                        loop_delay.saturating_record(delay);
                    }
                    stats.applied += 1;
                }
            }
        }
        if w.ticks > 0 {
            let wake = monotonic_ns();
            tick_latency.saturating_record(wake.saturating_sub(grid.next_ns()));
            if grid.index_from(t0) + w.ticks > cycles {
                break PlantEnd::ScenarioComplete;
            }
            let next_tick = grid.take(w.ticks);
            if watchdog.advance_to(arm, sim_s(next_tick)) {
                log.publish_quiet(LogLevel::Warning, &tripped_text);
            }
            if let Some(stop) = arm.plant.safety_stop() {
                break PlantEnd::SafetyStop(stop.to_string());
            }
            stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(arm.max_abs_applied_nm());
            let (s, truth) = arm.sense(next_tick);
            stamps[(s.seq % STAMP_RING as u64) as usize] = s.stamp_ns;
            ports.publish(&s, &truth);
            stats.published += 1;
        }
    };
    stats.missed_ticks = grid.missed();
    Ok(end)
}

/// Lockstep: publish sample k, wait for the command answering k, hold it one period.
fn run_lockstep(
    cfg: &Config,
    opts: &PlantOptions,
    ports: &Ports,
    arm: &mut SimulatedArm,
    stats: &mut Stats,
) -> Result<PlantEnd, PlantError> {
    let period = cfg.timing.period_s;
    for k in 0..cfg.cycles() {
        let stamp = monotonic_ns();
        let (s, truth) = arm.sense(stamp);
        ports.publish(&s, &truth);
        stats.published += 1;
        let since = monotonic_ns();
        let cmd = loop {
            if let Some(sig) = termination_requested() {
                return Ok(PlantEnd::Signal(sig));
            }
            let mut found = None;
            while let Ok(Some(c)) = ports.command_sub.receive() {
                let publisher = c.header().publisher_id().value();
                stats.gaps.saw(publisher, c.seq);
                if !stats.commander.admits(publisher, &ports.command_svc) {
                    continue;
                }
                if c.flag_bits().has(command_flags::SHUTDOWN) {
                    return Ok(PlantEnd::ControllerShutdown);
                }
                if c.sensor_seq == k {
                    found = Some(*c);
                }
            }
            if let Some(c) = found {
                break c;
            }
            if (monotonic_ns() - since) as f64 > opts.connect_timeout_s * 1e9 {
                return Err(PlantError::ControllerSilent(opts.connect_timeout_s));
            }
            let _ = ports.listener.timed_wait(|_| {}, Duration::from_millis(50));
        };
        if arm.apply(&cmd, 0) {
            stats.applied += 1;
        }
        stats.max_abs_applied_nm = stats.max_abs_applied_nm.max(arm.max_abs_applied_nm());
        arm.plant.advance(period);
        if let Some(stop) = arm.plant.safety_stop() {
            return Ok(PlantEnd::SafetyStop(stop.to_string()));
        }
    }
    Ok(PlantEnd::ScenarioComplete)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    /// A command flagged STALE_SENSOR (the controller lost the sensor and commands zero torque)
    /// brakes the arm, as the watchdog does; the next command with a measurement releases it.
    #[test]
    fn a_stale_sensor_command_brakes_the_arm_and_the_next_command_releases_it() {
        let cfg = Config::from_file(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/two-link.toml")).unwrap();
        let (model, joints) = load_arm(&cfg).unwrap();
        let mut arm = SimulatedArm::new(ArmPlant::new(&cfg, model, joints).unwrap());
        let cmd = |flags: u64| ArmCommand { seq: 1, joint_count: 2, flags, ..Default::default() };
        assert!(arm.apply(&cmd(command_flags::STALE_SENSOR), 0));
        assert!(arm.plant.brakes_engaged(), "stale: brakes");
        assert!(arm.apply(&cmd(0), 0));
        assert!(!arm.plant.brakes_engaged(), "a measured command: released");
    }
}
