//! The runtime directory, instance claims and names against a hostile local user or a careless
//! one (issue #17, items 4, 5, 8, 9, 11): the real binary, real iceoryx2.

mod support;
use flexjoint_ipc::runtime_dir;
use flexjoint_ipc::services::{self, Instance};
use std::os::unix::fs::PermissionsExt;
use std::process::{Command, Output};
use std::time::Duration;
use support::*;

fn launch_with_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_flexjoint"));
    c.args(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run flexjoint")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// The reproduction of item 4: a world-writable `/tmp/flexjoint` with a link named after the
/// instance. The stack no longer uses `/tmp/flexjoint`, so the link's target is never emptied.
#[test]
fn a_link_planted_in_the_old_tmp_root_is_never_followed() {
    let inst = TestInstance::new("tmplnk");
    let victim = inst.dir.join("victim");
    std::fs::create_dir_all(&victim).unwrap();
    std::fs::write(victim.join("precious"), "keep me").unwrap();
    // The attacker's world-writable directory (made here only if nobody has one; an existing one
    // is left as it is: another stack of an older version may use it).
    let made = std::fs::create_dir("/tmp/flexjoint").is_ok();
    if made {
        std::fs::set_permissions("/tmp/flexjoint", std::fs::Permissions::from_mode(0o777)).unwrap();
    }
    let link = format!("/tmp/flexjoint/{}", inst.name);
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&victim, &link).unwrap();
    let out = inst.path("run");
    let o = flexjoint(&["launch", "--lockstep", "--duration", "0.2", "--instance", &inst.name, "--out", &out]);
    let _ = std::fs::remove_file(&link);
    if made {
        let _ = std::fs::remove_dir("/tmp/flexjoint");
    }
    ok(&o, "launch");
    assert_eq!(std::fs::read_to_string(victim.join("precious")).unwrap(), "keep me");
    assert_eq!(std::fs::read_dir(&victim).unwrap().count(), 1, "the stack wrote into the link's target");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
    inst.assert_clean_after_run();
}

/// A runtime directory that is a link, writable by others, or someone else's — or that lies under
/// someone else's directory or link (issue #25 item 7) — is refused before anything starts, naming
/// it; nothing is created in or removed from the link's target.
#[test]
fn a_hostile_runtime_directory_is_refused_naming_it() {
    let inst = TestInstance::new("hostile");
    let target = inst.dir.join("target");
    std::fs::create_dir_all(&target).unwrap();
    std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o700)).unwrap();
    std::fs::write(target.join("precious"), "keep me").unwrap();
    let link = inst.dir.join("link");
    std::os::unix::fs::symlink(&target, &link).unwrap();
    let open = inst.dir.join("open");
    std::fs::create_dir_all(&open).unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
    let mut cases = vec![(link.clone(), "symbolic link"), (open.clone(), "others can write it")];
    if is_root() {
        let foreign = inst.dir.join("foreign");
        std::fs::create_dir_all(&foreign).unwrap();
        std::fs::set_permissions(&foreign, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::os::unix::fs::chown(&foreign, Some(65534), Some(65534)).unwrap();
        cases.push((foreign, "belongs to uid 65534"));
        // Issue #25 item 7: a base *under* another user's directory, or through their link to
        // a directory of ours: they could swap either for their own at any time.
        let theirs = inst.dir.join("theirs");
        std::fs::create_dir_all(&theirs).unwrap();
        std::fs::set_permissions(&theirs, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).unwrap();
        cases.push((theirs.join("rt"), "its ancestor"));
        let their_link = inst.dir.join("their_link");
        std::os::unix::fs::symlink(&target, &their_link).unwrap();
        std::os::unix::fs::lchown(&their_link, Some(65534), Some(65534)).unwrap();
        cases.push((their_link.join("rt"), "its symbolic link"));
    }
    let out = inst.path("run");
    for (dir, why) in &cases {
        let d = dir.display().to_string();
        for args in [
            &["launch", "--lockstep", "--duration", "0.2", "--instance", &inst.name, "--out", &out][..],
            &["controller", "--lockstep", "--instance", &inst.name, "--connect-timeout", "1"][..],
        ] {
            let o = launch_with_env(args, &[(runtime_dir::ENV_VAR, &d)]);
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(1), "{args:?} with {d}: {err}");
            assert!(err.contains("refusing the runtime directory") && err.contains(&d), "{d}: {err}");
            assert!(err.contains(why), "{d}: {err}");
        }
        assert_no_processes_left(&inst.name, Duration::from_secs(5));
    }
    let left: Vec<_> = std::fs::read_dir(&target).unwrap().flatten().map(|e| e.file_name()).collect();
    assert_eq!(left, vec![std::ffi::OsString::from("precious")], "something was created in the link's target");
    assert!(!std::path::Path::new(&out).join("flexjoint.mcap").exists());
}

