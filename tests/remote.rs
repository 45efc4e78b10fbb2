//! Beyond one machine, end to end: `flexjoint launch --zenoh-listen` publishes the run over Zenoh,
//! and a remote `flexjoint logger --zenoh-connect` records it. The remote logger stands in for a
//! second host: it runs in its own mount namespace (`unshare --mount`) with fresh tmpfs on
//! /dev/shm, /tmp and /run, so it cannot see the stack's shared memory or runtime directory, and
//! the only way between the two is TCP over loopback. Both files are read by the official Python
//! mcap reader (tests/mcap_compare.py compares them record by record). Real-time runs are
//! serialised (a lock) so they do not measure each other.
//!
//! Authentication is on in every test that runs a bridge (issue #25): the robot's config has a
//! Zenoh user dictionary (`zenoh.users_file`: alice, mallory) and names alice its only tuning
//! user; the remote logger connects as alice unless a test says otherwise.

mod support;
use serde_json::Value;
use std::process::{Command, Output};
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static REALTIME: Mutex<()> = Mutex::new(());

/// A directory outside /tmp (which the remote side's namespace replaces), for the remote run.
fn remote_dir(inst: &TestInstance) -> String {
    let d = format!("/var/tmp/flexjoint-remote-{}", inst.name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `flexjoint logger --zenoh-connect tcp/127.0.0.1:PORT ...` as if on another host: in a new mount
/// namespace whose /dev/shm, /tmp and /run are empty tmpfs. It first lists /dev/shm there (on
/// stderr), so the test can see that it saw none of the stack's shared memory.
/// The Zenoh credentials of a test, in a directory both sides see (not /tmp, which the remote
/// side's namespace replaces): `users.txt` (alice, mallory), each user's password file, and the
/// robot's and each user's config.
struct Auth {
    dir: String,
}

impl Auth {
    /// The credentials of `inst`, made on first use.
    fn of_existing(inst: &TestInstance) -> Self {
        let dir = format!("/var/tmp/flexjoint-auth-{}", inst.name);
        if std::path::Path::new(&format!("{dir}/users.txt")).exists() { Self { dir } } else { Self::of(inst) }
    }

    fn of(inst: &TestInstance) -> Self {
        use std::os::unix::fs::PermissionsExt;
        let dir = format!("/var/tmp/flexjoint-auth-{}", inst.name);
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let secret = |name: &str, text: &str| {
            let f = format!("{dir}/{name}");
            std::fs::write(&f, text).unwrap();
            std::fs::set_permissions(&f, std::fs::Permissions::from_mode(0o600)).unwrap();
        };
        secret("users.txt", "alice:alice-secret-1\nmallory:mallory-secret-2\n");
        secret("alice.pw", "alice-secret-1\n");
        secret("mallory.pw", "mallory-secret-2\n");
        secret("wrong.pw", "not-alice's\n");
        // alice, listening too: her logger accepts the peers of the same dictionary.
        std::fs::write(
            format!("{dir}/alice-listening.toml"),
            "[zenoh]\nuser = \"alice\"\npassword_file = \"alice.pw\"\nusers_file = \"users.txt\"\n",
        )
        .unwrap();
        for (user, pw) in [("alice", "alice.pw"), ("mallory", "mallory.pw"), ("wrong", "wrong.pw")] {
            let name = if user == "wrong" { "alice" } else { user };
            std::fs::write(
                format!("{dir}/{user}.toml"),
                format!("[zenoh]\nuser = \"{name}\"\npassword_file = \"{pw}\"\n"),
            )
            .unwrap();
        }
        Self { dir }
    }

    /// A config for `user` (`alice`, `mallory`, or `wrong`: alice with a wrong password).
    fn user(&self, user: &str) -> String {
        format!("{}/{user}.toml", self.dir)
    }

    /// The robot's config: `base` (a config file of the repository, or none) with its relative
    /// URDF made absolute, and `extra` in `[zenoh]` after the users file and the tuning user.
    fn robot(&self, base: Option<&str>, extra: &str) -> String {
        let mut text = String::new();
        if let Some(b) = base {
            let dir = std::path::Path::new(b).parent().unwrap().display().to_string();
            text = std::fs::read_to_string(b).unwrap().replace("urdf = \"urdf/", &format!("urdf = \"{dir}/urdf/"));
        }
        text.push_str(&format!("\n[zenoh]\nusers_file = \"users.txt\"\ntuning_users = [\"alice\"]\n{extra}\n"));
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        text.hash(&mut h);
        let f = format!("{}/robot-{:016x}.toml", self.dir, h.finish());
        std::fs::write(&f, text).unwrap();
        f
    }
}

fn remote_logger(inst: &TestInstance, port: u16, out: &str, extra: &[&str]) -> Watched {
    let exe = env!("CARGO_BIN_EXE_flexjoint");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    // The executable is opened before /tmp is replaced (a clone under /tmp would vanish with it)
    // and run through its descriptor.
    let script = r#"set -e
exec 3<"$1"; shift
mount -t tmpfs tmpfs /dev/shm
mount -t tmpfs tmpfs /tmp
mount -t tmpfs tmpfs /run
echo "isolated /dev/shm: [$(ls -A /dev/shm)]" >&2
exec /proc/self/fd/3 "$@""#;
    let mut args = vec!["--mount", "--propagation", "private", "sh", "-c", script, "sh", exe, "logger"];
    args.extend(["--zenoh-connect", &endpoint, "--instance", &inst.name, "--out", out]);
    if !extra.contains(&"--connect-timeout") {
        args.extend(["--connect-timeout", "60"]);
    }
    // As alice unless the test gives a config of its own.
    let alice = Auth::of_existing(inst).user("alice");
    if !extra.contains(&"--config") {
        args.extend(["--config", &alice]);
    }
    args.extend(extra);
    let w = Watched::spawn_program("unshare", &args);
    let line = w.wait_for_line("isolated /dev/shm", Duration::from_secs(10));
    assert_eq!(line, "isolated /dev/shm: []", "the remote side must not see the stack's shared memory");
    w
}

/// `launch` with a bridge listening on 127.0.0.1:`port`, with authentication on (the robot's
/// config of [`Auth`], unless `extra` gives a `--config`).
fn launch(inst: &TestInstance, port: u16, duration: &str, extra: &[&str]) -> Proc {
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let out = inst.path("run");
    let mut args = vec!["launch", "--instance", &inst.name, "--out", &out, "--duration", duration, "--json"];
    args.extend(["--zenoh-listen", &endpoint]);
    let robot = Auth::of_existing(inst).robot(None, "");
    if !extra.contains(&"--config") {
        args.extend(["--config", &robot]);
    }
    args.extend(extra);
    Proc::spawn("launch", &args)
}

fn launch_report(launch: Proc, timeout_s: u64) -> Value {
    let o = launch.wait(Duration::from_secs(timeout_s));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!("launch --json is not JSON ({e}):\n{}", String::from_utf8_lossy(&o.stderr));
    });
    assert!(ran_to_end(&o.status, &o.stderr), "{report:#}\n{}", String::from_utf8_lossy(&o.stderr));
    report
}

