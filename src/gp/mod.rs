//! Gaussian-process regression with a squared-exponential ARD kernel.
//!
//! - [`kernel`]: the kernel and its hyperparameters.
//! - [`regression`]: a trained GP — predictive mean, latent variance and their input gradients.
//! - [`likelihood`]: the log marginal likelihood and its gradient in log-parameter space.
//! - [`fit`]: hyperparameter fitting by multi-start box-constrained BFGS on the likelihood.
//! - [`bfgs`]: that optimiser (dense BFGS, active set, strong-Wolfe line search).

pub mod bfgs;
pub mod fit;
pub mod kernel;
pub mod likelihood;
pub mod regression;

pub use fit::{fit, fit_from, FitOptions, FitReport, HyperBounds, StartOutcome};
pub use kernel::{GpHyperparameters, SeArd};
pub use likelihood::LmlEvaluator;
pub use regression::{Gp, GpWorkspace};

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
