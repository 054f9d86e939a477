//! A trained GP: predictive mean, latent variance, and their gradients with respect to the input.

use super::kernel::{GpHyperparameters, SeArd};
use super::likelihood::{cholesky_with_jitter, LmlEvaluator};
use super::GpError;
use nalgebra::{DMatrix, DVector};

/// A GP conditioned on training data, with its Cholesky factor and weights `α = K_y⁻¹ y`.
#[derive(Debug, Clone)]
pub struct Gp {
    hyper: GpHyperparameters,
    kernel: SeArd,
    dim: usize,
    inputs: Vec<f64>,
    targets: Vec<f64>,
    /// Lower Cholesky factor of `K + σn² I` (+ jitter when needed).
    chol_l: DMatrix<f64>,
    alpha: DVector<f64>,
    log_marginal_likelihood: f64,
}

/// Scratch buffers for allocation-free predictions from one [`Gp`] (or several of the same size).
#[derive(Debug, Clone)]
pub struct GpWorkspace {
    k: DVector<f64>,
    v: DVector<f64>,
    dk: Vec<f64>,
}

impl GpWorkspace {
    /// Buffers for GPs with `n` training points and gradients over up to `grad_dims` inputs.
    pub fn new(n: usize, grad_dims: usize) -> Self {
        Self {
            k: DVector::zeros(n),
            v: DVector::zeros(n),
            dk: vec![0.0; n * grad_dims.max(1)],
        }
    }
}

impl Gp {
    /// Conditions a GP on `inputs` (row-major, `dim` columns) and `targets`.
    pub fn new(
        inputs: &[f64],
        dim: usize,
        targets: &[f64],
        hyper: GpHyperparameters,
    ) -> Result<Self, GpError> {
        hyper.validate(dim)?;
        let evaluator = LmlEvaluator::new(inputs, dim, targets)?;
        let n = targets.len();
        let kernel = SeArd::new(&hyper);
        let kf = DMatrix::from_fn(n, n, |i, j| {
            kernel.eval(
                &inputs[i * dim..(i + 1) * dim],
                &inputs[j * dim..(j + 1) * dim],
            )
        });
        let noise_var = hyper.noise_std * hyper.noise_std;
        let chol = cholesky_with_jitter(&kf, noise_var, kernel.signal_var())?;
        let alpha = chol.solve(&DVector::from_column_slice(targets));
        let log_marginal_likelihood = evaluator.eval(&hyper.to_log_params(), None)?;
        Ok(Self {
            hyper,
            kernel,
            dim,
            inputs: inputs.to_vec(),
            targets: targets.to_vec(),
            chol_l: chol.unpack(),
            alpha,
            log_marginal_likelihood,
        })
    }

    /// The hyperparameters this GP was conditioned with.
    pub fn hyperparameters(&self) -> &GpHyperparameters {
        &self.hyper
    }

    /// Input dimension.
    pub fn input_dim(&self) -> usize {
        self.dim
    }

    /// Number of training points.
    pub fn len(&self) -> usize {
        self.targets.len()
    }

    /// Whether the GP has no training points (never true for a constructed GP).
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }

    /// Training inputs, row-major.
    pub fn inputs(&self) -> &[f64] {
        &self.inputs
    }

    /// Training targets.
    pub fn targets(&self) -> &[f64] {
        &self.targets
    }

    /// Weights `α = K_y⁻¹ y` of the predictive mean.
    pub fn alpha(&self) -> &DVector<f64> {
        &self.alpha
    }

    /// The kernel.
    pub fn kernel(&self) -> &SeArd {
        &self.kernel
    }

    /// Log marginal likelihood of the training data under these hyperparameters.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.log_marginal_likelihood
    }

    /// Predictive mean and latent (noise-free) variance at `x`.
    pub fn predict(&self, x: &[f64], ws: &mut GpWorkspace) -> (f64, f64) {
        self.fill_kernel_vector(x, ws);
        let mean = ws.k.dot(&self.alpha);
        ws.v.copy_from(&ws.k);
        self.chol_l.solve_lower_triangular_unchecked_mut(&mut ws.v);
        let var = (self.kernel.signal_var() - ws.v.norm_squared()).max(0.0);
        (mean, var)
    }

    /// Predictive mean and latent variance at `x`, with their gradients over the inputs
    /// `first..first + d_mean.len()` written to `d_mean` and `d_var`.
    ///
    /// `∂μ/∂x = Σ_i α_i ∂k_i/∂x`, `∂σ²/∂x = −2 (∂k/∂x)ᵀ K_y⁻¹ k`; where the variance is
    /// clamped at zero its gradient is zero.
    pub fn predict_with_gradient(
        &self,
        x: &[f64],
        first: usize,
        ws: &mut GpWorkspace,
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> (f64, f64) {
        let g = d_mean.len();
        debug_assert!(first + g <= self.dim && d_var.len() == g && ws.dk.len() >= self.len() * g);
        self.fill_kernel_vector(x, ws);
        let n = self.len();
        let inv_len2 = self.kernel.inv_len2();
        for i in 0..n {
            let row = &self.inputs[i * self.dim..(i + 1) * self.dim];
            let ki = ws.k[i];
            for c in 0..g {
                let d = first + c;
                ws.dk[c * n + i] = -ki * (x[d] - row[d]) * inv_len2[d];
            }
        }
        let mean = ws.k.dot(&self.alpha);
        ws.v.copy_from(&ws.k);
        self.chol_l.solve_lower_triangular_unchecked_mut(&mut ws.v);
        let raw_var = self.kernel.signal_var() - ws.v.norm_squared();
        // w = K_y⁻¹ k, reusing v.
        self.chol_l
            .tr_solve_lower_triangular_unchecked_mut(&mut ws.v);
        for c in 0..g {
            let dk = &ws.dk[c * n..(c + 1) * n];
            let mut dm = 0.0;
            let mut dv = 0.0;
            for i in 0..n {
                dm += dk[i] * self.alpha[i];
                dv += dk[i] * ws.v[i];
            }
            d_mean[c] = dm;
            d_var[c] = if raw_var > 0.0 { -2.0 * dv } else { 0.0 };
        }
        (mean, raw_var.max(0.0))
    }

    fn fill_kernel_vector(&self, x: &[f64], ws: &mut GpWorkspace) {
        debug_assert!(x.len() == self.dim && ws.k.len() == self.len());
        for i in 0..self.len() {
            ws.k[i] = self
                .kernel
                .eval(x, &self.inputs[i * self.dim..(i + 1) * self.dim]);
        }
    }
}
