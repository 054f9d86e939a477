//! Closed-form expectation of a sum of squared-exponential bumps under a Gaussian.
//!
//! For `f(s) = σf² Σ_i β_i exp(−½ (s−c_i)ᵀ Λ⁻¹ (s−c_i))` and `s ~ N(m, S)`:
//! `E[f] = σf² λ Σ_i β_i q_i` with `λ = |Λ⁻¹S + I|^(−½)`, `q_i = exp(−½ (m−c_i)ᵀ (Λ+S)⁻¹ (m−c_i))`.
//! The value function and the saturating reward are both of this form. The dynamics GP
//! predicts independent state dimensions, so `S` is diagonal here and every matrix above is too.
//!
//! [`SeSum::expect_with_average`] adds, in the same pass over the centres, the kernel-weighted
//! average `A(m, S) = λ Σ_i v_i q_i / (λ Σ_i q_i + ε)` of a second set of weights `v_i`: the
//! value GP's prior mean (see `value`). It is the ratio of two of the expectations above, each
//! exact; `ε` (a kernel mass, in units of one centre at distance zero) pulls it to zero where no
//! centre is near.

use crate::kernels;
use thiserror::Error;

/// Most state dimensions an [`SeSum`] can depend on.
pub const MAX_DIMS: usize = 16;

/// Why an [`SeSum`] could not be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SeSumError {
    /// Centres, weights, dimensions or lengthscales disagree in size.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    /// A lengthscale, weight, centre or signal variance is not finite (or not positive).
    #[error("invalid value: {0}")]
    InvalidValue(String),
}

/// `f(s) = σf² Σ_i β_i exp(−½ Σ_{d∈dims} (s_d − c_id)² / ℓ_d²)` over some state dimensions.
#[derive(Debug, Clone, PartialEq)]
pub struct SeSum {
    state_dim: usize,
    dims: Vec<usize>,
    len2: Vec<f64>,
    signal_var: f64,
    centres: Vec<f64>,
    weights: Vec<f64>,
    /// The centres by column (`kernels` layout) and the weights padded to whole blocks: the
    /// vectorised passes read these.
    columns: Vec<f64>,
    padded_weights: Vec<f64>,
}

/// Runs `f` on a zeroed stack buffer of at least `len` values, or returns `None` when `len` is
/// past the largest buffer (the scalar code then serves).
#[inline(always)]
fn with_buffer<R>(len: usize, f: impl FnOnce(&mut [f64]) -> R) -> Option<R> {
    // A small tier for the reward's single bumps: zeroing a buffer costs as much as its size.
    if len <= 64 {
        Some(f(&mut [0.0; 64][..len]))
    } else if len <= 512 {
        Some(f(&mut [0.0; 512][..len]))
    } else if len <= 6144 {
        Some(f(&mut [0.0; 6144][..len]))
    } else {
        None
    }
}

impl SeSum {
    /// A sum over `centres` (row-major, one row of `dims.len()` values per bump) with weights
    /// `β`, on the state dimensions `dims` of a `state_dim`-dimensional state.
    pub fn new(
        state_dim: usize,
        dims: Vec<usize>,
        lengthscales: &[f64],
        signal_var: f64,
        centres: Vec<f64>,
        weights: Vec<f64>,
    ) -> Result<Self, SeSumError> {
        let k = dims.len();
        if k == 0 || k > MAX_DIMS || lengthscales.len() != k {
            return Err(SeSumError::Dimension(format!(
                "{k} dimensions (at most {MAX_DIMS}) with {} lengthscales",
                lengthscales.len()
            )));
        }
        if let Some(d) = dims.iter().find(|d| **d >= state_dim) {
            return Err(SeSumError::Dimension(format!(
                "dimension {d} of a {state_dim}-dimensional state"
            )));
        }
        if centres.len() != weights.len() * k {
            return Err(SeSumError::Dimension(format!(
                "{} centre values for {} weights of {k} dimensions",
                centres.len(),
                weights.len()
            )));
        }
        let usable =
            |l: f64| l.is_finite() && l > 0.0 && (l * l).is_finite() && (1.0 / (l * l)).is_finite();
        if let Some(l) = lengthscales.iter().find(|l| !usable(**l)) {
            return Err(SeSumError::InvalidValue(format!(
                "lengthscale {l} (its square must be finite and non-zero)"
            )));
        }
        if !(signal_var.is_finite() && signal_var > 0.0) {
            return Err(SeSumError::InvalidValue(format!(
                "signal variance {signal_var}"
            )));
        }
        if centres.iter().chain(&weights).any(|v| !v.is_finite()) {
            return Err(SeSumError::InvalidValue(
                "non-finite centre or weight".into(),
            ));
        }
        let columns = kernels::to_columns(&centres, k);
        let mut padded_weights = weights.clone();
        padded_weights.resize(kernels::padded_len(weights.len()), 0.0);
        Ok(Self {
            state_dim,
            dims,
            len2: lengthscales.iter().map(|l| l * l).collect(),
            signal_var,
            centres,
            weights,
            columns,
            padded_weights,
        })
    }

