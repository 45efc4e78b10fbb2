//! The runtime directory: where every instance's iceoryx2 registry (`<base>/<instance>`) and its
//! launch lock (`<base>/<instance>.lock`) live.
//!
//! Why not `/tmp/flexjoint`: any local user can create that path first (or plant a symbolic link
//! in it) and make another user's stack — root's included — join, or delete, what they choose.
//! The base directory is therefore one that other users cannot create or write:
//!
//! | who | base |
//! |---|---|
//! | `FLEXJOINT_RUNTIME_DIR` set (an absolute path) | that directory |
//! | root (euid 0) | `/run/flexjoint` |
//! | a user with `XDG_RUNTIME_DIR` (an absolute path) | `$XDG_RUNTIME_DIR/flexjoint` |
//! | a user without it | `/tmp/flexjoint-<uid>` (others can pre-create it: then it is refused) |
//!
//! Before anything is created in it or removed from it, [`secure`] checks the base: created
//! `rwx------` if missing, then opened with `O_NOFOLLOW | O_DIRECTORY` (a symbolic link is refused,
//! never followed), owned by the effective user, writable by nobody else, and its parent writable
//! by nobody else unless sticky (so it cannot be renamed away and replaced).

use std::ffi::CString;
use std::os::unix::ffi::OsStrExt;
use std::path::{Path, PathBuf};

/// Environment variable that overrides the base directory (tests, deployments).
pub const ENV_VAR: &str = "FLEXJOINT_RUNTIME_DIR";

/// Why the runtime directory cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RuntimeDirError {
    /// The path given in the environment is not absolute.
    #[error("{var} must be an absolute path, not {value:?}")]
    NotAbsolute {
        /// The variable.
        var: &'static str,
        /// Its value.
        value: String,
    },
    /// The directory exists but is unsafe to use (symbolic link, foreign owner, writable by others).
    #[error(
        "refusing the runtime directory {path}: {reason}; remove it (if it is not yours, ask who made it) or set {ENV_VAR} to a directory only you can write"
    )]
    Unsafe {
        /// The directory.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A system call failed.
    #[error("runtime directory {path}: {what}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The operation.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
}

fn euid() -> u32 {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() }
}

/// The base directory for this user (from the environment; nothing is created or checked).
pub fn base_path() -> Result<PathBuf, RuntimeDirError> {
    let absolute = |var: &'static str, v: std::ffi::OsString| {
        let p = PathBuf::from(&v);
        if p.is_absolute() {
            Ok(p)
        } else {
            Err(RuntimeDirError::NotAbsolute { var, value: v.to_string_lossy().into_owned() })
        }
    };
    if let Some(v) = std::env::var_os(ENV_VAR).filter(|v| !v.is_empty()) {
        return absolute(ENV_VAR, v);
    }
    let uid = euid();
    if uid == 0 {
        return Ok(PathBuf::from("/run/flexjoint"));
    }
    if let Some(v) = std::env::var_os("XDG_RUNTIME_DIR").filter(|v| !v.is_empty()) {
        return Ok(absolute("XDG_RUNTIME_DIR", v)?.join("flexjoint"));
    }
    Ok(PathBuf::from(format!("/tmp/flexjoint-{uid}")))
}

fn c_path(path: &Path) -> Result<CString, RuntimeDirError> {
    CString::new(path.as_os_str().as_bytes()).map_err(|_| RuntimeDirError::Unsafe {
        path: path.to_owned(),
        reason: "the path contains a NUL byte".to_owned(),
    })
}

fn io_err(path: &Path, what: &'static str) -> RuntimeDirError {
    RuntimeDirError::Io { path: path.to_owned(), what, source: std::io::Error::last_os_error() }
}

fn unsafe_dir(path: &Path, reason: String) -> RuntimeDirError {
    RuntimeDirError::Unsafe { path: path.to_owned(), reason }
}

/// Create the base directory if it is missing and check it (see the module doc); returns it.
pub fn secure() -> Result<PathBuf, RuntimeDirError> {
    let path = base_path()?;
    check_dir(&path)?;
    Ok(path)
}

/// Create `path` (`rwx------`) if missing, then check it without following a link.
pub fn check_dir(path: &Path) -> Result<(), RuntimeDirError> {
    let c = c_path(path)?;
    // SAFETY: c is a NUL-terminated path.
    if unsafe { libc::mkdir(c.as_ptr(), 0o700) } != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() != Some(libc::EEXIST) {
            return Err(RuntimeDirError::Io { path: path.to_owned(), what: "cannot create it", source: e });
        }
    }
    // SAFETY: c is a NUL-terminated path; the flags make open refuse a link or a non-directory.
    let fd = unsafe { libc::open(c.as_ptr(), libc::O_RDONLY | libc::O_DIRECTORY | libc::O_NOFOLLOW | libc::O_CLOEXEC) };
    if fd < 0 {
        let e = std::io::Error::last_os_error();
        return Err(match e.raw_os_error() {
            Some(libc::ELOOP | libc::ENOTDIR) => {
                let link = std::fs::symlink_metadata(path).is_ok_and(|m| m.file_type().is_symlink());
                unsafe_dir(path, if link { "it is a symbolic link" } else { "it is not a directory" }.to_owned())
            }
            _ => RuntimeDirError::Io { path: path.to_owned(), what: "cannot open it", source: e },
        });
    }
    // SAFETY: fd is an open descriptor we own; st is plain data.
    let mut st: libc::stat = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::fstat(fd, &mut st) };
    // SAFETY: fd is ours and closed once.
    unsafe { libc::close(fd) };
    if r != 0 {
        return Err(io_err(path, "cannot stat it"));
    }
    let me = euid();
    if st.st_uid != me {
        return Err(unsafe_dir(path, format!("it belongs to uid {}, not to uid {me}", st.st_uid)));
    }
    if st.st_mode & 0o022 != 0 {
        return Err(unsafe_dir(path, format!("others can write it (mode {:o})", st.st_mode & 0o7777)));
    }
    if let Some(parent) = path.parent() {
        let m = std::fs::metadata(parent).map_err(|source| RuntimeDirError::Io {
            path: parent.to_owned(),
            what: "cannot stat the parent",
            source,
        })?;
        use std::os::unix::fs::MetadataExt;
        let sticky = m.mode() & 0o1000 != 0;
        if m.mode() & 0o022 != 0 && !sticky {
            return Err(unsafe_dir(
                path,
                format!(
                    "its parent {} is writable by others without the sticky bit (mode {:o}): it could be replaced",
                    parent.display(),
                    m.mode() & 0o7777
                ),
            ));
        }
    }
    Ok(())
}

