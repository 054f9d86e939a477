//! Log marginal likelihood of a GP and its gradient with respect to the log hyperparameters.
//!
//! `L = −½ yᵀ K_y⁻¹ y − Σ log diag(chol K_y) − (n/2) log 2π` and
//! `∂L/∂θ = ½ tr((ααᵀ − K_y⁻¹) ∂K_y/∂θ)` for `θ = (log ℓ, log σf, log σn)` — the same quantity
//! as scikit-learn's `GaussianProcessRegressor.log_marginal_likelihood` for the kernel
//! `ConstantKernel(σf²) * RBF(ℓ) + WhiteKernel(σn²)`, with the gradient taken in std-dev logs.

use super::GpError;
use nalgebra::{Cholesky, DMatrix, DVector};

/// Jitter schedule (relative to `σf²`) tried when a Cholesky factorisation fails.
pub(crate) const JITTER_STEPS: [f64; 7] = [0.0, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5];

/// Evaluates the log marginal likelihood of one data set for many hyperparameter vectors.
///
/// The pairwise squared input differences are computed once, so each evaluation costs one
/// kernel-matrix fill, one Cholesky factorisation and (for the gradient) one inverse.
#[derive(Debug, Clone)]
pub struct LmlEvaluator {
    n: usize,
    dim: usize,
    /// Squared differences per dimension for every pair `i < j`, pair-major.
    sq_diff: Vec<f64>,
    targets: DVector<f64>,
}

impl LmlEvaluator {
    /// An evaluator for `n` inputs of dimension `dim` (row-major in `inputs`) and their targets.
    pub fn new(inputs: &[f64], dim: usize, targets: &[f64]) -> Result<Self, GpError> {
        let n = targets.len();
        if n == 0 {
            return Err(GpError::NoData);
        }
        if dim == 0 || inputs.len() != n * dim {
            return Err(GpError::Dimension(format!(
                "{} input values for {n} targets of dimension {dim}",
                inputs.len()
            )));
        }
        if let Some(i) = inputs.iter().position(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue(format!(
                "input row {} column {} is {}",
                i / dim,
                i % dim,
                inputs[i]
            )));
        }
        if let Some(i) = targets.iter().position(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue(format!(
                "target {i} is {}",
                targets[i]
            )));
        }
        let mut sq_diff = Vec::with_capacity(n * (n - 1) / 2 * dim);
        for i in 0..n {
            for j in (i + 1)..n {
                for d in 0..dim {
                    let diff = inputs[i * dim + d] - inputs[j * dim + d];
                    sq_diff.push(diff * diff);
                }
            }
        }
        Ok(Self {
            n,
            dim,
            sq_diff,
            targets: DVector::from_column_slice(targets),
        })
    }

    /// Number of log parameters: one per input, then signal and noise.
    pub fn param_count(&self) -> usize {
        self.dim + 2
    }

    /// The log marginal likelihood at `log_params`, and its gradient into `grad` when given.
    ///
    /// A kernel matrix that is not positive definite is retried with growing jitter on the
    /// diagonal; the value is then that of the jittered matrix.
    pub fn eval(&self, log_params: &[f64], grad: Option<&mut [f64]>) -> Result<f64, GpError> {
        let (n, dim) = (self.n, self.dim);
        if log_params.len() != dim + 2 {
            return Err(GpError::Dimension(format!(
                "{} log parameters for {dim} inputs",
                log_params.len()
            )));
        }
        let half_inv_len2: Vec<f64> = log_params[..dim]
            .iter()
            .map(|l| 0.5 * (-2.0 * l).exp())
            .collect();
        let signal_var = (2.0 * log_params[dim]).exp();
        let noise_var = (2.0 * log_params[dim + 1]).exp();
        if !signal_var.is_finite()
            || !noise_var.is_finite()
            || half_inv_len2.iter().any(|v| !v.is_finite())
        {
            return Err(GpError::InvalidValue("log parameters overflow".into()));
        }

        let mut kf = DMatrix::<f64>::zeros(n, n);
        let mut p = 0;
        for i in 0..n {
            kf[(i, i)] = signal_var;
            for j in (i + 1)..n {
                let mut r = 0.0;
                for d in 0..dim {
                    r += self.sq_diff[p * dim + d] * half_inv_len2[d];
                }
                let k = signal_var * (-r).exp();
                kf[(i, j)] = k;
                kf[(j, i)] = k;
                p += 1;
            }
        }
        let chol = cholesky_with_jitter(&kf, noise_var, signal_var)?;
        let alpha = chol.solve(&self.targets);
        let l = chol.l_dirty();
        let log_det_half: f64 = (0..n).map(|i| l[(i, i)].ln()).sum();
        let lml = -0.5 * self.targets.dot(&alpha)
            - log_det_half
            - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();

        if let Some(grad) = grad {
            // W = ααᵀ − K_y⁻¹; ∂L/∂θ = ½ Σ_ij W_ij ∂K_ij/∂θ.
            let k_inv = chol.inverse();
            grad.iter_mut().for_each(|g| *g = 0.0);
            let mut trace_w = 0.0;
            let mut signal_term = 0.0;
            let mut p = 0;
            for i in 0..n {
                let w_ii = alpha[i] * alpha[i] - k_inv[(i, i)];
                trace_w += w_ii;
                signal_term += w_ii * signal_var;
                for j in (i + 1)..n {
                    let w_ij = alpha[i] * alpha[j] - k_inv[(i, j)];
                    let wk = w_ij * kf[(i, j)];
                    // Both triangles: factor 2, cancelled against the ½ of the formula.
                    signal_term += 2.0 * wk;
                    for d in 0..dim {
                        // ∂K_ij/∂log ℓ_d = K_ij (x_id − x_jd)² / ℓ_d².
                        grad[d] += wk * self.sq_diff[p * dim + d] * 2.0 * half_inv_len2[d];
                    }
                    p += 1;
                }
            }
            // ∂K/∂log σf = 2 K_f, ∂K/∂log σn = 2 σn² I, each times ½.
            grad[dim] = signal_term;
            grad[dim + 1] = noise_var * trace_w;
        }
        Ok(lml)
    }
}

