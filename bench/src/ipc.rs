//! `flexjoint bench ipc`: the sensor → controller → command round trip over iceoryx2, between two
//! processes, in the stack's real configuration and as a bare ping-pong of the same payload sizes.
//!
//! Why both: the stack adds things a minimal ping-pong does not have — its QoS (ring buffers of
//! 1000 samples, safe overflow, up to 4 subscribers), the loan API with a second publication (the
//! controller state) per cycle, the event notifications, and the control cycle itself. Measured
//! side by side, the ratio says what all of that costs over what iceoryx2 alone costs here.
//!
//! One round, paced on an absolute 1 ms grid (a cold hand-off every period, as in the stack, not
//! a hot back-to-back loop):
//! 1. the **initiator** (plant side, this process) stamps t0, publishes a request and notifies;
//! 2. the **responder** (controller side, a child process) takes it and publishes the reply:
//!    *stack* — a `JointSensorSample` of the config's joints in, the controller's own ports and
//!    [`ControlCycle::run`] (the config's control law: the paper's joint, or an arm's with its
//!    gravity model), `MotorCommand` + `ControllerState` out; *bare* — a `u64` array of the size of
//!    a sensor sample in, one of the size of a command out, default QoS, the sequence number copied;
//! 3. the initiator takes the reply and stamps t1: round trip = t1 − t0. A round without its reply
//!    within the window is counted as lost; a late reply to an earlier round is skipped and
//!    counted as stale; neither is recorded.
//!
//! Two ways of waking, for both sides:
//! - **event**: block in `poll(2)` on the iceoryx2 listener's descriptor (how the plant waits);
//! - **poll**: a bounded busy poll of `receive()` — the responder, like a controller that knows
//!   the plant's schedule, sleeps to just before the grid point and spins at most
//!   [`POLL_WINDOW_NS`]; the initiator spins at most the same window for the reply.
//!
//! Both processes take the stack's real-time settings: the initiator the plant's CPU and priority,
//! the responder the controller's; mlockall on both. Refusals are reported, not hidden.

use flexjoint_common::clock::{monotonic_ns, sleep_until_ns};
use flexjoint_common::config::Config;
use flexjoint_common::samples::{JointSensorSample, MotorCommand};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::timing::new_histogram;
use flexjoint_controller::cycle::ControlCycle;
use flexjoint_ipc::services::{self, Instance, IpcError};
use flexjoint_nodes::controller::ControllerIo;
use flexjoint_nodes::controller::Ports;
use flexjoint_rt::runner::{Clock, Grid, MonotonicClock, run_periodic};
use flexjoint_rt::session::{RtReport, RtSession};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::ops::ControlFlow;

/// Which ports and payloads carry the round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The stack's services, QoS, payload types and the controller's own ports and cycle.
    Stack,
    /// A minimal iceoryx2 ping-pong of the same payload sizes, default QoS.
    Bare,
}

impl Variant {
    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Stack => "stack",
            Variant::Bare => "bare",
        }
    }
}

/// How each side waits for the other's sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wake {
    /// Block in `poll(2)` on the iceoryx2 listener descriptor.
    Event,
    /// Bounded busy poll of `receive()`.
    Poll,
}

impl Wake {
    /// The name on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            Wake::Event => "event",
            Wake::Poll => "poll",
        }
    }
}

/// Longest busy poll per round [ns].
pub const POLL_WINDOW_NS: u64 = 500_000;
/// How early the polling responder wakes before the grid point [ns].
const POLL_LEAD_NS: u64 = 50_000;
/// Request sequence number of the connection handshake.
const HELLO: u64 = u64::MAX - 1;
/// Request sequence number that ends the responder.
const STOP: u64 = u64::MAX;
/// Give up on a silent peer after this long [ns].
const PEER_TIMEOUT_NS: u64 = 5_000_000_000;

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum IpcBenchError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The controller's own ports could not be opened (stack variant).
    #[error(transparent)]
    Controller(#[from] flexjoint_nodes::controller::ControllerError),
    /// A port or service of the bare iceoryx2 variant could not be created.
    #[error("iceoryx2 port error: {0}")]
    Port(String),
    /// The config's controller cannot be built (a check against its URDF failed).
    #[error(transparent)]
    Setup(Box<flexjoint_sim::SetupError>),
    /// The peer did not answer.
    #[error("the other process did not answer within {0} s")]
    PeerSilent(f64),
}

