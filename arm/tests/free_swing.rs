//! The 7-joint free swing: the Panda of config/urdf/panda.urdf with a flexible joint on every
//! axis (K = 1e4 Nm/rad, n = 100, J_m = 1e-4 kg m², no damping), zero motor torque, released at
//! rest from a pose away from equilibrium with every spring unloaded (theta_i = n_i q_i). Nothing
//! does work, so the total energy (links + motors + springs + gravity) is conserved; RK4 keeps it
//! to its truncation error, which must shrink like a fourth-or-higher power of the step.

mod support;

use flexjoint_arm::{ArmModel, ArmState, Chain, FlexJointParams, FlexibleArm, NoExternalTorques};
use support::urdf;

const JOINT: FlexJointParams = support::UNDAMPED_JOINT;

/// Away from equilibrium: the upper arm leaning forward, elbow bent, wrist turned.
const Q0: [f64; 7] = [0.3, 0.6, -0.4, -1.2, 0.5, 1.4, 0.9];
const DURATION_S: f64 = 2.0;

fn arm() -> FlexibleArm {
    let model = ArmModel::from_urdf_file(urdf("panda.urdf"), &Chain::Auto).unwrap();
    FlexibleArm::new(model, vec![JOINT; 7]).unwrap()
}

struct Swing {
    /// max |E(t) - E(0)| over the run [J].
    max_error_j: f64,
    /// max link kinetic energy over the run [J].
    peak_link_kinetic_j: f64,
    /// The final state.
    end: ArmState,
}

fn swing(h_s: f64) -> Swing {
    let mut arm = arm();
    let mut x = ArmState::at_rest_unloaded(&Q0, arm.joints());
    let e0 = arm.energy(&x).total_j();
    let steps = (DURATION_S / h_s).round() as usize;
    let (mut max_error_j, mut peak_link_kinetic_j) = (0.0f64, 0.0f64);
    let tau_m = [0.0; 7];
    for k in 0..steps {
        arm.step(&mut x, k as f64 * h_s, h_s, &tau_m, &mut NoExternalTorques).unwrap();
        let e = arm.energy(&x);
        max_error_j = max_error_j.max((e.total_j() - e0).abs());
        peak_link_kinetic_j = peak_link_kinetic_j.max(e.link_kinetic_j);
    }
    Swing { max_error_j, peak_link_kinetic_j, end: x }
}

#[test]
fn free_swing_conserves_energy_to_rk4_accuracy() {
    let fine = swing(100e-6);
    let coarse = swing(200e-6);
    let rel_fine = fine.max_error_j / fine.peak_link_kinetic_j;
    let rel_coarse = coarse.max_error_j / coarse.peak_link_kinetic_j;
    let ratio = coarse.max_error_j / fine.max_error_j;
    eprintln!(
        "free swing {DURATION_S} s: peak link KE {:.4} J; max |dE| / peak KE: h = 200 us {rel_coarse:.3e}, h = 100 us {rel_fine:.3e}; ratio {ratio:.1}",
        fine.peak_link_kinetic_j
    );
    // It really swings (gravity does work on the links) ...
    assert!(fine.peak_link_kinetic_j > 1.0, "peak link kinetic energy {} J", fine.peak_link_kinetic_j);
    let moved = fine.end.q_rad.iter().zip(Q0).map(|(q, q0)| (q - q0).abs()).fold(0.0, f64::max);
    assert!(moved > 0.3, "the arm moved only {moved} rad");
    // ... the energy stays put to RK4 accuracy ...
    assert!(rel_fine < 1e-9, "energy error {rel_fine:e} of the peak link kinetic energy at h = 100 us");
    // ... and the error is truncation error: halving h divides it by 2^4 = 16 or more.
    assert!(ratio > 12.0, "halving h divided the energy error by only {ratio:.1}");
}

/// The same swing integrated with the Coriolis/centrifugal terms dropped (q'' = M⁻¹ (tau − g)),
/// by a test-side RK4 on the model's public M(q) and g(q): the energy is then no longer
/// conserved — so the conservation above checks the Coriolis terms too.
#[test]
fn dropping_the_coriolis_terms_breaks_energy_conservation() {
    let arm = arm();
    let model = arm.model().clone();
    let mut ws = model.workspace();
    let n = 7;
    let p = JOINT;
    // x = [q, q', theta, theta'] flat.
    let f = |ws: &mut flexjoint_arm::ArmWorkspace, x: &[f64]| -> Vec<f64> {
        let (q, qd, th, thd) = (&x[0..n], &x[n..2 * n], &x[2 * n..3 * n], &x[3 * n..]);
        let tau: Vec<f64> = (0..n).map(|i| p.stiffness_nm_per_rad * (th[i] / p.gear_ratio - q[i])).collect();
        let mut g = vec![0.0; n];
        model.gravity_torques(ws, q, &mut g);
        let m = model.mass_matrix(ws, q).clone();
        let rhs = nalgebra::DVector::from_iterator(n, (0..n).map(|i| tau[i] - g[i]));
        let qdd = m.cholesky().unwrap().solve(&rhs);
        let mut d = Vec::with_capacity(4 * n);
        d.extend_from_slice(qd);
        d.extend(qdd.iter());
        d.extend_from_slice(thd);
        d.extend((0..n).map(|i| -tau[i] / p.gear_ratio / p.motor_inertia_kgm2));
        d
    };
    let energy = |ws: &mut flexjoint_arm::ArmWorkspace, x: &[f64]| -> (f64, f64) {
        let ke = model.kinetic_energy(ws, &x[0..n], &x[n..2 * n]);
        let mut e = ke + model.potential_energy(ws, &x[0..n]);
        for i in 0..n {
            let s = x[2 * n + i] / p.gear_ratio - x[i];
            e += 0.5 * p.motor_inertia_kgm2 * x[3 * n + i].powi(2) + 0.5 * p.stiffness_nm_per_rad * s * s;
        }
        (e, ke)
    };
    let x0 = ArmState::at_rest_unloaded(&Q0, arm.joints());
    let mut x: Vec<f64> = [x0.q_rad, x0.q_dot_rad_per_s, x0.theta_rad, x0.theta_dot_rad_per_s].concat();
    let h = 100e-6;
    let (e0, _) = energy(&mut ws, &x);
    let (mut max_err, mut peak_ke) = (0.0f64, 0.0f64);
    for _ in 0..(DURATION_S / h) as usize {
        let k1 = f(&mut ws, &x);
        let x2: Vec<f64> = x.iter().zip(&k1).map(|(a, b)| a + 0.5 * h * b).collect();
        let k2 = f(&mut ws, &x2);
        let x3: Vec<f64> = x.iter().zip(&k2).map(|(a, b)| a + 0.5 * h * b).collect();
        let k3 = f(&mut ws, &x3);
        let x4: Vec<f64> = x.iter().zip(&k3).map(|(a, b)| a + h * b).collect();
        let k4 = f(&mut ws, &x4);
        for i in 0..4 * n {
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        let (e, ke) = energy(&mut ws, &x);
        max_err = max_err.max((e - e0).abs());
        peak_ke = peak_ke.max(ke);
    }
    let rel = max_err / peak_ke;
    eprintln!("without Coriolis: max |dE| / peak link KE = {rel:.3e}");
    assert!(rel > 1e-3, "energy error without the Coriolis terms only {rel:e}");
}
