//! The rigid-body dynamics against Pinocchio, an independent library: the same URDF loaded by
//! `pinocchio.buildModelFromUrdf` (reduced to the same degrees of freedom by locking every other
//! joint at 0), compared at seeded random states: M(q), g(q), inverse dynamics (RNEA),
//! C(q, q') q' + g(q), forward dynamics (Pinocchio's ABA against our CRBA + Cholesky), the
//! kinetic and potential energy, the joint limits, and the tip link's pose and Jacobian
//! (`framesForwardKinematics`, `computeFrameJacobian` in `LOCAL_WORLD_ALIGNED`). Pinocchio comes from PyPI `pin` in a venv
//! under target/py-pin (tests/requirements-pin.txt), made on first use.

mod support;

use std::io::Write;
use std::process::{Command, Stdio};

use flexjoint_arm::{ArmModel, Chain};
use nalgebra::Vector3;
use serde_json::{Value, json};
use support::{Rng, pin_python, pin_script, rel_err, urdf};

/// Agreement asked for: both libraries do the same arithmetic in a different order.
const TOL: f64 = 1e-9;

struct State {
    q: Vec<f64>,
    v: Vec<f64>,
    a: Vec<f64>,
    tau: Vec<f64>,
}

fn random_states(model: &ArmModel, seed: u64, count: usize) -> Vec<State> {
    let mut rng = Rng::new(seed);
    let n = model.dof();
    (0..count)
        .map(|_| State {
            q: model
                .joints()
                .iter()
                .map(|j| {
                    let (lo, hi) = (j.limits.lower_rad.max(-3.0), j.limits.upper_rad.min(3.0));
                    rng.uniform(lo, hi)
                })
                .collect(),
            v: rng.vec(n, -2.0, 2.0),
            a: rng.vec(n, -5.0, 5.0),
            tau: rng.vec(n, -10.0, 10.0),
        })
        .collect()
}

fn pinocchio(path: &str, model: &ArmModel, states: &[State]) -> Value {
    let request = json!({
        "urdf": path,
        "dofs": model.joints().iter().map(|j| j.name.clone()).collect::<Vec<_>>(),
        "gravity": model.gravity_m_per_s2().as_slice(),
        "tip": model.tip_link(),
        "states": states.iter().map(|s| json!({"q": s.q, "v": s.v, "a": s.a, "tau": s.tau})).collect::<Vec<_>>(),
    });
    let mut child = Command::new(pin_python())
        .arg(pin_script())
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run pinocchio_reference.py");
    child.stdin.take().unwrap().write_all(request.to_string().as_bytes()).unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "pinocchio_reference.py failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("pinocchio_reference.py printed JSON")
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array().expect("array").iter().map(|x| x.as_f64().expect("number")).collect()
}

/// Compare everything at every state; returns the worst relative error seen.
fn check_against_pinocchio(path: &str, model: &ArmModel, seed: u64) -> f64 {
    let states = random_states(model, seed, 8);
    let reference = pinocchio(path, model, &states);
    assert_eq!(reference["version"], "4.1.0", "tests/requirements-pin.txt pins pin==4.1.0");
    let n = model.dof();
    // Limits: the same numbers from the same file.
    for (j, lim) in model.joints().iter().zip(reference["limits"].as_array().unwrap()) {
        let lim = floats(lim);
        assert_eq!([j.limits.lower_rad, j.limits.upper_rad], [lim[0], lim[1]], "limits of {}", j.name);
    }
    let mut ws = model.workspace();
    let mut worst = 0.0f64;
    let mut out = vec![0.0; n];
    for (k, (s, r)) in states.iter().zip(reference["results"].as_array().unwrap()).enumerate() {
        let mut check = |what: &str, ours: &[f64], theirs: &[f64], floor: f64| {
            let e = rel_err(ours, theirs, floor);
            worst = worst.max(e);
            assert!(
                e < TOL,
                "{path}, state {k}: {what} differs by {e:e} (relative)\n ours   {ours:?}\n theirs {theirs:?}"
            );
        };
        let m = model.mass_matrix(&mut ws, &s.q).clone();
        let m_ref: Vec<f64> = r["M"].as_array().unwrap().iter().flat_map(floats).collect();
        let m_ours: Vec<f64> = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| m[(i, j)]).collect();
        check("M(q)", &m_ours, &m_ref, 0.0);
        model.gravity_torques(&mut ws, &s.q, &mut out);
        check("g(q)", &out, &floats(&r["g"]), 1e-3);
        model.inverse_dynamics(&mut ws, &s.q, &s.v, &s.a, &mut out);
        check("RNEA(q, q', q'')", &out, &floats(&r["rnea"]), 1e-3);
        model.bias_torques(&mut ws, &s.q, &s.v, &mut out);
        check("C(q, q') q' + g(q)", &out, &floats(&r["nle"]), 1e-3);
        model.forward_dynamics(&mut ws, &s.q, &s.v, &s.tau, &mut out).unwrap();
        check("forward dynamics (ABA)", &out, &floats(&r["aba"]), 1e-3);
        let ke = model.kinetic_energy(&mut ws, &s.q, &s.v);
        check("kinetic energy", &[ke], &[r["kinetic"].as_f64().unwrap()], 1e-6);
        let pe = model.potential_energy(&mut ws, &s.q);
        check("potential energy", &[pe], &[r["potential"].as_f64().unwrap()], 1e-6);
        let (tip, j) = model.tip_jacobian(&mut ws, &s.q);
        let j: Vec<f64> = (0..6).flat_map(|r| (0..n).map(move |c| (r, c))).map(|(r, c)| j[(r, c)]).collect();
        let rot: Vec<f64> = (0..3).flat_map(|r| (0..3).map(move |c| (r, c))).map(|(r, c)| tip.rot[(r, c)]).collect();
        check("tip position", tip.pos.as_slice(), &floats(&r["tip_pos"]), 1e-3);
        check(
            "tip orientation",
            &rot,
            &r["tip_rot"].as_array().unwrap().iter().flat_map(floats).collect::<Vec<_>>(),
            1.0,
        );
        check("tip Jacobian", &j, &r["tip_jac"].as_array().unwrap().iter().flat_map(floats).collect::<Vec<_>>(), 1e-3);
    }
    worst
}

