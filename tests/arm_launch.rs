//! An `[arm]` config through the real processes (issue #18): `flexjoint launch` runs the arm's
//! plant, controller and logger over real iceoryx2 on the stack's topics (every joint in one
//! sample, as for the paper's one joint), and the official Python reader reads the MCAP back:
//! every sample of every joint, no gap. In lockstep the joint
//! torques through the processes equal `flexjoint simulate`'s to the last bit (the same calls in
//! the same order, iceoryx2 in between); in real time the 7-joint Panda is held in gravity-comp,
//! and as its preset does a Cartesian move; a push against a plane (issue #28) is equal to
//! `simulate` in lockstep and its file shows the arm in Foxglove's 3D panel.

mod support;
use serde_json::{Value, json};
use std::sync::Mutex;
use support::*;

/// The tests that start processes run one at a time: the real-time ones pin theirs to the same
/// CPUs, and a lockstep run (both cores at full speed) beside a real-time one would stall it into
/// its watchdog (seen: three trips and a safety stop of the Panda).
static REALTIME: Mutex<()> = Mutex::new(());

fn config(name: &str) -> String {
    format!("{}/config/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// A copy of `config/{preset}.toml` in the test's directory with `edit` = (from, to) applied and
/// its URDF named by absolute path (the copy is elsewhere); returns the copy's path.
fn edited_preset(inst: &TestInstance, preset: &str, (from, to): (&str, &str)) -> String {
    let text = std::fs::read_to_string(config(&format!("{preset}.toml"))).unwrap();
    assert!(text.contains(from), "{preset}.toml has no {from:?}");
    let urdf = format!("\"urdf/{preset}.urdf\"");
    let text = text.replace(from, to).replace(&urdf, &format!("{:?}", config(&format!("urdf/{preset}.urdf"))));
    let path = inst.path(&format!("{preset}-edited.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

/// A config of `extra` on top of `config/{preset}.toml` (its `base`), in the test's directory.
fn on_top_of(inst: &TestInstance, preset: &str, extra: &str) -> String {
    let path = inst.path(&format!("{preset}-on-top.toml"));
    std::fs::write(&path, format!("base = {:?}\n{extra}", config(&format!("{preset}.toml")))).unwrap();
    path
}

/// The Panda preset under gravity compensation alone, without a step: the floating arm held only by
/// its torque loops.
const GRAVITY_COMP_ONLY: &str = "[scenario]\narm_scenario = \"gravity-comp\"\ntip_move_m = []\n";

fn launch(inst: &TestInstance, cfg: &str, extra: &[&str]) -> Value {
    let out = inst.path("run");
    let args = [&["launch", "--config", cfg, "--instance", &inst.name, "--out", &out, "--json"][..], extra].concat();
    let o = flexjoint(&args);
    ran(&o, "launch");
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("launch --json is not JSON ({e})"))
}

#[test]
fn lockstep_two_link_launch_equals_simulate_bit_for_bit_on_every_joint() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("arm_ls");
    // On noisy, quantised sensors: the plant process draws each joint's noise as `simulate` does.
    let cfg = edited_preset(
        &inst,
        "two-link",
        ("[plant]\n", "[plant]\ntorque_noise_std_nm = 0.01\nencoder_counts_per_rev = 65536\n"),
    );
    let report = launch(&inst, &cfg, &["--lockstep", "--duration", "1"]);
    assert_eq!(report["ok"], true, "{report:#}");
    let run = inst.path("run");
    let (check, samples) = assert_mcap_holds_every_sample_with(
        &run,
        &["--series", "/joint/sensor.tau_nm,/joint/sensor.joint_count,/plant/truth.tau_true_nm"],
    );
    assert_eq!(samples, 1001, "1 s at 1 kHz plus the SHUTDOWN sample");
    // The sensor reads the truth plus the configured noise (std 0.01 Nm).
    let (measured, truth) = (&check["series"]["/joint/sensor.tau_nm"], &check["series"]["/plant/truth.tau_true_nm"]);
    let noise: Vec<f64> = (0..1000)
        .flat_map(|k| (0..2).map(move |j| (k, j)))
        .map(|(k, j)| measured[k][j].as_f64().unwrap() - truth[k][j].as_f64().unwrap())
        .collect();
    let std = (noise.iter().map(|v| v * v).sum::<f64>() / noise.len() as f64).sqrt();
    assert!((std - 0.01).abs() < 0.001, "sensor - truth: std {std} Nm, configured 0.01");
    assert_eq!(check["channels"]["/joint/sensor"]["schema"], "flexjoint_msgs/msg/JointSensorSample");
    let counts = check["series"]["/joint/sensor.joint_count"].as_array().unwrap();
    assert!(counts.iter().all(|c| c == 2), "joint_count is 2 in every sample");
    let tau = check["series"]["/joint/sensor.tau_nm"].as_array().unwrap();

    let csv = inst.path("sim.csv");
    ok(&flexjoint(&["simulate", "--config", &cfg, "--duration", "1", "--csv", &csv]), "simulate");
    for joint in 1..=2 {
        let sim: Vec<f64> = csv_column(&csv, &format!("tau{joint}_nm")).iter().map(|v| v.parse().unwrap()).collect();
        assert_eq!(sim.len(), 1000);
        for (k, s) in sim.iter().enumerate() {
            let logged = tau[k][joint - 1].as_f64().unwrap();
            assert!(logged.to_bits() == s.to_bits(), "joint {joint}, sample {k}: processes {logged:e}, simulate {s:e}");
        }
        // The record holds the joints in use only (not the samples' 32 slots).
        assert_eq!(tau[500].as_array().unwrap().len(), 2);
    }
    // `flexjoint report` recomputes every joint's metrics from the file alone: the same as the
    // controller's own (its report, fed in the loop), to the bit.
    let mcap = report["mcap"].as_str().unwrap();
    let o = flexjoint(&["report", "--json", mcap]);
    ok(&o, "report");
    let read: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(read["joints"], 2);
    assert_eq!(read["joint_metrics"], report["joint_metrics"], "report vs the controller");
    assert_eq!(read["joint_metrics"].as_array().unwrap().len(), 2);
    assert_eq!(read["joint_metrics"][1]["samples"], 500, "0.5 s <= t < 1 s");
    assert_eq!(read["metrics"], read["joint_metrics"][0], "no step: the summary follows joint 1");
    let text = String::from_utf8_lossy(&flexjoint(&["report", mcap]).stdout).into_owned();
    assert!(text.contains("tracking per joint") && text.contains("  joint 2: rms_e"), "{text}");
    // --plot: the one-joint figures with a panel per joint, from every control sample of the file.
    let plots = inst.path("plots");
    let o = flexjoint(&["report", mcap, "--plot", &plots]);
    ok(&o, "report --plot of an arm");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("plotted 1000 control samples of 2 joints"), "{stderr}");
    assert!(stderr.contains("wake_latency.png not drawn"), "lockstep: no wake-ups: {stderr}");
    for f in ["tau_d_vs_tau.png", "d_hat_vs_disturbance.png", "tau_m.png"] {
        assert_eq!(png_size(&format!("{plots}/{f}")), (900, 40 + 2 * 320), "{f}: a panel per joint");
    }
    inst.assert_clean_after_run();
}

/// `flexjoint launch --config config/two-link.toml` from the repository's root: the URDF the
/// preset names relative to itself is found by every process, which read the effective config
/// from the run directory (a relative path once resolved against it and failed there).
#[test]
fn a_config_named_by_a_relative_path_finds_its_urdf_in_every_process() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("arm_rel");
    let out = inst.path("run");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["launch", "--config", "config/two-link.toml", "--instance", &inst.name, "--out", &out])
        .args(["--lockstep", "--duration", "0.05", "--json"])
        .output()
        .unwrap();
    ran(&o, "launch with a relative config path");
    let effective = std::fs::read_to_string(format!("{out}/config.toml")).unwrap();
    let line = effective.lines().find(|l| l.starts_with("urdf = ")).expect("an urdf line");
    let urdf = std::path::PathBuf::from(line["urdf = ".len()..].trim_matches('"'));
    assert!(urdf.is_absolute() && urdf.ends_with("config/urdf/two-link.urdf"), "{line}");
    assert_eq!(
        urdf.canonicalize().unwrap(),
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config/urdf/two-link.urdf").canonicalize().unwrap()
    );
    inst.assert_clean_after_run();
}