/// tests/mcap_compare.py on the two files; returns its JSON (asserting it found no problem).
fn compare(local: &str, remote: &str, extra: &[&str]) -> Value {
    let script = format!("{}/tests/mcap_compare.py", env!("CARGO_MANIFEST_DIR"));
    let o: Output = Command::new(mcap_python()).arg(script).args([local, remote]).args(extra).output().unwrap();
    let v: Value = serde_json::from_slice(&o.stdout)
        .unwrap_or_else(|e| panic!("mcap_compare.py: {e}\n{}", String::from_utf8_lossy(&o.stderr)));
    assert!(o.status.success(), "the remote file differs from the local one: {:#}", v["problems"]);
    v
}

#[test]
fn a_remote_logger_on_another_host_records_every_sample_and_the_same_metadata_as_the_local_file() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zenoh");
    let port = free_port();
    let out = remote_dir(&inst);
    // Started first: the stack waits (bounded) for it, so it records from the first sample.
    let remote = remote_logger(&inst, port, &out, &[]);
    let stack = launch(&inst, port, "5", &["--wait-remote", "30"]);
    remote.wait_for_line("recording instance", Duration::from_secs(40));
    let report = launch_report(stack, 90);
    // It ends by itself when the run's end arrives.
    let (status, stdout, stderr) = remote.wait(Duration::from_secs(30));
    assert!(status.success(), "remote logger: {status}\n{stdout}\n{stderr}");
    assert!(stdout.contains("ended by run ended"), "{stdout}");

    let run = inst.path("run");
    let (local_check, samples) = assert_mcap_holds_every_published_sample(&run);
    assert!(samples > 4500, "a 5 s run at 1 kHz: {samples}");
    let remote_mcap = format!("{out}/flexjoint.mcap");
    let remote_check = mcap_check(&remote_mcap, &[]);
    for topic in ["/joint/sensor", "/plant/truth", "/motor/command", "/controller/state"] {
        let (l, r) = (&local_check["channels"][topic], &remote_check["channels"][topic]);
        assert_eq!(r["messages"], l["messages"], "{topic}: {r:#}");
        assert_eq!(r["first_seq"].as_u64(), Some(0), "{topic}: {r:#}");
        assert_eq!(r["gaps"].as_u64(), Some(0), "{topic}: {r:#}");
        assert_eq!(r["schema"], l["schema"], "{topic}");
    }
    let cmp = compare(&format!("{run}/flexjoint.mcap"), &remote_mcap, &[]);
    assert_eq!(
        cmp["metadata"],
        serde_json::json!(["host", "logger_stats", "rt_settings", "run_config", "time_base", "verdict"])
    );
    // The end of the run brought the stack's histograms and reports along.
    let att = remote_check["attachments"].as_array().unwrap();
    for name in ["controller_report.json", "plant_report.json", "wake_latency.hgrm"] {
        assert!(att.iter().any(|a| a == name), "{name} not attached remotely: {att:?}");
    }
    // The bridge's own account: everything published, nothing dropped, one remote subscriber.
    let b = &report["bridge"];
    assert_eq!(b["end_sent"], true, "{b:#}");
    assert_eq!(b["remote_joined"].as_u64(), Some(1), "{b:#}");
    for (topic, t) in b["topics"].as_object().unwrap() {
        assert_eq!(t["dropped"].as_u64(), Some(0), "{topic}: {t}");
        assert_eq!(t["published"], t["received"], "{topic}: {t}");
    }
    assert!(report["bridge_lost"].is_null(), "{report:#}");
    // Issue #27: the run recorded over Zenoh replays bit for bit, like the local record.
    let o = flexjoint(&["replay", "--json", &remote_mcap]);
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(o.status.success() && v["equal"] == true && v["gap"].is_null(), "replay of the remote file: {v:#}");
    assert_eq!(v["commands_compared"], v["cycles_recorded"], "{v:#}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn killing_the_remote_logger_mid_run_leaves_the_run_and_its_local_record_complete_and_a_new_one_can_join() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zkill");
    let port = free_port();
    let out = remote_dir(&inst);
    let remote = remote_logger(&inst, port, &out, &[]);
    let stack = launch(&inst, port, "5", &["--wait-remote", "30"]);
    remote.wait_for_line("recording instance", Duration::from_secs(40));
    std::thread::sleep(Duration::from_millis(1500));
    // The remote side vanishes without a word: SIGKILL to the logger (unshare and sh exec'd it, so
    // it is the process spawned).
    remote.proc.signal(libc::SIGKILL);
    let (status, ..) = remote.wait(Duration::from_secs(10));
    assert!(!status.success(), "the remote logger was killed");
    // Reconnecting later works: a new remote logger records the rest of the run.
    std::thread::sleep(Duration::from_millis(500));
    let again_out = format!("{out}-again");
    std::fs::create_dir_all(&again_out).unwrap();
    let again = remote_logger(&inst, port, &again_out, &[]);

    let report = launch_report(stack, 90);
    assert_eq!(report["ok"], true, "{report:#}");
    let (check, _) = assert_mcap_holds_every_published_sample(&inst.path("run"));
    let b = &report["bridge"];
    assert!(b["remote_left"].as_u64() >= Some(1), "the bridge saw the remote side go: {b:#}");
    assert_eq!(b["remote_joined"].as_u64(), Some(2), "and the second one come: {b:#}");
    let (status, stdout, stderr) = again.wait(Duration::from_secs(30));
    assert!(status.success(), "second remote logger: {status}\n{stdout}\n{stderr}");
    // While the dead link congests, the bridge may drop (and count) messages for the network; the
    // second logger's record may miss those, and — seen on CI, not in 5 runs alone here — up
    // to 20 per topic next to its first message that Zenoh did not route to the new subscription
    // yet, provided its own record declares them as gaps; never more, never reordered or altered.
    let dropped: serde_json::Map<String, Value> =
        b["topics"].as_object().unwrap().iter().map(|(topic, t)| (topic.clone(), t["dropped"].clone())).collect();
    let dropped = Value::Object(dropped).to_string();
    let receipt: Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{again_out}/logger_report.json")).unwrap()).unwrap();
    assert_eq!(receipt["remote"]["malformed"], 0, "{:#}", receipt["remote"]);
    assert_eq!(receipt["remote"]["foreign"], 0, "{:#}", receipt["remote"]);
    let compared = compare(
        &inst.path("run/flexjoint.mcap"),
        &format!("{again_out}/flexjoint.mcap"),
        &["--joined-late", "--dropped", &dropped, "--join-transient", "20"],
    );
    eprintln!("second remote logger against the local file: {:#}", compared["channels"]);
    let _ = std::fs::remove_dir_all(&again_out);
    assert!(report["bridge_lost"].is_null(), "{report:#}");
    // Said loudly, into the local record too.
    let log = std::fs::read_to_string(inst.path("run/bridge.log")).unwrap();
    assert!(log.contains("no remote subscriber any more"), "{log}");
    assert!(check["channels"]["/log"]["messages"].as_u64().unwrap() > 0);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_remote_logger_started_after_the_stack_records_from_where_it_joined_with_the_schemas() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zlate");
    let port = free_port();
    let out = remote_dir(&inst);
    let stack = launch(&inst, port, "6", &[]);
    // Join about two seconds into the run.
    let t = std::time::Instant::now();
    while !std::path::Path::new(&inst.path("run/bridge.log")).exists() && t.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(2));
    let remote = remote_logger(&inst, port, &out, &[]);
    let report = launch_report(stack, 90);
    let (status, stdout, stderr) = remote.wait(Duration::from_secs(30));
    assert!(status.success(), "remote logger: {status}\n{stdout}\n{stderr}");

    let remote_mcap = format!("{out}/flexjoint.mcap");
    let check = mcap_check(&remote_mcap, &[]);
    let local = mcap_check(&inst.path("run/flexjoint.mcap"), &[]);
    for topic in ["/joint/sensor", "/plant/truth", "/motor/command", "/controller/state"] {
        let r = &check["channels"][topic];
        let first = r["first_seq"].as_u64().unwrap();
        assert!(first > 500, "{topic}: joined late, yet starts at seq {first}");
        assert_eq!(r["gaps"].as_u64(), Some(0), "{topic}: {r:#}");
        assert_eq!(r["last_seq"], local["channels"][topic]["last_seq"], "{topic}: to the end of the run");
        // Decoded by the official reader with the schema the file carries.
        assert!(r["fields"].as_array().is_some_and(|f| f.iter().any(|x| x == "header")), "{topic}: {r:#}");
    }
    compare(&inst.path("run/flexjoint.mcap"), &remote_mcap, &["--joined-late"]);
    assert_eq!(report["bridge"]["remote_joined"].as_u64(), Some(1), "{:#}", report["bridge"]);
    let _ = std::fs::remove_dir_all(&out);
}

