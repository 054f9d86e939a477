//! The controller: state in, action out. Random exploration while there is no model; with a
//! model, gradient ascent on `Q` warm-started from the last action or the stored optimum of the
//! nearest support point, whichever scores higher. Used by the in-process learner and the
//! policy server alike; nothing allocates in [`Controller::act`].
//!
//! With a compute budget ([`ControllerConfig::budget_us`]) the search is anytime: when the
//! budget runs out it answers with the best action found, so compute alone never makes the
//! plant miss its deadline.

use crate::model::LearnedModel;
use crate::policy::search::{ActionBox, ActionSearch, SearchConfig, SearchError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

/// How the controller searches for an action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// The gradient-ascent settings.
    pub search: SearchConfig,
    /// Also screen the spread starts (slower, more robust) instead of refining the best warm start.
    pub multi_start: bool,
    /// Compute budget of one query, µs, from the moment the state arrives: the search stops
    /// when it runs out and answers with the best action found (no limit when absent).
    pub budget_us: Option<f64>,
    /// The policy server's warm-up, µs before a query is due (from the interval between the
    /// plant's decisions): it evaluates `Q` once on the last state, so the query finds the
    /// model in the cache, then polls for the query (busy) for up to twice this long before it
    /// blocks again. None: it blocks until the query comes.
    pub warm_up_us: Option<f64>,
}

/// Largest [`ControllerConfig::budget_us`], µs (one second).
pub const MAX_BUDGET_US: f64 = 1e6;

/// Largest [`ControllerConfig::warm_up_us`], µs (10 ms).
pub const MAX_WARM_UP_US: f64 = 1e4;

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            search: SearchConfig {
                gradient_tolerance: 1e-5,
                ..SearchConfig::default()
            },
            multi_start: false,
            budget_us: None,
            warm_up_us: None,
        }
    }
}

/// Where an action came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ActionSource {
    /// The learned policy.
    Policy,
    /// Uniform random exploration (no model yet).
    Exploration,
    /// The safe action: invalid state, or a search that produced no finite value.
    Safe,
}

/// What [`Controller::act`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    /// Where the action came from.
    pub source: ActionSource,
    /// `Q(s, a)` of the action, when a model was used.
    pub value: f64,
    /// Evaluations of `Q`.
    pub evaluations: usize,
    /// Whether the compute budget ran out before the search converged.
    pub out_of_time: bool,
}

/// A model together with the search state sized for it.
struct Loaded {
    model: LearnedModel,
    search: ActionSearch,
}

/// Turns states into actions with the latest model.
pub struct Controller {
    action_box: ActionBox,
    config: ControllerConfig,
    budget: Option<Duration>,
    state_dim: usize,
    loaded: Option<Loaded>,
    last_action: Vec<f64>,
    has_last: bool,
    rng: ChaCha8Rng,
}

