//! Log marginal likelihood of a GP and its gradient with respect to the log hyperparameters.
//!
//! `L = −½ yᵀ K_y⁻¹ y − Σ log diag(chol K_y) − (n/2) log 2π` and
//! `∂L/∂θ = ½ tr((ααᵀ − K_y⁻¹) ∂K_y/∂θ)` for `θ = (log ℓ, log σf, log σn)` — the same quantity
//! as scikit-learn's `GaussianProcessRegressor.log_marginal_likelihood` for the kernel
//! `ConstantKernel(σf²) * RBF(ℓ) + WhiteKernel(σn²)`, with the gradient taken in std-dev logs.

use super::error::GpError;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt;
use faer::{Mat, Par};
use nalgebra::{Cholesky, DMatrix};

/// Jitter schedule (relative to `σf²`) tried when a Cholesky factorisation fails.
pub(crate) const JITTER_STEPS: [f64; 7] = [0.0, 1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5];

/// Evaluates the log marginal likelihood of one data set for many hyperparameter vectors.
///
/// The pairwise squared input differences are computed once, so each evaluation costs one
/// kernel-matrix fill, one blocked Cholesky factorisation (faer) and, for the gradient, the
/// inverse `K_y⁻¹ = L⁻ᵀ L⁻¹` from that same factor (lower triangles only).
#[derive(Debug, Clone)]
pub struct LmlEvaluator {
    n: usize,
    dim: usize,
    /// Squared differences per dimension for every pair `i < j`, pair-major.
    sq_diff: Vec<f64>,
    targets: Vec<f64>,
}

/// Buffers of one [`LmlEvaluator`] evaluation, reused across evaluations of one optimiser run:
/// `K_f`, its factor and the inverse (`n × n` each, lower triangles used), `α`, and faer's
/// scratch memory.
pub struct LmlWorkspace {
    kf: Mat<f64>,
    factor: Mat<f64>,
    inverse: Mat<f64>,
    alpha: Mat<f64>,
    half_inv_len2: Vec<f64>,
    signal_var: f64,
    noise_var: f64,
    /// Whether the buffers hold a successful evaluation (its factor, `α`, parameters).
    valid: bool,
    /// faer's parallelism for the factorisation and the inverse.
    par: Par,
    scratch: MemBuffer,
}

impl std::fmt::Debug for LmlWorkspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LmlWorkspace")
            .field("n", &self.kf.nrows())
            .finish_non_exhaustive()
    }
}

impl LmlWorkspace {
    /// Buffers for data sets of `n` points and `dim` inputs.
    pub fn new(n: usize, dim: usize) -> Self {
        // Sequential: the fit runs its starts (and the dynamics its dimensions) in parallel.
        let par = Par::Seq;
        let scratch = StackReq::any_of(&[
            llt::factor::cholesky_in_place_scratch::<f64>(n, par, Default::default()),
            llt::solve::solve_in_place_scratch::<f64>(n, 1, par),
            llt::inverse::inverse_scratch::<f64>(n, par),
        ]);
        Self {
            kf: Mat::zeros(n, n),
            factor: Mat::zeros(n, n),
            inverse: Mat::zeros(n, n),
            alpha: Mat::zeros(n, 1),
            half_inv_len2: vec![0.0; dim],
            signal_var: 0.0,
            noise_var: 0.0,
            valid: false,
            par,
            scratch: MemBuffer::new(scratch),
        }
    }

