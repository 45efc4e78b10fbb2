//! `[plant]` and `[disturbance]`: what only the simulated plant reads.
//!
//! Why together: neither exists on a real joint. `[plant]` is the simulation itself (integration
//! step, sensor model, safety limits, watchdog); `[disturbance]` is the paper's rho_m(t), which the
//! simulator adds and the controller's DOB must reject without being told.

use super::ConfigError;
use super::check::{finite, non_negative, positive, range};
use super::impedance::ContactParams;
use serde::{Deserialize, Serialize};

/// Settings of the simulated plant that a real joint would not have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantParams {
    /// Fixed RK4 step [s]. Must divide the control period into a whole number of steps.
    /// Default 100 us: h times the fastest mode of Table 1 (sqrt(a) = 717 rad/s) is 0.07, and
    /// halving it changes the metrics by < 1e-8 relative (docs/PHYSICS.md §1).
    pub integration_step_s: f64,
    /// Standard deviation of additive Gaussian noise on the torque sensor [Nm]; 0 = ideal. With
    /// `[arm]`: every joint's sensor, each with its own noise stream.
    pub torque_noise_std_nm: f64,
    /// Encoder resolution [counts per revolution] of both encoders; 0 = ideal (no quantisation).
    /// With `[arm]`: every joint's two encoders.
    pub encoder_counts_per_rev: u32,
    /// Seed of the sensor-noise generator (runs are deterministic for a given seed; an arm's
    /// joint 1 draws the one-joint plant's stream, the others streams of their own).
    pub noise_seed: u64,
    /// Safety limit on |q| [rad]: the plant stops safely beyond it.
    pub link_angle_limit_rad: f64,
    /// Safety limit on |q'| [rad/s].
    pub link_velocity_limit_rad_per_s: f64,
    /// The actuator's torque limit [Nm]: commands beyond it are clamped by the plant.
    pub motor_torque_limit_nm: f64,
    /// Command watchdog [s]: in real-time mode, if no command arrives for this long the plant
    /// applies zero motor torque and flags every sample, until commands resume.
    pub command_watchdog_s: f64,
    /// Arm only: a plane the tip can touch (`[plant.contact]`); absent: free space.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub contact: Option<ContactParams>,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            integration_step_s: 1e-4,
            torque_noise_std_nm: 0.0,
            encoder_counts_per_rev: 0,
            noise_seed: 1,
            link_angle_limit_rad: 3.0,
            link_velocity_limit_rad_per_s: 30.0,
            motor_torque_limit_nm: 200.0,
            command_watchdog_s: 0.005,
            contact: None,
        }
    }
}

/// Where the disturbance of the paper's simulations enters the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DisturbancePlacement {
    /// rho_m of eq. (2'): a load torque on the motor shaft [Nm]. The default: it is what eq. (2)
    /// names rho_m, and with Table 1's stiffness it is the only reading under which an amplitude
    /// of 40 has a visible effect on the joint torque, as the paper's figures show.
    Motor,
    /// Added to the lumped rho of eq. (7) [Nm/s^2]; with ks = 114 000 Nm/rad its effect on tau is
    /// about 1e-4 Nm.
    Lumped,
}

/// The disturbance rho_m(t) = offset + amplitude sin(frequency t).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DisturbanceParams {
    /// Amplitude: Nm for `motor` placement, Nm/s^2 for `lumped` placement. The paper: 40.
    pub amplitude: f64,
    /// Angular frequency [rad/s]. The paper: 20 pi (10 Hz).
    pub frequency_rad_per_s: f64,
    /// Constant part, same unit as `amplitude` (0 in the paper; used to test the DOB).
    pub offset: f64,
    /// Where it enters: "motor" or "lumped".
    pub placement: DisturbancePlacement,
}

impl Default for DisturbanceParams {
    fn default() -> Self {
        Self {
            amplitude: 40.0,
            frequency_rad_per_s: 20.0 * std::f64::consts::PI,
            offset: 0.0,
            placement: DisturbancePlacement::Motor,
        }
    }
}

impl PlantParams {
    /// Every value of `[plant]`, against the control period `period_s` (`timing.period_s`, already
    /// validated): the RK4 step divides the period into a whole number (at most 100 000) of steps,
    /// the noise is non-negative, the limits positive, the watchdog 2 periods ..= 1 s.
    pub(super) fn validate(&self, period_s: f64) -> Result<(), ConfigError> {
        range("plant.integration_step_s", self.integration_step_s, 1e-7, period_s, "1e-7 s ..= timing.period_s")?;
        let ratio = period_s / self.integration_step_s;
        if (ratio - ratio.round()).abs() > 1e-6 * ratio || ratio.round() > 100_000.0 {
            return Err(ConfigError::Invalid {
                key: "plant.integration_step_s",
                value: self.integration_step_s.to_string(),
                allowed: format!(
                    "a whole fraction (at most 1/100000) of timing.period_s = {period_s} s, e.g. {}",
                    period_s / 100.0
                ),
            });
        }
        non_negative("plant.torque_noise_std_nm", self.torque_noise_std_nm)?;
        use super::check::{MAX_LINK_ANGLE_LIMIT_RAD, MAX_LINK_VELOCITY_LIMIT_RAD_S, MAX_MOTOR_TORQUE_NM};
        // Safety limits that can trip: finite, positive, and of the scale of a joint.
        for (key, v, hi) in [
            ("plant.link_angle_limit_rad", self.link_angle_limit_rad, MAX_LINK_ANGLE_LIMIT_RAD),
            ("plant.link_velocity_limit_rad_per_s", self.link_velocity_limit_rad_per_s, MAX_LINK_VELOCITY_LIMIT_RAD_S),
            ("plant.motor_torque_limit_nm", self.motor_torque_limit_nm, MAX_MOTOR_TORQUE_NM),
        ] {
            positive(key, v)?;
            range(key, v, 0.0, hi, &format!("> 0 ..= {hi} (a safety limit must be able to trip)"))?;
        }
        range(
            "plant.command_watchdog_s",
            self.command_watchdog_s,
            2.0 * period_s,
            1.0,
            &format!("2 periods ({} s) ..= 1 s", 2.0 * period_s),
        )?;
        self.contact.as_ref().map_or(Ok(()), ContactParams::validate)
    }
}

impl DisturbanceParams {
    /// Every value of `[disturbance]`: finite, the frequency non-negative.
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
        finite("disturbance.amplitude", self.amplitude)?;
        non_negative("disturbance.frequency_rad_per_s", self.frequency_rad_per_s)?;
        finite("disturbance.offset", self.offset)
    }
}
