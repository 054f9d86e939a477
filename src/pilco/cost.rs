//! PILCO's saturating cost `c(x) = 1 − exp(−½ (x − t)ᵀ W (x − t))` and its expectation under a
//! Gaussian state `x ~ N(μ, Σ)`, in closed form:
//! `E[c] = 1 − |I + ΣW|^{−½} exp(−½ (μ − t)ᵀ W (I + ΣW)⁻¹ (μ − t))`, and its derivatives
//! with respect to `μ` and `Σ`.

use super::moments::MomentError;
use nalgebra::{DMatrix, DVector};

/// The cost's target `t` and weight matrix `W` (symmetric, positive semi-definite; PILCO's
/// `W = diag(1/width²)` on the entries that matter).
#[derive(Debug, Clone, PartialEq)]
pub struct SaturatingCost {
    /// The target state.
    pub target: DVector<f64>,
    /// The weight matrix.
    pub weight: DMatrix<f64>,
}

impl SaturatingCost {
    /// The cost at a state.
    pub fn at(&self, x: &[f64]) -> f64 {
        let d = DVector::from_column_slice(x) - &self.target;
        1.0 - (-0.5 * d.dot(&(&self.weight * &d))).exp()
    }
}

/// `E[c(x)]` for `x ~ N(mu, sigma)`.
pub fn expected_saturating_cost(
    cost: &SaturatingCost,
    mu: &[f64],
    sigma: &DMatrix<f64>,
) -> Result<f64, MomentError> {
    Ok(expected_saturating_cost_with_derivatives(cost, mu, sigma)?.value)
}

/// The expected cost and its derivatives with respect to the state's mean and covariance.
#[derive(Debug, Clone, PartialEq)]
pub struct ExpectedCost {
    /// `E[c(x)]`.
    pub value: f64,
    /// `∂E[c]/∂μ`, `D` entries.
    pub d_mean: DVector<f64>,
    /// `∂E[c]/∂Σ`, `D × D`, symmetric: `tr(d_cov · dΣ)` is the change for a symmetric `dΣ`
    /// (the convention of [`super::MomentDerivatives`]).
    pub d_cov: DMatrix<f64>,
}

/// `E[c(x)]` for `x ~ N(mu, sigma)` with its derivatives: with `e = 1 − E[c]`,
/// `Ŵ = W (I + ΣW)⁻¹` and `d = μ − t`, `∂E[c]/∂μ = e Ŵ d` and
/// `∂E[c]/∂Σ = ½ e (Ŵ − Ŵ d dᵀ Ŵ)`.
pub fn expected_saturating_cost_with_derivatives(
    cost: &SaturatingCost,
    mu: &[f64],
    sigma: &DMatrix<f64>,
) -> Result<ExpectedCost, MomentError> {
    let n = cost.target.len();
    if mu.len() != n || sigma.shape() != (n, n) || cost.weight.shape() != (n, n) {
        return Err(MomentError::Input(format!(
            "a state of {} entries, a covariance of {:?} and a weight of {:?} for a target of {n}",
            mu.len(),
            sigma.shape(),
            cost.weight.shape()
        )));
    }
    if mu
        .iter()
        .chain(sigma.iter())
        .chain(cost.weight.iter())
        .chain(cost.target.iter())
        .any(|v| !v.is_finite())
    {
        return Err(MomentError::Input("a non-finite entry".into()));
    }
    let s = DMatrix::<f64>::identity(n, n) + sigma * &cost.weight;
    let det = s.determinant();
    let s_inv = s
        .try_inverse()
        .filter(|_| det > 0.0)
        .ok_or_else(|| MomentError::Input("I + ΣW is singular".into()))?;
    let d = DVector::from_column_slice(mu) - &cost.target;
    let w_hat = &cost.weight * &s_inv;
    let w_hat = 0.5 * (&w_hat + w_hat.transpose());
    let e = (-0.5 * d.dot(&(&w_hat * &d))).exp() / det.sqrt();
    let wd = &w_hat * &d;
    Ok(ExpectedCost {
        value: 1.0 - e,
        d_mean: e * &wd,
        d_cov: 0.5 * e * (w_hat - &wd * wd.transpose()),
    })
}
