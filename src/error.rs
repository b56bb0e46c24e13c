//! The one error type of the library. Every input problem names the file and the field or line.

use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A problem with an input file: `file` is the path as given, `msg` names the field or line.
    #[error("{file}: {msg}")]
    Input { file: String, msg: String },
    /// An output that could not be written.
    #[error("cannot write {file}: {msg}")]
    Output { file: String, msg: String },
    /// A problem with a command-line value.
    #[error("{0}")]
    Usage(String),
    /// A GPU problem (no adapter, lost device, failed dispatch).
    #[error("gpu: {0}")]
    Device(String),
    /// A fault inside hevsweep (an invariant of its own data broken, a record it wrote that
    /// does not read back): a bug to report, not something the input can fix.
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    pub fn input(file: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Input {
            file: file.as_ref().display().to_string(),
            msg: msg.into(),
        }
    }
    pub fn output(file: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Output {
            file: file.as_ref().display().to_string(),
            msg: msg.into(),
        }
    }
}

pub type Result<T> = std::result::Result<T, Error>;
