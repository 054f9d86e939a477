//! The squared-exponential ARD kernel `k(x,x') = σf² exp(−½ Σ_d (x_d − x'_d)² / ℓ_d²)`.

use super::error::GpError;
use serde::{Deserialize, Serialize};

/// Hyperparameters of an SE-ARD kernel with Gaussian observation noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpHyperparameters {
    /// One lengthscale `ℓ_d` per input dimension.
    pub lengthscales: Vec<f64>,
    /// Signal standard deviation `σf`.
    pub signal_std: f64,
    /// Observation-noise standard deviation `σn`.
    pub noise_std: f64,
}

impl GpHyperparameters {
    /// Number of input dimensions.
    pub fn input_dim(&self) -> usize {
        self.lengthscales.len()
    }

    /// Log-space parameter vector `(log ℓ_1..log ℓ_D, log σf, log σn)`.
    pub fn to_log_params(&self) -> Vec<f64> {
        let mut p: Vec<f64> = self.lengthscales.iter().map(|l| l.ln()).collect();
        p.push(self.signal_std.ln());
        p.push(self.noise_std.ln());
        p
    }

    /// Hyperparameters from a log-space vector `(log ℓ_1..log ℓ_D, log σf, log σn)`.
    pub fn from_log_params(p: &[f64]) -> Self {
        let d = p.len() - 2;
        Self {
            lengthscales: p[..d].iter().map(|v| v.exp()).collect(),
            signal_std: p[d].exp(),
            noise_std: p[d + 1].exp(),
        }
    }

    /// Checks that every value is finite and positive and that there are `dim` lengthscales.
    pub fn validate(&self, dim: usize) -> Result<(), GpError> {
        if self.lengthscales.len() != dim {
            return Err(GpError::Dimension(format!(
                "{} lengthscales for {dim} inputs",
                self.lengthscales.len()
            )));
        }
        for (i, l) in self.lengthscales.iter().enumerate() {
            if !(l.is_finite() && *l > 0.0) {
                return Err(GpError::InvalidValue(format!("lengthscales[{i}] = {l}")));
            }
        }
        if !(self.signal_std.is_finite() && self.signal_std > 0.0) {
            return Err(GpError::InvalidValue(format!(
                "signal_std = {}",
                self.signal_std
            )));
        }
        if !(self.noise_std.is_finite() && self.noise_std >= 0.0) {
            return Err(GpError::InvalidValue(format!(
                "noise_std = {}",
                self.noise_std
            )));
        }
        Ok(())
    }
}

/// An SE-ARD kernel ready to evaluate: inverse squared lengthscales and signal variance.
#[derive(Debug, Clone, PartialEq)]
pub struct SeArd {
    inv_len2: Vec<f64>,
    signal_var: f64,
}

impl SeArd {
    /// The kernel of the given hyperparameters (the noise term is not part of it).
    pub fn new(hyper: &GpHyperparameters) -> Self {
        Self {
            inv_len2: hyper.lengthscales.iter().map(|l| 1.0 / (l * l)).collect(),
            signal_var: hyper.signal_std * hyper.signal_std,
        }
    }

    /// `σf²`, the kernel's value at zero distance.
    pub fn signal_var(&self) -> f64 {
        self.signal_var
    }

    /// `1/ℓ_d²` per input dimension.
    pub fn inv_len2(&self) -> &[f64] {
        &self.inv_len2
    }

    /// `k(a, b)`.
    #[inline]
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let mut r = 0.0;
        for ((x, y), w) in a.iter().zip(b).zip(&self.inv_len2) {
            let d = x - y;
            r += d * d * w;
        }
        self.signal_var * (-0.5 * r).exp()
    }
}
