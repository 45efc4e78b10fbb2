//! Live tuning of a running real-time stack from a terminal (`flexjoint param`): the controller
//! takes a valid change at a cycle boundary — its output follows the new gain from exactly the
//! cycle it reports — refuses bad values naming the key without being affected, and the run's
//! MCAP records every applied change (`/controller/parameters`, a `/log` line).

mod support;
use std::time::{Duration, Instant};
use support::*;

fn param(inst: &str, args: &[&str]) -> std::process::Output {
    flexjoint(&[&["param"][..], args, &["--instance", inst]].concat())
}

#[test]
fn param_set_changes_the_running_controller_and_is_recorded() {
    let inst = TestInstance::new("tune");
    let out = inst.path("run");
    let launch = Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "6"]);

    // The controller publishes its parameters once its loop runs.
    let t = Instant::now();
    let first = loop {
        let o = param(&inst.name, &["get", "controller.kp", "--timeout", "0.5"]);
        if o.status.success() {
            break String::from_utf8_lossy(&o.stdout).into_owned();
        }
        assert!(t.elapsed() < Duration::from_secs(30), "no parameters: {}", String::from_utf8_lossy(&o.stderr));
    };
    assert_eq!(first.trim(), "controller.kp = 1");

    // Lowered (a raise of the delay margin): the stability rule passes it whatever loop delay the
    // run has measured; a raise of kp could be refused on a loaded host (and is, below, at 1e308).
    let o = param(&inst.name, &["set", "controller.kp", "0.5"]);
    ok(&o, "param set controller.kp 0.5");
    let said = String::from_utf8_lossy(&o.stdout).trim().to_owned();
    assert!(said.starts_with("parameter controller.kp: 1 -> 0.5 from cycle "), "{said}");
    let applied: u64 = said.rsplit(' ').next().unwrap().parse().unwrap();

    // Refused, each naming the key; the controller keeps kp = 0.5.
    for (key, value) in [
        ("controller.kp", "nan"),
        ("controller.kp", "-1"),
        ("controller.kp", "fast"),
        ("controller.mode", "5"),
        ("controller.mode", "pid"),
        ("controller.q_filter_time_constant_s", "0"),
        ("controller.gain", "1"),
        // Valid values of the type, but the loop would be unstable (issue #25 item 2).
        ("controller.kp", "1e308"),
        ("controller.kd_s", "0"),
    ] {
        let o = param(&inst.name, &["set", key, value]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{key} = {value}: {err}");
        assert!(err.contains(key), "{key} = {value}: the refusal must name the key: {err}");
        if value == "1e308" || (key == "controller.kd_s" && value == "0") {
            assert!(err.contains("the torque loop is unstable under pd+dob"), "{key} = {value}: {err}");
        }
    }
    let o = param(&inst.name, &["get", "controller.kp"]);
    assert_eq!(String::from_utf8_lossy(&o.stdout).trim(), "controller.kp = 0.5");
    ok(&param(&inst.name, &["set", "controller.mode", "pd"]), "param set controller.mode pd");
    let o = param(&inst.name, &["get"]);
    let all = String::from_utf8_lossy(&o.stdout);
    assert!(all.contains("controller.mode = \"pd\"") && all.contains("controller.kd_s = 0.005"), "{all}");

    let status = launch.wait(Duration::from_secs(40));
    ran(&status, "launch");

    // The output follows the gain from exactly the reported cycle: u = kp e + kd (tau_d' - tau').
    let c = mcap_check(
        &format!("{out}/flexjoint.mcap"),
        &[
            "--series",
            "/controller/state.seq,/controller/state.u_nm[0],/controller/state.e_nm[0],/controller/state.tau_d_rate_nm_s[0],/controller/state.tau_rate_nm_s[0],/controller/parameters.kp,/controller/parameters.applied_cycle,/log.message",
        ],
    );
    let s = |k: &str| -> Vec<f64> {
        c["series"][k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap_or(f64::NAN)).collect()
    };
    let (seq, u, e, rd, r) = (
        s("/controller/state.seq"),
        s("/controller/state.u_nm[0]"),
        s("/controller/state.e_nm[0]"),
        s("/controller/state.tau_d_rate_nm_s[0]"),
        s("/controller/state.tau_rate_nm_s[0]"),
    );
    let (mut before, mut after) = (0, 0);
    for i in 0..seq.len() {
        if e[i] == 0.0 && u[i] == 0.0 {
            continue; // a stale or shutdown cycle: no control law ran
        }
        let kp = if (seq[i] as u64) < applied { 1.0 } else { 0.5 };
        let expected = kp * e[i] + 0.005 * (rd[i] - r[i]);
        assert!((u[i] - expected).abs() < 1e-9, "seq {}: u {} vs kp {kp}: {expected}", seq[i], u[i]);
        if kp == 1.0 { before += 1 } else { after += 1 }
    }
    assert!(before > 0 && after > 1000, "{before} cycles before the change, {after} after");
    // /controller/parameters (in force at the start and once per second, and at each change):
    // kp 1, then 0.5 from `applied` on.
    let (kp, cycle) = (s("/controller/parameters.kp"), s("/controller/parameters.applied_cycle"));
    let first_new = kp.iter().position(|&k| k == 0.5).expect("kp = 0.5 recorded");
    assert!(
        first_new > 0 && kp[..first_new].iter().all(|&k| k == 1.0) && kp[first_new..].iter().all(|&k| k == 0.5),
        "{kp:?}"
    );
    assert_eq!(cycle[first_new], applied as f64);
    let log: Vec<&str> = c["series"]["/log.message"].as_array().unwrap().iter().filter_map(|v| v.as_str()).collect();
    assert!(log.contains(&said.as_str()), "the applied change is a /log line: {log:?}");
    // A refusal by the controller is a /log warning too (an unknown key is refused by `param`
    // itself, before anything is sent).
    assert!(log.iter().any(|l| l.starts_with("parameter change refused: ") && l.contains("NaN")), "{log:?}");
    inst.assert_clean_after_run();
}
