//! The live view end to end: `flexjoint launch --live` in real time, watched and tuned by
//! Foxglove's own WebSocket protocol client (npm `@foxglove/ws-protocol` over `ws`, decoding with
//! Foxglove's `@foxglove/rosmsg` + `@foxglove/rosmsg2-serialization` from the advertised schema
//! alone: tests/live_client.mjs), checked against the run's MCAP read by the official Python
//! reader. Real-time runs are serialised (a lock) so they do not measure each other.

mod support;
use flexjoint_common::config::Config;
use serde_json::Value;
use std::process::Command;
use std::sync::Mutex;
use std::time::Duration;
use support::*;

static REALTIME: Mutex<()> = Mutex::new(());

/// ws-protocol's `StatusLevel.ERROR`.
const STATUS_ERROR: u64 = 2;

fn client(mode: &str, url: &str, extra: &[&str]) -> Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/live_client.mjs");
    let o = Command::new(live_node()).arg(script).arg(mode).arg(url).args(extra).output().expect("run node");
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "live_client.mjs {mode} failed:\n{text}\n{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("live_client.mjs printed no JSON ({e}):\n{text}"))
}

fn launch_live(inst: &TestInstance, port: u16, duration: &str, extra: &[&str]) -> Proc {
    let live = format!("127.0.0.1:{port}");
    let out = inst.path("run");
    let args = ["launch", "--instance", &inst.name, "--out", &out, "--duration", duration, "--json", "--live", &live];
    Proc::spawn("launch", &[&args[..], extra].concat())
}

fn launch_report(launch: Proc) -> Value {
    let o = launch.wait(Duration::from_secs(60));
    let report: Value = serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!("launch --json is not JSON ({e}):\n{}", String::from_utf8_lossy(&o.stderr));
    });
    assert!(ran_to_end(&o.status, &o.stderr), "{report:#}\n{}", String::from_utf8_lossy(&o.stderr));
    report
}

