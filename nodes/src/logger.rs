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

use crate::topics::TopicSubscribers;
use flexjoint_common::clock::{EpochMap, monotonic_ns};
use flexjoint_common::config::Config;
use flexjoint_common::report::{self, Logged, RtSettings};
use flexjoint_common::samples::{LogEvent, LogLevel};
use flexjoint_common::signals::termination_requested;
use flexjoint_common::verdict::ConfigFigures;
use flexjoint_ipc::services::IpcError;
use flexjoint_logger::recorder::{McapRecorder, RecorderError, TimeBase, Topic};
use flexjoint_remote::wire::MetadataRecord;
use flexjoint_sim::verdict::FiguresInBackground;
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
    /// Let the live view's clients change parameters (`--live-tuning`; off by default).
    pub live_tuning: bool,
    /// The run's epoch (launch hands the same one to the Zenoh bridge) [default: taken at start].
    pub epoch: Option<EpochMap>,
}

pub use flexjoint_common::report::LoggerReport;

pub mod live;
pub mod remote;

/// A failure of the logger.
#[derive(Debug, thiserror::Error)]
pub enum LoggerError {
    /// iceoryx2 set-up failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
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
    /// Zenoh refused (the remote logger).
    #[error(transparent)]
    Remote(#[from] flexjoint_remote::RemoteError),
    /// No bridge answered in time (the remote logger).
    #[error("{0}")]
    NoBridge(String),
    /// The arm's 3D view cannot be made (its URDF).
    #[error(transparent)]
    Scene(#[from] flexjoint_logger::scene::SceneError),
    /// The bridge's run cannot be recorded by this logger (another wire version or schemas).
    #[error("cannot record this run: {0}")]
    Incompatible(String),
}

/// Record until the run ends; returns the report.
pub fn run(cfg: &Config, opts: &LoggerOptions) -> Result<LoggerReport, LoggerError> {
    let (node, mut log) = crate::topics::open_recording_node::<LoggerError>(cfg, "logger", opts.lockstep)?;
    // The live view first: an address in use ends the logger before the stack waits for it.
    let mut live = opts.live.map(|addr| live::LiveLink::start(&node, cfg, addr, opts.live_tuning)).transpose()?;
    let subs: TopicSubscribers = TopicSubscribers::open::<LoggerError>(&node)?;
    // The verdict's figures: in lockstep computed meanwhile (the reference is a whole `simulate`),
    // in real time after the run, so as not to load its CPUs.
    let figures = opts.lockstep.then(|| FiguresInBackground::start(cfg));
    std::fs::create_dir_all(&opts.dir)
        .map_err(|source| LoggerError::Dir { path: opts.dir.display().to_string(), source })?;
    let path = opts.dir.join(MCAP_FILE);
    let time = time_base(cfg, opts.lockstep, opts.epoch.unwrap_or_else(EpochMap::now));
    let mut rec = McapRecorder::create(&path, &cfg.logger, time)?;
    if let Some(scene) = flexjoint_logger::scene::ArmScene::new(cfg)? {
        rec.add_scene(scene)?;
    }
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
        subs.drain(&mut rec, &mut shutdown_seen)?;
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
    subs.drain(&mut rec, &mut shutdown_seen)?;
    let stop = monotonic_ns();

    let mut end_records = end_metadata(&opts.dir);
    let figures = figures.map_or_else(|| flexjoint_sim::verdict::figures(cfg), |f| f.finish(cfg));
    end_records.push(verdict_metadata(cfg, opts.lockstep, &opts.dir, record_losses(&rec), figures));
    let metadata = RunMetadata { start: start_metadata(cfg, &time), end: end_records };
    let run = RecordEnd { start_ns: start, stop_ns: stop, metadata, attachments: attachments(&opts.dir), reason: end };
    let mut report = finish_record(rec, &path, run, |t| log.warn(t))?;
    report.logged.live = live.take().map(live::LiveLink::finish);
    report.verdict_figures = Some(figures);
    log.info(&format!("finished {} ({} bytes, {:.1} s)", report.path, report.logged.file_bytes, report.duration_s));
    Ok(report)
}

/// The time base of a run's record: real time on `epoch`, or lockstep ticks from it.
pub(crate) fn time_base(cfg: &Config, lockstep: bool, epoch: EpochMap) -> TimeBase {
    if lockstep {
        TimeBase::Lockstep {
            epoch,
            start_unix_ns: epoch.unix_ref_ns(),
            period_ns: (cfg.timing.period_s * 1e9).round() as u64,
        }
    } else {
        TimeBase::RealTime(epoch)
    }
}

/// The metadata records of a run's file, but the recorder's own statistics.
pub(crate) struct RunMetadata {
    /// Known at the start: `run_config`, `host` (the stack's machine), `time_base`.
    pub start: Vec<MetadataRecord>,
    /// Known at the end: `rt_settings` (from the processes' reports).
    pub end: Vec<MetadataRecord>,
}

/// The metadata known when a run starts (the Zenoh bridge sends the same to a remote logger).
pub(crate) fn start_metadata(cfg: &Config, time: &TimeBase) -> Vec<MetadataRecord> {
    vec![
        (
            "run_config".to_owned(),
            BTreeMap::from([
                ("toml".to_owned(), cfg.to_toml_string()),
                ("instance".to_owned(), cfg.instance.to_string()),
            ]),
        ),
        ("host".to_owned(), host_info()),
        ("time_base".to_owned(), time.describe()),
    ]
}

/// The metadata known when a run has ended, from its run directory.
pub(crate) fn end_metadata(dir: &Path) -> Vec<MetadataRecord> {
    vec![("rt_settings".to_owned(), rt_settings(dir))]
}

/// The run's verdict as the robot's side has it when the run ends (metadata `verdict`:
/// `verdict`, `summary`, and the whole judgement as `json`), from the controller's and the plant's
/// reports in the run directory, the samples the record lost, and the run's config (its analysis
/// and simulation: the URDF is read here, where the stack runs). The local logger writes it; the
/// bridge sends it with the run's end (`lost` empty: a remote logger adds its own,
/// [`amend_verdict`]). What only `launch` knows (a process that failed) is not in it; `report RUN`
/// recomputes it from the file (docs/LAUNCH.md). `figures`: the config's computed figures
/// (`flexjoint_sim::verdict::figures`).
pub(crate) fn verdict_metadata(
    cfg: &Config,
    lockstep: bool,
    dir: &Path,
    lost: Vec<(String, u64)>,
    figures: ConfigFigures,
) -> MetadataRecord {
    let controller = report::read_in::<report::ControllerReport>(dir, report::CONTROLLER_REPORT).ok().flatten();
    let plant = report::read_in::<report::PlantReport>(dir, report::PLANT_REPORT).ok().flatten();
    let j = flexjoint_common::verdict::judge(&flexjoint_common::verdict::Evidence {
        mode: Some(report::RunMode::of(lockstep)),
        controller: controller.as_ref(),
        plant: plant.as_ref(),
        lost,
        ..figures.evidence(cfg)
    });
    verdict_record(&j)
}

fn verdict_record(j: &flexjoint_common::verdict::Judgement) -> MetadataRecord {
    (
        VERDICT.to_owned(),
        BTreeMap::from([
            ("verdict".to_owned(), j.verdict.to_string()),
            ("summary".to_owned(), j.summary()),
            ("json".to_owned(), serde_json::to_string(j).unwrap_or_default()),
        ]),
    )
}

/// The samples a record lost so far, per channel that lost any.
pub(crate) fn record_losses(rec: &McapRecorder) -> Vec<(String, u64)> {
    Topic::ALL.iter().map(|&t| (t.channel().to_owned(), rec.stats(t).lost)).filter(|(_, n)| *n > 0).collect()
}

/// The name of the verdict's metadata record.
pub(crate) const VERDICT: &str = "verdict";

/// The bridge's verdict record (among `records`) amended with the samples a remote record lost
/// (`Judgement::with_record_losses`); nothing changes when none was lost or no verdict came.
pub(crate) fn amend_verdict(records: &mut [MetadataRecord], lost: &[(String, u64)]) {
    for (_, map) in records.iter_mut().filter(|(name, _)| name == VERDICT) {
        let judged = map.get("json").and_then(|j| serde_json::from_str::<flexjoint_common::verdict::Judgement>(j).ok());
        if let Some(j) = judged {
            *map = verdict_record(&j.with_record_losses(lost)).1;
        }
    }
}

/// What a record is finished with: the span it covers, its metadata and attachments, and why the
/// run ended.
pub(crate) struct RecordEnd {
    /// CLOCK_MONOTONIC when recording started [ns].
    pub start_ns: u64,
    /// CLOCK_MONOTONIC when it stopped [ns].
    pub stop_ns: u64,
    /// The run's metadata records.
    pub metadata: RunMetadata,
    /// (name, media type, bytes) of each attachment.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Why the run ended, for the report.
    pub reason: String,
}

/// Finish a record: loss warnings (to `warn` and into the file's `/log`), the metadata with the
/// recorder's statistics (`logger_stats`), the attachments, the summary; the report (no live
/// statistics: the caller adds its own).
pub(crate) fn finish_record(
    mut rec: McapRecorder,
    path: &Path,
    run: RecordEnd,
    mut warn: impl FnMut(&str),
) -> Result<LoggerReport, LoggerError> {
    let RecordEnd { start_ns: start, stop_ns: stop, metadata, attachments, reason: end } = run;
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
            warn(&text);
            // Into this file too: the events topic is no longer drained.
            let now = monotonic_ns();
            let e = LogEvent::new(0, now, LogLevel::Warning, "logger", &text).at(file!(), line!());
            rec.log(&e, now)?;
        }
    }
    let mut records = metadata.start;
    records.extend(metadata.end);
    records.push(("logger_stats".to_owned(), stats_meta));
    rec.finish(records, attachments, stop)?;
    let file_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(LoggerReport {
        path: path.display().to_string(),
        logged: Logged {
            topics: topics.into_iter().map(|(k, v)| (k.to_owned(), v)).collect(),
            mean_write_ns,
            file_bytes,
            mb_per_hour: if duration_s > 0.0 { file_bytes as f64 / duration_s * 3600.0 / 1e6 } else { 0.0 },
            live: None,
        },
        duration_s,
        end,
        remote: None,
        verdict_figures: None,
    })
}

pub(crate) fn host_info() -> BTreeMap<String, String> {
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
pub(crate) fn attachments(dir: &Path) -> Vec<(String, String, Vec<u8>)> {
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
            // Regular files within a bound only: a FIFO or device under a report's name is skipped.
            let data = flexjoint_files::read_bounded(&p, flexjoint_files::MAX_REPORT_BYTES);
            if let (Some(name), Ok(data)) = (p.file_name().and_then(|n| n.to_str()), data) {
                out.push((name.to_owned(), media.to_owned(), data));
            }
        }
    }
    out
}
