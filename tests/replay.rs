//! `flexjoint replay` (issue #27): recorded runs of the real processes replayed through the
//! controller in process — bit for bit with the run's own config (a real-time run with a live
//! parameter change and injected stalls, a lockstep arm), and the open-loop what-if with changed
//! gains, written as an MCAP the official reader decodes and checked against the controller fed
//! the same samples independently.

mod support;
use serde_json::Value;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static REALTIME: Mutex<()> = Mutex::new(());

fn replay_json(args: &[&str]) -> (std::process::Output, Value) {
    let out = flexjoint(&[&["replay", "--json"][..], args].concat());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "replay --json is not JSON ({e}): {}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    });
    (out, v)
}

/// A real-time run with a live `param set` in the middle, the plant stopped 40 ms (the controller
/// commands zero torque on a stale sensor, then restarts bumplessly) and the controller stopped
/// 30 ms (missed periods): its replay equals every recorded command, bit for bit.
#[test]
fn a_real_time_run_with_a_live_change_and_stalls_replays_bit_for_bit() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("rp_rt");
    let run = inst.path("run");
    let launch = Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &run, "--duration", "3"]);
    let plant = wait_for_role(&inst.name, "plant-sim");
    let controller = wait_for_role(&inst.name, "controller");
    std::thread::sleep(Duration::from_millis(1000));
    ok(&flexjoint(&["param", "set", "controller.kp", "0.8", "--instance", &inst.name]), "param set");
    std::thread::sleep(Duration::from_millis(300));
    let stop = |pid: i32, ms: u64| {
        // SAFETY: signals to the children of this test's launch.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        std::thread::sleep(Duration::from_millis(ms));
        unsafe { libc::kill(pid, libc::SIGCONT) };
    };
    stop(plant, 40);
    std::thread::sleep(Duration::from_millis(300));
    stop(controller, 30);
    let out = launch.wait(Duration::from_secs(60));
    assert!(
        ran_to_end(&out.status, &out.stderr),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let (o, v) = replay_json(&[&run]);
    ok(&o, "replay of the real-time run");
    assert_eq!(v["equal"], true, "{v:#}");
    assert_eq!(v["gap"], Value::Null, "{v:#}");
    assert_eq!(v["retunes"], 1, "the live change, at its cycle: {v:#}");
    assert!(v["stale_cycles"].as_u64().unwrap() > 0, "the plant's stall made stale-sensor cycles: {v:#}");
    assert_eq!(v["commands_compared"], v["cycles_recorded"], "{v:#}");
    assert!(v["cycles_recorded"].as_u64().unwrap() > 2900, "{v:#}");
    // The text says so too (without --json).
    let text = flexjoint(&["replay", &run]);
    ok(&text, "replay (text)");
    assert!(String::from_utf8_lossy(&text.stdout).contains("bit for bit"));
}

/// A lockstep run of the Panda replays bit for bit (an arm: gravity compensation with its
/// prediction prepared between cycles, the preset's Cartesian impedance and the start of its move),
/// in well under its simulated time.
#[test]
fn a_lockstep_arm_run_replays_bit_for_bit() {
    let inst = TestInstance::new("rp_panda");
    let run = inst.path("run");
    let config = format!("{}/config/panda.toml", env!("CARGO_MANIFEST_DIR"));
    ok(
        &flexjoint(&[
            "launch",
            "--config",
            &config,
            "--instance",
            &inst.name,
            "--out",
            &run,
            "--lockstep",
            "--duration",
            "1",
        ]),
        "launch --lockstep panda",
    );
    let (o, v) = replay_json(&[&run]);
    ok(&o, "replay of the Panda run");
    assert_eq!(v["equal"], true, "{v:#}");
    assert!(v["commands_compared"].as_u64().unwrap() >= 800, "{v:#}");
    assert_eq!(v["commands_compared"], v["cycles_recorded"], "{v:#}");
}