/// What the official Python reader reads from the file: per channel, its message and schema
/// encodings, schema name and data (base64); per topic of `topics`, every message in order as
/// `{"sequence", "log_time", "hex"}` (log time as a string: a u64 of nanoseconds).
fn mcap_read(path: &str, topics: &[&str]) -> Value {
    let script = r#"
import base64, json, sys
from mcap.reader import make_reader
topics = sys.argv[2].split(",")
out = {"channels": {}, "messages": {t: [] for t in topics}}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    s = r.get_summary()
    for c in s.channels.values():
        sc = s.schemas[c.schema_id]
        out["channels"][c.topic] = {"encoding": c.message_encoding, "schema_name": sc.name,
                                    "schema_encoding": sc.encoding, "schema_b64": base64.b64encode(sc.data).decode()}
    for schema, channel, m in r.iter_messages(topics=topics):
        out["messages"][channel.topic].append({"sequence": m.sequence, "log_time": str(m.log_time), "hex": m.data.hex()})
print(json.dumps(out))
"#;
    let o = Command::new(mcap_python()).args(["-c", script, path, &topics.join(",")]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn number(p: &Value) -> Option<f64> {
    p.as_array()?.first()?["value"].as_f64()
}

#[test]
fn a_foxglove_client_watches_every_topic_tunes_kp_and_the_mcap_records_the_change() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("live");
    let port = free_port();
    let launch = launch_live(&inst, port, "6", &["--live-tuning"]);
    let seen = client("tune", &format!("ws://127.0.0.1:{port}"), &[]);
    let report = launch_report(launch);
    assert_eq!(seen["errors"].as_array().unwrap().len(), 0, "{:#}", seen["errors"]);

    // The SDK's server, speaking the protocol with parameters.
    assert_eq!(seen["subprotocol"], "foxglove.sdk.v1");
    let caps: Vec<&str> = seen["capabilities"].as_array().unwrap().iter().filter_map(|c| c.as_str()).collect();
    assert!(caps.contains(&"parameters") && caps.contains(&"parametersSubscribe"), "{caps:?}");

    // Every channel of the file is served with its schema and encodings.
    let out = inst.path("run");
    let mcap = format!("{out}/flexjoint.mcap");
    let raw = seen["state"]["raw"].as_array().unwrap();
    let file = mcap_read(&mcap, &["/controller/state"]);
    let served = seen["channels"].as_object().unwrap();
    let channels = file["channels"].as_object().unwrap();
    assert_eq!(served.len(), channels.len(), "served {served:#?}\nfile {channels:#?}");
    for (topic, c) in channels {
        let s = &served[topic];
        assert_eq!(s["schemaName"], c["schema_name"], "{topic}");
        assert_eq!(s["schemaEncoding"], c["schema_encoding"], "{topic}");
        assert_eq!(s["encoding"], c["encoding"], "{topic}");
    }
    assert_eq!(served["/log"]["schemaName"], "foxglove.Log");
    assert_eq!(served["/log"]["encoding"], "protobuf");
    // The same bytes, logged at the same time, as the file.
    assert!(raw.len() >= 3, "{raw:?}");
    let by_seq: std::collections::HashMap<u64, &Value> = file["messages"]["/controller/state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["sequence"].as_u64().unwrap(), m))
        .collect();
    for r in raw {
        let m = by_seq[&r["seq"].as_u64().unwrap()];
        assert_eq!(r["hex"], m["hex"], "seq {}: the live bytes differ from the file's", r["seq"]);
        assert_eq!(r["log_time"], m["log_time"], "seq {}: log time", r["seq"]);
    }

    // /controller/state at the control rate, decoded with the advertised schema.
    let period_s = Config::default().timing.period_s;
    let rows = seen["state"]["rows"].as_array().unwrap();
    let stamp = |r: &Value| r[6].as_str().unwrap().parse::<u64>().unwrap();
    let span_s = (stamp(rows.last().unwrap()) - stamp(&rows[0])) as f64 / 1e9;
    let rate_hz = (rows.len() - 1) as f64 / span_s;
    let wall_rate_hz = rows.len() as f64 / (seen["state"]["wall_span_ms"].as_f64().unwrap() / 1e3);
    // The typical interval between states is the period (the median: a hypervisor stall of tens of
    // ms, which this VM has, skips periods but does not change it; in CI one took 5 % of a 2.8 s
    // window). The mean rate only has to be near it.
    let mut intervals: Vec<u64> = rows.windows(2).map(|w| stamp(&w[1]).saturating_sub(stamp(&w[0]))).collect();
    intervals.sort_unstable();
    let median_s = intervals[intervals.len() / 2] as f64 / 1e9;
    assert!((median_s / period_s - 1.0).abs() < 0.05, "median interval {median_s} s between states");
    assert!((rate_hz * period_s - 1.0).abs() < 0.15, "{rate_hz} Hz by header stamp over {span_s} s");
    assert!((wall_rate_hz * period_s - 1.0).abs() < 0.15, "{wall_rate_hz} Hz received");
    let gaps = seen["state"]["gaps"].as_u64().unwrap();
    assert!(gaps * 100 <= rows.len() as u64, "{gaps} of {} samples missed by the client", rows.len());

    // Read kp, set it, read it back; refusals name the key and change nothing.
    let d = Config::default().controller;
    assert_eq!(number(&seen["kp_before"]), Some(d.kp));
    let all: Vec<&str> = seen["all"].as_array().unwrap().iter().map(|p| p["name"].as_str().unwrap()).collect();
    for key in flexjoint_common::params::tunables(&Config::default()).iter().map(|k| k.to_string()) {
        assert!(all.contains(&key.as_str()), "{key} not served: {all:?}");
    }
    // Lowered: it raises the delay margin, so the stability rule passes it on any host.
    let new_kp = 0.5;
    assert_eq!(number(&seen["set_kp"]), Some(new_kp), "the set answers with the value in force");
    assert_eq!(number(&seen["kp_after"]), Some(new_kp));
    for r in seen["refusals"].as_array().unwrap() {
        let key = r["sent"]["name"].as_str().unwrap();
        let errors: Vec<&str> = r["status"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| s["level"].as_u64() == Some(STATUS_ERROR))
            .filter_map(|s| s["message"].as_str())
            .collect();
        assert!(errors.iter().any(|m| m.contains(key)), "{r:#}: no error status naming {key}");
        let answer = r["answer"].as_array().unwrap_or_else(|| panic!("{r:#}: no answer"));
        match key {
            "controller.kp" => assert_eq!(number(&r["answer"]), Some(new_kp), "{r:#}"),
            "controller.kd_s" => assert_eq!(number(&r["answer"]), Some(d.kd_s), "{r:#}"),
            "controller.q_filter_time_constant_s" => {
                assert_eq!(number(&r["answer"]), Some(d.q_filter_time_constant_s), "{r:#}")
            }
            "controller.mode" => assert_eq!(answer[0]["value"], d.mode.as_str(), "{r:#}"),
            _ => assert!(answer.is_empty(), "an unknown key has no value: {r:#}"),
        }
    }
    let null = seen["null_refusal"].as_array().unwrap();
    assert!(null.iter().any(|s| s["level"].as_u64() == Some(STATUS_ERROR)), "a null value: {null:?}");
    assert_eq!(number(&seen["kp_end"]), Some(new_kp), "the refusals left kp alone");

    // The change as the controller published it, and the subscription's update.
    let params = seen["parameters"].as_array().unwrap();
    let first_new = params.iter().find(|p| p["kp"].as_f64() == Some(new_kp)).expect("a state with the new kp");
    let applied = first_new["applied_cycle"].as_u64().unwrap();
    let said = format!("parameter controller.kp: {} -> {} from cycle {applied}", d.kp, new_kp);
    assert!(seen["status"].as_array().unwrap().iter().any(|s| s["message"] == said.as_str()), "{:#}", seen["status"]);
    let update = seen["parameterValues"].as_array().unwrap().iter().any(|ev| {
        ev.get("id").is_none_or(Value::is_null)
            && ev["parameters"].as_array().unwrap().iter().any(|p| p["name"] == "controller.kp" && p["value"] == new_kp)
    });
    assert!(update, "no update for the subscribed controller.kp: {:#}", seen["parameterValues"]);

    // The output follows the gain from exactly that cycle: u = kp e + kd (tau_d' - tau'), in the
    // samples the client received live.
    let (mut before, mut after, mut telling) = (0, 0, 0);
    for r in rows {
        let (seq, u, e, rd, rt) = (
            r[0].as_u64().unwrap(),
            r[1].as_f64().unwrap(),
            r[2].as_f64().unwrap(),
            r[3].as_f64().unwrap(),
            r[4].as_f64().unwrap(),
        );
        if e == 0.0 && u == 0.0 {
            continue; // a stale or shutdown cycle: no control law ran
        }
        let kp = if seq < applied { d.kp } else { new_kp };
        let expected = kp * e + d.kd_s * (rd - rt);
        assert!((u - expected).abs() < 1e-9, "seq {seq}: u {u} vs kp {kp}: {expected}");
        if seq < applied {
            before += 1;
        } else {
            after += 1;
            // A sample the old gain would not explain.
            telling += usize::from(((new_kp - d.kp) * e).abs() > 1e-6);
        }
    }
    assert!(before > 0 && after > 500 && telling > 100, "{before} before, {after} after, {telling} telling");

    // The file has the change: /controller/parameters and the /log line (foxglove.Log, protobuf,
    // decoded by the official reader), and the controller's refusal of an out-of-range kp.
    let c =
        mcap_check(&mcap, &["--series", "/controller/parameters.kp,/controller/parameters.applied_cycle,/log.message"]);
    let kp: Vec<f64> =
        c["series"]["/controller/parameters.kp"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let first_3 = kp.iter().position(|&k| k == new_kp).expect("the new kp recorded");
    assert!(kp[..first_3].iter().all(|&k| k == d.kp) && kp[first_3..].iter().all(|&k| k == new_kp), "{kp:?}");
    assert_eq!(c["series"]["/controller/parameters.applied_cycle"][first_3].as_u64(), Some(applied));
    let log: Vec<&str> = c["series"]["/log.message"].as_array().unwrap().iter().filter_map(|v| v.as_str()).collect();
    assert!(log.contains(&said.as_str()), "{log:?}");
    assert!(log.iter().any(|l| l.starts_with("parameter change refused: ") && l.contains("controller.kp")), "{log:?}");
    assert!(log.iter().any(|l| l.starts_with("live view on ws://127.0.0.1:")), "{log:?}");

    // The logger's report counts the live view; nothing was lost from the file.
    let live = &report["logged"]["live"];
    assert!(live["connections"].as_u64().unwrap() >= 1, "{live:#}");
    assert!(live["sent"].as_u64().unwrap() >= rows.len() as u64, "{live:#}");
    assert_eq!(live["tuning"]["applied"].as_u64(), Some(1), "{live:#}");
    assert_mcap_holds_every_published_sample(&out);
    inst.assert_clean_after_run();
}

/// Issue #28: the arm's 3D view live. A Foxglove client on `--live` of the Panda preset in real
/// time gets `/tf` (foxglove.FrameTransforms) and `/arm/scene` (foxglove.SceneUpdate) with the
/// file's schemas, and every message it gets is the file's, byte for byte at the same log time;
/// the file's are decoded by the official reader's protobuf decoder (tests/scene_check.py), so
/// what the live panel draws is what that decoder read: the links under the URDF's root.
#[test]
fn a_foxglove_client_sees_the_arm_move_in_3d_live_with_the_files_bytes() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("live_arm");
    let port = free_port();
    let preset = concat!(env!("CARGO_MANIFEST_DIR"), "/config/panda.toml");
    let launch = launch_live(&inst, port, "3", &["--config", preset]);
    let seen = client("watch", &format!("ws://127.0.0.1:{port}"), &["/tf,/arm/scene"]);
    let report = launch_report(launch);
    assert_eq!(seen["errors"].as_array().unwrap().len(), 0, "{:#}", seen["errors"]);
    let mcap = format!("{}/flexjoint.mcap", inst.path("run"));
    let file = mcap_read(&mcap, &["/tf", "/arm/scene"]);
    for (topic, schema) in [("/tf", "foxglove.FrameTransforms"), ("/arm/scene", "foxglove.SceneUpdate")] {
        let live = &seen["watched"][topic];
        assert_eq!(
            (live["schemaName"].as_str(), live["encoding"].as_str()),
            (Some(schema), Some("protobuf")),
            "{topic}"
        );
        assert_eq!(live["schemaEncoding"], "protobuf", "{topic}");
        assert_eq!(
            live["schema"], file["channels"][topic]["schema_b64"],
            "{topic}: the served schema is not the file's"
        );
        let in_file: std::collections::HashMap<&str, &str> = file["messages"][topic]
            .as_array()
            .unwrap()
            .iter()
            .map(|m| (m["log_time"].as_str().unwrap(), m["hex"].as_str().unwrap()))
            .collect();
        let got = live["messages"].as_array().unwrap();
        // 3 s at 50 Hz (fewer if the host stalled the plant); the client subscribes once it has
        // connected, a few tenths of a second in, and the live view may drop what a slow client
        // does not take (counted): what it does get must be the file's.
        assert!(in_file.len() >= 100, "{topic}: {} in the file", in_file.len());
        assert!(got.len() >= 50, "{topic}: {} live of the file's {}", got.len(), in_file.len());
        for m in got {
            let (t, hex) = (m[0].as_str().unwrap(), m[1].as_str().unwrap());
            assert_eq!(in_file.get(t), Some(&hex), "{topic} at {t}: the live message is not the file's");
        }
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/scene_check.py");
    let o = Command::new(mcap_python()).arg(script).arg(&mcap).output().unwrap();
    assert!(o.status.success(), "scene_check.py: {}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["tf"]["roots"], serde_json::json!(["panda_link0"]), "{v:#}");
    assert_eq!(v["tf"]["unresolved"], 0, "{v:#}");
    assert!(report["logged"]["live"]["sent"].as_u64().unwrap() > 0, "{report:#}");
    inst.assert_clean_after_run();
}

#[test]
fn a_client_that_stalls_then_vanishes_costs_the_record_nothing() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lstall");
    let port = free_port();
    let launch = launch_live(&inst, port, "5", &[]);
    let seen = client("stall", &format!("ws://127.0.0.1:{port}"), &["3"]);
    assert_eq!(seen["stalled_s"], 3);
    let report = launch_report(launch);
    assert_eq!(report["ok"], true, "{report:#}");
    // Every published sample is in the file, none lost.
    assert_mcap_holds_every_published_sample(&inst.path("run"));
    for (topic, t) in report["logged"]["topics"].as_object().unwrap() {
        assert_eq!(t["lost"].as_u64(), Some(0), "{topic}: {t:#}");
    }
    assert!(report["logged"]["live"]["connections"].as_u64().unwrap() >= 1, "{:#}", report["logged"]);
    inst.assert_clean_after_run();
}

#[test]
fn a_live_address_in_use_fails_the_launch_naming_it() {
    let inst = TestInstance::new("lbusy");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let out = inst.path("run");
    let live = format!("127.0.0.1:{port}");
    let o = flexjoint(&["launch", "--instance", &inst.name, "--out", &out, "--duration", "1", "--live", &live]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("FAILED: process: logger"), "the failure names the logger: {err}");
    let log = std::fs::read_to_string(format!("{out}/logger.log")).unwrap();
    assert!(log.contains(&format!("cannot serve on {live}")), "{log}");
    // A bad address is a usage error (exit 2), nothing started.
    let o = flexjoint(&["launch", "--instance", &inst.name, "--live", "127.0.0.1:99999"]);
    assert_eq!(o.status.code(), Some(2), "{}", String::from_utf8_lossy(&o.stderr));
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
}

#[test]
fn the_layout_shows_the_parameters_in_a_live_connection() {
    // Foxglove's Parameters panel lists and edits the parameters of the connected data source.
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/foxglove/flexjoint.json")).unwrap();
    let layout: Value = serde_json::from_str(&text).unwrap();
    let ids: Vec<&String> =
        layout["configById"].as_object().unwrap().keys().filter(|k| k.starts_with("Parameters!")).collect();
    assert_eq!(ids.len(), 1, "{ids:?}");
    fn placed(node: &Value, id: &str) -> bool {
        node.as_str() == Some(id) || ["first", "second"].iter().any(|k| node.get(*k).is_some_and(|n| placed(n, id)))
    }
    assert!(placed(&layout["layout"], ids[0]), "{} is not in the layout tree", ids[0]);
}

/// Issue #25 item 5: any local user could tune root's controller through the live view (a
/// WebSocket on 127.0.0.1; the protocol carries no identity), while the same user's `param set`
/// was refused. Live tuning is off unless launch (or the logger) is given `--live-tuning`: every
/// change is refused saying so, and nothing reaches the controller.
#[test]
fn without_live_tuning_the_live_view_refuses_every_change_saying_why() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lnotune");
    let port = free_port();
    let launch = launch_live(&inst, port, "4", &[]);
    let seen = client("tune", &format!("ws://127.0.0.1:{port}"), &[]);
    let report = launch_report(launch);
    let d = Config::default().controller;
    assert_eq!(number(&seen["set_kp"]), Some(d.kp), "answered with the value in force: {:#}", seen["set_kp"]);
    assert_eq!(number(&seen["kp_end"]), Some(d.kp));
    let said_off = seen["status"].as_array().unwrap().iter().any(|s| {
        s["message"].as_str().is_some_and(|m| m.contains("live tuning is off") && m.contains("--live-tuning"))
    });
    assert!(said_off, "{:#}", seen["status"]);
    assert_eq!(report["logged"]["live"]["tuning"]["applied"].as_u64(), Some(0), "{:#}", report["logged"]["live"]);
    // Nothing reached the controller: no change in the record.
    let c = mcap_check(&inst.path("run/flexjoint.mcap"), &["--series", "/controller/parameters.kp"]);
    let kp = c["series"]["/controller/parameters.kp"].as_array().unwrap();
    assert!(kp.iter().all(|k| k.as_f64() == Some(d.kp)), "{kp:?}");
    inst.assert_clean_after_run();
}

/// Issue #25 item 5: with tuning on, the live view takes a change only from the stack's own user.
/// The protocol carries no identity, so the rule is the kernel's socket table: while a client of
/// another local user (uid 65534, a WebSocket handshake done by Python under `setpriv`) is
/// connected, every change is refused naming that uid; once it is gone, the same change by the
/// stack's user is applied. As root only (a second user is needed).
#[test]
fn with_live_tuning_another_local_users_client_blocks_every_change_naming_that_user() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("skipped: a second local user needs root");
        return;
    }
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lforeign");
    let port = free_port();
    let launch = launch_live(&inst, port, "12", &["--live-tuning"]);
    let url = format!("ws://127.0.0.1:{port}");
    wait_listening(port);
    let handshake = format!(
        "import socket, sys, time\n\
         s = socket.create_connection(('127.0.0.1', {port}))\n\
         s.sendall(b'GET / HTTP/1.1\\r\\nHost: 127.0.0.1\\r\\nUpgrade: websocket\\r\\nConnection: Upgrade\\r\\n'\n\
                   b'Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\\r\\nSec-WebSocket-Version: 13\\r\\n'\n\
                   b'Sec-WebSocket-Protocol: foxglove.sdk.v1\\r\\n\\r\\n')\n\
         print(s.recv(12).decode(), flush=True)\n\
         time.sleep(60)\n"
    );
    let mut other = Command::new("setpriv")
        // The system's Python (a per-user one, e.g. pyenv's under /root, is not the other user's).
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "/usr/bin/python3", "-c", &handshake])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = [0u8; 12];
    std::io::Read::read_exact(other.stdout.as_mut().unwrap(), &mut first).unwrap();
    assert_eq!(&first, b"HTTP/1.1 101", "the other user's client is connected");
    let seen = client("tune", &url, &[]);
    let d = Config::default().controller;
    assert_eq!(number(&seen["set_kp"]), Some(d.kp), "refused: {:#}", seen["status"]);
    let named = seen["status"].as_array().unwrap().iter().any(|s| {
        s["message"]
            .as_str()
            .is_some_and(|m| m.contains("another local user (uid 65534)") && m.contains("nothing changed"))
    });
    assert!(named, "{:#}", seen["status"]);
    other.kill().unwrap();
    other.wait().unwrap();
    let seen = client("tune", &url, &[]);
    assert_eq!(number(&seen["set_kp"]), Some(0.5), "applied once the other user is gone: {:#}", seen["status"]);
    let report = launch_report(launch);
    assert!(report["logged"]["live"]["tuning"]["applied"].as_u64() >= Some(1), "{:#}", report["logged"]["live"]);
    inst.assert_clean_after_run();
}

