//! The value function: a GP over the support points, `V(s) = m(s) + Σ_i β_i k(s, s_i)` with
//! `β = (K_V + σn² I)⁻¹ (V − m(S_sp))`, and the optimal action stored at every support point
//! (the policy server's warm start).
//!
//! The prior mean `m` is zero (the paper's) or the kernel-weighted average of the values
//! ([`ValuePrior::Average`]). With a zero mean the GP falls back to zero between support points,
//! so `V` has bumps at the points and dips between them; the action search exploits them, and
//! near the goal, where the true value is flat and the reward's own gradient is tiny, they set
//! where the robot stops. The average is flat where the values are, never overshoots them, and
//! leaves the GP only the residual to model (measured in `bench/RESULTS.md`).
//!
//! The support points, the kernel and the Cholesky factor live in a [`ValueBasis`] that the
//! value functions of every decision of a finite-horizon policy share.

use crate::expectation::{Average, SeSum};
use crate::gp::likelihood::cholesky_with_jitter;
use crate::gp::{GpError, GpHyperparameters, SeArd};
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// The prior mean the value GP models the residual of.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ValuePrior {
    /// Zero (the paper's): the GP reverts to zero away from the support points.
    Zero,
    /// The kernel-weighted average of the support values, with the kernel mass `mass` of a
    /// zero-valued pseudo-point, which pulls the value to zero where no support point is near
    /// (about where the summed kernel of the nearest points falls below `mass`).
    Average {
        /// Kernel mass of the zero-valued pseudo-point, in units of one support point at
        /// distance zero (`> 0`).
        mass: f64,
    },
}

impl ValuePrior {
    /// Checks the mass of an average prior.
    pub fn validate(&self) -> Result<(), GpError> {
        match self {
            ValuePrior::Zero => Ok(()),
            ValuePrior::Average { mass } if mass.is_finite() && *mass > 0.0 && *mass <= 1e3 => {
                Ok(())
            }
            ValuePrior::Average { mass } => Err(GpError::InvalidValue(format!(
                "average prior mass {mass} must be in (0, 1000]"
            ))),
        }
    }
}

/// What the value functions on one support set share: the points, the kernel, the Cholesky
/// factor of `K_V + σn² I` and, for the average prior, the kernel matrix itself.
#[derive(Debug)]
pub struct ValueBasis {
    state_dim: usize,
    action_dim: usize,
    hyper: GpHyperparameters,
    prior: ValuePrior,
    support: Vec<f64>,
    /// The support points by column (`kernels` layout) and the inverse lengthscales, for the
    /// nearest-point scan.
    columns: Vec<f64>,
    inv_lengthscales: Vec<f64>,
    chol: Cholesky<f64, Dyn>,
    /// `exp(−½ (s_i − s_j)ᵀ Λ⁻¹ (s_i − s_j))` (the kernel without `σf²`), for the average
    /// prior at the support points; empty for a zero prior.
    unit_kernel: DMatrix<f64>,
    /// A zero-weight SE sum over the support points: the template of every stage's weights.
    template: SeSum,
}

