//! Reading URDFs: folding fixed (and locked) joints with the parallel-axis theorem, and one typed
//! error per malformed input.

mod support;

use flexjoint_arm::{
    ArmModel, ArmState, Chain, DynamicsError, FlexJointParams, FlexParamsError, FlexibleArm, LoadError,
};
use support::{Rng, rel_err, urdf};

/// A two-link arm whose second link is given in two parts: link2a, and link2b attached to it by
/// a prismatic joint (locked at 0, so rigid) at 0.3 m, turned 90° about z, whose inertial frame
/// is itself rolled 90° about x.
const SPLIT: &str = r#"<robot name="split">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.2" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="link1"><inertial><origin xyz="0.25 0 0"/><mass value="2"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2a"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 1 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="link2a"><inertial><origin xyz="0.2 0 0"/><mass value="0.6"/>
    <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="slide" type="prismatic"><parent link="link2a"/><child link="link2b"/>
    <origin xyz="0.3 0 0" rpy="0 0 1.5707963267948966"/><axis xyz="1 0 0"/>
    <limit lower="0" upper="0.1" effort="10" velocity="1"/></joint>
  <link name="link2b"><inertial><origin xyz="0.1 0 0" rpy="1.5707963267948966 0 0"/><mass value="0.4"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.004"/></inertial></link>
</robot>"#;

/// The same arm with link 2 combined by hand: m = 0.6 + 0.4 = 1 kg; link2b's centre of mass at
/// (0.3, 0, 0) + Rz(90°) (0.1, 0, 0) = (0.3, 0.1, 0), so c = (0.24, 0.04, 0); its inertia in
/// link2's axes Rz Rx diag(0.002, 0.006, 0.004) (Rz Rx)ᵀ = diag(0.004, 0.002, 0.006); parallel
/// axis with d_a = (−0.04, −0.04, 0), d_b = (0.06, 0.06, 0):
/// ixx = 0.001 + 0.004 + 0.6·0.0016 + 0.4·0.0036 = 0.0074, iyy = 0.01 + 0.002 + 0.00096 + 0.00144
/// = 0.0144, izz = 0.01 + 0.006 + 0.6·0.0032 + 0.4·0.0072 = 0.0208, ixy = −0.6·0.0016 −
/// 0.4·0.0036 = −0.0024.
const COMBINED: &str = r#"<robot name="combined">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0.2" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="link1"><inertial><origin xyz="0.25 0 0"/><mass value="2"/>
    <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="link1"/><child link="link2"/>
    <origin xyz="0.5 0 0"/><axis xyz="0 1 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="link2"><inertial><origin xyz="0.24 0.04 0"/><mass value="1"/>
    <inertia ixx="0.0074" ixy="-0.0024" ixz="0" iyy="0.0144" iyz="0" izz="0.0208"/></inertial></link>
</robot>"#;

#[test]
fn fixed_and_locked_joints_fold_with_the_parallel_axis_theorem() {
    let split = ArmModel::from_urdf_str(SPLIT, &Chain::Auto).unwrap();
    let combined = ArmModel::from_urdf_str(COMBINED, &Chain::Auto).unwrap();
    assert_eq!(split.locked_joints(), ["slide"]);
    assert_eq!(split.tip_link(), "link2a");
    // The axis "0 1 1" is normalised.
    assert!((split.joints()[1].axis.norm() - 1.0).abs() < 1e-15);
    let (mut ws_s, mut ws_c) = (split.workspace(), combined.workspace());
    let mut rng = Rng::new(21);
    let (mut a, mut b) = ([0.0; 2], [0.0; 2]);
    for _ in 0..20 {
        let (q, qd, qdd) = (rng.vec(2, -3.0, 3.0), rng.vec(2, -3.0, 3.0), rng.vec(2, -3.0, 3.0));
        let ms = split.mass_matrix(&mut ws_s, &q).clone();
        let mc = combined.mass_matrix(&mut ws_c, &q).clone();
        assert!((ms - mc).amax() < 1e-14);
        split.inverse_dynamics(&mut ws_s, &q, &qd, &qdd, &mut a);
        combined.inverse_dynamics(&mut ws_c, &q, &qd, &qdd, &mut b);
        assert!(rel_err(&a, &b, 1.0) < 1e-13, "{a:?} vs {b:?}");
        let du = split.potential_energy(&mut ws_s, &q) - combined.potential_energy(&mut ws_c, &q);
        assert!(du.abs() < 1e-13);
    }
}