#[test]
fn realtime_panda_launch_holds_the_arm_and_records_all_seven_joints() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    // The preset without its step: gravity-comp alone must keep the floating arm where it is.
    let inst = TestInstance::new("arm_rt");
    let cfg = on_top_of(&inst, "panda", GRAVITY_COMP_ONLY);
    let report = launch(&inst, &cfg, &["--duration", "3"]);
    assert_eq!(report["ok"], true, "{report:#}");
    assert_eq!(report["scenario"], "gravity-comp");
    let run = inst.path("run");
    let (check, samples) = assert_mcap_holds_every_sample_with(
        &run,
        &["--series", "/controller/state.e_nm,/plant/truth.q_rad,/controller/state.exec_ns"],
    );
    let missed_ticks = report["plant_timing"]["missed_ticks"].as_u64().unwrap();
    assert!(samples + missed_ticks >= 2900, "{samples} samples and {missed_ticks} missed ticks in 3 s");
    let ch = &check["channels"];
    assert_eq!(ch["/motor/command"]["schema"], "flexjoint_msgs/msg/MotorCommand");
    let fields = ch["/controller/state"]["fields"].as_array().unwrap();
    for f in ["tau_d_nm", "e_nm", "d_hat_nm", "gravity_nm", "tau_m_nm"] {
        assert!(fields.iter().any(|x| x == f), "{f} not in {fields:?}");
    }
    // Per joint metrics in the report, for all seven.
    let joints = report["joint_metrics"].as_array().unwrap();
    assert_eq!(joints.len(), 7, "{report:#}");
    // Held: no joint wandered (gravity compensation works through the processes, over the real
    // loop delay), and every joint's torque error stays small.
    let q = check["series"]["/plant/truth.q_rad"].as_array().unwrap();
    let (q0, q_end) = (q[0].as_array().unwrap(), q[q.len() - 2].as_array().unwrap());
    for i in 0..7 {
        let drift = (q_end[i].as_f64().unwrap() - q0[i].as_f64().unwrap()).abs();
        println!("joint {}: drift {drift:.5} rad, rms_e {}", i + 1, joints[i]["rms_e"]);
        assert!(drift < 0.05, "joint {}: drifted {drift} rad in 3 s", i + 1);
        let rms_e = joints[i]["rms_e"].as_f64().unwrap();
        assert!(rms_e.is_finite() && rms_e < 0.5, "joint {}: rms_e {rms_e} Nm", i + 1);
    }
    let e = check["series"]["/controller/state.e_nm"].as_array().unwrap();
    assert!(e.iter().all(|row| row.as_array().unwrap().len() == 7), "the record holds the seven joints in use");
    let t = &report["controller_timing"];
    // Every period of the 3 s run, as a cycle or counted as missed (a stall of this VM's host
    // skips periods; CI saw 107 of them in one run).
    let accounted = t["cycles"].as_u64().unwrap() + t["missed_periods"].as_u64().unwrap();
    assert!(accounted >= 2900, "{t:#}");
    assert!(t["exec"]["p50_ns"].as_u64().unwrap() > 0);
    // The report's delay margin is the smallest of the joints' (`flexjoint analyze`, the
    // config's mode), to set against the measured loop delay.
    let o = flexjoint(&["analyze", "--json", "--mode", "pd+dob+ff", "--config", &cfg]);
    let a: Value = serde_json::from_slice(&o.stdout).unwrap();
    let smallest = a["joints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|j| j["modes"][0]["delay_margin_us"].as_f64().unwrap())
        .fold(f64::INFINITY, f64::min);
    let reported = report["delay_margin_us"].as_f64().expect("an arm's delay margin");
    assert!((reported - smallest).abs() < 1e-6 * smallest, "report {reported} vs analyze {smallest} us");
    inst.assert_clean_after_run();

    // The torque-step study (config/panda-step.toml): the 1 Nm step on joint 4 at 0.5 s, tracked
    // through the real loop delay about as well as in `simulate` (which applies every command with
    // zero delay).
    let o = flexjoint(&["simulate", "--config", &config("panda-step.toml"), "--json"]);
    ok(&o, "simulate");
    let sim: Value = serde_json::from_slice(&o.stdout).unwrap();
    let sim_e4 = sim["joint_metrics"][3]["rms_e"].as_f64().unwrap();
    // A stall of the machine in the window (this VM stops for 10-65 ms now and then) that lasts
    // the plant's command watchdog (5 ms) brakes the motors of the moving arm: ~30 Nm of torque
    // error on joint 4 (measured), the defined fault behaviour (docs/FAULTS.md), not the loop's
    // tracking; a shorter hold of the last command costs nothing (sim/tests/arm.rs
    // `a_held_command_costs_the_panda_step_little_...`). Such a run is seen in the MCAP (a step
    // of the plant's sample stamps or the controller's command stamps longer than 3 periods from
    // 0.4 s on) and run again, at most three times.
    for attempt in 1..=3 {
        let inst = TestInstance::new("arm_rt_step");
        let report = launch(&inst, &config("panda-step.toml"), &[]);
        assert_eq!(report["ok"], true, "{report:#}");
        let rt_e4 = report["joint_metrics"][3]["rms_e"].as_f64().unwrap();
        println!("joint 4 after the step: rms_e real time {rt_e4:.4} Nm, simulate {sim_e4:.4} Nm");
        let stall_ms = longest_stall_ms(&inst.path("run"), 0.4);
        inst.assert_clean_after_run();
        if stall_ms > 3.0 && attempt < 3 {
            let trips = read_json(&inst.path("run/plant_report.json"))["watchdog_trips"].clone();
            println!(
                "attempt {attempt}: the stack stood still {stall_ms:.1} ms in the window (watchdog trips: {trips}): again"
            );
            continue;
        }
        assert!(stall_ms <= 3.0, "a stall of {stall_ms:.1} ms in each of three runs: no run to judge");
        assert!(rt_e4 > 0.5 * sim_e4 && rt_e4 < 2.0 * sim_e4, "real time {rt_e4} vs simulate {sim_e4} Nm");
        return;
    }
}

