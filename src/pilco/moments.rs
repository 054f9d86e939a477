//! Moment matching through Gaussian processes with squared-exponential ARD kernels, the
//! prediction step of PILCO (Deisenroth & Rasmussen, 2011): for an uncertain input
//! `x ~ N(μ, Σ)` and GPs `f_1 … f_E` conditioned on the same training inputs, the exact mean and
//! covariance of `f(x)` (over both the input's and the GPs' uncertainty) and the input–output
//! covariance `Cov[x, f(x)]`. A building block of the PILCO learner (issue 16); not yet used by
//! the stack.
//!
//! With `ν_i = x_i − μ`, `Λ_a = diag(ℓ_a²)`, `α_a²` the signal variance and
//! `β_a = (K_a + σ_a² I)⁻¹ y_a`:
//! - `E[f_a] = β_aᵀ q_a`, `q_ai = α_a² |ΣΛ_a⁻¹ + I|^{−½} exp(−½ ν_iᵀ(Σ + Λ_a)⁻¹ν_i)`;
//! - `Cov[x, f_a] = Σ_i β_ai q_ai Σ(Σ + Λ_a)⁻¹ν_i`;
//! - `E[m_a m_b] = β_aᵀ Q_ab β_b`, `Q_ab,ij = k_a(x_i, μ) k_b(x_j, μ) |R|^{−½}
//!   exp(½ z_ijᵀ R⁻¹ Σ z_ij)`, `R = Σ(Λ_a⁻¹ + Λ_b⁻¹) + I`, `z_ij = Λ_a⁻¹ν_i + Λ_b⁻¹ν_j`;
//! - `Var[f_a]` adds the expected latent variance `α_a² − tr((K_a + σ_a² I)⁻¹ Q_aa)`.

use crate::gp::Gp;
use nalgebra::{DMatrix, DVector};
use thiserror::Error;

/// Why a moment-matched prediction could not be made.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MomentError {
    /// No GPs, or GPs whose training inputs differ.
    #[error("moment matching needs GPs on the same training inputs: {0}")]
    Inputs(String),
    /// The input's mean or covariance has the wrong size, is not finite, or is not a covariance.
    #[error("input distribution: {0}")]
    Input(String),
}

/// The moments of an output `y(x)` for a Gaussian input `x ~ N(μ, Σ)`: the GPs' predictions
/// ([`predict_moments`]) or a squashed action ([`super::squash_moments`]).
#[derive(Debug, Clone, PartialEq)]
pub struct MomentPrediction {
    /// `E[y]`, `E` entries (one per GP).
    pub mean: DVector<f64>,
    /// `Cov[y]`, `E × E`.
    pub cov: DMatrix<f64>,
    /// `Cov[x, y]`, `D × E`.
    pub input_cov: DMatrix<f64>,
}

