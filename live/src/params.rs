//! Live tuning from Foxglove: the WebSocket protocol's parameters (get, set, subscribe), named
//! after the config keys of the run's tunables ([`flexjoint_common::params::tunables`]: the
//! controller's, and an arm's per joint, `arm.joint[i].kp`), bridged to the controller's
//! parameter request/reply services — the ones `flexjoint param` uses.
//!
//! Why a bridge and no second implementation: the controller's companion thread is the one place
//! that validates a change (exactly as the config loader does) and builds the new controller; a
//! client of the live view sends it the same [`ParameterRequest`] as `flexjoint param set`, so a
//! value is accepted, refused and applied identically from both. Only what a `ParameterRequest`
//! cannot carry is refused here, with the same [`ParamError`] texts: an unknown key (as `param`
//! refuses it before sending), a boolean, array or object, and a missing value. Text sent for a
//! numeric key is read as `flexjoint param set` reads its argument ([`ParamValue::parse_cli`]):
//! JSON has no NaN or infinity, so a client types them as text (`"NaN"`, `"inf"`), and the
//! controller refuses them as it refuses them from a terminal. (A bare JSON `null` never reaches
//! us: the SDK refuses the whole message with an "Invalid message" error status.)
//!
//! Tuning is **off unless the logger was started with `--live-tuning`**: then `set` is refused
//! with that reason and nothing is sent. Why: the server listens on 127.0.0.1, where every local
//! user can connect, and the Foxglove protocol carries no user identity, so the live view cannot
//! limit tuning to the stack's own user the way `flexjoint param` is limited (iceoryx2's files
//! are owner-only). With `--live-tuning` any local process that reaches the port can tune, and
//! `--help` and docs/LOGGING.md say so.
//!
//! Threads: the SDK calls [`Handler`] on its tokio threads; `get` answers from the values in force
//! (a short mutex), `set` queues the request (bounded) and returns. The logger's thread drives
//! [`ParamBridge`] in its loop: it sends one request at a time, matches the controller's reply
//! by request id, and answers the client with the value in force afterwards (from the controller's
//! [`ParameterState`]), so a refused change shows the unchanged value, next to an error status
//! naming the key. Every new [`ParameterState`] that changes a value is published to the clients
//! subscribed to it.

use flexjoint_common::config::Config;
use flexjoint_common::params::{self, ParamError, ParamKey, ParamValue};
use flexjoint_common::samples::{ParameterReply, ParameterRequest, ParameterState, param_status};
use foxglove::websocket::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterType, ParameterValue,
    SetParametersResponder,
};
use std::collections::VecDeque;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

/// How long the controller may take to answer a change [ns] (`flexjoint param`'s default).
pub const REPLY_TIMEOUT_NS: u64 = 3_000_000_000;
/// How long to wait, after an applied change, for the state that shows it [ns].
pub const STATE_TIMEOUT_NS: u64 = 1_000_000_000;
/// Set requests queued for the logger's thread; a client that sends more is told the server is busy.
pub const SET_QUEUE: usize = 64;

/// The run's tunables and the values in force, one per [`params::tunables`] of its config, in
/// its order.
#[derive(Debug, Clone)]
pub struct Values {
    cfg: Arc<Config>,
    keys: Vec<ParamKey>,
    /// The values, in the keys' order.
    pub values: Vec<ParamValue>,
}

impl PartialEq for Values {
    fn eq(&self, other: &Self) -> bool {
        self.keys == other.keys && self.values == other.values
    }
}

impl Values {
    /// From the run's config (what the controller starts with).
    pub fn from_config(cfg: &Config) -> Self {
        let keys = params::tunables(cfg);
        let values = keys.iter().map(|k| k.get(cfg)).collect();
        Self { cfg: Arc::new(cfg.clone()), keys, values }
    }

