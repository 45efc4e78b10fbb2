//! `flexjoint contract --json`: what a joint driver in any language must match to replace
//! `plant-sim` on an instance — the iceoryx2 config, every service it opens with its QoS, the
//! payloads' type names, sizes and field offsets, the flags, the timing duties — printed from the
//! definitions the stack itself runs on (`flexjoint_ipc::services`, the `wire_message!`
//! declarations), so a driver configures itself from it instead of copying constants.

use super::common_args::with_instance;
use anyhow::Result;
use clap::Args;
use flexjoint_common::config::Config;
use flexjoint_common::msg::Message;
use flexjoint_common::samples::{JointSensorSample, MAX_JOINTS, MotorCommand, PlantTruth};
use flexjoint_ipc::services::{self, Instance, names, port_qos};
use serde_json::{Value, json};
use std::path::PathBuf;
use std::process::ExitCode;

/// The contract's version: raised when anything a driver must match changes.
pub const CONTRACT_VERSION: u32 = 2;

/// Arguments of `flexjoint contract`.
#[derive(Debug, Args)]
pub struct ContractArgs {
    /// TOML config of the stack the driver joins (joints, period, phase, deadlines).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Instance name [default: from the config].
    #[arg(long, value_name = "NAME")]
    instance: Option<String>,
    /// The stack runs in lockstep (lossless delivery: no safe overflow).
    #[arg(long)]
    lockstep: bool,
    /// Print the whole contract as JSON (what a driver reads); without it, a summary for people.
    #[arg(long, conflicts_with_all = ["python", "c"])]
    json: bool,
    /// Print the contract as a Python module (ctypes payloads with their type names, flags,
    /// services, QoS, the config's defaults, the ports): examples/python/flexjoint_contract.py.
    /// It does not depend on the config or instance (the driver computes what does).
    #[arg(long, conflicts_with_all = ["c", "config", "instance", "lockstep"])]
    python: bool,
    /// Print the contract as a C header (structs with static size/offset asserts, flags,
    /// services, QoS): examples/c/flexjoint_contract.h. Independent of the config and instance.
    #[arg(long, conflicts_with_all = ["config", "instance", "lockstep"])]
    c: bool,
}

/// One payload: iceoryx2 type name, size, alignment, fields with offsets, named constants.
fn payload<T: Message>() -> Value {
    let fields: Vec<Value> = T::FIELDS
        .iter()
        .map(|f| {
            json!({
                "name": f.name,
                "type": f.ros_type,
                "offset": f.offset,
                "size": f.size,
                "count": f.count,
                "per_joint": f.per_joint,
                "doc": f.doc.iter().map(|l| l.trim()).collect::<Vec<_>>().join(" "),
            })
        })
        .collect();
    let constants: Vec<Value> = T::CONSTANTS
        .iter()
        .flat_map(|c| c.iter())
        .map(|c| json!({"name": c.name, "value": c.value, "doc": c.doc.iter().map(|l| l.trim()).collect::<Vec<_>>().join(" ")}))
        .collect();
    json!({
        "type_name": T::TYPE_NAME,
        "size": T::SIZE,
        "alignment": T::ALIGN,
        "fields": fields,
        "constants": constants,
    })
}

/// A publish-subscribe service's QoS as the stack creates it (a port opening it otherwise is
/// refused by iceoryx2).
fn pubsub_qos(name: &str, lockstep: bool) -> Value {
    let q = services::topic_qos(name).expect("every service named here is in services::PUBSUB_SERVICES");
    json!({
        "max_publishers": q.max_publishers,
        "max_subscribers": q.max_subscribers,
        "max_nodes": services::MAX_NODES,
        "history_size": q.history,
        "subscriber_max_buffer_size": q.buffer,
        "subscriber_max_borrowed_samples": services::SUBSCRIBER_MAX_BORROWED,
        "enable_safe_overflow": services::safe_overflow(lockstep),
    })
}

fn event_qos() -> Value {
    json!({"max_notifiers": services::EVENT_PORTS, "max_listeners": services::EVENT_PORTS, "max_nodes": services::MAX_NODES})
}

