//! What a config's stack is made of: its plant model and its controller, for any number of joints.
//!
//! Why one place: the paper's joint (`[joint]`) and an arm (`[arm]`, a URDF) are the one stack with
//! N = 1 or N joints; the processes, `simulate`, the recorder and the reports never ask which. The
//! only questions that depend on it are answered here — which physics the plant steps
//! ([`plant`]: `flexjoint_plant_sim::JointPlant` or [`crate::arm::ArmPlant`]) and which outer loop
//! the controller runs ([`control_cycle`]: the paper's reference or gravity compensation, which
//! needs the controller's own model of the URDF) — and, in `crate::analysis`, which 1-DOF loop
//! each joint is linearised as.
//!
//! **Checks that need the URDF** ([`load_arm`], [`check`]): the file can be read and is a serial
//! chain (`arm.urdf`, `arm.tip_link`), it has as many revolute joints as the config has
//! `[[arm.joint]]` tables (`arm.joint`), and the initial pose is inside its limits
//! (`scenario.initial_link_angles_rad`). Each failure is a [`SetupError`] naming the key.

use crate::arm::ArmPlant;
use flexjoint_arm::{ArmModel, Chain, FlexJointParams, FlexParamsError, LoadError};
use flexjoint_common::config::Config;
use flexjoint_controller::ControlCycle;
use flexjoint_plant_sim::{JointPlant, Plant, PlantModel};

/// A simulated plant of any config: the physics behind a trait object.
pub type AnyPlant = Plant<Box<dyn PlantModel + Send>>;

/// A config that cannot be set up as a stack (a check against the URDF failed). Each variant names
/// the config key it is about ([`Self::key`]); the binary exits 2 on it, as on a bad config.
#[derive(Debug, thiserror::Error)]
pub enum SetupError {
    /// The config has no `[arm]` table.
    #[error("the config has no [arm] table")]
    NoArm,
    /// The URDF cannot be read or is not a usable serial chain.
    #[error("invalid value for `{key}`: cannot load the arm from {path}: {source}")]
    Urdf {
        /// `arm.urdf`, or `arm.tip_link` for an unknown tip.
        key: &'static str,
        /// The URDF file.
        path: String,
        /// What is wrong with it.
        source: LoadError,
    },
    /// The URDF's chain has another number of revolute joints than there are `[[arm.joint]]`.
    #[error(
        "invalid value for `arm.joint`: {configured} [[arm.joint]] tables, but {path} has {dof} revolute joints on its chain ({names})"
    )]
    JointCount {
        /// The URDF file.
        path: String,
        /// Its joints on the chain.
        dof: usize,
        /// `[[arm.joint]]` tables.
        configured: usize,
        /// The URDF joints' names, in chain order.
        names: String,
    },
    /// The controller's gains fail the stability rule (docs/FAULTS.md, "Who may move the joints").
    #[error("unsafe gains: {0}")]
    UnsafeLoop(#[from] crate::analysis::UnsafeLoop),
    /// An initial link angle outside its joint's URDF position limits.
    #[error(
        "invalid value for `scenario.initial_link_angles_rad`: joint {joint} ({name}) at {q_rad} rad is outside its URDF limits [{lower_rad}, {upper_rad}] rad"
    )]
    InitialAngle {
        /// Joint, 1 ..= N.
        joint: usize,
        /// The URDF joint's name.
        name: String,
        /// The configured angle [rad].
        q_rad: f64,
        /// Lower limit [rad].
        lower_rad: f64,
        /// Upper limit [rad].
        upper_rad: f64,
    },
    /// The contact plane touches the tip at the start (the initial equilibrium ignores it).
    #[error(
        "invalid value for `plant.contact`: the tip ({tip_link}) starts {depth_mm:.1} mm inside the plane; place the plane where the tip is free at scenario.initial_link_angles_rad"
    )]
    ContactAtStart {
        /// The tip link.
        tip_link: String,
        /// How deep [mm].
        depth_mm: f64,
    },
    /// A joint parameter the arm refuses (validation normally catches it first).
    #[error("invalid value for `arm.joint[{joint}]`: {source}", joint = joint_of(.0), source = .0)]
    Params(FlexParamsError),
}

fn joint_of(e: &FlexParamsError) -> usize {
    match e {
        FlexParamsError::OutOfRange { joint, .. } => joint + 1,
        FlexParamsError::JointCount { .. } => 0,
    }
}