/// Item 8: `fj_x_` was a prefix of `fj_x_y_`, so a run of `x` removed all of `x_y`'s shared memory.
#[test]
fn a_run_of_an_instance_leaves_a_live_instance_whose_name_extends_it_intact() {
    let short = TestInstance::new("pfx");
    let long_name = format!("{}_y", short.name);
    let long = Instance::new(&long_name).unwrap();
    let node = long.create_node("bystander").unwrap();
    let sensor = services::open_sensor(&node).unwrap();
    let publisher = sensor.publisher_builder().create().unwrap();
    let before = {
        let mut f = long.shm_files();
        f.sort();
        f
    };
    assert!(!before.is_empty());
    let out = short.path("run");
    let o = flexjoint(&["launch", "--lockstep", "--duration", "0.2", "--instance", &short.name, "--out", &out]);
    ok(&o, "launch");
    let mut after = long.shm_files();
    after.sort();
    assert_eq!(after, before, "launch of {:?} removed files of the live {long_name:?}", short.name);
    // The bystander's service still works: a second port opens it.
    let subscriber = sensor.subscriber_builder().create().unwrap();
    drop((subscriber, publisher, sensor, node));
    assert!(long.remove_leftovers().unwrap());
    short.assert_clean_after_run();
}

/// Item 9, deterministic half: whoever holds the instance's lock file keeps launch out, and the
/// refusal names the holder. Nothing starts.
#[test]
fn launch_refuses_an_instance_whose_lock_is_held_naming_the_holder() {
    use std::io::Write;
    use std::os::unix::io::AsRawFd;
    let inst = TestInstance::new("held");
    let base = runtime_dir::secure().unwrap();
    let path = base.join(format!("{}.lock", inst.name));
    let mut f = std::fs::OpenOptions::new().create(true).truncate(true).write(true).open(&path).unwrap();
    write!(f, "424242").unwrap();
    // SAFETY: flock on a descriptor we own.
    assert_eq!(unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    let out = inst.path("run");
    let o = flexjoint(&["launch", "--lockstep", "--duration", "0.2", "--instance", &inst.name, "--out", &out]);
    drop(f);
    let _ = std::fs::remove_file(&path);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("is in use") && err.contains("pid 424242"), "{err}");
    assert!(!std::path::Path::new(&out).exists(), "launch created its run directory");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
}

/// Item 9, the race: two launches of one instance started in the same instant. One runs to the
/// end with every sample logged; the other is refused at once by the lock; never both destroyed.
#[test]
fn two_launches_of_one_instance_started_together_run_one_and_refuse_the_other() {
    for round in 0..3 {
        let inst = TestInstance::new(&format!("race{round}"));
        let (a, b) = (inst.path("a"), inst.path("b"));
        let name = inst.name.clone();
        let spawn = |out: &str| {
            Proc::spawn("launch", &["launch", "--lockstep", "--duration", "3", "--instance", &name, "--out", out])
        };
        let (pa, pb) = (spawn(&a), spawn(&b));
        let (oa, ob) = (pa.wait(Duration::from_secs(120)), pb.wait(Duration::from_secs(120)));
        let ran: Vec<(&Output, &str)> =
            [(&oa, a.as_str()), (&ob, b.as_str())].into_iter().filter(|(o, _)| o.status.success()).collect();
        let refused: Vec<&Output> = [&oa, &ob].into_iter().filter(|o| !o.status.success()).collect();
        assert_eq!(ran.len(), 1, "round {round}: {}\n---\n{}", stderr(&oa), stderr(&ob));
        let err = stderr(refused[0]);
        assert!(err.contains("is in use") && err.contains("holds its lock"), "round {round}: {err}");
        assert_mcap_holds_every_published_sample(ran[0].1);
        assert_no_processes_left(&inst.name, Duration::from_secs(5));
        inst.assert_clean_after_run();
    }
}

/// Item 11: a leading '-' would be read as an option by the processes launch starts.
#[test]
fn instance_names_starting_with_a_dash_are_refused_with_exit_2() {
    for name in ["-x", "--help", "-"] {
        let arg = format!("--instance={name}");
        for cmd in ["launch", "controller", "plant-sim", "logger"] {
            let o = flexjoint(&[cmd, "--lockstep", &arg]);
            let err = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{cmd} {arg}: {err}");
            assert!(err.contains("instance") && err.contains("starting with a letter or digit"), "{cmd} {arg}: {err}");
        }
    }
    assert_no_processes_left("-x", Duration::from_secs(1));
}