/// The committed layouts are `flexjoint layout`'s output for the presets (the paper's joint's
/// too); every path of the two-link arm's names a field of a recorded run, at an index below its
/// joint count.
#[test]
fn the_arm_layouts_are_generated_and_plot_fields_that_exist() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    for (preset, layout) in
        [("panda.toml", "panda.json"), ("two-link.toml", "two-link.json"), ("paper.toml", "flexjoint.json")]
    {
        let o = flexjoint(&["layout", "--config", &config(preset)]);
        ok(&o, "flexjoint layout");
        let committed = std::fs::read_to_string(format!("{}/foxglove/{layout}", env!("CARGO_MANIFEST_DIR"))).unwrap();
        assert_eq!(
            String::from_utf8_lossy(&o.stdout),
            committed,
            "foxglove/{layout} is stale: regenerate it with `flexjoint layout --config config/{preset} --out foxglove/{layout}`"
        );
    }
    let inst = TestInstance::new("arm_fox");
    let report = launch(&inst, &config("two-link.toml"), &["--lockstep", "--duration", "0.2"]);
    let check = mcap_check(report["mcap"].as_str().unwrap(), &[]);
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/foxglove/two-link.json")).unwrap(),
    )
    .unwrap();
    let mut checked = 0;
    for (id, panel) in layout["configById"].as_object().unwrap() {
        for p in panel["paths"].as_array().into_iter().flatten() {
            let value = p["value"].as_str().unwrap();
            let (topic, field) = value.split_once('.').unwrap();
            let (field, index) = match field.split_once('[') {
                Some((f, i)) => (f, Some(i.trim_end_matches(']').parse::<usize>().unwrap())),
                None => (field, None),
            };
            let fields =
                check["channels"][topic]["fields"].as_array().unwrap_or_else(|| panic!("{id}: no channel {topic}"));
            assert!(fields.iter().any(|f| f == field), "{id}: {topic} has no field {field}");
            assert!(index.is_none_or(|i| i < 2), "{id}: {value} is past the two-link arm's joints");
            assert_eq!(p["timestampMethod"], "headerStamp", "{id}: {value}");
            checked += 1;
        }
        if let Some(topic) = panel["topicToRender"].as_str().or(panel["topicPath"].as_str()) {
            assert!(check["channels"].get(topic).is_some(), "{id}: no channel {topic}");
        }
    }
    assert!(checked >= 12, "{checked} plot paths checked");
    inst.assert_clean_after_run();
}

