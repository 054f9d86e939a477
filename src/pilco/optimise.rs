//! PILCO's policy search: the rollout's total expected cost `J(θ)` as an [`Objective`] of the
//! project's L-BFGS ([`minimize`]), and [`optimise_policy`], which runs it from the policy's
//! current parameters.

use super::moments::MomentError;
use super::policy::Policy;
use super::rollout::PilcoProblem;
use crate::gp::bfgs::{minimize, BfgsOptions, BfgsReport, Objective};

/// `J(θ)` of a rollout for L-BFGS: the value from a plain rollout, the gradient from one with
/// `dJ/dθ`. Parameters the policy or the rollout reject (a non-finite step, an indefinite
/// kernel of the centres) are infeasible: the value is `+∞`, and the first such error is kept.
pub struct PolicyObjective<'a, 'g, P: Policy> {
    /// The rollout's set-up.
    pub problem: &'a PilcoProblem<'g>,
    /// The policy, holding the parameters of the last evaluation.
    pub policy: P,
    /// The first error met, if any.
    pub error: Option<MomentError>,
}

impl<P: Policy> PolicyObjective<'_, '_, P> {
    fn keep<T>(&mut self, r: Result<T, MomentError>) -> Option<T> {
        match r {
            Ok(v) => Some(v),
            Err(e) => {
                self.error.get_or_insert(e);
                None
            }
        }
    }
}

impl<P: Policy> Objective for PolicyObjective<'_, '_, P> {
    fn value(&mut self, x: &[f64]) -> f64 {
        let set = self.policy.set_params(x);
        if self.keep(set).is_none() {
            return f64::INFINITY;
        }
        let r = self.problem.rollout(&self.policy);
        self.keep(r).map_or(f64::INFINITY, |r| r.total)
    }

    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) {
        let set = self.policy.set_params(x);
        let r = self.keep(set).and_then(|_| {
            let r = self.problem.rollout_with_gradient(&self.policy);
            self.keep(r)
        });
        match r {
            Some(r) => grad.copy_from_slice(r.gradient.as_slice()),
            None => grad.iter_mut().for_each(|g| *g = f64::NAN),
        }
    }
}

/// How a policy optimisation went.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyOptimisation {
    /// `J` at the starting parameters.
    pub initial_cost: f64,
    /// `J` at the returned parameters.
    pub final_cost: f64,
    /// The L-BFGS run.
    pub report: BfgsReport,
}

/// Minimises `J(θ)` over `lo ≤ θ ≤ hi` (finite bounds, in the order of [`Policy::params`]) from
/// the policy's current parameters, and leaves the policy at the optimum found. A named error
/// for bounds of the wrong size or a set-up the rollout rejects at the start.
pub fn optimise_policy<P: Policy + Clone>(
    problem: &PilcoProblem<'_>,
    policy: &mut P,
    lo: &[f64],
    hi: &[f64],
    options: &BfgsOptions,
) -> Result<PolicyOptimisation, MomentError> {
    let mut theta = policy.params();
    if lo.len() != theta.len() || hi.len() != theta.len() {
        return Err(MomentError::Parameters(format!(
            "bounds of {} and {} entries for {} parameters",
            lo.len(),
            hi.len(),
            theta.len()
        )));
    }
    if lo.iter().chain(hi).any(|v| !v.is_finite()) || lo.iter().zip(hi).any(|(l, h)| l > h) {
        return Err(MomentError::Parameters(
            "bounds must be finite with lo ≤ hi".into(),
        ));
    }
    let initial_cost = problem.rollout(policy)?.total;
    let mut objective = PolicyObjective {
        problem,
        policy: policy.clone(),
        error: None,
    };
    let report = minimize(&mut theta, lo, hi, options, &mut objective);
    policy.set_params(&theta)?;
    let final_cost = problem.rollout(policy)?.total;
    Ok(PolicyOptimisation {
        initial_cost,
        final_cost,
        report,
    })
}
