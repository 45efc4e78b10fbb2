//! The `flexjoint logger` process: subscribe to every topic of an instance, write one MCAP file.
//!
//! It runs at normal priority, pinned to `realtime.logger_cpu` (on two CPUs: not the controller's),
//! and never slows the controller: every topic uses iceoryx2's safe overflow, so a logger that
//! falls behind loses the oldest samples (and counts them as sequence gaps) instead of blocking a
//! publisher. Its subscriber buffers hold one second per topic; it drains them every 2 ms.
//!
//! It ends on SIGINT/SIGTERM, or (unless told to wait for a signal) 200 ms after the plant's
//! SHUTDOWN sample, draining every subscriber first. Then it writes the metadata (effective config,
//! host, kernel, CPU, version, the real-time settings the processes obtained, its own statistics),
//! attaches the run's `.hgrm` histograms and reports found in its directory, and finishes the file
//! (summary, indexes, CRCs).

use flexjoint_common::clock::{EpochMap, monotonic_ns};
use flexjoint_common::config::Config;
use flexjoint_common::report::{self, Logged, RtSettings};
use flexjoint_common::samples::{
    ControllerState, JointSensorSample, LogEvent, LogLevel, MotorCommand, ParameterState, PlantTruth, TimingSummary,
    sensor_status,
};
use flexjoint_common::signals::termination_requested;
use flexjoint_ipc::events::EventLog;
use flexjoint_ipc::services::{self, Instance, PortError, ServiceError, port_qos};
use flexjoint_logger::recorder::{McapRecorder, RecorderError, TimeBase, Topic};
use flexjoint_rt::session::{self as rt, RtReport};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

pub use flexjoint_logger::recorder::MCAP_FILE;

/// How the logger runs.
#[derive(Debug, Clone)]
pub struct LoggerOptions {
    /// The run directory (created); the MCAP file is `<dir>/flexjoint.mcap`.
    pub dir: PathBuf,
    /// End 200 ms after the plant's SHUTDOWN sample (else only on a signal).
    pub exit_on_plant_shutdown: bool,
    /// The stack runs in lockstep: lossless delivery (publishers wait for the logger).
    pub lockstep: bool,
    /// Serve the live view (Foxglove WebSocket protocol) on this address (`crate::live`).
    pub live: Option<std::net::SocketAddr>,
}

pub use flexjoint_common::report::LoggerReport;

pub mod live;