#[test]
fn panda_matches_pinocchio() {
    let path = urdf("panda.urdf");
    let model = ArmModel::from_urdf_file(&path, &Chain::Auto).unwrap();
    assert_eq!(model.dof(), 7);
    let worst = check_against_pinocchio(&path.to_string_lossy(), &model, 1);
    eprintln!("panda.urdf: worst relative difference to Pinocchio {worst:e}");
}

#[test]
fn two_link_matches_pinocchio() {
    let path = urdf("two-link.urdf");
    let model = ArmModel::from_urdf_file(&path, &Chain::Auto).unwrap();
    assert_eq!(model.dof(), 2);
    let worst = check_against_pinocchio(&path.to_string_lossy(), &model, 2);
    eprintln!("two-link.urdf: worst relative difference to Pinocchio {worst:e}");
}

#[test]
fn example_robot_data_panda_with_hand_and_fingers_matches_pinocchio() {
    // example-robot-data's own Panda: fixed joints (flange, hand, TCP), the hand's inertia folded
    // into link 7, and two prismatic fingers (one a mimic) locked at 0. A tilted gravity vector
    // checks that gravity is taken as a vector, not only a magnitude.
    let out = Command::new(pin_python()).arg(pin_script()).arg("--erd-panda").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let path = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let model = ArmModel::from_urdf_file(&path, &Chain::Auto).unwrap().with_gravity(Vector3::new(0.8, -1.3, -9.6));
    assert_eq!(model.dof(), 7);
    assert_eq!(model.tip_link(), "panda_link7");
    let mut locked = model.locked_joints().to_vec();
    locked.sort();
    assert_eq!(locked, ["panda_finger_joint1", "panda_finger_joint2"]);
    // Link 7 carries the hand (0.73 kg) and both fingers (0.015 kg each).
    assert!((model.body_mass_kg(6) - (0.735522 + 0.73 + 0.03)).abs() < 1e-12);
    let worst = check_against_pinocchio(&path, &model, 3);
    eprintln!("example-robot-data panda.urdf: worst relative difference to Pinocchio {worst:e}");
    // The same arm with a tip chosen at link 4: joints 5-7 and the fingers are locked, links 5-7
    // and the hand become one rigid body with link 4.
    let model4 = ArmModel::from_urdf_file(&path, &Chain::ToTip("panda_link4".into())).unwrap();
    assert_eq!(model4.dof(), 4);
    assert_eq!(model4.locked_joints().len(), 5);
    check_against_pinocchio(&path, &model4, 4);
    // The tip beyond the last revolute joint: the hand, two fixed joints after joint 7 (the
    // flange 0.107 m along link 7's z, then the hand turned -pi/4 about it).
    let hand = ArmModel::from_urdf_file(&path, &Chain::ToTip("panda_hand".into())).unwrap();
    assert_eq!((hand.dof(), hand.tip_link()), (7, "panda_hand"));
    assert!((hand.tip_offset().pos - Vector3::new(0.0, 0.0, 0.107)).norm() < 1e-12, "{:?}", hand.tip_offset());
    check_against_pinocchio(&path, &hand, 5);
}