fn err(xml: &str) -> LoadError {
    ArmModel::from_urdf_str(xml, &Chain::Auto).expect_err("must not load")
}

/// A one-joint URDF with one piece replaced.
fn one_joint(joint_attrs: &str, link_inertial: &str) -> String {
    format!(
        r#"<robot name="r"><link name="base"/>
  <joint name="j" {joint_attrs}><parent link="base"/><child link="l"/></joint>
  <link name="l">{link_inertial}</link></robot>"#
    )
}

const GOOD_JOINT: &str =
    r#"type="revolute"><origin xyz="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/"#;
const GOOD_INERTIAL: &str =
    r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;

#[test]
fn the_good_one_joint_urdf_loads() {
    let m = ArmModel::from_urdf_str(&one_joint(GOOD_JOINT, GOOD_INERTIAL), &Chain::Auto).unwrap();
    assert_eq!(m.dof(), 1);
}

#[test]
fn unreadable_file_and_invalid_xml() {
    let e = ArmModel::from_urdf_file("/nonexistent/arm.urdf", &Chain::Auto).unwrap_err();
    assert!(matches!(&e, LoadError::Read { path, .. } if path.to_str() == Some("/nonexistent/arm.urdf")), "{e}");
    assert!(e.to_string().contains("/nonexistent/arm.urdf"));
    assert!(matches!(err("<robot name=\"r\"><link name=\"a\">"), LoadError::Parse { .. }));
    assert!(matches!(err("not xml at all"), LoadError::Parse { .. }));
}

#[test]
fn malformed_trees() {
    let unknown = r#"<robot name="r"><link name="base"/>
      <joint name="j" type="revolute"><parent link="base"/><child link="nope"/><axis xyz="0 0 1"/></joint></robot>"#;
    assert!(matches!(err(unknown), LoadError::UnknownLink { joint, link } if joint == "j" && link == "nope"));
    let two_parents = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="j1" type="revolute"><parent link="a"/><child link="c"/></joint>
      <joint name="j2" type="revolute"><parent link="b"/><child link="c"/></joint></robot>"#;
    assert!(matches!(err(two_parents), LoadError::SeveralParents { link, .. } if link == "c"));
    let two_roots = r#"<robot name="r"><link name="a"/><link name="b"/></robot>"#;
    assert!(matches!(err(two_roots), LoadError::NotOneRoot { roots } if roots == ["a", "b"]));
    let cycle = r#"<robot name="r"><link name="a"/><link name="b"/><link name="c"/>
      <joint name="j1" type="revolute"><parent link="b"/><child link="c"/></joint>
      <joint name="j2" type="revolute"><parent link="c"/><child link="b"/></joint></robot>"#;
    assert!(matches!(err(cycle), LoadError::Unreachable { links } if links == ["b", "c"]));
}

#[test]
fn chain_selection() {
    // Two arms on one base: Auto refuses, a tip chooses.
    let two_arms = format!(
        r#"<robot name="r"><link name="base"/>
      <joint name="left" type="revolute"><parent link="base"/><child link="l"/><axis xyz="0 0 1"/>
        <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="right" type="continuous"><parent link="base"/><child link="r"/><axis xyz="0 1 0"/></joint>
      <link name="l">{GOOD_INERTIAL}</link><link name="r">{GOOD_INERTIAL}</link></robot>"#
    );
    let e = err(&two_arms);
    assert!(
        matches!(&e, LoadError::BranchingChain { link, branches } if link == "base" && branches == &["l", "r"]),
        "{e}"
    );
    let right = ArmModel::from_urdf_str(&two_arms, &Chain::ToTip("r".into())).unwrap();
    assert_eq!(right.joints()[0].name, "right");
    assert!(right.joints()[0].continuous);
    assert_eq!(right.joints()[0].limits.lower_rad, f64::NEG_INFINITY);
    assert_eq!(right.locked_joints(), ["left"]);
    let e = ArmModel::from_urdf_str(&two_arms, &Chain::ToTip("elbow".into())).unwrap_err();
    assert!(matches!(e, LoadError::UnknownTip { tip } if tip == "elbow"));
    let e = ArmModel::from_urdf_str(&two_arms, &Chain::ToTip("base".into())).unwrap_err();
    assert!(matches!(e, LoadError::NoRevoluteJoint { .. }));
    // Only a prismatic joint: nothing to make a degree of freedom of.
    let slider = one_joint(
        r#"type="prismatic"><axis xyz="1 0 0"/><limit lower="0" upper="1" effort="1" velocity="1"/"#,
        GOOD_INERTIAL,
    );
    assert!(matches!(err(&slider), LoadError::NoRevoluteJoint { root, tip } if root == "base" && tip == "base"));
}

