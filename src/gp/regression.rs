//! A trained GP: predictive mean, latent variance, and their gradients with respect to the input.

use super::error::GpError;
use super::kernel::{GpHyperparameters, SeArd};
use super::likelihood::LmlEvaluator;
use nalgebra::DVector;

/// A GP conditioned on training data, with its Cholesky factor and weights `α = K_y⁻¹ y`.
#[derive(Debug, Clone)]
pub struct Gp {
    hyper: GpHyperparameters,
    kernel: SeArd,
    dim: usize,
    inputs: Vec<f64>,
    targets: Vec<f64>,
    /// Lower Cholesky factor `L` of `K + σn² I` (+ jitter when needed), packed by rows
    /// (row `i` holds `i + 1` values): the triangular solves of a prediction then run over
    /// contiguous memory, several times faster than a general solver at these sizes.
    chol_rows: Vec<f64>,
    /// `1 / L_ii`, so the substitutions multiply instead of dividing on their critical path.
    chol_inv_diag: Vec<f64>,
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
        // One factorisation (faer, with the jitter schedule of the fit) gives the likelihood,
        // the factor of the predictions and α.
        let mut ws = evaluator.workspace();
        let log_marginal_likelihood = evaluator.value_in(&mut ws, &hyper.to_log_params())?;
        let l = ws.factor();
        let mut chol_rows = Vec::with_capacity(n * (n + 1) / 2);
        for i in 0..n {
            chol_rows.extend((0..=i).map(|j| l[(i, j)]));
        }
        Ok(Self {
            hyper,
            kernel,
            dim,
            inputs: inputs.to_vec(),
            targets: targets.to_vec(),
            chol_inv_diag: (0..n).map(|i| 1.0 / l[(i, i)]).collect(),
            chol_rows,
            alpha: DVector::from_column_slice(ws.alpha()),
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

    /// Row `i` of the lower Cholesky factor `L` of `K + σn² I` (its `i + 1` values up to the
    /// diagonal).
    pub fn factor_row(&self, i: usize) -> &[f64] {
        &self.chol_rows[i * (i + 1) / 2..i * (i + 1) / 2 + i + 1]
    }

    /// Log marginal likelihood of the training data under these hyperparameters.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.log_marginal_likelihood
    }

    /// Predictive mean and latent (noise-free) variance at `x`.
    pub fn predict(&self, x: &[f64], ws: &mut GpWorkspace) -> (f64, f64) {
        self.fill_kernel_vector(x, ws);
        let mean = ws.k.dot(&self.alpha);
        self.solve_lower(&ws.k, &mut ws.v);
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
        let k = ws.k.as_slice();
        for c in 0..g {
            let d = first + c;
            let (xd, w) = (x[d], inv_len2[d]);
            let dk = &mut ws.dk[c * n..(c + 1) * n];
            for (i, out) in dk.iter_mut().enumerate() {
                *out = -k[i] * (xd - self.inputs[i * self.dim + d]) * w;
            }
        }
        let mean = ws.k.dot(&self.alpha);
        self.solve_lower(&ws.k, &mut ws.v);
        let raw_var = self.kernel.signal_var() - ws.v.norm_squared();
        // w = K_y⁻¹ k = L⁻ᵀ v, in place.
        self.solve_lower_transposed_in_place(&mut ws.v);
        let (alpha, w) = (self.alpha.as_slice(), ws.v.as_slice());
        for c in 0..g {
            let dk = &ws.dk[c * n..(c + 1) * n];
            let mut dm = 0.0;
            let mut dv = 0.0;
            for i in 0..n {
                dm += dk[i] * alpha[i];
                dv += dk[i] * w[i];
            }
            d_mean[c] = dm;
            d_var[c] = if raw_var > 0.0 { -2.0 * dv } else { 0.0 };
        }
        (mean, raw_var.max(0.0))
    }

    /// `out = L⁻¹ b` by forward substitution.
    fn solve_lower(&self, b: &DVector<f64>, out: &mut DVector<f64>) {
        let out = out.as_mut_slice();
        let b = b.as_slice();
        for i in 0..b.len() {
            let row = &self.chol_rows[i * (i + 1) / 2..i * (i + 1) / 2 + i + 1];
            let mut acc = b[i];
            for (l, v) in row[..i].iter().zip(&out[..i]) {
                acc -= l * v;
            }
            out[i] = acc * self.chol_inv_diag[i];
        }
    }

    /// `v ← L⁻ᵀ v` by back substitution, sweeping rows of `L` (column updates of `Lᵀ`).
    fn solve_lower_transposed_in_place(&self, v: &mut DVector<f64>) {
        let v = v.as_mut_slice();
        for i in (0..v.len()).rev() {
            let row = &self.chol_rows[i * (i + 1) / 2..i * (i + 1) / 2 + i + 1];
            let w = v[i] * self.chol_inv_diag[i];
            v[i] = w;
            for (x, l) in v[..i].iter_mut().zip(&row[..i]) {
                *x -= l * w;
            }
        }
    }

    fn fill_kernel_vector(&self, x: &[f64], ws: &mut GpWorkspace) {
        debug_assert!(x.len() == self.dim && ws.k.len() == self.len());
        for (k, row) in ws.k.iter_mut().zip(self.inputs.chunks_exact(self.dim)) {
            *k = self.kernel.eval(x, row);
        }
    }
}
