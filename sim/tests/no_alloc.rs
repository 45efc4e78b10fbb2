//! Proof that the per-cycle code of plant and controller allocates nothing: a counting global
//! allocator, counting per thread (other test threads do not disturb the count).

use flexjoint_common::config::{Config, ControlMode, Discretisation, TorqueRateSource};
use flexjoint_controller::ControlCycle;
use flexjoint_plant_sim::PlantSim;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; only adds a thread-local counter (const-initialised,
// so touching it never allocates).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> u64 {
    let before = ALLOCS.with(|c| c.get());
    f();
    ALLOCS.with(|c| c.get()) - before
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
        (
            ControlMode::Pd,
            Discretisation::Zoh,
            TorqueRateSource::Encoders,
        ),
        (
            ControlMode::PdDob,
            Discretisation::Zoh,
            TorqueRateSource::Encoders,
        ),
        (
            ControlMode::PdDobFf,
            Discretisation::Tustin,
            TorqueRateSource::FilteredDifference,
        ),
    ] {
        let mut cfg = Config::default();
        cfg.controller.mode = mode;
        cfg.controller.discretisation = disc;
        cfg.controller.torque_rate_source = rate;
        cfg.plant.torque_noise_std_nm = 0.01;
        cfg.plant.encoder_counts_per_rev = 1 << 16;
        let mut plant = PlantSim::new(&cfg);
        let mut cycle = ControlCycle::new(&cfg);
        let n = allocations_during(|| {
            for k in 0..5_000u64 {
                let s = plant.sense(k);
                let (cmd, state) = cycle.run(&s, k);
                std::hint::black_box(&state);
                plant.apply(&cmd, 0);
                plant.advance(cfg.timing.period_s);
                std::hint::black_box(plant.truth(k));
            }
        });
        assert_eq!(
            n, 0,
            "{mode:?}/{disc:?}/{rate:?}: {n} allocations in 5000 cycles"
        );
    }
}