/// A failure of the logger.
#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// A port could not be created.
    #[error(transparent)]
    Port(#[from] PortError),
    /// The run directory could not be created.
    #[error("cannot create {path}: {source}")]
    Dir {
        /// The directory.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Writing the file failed.
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    /// The live view could not start.
    #[error(transparent)]
    Live(#[from] flexjoint_live::LiveError),
}

struct Subs {
    sensor: Subscriber<ipc::Service, JointSensorSample, ()>,
    command: Subscriber<ipc::Service, MotorCommand, ()>,
    state: Subscriber<ipc::Service, ControllerState, ()>,
    truth: Subscriber<ipc::Service, PlantTruth, ()>,
    timing: Subscriber<ipc::Service, TimingSummary, ()>,
    params: Subscriber<ipc::Service, ParameterState, ()>,
    events: Subscriber<ipc::Service, LogEvent, ()>,
}

/// Drain one subscriber into the file (every sample type has `seq` and `stamp_ns`).
macro_rules! drain {
    ($sub:expr, $rec:expr, $topic:expr) => {{
        while let Ok(Some(s)) = $sub.receive() {
            let recv = monotonic_ns();
            $rec.record($topic, s.header().publisher_id().value(), recv, &*s)?;
        }
    }};
}

/// Record until the run ends; returns the report.
pub fn run(cfg: &Config, opts: &LoggerOptions) -> Result<LoggerReport, LoggerError> {
    let mut rt_report = RtReport::default();
    rt::pin_current_thread(cfg.realtime.logger_cpu, &mut rt_report);
    let instance = Instance::for_mode(&cfg.instance, opts.lockstep)?;
    let node = instance.create_node("logger")?;
    let mut log = EventLog::open(&node, "logger")?;
    for r in &rt_report.refusals {
        log.warn(r);
    }
    // The live view first: an address in use ends the logger before the stack waits for it.
    let mut live = opts.live.map(|addr| live::LiveLink::start(&node, cfg, addr)).transpose()?;
    let (sensor, command, state, truth, timing, events) = (
        services::open_sensor(&node)?,
        services::open_command(&node)?,
        services::open_controller_state(&node)?,
        services::open_plant_truth(&node)?,
        services::open_controller_timing(&node)?,
        services::open_events(&node)?,
    );
    // The sensor subscriber last: its existence is what the plant and launch wait for, so when it
    // appears every other topic is subscribed too.
    let events = services::late_joiner(&events, "events subscriber", port_qos::EVENTS, port_qos::EVENTS_HISTORY)?;
    let timing = services::subscriber(&timing, "timing subscriber", Some(port_qos::TIMING))?;
    let params_svc = services::open_parameter_state(&node)?;
    let params = services::late_joiner(&params_svc, "parameter state subscriber", port_qos::PARAMETERS, 1)?;
    let command = services::subscriber(&command, "command subscriber", Some(port_qos::LOGGED))?;
    let state = services::subscriber(&state, "state subscriber", Some(port_qos::LOGGED))?;
    let truth = services::subscriber(&truth, "truth subscriber", Some(port_qos::LOGGED))?;
    let sensor = services::subscriber(&sensor, "sensor subscriber", Some(port_qos::LOGGED))?;
    let subs = Subs { sensor, command, state, truth, timing, params, events };
    std::fs::create_dir_all(&opts.dir)
        .map_err(|source| LoggerError::Dir { path: opts.dir.display().to_string(), source })?;
    let path = opts.dir.join(MCAP_FILE);
    let epoch = EpochMap::now();
    let time = if opts.lockstep {
        TimeBase::Lockstep {
            epoch,
            start_unix_ns: epoch.unix_ref_ns(),
            period_ns: (cfg.timing.period_s * 1e9).round() as u64,
        }
    } else {
        TimeBase::RealTime(epoch)
    };
    let mut rec = McapRecorder::create(&path, &cfg.logger, time)?;
    if let Some(l) = &live {
        l.mirror(&mut rec);
    }
    let start = monotonic_ns();
    log.info(&format!("recording instance {:?} to {}", cfg.instance, path.display()));
    if let Some(l) = &live {
        log.info(&format!("live view on ws://{} (Foxglove: Open connection -> Foxglove WebSocket)", l.addr()));
    }

    let mut shutdown_seen: Option<u64> = None;
    let end = loop {
        let sig = termination_requested();
        drain_all(&subs, &mut rec, &mut shutdown_seen)?;
        if let Some(l) = live.as_mut() {
            l.poll();
        }
        if let Some(sig) = sig {
            break format!("signal {sig}");
        }
        if let (Some(t), true) = (shutdown_seen, opts.exit_on_plant_shutdown)
            && monotonic_ns() > t + 200_000_000
        {
            break "plant shutdown".to_owned();
        }
        std::thread::sleep(Duration::from_millis(2));
    };
    // One more pass for anything published while we decided to stop.
    std::thread::sleep(Duration::from_millis(20));
    drain_all(&subs, &mut rec, &mut shutdown_seen)?;
    let stop = monotonic_ns();

    let mut topics = BTreeMap::new();
    for t in Topic::ALL {
        topics.insert(t.channel(), rec.stats(t));
    }
    let duration_s = (stop - start) as f64 / 1e9;
    let mean_write_ns = rec.mean_write_ns();
    let stats_meta: BTreeMap<String, String> = topics
        .iter()
        .map(|(k, v)| {
            (
                k.to_string(),
                format!(
                    "messages={} gaps={} first_seq={:?} last_seq={:?}",
                    v.messages, v.gaps, v.first_seq, v.last_seq
                ),
            )
        })
        .chain(mean_write_ns.map(|w| ("mean_write_ns".to_owned(), format!("{w:.0}"))))
        .collect();
    for (topic, s) in &topics {
        if s.lost > 0 {
            let text = format!(
                "{topic}: {} samples lost ({} in sequence gaps, {} before the first recorded one)",
                s.lost,
                s.gaps,
                s.lost - s.gaps
            );
            log.warn(&text);
            // Into this file too: the events topic is no longer drained.
            let now = monotonic_ns();
            let e = LogEvent::new(0, now, LogLevel::Warning, "logger", &text).at(file!(), line!());
            rec.log(&e, now)?;
        }
    }
    let metadata = vec![
        (
            "run_config".to_owned(),
            BTreeMap::from([
                ("toml".to_owned(), cfg.to_toml_string()),
                ("instance".to_owned(), cfg.instance.to_string()),
            ]),
        ),
        ("host".to_owned(), host_info()),
        ("rt_settings".to_owned(), rt_settings(&opts.dir)),
        ("logger_stats".to_owned(), stats_meta),
        ("time_base".to_owned(), time.describe()),
    ];
    rec.finish(metadata, attachments(&opts.dir), stop)?;
    let live = live.take().map(live::LiveLink::finish);
    let file_bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let report = LoggerReport {
        path: path.display().to_string(),
        logged: Logged {
            topics: topics.into_iter().map(|(k, v)| (k.to_owned(), v)).collect(),
            mean_write_ns,
            file_bytes,
            mb_per_hour: if duration_s > 0.0 { file_bytes as f64 / duration_s * 3600.0 / 1e6 } else { 0.0 },
            live,
        },
        duration_s,
        end,
    };
    log.info(&format!("finished {} ({} bytes, {:.1} s)", report.path, file_bytes, duration_s));
    Ok(report)
}

fn drain_all(subs: &Subs, rec: &mut McapRecorder, shutdown_seen: &mut Option<u64>) -> Result<(), LoggerError> {
    while let Ok(Some(s)) = subs.sensor.receive() {
        let recv = monotonic_ns();
        if s.status_bits().has(sensor_status::SHUTDOWN) && shutdown_seen.is_none() {
            *shutdown_seen = Some(recv);
        }
        rec.record(Topic::Sensor, s.header().publisher_id().value(), recv, &*s)?;
    }
    drain!(subs.command, rec, Topic::Command);
    drain!(subs.state, rec, Topic::ControllerState);
    drain!(subs.truth, rec, Topic::PlantTruth);
    drain!(subs.timing, rec, Topic::Timing);
    drain!(subs.params, rec, Topic::Parameters);
    while let Ok(Some(e)) = subs.events.receive() {
        rec.log(&e, monotonic_ns())?;
    }
    Ok(())
}

fn host_info() -> BTreeMap<String, String> {
    let read = |p: &str| std::fs::read_to_string(p).map(|s| s.trim().to_owned()).unwrap_or_default();
    let cpu_model = read("/proc/cpuinfo")
        .lines()
        .find_map(|l| l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_owned()))
        .unwrap_or_default();
    BTreeMap::from([
        ("hostname".to_owned(), read("/proc/sys/kernel/hostname")),
        ("kernel".to_owned(), format!("{} {}", read("/proc/sys/kernel/osrelease"), read("/proc/sys/kernel/version"))),
        ("cpu_model".to_owned(), cpu_model),
        ("cpus_online".to_owned(), flexjoint_common::config::online_cpus().to_string()),
        ("flexjoint_version".to_owned(), env!("CARGO_PKG_VERSION").to_owned()),
    ])
}

/// The real-time settings the processes reported, from their report files in the run directory.
fn rt_settings(dir: &Path) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    for (role, file) in [("controller", report::CONTROLLER_REPORT), ("plant-sim", report::PLANT_REPORT)] {
        // Each report is a different struct; both carry their settings as `RtSettings` (flattened).
        let v = report::read_in::<RtSettings>(dir, file)
            .map(|r| match r {
                Some(r) => format!("{} (refused: {})", r.rt, r.rt_refusals.len()),
                None => "no report in the run directory".to_owned(),
            })
            .unwrap_or_else(|e| format!("unreadable report: {e}"));
        m.insert(role.to_owned(), v);
    }
    m
}

/// The `.hgrm` histograms and JSON reports of the run directory, as attachments.
fn attachments(dir: &Path) -> Vec<(String, String, Vec<u8>)> {
    let mut out = Vec::new();
    if let Ok(entries) = std::fs::read_dir(dir) {
        let mut files: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        files.sort();
        for p in files {
            let media = match p.extension().and_then(|e| e.to_str()) {
                Some("hgrm") => "text/plain",
                Some("json") => "application/json",
                _ => continue,
            };
            if let (Some(name), Ok(data)) = (p.file_name().and_then(|n| n.to_str()), std::fs::read(&p)) {
                out.push((name.to_owned(), media.to_owned(), data));
            }
        }
    }
    out
}
