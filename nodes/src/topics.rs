//! The subscribers to every recorded topic of an instance, opened in one place for the two
//! processes that take them all: the logger (into its file) and the Zenoh bridge (onto the network).
//!
//! Why one place: the order in which they are created matters (the sensor subscriber last: the
//! plant and launch wait for it, so when it exists every other topic is subscribed too), and so do
//! their queue sizes (one second per 1 kHz topic, so a process that drains every 2 ms can be late
//! by a second without a gap); the two processes must not differ in either.

use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, LogEvent, MotorCommand, ParameterState, PlantTruth, TimingSummary,
    sensor_status,
};
use flexjoint_common::topics::Topic;
use flexjoint_ipc::services::{self, IpcError, StackNode, port_qos};
use flexjoint_logger::schema::Message;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

/// The node of a process that takes every topic at normal priority (logger, bridge): pinned to
/// `realtime.logger_cpu` first (threads it starts later inherit that CPU, never the
/// controller's), its node created, its events log opened; a refused pinning is said there.
pub fn open_recording_node<E: From<IpcError>>(
    cfg: &flexjoint_common::config::Config,
    role: &'static str,
    lockstep: bool,
) -> Result<(StackNode, flexjoint_ipc::events::EventLog), E> {
    let mut rt_report = flexjoint_rt::session::RtReport::default();
    flexjoint_rt::session::pin_current_thread(cfg.realtime.logger_cpu, &mut rt_report);
    let instance = services::Instance::for_mode(&cfg.instance, lockstep)?;
    let node = instance.create_node(role)?;
    let mut log = flexjoint_ipc::events::EventLog::open(&node, role)?;
    for r in &rt_report.refusals {
        log.warn(r);
    }
    Ok((node, log))
}

/// Where the drained samples go.
pub trait TopicSink {
    /// What a failed write is.
    type Error;
    /// One sample of `topic`, received at `recv_ns` (CLOCK_MONOTONIC) from iceoryx2 publisher
    /// `publisher`.
    fn sample<T: Message>(&mut self, topic: Topic, publisher: u128, recv_ns: u64, s: &T) -> Result<(), Self::Error>;
    /// One event for `/log`.
    fn log(&mut self, e: &LogEvent, recv_ns: u64) -> Result<(), Self::Error>;
    /// A plant truth, after [`Self::sample`] had it (what a recorder derives from it: an arm's 3D
    /// view).
    fn plant_truth(&mut self, _t: &PlantTruth, _recv_ns: u64) -> Result<(), Self::Error> {
        Ok(())
    }
    /// A controller state, after [`Self::sample`] had it.
    fn controller_state(&mut self, _s: &ControllerState) {}
}

impl TopicSink for flexjoint_logger::recorder::McapRecorder {
    type Error = flexjoint_logger::recorder::RecorderError;
    fn sample<T: Message>(&mut self, topic: Topic, publisher: u128, recv_ns: u64, s: &T) -> Result<(), Self::Error> {
        self.record(topic, publisher, recv_ns, s)
    }
    fn log(&mut self, e: &LogEvent, recv_ns: u64) -> Result<(), Self::Error> {
        flexjoint_logger::recorder::McapRecorder::log(self, e, recv_ns)
    }
    fn plant_truth(&mut self, t: &PlantTruth, recv_ns: u64) -> Result<(), Self::Error> {
        flexjoint_logger::recorder::McapRecorder::plant_truth(self, t, recv_ns)
    }
    fn controller_state(&mut self, s: &ControllerState) {
        flexjoint_logger::recorder::McapRecorder::controller_state(self, s)
    }
}

/// One subscriber per recorded topic.
pub struct TopicSubscribers {
    sensor: Subscriber<ipc::Service, JointSensorSample, ()>,
    command: Subscriber<ipc::Service, MotorCommand, ()>,
    state: Subscriber<ipc::Service, ControllerState, ()>,
    truth: Subscriber<ipc::Service, PlantTruth, ()>,
    timing: Subscriber<ipc::Service, TimingSummary, ()>,
    params: Subscriber<ipc::Service, ParameterState, ()>,
    events: Subscriber<ipc::Service, LogEvent, ()>,
}

