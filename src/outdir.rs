//! The output folder of a command: an advisory lock held while the command writes there, and
//! the temporary files that a killed run left behind.
//!
//! The lock is `DIR/.hevsweep.lock`, locked (`File::try_lock`: `flock(2)` on Unix) for the life of the [`Lock`] and
//! holding a line that names its holder (process id, host, start time, command line). A second
//! process finds the lock taken, reads that line and refuses at once, before it writes anything.
//! The lock goes with the process, so a killed run leaves no stale lock: its file is reused by
//! the next run. Temporary files ([`report::write_atomic`](crate::report::write_atomic)) are
//! named with [`TMP_PREFIX`]; the holder of the lock removes those a killed run left.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The lock file inside an output folder.
pub const LOCK: &str = ".hevsweep.lock";
pub use crate::report::TMP_PREFIX;
/// The longest holder line read back from a lock file.
const HOLDER_MAX: u64 = 4096;

/// The lock on an output folder; dropping it removes the lock file and releases the lock.
#[derive(Debug)]
pub struct Lock {
    file: File,
    path: PathBuf,
}

impl Lock {
    /// Takes the lock of `dir` (which must exist), or fails naming the process that holds it.
    pub fn acquire(dir: &Path) -> Result<Lock> {
        let path = dir.join(LOCK);
        // A holder may remove the file between our open and our lock: then the lock we got is on
        // a file nobody else can see, and we try again on the path's new file.
        for _ in 0..8 {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| Error::output(&path, e.to_string()))?;
            if !try_lock(&file).map_err(|e| Error::output(&path, e.to_string()))? {
                let mut holder = String::new();
                let _ = (&file).take(HOLDER_MAX).read_to_string(&mut holder);
                let holder = holder.trim();
                return Err(Error::Usage(format!(
                    "{} is in use by another hevsweep process ({}): wait for it to finish, or choose another output folder",
                    dir.display(),
                    if holder.is_empty() { "holder unknown" } else { holder }
                )));
            }
            if !same_file(&file, &path) {
                continue;
            }
            let line = holder_line();
            let write = |f: &mut File| -> std::io::Result<()> {
                f.set_len(0)?;
                f.seek(SeekFrom::Start(0))?;
                f.write_all(line.as_bytes())?;
                f.flush()
            };
            write(&mut file).map_err(|e| Error::output(&path, e.to_string()))?;
            return Ok(Lock { file, path });
        }
        Err(Error::output(
            &path,
            "the lock file keeps being replaced by another process",
        ))
    }

    /// The lock of a folder that is only read (a merge's shard folders): [`Lock::acquire`],
    /// except where no file can be created in the folder (read-only storage, another user's
    /// folder). Then its lock file, if there is one, is locked through a read-only handle (a
    /// writer still holding it is noticed), and nothing is created or removed there; without a
    /// lock file no hevsweep process writes there.
    pub fn for_reading(dir: &Path) -> Result<Option<Lock>> {
        let path = dir.join(LOCK);
        let probe = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path);
        match probe {
            Ok(_) => Lock::acquire(dir).map(Some),
            Err(e) if cannot_create(&e) => {
                let Ok(file) = File::open(&path) else {
                    return Ok(None);
                };
                if !try_lock(&file).map_err(|e| Error::input(&path, e.to_string()))? {
                    return Err(Error::Usage(format!(
                        "{} is in use by another hevsweep process: wait for it to finish",
                        dir.display()
                    )));
                }
                // Held until the process ends (a merge is short); the file is not ours.
                std::mem::forget(file);
                Ok(None)
            }
            Err(e) => Err(Error::output(&path, e.to_string())),
        }
    }

    /// The folder's lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Removed while still held, so that no other process can take a lock on a file that is
        // about to go (it would find the path's file changed and start again).
        let _ = std::fs::remove_file(&self.path);
        let _ = &self.file;
    }
}

/// Takes `f`'s exclusive lock without waiting: false when another handle holds it (`flock(2)`
/// on Unix, `LockFileEx` on Windows, through std).
fn try_lock(f: &File) -> std::io::Result<bool> {
    match f.try_lock() {
        Ok(()) => Ok(true),
        Err(std::fs::TryLockError::WouldBlock) => Ok(false),
        Err(std::fs::TryLockError::Error(e)) => Err(e),
    }
}

