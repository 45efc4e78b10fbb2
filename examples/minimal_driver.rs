//! A minimal joint driver in Rust: the driver contract's lockstep duties (docs/DRIVER.md) on the
//! stack's public API — `flexjoint_ipc::services` opens every port with the contract's QoS in the
//! instance's namespace, `flexjoint_common::samples` are the payloads — around a model. The model
//! here is plant-sim's own (`flexjoint_sim::setup::plant`, so any config runs: the paper's joint
//! or an arm); a driver of a real joint reads its encoders and torque sensors into the sample
//! instead and writes the command's torques to its motor amplifiers.
//!
//! Lockstep keeps it short: no clock, sample k out, the command answering it in, one period of
//! physics. The real-time duties (the absolute 1 kHz grid, the command applied at its arrival, the
//! watchdog) are those of plant-sim's loop, the reference driver (`nodes/src/plant.rs`).
//!
//! ```text
//! cargo build --example minimal_driver
//! cargo run -- launch --lockstep --external-plant -- target/debug/examples/minimal_driver
//! ```
//! (launch passes the instance and config in FLEXJOINT_INSTANCE and FLEXJOINT_CONFIG.)

use anyhow::{Context, Result, bail};
use flexjoint_common::config::Config;
use flexjoint_common::samples::{command_flags, sensor_status};
use flexjoint_ipc::services::{self, Instance, port_qos};
use flexjoint_rt::runner::{Clock, MonotonicClock};
use std::time::{Duration, Instant};

fn main() -> Result<()> {
    // What launch passes; by hand: FLEXJOINT_INSTANCE=lab FLEXJOINT_CONFIG=lab.toml.
    let config = std::env::var_os("FLEXJOINT_CONFIG").map(std::path::PathBuf::from);
    let mut cfg = Config::load(config.as_deref())?;
    if let Ok(name) = std::env::var("FLEXJOINT_INSTANCE") {
        cfg.instance = name.parse().context("FLEXJOINT_INSTANCE")?;
    }
    let subscribers: usize = std::env::var("FLEXJOINT_SENSOR_SUBSCRIBERS").map_or(Ok(2), |v| v.parse())?;

    // 1. The ports, in the instance's namespace, with the contract's QoS (lossless: lockstep).
    let node = Instance::for_mode(&cfg.instance, true)?.create_node("minimal-driver")?;
    let sensor = services::open_sensor(&node)?;
    let sensor_pub = services::publisher(&sensor, "sensor publisher")?;
    let sensor_event = services::notifier(&services::open_sensor_event(&node)?, "sensor notifier")?;
    let command = services::open_command(&node)?;
    let command_sub = services::subscriber(&command, "command subscriber", Some(port_qos::LOOP_INPUT))?;
    let command_event = services::listener(&services::open_command_event(&node)?, "command listener")?;

    // 2. The start handshake: the controller and the logger subscribed, the controller publishing.
    let t = Instant::now();
    while services::subscriber_count(&sensor) < subscribers || services::publisher_count(&command) < 1 {
        if t.elapsed() > Duration::from_secs(30) {
            bail!("the stack of instance {:?} did not connect within 30 s", cfg.instance);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    services::connect(&sensor_pub, "sensor publisher")?;

    // 3. The run: sample k, the command answering it, one period; the last sample says SHUTDOWN.
    let mut plant = flexjoint_sim::setup::plant(&cfg)?;
    let ticks = (cfg.scenario.duration_s / cfg.timing.period_s).round() as u64;
    for k in 0..=ticks {
        plant.set_status(sensor_status::SHUTDOWN, k == ticks);
        let (sample, _truth) = plant.observe(MonotonicClock.now_ns());
        let seq = sample.seq;
        sensor_pub.send_copy(*sample).context("send the sensor sample")?;
        sensor_event.notify().context("notify the sensor event")?;
        if k == ticks || plant.safety_stop().is_some() {
            break;
        }
        // The command answering this sample (or the controller's SHUTDOWN), on the command event.
        let t = Instant::now();
        let cmd = loop {
            if let Some(c) = std::iter::from_fn(|| command_sub.receive().ok().flatten())
                .find(|c| c.sensor_seq == seq || c.flags & command_flags::SHUTDOWN != 0)
            {
                break *c;
            }
            if t.elapsed() > Duration::from_secs(5) {
                bail!("no command answered sample {seq} within 5 s");
            }
            command_event.timed_wait(|_| {}, Duration::from_millis(100)).context("wait for the command event")?;
        };
        if cmd.flags & command_flags::SHUTDOWN != 0 {
            plant.set_status(sensor_status::SHUTDOWN, true);
            let (sample, _) = plant.observe(MonotonicClock.now_ns());
            sensor_pub.send_copy(*sample)?;
            sensor_event.notify()?;
            break;
        }
        plant.apply(&cmd, 0);
        plant.advance(cfg.timing.period_s);
    }
    println!("minimal_driver: {} periods, {} commands rejected", ticks, plant.rejected_commands());
    Ok(())
}