    /// The lower Cholesky factor of the last successful evaluation (upper triangle unspecified).
    pub fn factor(&self) -> faer::MatRef<'_, f64> {
        self.factor.as_ref()
    }

    /// `α = K_y⁻¹ y` of the last successful evaluation.
    pub fn alpha(&self) -> &[f64] {
        self.alpha.col_as_slice(0)
    }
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
            targets: targets.to_vec(),
        })
    }

    /// Number of log parameters: one per input, then signal and noise.
    pub fn param_count(&self) -> usize {
        self.dim + 2
    }

    /// Number of data points.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether there are no data points (never true for a constructed evaluator).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// A workspace of the right size for [`Self::eval_in`].
    pub fn workspace(&self) -> LmlWorkspace {
        LmlWorkspace::new(self.n, self.dim)
    }

    /// The log marginal likelihood at `log_params`, and its gradient into `grad` when given.
    ///
    /// A kernel matrix that is not positive definite is retried with growing jitter on the
    /// diagonal; the value is then that of the jittered matrix. Allocates a workspace; an
    /// optimiser calls [`Self::eval_in`] with one of its own.
    pub fn eval(&self, log_params: &[f64], grad: Option<&mut [f64]>) -> Result<f64, GpError> {
        self.eval_in(&mut self.workspace(), log_params, grad)
    }

    /// [`Self::eval`] in the buffers of `ws` (from [`Self::workspace`]), which afterwards hold
    /// the factor and `α` of this evaluation.
    pub fn eval_in(
        &self,
        ws: &mut LmlWorkspace,
        log_params: &[f64],
        grad: Option<&mut [f64]>,
    ) -> Result<f64, GpError> {
        let lml = self.value_in(ws, log_params)?;
        if let Some(grad) = grad {
            self.gradient_in(ws, grad)?;
        }
        Ok(lml)
    }

    /// The log marginal likelihood at `log_params`, leaving its factor in `ws` for
    /// [`Self::gradient_in`].
    pub fn value_in(&self, ws: &mut LmlWorkspace, log_params: &[f64]) -> Result<f64, GpError> {
        ws.valid = false;
        let (n, dim) = (self.n, self.dim);
        if log_params.len() != dim + 2 {
            return Err(GpError::Dimension(format!(
                "{} log parameters for {dim} inputs",
                log_params.len()
            )));
        }
        if ws.kf.nrows() != n || ws.half_inv_len2.len() != dim {
            return Err(GpError::Dimension(format!(
                "a workspace for {} points of {} inputs, data of {n} x {dim}",
                ws.kf.nrows(),
                ws.half_inv_len2.len()
            )));
        }
        for (h, l) in ws.half_inv_len2.iter_mut().zip(&log_params[..dim]) {
            *h = 0.5 * (-2.0 * l).exp();
        }
        let half_inv_len2 = &ws.half_inv_len2;
        let signal_var = (2.0 * log_params[dim]).exp();
        let noise_var = (2.0 * log_params[dim + 1]).exp();
        if !signal_var.is_finite()
            || !noise_var.is_finite()
            || half_inv_len2.iter().any(|v| !v.is_finite())
        {
            return Err(GpError::InvalidValue("log parameters overflow".into()));
        }

        // K_f, lower triangle: column c holds the pairs (c, r > c), in `sq_diff` order.
        let mut p = 0;
        for c in 0..n {
            let col = ws.kf.col_as_slice_mut(c);
            col[c] = signal_var;
            for k in &mut col[c + 1..] {
                let pair = &self.sq_diff[p * dim..(p + 1) * dim];
                let r: f64 = pair.iter().zip(half_inv_len2).map(|(s, h)| s * h).sum();
                *k = signal_var * (-r).exp();
                p += 1;
            }
        }
        factorise_with_jitter(
            &ws.kf,
            &mut ws.factor,
            noise_var,
            signal_var,
            ws.par,
            MemStack::new(&mut ws.scratch),
        )?;
        ws.alpha.col_as_slice_mut(0).copy_from_slice(&self.targets);
        llt::solve::solve_in_place(
            ws.factor.as_ref(),
            ws.alpha.as_mut(),
            ws.par,
            MemStack::new(&mut ws.scratch),
        );
        let alpha = ws.alpha.col_as_slice(0);
        let log_det_half: f64 = (0..n).map(|i| ws.factor[(i, i)].ln()).sum();
        let fit: f64 = self.targets.iter().zip(alpha).map(|(y, a)| y * a).sum();
        let lml = -0.5 * fit - log_det_half - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
        ws.signal_var = signal_var;
        ws.noise_var = noise_var;
        ws.valid = true;
        Ok(lml)
    }

    /// The gradient of the log marginal likelihood at the parameters of the last successful
    /// [`Self::value_in`] on `ws`, from its factor: one inverse, no second factorisation.
    pub fn gradient_in(&self, ws: &mut LmlWorkspace, grad: &mut [f64]) -> Result<(), GpError> {
        let (n, dim) = (self.n, self.dim);
        if !ws.valid {
            return Err(GpError::InvalidValue(
                "no likelihood value to take the gradient of".into(),
            ));
        }
        if grad.len() != dim + 2 {
            return Err(GpError::Dimension(format!(
                "a gradient of {} for {dim} inputs",
                grad.len()
            )));
        }
        let (signal_var, noise_var) = (ws.signal_var, ws.noise_var);
        let half_inv_len2 = &ws.half_inv_len2;
        let alpha = ws.alpha.col_as_slice(0);
        {
            // W = ααᵀ − K_y⁻¹; ∂L/∂θ = ½ Σ_ij W_ij ∂K_ij/∂θ.
            llt::inverse::inverse(
                ws.inverse.as_mut(),
                ws.factor.as_ref(),
                ws.par,
                MemStack::new(&mut ws.scratch),
            );
            grad.iter_mut().for_each(|g| *g = 0.0);
            let mut trace_w = 0.0;
            let mut signal_term = 0.0;
            let mut p = 0;
            for c in 0..n {
                let inv = ws.inverse.col_as_slice(c);
                let kf = ws.kf.col_as_slice(c);
                let a_c = alpha[c];
                let w_cc = a_c * a_c - inv[c];
                trace_w += w_cc;
                signal_term += w_cc * signal_var;
                for r in (c + 1)..n {
                    let wk = (alpha[r] * a_c - inv[r]) * kf[r];
                    // Both triangles: factor 2, cancelled against the ½ of the formula.
                    signal_term += 2.0 * wk;
                    let pair = &self.sq_diff[p * dim..(p + 1) * dim];
                    for d in 0..dim {
                        // ∂K_ij/∂log ℓ_d = K_ij (x_id − x_jd)² / ℓ_d².
                        grad[d] += wk * pair[d];
                    }
                    p += 1;
                }
            }
            for d in 0..dim {
                grad[d] *= 2.0 * half_inv_len2[d];
            }
            // ∂K/∂log σf = 2 K_f, ∂K/∂log σn = 2 σn² I, each times ½.
            grad[dim] = signal_term;
            grad[dim + 1] = noise_var * trace_w;
        }
        Ok(())
    }
}