/// Item 5: a shared-memory file of the instance that another user created first is refused.
#[test]
fn a_shared_memory_file_of_the_instance_planted_by_another_user_is_refused() {
    if !is_root() {
        eprintln!("skipped: needs root to create a file owned by another uid");
        return;
    }
    let inst = TestInstance::new("planted");
    let prefix = Instance::new(&inst.name).unwrap().prefix();
    let planted = format!("/dev/shm/{prefix}iox2_node.0_10_0.global_mgmt");
    std::fs::write(&planted, [0xffu8; 16]).unwrap();
    std::os::unix::fs::chown(&planted, Some(65534), Some(65534)).unwrap();
    std::fs::set_permissions(&planted, std::fs::Permissions::from_mode(0o666)).unwrap();
    let out = inst.path("run");
    let o = flexjoint(&["launch", "--lockstep", "--duration", "0.2", "--instance", &inst.name, "--out", &out]);
    let _ = std::fs::remove_file(&planted);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains(&planted) && err.contains("belongs to uid 65534"), "{err}");
    assert_no_processes_left(&inst.name, Duration::from_secs(5));
}

/// Issue #25 item 10: `param` and `inject` on an instance that runs nothing created its iceoryx2
/// registry directory and management file and left them. They remove what they created once their
/// node is gone (only when no node of the instance is alive).
#[test]
fn param_and_inject_on_an_absent_instance_leave_nothing_behind() {
    let inst = TestInstance::new("absent");
    let instance = Instance::new(&inst.name).unwrap();
    for args in [
        &["param", "get", "--instance", &inst.name, "--timeout", "0.2"][..],
        &["param", "set", "controller.kp", "0.5", "--instance", &inst.name, "--timeout", "0.2"][..],
    ] {
        let o = flexjoint(args);
        assert!(!o.status.success(), "{args:?}: nothing runs there");
        assert!(!instance.root_path().exists(), "{args:?} left {}", instance.root_path().display());
        assert!(instance.shm_files().is_empty(), "{args:?} left {:?}", instance.shm_files());
    }
    let o = flexjoint(&["inject", "--instance", &inst.name, "--topic", "sensor", "--count", "1", "--interval-ms", "0"]);
    ok(&o, "inject");
    assert!(!instance.root_path().exists(), "inject left {}", instance.root_path().display());
    assert!(instance.shm_files().is_empty(), "inject left {:?}", instance.shm_files());
}

/// Issue #25 item 10 (last part) and item 5's "two doors": another local user's `param set` on a
/// running stack of root's is refused, and told the truth — the instance is another user's and
/// is reached only by its own user — not that "another user created" a file. The controller's
/// kp is unchanged (the run's record).
#[test]
fn another_users_param_set_on_a_running_stack_is_refused_saying_whose_it_is() {
    if !is_root() {
        eprintln!("skipped: needs root to run a second user");
        return;
    }
    let inst = TestInstance::new("theirs");
    let out = inst.path("run");
    let launch = Proc::spawn("launch", &["launch", "--instance", &inst.name, "--out", &out, "--duration", "4"]);
    // Until the stack runs (a param of root's own answers).
    let t = std::time::Instant::now();
    while !flexjoint(&["param", "get", "controller.kp", "--instance", &inst.name]).status.success() {
        assert!(t.elapsed() < Duration::from_secs(30), "the stack never answered");
        std::thread::sleep(Duration::from_millis(100));
    }
    let o = Command::new("setpriv")
        .args(["--reuid=65534", "--regid=65534", "--clear-groups", "env", "-u", runtime_dir::ENV_VAR, "-u"])
        .args(["XDG_RUNTIME_DIR", env!("CARGO_BIN_EXE_flexjoint"), "param", "set", "controller.kp", "1.3"])
        .args(["--instance", &inst.name])
        .output()
        .unwrap();
    let err = stderr(&o);
    assert!(!o.status.success(), "another user's param set must fail: {err}");
    assert!(err.contains("is another user's") && err.contains("only by its own user"), "{err}");
    assert!(!err.contains("another user created"), "{err}");
    let o = launch.wait(Duration::from_secs(60));
    // The subject is who may tune, not timing: a timing-only DEGRADED run (this VM's stalls) counts.
    ran(&o, "launch");
    let c = mcap_check(&format!("{out}/flexjoint.mcap"), &["--series", "/controller/parameters.kp"]);
    let kp = c["series"]["/controller/parameters.kp"].as_array().unwrap();
    assert!(kp.iter().all(|k| k.as_f64() == Some(1.0)), "kp changed: {kp:?}");
    let _ = std::fs::remove_dir_all("/tmp/flexjoint-65534");
}
