//! The logger's live view (`flexjoint logger --live ADDR:PORT`): a Foxglove WebSocket server
//! (`flexjoint-live`, the official `foxglove` SDK) that serves every channel of the file with the
//! same schema, bytes and log time, and the controller's tunable parameters.
//!
//! Why in the logger: it already receives every topic at normal priority on the logger's CPU, and
//! the live view must never run in a real-time thread. The server's threads (tokio, the feed
//! thread) are started after the logger pinned itself, so they inherit its CPU. The file comes
//! first: the recorder hands each message to the live view after writing it, through a queue that
//! never blocks (`flexjoint_live::Feeder`).
//!
//! Live tuning uses the logger's own iceoryx2 node (no extra node): a publisher on the
//! controller's parameter request service, subscribers to its replies and to the parameters in
//! force, polled in the logger's loop — the services `flexjoint param` uses, so the controller
//! validates and applies a change from Foxglove exactly as one from a terminal.

use super::LoggerError;
use flexjoint_common::config::Config;
use flexjoint_common::samples::{ParameterReply, ParameterRequest, ParameterState, param_status};
use flexjoint_ipc::services::{self, PubSub, StackNode, port_qos};
use flexjoint_live::params::Values;
use flexjoint_live::{Feeder, LiveOptions, LiveServer, LiveStats};
use flexjoint_logger::recorder::{McapRecorder, TOPICS, Topic, channel_schemas};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::net::SocketAddr;

/// Where each channel the live view serves sits in its list: every [`Topic`]'s index, and an
/// arm's two 3D-view channels (`/tf`, `/arm/scene`).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ServedIndex {
    topics: [usize; TOPICS],
    scene: Option<[usize; 2]>,
}

/// The channels the live view serves (the file's, in its order: the topics, then an arm's 3D
/// view) and where each sits.
pub(crate) fn served_channels(cfg: &Config) -> (Vec<flexjoint_common::msg::ChannelSpec>, ServedIndex) {
    let schemas = channel_schemas();
    let mut topics = [0usize; TOPICS];
    for (i, (topic, _)) in schemas.iter().enumerate() {
        topics[*topic as usize] = i;
    }
    let mut specs: Vec<_> = schemas.into_iter().map(|(_, spec)| spec).collect();
    let scene = cfg.arm.is_some().then(|| {
        specs.extend(flexjoint_logger::scene::channel_specs());
        [specs.len() - 2, specs.len() - 1]
    });
    (specs, ServedIndex { topics, scene })
}

/// Serve every message `rec` writes from now on through `feeder`, right after the file has it.
pub(crate) fn mirror_into(feeder: &Feeder, index: ServedIndex, rec: &mut McapRecorder) {
    let f = feeder.clone();
    rec.mirror_to(Box::new(move |topic: Topic, log_time, data: &[u8]| {
        f.offer(index.topics[topic as usize], log_time, data);
    }));
    if let Some(scene) = index.scene {
        let f = feeder.clone();
        rec.mirror_scene_to(Box::new(move |k, log_time, data: &[u8]| f.offer(scene[k], log_time, data)));
    }
}

/// The live view of one logger.
pub struct LiveLink {
    server: LiveServer,
    feeder: Feeder,
    /// Where each channel sits in the server's order.
    index: ServedIndex,
    requests: Publisher<ipc::Service, ParameterRequest, ()>,
    replies: Subscriber<ipc::Service, ParameterReply, ()>,
    states: Subscriber<ipc::Service, ParameterState, ()>,
    request_svc: PubSub<ParameterRequest>,
    _services: (PubSub<ParameterReply>, PubSub<ParameterState>),
}

impl std::fmt::Debug for LiveLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveLink").field("server", &self.server).finish()
    }
}

impl LiveLink {
    /// Start serving on `addr` (the channels are declared at once; messages come once
    /// [`LiveLink::mirror`] attached the recorder).
    /// With `tuning`, clients may change parameters (else they are refused, saying why).
    pub fn start(node: &StackNode, cfg: &Config, addr: SocketAddr, tuning: bool) -> Result<Self, LoggerError> {
        let request_svc = services::open_parameter_requests(node)?;
        let reply_svc = services::open_parameter_replies(node)?;
        let state_svc = services::open_parameter_state(node)?;
        let requests = services::publisher(&request_svc, "live view's parameter request publisher")?;
        let replies = services::subscriber(&reply_svc, "live view's parameter reply subscriber", None)?;
        let states =
            services::late_joiner(&state_svc, "live view's parameter state subscriber", port_qos::PARAMETERS, 1)?;

        let (specs, index) = served_channels(cfg);
        let opts = LiveOptions { tuning, ..LiveOptions::at(addr) };
        let (server, feeder) = LiveServer::start(&opts, &specs, Values::from_config(cfg))?;
        Ok(Self { server, feeder, index, requests, replies, states, request_svc, _services: (reply_svc, state_svc) })
    }

    /// Serve every message `rec` writes from now on, right after the file has it.
    pub fn mirror(&self, rec: &mut McapRecorder) {
        mirror_into(&self.feeder, self.index, rec);
    }

    /// The address served.
    pub fn addr(&self) -> SocketAddr {
        self.server.addr()
    }

    /// One pass of live tuning (called in the logger's loop): the parameters in force, the
    /// controller's replies, and the next change a client asked for.
    pub fn poll(&mut self) {
        while let Ok(Some(s)) = self.states.receive() {
            self.server.on_parameter_state(&s);
        }
        while let Ok(Some(r)) = self.replies.receive() {
            self.server.on_parameter_reply(&r);
        }
        let now = flexjoint_common::clock::monotonic_ns();
        while let Some(request) = self.server.next_request(now) {
            let sent = services::subscriber_count(&self.request_svc) > 0
                && self.requests.loan_uninit().ok().is_some_and(|s| s.write_payload(request).send().is_ok());
            if !sent {
                let refusal = ParameterReply::new(
                    request.request_id,
                    param_status::STATUS_REJECTED,
                    0,
                    &format!(
                        "parameter change of `{}` refused: no controller listens for parameter changes",
                        request.key_str()
                    ),
                );
                self.server.on_parameter_reply(&refusal);
            } else {
                // One request in flight at a time: the next after its reply.
                break;
            }
        }
    }

    /// Stop serving; what the live view did.
    pub fn finish(self) -> LiveStats {
        drop(self.feeder);
        self.server.stop()
    }
}