/// Writes the lower Cholesky factor of `K_f + (σn² + jitter) I` into `factor`, adding jitter
/// (relative to `σf²`, [`JITTER_STEPS`]) while the factorisation fails. Only the lower triangle
/// of `kf` is read.
pub(crate) fn factorise_with_jitter(
    kf: &Mat<f64>,
    factor: &mut Mat<f64>,
    noise_var: f64,
    signal_var: f64,
    par: Par,
    stack: &mut MemStack,
) -> Result<(), GpError> {
    let n = kf.nrows();
    let mut last = 0.0;
    for step in JITTER_STEPS {
        let jitter = step * signal_var;
        last = jitter;
        for c in 0..n {
            let dst = &mut factor.col_as_slice_mut(c)[c..];
            dst.copy_from_slice(&kf.col_as_slice(c)[c..]);
            dst[0] += noise_var + jitter;
        }
        let ok = llt::factor::cholesky_in_place(
            factor.as_mut(),
            Default::default(),
            par,
            stack,
            Default::default(),
        )
        .is_ok();
        if ok && (0..n).all(|i| factor[(i, i)].is_finite() && factor[(i, i)] > 0.0) {
            return Ok(());
        }
    }
    Err(GpError::NotPositiveDefinite { jitter: last })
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

    /// The likelihood and gradient the explicit way, in nalgebra: dense `K_y`, its Cholesky,
    /// the full inverse, and `½ Σ_ij W_ij ∂K_ij/∂θ` over both triangles (the formula the
    /// evaluator used before it moved to faer, written out without the pair tricks).
    fn dense_reference(x: &[f64], dim: usize, y: &[f64], theta: &[f64]) -> (f64, Vec<f64>) {
        let n = y.len();
        let ell: Vec<f64> = theta[..dim].iter().map(|v| v.exp()).collect();
        let (sf2, sn2) = ((2.0 * theta[dim]).exp(), (2.0 * theta[dim + 1]).exp());
        let sq = |i: usize, j: usize, d: usize| (x[i * dim + d] - x[j * dim + d]).powi(2);
        let kf = DMatrix::from_fn(n, n, |i, j| {
            sf2 * (-0.5 * (0..dim).map(|d| sq(i, j, d) / ell[d].powi(2)).sum::<f64>()).exp()
        });
        let ky = &kf + DMatrix::identity(n, n) * sn2;
        let chol = Cholesky::new(ky).expect("positive definite");
        let yv = nalgebra::DVector::from_column_slice(y);
        let alpha = chol.solve(&yv);
        let lml = -0.5 * yv.dot(&alpha)
            - chol.l().diagonal().map(|v| v.ln()).sum()
            - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
        let w = &alpha * alpha.transpose() - chol.inverse();
        let mut grad = vec![0.0; dim + 2];
        for i in 0..n {
            for j in 0..n {
                for d in 0..dim {
                    grad[d] += 0.5 * w[(i, j)] * kf[(i, j)] * sq(i, j, d) / ell[d].powi(2);
                }
                grad[dim] += 0.5 * w[(i, j)] * 2.0 * kf[(i, j)];
            }
            grad[dim + 1] += 0.5 * w[(i, i)] * 2.0 * sn2;
        }
        (lml, grad)
    }

    fn random_data(n: usize, dim: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<f64> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y = x
            .chunks(dim)
            .map(|r| (3.0 * r[0]).sin() + r[dim - 1] * r[0] + 0.05 * rng.random_range(-1.0..1.0))
            .collect();
        (x, y)
    }

    #[test]
    fn the_faer_likelihood_and_gradient_match_the_dense_nalgebra_formula() {
        // Sizes across faer's blocking thresholds, short and long lengthscales, loud and quiet.
        for (n, dim, seed) in [(7, 1, 1), (60, 3, 2), (150, 2, 3), (97, 6, 4)] {
            let (x, y) = random_data(n, dim, seed);
            let evaluator = LmlEvaluator::new(&x, dim, &y).unwrap();
            let mut ws = evaluator.workspace();
            for (ls, sf, sn) in [(0.4, 1.0, 0.1), (1.5, 0.3, 0.01), (0.1, 2.0, 0.5)] {
                let mut theta: Vec<f64> = (0..dim)
                    .map(|d| (ls * (1.0 + 0.3 * d as f64)).ln())
                    .collect();
                theta.extend([f64::ln(sf), f64::ln(sn)]);
                let mut grad = vec![0.0; dim + 2];
                let lml = evaluator.eval_in(&mut ws, &theta, Some(&mut grad)).unwrap();
                let (ref_lml, ref_grad) = dense_reference(&x, dim, &y, &theta);
                assert!(
                    (lml - ref_lml).abs() <= 1e-10 * ref_lml.abs().max(1.0),
                    "n {n}: {lml} vs {ref_lml}"
                );
                let scale = ref_grad.iter().fold(1.0f64, |m, g| m.max(g.abs()));
                for (k, (g, r)) in grad.iter().zip(&ref_grad).enumerate() {
                    assert!((g - r).abs() <= 1e-9 * scale, "n {n} grad[{k}]: {g} vs {r}");
                }
                // The value alone, then the gradient from its factor: the same numbers.
                let value = evaluator.value_in(&mut ws, &theta).unwrap();
                let mut again = vec![0.0; dim + 2];
                evaluator.gradient_in(&mut ws, &mut again).unwrap();
                assert_eq!(value, lml);
                assert_eq!(again, grad);
            }
        }
    }

    #[test]
    fn the_gradient_matches_central_finite_differences() {
        let (x, y) = random_data(80, 3, 9);
        let evaluator = LmlEvaluator::new(&x, 3, &y).unwrap();
        let theta = [
            0.5f64.ln(),
            0.8f64.ln(),
            2.0f64.ln(),
            0.7f64.ln(),
            0.05f64.ln(),
        ];
        let mut grad = [0.0; 5];
        evaluator.eval(&theta, Some(&mut grad)).unwrap();
        for k in 0..5 {
            let h = 1e-5;
            let (mut tp, mut tm) = (theta, theta);
            tp[k] += h;
            tm[k] -= h;
            let fd = (evaluator.eval(&tp, None).unwrap() - evaluator.eval(&tm, None).unwrap())
                / (2.0 * h);
            assert!(
                (fd - grad[k]).abs() <= 1e-6 * grad[k].abs().max(1.0),
                "d/dθ{k}: analytic {} fd {fd}",
                grad[k]
            );
        }
    }

    #[test]
    fn the_jittered_likelihood_is_that_of_the_jittered_matrix() {
        // Three copies of one point and no noise: K_f = σf² 11ᵀ is singular; the first jitter
        // that factorises is 1e-10 σf², so L = log N(y; 0, σf² 11ᵀ + 1e-10 σf² I) in closed
        // form: eigenvalues σf²(3 + ε) once and σf² ε twice.
        let (sf2, eps) = (4.0f64, 1e-10f64);
        let y = [0.5, -0.2, 0.1];
        let evaluator = LmlEvaluator::new(&[0.3, 0.3, 0.3], 1, &y).unwrap();
        let theta = [0.7f64.ln(), 0.5 * sf2.ln(), f64::NEG_INFINITY];
        let lml = evaluator.eval(&theta, None).unwrap();
        let mean = y.iter().sum::<f64>() / 3.0;
        let along = 3.0 * mean * mean; // |projection of y on 1/√3|²
        let across = y.iter().map(|v| v * v).sum::<f64>() - along;
        let expected = -0.5 * (along / (sf2 * (3.0 + eps)) + across / (sf2 * eps))
            - 0.5 * ((sf2 * (3.0 + eps)).ln() + 2.0 * (sf2 * eps).ln())
            - 1.5 * (2.0 * std::f64::consts::PI).ln();
        assert!(
            (lml - expected).abs() <= 1e-6 * expected.abs(),
            "{lml} vs {expected}"
        );
    }

    #[test]
    fn a_gradient_needs_a_value_first() {
        let (x, y) = random_data(10, 2, 5);
        let evaluator = LmlEvaluator::new(&x, 2, &y).unwrap();
        let mut ws = evaluator.workspace();
        let mut grad = [0.0; 4];
        assert!(evaluator.gradient_in(&mut ws, &mut grad).is_err());
        // A failed value (an overflowing 1/ℓ²) after a good one leaves no factor either.
        assert!(evaluator.value_in(&mut ws, &[0.0, 0.0, 0.0, -1.0]).is_ok());
        assert!(evaluator
            .value_in(&mut ws, &[-800.0, 0.0, 0.0, 0.0])
            .is_err());
        assert!(evaluator.gradient_in(&mut ws, &mut grad).is_err());
    }
}
