//! The config's behaviour as a user meets it: values refused naming the key, defaults, round
//! trips, warnings, the arm and Zenoh sections.

use super::*;

/// The dotted key a config's error names (`arm.joint[i].<key>` too), or its message.
fn key_of(text: &str) -> String {
    match Config::from_toml_str(text, "test") {
        Err(e) => e.key().unwrap_or_else(|| e.to_string()),
        Ok(_) => panic!("config {text:?} was accepted"),
    }
}

#[test]
fn implausible_settings_are_warned_about_and_the_defaults_are_not() {
    assert!(Config::default().warnings().is_empty(), "{:?}", Config::default().warnings());
    let mut c = Config::default();
    c.joint.stiffness_nm_per_rad = 1e12;
    let w = c.warnings().join("\n");
    assert!(w.contains("plant.integration_step_s") && w.contains("RK4"), "{w}");
    assert!(w.contains("Nyquist"), "{w}");
    let mut c = Config::default();
    c.timing.period_s = 1e-5;
    c.plant.integration_step_s = 1e-6;
    assert!(c.warnings().join("\n").contains("timing.period_s = 0.00001 s (100 kHz)"), "{:?}", c.warnings());
}

#[test]
fn the_zenoh_section_is_validated_naming_the_key() {
    let ok = Config::from_toml_str(
        "[zenoh]\nmode = \"client\"\nlisten = [\"tcp/0.0.0.0:7447\", \"tcp/[::1]:7448\"]\nconnect = [\"tcp/robot-1.lab:7447\"]\ntopics = [\"/joint/sensor\", \"/log\"]",
        "test",
    )
    .unwrap();
    assert_eq!(ok.zenoh.mode, ZenohMode::Client);
    use crate::topics::Topic;
    assert_eq!(ok.zenoh.bridged_topics(), vec![Topic::Sensor, Topic::Log]);
    assert_eq!(Config::default().zenoh.bridged_topics(), Topic::ALL.to_vec());
    for (text, key) in [
        ("listen = [\"udp/0.0.0.0:7447\"]", "zenoh.listen"),
        ("listen = [\"tcp/0.0.0.0\"]", "zenoh.listen"),
        ("listen = [\"tcp/:7447\"]", "zenoh.listen"),
        ("connect = [\"tcp/host:99999\"]", "zenoh.connect"),
        ("connect = [\"tcp/[zz]:1\"]", "zenoh.connect"),
        ("topics = [\"/joint/sensors\"]", "zenoh.topics"),
        ("queue_messages = 0", "zenoh.queue_messages"),
    ] {
        assert_eq!(key_of(&format!("[zenoh]\n{text}")), key, "{text}");
    }
    assert!(key_of("[zenoh]\nmode = \"router\"").contains("unknown variant"));
    // A Zenoh config file is named relative to the config file, and must exist on the host.
    let d = std::env::temp_dir().join(format!("fj-zenoh-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("stack.toml"), "[zenoh]\nconfig_file = \"z.json5\"\n").unwrap();
    let c = Config::from_file(&d.join("stack.toml")).unwrap();
    assert_eq!(c.zenoh.config_file, d.join("z.json5").display().to_string());
    assert!(matches!(c.check_host(), Err(ConfigError::Invalid { key: "zenoh.config_file", .. })));
    std::fs::write(d.join("z.json5"), "{}").unwrap();
    c.check_host().unwrap();
    std::fs::remove_dir_all(&d).unwrap();
}

const ARM: &str = "[arm]\nurdf = \"urdf/two-link.urdf\"\n\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 5e-5\n\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 5e-5\nkp = 0.3\n";

fn arm_key_of(text: &str) -> String {
    match Config::from_toml_str(text, "test") {
        Err(e) => e.key().unwrap_or_else(|| e.to_string()),
        Ok(_) => panic!("config {text:?} was accepted"),
    }
}

#[test]
fn the_arm_table_parses_with_per_joint_defaults_and_no_arm_changes_nothing() {
    let c = Config::from_toml_str(ARM, "t").unwrap();
    let arm = c.arm.as_ref().unwrap();
    assert_eq!((arm.joints.len(), arm.gravity_m_per_s2, arm.tip_link.as_str()), (2, 9.81, ""));
    assert_eq!((arm.joints[0].kp, arm.joints[1].kp), (None, Some(0.3)));
    assert_eq!(arm.joints[0].motor_damping_nms_per_rad, 0.0);
    assert_eq!(c.arm_joints().len(), 2);
    assert!(Config::default().arm_joints().is_empty(), "the paper's one joint has no arm joints");
    // Round trip, and the effective config of a 1-DOF file has no arm key at all.
    assert_eq!(Config::from_toml_str(&c.to_toml_string(), "t").unwrap(), c);
    let one = Config::default().to_toml_string();
    assert!(!one.contains("arm") && !one.contains("initial_link_angles"), "{one}");
}

#[test]
fn bad_arm_values_name_the_key_with_the_joint() {
    let with = |joint2: &str| ARM.replace("kp = 0.3\n", joint2);
    let second = |from: &str, to: &str| {
        let at = ARM.rfind(from).unwrap();
        format!("{}{to}{}", &ARM[..at], &ARM[at + from.len()..])
    };
    assert_eq!(arm_key_of(&second("gear_ratio = 100.0", "gear_ratio = -1.0")), "arm.joint[2].gear_ratio");
    assert_eq!(arm_key_of(&with("kd_s = nan\n")), "arm.joint[2].kd_s");
    assert_eq!(arm_key_of(&with("nominal_link_inertia_kgm2 = 0.0\n")), "arm.joint[2].nominal_link_inertia_kgm2");
    assert_eq!(arm_key_of(&with("q_filter_time_constant_s = 1e-4\n")), "arm.joint[2].q_filter_time_constant_s");
    assert_eq!(arm_key_of(&with("link_damping_nms_per_rad = -0.1\n")), "arm.joint[2].link_damping_nms_per_rad");
    assert_eq!(
        arm_key_of(&ARM.replacen("stiffness_nm_per_rad = 1e4", "stiffness_nm_per_rad = 0.0", 1)),
        "arm.joint[1].stiffness_nm_per_rad"
    );
    let e = Config::from_toml_str(&with("gear_ratio = -1.0\n"), "t").unwrap_err().to_string();
    assert!(e.contains("gear_ratio"), "a duplicate key is refused by the parser, naming it: {e}");
    // A missing physical key is named by the parser.
    let e = Config::from_toml_str(&ARM.replacen("motor_inertia_kgm2 = 5e-5\n", "", 1), "t").unwrap_err().to_string();
    assert!(e.contains("motor_inertia_kgm2"), "{e}");
    assert_eq!(
        arm_key_of(&format!("{ARM}[scenario]\ninitial_link_angles_rad = [0.1]\n")),
        "scenario.initial_link_angles_rad"
    );
    assert_eq!(arm_key_of(&format!("{ARM}[scenario]\narm_step_joint = 3\n")), "scenario.arm_step_joint");
    assert_eq!(
        arm_key_of(&format!("{ARM}[scenario]\narm_step_joint = 1\narm_scenario = \"free\"\n")),
        "scenario.arm_step_joint"
    );
    // The paper's tracking reference would be ignored by an arm: refused, naming the key.
    assert_eq!(arm_key_of(&format!("{ARM}[scenario]\nreference = \"tracking\"\n")), "scenario.reference");
    // The sensors' noise and resolution apply to every joint of an arm, and are validated as
    // for one joint.
    let noisy = Config::from_toml_str(
        &format!("{ARM}[plant]\ntorque_noise_std_nm = 0.1\nencoder_counts_per_rev = 4096\n"),
        "t",
    );
    assert!(noisy.is_ok(), "{noisy:?}");
    assert_eq!(arm_key_of(&format!("{ARM}[plant]\ntorque_noise_std_nm = -0.1\n")), "plant.torque_noise_std_nm");
    assert_eq!(arm_key_of("[arm]\nurdf = \"a.urdf\"\n"), "arm.joint");
    assert_eq!(arm_key_of(&ARM.replace("urdf = \"urdf/two-link.urdf\"", "urdf = \"\"")), "arm.urdf");
    assert_eq!(arm_key_of(&ARM.replace("[arm]\n", "[arm]\ngravity_m_per_s2 = -9.81\n")), "arm.gravity_m_per_s2");
    // Arm keys without [arm] are refused, not ignored.
    assert_eq!(arm_key_of("[scenario]\ninitial_link_angles_rad = [0.1]"), "scenario.initial_link_angles_rad");
    assert_eq!(arm_key_of("[scenario]\narm_scenario = \"free\""), "scenario.arm_scenario");
    assert_eq!(arm_key_of("[scenario]\narm_step_joint = 1"), "scenario.arm_step_joint");
    let e = Config::from_toml_str(&with("kp = 0.3\nbogus = 1\n"), "t").unwrap_err().to_string();
    assert!(e.contains("bogus"), "{e}");
}

#[test]
fn the_urdf_is_named_relative_to_the_config_file() {
    let d = std::env::temp_dir().join(format!("fj-arm-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    std::fs::write(d.join("arm.toml"), ARM).unwrap();
    let c = Config::from_file(&d.join("arm.toml")).unwrap();
    assert_eq!(c.arm.unwrap().urdf, d.join("urdf/two-link.urdf").display().to_string());
    std::fs::write(d.join("abs.toml"), ARM.replace("urdf/two-link.urdf", "/x/y.urdf")).unwrap();
    assert_eq!(Config::from_file(&d.join("abs.toml")).unwrap().arm.unwrap().urdf, "/x/y.urdf");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn defaults_are_table_1_and_valid() {
    let c = Config::default();
    c.validate().unwrap();
    assert_eq!(c.joint.stiffness_nm_per_rad, 114_000.0);
    assert_eq!(c.joint.link_mass_kg, 3.6);
    assert_eq!(c.joint.gear_ratio, 300.0);
    assert_eq!(c.joint.link_length_m, 0.5);
    assert_eq!(c.joint.link_inertia_kgm2, 0.2219);
    assert_eq!(c.joint.motor_inertia_kgm2, 0.004);
    assert_eq!(c.joint.motor_damping_nms_per_rad, 0.001);
    assert_eq!(c.joint.gravity_m_per_s2, 9.81);
    assert_eq!(c.controller.nominal_link_inertia_kgm2, 0.2);
    assert_eq!(c.controller.q_filter_time_constant_s, 0.01);
    assert_eq!(c.timing.period_s, 0.001);
    assert_eq!(c.disturbance.amplitude, 40.0);
    assert!((c.disturbance.frequency_rad_per_s - 62.831_853_071_795_86).abs() < 1e-12);
}

#[test]
fn round_trips_through_toml() {
    let c = Config::default();
    let back = Config::from_toml_str(&c.to_toml_string(), "roundtrip").unwrap();
    assert_eq!(c, back);
}

#[test]
fn empty_file_means_defaults() {
    assert_eq!(Config::from_toml_str("", "empty").unwrap(), Config::default());
}

#[test]
fn rejects_negative_stiffness_nan_and_priority() {
    assert_eq!(key_of("[joint]\nstiffness_nm_per_rad = -1.0"), "joint.stiffness_nm_per_rad");
    assert_eq!(key_of("[joint]\nlink_mass_kg = nan"), "joint.link_mass_kg");
    assert_eq!(key_of("[disturbance]\namplitude = inf"), "disturbance.amplitude");
    assert_eq!(key_of("[realtime]\ncontroller_priority = 0"), "realtime.controller_priority");
    assert_eq!(key_of("[realtime]\nplant_priority = 100"), "realtime.plant_priority");
    assert_eq!(key_of("[controller]\nq_filter_time_constant_s = 0.0"), "controller.q_filter_time_constant_s");
    assert_eq!(key_of("[realtime]\ncontroller_cpu = 4096"), "realtime.controller_cpu");
    // The instance name is checked where it is parsed (`InstanceName`): the key, the value and
    // the rule, with the TOML position.
    let e = key_of("instance = \"a/b\"");
    assert!(e.contains("invalid value for `instance`: \"a/b\"") && e.contains("line 1"), "{e}");
    assert_eq!(key_of("[plant]\nintegration_step_s = 3e-4"), "plant.integration_step_s");
    assert_eq!(key_of("[scenario]\ncommand_delay_s = 0.5"), "scenario.command_delay_s");
}

#[test]
fn cpu_dma_latency_key_validated_and_mapped() {
    assert_eq!(Config::default().realtime.cpu_latency_request_us(), Some(0));
    let off = Config::from_toml_str("[realtime]\ncpu_dma_latency_us = -1", "t").unwrap();
    assert_eq!(off.realtime.cpu_latency_request_us(), None);
    let ten = Config::from_toml_str("[realtime]\ncpu_dma_latency_us = 10", "t").unwrap();
    assert_eq!(ten.realtime.cpu_latency_request_us(), Some(10));
    assert_eq!(key_of("[realtime]\ncpu_dma_latency_us = -2"), "realtime.cpu_dma_latency_us");
    assert_eq!(key_of("[realtime]\ncpu_dma_latency_us = 3000000000"), "realtime.cpu_dma_latency_us");
    assert!(key_of("[realtime]\ncpu_dma_latency_us = 1.5").contains("cpu_dma_latency_us"));
}

#[test]
fn priority_above_u8_range_or_above_99_names_the_key() {
    // 120 fits a u8, so it reaches validation; 300 fails in the parser, which names the key too.
    assert_eq!(key_of("[realtime]\ncontroller_priority = 120"), "realtime.controller_priority");
    let msg = key_of("[realtime]\ncontroller_priority = 300");
    assert!(msg.contains("controller_priority"), "{msg}");
}

#[test]
fn rejects_unknown_keys_naming_them() {
    let msg = key_of("[joint]\nstifness = 1.0");
    assert!(msg.contains("stifness"), "{msg}");
    let msg = key_of("bogus = 1");
    assert!(msg.contains("bogus"), "{msg}");
    let msg = key_of("[controller]\nmode = \"pid\"");
    assert!(msg.contains("pid"), "{msg}");
}

#[test]
fn error_message_names_key_value_and_range() {
    let e = Config::from_toml_str("[joint]\ngear_ratio = -3.0", "t").unwrap_err().to_string();
    assert!(e.contains("joint.gear_ratio") && e.contains("-3") && e.contains("1 ..= 10000"), "{e}");
}

#[test]
fn mode_names_round_trip() {
    for m in ControlMode::ALL {
        assert_eq!(ControlMode::parse(m.as_str()), Some(m));
        // The config spelling is the same name.
        let toml = format!("[controller]\nmode = \"{m}\"");
        assert_eq!(Config::from_toml_str(&toml, "t").unwrap().controller.mode, m);
    }
    assert_eq!(ControlMode::parse("pid"), None);
}

#[test]
fn mode_codes_are_the_schema_constants_and_round_trip() {
    use crate::samples::control_mode;
    let codes: Vec<u64> = ControlMode::ALL.iter().map(|m| m.code()).collect();
    let schema: Vec<u64> = control_mode::DEFS.iter().map(|d| d.value).collect();
    assert_eq!(codes, schema, "every mode has one schema constant, in order");
    for m in ControlMode::ALL {
        assert_eq!(ControlMode::from_code(m.code()), Some(m));
    }
    assert_eq!(ControlMode::from_code(3), None);
}

#[cfg(feature = "clap")]
#[test]
fn command_line_names_are_the_config_names() {
    use clap::ValueEnum;
    for m in ControlMode::ALL {
        assert_eq!(ControlMode::from_str(m.as_str(), false), Ok(m));
    }
    for r in [Reference::Step, Reference::Tracking] {
        assert_eq!(Reference::from_str(r.as_str(), false), Ok(r));
    }
}

/// `base = "..."`: a config on top of another (docs/CONFIG.md). Keys override table by table, an
/// array of tables is replaced whole, `[]` empties a list, paths stay relative to the file that
/// names them, a chain works and a cycle is refused naming `base`.
#[test]
fn a_config_on_top_of_a_base_overrides_key_by_key() {
    let d = std::env::temp_dir().join(format!("fj-base-cfg-{}", std::process::id()));
    let sub = d.join("presets");
    std::fs::create_dir_all(&sub).unwrap();
    std::fs::write(sub.join("arm.urdf"), "<robot name='x'/>").unwrap();
    std::fs::write(
        sub.join("base.toml"),
        r#"[controller]
kp = 2.0
kd_s = 0.004
[scenario]
initial_link_angles_rad = [0.1, 0.2]
arm_scenario = "cartesian-move"
tip_move_m = [0.0, 0.1, 0.0]
[arm]
urdf = "arm.urdf"
[[arm.joint]]
gear_ratio = 100.0
stiffness_nm_per_rad = 1e4
motor_inertia_kgm2 = 1e-4
[[arm.joint]]
gear_ratio = 100.0
stiffness_nm_per_rad = 1e4
motor_inertia_kgm2 = 1e-4
"#,
    )
    .unwrap();
    let top = d.join("study.toml");
    std::fs::write(
        &top,
        "base = \"presets/base.toml\"\n[controller]\nkp = 3.0\n[scenario]\narm_scenario = \"gravity-comp\"\ntip_move_m = []\n",
    )
    .unwrap();
    let cfg = Config::from_file(&top).unwrap();
    assert_eq!((cfg.controller.kp, cfg.controller.kd_s), (3.0, 0.004), "kp from the top, kd_s from the base");
    assert_eq!(cfg.scenario.arm_scenario, ArmScenario::GravityComp);
    assert!(cfg.scenario.tip_move_m.is_empty());
    assert_eq!(cfg.scenario.initial_link_angles_rad, [0.1, 0.2]);
    let arm = cfg.arm.as_ref().unwrap();
    assert_eq!(arm.joints.len(), 2);
    assert_eq!(Path::new(&arm.urdf), sub.join("arm.urdf").as_path(), "the URDF relative to the base that names it");
    // An array of tables is replaced as a whole: one [[arm.joint]] on top leaves one joint.
    std::fs::write(&top, "base = \"presets/base.toml\"\n[scenario]\ninitial_link_angles_rad = [0.3]\narm_scenario = \"gravity-comp\"\ntip_move_m = []\n[[arm.joint]]\ngear_ratio = 50.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 1e-4\n").unwrap();
    let cfg = Config::from_file(&top).unwrap();
    assert_eq!(cfg.arm.as_ref().unwrap().joints.iter().map(|j| j.gear_ratio).collect::<Vec<_>>(), [50.0]);
    // The merged config is validated as one: the base's move without its scenario is refused.
    std::fs::write(&top, "base = \"presets/base.toml\"\n[scenario]\narm_scenario = \"hold\"\n").unwrap();
    assert!(Config::from_file(&top).is_err());
    // A cycle, and a base that is not a file name.
    std::fs::write(sub.join("a.toml"), "base = \"b.toml\"\n").unwrap();
    std::fs::write(sub.join("b.toml"), "base = \"a.toml\"\n").unwrap();
    let e = Config::from_file(&sub.join("a.toml")).unwrap_err();
    assert_eq!(e.key().as_deref(), Some("base"), "{e}");
    assert!(e.to_string().contains("deep"), "{e}");
    std::fs::write(&top, "base = 7\n").unwrap();
    assert_eq!(Config::from_file(&top).unwrap_err().key().as_deref(), Some("base"));
    std::fs::write(&top, "base = \"missing.toml\"\n").unwrap();
    assert!(matches!(Config::from_file(&top), Err(ConfigError::Read { .. })));
    let _ = std::fs::remove_dir_all(&d);
}

/// The impedance scenarios name what they miss, and the keys of one scenario are refused in
/// another (or without an arm).
#[test]
fn the_impedance_scenarios_name_what_they_need() {
    let arm = "[arm]\nurdf = \"x.urdf\"\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 1e-4\n";
    let with = |scenario: &str| format!("[scenario]\n{scenario}\n{arm}");
    match Config::from_toml_str(&with("arm_scenario = \"hold\""), "t") {
        Err(ConfigError::InvalidArmJoint { joint: 1, field: "impedance_stiffness_nm_per_rad", .. }) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(key_of(&with("arm_scenario = \"joint-move\"")), "arm.joint[1].impedance_stiffness_nm_per_rad");
    assert_eq!(key_of(&with("arm_scenario = \"cartesian-move\"")), "scenario.tip_move_m");
    assert_eq!(key_of(&with("arm_scenario = \"cartesian-move\"\ntip_move_m = [0.0, 1.0]")), "scenario.tip_move_m");
    assert_eq!(key_of(&with("arm_scenario = \"cartesian-move\"\ntip_move_m = [0.0, 0.0, 2.5]")), "scenario.tip_move_m");
    assert_eq!(key_of(&with("arm_scenario = \"cartesian-hold\"\ntip_move_m = [0.0, 0.0, 0.1]")), "scenario.tip_move_m");
    assert_eq!(key_of(&with("target_link_angles_rad = [0.1]")), "scenario.target_link_angles_rad");
    assert_eq!(key_of(&with("arm_scenario = \"cartesian-hold\"\nmove_duration_s = 0.0")), "scenario.move_duration_s");
    assert!(
        Config::from_toml_str(&with("arm_scenario = \"cartesian-move\"\ntip_move_m = [0.0, 0.0, 0.1]"), "t").is_ok()
    );
    assert_eq!(
        key_of(&format!("{}[arm.cartesian]\nstiffness_n_per_m = 0.0\n", with(""))),
        "arm.cartesian.stiffness_n_per_m"
    );
    // The plane: arm only, and its values checked.
    let plane = "[plant.contact]\npoint_m = [0.0, 0.0, 0.1]\nstiffness_n_per_m = 5000.0\n";
    assert_eq!(key_of(plane), "plant.contact");
    assert!(Config::from_toml_str(&format!("{plane}{}", with("")), "t").is_ok());
    assert_eq!(
        key_of(&format!(
            "[plant.contact]\npoint_m = [0.0, 0.0, 0.1]\nnormal = [0.0, 0.0, 0.0]\nstiffness_n_per_m = 1.0\n{}",
            with("")
        )),
        "plant.contact.normal"
    );
    assert_eq!(
        key_of(&format!("[plant.contact]\npoint_m = [0.0, 0.0, 0.1]\nstiffness_n_per_m = -1.0\n{}", with(""))),
        "plant.contact.stiffness_n_per_m"
    );
    for key in ["tip_move_m = [0.0, 0.0, 0.1]", "move_start_s = 1.0", "move_duration_s = 1.0"] {
        let k = key.split(' ').next().unwrap();
        assert_eq!(key_of(&format!("[scenario]\n{key}\n")), format!("scenario.{k}"), "without an arm");
    }
}
