//! Value iteration over the support points (Algorithm 1, lines 4–8):
//! `V^{k+1}(s_i) = max_a Q^k(s_i, a)` for every support point, in parallel, then refit `β`,
//! until the largest change is below a tolerance or the sweep cap is reached.

use crate::dynamics::DynamicsModel;
use crate::expectation::SeSum;
use crate::gp::GpError;
use crate::policy::search::{SearchError, MAX_WARM_STARTS};
use crate::policy::{ActionBox, ActionSearch, ActionValue, SearchConfig};
use crate::value::ValueFunction;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Settings of value iteration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViConfig {
    /// Discount factor `γ` in `(0, 1)`.
    pub gamma: f64,
    /// Converged when `max_i |V^{k+1}(s_i) − V^k(s_i)|` is below this.
    pub tolerance: f64,
    /// Most sweeps.
    pub max_sweeps: usize,
    /// Clip the targets to `[0, reward_max / (1 − γ)]`, the range of a true value.
    pub clip_values: bool,
    /// Largest immediate reward (1 for the saturating reward).
    pub reward_max: f64,
    /// The multi-start action search used at each support point.
    pub search: SearchConfig,
}

impl Default for ViConfig {
    fn default() -> Self {
        Self {
            gamma: 0.5,
            tolerance: 1e-4,
            max_sweeps: 100,
            clip_values: true,
            reward_max: 1.0,
            search: SearchConfig::default(),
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

/// Runs value iteration on `value`'s support points, updating its values, weights and stored
/// optimal actions in place.
pub fn value_iteration(
    dynamics: &DynamicsModel,
    reward: &SeSum,
    value: &mut ValueFunction,
    action_box: &ActionBox,
    config: &ViConfig,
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
    let upper = config.reward_max / (1.0 - config.gamma);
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
            value: Some(value.as_se_sum()),
            gamma: config.gamma,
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
