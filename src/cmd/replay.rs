//! `flexjoint replay RUN`: the recorded run's sensor samples through the controller again, in
//! process, in the order and cycle the controller saw them (`flexjoint_sim::replay`; what is
//! recorded for it and what it proves: docs/REPLAY.md).
//!
//! - The run's own config: every replayed command must equal the recorded one, bit for bit —
//!   exit 0, or 1 naming the first cycle that differs and by how much.
//! - `--set key=value` / `--config F`: the open-loop what-if — the commands the changed controller
//!   would have sent for these samples, written beside the recorded ones into a new MCAP
//!   (`/replay/motor/command`, `/replay/controller/state`), exit 0.

use super::UsageError;
use anyhow::{Context, Result};
use clap::Args;
use flexjoint_common::config::Config;
use flexjoint_common::params::{self, ParamValue};
use flexjoint_common::samples::{JointSensorSample, MotorCommand, ParameterState, command_flags};
use flexjoint_logger::reader::{RunFile, decode};
use flexjoint_logger::recorder::Topic;
use flexjoint_logger::replay_file;
use flexjoint_sim::replay::{RecordedCycle, Recording, Replay, replay};
use serde_json::json;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

/// Arguments of `flexjoint replay`.
#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recorded run: its .mcap file or its run directory (local or recorded over Zenoh).
    run: PathBuf,
    /// Replay through this config's controller instead of the run's own (the joint count and the
    /// period must stay the run's).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Change a tunable for the replay (`controller.kp=1.5`, `controller.mode=pd`,
    /// `arm.joint[2].kd_s=0.002`; repeatable; the keys of `flexjoint param list`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Where the what-if MCAP goes [default: <run dir>/replay]; with the run's own config, a
    /// replay MCAP is written only when this is given.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the outcome as JSON.
    #[arg(long)]
    json: bool,
}

/// The config to replay through: the run's, or `--config`'s, with every `--set` applied; refused
/// if it changes what a replay cannot (the joints, the period).
fn replay_config(run: &Config, a: &ReplayArgs) -> Result<(Config, Vec<String>)> {
    let mut cfg = match &a.config {
        Some(f) => Config::from_file(f)?,
        None => run.clone(),
    };
    let mut changes: Vec<String> = a.config.iter().map(|f| format!("config {}", f.display())).collect();
    for kv in &a.set {
        let (key, value) =
            kv.split_once('=').ok_or_else(|| UsageError(format!("--set takes KEY=VALUE, not {kv:?}")))?;
        let value = ParamValue::parse_cli(value);
        let (changed, _) =
            params::with_change(&cfg, key, &value).map_err(|e| UsageError(format!("--set {kv}: {e}")))?;
        cfg = changed;
        changes.push(format!("{key} = {value}"));
    }
    if cfg.joint_count() != run.joint_count() {
        return Err(UsageError(format!(
            "the replay's config has {} joint(s), the run {}: a replay cannot change the joint count",
            cfg.joint_count(),
            run.joint_count()
        ))
        .into());
    }
    if cfg.timing.period_s != run.timing.period_s {
        return Err(UsageError(format!(
            "the replay's config has timing.period_s = {}, the run {}: a replay cannot change the period (the samples came at the run's)",
            cfg.timing.period_s, run.timing.period_s
        ))
        .into());
    }
    Ok((cfg, changes))
}

/// The first fields of a `ControllerState`, in its declaration order (CDR decodes a prefix; the
/// test below holds it to the struct).
#[derive(serde::Deserialize)]
struct StateHead {
    seq: u64,
    sensor_seq: u64,
    stamp_ns: u64,
    _joint_count: u64,
    _wake_latency_ns: u64,
    _exec_ns: u64,
    flags: u64,
}

