//! The three-process stack: the plant's control loop, the learner service and the policy
//! server, each a function the thin binaries in `bins/` call, plus the supervisor behind
//! `pvi run`. They talk over the iceoryx2 services of [`crate::ipc`].

pub mod check;
mod child_events;
pub mod latency_probe;
pub mod learner_service;
pub mod lifecycle;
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
    /// A message could not be put on the wire (a state, action or transition the fixed-size
    /// payload cannot hold).
    #[error("{what} not sendable: {source}")]
    NotSendable {
        /// Which message.
        what: &'static str,
        /// Why not.
        #[source]
        source: crate::ipc::PayloadError,
    },
    /// No policy server answered the plant's probe queries.
    #[error("no policy server on `{service}`{}", no_server_detail(*.waited_s, reason))]
    NoPolicyServer {
        /// The announcement service it looked for.
        service: String,
        /// Seconds waited (`None`: `stack.on_missing_peer = "fail"`, it did not wait).
        waited_s: Option<f64>,
        /// What the last attempt met.
        reason: String,
    },
    /// The policy server did not answer with a model that new in time.
    #[error(
        "the policy server did not answer with model version {version} within {timeout_s:.0} s"
    )]
    NoPolicyModel {
        /// The model version waited for.
        version: u64,
        /// Seconds waited.
        timeout_s: f64,
    },
    /// The learner did not publish a model that new in time.
    #[error("no model version {wanted} from the learner after {timeout_s:.0} s (latest seen: {latest}); is `learner` running?")]
    NoModel {
        /// The model version waited for.
        wanted: u64,
        /// The newest version seen.
        latest: u64,
        /// Seconds waited.
        timeout_s: f64,
    },
    /// A stop was asked for while waiting for a peer.
    #[error("stopped while waiting for {waiting_for}")]
    StoppedWaiting {
        /// What was waited for.
        waiting_for: &'static str,
    },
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
    /// The supervisor could not listen for stop signals.
    #[error("cannot watch for stop signals: {0}")]
    Signals(#[source] std::io::Error),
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
    /// A file of the run folder could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// Room for the run's summary could not be set aside in the run folder.
    #[error("{}: cannot set room aside: {source}", path.display())]
    Reserve {
        /// The folder.
        path: std::path::PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A transitions log could not be read or written (the error names the file).
    #[error(transparent)]
    Log(#[from] crate::data::log::LogError),
    /// A transitions file could not be written (the error names the file).
    #[error(transparent)]
    Transitions(#[from] crate::data::transitions::TransitionsError),
    /// A transition read from a log was refused.
    #[error("{}: {source}", path.display())]
    LogEntry {
        /// The log.
        path: std::path::PathBuf,
        /// Why it was refused.
        #[source]
        source: crate::data::transitions::TransitionsError,
    },
}

/// The end of [`StackError::NoPolicyServer`]'s message: how long it waited and what it met, or
/// what to do when it was not to wait.
fn no_server_detail(waited_s: Option<f64>, reason: &str) -> String {
    match waited_s {
        Some(s) => format!(" after {s:.0} s ({reason})"),
        None => format!(
            " ({reason}); start `policy --config …` first, or set stack.on_missing_peer = \"wait\""
        ),
    }
}

impl StackError {
    /// An I/O error on the file at `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        StackError::Io {
            path: path.to_path_buf(),
            source,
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
