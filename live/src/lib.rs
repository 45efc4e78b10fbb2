//! The live view of a running flexjoint stack: a Foxglove WebSocket server (the official
//! `foxglove` SDK) that serves every topic the logger records — same channel names, schemas and
//! CDR bytes as the MCAP file, stamped with the same log time — and the controller's tunable
//! parameters (get, set, subscribe) by config key.
//!
//! ```text
//!  logger thread ── offer() ──► bounded queue ──► feed thread ──► SDK (tokio) ──► clients
//!   (file first)    never blocks,  drops counted                    per-client backlog,
//!                                                                   oldest dropped
//! ```
//!
//! Why this shape:
//! - It is the only crate that links the SDK (tokio, tungstenite, prost): the control, plant and
//!   simulation crates never see it, and only the logger process — normal priority, on the
//!   logger's CPU, never a real-time thread — runs it.
//! - The logger writes a message to its file, then [`Feeder::offer`]s a copy: a `try_send` into a
//!   bounded queue, so a slow, stalled or vanished client can never slow the file. A full queue
//!   drops the message and counts it ([`LiveStats::dropped`]). A separate feed thread hands the
//!   queue to the SDK (whose `log` can take milliseconds on a loaded machine), which keeps one
//!   more bounded backlog per client and drops that client's oldest messages when it falls
//!   behind (the SDK does not count those).
//! - Nothing is copied while no client subscribes to a channel.
//! - Live tuning ([`params`]) is a bridge to the controller's parameter services: validation and
//!   application happen in the controller, exactly as for `flexjoint param`.
//!
//! The `/log` channel is the SDK's own `foxglove.Log` (encoded by `flexjoint_logger::foxglove_log`,
//! the file's bytes, served like every other channel).
#![warn(missing_docs)]

pub mod params;
pub mod peers;

use foxglove::websocket::{Capability, ServerListener};
use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer, WebSocketServerHandle};
use params::{ParamBridge, Values};
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

/// Messages the logger may queue for the feed thread: one second of the four 1 kHz topics.
pub const DEFAULT_QUEUE_MESSAGES: usize = 4096;
/// Messages the SDK buffers per client before it drops that client's oldest (0.5 s of 4 kHz).
pub const DEFAULT_CLIENT_BACKLOG_MESSAGES: usize = 2048;
/// Connections the live view keeps at once: the newest beyond are closed within milliseconds
/// of their handshake (each costs the SDK about 150 KB while it lasts; issue #25 item 10).
/// Sixteen Foxglove windows on one run is more than anyone watches.
pub const DEFAULT_MAX_CLIENTS: usize = 16;
/// How often the connections are counted against the limit when none is new.
pub const GATE_PERIOD: Duration = Duration::from_millis(200);

/// A failure of the live view.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The server could not start (the address is in use, not local, ...).
    #[error("live view: cannot serve on {addr}: {detail}")]
    Start {
        /// The address asked for.
        addr: SocketAddr,
        /// What the SDK said.
        detail: String,
    },
    /// A channel could not be declared.
    #[error("live view: channel {topic}: {detail}")]
    Channel {
        /// The topic.
        topic: String,
        /// What the SDK said.
        detail: String,
    },
    /// The feed thread could not be started.
    #[error("live view: cannot start its feed thread: {0}")]
    Thread(std::io::Error),
}

pub use flexjoint_common::msg::ChannelSpec;

/// How the server runs.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Where to listen (127.0.0.1:8765 is the Foxglove app's default; port 0 picks a free one).
    pub addr: SocketAddr,
    /// Bound of the logger → feed-thread queue [messages].
    pub queue_messages: usize,
    /// The SDK's per-client backlog [messages].
    pub client_backlog_messages: usize,
    /// Server name shown by Foxglove.
    pub name: String,
    /// Accept parameter changes from clients (off by default: a WebSocket on 127.0.0.1 is open to
    /// every local user, and the protocol carries no identity; see the module docs of `params`).
    pub tuning: bool,
    /// Connections kept at once; the newest beyond are closed ([`peers::shut_down_beyond`]).
    pub max_clients: usize,
}

impl LiveOptions {
    /// Defaults for `addr`.
    pub fn at(addr: SocketAddr) -> Self {
        Self {
            addr,
            queue_messages: DEFAULT_QUEUE_MESSAGES,
            client_backlog_messages: DEFAULT_CLIENT_BACKLOG_MESSAGES,
            name: "flexjoint".to_owned(),
            tuning: false,
            max_clients: DEFAULT_MAX_CLIENTS,
        }
    }
}

pub use flexjoint_common::report::LiveStats;