/// The recording's inputs, decoded from the file; (recording, undecodable messages).
fn recording(file: &mut RunFile) -> Result<(Recording, u64)> {
    let mut rec = Recording::default();
    let mut bad = 0;
    file.for_each_message(|topic, _, data| {
        if topic == Topic::Sensor.channel() {
            match decode::<JointSensorSample>(data) {
                Ok(s) => {
                    rec.sensors.insert(s.seq, s);
                }
                Err(_) => bad += 1,
            }
        } else if topic == Topic::ControllerState.channel() {
            // Only the head of the state: which cycle, which sample, its flags (2.6 KB less to
            // decode per cycle).
            match decode::<StateHead>(data) {
                Ok(h) => rec.cycles.push(RecordedCycle {
                    seq: h.seq,
                    sensor_seq: h.sensor_seq,
                    stamp_ns: h.stamp_ns,
                    flags: h.flags,
                }),
                Err(_) => bad += 1,
            }
        } else if topic == Topic::Command.channel() {
            match decode::<MotorCommand>(data) {
                Ok(c) if c.flags & command_flags::SHUTDOWN == 0 => rec.commands.push(c),
                Ok(_) => {}
                Err(_) => bad += 1,
            }
        } else if topic == Topic::Parameters.channel() {
            match decode::<ParameterState>(data) {
                Ok(p) => rec.parameters.push(p),
                Err(_) => bad += 1,
            }
        }
        Ok(())
    })?;
    Ok((rec, bad))
}