/// A remote live view on this host (`logger --zenoh-connect … --live ADDR --live-tuning`) over a
/// real-time run launched with `launch_args`, tuned by Foxglove's own client (`live_client.mjs
/// tune`); what the client saw and the launch report, once both loggers ended.
fn tune_remotely(inst: &TestInstance, out: &str, duration: &str, launch_args: &[&str]) -> (Value, Value) {
    let (port, live_port) = (free_port(), free_port());
    let live = format!("127.0.0.1:{live_port}");
    let remote = remote_logger(inst, port, out, &["--live", &live, "--live-tuning"]);
    let stack = launch(inst, port, duration, &[&["--wait-remote", "30"][..], launch_args].concat());
    remote.wait_for_line("live view on", Duration::from_secs(40));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/live_client.mjs");
    let o = Command::new(live_node()).arg(script).args(["tune", &format!("ws://{live}")]).output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "live_client.mjs failed:\n{text}\n{}", String::from_utf8_lossy(&o.stderr));
    let seen: Value = serde_json::from_str(&text).unwrap();
    let report = launch_report(stack, 90);
    let (status, ..) = remote.wait(Duration::from_secs(30));
    assert!(status.success());
    (seen, report)
}

#[test]
fn a_parameter_changed_in_the_remote_live_view_goes_through_the_controllers_validation() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zlive");
    let out = remote_dir(&inst);
    // Tuning from the workstation needs both sides to allow it: the remote live view
    // (`--live-tuning`) and the robot's bridge (`--remote-tuning`).
    let (seen, report) = tune_remotely(&inst, &out, "6", &["--remote-tuning"]);

    let kp = |p: &Value| p.as_array().and_then(|a| a.first()).and_then(|v| v["value"].as_f64());
    assert_eq!(kp(&seen["set_kp"]), Some(0.5), "{:#}", seen["set_kp"]);
    assert_eq!(kp(&seen["kp_after"]), Some(0.5));
    // Every bad value refused with an error naming its key (the controller's validation).
    let refusals = seen["refusals"].as_array().unwrap();
    assert!(refusals.len() >= 5, "{refusals:#?}");
    for r in refusals {
        let key = r["sent"]["name"].as_str().unwrap();
        let named =
            r["status"].as_array().unwrap().iter().any(|s| s["message"].as_str().is_some_and(|m| m.contains(key)));
        assert!(named, "no error naming {key}: {r:#}");
    }
    // The stability rule holds through this door too: kp = 1e308 is a float, and refused.
    let unstable = refusals.iter().find(|r| r["sent"]["value"] == "1e+308").expect("kp = 1e308 sent");
    assert!(
        unstable["status"]
            .as_array()
            .unwrap()
            .iter()
            .any(|s| s["message"].as_str().is_some_and(|m| m.contains("is unstable"))),
        "{unstable:#}"
    );
    assert_eq!(kp(&seen["kp_end"]), Some(0.5), "the refusals left kp alone");
    // The controller applied it: the stack's own record says so.
    let params = Command::new(mcap_python())
        .args([
            "-c",
            "import sys\nfrom mcap.reader import make_reader\nfrom mcap_ros2.decoder import DecoderFactory\n\
             r = make_reader(open(sys.argv[1], 'rb'), decoder_factories=[DecoderFactory()])\n\
             print(sorted({m.kp for _s, _c, _m, m in r.iter_decoded_messages(topics=['/controller/parameters'])}))",
            &inst.path("run/flexjoint.mcap"),
        ])
        .output()
        .unwrap();
    assert_eq!(
        String::from_utf8_lossy(&params.stdout).trim(),
        "[0.5, 1.0]",
        "{}",
        String::from_utf8_lossy(&params.stderr)
    );
    assert!(report["bridge"]["param_requests"].as_u64().unwrap() >= 1, "{:#}", report["bridge"]);
    let _ = std::fs::remove_dir_all(&out);
}