struct Counters {
    stopping: AtomicBool,
    sent: AtomicU64,
    dropped: AtomicU64,
    connections: AtomicU64,
    disconnections: AtomicU64,
    closed: AtomicU64,
}

/// Counts connections and wakes the gate thread (the SDK's listener).
struct Listener(Arc<Counters>, SyncSender<()>);

impl ServerListener for Listener {
    fn on_client_connect(&self) {
        self.0.connections.fetch_add(1, Ordering::Relaxed);
        // One pending wake-up is enough: the gate counts every connection when it runs.
        let _ = self.1.try_send(());
    }

    fn on_client_disconnect(&self) {
        self.0.disconnections.fetch_add(1, Ordering::Relaxed);
        // The client's buffers are free now: the gate hands them back to the system.
        let _ = self.1.try_send(());
    }
}

type Queued = (usize, u64, Vec<u8>);

/// Hand the heap's free pages back to the system, after clients left.
///
/// Why: each connection costs the SDK about 150 KB, most of it tungstenite's 128 KiB read buffer
/// allocated at the handshake, before any hook of ours can refuse the connection. glibc keeps
/// what the SDK's threads free in their arenas, so without this a flood of 1000 connections,
/// each cut within milliseconds, left the logger 150 MB larger for the rest of the run (measured
/// on the release binary; docs/LOGGING.md). `malloc_trim(0)` releases the free pages of every
/// arena; it runs on the gate thread, never on the logger's write path, and only after a
/// disconnection.
fn return_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only releases memory the allocator holds free; no pointer is touched.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// Hands messages to the live view without ever blocking (see the crate docs). Cheap to clone.
#[derive(Clone)]
pub struct Feeder {
    channels: Arc<Vec<Arc<RawChannel>>>,
    tx: SyncSender<Queued>,
    counters: Arc<Counters>,
}

impl std::fmt::Debug for Feeder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Feeder").field("channels", &self.channels.len()).finish()
    }
}

impl Feeder {
    /// Offer one message of channel `index` (in [`LiveServer::start`]'s order), logged at
    /// `log_time_ns` [Unix ns]. Copied only if a client subscribes to the channel; dropped and
    /// counted if the queue is full. Never blocks.
    pub fn offer(&self, index: usize, log_time_ns: u64, data: &[u8]) {
        let Some(ch) = self.channels.get(index) else { return };
        if !ch.has_sinks() {
            return;
        }
        match self.tx.try_send((index, log_time_ns, data.to_vec())) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The running live view.
pub struct LiveServer {
    /// The SDK context the channels and the server belong to (it must outlive both).
    _context: Arc<Context>,
    server: Option<WebSocketServerHandle>,
    addr: SocketAddr,
    feeder: Option<Feeder>,
    feed: Option<JoinHandle<()>>,
    gate: Option<JoinHandle<()>>,
    max_clients: usize,
    counters: Arc<Counters>,
    bridge: ParamBridge,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer").field("addr", &self.addr).finish()
    }
}

/// The feed thread: the queue to the SDK, until told to stop (then what is queued still goes).
fn feed(channels: Arc<Vec<Arc<RawChannel>>>, rx: Receiver<Queued>, counters: Arc<Counters>) {
    let send = |(index, log_time, data): Queued| {
        channels[index].log_with_meta(&data, PartialMetadata { log_time: Some(log_time) });
        counters.sent.fetch_add(1, Ordering::Relaxed);
    };
    while !counters.stopping.load(Ordering::Relaxed) {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(m) => send(m),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => return,
        }
    }
    while let Ok(m) = rx.try_recv() {
        send(m);
    }
}

