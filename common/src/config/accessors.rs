//! What the rest of the stack asks a [`Config`] beyond its sections' values: counts, the joints,
//! per-joint views.
//!
//! Why here: whether a run is the paper's one joint or an `[arm]`, and what that means for the
//! joint count, the gear ratios, the scenario's name or one joint's paper model, is answered by
//! these methods next to the sections they read (live tuning, `crate::params`, asks only them).

use super::{ArmJointParams, ArmScenario, Config};

impl Config {
    /// Number of control periods in the scenario.
    pub fn cycles(&self) -> u64 {
        (self.scenario.duration_s / self.timing.period_s).round() as u64
    }

    /// Number of RK4 steps per control period.
    pub fn substeps_per_period(&self) -> u32 {
        (self.timing.period_s / self.plant.integration_step_s).round() as u32
    }

    /// The `[[arm.joint]]` tables, in file order; empty for the paper's one joint (no `[arm]`).
    pub fn arm_joints(&self) -> &[ArmJointParams] {
        match &self.arm {
            Some(arm) => &arm.joints,
            None => &[],
        }
    }

    /// The `[[arm.joint]]` tables, to change in place; empty for the paper's one joint.
    pub fn arm_joints_mut(&mut self) -> &mut [ArmJointParams] {
        match &mut self.arm {
            Some(arm) => &mut arm.joints,
            None => &mut [],
        }
    }

    /// Whether the controller runs a control law (not in an arm's scenario `free`: zero torque,
    /// the plant's physics check), so that its cycles are control samples with metrics.
    pub fn runs_control_law(&self) -> bool {
        !(self.arm.is_some() && self.scenario.arm_scenario == ArmScenario::Free)
    }

    /// The number of joints the stack runs: the arm's, or the paper's one joint.
    pub fn joint_count(&self) -> usize {
        self.arm.as_ref().map_or(1, |a| a.joints.len())
    }

    /// Every joint's gear ratio n_i, joint 1 first (the paper's joint: `joint.gear_ratio`).
    pub fn gear_ratios(&self) -> Vec<f64> {
        match &self.arm {
            Some(arm) => arm.joints.iter().map(|j| j.gear_ratio).collect(),
            None => vec![self.joint.gear_ratio],
        }
    }

    /// The scenario's name in reports: an arm's `scenario.arm_scenario`, the paper's joint's
    /// `scenario.reference`.
    pub fn scenario_name(&self) -> &'static str {
        match &self.arm {
            Some(_) => self.scenario.arm_scenario.as_str(),
            None => self.scenario.reference.as_str(),
        }
    }

    /// The joint (0-based) a run's one-line summaries follow (the live timing summary's rms e,
    /// `metrics` in the reports): the arm's stepped joint, else the first.
    pub fn summary_joint(&self) -> usize {
        self.scenario.arm_step_joint.map_or(0, |j| j - 1)
    }

    /// The nominal pose, one angle per joint: an arm's `scenario.initial_link_angles_rad`, or all
    /// zeros when it is not given; the paper's joint hanging at q = 0. The plant starts there; an
    /// arm's controller takes its nominal link inertias M_ii there; `flexjoint analyze`
    /// linearises every joint there.
    pub fn nominal_pose_rad(&self) -> Vec<f64> {
        let n = self.joint_count();
        if self.scenario.initial_link_angles_rad.is_empty() {
            vec![0.0; n]
        } else {
            self.scenario.initial_link_angles_rad.clone()
        }
    }

    /// Joint `i` (0-based) of an `[arm]` config as a one-joint config: `[joint]` takes the
    /// `[[arm.joint]]` table's gear ratio, stiffness, rotor inertia and dampings, and
    /// `link_inertia_kgm2`; `[controller]` takes the joint's gains, Q31 time constant and nominal
    /// link inertia `nominal_link_inertia_kgm2` (each absent per-joint key: `[controller]`'s).
    /// Everything else (timing, mode, limits) is this config's. The one place the arm controller
    /// (one `TorqueController` per joint) and `flexjoint analyze` (one 1-DOF loop per joint) make
    /// a joint's paper model. `[joint]`'s link mass and length are left as they are: the caller
    /// says what gravity does to the joint.
    ///
    /// Panics if there is no `[arm]` or no joint `i` (callers hold a validated arm config).
    pub fn arm_joint_config(&self, i: usize, link_inertia_kgm2: f64, nominal_link_inertia_kgm2: f64) -> Config {
        let arm = self.arm.as_ref().expect("arm_joint_config needs a config with [arm]");
        let j = &arm.joints[i];
        let mut c = self.clone();
        c.joint.gear_ratio = j.gear_ratio;
        c.joint.stiffness_nm_per_rad = j.stiffness_nm_per_rad;
        c.joint.motor_inertia_kgm2 = j.motor_inertia_kgm2;
        c.joint.motor_damping_nms_per_rad = j.motor_damping_nms_per_rad;
        c.joint.link_damping_nms_per_rad = j.link_damping_nms_per_rad;
        c.joint.link_inertia_kgm2 = link_inertia_kgm2;
        c.controller.kp = j.kp.unwrap_or(self.controller.kp);
        c.controller.kd_s = j.kd_s.unwrap_or(self.controller.kd_s);
        c.controller.nominal_link_inertia_kgm2 = nominal_link_inertia_kgm2;
        c.controller.q_filter_time_constant_s =
            j.q_filter_time_constant_s.unwrap_or(self.controller.q_filter_time_constant_s);
        c
    }
}