/// Wait (at most 30 s) until the live view listens on 127.0.0.1:`port`.
fn wait_listening(port: u16) {
    let t = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(t.elapsed() < Duration::from_secs(30), "the live view never listened");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The pid of the logger process of instance `name` (launch's child).
fn logger_pid(name: &str) -> u32 {
    let t = std::time::Instant::now();
    loop {
        for e in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
            let Ok(cmd) = std::fs::read(format!("/proc/{pid}/cmdline")) else { continue };
            let args: Vec<&[u8]> = cmd.split(|b| *b == 0).collect();
            let has = |s: &str| args.contains(&s.as_bytes());
            if args.get(1) == Some(&&b"logger"[..]) && has(name) {
                return pid;
            }
        }
        assert!(t.elapsed() < Duration::from_secs(20), "no logger of instance {name}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Issue #25 item 10 (the part built): a local process can open any number of live-view
/// connections. The SDK accepts every one and offers no way to refuse one, so the live view shuts
/// down (never closes: the descriptors are the SDK's) the newest beyond its limit of 16 within
/// milliseconds. A local process opens 1000 WebSocket connections and holds them: the server ends
/// all but the limit, counts them, and the run and its record are unharmed. The logger's resident
/// memory is printed, not bounded: the SDK's per-connection memory is taken at the handshake,
/// before the limit can act, and returns to its allocator only (issue #25 notes).
#[test]
fn a_thousand_live_connections_are_cut_to_the_limit_and_the_run_is_unharmed() {
    let _rt = REALTIME.lock().unwrap_or_else(|e| e.into_inner());
    let inst = TestInstance::new("lflood");
    let port = free_port();
    let launch = launch_live(&inst, port, "10", &[]);
    wait_listening(port);
    let pid = logger_pid(&inst.name);
    let flood = r#"
import json, resource, socket, sys, time
port, pid, n = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, n + 256), hard))
def rss():
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
req = (b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
       b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n"
       b"Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
before, peak, socks, upgraded = rss(), 0, [], 0
for i in range(n):
    s = socket.create_connection(("127.0.0.1", port))
    s.sendall(req)
    socks.append(s)
    time.sleep(0.002)  # paced: what holding 1000 costs, not a burst's transient high-water mark
    if i % 50 == 0:
        peak = max(peak, rss())
for s in socks:
    s.settimeout(5)
    try:
        if s.recv(12).startswith(b"HTTP/1.1 101"):
            upgraded += 1
    except OSError:
        pass
end = time.time() + 2
while time.time() < end:
    peak = max(peak, rss())
    time.sleep(0.1)
# Ended by the server: reading gives EOF (after whatever the server had sent).
ended = 0
for s in socks:
    s.settimeout(0.1)  # the ended ones have their EOF long since; the kept ones wait this out
    try:
        while True:
            b = s.recv(65536)
            if not b:
                ended += 1
                break
    except OSError:
        pass
# Gone: what the logger holds once the flood is over (its freed buffers handed back).
for s in socks:
    s.close()
time.sleep(1.5)
after = rss()
print(json.dumps({"before_kb": before, "peak_kb": peak, "after_kb": after, "upgraded": upgraded, "ended": ended}))
"#;
    let o =
        Command::new(mcap_python()).args(["-c", flood, &port.to_string(), &pid.to_string(), "1000"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let seen: Value = serde_json::from_slice(&o.stdout).unwrap();
    eprintln!("1000 live connections: {seen}");
    let kept = 1000 - seen["ended"].as_u64().unwrap();
    assert!(kept <= 16, "the live view kept {kept} of 1000 connections: {seen}");
    let report = launch_report(launch);
    let live = &report["logged"]["live"];
    eprintln!("live view: {live}");
    let mb = |k: &str| seen[k].as_f64().unwrap() / 1024.0;
    let (peak_mb, kept_mb) = (mb("peak_kb") - mb("before_kb"), mb("after_kb") - mb("before_kb"));
    eprintln!("the logger's resident memory: +{peak_mb:.1} MB at the flood's height, +{kept_mb:.1} MB after it");
    // Each connection costs the SDK ~150 KB until it is cut. When the gate read the kernel's
    // socket table (20 ms a scan, over 1 s under the flood) it fell behind: +150 MB at the
    // height, and glibc kept the freed buffers: +150 MB after (release), +22 MB (this profile).
    // Now the cut keeps up and the gate trims: a few MB at the height, the heap's live pages after.
    assert!(peak_mb < 32.0, "the logger grew +{peak_mb:.1} MB under the flood: {seen}");
    assert!(kept_mb < 8.0, "the logger kept +{kept_mb:.1} MB after the flood ended: {seen}");
    assert!(live["closed_over_limit"].as_u64() >= Some(984), "{live:#}");
    assert_eq!(live["max_clients"].as_u64(), Some(16), "{live:#}");
    assert_mcap_holds_every_published_sample(&inst.path("run"));
    inst.assert_clean_after_run();
}
