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
//! Before anything is created in it or removed from it, [`secure`] checks the base, whichever
//! way it was chosen (`FLEXJOINT_RUNTIME_DIR` included): every directory above it, as given and as
//! resolved through any symbolic link, owned by root or the effective user and writable by nobody
//! else unless sticky (as `/tmp`), and every symbolic link on the way owned by root or the
//! effective user — so no other user can rename a component away and put their own in its place;
//! then the base itself created `rwx------` if missing and opened with `O_NOFOLLOW | O_DIRECTORY`
//! (a symbolic link is refused, never followed), owned by the effective user, writable by nobody
//! else.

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

/// Every directory and link above `path`, as given and as resolved, must be out of other users'
/// reach (module doc): checked before anything is created under them.
fn check_ancestors(path: &Path) -> Result<(), RuntimeDirError> {
    use std::os::unix::fs::MetadataExt;
    let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) else { return Ok(()) };
    let resolved = std::fs::canonicalize(parent).map_err(|source| RuntimeDirError::Io {
        path: parent.to_owned(),
        what: "cannot resolve the parent",
        source,
    })?;
    let me = euid();
    for dir in parent.ancestors().chain(resolved.ancestors()).filter(|d| !d.as_os_str().is_empty()) {
        let m = std::fs::symlink_metadata(dir).map_err(|source| RuntimeDirError::Io {
            path: dir.to_owned(),
            what: "cannot stat an ancestor",
            source,
        })?;
        let what = if m.file_type().is_symlink() { "symbolic link" } else { "ancestor" };
        if m.uid() != 0 && m.uid() != me {
            return Err(unsafe_dir(
                path,
                format!(
                    "its {what} {} belongs to uid {}, who could put another directory in its place",
                    dir.display(),
                    m.uid()
                ),
            ));
        }
        let sticky = m.mode() & 0o1000 != 0;
        if m.file_type().is_dir() && m.mode() & 0o022 != 0 && !sticky {
            let rel = if dir == parent { "parent" } else { "ancestor" };
            return Err(unsafe_dir(
                path,
                format!(
                    "its {rel} {} is writable by others without the sticky bit (mode {:o}): it could be replaced",
                    dir.display(),
                    m.mode() & 0o7777
                ),
            ));
        }
    }
    Ok(())
}

/// Check the directories above `path`, create `path` (`rwx------`) if missing, then check it
/// without following a link.
pub fn check_dir(path: &Path) -> Result<(), RuntimeDirError> {
    check_ancestors(path)?;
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

/// The path of `instance`'s launch lock (nothing checked or created).
pub fn lock_path(instance: &str) -> Result<PathBuf, RuntimeDirError> {
    Ok(base_path()?.join(format!("{instance}.lock")))
}

/// Remove `instance`'s lock file if no process holds it (a launch killed by SIGKILL leaves the
/// file; the kernel released its lock). Taken first, then unlinked while held, so a launch that
/// opens the old file meanwhile sees the path change and retries ([`InstanceLock::claim`]).
/// Returns whether a stale file was removed.
pub fn remove_stale_lock(instance: &str) -> Result<bool, RuntimeDirError> {
    use std::os::unix::fs::{MetadataExt, OpenOptionsExt};
    use std::os::unix::io::AsRawFd;
    let base = secure()?;
    let path = base.join(format!("{instance}.lock"));
    let Ok(file) = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC | libc::O_NONBLOCK)
        .open(&path)
    else {
        return Ok(false);
    };
    // SAFETY: flock on a descriptor we own.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        return Ok(false); // held: a launch runs
    }
    let same = match (file.metadata(), std::fs::symlink_metadata(&path)) {
        (Ok(a), Ok(b)) => a.ino() == b.ino() && a.dev() == b.dev() && a.is_file(),
        _ => false,
    };
    Ok(same && std::fs::remove_file(&path).is_ok())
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
        // Deeper: a loose ancestor two levels up is as bad as a loose parent.
        std::fs::create_dir(loose.join("mid")).unwrap();
        let e = check_dir(&loose.join("mid").join("base")).unwrap_err().to_string();
        assert!(e.contains("its ancestor") && e.contains("without the sticky bit"), "{e}");
        assert!(!loose.join("mid").join("base").exists(), "nothing created under a loose ancestor");
        std::fs::remove_dir_all(&d).unwrap();
    }

    /// Issue #25 item 7: `FLEXJOINT_RUNTIME_DIR` under another user's directory, or through their
    /// symbolic link, was accepted by root, who then deleted `<target>/rt/<inst>` through the link.
    /// Every ancestor, as given and as resolved, is held to the defaults' rules; nothing is created.
    #[test]
    fn a_base_under_another_users_directory_or_link_is_refused_before_anything_is_created() {
        if euid() != 0 {
            return; // needs a second owner: chown is root's (CI and this machine run as root)
        }
        let d = scratch("foreign_ancestor");
        // Another user's home-like directory (0755, theirs), and a base inside it.
        let theirs = d.join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        std::fs::set_permissions(&theirs, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).unwrap();
        let e = check_dir(&theirs.join("rt")).unwrap_err().to_string();
        assert!(e.contains(&format!("its ancestor {} belongs to uid 65534", theirs.display())), "{e}");
        assert!(!theirs.join("rt").exists());
        // Their symbolic link (in a directory of ours) to a directory of ours: refused too, as the
        // link could point elsewhere by the time we use it.
        let ours = d.join("ours");
        std::fs::create_dir(&ours).unwrap();
        let link = d.join("their_link");
        std::os::unix::fs::symlink(&ours, &link).unwrap();
        std::os::unix::fs::lchown(&link, Some(65534), Some(65534)).unwrap();
        let e = check_dir(&link.join("rt")).unwrap_err().to_string();
        assert!(e.contains("its symbolic link") && e.contains("belongs to uid 65534"), "{e}");
        assert!(!ours.join("rt").exists());
        // Our own link to our own directory: fine.
        let mine = d.join("my_link");
        std::os::unix::fs::symlink(&ours, &mine).unwrap();
        check_dir(&mine.join("rt")).unwrap();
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
