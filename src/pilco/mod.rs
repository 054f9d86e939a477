//! Building blocks of the PILCO learner (Deisenroth & Rasmussen, 2011; issue 16), checked
//! against Monte Carlo: moment matching through the dynamics GPs ([`moments`]) and the expected
//! saturating cost of a Gaussian state ([`cost`]). Not yet a learner of the stack.

pub mod cost;
pub mod moments;

pub use cost::{expected_saturating_cost, SaturatingCost};
pub use moments::{predict_moments, MomentError, MomentPrediction};
