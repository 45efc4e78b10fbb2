//! The `flexjoint` binary as a user meets it: help, config handling, simulate, bode.

use std::path::PathBuf;
use std::process::{Command, Output};

fn flexjoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexjoint")).args(args).output().expect("run flexjoint")
}

fn text(o: &Output) -> (String, String) {
    (String::from_utf8_lossy(&o.stdout).into_owned(), String::from_utf8_lossy(&o.stderr).into_owned())
}

/// A file in the system temp directory, removed when dropped (pass or fail).
struct TempFile(PathBuf);

impl TempFile {
    fn to_str(&self) -> Option<&str> {
        self.0.to_str()
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn temp_file(name: &str, contents: &str) -> TempFile {
    let p = std::env::temp_dir().join(format!("flexjoint-cli-{}-{name}", std::process::id()));
    std::fs::write(&p, contents).unwrap();
    TempFile(p)
}

fn repo(path: &str) -> String {
    format!("{}/{path}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn help_explains_every_subcommand() {
    let o = flexjoint(&["--help"]);
    assert!(o.status.success());
    let (out, _) = text(&o);
    for sub in [
        "launch",
        "plant-sim",
        "controller",
        "logger",
        "simulate",
        "bode",
        "config",
        "analyze",
        "report",
        "reproduce",
        "bench",
    ] {
        assert!(out.contains(sub), "--help does not list {sub}:\n{out}");
        let o = flexjoint(&[sub, "--help"]);
        assert!(o.status.success(), "{sub} --help failed");
        assert!(text(&o).0.len() > 80, "{sub} --help says too little");
    }
}

#[test]
fn config_show_prints_table_1() {
    let o = flexjoint(&["config", "show"]);
    assert!(o.status.success());
    let (out, _) = text(&o);
    for line in [
        "stiffness_nm_per_rad = 114000.0",
        "link_mass_kg = 3.6",
        "gear_ratio = 300.0",
        "link_length_m = 0.5",
        "link_inertia_kgm2 = 0.2219",
        "motor_inertia_kgm2 = 0.004",
        "motor_damping_nms_per_rad = 0.001",
        "gravity_m_per_s2 = 9.81",
        "nominal_link_inertia_kgm2 = 0.2",
        "q_filter_time_constant_s = 0.01",
        "period_s = 0.001",
    ] {
        assert!(out.contains(line), "config show lacks {line:?}:\n{out}");
    }
}

#[test]
fn config_check_rejects_bad_values_with_exit_2_naming_the_key() {
    for (name, body, key) in [
        ("neg.toml", "[joint]\nstiffness_nm_per_rad = -114000.0\n", "joint.stiffness_nm_per_rad"),
        ("nan.toml", "[joint]\nlink_inertia_kgm2 = nan\n", "joint.link_inertia_kgm2"),
        ("unknown.toml", "[controller]\nkpp = 1.0\n", "kpp"),
        ("prio.toml", "[realtime]\ncontroller_priority = 120\n", "realtime.controller_priority"),
        ("syntax.toml", "[joint\n", "joint"),
        // Values of the type but of no physical sense (issue #25 item 9).
        ("gear.toml", "[joint]\ngear_ratio = 1e9\n", "joint.gear_ratio"),
        ("angle.toml", "[plant]\nlink_angle_limit_rad = 1e300\n", "plant.link_angle_limit_rad"),
        ("speed.toml", "[plant]\nlink_velocity_limit_rad_per_s = 1e12\n", "plant.link_velocity_limit_rad_per_s"),
    ] {
        let f = temp_file(name, body);
        let o = flexjoint(&["config", "check", f.to_str().unwrap()]);
        let (_, err) = text(&o);
        assert_eq!(o.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(key), "{name}: message does not name {key}: {err}");
    }
    let o = flexjoint(&["config", "check", "/nonexistent/flexjoint.toml"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn shipped_configs_are_valid() {
    for f in [
        "config/paper.toml",
        "config/sea.toml",
        "config/two-link.toml",
        "config/panda.toml",
        "config/panda-step.toml",
        "config/chain20.toml",
    ] {
        let o = flexjoint(&["config", "check", &repo(f)]);
        assert!(o.status.success(), "{f}: {}", text(&o).1);
    }
}

/// `flexjoint ARGS`, killed (and the test failed) if it has not ended within `secs`.
fn flexjoint_within(args: &[&str], secs: u64) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run flexjoint");
    let t = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > std::time::Duration::from_secs(secs) {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("flexjoint {args:?} still running after {secs} s (hangs): {}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Issue #25 item 8: a FIFO or a device where the stack expects a file (the config, the URDF, a
/// recording) used to hang (a FIFO's open waits for a writer) or read without end (`/dev/zero`:
/// 2.2 GB in 5 s). Every file is opened as a regular file with a size bound: refused at once,
/// naming the file and what it is.
#[test]
fn a_fifo_or_a_device_where_a_file_is_expected_is_refused_at_once() {
    let fifo = std::env::temp_dir().join(format!("flexjoint-cli-{}-fifo", std::process::id()));
    let _ = std::fs::remove_file(&fifo);
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    // SAFETY: mkfifo on a path of our own.
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let fifo_s = fifo.to_str().unwrap();
    let two_link = std::fs::read_to_string(repo("config/two-link.toml")).unwrap();
    let zero_urdf =
        temp_file("zero_urdf.toml", &two_link.replace("urdf = \"urdf/two-link.urdf\"", "urdf = \"/dev/zero\""));
    let fifo_urdf =
        temp_file("fifo_urdf.toml", &two_link.replace("urdf = \"urdf/two-link.urdf\"", &format!("urdf = {fifo_s:?}")));
    let big = temp_file("big.toml", &"# padding\n".repeat(200_000));
    for (args, expect) in [
        (vec!["config", "check", fifo_s], "is a FIFO, not a regular file"),
        (vec!["simulate", "--config", fifo_s], "is a FIFO, not a regular file"),
        (vec!["simulate", "--config", "/dev/zero"], "is a character device, not a regular file"),
        (vec!["config", "check", big.to_str().unwrap()], "larger than 1048576 bytes"),
        (vec!["simulate", "--config", zero_urdf.to_str().unwrap()], "/dev/zero is a character device"),
        (vec!["config", "check", fifo_urdf.to_str().unwrap()], "is a FIFO, not a regular file"),
        (vec!["report", fifo_s], "is not a regular file"),
        (vec!["report", "/dev/zero"], "is not a regular file"),
    ] {
        let o = flexjoint_within(&args, 10);
        let (_, err) = text(&o);
        assert!(!o.status.success(), "{args:?}: {err}");
        assert!(err.contains(expect), "{args:?}: {err}");
    }
    std::fs::remove_file(&fifo).unwrap();
}

/// Issue #25 item 2: gains that pass the type check (kp finite, kd ≥ 0) but leave the torque loop
/// unstable, or with less delay margin than `controller.min_delay_margin_s`, are refused before
/// anything starts by everything that would command the joints and by `config check`, with the
/// figures; `simulate` (which moves nothing) warns and runs.
#[test]
fn unsafe_gains_are_refused_at_start_by_launch_controller_and_config_check() {
    for (name, body, expect) in [
        ("kp.toml", "[controller]\nkp = 1e308\n", "is unstable under pd+dob"),
        ("kd.toml", "[controller]\nkd_s = 0.0\n", "is unstable under pd+dob"),
        ("floor.toml", "[controller]\nmin_delay_margin_s = 0.002\n", "below the 2000 us required"),
    ] {
        let f = temp_file(name, body);
        let path = f.to_str().unwrap();
        for args in [
            vec!["config", "check", path],
            vec!["launch", "--config", path, "--duration", "0.2", "--instance", "unsafe_gains"],
            vec!["controller", "--config", path, "--duration", "0.2", "--instance", "unsafe_gains"],
        ] {
            let o = flexjoint(&args);
            let (_, err) = text(&o);
            assert_eq!(o.status.code(), Some(2), "{name}, {}: {err}", args[0]);
            assert!(
                err.contains("unsafe gains: joint: the torque loop") && err.contains(expect),
                "{name}, {}: {err}",
                args[0]
            );
        }
    }
    let f = temp_file("kd_sim.toml", "[controller]\nkd_s = 0.0\n");
    let o = flexjoint(&["simulate", "--config", f.to_str().unwrap(), "--duration", "0.05"]);
    let (_, err) = text(&o);
    assert!(err.contains("WARNING: unsafe gains") && err.contains("simulated anyway"), "{err}");
}

#[test]
fn bad_config_stops_simulate_before_anything_runs() {
    let f = temp_file("bad_sim.toml", "[timing]\nperiod_s = 0.0\n");
    let o = flexjoint(&["simulate", "--config", f.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).1.contains("timing.period_s"));
    let o = flexjoint(&["simulate", "--duration", "-1"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).1.contains("scenario.duration_s"));
}

#[test]
fn simulate_writes_csv_and_json_metrics() {
    let csv = std::env::temp_dir().join(format!("flexjoint-cli-{}-sim.csv", std::process::id()));
    let o = flexjoint(&["simulate", "--duration", "1", "--json", "--csv", csv.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o).1);
    let (out, _) = text(&o);
    for key in ["\"rms_e\":", "\"max_abs_e\":", "\"ss_err\":", "\"tone_amp\":", "\"rms_tau_m\":", "\"max_abs_tau_m\":"]
    {
        assert!(out.contains(key), "{out}");
    }
    let body = std::fs::read_to_string(&csv).unwrap();
    let mut lines = body.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // The paper's twelve columns, as they always were, then the rest.
    let paper = "t_s,tau_d_nm,tau_d_rate_nm_s,tau_nm,tau_rate_nm_s,e_nm,u_nm,d_hat_nm,tau_m_nm,q_rad,theta_m_over_n_rad,rho_m_nm";
    assert_eq!(header[..12].join(","), paper);
    assert_eq!(header[12..], ["dq_rad_s", "theta_rad", "dtheta_rad_s", "d_nm", "coupling_nm"]);
    assert_eq!(lines.count(), 1000, "one row per control sample");
    let _ = std::fs::remove_file(csv);
}

#[test]
fn simulate_an_arm_writes_per_joint_columns_and_metrics() {
    let csv = std::env::temp_dir().join(format!("flexjoint-cli-{}-arm.csv", std::process::id()));
    let o = flexjoint(&[
        "simulate",
        "--config",
        &repo("config/panda.toml"),
        "--duration",
        "0.6",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let (out, _) = text(&o);
    let v: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(v["joint_metrics"].as_array().unwrap().len(), 7, "{out}");
    assert!(v["joint_metrics"][3]["rms_e"].is_f64() && v["joint_metrics"][3]["max_abs_coupling"].is_f64(), "{out}");
    let body = std::fs::read_to_string(&csv).unwrap();
    let mut lines = body.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    // The per-joint columns, then the tip's (issue #28).
    assert_eq!(header.len(), 1 + 16 * 7 + 7);
    assert_eq!(
        header[1 + 16 * 7..],
        ["ee_x_m", "ee_y_m", "ee_z_m", "ee_ref_x_m", "ee_ref_y_m", "ee_ref_z_m", "f_contact_n"]
    );
    assert_eq!(header[..4], ["t_s", "tau_d1_nm", "tau_d_rate1_nm_s", "tau1_nm"]);
    for name in ["q1_rad", "dq1_rad_s", "theta1_rad", "dtheta1_rad_s", "tau1_nm", "tau_m1_nm", "d7_nm", "coupling7_nm"]
    {
        assert!(header.contains(&name), "{name} not in {header:?}");
    }
    assert_eq!(header[1 + 16 * 6 + 7], "tau_m7_nm");
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|x| x.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 600, "one row per control sample");
    // The preset holds the flange (0.5 s of the 0.6 s before its move starts) where it started:
    // ~0.3 m ahead of the base and 0.5 m up (Franka's ready pose), the reference on it, no contact.
    for r in &rows {
        let (tip, reference) = (&r[1 + 16 * 7..1 + 16 * 7 + 3], &r[1 + 16 * 7 + 3..1 + 16 * 7 + 6]);
        assert!(tip[0] > 0.2 && tip[0] < 0.4 && tip[2] > 0.4 && tip[2] < 0.7, "{tip:?}");
        let err: f64 = tip.iter().zip(reference).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
        assert!(err < 1e-3, "the flange {err} m from its reference");
        assert_eq!(r[1 + 16 * 7 + 6], 0.0, "no plane: no contact force");
    }
    let _ = std::fs::remove_file(csv);
    // The two-link preset runs too (and the 1-DOF CSV kept its 12 first columns: the test above).
    let o = flexjoint(&["simulate", "--config", &repo("config/two-link.toml"), "--duration", "0.2"]);
    assert!(o.status.success(), "{}", text(&o).1);
}

#[test]
fn a_bad_arm_config_exits_2_naming_the_key() {
    let two_link = std::fs::read_to_string(repo("config/two-link.toml")).unwrap();
    let abs =
        two_link.replace("urdf = \"urdf/two-link.urdf\"", &format!("urdf = \"{}\"", repo("config/urdf/two-link.urdf")));
    // A URDF that parses but rates a joint with effort 0, or gives a link an inertia no body has.
    let urdf = std::fs::read_to_string(repo("config/urdf/two-link.urdf")).unwrap();
    let unrated = temp_file("unrated.urdf", &urdf.replacen("effort=\"20\"", "effort=\"0\"", 1));
    assert!(std::fs::read_to_string(&unrated.0).unwrap().contains("effort=\"0\""));
    let cases = [
        ("missing.toml", abs.replace("urdf/two-link.urdf", "urdf/missing.urdf"), "`arm.urdf`"),
        (
            "effort.toml",
            abs.replace(&repo("config/urdf/two-link.urdf"), unrated.to_str().unwrap()),
            "effort 0 Nm and velocity 5 rad/s must both be finite and > 0",
        ),
        ("gear_arm.toml", abs.replacen("gear_ratio = 100.0", "gear_ratio = 1e9", 1), "`arm.joint[1].gear_ratio`"),
        ("tip.toml", abs.replace("[arm]\n", "[arm]\ntip_link = \"no_such_link\"\n"), "`arm.tip_link`"),
        (
            "count.toml",
            format!(
                "{abs}\n[[arm.joint]]\ngear_ratio = 100.0\nstiffness_nm_per_rad = 1e4\nmotor_inertia_kgm2 = 5e-5\n"
            )
            .replace("initial_link_angles_rad = [0.0, 0.0]", "initial_link_angles_rad = [0.0, 0.0, 0.0]"),
            "`arm.joint`",
        ),
        (
            "range.toml",
            abs.replacen("stiffness_nm_per_rad = 1e4", "stiffness_nm_per_rad = -1e4", 2).replacen(
                "stiffness_nm_per_rad = -1e4",
                "stiffness_nm_per_rad = 1e4",
                1,
            ),
            "`arm.joint[2].stiffness_nm_per_rad`",
        ),
    ];
    for (name, text_, key) in cases {
        let f = temp_file(name, &text_);
        // `config check` refuses what `simulate` refuses (it builds the same plant and controller).
        for cmd in [&["simulate", "--config"][..], &["config", "check"][..]] {
            let o = flexjoint(&[cmd, &[f.to_str().unwrap()]].concat());
            let (_, err) = text(&o);
            assert_eq!(o.status.code(), Some(2), "{name}, {cmd:?}: {err}");
            assert!(err.contains(key), "{name}, {cmd:?}: {err}");
        }
    }
}

#[test]
fn bode_reports_the_minus_3db_point_and_peak() {
    let o = flexjoint(&["bode"]);
    assert!(o.status.success());
    let (out, _) = text(&o);
    assert!(out.contains("-3 dB at 26.14"), "{out}");
    assert!(out.contains("peak 2.272 dB at 9.189 Hz"), "{out}");
}

#[test]
fn bench_floor_runs_the_empty_loop_and_reports_its_settings() {
    let o = flexjoint(&["bench", "floor", "--seconds", "0.5", "--json"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["cycles"], 500);
    assert_eq!(v["wake_latency"]["count"], 500);
    assert!(v["rt"].as_str().unwrap().contains("SCHED_"), "{v}");
    // A refused setting is said on stderr, not hidden.
    if !v["rt_refusals"].as_array().unwrap().is_empty() {
        assert!(text(&o).1.contains("WARNING"));
    }
    let o = flexjoint(&["bench", "floor", "--seconds", "-1"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bench_compare_alternates_reference_and_subject_and_reports_ratios() {
    let o = flexjoint(&["bench", "compare", "--reference", "floor", "--seconds", "0.5", "--rounds", "1", "--json"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!((v["reference"].as_str(), v["subject"].as_str()), (Some("floor"), Some("loop")), "{v}");
    let r = &v["rounds"][0];
    assert_eq!(r["reference"]["cycles"], 500);
    assert!(r["subject"]["cycles"].as_u64().unwrap() > 400, "{v}");
    // The stack's round also carries its execution time and loop delay.
    assert!(r["subject"]["exec_p999_ns"].as_u64().is_some_and(|x| x > 0), "{v}");
    assert!(r["subject"]["loop_delay_p999_ns"].as_u64().is_some_and(|x| x > 0), "{v}");
    for k in ["p50", "p99", "p999", "max"] {
        assert!(v["median_ratio"][k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{k}: {v}");
    }
    // The reference is cyclictest or floor, and differs from the subject.
    for bad in [&["--reference", "loop"][..], &["--reference", "floor", "--subject", "floor"][..]] {
        let o = flexjoint(&[&["bench", "compare", "--seconds", "0.1"][..], bad].concat());
        assert_eq!(o.status.code(), Some(2), "{bad:?}: {}", text(&o).1);
    }
}

/// `bench loop` on an arm runs the arm's stack (the two-link preset holds its pose): the
/// controller's wake-up latency, execution time and loop delay, as for the one-joint stack.
#[test]
fn bench_loop_times_an_arms_stack() {
    let two_link = concat!(env!("CARGO_MANIFEST_DIR"), "/config/two-link.toml");
    let o = flexjoint(&["bench", "loop", "--config", two_link, "--seconds", "0.5", "--json"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["scenario"], "gravity-comp", "{v}");
    assert_eq!(v["joint_metrics"].as_array().map(Vec::len), Some(2), "the two joints: {v}");
    let (c, p) = (&v["controller_timing"], &v["plant_timing"]);
    assert!(c["cycles"].as_u64().unwrap() > 400, "{v}");
    assert!(c["exec"]["p999_ns"].as_u64().is_some_and(|x| x > 0), "{v}");
    assert!(p["loop_delay"]["p999_ns"].as_u64().is_some_and(|x| x > 0), "{v}");
}

/// The default yardstick is real cyclictest: the floor against it, one short round (when the
/// machine has it; CI installs rt-tests). Without it on the PATH, a clear error names the package.
#[test]
fn bench_compare_against_real_cyclictest_or_a_clear_error_naming_rt_tests() {
    let installed = std::process::Command::new("cyclictest").arg("--help").output().is_ok();
    if installed {
        let o = flexjoint(&["bench", "compare", "--subject", "floor", "--seconds", "0.3", "--rounds", "1", "--json"]);
        assert!(o.status.success(), "{}", text(&o).1);
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["reference"], "cyclictest");
        let r = &v["rounds"][0];
        assert_eq!((r["reference"]["cycles"].as_u64(), r["subject"]["cycles"].as_u64()), (Some(300), Some(300)), "{v}");
        assert!(r["reference"]["missed_periods"].is_null(), "cyclictest does not count them: {v}");
    } else {
        eprintln!("cyclictest not installed: the real run is skipped, the missing-package error is tested");
    }
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args(["bench", "compare", "--seconds", "0.1", "--rounds", "1"])
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = text(&o).1;
    assert!(err.contains("cyclictest is not installed") && err.contains("rt-tests"), "{err}");
}

#[test]
fn bench_ipc_measures_every_round_trip_of_both_variants_and_cleans_up() {
    let o = flexjoint(&["bench", "ipc", "--seconds", "0.5", "--rounds", "1", "--json"]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let modes = v["modes"].as_array().unwrap();
    assert_eq!(modes.iter().map(|m| m["wake"].as_str().unwrap()).collect::<Vec<_>>(), ["event", "poll"]);
    for m in modes {
        // 500 measured rounds per variant: each is either a recorded round trip or counted lost.
        let (s, b) = (m["stack"]["count"].as_u64().unwrap(), m["bare"]["count"].as_u64().unwrap());
        assert_eq!(s + b + m["lost"].as_u64().unwrap(), 1000, "{m}");
        assert!(s > 400 && b > 400, "{m}");
        // A round trip between two processes takes at least a few hundred ns, and never a period.
        for var in ["stack", "bare"] {
            let p50 = m[var]["p50_ns"].as_u64().unwrap();
            assert!(p50 > 200 && p50 < 1_000_000, "{var}: {m}");
        }
        assert!(m["ratio"]["p50"].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{m}");
    }
    // Each run had its own instance; none left shared memory behind.
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("fj_ipc"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
    let o = flexjoint(&["bench", "ipc", "--rounds", "0"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn bench_compare_runs_with_the_vm_knobs_and_says_so() {
    let o = flexjoint(&[
        "bench",
        "compare",
        "--reference",
        "floor",
        "--seconds",
        "0.3",
        "--rounds",
        "1",
        "--keep-awake",
        "--load",
        "--json",
    ]);
    assert!(o.status.success(), "{}", text(&o).1);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["keep_awake"], true);
    assert_eq!(v["load"], true);
    assert_eq!(v["rounds"][0]["reference"]["cycles"], 300);
    assert!(v["rounds"][0]["reference"]["p9999_ns"].as_u64().is_some(), "{v}");
}

/// Issue #17 item 15: a config naming a CPU this machine lacks (recorded elsewhere) still loads
/// for `simulate` and `config check`; the stack refuses it when it starts, naming the key.
#[test]
fn cpu_indices_are_checked_against_this_host_only_when_the_stack_starts() {
    let missing = flexjoint_common::config::online_cpus();
    let f = temp_file("elsewhere.toml", &format!("[realtime]\ncontroller_cpu = {missing}\n"));
    let path = f.to_str().unwrap();
    let o = flexjoint(&["simulate", "--config", path, "--duration", "0.2"]);
    assert!(o.status.success(), "simulate: {}", text(&o).1);
    let o = flexjoint(&["config", "check", path]);
    assert!(o.status.success(), "config check: {}", text(&o).1);
    for role in ["launch", "controller", "plant-sim", "logger"] {
        let o = flexjoint(&[role, "--config", path, "--instance", &format!("cpuhost{}", std::process::id())]);
        let (_, err) = text(&o);
        assert_eq!(o.status.code(), Some(2), "{role}: {err}");
        assert!(err.contains("realtime.controller_cpu") && err.contains("online on this machine"), "{role}: {err}");
    }
}

#[test]
fn analyze_takes_an_arm_joint_by_joint_bench_ipc_times_its_ports_and_the_processes_check_it_against_its_urdf() {
    let panda = concat!(env!("CARGO_MANIFEST_DIR"), "/config/panda.toml");
    // bench ipc: the round trip of the Panda's seven-joint samples through the controller's ports
    // and its control law (gravity by RNEA included).
    let o = Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args(["bench", "ipc", "--config", panda, "--seconds", "0.3", "--rounds", "1", "--json"])
        .output()
        .unwrap();
    assert!(o.status.success(), "bench ipc: {}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for m in v["modes"].as_array().unwrap() {
        assert!(m["stack"]["count"].as_u64().unwrap() > 200, "{m}");
    }
    // analyze: every joint, named, at the nominal pose, in every mode of the config's family.
    let o =
        Command::new(env!("CARGO_BIN_EXE_flexjoint")).args(["analyze", "--json", "--config", panda]).output().unwrap();
    assert!(o.status.success(), "analyze: {}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let joints = doc["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 7);
    assert_eq!(doc["nominal_pose_rad"].as_array().unwrap().len(), 7);
    for (i, j) in joints.iter().enumerate() {
        assert_eq!(j["name"], format!("panda_joint{}", i + 1));
        assert!(j["link_inertia_kgm2"].as_f64().unwrap() > 0.0, "{j}");
        let modes: Vec<&str> = j["modes"].as_array().unwrap().iter().map(|m| m["mode"].as_str().unwrap()).collect();
        assert_eq!(modes, ["pd", "pd+dob", "pd+dob+ff"], "joint {}", i + 1);
        for m in j["modes"].as_array().unwrap() {
            assert_eq!(m["stable"], true, "joint {}: {m}", i + 1);
            let d = m["delay_margin_us"].as_f64().unwrap();
            assert!(d > 0.0 && d < 1000.0, "joint {}: delay margin {d} us", i + 1);
        }
    }
    let o = Command::new(env!("CARGO_BIN_EXE_flexjoint")).args(["analyze", "--config", panda]).output().unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("7 joints") && out.contains("joint 7 (panda_joint7)") && out.contains("M_ii"), "{out}");
    // The processes run an arm; one whose initial pose is outside its URDF limits (Panda joint 4:
    // [-3.0718, -0.0698] rad) is refused before anything starts, naming the key.
    let text = std::fs::read_to_string(panda)
        .unwrap()
        .replace("-2.356194490192345", "0.5")
        .replace("\"urdf/panda.urdf\"", &format!("{:?}", repo("config/urdf/panda.urdf")));
    let bad = temp_file("bad_pose.toml", &text);
    for role in ["launch", "plant-sim", "controller", "logger", "simulate", "analyze"] {
        let o = Command::new(env!("CARGO_BIN_EXE_flexjoint")).args([role, "--config"]).arg(&bad.0).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{role}: {err}");
        assert!(err.contains("scenario.initial_link_angles_rad") && err.contains("panda_joint4"), "{role}: {err}");
    }
}

/// Issue #26: `flexjoint doctor` on this host (a VM without PREEMPT_RT: exit 1, each hurting
/// finding named with its fix), and on a fake /proc + /sys tree of a host set up for the loop
/// (exit 0), with `--json`.
#[test]
fn doctor_examines_this_host_and_passes_a_host_set_up_for_the_loop() {
    let o = flexjoint(&["doctor", "--json"]);
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let findings = j["findings"].as_array().unwrap();
    assert_eq!(findings.len(), 13, "{j:#}");
    let hurts: Vec<&serde_json::Value> = findings.iter().filter(|f| f["status"] == "hurts").collect();
    assert_eq!(o.status.code(), Some(if hurts.is_empty() { 0 } else { 1 }), "{j:#}");
    assert_eq!(j["passes"], hurts.is_empty());
    assert!(hurts.iter().all(|f| f["fix"].is_string()), "every hurting finding says how to change it: {j:#}");
    let version = std::fs::read_to_string("/proc/sys/kernel/version").unwrap();
    if !version.contains("PREEMPT_RT") && std::fs::read_to_string("/sys/kernel/realtime").is_err() {
        let preempt = &findings[0];
        assert_eq!((preempt["check"].as_str(), preempt["status"].as_str()), (Some("kernel preemption"), Some("hurts")));
    }
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap();
    let vm = cpuinfo.lines().any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"));
    let hv = findings.iter().find(|f| f["check"] == "hypervisor").unwrap();
    assert_eq!(hv["status"] == "hurts", vm, "{hv:#}");
    let (out, _) = text(&flexjoint(&["doctor"]));
    assert!(out.contains("[HURTS]") != hurts.is_empty() && out.contains("fix: "), "{out}");

    let root = std::env::temp_dir().join(format!("flexjoint-doctor-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    for (path, text) in [
        ("proc/sys/kernel/version", "#1 SMP PREEMPT_RT Thu Jan 1 00:00:00 UTC 2026"),
        ("sys/devices/system/cpu/isolated", "1"),
        ("sys/devices/system/cpu/nohz_full", "1"),
        ("proc/irq/30/smp_affinity_list", "0"),
        ("sys/devices/system/cpu/cpu1/cpufreq/scaling_governor", "performance"),
        ("proc/sys/kernel/sched_rt_runtime_us", "-1"),
        ("proc/sys/kernel/timer_migration", "0"),
        ("proc/swaps", "Filename Type Size Used Priority"),
        ("proc/cpuinfo", "flags\t\t: fpu sse2"),
    ] {
        let p = root.join(path);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }
    let o = flexjoint(&["doctor", "--root", root.to_str().unwrap()]);
    let (out, err) = text(&o);
    // The limits are this process's: as root (CI) nothing else can hurt.
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        assert_eq!(o.status.code(), Some(0), "{out}{err}");
        assert!(out.ends_with("doctor: nothing on this host would hurt the loop\n"), "{out}");
    }
    let o = flexjoint(&["doctor", "--root", "/nonexistent-root"]);
    assert_eq!(o.status.code(), Some(2), "{:?}", text(&o));
    let _ = std::fs::remove_dir_all(&root);
}

/// Issue #26: `flexjoint contract --json` prints what a driver must match, from the definitions
/// the stack runs on: the instance's iceoryx2 root and prefix, each service's QoS, and payload
/// layouts equal to the Rust structs' (size, alignment, every field's offset in order, without
/// overlap) — the layout test a generated binding is checked against.
#[test]
fn the_driver_contract_matches_the_rust_layouts_and_the_instance() {
    use flexjoint_common::samples::{JointSensorSample, MotorCommand, PlantTruth};
    use std::mem::{align_of, offset_of, size_of};
    let o = flexjoint(&["contract", "--json", "--instance", "drv"]);
    assert!(o.status.success(), "{:?}", text(&o));
    let c: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let inst = flexjoint_ipc::services::Instance::new("drv").unwrap();
    assert_eq!(c["iceoryx2"]["root_path"], inst.root_path().display().to_string());
    assert_eq!(c["iceoryx2"]["prefix"], "fj_drv.");
    let svc = |name: &str| {
        c["services"]
            .as_array()
            .unwrap()
            .iter()
            .find(|s| s["service"] == name)
            .unwrap_or_else(|| panic!("{name}: {c:#}"))
    };
    let layout = |name: &str, size: usize, align: usize, known: &[(&str, usize)]| {
        let p = &svc(name)["payload"];
        assert_eq!((p["size"].as_u64(), p["alignment"].as_u64()), (Some(size as u64), Some(align as u64)), "{name}");
        let fields = p["fields"].as_array().unwrap();
        let mut end = 0;
        for f in fields {
            let (off, len) = (f["offset"].as_u64().unwrap() as usize, f["size"].as_u64().unwrap() as usize);
            assert!(off >= end && off + len <= size, "{name}.{}: {off}+{len} after {end} in {size}", f["name"]);
            end = off + len;
        }
        for (field, offset) in known {
            let f = fields.iter().find(|f| f["name"] == *field).unwrap_or_else(|| panic!("{name}.{field}"));
            assert_eq!(f["offset"].as_u64(), Some(*offset as u64), "{name}.{field}");
        }
        p["type_name"].as_str().unwrap().to_owned()
    };
    let t = layout(
        "flexjoint/joint/sensor",
        size_of::<JointSensorSample>(),
        align_of::<JointSensorSample>(),
        &[
            ("seq", offset_of!(JointSensorSample, seq)),
            ("stamp_ns", offset_of!(JointSensorSample, stamp_ns)),
            ("joint_count", offset_of!(JointSensorSample, joint_count)),
            ("status", offset_of!(JointSensorSample, status)),
            ("tau_nm", offset_of!(JointSensorSample, tau_nm)),
            ("motor_velocity_rad_s", offset_of!(JointSensorSample, motor_velocity_rad_s)),
        ],
    );
    assert_eq!(t, "flexjoint::JointSensorSample_v2");
    let t = layout(
        "flexjoint/motor/command",
        size_of::<MotorCommand>(),
        align_of::<MotorCommand>(),
        &[
            ("seq", offset_of!(MotorCommand, seq)),
            ("flags", offset_of!(MotorCommand, flags)),
            ("tau_m_nm", offset_of!(MotorCommand, tau_m_nm)),
        ],
    );
    assert_eq!(t, "flexjoint::MotorCommand_v2");
    layout(
        "flexjoint/plant/truth",
        size_of::<PlantTruth>(),
        align_of::<PlantTruth>(),
        &[("seq", offset_of!(PlantTruth, seq))],
    );
    // The flags a driver must honour are named with their values.
    let cmd = &svc("flexjoint/motor/command")["payload"]["constants"];
    let shutdown = cmd.as_array().unwrap().iter().find(|k| k["name"] == "SHUTDOWN").expect("SHUTDOWN");
    assert_eq!(shutdown["value"].as_u64(), Some(flexjoint_common::samples::command_flags::SHUTDOWN));
    // QoS: real time drops the oldest for a full buffer, lockstep never.
    assert_eq!(svc("flexjoint/joint/sensor")["qos"]["enable_safe_overflow"], true);
    let o = flexjoint(&["contract", "--json", "--lockstep"]);
    let l: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let sensor = l["services"].as_array().unwrap().iter().find(|s| s["service"] == "flexjoint/joint/sensor").unwrap();
    assert_eq!(sensor["qos"]["enable_safe_overflow"], false);
    let (out, _) = text(&flexjoint(&["contract"]));
    assert!(out.contains("flexjoint::JointSensorSample_v2") && out.contains("publish within"), "{out}");
}

/// `bench lockstep` runs its three measurements and splits a period into compute and hand-off
/// (the figures are BENCHMARKS.md's, taken on a quiet machine; here only that it runs and says so).
#[test]
fn bench_lockstep_splits_a_lockstep_period_into_compute_and_hand_off() {
    let out = flexjoint(&["bench", "lockstep", "--seconds", "0.2", "--rounds", "1"]);
    assert!(out.status.success(), "bench lockstep: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("medians: lockstep ") && text.contains("hand-off ") && text.contains("us a period"),
        "{text}"
    );
    let bad = flexjoint(&["bench", "lockstep", "--seconds", "0"]);
    assert_eq!(bad.status.code(), Some(2), "{}", String::from_utf8_lossy(&bad.stderr));
}

/// A panic anywhere ends the process by SIGABRT, in every build profile (the binary's panic hook,
/// src/main.rs: no panic unwinds through the control cycle), after std's message on stderr.
#[test]
fn a_panic_aborts_the_process() {
    use std::os::unix::process::ExitStatusExt;
    let o = flexjoint(&["panic-check"]);
    let (_, err) = text(&o);
    assert_eq!(o.status.signal(), Some(libc::SIGABRT), "status {:?}, stderr {err}", o.status);
    assert!(err.contains("a panic on purpose"), "{err}");
}
