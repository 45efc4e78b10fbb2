//! Replay: a recorded run's inputs through the controller again, in the order and the cycle the
//! controller saw them (`flexjoint replay`, docs/REPLAY.md).
//!
//! Why it can be exact: the controller is a deterministic function of the calls made on its
//! [`ControlCycle`] — `run` on a sensor sample, `stale_command` (then `restart`) when the sensor
//! went stale, `apply_staged` of a live parameter change at a cycle boundary, `prepare_next`
//! after each answered sample — and the record holds every one of them: one `/controller/state`
//! per cycle that commanded (its `seq`, the `sensor_seq` it answered, `STALE_SENSOR` in its
//! flags), every `/joint/sensor` sample as the controller received it (the f64 values round-trip
//! exactly through CDR), and every applied live change with the first cycle it shaped
//! (`/controller/parameters`, `applied_cycle`). Cycles without a new sample change nothing and
//! are in the record as nothing. So the same config replays the same commands, bit for bit;
//! another config gives the open-loop what-if: the commands those gains would have sent for the
//! samples this run produced (not the run those gains would have produced — the plant does not
//! answer a replay).

use crate::setup::{self, SetupError};
use flexjoint_common::config::Config;
use flexjoint_common::params;
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, MotorCommand, ParameterState, command_flags, param_status,
};
use flexjoint_controller::ControlCycle;
use std::collections::HashMap;

/// One recorded cycle that commanded: what the controller did in it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecordedCycle {
    /// The cycle's command `seq` (0, 1, ... with every cycle that commanded).
    pub seq: u64,
    /// The sensor sample it answered (a stale cycle: the last one seen).
    pub sensor_seq: u64,
    /// Its publication time [ns] (given to the replayed command).
    pub stamp_ns: u64,
    /// Its flags (`STALE_SENSOR`: the zero command of a stale sensor).
    pub flags: u64,
}

impl From<&ControllerState> for RecordedCycle {
    fn from(s: &ControllerState) -> Self {
        Self { seq: s.seq, sensor_seq: s.sensor_seq, stamp_ns: s.stamp_ns, flags: s.flags }
    }
}

/// What a recorded run gives the replay.
#[derive(Debug, Default)]
pub struct Recording {
    /// Every sensor sample in the record, by `seq`.
    pub sensors: HashMap<u64, JointSensorSample>,
    /// Every recorded cycle, in the file's order (sorted by `seq` by [`replay`]).
    pub cycles: Vec<RecordedCycle>,
    /// The recorded commands (a SHUTDOWN command, which answers no sample, is left out).
    pub commands: Vec<MotorCommand>,
    /// The recorded parameter states (the applied live changes among them).
    pub parameters: Vec<ParameterState>,
}

/// A cycle whose replayed command differs from the recorded one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Difference {
    /// The command's `seq`.
    pub cycle: u64,
    /// The joint whose torque differs most (0-based), if a torque differs.
    pub joint: usize,
    /// The recorded command.
    pub recorded: MotorCommand,
    /// The replayed command.
    pub replayed: MotorCommand,
}

impl Difference {
    /// |replayed − recorded| torque of [`Self::joint`] [Nm].
    pub fn torque_nm(&self) -> f64 {
        (self.replayed.tau_m_nm[self.joint] - self.recorded.tau_m_nm[self.joint]).abs()
    }
}

/// Where the record stops being reproducible: a cycle, or the sample it answered, is missing.
#[derive(Debug, Clone, PartialEq)]
pub struct Gap {
    /// The first cycle that cannot be replayed (every later one depends on it).
    pub from_cycle: u64,
    /// Why.
    pub why: String,
}

/// The replay of a recording.
#[derive(Debug)]
pub struct Replay {
    /// Cycles replayed (every reproducible one).
    pub replayed: u64,
    /// The replayed command and controller state of every reproducible cycle, in order (kept only
    /// when asked for: 3 KB a cycle).
    pub cycles: Vec<(MotorCommand, ControllerState)>,
    /// Commands compared with a recorded one (the others were not in the record).
    pub compared: u64,
    /// The first replayed command that is not the recorded one (bits of every torque, flags,
    /// mode, seq, the sample answered), if any.
    pub first_difference: Option<Difference>,
    /// The replayed commands that differ from the recorded ones.
    pub differing: u64,
    /// Where the record has a hole the replay cannot cross, if it has one.
    pub gap: Option<Gap>,
    /// Live parameter changes applied at their cycles.
    pub retunes: usize,
    /// Stale-sensor cycles replayed (zero commands, then a bumpless restart).
    pub stale_cycles: u64,
}

