//! Value iteration over the support points (Algorithm 1, lines 4–8), in two forms:
//!
//! - [`value_iteration`]: the discounted fixed point, `V^{k+1}(s_i) = max_a Q^k(s_i, a)` for
//!   every support point, in parallel, then refit `β`, until the largest change is below a
//!   tolerance or the sweep cap is reached.
//! - [`backward_induction`]: the finite horizon of an episode's `T` decisions, undiscounted:
//!   `V_T = 0`, `V_t(s_i) = max_a E[R(s')] + E[V_{t+1}(s')]`, one sweep per decision, each
//!   stage's search warm-started from the stage after it.

use crate::dynamics::DynamicsModel;
use crate::gp::GpError;
use crate::policy::search::{SearchError, MAX_WARM_STARTS};
use crate::policy::{ActionBox, ActionSearch, ActionValue, SearchConfig};
use crate::reward::Reward;
use crate::value::{ValueBasis, ValueFunction};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;
use thiserror::Error;

/// What value iteration optimises.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// The undiscounted sum of the rewards over the episode's decisions, by backward
    /// induction: one value function per decision (see [`crate::plan::Plan::Episode`]).
    Episode,
    /// The discounted sum over an unbounded future, `γ = exp(−Δt / horizon_s)` for a decision
    /// interval `Δt`: one stationary value function.
    Discounted,
}

/// Settings of value iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViConfig {
    /// The finite-horizon episode return, or a discounted one.
    pub objective: Objective,
    /// Discounted objective: the time constant of the discount in seconds, so that the same
    /// setting plans as far ahead at any decision interval.
    pub horizon_s: f64,
    /// Converged when `max_i |V^{k+1}(s_i) − V^k(s_i)|` is below this.
    pub tolerance: f64,
    /// Most sweeps.
    pub max_sweeps: usize,
    /// Clip the targets to the range of a true value: `[0, reward_max / (1 − γ)]`, or
    /// `[0, reward_max · decisions left]` for an episode.
    pub clip_values: bool,
    /// Largest immediate reward (1 for the saturating reward).
    pub reward_max: f64,
    /// The multi-start action search used at each support point.
    pub search: SearchConfig,
    /// Episode objective: the multi-start search runs at the stages this many seconds apart
    /// (counted from the last decision); the stages between climb only from their warm starts
    /// (the next stage's optimum and the previous plan's). 0: every stage searches in full.
    pub full_search_every_s: f64,
}

impl Default for ViConfig {
    fn default() -> Self {
        Self {
            objective: Objective::Episode,
            horizon_s: 1.0,
            tolerance: 1e-4,
            max_sweeps: 100,
            clip_values: true,
            reward_max: 1.0,
            search: SearchConfig::default(),
            full_search_every_s: 0.0,
        }
    }
}

impl ViConfig {
    /// The discount per decision of `decision_s` seconds: `exp(−decision_s / horizon_s)`.
    pub fn gamma_for(&self, decision_s: f64) -> f64 {
        (-decision_s / self.horizon_s).exp()
    }

    /// Every how many stages the multi-start search runs, for decisions of `decision_s`
    /// seconds (1: every stage).
    pub fn full_search_every(&self, decision_s: f64) -> usize {
        if self.full_search_every_s > 0.0 && decision_s > 0.0 {
            ((self.full_search_every_s / decision_s).round() as usize).max(1)
        } else {
            1
        }
    }
}

/// How value iteration ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViReport {
    /// Sweeps performed.
    pub sweeps: usize,
    /// Largest change of a support value in the last sweep.
    pub max_change: f64,
    /// Whether the tolerance was met before the cap.
    pub converged: bool,
}

