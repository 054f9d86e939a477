//! The action value `Q(s,a) = E[R(s')] + γ E[V(s')]`, its analytic action gradient, and the
//! box-constrained action search that turns it into a policy (the controller that
//! uses them with a learned model is [`crate::controller`]).

pub mod lookahead;
pub mod q;
pub mod search;

pub use lookahead::{Lookahead, LookaheadAnswer};
pub use q::{ActionValue, QWorkspace, StateValue};
pub use search::{ActionBox, ActionSearch, SearchConfig};
