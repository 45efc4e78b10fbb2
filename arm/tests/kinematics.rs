//! The tip's forward kinematics and Jacobian against facts that do not come from their code: the
//! two-link arm's textbook formulas, the derivative of the pose by finite differences; and the
//! contact plane's force against the gradient of its energy and the conservation of the total
//! energy through an impact. (Pinocchio's `framesForwardKinematics` and `computeFrameJacobian`
//! are the independent check of the Panda, in `tests/pinocchio.rs`.)

mod support;

use flexjoint_arm::{ArmModel, ArmState, Chain, ContactPlane, FlexJointParams, FlexibleArm, NoExternalTorques};
use nalgebra::{Matrix3, Vector3};
use support::{Rng, urdf};

const L1: f64 = 0.5;
const L2: f64 = 0.5;

fn two_link_to_tip() -> ArmModel {
    ArmModel::from_urdf_file(urdf("two-link.urdf"), &Chain::ToTip("tip".into())).unwrap()
}

#[test]
fn the_two_link_tip_is_where_the_textbook_puts_it() {
    let model = two_link_to_tip();
    assert_eq!(model.tip_link(), "tip");
    assert_eq!(model.tip_offset().pos, Vector3::new(L2, 0.0, 0.0));
    let mut ws = model.workspace();
    let mut rng = Rng::new(7);
    for _ in 0..20 {
        let q = [rng.uniform(-3.0, 3.0), rng.uniform(-2.5, 2.5)];
        // The arm moves in the base's x-z plane (urdf comment): x along the link at q = 0, z up.
        let (c1, s1, c12, s12) = (q[0].cos(), q[0].sin(), (q[0] + q[1]).cos(), (q[0] + q[1]).sin());
        let (tip, j) = model.tip_jacobian(&mut ws, &q);
        let want = Vector3::new(L1 * c1 + L2 * c12, 0.0, L1 * s1 + L2 * s12);
        assert!((tip.pos - want).norm() < 1e-14, "q {q:?}: {} vs {want}", tip.pos);
        // dx/dq1 = -(l1 s1 + l2 s12), dx/dq2 = -l2 s12; dz/dq1 = l1 c1 + l2 c12, dz/dq2 = l2 c12;
        // both axes are the base's -y.
        let want_j = [
            [-(L1 * s1 + L2 * s12), -L2 * s12],
            [0.0, 0.0],
            [L1 * c1 + L2 * c12, L2 * c12],
            [0.0, 0.0],
            [-1.0, -1.0],
            [0.0, 0.0],
        ];
        for (r, row) in want_j.iter().enumerate() {
            for (c, w) in row.iter().enumerate() {
                assert!((j[(r, c)] - w).abs() < 1e-14, "J[{r},{c}] at {q:?}: {} vs {w}", j[(r, c)]);
            }
        }
    }
}

/// The angle-axis vector of a small rotation R (its log map), for finite differences.
fn rotation_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5
}

#[test]
fn the_panda_tip_jacobian_is_the_derivative_of_its_pose() {
    let model = ArmModel::from_urdf_file(urdf("panda.urdf"), &Chain::Auto).unwrap();
    let mut ws = model.workspace();
    let mut rng = Rng::new(11);
    let h = 1e-6;
    for _ in 0..10 {
        let q: Vec<f64> = model.joints().iter().map(|j| rng.uniform(j.limits.lower_rad, j.limits.upper_rad)).collect();
        let (tip, j) = model.tip_jacobian(&mut ws, &q);
        let j = j.clone();
        for c in 0..model.dof() {
            let (mut qp, mut qm) = (q.clone(), q.clone());
            qp[c] += h;
            qm[c] -= h;
            let (p, m) = (model.tip_pose(&mut ws, &qp), model.tip_pose(&mut ws, &qm));
            let dv = (p.pos - m.pos) / (2.0 * h);
            // R(q + h e_c) R(q - h e_c)^T = exp([w]x 2h), w the angular column.
            let dw = rotation_vector(&(p.rot * m.rot.transpose())) / (2.0 * h);
            for r in 0..3 {
                assert!((j[(r, c)] - dv[r]).abs() < 1e-8, "linear J[{r},{c}]: {} vs {}", j[(r, c)], dv[r]);
                assert!((j[(r + 3, c)] - dw[r]).abs() < 1e-8, "angular J[{r},{c}]: {} vs {}", j[(r + 3, c)], dw[r]);
            }
        }
        // The rotation stays a rotation.
        assert!((tip.rot * tip.rot.transpose() - Matrix3::identity()).norm() < 1e-12);
    }
}

const JOINT: FlexJointParams = support::UNDAMPED_JOINT;

/// The two-link arm to its tip, with a floor at z = `floor_m` of stiffness k and damping c.
fn two_link_over_floor(floor_m: f64, k: f64, c: f64) -> FlexibleArm {
    let mut arm = FlexibleArm::new(two_link_to_tip(), vec![JOINT; 2]).unwrap();
    arm.set_contact(Some(ContactPlane::new([0.0, 0.0, 1.0], [0.0, 0.0, floor_m], k, c).unwrap()));
    arm
}

