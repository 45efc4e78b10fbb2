//! The planar two-link arm of config/urdf/two-link.urdf against its textbook closed form
//! (Spong, Hutchinson, Vidyasagar, *Robot Modeling and Control*, §7.4.1), written here from the
//! URDF's numbers (l1 = l2 = 0.5 m, m1 = 2 kg, m2 = 1 kg, lc1 = lc2 = 0.25 m, I1 = 0.05 kg m²,
//! I2 = 0.02 kg m²; see the comment at the top of the file).

mod support;

use flexjoint_arm::{ArmModel, Chain};
use support::{Rng, urdf};

const G: f64 = 9.81;
const L1: f64 = 0.5;
const M1: f64 = 2.0;
const M2: f64 = 1.0;
const LC1: f64 = 0.25;
const LC2: f64 = 0.25;
const I1: f64 = 0.05;
const I2: f64 = 0.02;

fn closed_form_m(q2: f64) -> [[f64; 2]; 2] {
    let c2 = q2.cos();
    let m11 = M1 * LC1 * LC1 + M2 * (L1 * L1 + LC2 * LC2 + 2.0 * L1 * LC2 * c2) + I1 + I2;
    let m12 = M2 * (LC2 * LC2 + L1 * LC2 * c2) + I2;
    let m22 = M2 * LC2 * LC2 + I2;
    [[m11, m12], [m12, m22]]
}

fn model() -> ArmModel {
    ArmModel::from_urdf_file(urdf("two-link.urdf"), &Chain::Auto).unwrap()
}

#[test]
fn mass_matrix_is_the_closed_form() {
    let model = model();
    let mut ws = model.workspace();
    // The round numbers of the URDF's comment, at q2 = 0 and q2 = pi/2.
    let m = model.mass_matrix(&mut ws, &[0.3, 0.0]);
    assert!((m[(0, 0)] - 0.7575).abs() < 1e-14 && (m[(0, 1)] - 0.2075).abs() < 1e-14);
    let m = model.mass_matrix(&mut ws, &[0.3, std::f64::consts::FRAC_PI_2]);
    assert!((m[(0, 0)] - 0.5075).abs() < 1e-14 && (m[(1, 1)] - 0.0825).abs() < 1e-14);
    let mut rng = Rng::new(7);
    for _ in 0..20 {
        let q = rng.vec(2, -3.0, 3.0);
        let m = model.mass_matrix(&mut ws, &q);
        let expected = closed_form_m(q[1]);
        for i in 0..2 {
            for j in 0..2 {
                assert!(
                    (m[(i, j)] - expected[i][j]).abs() < 1e-14,
                    "M[{i}][{j}] at {q:?}: {} vs {}",
                    m[(i, j)],
                    expected[i][j]
                );
            }
        }
    }
}

#[test]
fn gravity_and_coriolis_are_the_closed_form() {
    let model = model();
    let mut ws = model.workspace();
    let mut rng = Rng::new(8);
    let mut out = [0.0; 2];
    for _ in 0..20 {
        let q = rng.vec(2, -3.0, 3.0);
        let qd = rng.vec(2, -4.0, 4.0);
        let c12 = (q[0] + q[1]).cos();
        let g_expected = [(M1 * LC1 + M2 * L1) * G * q[0].cos() + M2 * LC2 * G * c12, M2 * LC2 * G * c12];
        model.gravity_torques(&mut ws, &q, &mut out);
        for i in 0..2 {
            assert!((out[i] - g_expected[i]).abs() < 1e-13, "g{i} at {q:?}: {} vs {}", out[i], g_expected[i]);
        }
        let h = M2 * L1 * LC2 * q[1].sin();
        let c_expected = [-h * (2.0 * qd[0] * qd[1] + qd[1] * qd[1]), h * qd[0] * qd[0]];
        model.coriolis_torques(&mut ws, &q, &qd, &mut out);
        for i in 0..2 {
            assert!(
                (out[i] - c_expected[i]).abs() < 1e-13,
                "(C q')_{i} at {q:?}, {qd:?}: {} vs {}",
                out[i],
                c_expected[i]
            );
        }
        // Bias = C q' + g, and the kinetic energy is 1/2 q'^T M q'.
        model.bias_torques(&mut ws, &q, &qd, &mut out);
        for i in 0..2 {
            assert!((out[i] - c_expected[i] - g_expected[i]).abs() < 1e-13);
        }
        let m = closed_form_m(q[1]);
        let ke = 0.5 * (m[0][0] * qd[0] * qd[0] + 2.0 * m[0][1] * qd[0] * qd[1] + m[1][1] * qd[1] * qd[1]);
        assert!((model.kinetic_energy(&mut ws, &q, &qd) - ke).abs() < 1e-13);
        // U = g (m1 lc1 sin q1 + m2 (l1 sin q1 + lc2 sin(q1 + q2))): the links rise with q.
        let u = G * (M1 * LC1 * q[0].sin() + M2 * (L1 * q[0].sin() + LC2 * (q[0] + q[1]).sin()));
        assert!((model.potential_energy(&mut ws, &q) - u).abs() < 1e-13);
    }
}

#[test]
fn forward_dynamics_inverts_inverse_dynamics() {
    let model = model();
    let mut ws = model.workspace();
    let mut rng = Rng::new(9);
    let (mut tau, mut qdd) = ([0.0; 2], [0.0; 2]);
    for _ in 0..20 {
        let (q, qd, a) = (rng.vec(2, -3.0, 3.0), rng.vec(2, -4.0, 4.0), rng.vec(2, -10.0, 10.0));
        model.inverse_dynamics(&mut ws, &q, &qd, &a, &mut tau);
        model.forward_dynamics(&mut ws, &q, &qd, &tau, &mut qdd).unwrap();
        for i in 0..2 {
            assert!((qdd[i] - a[i]).abs() < 1e-11, "q''{i}: {} vs {}", qdd[i], a[i]);
        }
    }
}

#[test]
fn urdf_facts_are_exposed() {
    let model = model();
    assert_eq!(model.name(), "two_link");
    assert_eq!((model.root_link(), model.tip_link()), ("base", "link2"));
    let names: Vec<&str> = model.joints().iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, ["joint1", "joint2"]);
    let l = model.joints()[1].limits;
    assert_eq!((l.lower_rad, l.upper_rad, l.effort_nm, l.velocity_rad_per_s), (-2.5, 2.5, 20.0, 5.0));
    assert!(l.contains(2.4) && !l.contains(2.6));
    assert!(model.locked_joints().is_empty());
    // Body 2 is link 2 alone (the tip frame is massless), its centre of mass 0.25 m along x.
    assert_eq!(model.body_mass_kg(1), 1.0);
    assert!((model.body_inertia(1).com().unwrap() - nalgebra::Vector3::new(0.25, 0.0, 0.0)).norm() < 1e-15);
    // Gravity: 9.81 along -z by default, set by magnitude like the config's gravity_m_per_s2.
    assert_eq!(model.gravity_m_per_s2(), nalgebra::Vector3::new(0.0, 0.0, -9.81));
    let moon = model.with_gravity_magnitude(1.62);
    let mut ws = moon.workspace();
    let mut g = [0.0; 2];
    moon.gravity_torques(&mut ws, &[0.0, 0.0], &mut g);
    assert!((g[0] - 1.62 * (M1 * LC1 + M2 * L1 + M2 * LC2)).abs() < 1e-13);
}