/// Issue #25 item 3 (the part built): remote tuning is off unless the robot's side enables it.
/// A workstation's live view with `--live-tuning`, against a robot launched without
/// `--remote-tuning`: every change is refused by the bridge, saying so, and nothing changes.
#[test]
fn without_remote_tuning_on_the_robot_a_remote_change_is_refused_saying_so() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("znotune");
    let out = remote_dir(&inst);
    let (seen, report) = tune_remotely(&inst, &out, "5", &[]);
    let kp = |p: &Value| p.as_array().and_then(|a| a.first()).and_then(|v| v["value"].as_f64());
    assert_eq!(kp(&seen["set_kp"]), Some(1.0), "{:#}", seen["set_kp"]);
    let said = seen["status"].as_array().unwrap().iter().any(|s| {
        s["message"]
            .as_str()
            .is_some_and(|m| m.contains("remote tuning is off on the robot") && m.contains("--remote-tuning"))
    });
    assert!(said, "{:#}", seen["status"]);
    assert_eq!(report["bridge"]["param_requests"].as_u64(), Some(0), "{:#}", report["bridge"]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn without_a_bridge_to_answer_a_remote_logger_gives_up_at_its_timeout_naming_the_endpoint() {
    let inst = TestInstance::new("znone");
    let port = free_port();
    let out = remote_dir(&inst);
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let t = std::time::Instant::now();
    let o = flexjoint(&[
        "logger",
        "--zenoh-connect",
        &endpoint,
        "--instance",
        &inst.name,
        "--out",
        &out,
        "--connect-timeout",
        "2",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("no flexjoint bridge") && err.contains(&endpoint), "{err}");
    assert!(t.elapsed() < Duration::from_secs(20), "{:?}", t.elapsed());
    assert!(!std::path::Path::new(&format!("{out}/flexjoint.mcap")).exists(), "no file without a run");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn bad_zenoh_settings_are_refused_before_anything_starts() {
    for (args, says) in [
        (vec!["bridge", "--instance", "x"], "somewhere to listen or connect"),
        (vec!["bridge", "--zenoh-listen", "udp/0.0.0.0:7447"], "tcp/<host>:<port>"),
        (vec!["logger", "--zenoh-connect", "tcp/host"], "tcp/<host>:<port>"),
        (vec!["logger", "--zenoh-connect", "tcp/127.0.0.1:7447", "--lockstep"], "for a local logger"),
        (vec!["launch", "--wait-remote", "5"], "needs a bridge"),
    ] {
        let o = flexjoint(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn a_bridge_that_cannot_listen_is_reported_and_the_run_goes_on_without_it() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zbusy");
    // The port is taken: Zenoh cannot listen there.
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let stack = launch(&inst, port, "2", &[]);
    let o = stack.wait(Duration::from_secs(60));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(ran_to_end(&o.status, &o.stderr), "{report:#}\n{err}");
    assert!(report["bridge_lost"].as_str().is_some_and(|l| l.contains("failed to start")), "{report:#}");
    assert!(err.contains("WITHOUT REMOTE ACCESS"), "{err}");
    assert_mcap_holds_every_published_sample(&inst.path("run"));
    drop(taken);
}

#[test]
fn a_stalled_remote_side_costs_the_bridge_counted_drops_and_the_run_nothing() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zstall");
    let port = free_port();
    let out = remote_dir(&inst);
    // A small queue (a quarter of a second of traffic), so the stall shows as drops at once.
    let cfg = Auth::of_existing(&inst).robot(None, "queue_messages = 1024");
    let remote = remote_logger(&inst, port, &out, &[]);
    let stack = launch(&inst, port, "12", &["--wait-remote", "30", "--config", &cfg]);
    remote.wait_for_line("recording instance", Duration::from_secs(40));
    std::thread::sleep(Duration::from_millis(1000));
    // The remote logger stops reading (SIGSTOP): its socket fills, Zenoh's blocking publication
    // waits, the bridge's queue fills and drops; after Zenoh's wait_before_close the link goes.
    remote.proc.signal(libc::SIGSTOP);
    let report = launch_report(stack, 120);
    remote.proc.signal(libc::SIGKILL);
    assert_eq!(report["ok"], true, "{report:#}");
    assert_mcap_holds_every_published_sample(&inst.path("run"));
    let b = &report["bridge"];
    let dropped: u64 = b["topics"].as_object().unwrap().values().map(|t| t["dropped"].as_u64().unwrap()).sum();
    eprintln!("bridge under a stalled remote side: {dropped} dropped, {b}");
    assert!(dropped > 0, "a stalled remote side must cost the bridge's queue, counted: {b:#}");
    let log = std::fs::read_to_string(inst.path("run/bridge.log")).unwrap();
    assert!(log.contains("queue to the network full"), "{log}");
    // The controller kept its rate: every period but a handful ran.
    let c = &report["controller_timing"];
    assert!(c["missed_periods"].as_u64().unwrap() * 20 < c["cycles"].as_u64().unwrap(), "{c:#}");
    let _ = std::fs::remove_dir_all(&out);
}

/// An arm's run (`[arm]`: every joint in each sample of the stack's channels) travels the same
/// way: the remote file holds the stack's channels, every sample, and equals the local one.
#[test]
fn a_remote_logger_records_an_arm_run_equal_to_the_local_file() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zenoh_arm");
    let port = free_port();
    let out = remote_dir(&inst);
    let remote = remote_logger(&inst, port, &out, &[]);
    let cfg = Auth::of_existing(&inst).robot(Some(concat!(env!("CARGO_MANIFEST_DIR"), "/config/two-link.toml")), "");
    let stack = launch(&inst, port, "2", &["--config", &cfg, "--wait-remote", "30"]);
    remote.wait_for_line("recording instance", Duration::from_secs(40));
    let report = launch_report(stack, 60);
    let (status, stdout, stderr) = remote.wait(Duration::from_secs(30));
    assert!(status.success(), "remote logger: {status}\n{stdout}\n{stderr}");

    let run = inst.path("run");
    let (local_check, samples) = assert_mcap_holds_every_sample_with(&run, &[]);
    assert!(samples > 1900, "a 2 s run at 1 kHz: {samples}");
    let remote_mcap = format!("{out}/flexjoint.mcap");
    let remote_check = mcap_check(&remote_mcap, &[]);
    for topic in ["/joint/sensor", "/plant/truth", "/motor/command", "/controller/state"] {
        let (l, r) = (&local_check["channels"][topic], &remote_check["channels"][topic]);
        assert_eq!(r["messages"], l["messages"], "{topic}: {r:#}");
        assert_eq!(r["gaps"].as_u64(), Some(0), "{topic}: {r:#}");
        assert_eq!(r["schema"], l["schema"], "{topic}");
    }
    compare(&format!("{run}/flexjoint.mcap"), &remote_mcap, &[]);
    assert!(report["bridge_lost"].is_null(), "{report:#}");
    let _ = std::fs::remove_dir_all(&out);
}

/// A Zenoh session of the test process, as `user` (a config of [`Auth`]; `None`: no
/// credentials), connected to `endpoint`.
fn zenoh_peer(auth: &Auth, user: Option<&str>, endpoint: &str) -> flexjoint_remote::zenoh::Session {
    let p = match user {
        Some(u) => flexjoint_common::config::Config::from_file(std::path::Path::new(&auth.user(u))).unwrap().zenoh,
        None => Default::default(),
    };
    let at = flexjoint_remote::Endpoints { listen: vec![], connect: vec![endpoint.to_owned()] };
    flexjoint_remote::open(&p, &at, flexjoint_remote::security::Role::Client).unwrap()
}

/// Whether `s` has a Zenoh session open with anyone after up to `wait`.
fn connected(s: &flexjoint_remote::zenoh::Session, wait: Duration) -> bool {
    use flexjoint_remote::zenoh::Wait as _;
    let t = std::time::Instant::now();
    loop {
        if s.info().peers_zid().wait().next().is_some() {
            return true;
        }
        if t.elapsed() > wait {
            return false;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Puts a well-formed sample (the 33-byte attachment the bridge sends) and an end of run on the
/// instance's keys, as a forger would.
fn forge(s: &flexjoint_remote::zenoh::Session, inst: &TestInstance) {
    use flexjoint_remote::zenoh::Wait as _;
    let keys = flexjoint_remote::keys::Keys::of(&flexjoint_common::config::InstanceName::new(&inst.name).unwrap());
    let meta = flexjoint_remote::wire::SampleMeta { sequence: 7, publish_time: 1, publisher: Some(42) };
    for n in 0..50u64 {
        for t in [flexjoint_common::topics::Topic::Sensor, flexjoint_common::topics::Topic::Command] {
            let m = flexjoint_remote::wire::SampleMeta { sequence: n, ..meta };
            s.put(keys.topic(t), b"forged, not CDR".to_vec())
                .attachment(m.to_bytes().to_vec())
                .congestion_control(flexjoint_remote::zenoh::qos::CongestionControl::Block)
                .wait()
                .unwrap();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    s.put(keys.end(), b"{}".to_vec())
        .congestion_control(flexjoint_remote::zenoh::qos::CongestionControl::Block)
        .wait()
        .unwrap();
}

/// A parameter change asked on `key` (the instance's `bridge/param`, or a wildcard): the replies'
/// payloads that arrived within 3 s.
fn ask_param(s: &flexjoint_remote::zenoh::Session, key: &str, value: f64) -> Vec<String> {
    use flexjoint_remote::zenoh::Wait as _;
    let change = serde_json::json!({ "key": "controller.kp", "value": value }).to_string();
    let replies = s.get(key).payload(change).timeout(Duration::from_secs(3)).wait().unwrap();
    let mut got = Vec::new();
    while let Ok(r) = replies.recv() {
        if let Ok(sample) = r.result() {
            got.push(String::from_utf8_lossy(&sample.payload().to_bytes()).into_owned());
        }
    }
    got
}

/// Issue #25 items 3 and 4, as the red team did them, with authentication on: a peer without
/// credentials gets no session with the bridge; an authenticated user who is not a tuning user
/// (mallory) has her parameter change and her forged samples refused by the bridge's access
/// control, and the wildcard `flexjoint/*/bridge/param` reaches no bridge; forged samples sent
/// straight to a remote logger that listens are counted and refused by it (their Zenoh source is
/// not the run's bridge), and a forged end of run does not end it. The remote file still equals
/// the local one; only alice's change was applied.
#[test]
fn forged_samples_and_changes_from_peers_that_may_not_tune_are_refused() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zforge");
    let auth = Auth::of(&inst);
    let (port, logger_port) = (free_port(), free_port());
    let out = remote_dir(&inst);
    let logger_listen = format!("tcp/127.0.0.1:{logger_port}");
    let remote = remote_logger(
        &inst,
        port,
        &out,
        &["--zenoh-listen", &logger_listen, "--config", &auth.user("alice-listening")],
    );
    let stack = launch(&inst, port, "15", &["--wait-remote", "30", "--remote-tuning"]);
    remote.wait_for_line("recording instance", Duration::from_secs(40));
    let bridge = format!("tcp/127.0.0.1:{port}");
    let keys = flexjoint_remote::keys::Keys::of(&flexjoint_common::config::InstanceName::new(&inst.name).unwrap());

    // No credentials: Zenoh opens no session with the bridge.
    let nobody = zenoh_peer(&auth, None, &bridge);
    assert!(!connected(&nobody, Duration::from_secs(2)), "a peer without credentials got a session with the bridge");
    drop(nobody);
    // Mallory may connect (she is in the dictionary) but not tune, nor publish under the run's keys.
    let mallory = zenoh_peer(&auth, Some("mallory"), &bridge);
    assert!(connected(&mallory, Duration::from_secs(5)), "mallory's credentials are valid");
    assert_eq!(ask_param(&mallory, &keys.param(), 0.7), Vec::<String>::new(), "mallory's change must get no answer");
    forge(&mallory, &inst);
    // Alice may tune, but not through a wildcard that would reach every bridge of the network.
    let alice = zenoh_peer(&auth, Some("alice"), &bridge);
    assert!(connected(&alice, Duration::from_secs(5)));
    assert_eq!(ask_param(&alice, "flexjoint/*/bridge/param", 0.6), Vec::<String>::new());
    let applied = ask_param(&alice, &keys.param(), 0.5);
    assert!(applied.len() == 1 && applied[0].contains("\"status\":1"), "{applied:?}");
    // Forged samples straight to the remote logger, which listens here, from an authenticated
    // peer (mallory again: its dictionary is the robot's); one without credentials is refused.
    let nobody = zenoh_peer(&auth, None, &logger_listen);
    assert!(!connected(&nobody, Duration::from_secs(2)), "a peer without credentials got a session with the logger");
    drop(nobody);
    let stray = zenoh_peer(&auth, Some("mallory"), &logger_listen);
    assert!(connected(&stray, Duration::from_secs(5)));
    forge(&stray, &inst);

    let report = launch_report(stack, 90);
    let (status, stdout, stderr) = remote.wait(Duration::from_secs(30));
    assert!(status.success(), "remote logger: {status}\n{stdout}\n{stderr}");
    assert!(stdout.contains("ended by run ended"), "the forged end of run did not end it: {stdout}");
    assert!(stderr.contains("not from the run's bridge") && stderr.contains("refused"), "{stderr}");
    let receipt: Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{out}/logger_report.json")).unwrap()).unwrap();
    // The stray's 100 samples and its end of run, counted (and mallory's too, if Zenoh's gossip
    // connected her session to the logger's endpoint as well): none of them in the file.
    assert!(receipt["remote"]["foreign"].as_u64() >= Some(101), "{receipt:#}");
    compare(&inst.path("run/flexjoint.mcap"), &format!("{out}/flexjoint.mcap"), &[]);
    assert_eq!(report["bridge"]["param_requests"].as_u64(), Some(1), "only alice's: {:#}", report["bridge"]);
    let _ = std::fs::remove_dir_all(&out);
}

/// Issue #25: a remote logger with the wrong credentials (or none) records nothing and says why;
/// with the right ones it records (every other test of this file).
#[test]
fn a_remote_logger_with_wrong_or_no_credentials_records_nothing_and_says_why() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("zcreds");
    let auth = Auth::of(&inst);
    let port = free_port();
    let stack = launch(&inst, port, "15", &[]);
    let none = format!("{}/none.toml", auth.dir);
    std::fs::write(&none, "").unwrap();
    for (who, cfg) in [("a wrong password", auth.user("wrong")), ("no credentials", none)] {
        let out = remote_dir(&inst);
        let w = remote_logger(&inst, port, &out, &["--config", &cfg, "--connect-timeout", "4"]);
        let (status, stdout, stderr) = w.wait(Duration::from_secs(30));
        assert_eq!(status.code(), Some(1), "{who}: {stdout}\n{stderr}");
        assert!(stderr.contains("refused this logger's credentials"), "{who}: {stderr}");
        assert!(!std::path::Path::new(&format!("{out}/flexjoint.mcap")).exists(), "{who}: recorded something");
        let _ = std::fs::remove_dir_all(&out);
    }
    let report = launch_report(stack, 60);
    assert_eq!(report["bridge"]["remote_joined"].as_u64(), Some(0), "{:#}", report["bridge"]);
}

/// Remote tuning needs authentication, and secrets must be safe: refused before anything starts,
/// naming the key.
#[test]
fn remote_tuning_without_authentication_and_unsafe_secrets_are_refused_naming_the_key() {
    use std::os::unix::fs::PermissionsExt;
    let inst = TestInstance::new("zsecret");
    let auth = Auth::of(&inst);
    let open_pw = format!("{}/open.pw", auth.dir);
    std::fs::write(&open_pw, "x\n").unwrap();
    std::fs::set_permissions(&open_pw, std::fs::Permissions::from_mode(0o644)).unwrap();
    let cfg = |name: &str, text: &str| {
        let f = format!("{}/{name}.toml", auth.dir);
        std::fs::write(&f, text).unwrap();
        f
    };
    let open = cfg("open", "[zenoh]\nuser = \"alice\"\npassword_file = \"open.pw\"\n");
    let tuners_only = cfg("tuners", "[zenoh]\ntuning_users = [\"alice\"]\n");
    let half = cfg("half", "[zenoh]\nuser = \"alice\"\n");
    let robot = auth.robot(None, "");
    for (args, says) in [
        (vec!["launch", "--zenoh-listen", "tcp/127.0.0.1:1", "--remote-tuning"], "needs Zenoh authentication"),
        (vec!["bridge", "--zenoh-listen", "tcp/127.0.0.1:1", "--remote-tuning"], "needs Zenoh authentication"),
        (vec!["launch", "--remote-tuning", "--config", &robot], "needs a bridge"),
        (vec!["logger", "--zenoh-connect", "tcp/127.0.0.1:1", "--config", &open], "chmod 600"),
        (vec!["config", "check", &tuners_only], "zenoh.tuning_users"),
        (vec!["config", "check", &half], "zenoh.password_file"),
    ] {
        let o = flexjoint(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
