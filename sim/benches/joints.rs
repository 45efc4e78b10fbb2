//! What one control period costs as the joint count grows: the paper's joint (N = 1,
//! `config/paper.toml`), the Panda (N = 7, `config/panda.toml`) and the generated 20-joint chain
//! (N = 20, `config/chain20.toml`), through the one stack's types — the code the processes run.
//!
//! - `N/plant_tick`: the plant process's work per 1 ms tick, as `nodes::plant` does it: apply the
//!   command, integrate one period (10 RK4 steps of 0.1 ms; for an arm each of the 40 evaluations
//!   is RNEA + CRBA + Cholesky), then the sensor sample and the ground truth (for an arm: loads,
//!   coupling torques, the input-equivalent disturbances — one more RNEA with the acceleration —
//!   and the energy). Every iteration starts from the initial state (a fresh clone, not timed):
//!   millions of periods of the holding command in a row would carry a floating arm into a safety
//!   stop, after which `advance` does nothing.
//! - `N/forward_dynamics` (arms): one of those evaluations, the rigid-body forward dynamics at the
//!   nominal pose (RNEA for the bias torques, CRBA, a Cholesky solve) — beside Pinocchio's ABA on
//!   the same URDF (`bench/scripts/pinocchio-aba.py`), the algorithmic floor of the tick.
//! - `N/controller_cycle`: `ControlCycle::run` on a sensor sample (every joint's PD + DOB and, for
//!   an arm, the desired torques from the gravity predicted last cycle) then `prepare_next` (the
//!   arm's next RNEA), the controller process's whole cycle without iceoryx2.
//! - `N/command_path`: `ControlCycle::run` alone, timed without the `prepare_next` after it: the
//!   sample-to-command path (for an arm with an impedance, its kinematics predicted off it).
//! - `N/simulate_1s`: `flexjoint simulate` of the preset for 1 s (1000 periods); with
//!   `Throughput::Elements(1000)`, periods per second / 1000 = the real-time factor.
//! - `N/stability_rule`: what the controller's companion thread does for a live parameter change
//!   before it accepts it (issue #25): every joint's loop linearised at each pose the rule checks
//!   (`analysis::arm_joint_loops_at_poses`, the arm's model loaded and its poses found once; the
//!   paper's joint: `joint_loops_of`) and checked stable for every loop delay up to the preset's
//!   `controller.min_delay_margin_s` (`analysis::check_loops`).
//! - `N/rule_poses`: finding those poses (`analysis::rule_poses`: the impedance's equilibria along
//!   a move), once per config, at every process's start.
//!
//! Results and method: BENCHMARKS.md ("One stack for N joints").

use criterion::measurement::WallTime;
use criterion::{BatchSize, BenchmarkGroup, Criterion, Throughput, criterion_group, criterion_main};
use flexjoint_common::config::Config;
use flexjoint_common::samples::MotorCommand;
use flexjoint_plant_sim::{JointPlant, Plant, PlantModel};
use flexjoint_sim::arm::ArmPlant;
use flexjoint_sim::{analysis, setup, simulate};
use std::hint::black_box;

fn preset(name: &str) -> Config {
    let path = format!("{}/../config/{name}", env!("CARGO_MANIFEST_DIR"));
    let mut cfg = Config::load(Some(std::path::Path::new(&path))).unwrap_or_else(|e| panic!("{path}: {e}"));
    cfg.scenario.duration_s = 1.0;
    cfg
}

