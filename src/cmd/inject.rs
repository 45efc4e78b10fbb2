//! `flexjoint inject`: a fault-injection publisher for tests and drills (hidden from `--help`).
//!
//! It opens the same service as the real publisher (a second publisher is allowed on the sensor
//! and command topics for exactly this) and sends bad samples: NaN, infinity, or absurdly large
//! values. The receivers must refuse and count them; none may reach the actuator. Being a second
//! publisher, it meets the one-source rules first: the plant rejects its commands as a second
//! commander's (whatever they carry), and the controller takes its first sensor sample as a
//! second sensor source and ends the run (docs/FAULTS.md). Also, for those tests: plausible
//! commands from this second publisher (`rogue`), and samples flagged SHUTDOWN (`--shutdown`).

use anyhow::{Result, anyhow};
use clap::{Args, ValueEnum};
use flexjoint_common::clock::monotonic_ns;
use flexjoint_common::samples::{JointSensorSample, MAX_JOINTS, MotorCommand, command_flags, sensor_status};
use flexjoint_ipc::services::{self, Instance};
use std::process::ExitCode;
use std::time::Duration;

/// Which topic to inject into.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum InjectTopic {
    /// Sensor samples (received by the controller).
    Sensor,
    /// Motor commands (received by the plant).
    Command,
}

/// What is wrong with the injected samples.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum BadValue {
    /// NaN in every value field.
    Nan,
    /// +infinity.
    Inf,
    /// 1e9 (finite, physically absurd).
    Huge,
    /// 150 (plausible: within every limit, but from a publisher that is not the stack's own).
    Rogue,
}

/// Arguments of `flexjoint inject`.
#[derive(Debug, Args)]
pub struct InjectArgs {
    /// Instance to inject into.
    #[arg(long, value_name = "NAME")]
    instance: flexjoint_common::config::InstanceName,
    /// Topic.
    #[arg(long, value_enum)]
    topic: InjectTopic,
    /// Kind of bad value.
    #[arg(long, value_enum, default_value = "nan")]
    kind: BadValue,
    /// Number of samples.
    #[arg(long, default_value_t = 10)]
    count: u64,
    /// Milliseconds between samples.
    #[arg(long, default_value_t = 10)]
    interval_ms: u64,
    /// The instance runs in lockstep (lossless delivery).
    #[arg(long)]
    lockstep: bool,
    /// Flag every sample SHUTDOWN (sensor status / command flag), as a plant's or controller's last.
    #[arg(long)]
    shutdown: bool,
    /// Joints each sample carries (the instance's, to be taken as its own; another count is
    /// refused by the receiver).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=flexjoint_common::samples::MAX_JOINTS as u64))]
    joints: u64,
}

/// Run it.
pub fn run(a: InjectArgs) -> Result<ExitCode> {
    let r = inject(&a);
    // Its node gone: what it created for an instance with no live node is removed (issue #25).
    super::remove_leftovers_if_none_alive(&a.instance);
    r
}

fn inject(a: &InjectArgs) -> Result<ExitCode> {
    let v = match a.kind {
        BadValue::Nan => f64::NAN,
        BadValue::Inf => f64::INFINITY,
        BadValue::Huge => 1e9,
        BadValue::Rogue => 150.0,
    };
    let instance = Instance::for_mode(&a.instance, a.lockstep)?;
    let node = instance.create_node("injector")?;
    let mut sent = 0;
    match a.topic {
        InjectTopic::Sensor => {
            let svc = services::open_sensor(&node)?;
            let p = services::publisher(&svc, "injector's sensor publisher")?;
            let all = [v; MAX_JOINTS];
            for seq in 0..a.count {
                let s = JointSensorSample {
                    seq,
                    stamp_ns: monotonic_ns(),
                    sim_time_s: v,
                    joint_count: a.joints,
                    status: if a.shutdown { sensor_status::SHUTDOWN } else { 0 },
                    tau_nm: all,
                    motor_angle_rad: all,
                    motor_velocity_rad_s: all,
                    link_angle_rad: all,
                    link_velocity_rad_s: all,
                };
                let l = p.loan_uninit().map_err(|e| anyhow!("loan: {e:?}"))?;
                l.write_payload(s).send().map_err(|e| anyhow!("send: {e:?}"))?;
                sent += 1;
                std::thread::sleep(Duration::from_millis(a.interval_ms));
            }
        }
        InjectTopic::Command => {
            let svc = services::open_command(&node)?;
            let p = services::publisher(&svc, "injector's command publisher")?;
            let ev = services::open_command_event(&node)?;
            let notifier = services::notifier(&ev, "injector's command notifier")?;
            for seq in 0..a.count {
                let flags = if a.shutdown { command_flags::SHUTDOWN } else { 0 };
                let c = MotorCommand {
                    seq,
                    sensor_seq: 0,
                    stamp_ns: monotonic_ns(),
                    joint_count: a.joints,
                    mode: 0,
                    flags,
                    tau_m_nm: [v; MAX_JOINTS],
                };
                let l = p.loan_uninit().map_err(|e| anyhow!("loan: {e:?}"))?;
                l.write_payload(c).send().map_err(|e| anyhow!("send: {e:?}"))?;
                let _ = notifier.notify();
                sent += 1;
                std::thread::sleep(Duration::from_millis(a.interval_ms));
            }
        }
    }
    outln!("inject: sent {sent} {:?} samples to {:?} of instance {:?}", a.kind, a.topic, a.instance);
    Ok(ExitCode::SUCCESS)
}
