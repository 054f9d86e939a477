//! Recording and replay of a run of the stack.
//!
//! - [`topics`]: the topics of `recording.mcap`, their JSON messages and JSON Schemas.
//! - [`recorder`]: the recorder process (`pvi record`, or the fourth child of `pvi run`).
//! - [`replay`]: `pvi replay`, which checks that the controller reproduces the recorded actions.

pub mod recorder;
pub mod replay;
pub mod topics;

use std::path::{Path, PathBuf};

/// Why recording or replaying failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer or reader failed.
    #[error("{}: MCAP: {source}", path.display())]
    Mcap {
        /// The recording.
        path: PathBuf,
        /// The `mcap` crate's error.
        #[source]
        source: mcap::McapError,
    },
    /// A message could not be encoded or decoded.
    #[error("{what}: {source}")]
    Json {
        /// What was being encoded or decoded.
        what: String,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// The folder is not a run folder with what the replay needs.
    #[error("{}: {reason}", path.display())]
    NotARun {
        /// The folder or file.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// A recorded model could not be installed.
    #[error("recorded model: {0}")]
    Model(String),
    /// The iceoryx2 services could not be used.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// The run folder could not be read.
    #[error(transparent)]
    RunDir(#[from] crate::run_dir::RunDirError),
}

impl RecordError {
    fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    fn mcap(path: &Path, source: mcap::McapError) -> Self {
        Self::Mcap {
            path: path.to_path_buf(),
            source,
        }
    }

    fn json(what: &str, source: serde_json::Error) -> Self {
        Self::Json {
            what: what.to_string(),
            source,
        }
    }

    /// Whether the error is the user's (a folder that is not a run's, with no recording).
    pub fn is_usage(&self) -> bool {
        matches!(self, Self::NotARun { .. })
    }
}
