//! The 7-joint Panda (`config/panda.toml`, issue #18): what one control period costs.
//!
//! - `plant_tick`: the arm plant's work per 1 ms tick in the `plant-sim` process: integrate one
//!   period (10 RK4 steps of 0.1 ms, each four evaluations of the flexible-arm dynamics: RNEA,
//!   CRBA, Cholesky), then read the ground truth: the loads, the coupling torques, the
//!   input-equivalent disturbances and the energy.
//! - `controller_step`: one cycle of the arm's control law: gravity g(q) by RNEA from the
//!   controller's own model, then seven PD + DOB joint controllers.
//! - `simulate_1s`: `flexjoint simulate` of the preset (1 s: 1000 periods, gravity-comp with a
//!   step on joint 4); with `Throughput::Elements(1000)`, periods per second / 1000 = the real-time
//!   factor (target >= 20x).
//!
//! Results and method: BENCHMARKS.md ("The arm").

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use flexjoint_common::config::Config;
use flexjoint_common::samples::PlantTruth;
use flexjoint_controller::{ControlCycle, JointsInput};
use flexjoint_plant_sim::PlantModel;
use flexjoint_sim::arm::ArmPlant;
use flexjoint_sim::setup::load_arm;
use flexjoint_sim::simulate;
use std::hint::black_box;

fn panda() -> Config {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/panda.toml");
    Config::load(Some(std::path::Path::new(path))).expect("config/panda.toml")
}

fn arm(c: &mut Criterion) {
    let cfg = panda();
    let (model, joints) = load_arm(&cfg).expect("the Panda URDF");
    let mut g = c.benchmark_group("arm_panda");

    // Every iteration from the initial state (a fresh clone, not timed): held at rest by
    // tau_m = g/n the arm is in an unstable equilibrium, and millions of periods in a row would
    // carry it into a safety stop, after which `advance` does nothing.
    let plant = ArmPlant::new(&cfg, model.clone(), joints).expect("panda plant");
    let n = plant.dof();
    let mut truth = PlantTruth::default();
    let hold: Vec<f64> = plant.applied_torques().to_vec();
    g.bench_function("plant_tick", |b| {
        b.iter_batched_ref(
            || plant.clone(),
            |p| {
                p.apply(black_box(&hold));
                p.advance(cfg.timing.period_s);
                p.read_truth(&mut truth);
                assert!(p.safety_stop().is_none());
                black_box(&truth);
            },
            BatchSize::SmallInput,
        )
    });

    let mut ctl = ControlCycle::arm(&cfg, model);
    let q: Vec<f64> = cfg.scenario.initial_link_angles_rad.clone();
    let (tau, zero) = (vec![1.0; n], vec![0.0; n]);
    let mut t = 0.0;
    g.bench_function("controller_step", |b| {
        b.iter(|| {
            t += 1e-3;
            let out = ctl.step(black_box(&JointsInput {
                t_s: t,
                tau_nm: &tau,
                link_angle_rad: &q,
                link_velocity_rad_s: &zero,
                motor_velocity_rad_s: &zero,
            }));
            black_box(out[0].tau_m)
        })
    });

    g.throughput(Throughput::Elements(cfg.cycles()));
    g.sample_size(10);
    g.bench_function("simulate_1s", |b| {
        b.iter(|| {
            let r = simulate(black_box(&cfg)).expect("simulate");
            assert!(r.safety_stop.is_none(), "{:?}", r.safety_stop);
            black_box(r.joint_metrics)
        })
    });
    g.finish();
}

criterion_group!(benches, arm);
criterion_main!(benches);
