//! Shared by the arm's integration tests: a seeded generator, the URDF paths, the Pinocchio venv.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// The workspace root (the arm crate's parent directory).
pub fn workspace_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).parent().expect("arm/ has a parent").to_path_buf()
}

/// A URDF of config/urdf/.
pub fn urdf(name: &str) -> PathBuf {
    workspace_root().join("config/urdf").join(name)
}

/// SplitMix64: a small seeded generator, so every run draws the same "random" states.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }
    pub fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}

/// max |a - b| / max(max |b|, floor): the relative error of a vector against a reference.
pub fn rel_err(a: &[f64], b: &[f64], floor: f64) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(floor, |m, x| m.max(x.abs()));
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// The Python interpreter of the venv that holds Pinocchio (target/py-pin under the workspace
/// root), created on first use from tests/requirements-pin.txt.
pub fn pin_python() -> String {
    let root = workspace_root();
    let venv = root.join("target/py-pin");
    let py = venv.join("bin/python").to_string_lossy().into_owned();
    let req = root.join("tests/requirements-pin.txt");
    // One set-up at a time, also across the test binaries that run in parallel: an exclusive
    // lock file next to the venv.
    std::fs::create_dir_all(root.join("target")).expect("create target/");
    let lock = std::fs::File::create(root.join("target/py-pin.lock")).expect("create target/py-pin.lock");
    lock.lock().expect("lock target/py-pin.lock");
    let have = Command::new(&py)
        .args(["-c", "import pinocchio, example_robot_data"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !have {
        let venv_s = venv.to_string_lossy();
        let made = Command::new("python3").args(["-m", "venv", &venv_s]).status().is_ok_and(|s| s.success())
            && Command::new(&py)
                .args(["-m", "pip", "install", "-q", "-r", &req.to_string_lossy()])
                .status()
                .is_ok_and(|s| s.success());
        assert!(
            made,
            "cannot set up Pinocchio in {venv_s}: run `python3 -m venv {venv_s} && {py} -m pip install -r tests/requirements-pin.txt`"
        );
    }
    py
}

/// The path of the reference script.
pub fn pin_script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/pinocchio_reference.py")
}

/// The flexible joint of the free-swing and contact tests: K = 1e4 Nm/rad, n = 100,
/// J_m = 1e-4 kg m², no damping (nothing dissipates: the energy checks).
pub const UNDAMPED_JOINT: flexjoint_arm::FlexJointParams = flexjoint_arm::FlexJointParams {
    gear_ratio: 100.0,
    stiffness_nm_per_rad: 1e4,
    motor_inertia_kgm2: 1e-4,
    motor_damping_nms_per_rad: 0.0,
    link_damping_nms_per_rad: 0.0,
};
