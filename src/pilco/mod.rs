//! Building blocks of the PILCO learner (Deisenroth & Rasmussen, 2011; issue 16), checked
//! against Monte Carlo: moment matching through the dynamics GPs ([`moments`]), the expected
//! saturating cost of a Gaussian state ([`cost`]) and the moments of the policy's squashing into
//! the action box ([`squash`]). Not yet a learner of the stack.

pub mod cost;
pub mod moments;
pub mod optimise;
pub mod policy;
pub mod rollout;
pub mod squash;

pub use cost::{
    expected_saturating_cost, expected_saturating_cost_with_derivatives, ExpectedCost,
    SaturatingCost,
};
pub use moments::{
    predict_moments, predict_moments_with_derivatives, MomentDerivatives, MomentError,
    MomentPrediction,
};
pub use optimise::{optimise_policy, PolicyObjective, PolicyOptimisation};
pub use policy::{
    policy_action, squashed_policy_moments, ActionBox, LinearPolicy, Policy, PolicyDerivatives,
    RbfPolicy,
};
pub use rollout::{PilcoProblem, Rollout, StateMoments};
pub use squash::{squash_moments, squash_moments_with_derivatives};
