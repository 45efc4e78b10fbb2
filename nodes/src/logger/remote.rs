//! The remote logger (`flexjoint logger --zenoh-connect ENDPOINT --instance NAME`): a run recorded
//! on another host, from the Zenoh bridge, never touching iceoryx2 (docs/REMOTE.md).
//!
//! The file equals the local one in content: the bridge sends each message's bytes as the local
//! recorder encodes them, with the sequence number and header stamp, and the run's description
//! (`bridge/info`: channels and schemas, config, the stack's host and time base) and end
//! (`bridge/end`: the real-time settings, histograms and reports). Only `log_time` is this host's:
//! when this logger received the message (in lockstep: the header stamp, as locally).
//!
//! - Started before the stack, it asks for the run's description until the bridge answers
//!   (bounded by `--connect-timeout`); started after, it records from where it joined (the samples
//!   before are reported as not in the file, like any late logger's).
//! - It ends by itself when the run's end arrives, finishes its file on SIGINT/SIGTERM, and, when
//!   the bridge vanishes (its liveliness token is gone) and does not come back within
//!   `--connect-timeout`, finishes the file and says so (exit 1).
//! - It records only what the bridge it took the run's description from sent: a message under
//!   the run's keys whose Zenoh source info names another Zenoh session (a stray or forged
//!   publisher; the bridge itself refuses puts from the network, `flexjoint_remote::security`) is
//!   counted, warned about and never written; an end of run from anyone else does not end it.
//! - With `--live` it serves the Foxglove view on this host; parameter changes made there go to
//!   the bridge's `bridge/param` queryable and on to the controller, which validates them as always.