/// The contract of `cfg`'s instance.
pub fn contract(cfg: &Config, lockstep: bool) -> Result<Value> {
    let instance = Instance::for_mode(&cfg.instance, lockstep)?;
    let t = &cfg.timing;
    Ok(json!({
        "contract_version": CONTRACT_VERSION,
        "instance": cfg.instance.to_string(),
        "mode": if lockstep { "lockstep" } else { "real-time" },
        "joints": cfg.joint_count(),
        "max_joints": MAX_JOINTS,
        "iceoryx2": {
            "version": "0.10.0",
            "service_type": "ipc",
            "root_path": instance.root_path().display().to_string(),
            "prefix": instance.prefix(),
            "creation_timeout_ms": 500,
            "signal_handling": "disabled (the driver handles SIGINT/SIGTERM itself: it must send SHUTDOWN)",
        },
        "services": [
            {
                "topic": "/joint/sensor",
                "service": names::SENSOR,
                "pattern": "publish_subscribe",
                "driver": "publishes one sample per period, seq from 0, then a last sample flagged SHUTDOWN",
                "payload": payload::<JointSensorSample>(),
                "qos": pubsub_qos(names::SENSOR, lockstep),
                "port": {"publisher_max_loaned_samples": port_qos::LOANS},
            },
            {
                "service": names::SENSOR_EVENT,
                "pattern": "event",
                "driver": "notifies after each sensor sample (the controller's lockstep loop waits on it)",
                "qos": event_qos(),
            },
            {
                "topic": "/motor/command",
                "service": names::COMMAND,
                "pattern": "publish_subscribe",
                "driver": "subscribes; applies the newest command (flags SHUTDOWN: stop, STALE_SENSOR: safe state)",
                "payload": payload::<MotorCommand>(),
                "qos": pubsub_qos(names::COMMAND, lockstep),
                "port": {"subscriber_buffer_size": port_qos::LOOP_INPUT},
            },
            {
                "service": names::COMMAND_EVENT,
                "pattern": "event",
                "driver": "may listen: the controller notifies after each command",
                "qos": event_qos(),
            },
            {
                "topic": "/plant/truth",
                "service": names::PLANT_TRUTH,
                "pattern": "publish_subscribe",
                "driver": "may publish (a simulator's ground truth, recorded by the logger); a real joint does not",
                "payload": payload::<PlantTruth>(),
                "qos": pubsub_qos(names::PLANT_TRUTH, lockstep),
                "port": {"publisher_max_loaned_samples": port_qos::LOANS},
            },
        ],
        "start": {
            "wait_for": {"sensor_subscribers": 2, "command_publishers": 1},
            "why": "the controller and the logger subscribe to the sensor topic, the controller publishes commands: the first sample sent before they are there is lost",
        },
        "timing": {
            "clock": "CLOCK_MONOTONIC",
            "period_s": t.period_s,
            "stamps": "stamp_ns of sample k = stamp of sample 0 + k * period (the controller's deadline grid is anchored on the first sample)",
            "controller_phase_offset_s": t.controller_phase_offset_s,
            "sensor_wait_s": t.sensor_wait_s,
            "publish_within_s": t.controller_phase_offset_s + t.sensor_wait_s,
            "publish_within_why": "a sample published later than phase offset + sensor wait after its stamp is used one period late",
            "controller_sensor_timeout_s": cfg.controller.sensor_timeout_s,
            "plant_command_watchdog_s": cfg.plant.command_watchdog_s,
        },
    }))
}

/// Run it.
pub fn run(a: ContractArgs) -> Result<ExitCode> {
    if a.python || a.c {
        let c = contract(&Config::default(), false)?;
        let text = if a.python { super::bindings::python(&c) } else { super::bindings::c_header(&c) };
        super::write_stdout(&text)?;
        return Ok(ExitCode::SUCCESS);
    }
    let cfg = with_instance(Config::load(a.config.as_deref())?, a.instance.as_ref())?;
    let c = contract(&cfg, a.lockstep)?;
    if a.json {
        super::write_stdout(&format!("{}\n", serde_json::to_string_pretty(&c)?))?;
        return Ok(ExitCode::SUCCESS);
    }
    let text = |v: &Value| v.as_str().unwrap_or("?").to_owned();
    let mut s = format!(
        "== driver contract v{CONTRACT_VERSION} of instance {:?} ({}, {} joint(s)): iceoryx2 0.10.0, root {}, prefix {:?}\n",
        text(&c["instance"]),
        text(&c["mode"]),
        c["joints"],
        text(&c["iceoryx2"]["root_path"]),
        text(&c["iceoryx2"]["prefix"])
    );
    for svc in c["services"].as_array().into_iter().flatten() {
        let p = &svc["payload"];
        let layout = if p.is_object() {
            format!("{} ({} B)", p["type_name"].as_str().unwrap_or("?"), p["size"])
        } else {
            "event".to_owned()
        };
        s += &format!(
            "{:<42} {:<40} {}\n",
            svc["service"].as_str().unwrap_or("?"),
            layout,
            svc["driver"].as_str().unwrap_or("")
        );
    }
    s += &format!(
        "timing: {} s period on CLOCK_MONOTONIC, publish within {} s of the stamp; fields, offsets, QoS: --json\n",
        c["timing"]["period_s"], c["timing"]["publish_within_s"]
    );
    super::write_stdout(&s)?;
    Ok(ExitCode::SUCCESS)
}
