//! The `flexjoint bridge` process: every recorded topic of an instance, from iceoryx2 onto Zenoh,
//! so a logger, a Foxglove view and a tuning tool on another host see the run (docs/REMOTE.md).
//!
//! # Why it cannot slow the control loop
//! It is one more iceoryx2 subscriber, like the logger: every topic uses safe overflow, so a
//! bridge that falls behind loses its own oldest samples (counted as gaps downstream), and no
//! publisher ever waits for it. It runs at normal priority on `realtime.logger_cpu` (pinned before
//! Zenoh starts its threads, so they inherit that CPU). Between the iceoryx2 side and the network
//! sits a bounded queue (`zenoh.queue_messages`): the draining thread never waits for the network;
//! a full queue drops the new message and counts it (per channel, in the report and in `RunEnd`).
//! The network side publishes with Zenoh's blocking congestion control, so a connected remote
//! logger gets every message in order, or — if it stalls for longer than Zenoh's
//! `wait_before_close` (5 s) — its link is closed and the queue's drops are counted here.
//! A Zenoh session that cannot open ends the bridge with exit 1 and a loud message; launch then
//! warns and the run goes on without it.
//!
//! # What it publishes (keys: `flexjoint_remote::keys`)
//! - each message's bytes as the local MCAP holds them, encoded by the recorder's own
//!   [`MessageEncoder`] on the run's epoch (launch gives the logger and the bridge the same one), with
//!   sequence number and stamps in the attachment;
//! - `bridge/info`, a queryable: the run's description for a logger that joins at any time;
//! - `bridge/alive`, a liveliness token: a remote logger sees the bridge vanish;
//! - `bridge/param`, a queryable: parameter changes, forwarded to the controller's parameter
//!   request service — the service `flexjoint param` and the live view use, so the controller
//!   validates and applies them the same way;
//! - `bridge/end`, once, when it is stopped after the controller and the plant (their reports
//!   written): the metadata and attachments known only then, and the drops.

use crate::logger::{attachments, end_metadata, start_metadata, time_base, verdict_metadata};
use crate::topics::{TopicSink, TopicSubscribers};
use flexjoint_common::clock::{EpochMap, monotonic_ns};
use flexjoint_common::config::Config;
use flexjoint_common::params::ParamValue;
use flexjoint_common::report::{BridgeReport, BridgedTopic};
use flexjoint_common::samples::{LogEvent, ParameterReply, ParameterRequest, param_status};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::topics::{TOPICS, Topic};
use flexjoint_ipc::services::{self, IpcError, PubSub};
use flexjoint_logger::recorder::{Encoded, MessageEncoder, RecorderError, channel_schemas};
use flexjoint_logger::schema::Message;
use flexjoint_remote::keys::Keys;
use flexjoint_remote::wire::{self, ParamChange, ParamOutcome, RunAttachment, RunEnd, RunInfo, SampleMeta};
use flexjoint_remote::zenoh::bytes::Encoding;
use flexjoint_remote::zenoh::qos::CongestionControl;
use flexjoint_remote::zenoh::query::Query;
use flexjoint_remote::zenoh::sample::SourceInfo;
use flexjoint_remote::zenoh::{self, Wait};
use flexjoint_remote::{Endpoints, RemoteError};
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

/// How the bridge runs.
#[derive(Debug, Clone)]
pub struct BridgeOptions {
    /// Where to listen / what to connect to.
    pub endpoints: Endpoints,
    /// The stack runs in lockstep.
    pub lockstep: bool,
    /// The run directory: its reports and histograms go into the end of the run (none: only the
    /// metadata known at the start).
    pub dir: Option<PathBuf>,
    /// End 200 ms after the plant's SHUTDOWN sample (by hand; launch stops it with SIGTERM).
    pub exit_on_plant_shutdown: bool,
    /// The run's epoch (launch gives the logger the same one) [default: taken at start].
    pub epoch: Option<EpochMap>,
    /// Wait up to this long for a remote subscriber before subscribing to the stack (whose
    /// scenario clock waits for the bridge's subscription), so a remote logger started first gets
    /// the run from its first sample [s]; 0: do not wait.
    pub wait_remote_s: f64,
    /// Forward `bridge/param` queries to the controller (`--remote-tuning`); off by default, when
    /// every query is refused saying so: the robot's side decides whether it can be tuned remotely.
    pub remote_tuning: bool,
}

/// A failure of the bridge.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Zenoh refused.
    #[error(transparent)]
    Remote(#[from] RemoteError),
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] RecorderError),
}

