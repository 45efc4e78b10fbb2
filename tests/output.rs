//! No process dies because a terminal, pipe or disk went away (issue #17 item 6): `println!`
//! panics on a write error and the release build aborts on a panic. Here stdout/stderr are a
//! closed pipe or `/dev/full` (every write fails with ENOSPC).

mod support;
use std::process::{Command, Stdio};
use std::time::Duration;
use support::*;

fn dev_full() -> Stdio {
    Stdio::from(std::fs::OpenOptions::new().write(true).open("/dev/full").expect("/dev/full"))
}

/// `flexjoint ARGS > /dev/full`, stderr captured.
fn into_dev_full(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_flexjoint")).args(args).stdout(dev_full()).stderr(Stdio::piped()).output().unwrap()
}

#[test]
fn launch_runs_to_its_end_when_its_output_pipe_is_closed() {
    let inst = TestInstance::new("epipe");
    let out = inst.path("run");
    let mut child = Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args(["launch", "--lockstep", "--duration", "1", "--instance", &inst.name, "--out", &out])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // `| head -c 60` that has already exited: every write of launch gets EPIPE.
    drop((child.stdout.take(), child.stderr.take()));
    let status = Proc { child: Some(child), name: "launch" }.wait(Duration::from_secs(120)).status;
    assert!(ran_to_end(&status, b""), "launch with a closed stdout/stderr: {status:?}");
    assert_mcap_holds_every_published_sample(&out);

    // `report` into a full device: exit 1 saying so, not an abort.
    let o = into_dev_full(&["report", "--json", &out]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("cannot write the result to stdout"), "{err}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();

    // Issue #25 item 10: `launch --json > /dev/full` exited 0 with its report lost. The run goes
    // to its end (its files are there), and launch says the result was not delivered: exit 1.
    let inst = TestInstance::new("jsonfull");
    let out = inst.path("run");
    let o = into_dev_full(&[
        "launch",
        "--lockstep",
        "--duration",
        "0.3",
        "--json",
        "--instance",
        &inst.name,
        "--out",
        &out,
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("the report is lost") && err.contains("FAILED: the --json report could not be written"),
        "{err}"
    );
    assert_mcap_holds_every_published_sample(&out);
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

#[test]
fn roles_whose_stdout_and_stderr_are_a_full_disk_finish_and_write_their_reports() {
    let inst = TestInstance::new("enospc");
    let dir = inst.path("run");
    let spawn = |role: &str| {
        Command::new(env!("CARGO_BIN_EXE_flexjoint"))
            .args([role, "--lockstep", "--duration", "0.5", "--instance", &inst.name, "--out", &dir])
            .stdin(Stdio::null())
            .stdout(dev_full())
            .stderr(dev_full())
            .spawn()
            .unwrap()
    };
    let controller = Proc { child: Some(spawn("controller")), name: "controller" };
    let plant = Proc { child: Some(spawn("plant-sim")), name: "plant-sim" };
    let (p, c) = (plant.wait(Duration::from_secs(60)), controller.wait(Duration::from_secs(60)));
    assert!(p.status.success(), "plant-sim: {:?}", p.status);
    assert!(c.status.success(), "controller: {:?}", c.status);
    for f in ["plant_report.json", "controller_report.json"] {
        let r = read_json(&format!("{dir}/{f}"));
        assert!(r["end"].is_string(), "{f}: {r:#}");
    }
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}
