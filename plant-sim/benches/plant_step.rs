//! The plant simulator's work per control period: `FlexibleJoint::advance` over one period
//! (10 RK4 steps of 100 us with the default config) and one single RK4 step, plus the whole
//! `Plant` tick (sense + apply + advance) that the real-time plant does every millisecond.
//! The joint runs open loop at zero motor torque under the default 10 Hz disturbance (bounded);
//! each benchmark checks afterwards that no safety stop cut the integration short.

use criterion::{Criterion, criterion_group, criterion_main};
use flexjoint_common::config::Config;
use flexjoint_common::samples::MotorCommand;
use flexjoint_plant_sim::{JointPlant, Plant};
use std::hint::black_box;

fn plant(c: &mut Criterion) {
    let cfg = Config::default();
    let period = cfg.timing.period_s;
    let h = cfg.plant.integration_step_s;
    let mut g = c.benchmark_group("plant");
    let mut plant = Plant::new(JointPlant::new(&cfg));
    g.bench_function("advance_one_period", |b| {
        b.iter(|| {
            plant.advance(black_box(period));
        })
    });
    // A safety stop would end the integration and make the figure meaningless.
    assert!(plant.safety_stop().is_none(), "the benchmarked plant stopped: {:?}", plant.safety_stop());
    let mut plant = Plant::new(JointPlant::new(&cfg));
    g.bench_function("advance_one_rk4_step", |b| {
        b.iter(|| {
            plant.advance(black_box(h));
        })
    });
    assert!(plant.safety_stop().is_none(), "the benchmarked plant stopped: {:?}", plant.safety_stop());
    let mut plant = Plant::new(JointPlant::new(&cfg));
    let mut seq = 0u64;
    g.bench_function("tick_sense_apply_advance", |b| {
        b.iter(|| {
            seq += 1;
            let sensor_seq = black_box(plant.sense(seq)).seq;
            let cmd = MotorCommand {
                seq,
                sensor_seq,
                joint_count: 1,
                tau_m_nm: black_box([0.0; 32]),
                ..MotorCommand::default()
            };
            plant.apply(&cmd, 0);
            plant.advance(period);
        })
    });
    assert!(plant.safety_stop().is_none(), "the benchmarked plant stopped: {:?}", plant.safety_stop());
    g.finish();
}

criterion_group!(benches, plant);
criterion_main!(benches);
