//! The arm controller's cycle allocates nothing, for N = 7 and every mode, the gravity model
//! (RNEA on the controller's own `ArmModel`) included, with every impedance outer loop on (the
//! preset's Cartesian move with its null space, and a joint move), from the first sample on.

use flexjoint_arm::{ArmModel, Chain};
use flexjoint_common::alloc_count::{CountingAllocator, allocations_on_this_thread};
use flexjoint_common::config::{ArmScenario, Config, ControlMode};
use flexjoint_controller::{ControlCycle, JointsInput, OuterLoop};
use std::path::Path;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn the_arm_cycle_allocates_nothing_for_seven_joints() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml");
    let scenarios = [ArmScenario::CartesianMove, ArmScenario::JointMove];
    for (mode, scenario) in ControlMode::ALL.into_iter().flat_map(|m| scenarios.map(|s| (m, s))) {
        let mut cfg = Config::from_file(&path).unwrap();
        cfg.controller.mode = mode;
        if scenario == ArmScenario::JointMove {
            cfg.scenario.arm_scenario = scenario;
            cfg.scenario.tip_move_m.clear();
            cfg.scenario.target_link_angles_rad = cfg.nominal_pose_rad().iter().map(|q| q + 0.1).collect();
            for j in &mut cfg.arm.as_mut().unwrap().joints {
                j.impedance_stiffness_nm_per_rad = Some(100.0);
            }
            cfg.validate().unwrap();
        }
        let arm = cfg.arm.as_ref().unwrap();
        let model = ArmModel::from_urdf_file(&arm.urdf, &Chain::ToTip(arm.tip_link.clone()))
            .unwrap()
            .with_gravity_magnitude(9.81);
        let mut c = ControlCycle::arm(&cfg, model);
        assert_eq!(c.joints(), 7);
        let (mut tau, mut q, mut dq, mut dth) = ([0.0; 7], [0.0; 7], [0.0; 7], [0.0; 7]);
        let mut sum = 0.0;
        let before = allocations_on_this_thread();
        for k in 0..2000 {
            let t = k as f64 * 1e-3;
            for i in 0..7 {
                let p = i as f64;
                q[i] = 0.3 * (t * (1.0 + p)).sin() - 0.1 * p;
                dq[i] = 0.3 * (1.0 + p) * (t * (1.0 + p)).cos();
                dth[i] = 100.0 * dq[i] + (7.0 * t + p).sin();
                tau[i] = 5.0 * (3.0 * t + p).cos();
            }
            if k == 1000 {
                q[2] = f64::NAN; // a rejected sample: held outputs, still no allocation
                c.restart();
            }
            let x = JointsInput {
                t_s: t,
                tau_nm: &tau,
                link_angle_rad: &q,
                link_velocity_rad_s: &dq,
                motor_velocity_rad_s: &dth,
            };
            sum += c.step(&x).iter().map(|o| o.tau_m).sum::<f64>();
            // The next sample's gravity, as the process computes it once the command is out.
            c.prepare_next();
        }
        let allocations = allocations_on_this_thread() - before;
        assert!(sum.is_finite());
        assert_eq!(allocations, 0, "{mode}, {}: {allocations} allocations in 2000 cycles", scenario.as_str());
        let OuterLoop::Gravity(g) = c.outer() else { panic!("an arm's outer loop is gravity compensation") };
        let impedance = g.impedance().expect("the impedance ran");
        assert!(impedance.tip_ref_m().norm() > 0.1, "a tip reference: {}", impedance.tip_ref_m());
        assert!(c.gravity_nm().iter().any(|g| g.abs() > 1.0), "the gravity model ran: {:?}", c.gravity_nm());
    }
}