use super::{LoggerError, RecordEnd, RunMetadata, finish_record};
use flexjoint_common::clock::{EpochMap, monotonic_ns};
use flexjoint_common::config::Config;
use flexjoint_common::report::LoggerReport;
use flexjoint_common::samples::{
    ControllerState, ParameterReply, ParameterRequest, ParameterState, PlantTruth, param_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::topics::Topic;
use flexjoint_live::params::Values;
use flexjoint_live::{Feeder, LiveOptions, LiveServer};
use flexjoint_logger::recorder::{Encoded, MCAP_FILE, McapRecorder, TimeBase, channel_schemas};
use flexjoint_logger::schema::decode_cdr;
use flexjoint_remote::keys::{Key, Keys};
use flexjoint_remote::wire::{self, ParamChange, ParamOutcome, RunEnd, RunInfo, SampleMeta};
use flexjoint_remote::zenoh::handlers::{FifoChannel, FifoChannelHandler};
use flexjoint_remote::zenoh::query::Reply;
use flexjoint_remote::zenoh::sample::SampleKind;
use flexjoint_remote::zenoh::session::ZenohId;
use flexjoint_remote::zenoh::{self, Wait};
use flexjoint_remote::{Endpoints, RemoteError};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

/// How the remote logger runs.
#[derive(Debug, Clone)]
pub struct RemoteOptions {
    /// Where the bridge (or a router) is.
    pub endpoints: Endpoints,
    /// The run directory (created); the file is `<dir>/flexjoint.mcap`.
    pub dir: PathBuf,
    /// How long to wait for the bridge at start, and for a vanished bridge to come back [s].
    pub connect_timeout_s: f64,
    /// Serve the live view (Foxglove WebSocket protocol) on this address.
    pub live: Option<SocketAddr>,
    /// Let the live view's clients change parameters (through the bridge, which must allow it
    /// too: `launch --remote-tuning` on the robot).
    pub live_tuning: bool,
}

/// How a remote recording ended.
#[derive(Debug, Clone, PartialEq)]
pub enum RemoteEnd {
    /// The run's end arrived: the file is complete.
    RunEnded,
    /// A signal: the file holds what arrived until then.
    Signal(i32),
    /// The bridge vanished and did not come back.
    BridgeLost,
}

/// A remote recording (what it refused: `report.remote`).
#[derive(Debug, Clone)]
pub struct RemoteRun {
    /// The report (the same as a local logger's).
    pub report: LoggerReport,
    /// How it ended.
    pub end: RemoteEnd,
}

/// Messages a remote logger holds between its drains before Zenoh's reception waits (and, through
/// TCP, the bridge's queue fills): several seconds of every 1 kHz topic.
const RECEIVE_QUEUE: usize = 32_768;

/// Ask for the run's description until the bridge answers (or the deadline passes): the
/// description and the Zenoh id of the session that answered (the bridge).
fn wait_for_run(
    session: &zenoh::Session,
    keys: &Keys,
    opts: &RemoteOptions,
) -> Result<(RunInfo, ZenohId), LoggerError> {
    let deadline = monotonic_ns() + (opts.connect_timeout_s * 1e9) as u64;
    loop {
        let replies = session
            .get(keys.info())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| RemoteError::Declare { what: "query", key: keys.info(), message: e.to_string() })?;
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                let info: RunInfo = wire::from_json("run description", &sample.payload().to_bytes())
                    .map_err(|e| LoggerError::Incompatible(e.to_string()))?;
                let Some(bridge) = reply.replier_id() else {
                    return Err(LoggerError::Incompatible(
                        "the run's description came without the Zenoh id of the session that sent it".to_owned(),
                    ));
                };
                return Ok((info, bridge.zid()));
            }
        }
        if termination_requested().is_some() {
            return Err(LoggerError::NoBridge("interrupted while waiting for the bridge".to_owned()));
        }
        if monotonic_ns() > deadline {
            return Err(LoggerError::NoBridge(format!(
                "no flexjoint bridge of instance {:?} answered on {} within {} s ({}): {}",
                keys.info(),
                opts.endpoints,
                opts.connect_timeout_s,
                "--connect-timeout",
                why_no_bridge(session, &opts.endpoints)
            )));
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Why no bridge answered, as far as this side can tell: no Zenoh session is open to anyone,
/// though an endpoint accepts TCP (Zenoh refused the session: authentication), or nothing
/// answers at all.
fn why_no_bridge(session: &zenoh::Session, at: &Endpoints) -> String {
    if session.info().peers_zid().wait().next().is_some() || session.info().routers_zid().wait().next().is_some() {
        return "a Zenoh session is open, but no bridge of this instance answers on it: is the stack running with --zenoh-listen or --zenoh-connect, under this --instance?".to_owned();
    }
    let tcp_answers = at.connect.iter().filter_map(|e| e.strip_prefix("tcp/")).any(|addr| {
        use std::net::ToSocketAddrs as _;
        addr.to_socket_addrs()
            .into_iter()
            .flatten()
            .any(|a| std::net::TcpStream::connect_timeout(&a, Duration::from_millis(500)).is_ok())
    });
    if tcp_answers {
        "the endpoint accepts TCP but Zenoh opened no session with it: it refused this logger's credentials (zenoh.user and zenoh.password_file of this config: missing, or not in the bridge's zenoh.users_file), or it is not a Zenoh endpoint".to_owned()
    } else {
        "nothing accepts a connection there: is the stack running with --zenoh-listen, and the endpoint reachable?"
            .to_owned()
    }
}

/// A bridge of another version or with other schemas would make a file that is not the stack's.
fn check_compatible(info: &RunInfo) -> Result<(), LoggerError> {
    if info.wire_version != wire::WIRE_VERSION {
        return Err(LoggerError::Incompatible(format!(
            "the bridge speaks wire version {} (flexjoint {}), this logger {} (flexjoint {})",
            info.wire_version,
            info.flexjoint_version,
            wire::WIRE_VERSION,
            env!("CARGO_PKG_VERSION")
        )));
    }
    let ours: Vec<_> = channel_schemas().into_iter().map(|(_, s)| s).collect();
    if info.channels != ours {
        return Err(LoggerError::Incompatible(format!(
            "the bridge's channel schemas differ from this logger's (bridge: flexjoint {}, here: {}): record with the same flexjoint version",
            info.flexjoint_version,
            env!("CARGO_PKG_VERSION")
        )));
    }
    Ok(())
}

/// The live view on this host, its tuning sent to the bridge.
struct RemoteLive {
    server: LiveServer,
    feeder: Feeder,
    index: super::live::ServedIndex,
    in_flight: Option<(ParameterRequest, FifoChannelHandler<Reply>, u64)>,
}

impl RemoteLive {
    fn start(addr: SocketAddr, stack: &Config, live_tuning: bool) -> Result<Self, LoggerError> {
        let (specs, index) = super::live::served_channels(stack);
        let opts = LiveOptions { tuning: live_tuning, ..LiveOptions::at(addr) };
        let (server, feeder) = LiveServer::start(&opts, &specs, Values::from_config(stack))?;
        Ok(Self { server, feeder, index, in_flight: None })
    }

    fn poll(&mut self, session: &zenoh::Session, keys: &Keys) {
        if let Some((request, replies, asked)) = &self.in_flight {
            let outcome = match replies.try_recv() {
                Ok(Some(reply)) => Some(match reply.result() {
                    Ok(s) => wire::from_json::<ParamOutcome>("parameter outcome", &s.payload().to_bytes())
                        .unwrap_or_else(|e| refused(e.to_string())),
                    Err(e) => refused(format!("the bridge answered with an error: {:?}", e.payload().to_bytes())),
                }),
                Ok(None) if monotonic_ns() < asked + 5_000_000_000 => None,
                _ => Some(refused(
                    "no answer from the bridge within 5 s: the bridge's Zenoh access control drops changes from users that are not its zenoh.tuning_users (is this logger's zenoh.user one of them?), or the bridge is gone".to_owned(),
                )),
            };
            if let Some(o) = outcome {
                let reply = ParameterReply::new(request.request_id, o.status, o.applied_cycle, &o.message);
                self.server.on_parameter_reply(&reply);
                self.in_flight = None;
            }
        }
        if self.in_flight.is_some() {
            return;
        }
        if let Some(request) = self.server.next_request(monotonic_ns()) {
            let value = match request.value() {
                flexjoint_common::params::ParamValue::Number(v) => serde_json::json!(v),
                flexjoint_common::params::ParamValue::Text(t) => serde_json::json!(t),
            };
            let change = ParamChange { key: request.key_str().to_owned(), value };
            match session
                .get(keys.param())
                .payload(wire::to_json(&change))
                .timeout(Duration::from_secs(5))
                .with(FifoChannel::new(4))
                .wait()
            {
                Ok(replies) => self.in_flight = Some((request, replies, monotonic_ns())),
                Err(e) => {
                    let r = ParameterReply::new(
                        request.request_id,
                        param_status::STATUS_REJECTED,
                        0,
                        &format!("cannot ask the bridge: {e}"),
                    );
                    self.server.on_parameter_reply(&r);
                }
            }
        }
    }
}

fn refused(message: String) -> ParamOutcome {
    ParamOutcome { status: param_status::STATUS_REJECTED, applied_cycle: 0, message }
}

/// Record the remote run until it ends; see the module docs.
pub fn run_remote(cfg: &Config, opts: &RemoteOptions) -> Result<RemoteRun, LoggerError> {
    // Never `eprintln!`: it panics when stderr is gone, and the file must still be finished.
    let say = |t: &str| {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), "logger: {t}");
    };
    let keys = Keys::of(&cfg.instance);
    let session = flexjoint_remote::open(&cfg.zenoh, &opts.endpoints, flexjoint_remote::security::Role::Client)?;
    let declare =
        |what: &'static str, key: String, e: zenoh::Error| RemoteError::Declare { what, key, message: e.to_string() };
    // Subscribed before asking for the run's description: nothing published in between is missed.
    let samples = session
        .declare_subscriber(keys.all())
        .with(FifoChannel::new(RECEIVE_QUEUE))
        .wait()
        .map_err(|e| declare("subscriber", keys.all(), e))?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.alive())
        .history(true)
        .wait()
        .map_err(|e| declare("liveliness subscriber", keys.alive(), e))?;
    say(&format!("waiting for the bridge of instance {:?} ({})", cfg.instance.to_string(), opts.endpoints));
    let (info, bridge) = wait_for_run(&session, &keys, opts)?;
    let stack = Config::from_toml_str(&info.config_toml, "the stack's config (from the bridge)")
        .map_err(|e| LoggerError::Incompatible(e.to_string()))?;
    check_compatible(&info)?;

    std::fs::create_dir_all(&opts.dir)
        .map_err(|source| LoggerError::Dir { path: opts.dir.display().to_string(), source })?;
    let path = opts.dir.join(MCAP_FILE);
    // This host's clock for log_time; the stamps are the stack's, as the bridge sent them.
    let epoch = EpochMap::now();
    let mut rec = McapRecorder::create(&path, &cfg.logger, TimeBase::RealTime(epoch))?;
    // The arm's 3D view, from the URDF the robot loaded (its bridge sends it; `arm.urdf` names a
    // file on the robot). Without one: recorded without the view, said once.
    let scene = match &info.urdf {
        Some(xml) => flexjoint_logger::scene::ArmScene::with_urdf(&stack, xml),
        None => flexjoint_logger::scene::ArmScene::new(&stack),
    };
    match scene {
        Ok(Some(scene)) => rec.add_scene(scene)?,
        Ok(None) => {}
        Err(e) => say(&format!("WARNING: {e}: the file has no 3D view")),
    }
    let mut live = opts.live.map(|addr| RemoteLive::start(addr, &stack, opts.live_tuning)).transpose()?;
    if let Some(l) = &live {
        super::live::mirror_into(&l.feeder, l.index, &mut rec);
        say(&format!("live view on ws://{} (Foxglove: Open connection -> Foxglove WebSocket)", l.server.addr()));
    }
    say(&format!("recording instance {:?} from the bridge to {}", info.instance, path.display()));
    if info.bridged.len() < info.channels.len() {
        say(&format!("the bridge publishes only {} (zenoh.topics of the stack's config)", info.bridged.join(", ")));
    }
    let start = monotonic_ns();
    let (mut present, mut lost_since) = (true, None::<u64>);
    let (mut malformed, mut foreign) = (0u64, 0u64);
    let mut run_end: Option<RunEnd> = None;
    let end = 'run: loop {
        let sig = termination_requested();
        // Woken by the first message (or after 2 ms), then everything queued: a sample is written
        // when it arrives, not at the next tick of a polling period.
        let first = samples.recv_timeout(Duration::from_millis(2)).ok().flatten();
        for s in first.into_iter().chain(std::iter::from_fn(|| samples.try_recv().ok().flatten())) {
            let key = keys.classify(s.key_expr().as_str());
            if key != Key::Other && s.source_info().map(|i| i.source_id().zid()) != Some(bridge) {
                foreign += 1;
                if foreign.is_power_of_two() {
                    say(&format!(
                        "WARNING: {foreign} message(s) under the run's keys (latest: {}) not from the run's bridge (Zenoh session {bridge}) but from {}: refused, not recorded",
                        s.key_expr(),
                        s.source_info().map_or("an unnamed source".to_owned(), |i| format!(
                            "Zenoh session {}",
                            i.source_id().zid()
                        ))
                    ));
                }
                continue;
            }
            match key {
                Key::Topic(topic) => {
                    let Some(meta) = s.attachment().and_then(|a| SampleMeta::from_bytes(&a.to_bytes()).ok()) else {
                        malformed += 1;
                        continue;
                    };
                    let data = s.payload().to_bytes();
                    let log_time = if info.lockstep { meta.publish_time } else { epoch.to_unix_ns(monotonic_ns()) };
                    let m = Encoded {
                        topic,
                        sequence: meta.sequence,
                        publisher: meta.publisher,
                        publish_time: meta.publish_time,
                        log_time,
                        data: &data,
                    };
                    rec.write(&m)?;
                    // The arm's 3D view, derived here from what arrived (as the local logger does).
                    match topic {
                        Topic::PlantTruth => {
                            if let Ok((_, t)) = decode_cdr::<PlantTruth>(&data) {
                                rec.plant_truth_at(&t, meta.publish_time, log_time)?;
                            }
                        }
                        Topic::ControllerState => {
                            if let Ok((_, c)) = decode_cdr::<ControllerState>(&data) {
                                rec.controller_state(&c);
                            }
                        }
                        _ => {}
                    }
                    if let (Topic::Parameters, Some(l)) = (topic, live.as_mut())
                        && let Ok((_, state)) = decode_cdr::<ParameterState>(&data)
                    {
                        l.server.on_parameter_state(&state);
                    }
                }
                Key::End => match wire::from_json::<RunEnd>("end of run", &s.payload().to_bytes()) {
                    Ok(e) => {
                        run_end = Some(e);
                        break 'run RemoteEnd::RunEnded;
                    }
                    Err(e) => {
                        say(&format!("WARNING: {e}"));
                        malformed += 1;
                    }
                },
                Key::Other => {}
            }
        }
        while let Ok(Some(token)) = alive.try_recv() {
            match token.kind() {
                SampleKind::Put => {
                    if !present {
                        say("the bridge is back: recording goes on");
                    }
                    (present, lost_since) = (true, None);
                }
                SampleKind::Delete => {
                    say(&format!(
                        "WARNING: the bridge is gone (stack stopped, crashed, or the link dropped); waiting {} s for it",
                        opts.connect_timeout_s
                    ));
                    (present, lost_since) = (false, Some(monotonic_ns()));
                }
            }
        }
        if let Some(l) = live.as_mut() {
            l.poll(&session, &keys);
        }
        if let Some(sig) = sig {
            break RemoteEnd::Signal(sig);
        }
        if let Some(t) = lost_since
            && monotonic_ns() > t + (opts.connect_timeout_s * 1e9) as u64
        {
            break RemoteEnd::BridgeLost;
        }
    };
    let stop = monotonic_ns();
    let (end_metadata, attachments, reason) = match &run_end {
        Some(e) => (
            e.metadata.clone(),
            e.attachments.iter().map(|a| (a.name.clone(), a.media_type.clone(), a.data.clone())).collect(),
            format!("run ended (bridge: {})", e.reason),
        ),
        None => (
            vec![(
                "rt_settings".to_owned(),
                std::collections::BTreeMap::from([(
                    "unknown".to_owned(),
                    "the run's end did not reach this logger".to_owned(),
                )]),
            )],
            Vec::new(),
            match &end {
                RemoteEnd::Signal(s) => format!("signal {s}"),
                _ => "bridge lost".to_owned(),
            },
        ),
    };
    if let Some(e) = &run_end {
        let dropped: u64 = e.dropped.values().sum();
        if dropped > 0 {
            say(&format!("WARNING: the bridge dropped {dropped} messages for the network ({:?})", e.dropped));
        }
    }
    let mut end_metadata = end_metadata;
    crate::logger::amend_verdict(&mut end_metadata, &crate::logger::record_losses(&rec));
    let metadata = RunMetadata { start: info.metadata.clone(), end: end_metadata };
    let run = RecordEnd { start_ns: start, stop_ns: stop, metadata, attachments, reason };
    let mut report = finish_record(rec, &path, run, |t| say(&format!("WARNING: {t}")))?;
    report.remote = Some(flexjoint_common::report::RemoteReceipt { malformed, foreign });
    report.logged.live = live.map(|l| {
        drop(l.feeder);
        l.server.stop()
    });
    drop(samples);
    drop(alive);
    let _ = session.close().wait();
    say(&format!("finished {} ({} bytes, {:.1} s)", report.path, report.logged.file_bytes, report.duration_s));
    Ok(RemoteRun { report, end })
}