#[cfg(unix)]
fn same_file(f: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (f.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_f: &File, path: &Path) -> bool {
    path.exists()
}

/// "pid N on HOST since UNIX-TIME: COMMAND LINE".
fn holder_line() -> String {
    let since = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let args: Vec<String> = std::env::args().collect();
    format!(
        "pid {} on {} since unix time {since}: {}\n",
        std::process::id(),
        hostname(),
        args.join(" ")
    )
}

#[cfg(unix)]
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if r != 0 {
        return "an unknown host".into();
    }
    let n = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[cfg(not(unix))]
fn hostname() -> String {
    "this host".into()
}

/// Removes the temporary files a killed run left in `dir` (call it holding the folder's lock);
/// returns how many it removed.
pub fn remove_stale_temp_files(dir: &Path) -> Result<usize> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => return Err(Error::output(dir, e.to_string())),
    };
    let mut n = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        if name.to_string_lossy().starts_with(TMP_PREFIX)
            && entry.file_type().is_ok_and(|t| t.is_file())
        {
            std::fs::remove_file(entry.path())
                .map_err(|e| Error::output(entry.path(), e.to_string()))?;
            n += 1;
        }
    }
    Ok(n)
}

/// Whether an error creating a file says the folder cannot be written (read-only storage, or no
/// permission), as opposed to a folder that is missing.
fn cannot_create(e: &std::io::Error) -> bool {
    #[cfg(unix)]
    if e.raw_os_error() == Some(libc::EROFS) {
        return true;
    }
    e.kind() == std::io::ErrorKind::PermissionDenied
}

/// `dir` as an output folder: a folder, or nothing yet (then created with its parents); a
/// dangling symbolic link or a file there is refused with what it is.
pub fn ensure_folder(dir: &Path) -> Result<()> {
    if let Ok(m) = std::fs::symlink_metadata(dir) {
        if m.file_type().is_symlink() && std::fs::metadata(dir).is_err() {
            let to = std::fs::read_link(dir)
                .map(|t| t.display().to_string())
                .unwrap_or_else(|_| "?".into());
            return Err(Error::output(
                dir,
                format!("is a symbolic link to {to}, which does not exist: create the folder it names, or choose another output folder"),
            ));
        }
        if !std::fs::metadata(dir).is_ok_and(|m| m.is_dir()) {
            return Err(Error::output(
                dir,
                "exists and is not a folder: an output folder is a folder (choose another --out)",
            ));
        }
    }
    crate::report::ensure_dir(dir)
}

/// Creates `dir` (and its parents), takes its lock and removes stale temporary files.
pub fn open(dir: &Path) -> Result<Lock> {
    ensure_folder(dir)?;
    let lock = Lock::acquire(dir)?;
    remove_stale_temp_files(dir)?;
    Ok(lock)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_is_refused_naming_the_holder_and_released_on_drop() {
        let d = tempfile::tempdir().unwrap();
        let a = Lock::acquire(d.path()).unwrap();
        let e = Lock::acquire(d.path()).unwrap_err().to_string();
        assert!(e.contains("in use"), "{e}");
        assert!(
            e.contains(&format!("pid {}", std::process::id())),
            "the holder is named: {e}"
        );
        drop(a);
        assert!(
            !d.path().join(LOCK).exists(),
            "the lock file goes with the lock"
        );
        let _b = Lock::acquire(d.path()).unwrap();
    }

    /// A folder where nothing can be created (sysfs refuses even root) is read without a lock
    /// file written there; a writable one gets the ordinary lock.
    #[test]
    fn a_read_only_folder_is_read_without_writing_a_lock() {
        let sys = Path::new("/sys");
        if sys.is_dir() && std::fs::File::create(sys.join(LOCK)).is_err() {
            assert!(Lock::for_reading(sys).unwrap().is_none());
            assert!(!sys.join(LOCK).exists());
        } else {
            eprintln!("no read-only folder at /sys here: that half is not exercised");
        }
        let d = tempfile::tempdir().unwrap();
        let l = Lock::for_reading(d.path()).unwrap();
        assert!(l.is_some() && d.path().join(LOCK).exists());
        let e = Lock::acquire(d.path()).unwrap_err().to_string();
        assert!(e.contains("in use"), "{e}");
    }

    #[test]
    fn stale_temporary_files_are_removed_and_nothing_else() {
        let d = tempfile::tempdir().unwrap();
        std::fs::write(d.path().join(format!("{TMP_PREFIX}abc")), b"x").unwrap();
        std::fs::write(d.path().join("results.csv"), b"y").unwrap();
        let _l = open(d.path()).unwrap();
        assert!(!d.path().join(format!("{TMP_PREFIX}abc")).exists());
        assert!(d.path().join("results.csv").exists());
    }
}
