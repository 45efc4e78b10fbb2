//! What the controller's real-time cycle allocates, counted: the cycle's own code nothing, and
//! iceoryx2 exactly one small allocation per loaned sample (`loan_uninit` creates an `Rc`), i.e.
//! allocations == loans. A counting global allocator, counting per thread: the plant runs in
//! another thread of this test and is not counted.

use flexjoint_common::alloc_count::{CountingAllocator, allocations_on_this_thread};
use flexjoint_common::config::Config;
use flexjoint_nodes::controller::{self, ControllerOptions, CycleProbe};
use flexjoint_nodes::plant::{self as plant, PlantOptions};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[derive(Default)]
struct AllocProbe {
    at_begin: u64,
    cycles: u64,
    allocs: u64,
    loans: u64,
    cycles_with_extra: u64,
}

impl CycleProbe for AllocProbe {
    fn begin(&mut self) {
        self.at_begin = allocations_on_this_thread();
    }
    fn end(&mut self, loans: u64) {
        let n = allocations_on_this_thread() - self.at_begin;
        self.cycles += 1;
        self.allocs += n;
        self.loans += loans;
        if n != loans {
            self.cycles_with_extra += 1;
        }
    }
}

fn run(lockstep: bool, tag: &str) -> (AllocProbe, u64) {
    run_config(Config::default(), lockstep, tag)
}

fn run_config(mut cfg: Config, lockstep: bool, tag: &str) -> (AllocProbe, u64) {
    cfg.instance = format!("alloc_{tag}_{}", std::process::id()).parse().unwrap();
    cfg.scenario.duration_s = 1.5;
    let plant_cfg = cfg.clone();
    let plant_thread = std::thread::spawn(move || {
        let opts = PlantOptions { lockstep, ..Default::default() };
        plant::run(&plant_cfg, &opts).expect("plant run")
    });
    let mut probe = AllocProbe::default();
    let opts = ControllerOptions { lockstep, trace: cfg.arm.is_none(), ..Default::default() };
    let run = controller::run(&cfg, &opts, &mut probe).expect("controller run");
    plant_thread.join().unwrap();
    let _ = flexjoint_ipc::services::Instance::new(&cfg.instance).unwrap().remove_leftovers();
    assert!(run.report.timing.commands > 1000, "{:?}", run.report);
    (probe, run.report.timing.commands)
}

#[test]
fn each_cycle_allocates_exactly_its_iceoryx2_loans() {
    for (lockstep, tag) in [(false, "rt"), (true, "ls")] {
        let (p, commands) = run(lockstep, tag);
        // Two loans per command (command, state), plus one timing summary per second.
        assert!(p.loans >= 2 * commands && p.loans <= 2 * commands + 3, "{} loans for {commands} commands", p.loans);
        assert_eq!(
            p.allocs, p.loans,
            "{tag}: {} allocations vs {} loans in {} cycles ({} cycles allocated more than they loaned)",
            p.allocs, p.loans, p.cycles, p.cycles_with_extra
        );
    }
}

/// The 7-joint Panda's cycle (gravity by RNEA, the preset's Cartesian impedance with its tip
/// Jacobian and null space, seven PD + DOB joint controllers, the arm samples): the same rule,
/// N = 7, with the outer loop on.
#[test]
fn the_seven_joint_arm_cycle_allocates_exactly_its_iceoryx2_loans() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/panda.toml");
    let cfg = Config::load(Some(std::path::Path::new(path))).expect("config/panda.toml");
    // The preset as it is: held by the Cartesian impedance, its move starting at 0.5 s.
    assert!(cfg.scenario.arm_scenario.cartesian_impedance(), "config/panda.toml runs a Cartesian impedance");
    for (lockstep, tag) in [(false, "arm_rt"), (true, "arm_ls")] {
        let (p, commands) = run_config(cfg.clone(), lockstep, tag);
        assert!(p.loans >= 2 * commands && p.loans <= 2 * commands + 3, "{} loans for {commands} commands", p.loans);
        assert_eq!(
            p.allocs, p.loans,
            "{tag}: {} allocations vs {} loans in {} cycles ({} cycles allocated more than they loaned)",
            p.allocs, p.loans, p.cycles, p.cycles_with_extra
        );
    }
}