/// An exclusive claim on one instance: a `flock` on `<base>/<instance>.lock`, held until drop
/// (the kernel releases it when the process dies, whatever the signal). The file holds the
/// holder's pid, for the refusal message.
#[derive(Debug)]
pub struct InstanceLock {
    _file: std::fs::File,
    path: PathBuf,
}

/// Why an instance could not be claimed.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// The runtime directory is unusable.
    #[error(transparent)]
    RuntimeDir(#[from] RuntimeDirError),
    /// Another process holds the claim.
    #[error("instance {instance:?} is in use: {holder} holds its lock {path}; stop it or choose another --instance")]
    Held {
        /// The instance.
        instance: String,
        /// Who holds it (`pid N` as written in the lock file, or `another process`).
        holder: String,
        /// The lock file.
        path: PathBuf,
    },
}

impl InstanceLock {
    /// Claim `instance` (a validated name) without waiting: fails at once if it is held.
    pub fn claim(instance: &str) -> Result<Self, LockError> {
        use std::io::{Read, Seek, Write};
        use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
        use std::os::unix::io::AsRawFd;
        let base = secure()?;
        let path = base.join(format!("{instance}.lock"));
        let io = |what, source| LockError::RuntimeDir(RuntimeDirError::Io { path: path.clone(), what, source });
        // The holder removes the file at the end; a claimant that opened the old file retries
        // until the file it locked is the one at the path.
        loop {
            let mut file = std::fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .mode(0o600)
                .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC)
                .open(&path)
                .map_err(|e| io("cannot open the lock file", e))?;
            // SAFETY: flock on a descriptor we own.
            if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
                let e = std::io::Error::last_os_error();
                if e.raw_os_error() != Some(libc::EWOULDBLOCK) {
                    return Err(io("cannot lock the lock file", e));
                }
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                let holder = match text.trim().parse::<u32>() {
                    Ok(pid) => format!("flexjoint process pid {pid}"),
                    Err(_) => "another process".to_owned(),
                };
                return Err(LockError::Held { instance: instance.to_owned(), holder, path });
            }
            let same = match (file.metadata(), std::fs::symlink_metadata(&path)) {
                (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev(),
                _ => false,
            };
            if !same {
                continue;
            }
            file.set_len(0).map_err(|e| io("cannot write the lock file", e))?;
            file.rewind().map_err(|e| io("cannot write the lock file", e))?;
            write!(file, "{}", std::process::id()).map_err(|e| io("cannot write the lock file", e))?;
            return Ok(Self { _file: file, path });
        }
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for InstanceLock {
    fn drop(&mut self) {
        // Still locked while it is removed: a waiting claimant sees the path change and retries.
        let _ = std::fs::remove_file(&self.path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn scratch(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("fj-rtdir-{}-{tag}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o700)).unwrap();
        d
    }

    #[test]
    fn a_missing_directory_is_created_owner_only() {
        let d = scratch("create");
        let p = d.join("base");
        check_dir(&p).unwrap();
        let m = std::fs::symlink_metadata(&p).unwrap();
        assert!(m.is_dir());
        assert_eq!(m.permissions().mode() & 0o777, 0o700);
        check_dir(&p).unwrap(); // and accepted again
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn links_foreign_owners_and_world_writable_directories_are_refused() {
        let d = scratch("hostile");
        let target = d.join("target");
        std::fs::create_dir(&target).unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o700)).unwrap();
        let link = d.join("link");
        std::os::unix::fs::symlink(&target, &link).unwrap();
        let e = check_dir(&link).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        let open = d.join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_dir(&open).unwrap_err().to_string();
        assert!(e.contains("others can write it"), "{e}");
        if euid() == 0 {
            let foreign = d.join("foreign");
            std::fs::create_dir(&foreign).unwrap();
            std::os::unix::fs::chown(&foreign, Some(65534), None).unwrap();
            let e = check_dir(&foreign).unwrap_err().to_string();
            assert!(e.contains("belongs to uid 65534"), "{e}");
        }
        let loose = d.join("loose");
        std::fs::create_dir(&loose).unwrap();
        std::fs::set_permissions(&loose, std::fs::Permissions::from_mode(0o777)).unwrap();
        let e = check_dir(&loose.join("base")).unwrap_err().to_string();
        assert!(e.contains("without the sticky bit"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn an_instance_is_claimed_once_until_its_lock_drops() {
        let name = format!("unit_lock_{}", std::process::id());
        let first = InstanceLock::claim(&name).unwrap();
        assert_eq!(std::fs::read_to_string(first.path()).unwrap(), std::process::id().to_string());
        let e = InstanceLock::claim(&name).unwrap_err().to_string();
        assert!(e.contains(&format!("pid {}", std::process::id())), "{e}");
        let path = first.path().to_owned();
        drop(first);
        assert!(!path.exists());
        drop(InstanceLock::claim(&name).unwrap());
    }
}
