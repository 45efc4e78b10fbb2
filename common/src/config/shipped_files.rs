//! The config files shipped in `config/` are what they say they are.

use super::*;

#[test]
fn paper_toml_is_exactly_the_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/paper.toml");
    assert_eq!(Config::from_file(&path).unwrap(), Config::default());
}

#[test]
fn sea_toml_changes_only_stiffness_and_gains() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sea.toml");
    let sea = Config::from_file(&path).unwrap();
    let mut expected = Config::default();
    expected.joint.stiffness_nm_per_rad = 114.0;
    expected.controller.kp = 100.0;
    expected.controller.kd_s = 2.0;
    assert_eq!(sea, expected);
}
