//! The value function: a GP over the support points with weights `β = (K_V + σn² I)⁻¹ V`,
//! and the optimal action stored at every support point (the policy server's warm start).

use crate::expectation::SeSum;
use crate::gp::likelihood::cholesky_with_jitter;
use crate::gp::{GpError, GpHyperparameters, SeArd};
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};

/// `V(s) = Σ_i β_i k(s, s_i)` over support points `s_i`, with the optimal action at each.
#[derive(Debug, Clone)]
pub struct ValueFunction {
    state_dim: usize,
    action_dim: usize,
    hyper: GpHyperparameters,
    support: Vec<f64>,
    values: Vec<f64>,
    actions: Vec<f64>,
    chol: Cholesky<f64, Dyn>,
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
    ) -> Result<Self, GpError> {
        hyper.validate(state_dim)?;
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
        let kernel = SeArd::new(&hyper);
        let row = |i: usize| &support[i * state_dim..(i + 1) * state_dim];
        let k = DMatrix::from_fn(n, n, |i, j| kernel.eval(row(i), row(j)));
        let chol =
            cholesky_with_jitter(&k, hyper.noise_std * hyper.noise_std, kernel.signal_var())?;
        let sum = SeSum::new(
            state_dim,
            (0..state_dim).collect(),
            &hyper.lengthscales,
            kernel.signal_var(),
            support.clone(),
            vec![0.0; n],
        )
        .map_err(|e| GpError::InvalidValue(e.to_string()))?;
        Ok(Self {
            state_dim,
            action_dim,
            hyper,
            support,
            values: vec![0.0; n],
            actions: vec![0.0; n * action_dim],
            chol,
            sum,
        })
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
        self.state_dim
    }

    /// Action dimension of the stored actions.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The value GP's hyperparameters (over the state).
    pub fn hyperparameters(&self) -> &GpHyperparameters {
        &self.hyper
    }

    /// Support point `i`.
    pub fn support_point(&self, i: usize) -> &[f64] {
        &self.support[i * self.state_dim..(i + 1) * self.state_dim]
    }

    /// All support points, row-major.
    pub fn support(&self) -> &[f64] {
        &self.support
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
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// Replaces the stored optimal actions (row-major, one per support point).
    pub fn set_actions(&mut self, actions: &[f64]) -> Result<(), GpError> {
        if actions.len() != self.actions.len() {
            return Err(GpError::Dimension(format!(
                "{} action values for {} support points of {} actions",
                actions.len(),
                self.len(),
                self.action_dim
            )));
        }
        if actions.iter().any(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue("non-finite stored action".into()));
        }
        self.actions.copy_from_slice(actions);
        Ok(())
    }

    /// Sets the targets `V(s_i)` and refits `β = (K_V + σn² I)⁻¹ V`.
    pub fn set_values(&mut self, values: &[f64]) -> Result<(), GpError> {
        if values.len() != self.len() {
            return Err(GpError::Dimension(format!(
                "{} values for {} support points",
                values.len(),
                self.len()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(GpError::InvalidValue(format!("value {i} is {}", values[i])));
        }
        let beta = self.chol.solve(&DVector::from_column_slice(values));
        if let Some(i) = beta.iter().position(|b| !b.is_finite()) {
            return Err(GpError::InvalidValue(format!(
                "values give a non-finite weight β[{i}] (values too large)"
            )));
        }
        self.values.copy_from_slice(values);
        self.sum.set_weights(beta.as_slice());
        Ok(())
    }

    /// The weights `β`.
    pub fn weights(&self) -> &[f64] {
        self.sum.weights()
    }

    /// The SE sum `Σ_i β_i k(s, s_i)` whose Gaussian expectation is `E[V(s')]`.
    pub fn as_se_sum(&self) -> &SeSum {
        &self.sum
    }

    /// `V(s)` at a deterministic state.
    pub fn eval(&self, s: &[f64]) -> f64 {
        self.sum.eval(s)
    }

    /// Index of the support point nearest to `s` in the kernel's metric.
    pub fn nearest_support(&self, s: &[f64]) -> usize {
        let mut best = (f64::INFINITY, 0);
        for (i, p) in self.support.chunks_exact(self.state_dim).enumerate() {
            let mut r = 0.0;
            for ((x, c), l) in s.iter().zip(p).zip(&self.hyper.lengthscales) {
                let d = (x - c) / l;
                r += d * d;
            }
            if r < best.0 {
                best = (r, i);
            }
        }
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_interpolate_the_values_up_to_the_noise() {
        let hyper = GpHyperparameters {
            lengthscales: vec![0.5],
            signal_std: 1.0,
            noise_std: 1e-4,
        };
        let mut vf = ValueFunction::new(1, 1, vec![-1.0, 0.0, 0.7, 1.5], hyper).unwrap();
        let targets = [0.2, 1.0, 0.6, -0.3];
        vf.set_values(&targets).unwrap();
        for (i, t) in targets.iter().enumerate() {
            assert!((vf.eval(vf.support_point(i)) - t).abs() < 1e-5);
        }
        assert_eq!(vf.nearest_support(&[0.6]), 2);
        assert!(vf.set_values(&[1.0]).is_err());
        assert!(vf.set_values(&[f64::NAN, 0.0, 0.0, 0.0]).is_err());
    }
}