/// Why a recording cannot be replayed at all.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The config's controller cannot be built.
    #[error(transparent)]
    Setup(#[from] SetupError),
    /// The record has no control cycle.
    #[error("the run holds no control cycle (no /controller/state message): nothing to replay")]
    NoCycles,
    /// A recorded live change cannot be applied to the replay's config.
    #[error("the live change applied at cycle {cycle} ({key}) cannot be replayed: {why}")]
    Change {
        /// Its first cycle.
        cycle: u64,
        /// Its key.
        key: String,
        /// Why.
        why: String,
    },
}

/// The live changes of the record, as (first cycle, the key's name, its new value), in the order
/// the controller applied them.
fn live_changes(cfg: &Config, parameters: &[ParameterState]) -> Vec<(u64, String, params::ParamValue)> {
    let mut applied: Vec<&ParameterState> =
        parameters.iter().filter(|p| p.status == param_status::STATUS_APPLIED && p.request_id != 0).collect();
    applied.sort_by_key(|p| (p.applied_cycle, p.seq));
    applied
        .into_iter()
        .filter_map(|p| {
            let key =
                params::tunables(cfg).into_iter().find(|k| k.tunable.code == p.key && k.state_joint() == p.joint)?;
            Some((p.applied_cycle, key.to_string(), key.in_state(p)))
        })
        .collect()
}