/// Why value iteration could not run.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ViError {
    /// The action box does not fit the model.
    #[error(transparent)]
    Search(#[from] SearchError),
    /// The value GP could not be refitted.
    #[error("value function refit failed: {0}")]
    Refit(#[from] GpError),
    /// The value function and the dynamics disagree in dimensions.
    #[error("dimension mismatch: {0}")]
    Dimension(String),
}

/// Runs discounted value iteration (discount `gamma`) on `value`'s support points, updating its
/// values, weights and stored optimal actions in place.
pub fn value_iteration(
    dynamics: &DynamicsModel,
    reward: &Reward,
    value: &mut ValueFunction,
    action_box: &ActionBox,
    config: &ViConfig,
    gamma: f64,
) -> Result<ViReport, ViError> {
    let (ds, da) = (dynamics.state_dim(), dynamics.action_dim());
    if value.state_dim() != ds || value.action_dim() != da || reward.state_dim() != ds {
        return Err(ViError::Dimension(format!(
            "dynamics {ds}+{da}, value {}+{}, reward {}",
            value.state_dim(),
            value.action_dim(),
            reward.state_dim()
        )));
    }
    // Validate once so that the per-worker constructions below cannot fail.
    let prototype = ActionSearch::new(dynamics, action_box.clone(), config.search.clone())?;
    let upper = config.reward_max / (1.0 - gamma);
    let n = value.len();
    let mut new_values = vec![0.0; n];
    let mut new_actions = vec![0.0; n * da];
    let mut report = ViReport {
        sweeps: 0,
        max_change: f64::INFINITY,
        converged: false,
    };
    while report.sweeps < config.max_sweeps {
        let q = ActionValue {
            dynamics,
            reward,
            value: Some(value),
            gamma,
        };
        let current: &ValueFunction = value;
        new_values
            .par_iter_mut()
            .zip(new_actions.par_chunks_mut(da))
            .enumerate()
            .for_each_init(
                || prototype.clone(),
                |search, (i, (v, a))| {
                    let s = current.support_point(i);
                    let warm: [&[f64]; 1] = [current.action(i)];
                    debug_assert!(warm.len() <= MAX_WARM_STARTS);
                    let outcome = search.search(&q, s, &warm, a);
                    let mut target = if outcome.value.is_finite() {
                        outcome.value
                    } else {
                        0.0
                    };
                    if config.clip_values {
                        target = target.clamp(0.0, upper);
                    }
                    *v = target;
                },
            );
        report.max_change = new_values
            .iter()
            .zip(value.values())
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        value.set_values(&new_values)?;
        value.set_actions(&new_actions)?;
        report.sweeps += 1;
        if report.max_change < config.tolerance {
            report.converged = true;
            break;
        }
    }
    Ok(report)
}

/// Backward induction over `decisions` stages on `basis`'s support points: returns
/// `V_0 … V_{decisions−1}` with each stage's optimal actions. Each stage's multi-start search is
/// warm-started from the stage after it at the same point and from `warm` (a previous plan's
/// stage of the same decision, or its nearest, at the nearest support point). The multi-start
/// search runs at the last stage and every `full_search_every` stages before it; the stages
/// between climb from their warm starts only.
#[allow(clippy::too_many_arguments)]
pub fn backward_induction(
    dynamics: &DynamicsModel,
    reward: &Reward,
    basis: &Arc<ValueBasis>,
    warm: Option<&[ValueFunction]>,
    action_box: &ActionBox,
    config: &ViConfig,
    decisions: usize,
    full_search_every: usize,
) -> Result<(Vec<ValueFunction>, ViReport), ViError> {
    let ds = dynamics.state_dim();
    let da = dynamics.action_dim();
    if basis.support().len() / basis.len() != ds || reward.state_dim() != ds {
        return Err(ViError::Dimension(format!(
            "dynamics {ds}+{da}, support rows of {}, reward {}",
            basis.support().len() / basis.len(),
            reward.state_dim()
        )));
    }
    if decisions == 0 {
        return Err(ViError::Dimension("an episode of zero decisions".into()));
    }
    let prototype = ActionSearch::new(dynamics, action_box.clone(), config.search.clone())?;
    let n = basis.len();
    let mut new_values = vec![0.0; n];
    let mut new_actions = vec![0.0; n * da];
    // Where a previous plan's point lies in this one's support (its nearest point).
    let warm_index: Vec<usize> = match warm {
        Some(w) if !w.is_empty() => (0..n)
            .map(|i| w[0].nearest_support(basis.support_point(i)))
            .collect(),
        _ => Vec::new(),
    };
    let mut stages: Vec<ValueFunction> = Vec::with_capacity(decisions);
    for t in (0..decisions).rev() {
        let next = stages.last();
        let q = ActionValue {
            dynamics,
            reward,
            value: next,
            gamma: 1.0,
        };
        let upper = config.reward_max * (decisions - t) as f64;
        let full = next.is_none() || (decisions - 1 - t).is_multiple_of(full_search_every.max(1));
        let previous = warm
            .filter(|w| !w.is_empty())
            .map(|w| &w[t.min(w.len() - 1)]);
        new_values
            .par_iter_mut()
            .zip(new_actions.par_chunks_mut(da))
            .enumerate()
            .for_each_init(
                || prototype.clone(),
                |search, (i, (v, a))| {
                    let s = basis.support_point(i);
                    let mut starts: [&[f64]; 2] = [&[], &[]];
                    let mut count = 0;
                    if let Some(next) = next {
                        starts[count] = next.action(i);
                        count += 1;
                    }
                    if let Some(p) = previous {
                        starts[count] = p.action(warm_index[i]);
                        count += 1;
                    }
                    debug_assert!(count <= MAX_WARM_STARTS);
                    let outcome = if full {
                        search.search(&q, s, &starts[..count], a)
                    } else {
                        search.refine_best_within(&q, s, &starts[..count], a, None)
                    };
                    let mut target = if outcome.value.is_finite() {
                        outcome.value
                    } else {
                        0.0
                    };
                    if config.clip_values {
                        target = target.clamp(0.0, upper);
                    }
                    *v = target;
                },
            );
        let mut stage = ValueFunction::on(basis.clone());
        stage.set_values(&new_values)?;
        stage.set_actions(&new_actions)?;
        stages.push(stage);
    }
    stages.reverse();
    Ok((
        stages,
        ViReport {
            sweeps: decisions,
            max_change: 0.0,
            converged: true,
        },
    ))
}