impl SetupError {
    /// The config key the error is about, e.g. `arm.urdf`.
    pub fn key(&self) -> String {
        match self {
            SetupError::NoArm => "arm".to_owned(),
            SetupError::Urdf { key, .. } => (*key).to_owned(),
            SetupError::JointCount { .. } => "arm.joint".to_owned(),
            SetupError::InitialAngle { .. } => "scenario.initial_link_angles_rad".to_owned(),
            SetupError::Params(FlexParamsError::OutOfRange { joint, key, .. }) => {
                format!("arm.joint[{}].{key}", joint + 1)
            }
            SetupError::Params(FlexParamsError::JointCount { .. }) => "arm.joint".to_owned(),
            SetupError::UnsafeLoop(_) => "controller".to_owned(),
            SetupError::ContactAtStart { .. } => "plant.contact".to_owned(),
        }
    }
}

/// The arm of a config: its rigid-body model (gravity `arm.gravity_m_per_s2`) and the joint
/// parameters of every `[[arm.joint]]`, checked against each other.
pub fn load_arm(cfg: &Config) -> Result<(ArmModel, Vec<FlexJointParams>), SetupError> {
    let arm = cfg.arm.as_ref().ok_or(SetupError::NoArm)?;
    let chain = if arm.tip_link.is_empty() { Chain::Auto } else { Chain::ToTip(arm.tip_link.clone()) };
    let model = ArmModel::from_urdf_file(&arm.urdf, &chain).map_err(|source| SetupError::Urdf {
        key: if matches!(source, LoadError::UnknownTip { .. }) { "arm.tip_link" } else { "arm.urdf" },
        path: arm.urdf.clone(),
        source,
    })?;
    let model = model.with_gravity_magnitude(arm.gravity_m_per_s2);
    if model.dof() != arm.joints.len() {
        return Err(SetupError::JointCount {
            path: arm.urdf.clone(),
            dof: model.dof(),
            configured: arm.joints.len(),
            names: model.joints().iter().map(|j| j.name.as_str()).collect::<Vec<_>>().join(", "),
        });
    }
    let joints = arm
        .joints
        .iter()
        .map(|j| FlexJointParams {
            gear_ratio: j.gear_ratio,
            stiffness_nm_per_rad: j.stiffness_nm_per_rad,
            motor_inertia_kgm2: j.motor_inertia_kgm2,
            motor_damping_nms_per_rad: j.motor_damping_nms_per_rad,
            link_damping_nms_per_rad: j.link_damping_nms_per_rad,
        })
        .collect();
    Ok((model, joints))
}

/// The simulated plant of `cfg`: the paper's joint, or the arm of its `[arm]` (from the URDF), in
/// the scenario's initial state.
pub fn plant(cfg: &Config) -> Result<AnyPlant, SetupError> {
    Ok(Plant::new(plant_model(cfg)?))
}

/// The model [`plant`] steps, on its own (to wrap it, e.g. in a test that charges its cost).
pub fn plant_model(cfg: &Config) -> Result<Box<dyn PlantModel + Send>, SetupError> {
    Ok(match &cfg.arm {
        None => Box::new(JointPlant::new(cfg)),
        Some(_) => {
            let (model, joints) = load_arm(cfg)?;
            Box::new(ArmPlant::new(cfg, model, joints)?)
        }
    })
}

/// The controller of `cfg`: the paper's PD (+ DOB) on its joint, or on every joint of its arm with
/// gravity compensation from the controller's own model of the URDF (a second instance, loaded
/// here: the controller shares nothing with the plant).
pub fn control_cycle(cfg: &Config) -> Result<ControlCycle, SetupError> {
    Ok(match &cfg.arm {
        None => ControlCycle::paper(cfg),
        Some(_) => ControlCycle::arm(cfg, load_arm(cfg)?.0),
    })
}

/// The joints' names: the URDF's for an arm (chain order), `joint` for the paper's one joint.
pub fn joint_names(cfg: &Config) -> Result<Vec<String>, SetupError> {
    Ok(match &cfg.arm {
        None => vec!["joint".to_owned()],
        Some(_) => load_arm(cfg)?.0.joints().iter().map(|j| j.name.clone()).collect(),
    })
}

/// Everything a process checks before it starts: the plant and the controller can be built.
pub fn check(cfg: &Config) -> Result<(), SetupError> {
    plant(cfg)?;
    control_cycle(cfg)?;
    Ok(())
}