#[test]
fn physically_invalid_inertials() {
    let neg_mass =
        r#"<inertial><mass value="-1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;
    assert!(
        matches!(err(&one_joint(GOOD_JOINT, neg_mass)), LoadError::InvalidMass { link, mass_kg } if link == "l" && mass_kg == -1.0)
    );
    let nan_mass =
        r#"<inertial><mass value="NaN"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;
    assert!(matches!(err(&one_joint(GOOD_JOINT, nan_mass)), LoadError::InvalidMass { .. }));
    let not_pd =
        r#"<inertial><mass value="1"/><inertia ixx="0.1" ixy="0.2" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;
    let e = err(&one_joint(GOOD_JOINT, not_pd));
    assert!(matches!(&e, LoadError::InvalidInertia { link, .. } if link == "l"), "{e}");
    assert!(e.to_string().contains("not positive definite"));
    let massless_with_inertia =
        r#"<inertial><mass value="0"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>"#;
    assert!(matches!(err(&one_joint(GOOD_JOINT, massless_with_inertia)), LoadError::InvalidInertia { .. }));
    // Positive definite, but no rigid body's (issue #25): ixx 10 > iyy + izz = 0.1.
    let triangle =
        r#"<inertial><mass value="1"/><inertia ixx="10" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.05"/></inertial>"#;
    let e = err(&one_joint(GOOD_JOINT, triangle));
    assert!(matches!(&e, LoadError::InvalidInertia { link, .. } if link == "l"), "{e}");
    assert!(e.to_string().contains("breaks the triangle inequality"), "{e}");
    // On the edge (a thin rod about its axis: I1 = I2 + I3 with I3 -> 0, here a flat plate,
    // izz = ixx + iyy exactly) it is a body.
    let plate =
        r#"<inertial><mass value="1"/><inertia ixx="0.04" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.1"/></inertial>"#;
    ArmModel::from_urdf_str(&one_joint(GOOD_JOINT, plate), &Chain::Auto).unwrap();
    // A joint that moves only a massless frame: M would be singular.
    let e = err(&one_joint(GOOD_JOINT, ""));
    assert!(matches!(&e, LoadError::MasslessBody { joint, mass_kg } if joint == "j" && *mass_kg == 0.0), "{e}");
}

#[test]
fn malformed_joints() {
    let zero_axis = r#"type="revolute"><axis xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/"#;
    assert!(matches!(err(&one_joint(zero_axis, GOOD_INERTIAL)), LoadError::InvalidAxis { joint, .. } if joint == "j"));
    let swapped = r#"type="revolute"><axis xyz="0 0 1"/><limit lower="1" upper="-1" effort="1" velocity="1"/"#;
    assert!(matches!(
        err(&one_joint(swapped, GOOD_INERTIAL)),
        LoadError::InvalidLimits { lower_rad: 1.0, upper_rad: -1.0, .. }
    ));
    // A revolute joint's rating must be given (issue #25: effort = 0 passed, silently "no limit").
    for (effort, velocity) in [("0", "1"), ("1", "0"), ("-5", "1"), ("NaN", "1")] {
        let unrated = format!(
            r#"type="revolute"><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="{effort}" velocity="{velocity}"/"#
        );
        let e = err(&one_joint(&unrated, GOOD_INERTIAL));
        assert!(matches!(&e, LoadError::InvalidRating { joint, .. } if joint == "j"), "{effort}/{velocity}: {e}");
    }
    let nan_origin = r#"type="revolute"><origin xyz="NaN 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/"#;
    let e = err(&one_joint(nan_origin, GOOD_INERTIAL));
    assert!(matches!(&e, LoadError::NonFinite { element } if element.contains("\"j\"")), "{e}");
}

