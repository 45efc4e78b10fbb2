//! `TorqueController::step()`: one control law evaluation (reference, PD, DOB, saturation), the
//! work the 1 kHz loop does per cycle apart from IPC. Target (issue 8): PD+DOB under 200 ns.
//!
//! The input changes every iteration (a torque ramp, through `black_box`), so nothing is folded
//! away; the controller state carries over between iterations as in the real loop.

use criterion::{Criterion, criterion_group, criterion_main};
use flexjoint_common::config::{Config, ControlMode};
use flexjoint_controller::{ControlInput, TorqueController};
use std::hint::black_box;

fn step(c: &mut Criterion) {
    let mut g = c.benchmark_group("controller_step");
    for mode in [ControlMode::Pd, ControlMode::PdDob, ControlMode::PdDobFf] {
        let mut cfg = Config::default();
        cfg.controller.mode = mode;
        let mut ctl = TorqueController::new(&cfg);
        let mut k = 0u64;
        g.bench_function(mode.as_str(), |b| {
            b.iter(|| {
                k += 1;
                let t = k as f64 * 1e-3;
                let input = ControlInput {
                    t_s: t,
                    tau_nm: black_box(1.0 + 1e-6 * (k % 1000) as f64),
                    motor_velocity_rad_s: black_box(0.01),
                    link_velocity_rad_s: black_box(0.0),
                };
                black_box(ctl.step(black_box(&input)))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, step);
criterion_main!(benches);