/// `--set controller.kp=...`: the what-if MCAP holds the run and the replayed series (the official
/// reader decodes both); the replayed commands differ from the recorded ones from cycle 0 on, and
/// equal those of the changed controller fed the same samples here, from the samples as the
/// official reader decodes them.
#[test]
fn a_replay_with_other_gains_writes_the_what_if_beside_the_run() {
    let inst = TestInstance::new("rp_whatif");
    let run = inst.path("run");
    ok(&flexjoint(&["launch", "--instance", &inst.name, "--out", &run, "--lockstep", "--duration", "1"]), "launch");
    let out_dir = inst.path("whatif");
    let (o, v) = replay_json(&[&run, "--set", "controller.kp=1.5", "--out", &out_dir]);
    ok(&o, "replay --set");
    assert_eq!(v["what_if"], true);
    assert_eq!(v["first_difference"]["cycle"], 0, "{v:#}");
    assert_eq!(v["commands_differing"], v["commands_compared"], "{v:#}");
    let file = format!("{out_dir}/flexjoint.mcap");
    let series = "/joint/sensor.seq,/joint/sensor.sim_time_s,/joint/sensor.tau_nm,/joint/sensor.motor_velocity_rad_s,\
                  /joint/sensor.link_angle_rad,/joint/sensor.link_velocity_rad_s,/replay/motor/command.tau_m_nm,\
                  /replay/motor/command.sensor_seq,/motor/command.tau_m_nm";
    let check = mcap_check(&file, &["--series", series]);
    let ch = &check["channels"];
    assert_eq!(ch["/replay/motor/command"]["messages"], ch["/motor/command"]["messages"], "{ch:#}");
    assert_eq!(ch["/replay/controller/state"]["messages"], ch["/controller/state"]["messages"], "{ch:#}");
    let s = &check["series"];
    let col = |name: &str| s[name].as_array().unwrap().clone();
    let first = |v: &Value| v.as_array().map_or_else(|| v.as_f64().unwrap(), |a| a[0].as_f64().unwrap());
    // The changed controller, fed the samples the official reader decoded.
    let cfg = flexjoint_common::config::Config::default();
    let (cfg, _) = flexjoint_common::params::with_change(
        &cfg,
        "controller.kp",
        &flexjoint_common::params::ParamValue::Number(1.5),
    )
    .unwrap();
    let mut cycle = flexjoint_sim::setup::control_cycle(&cfg).unwrap();
    let (seqs, times, tau, dm, q, dq) = (
        col("/joint/sensor.seq"),
        col("/joint/sensor.sim_time_s"),
        col("/joint/sensor.tau_nm"),
        col("/joint/sensor.motor_velocity_rad_s"),
        col("/joint/sensor.link_angle_rad"),
        col("/joint/sensor.link_velocity_rad_s"),
    );
    let replayed = col("/replay/motor/command.tau_m_nm");
    let recorded = col("/motor/command.tau_m_nm");
    assert_eq!(replayed.len(), 1000);
    for k in 0..replayed.len() {
        let per = |v: f64| flexjoint_common::samples::per_joint(&[v]);
        let sample = flexjoint_common::samples::JointSensorSample {
            seq: seqs[k].as_u64().unwrap(),
            sim_time_s: times[k].as_f64().unwrap(),
            joint_count: 1,
            tau_nm: per(first(&tau[k])),
            motor_velocity_rad_s: per(first(&dm[k])),
            link_angle_rad: per(first(&q[k])),
            link_velocity_rad_s: per(first(&dq[k])),
            ..Default::default()
        };
        let (cmd, _) = cycle.run(&sample, 0);
        let mine = cmd.tau_m_nm[0];
        cycle.prepare_next();
        assert_eq!(
            mine.to_bits(),
            first(&replayed[k]).to_bits(),
            "cycle {k}: the replay is not the changed controller"
        );
        assert_ne!(mine, first(&recorded[k]), "cycle {k}: Kp 1.5 sent the recorded command");
    }
    // The layout beside it plots the replayed commands with the recorded ones.
    let layout = read_json(&format!("{out_dir}/layout.json"));
    let motor = layout["configById"]["Plot!motor"]["paths"].to_string();
    assert!(
        motor.contains("/replay/controller/state.tau_m_nm[0]") && motor.contains("/controller/state.tau_m_nm[0]"),
        "{motor}"
    );
    // `report` reads the what-if as the run it is, and says what was replayed.
    let rep = flexjoint(&["report", &out_dir]);
    ok(&rep, "report on the what-if");
    let text = String::from_utf8_lossy(&rep.stdout);
    assert!(
        text.contains("replay of ")
            && text.contains("controller.kp = 1.5")
            && text.contains("first differing command at cycle 0"),
        "{text}"
    );
    // A replay never overwrites a record.
    let o = flexjoint(&["replay", &run, "--set", "controller.kp=1.5", "--out", &out_dir]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Bad input gets a clear error: not a flexjoint run, a config that changes the joint count or
/// the period, an unknown key.
#[test]
fn replay_refuses_what_it_cannot_replay_with_a_clear_error() {
    let inst = TestInstance::new("rp_bad");
    let run = inst.path("run");
    ok(&flexjoint(&["launch", "--instance", &inst.name, "--out", &run, "--lockstep", "--duration", "0.2"]), "launch");
    let cases: [(&[&str], &str); 3] = [
        (&["--set", "controller.nope=1"], "controller.nope"),
        (
            &["--config", &format!("{}/config/two-link.toml", env!("CARGO_MANIFEST_DIR"))],
            "cannot change the joint count",
        ),
        (&["--set", "kp"], "KEY=VALUE"),
    ];
    for (args, needle) in cases {
        let o = flexjoint(&[&["replay", &run][..], args].concat());
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        assert!(
            String::from_utf8_lossy(&o.stderr).contains(needle),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let period = inst.path("period.toml");
    std::fs::write(&period, "[timing]\nperiod_s = 0.002\nsensor_wait_s = 0.0003\n").unwrap();
    let o = flexjoint(&["replay", &run, "--config", &period]);
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("cannot change the period"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let not_run = inst.path("x.mcap");
    std::fs::write(&not_run, b"not an mcap file").unwrap();
    let o = flexjoint(&["replay", &not_run]);
    assert_ne!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an MCAP file"), "{}", String::from_utf8_lossy(&o.stderr));
}
