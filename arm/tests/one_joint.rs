//! One joint = the paper: a one-link URDF whose inertia about the axis is the paper's Jl and
//! whose mass and centre of mass give its m g l reproduces `flexjoint_plant_sim`'s JointModel
//! (eqs. 1, 2' with τ/n, 3; q = 0 hanging down, gravity torque m g l sin q).
//!
//! Table 1's m = 3.6 kg at l = 0.5 m would put m l² = 0.9 kg m² above Jl = 0.2219 kg m², which
//! no rigid body can have (its inertia about the centre of mass would be negative): the paper's
//! m and l only ever enter as the product m g l. The URDF keeps that product and Jl with the
//! centre of mass at c = 0.1 m below the axis: mass m g l / (g c), inertia about the centre of
//! mass Jl − m c² about the axis.

mod support;

use flexjoint_arm::{ArmModel, ArmState, Chain, FlexJointParams, FlexibleArm};
use flexjoint_common::config::{DisturbancePlacement, JointParams};
use flexjoint_plant_sim::joint::{Disturbance, FlexibleJoint, JointModel, JointState};
use support::Rng;

const COM_M: f64 = 0.1;

fn paper_joint() -> JointModel {
    // Table 1, with some link damping so that term is compared too.
    JointModel { bl: 0.3, ..JointModel::from(&JointParams::default()) }
}

fn one_link_urdf(p: &JointModel) -> String {
    let mass = p.mgl() / (p.g * COM_M);
    let i_axis = p.jl - mass * COM_M * COM_M;
    assert!(i_axis > 0.0);
    // The axis is y; the centre of mass hangs at -z (down) at q = 0; the other two moments only
    // keep the tensor physical.
    format!(
        r#"<robot name="paper_joint">
  <link name="base"/>
  <joint name="joint" type="revolute">
    <parent link="base"/><child link="link"/>
    <origin xyz="0 0 1" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1" upper="3.1" effort="100" velocity="10"/>
  </joint>
  <link name="link">
    <inertial>
      <origin xyz="0 0 -{COM_M}" rpy="0 0 0"/>
      <mass value="{mass}"/>
      <inertia ixx="{i_axis}" ixy="0" ixz="0" iyy="{i_axis}" iyz="0" izz="0.01"/>
    </inertial>
  </link>
</robot>"#
    )
}

fn arm_of(p: &JointModel) -> FlexibleArm {
    let model = ArmModel::from_urdf_str(&one_link_urdf(p), &Chain::Auto).unwrap().with_gravity_magnitude(p.g);
    let joint = FlexJointParams {
        gear_ratio: p.n,
        stiffness_nm_per_rad: p.ks,
        motor_inertia_kgm2: p.jm,
        motor_damping_nms_per_rad: p.bm,
        link_damping_nms_per_rad: p.bl,
    };
    FlexibleArm::new(model, vec![joint]).unwrap()
}

fn to_arm(x: &JointState) -> ArmState {
    ArmState {
        q_rad: vec![x.q],
        q_dot_rad_per_s: vec![x.q_dot],
        theta_rad: vec![x.theta_m],
        theta_dot_rad_per_s: vec![x.theta_m_dot],
    }
}

fn to_array(x: &ArmState) -> [f64; 4] {
    [x.q_rad[0], x.q_dot_rad_per_s[0], x.theta_rad[0], x.theta_dot_rad_per_s[0]]
}

fn random_state(rng: &mut Rng, p: &JointModel) -> JointState {
    let q = rng.uniform(-3.0, 3.0);
    // Springs loaded up to a few tens of Nm, as in the paper's runs.
    JointState {
        q,
        q_dot: rng.uniform(-3.0, 3.0),
        theta_m: p.n * (q + rng.uniform(-3e-4, 3e-4)),
        theta_m_dot: rng.uniform(-900.0, 900.0),
    }
}