impl ValueBasis {
    /// A basis on `support` (row-major, `state_dim` columns).
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        support: Vec<f64>,
        hyper: GpHyperparameters,
        prior: ValuePrior,
    ) -> Result<Arc<Self>, GpError> {
        hyper.validate(state_dim)?;
        prior.validate()?;
        if support.is_empty() {
            return Err(GpError::NoData);
        }
        if !support.len().is_multiple_of(state_dim) {
            return Err(GpError::Dimension(format!(
                "{} support values are not rows of {state_dim}",
                support.len()
            )));
        }
        if support.iter().any(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue("non-finite support point".into()));
        }
        let n = support.len() / state_dim;
        let inv_lengthscales = hyper.lengthscales.iter().map(|l| 1.0 / l).collect();
        let kernel = SeArd::new(&hyper);
        let row = |i: usize| &support[i * state_dim..(i + 1) * state_dim];
        let k = DMatrix::from_fn(n, n, |i, j| kernel.eval(row(i), row(j)));
        let chol =
            cholesky_with_jitter(&k, hyper.noise_std * hyper.noise_std, kernel.signal_var())?;
        let unit_kernel = match prior {
            ValuePrior::Zero => DMatrix::zeros(0, 0),
            ValuePrior::Average { .. } => k / kernel.signal_var(),
        };
        let template = SeSum::new(
            state_dim,
            (0..state_dim).collect(),
            &hyper.lengthscales,
            kernel.signal_var(),
            support.clone(),
            vec![0.0; n],
        )
        .map_err(|e| GpError::InvalidValue(e.to_string()))?;
        Ok(Arc::new(Self {
            state_dim,
            action_dim,
            hyper,
            prior,
            columns: crate::kernels::to_columns(&support, state_dim),
            inv_lengthscales,
            support,
            chol,
            unit_kernel,
            template,
        }))
    }

    /// Number of support points.
    pub fn len(&self) -> usize {
        self.support.len() / self.state_dim
    }

    /// Whether there are no support points (never true for a constructed basis).
    pub fn is_empty(&self) -> bool {
        self.support.is_empty()
    }

    /// All support points, row-major.
    pub fn support(&self) -> &[f64] {
        &self.support
    }

    /// Support point `i`.
    pub fn support_point(&self, i: usize) -> &[f64] {
        &self.support[i * self.state_dim..(i + 1) * self.state_dim]
    }

    /// Index of the support point nearest to `s` in the kernel's metric (the first of equally
    /// near ones): a vectorised scan ([`crate::kernels::nearest`]).
    pub fn nearest(&self, s: &[f64]) -> usize {
        crate::kernels::nearest(&self.columns, self.len(), s, &self.inv_lengthscales)
    }

    /// [`Self::nearest`] as a plain scan (the oracle the vectorised one is tested against).
    pub fn nearest_scalar(&self, s: &[f64]) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, p) in self.support.chunks_exact(self.state_dim).enumerate() {
            let mut r = 0.0;
            for ((x, c), l) in s.iter().zip(p).zip(&self.inv_lengthscales) {
                let d = (x - c) * l;
                r += d * d;
            }
            if r < best.0 {
                best = (r, i);
            }
        }
        best.1
    }
}

/// `V(s) = m(s) + Σ_i β_i k(s, s_i)` over a [`ValueBasis`], with the optimal action at each point.
#[derive(Debug, Clone)]
pub struct ValueFunction {
    basis: Arc<ValueBasis>,
    values: Vec<f64>,
    actions: Vec<f64>,
    sum: SeSum,
}