/// Whether two commands are the same answer: every field but the publication time, torques by
/// their bits (so a NaN equals itself and -0.0 differs from 0.0).
fn same(a: &MotorCommand, b: &MotorCommand) -> bool {
    let n = (a.joint_count as usize).min(a.tau_m_nm.len());
    (a.seq, a.sensor_seq, a.joint_count, a.mode, a.flags) == (b.seq, b.sensor_seq, b.joint_count, b.mode, b.flags)
        && a.tau_m_nm[..n].iter().zip(&b.tau_m_nm[..n]).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// Replay `rec` through the controller of `cfg` (the run's own config, or one with changed gains
/// or mode), the run's live changes applied at their cycles on top of it; `keep`: keep every
/// replayed command and state in [`Replay::cycles`] (for a what-if record).
pub fn replay(cfg: &Config, rec: &mut Recording, keep: bool) -> Result<Replay, ReplayError> {
    let mut cycle: ControlCycle = setup::control_cycle(cfg)?;
    rec.cycles.sort_by_key(|c| c.seq);
    rec.cycles.dedup_by_key(|c| c.seq);
    if rec.cycles.is_empty() {
        return Err(ReplayError::NoCycles);
    }
    let recorded: HashMap<u64, &MotorCommand> = rec.commands.iter().map(|c| (c.seq, c)).collect();
    let changes = live_changes(cfg, &rec.parameters);
    let mut next_change = 0;
    let mut running = cfg.clone();
    let mut out = Replay {
        replayed: 0,
        cycles: Vec::with_capacity(if keep { rec.cycles.len() } else { 0 }),
        compared: 0,
        first_difference: None,
        differing: 0,
        gap: None,
        retunes: 0,
        stale_cycles: 0,
    };
    for (expected, c) in (0u64..).zip(&rec.cycles) {
        if c.seq != expected {
            out.gap = Some(Gap {
                from_cycle: expected,
                why: format!("cycles {expected} ..= {} are not in the record", c.seq - 1),
            });
            break;
        }
        // The live changes that first shaped this cycle, swapped in at its boundary.
        while let Some((at, key, value)) = changes.get(next_change).filter(|(at, ..)| *at <= c.seq) {
            let err = |why: String| ReplayError::Change { cycle: *at, key: key.clone(), why };
            let (candidate, k) = params::with_change(&running, key, value).map_err(|e| err(e.to_string()))?;
            let joints: Vec<usize> = match k.joint {
                Some(i) => vec![i],
                None => (0..cycle.joints()).collect(),
            };
            for i in joints {
                let built = cycle.specs().build(&candidate, i);
                cycle.stage(i, built);
            }
            cycle.apply_staged();
            cycle.set_step_nm(candidate.scenario.step_nm);
            running = candidate;
            out.retunes += 1;
            next_change += 1;
        }
        let (cmd, st) = if c.flags & command_flags::STALE_SENSOR != 0 {
            out.stale_cycles += 1;
            let (cmd, st) = cycle.stale_command(c.sensor_seq, c.stamp_ns);
            let answer = (*cmd, *st);
            cycle.restart();
            answer
        } else {
            let Some(s) = rec.sensors.get(&c.sensor_seq) else {
                out.gap = Some(Gap {
                    from_cycle: c.seq,
                    why: format!("the sensor sample {} it answered is not in the record", c.sensor_seq),
                });
                break;
            };
            let (cmd, st) = cycle.run(s, c.stamp_ns);
            let answer = (*cmd, *st);
            cycle.prepare_next();
            answer
        };
        if let Some(r) = recorded.get(&cmd.seq) {
            out.compared += 1;
            if !same(r, &cmd) {
                out.differing += 1;
                if out.first_difference.is_none() {
                    let n = (cmd.joint_count as usize).min(cmd.tau_m_nm.len());
                    let joint = (0..n)
                        .max_by(|&a, &b| {
                            let d = |i: usize| (cmd.tau_m_nm[i] - r.tau_m_nm[i]).abs();
                            d(a).total_cmp(&d(b))
                        })
                        .unwrap_or(0);
                    out.first_difference = Some(Difference { cycle: cmd.seq, joint, recorded: **r, replayed: cmd });
                }
            }
        }
        out.replayed += 1;
        if keep {
            out.cycles.push((cmd, st));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::samples::per_joint;

    /// A recording made by running the controller itself on a fixed input: sample k has the
    /// torque sin(k / 50); cycles 30..=35 are stale (no sample), a live Kp change shapes cycle 60.
    fn recorded_run(cfg: &Config) -> Recording {
        let mut cycle = setup::control_cycle(cfg).unwrap();
        let mut rec = Recording::default();
        let mut seq = 0;
        for k in 0..100u64 {
            if (30..=35).contains(&k) {
                let (cmd, st) = cycle.stale_command(29, k);
                rec.cycles.push(st.into());
                rec.commands.push(*cmd);
                cycle.restart();
                continue;
            }
            if k == 60 {
                let (changed, _) = params::with_change(cfg, "controller.kp", &params::ParamValue::Number(0.5)).unwrap();
                let built = cycle.specs().build(&changed, 0);
                cycle.stage(0, built);
                cycle.apply_staged();
                rec.parameters.push(ParameterState {
                    seq: 1,
                    request_id: 7,
                    status: param_status::STATUS_APPLIED,
                    key: params::parse("controller.kp").unwrap().tunable.code,
                    applied_cycle: cycle.commands_issued(),
                    ..params::state_of(&changed)
                });
            }
            let s = JointSensorSample {
                seq,
                sim_time_s: k as f64 * 1e-3,
                joint_count: 1,
                tau_nm: per_joint(&[(k as f64 / 50.0).sin()]),
                ..Default::default()
            };
            seq += 1;
            rec.sensors.insert(s.seq, s);
            let (cmd, st) = cycle.run(&s, k);
            rec.cycles.push(st.into());
            rec.commands.push(*cmd);
            cycle.prepare_next();
        }
        rec
    }

    #[test]
    fn the_same_config_replays_every_command_bit_for_bit_stalls_and_live_changes_included() {
        let cfg = Config::default();
        let mut rec = recorded_run(&cfg);
        let r = replay(&cfg, &mut rec, true).unwrap();
        assert_eq!(r.cycles.len(), 100);
        assert_eq!(r.compared, 100);
        assert_eq!(r.first_difference, None);
        assert_eq!((r.retunes, r.stale_cycles, r.gap.clone()), (1, 6, None));
    }

    #[test]
    fn without_the_live_change_the_replay_differs_from_its_cycle_on() {
        let cfg = Config::default();
        let mut rec = recorded_run(&cfg);
        let at = rec.parameters[0].applied_cycle;
        rec.parameters.clear();
        let r = replay(&cfg, &mut rec, true).unwrap();
        assert_eq!(r.first_difference.map(|d| d.cycle), Some(at), "the first cycle the change shaped");
    }

    #[test]
    fn other_gains_differ_from_the_first_cycle_and_a_gap_stops_the_replay_where_it_starts() {
        let cfg = Config::default();
        let mut rec = recorded_run(&cfg);
        let (stiffer, _) = params::with_change(&cfg, "controller.kp", &params::ParamValue::Number(1.5)).unwrap();
        let r = replay(&stiffer, &mut rec, false).unwrap();
        let d = r.first_difference.expect("other gains, other commands");
        assert_eq!(d.cycle, 0, "the step's error meets the other Kp at once");
        assert!(d.torque_nm() > 0.0);
        assert_eq!(
            r.differing,
            r.compared - r.stale_cycles,
            "and every later one but the zero commands of a stale sensor"
        );
        // A hole in the record: cycles 40..=44 lost.
        let mut rec = recorded_run(&cfg);
        rec.cycles.retain(|c| !(40..=44).contains(&c.seq));
        let r = replay(&cfg, &mut rec, true).unwrap();
        assert_eq!(r.cycles.len(), 40);
        assert_eq!(r.gap.map(|g| g.from_cycle), Some(40));
        assert_eq!(r.first_difference, None);
    }
}
