//! Gaussian-process regression with a squared-exponential ARD kernel.
//!
//! - [`kernel`]: the kernel and its hyperparameters.
//! - [`regression`]: a trained GP — predictive mean, latent variance and their input gradients.
//! - [`likelihood`]: the log marginal likelihood and its gradient in log-parameter space.
//! - [`fit`]: hyperparameter fitting by multi-start box-constrained BFGS on the likelihood.
//! - [`subset`]: which training points a predictive variance is conditioned on, when not all.
//! - [`error`]: why a GP could not be built, fitted or evaluated.
//! - [`bfgs`]: that optimiser (dense BFGS, active set, strong-Wolfe line search).

pub mod bfgs;
pub mod error;
pub mod fit;
pub mod kernel;
pub mod likelihood;
pub mod regression;
pub mod subset;

pub use error::GpError;
pub use fit::{fit, fit_from, FitOptions, FitReport, HyperBounds, StartOutcome};
pub use kernel::{GpHyperparameters, SeArd};
pub use likelihood::LmlEvaluator;
pub use regression::{Gp, GpWorkspace};
pub use subset::greedy_variance_subset;