impl Controller {
    /// A controller without a model (it explores) for states of `state_dim` and `action_box`.
    pub fn new(
        state_dim: usize,
        action_box: ActionBox,
        config: ControllerConfig,
        seed: u64,
    ) -> Self {
        let dim = action_box.dim();
        // Out-of-range budgets are refused by the config check; here they are clamped.
        let budget = config
            .budget_us
            .map(|us| Duration::from_secs_f64(us.clamp(0.0, MAX_BUDGET_US) * 1e-6));
        Self {
            action_box,
            budget,
            config,
            state_dim,
            loaded: None,
            last_action: vec![0.0; dim],
            has_last: false,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Installs a model with a policy (allocates: call between episodes or between queries).
    pub fn set_model(&mut self, model: LearnedModel) -> Result<(), SearchError> {
        let Some(policy) = model.policy.as_ref() else {
            return Err(SearchError::InvalidBox(
                "the model has no policy yet".into(),
            ));
        };
        if model.dynamics.state_dim() != self.state_dim || policy.action_box != self.action_box {
            return Err(SearchError::InvalidBox(format!(
                "model has {} states and box {:?}; controller has {} states and box {:?}",
                model.dynamics.state_dim(),
                policy.action_box,
                self.state_dim,
                self.action_box
            )));
        }
        let search = ActionSearch::new(
            &model.dynamics,
            policy.action_box.clone(),
            self.config.search.clone(),
        )?;
        self.loaded = Some(Loaded { model, search });
        Ok(())
    }

    /// The installed model, if any.
    pub fn model(&self) -> Option<&LearnedModel> {
        self.loaded.as_ref().map(|l| &l.model)
    }

    /// Forgets the last action (a new episode starts from rest).
    pub fn reset_episode(&mut self) {
        self.has_last = false;
    }

    /// Prepares for a query at decision `step` expected soon: looks up the nearest support
    /// point of `state` (the last state seen, say) and evaluates `Q` and its gradient there at
    /// the last action, so the query finds the model's data in the cache. Changes nothing
    /// that [`Self::act`] answers; does nothing without a model. Allocation-free.
    pub fn warm_up(&mut self, state: &[f64], step: usize) {
        let Some(Loaded { model, search }) = self.loaded.as_mut() else {
            return;
        };
        let Some(policy) = model.policy.as_ref() else {
            return;
        };
        if state.len() != self.state_dim || state.iter().any(|v| !v.is_finite()) {
            return;
        }
        let q = policy.action_value(&model.dynamics, step);
        let warm = policy.plan.warm_start(step);
        let stored = warm.action(warm.nearest_support(state));
        let a = if self.has_last {
            &self.last_action
        } else {
            stored
        };
        std::hint::black_box(search.touch(&q, state, a));
    }

    /// Writes the action for `state` at decision `step` of the episode (from 0) into `out`
    /// (length = action dimension). A finite-horizon plan uses the step's own value function;
    /// a discounted plan ignores it.
    pub fn act(&mut self, state: &[f64], step: usize, out: &mut [f64]) -> Decision {
        let deadline = self.budget.map(|b| Instant::now() + b);
        if state.len() != self.state_dim
            || state.iter().any(|v| !v.is_finite())
            || out.len() != self.action_box.dim()
        {
            self.action_box.safe_action(out);
            return Decision {
                source: ActionSource::Safe,
                value: f64::NAN,
                evaluations: 0,
                out_of_time: false,
            };
        }
        let Some(loaded) = self.loaded.as_mut() else {
            for (i, o) in out.iter_mut().enumerate() {
                *o = self
                    .rng
                    .random_range(self.action_box.lo[i]..=self.action_box.hi[i]);
            }
            return Decision {
                source: ActionSource::Exploration,
                value: f64::NAN,
                evaluations: 0,
                out_of_time: false,
            };
        };
        let Loaded { model, search } = loaded;
        let Some(policy) = model.policy.as_ref() else {
            self.action_box.safe_action(out);
            return Decision {
                source: ActionSource::Safe,
                value: f64::NAN,
                evaluations: 0,
                out_of_time: false,
            };
        };
        let q = policy.action_value(&model.dynamics, step);
        let warm = policy.plan.warm_start(step);
        let stored = warm.action(warm.nearest_support(state));
        let outcome = if self.config.multi_start {
            let warm: [&[f64]; 2] = [stored, &self.last_action];
            let count = if self.has_last { 2 } else { 1 };
            search.search_within(&q, state, &warm[..count], out, deadline)
        } else {
            // Climb from whichever warm start scores higher (evaluated once, with its gradient).
            let warm: [&[f64]; 2] = [stored, &self.last_action];
            let count = if self.has_last { 2 } else { 1 };
            search.refine_best_within(&q, state, &warm[..count], out, deadline)
        };
        if outcome.fell_back_to_safe || out.iter().any(|v| !v.is_finite()) {
            self.action_box.safe_action(out);
            self.has_last = false;
            return Decision {
                source: ActionSource::Safe,
                value: outcome.value,
                evaluations: outcome.evaluations,
                out_of_time: outcome.out_of_time,
            };
        }
        self.last_action.copy_from_slice(out);
        self.has_last = true;
        Decision {
            source: ActionSource::Policy,
            value: outcome.value,
            evaluations: outcome.evaluations,
            out_of_time: outcome.out_of_time,
        }
    }
}
