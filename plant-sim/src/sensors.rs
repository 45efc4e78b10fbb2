//! The joint's sensors: the torque sensor of eq. (3) and the two encoders.
//!
//! Ideal by default. Optional, deterministic imperfections (seeded): additive Gaussian noise on the
//! torque sensor, and quantisation of both encoder angles to whole counts. Velocities are reported
//! as the drive would estimate them; here they pass through (a real drive's velocity estimate is
//! its own filter and is outside this model).

use crate::joint::{JointModel, JointState};
use flexjoint_common::config::PlantParams;
use std::f64::consts::TAU;

/// What the sensors read at one instant.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SensorReading {
    /// Torque sensor [Nm].
    pub tau_nm: f64,
    /// Motor encoder angle [rad].
    pub motor_angle_rad: f64,
    /// Motor velocity [rad/s].
    pub motor_velocity_rad_s: f64,
    /// Link encoder angle [rad].
    pub link_angle_rad: f64,
    /// Link velocity [rad/s].
    pub link_velocity_rad_s: f64,
}

/// The torque sensor and both encoders.
#[derive(Debug, Clone)]
pub struct JointSensors {
    noise_std_nm: f64,
    counts_per_rev: u32,
    rng: SplitMix64,
}

impl JointSensors {
    /// Sensors as configured.
    pub fn new(p: &PlantParams) -> Self {
        Self {
            noise_std_nm: p.torque_noise_std_nm,
            counts_per_rev: p.encoder_counts_per_rev,
            rng: SplitMix64(p.noise_seed),
        }
    }

    /// The sensors of joint `joint` (0-based) of an arm, as configured in `[plant]`: the same noise
    /// level and resolution on every joint, each joint's noise its own stream. Joint 0's stream is
    /// the one-joint plant's (the seed itself); joint i > 0 starts at the i-th output of a
    /// generator seeded from the seed, a state unrelated to the others' (seeding with seed + i
    /// would not do: SplitMix64 steps its state by a constant, so such streams are one stream
    /// shifted by a sample).
    pub fn for_joint(p: &PlantParams, joint: usize) -> Self {
        let mut s = Self::new(p);
        if joint > 0 {
            let mut seeder = SplitMix64(p.noise_seed ^ 0xD1B5_4A32_D192_ED03);
            for _ in 0..joint {
                s.rng.0 = seeder.next_u64();
            }
        }
        s
    }

    /// Ideal sensors.
    pub fn ideal() -> Self {
        Self { noise_std_nm: 0.0, counts_per_rev: 0, rng: SplitMix64(0) }
    }

    /// Read the sensors for a state. Allocation-free.
    pub fn read(&mut self, model: &JointModel, x: &JointState) -> SensorReading {
        self.read_values(&SensorReading {
            tau_nm: model.joint_torque(x),
            motor_angle_rad: x.theta_m,
            motor_velocity_rad_s: x.theta_m_dot,
            link_angle_rad: x.q,
            link_velocity_rad_s: x.q_dot,
        })
    }

    /// What the sensors read of the true values `truth` (one joint of an arm, say): the torque
    /// plus noise, both angles quantised, the velocities as they are. Allocation-free.
    pub fn read_values(&mut self, truth: &SensorReading) -> SensorReading {
        let mut tau = truth.tau_nm;
        if self.noise_std_nm > 0.0 {
            tau += self.noise_std_nm * self.rng.gaussian();
        }
        SensorReading {
            tau_nm: tau,
            motor_angle_rad: self.quantise(truth.motor_angle_rad),
            motor_velocity_rad_s: truth.motor_velocity_rad_s,
            link_angle_rad: self.quantise(truth.link_angle_rad),
            link_velocity_rad_s: truth.link_velocity_rad_s,
        }
    }

    fn quantise(&self, angle: f64) -> f64 {
        if self.counts_per_rev == 0 {
            return angle;
        }
        let step = TAU / f64::from(self.counts_per_rev);
        (angle / step).floor() * step
    }
}

/// SplitMix64: a tiny, well-distributed, seedable generator (no dependency, no allocation).
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1].
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller, one of the pair).
    fn gaussian(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flexjoint_common::config::JointParams;

    #[test]
    fn ideal_sensor_reads_eq_3() {
        let m = JointModel::from(&JointParams::default());
        let x = JointState { q: 0.1, q_dot: 0.2, theta_m: 30.003, theta_m_dot: 60.0 };
        let r = JointSensors::ideal().read(&m, &x);
        assert!((r.tau_nm - 114_000.0 * (30.003 / 300.0 - 0.1)).abs() < 1e-9);
        assert_eq!((r.link_angle_rad, r.motor_velocity_rad_s), (0.1, 60.0));
    }

    #[test]
    fn noise_has_the_configured_std_and_is_deterministic() {
        let m = JointModel::from(&JointParams::default());
        let p = PlantParams { torque_noise_std_nm: 0.05, noise_seed: 42, ..Default::default() };
        let (mut a, mut b) = (JointSensors::new(&p), JointSensors::new(&p));
        let x = JointState::default();
        let xs: Vec<f64> = (0..50_000).map(|_| a.read(&m, &x).tau_nm).collect();
        let ys: Vec<f64> = (0..50_000).map(|_| b.read(&m, &x).tau_nm).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let std = (xs.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt();
        assert!(mean.abs() < 0.002 && (std - 0.05).abs() < 0.002, "mean {mean} std {std}");
    }

    /// An arm's joints: joint 0 reads as the one-joint plant does; the joints' noise streams are
    /// uncorrelated (a shifted copy of one stream would correlate fully at lag 1).
    #[test]
    fn each_joint_of_an_arm_has_its_own_noise_stream() {
        let p = PlantParams { torque_noise_std_nm: 1.0, noise_seed: 7, ..Default::default() };
        let m = JointModel::from(&JointParams::default());
        let x = JointState::default();
        let n = 20_000;
        let one: Vec<f64> = {
            let mut s = JointSensors::new(&p);
            (0..n).map(|_| s.read(&m, &x).tau_nm).collect()
        };
        let streams: Vec<Vec<f64>> = (0..4)
            .map(|j| {
                let mut s = JointSensors::for_joint(&p, j);
                (0..n).map(|_| s.read_values(&SensorReading::default()).tau_nm).collect()
            })
            .collect();
        assert_eq!(streams[0], one, "joint 0 is the one-joint plant's stream");
        let corr = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>() / a.len() as f64;
        for i in 0..4 {
            for j in 0..4 {
                if i != j {
                    for lag in 0..3 {
                        let r = corr(&streams[i][lag..], &streams[j][..n - lag]);
                        assert!(r.abs() < 0.05, "joints {i}, {j} at lag {lag}: correlation {r}");
                    }
                }
            }
        }
    }

    #[test]
    fn encoders_quantise_to_whole_counts() {
        let m = JointModel::from(&JointParams::default());
        let p = PlantParams { encoder_counts_per_rev: 4096, ..Default::default() };
        let step = TAU / 4096.0;
        let r = JointSensors::new(&p).read(&m, &JointState { q: 2.5 * step, ..Default::default() });
        assert!((r.link_angle_rad - 2.0 * step).abs() < 1e-15);
    }
}