    /// The saturating reward `exp(−|W(s − z)|² / (2c²))` with weights `W` (zero drops a
    /// dimension): a single bump at the goal `z` with `ℓ_d = c / w_d`.
    pub fn saturating_reward(
        goal: &[f64],
        weights: &[f64],
        cost_width: f64,
    ) -> Result<Self, SeSumError> {
        if goal.len() != weights.len() {
            return Err(SeSumError::Dimension(format!(
                "goal of {} values with {} weights",
                goal.len(),
                weights.len()
            )));
        }
        if !(cost_width.is_finite() && cost_width > 0.0) {
            return Err(SeSumError::InvalidValue(format!("cost width {cost_width}")));
        }
        let dims: Vec<usize> = (0..goal.len()).filter(|d| weights[*d] != 0.0).collect();
        let lengthscales: Vec<f64> = dims
            .iter()
            .map(|d| cost_width / weights[*d].abs())
            .collect();
        let centre: Vec<f64> = dims.iter().map(|d| goal[*d]).collect();
        Self::new(goal.len(), dims, &lengthscales, 1.0, centre, vec![1.0])
    }

    /// Dimension of the states this sum takes.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Number of bumps.
    pub fn len(&self) -> usize {
        self.weights.len()
    }

    /// Whether the sum has no bumps (it is then zero everywhere).
    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }

    /// Replaces the weights `β` (same number of bumps).
    pub fn set_weights(&mut self, weights: &[f64]) {
        self.weights.copy_from_slice(weights);
        self.padded_weights[..weights.len()].copy_from_slice(weights);
    }

    /// The weights `β`.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// `f(s)` at a deterministic state.
    pub fn eval(&self, s: &[f64]) -> f64 {
        let k = self.dims.len();
        let mut total = 0.0;
        for (c, b) in self.centres.chunks_exact(k).zip(&self.weights) {
            let mut r = 0.0;
            for (j, d) in self.dims.iter().enumerate() {
                let diff = s[*d] - c[j];
                r += diff * diff / self.len2[j];
            }
            total += b * (-0.5 * r).exp();
        }
        self.signal_var * total
    }

    /// The Gaussian's precision factors `p_j = 1 / (ℓ_j² + S_j)`, its mean on the sum's
    /// dimensions, and `λ = Π_j (ℓ_j² p_j)^½`.
    #[inline(always)]
    fn gaussian(&self, mean: &[f64], var: &[f64]) -> ([f64; MAX_DIMS], [f64; MAX_DIMS], f64) {
        let mut p = [0.0; MAX_DIMS];
        let mut m = [0.0; MAX_DIMS];
        let mut lambda = 1.0;
        for (j, d) in self.dims.iter().enumerate() {
            let s = var[*d].max(0.0);
            p[j] = 1.0 / (self.len2[j] + s);
            lambda *= (self.len2[j] * p[j]).sqrt();
            m[j] = mean[*d];
        }
        (p, m, lambda)
    }

    /// The vectorised kernel pass ([`kernels::se_kernel_pass`]) over the centres for the
    /// Gaussian's mean `m` and precision factors `p` ([`Self::gaussian`]), with the average's
    /// weights `v` (or none): the kernel values into `q`, and `[Σ β_i q_i, Σ v_i q_i, Σ q_i]`.
    #[inline(always)]
    fn kernel_pass(
        &self,
        m: &[f64; MAX_DIMS],
        p: &[f64; MAX_DIMS],
        v: &[f64],
        q: &mut [f64],
    ) -> [f64; 3] {
        let k = self.dims.len();
        let n = self.weights.len();
        kernels::se_kernel_pass(
            &self.columns,
            n,
            &m[..k],
            &p[..k],
            &self.padded_weights,
            v,
            q,
        )
    }

    /// `E[f(s)]` for `s ~ N(mean, diag(var))`; writes `∂E/∂mean` and `∂E/∂var` (length
    /// `state_dim`, zero on the dimensions the sum does not depend on). Vectorised
    /// ([`crate::kernels`]); [`Self::expect_scalar`] is the plain version.
    pub fn expect(&self, mean: &[f64], var: &[f64], d_mean: &mut [f64], d_var: &mut [f64]) -> f64 {
        let k = self.dims.len();
        let n = self.weights.len();
        let (p, m, lambda) = self.gaussian(mean, var);
        let scale = self.signal_var * lambda;
        let (mut first, mut second) = ([0.0; MAX_DIMS], [0.0; MAX_DIMS]);
        let done = with_buffer(kernels::padded_len(n), |q| {
            let [tb, _, _] = self.kernel_pass(&m, &p, &[], q);
            kernels::se_moment_pass(
                &self.columns,
                n,
                &m[..k],
                &self.padded_weights,
                &[],
                [scale, 0.0, 0.0],
                q,
                &mut first[..k],
                &mut second[..k],
            );
            scale * tb
        });
        let Some(value) = done else {
            return self.expect_scalar(mean, var, d_mean, d_var);
        };
        d_mean.iter_mut().for_each(|v| *v = 0.0);
        d_var.iter_mut().for_each(|v| *v = 0.0);
        for (j, d) in self.dims.iter().enumerate() {
            d_mean[*d] = p[j] * first[j];
            d_var[*d] = 0.5 * p[j] * p[j] * second[j] - 0.5 * value * p[j];
        }
        value
    }

    /// The value of [`Self::expect`] alone, the same to the bit, without the work of the
    /// gradients (the kernel pass only; the scalar code past the largest buffer, as there).
    pub fn expect_value(&self, mean: &[f64], var: &[f64]) -> f64 {
        let n = self.weights.len();
        let (p, m, lambda) = self.gaussian(mean, var);
        let scale = self.signal_var * lambda;
        let done = with_buffer(kernels::padded_len(n), |q| {
            let [tb, _, _] = self.kernel_pass(&m, &p, &[], q);
            scale * tb
        });
        done.unwrap_or_else(|| {
            let (mut acc_m, mut acc_s) = ([0.0; MAX_DIMS], [0.0; MAX_DIMS]);
            scale * self.scalar_sum(&m, &p, &mut acc_m, &mut acc_s)
        })
    }

    /// `Σ_i β_i q_i` and its moments ([`accumulate`]) in plain scalar code.
    fn scalar_sum(
        &self,
        m: &[f64; MAX_DIMS],
        p: &[f64; MAX_DIMS],
        acc_m: &mut [f64; MAX_DIMS],
        acc_s: &mut [f64; MAX_DIMS],
    ) -> f64 {
        let (c, w) = (&self.centres, &self.weights);
        // Fixed-size kernels for the usual state sizes let the compiler unroll the dimensions.
        match self.dims.len() {
            1 => accumulate::<1>(c, w, m, p, acc_m, acc_s),
            2 => accumulate::<2>(c, w, m, p, acc_m, acc_s),
            3 => accumulate::<3>(c, w, m, p, acc_m, acc_s),
            4 => accumulate::<4>(c, w, m, p, acc_m, acc_s),
            5 => accumulate::<5>(c, w, m, p, acc_m, acc_s),
            6 => accumulate::<6>(c, w, m, p, acc_m, acc_s),
            k => accumulate_any(k, c, w, m, p, acc_m, acc_s),
        }
    }

    /// [`Self::expect`] in plain scalar code (the oracle the vectorised version is tested
    /// against).
    pub fn expect_scalar(
        &self,
        mean: &[f64],
        var: &[f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> f64 {
        let (p, m, lambda) = self.gaussian(mean, var);
        let mut acc_m = [0.0; MAX_DIMS];
        let mut acc_s = [0.0; MAX_DIMS];
        let sum = self.scalar_sum(&m, &p, &mut acc_m, &mut acc_s);
        let scale = self.signal_var * lambda;
        let value = scale * sum;
        d_mean.iter_mut().for_each(|v| *v = 0.0);
        d_var.iter_mut().for_each(|v| *v = 0.0);
        for (j, d) in self.dims.iter().enumerate() {
            d_mean[*d] = scale * p[j] * acc_m[j];
            d_var[*d] = 0.5 * scale * p[j] * p[j] * acc_s[j] - 0.5 * value * p[j];
        }
        value
    }
}

/// The kernel-weighted average that [`SeSum::expect_with_average`] adds to the sum: weights `v_i`
/// (one per centre) and the mass `ε > 0` of a pseudo-centre of value zero.
#[derive(Debug, Clone, Copy)]
pub struct Average<'a> {
    /// One weight per centre.
    pub weights: &'a [f64],
    /// Kernel mass of the zero-valued pseudo-centre (`> 0`).
    pub mass: f64,
}