/// Live tuning of one joint of a running real-time Panda (`flexjoint param set arm.joint[4].kp`):
/// only joint 4's output follows the new gain, from exactly the cycle the controller reports; the
/// other six keep theirs; the MCAP records the change (`/controller/parameters.joint_kp`); a joint
/// the arm does not have is refused with a message naming the key, and nothing changes.
#[test]
fn param_set_of_one_panda_joint_changes_only_that_joint_and_is_recorded() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("arm_tune");
    // Noisy torque sensors, so that every joint's torque error, and with it the gain, shows in u.
    let cfg = on_top_of(&inst, "panda", &format!("{GRAVITY_COMP_ONLY}[plant]\ntorque_noise_std_nm = 0.01\n"));
    let out = inst.path("run");
    let launch = Proc::spawn(
        "launch",
        &["launch", "--config", &cfg, "--instance", &inst.name, "--out", &out, "--duration", "4"],
    );
    let param = |args: &[&str]| flexjoint(&[&["param"][..], args, &["--instance", &inst.name]].concat());

    // Every joint's gains as the running controller has them.
    let t = std::time::Instant::now();
    let all = loop {
        let o = param(&["get", "--timeout", "0.5"]);
        if o.status.success() {
            break String::from_utf8_lossy(&o.stdout).into_owned();
        }
        assert!(t.elapsed().as_secs() < 30, "no parameters: {}", String::from_utf8_lossy(&o.stderr));
    };
    let value = |key: &str| -> f64 {
        let line = all.lines().find(|l| l.starts_with(&format!("{key} = "))).unwrap_or_else(|| panic!("{key}: {all}"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    let kp: Vec<f64> = (1..=7).map(|i| value(&format!("arm.joint[{i}].kp"))).collect();
    let kd: Vec<f64> = (1..=7).map(|i| value(&format!("arm.joint[{i}].kd_s"))).collect();
    assert_eq!(kp[3], 0.0924948, "config/panda.toml's joint 4: {all}");

    // A joint the Panda does not have: refused by `param` itself, naming the key and the range.
    for key in ["arm.joint[8].kp", "arm.joint[0].kp"] {
        let o = param(&["set", key, "0.1"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{key}: {err}");
        assert!(err.contains(key) && err.contains("7 joints"), "{key}: {err}");
    }
    // Lowered, so the stability rule passes it whatever loop delay the run has measured (a raise
    // to 0.15 leaves joint 4 a 411 us margin, which a loaded host's p99.9 can exceed).
    let new_kp = 0.05;
    let o = param(&["set", "arm.joint[4].kp", &new_kp.to_string()]);
    ok(&o, "param set arm.joint[4].kp");
    let said = String::from_utf8_lossy(&o.stdout).trim().to_owned();
    assert!(said.starts_with("parameter arm.joint[4].kp: 0.0924948 -> 0.05 from cycle "), "{said}");
    let applied: u64 = said.rsplit(' ').next().unwrap().parse().unwrap();
    ran(&launch.wait(std::time::Duration::from_secs(40)), "launch");

    // u_i = kp_i e_i + kd_i (tau_d_i' - tau_i') + c_i tau_d_i on every control sample (pd+dob+ff:
    // the static feedforward an_i tau_d_i / b_i, a constant c_i per joint), joint 4 with its new kp
    // from `applied` on, every other joint with its own all along. c_i is fitted to joint i's
    // samples before the change; a kp off by the change (0.0425 Nm/Nm on errors of ~0.01 Nm, the
    // sensor noise) would leave residuals of ~1e-3 Nm, the test allows 1e-9.
    let c = mcap_check(
        &format!("{out}/flexjoint.mcap"),
        &[
            "--series",
            "/controller/state.seq,/controller/state.flags,/controller/state.u_nm,/controller/state.e_nm,/controller/state.tau_d_nm,/controller/state.tau_d_rate_nm_s,/controller/state.tau_rate_nm_s,/controller/parameters.joint_kp,/controller/parameters.applied_cycle",
        ],
    );
    let series = |k: &str| c["series"][k].as_array().unwrap_or_else(|| panic!("no {k}")).clone();
    let row = |v: &Value, j: usize| v.as_array().unwrap()[j].as_f64().unwrap();
    let (seq, flags) = (series("/controller/state.seq"), series("/controller/state.flags"));
    let (u, e, td) =
        (series("/controller/state.u_nm"), series("/controller/state.e_nm"), series("/controller/state.tau_d_nm"));
    let (rd, r) = (series("/controller/state.tau_d_rate_nm_s"), series("/controller/state.tau_rate_nm_s"));
    // Control samples only: not a held output (INPUT_REJECTED), a stale-sensor or SHUTDOWN cycle.
    let control: Vec<usize> = (0..seq.len()).filter(|&k| flags[k].as_u64().unwrap() & (1 | 4 | 8) == 0).collect();
    let late = |k: usize| seq[k].as_u64().unwrap() >= applied;
    let pd = |k: usize, j: usize, kp_j: f64| kp_j * row(&e[k], j) + kd[j] * (row(&rd[k], j) - row(&r[k], j));
    for (j, &kp_j) in kp.iter().enumerate() {
        let kp_at = |k: usize| if j == 3 && late(k) { new_kp } else { kp_j };
        let (num, den) = control.iter().filter(|&&k| !late(k)).fold((0.0, 0.0), |(n, d), &k| {
            let t = row(&td[k], j);
            (n + (row(&u[k], j) - pd(k, j, kp_j)) * t, d + t * t)
        });
        let c_j = if den > 0.0 { num / den } else { 0.0 };
        for &k in &control {
            let expected = pd(k, j, kp_at(k)) + c_j * row(&td[k], j);
            let got = row(&u[k], j);
            assert!((got - expected).abs() < 1e-9, "seq {}, joint {}: u {got} vs {expected}", seq[k], j + 1);
        }
    }
    let after = control.iter().filter(|&&k| late(k)).count();
    assert!(after > 1000 && after < control.len(), "{} control samples, {after} after the change", control.len());
    // The parameter state: joint 4's kp from the reported cycle on, the others unchanged.
    let (jkp, cycle) = (series("/controller/parameters.joint_kp"), series("/controller/parameters.applied_cycle"));
    let first_new = jkp.iter().position(|v| row(v, 3) == new_kp).expect("joint 4's new kp recorded");
    assert!(first_new > 0 && jkp[..first_new].iter().all(|v| row(v, 3) == kp[3]), "{jkp:?}");
    assert!(jkp[first_new..].iter().all(|v| row(v, 3) == new_kp), "{jkp:?}");
    assert!(jkp.iter().all(|v| (0..7).filter(|&j| j != 3).all(|j| row(v, j) == kp[j])), "other joints: {jkp:?}");
    assert_eq!(cycle[first_new].as_u64(), Some(applied));
    inst.assert_clean_after_run();
}

/// Issue #28: the Panda pushes a plane through the real processes in lockstep, equal to `simulate`
/// bit for bit (the tip and the plane's force as `/plant/truth` records them, read by the official
/// reader), holding the force of the impedance and the plane in series; `report` reads the tip's
/// tracking and the contact force back from the file.
#[test]
fn the_panda_pushes_a_plane_in_lockstep_equal_to_simulate_and_report_reads_the_tip() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("arm_push");
    // Where the flange starts: the first row of a short simulate of the preset.
    let probe = inst.path("probe.csv");
    ok(&flexjoint(&["simulate", "--config", &config("panda.toml"), "--duration", "0.01", "--csv", &probe]), "simulate");
    let col = |path: &str, c: &str| -> Vec<f64> { csv_column(path, c).iter().map(|v| v.parse().unwrap()).collect() };
    let (x0, y0, z0) = (col(&probe, "ee_x_m")[0], col(&probe, "ee_y_m")[0], col(&probe, "ee_z_m")[0]);
    // A 5000 N/m floor 5 cm below it; the reference 2 cm beyond the floor; K_x = 500 N/m.
    let floor = z0 - 0.05;
    let cfg = on_top_of(
        &inst,
        "panda",
        &format!(
            "[scenario]\ntip_move_m = [0.0, 0.0, -0.07]\n[arm.cartesian]\nstiffness_n_per_m = 500.0\n[plant.contact]\npoint_m = [{x0}, {y0}, {floor}]\nstiffness_n_per_m = 5000.0\ndamping_ns_per_m = 50.0\n"
        ),
    );
    let report = launch(&inst, &cfg, &["--lockstep", "--duration", "4"]);
    assert_eq!(report["ok"], true, "{report:#}");
    let run = inst.path("run");
    let (check, _) = assert_mcap_holds_every_sample_with(
        &run,
        &["--series", "/plant/truth.tip_z_m,/plant/truth.contact_force_z_n,/controller/state.tip_ref_z_m"],
    );
    let csv = inst.path("sim.csv");
    ok(&flexjoint(&["simulate", "--config", &cfg, "--duration", "4", "--csv", &csv]), "simulate");
    let series = |name: &str| -> Vec<f64> {
        check["series"][name].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
    };
    let (tip_z, f_z) = (series("/plant/truth.tip_z_m"), series("/plant/truth.contact_force_z_n"));
    let (sim_z, sim_f) = (col(&csv, "ee_z_m"), col(&csv, "f_contact_n"));
    assert_eq!(sim_z.len(), 4000);
    for k in 0..4000 {
        assert!(
            tip_z[k].to_bits() == sim_z[k].to_bits(),
            "sample {k}: tip z processes {:e}, simulate {:e}",
            tip_z[k],
            sim_z[k]
        );
        // The plane pushes straight up: |F| = F_z.
        assert!(
            f_z[k].to_bits() == sim_f[k].to_bits(),
            "sample {k}: F processes {:e}, simulate {:e}",
            f_z[k],
            sim_f[k]
        );
    }
    let predicted = 500.0 * 5000.0 / 5500.0 * 0.02;
    let end = f_z[3999];
    assert!((end - predicted).abs() < 0.02 * predicted, "contact force {end} N vs {predicted} N");
    assert!((floor - tip_z[3999] - end / 5000.0).abs() < 1e-6, "F = k pen");
    let o = flexjoint(&["report", "--json", report["mcap"].as_str().unwrap()]);
    ok(&o, "report");
    let read: Value = serde_json::from_slice(&o.stdout).unwrap();
    let tip = &read["tip"];
    assert!((tip["final_contact_force_n"].as_f64().unwrap() - end).abs() < 1e-9, "{tip:#}");
    assert!(tip["max_contact_force_n"].as_f64().unwrap() >= end, "{tip:#}");
    // Pushing, the tip stays short of its reference by F / K_x (the impedance's spring).
    let short = tip["final_error_m"].as_f64().unwrap();
    assert!((short - end / 500.0).abs() < 1e-3 * short.max(1e-3) + 1e-5, "{tip:#}");
    let text = String::from_utf8_lossy(&flexjoint(&["report", report["mcap"].as_str().unwrap()]).stdout).into_owned();
    assert!(text.contains("tip: |tip - reference|") && text.contains("contact force max"), "{text}");
    // The 3D view, by the official reader's protobuf decoder: 50 Hz of link frames whose every
    // parent is the URDF's root, the tip's reference, the plane, and the force's arrow once in
    // contact.
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/scene_check.py");
    let o =
        std::process::Command::new(mcap_python()).arg(script).arg(report["mcap"].as_str().unwrap()).output().unwrap();
    assert!(o.status.success(), "scene_check.py: {}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let (tf, scene) = (&v["tf"], &v["scene"]);
    assert_eq!(tf["schema"], "foxglove.FrameTransforms", "{v:#}");
    assert_eq!(scene["schema"], "foxglove.SceneUpdate", "{v:#}");
    // Samples 0, 20, ..., 4000 (the plant's last, its SHUTDOWN sample).
    assert_eq!(tf["messages"], 201, "4 s at 50 Hz: {v:#}");
    assert_eq!(scene["messages"], 201, "{v:#}");
    assert_eq!(tf["roots"], json!(["panda_link0"]), "every transform's parent resolves to the root: {v:#}");
    assert_eq!(tf["unresolved"], 0);
    let mut want: Vec<String> = (1..=8).map(|i| format!("panda_link{i}")).collect();
    want.push("tip_reference".into());
    want.sort();
    assert_eq!(tf["children"], json!(want), "{v:#}");
    assert_eq!(tf["publish_time_matches"], true, "each update at its truth sample's time: {v:#}");
    assert_eq!(scene["frame_id"], "panda_link0");
    assert_eq!((scene["arrows_last"].as_u64(), scene["cubes_last"].as_u64()), (Some(1), Some(1)), "{v:#}");
    // The base, the seven joints and the flange.
    assert_eq!(scene["lines_last_points"], 9, "{v:#}");
    inst.assert_clean_after_run();
}

/// Issue #28: `flexjoint launch --config config/panda.toml` as shipped — 10 s in real time, the
/// Cartesian impedance holding the flange and moving it 10 cm — ends without a safety stop, the
/// flange at its target (the file, by `report`).
#[test]
fn the_panda_preset_runs_its_10_s_in_real_time_and_ends_at_its_target() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("arm_preset");
    let report = launch(&inst, &config("panda.toml"), &[]);
    assert_eq!(report["ok"], true, "{report:#}");
    assert_eq!(report["scenario"], "cartesian-move");
    let plant = read_json(&inst.path("run/plant_report.json"));
    assert_eq!(plant["end"], "scenario_complete", "no safety stop: {plant:#}");
    // Every period of the 10 s accounted for: a sample, or a tick the host held the plant past
    // (counted as missed; a stall is timing, the verdict's, not this test's subject).
    let periods = plant["samples_published"].as_u64().unwrap() + plant["missed_ticks"].as_u64().unwrap();
    assert!(periods >= 9_900, "{plant:#}");
    let o = flexjoint(&["report", "--json", report["mcap"].as_str().unwrap()]);
    ok(&o, "report");
    let tip = serde_json::from_slice::<Value>(&o.stdout).unwrap()["tip"].clone();
    let end_mm = tip["final_error_m"].as_f64().unwrap() * 1e3;
    println!("the flange ends {end_mm:.3} mm from its target; {tip:#}");
    assert!(end_mm < 1.0, "{tip:#}");
    inst.assert_clean_after_run();
}