    /// The same tunables with the values of a published [`ParameterState`].
    pub fn with_state(&self, s: &ParameterState) -> Self {
        Self {
            cfg: self.cfg.clone(),
            keys: self.keys.clone(),
            values: self.keys.iter().map(|k| k.in_state(s)).collect(),
        }
    }

    /// Tunables.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// No tunables.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    /// The tunable named `name`.
    pub fn position(&self, name: &str) -> Option<usize> {
        self.keys.iter().position(|k| k.to_string() == name)
    }

    /// The protocol parameter of tunable `i`.
    fn parameter(&self, i: usize) -> Parameter {
        to_protocol(&self.keys[i].to_string(), &self.values[i])
    }

    /// Why `name` is not a tunable of this run, in the words `flexjoint param` uses.
    fn unknown(&self, name: &str) -> ParamError {
        params::tunable(&self.cfg, name).err().unwrap_or_else(|| ParamError::UnknownKey(name.to_owned()))
    }

    /// A protocol value as a tool's value for tunable `i`, or the refusal (naming the key) when
    /// no [`ParameterRequest`] can carry it.
    fn request_of(&self, p: &Parameter) -> Result<(usize, ParamValue), ParamError> {
        let i = self.position(&p.name).ok_or_else(|| self.unknown(&p.name))?;
        let numeric = self.keys[i].is_numeric();
        let expected = if numeric { "a number" } else { "text (\"pd\", \"pd+dob\" or \"pd+dob+ff\")" };
        let wrong = |got: String| ParamError::WrongType { key: p.name.clone(), expected, got };
        match &p.value {
            Some(ParameterValue::Float64(x)) => Ok((i, ParamValue::Number(*x))),
            Some(ParameterValue::Integer(v)) => Ok((i, ParamValue::Number(*v as f64))),
            Some(ParameterValue::String(s)) if numeric => Ok((i, ParamValue::parse_cli(s))),
            Some(ParameterValue::String(s)) => Ok((i, ParamValue::Text(s.clone()))),
            Some(ParameterValue::Bool(b)) => Err(wrong(format!("the boolean {b}"))),
            Some(ParameterValue::Array(_)) => Err(wrong("an array".to_owned())),
            Some(ParameterValue::Dict(_)) => Err(wrong("an object".to_owned())),
            None => Err(wrong("no value".to_owned())),
        }
    }
}

/// A value as the protocol carries it: numbers as float64, text as string.
pub fn to_protocol(key: &str, v: &ParamValue) -> Parameter {
    match v {
        ParamValue::Number(x) => Parameter {
            name: key.to_owned(),
            r#type: Some(ParameterType::Float64),
            value: Some(ParameterValue::Float64(*x)),
        },
        ParamValue::Text(t) => {
            Parameter { name: key.to_owned(), r#type: None, value: Some(ParameterValue::String(t.clone())) }
        }
    }
}

/// A client's set request, queued for the logger's thread.
struct SetJob {
    items: VecDeque<Parameter>,
    answered: Vec<Parameter>,
    responder: SetParametersResponder,
}

impl SetJob {
    fn client(&self) -> AnyClient {
        self.responder.client()
    }
}

/// What the current job waits for.
#[derive(Debug, Clone, Copy)]
enum Wait {
    Reply { request_id: u64, tunable: usize, since_ns: u64 },
    State { request_id: u64, tunable: usize, since_ns: u64 },
}

pub use flexjoint_common::report::TuningCounts;

/// The SDK's side: answers `get` at once, queues `set` for the [`ParamBridge`].
pub struct Handler {
    values: Arc<Mutex<Values>>,
    jobs: SyncSender<SetJob>,
    /// Whether parameter changes are accepted (`--live-tuning`).
    tuning: bool,
    /// The address the live view serves (set once it listens): its local clients' users are
    /// checked before a change is taken ([`crate::peers`]).
    served: Arc<std::sync::OnceLock<std::net::SocketAddr>>,
}

/// Why a change is refused while another local user's client is connected, if one is.
fn other_users_refusal(served: Option<&std::net::SocketAddr>) -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    let me = unsafe { libc::geteuid() };
    let others = crate::peers::other_users_connected(*served?, me);
    (!others.is_empty()).then(|| {
        let uids: Vec<String> = others.iter().map(u32::to_string).collect();
        format!(
            "parameter change refused: a client of another local user (uid {}) is connected to the live view, and tuning is limited to the stack's own user (uid {me}) — the protocol does not say who asked, so no change is taken while another user's client is connected (docs/LOGGING.md); nothing changed",
            uids.join(", ")
        )
    })
}