#[test]
fn the_contact_torque_is_the_gradient_of_the_planes_energy() {
    // Without damping the plane is a potential U(q) = k pen(q)^2 / 2: the generalised force it puts
    // on the links, Jv^T F, must be -dU/dq (virtual work), here by finite differences of U.
    let mut arm = two_link_over_floor(-0.6, 5000.0, 0.0);
    let at = |q: [f64; 2]| {
        let mut x = ArmState::at_rest_unloaded(&q, &[JOINT; 2]);
        x.q_dot_rad_per_s.fill(0.0);
        x
    };
    // Hanging down, tip below the floor by a few mm: q1 = -1.3, q2 = -0.4.
    let q = [-1.3, -0.4];
    let (f, tip) = arm.contact_force(&at(q));
    assert!(tip.z < -0.6 && f.z > 0.0 && f.x == 0.0 && f.y == 0.0, "tip {tip}, F {f}");
    // The generalised force from the derivative: dx = f(x) with the springs unloaded and no gravity
    // is M q'' = -C q' - g + Jv^T F; compare Jv^T F = M q'' + g at rest with d(-U)/dq.
    let model = arm.model().clone();
    let mut ws = model.workspace();
    let (_, j) = model.tip_jacobian(&mut ws, &q);
    let jtf = [j[(0, 0)] * f.x + j[(2, 0)] * f.z, j[(0, 1)] * f.x + j[(2, 1)] * f.z];
    let h = 1e-7;
    for c in 0..2 {
        let (mut qp, mut qm) = (q, q);
        qp[c] += h;
        qm[c] -= h;
        let e = |arm: &mut FlexibleArm, q: [f64; 2]| arm.energy(&at(q)).contact_j;
        let grad = (e(&mut arm, qp) - e(&mut arm, qm)) / (2.0 * h);
        assert!(
            (jtf[c] + grad).abs() < 1e-5 * jtf[c].abs().max(1.0),
            "joint {c}: Jv^T F {} vs -dU/dq {}",
            jtf[c],
            -grad
        );
    }
    // And it is what the dynamics apply: q'' at rest, with and without the plane, differs by
    // M^-1 Jv^T F.
    let mut free = FlexibleArm::new(two_link_to_tip(), vec![JOINT; 2]).unwrap();
    let (mut dx_c, mut dx_f) = (ArmState::zeros(2), ArmState::zeros(2));
    arm.derivative(&at(q), 0.0, &[0.0; 2], &mut NoExternalTorques, &mut dx_c).unwrap();
    free.derivative(&at(q), 0.0, &[0.0; 2], &mut NoExternalTorques, &mut dx_f).unwrap();
    let m = model.mass_matrix(&mut ws, &q).clone();
    for r in 0..2 {
        let m_dqdd: f64 = (0..2).map(|c| m[(r, c)] * (dx_c.q_dot_rad_per_s[c] - dx_f.q_dot_rad_per_s[c])).sum();
        assert!(
            (m_dqdd - jtf[r]).abs() < 1e-9 * jtf[r].abs().max(1.0),
            "joint {r}: M dq'' {m_dqdd} vs Jv^T F {}",
            jtf[r]
        );
    }
}

#[test]
fn an_undamped_impact_on_the_plane_conserves_the_total_energy_and_a_damped_one_dissipates() {
    // Released from the horizontal with unloaded springs, the arm falls under gravity onto a floor
    // 0.3 m below its base and bounces: with neither damping nor friction the energy (links,
    // motors, joint springs, gravity and the floor's spring) is conserved to RK4's error.
    let run = |c: f64| {
        let mut arm = two_link_over_floor(-0.3, 2e4, c);
        let mut x = ArmState::at_rest_unloaded(&[0.0, 0.0], arm.joints());
        let e0 = arm.energy(&x).total_j();
        let (mut max_err, mut deepest, mut touched_s) = (0.0f64, 0.0f64, None);
        let h = 1e-5;
        for k in 0..100_000 {
            arm.step(&mut x, k as f64 * h, h, &[0.0; 2], &mut NoExternalTorques).unwrap();
            let e = arm.energy(&x);
            max_err = max_err.max((e.total_j() - e0).abs());
            let (_, tip) = arm.contact_force(&x);
            deepest = deepest.max(-0.3 - tip.z);
            if e.contact_j > 0.0 && touched_s.is_none() {
                touched_s = Some(k as f64 * h);
            }
        }
        (e0, arm.energy(&x).total_j(), max_err, deepest, touched_s)
    };
    let (e0, _, err, deepest, touched) = run(0.0);
    assert!(touched.is_some_and(|t| t < 0.5), "the tip reaches the floor: {touched:?}");
    assert!(deepest > 1e-3 && deepest < 0.05, "it goes in and comes back: {deepest} m");
    assert!(err < 1e-6 * e0.abs().max(1.0), "energy error {err:e} J (E0 = {e0} J)");
    let (e0, end, _, _, _) = run(200.0);
    assert!(end < e0 - 0.1, "the damped floor takes energy: {e0} -> {end} J");
}
