//! Opening the files the stack reads (configs, URDFs, run reports, recordings, a Zenoh config):
//! as regular files only, within a size bound, before a byte is read.
//!
//! Why: `std::fs::read_to_string("/dev/zero")` grows without bound, and `File::open` of a FIFO
//! blocks until some writer opens it — a config, URDF or report path that names one hung a process
//! or filled its memory (issue #25 item 8). Here the file is opened with `O_NONBLOCK` (a FIFO's open
//! returns at once), checked with `fstat` on the descriptor that was opened (no race between a
//! check and the open), refused unless it is a regular file, and read through a bound that also
//! holds if the file grows while it is read. Errors are `std::io::Error`s (kind `InvalidInput` for
//! a refusal) so that every caller's error type, which already carries the path and an
//! `io::Error`, names the file as before.

#![warn(missing_docs)]

use std::fs::{File, Metadata, OpenOptions};
use std::io::{self, Read};
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::os::unix::io::AsRawFd;
use std::path::Path;

/// Bound for a config file (TOML) or a Zenoh config [bytes].
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;
/// Bound for a URDF: text only, meshes are not read (the Panda's is 25 KB) [bytes].
pub const MAX_URDF_BYTES: u64 = 16 << 20;
/// Bound for a process report (JSON) or a histogram (`.hgrm`) of a run directory [bytes].
pub const MAX_REPORT_BYTES: u64 = 16 << 20;

/// What a non-regular file is, in words.
fn kind(m: &Metadata) -> &'static str {
    let t = m.file_type();
    if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

/// Open `path` for reading if it is a regular file (symbolic links followed), never blocking on
/// a FIFO; the file and its metadata.
pub fn open_regular(path: &Path) -> io::Result<(File, Metadata)> {
    let f = OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY).open(path)?;
    let m = f.metadata()?;
    if !m.is_file() {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} is {}, not a regular file: refused (it would block or never end)", path.display(), kind(&m)),
        ));
    }
    // Back to blocking reads (O_NONBLOCK means nothing for a regular file, but say what we mean).
    // SAFETY: fcntl on a descriptor we own.
    unsafe {
        let fd = f.as_raw_fd();
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags >= 0 {
            libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK);
        }
    }
    Ok((f, m))
}

fn too_large(path: &Path, max_bytes: u64) -> io::Error {
    io::Error::new(
        io::ErrorKind::InvalidInput,
        format!("{} is larger than {max_bytes} bytes, the bound for this kind of file: refused", path.display()),
    )
}

/// The whole of the regular file `path`, at most `max_bytes` (a larger one, or one that grows
/// past the bound while it is read, is refused).
pub fn read_bounded(path: &Path, max_bytes: u64) -> io::Result<Vec<u8>> {
    let (f, m) = open_regular(path)?;
    if m.len() > max_bytes {
        return Err(too_large(path, max_bytes));
    }
    let mut bytes = Vec::with_capacity(m.len() as usize);
    f.take(max_bytes + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max_bytes {
        return Err(too_large(path, max_bytes));
    }
    Ok(bytes)
}

/// [`read_bounded`] as UTF-8 text.
pub fn read_bounded_to_string(path: &Path, max_bytes: u64) -> io::Result<String> {
    String::from_utf8(read_bounded(path, max_bytes)?)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, format!("{} is not UTF-8 text: {e}", path.display())))
}

/// Bound for a file holding a secret (a password, Zenoh's user/password dictionary) [bytes].
pub const MAX_SECRET_BYTES: u64 = 64 << 10;

/// The text of a file that holds a secret: a regular file within [`MAX_SECRET_BYTES`], owned by
/// this process's effective user, which no one else may read or write (no group or other bits in
/// its mode, as ssh asks of a private key). Anything else is refused saying what is wrong and how
/// to fix it: a secret others can read is no longer one.
pub fn read_secret(path: &Path) -> io::Result<String> {
    use std::os::unix::fs::MetadataExt;
    let (f, m) = open_regular(path)?;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    let refuse = |why: String| io::Error::new(io::ErrorKind::PermissionDenied, why);
    if m.uid() != euid {
        return Err(refuse(format!(
            "{} holds a secret but is owned by uid {}, not by this user (uid {euid}): refused",
            path.display(),
            m.uid()
        )));
    }
    if m.mode() & 0o077 != 0 {
        return Err(refuse(format!(
            "{} holds a secret but its mode {:o} lets others read or write it: refused (chmod 600 it)",
            path.display(),
            m.mode() & 0o777
        )));
    }
    if m.len() > MAX_SECRET_BYTES {
        return Err(too_large(path, MAX_SECRET_BYTES));
    }
    let mut bytes = Vec::new();
    f.take(MAX_SECRET_BYTES + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_SECRET_BYTES {
        return Err(too_large(path, MAX_SECRET_BYTES));
    }
    String::from_utf8(bytes)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidData, format!("{} is not UTF-8 text: {e}", path.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("flexjoint-files-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_regular_file_is_read_whole_within_its_bound() {
        let p = dir().join("ok.toml");
        std::fs::write(&p, "[joint]\n").unwrap();
        assert_eq!(read_bounded_to_string(&p, 100).unwrap(), "[joint]\n");
        let e = read_bounded(&p, 4).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("larger than 4 bytes"), "{e}");
    }

    #[test]
    fn a_fifo_a_device_and_a_directory_are_refused_at_once() {
        let fifo = dir().join("fifo");
        let _ = std::fs::remove_file(&fifo);
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: mkfifo on a path we own.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        // No writer ever opens it: a blocking open would hang this test.
        let t = std::time::Instant::now();
        let e = read_bounded(&fifo, MAX_CONFIG_BYTES).unwrap_err();
        assert!(t.elapsed() < std::time::Duration::from_secs(1));
        assert!(e.to_string().contains("is a FIFO, not a regular file"), "{e}");
        let e = read_bounded(Path::new("/dev/zero"), MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("is a character device"), "{e}");
        let e = read_bounded(&dir(), MAX_CONFIG_BYTES).unwrap_err();
        assert!(e.to_string().contains("is a directory"), "{e}");
        let e = read_bounded(Path::new("/nonexistent/x.toml"), MAX_CONFIG_BYTES).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::NotFound);
        std::fs::remove_file(&fifo).unwrap();
    }

    #[test]
    fn a_secret_is_read_only_from_an_owner_only_file() {
        use std::os::unix::fs::PermissionsExt;
        let p = dir().join("password");
        std::fs::write(&p, "s3cret\n").unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert_eq!(read_secret(&p).unwrap(), "s3cret\n");
        for mode in [0o640, 0o604, 0o660, 0o620] {
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            let e = read_secret(&p).unwrap_err();
            assert_eq!(e.kind(), io::ErrorKind::PermissionDenied, "{mode:o}");
            assert!(e.to_string().contains(&format!("mode {mode:o}")) && e.to_string().contains("chmod 600"), "{e}");
        }
        assert!(read_secret(Path::new("/dev/zero")).unwrap_err().to_string().contains("character device"));
        // Owned by someone else (/etc/passwd is root's and world-readable; as root, a file we
        // chown to nobody).
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } == 0 {
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
            std::os::unix::fs::chown(&p, Some(65534), None).unwrap();
            let e = read_secret(&p).unwrap_err();
            assert!(e.to_string().contains("owned by uid 65534"), "{e}");
        }
        std::fs::remove_file(&p).unwrap();
    }
}
