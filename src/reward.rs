//! The task's reward on the next state, `R(s) = Σ_k w_k exp(−|W(s − z)|² / (2 c_k²))`: the
//! saturating bump at the goal (SPEC §4), optionally mixed with a narrower one, and its
//! closed-form expectation under the dynamics' Gaussian (one [`SeSum`] per term).
//!
//! A wide bump reaches far from the goal (it shapes the approach); a narrow one is steep near
//! it (its gains at centimetres from the goal stand out of the value function's noise). Shares
//! sum to one, so the largest reward stays 1.

use crate::expectation::{SeSum, SeSumError};

/// Most state dimensions a reward of several terms can take (its gradients are summed on the
/// stack).
pub const MAX_REWARD_STATE: usize = 64;

/// A weighted sum of saturating bumps at one goal.
#[derive(Debug, Clone, PartialEq)]
pub struct Reward {
    terms: Vec<(f64, SeSum)>,
}

impl From<SeSum> for Reward {
    /// The reward of one term, weight 1.
    fn from(sum: SeSum) -> Self {
        Self {
            terms: vec![(1.0, sum)],
        }
    }
}

impl Reward {
    /// `Σ_k w_k · term_k`: at least one term, positive finite weights, one state dimension, at
    /// most [`MAX_REWARD_STATE`] of it when there are several terms.
    pub fn new(terms: Vec<(f64, SeSum)>) -> Result<Self, SeSumError> {
        let Some(first) = terms.first() else {
            return Err(SeSumError::Dimension("a reward of no terms".into()));
        };
        let ds = first.1.state_dim();
        if let Some((w, _)) = terms.iter().find(|(w, _)| !(w.is_finite() && *w > 0.0)) {
            return Err(SeSumError::InvalidValue(format!("reward term weight {w}")));
        }
        if terms.iter().any(|(_, t)| t.state_dim() != ds) {
            return Err(SeSumError::Dimension(
                "reward terms on states of different dimensions".into(),
            ));
        }
        if terms.len() > 1 && ds > MAX_REWARD_STATE {
            return Err(SeSumError::Dimension(format!(
                "a reward of several terms on a {ds}-dimensional state (at most {MAX_REWARD_STATE})"
            )));
        }
        Ok(Self { terms })
    }

    /// Dimension of the states the reward takes.
    pub fn state_dim(&self) -> usize {
        self.terms[0].1.state_dim()
    }

    /// The terms and their weights.
    pub fn terms(&self) -> &[(f64, SeSum)] {
        &self.terms
    }

    /// `R(s)` at a deterministic state.
    pub fn eval(&self, s: &[f64]) -> f64 {
        self.terms.iter().map(|(w, t)| w * t.eval(s)).sum()
    }

    /// `E[R(s)]` for `s ~ N(mean, diag(var))`; writes `∂E/∂mean` and `∂E/∂var` (vectorised).
    pub fn expect(&self, mean: &[f64], var: &[f64], d_mean: &mut [f64], d_var: &mut [f64]) -> f64 {
        self.combine(d_mean, d_var, |t, dm, dv| t.expect(mean, var, dm, dv))
    }

    /// The value of [`Self::expect`] alone (the same to the bit, without the gradients' work).
    pub fn expect_value(&self, mean: &[f64], var: &[f64]) -> f64 {
        let (w0, first) = &self.terms[0];
        let mut total = w0 * first.expect_value(mean, var);
        for (w, term) in &self.terms[1..] {
            total += w * term.expect_value(mean, var);
        }
        total
    }

    /// [`Self::expect`] through the plain scalar code (the oracle).
    pub fn expect_scalar(
        &self,
        mean: &[f64],
        var: &[f64],
        d_mean: &mut [f64],
        d_var: &mut [f64],
    ) -> f64 {
        self.combine(d_mean, d_var, |t, dm, dv| {
            t.expect_scalar(mean, var, dm, dv)
        })
    }

