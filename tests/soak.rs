//! Soak: a 10-minute real-time run. Opt-in (it takes 10 minutes):
//! `cargo test --release --test soak -- --ignored --nocapture`. Result recorded in docs/FAULTS.md.

mod support;
use std::time::{Duration, Instant};
use support::*;

fn rss_kb(pid: i32) -> u64 {
    proc_status_field(&format!("/proc/{pid}/status"), "VmRSS").trim_end_matches("kB").trim().parse().unwrap_or(0)
}

fn pid_of(instance: &str, role: &str) -> i32 {
    processes_of(instance)
        .into_iter()
        .find(|l| l.contains(&format!("flexjoint {role} ")))
        .and_then(|l| l.split(':').next().and_then(|p| p.parse().ok()))
        .unwrap_or_else(|| panic!("no {role}"))
}

#[test]
#[ignore = "10 minutes of real time; run on demand"]
fn ten_minutes_keep_every_sample_and_flat_memory() {
    let minutes: f64 = std::env::var("FLEXJOINT_SOAK_MINUTES").ok().and_then(|m| m.parse().ok()).unwrap_or(10.0);
    let inst = TestInstance::new("soak");
    let out = inst.path("run");
    // A small link damping: with bl = 0 the PD+DOB pendulum mode grows (docs/PHYSICS.md §7).
    let cfg = inst.path("soak.toml");
    std::fs::write(&cfg, "[joint]\nlink_damping_nms_per_rad = 0.05\n").unwrap();
    let duration = format!("{}", minutes * 60.0);
    let launch = Watched::spawn(
        "launch",
        &["launch", "--config", &cfg, "--instance", &inst.name, "--out", &out, "--duration", &duration],
    );
    let t = Instant::now();
    while processes_of(&inst.name).len() < 4 {
        assert!(t.elapsed() < Duration::from_secs(30));
        std::thread::sleep(Duration::from_millis(50));
    }
    let roles = ["controller", "plant-sim", "logger"];
    let pids: Vec<i32> = roles.iter().map(|r| pid_of(&inst.name, r)).collect();
    std::thread::sleep(Duration::from_secs_f64(minutes * 60.0 * 0.1));
    let early: Vec<u64> = pids.iter().map(|&p| rss_kb(p)).collect();
    std::thread::sleep(Duration::from_secs_f64(minutes * 60.0 * 0.8));
    let late: Vec<u64> = pids.iter().map(|&p| rss_kb(p)).collect();
    let (status, stdout, stderr) = launch.wait(Duration::from_secs_f64(minutes * 60.0 + 120.0));
    println!("{stdout}");
    assert!(ran_to_end(&status, stderr.as_bytes()), "{stderr}");
    for (i, role) in roles.iter().enumerate() {
        println!("soak: {role} VmRSS {} kB at 10 % -> {} kB at 90 %", early[i], late[i]);
        // The controller and the plant allocate nothing after start; the logger keeps its chunk index.
        let allowed = if *role == "logger" { 16 * 1024 } else { 256 };
        assert!(late[i] <= early[i] + allowed, "{role} grew from {} kB to {} kB", early[i], late[i]);
    }
    let (_, samples) = assert_mcap_holds_every_published_sample(&out);
    println!("soak: {samples} sensor samples logged, none lost");
    inst.assert_clean_after_run();
}
