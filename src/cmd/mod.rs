//! The subcommands. Each module parses its arguments and calls the libraries; no physics,
//! control or IPC logic lives here.

pub mod analyze;
pub mod bench;
pub mod bench_lockstep;
pub mod bindings;
pub mod bode;
pub mod bridge;
pub mod common_args;
pub mod config;
pub mod contract;
pub mod doctor;
pub mod inject;
pub mod launch;
pub mod launch_report;
pub mod layout;
pub mod live_addr;
pub mod param;
pub mod replay;
pub mod report;
pub mod reproduce;
pub mod roles;
pub mod simulate;
pub mod zenoh_args;

/// A command-line value that is wrong in a way clap cannot see (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

/// An error and its causes on one line, `outer: cause: cause`, each cause once: a library error
/// whose message already quotes its source (`cannot read {path}: {source}`) would otherwise
/// print that source twice, or three times through two such layers (anyhow's `{:#}`).
pub fn error_chain(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let c = cause.to_string();
        if !text.contains(&c) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&c);
        }
    }
    text
}

#[cfg(test)]
mod error_chain_tests {
    use super::error_chain;

    #[derive(Debug, thiserror::Error)]
    #[error("cannot load the arm from a.urdf: {source}")]
    struct Outer {
        source: Inner,
    }
    #[derive(Debug, thiserror::Error)]
    #[error("cannot read a.urdf: {source}")]
    struct Inner {
        source: std::io::Error,
    }

    #[test]
    fn each_cause_is_printed_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file or directory (os error 2)");
        let e = anyhow::Error::new(Outer { source: Inner { source: io } });
        assert_eq!(format!("{e:#}").matches("os error 2").count(), 3, "anyhow's own chain repeats it");
        assert_eq!(
            error_chain(&e),
            "cannot load the arm from a.urdf: cannot read a.urdf: No such file or directory (os error 2)"
        );
        // A context that does not quote its cause still gets it appended.
        let e = anyhow::anyhow!("disk full").context("cannot write the report");
        assert_eq!(error_chain(&e), "cannot write the report: disk full");
    }
}

/// Remove the iceoryx2 files of instance `name` if none of its nodes is alive (a tool that
/// opened a node on an absent instance, or the last process of a run); silent: nothing to report
/// if there is nothing, or if another process still uses the instance.
pub fn remove_leftovers_if_none_alive(name: &flexjoint_common::config::InstanceName) {
    if let Ok(instance) = flexjoint_ipc::services::Instance::new(name) {
        let _ = instance.remove_leftovers();
    }
}

/// Write a command's result to stdout (flushed): unlike [`outln!`], a failure (`> /dev/full`, a
/// closed pipe) is returned, so the command exits 1 saying so instead of aborting.
pub fn write_stdout(text: &str) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::Write;
    let mut o = std::io::stdout().lock();
    o.write_all(text.as_bytes()).and_then(|()| o.flush()).context("cannot write the result to stdout")
}

/// Write `contents` to `path` atomically: a temporary file in the same directory, then `rename`.
/// Readers see the old file or the whole new one, never a cut one (a full disk leaves no 0-byte
/// report behind: the temporary file is removed).
pub fn write_atomic(path: &std::path::Path, contents: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    let written = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()
    })();
    match written.and_then(|()| std::fs::rename(&tmp, path)) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

/// Serialise records as CSV (a header from the field names, then one line per record) and write
/// them with [`write_atomic`]. Floats are written shortest-round-trip (they parse back to the same
/// f64), so two files of the same values compare equal as text. No records still give the header
/// line (taken from a default record), as any other length does.
pub fn write_csv<T: serde::Serialize + Default>(path: &std::path::Path, rows: &[T]) -> anyhow::Result<()> {
    use anyhow::Context;
    write_atomic(path, &csv_bytes(rows)?).with_context(|| format!("cannot write {}", path.display()))
}

fn csv_bytes<T: serde::Serialize + Default>(rows: &[T]) -> Result<Vec<u8>, csv::Error> {
    let mut w = csv::Writer::from_writer(Vec::new());
    if rows.is_empty() {
        w.serialize(T::default())?;
    }
    for r in rows {
        w.serialize(r)?;
    }
    let mut bytes = w.into_inner().map_err(|e| e.into_error())?;
    if rows.is_empty() {
        let header_end = bytes.iter().position(|&b| b == b'\n').map_or(bytes.len(), |i| i + 1);
        bytes.truncate(header_end);
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_atomic_write_replaces_the_file_whole_and_a_failed_one_leaves_the_old_file() {
        let d = std::env::temp_dir().join(format!("fj-atomic-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("report.json");
        write_atomic(&p, b"old").unwrap();
        write_atomic(&p, b"new report").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new report");
        // A write that cannot complete (here: the target is a directory, so the rename fails)
        // leaves what was there and no temporary file.
        let dir_target = d.join("taken");
        std::fs::create_dir_all(dir_target.join("x")).unwrap();
        assert!(write_atomic(&dir_target, b"lost").is_err());
        assert!(dir_target.join("x").exists());
        let left: Vec<_> = std::fs::read_dir(&d).unwrap().flatten().map(|e| e.file_name()).collect();
        assert_eq!(left.len(), 2, "{left:?}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[derive(Default, serde::Serialize)]
    struct Row {
        t_s: f64,
        #[serde(rename = "tau_nm")]
        tau: f64,
        flags: u64,
    }

    #[test]
    fn csv_has_the_field_names_as_header_and_round_trips_floats() {
        let rows = [Row { t_s: 0.001, tau: 0.1 + 0.2, flags: 3 }, Row { t_s: 1e-7, tau: -2.5e300, flags: 0 }];
        let text = String::from_utf8(csv_bytes(&rows).unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "t_s,tau_nm,flags");
        assert_eq!(lines.len(), 3, "{text}");
        for (line, row) in lines[1..].iter().zip(&rows) {
            let v: Vec<&str> = line.split(',').collect();
            assert_eq!(v[0].parse::<f64>().unwrap(), row.t_s, "{line}");
            assert_eq!(v[1].parse::<f64>().unwrap(), row.tau, "{line}");
            assert_eq!(v[2].parse::<u64>().unwrap(), row.flags, "{line}");
        }
        // No rows: the header alone.
        assert_eq!(csv_bytes::<Row>(&[]).unwrap(), b"t_s,tau_nm,flags\n");
    }
}