impl From<flexjoint_sim::SetupError> for IpcBenchError {
    fn from(e: flexjoint_sim::SetupError) -> Self {
        IpcBenchError::Setup(Box::new(e))
    }
}

fn port<E: std::fmt::Debug>(what: &'static str) -> impl Fn(E) -> IpcBenchError {
    move |e| IpcBenchError::Port(format!("{what}: {e:?}"))
}

/// One side's ports, whatever the variant: send one sample (and notify), take the newest one.
trait Side {
    /// Publish `seq` and notify the peer.
    fn send(&mut self, seq: u64);
    /// The sequence number the newest received sample carries (the request's own, or for a
    /// reply the request it answers), if any arrived.
    fn take(&mut self) -> Option<u64>;
    /// The listener's descriptor (readable when the peer notified).
    fn event_fd(&self) -> libc::c_int;
    /// Consume pending notifications.
    fn drain(&self);
}

// ---- stack variant ---------------------------------------------------------------------------

struct StackInitiator {
    /// Joints of the config: the samples carry them all.
    joints: u64,
    sensor_pub: Publisher<ipc::Service, JointSensorSample, ()>,
    command_sub: Subscriber<ipc::Service, MotorCommand, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    _services: (
        services::PubSub<JointSensorSample>,
        services::PubSub<MotorCommand>,
        services::EventService,
        services::EventService,
    ),
    _node: services::StackNode,
}

impl StackInitiator {
    /// The plant's side of the stack's topics, opened through the same functions as the plant.
    fn open(instance: &Instance, joints: usize) -> Result<Self, IpcBenchError> {
        let node = instance.create_node("ipc-initiator")?;
        let sensor = services::open_sensor(&node)?;
        let command = services::open_command(&node)?;
        let sensor_ev = services::open_sensor_event(&node)?;
        let command_ev = services::open_command_event(&node)?;
        Ok(Self {
            joints: joints as u64,
            sensor_pub: services::publisher(&sensor, "sensor publisher")?,
            command_sub: services::subscriber(&command, "command subscriber", Some(services::port_qos::LOOP_INPUT))?,
            notifier: services::notifier(&sensor_ev, "sensor notifier")?,
            listener: services::listener(&command_ev, "command listener")?,
            _services: (sensor, command, sensor_ev, command_ev),
            _node: node,
        })
    }
}

