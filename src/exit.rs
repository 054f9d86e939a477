//! How a binary ends: the error a command fails with ([`Failure`]) and its exit status: 0 on
//! success, 1 when the run fails, 2 for a usage or configuration error.

use std::error::Error;
use std::process::ExitCode;

/// Exit status of a command whose run failed (a plant, IPC, file or learner error).
pub const EXIT_FAILURE: u8 = 1;
/// Exit status of a command given a bad command line, config or run folder.
pub const EXIT_USAGE: u8 = 2;
/// The exit statuses, as each binary's `--help` shows them.
pub const EXIT_STATUS_HELP: &str = "Exit status:\n  0  success\n  1  the run failed (plant, IPC, file or learner error)\n  2  usage or configuration error: a bad argument, config key or value, or run folder (the message names it)";

/// A boxed error that can cross threads.
pub type BoxError = Box<dyn Error + Send + Sync + 'static>;

/// Why a command failed; the error is kept whole (its [`Error::source`] chain included).
#[derive(Debug, thiserror::Error)]
pub enum Failure {
    /// A bad command line, config or run folder (exit status 2).
    #[error(transparent)]
    Usage(BoxError),
    /// The run failed (exit status 1).
    #[error(transparent)]
    Runtime(BoxError),
}

/// An error with what was being done when it happened (`<context>: <error>`).
#[derive(Debug, thiserror::Error)]
#[error("{context}: {source}")]
pub struct Context {
    /// What was being done, or the file involved.
    pub context: String,
    /// The error.
    #[source]
    pub source: BoxError,
}

impl Failure {
    /// A usage or configuration error.
    pub fn usage(error: impl Into<BoxError>) -> Self {
        Failure::Usage(error.into())
    }

    /// A failure of the run.
    pub fn runtime(error: impl Into<BoxError>) -> Self {
        Failure::Runtime(error.into())
    }

    /// A failure of the run, with what was being done (`<context>: <error>`).
    pub fn runtime_in(context: impl std::fmt::Display, error: impl Into<BoxError>) -> Self {
        Failure::Runtime(Box::new(Context {
            context: context.to_string(),
            source: error.into(),
        }))
    }

    /// The exit status: [`EXIT_USAGE`] or [`EXIT_FAILURE`].
    pub fn status(&self) -> u8 {
        match self {
            Failure::Usage(_) => EXIT_USAGE,
            Failure::Runtime(_) => EXIT_FAILURE,
        }
    }

    /// Prints `<program>: <error>` on standard error and returns the exit code.
    pub fn report(&self, program: &str) -> ExitCode {
        eprintln!("{program}: {self}");
        ExitCode::from(self.status())
    }
}

impl From<crate::config::ConfigError> for Failure {
    fn from(e: crate::config::ConfigError) -> Self {
        Failure::usage(e)
    }
}

impl From<crate::run_dir::RunDirError> for Failure {
    fn from(e: crate::run_dir::RunDirError) -> Self {
        if e.is_usage() {
            Failure::usage(e)
        } else {
            Failure::runtime(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statuses_and_sources() {
        let io = std::io::Error::other("disk on fire");
        let f = Failure::runtime_in("model.json", io);
        assert_eq!(f.status(), EXIT_FAILURE);
        assert_eq!(f.to_string(), "model.json: disk on fire");
        // Transparent: the failure's source is the context's, the io error.
        assert_eq!(f.source().expect("io").to_string(), "disk on fire");
        let dir = std::env::temp_dir().join(format!("pvi-exit-{}", std::process::id()));
        let missing = crate::run_dir::RunDir::create(&dir, true).unwrap_err();
        assert_eq!(Failure::from(missing).status(), EXIT_USAGE);
        assert_eq!(
            Failure::usage("--max-transitions must be at least 1").status(),
            2
        );
    }
}
