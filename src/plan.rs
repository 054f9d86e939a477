//! The value functions a policy decides with: one discounted value function, or one value
//! function per decision of a finite-horizon episode.
//!
//! - [`Plan::Discounted`]: `Q(s, a) = E[R(s')] + γ E[V(s')]` at every decision (the paper's).
//! - [`Plan::Episode`]: `V_0 … V_{T−1}` from backward induction over the episode's `T`
//!   decisions, undiscounted, as an episode is judged: decision `t` maximises
//!   `Q_t(s, a) = E[R(s')] + E[V_{t+1}(s')]`, with no value term at the last decision. The
//!   policy knows how many decisions are left, which a stationary policy cannot.
//!
//! Decisions past the horizon (a plant that runs longer than the model was planned for) use the
//! last decision's `Q`.

use crate::dynamics::DynamicsModel;
use crate::policy::ActionValue;
use crate::reward::Reward;
use crate::value::ValueFunction;

/// A discounted value function or the value functions of an episode's decisions.
#[derive(Debug, Clone)]
pub enum Plan {
    /// One value function and the discount `γ` in `(0, 1)`.
    Discounted {
        /// Discount factor per decision.
        gamma: f64,
        /// The value function.
        value: ValueFunction,
    },
    /// `stages[t]` is `V_t`; its stored actions are decision `t`'s optima.
    Episode {
        /// One value function per decision, all on the same support points.
        stages: Vec<ValueFunction>,
    },
}

impl Plan {
    /// The decision index `step` clamped to the plan's horizon (0 for a discounted plan).
    pub fn stage_of(&self, step: usize) -> usize {
        match self {
            Plan::Discounted { .. } => 0,
            Plan::Episode { stages } => step.min(stages.len().saturating_sub(1)),
        }
    }

    /// Number of value functions (1 for a discounted plan, the horizon for an episode plan).
    pub fn stage_count(&self) -> usize {
        match self {
            Plan::Discounted { .. } => 1,
            Plan::Episode { stages } => stages.len(),
        }
    }

    /// The value functions, in decision order.
    pub fn stages(&self) -> &[ValueFunction] {
        match self {
            Plan::Discounted { value, .. } => std::slice::from_ref(value),
            Plan::Episode { stages } => stages,
        }
    }

    /// The value function whose stored optima warm-start decision `step`.
    pub fn warm_start(&self, step: usize) -> &ValueFunction {
        &self.stages()[self.stage_of(step)]
    }

    /// `Q` of decision `step`.
    pub fn action_value<'a>(
        &'a self,
        dynamics: &'a DynamicsModel,
        reward: &'a Reward,
        step: usize,
    ) -> ActionValue<'a> {
        match self {
            Plan::Discounted { gamma, value } => ActionValue {
                dynamics,
                reward,
                value: Some(value),
                gamma: *gamma,
            },
            Plan::Episode { stages } => ActionValue {
                dynamics,
                reward,
                value: stages.get(self.stage_of(step) + 1),
                gamma: 1.0,
            },
        }
    }
}