impl LiveServer {
    /// Start serving `channels` and the tunable parameters (starting from `initial`, the run's
    /// config). Returns the server and the [`Feeder`] for the logger's writes.
    pub fn start(opts: &LiveOptions, channels: &[ChannelSpec], initial: Values) -> Result<(Self, Feeder), LiveError> {
        let ctx = Context::new();
        let mut raw = Vec::with_capacity(channels.len());
        for c in channels {
            let schema = Schema::new(c.schema_name.clone(), c.schema_encoding.clone(), c.schema_data.clone());
            let ch = ChannelBuilder::new(c.topic.clone())
                .context(&ctx)
                .schema(schema)
                .message_encoding(c.message_encoding.clone())
                .build_raw()
                .map_err(|e| LiveError::Channel { topic: c.topic.clone(), detail: e.to_string() })?;
            raw.push(ch);
        }
        let counters = Arc::new(Counters {
            stopping: AtomicBool::new(false),
            sent: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            connections: AtomicU64::new(0),
            disconnections: AtomicU64::new(0),
            closed: AtomicU64::new(0),
        });
        let served = Arc::new(std::sync::OnceLock::new());
        let (wake_tx, wake) = std::sync::mpsc::sync_channel::<()>(1);
        let (bridge, handler) = ParamBridge::new(initial, opts.tuning, served.clone());
        let server = WebSocketServer::new()
            .name(opts.name.clone())
            .bind(opts.addr.ip().to_string(), opts.addr.port())
            .context(&ctx)
            .capabilities([Capability::Parameters])
            .parameter_handler(handler)
            .listener(Arc::new(Listener(counters.clone(), wake_tx)))
            .message_backlog_size(opts.client_backlog_messages)
            .start_blocking()
            .map_err(|e| LiveError::Start { addr: opts.addr, detail: e.to_string() })?;
        let addr = SocketAddr::new(opts.addr.ip(), server.port());
        let _ = served.set(addr);
        let channels = Arc::new(raw);
        let (tx, rx) = std::sync::mpsc::sync_channel(opts.queue_messages.max(1));
        let feed = {
            let (channels, counters) = (channels.clone(), counters.clone());
            std::thread::Builder::new()
                .name("live-feed".to_owned())
                .spawn(move || feed(channels, rx, counters))
                .map_err(LiveError::Thread)?
        };
        let gate = {
            let (counters, max) = (counters.clone(), opts.max_clients.max(1));
            std::thread::Builder::new()
                .name("live-gate".to_owned())
                .spawn(move || {
                    // Woken by each new connection (a flood is cut while it comes) and each ended
                    // one, and every GATE_PERIOD anyway; ends with the server (its listener, the
                    // sender, dropped).
                    let mut trimmed_at = 0;
                    while !counters.stopping.load(Ordering::Relaxed) {
                        if let Err(std::sync::mpsc::RecvTimeoutError::Disconnected) = wake.recv_timeout(GATE_PERIOD) {
                            return;
                        }
                        let n = peers::shut_down_beyond(addr, max);
                        counters.closed.fetch_add(n as u64, Ordering::Relaxed);
                        let gone = counters.disconnections.load(Ordering::Relaxed);
                        if gone != trimmed_at {
                            trimmed_at = gone;
                            return_free_memory();
                        }
                    }
                })
                .map_err(LiveError::Thread)?
        };
        let feeder = Feeder { channels, tx, counters: counters.clone() };
        let live = Self {
            _context: ctx,
            server: Some(server),
            addr,
            feeder: Some(feeder.clone()),
            feed: Some(feed),
            gate: Some(gate),
            max_clients: opts.max_clients.max(1),
            counters,
            bridge,
        };
        Ok((live, feeder))
    }

    /// The address served (the port the system chose if asked for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A new [`ParameterState`](flexjoint_common::samples::ParameterState) from the controller:
    /// the values in force; the clients subscribed to a value it changed are sent the new value.
    pub fn on_parameter_state(&mut self, s: &flexjoint_common::samples::ParameterState) {
        let changed = self.bridge.on_state(s);
        if let (false, Some(server)) = (changed.is_empty(), &self.server) {
            server.publish_parameter_values(changed);
        }
    }

    /// The controller's reply to a request from [`LiveServer::next_request`].
    pub fn on_parameter_reply(&mut self, r: &flexjoint_common::samples::ParameterReply) {
        self.bridge.on_reply(r);
    }

    /// The next parameter request to publish to the controller, if a client asked for a change
    /// (one at a time; `now` is CLOCK_MONOTONIC [ns]).
    pub fn next_request(&mut self, now: u64) -> Option<flexjoint_common::samples::ParameterRequest> {
        self.bridge.poll(now)
    }

    /// Counters so far.
    pub fn stats(&self) -> LiveStats {
        LiveStats {
            address: self.addr.to_string(),
            sent: self.counters.sent.load(Ordering::Relaxed),
            dropped: self.counters.dropped.load(Ordering::Relaxed),
            connections: self.counters.connections.load(Ordering::Relaxed),
            closed_over_limit: self.counters.closed.load(Ordering::Relaxed),
            max_clients: self.max_clients as u64,
            tuning: self.bridge.counts(),
        }
    }

    /// Stop: the feed thread delivers what is queued, then the server closes its connections.
    /// A [`Feeder`] still held afterwards only counts drops.
    pub fn stop(mut self) -> LiveStats {
        drop(self.feeder.take());
        self.counters.stopping.store(true, Ordering::Relaxed);
        if let Some(f) = self.feed.take() {
            let _ = f.join();
        }
        if let Some(s) = self.server.take() {
            s.stop().wait_blocking();
        }
        // After the server: it wakes within GATE_PERIOD (or at once, its listener dropped).
        if let Some(g) = self.gate.take() {
            let _ = g.join();
        }
        self.stats()
    }
}
