//! `flexjoint param`: read and change the running controller's tunable parameters, by config key.
//! The controller checks each change as the config loader would and applies it at a cycle
//! boundary (common/src/params.rs, controller/src/companion.rs); this is a thin client of its
//! iceoryx2 parameter services.

use super::UsageError;
use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use flexjoint_common::config::DEFAULT_INSTANCE;
use flexjoint_common::params::{self, ParamKey, ParamValue, TUNABLE};
use flexjoint_common::samples::{ParameterReply, ParameterRequest, ParameterState, param_status};
use flexjoint_ipc::services::{self, Instance, IpcError, StackNode};
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Read or change the controller's live-tunable parameters.
#[derive(Debug, Subcommand)]
pub enum ParamCommand {
    /// Print the parameters in force in a running controller (all, or one key).
    Get(GetArgs),
    /// Change one parameter of a running controller. The value is checked exactly as in a config
    /// file (a refusal names the key, exit 2) and takes effect at a cycle boundary, bumplessly;
    /// the change is recorded in the run's MCAP (`/controller/parameters` and a `/log` line).
    Set(SetArgs),
    /// List the tunable keys.
    List,
}

/// Where the controller runs.
#[derive(Debug, Args)]
pub struct Target {
    /// Instance (namespace) of the running stack.
    #[arg(long, default_value = DEFAULT_INSTANCE)]
    instance: flexjoint_common::config::InstanceName,
    /// How long to wait for the controller's answer [s].
    #[arg(long, default_value_t = 3.0)]
    timeout: f64,
}

/// Arguments of `flexjoint param get`.
#[derive(Debug, Args)]
pub struct GetArgs {
    /// A config key (e.g. `controller.kp`, or an arm joint's `arm.joint[2].kp`); all tunables if
    /// omitted (an arm's every joint too).
    key: Option<String>,
    #[command(flatten)]
    target: Target,
}

/// Arguments of `flexjoint param set`.
#[derive(Debug, Args)]
pub struct SetArgs {
    /// The config key, e.g. `controller.kp` (the paper's joint's gain; an arm's default for every
    /// joint without its own), or one joint of an arm: `arm.joint[2].kp`, `arm.joint[2].kd_s`,
    /// `arm.joint[2].q_filter_time_constant_s` (joints in `[[arm.joint]]` order, from 1).
    key: String,
    /// The new value: a number (negative ones too), or text for `controller.mode` (pd, pd+dob,
    /// pd+dob+ff).
    #[arg(allow_hyphen_values = true)]
    value: String,
    #[command(flatten)]
    target: Target,
}

/// The instance's node, in whichever delivery mode the stack runs (a port must match it: opening a
/// service with the other overflow policy fails).
fn node(name: &flexjoint_common::config::InstanceName) -> Result<StackNode> {
    let mut first: Option<IpcError> = None;
    for lockstep in [false, true] {
        let node = Instance::for_mode(name, lockstep)?.create_node(services::INSPECTOR_ROLES[0])?;
        match services::open_parameter_state(&node) {
            Ok(_) => return Ok(node),
            Err(e) => first = first.or(Some(e)),
        }
    }
    Err(first.expect("tried at least once")).context(format!("instance {name:?}"))
}