impl Side for StackInitiator {
    fn send(&mut self, seq: u64) {
        let sample = JointSensorSample {
            seq,
            stamp_ns: monotonic_ns(),
            sim_time_s: 0.0,
            joint_count: self.joints,
            ..Default::default()
        };
        if let Ok(s) = self.sensor_pub.loan_uninit() {
            let _ = s.write_payload(sample).send();
        }
        let _ = self.notifier.notify();
    }
    fn take(&mut self) -> Option<u64> {
        let mut newest = None;
        while let Ok(Some(c)) = self.command_sub.receive() {
            newest = Some(c.sensor_seq);
        }
        newest
    }
    fn event_fd(&self) -> libc::c_int {
        // SAFETY: the listener outlives every use of its descriptor (same struct).
        unsafe { self.listener.file_descriptor().native_handle() }
    }
    fn drain(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

struct StackResponder {
    ports: Ports,
    cycle: ControlCycle,
    last: Option<JointSensorSample>,
    /// The sensor event's listener: the controller opens none (its real-time loop runs on its
    /// timer, its lockstep wait polls), so the benchmark's event-driven variant adds one.
    listener: Listener<ipc::Service>,
    _events: (services::EventService, services::StackNode),
}

impl Side for StackResponder {
    fn send(&mut self, _seq: u64) {
        // The controller's own cycle and publication: command + state, then the notification.
        if let Some(s) = self.last {
            let (cmd, state) = self.cycle.run(&s, monotonic_ns());
            self.ports.publish(cmd, state);
        }
    }
    fn take(&mut self) -> Option<u64> {
        let mut newest = None;
        while let Ok(Some(s)) = self.ports.sensor_sub.receive() {
            newest = Some(*s);
        }
        if newest.is_some() {
            self.last = newest;
        }
        newest.map(|s| s.seq)
    }
    fn event_fd(&self) -> libc::c_int {
        // SAFETY: the listener outlives every use of its descriptor (same struct).
        unsafe { self.listener.file_descriptor().native_handle() }
    }
    fn drain(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

// ---- bare variant ----------------------------------------------------------------------------

/// A request of the size of a `JointSensorSample`, sequence number first.
type BareRequest = [u64; std::mem::size_of::<JointSensorSample>() / 8];
/// A reply of the size of a `MotorCommand`, the answered sequence number first.
type BareReply = [u64; std::mem::size_of::<MotorCommand>() / 8];

const BARE_REQUEST: &str = "flexjoint/bench/bare/request";
const BARE_REPLY: &str = "flexjoint/bench/bare/reply";
const BARE_REQUEST_EVENT: &str = "flexjoint/bench/bare/request/event";
const BARE_REPLY_EVENT: &str = "flexjoint/bench/bare/reply/event";

struct BareSide<In: std::fmt::Debug + ZeroCopySend + 'static, Out: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Publisher<ipc::Service, Out, ()>,
    subscriber: Subscriber<ipc::Service, In, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    _services: (services::PubSub<Out>, services::PubSub<In>, services::EventService, services::EventService),
    _node: Node<ipc::Service>,
}

fn bare_pubsub<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &'static str,
) -> Result<services::PubSub<T>, IpcBenchError> {
    let n = ServiceName::new(name).map_err(port(name))?;
    node.service_builder(&n).publish_subscribe::<T>().open_or_create().map_err(port(name))
}

fn bare_event(node: &Node<ipc::Service>, name: &'static str) -> Result<services::EventService, IpcBenchError> {
    let n = ServiceName::new(name).map_err(port(name))?;
    node.service_builder(&n).event().open_or_create().map_err(port(name))
}

impl<In, Out> BareSide<In, Out>
where
    In: std::fmt::Debug + ZeroCopySend + 'static,
    Out: std::fmt::Debug + ZeroCopySend + 'static,
{
    fn open(
        instance: &Instance,
        role: &str,
        out: [&'static str; 2],
        inp: [&'static str; 2],
    ) -> Result<Self, IpcBenchError> {
        // Only the instance's file prefix and root (isolation); everything else is iceoryx2's
        // default configuration and default QoS.
        let cfg = instance.iceoryx_config()?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(role).map_err(port("node name"))?)
            .config(&cfg)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(port("node"))?;
        let out_svc = bare_pubsub::<Out>(&node, out[0])?;
        let in_svc = bare_pubsub::<In>(&node, inp[0])?;
        let out_ev = bare_event(&node, out[1])?;
        let in_ev = bare_event(&node, inp[1])?;
        Ok(Self {
            publisher: out_svc.publisher_builder().create().map_err(port("publisher"))?,
            subscriber: in_svc.subscriber_builder().create().map_err(port("subscriber"))?,
            notifier: out_ev.notifier_builder().create().map_err(port("notifier"))?,
            listener: in_ev.listener_builder().create().map_err(port("listener"))?,
            _services: (out_svc, in_svc, out_ev, in_ev),
            _node: node,
        })
    }
}

trait SeqPayload: Copy {
    fn with_seq(seq: u64) -> Self;
    fn seq(&self) -> u64;
}
impl<const N: usize> SeqPayload for [u64; N] {
    fn with_seq(seq: u64) -> Self {
        let mut a = [0u64; N];
        a[0] = seq;
        a
    }
    fn seq(&self) -> u64 {
        self[0]
    }
}

impl<In, Out> Side for BareSide<In, Out>
where
    In: std::fmt::Debug + ZeroCopySend + SeqPayload + 'static,
    Out: std::fmt::Debug + ZeroCopySend + SeqPayload + 'static,
{
    fn send(&mut self, seq: u64) {
        if let Ok(s) = self.publisher.loan_uninit() {
            let _ = s.write_payload(Out::with_seq(seq)).send();
        }
        let _ = self.notifier.notify();
    }
    fn take(&mut self) -> Option<u64> {
        let mut newest = None;
        while let Ok(Some(s)) = self.subscriber.receive() {
            newest = Some(s.seq());
        }
        newest
    }
    fn event_fd(&self) -> libc::c_int {
        // SAFETY: the listener outlives every use of its descriptor (same struct).
        unsafe { self.listener.file_descriptor().native_handle() }
    }
    fn drain(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

// ---- the two loops ---------------------------------------------------------------------------

/// Wait until `side` has a sample (with sequence number `want`, if given; older ones — late
/// replies to earlier rounds — are skipped and counted in `stale`): block on its event
/// descriptor, or busy-poll; give up at `deadline_ns`. Allocation-free.
fn wait_for(side: &mut dyn Side, wake: Wake, deadline_ns: u64, want: Option<u64>, stale: &mut u64) -> Option<u64> {
    loop {
        match (side.take(), want) {
            (Some(seq), Some(w)) if seq != w => *stale += 1,
            (Some(seq), _) => return Some(seq),
            (None, _) => {}
        }
        let now = monotonic_ns();
        if now >= deadline_ns || termination_requested().is_some() {
            return None;
        }
        if wake == Wake::Event {
            let mut fd = libc::pollfd { fd: side.event_fd(), events: libc::POLLIN, revents: 0 };
            let ms = ((deadline_ns - now) / 1_000_000).clamp(1, 100) as libc::c_int;
            // SAFETY: one valid pollfd.
            unsafe { libc::poll(&mut fd, 1, ms) };
            side.drain();
        }
    }
}

/// What the initiator measured.
#[derive(Debug, Clone)]
pub struct IpcRun {
    /// Round-trip times [ns].
    pub round_trip: Histogram<u64>,
    /// Late replies to an earlier round's request, skipped while waiting for the current one.
    pub stale: u64,
    /// Measured rounds without a reply within the window (not recorded).
    pub lost: u64,
    /// Real-time settings of the initiator.
    pub rt: RtReport,
}

fn rt_settings(cfg: &Config, cpu: usize, priority: u8) -> RtSession {
    let mut s = RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us());
    s.enter_loop(cpu, Some(priority));
    s
}

/// Run the initiator: `rounds` measured round trips (after 100 unrecorded warm-up rounds) on the
/// config's period grid, against a responder of the same variant and wake mode started on
/// `instance`. Ends the responder when done.
pub fn run_initiator(
    cfg: &Config,
    instance: &Instance,
    variant: Variant,
    wake: Wake,
    rounds: u64,
) -> Result<IpcRun, IpcBenchError> {
    let rt = rt_settings(cfg, cfg.realtime.plant_cpu, cfg.realtime.plant_priority);
    let mut side: Box<dyn Side> = match variant {
        Variant::Stack => Box::new(StackInitiator::open(instance, cfg.joint_count())?),
        Variant::Bare => Box::new(BareSide::<BareReply, BareRequest>::open(
            instance,
            "ipc-initiator",
            [BARE_REQUEST, BARE_REQUEST_EVENT],
            [BARE_REPLY, BARE_REPLY_EVENT],
        )?),
    };
    // Handshake: until the responder answers (it may still be starting).
    let give_up = monotonic_ns() + PEER_TIMEOUT_NS;
    loop {
        side.send(HELLO);
        let mut ignored = 0;
        if wait_for(side.as_mut(), Wake::Poll, monotonic_ns() + 10_000_000, Some(HELLO), &mut ignored) == Some(HELLO) {
            break;
        }
        if monotonic_ns() > give_up || termination_requested().is_some() {
            return Err(IpcBenchError::PeerSilent(PEER_TIMEOUT_NS as f64 / 1e9));
        }
    }
    let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
    let mut hist = new_histogram();
    let (mut stale, mut lost) = (0u64, 0u64);
    let warmup = 100u64;
    let clock = MonotonicClock;
    let now = clock.now_ns();
    let mut grid = Grid::after((now / period_ns + 2) * period_ns, 0, period_ns, now);
    let mut k = 0u64;
    run_periodic(&mut grid, &clock, |tick, _| {
        if termination_requested().is_some() {
            return ControlFlow::Break(());
        }
        let t0 = tick.at_ns;
        side.send(k);
        let answer = wait_for(side.as_mut(), wake, t0 + POLL_WINDOW_NS.max(period_ns / 2), Some(k), &mut stale);
        let t1 = monotonic_ns();
        // Warm-up rounds (connections, caches) are neither recorded nor counted.
        match answer {
            Some(_) if k >= warmup => hist.saturating_record(t1 - t0),
            None if k >= warmup => lost += 1,
            _ => {}
        }
        k += 1;
        if k >= warmup + rounds { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    });
    side.send(STOP);
    Ok(IpcRun { round_trip: hist, stale, lost, rt: rt.report().clone() })
}

/// Run the responder until the initiator says stop (or falls silent for 5 s). Returns its
/// real-time settings report and the number of requests answered.
pub fn run_responder(
    cfg: &Config,
    instance: &Instance,
    variant: Variant,
    wake: Wake,
) -> Result<(RtReport, u64), IpcBenchError> {
    let mut rt = RtSession::start(cfg.realtime.lock_memory, cfg.realtime.cpu_latency_request_us());
    let mut side: Box<dyn Side> = match variant {
        Variant::Stack => {
            let (ports, _log) = Ports::open(instance)?;
            let cycle = flexjoint_sim::setup::control_cycle(cfg)?;
            let node = instance.create_node("ipc-responder-events")?;
            let sensor_ev = services::open_sensor_event(&node)?;
            let listener = services::listener(&sensor_ev, "sensor listener")?;
            Box::new(StackResponder { ports, cycle, last: None, listener, _events: (sensor_ev, node) })
        }
        Variant::Bare => Box::new(BareSide::<BareRequest, BareReply>::open(
            instance,
            "ipc-responder",
            [BARE_REPLY, BARE_REPLY_EVENT],
            [BARE_REQUEST, BARE_REQUEST_EVENT],
        )?),
    };
    rt.enter_loop(cfg.realtime.controller_cpu, Some(cfg.realtime.controller_priority));
    let period_ns = (cfg.timing.period_s * 1e9).round() as u64;
    let mut answered = 0u64;
    let mut last_heard = monotonic_ns();
    loop {
        let now = monotonic_ns();
        let seq = match wake {
            Wake::Event => wait_for(side.as_mut(), Wake::Event, now + 100_000_000, None, &mut 0),
            Wake::Poll => {
                // Sleep to just before the next grid point, then poll a bounded window. (The
                // handshake and stop requests come off the grid; they are caught by the next
                // window.)
                let grid = (now / period_ns + 1) * period_ns;
                sleep_until_ns(grid.saturating_sub(POLL_LEAD_NS).max(now));
                wait_for(side.as_mut(), Wake::Poll, grid + POLL_WINDOW_NS, None, &mut 0)
            }
        };
        match seq {
            Some(STOP) => return Ok((rt.report().clone(), answered)),
            Some(s) => {
                side.send(s);
                answered += 1;
                last_heard = monotonic_ns();
            }
            None => {
                if termination_requested().is_some() {
                    return Ok((rt.report().clone(), answered));
                }
                if monotonic_ns() - last_heard > PEER_TIMEOUT_NS {
                    return Err(IpcBenchError::PeerSilent(PEER_TIMEOUT_NS as f64 / 1e9));
                }
            }
        }
    }
}