/// What a client is told when tuning is off.
pub const TUNING_OFF: &str = "parameter change refused: live tuning is off (start the logger with --live-tuning, or `flexjoint launch --live --live-tuning`; any local user can reach the live view, docs/LOGGING.md); nothing changed";

impl ParameterHandler for Handler {
    fn get(
        &self,
        client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let values = self.values.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let mut out = Vec::new();
        if names.is_empty() {
            out.extend((0..values.len()).map(|i| values.parameter(i)));
        }
        for n in &names {
            match values.position(n) {
                Some(i) => out.push(values.parameter(i)),
                None => client.send_warning(values.unknown(n).to_string()),
            }
        }
        responder.respond(out);
    }

    fn set(
        &self,
        client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let refusal = if self.tuning { other_users_refusal(self.served.get()) } else { Some(TUNING_OFF.to_owned()) };
        if let Some(why) = refusal {
            client.send_error(why);
            let values = self.values.lock().unwrap_or_else(|e| e.into_inner()).clone();
            let unchanged =
                parameters.iter().filter_map(|p| values.position(&p.name).map(|i| values.parameter(i))).collect();
            responder.respond(unchanged);
            return;
        }
        let job = SetJob { items: parameters.into(), answered: Vec::new(), responder };
        match self.jobs.try_send(job) {
            Ok(()) => {}
            Err(TrySendError::Full(job)) | Err(TrySendError::Disconnected(job)) => {
                client.send_error("parameter change refused: the server is busy with earlier changes; nothing changed");
                let values = self.values.lock().unwrap_or_else(|e| e.into_inner()).clone();
                let unchanged =
                    job.items.iter().filter_map(|p| values.position(&p.name).map(|i| values.parameter(i))).collect();
                job.responder.respond(unchanged);
            }
        }
    }
}

/// The logger's side of live tuning (see the module docs).
pub struct ParamBridge {
    values: Arc<Mutex<Values>>,
    jobs: Receiver<SetJob>,
    current: Option<(SetJob, Option<Wait>)>,
    /// The newest state seen (its request id tells the last change applied).
    last_state: Option<ParameterState>,
    next_id: u64,
    counts: TuningCounts,
}

impl ParamBridge {
    /// A bridge starting from `initial` (the run's config), and the handler to give the server;
    /// `tuning`: whether clients may change parameters (else every set is refused, saying why).
    pub fn new(
        initial: Values,
        tuning: bool,
        served: Arc<std::sync::OnceLock<std::net::SocketAddr>>,
    ) -> (Self, Arc<Handler>) {
        let values = Arc::new(Mutex::new(initial));
        let (tx, rx) = std::sync::mpsc::sync_channel(SET_QUEUE);
        let handler = Arc::new(Handler { values: values.clone(), jobs: tx, tuning, served });
        // Request ids: this process's id in the high bits, like `flexjoint param`'s, so two tools'
        // ids never meet.
        let next_id = (u64::from(std::process::id()) << 32) | 1;
        let bridge =
            Self { values, jobs: rx, current: None, last_state: None, next_id, counts: TuningCounts::default() };
        (bridge, handler)
    }

    /// Counters so far.
    pub fn counts(&self) -> TuningCounts {
        self.counts
    }