#[test]
fn flexible_joint_parameters_are_checked() {
    let model = ArmModel::from_urdf_file(urdf("two-link.urdf"), &Chain::Auto).unwrap();
    let good = FlexJointParams {
        gear_ratio: 100.0,
        stiffness_nm_per_rad: 1e4,
        motor_inertia_kgm2: 1e-4,
        motor_damping_nms_per_rad: 0.0,
        link_damping_nms_per_rad: 0.0,
    };
    assert_eq!(
        FlexibleArm::new(model.clone(), vec![good]).unwrap_err(),
        FlexParamsError::JointCount { expected: 2, got: 1 }
    );
    let bad = FlexJointParams { stiffness_nm_per_rad: 0.0, ..good };
    let e = FlexibleArm::new(model.clone(), vec![good, bad]).unwrap_err();
    assert!(matches!(&e, FlexParamsError::OutOfRange { joint: 1, key: "stiffness_nm_per_rad", .. }), "{e}");
    assert!(e.to_string().contains("joint2"), "{e}");
    let bad = FlexJointParams { motor_damping_nms_per_rad: -1.0, ..good };
    assert!(matches!(
        FlexibleArm::new(model.clone(), vec![bad, good]),
        Err(FlexParamsError::OutOfRange { joint: 0, .. })
    ));
    assert_eq!(good.reflected_motor_inertia_kgm2(), 1.0);
    // A non-finite state fails the step with a typed error and leaves the state as it was.
    let mut arm = FlexibleArm::new(model, vec![good; 2]).unwrap();
    let mut x = ArmState::zeros(2);
    x.q_rad[1] = f64::NAN;
    let before = x.clone();
    let e = arm.step(&mut x, 0.0, 1e-4, &[0.0, 0.0], &mut flexjoint_arm::NoExternalTorques).unwrap_err();
    assert!(matches!(e, DynamicsError::MassMatrixNotPositiveDefinite { .. }));
    assert_eq!(format!("{x:?}"), format!("{before:?}"));
}

/// panda.urdf's gravity torques against the closed-form g(q) that Gaz et al. publish with the
/// paper (marcocognetti/FrankaEmikaPandaDynModel, matlab/dyn_model_panda/get_GravityVector.m,
/// g0 = 9.80665), evaluated at three poses. That closed form is built from the identified
/// dynamic coefficients, the URDF from the retrieved feasible parameters (Tables VIII/IX), so
/// they differ by up to ~0.11 Nm here; a wrong frame, sign or parameter in the URDF would show
/// as errors of several Nm. Reference values: the authors' function at these q (rounded to
/// 1e-4 Nm).
#[test]
// The poses are the exact 4-decimal numbers the reference values were evaluated at, not pi/2.
#[allow(clippy::approx_constant)]
fn panda_gravity_matches_the_papers_published_model() {
    let model = ArmModel::from_urdf_file(urdf("panda.urdf"), &Chain::Auto).unwrap().with_gravity_magnitude(9.80665);
    let mut ws = model.workspace();
    let cases: [([f64; 7], [f64; 7]); 3] = [
        ([0.0, 0.0, 0.0, -1.5708, 0.0, 1.5708, 0.7854], [0.0, -25.212, 0.0, 18.524, 0.7158, 1.6714, 0.0]),
        ([0.5, -0.8, 0.3, -2.2, 0.4, 1.9, -0.6], [0.0, 0.6265, -5.9189, 17.2904, 0.7706, 1.7612, 0.0087]),
        ([-1.0, 0.9, -0.7, -1.2, -1.1, 0.8, 1.3], [0.0, -41.3943, -11.5164, 15.1537, -1.4931, -0.6042, 0.0299]),
    ];
    let mut g = [0.0; 7];
    for (q, g_paper) in cases {
        model.gravity_torques(&mut ws, &q, &mut g);
        let worst = g.iter().zip(&g_paper).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 0.15, "g(q) at {q:?}: ours {g:?}, the paper's {g_paper:?} (worst {worst} Nm)");
    }
    // And the kinematics and limits of Franka's description.
    let names: Vec<&str> = model.joints().iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names, (1..=7).map(|i| format!("panda_joint{i}")).collect::<Vec<_>>());
    let j4 = model.joints()[3].limits;
    assert_eq!((j4.lower_rad, j4.upper_rad, j4.effort_nm, j4.velocity_rad_per_s), (-3.0718, -0.0698, 87.0, 2.175));
    assert_eq!(model.tip_link(), "panda_link7");
    let total: f64 = (0..7).map(|i| model.body_mass_kg(i)).sum();
    assert!((total - 16.062_132).abs() < 1e-9, "total mass {total}");
}