    /// Sums `w_k · expect_k` and its gradients over the terms (no allocation).
    #[inline(always)]
    fn combine(
        &self,
        d_mean: &mut [f64],
        d_var: &mut [f64],
        mut expect: impl FnMut(&SeSum, &mut [f64], &mut [f64]) -> f64,
    ) -> f64 {
        let (w0, first) = &self.terms[0];
        let mut total = w0 * expect(first, d_mean, d_var);
        if self.terms.len() == 1 {
            if *w0 != 1.0 {
                d_mean
                    .iter_mut()
                    .chain(d_var.iter_mut())
                    .for_each(|g| *g *= w0);
            }
            return total;
        }
        d_mean
            .iter_mut()
            .chain(d_var.iter_mut())
            .for_each(|g| *g *= w0);
        let n = d_mean.len();
        let (mut dm, mut dv) = ([0.0; MAX_REWARD_STATE], [0.0; MAX_REWARD_STATE]);
        for (w, term) in &self.terms[1..] {
            total += w * expect(term, &mut dm[..n], &mut dv[..n]);
            for j in 0..n {
                d_mean[j] += w * dm[j];
                d_var[j] += w * dv[j];
            }
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_widths() -> Reward {
        let goal = [1.0, 0.0, 0.0];
        let weights = [1.0, 1.0, 0.5];
        Reward::new(vec![
            (
                0.6,
                SeSum::saturating_reward(&goal, &weights, 0.25).unwrap(),
            ),
            (
                0.4,
                SeSum::saturating_reward(&goal, &weights, 0.05).unwrap(),
            ),
        ])
        .unwrap()
    }

    #[test]
    fn a_mixture_is_the_weighted_sum_of_the_formula() {
        let r = two_widths();
        let s = [0.97, 0.01, 0.1];
        let d2 = 0.03f64.powi(2) + 0.01f64.powi(2) + (0.5f64 * 0.1).powi(2);
        let want = 0.6 * (-d2 / (2.0 * 0.0625)).exp() + 0.4 * (-d2 / (2.0 * 0.0025)).exp();
        assert!(
            (r.eval(&s) - want).abs() < 1e-14,
            "{} vs {want}",
            r.eval(&s)
        );
        assert_eq!(r.eval(&[1.0, 0.0, 0.0]), 1.0);
    }

    #[test]
    fn the_expectation_matches_monte_carlo_and_its_gradient_finite_differences() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let r = two_widths();
        let mean = [0.96, 0.02, 0.05];
        let var = [0.0004, 0.0009, 0.01];
        let (mut dm, mut dv) = ([0.0; 3], [0.0; 3]);
        let e = r.expect(&mean, &var, &mut dm, &mut dv);
        let (mut sm, mut sv) = ([0.0; 3], [0.0; 3]);
        let es = r.expect_scalar(&mean, &var, &mut sm, &mut sv);
        assert!((e - es).abs() < 1e-12);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let n = 400_000;
        let mut acc = 0.0;
        for _ in 0..n {
            let s: Vec<f64> = (0..3)
                .map(|d| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    mean[d] + var[d].sqrt() * z
                })
                .collect();
            acc += r.eval(&s);
        }
        let mc = acc / n as f64;
        assert!((mc - e).abs() < 3e-3, "Monte Carlo {mc} vs closed form {e}");
        let h = 1e-6;
        for d in 0..3 {
            let (mut up, mut down) = (mean, mean);
            up[d] += h;
            down[d] -= h;
            let (mut a, mut b) = ([0.0; 3], [0.0; 3]);
            let fd = (r.expect(&up, &var, &mut a, &mut b) - r.expect(&down, &var, &mut a, &mut b))
                / (2.0 * h);
            assert!((fd - dm[d]).abs() < 1e-6, "d mean {d}: {fd} vs {}", dm[d]);
            assert!((sm[d] - dm[d]).abs() < 1e-12);
            let (mut up, mut down) = (var, var);
            up[d] += h * 1e-2;
            down[d] -= h * 1e-2;
            let fd = (r.expect(&mean, &up, &mut a, &mut b)
                - r.expect(&mean, &down, &mut a, &mut b))
                / (2.0 * h * 1e-2);
            assert!(
                (fd - dv[d]).abs() < 1e-4 * dv[d].abs().max(1.0),
                "d var {d}: {fd} vs {}",
                dv[d]
            );
        }
    }

    #[test]
    fn rejects_bad_terms() {
        let t = SeSum::saturating_reward(&[0.0], &[1.0], 0.2).unwrap();
        assert!(Reward::new(vec![]).is_err());
        assert!(Reward::new(vec![(0.0, t.clone())]).is_err());
        assert!(Reward::new(vec![(f64::NAN, t.clone())]).is_err());
        let other = SeSum::saturating_reward(&[0.0, 0.0], &[1.0, 1.0], 0.2).unwrap();
        assert!(Reward::new(vec![(0.5, t), (0.5, other)]).is_err());
    }
}