impl SeSum {
    /// The centres, row-major (one row per bump over the sum's dimensions).
    pub fn centres(&self) -> &[f64] {
        &self.centres
    }

    /// `E[f(s)] + A(mean, var)` for `s ~ N(mean, diag(var))`, with `∂/∂mean` and `∂/∂var`:
    /// the sum's expectation plus the kernel-weighted average of `average.weights` (module
    /// docs). Both share the kernel values: one pass computes them and the three totals, a
    /// second the moments of their combination (vectorised, [`crate::kernels`];
    /// [`Self::expect_with_average_scalar`] is the plain version).
    pub fn expect_with_average(
        &self,
        average: Average<'_>,
        mean: &[f64],
        var: &[f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> f64 {
        let k = self.dims.len();
        let n = self.weights.len();
        debug_assert!(average.weights.len() == n && average.mass > 0.0);
        let (p, m, lambda) = self.gaussian(mean, var);
        let scale = self.signal_var * lambda;
        let (mut first, mut second) = ([0.0; MAX_DIMS], [0.0; MAX_DIMS]);
        let done = with_buffer(kernels::padded_len(n), |q| {
            let [tb, tv, tq] = self.kernel_pass(&m, &p, average.weights, q);
            let sum = scale * tb;
            let total = lambda * tq + average.mass;
            let avg = lambda * tv / total;
            // u_i = scale β_i q_i + λ (v_i − avg) q_i / total: the derivatives of the sum and
            // of the average are the moments of u.
            kernels::se_moment_pass(
                &self.columns,
                n,
                &m[..k],
                &self.padded_weights,
                average.weights,
                [scale, lambda / total, -lambda * avg / total],
                q,
                &mut first[..k],
                &mut second[..k],
            );
            (sum, avg, sum + lambda * (tv - avg * tq) / total)
        });
        let Some((sum, avg, level)) = done else {
            return self.expect_with_average_scalar(average, mean, var, d_mean, d_var);
        };
        d_mean.iter_mut().for_each(|v| *v = 0.0);
        d_var.iter_mut().for_each(|v| *v = 0.0);
        for (j, d) in self.dims.iter().enumerate() {
            let pj = p[j];
            d_mean[*d] = pj * first[j];
            d_var[*d] = 0.5 * pj * pj * second[j] - 0.5 * pj * level;
        }
        sum + avg
    }

    /// The value of [`Self::expect_with_average`] alone, the same to the bit, without the work
    /// of the gradients (the kernel pass only; the scalar code past the largest buffer, as
    /// there).
    pub fn expect_with_average_value(
        &self,
        average: Average<'_>,
        mean: &[f64],
        var: &[f64],
    ) -> f64 {
        let n = self.weights.len();
        debug_assert!(average.weights.len() == n && average.mass > 0.0);
        let (p, m, lambda) = self.gaussian(mean, var);
        let scale = self.signal_var * lambda;
        let done = with_buffer(kernels::padded_len(n), |q| {
            let [tb, tv, tq] = self.kernel_pass(&m, &p, average.weights, q);
            scale * tb + lambda * tv / (lambda * tq + average.mass)
        });
        done.unwrap_or_else(|| {
            let [gp, num, den] = self.scalar_average(average.weights, &m, &p);
            scale * gp.total + lambda * num.total / (lambda * den.total + average.mass)
        })
    }

    /// The moments of the sum, the average's numerator and its denominator ([`accumulate3`])
    /// in plain scalar code.
    fn scalar_average(
        &self,
        weights: &[f64],
        m: &[f64; MAX_DIMS],
        p: &[f64; MAX_DIMS],
    ) -> [Moments; 3] {
        let mut acc = [Moments::default(); 3];
        match self.dims.len() {
            1 => accumulate3::<1>(self, weights, m, p, &mut acc),
            2 => accumulate3::<2>(self, weights, m, p, &mut acc),
            3 => accumulate3::<3>(self, weights, m, p, &mut acc),
            4 => accumulate3::<4>(self, weights, m, p, &mut acc),
            5 => accumulate3::<5>(self, weights, m, p, &mut acc),
            6 => accumulate3::<6>(self, weights, m, p, &mut acc),
            k => accumulate3_any(k, self, weights, m, p, &mut acc),
        }
        acc
    }

    /// [`Self::expect_with_average`] in plain scalar code, one pass (the oracle the vectorised
    /// version is tested against).
    pub fn expect_with_average_scalar(
        &self,
        average: Average<'_>,
        mean: &[f64],
        var: &[f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> f64 {
        debug_assert!(average.weights.len() == self.weights.len() && average.mass > 0.0);
        let (p, m, lambda) = self.gaussian(mean, var);
        let [gp, num, den] = self.scalar_average(average.weights, &m, &p);
        let scale = self.signal_var * lambda;
        let sum = scale * gp.total;
        let total = lambda * den.total + average.mass;
        let avg = lambda * num.total / total;
        d_mean.iter_mut().for_each(|v| *v = 0.0);
        d_var.iter_mut().for_each(|v| *v = 0.0);
        for (j, d) in self.dims.iter().enumerate() {
            let (pj, pj2) = (p[j], p[j] * p[j]);
            d_mean[*d] = scale * pj * gp.first[j]
                + lambda * pj * (num.first[j] - avg * den.first[j]) / total;
            d_var[*d] = 0.5 * scale * pj2 * gp.second[j] - 0.5 * sum * pj
                + (0.5 * lambda * pj2 * (num.second[j] - avg * den.second[j])
                    - 0.5 * pj * lambda * (num.total - avg * den.total))
                    / total;
        }
        sum + avg
    }

    /// `f(s) + A(s)` at a deterministic state (the value of [`Self::expect_with_average`] at
    /// zero variance).
    pub fn eval_with_average(&self, average: Average<'_>, s: &[f64]) -> f64 {
        let k = self.dims.len();
        let (mut sum, mut num, mut den) = (0.0, 0.0, 0.0);
        for ((c, b), v) in self
            .centres
            .chunks_exact(k)
            .zip(&self.weights)
            .zip(average.weights)
        {
            let mut r = 0.0;
            for (j, d) in self.dims.iter().enumerate() {
                let diff = s[*d] - c[j];
                r += diff * diff / self.len2[j];
            }
            let q = (-0.5 * r).exp();
            sum += b * q;
            num += v * q;
            den += q;
        }
        self.signal_var * sum + num / (den + average.mass)
    }
}

/// `Σ_i w_i`, `Σ_i w_i (c_i − m)` and `Σ_i w_i (c_i − m)²` per dimension.
#[derive(Debug, Clone, Copy, Default)]
struct Moments {
    total: f64,
    first: [f64; MAX_DIMS],
    second: [f64; MAX_DIMS],
}

/// The moments of three weightings of the same kernel values `q_i`: `β_i q_i` (the sum),
/// `v_i q_i` and `q_i` (numerator and denominator of the average).
fn accumulate3<const K: usize>(
    sum: &SeSum,
    average: &[f64],
    m: &[f64; MAX_DIMS],
    p: &[f64; MAX_DIMS],
    acc: &mut [Moments; 3],
) {
    let (mut t, mut f, mut g) = ([0.0; 3], [[0.0; K]; 3], [[0.0; K]; 3]);
    for ((c, b), v) in sum.centres.chunks_exact(K).zip(&sum.weights).zip(average) {
        let mut diff = [0.0; K];
        let mut r = 0.0;
        for j in 0..K {
            diff[j] = c[j] - m[j];
            r += diff[j] * diff[j] * p[j];
        }
        let q = (-0.5 * r).exp();
        let w = [b * q, v * q, q];
        for a in 0..3 {
            t[a] += w[a];
            for j in 0..K {
                f[a][j] += w[a] * diff[j];
                g[a][j] += w[a] * diff[j] * diff[j];
            }
        }
    }
    for a in 0..3 {
        acc[a].total = t[a];
        acc[a].first[..K].copy_from_slice(&f[a]);
        acc[a].second[..K].copy_from_slice(&g[a]);
    }
}

/// [`accumulate3`] for any number of dimensions up to [`MAX_DIMS`].
fn accumulate3_any(
    k: usize,
    sum: &SeSum,
    average: &[f64],
    m: &[f64; MAX_DIMS],
    p: &[f64; MAX_DIMS],
    acc: &mut [Moments; 3],
) {
    for ((c, b), v) in sum.centres.chunks_exact(k).zip(&sum.weights).zip(average) {
        let mut r = 0.0;
        for j in 0..k {
            let diff = c[j] - m[j];
            r += diff * diff * p[j];
        }
        let q = (-0.5 * r).exp();
        let w = [b * q, v * q, q];
        for a in 0..3 {
            acc[a].total += w[a];
            for j in 0..k {
                let diff = c[j] - m[j];
                acc[a].first[j] += w[a] * diff;
                acc[a].second[j] += w[a] * diff * diff;
            }
        }
    }
}

/// `Σ_i w_i` and the first and second moments `Σ_i w_i (c_i − m)`, `Σ_i w_i (c_i − m)²` per
/// dimension, with `w_i = β_i exp(−½ Σ_j p_j (c_ij − m_j)²)`, for `K`-dimensional centres.
fn accumulate<const K: usize>(
    centres: &[f64],
    weights: &[f64],
    m: &[f64; MAX_DIMS],
    p: &[f64; MAX_DIMS],
    acc_m: &mut [f64; MAX_DIMS],
    acc_s: &mut [f64; MAX_DIMS],
) -> f64 {
    let (mut sum, mut am, mut as_) = (0.0, [0.0; K], [0.0; K]);
    for (c, b) in centres.chunks_exact(K).zip(weights) {
        let mut diff = [0.0; K];
        let mut r = 0.0;
        for j in 0..K {
            diff[j] = c[j] - m[j];
            r += diff[j] * diff[j] * p[j];
        }
        let w = b * (-0.5 * r).exp();
        sum += w;
        for j in 0..K {
            am[j] += w * diff[j];
            as_[j] += w * diff[j] * diff[j];
        }
    }
    acc_m[..K].copy_from_slice(&am);
    acc_s[..K].copy_from_slice(&as_);
    sum
}

/// [`accumulate`] for any number of dimensions up to [`MAX_DIMS`].
fn accumulate_any(
    k: usize,
    centres: &[f64],
    weights: &[f64],
    m: &[f64; MAX_DIMS],
    p: &[f64; MAX_DIMS],
    acc_m: &mut [f64; MAX_DIMS],
    acc_s: &mut [f64; MAX_DIMS],
) -> f64 {
    let mut sum = 0.0;
    for (c, b) in centres.chunks_exact(k).zip(weights) {
        let mut r = 0.0;
        for j in 0..k {
            let diff = c[j] - m[j];
            r += diff * diff * p[j];
        }
        let w = b * (-0.5 * r).exp();
        sum += w;
        for j in 0..k {
            let diff = c[j] - m[j];
            acc_m[j] += w * diff;
            acc_s[j] += w * diff * diff;
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    fn example() -> SeSum {
        SeSum::new(
            3,
            vec![0, 2],
            &[0.7, 0.4],
            1.3,
            vec![0.1, -0.2, 0.5, 0.3, -0.4, 0.0],
            vec![0.8, -0.3, 1.1],
        )
        .unwrap()
    }

    /// `|got − want| ≤ 1e-9 · max(|want|, floor)` entry by entry.
    fn close(what: &str, got: &[f64], want: &[f64], floor: f64) {
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-9 * w.abs().max(floor),
                "{what}[{i}]: vectorised {g:e}, scalar {w:e}"
            );
        }
    }

    #[test]
    fn the_vectorised_expectations_match_the_scalar_code() {
        use rand::Rng;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        // Sizes around the block length, the robot's 400 points, and past the small buffer.
        for (n, k) in [
            (1, 1),
            (5, 2),
            (8, 3),
            (9, 6),
            (17, 8),
            (400, 6),
            (700, 3),
            (63, 16),
        ] {
            let state_dim = k + 1;
            let dims: Vec<usize> = (1..=k).collect();
            let ls: Vec<f64> = (0..k).map(|_| rng.random_range(0.1..1.5)).collect();
            let centres: Vec<f64> = (0..n * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let weights: Vec<f64> = (0..n).map(|_| rng.random_range(-2.0..2.0)).collect();
            let values: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..5.0)).collect();
            let f = SeSum::new(state_dim, dims, &ls, 1.7, centres, weights).unwrap();
            for trial in 0..20 {
                let mean: Vec<f64> = (0..state_dim)
                    .map(|_| rng.random_range(-1.2..1.2))
                    .collect();
                // Deterministic states too (zero variance), and a far-away one.
                let spread = if trial % 5 == 0 { 0.0 } else { 0.3 };
                let mut var: Vec<f64> = (0..state_dim)
                    .map(|_| spread * rng.random_range(0.0..1.0f64).powi(2))
                    .collect();
                let mean = if trial == 7 {
                    vec![30.0; state_dim]
                } else {
                    mean
                };
                var[0] = 1e9; // a dimension the sum does not use
                let mut want = (vec![0.0; state_dim], vec![0.0; state_dim]);
                let mut got = (vec![0.0; state_dim], vec![0.0; state_dim]);
                let v_want = f.expect_scalar(&mean, &var, &mut want.0, &mut want.1);
                let v_got = f.expect(&mean, &var, &mut got.0, &mut got.1);
                let what = format!("n {n} k {k} trial {trial}");
                close(&format!("{what} E"), &[v_got], &[v_want], 1e-300);
                let scale = |v: &[f64]| v.iter().fold(1e-300f64, |m, x| m.max(x.abs()));
                close(&format!("{what} dE/dm"), &got.0, &want.0, scale(&want.0));
                close(&format!("{what} dE/dS"), &got.1, &want.1, scale(&want.1));
                for mass in [1e-6, 0.01, 10.0] {
                    let avg = Average {
                        weights: &values,
                        mass,
                    };
                    let v_want =
                        f.expect_with_average_scalar(avg, &mean, &var, &mut want.0, &mut want.1);
                    let v_got = f.expect_with_average(avg, &mean, &var, &mut got.0, &mut got.1);
                    let what = format!("{what} mass {mass}");
                    close(&format!("{what} E+A"), &[v_got], &[v_want], 1e-300);
                    close(&format!("{what} d/dm"), &got.0, &want.0, scale(&want.0));
                    close(&format!("{what} d/dS"), &got.1, &want.1, scale(&want.1));
                }
            }
        }
    }

    #[test]
    fn expectation_matches_monte_carlo() {
        let f = example();
        let mean = [0.2, 5.0, -0.1];
        let var: [f64; 3] = [0.09, 4.0, 0.04];
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 400_000;
        let (mut sum, mut sum_sq) = (0.0, 0.0);
        let mut s = [0.0; 3];
        for _ in 0..n {
            for d in 0..3 {
                let z: f64 = StandardNormal.sample(&mut rng);
                s[d] = mean[d] + var[d].sqrt() * z;
            }
            let v = f.eval(&s);
            sum += v;
            sum_sq += v * v;
        }
        let mc = sum / n as f64;
        let se = ((sum_sq / n as f64 - mc * mc) / n as f64).sqrt();
        let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
        let exact = f.expect(&mean, &var, &mut dm, &mut dv);
        assert!(
            (exact - mc).abs() < 4.0 * se,
            "exact {exact} mc {mc} ± {se}"
        );
    }

    #[test]
    fn zero_variance_gives_the_point_value() {
        let f = example();
        let s = [0.3, 1.0, 0.2];
        let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
        let e = f.expect(&s, &[0.0; 3], &mut dm, &mut dv);
        assert!((e - f.eval(&s)).abs() < 1e-14);
    }

    #[test]
    fn derivatives_match_finite_differences() {
        let f = example();
        let mean = [0.2, 0.0, -0.1];
        let var = [0.09, 0.5, 0.04];
        let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
        f.expect(&mean, &var, &mut dm, &mut dv);
        let h = 1e-6;
        let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
        for d in 0..3 {
            let (mut mp, mut mm) = (mean, mean);
            mp[d] += h;
            mm[d] -= h;
            let fd = (f.expect(&mp, &var, &mut a, &mut b) - f.expect(&mm, &var, &mut a, &mut b))
                / (2.0 * h);
            assert!((fd - dm[d]).abs() < 1e-8, "mean {d}: {fd} vs {}", dm[d]);
            let (mut vp, mut vm) = (var, var);
            vp[d] += h;
            vm[d] -= h;
            let fd = (f.expect(&mean, &vp, &mut a, &mut b) - f.expect(&mean, &vm, &mut a, &mut b))
                / (2.0 * h);
            assert!((fd - dv[d]).abs() < 1e-8, "var {d}: {fd} vs {}", dv[d]);
        }
        assert_eq!((dm[1], dv[1]), (0.0, 0.0));
    }

    /// The average term alone, through a sum whose GP weights are zero.
    fn average_only(f: &SeSum) -> SeSum {
        let mut g = f.clone();
        g.set_weights(&vec![0.0; f.len()]);
        g
    }

    #[test]
    fn average_is_the_ratio_of_two_expectations() {
        // A = E[Σ v_i k_i] / (E[Σ k_i] + ε σf²-free): check against two plain expectations.
        let f = example();
        let v = [0.4, 2.0, -0.7];
        let ones = [1.0; 3];
        let (mean, var) = ([0.2, 5.0, -0.1], [0.09, 4.0, 0.04]);
        let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
        for mass in [1e-3, 0.3] {
            let mut num = f.clone();
            num.set_weights(&v);
            let mut den = f.clone();
            den.set_weights(&ones);
            let ratio = num.expect(&mean, &var, &mut a, &mut b)
                / (den.expect(&mean, &var, &mut a, &mut b) + mass * f.signal_var);
            let g = average_only(&f);
            let avg = Average { weights: &v, mass };
            let got = g.expect_with_average(avg, &mean, &var, &mut a, &mut b);
            assert!((got - ratio).abs() < 1e-12, "mass {mass}: {got} vs {ratio}");
            // The sum part is the plain expectation.
            let both = f.expect_with_average(avg, &mean, &var, &mut a, &mut b);
            let plain = f.expect(&mean, &var, &mut a, &mut b);
            assert!((both - plain - got).abs() < 1e-12);
        }
    }

    #[test]
    fn average_at_zero_variance_is_the_point_value() {
        let f = example();
        let v = [0.4, 2.0, -0.7];
        let avg = Average {
            weights: &v,
            mass: 0.05,
        };
        let s = [0.3, 1.0, 0.2];
        let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
        let e = f.expect_with_average(avg, &s, &[0.0; 3], &mut dm, &mut dv);
        assert!((e - f.eval_with_average(avg, &s)).abs() < 1e-13);
        // Far from every centre the average falls to zero and only the (tiny) sum is left.
        let far = [40.0, 0.0, 40.0];
        assert!(f.eval_with_average(avg, &far).abs() < 1e-12);
        // At the second centre, by hand: kernel weights 1 (itself), exp(−½ r) of the others
        // with r = Σ_d (Δ_d / ℓ_d)² over dimensions 0 and 2 (ℓ = 0.7, 0.4).
        let g = average_only(&f);
        let k1 = (-0.5 * ((0.4f64 / 0.7).powi(2) + (0.5f64 / 0.4).powi(2))).exp();
        let k3 = (-0.5 * ((0.9f64 / 0.7).powi(2) + (0.3f64 / 0.4).powi(2))).exp();
        let by_hand = (2.0 + 0.4 * k1 - 0.7 * k3) / (1.0 + k1 + k3 + 0.05);
        let got = g.eval_with_average(avg, &[0.5, 0.0, 0.3]);
        assert!((got - by_hand).abs() < 1e-14, "{got} vs {by_hand}");
    }

    #[test]
    fn average_derivatives_match_finite_differences() {
        let f = example();
        let v = [0.4, 2.0, -0.7];
        let mean = [0.2, 0.0, -0.1];
        let var = [0.09, 0.5, 0.04];
        for mass in [1e-4, 0.05, 2.0] {
            let avg = Average { weights: &v, mass };
            let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
            f.expect_with_average(avg, &mean, &var, &mut dm, &mut dv);
            let h = 1e-6;
            let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
            let mut e =
                |m: &[f64; 3], s: &[f64; 3]| f.expect_with_average(avg, m, s, &mut a, &mut b);
            for d in 0..3 {
                let (mut mp, mut mm) = (mean, mean);
                mp[d] += h;
                mm[d] -= h;
                let fd = (e(&mp, &var) - e(&mm, &var)) / (2.0 * h);
                assert!(
                    (fd - dm[d]).abs() < 1e-7,
                    "mass {mass} mean {d}: {fd} vs {}",
                    dm[d]
                );
                let (mut vp, mut vm) = (var, var);
                vp[d] += h;
                vm[d] -= h;
                let fd = (e(&mean, &vp) - e(&mean, &vm)) / (2.0 * h);
                assert!(
                    (fd - dv[d]).abs() < 1e-7,
                    "mass {mass} var {d}: {fd} vs {}",
                    dv[d]
                );
            }
            assert_eq!((dm[1], dv[1]), (0.0, 0.0));
        }
    }

    #[test]
    fn saturating_reward_is_the_spec_formula() {
        // R(s) = exp(−|W(s − z)|² / (2c²)) with W = diag(1, 0, 2).
        let r = SeSum::saturating_reward(&[1.0, 0.0, 0.0], &[1.0, 0.0, 2.0], 0.25).unwrap();
        let s = [0.9, 3.0, 0.05];
        let expected = (-((0.1f64).powi(2) + (2.0 * 0.05f64).powi(2)) / (2.0 * 0.0625)).exp();
        assert!((r.eval(&s) - expected).abs() < 1e-14);
    }

    #[test]
    fn rejects_bad_input() {
        assert!(SeSum::new(2, vec![2], &[1.0], 1.0, vec![0.0], vec![1.0]).is_err());
        assert!(SeSum::new(2, vec![0], &[f64::NAN], 1.0, vec![0.0], vec![1.0]).is_err());
        assert!(SeSum::new(2, vec![0], &[1.0], 1.0, vec![0.0, 1.0], vec![1.0]).is_err());
        assert!(SeSum::saturating_reward(&[0.0], &[1.0], 0.0).is_err());
    }
}