impl ValueFunction {
    /// A value function on `support` (row-major, `state_dim` columns) that is zero everywhere,
    /// with all stored actions zero.
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        support: Vec<f64>,
        hyper: GpHyperparameters,
        prior: ValuePrior,
    ) -> Result<Self, GpError> {
        Ok(Self::on(ValueBasis::new(
            state_dim, action_dim, support, hyper, prior,
        )?))
    }

    /// A value function on `basis`, zero everywhere, with all stored actions zero.
    pub fn on(basis: Arc<ValueBasis>) -> Self {
        let n = basis.len();
        Self {
            values: vec![0.0; n],
            actions: vec![0.0; n * basis.action_dim],
            sum: basis.template.clone(),
            basis,
        }
    }

    /// The basis (support points, kernel, factor) this value function is built on.
    pub fn basis(&self) -> &Arc<ValueBasis> {
        &self.basis
    }

    /// Number of support points.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Whether there are no support points (never true for a constructed value function).
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// State dimension.
    pub fn state_dim(&self) -> usize {
        self.basis.state_dim
    }

    /// Action dimension of the stored actions.
    pub fn action_dim(&self) -> usize {
        self.basis.action_dim
    }

    /// The value GP's hyperparameters (over the state).
    pub fn hyperparameters(&self) -> &GpHyperparameters {
        &self.basis.hyper
    }

    /// The prior mean.
    pub fn prior(&self) -> ValuePrior {
        self.basis.prior
    }

    /// Support point `i`.
    pub fn support_point(&self, i: usize) -> &[f64] {
        self.basis.support_point(i)
    }

    /// All support points, row-major.
    pub fn support(&self) -> &[f64] {
        &self.basis.support
    }

    /// The value targets `V(s_i)` the weights were fitted to.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// The stored optimal actions, row-major.
    pub fn actions(&self) -> &[f64] {
        &self.actions
    }

    /// The stored optimal action of support point `i`.
    pub fn action(&self, i: usize) -> &[f64] {
        let da = self.basis.action_dim;
        &self.actions[i * da..(i + 1) * da]
    }

    /// Replaces the stored optimal actions (row-major, one per support point).
    pub fn set_actions(&mut self, actions: &[f64]) -> Result<(), GpError> {
        if actions.len() != self.actions.len() {
            return Err(GpError::Dimension(format!(
                "{} action values for {} support points of {} actions",
                actions.len(),
                self.len(),
                self.action_dim()
            )));
        }
        if actions.iter().any(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue("non-finite stored action".into()));
        }
        self.actions.copy_from_slice(actions);
        Ok(())
    }

    /// Sets the targets `V(s_i)` and refits `β = (K_V + σn² I)⁻¹ (V − m(S_sp))`.
    pub fn set_values(&mut self, values: &[f64]) -> Result<(), GpError> {
        let n = self.len();
        if values.len() != n {
            return Err(GpError::Dimension(format!(
                "{} values for {n} support points",
                values.len()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue(format!("value {i} is {}", values[i])));
        }
        let mut residual = DVector::from_column_slice(values);
        if let ValuePrior::Average { mass } = self.basis.prior {
            // m(s_i) = Σ_j V_j k̃_ij / (Σ_j k̃_ij + mass).
            let k = &self.basis.unit_kernel;
            for i in 0..n {
                let (mut num, mut den) = (0.0, 0.0);
                for j in 0..n {
                    num += k[(i, j)] * values[j];
                    den += k[(i, j)];
                }
                residual[i] -= num / (den + mass);
            }
        }
        let beta = self.basis.chol.solve(&residual);
        if let Some(i) = beta.iter().position(|b| !b.is_finite()) {
            return Err(GpError::InvalidValue(format!(
                "values give a non-finite weight β[{i}] (values too large)"
            )));
        }
        self.values.copy_from_slice(values);
        self.sum.set_weights(beta.as_slice());
        Ok(())
    }

    /// The weights `β` of the GP residual.
    pub fn weights(&self) -> &[f64] {
        self.sum.weights()
    }

    /// `V(s)` at a deterministic state.
    pub fn eval(&self, s: &[f64]) -> f64 {
        match self.basis.prior {
            ValuePrior::Zero => self.sum.eval(s),
            ValuePrior::Average { mass } => self.sum.eval_with_average(
                Average {
                    weights: &self.values,
                    mass,
                },
                s,
            ),
        }
    }

    /// `E[V(s)]` for `s ~ N(mean, diag(var))`; writes `∂E/∂mean` and `∂E/∂var`.
    pub fn expect(&self, mean: &[f64], var: &[f64], d_mean: &mut [f64], d_var: &mut [f64]) -> f64 {
        match self.basis.prior {
            ValuePrior::Zero => self.sum.expect(mean, var, d_mean, d_var),
            ValuePrior::Average { mass } => self.sum.expect_with_average(
                Average {
                    weights: &self.values,
                    mass,
                },
                mean,
                var,
                d_mean,
                d_var,
            ),
        }
    }

    /// The value of [`Self::expect`] alone (the same to the bit, without the gradients' work).
    pub fn expect_value(&self, mean: &[f64], var: &[f64]) -> f64 {
        match self.basis.prior {
            ValuePrior::Zero => self.sum.expect_value(mean, var),
            ValuePrior::Average { mass } => self.sum.expect_with_average_value(
                Average {
                    weights: &self.values,
                    mass,
                },
                mean,
                var,
            ),
        }
    }

    /// [`Self::expect`] in plain scalar code (the reference of tests and benchmarks).
    pub fn expect_scalar(
        &self,
        mean: &[f64],
        var: &[f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> f64 {
        match self.basis.prior {
            ValuePrior::Zero => self.sum.expect_scalar(mean, var, d_mean, d_var),
            ValuePrior::Average { mass } => self.sum.expect_with_average_scalar(
                Average {
                    weights: &self.values,
                    mass,
                },
                mean,
                var,
                d_mean,
                d_var,
            ),
        }
    }

    /// Index of the support point nearest to `s` in the kernel's metric.
    pub fn nearest_support(&self, s: &[f64]) -> usize {
        self.basis.nearest(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hyper(noise: f64) -> GpHyperparameters {
        GpHyperparameters {
            lengthscales: vec![0.5],
            signal_std: 1.0,
            noise_std: noise,
        }
    }

    #[test]
    fn weights_interpolate_the_values_up_to_the_noise() {
        let targets = [0.2, 1.0, 0.6, -0.3];
        for prior in [ValuePrior::Zero, ValuePrior::Average { mass: 0.01 }] {
            let mut vf =
                ValueFunction::new(1, 1, vec![-1.0, 0.0, 0.7, 1.5], hyper(1e-4), prior).unwrap();
            vf.set_values(&targets).unwrap();
            for (i, t) in targets.iter().enumerate() {
                assert!((vf.eval(vf.support_point(i)) - t).abs() < 1e-5, "{prior:?}");
            }
            assert_eq!(vf.nearest_support(&[0.6]), 2);
            assert!(vf.set_values(&[1.0]).is_err());
            assert!(vf.set_values(&[f64::NAN, 0.0, 0.0, 0.0]).is_err());
        }
    }

    #[test]
    fn the_vectorised_nearest_point_is_the_scan_s() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for (n, dim) in [(1, 2), (7, 3), (8, 1), (400, 6), (401, 6)] {
            let support: Vec<f64> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let h = GpHyperparameters {
                lengthscales: (0..dim).map(|_| rng.random_range(0.1..1.0)).collect(),
                signal_std: 1.0,
                noise_std: 0.1,
            };
            let basis = ValueBasis::new(dim, 1, support.clone(), h, ValuePrior::Zero).unwrap();
            for t in 0..200 {
                // Random states, and the support points themselves (distance zero).
                let s: Vec<f64> = if t % 4 == 0 {
                    basis.support_point(t % n).to_vec()
                } else {
                    (0..dim).map(|_| rng.random_range(-1.5..1.5)).collect()
                };
                assert_eq!(
                    basis.nearest(&s),
                    basis.nearest_scalar(&s),
                    "n {n} dim {dim}"
                );
            }
        }
    }

    #[test]
    fn the_average_prior_keeps_a_plateau_flat_where_the_zero_prior_dips() {
        // Equal values on points two lengthscales apart: the zero-mean GP sags between them
        // (toward its prior, zero); with the average as prior mean the residual is zero and
        // the value stays at the plateau's level.
        let support: Vec<f64> = (0..6).map(|i| i as f64).collect();
        let values = [5.0; 6];
        let h = GpHyperparameters {
            lengthscales: vec![0.3],
            signal_std: 1.0,
            noise_std: 0.1,
        };
        let mut zero =
            ValueFunction::new(1, 1, support.clone(), h.clone(), ValuePrior::Zero).unwrap();
        zero.set_values(&values).unwrap();
        let mut avg =
            ValueFunction::new(1, 1, support, h, ValuePrior::Average { mass: 1e-6 }).unwrap();
        avg.set_values(&values).unwrap();
        let mid = [2.5];
        assert!(
            zero.eval(&mid) < 0.8 * 5.0,
            "zero prior: {}",
            zero.eval(&mid)
        );
        assert!(
            (avg.eval(&mid) - 5.0).abs() < 1e-3,
            "average prior: {}",
            avg.eval(&mid)
        );
        // Far away both fall back to zero.
        assert!(avg.eval(&[40.0]).abs() < 1e-9 && zero.eval(&[40.0]).abs() < 1e-9);
    }

    #[test]
    fn stages_on_one_basis_share_it() {
        let basis = ValueBasis::new(
            1,
            1,
            vec![0.0, 1.0],
            hyper(0.1),
            ValuePrior::Average { mass: 0.01 },
        )
        .unwrap();
        let mut a = ValueFunction::on(basis.clone());
        let mut b = ValueFunction::on(basis.clone());
        a.set_values(&[1.0, 2.0]).unwrap();
        b.set_values(&[3.0, 3.0]).unwrap();
        assert!(Arc::ptr_eq(a.basis(), b.basis()));
        assert!(a.eval(&[0.5]) < b.eval(&[0.5]));
        assert!(ValuePrior::Average { mass: 0.0 }.validate().is_err());
        assert!(ValuePrior::Average { mass: f64::NAN }.validate().is_err());
    }
}
