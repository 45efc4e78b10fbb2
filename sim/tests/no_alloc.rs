//! Proof that the per-cycle code of plant and controller allocates nothing: a counting global
//! allocator, counting per thread (other test threads do not disturb the count).

use flexjoint_common::alloc_count::{CountingAllocator, allocations_on_this_thread};
use flexjoint_common::config::{Config, ControlMode, Discretisation, TorqueRateSource};
use flexjoint_controller::ControlCycle;
use flexjoint_plant_sim::{JointPlant, Plant};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_during(f: impl FnOnce()) -> u64 {
    let before = allocations_on_this_thread();
    f();
    allocations_on_this_thread() - before
}

#[test]
fn the_counter_sees_an_allocation() {
    let n = allocations_during(|| {
        std::hint::black_box(vec![1u8; 16]);
    });
    assert_eq!(n, 1);
}

#[test]
fn plant_and_controller_cycles_allocate_nothing() {
    for (mode, disc, rate) in [
        (ControlMode::Pd, Discretisation::Zoh, TorqueRateSource::Encoders),
        (ControlMode::PdDob, Discretisation::Zoh, TorqueRateSource::Encoders),
        (ControlMode::PdDobFf, Discretisation::Tustin, TorqueRateSource::FilteredDifference),
    ] {
        let mut cfg = Config::default();
        cfg.controller.mode = mode;
        cfg.controller.discretisation = disc;
        cfg.controller.torque_rate_source = rate;
        cfg.plant.torque_noise_std_nm = 0.01;
        cfg.plant.encoder_counts_per_rev = 1 << 16;
        let mut plant = Plant::new(JointPlant::new(&cfg));
        let mut cycle = ControlCycle::paper(&cfg);
        let n = allocations_during(|| {
            for k in 0..5_000u64 {
                let s = plant.sense(k);
                let (cmd, state) = cycle.run(s, k);
                std::hint::black_box(&state);
                plant.apply(cmd, 0);
                plant.advance(cfg.timing.period_s);
                std::hint::black_box(plant.truth(k));
            }
        });
        assert_eq!(n, 0, "{mode:?}/{disc:?}/{rate:?}: {n} allocations in 5000 cycles");
    }
}