fn wait<T: Copy>(timeout: f64, mut poll: impl FnMut() -> Option<T>) -> Option<T> {
    let t = Instant::now();
    while t.elapsed().as_secs_f64() < timeout {
        if let Some(v) = poll() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// The newest parameter state of the instance (the topic keeps one for late joiners).
fn current(t: &Target) -> Result<ParameterState> {
    let node = node(&t.instance)?;
    let svc = services::open_parameter_state(&node)?;
    let sub = services::subscriber(&svc, "parameter state subscriber", None)?;
    let mut newest = None;
    wait(t.timeout, || {
        while let Ok(Some(s)) = sub.receive() {
            newest = Some(*s);
        }
        newest
    })
    .with_context(|| {
        format!(
            "no parameters from instance {:?} within {} s: is its controller running in real time?",
            t.instance, t.timeout
        )
    })
}

/// The key `k` of a run of `joints` joints (a joint it does not have is refused, naming it).
fn known(k: &str, joints: usize) -> Result<ParamKey> {
    let key = params::parse(k).map_err(|e| UsageError(e.to_string()))?;
    if let Some(i) = key.joint
        && i >= joints
    {
        return Err(UsageError(format!(
            "`{k}` names joint {}, but the running controller has {joints} joint{}",
            i.wrapping_add(1),
            if joints == 1 { "" } else { "s" }
        ))
        .into());
    }
    Ok(key)
}

/// Run it; then, its node gone, remove what it created for an instance that has no live node
/// (a `param` on an absent instance left its registry directory and management file, issue #25).
pub fn run(c: ParamCommand) -> Result<ExitCode> {
    let instance = match &c {
        ParamCommand::Get(a) => Some(a.target.instance.clone()),
        ParamCommand::Set(a) => Some(a.target.instance.clone()),
        ParamCommand::List => None,
    };
    let r = run_command(c);
    if let Some(name) = instance {
        super::remove_leftovers_if_none_alive(&name);
    }
    r
}

fn run_command(c: ParamCommand) -> Result<ExitCode> {
    match c {
        ParamCommand::List => {
            for t in TUNABLE {
                let key = if t.per_joint { format!("arm.joint[i].{}", t.key) } else { t.key.to_owned() };
                let note = if t.per_joint { "  (each joint i of an arm)" } else { "" };
                outln!("{key:<40} [{}]{note}", t.unit);
            }
        }
        ParamCommand::Get(a) => {
            let s = current(&a.target)?;
            let joints = (s.joint_count as usize).min(flexjoint_common::samples::MAX_JOINTS);
            let keys: Vec<ParamKey> = match &a.key {
                Some(k) => vec![known(k, joints)?],
                None => {
                    let mut keys: Vec<ParamKey> =
                        TUNABLE.iter().filter(|t| !t.per_joint).map(|t| ParamKey { tunable: t, joint: None }).collect();
                    // An arm's joints (the paper's joint's gains are the controller's keys).
                    for i in (0..joints).filter(|_| joints > 1) {
                        keys.extend(
                            TUNABLE.iter().filter(|t| t.per_joint).map(|t| ParamKey { tunable: t, joint: Some(i) }),
                        );
                    }
                    keys
                }
            };
            for k in keys {
                outln!("{k} = {}", k.in_state(&s));
            }
        }
        ParamCommand::Set(a) => {
            // The spelling here; whether the run has that joint, the controller says (naming it).
            params::parse(&a.key).map_err(|e| UsageError(e.to_string()))?;
            let value = ParamValue::parse_cli(&a.value);
            let node = node(&a.target.instance)?;
            let requests = services::open_parameter_requests(&node)?;
            let replies = services::open_parameter_replies(&node)?;
            let sub = services::subscriber(&replies, "parameter reply subscriber", None)?;
            let publisher = services::publisher(&requests, "parameter request publisher")?;
            if services::subscriber_count(&requests) == 0 {
                bail!("no controller listens for parameter changes on instance {:?}", a.target.instance);
            }
            let now = flexjoint_common::clock::monotonic_ns();
            let request_id = (u64::from(std::process::id()) << 32) ^ now;
            let request = ParameterRequest::new(request_id, &a.key, &value);
            let sample = publisher.loan_uninit().map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
            sample.write_payload(request).send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
            let reply: ParameterReply = wait(a.target.timeout, || {
                let mut found = None;
                while let Ok(Some(r)) = sub.receive() {
                    if r.request_id == request_id {
                        found = Some(*r);
                    }
                }
                found
            })
            .with_context(|| format!("no answer from the controller within {} s", a.target.timeout))?;
            if reply.status == param_status::STATUS_APPLIED {
                outln!("{}", reply.message_str());
            } else {
                return Err(UsageError(reply.message_str().to_owned()).into());
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
