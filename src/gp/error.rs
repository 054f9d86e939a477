//! Why a GP could not be built, fitted or evaluated.

use thiserror::Error;

/// Why a GP could not be built, fitted or evaluated.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum GpError {
    /// Inputs, targets or hyperparameters disagree in size.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// A value that must be finite (or positive) is not.
    #[error("invalid value: {0}")]
    InvalidValue(String),
    /// The GP needs at least one training point.
    #[error("no training data")]
    NoData,
    /// The kernel matrix stayed indefinite even with the largest jitter tried.
    #[error("kernel matrix is not positive definite even with jitter {jitter:e}")]
    NotPositiveDefinite {
        /// The largest jitter added to the diagonal.
        jitter: f64,
    },
}