/// Run it.
pub fn run(a: ReplayArgs) -> Result<ExitCode> {
    let started = Instant::now();
    let mut file = RunFile::open(&a.run)?;
    let (cfg, changes) = replay_config(&file.cfg, &a)?;
    let read_at = Instant::now();
    let (mut rec, undecodable) = recording(&mut file)?;
    let read_s = read_at.elapsed().as_secs_f64();
    let what_if = !changes.is_empty();
    let keep = what_if || a.out.is_some();
    let r: Replay = replay(&cfg, &mut rec, keep).with_context(|| format!("cannot replay {}", file.name))?;
    let recorded_cycles = rec.cycles.len() as u64;
    let replay_s = started.elapsed().as_secs_f64() - read_s;

    let out_file = match (&a.out, what_if) {
        (Some(dir), _) => Some(dir.join(flexjoint_logger::recorder::MCAP_FILE)),
        (None, true) => {
            let base = flexjoint_logger::reader::resolve(&a.run);
            Some(base.parent().unwrap_or(Path::new(".")).join("replay").join(flexjoint_logger::recorder::MCAP_FILE))
        }
        (None, false) => None,
    };
    if let Some(out) = &out_file {
        let dir = out.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        if out.exists() {
            return Err(UsageError(format!(
                "{} exists: a replay never overwrites a record; give another --out",
                out.display()
            ))
            .into());
        }
        let meta = BTreeMap::from([
            ("source".to_owned(), file.name.clone()),
            ("changes".to_owned(), if changes.is_empty() { "none".to_owned() } else { changes.join("; ") }),
            ("config_toml".to_owned(), cfg.to_toml_string()),
            ("cycles_replayed".to_owned(), r.replayed.to_string()),
            (
                "first_difference_cycle".to_owned(),
                r.first_difference.map_or("none".to_owned(), |d| d.cycle.to_string()),
            ),
        ]);
        replay_file::write(&mut file, out, &r.cycles, meta)?;
        let names = flexjoint_sim::setup::joint_names(&cfg)?;
        let layout = serde_json::to_string_pretty(&flexjoint_logger::layout::with_replay(&names))? + "\n";
        let layout_file = dir.join("layout.json");
        std::fs::write(&layout_file, layout).with_context(|| format!("cannot write {}", layout_file.display()))?;
    }

    let equal = r.first_difference.is_none();
    let complete = r.gap.is_none();
    let diff = r.first_difference.map(|d| {
        json!({
            "cycle": d.cycle,
            "sensor_seq": d.replayed.sensor_seq,
            "joint": d.joint + 1,
            "recorded_nm": d.recorded.tau_m_nm[d.joint],
            "replayed_nm": d.replayed.tau_m_nm[d.joint],
            "abs_nm": d.torque_nm(),
            "recorded_flags": d.recorded.flags,
            "replayed_flags": d.replayed.flags,
        })
    });
    if a.json {
        let v = json!({
            "run": file.name,
            "what_if": what_if,
            "changes": changes,
            "cycles_recorded": recorded_cycles,
            "cycles_replayed": r.replayed,
            "commands_compared": r.compared,
            "commands_differing": r.differing,
            "equal": equal,
            "first_difference": diff,
            "gap": r.gap.as_ref().map(|g| json!({"from_cycle": g.from_cycle, "why": g.why})),
            "retunes": r.retunes,
            "stale_cycles": r.stale_cycles,
            "undecodable_messages": undecodable,
            "out": out_file.as_ref().map(|p| p.display().to_string()),
            "read_s": read_s,
            "replay_s": replay_s,
        });
        super::write_stdout(&format!("{}\n", serde_json::to_string_pretty(&v)?))?;
    } else {
        let mut s = format!(
            "== replay of {}: {} of {} recorded cycles through {} ({} live change(s) at their cycles, {} stale-sensor cycle(s)); read {:.3} s, replayed {:.3} s\n",
            file.name,
            r.replayed,
            recorded_cycles,
            if what_if {
                format!("a changed controller ({})", changes.join("; "))
            } else {
                "the run's own controller".to_owned()
            },
            r.retunes,
            r.stale_cycles,
            read_s,
            replay_s
        );
        if let Some(g) = &r.gap {
            s += &format!(
                "NOT REPRODUCIBLE from cycle {}: {} (every later cycle depends on it); cycles 0 ..= {} replayed\n",
                g.from_cycle,
                g.why,
                g.from_cycle.saturating_sub(1)
            );
        }
        match (&r.first_difference, what_if) {
            (None, false) => {
                s += &format!("every replayed command equals the recorded one, bit for bit ({} compared)\n", r.compared)
            }
            (None, true) => {
                s += &format!("the changed controller sends the recorded commands ({} compared)\n", r.compared)
            }
            (Some(d), false) => {
                s += &format!(
                    "DIFFERS at cycle {} (sensor sample {}): joint {} recorded {:e} Nm, replayed {:e} Nm (|difference| {:e} Nm), flags {:#x} vs {:#x}; {} of {} commands differ\n",
                    d.cycle,
                    d.replayed.sensor_seq,
                    d.joint + 1,
                    d.recorded.tau_m_nm[d.joint],
                    d.replayed.tau_m_nm[d.joint],
                    d.torque_nm(),
                    d.recorded.flags,
                    d.replayed.flags,
                    r.differing,
                    r.compared
                )
            }
            (Some(d), true) => {
                s += &format!(
                    "what-if: the commands differ from cycle {} on ({} of {}); at cycle {}, joint {}: recorded {:.6} Nm, replayed {:.6} Nm. Open loop: the plant did not answer the replayed commands\n",
                    d.cycle,
                    r.differing,
                    r.compared,
                    d.cycle,
                    d.joint + 1,
                    d.recorded.tau_m_nm[d.joint],
                    d.replayed.tau_m_nm[d.joint]
                )
            }
        }
        if let Some(o) = &out_file {
            s += &format!(
                "written {} (the run, plus {} and {}); Foxglove: open it, then Import from file {} (the run's layout with the replayed series)\n",
                o.display(),
                replay_file::REPLAY_COMMAND,
                replay_file::REPLAY_STATE,
                o.with_file_name("layout.json").display()
            );
        }
        if undecodable > 0 {
            s += &format!("WARNING: {undecodable} message(s) did not decode and were left out\n");
        }
        super::write_stdout(&s)?;
    }
    Ok(if (equal || what_if) && complete { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::ControllerState;
    use flexjoint_logger::schema::{Header, encode_cdr};

    #[test]
    fn the_state_head_is_the_head_of_a_recorded_controller_state() {
        let st = ControllerState {
            seq: 11,
            sensor_seq: 7,
            stamp_ns: 123,
            joint_count: 1,
            wake_latency_ns: 5,
            exec_ns: 6,
            flags: command_flags::STALE_SENSOR,
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode_cdr(&Header::at(1), &st, &mut buf).unwrap();
        let h: StateHead = decode(&buf).unwrap();
        assert_eq!((h.seq, h.sensor_seq, h.stamp_ns, h.flags), (11, 7, 123, command_flags::STALE_SENSOR));
    }
}
