//! No allocation after construction, for N = 7: every dynamics call and one flexible-arm RK4 step
//! run on preallocated buffers. The counting allocator counts this thread's allocations.

mod support;

use flexjoint_arm::{ArmModel, ArmState, Chain, FlexJointParams, FlexibleArm, NoExternalTorques};
use flexjoint_common::alloc_count::{CountingAllocator, allocations_on_this_thread};
use support::urdf;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Allocations made by `f`.
fn allocations(mut f: impl FnMut()) -> u64 {
    let before = allocations_on_this_thread();
    f();
    allocations_on_this_thread() - before
}

#[test]
fn dynamics_calls_and_rk4_step_allocate_nothing() {
    let model = ArmModel::from_urdf_file(urdf("panda.urdf"), &Chain::Auto).unwrap();
    assert_eq!(model.dof(), 7);
    let mut ws = model.workspace();
    let q = [0.3, 0.6, -0.4, -1.2, 0.5, 1.4, 0.9];
    let qd = [0.5, -0.2, 0.3, 0.1, -0.7, 0.4, 1.0];
    let qdd = [1.0, -2.0, 0.5, 0.0, 3.0, -1.0, 2.0];
    let tau = [5.0, -20.0, 3.0, 10.0, 1.0, -0.5, 0.2];
    let mut out = [0.0; 7];
    // The counter works (it is the global allocator of this binary).
    assert_eq!(allocations(|| drop(std::hint::black_box(vec![1u8]))), 1);

    assert_eq!(
        allocations(|| {
            std::hint::black_box(model.mass_matrix(&mut ws, &q)[(0, 0)]);
        }),
        0,
        "mass matrix"
    );
    assert_eq!(allocations(|| model.gravity_torques(&mut ws, &q, &mut out)), 0, "gravity");
    assert_eq!(allocations(|| model.inverse_dynamics(&mut ws, &q, &qd, &qdd, &mut out)), 0, "inverse dynamics");
    assert_eq!(allocations(|| model.bias_torques(&mut ws, &q, &qd, &mut out)), 0, "bias torques");
    assert_eq!(allocations(|| model.coriolis_torques(&mut ws, &q, &qd, &mut out)), 0, "Coriolis");
    assert_eq!(
        allocations(|| model.forward_dynamics(&mut ws, &q, &qd, &tau, &mut out).unwrap()),
        0,
        "forward dynamics"
    );
    assert_eq!(
        allocations(|| {
            std::hint::black_box(model.kinetic_energy(&mut ws, &q, &qd) + model.potential_energy(&mut ws, &q));
        }),
        0,
        "energies"
    );

    let joint = FlexJointParams {
        gear_ratio: 100.0,
        stiffness_nm_per_rad: 1e4,
        motor_inertia_kgm2: 1e-4,
        motor_damping_nms_per_rad: 1e-3,
        link_damping_nms_per_rad: 0.1,
    };
    let mut arm = FlexibleArm::new(model, vec![joint; 7]).unwrap();
    let mut x = ArmState::at_rest_unloaded(&q, arm.joints());
    let mut dx = ArmState::zeros(7);
    let tau_m = [0.01; 7];
    let disturbance = [0.5, 0.0, -0.3, 0.0, 0.0, 0.2, 0.0];
    // The disturbance hook as a closure: a function of time on the link side, a motor load.
    let mut ext = |t: f64, link: &mut [f64], motor: &mut [f64]| {
        for (l, d) in link.iter_mut().zip(&disturbance) {
            *l = d * (10.0 * t).sin();
        }
        motor[3] = -0.05;
    };
    assert_eq!(allocations(|| arm.derivative(&x, 0.0, &tau_m, &mut ext, &mut dx).unwrap()), 0, "derivative");
    assert_eq!(allocations(|| arm.step(&mut x, 0.0, 1e-4, &tau_m, &mut ext).unwrap()), 0, "RK4 step");
    assert_eq!(allocations(|| arm.step(&mut x, 1e-4, 1e-4, &tau_m, &mut NoExternalTorques).unwrap()), 0, "RK4 step");
    assert_eq!(
        allocations(|| {
            std::hint::black_box(arm.energy(&x).total_j());
        }),
        0,
        "arm energy"
    );
    let mut t = [0.0; 7];
    assert_eq!(allocations(|| arm.joint_torques(&x, &mut t)), 0, "joint torques");
    assert!(x.is_finite());
}