#[test]
fn derivative_is_the_papers_model() {
    let p = paper_joint();
    let mut arm = arm_of(&p);
    let (model, ws) = arm.model_and_workspace();
    assert!((model.mass_matrix(ws, &[0.7])[(0, 0)] - p.jl).abs() < 1e-15);
    let mut rng = Rng::new(11);
    let mut dx = ArmState::zeros(1);
    for _ in 0..50 {
        let x = random_state(&mut rng, &p);
        let (tau_m, rho_m) = (rng.uniform(-0.5, 0.5), rng.uniform(-40.0, 40.0));
        // plant-sim's rho_m is a load on the motor shaft: our external motor torque is -rho_m.
        arm.derivative(&to_arm(&x), 0.0, &[tau_m], &mut |_t, _l: &mut [f64], m: &mut [f64]| m[0] = -rho_m, &mut dx)
            .unwrap();
        // Eqs. (1), (2'), (3) with JointModel's own numbers and torque.
        let tau = p.joint_torque(&x);
        let expected = [
            x.q_dot,
            (tau - p.mgl() * x.q.sin() - p.bl * x.q_dot) / p.jl,
            x.theta_m_dot,
            (tau_m - p.bm * x.theta_m_dot - tau / p.n - rho_m) / p.jm,
        ];
        let got = to_array(&dx);
        for i in 0..4 {
            let e = (got[i] - expected[i]).abs() / expected[i].abs().max(1.0);
            assert!(e < 1e-12, "component {i} at {x:?}: {} vs {} ({e:e})", got[i], expected[i]);
        }
        // Its energy: the same up to the zero of gravity (ours at the base frame's origin, 1 m
        // below the axis, where a mass m = m g l / (g c) counts m g 1 m; the paper's hanging).
        let e_ours = arm.energy(&to_arm(&x)).total_j();
        let offset = p.mgl() / COM_M * 1.0 - p.mgl();
        let e = (e_ours - (p.energy(&x) + offset)).abs() / p.energy(&x).abs().max(1.0);
        assert!(e < 1e-12, "energy {e_ours} vs {} ({e:e})", p.energy(&x) + offset);
    }
}

#[test]
fn rk4_step_equals_plant_sims() {
    // One RK4 step of plant-sim's own integrator (FlexibleJoint::advance) against ours, with the
    // paper's 40 sin(20 pi t) Nm motor disturbance evaluated at the stage times. The increments
    // agree to rounding, so the two derivatives agree wherever RK4 evaluates them.
    let p = paper_joint();
    let mut arm = arm_of(&p);
    let d = Disturbance {
        amplitude: 40.0,
        omega: 20.0 * std::f64::consts::PI,
        offset: 1.5,
        placement: DisturbancePlacement::Motor,
    };
    let mut rng = Rng::new(12);
    let h = 1e-3;
    for _ in 0..30 {
        let x0 = random_state(&mut rng, &p);
        let tau_m = rng.uniform(-0.5, 0.5);
        let mut joint = FlexibleJoint::new(p, d, h).with_state(x0);
        joint.advance(tau_m, h);
        let theirs = joint.state().to_array();
        let mut x = to_arm(&x0);
        arm.step(&mut x, 0.0, h, &[tau_m], &mut |t: f64, _l: &mut [f64], m: &mut [f64]| {
            m[0] = -d.motor_equivalent_nm(t, &p)
        })
        .unwrap();
        let ours = to_array(&x);
        let start = x0.to_array();
        for i in 0..4 {
            let (di_ours, di_theirs) = (ours[i] - start[i], theirs[i] - start[i]);
            let e = (di_ours - di_theirs).abs() / di_theirs.abs().max(1e-9);
            assert!(e < 1e-11, "increment {i} from {x0:?}: {di_ours} vs {di_theirs} ({e:e})");
        }
    }
}

#[test]
fn plant_sims_jacobian_is_our_derivative_differentiated() {
    // JointModel::jacobian (what `flexjoint analyze` linearises) against central differences of
    // our derivative: the same model, also to first order.
    let p = paper_joint();
    let mut arm = arm_of(&p);
    let mut rng = Rng::new(13);
    let (mut fp, mut fm) = (ArmState::zeros(1), ArmState::zeros(1));
    for _ in 0..10 {
        let x = random_state(&mut rng, &p);
        let jac = p.jacobian(&x);
        for c in 0..4 {
            let h = 1e-6 * x.to_array()[c].abs().max(1.0);
            let (mut xp, mut xm) = (x.to_array(), x.to_array());
            xp[c] += h;
            xm[c] -= h;
            let none = &mut flexjoint_arm::NoExternalTorques;
            arm.derivative(&to_arm(&JointState::from_array(xp)), 0.0, &[0.0], none, &mut fp).unwrap();
            arm.derivative(&to_arm(&JointState::from_array(xm)), 0.0, &[0.0], none, &mut fm).unwrap();
            let (a, b) = (to_array(&fp), to_array(&fm));
            for r in 0..4 {
                let fd = (a[r] - b[r]) / (2.0 * h);
                let j = jac.df_dx[r][c];
                assert!((fd - j).abs() <= 1e-6 * j.abs().max(1.0), "d f{r}/d x{c}: {fd} vs {j}");
            }
        }
    }
}
