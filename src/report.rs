//! Output files: written to a temporary file in the destination folder, then renamed, so a failed
//! run never leaves a partial file behind.

use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};

/// The name prefix of the temporary files written beside an output before it is renamed.
pub const TMP_PREFIX: &str = ".hevsweep-tmp-";

/// The environment variable of the fault-injection hook of a study's final write: `N` ends the
/// process at the N-th point of it (1-based), as a kill -9 there would. For the tests of the
/// clean-up order (tests/guards.rs, scripts/adversarial.sh); unset, the points do nothing.
pub const FAULT_ENV: &str = "HEVSWEEP_FAULT_AT";
/// The exit status of a process ended by the fault-injection hook.
pub const FAULT_EXIT: i32 = 99;

static FAULT_ARMED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static FAULT_COUNT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// Arms the fault points: from here on [`fault_point`] (and each [`write_atomic`], between its
/// temporary file and its rename) counts towards [`FAULT_ENV`].
pub fn arm_fault_points() {
    FAULT_ARMED.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// A point of the final write where the fault-injection hook may end the process (with
/// [`FAULT_EXIT`], no destructor run, like a kill: the lock file and temporary files stay).
pub fn fault_point(what: &str) {
    use std::sync::atomic::Ordering;
    if !FAULT_ARMED.load(Ordering::SeqCst) {
        return;
    }
    let Some(at) = std::env::var(FAULT_ENV)
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    else {
        return;
    };
    let n = FAULT_COUNT.fetch_add(1, Ordering::SeqCst) + 1;
    if n == at {
        eprintln!("{FAULT_ENV}={at}: ended at point {n} of the final write ({what})");
        std::process::exit(FAULT_EXIT);
    }
}

/// Writes `path` atomically with the bytes `fill` produces.
pub fn write_atomic(
    path: &Path,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    replaceable(path)?;
    let mut tmp = tempfile::Builder::new()
        .prefix(TMP_PREFIX)
        .tempfile_in(dir)
        .map_err(|e| Error::output(path, plain(&e)))?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w).map_err(|e| Error::output(path, e.to_string()))?;
        w.flush().map_err(|e| Error::output(path, e.to_string()))?;
    }
    fault_point(&format!("{} written, not yet renamed", path.display()));
    // A temporary file is created private (0600); the result is an ordinary output file.
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(tmp.path(), std::fs::Permissions::from_mode(0o644))
            .map_err(|e| Error::output(path, e.to_string()))?;
    }
    tmp.persist(path)
        .map_err(|e| Error::output(path, plain(&e.error)))?;
    Ok(())
}

/// Refuses an output path that holds anything but a regular file: the rename of an atomic write
/// would replace a device node (`/dev/null` given as an output), a FIFO, a socket, a folder or a
/// symbolic link itself, so none of them is ever written over.
pub fn replaceable(path: &Path) -> Result<()> {
    let Ok(m) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    let t = m.file_type();
    if t.is_file() {
        return Ok(());
    }
    Err(Error::output(
        path,
        format!(
            "is {}, not a regular file: it is never replaced by an output; give a file path",
            kind_of(&t)
        ),
    ))
}

/// What a non-regular file is, in words.
pub fn kind_of(t: &std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_fifo() {
            return "a FIFO (named pipe)";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a folder"
    } else if t.is_symlink() {
        "a symbolic link"
    } else if t.is_file() {
        "a regular file"
    } else {
        "not a regular file"
    }
}

/// An I/O error's reason without the path of the temporary file it may carry.
fn plain(e: &std::io::Error) -> String {
    match e.raw_os_error() {
        Some(code) => std::io::Error::from_raw_os_error(code).to_string(),
        None => e.kind().to_string(),
    }
}

/// Writes rows as CSV (header from the struct's field names), atomically.
pub fn write_csv<T: Serialize>(path: &Path, rows: &[T]) -> Result<()> {
    write_atomic(path, |w| {
        let mut c = csv::Writer::from_writer(w);
        for r in rows {
            c.serialize(r).map_err(std::io::Error::other)?;
        }
        c.flush()
    })
}

/// Creates the output folder (and its parents).
pub fn ensure_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| Error::output(dir, e.to_string()))
}
