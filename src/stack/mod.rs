//! The three-process stack: the plant's control loop, the learner service and the policy
//! server, each a function the thin binaries in `bins/` call, plus the supervisor behind
//! `pvi run`. They talk over the iceoryx2 services of [`crate::ipc`].

pub mod check;
pub mod latency_probe;
pub mod learner_service;
pub mod plant_loop;
pub mod policy_server;
pub mod process;
pub mod supervisor;

pub use crate::stack_config::{PeerPolicy, RestartConfig, RestartPolicy, StackConfig};

use thiserror::Error;

/// The step number of a probe query: the policy server answers it with the safe action and
/// its model version, without running (or perturbing) the controller.
pub const PROBE_STEP: u32 = u32::MAX;

/// Why a stack process stopped with an error.
#[derive(Debug, Error)]
pub enum StackError {
    /// An iceoryx2 service failed.
    #[error(transparent)]
    Ipc(#[from] crate::ipc::IpcError),
    /// A peer process is missing, died, or sent what could not be used.
    #[error("{0}")]
    Peer(String),
    /// The run config could not be loaded or is invalid.
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// A child process could not be started.
    #[error("cannot start {}: {source}", program.display())]
    Spawn {
        /// The program.
        program: std::path::PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// The stack's binaries could not be found.
    #[error("{reason}")]
    Binaries {
        /// Which binary is missing where, and what to do.
        reason: String,
        /// The system's error, if one is behind it.
        #[source]
        source: Option<std::io::Error>,
    },
    /// More transitions to learn from than the learner's limit.
    #[error("{count} transitions to learn from, more than the learner's limit of {limit} (the dynamics fit's memory grows as their square); is {} from another run?", log.display())]
    TooManyTransitions {
        /// Transitions in the data set.
        count: usize,
        /// The limit.
        limit: usize,
        /// The log they came from.
        log: std::path::PathBuf,
    },
    /// The run ended without completing; its summary says so.
    #[error("{reason}; summary (completed: false) in {}", summary.display())]
    Incomplete {
        /// The first failure (which process, and its last error).
        reason: String,
        /// The summary file.
        summary: std::path::PathBuf,
    },
    /// The run ended without completing, and its summary could not be written.
    #[error("{reason}; and no summary: {source}")]
    IncompleteWithoutSummary {
        /// The first failure.
        reason: String,
        /// Why the summary could not be written.
        #[source]
        source: Box<StackError>,
    },
    /// The plant backend failed.
    #[error("plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
    /// The learner failed.
    #[error("learner: {0}")]
    Learn(#[from] crate::learn::LearnError),
    /// The run folder, or one of its files, could not be created, written or read.
    #[error(transparent)]
    RunDir(#[from] crate::run_dir::RunDirError),
    /// A file of the run folder could not be written or read.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
}

impl StackError {
    /// A file error naming the path.
    pub fn file(path: &std::path::Path, message: impl std::fmt::Display) -> Self {
        StackError::File {
            path: path.display().to_string(),
            message: message.to_string(),
        }
    }
}

/// Writes `value` as pretty JSON to `path`, atomically (see [`crate::run_dir::write_json`]).
pub fn write_json<T: serde::Serialize>(
    path: &std::path::Path,
    value: &T,
) -> Result<(), StackError> {
    Ok(crate::run_dir::write_json(path, value)?)
}

/// Reads the JSON file at `path`; `None` if it does not exist.
pub(crate) fn read_json<T: for<'de> serde::Deserialize<'de>>(
    path: &std::path::Path,
) -> Result<Option<T>, StackError> {
    Ok(crate::run_dir::read_json(path)?)
}

/// A transitions-log error as a file error (its message without the path, which the error
/// names already).
pub(crate) fn log_error(e: crate::data::log::LogError) -> StackError {
    let path = e.path().display().to_string();
    let text = e.to_string();
    let message = text
        .strip_prefix(&format!("{path}: "))
        .unwrap_or(&text)
        .to_string();
    StackError::File { path, message }
}