/// How long the end of a run waits for the network side to publish what is queued (a stalled
/// remote side holds Zenoh's blocking publication; `launch` gives the bridge 10 s to end).
const DRAIN_BOUND: Duration = Duration::from_secs(3);

/// How long the end of a run waits for the end message and the session's close (both bounds
/// together stay inside the 10 s `launch` gives the bridge to end).
const FINISH_BOUND: Duration = Duration::from_secs(4);

/// One message on its way to the network.
struct Outgoing {
    topic: Topic,
    meta: SampleMeta,
    data: Vec<u8>,
}

/// The iceoryx2 side's sink: encode, and offer to the network queue without waiting.
struct Outbox {
    encoder: MessageEncoder,
    bridged: [bool; TOPICS],
    queue: SyncSender<Outgoing>,
    received: [u64; TOPICS],
    dropped: [u64; TOPICS],
}

impl Outbox {
    fn offer(queue: &SyncSender<Outgoing>, dropped: &mut [u64; TOPICS], m: &Encoded<'_>) {
        let out = Outgoing {
            topic: m.topic,
            meta: SampleMeta { sequence: m.sequence, publish_time: m.publish_time, publisher: m.publisher },
            data: m.data.to_vec(),
        };
        match queue.try_send(out) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => dropped[m.topic as usize] += 1,
        }
    }
}

impl TopicSink for Outbox {
    type Error = RecorderError;
    fn sample<T: Message>(&mut self, topic: Topic, publisher: u128, recv_ns: u64, s: &T) -> Result<(), RecorderError> {
        if !self.bridged[topic as usize] {
            return Ok(());
        }
        self.received[topic as usize] += 1;
        let m = self.encoder.sample(topic, publisher, recv_ns, s)?;
        Self::offer(&self.queue, &mut self.dropped, &m);
        Ok(())
    }
    fn log(&mut self, e: &LogEvent, recv_ns: u64) -> Result<(), RecorderError> {
        if !self.bridged[Topic::Log as usize] {
            return Ok(());
        }
        self.received[Topic::Log as usize] += 1;
        let m = self.encoder.log(e, recv_ns)?;
        Self::offer(&self.queue, &mut self.dropped, &m);
        Ok(())
    }
}