/// The moments of the GPs' predictions at `x ~ N(mu, sigma)`.
pub fn predict_moments(
    gps: &[&Gp],
    mu: &[f64],
    sigma: &DMatrix<f64>,
) -> Result<MomentPrediction, MomentError> {
    let first = gps
        .first()
        .ok_or_else(|| MomentError::Inputs("no GPs".into()))?;
    let (d, n) = (first.input_dim(), first.len());
    for (a, gp) in gps.iter().enumerate() {
        if gp.input_dim() != d || gp.inputs() != first.inputs() {
            return Err(MomentError::Inputs(format!(
                "GP {a} is conditioned on other inputs than GP 0"
            )));
        }
    }
    if mu.len() != d || sigma.nrows() != d || sigma.ncols() != d {
        return Err(MomentError::Input(format!(
            "mean of {} and covariance of {}x{} entries for {d} input dimensions",
            mu.len(),
            sigma.nrows(),
            sigma.ncols()
        )));
    }
    if mu.iter().chain(sigma.iter()).any(|v| !v.is_finite()) {
        return Err(MomentError::Input("a non-finite entry".into()));
    }
    if (sigma - sigma.transpose()).amax() > 1e-12 * sigma.amax().max(1.0)
        || sigma.clone().cholesky().is_none() && sigma.amax() > 0.0
    {
        return Err(MomentError::Input(
            "the covariance is not symmetric positive semi-definite".into(),
        ));
    }
    let e = gps.len();
    let x = DMatrix::from_row_slice(n, d, first.inputs());
    let mu_v = DVector::from_column_slice(mu);
    // ν_i as rows.
    let nu = DMatrix::from_fn(n, d, |i, j| x[(i, j)] - mu_v[j]);
    let identity = DMatrix::<f64>::identity(d, d);
    let inverse_lengths2 = |gp: &Gp| -> DVector<f64> {
        DVector::from_iterator(
            d,
            gp.hyperparameters()
                .lengthscales
                .iter()
                .map(|l| 1.0 / (l * l)),
        )
    };
    let signal_var = |gp: &Gp| gp.hyperparameters().signal_std.powi(2);
    let inverse = |m: DMatrix<f64>, what: &str| -> Result<DMatrix<f64>, MomentError> {
        m.try_inverse()
            .ok_or_else(|| MomentError::Input(format!("{what} is singular")))
    };

    let mut mean = DVector::zeros(e);
    let mut input_cov = DMatrix::zeros(d, e);
    // k_a(x_i, μ) per GP, for the covariance.
    let mut k_at_mu = DMatrix::zeros(n, e);
    for (a, gp) in gps.iter().enumerate() {
        let il = inverse_lengths2(gp);
        let lambda = DMatrix::from_diagonal(&il.map(|v| 1.0 / v));
        let s_plus_l_inv = inverse(sigma + &lambda, "Σ + Λ")?;
        let det = (sigma * DMatrix::from_diagonal(&il) + &identity).determinant();
        let scale = signal_var(gp) / det.sqrt();
        let beta = gp.alpha();
        let mut acc = DVector::<f64>::zeros(d);
        for i in 0..n {
            let nu_i = nu.row(i).transpose();
            let t = &s_plus_l_inv * &nu_i;
            let q = scale * (-0.5 * nu_i.dot(&t)).exp();
            mean[a] += beta[i] * q;
            acc += (beta[i] * q) * &t;
            let m = nu_i.component_mul(&il).dot(&nu_i);
            k_at_mu[(i, a)] = signal_var(gp) * (-0.5 * m).exp();
        }
        input_cov.set_column(a, &(sigma * acc));
    }

    let mut cov = DMatrix::zeros(e, e);
    for a in 0..e {
        let il_a = inverse_lengths2(gps[a]);
        for b in a..e {
            let il_b = inverse_lengths2(gps[b]);
            let r = sigma * DMatrix::from_diagonal(&(&il_a + &il_b)) + &identity;
            let r_det = r.determinant();
            let r_inv_s = inverse(r, "R")? * sigma;
            let mut q = DMatrix::zeros(n, n);
            for i in 0..n {
                let za = nu.row(i).transpose().component_mul(&il_a);
                for j in 0..n {
                    let z = &za + nu.row(j).transpose().component_mul(&il_b);
                    q[(i, j)] = k_at_mu[(i, a)] * k_at_mu[(j, b)] / r_det.sqrt()
                        * (0.5 * z.dot(&(&r_inv_s * &z))).exp();
                }
            }
            let (beta_a, beta_b) = (gps[a].alpha(), gps[b].alpha());
            let mut c = beta_a.dot(&(&q * beta_b)) - mean[a] * mean[b];
            if a == b {
                c += signal_var(gps[a]) - (k_inverse(gps[a]) * &q).trace();
            }
            cov[(a, b)] = c;
            cov[(b, a)] = c;
        }
    }
    Ok(MomentPrediction {
        mean,
        cov,
        input_cov,
    })
}

/// `(K + σn² I)⁻¹` of `gp`, from its Cholesky factor.
fn k_inverse(gp: &Gp) -> DMatrix<f64> {
    let n = gp.len();
    let l = DMatrix::from_fn(n, n, |i, j| if j <= i { gp.factor_row(i)[j] } else { 0.0 });
    let l_inv = l
        .solve_lower_triangular(&DMatrix::identity(n, n))
        .unwrap_or_else(|| DMatrix::zeros(n, n));
    l_inv.transpose() * l_inv
}
