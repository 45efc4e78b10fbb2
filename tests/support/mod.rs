//! Helpers for end-to-end tests that start the real `flexjoint` processes.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// A unique instance name per test (pid + counter), so parallel tests never share iceoryx2
/// resources; its iceoryx2 directory is removed when the guard drops.
pub struct TestInstance {
    pub name: String,
    pub dir: PathBuf,
}

impl TestInstance {
    pub fn new(tag: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let name = format!("t{}_{}_{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed), tag);
        let name: String = name.chars().take(32).collect();
        let dir = std::env::temp_dir().join(format!("flexjoint-test-{name}"));
        std::fs::create_dir_all(&dir).unwrap();
        Self { name, dir }
    }
    pub fn path(&self, file: &str) -> String {
        self.dir.join(file).display().to_string()
    }
}

impl TestInstance {
    /// Nothing of this instance is left in /dev/shm or under its iceoryx2 root once its processes
    /// have ended and the leftovers are removed.
    pub fn assert_clean_after_run(&self) {
        let inst = flexjoint_ipc::services::Instance::new(&self.name).unwrap();
        assert!(inst.remove_leftovers().unwrap(), "a node of {} is still alive", self.name);
        assert!(inst.shm_files().is_empty(), "left in /dev/shm: {:?}", inst.shm_files());
        assert!(!inst.root_path().exists());
        let lock = flexjoint_ipc::runtime_dir::lock_path(&self.name).unwrap();
        assert!(!lock.exists(), "the launch lock {} is left", lock.display());
    }
}

impl Drop for TestInstance {
    fn drop(&mut self) {
        if let Ok(inst) = flexjoint_ipc::services::Instance::new(&self.name) {
            let _ = inst.remove_leftovers();
        }
        // A launch killed with SIGKILL leaves its (unlocked, harmless) lock file behind.
        if let Ok(base) = flexjoint_ipc::runtime_dir::base_path() {
            let _ = std::fs::remove_file(base.join(format!("{}.lock", self.name)));
        }
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A child process that is killed if the test fails before it ends.
pub struct Proc {
    pub child: Option<Child>,
    pub name: &'static str,
}

impl Proc {
    pub fn spawn(name: &'static str, args: &[&str]) -> Self {
        Self::spawn_program(name, env!("CARGO_BIN_EXE_flexjoint"), args)
    }
    /// Another program (e.g. `unshare`, which then execs flexjoint in the same process).
    pub fn spawn_program(name: &'static str, program: &str, args: &[&str]) -> Self {
        let child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {program}: {e}"));
        Self { child: Some(child), name }
    }
    pub fn pid(&self) -> i32 {
        self.child.as_ref().unwrap().id() as i32
    }
    pub fn signal(&self, sig: i32) {
        unsafe { libc::kill(self.pid(), sig) };
    }
    /// Wait for the exit, at most `timeout`; then kill and fail.
    pub fn wait(mut self, timeout: Duration) -> Output {
        let start = Instant::now();
        let mut child = self.child.take().unwrap();
        loop {
            if child.try_wait().unwrap().is_some() {
                return child.wait_with_output().unwrap();
            }
            if start.elapsed() > timeout {
                let _ = child.kill();
                let out = child.wait_with_output().unwrap();
                panic!(
                    "{} did not exit within {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                    self.name,
                    String::from_utf8_lossy(&out.stdout),
                    String::from_utf8_lossy(&out.stderr)
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

pub fn ok(out: &Output, what: &str) {
    assert!(
        out.status.success(),
        "{what} failed ({:?})\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `launch`'s exit code for a DEGRADED run (docs/LAUNCH.md: OK 0, FAILED 1, usage 2, DEGRADED 3).
pub const DEGRADED: i32 = 3;

/// Whether a `launch` ran to its end with its record whole: OK (0) or DEGRADED (3).
///
/// For the tests whose subject is not the loop's timing. On CI's shared 2-vCPU VM a hypervisor
/// stall of tens of milliseconds, or a loop delay beyond the delay margin in 0.1 % of a short
/// run's cycles, breaks a timing rule (`missed_periods`, `stall`, `loop_delay`, `watchdog`,
/// `stale_sensor`) without being what these tests check; FAILED (a process failed, samples lost,
/// a safety stop) still fails them. The verdict's line is printed so a log says why.
pub fn ran_to_end(status: &std::process::ExitStatus, stderr: &[u8]) -> bool {
    if status.code() == Some(DEGRADED) {
        let err = String::from_utf8_lossy(stderr);
        let line = err.lines().find(|l| l.contains("DEGRADED")).unwrap_or("DEGRADED (no reason on stderr)");
        eprintln!("accepted a DEGRADED run (not this test's subject): {line}");
    }
    matches!(status.code(), Some(0) | Some(DEGRADED))
}

/// [`ok`] for a real-time `launch`: OK or DEGRADED (see [`ran_to_end`]).
pub fn ran(out: &Output, what: &str) {
    assert!(
        ran_to_end(&out.status, &out.stderr),
        "{what} failed ({:?})\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

pub fn flexjoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_flexjoint")).args(args).output().expect("run flexjoint")
}

/// One column of a CSV file, as the exact text written (f64 `{:?}` round-trips).
pub fn csv_column(path: &str, column: &str) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let i = header.iter().position(|h| *h == column).unwrap_or_else(|| panic!("no column {column} in {path}"));
    lines.map(|l| l.split(',').nth(i).unwrap().to_owned()).collect()
}

pub fn read_json(path: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"))).unwrap()
}

/// A spawned process whose stderr is collected line by line in the background, so a test can
/// wait for a line while the process runs.
pub struct Watched {
    pub proc: Proc,
    lines: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Watched {
    pub fn spawn(name: &'static str, args: &[&str]) -> Self {
        Self::watch(Proc::spawn(name, args))
    }
    /// Another program, watched the same way (its stderr collected).
    pub fn spawn_program(program: &'static str, args: &[&str]) -> Self {
        Self::watch(Proc::spawn_program(program, program, args))
    }
    fn watch(mut proc: Proc) -> Self {
        let stderr = proc.child.as_mut().unwrap().stderr.take().unwrap();
        let lines = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let sink = lines.clone();
        let reader = std::thread::spawn(move || {
            use std::io::BufRead;
            for line in std::io::BufReader::new(stderr).lines().map_while(Result::ok) {
                sink.lock().unwrap().push(line);
            }
        });
        Self { proc, lines, reader: Some(reader) }
    }
    /// Wait until a stderr line contains `needle`; returns it.
    pub fn wait_for_line(&self, needle: &str, timeout: Duration) -> String {
        let start = Instant::now();
        loop {
            if let Some(l) = self.lines.lock().unwrap().iter().find(|l| l.contains(needle)) {
                return l.clone();
            }
            assert!(
                start.elapsed() < timeout,
                "{}: no stderr line with {needle:?}: {:?}",
                self.proc.name,
                self.lines.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    /// Wait for the exit; returns (status, stdout, stderr).
    pub fn wait(mut self, timeout: Duration) -> (std::process::ExitStatus, String, String) {
        let proc = std::mem::replace(&mut self.proc, Proc { child: None, name: "" });
        let out = proc.wait(timeout);
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        let err = self.lines.lock().unwrap().join("\n");
        (out.status, String::from_utf8_lossy(&out.stdout).into_owned(), err)
    }
}

/// Python interpreter of the venv that holds the official `mcap` reader (target/py-mcap),
/// created on first use from tests/requirements-mcap.txt (`.ci/run` creates it ahead).
pub fn mcap_python() -> String {
    venv_python("py-mcap", "tests/requirements-mcap.txt", "import mcap, mcap_ros2, mcap_protobuf")
}

/// Python interpreter of the venv that holds the official iceoryx2 bindings the example driver
/// needs (target/py-iox), created on first use from examples/python/requirements.txt, as a
/// driver author would (`.ci/run` creates it ahead).
pub fn iceoryx2_python() -> String {
    venv_python("py-iox", "examples/python/requirements.txt", "import iceoryx2")
}

/// The interpreter of `target/<venv>`, made on first use with `requirements` (relative to the
/// repository) installed, unless `check` already imports there.
fn venv_python(venv: &str, requirements: &str, check: &str) -> String {
    let root = env!("CARGO_MANIFEST_DIR");
    let venv = format!("{root}/target/{venv}");
    let py = format!("{venv}/bin/python");
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = ONCE.lock().unwrap_or_else(|e| e.into_inner());
    let have = Command::new(&py).args(["-c", check]).output().is_ok_and(|o| o.status.success());
    if !have {
        let made = Command::new("python3").args(["-m", "venv", &venv]).status().is_ok_and(|s| s.success())
            && Command::new(&py)
                .args(["-m", "pip", "install", "-q", "-r", &format!("{root}/{requirements}")])
                .status()
                .is_ok_and(|s| s.success());
        assert!(
            made,
            "cannot set up the Python venv {venv}: run `python3 -m venv {venv} && {py} -m pip install -r {requirements}`"
        );
    }
    py
}

/// The `node` that runs Foxglove's own WebSocket protocol client (tests/live_client.mjs), with
/// its npm packages installed on first use into tests/node_modules from tests/package-lock.json
/// (`.ci/run` installs them ahead).
pub fn live_node() -> &'static str {
    let root = env!("CARGO_MANIFEST_DIR");
    static ONCE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = ONCE.lock().unwrap_or_else(|e| e.into_inner());
    let have = |pkg: &str| std::path::Path::new(&format!("{root}/tests/node_modules/{pkg}/package.json")).exists();
    let wanted = ["@foxglove/ws-protocol", "@foxglove/rosmsg", "@foxglove/rosmsg2-serialization", "ws"];
    if !wanted.iter().all(|p| have(p)) {
        let made = Command::new("npm")
            .args(["ci", "--prefix", &format!("{root}/tests"), "--no-audit", "--no-fund", "--loglevel=error"])
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            made,
            "cannot install the Foxglove client for the live tests: run `npm ci --prefix tests` (Node 20 + npm)"
        );
    }
    "node"
}

/// A TCP port on 127.0.0.1 that was free a moment ago (for a server the test starts).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Validate an MCAP file with the official Python reader (tests/mcap_check.py); returns its JSON.
pub fn mcap_check(path: &str, extra: &[&str]) -> serde_json::Value {
    let script = format!("{}/tests/mcap_check.py", env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(mcap_python()).arg(script).arg(path).args(extra).output().expect("run mcap_check.py");
    let text = String::from_utf8_lossy(&out.stdout);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_else(|e| {
        panic!("mcap_check.py output is not JSON ({e}):\n{text}\n{}", String::from_utf8_lossy(&out.stderr))
    });
    assert!(out.status.success(), "mcap_check.py found problems in {path}: {:#}", v["problems"]);
    v
}

/// Processes whose command line mentions this instance (none may be left after a test).
pub fn processes_of(instance: &str) -> Vec<String> {
    let mut found = Vec::new();
    let me = std::process::id().to_string();
    if let Ok(d) = std::fs::read_dir("/proc") {
        for e in d.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if !name.chars().all(|c| c.is_ascii_digit()) || name == me {
                continue;
            }
            if let Ok(cmd) = std::fs::read(format!("/proc/{name}/cmdline")) {
                let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
                if cmd.contains("flexjoint") && cmd.split(' ').any(|w| w == instance) {
                    found.push(format!("{name}: {cmd}"));
                }
            }
        }
    }
    found
}

/// Wait until no process of the instance is left (at most `timeout`).
pub fn assert_no_processes_left(instance: &str, timeout: Duration) {
    let t = Instant::now();
    loop {
        let left = processes_of(instance);
        if left.is_empty() {
            return;
        }
        assert!(t.elapsed() < timeout, "processes left behind: {left:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Every sample the processes of a run say they published is in its MCAP file, in order, without
/// gaps (read by the official Python reader). Returns the reader's JSON and the sample count.
pub fn assert_mcap_holds_every_published_sample(run_dir: &str) -> (serde_json::Value, u64) {
    assert_mcap_holds_every_sample_with(run_dir, &[])
}

/// [`assert_mcap_holds_every_published_sample`] with `extra` arguments for mcap_check.py (e.g.
/// `--series`), whose answers the returned JSON holds too.
pub fn assert_mcap_holds_every_sample_with(run_dir: &str, extra: &[&str]) -> (serde_json::Value, u64) {
    let check = mcap_check(&format!("{run_dir}/flexjoint.mcap"), extra);
    let ch = &check["channels"];
    let plant = read_json(&format!("{run_dir}/plant_report.json"));
    let ctrl = read_json(&format!("{run_dir}/controller_report.json"));
    let samples = plant["samples_published"].as_u64().unwrap() + 1; // + the final SHUTDOWN sample
    let commands = ctrl["commands"].as_u64().unwrap();
    for (topic, expected) in [
        ("/joint/sensor", samples),
        ("/plant/truth", samples),
        ("/motor/command", commands),
        ("/controller/state", commands),
    ] {
        let c = &ch[topic];
        assert_eq!(c["messages"].as_u64(), Some(expected), "{topic}: {c:#}");
        assert_eq!(c["gaps"].as_u64(), Some(0), "{topic}: {c:#}");
        assert_eq!(c["first_seq"].as_u64(), Some(0), "{topic}: {c:#}");
        assert_eq!(c["last_seq"].as_u64(), Some(expected - 1), "{topic}: {c:#}");
    }
    (check, samples)
}

/// A field of a `/proc/.../status` file (`VmRSS`, `VmLck`, `Cpus_allowed_list`), trimmed.
pub fn proc_status_field(path: &str, field: &str) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("{field}:")).map(|v| v.trim().to_owned()))
        .unwrap_or_else(|| panic!("no {field} in {path}"))
}

/// Width and height of a PNG file (from its IHDR), failing the test if it is not a PNG.
#[allow(dead_code)]
pub fn png_size(path: &str) -> (u32, u32) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    assert!(b.len() > 24 && &b[..8] == b"\x89PNG\r\n\x1a\n" && &b[12..16] == b"IHDR", "{path} is not a PNG");
    (u32::from_be_bytes(b[16..20].try_into().unwrap()), u32::from_be_bytes(b[20..24].try_into().unwrap()))
}

/// The unsigned integer that follows the first `prefix` in `text`.
#[allow(dead_code)]
pub fn number_after(text: &str, prefix: &str) -> u64 {
    let at = text.find(prefix).unwrap_or_else(|| panic!("no {prefix:?} in:\n{text}")) + prefix.len();
    text[at..]
        .chars()
        .take_while(char::is_ascii_digit)
        .collect::<String>()
        .parse()
        .unwrap_or_else(|_| panic!("no number after {prefix:?} in:\n{text}"))
}

/// The longest time, in ms, that the plant published no sample or the controller sent no
/// command, from `from_s` after the first sample on (the official reader's stamps).
pub fn longest_stall_ms(run_dir: &str, from_s: f64) -> f64 {
    let check = mcap_check(
        &format!("{run_dir}/flexjoint.mcap"),
        &["--series", "/joint/sensor.stamp_ns,/motor/command.stamp_ns"],
    );
    let stamps = |name: &str| -> Vec<u64> {
        check["series"][name].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect()
    };
    let (sensor, command) = (stamps("/joint/sensor.stamp_ns"), stamps("/motor/command.stamp_ns"));
    let from = sensor[0] + (from_s * 1e9) as u64;
    // The last sensor sample is the SHUTDOWN one, sent when the run ends: not a period.
    [&sensor[..sensor.len() - 1], &command[..]]
        .iter()
        .flat_map(|s| s.windows(2).filter(|w| w[0] >= from).map(|w| w[1].saturating_sub(w[0])))
        .max()
        .unwrap_or(0) as f64
        / 1e6
}

/// The pid of the instance's `role` process, once it runs (at most 20 s).
pub fn wait_for_role(instance: &str, role: &str) -> i32 {
    let t = std::time::Instant::now();
    loop {
        if let Some(line) = processes_of(instance).into_iter().find(|l| l.contains(&format!("flexjoint {role} "))) {
            return line.split(':').next().unwrap().parse().unwrap();
        }
        assert!(t.elapsed() < Duration::from_secs(20), "no {role} process appeared: {:?}", processes_of(instance));
        std::thread::sleep(Duration::from_millis(20));
    }
}
