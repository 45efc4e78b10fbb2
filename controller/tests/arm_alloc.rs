//! The arm controller's cycle allocates nothing, for N = 7 and every mode, the gravity model
//! (RNEA on the controller's own `ArmModel`) included.

use flexjoint_arm::{ArmModel, Chain};
use flexjoint_common::alloc_count::{CountingAllocator, allocations_on_this_thread};
use flexjoint_common::config::{Config, ControlMode};
use flexjoint_controller::{ControlCycle, JointsInput};
use std::path::Path;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn the_arm_cycle_allocates_nothing_for_seven_joints() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/panda.toml");
    for mode in ControlMode::ALL {
        let mut cfg = Config::from_file(&path).unwrap();
        cfg.controller.mode = mode;
        let arm = cfg.arm.as_ref().unwrap();
        let model = ArmModel::from_urdf_file(&arm.urdf, &Chain::Auto).unwrap().with_gravity_magnitude(9.81);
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
        assert_eq!(allocations, 0, "{mode}: {allocations} allocations in 2000 cycles");
        assert!(c.gravity_nm().iter().any(|g| g.abs() > 1.0), "the gravity model ran: {:?}", c.gravity_nm());
    }
}