/// Factorises `K_f + σn² I`, adding jitter (relative to `σf²`) while the factorisation fails.
pub(crate) fn cholesky_with_jitter(
    kf: &DMatrix<f64>,
    noise_var: f64,
    signal_var: f64,
) -> Result<Cholesky<f64, nalgebra::Dyn>, GpError> {
    let mut last = 0.0;
    for step in JITTER_STEPS {
        let jitter = step * signal_var;
        last = jitter;
        let mut k = kf.clone();
        for i in 0..k.nrows() {
            k[(i, i)] += noise_var + jitter;
        }
        if let Some(c) = Cholesky::new(k) {
            let l = c.l_dirty();
            if (0..l.nrows()).all(|i| l[(i, i)].is_finite() && l[(i, i)] > 0.0) {
                return Ok(c);
            }
        }
    }
    Err(GpError::NotPositiveDefinite { jitter: last })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::{Gp, GpHyperparameters, GpWorkspace};

    /// `K` of three copies of one point: rank one, so its plain Cholesky fails.
    fn singular() -> DMatrix<f64> {
        DMatrix::from_element(3, 3, 4.0)
    }

    #[test]
    fn a_singular_kernel_matrix_is_factorised_with_the_smallest_jitter_that_works() {
        assert!(Cholesky::new(singular()).is_none(), "the oracle must fail");
        let chol = cholesky_with_jitter(&singular(), 0.0, 4.0).unwrap();
        let l = chol.l();
        let rebuilt = &l * l.transpose();
        // The first non-zero step, 1e-10 σf², on the diagonal and nothing else.
        let expected = singular() + DMatrix::identity(3, 3) * (1e-10 * 4.0);
        assert!((rebuilt - expected).abs().max() < 1e-12);
    }

    #[test]
    fn a_matrix_no_jitter_can_rescue_is_an_error_naming_the_largest_jitter() {
        let mut bad = singular();
        bad[(0, 0)] = -1.0;
        match cholesky_with_jitter(&bad, 0.0, 4.0) {
            Err(GpError::NotPositiveDefinite { jitter }) => assert_eq!(jitter, 1e-5 * 4.0),
            other => panic!("expected NotPositiveDefinite, got {other:?}"),
        }
    }

    #[test]
    fn a_noise_free_gp_on_repeated_inputs_predicts_their_mean() {
        // Closed form for n copies of x with K = σf² 11ᵀ + εI: m(x) = σf² n ȳ / (σf² n + ε) ≈ ȳ.
        let hyper = GpHyperparameters {
            lengthscales: vec![0.7],
            signal_std: 2.0,
            noise_std: 0.0,
        };
        let gp = Gp::new(&[0.3, 0.3, 0.3], 1, &[1.0, 3.0, 2.0], hyper).unwrap();
        let mut ws = GpWorkspace::new(3, 1);
        let (mean, var) = gp.predict(&[0.3], &mut ws);
        assert!((mean - 2.0).abs() < 1e-6, "mean {mean}");
        assert!((0.0..1e-6).contains(&var), "variance {var}");
    }
}