/// The network side: one Zenoh publisher per bridged topic, fed from the queue.
fn publish_from(
    queue: Receiver<Outgoing>,
    publishers: Vec<Option<zenoh::pubsub::Publisher<'static>>>,
    published: Arc<[AtomicU64; TOPICS]>,
) {
    let mut sn = [0u32; TOPICS];
    for o in queue {
        let Some(p) = &publishers[o.topic as usize] else { continue };
        // The source info names this session (and the publisher): a remote logger records only
        // what the bridge it took the run's description from sent.
        sn[o.topic as usize] = sn[o.topic as usize].wrapping_add(1);
        let source = SourceInfo::new(p.id(), sn[o.topic as usize]);
        if p.put(o.data).attachment(o.meta.to_bytes().to_vec()).source_info(source).wait().is_ok() {
            published[o.topic as usize].fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// The Zenoh encoding of a channel: what its bytes are, with the schema name.
fn encoding_of(topic: Topic, schema_name: &str) -> Encoding {
    let base = if topic == Topic::Log { Encoding::APPLICATION_PROTOBUF } else { Encoding::APPLICATION_CDR };
    base.with_schema(schema_name.to_owned())
}

/// A parameter change asked over Zenoh, waiting for the controller's reply.
struct PendingChange {
    query: Query,
    request_id: u64,
    asked_ns: u64,
}

/// Forwards `bridge/param` queries to the controller's parameter services.
struct ParamForwarder {
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    request_svc: PubSub<ParameterRequest>,
    requests: iceoryx2::port::publisher::Publisher<ipc::Service, ParameterRequest, ()>,
    replies: iceoryx2::port::subscriber::Subscriber<ipc::Service, ParameterReply, ()>,
    _reply_svc: PubSub<ParameterReply>,
    pending: Option<PendingChange>,
    next_id: u64,
    forwarded: u64,
    /// `--remote-tuning`: whether queries are forwarded at all.
    enabled: bool,
}

/// The answer to a parameter query when the robot's side has not enabled remote tuning.
pub const REMOTE_TUNING_OFF: &str = "parameter change refused: remote tuning is off on the robot (its `flexjoint launch` or `bridge` runs without --remote-tuning, docs/REMOTE.md); nothing changed";

impl ParamForwarder {
    fn reply(query: &Query, outcome: &ParamOutcome) {
        let _ = query.reply(query.key_expr().clone(), wire::to_json(outcome)).wait();
    }

    fn refuse(query: &Query, message: String) {
        Self::reply(query, &ParamOutcome { status: param_status::STATUS_REJECTED, applied_cycle: 0, message });
    }

    /// One pass: the controller's reply to the change in flight, then the next change asked.
    fn poll(&mut self) {
        while let Ok(Some(r)) = self.replies.receive() {
            if let Some(p) = self.pending.take_if(|p| p.request_id == r.request_id) {
                let outcome = ParamOutcome {
                    status: r.status,
                    applied_cycle: r.applied_cycle,
                    message: r.message_str().to_owned(),
                };
                Self::reply(&p.query, &outcome);
            }
        }
        if let Some(p) = self.pending.take_if(|p| monotonic_ns() > p.asked_ns + 2_000_000_000) {
            Self::refuse(&p.query, "no reply from the controller within 2 s".to_owned());
        }
        // One change in flight at a time: the next after its reply.
        if self.pending.is_some() {
            return;
        }
        let Ok(Some(query)) = self.queryable.try_recv() else { return };
        if !self.enabled {
            return Self::refuse(&query, REMOTE_TUNING_OFF.to_owned());
        }
        let change = match query.payload().map(|p| wire::from_json::<ParamChange>("parameter change", &p.to_bytes())) {
            Some(Ok(c)) => c,
            Some(Err(e)) => return Self::refuse(&query, e.to_string()),
            None => {
                return Self::refuse(
                    &query,
                    "a parameter change needs a payload {\"key\": ..., \"value\": ...}".into(),
                );
            }
        };
        let value = match &change.value {
            serde_json::Value::Number(n) => ParamValue::Number(n.as_f64().unwrap_or(f64::NAN)),
            serde_json::Value::String(s) => ParamValue::Text(s.clone()),
            other => {
                return Self::refuse(&query, format!("`{}`: {other} is neither a number nor text", change.key));
            }
        };
        self.next_id += 1;
        let request = ParameterRequest::new(self.next_id, &change.key, &value);
        let sent = services::subscriber_count(&self.request_svc) > 0
            && self.requests.loan_uninit().ok().is_some_and(|s| s.write_payload(request).send().is_ok());
        if sent {
            self.forwarded += 1;
            self.pending = Some(PendingChange { query, request_id: self.next_id, asked_ns: monotonic_ns() });
        } else {
            Self::refuse(
                &query,
                format!("parameter change of `{}` refused: no controller listens for parameter changes", change.key),
            );
        }
    }
}

/// Bridge until stopped; returns the report.
pub fn run(cfg: &Config, opts: &BridgeOptions) -> Result<BridgeReport, BridgeError> {
    // Pinned first (in there): Zenoh's and iceoryx2's threads inherit the non-real-time CPU.
    let (node, mut log) = crate::topics::open_recording_node::<BridgeError>(cfg, "bridge", opts.lockstep)?;
    let keys = Keys::of(&cfg.instance);
    let role = flexjoint_remote::security::Role::Bridge { keys: &keys, remote_tuning: opts.remote_tuning };
    let session = match flexjoint_remote::open(&cfg.zenoh, &opts.endpoints, role) {
        Ok(s) => s,
        Err(e) => {
            log.error(&format!("{e}: the run goes on without remote access"));
            return Err(e.into());
        }
    };
    let declare = |what: &'static str, key: &str, e: zenoh::Error| RemoteError::Declare {
        what,
        key: key.to_owned(),
        message: e.to_string(),
    };

    let bridged_list = cfg.zenoh.bridged_topics();
    let mut bridged = [false; TOPICS];
    let schemas = channel_schemas();
    let mut publishers: Vec<Option<zenoh::pubsub::Publisher<'static>>> = (0..TOPICS).map(|_| None).collect();
    for (topic, spec) in &schemas {
        if !bridged_list.contains(topic) {
            continue;
        }
        bridged[*topic as usize] = true;
        let key = keys.topic(*topic);
        let p = session
            .declare_publisher(key.clone())
            .encoding(encoding_of(*topic, &spec.schema_name))
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| declare("publisher", &key, e))?;
        publishers[*topic as usize] = Some(p);
    }
    let time = time_base(cfg, opts.lockstep, opts.epoch.unwrap_or_else(EpochMap::now));
    let info = RunInfo {
        wire_version: wire::WIRE_VERSION,
        flexjoint_version: env!("CARGO_PKG_VERSION").to_owned(),
        instance: cfg.instance.to_string(),
        lockstep: opts.lockstep,
        channels: schemas.iter().map(|(_, s)| s.clone()).collect(),
        bridged: bridged_list.iter().map(|t| t.channel().to_owned()).collect(),
        config_toml: cfg.to_toml_string(),
        metadata: start_metadata(cfg, &time),
        urdf: cfg.arm.as_ref().and_then(|a| {
            flexjoint_files::read_bounded_to_string(
                std::path::Path::new(&a.urdf),
                flexjoint_files::MAX_CONFIG_BYTES * 16,
            )
            .ok()
        }),
    };
    let info_bytes = Arc::new(wire::to_json(&info));
    let info_key = keys.info();
    let _info = session
        .declare_queryable(info_key.clone())
        .callback(move |q: Query| {
            let _ = q.reply(q.key_expr().clone(), info_bytes.as_slice()).encoding(Encoding::APPLICATION_JSON).wait();
        })
        .wait()
        .map_err(|e| declare("queryable", &info_key, e))?;
    let alive_key = keys.alive();
    let alive =
        session.liveliness().declare_token(alive_key.clone()).wait().map_err(|e| declare("token", &alive_key, e))?;
    let param_key = keys.param();
    let request_svc = services::open_parameter_requests(&node)?;
    let reply_svc = services::open_parameter_replies(&node)?;
    let mut params = ParamForwarder {
        queryable: session
            .declare_queryable(param_key.clone())
            .wait()
            .map_err(|e| declare("queryable", &param_key, e))?,
        requests: services::publisher(&request_svc, "bridge's parameter request publisher")?,
        replies: services::subscriber(&reply_svc, "bridge's parameter reply subscriber", None)?,
        request_svc,
        _reply_svc: reply_svc,
        pending: None,
        next_id: 0,
        forwarded: 0,
        enabled: opts.remote_tuning,
    };

    let (queue, from_queue) = sync_channel(cfg.zenoh.queue_messages);
    let published: Arc<[AtomicU64; TOPICS]> = Arc::new(std::array::from_fn(|_| AtomicU64::new(0)));
    // The publishing thread says when it is done (its end of `drained` drops with it).
    let (drained_tx, drained) = std::sync::mpsc::channel::<()>();
    let network = {
        let published = published.clone();
        std::thread::Builder::new()
            .name("zenoh-publish".into())
            .spawn(move || {
                let _done = drained_tx;
                publish_from(from_queue, publishers, published)
            })
            .expect("spawn the bridge's publishing thread")
    };
    // Watch the remote side on the sensor topic's publisher (every remote logger subscribes to all).
    let watch = session
        .declare_publisher(keys.topic(Topic::Sensor))
        .wait()
        .map_err(|e| declare("publisher", &keys.topic(Topic::Sensor), e))?;
    let remote_matches = || watch.matching_status().wait().is_ok_and(|m| m.matching());
    if opts.wait_remote_s > 0.0 {
        let until = monotonic_ns() + (opts.wait_remote_s * 1e9) as u64;
        while !remote_matches() && monotonic_ns() < until && termination_requested().is_none() {
            std::thread::sleep(Duration::from_millis(20));
        }
        if !remote_matches() {
            log.warn(&format!("no remote subscriber within {} s: the run starts without one", opts.wait_remote_s));
        }
    }
    let subs: TopicSubscribers = TopicSubscribers::open::<BridgeError>(&node)?;
    let mut out =
        Outbox { encoder: MessageEncoder::new(time), bridged, queue, received: [0; TOPICS], dropped: [0; TOPICS] };
    let start = monotonic_ns();
    log.info(&format!("bridging instance {:?} to Zenoh ({}) under {}", cfg.instance, opts.endpoints, keys.all()));

    let (mut remote, mut joined, mut left) = (false, 0u64, 0u64);
    let (mut last_check, mut warned_drops) = (0u64, 0u64);
    let mut shutdown_seen = None;
    let end = loop {
        let sig = termination_requested();
        subs.drain(&mut out, &mut shutdown_seen)?;
        params.poll();
        let now = monotonic_ns();
        if now > last_check + 100_000_000 {
            last_check = now;
            let matching = remote_matches();
            if matching != remote {
                remote = matching;
                if matching {
                    joined += 1;
                    log.info("a remote subscriber joined");
                } else {
                    left += 1;
                    log.warn("no remote subscriber any more (it left, or its link dropped): the run goes on");
                }
            }
            let dropped: u64 = out.dropped.iter().sum();
            if dropped > warned_drops {
                log.warn(&format!(
                    "queue to the network full: {} messages dropped so far (remote side slow or gone); the run goes on",
                    dropped
                ));
                warned_drops = dropped;
            }
        }
        if let Some(sig) = sig {
            break format!("signal {sig}");
        }
        if let (Some(t), true) = (shutdown_seen, opts.exit_on_plant_shutdown)
            && now > t + 200_000_000
        {
            break "plant shutdown".to_owned();
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    std::thread::sleep(Duration::from_millis(20));
    subs.drain(&mut out, &mut shutdown_seen)?;
    // Let the network side empty the queue, for at most DRAIN_BOUND: a remote side that stopped
    // reading (stalled, not gone) can hold Zenoh's blocking publication for as long as it keeps
    // its link open, and the bridge must end when the run does.
    let Outbox { received, dropped, queue, .. } = out;
    drop(queue);
    let stalled = matches!(drained.recv_timeout(DRAIN_BOUND), Err(std::sync::mpsc::RecvTimeoutError::Timeout));
    if stalled {
        log.warn(&format!(
            "the network side did not drain within {} s (the remote side stopped reading): not waiting for it; the run's end is not sent",
            DRAIN_BOUND.as_secs()
        ));
    } else {
        let _ = network.join();
    }

    let mut topics = BTreeMap::new();
    for t in bridged_list.iter().copied() {
        let i = t as usize;
        topics.insert(
            t.channel().to_owned(),
            BridgedTopic {
                received: received[i],
                published: published[i].load(Ordering::Relaxed),
                dropped: dropped[i],
            },
        );
    }
    let run_end = RunEnd {
        reason: end.clone(),
        // The verdict is judged here, where the URDF and the reports are; a remote logger adds
        // its own record's losses.
        metadata: opts
            .dir
            .as_deref()
            .map(|d| {
                let mut m = end_metadata(d);
                m.push(verdict_metadata(cfg, opts.lockstep, d, Vec::new(), flexjoint_sim::verdict::figures(cfg)));
                m
            })
            .unwrap_or_default(),
        attachments: opts
            .dir
            .as_deref()
            .map(attachments)
            .unwrap_or_default()
            .into_iter()
            .map(|(name, media_type, data)| RunAttachment { name, media_type, data })
            .collect(),
        dropped: topics.iter().map(|(k, v)| (k.clone(), v.dropped)).collect(),
    };
    // The end of the run, then the session's close, on a thread of their own, waited for at most
    // FINISH_BOUND: closing a link whose peer stopped reading lingers in close(2) for up to
    // Zenoh's 10 s TCP linger, and the bridge must end when the run does.
    let (finished_tx, finished) = std::sync::mpsc::channel::<bool>();
    let end_key = keys.end();
    let finisher = std::thread::Builder::new().name("zenoh-finish".into()).spawn(move || {
        let sent = !stalled
            && session
                .put(end_key, wire::to_json(&run_end))
                .source_info(SourceInfo::new(session.id(), 0))
                .encoding(Encoding::APPLICATION_JSON)
                .congestion_control(CongestionControl::Block)
                .wait()
                .is_ok();
        // Pub/sub has no acknowledgement: give the last messages time to leave before the session
        // closes (loopback or a LAN delivers in milliseconds).
        std::thread::sleep(Duration::from_millis(300));
        drop(alive);
        let _ = session.close().wait();
        let _ = finished_tx.send(sent);
    });
    let end_sent = match finisher.map(|_| finished.recv_timeout(FINISH_BOUND)) {
        Ok(Ok(sent)) => sent,
        _ => {
            log.warn(&format!(
                "the network side did not close within {} s (a remote side that stopped reading): not waiting for it",
                FINISH_BOUND.as_secs()
            ));
            false
        }
    };
    let report = BridgeReport {
        endpoints: opts.endpoints.to_string(),
        topics,
        remote_joined: joined,
        remote_left: left,
        param_requests: params.forwarded,
        end_sent,
        cpu_s: process_cpu_s(),
        duration_s: (monotonic_ns() - start) as f64 / 1e9,
        end,
    };
    let dropped = report.dropped();
    if dropped > 0 {
        log.warn(&format!("{dropped} messages dropped for the network in all (the local record is unaffected)"));
    }
    log.info(&format!("bridge ended ({})", report.end));
    Ok(report)
}

/// User + system CPU time of this process so far, all threads [s].
fn process_cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct we own.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return f64::NAN;
    }
    let s = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 / 1e6;
    s(u.ru_utime) + s(u.ru_stime)
}