    /// The values in force as the clients see them.
    pub fn values(&self) -> Values {
        self.values.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// A new parameter state from the controller: returns the parameters whose value changed (to
    /// publish to the subscribed clients).
    pub fn on_state(&mut self, s: &ParameterState) -> Vec<Parameter> {
        let changed: Vec<Parameter> = {
            let mut v = self.values.lock().unwrap_or_else(|e| e.into_inner());
            let new = v.with_state(s);
            let changed = (0..new.len()).filter(|&i| v.values[i] != new.values[i]).map(|i| new.parameter(i)).collect();
            *v = new;
            changed
        };
        self.last_state = Some(*s);
        if let Some((_, Some(Wait::State { request_id, tunable, .. }))) = &self.current
            && s.request_id == *request_id
        {
            let p = self.values().parameter(*tunable);
            self.item_done(p);
        }
        changed
    }

    /// The controller's reply to a request.
    pub fn on_reply(&mut self, r: &ParameterReply) {
        let Some((job, Some(Wait::Reply { request_id, tunable, .. }))) = &self.current else { return };
        if r.request_id != *request_id {
            return;
        }
        let (request_id, tunable) = (*request_id, *tunable);
        if r.status == param_status::STATUS_APPLIED {
            self.counts.applied += 1;
            job.client().send_info(r.message_str().to_owned());
            if self.last_state.is_some_and(|s| s.request_id == request_id) {
                let p = self.values().parameter(tunable);
                self.item_done(p);
            } else if let Some((_, wait)) = &mut self.current {
                *wait = Some(Wait::State { request_id, tunable, since_ns: now_ns() });
            }
        } else {
            self.counts.refused += 1;
            job.client().send_error(r.message_str().to_owned());
            let p = self.values().parameter(tunable);
            self.item_done(p);
        }
    }

    /// The current item is answered with `p` (the value in force).
    fn item_done(&mut self, p: Parameter) {
        if let Some((job, wait)) = &mut self.current {
            job.answered.push(p);
            *wait = None;
        }
    }

    /// Advance: time out a wait, answer a finished job, and return the next request to publish
    /// (one at a time). `now` is CLOCK_MONOTONIC [ns].
    pub fn poll(&mut self, now: u64) -> Option<ParameterRequest> {
        loop {
            if self.current.is_none() {
                let job = self.jobs.try_recv().ok()?;
                self.current = Some((job, None));
            }
            let values = self.values();
            let (job, wait) = self.current.as_mut().expect("set above");
            match *wait {
                Some(Wait::Reply { tunable, since_ns, .. }) => {
                    if now.saturating_sub(since_ns) < REPLY_TIMEOUT_NS {
                        return None;
                    }
                    self.counts.refused += 1;
                    job.client().send_error(format!(
                        "parameter change of `{}`: no answer from the controller within {} s (is it running?)",
                        self.values().keys[tunable],
                        REPLY_TIMEOUT_NS / 1_000_000_000
                    ));
                    let p = self.values().parameter(tunable);
                    self.item_done(p);
                    continue;
                }
                Some(Wait::State { tunable, since_ns, .. }) => {
                    if now.saturating_sub(since_ns) < STATE_TIMEOUT_NS {
                        return None;
                    }
                    let p = self.values().parameter(tunable);
                    self.item_done(p);
                    continue;
                }
                None => {}
            }
            let Some(item) = job.items.pop_front() else {
                let (job, _) = self.current.take().expect("a job");
                job.responder.respond(job.answered);
                continue;
            };
            match values.request_of(&item) {
                Err(e) => {
                    self.counts.refused += 1;
                    job.client().send_error(format!("parameter change refused: {e}"));
                    if let Some(i) = values.position(&item.name) {
                        self.item_done(values.parameter(i));
                    }
                }
                Ok((tunable, value)) => {
                    let request_id = self.next_id;
                    self.next_id += 1;
                    *wait = Some(Wait::Reply { request_id, tunable, since_ns: now });
                    return Some(ParameterRequest::new(request_id, &values.keys[tunable].to_string(), &value));
                }
            }
        }
    }
}

fn now_ns() -> u64 {
    flexjoint_common::clock::monotonic_ns()
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::config::Config;

    fn p(name: &str, value: Option<ParameterValue>) -> Parameter {
        Parameter { name: name.to_owned(), r#type: None, value }
    }

    #[test]
    fn numbers_travel_as_float64_and_the_mode_as_text() {
        let v = Values::from_config(&Config::default());
        let kp = v.parameter(0);
        assert_eq!(kp.name, "controller.kp");
        assert_eq!((kp.r#type, kp.value), (Some(ParameterType::Float64), Some(ParameterValue::Float64(1.0))));
        let mode = v.position("controller.mode").unwrap();
        assert_eq!(v.parameter(mode).value, Some(ParameterValue::String("pd+dob".into())));
    }

    #[test]
    fn what_no_request_can_carry_is_refused_naming_the_key() {
        let v = Values::from_config(&Config::default());
        let from_protocol = |p: &Parameter| v.request_of(p);
        assert_eq!(
            from_protocol(&p("controller.kp", Some(ParameterValue::Integer(3)))).unwrap().1,
            ParamValue::Number(3.0)
        );
        assert_eq!(
            from_protocol(&p("controller.mode", Some(ParameterValue::String("pd".into())))).unwrap().1,
            ParamValue::Text("pd".into())
        );
        // Text for a number reads as on the command line: NaN goes to the controller (which
        // refuses it, as from `flexjoint param set controller.kp nan`), words stay text.
        let nan = from_protocol(&p("controller.kp", Some(ParameterValue::String("NaN".into())))).unwrap().1;
        assert!(matches!(nan, ParamValue::Number(x) if x.is_nan()), "{nan:?}");
        assert_eq!(
            from_protocol(&p("controller.kp", Some(ParameterValue::String("fast".into())))).unwrap().1,
            ParamValue::Text("fast".into())
        );
        for bad in [
            p("controller.kp", None),
            p("controller.kp", Some(ParameterValue::Bool(true))),
            p("controller.kd_s", Some(ParameterValue::Array(vec![]))),
            p("controller.gain", Some(ParameterValue::Float64(1.0))),
            p("arm.joint[1].kp", Some(ParameterValue::Float64(1.0))),
        ] {
            let e = from_protocol(&bad).unwrap_err().to_string();
            assert!(e.contains(&format!("`{}`", bad.name)), "{e}");
        }
    }

    #[test]
    fn an_arm_has_its_joints_gains_as_parameters() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/two-link.toml");
        let v = Values::from_config(&Config::from_file(&path).unwrap());
        assert_eq!(v.len(), 5 + 3 * 2);
        let i = v.position("arm.joint[2].kp").expect("joint 2's kp");
        assert_eq!(v.parameter(i).value, Some(ParameterValue::Float64(0.2)));
        let e = v.request_of(&p("arm.joint[3].kp", Some(ParameterValue::Float64(1.0)))).unwrap_err().to_string();
        assert!(e.contains("`arm.joint[3].kp`") && e.contains("the arm has 2 joints"), "{e}");
    }

    #[test]
    fn a_state_reports_only_the_values_it_changed() {
        let cfg = Config::default();
        let (mut b, _h) = ParamBridge::new(Values::from_config(&cfg), true, Default::default());
        let mut s = params::state_of(&cfg);
        assert!(b.on_state(&s).is_empty(), "the config's values are in force at the start");
        s.kp = 3.0;
        let changed = b.on_state(&s);
        assert_eq!(changed.len(), 1);
        assert_eq!(
            (changed[0].name.as_str(), &changed[0].value),
            ("controller.kp", &Some(ParameterValue::Float64(3.0)))
        );
        assert_eq!(b.values().values[0], ParamValue::Number(3.0));
        assert!(b.poll(0).is_none(), "no request without a client's set");
    }
}