impl std::fmt::Debug for TopicSubscribers {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("TopicSubscribers")
    }
}

/// Drain one subscriber into the sink (every sample type has `seq` and `stamp_ns`).
macro_rules! drain {
    ($sub:expr, $sink:expr, $topic:expr) => {{
        while let Ok(Some(s)) = $sub.receive() {
            let recv = monotonic_ns();
            $sink.sample($topic, s.header().publisher_id().value(), recv, &*s)?;
        }
    }};
}

/// Drain a sensor subscriber, noting the first sample flagged SHUTDOWN.
macro_rules! drain_sensor {
    ($sub:expr, $sink:expr, $topic:expr, $shutdown_seen:expr) => {{
        while let Ok(Some(s)) = $sub.receive() {
            let recv = monotonic_ns();
            if s.status_bits().has(sensor_status::SHUTDOWN) && $shutdown_seen.is_none() {
                *$shutdown_seen = Some(recv);
            }
            $sink.sample($topic, s.header().publisher_id().value(), recv, &*s)?;
        }
    }};
}

impl TopicSubscribers {
    /// Subscribe to every topic on `node`; the events and the parameters in force as late
    /// joiners (their recent history too).
    pub fn open<E: From<IpcError>>(node: &StackNode) -> Result<Self, E> {
        let (timing, events, params) = (
            services::open_controller_timing(node)?,
            services::open_events(node)?,
            services::open_parameter_state(node)?,
        );
        let events = services::late_joiner(&events, "events subscriber", port_qos::EVENTS, port_qos::EVENTS_HISTORY)?;
        let timing = services::subscriber(&timing, "timing subscriber", Some(port_qos::TIMING))?;
        let params = services::late_joiner(&params, "parameter state subscriber", port_qos::PARAMETERS, 1)?;
        let q = Some(port_qos::LOGGED);
        let (sensor, command, state, truth) = (
            services::open_sensor(node)?,
            services::open_command(node)?,
            services::open_controller_state(node)?,
            services::open_plant_truth(node)?,
        );
        let command = services::subscriber(&command, "command subscriber", q)?;
        let state = services::subscriber(&state, "state subscriber", q)?;
        let truth = services::subscriber(&truth, "truth subscriber", q)?;
        // Last: see the module docs.
        let sensor = services::subscriber(&sensor, "sensor subscriber", q)?;
        Ok(Self { sensor, command, state, truth, timing, params, events })
    }

    /// Everything received so far into `sink`; `shutdown_seen` is set to the receive time of the
    /// first sensor sample flagged SHUTDOWN (the plant's last).
    pub fn drain<S: TopicSink>(&self, sink: &mut S, shutdown_seen: &mut Option<u64>) -> Result<(), S::Error> {
        drain_sensor!(self.sensor, sink, Topic::Sensor, shutdown_seen);
        drain!(self.command, sink, Topic::Command);
        while let Ok(Some(s)) = self.state.receive() {
            let recv = monotonic_ns();
            sink.sample(Topic::ControllerState, s.header().publisher_id().value(), recv, &*s)?;
            sink.controller_state(&s);
        }
        while let Ok(Some(s)) = self.truth.receive() {
            let recv = monotonic_ns();
            sink.sample(Topic::PlantTruth, s.header().publisher_id().value(), recv, &*s)?;
            sink.plant_truth(&s, recv)?;
        }
        drain!(self.timing, sink, Topic::Timing);
        drain!(self.params, sink, Topic::Parameters);
        while let Ok(Some(e)) = self.events.receive() {
            sink.log(&e, monotonic_ns())?;
        }
        Ok(())
    }
}