fn joints(c: &mut Criterion) {
    for name in ["paper.toml", "panda.toml", "chain20.toml"] {
        let mut cfg = preset(name);
        let mut g = c.benchmark_group(format!("N{}", cfg.joint_count()));
        // The typed models (the process steps them boxed, `setup::plant`): a clone per iteration.
        if cfg.arm.is_some() {
            // The Panda's step lets the floating arm reach a limit within 1 s; hold it instead.
            cfg.scenario.arm_step_joint = None;
            let (model, joints) = setup::load_arm(&cfg).expect("the preset's URDF");
            // One of the plant tick's 40 evaluations: the rigid-body forward dynamics alone (the
            // figure to set beside Pinocchio's ABA, bench/scripts/pinocchio-aba.py).
            let n = model.dof();
            let (q, qd, tau) = (cfg.nominal_pose_rad(), vec![0.3; n], vec![1.0; n]);
            let (mut ws, mut qdd) = (model.workspace(), vec![0.0; n]);
            g.bench_function("forward_dynamics", |b| {
                b.iter(|| {
                    model.forward_dynamics(&mut ws, black_box(&q), black_box(&qd), black_box(&tau), &mut qdd).unwrap();
                    black_box(qdd[0])
                })
            });
            bench(&mut g, &cfg, Plant::new(ArmPlant::new(&cfg, model, joints).expect("the preset's arm")));
        } else {
            bench(&mut g, &cfg, Plant::new(JointPlant::new(&cfg)));
        }
        let model = cfg.arm.as_ref().map(|_| setup::load_arm(&cfg).expect("the preset's URDF").0);
        g.throughput(Throughput::Elements(1));
        let poses = model.as_ref().map(|m| analysis::rule_poses(&cfg, m).expect("the preset's poses"));
        g.bench_function("stability_rule", |b| {
            b.iter(|| {
                let loops = match (&model, &poses) {
                    (Some(m), Some(p)) => analysis::arm_joint_loops_at_poses(black_box(&cfg), m, p),
                    _ => analysis::joint_loops_of(black_box(&cfg), None).expect("the paper's joint"),
                };
                analysis::check_loops(&loops, cfg.controller.mode, cfg.controller.min_delay_margin_s, "bench")
                    .expect("the preset's gains pass")
            })
        });
        if let Some(m) = &model {
            g.bench_function("rule_poses", |b| {
                b.iter(|| analysis::rule_poses(black_box(&cfg), m).expect("the preset's poses"))
            });
        }
        g.finish();
    }
}

fn bench<M: PlantModel + Clone>(g: &mut BenchmarkGroup<WallTime>, cfg: &Config, plant: Plant<M>) {
    let n = cfg.joint_count();
    // The command that holds the initial state (zero for the paper's joint, g/n for an arm).
    let hold = MotorCommand {
        joint_count: n as u64,
        tau_m_nm: plant.clone().truth(0).tau_m_applied_nm,
        ..MotorCommand::default()
    };
    let period_s = cfg.timing.period_s;
    g.bench_function("plant_tick", |b| {
        b.iter_batched_ref(
            || plant.clone(),
            |p| {
                p.apply(black_box(&hold), 0);
                p.advance(period_s);
                black_box(p.observe(1));
                assert!(p.safety_stop().is_none());
            },
            BatchSize::SmallInput,
        )
    });

    let mut cycle = setup::control_cycle(cfg).expect("the preset's controller");
    let mut sample = *plant.clone().sense(0);
    g.bench_function("controller_cycle", |b| {
        b.iter(|| {
            sample.sim_time_s += period_s;
            let (cmd, state) = cycle.run(black_box(&sample), 0);
            black_box((cmd.tau_m_nm[0], state.u_nm[0]));
            cycle.prepare_next();
        })
    });

    // The sample-to-command path alone (`run`), what the loop's latency is made of: the work
    // `prepare_next` does after the command (gravity, an impedance's kinematics) left out.
    let mut cycle = setup::control_cycle(cfg).expect("the preset's controller");
    let mut sample = *plant.clone().sense(0);
    g.bench_function("command_path", |b| {
        b.iter_custom(|iters| {
            let mut spent = std::time::Duration::ZERO;
            for _ in 0..iters {
                sample.sim_time_s += period_s;
                let t = std::time::Instant::now();
                let (cmd, state) = cycle.run(black_box(&sample), 0);
                black_box((cmd.tau_m_nm[0], state.u_nm[0]));
                spent += t.elapsed();
                cycle.prepare_next();
            }
            spent
        })
    });

    g.throughput(Throughput::Elements(cfg.cycles()));
    g.sample_size(10);
    g.bench_function("simulate_1s", |b| {
        b.iter(|| {
            let r = simulate(black_box(cfg)).expect("simulate");
            assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
            black_box(r.joint_metrics)
        })
    });
}

criterion_group!(benches, joints);
criterion_main!(benches);
