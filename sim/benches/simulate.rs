//! `simulate` throughput: one 10 s scenario (10 000 control periods: plant + controller in
//! lockstep, rows recorded, metrics computed), PD+DOB step with the default config.
//!
//! Criterion reports the time per 10 s run and, with `Throughput::Elements(10 000)`, control
//! periods per second: divide by 1000 for the real-time factor (simulated seconds per second).
//! Target (issue 8): >= 1000x real time, i.e. a 10 s run in <= 10 ms.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use flexjoint_common::config::{Config, ControlMode};
use flexjoint_sim::simulate;
use std::hint::black_box;

fn throughput(c: &mut Criterion) {
    let mut g = c.benchmark_group("simulate");
    for mode in [ControlMode::Pd, ControlMode::PdDob] {
        let mut cfg = Config::default();
        cfg.controller.mode = mode;
        g.throughput(Throughput::Elements(cfg.cycles()));
        g.bench_function(format!("10s_{}", mode.as_str()), |b| {
            b.iter(|| {
                let r = simulate(black_box(&cfg)).expect("simulate");
                assert!(r.safety_stop.is_none());
                black_box(r.metrics)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, throughput);
criterion_main!(benches);
