//! The box-constrained action search `π(s) = argmax_{a_lo ≤ a ≤ a_hi} Q(s, a)`.
//!
//! The search works in normalised coordinates `u ∈ [−1, 1]^da` (`a = centre + half · u`) so one
//! set of tolerances fits every action scale. [`ActionSearch::refine`] climbs from one start
//! (the policy server's warm start); [`ActionSearch::search`] screens the warm starts plus a
//! fixed set of spread starts (corners and Halton points) by value and refines the best few
//! (value iteration's multi-start). Nothing allocates after construction.
//!
//! Both take an optional deadline ([`ActionSearch::refine_within`],
//! [`ActionSearch::search_within`]): an anytime search that, when the deadline passes, stops
//! before its next evaluation of `Q` and answers with the best action found so far (always at
//! least the first start's, which is evaluated whatever the deadline).

use super::q::{ActionValue, QWorkspace};
use crate::dynamics::DynamicsModel;
use crate::halton::halton;
use crate::optim::{BoundedLbfgs, LbfgsOptions, StopReason};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use thiserror::Error;

/// Why an action search could not be set up.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SearchError {
    /// The box's bounds disagree with the model's action dimension or with each other.
    #[error("invalid action box: {0}")]
    InvalidBox(String),
}

/// Box bounds on the action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionBox {
    /// Lower bound per action dimension.
    pub lo: Vec<f64>,
    /// Upper bound per action dimension.
    pub hi: Vec<f64>,
}

impl ActionBox {
    /// Checks that there are `dim` finite bounds with `lo < hi`.
    pub fn validate(&self, dim: usize) -> Result<(), SearchError> {
        if self.lo.len() != dim || self.hi.len() != dim {
            return Err(SearchError::InvalidBox(format!(
                "{} lower and {} upper bounds for {dim} action dimensions",
                self.lo.len(),
                self.hi.len()
            )));
        }
        for (i, (l, h)) in self.lo.iter().zip(&self.hi).enumerate() {
            if !(l.is_finite() && h.is_finite() && l < h) {
                return Err(SearchError::InvalidBox(format!(
                    "dimension {i} is [{l}, {h}]"
                )));
            }
        }
        Ok(())
    }

    /// Number of action dimensions.
    pub fn dim(&self) -> usize {
        self.lo.len()
    }

    /// The safe action (zero) clamped into the box.
    pub fn safe_action(&self, out: &mut [f64]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = 0.0f64.clamp(self.lo[i], self.hi[i]);
        }
    }
}

/// Effort and start set of the action search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// L-BFGS iterations per refined start.
    pub max_iterations: usize,
    /// Stop when the projected gradient (in normalised action units) is below this.
    pub gradient_tolerance: f64,
    /// Include the box corners among the spread starts (only for up to 4 action dimensions).
    pub corner_starts: bool,
    /// Number of Halton points among the spread starts.
    pub halton_starts: usize,
    /// How many of the best screened starts [`ActionSearch::search`] refines.
    pub refine_best: usize,
    /// Largest first step (normalised action units, the box is [−1, 1]); small for warm starts
    /// near the optimum, larger to leave a poor start quickly.
    pub initial_step: f64,
    /// Also stop when the next quasi-Newton step is predicted to raise `Q` by at most this
    /// times `max(1, |Q|)` (0: only the gradient tolerance and the iteration cap stop).
    pub gain_tolerance: f64,
}

impl Default for SearchConfig {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            gradient_tolerance: 1e-6,
            corner_starts: true,
            halton_starts: 8,
            refine_best: 2,
            initial_step: 0.5,
            gain_tolerance: 0.0,
        }
    }
}

/// The result of a search: the value reached, effort, and whether the safe action was used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SearchOutcome {
    /// `Q(s, a)` at the returned action (the safe action's value after a fallback, if finite).
    pub value: f64,
    /// Evaluations of `Q` (with or without gradient).
    pub evaluations: usize,
    /// Whether every start gave a non-finite value and the safe action was returned.
    pub fell_back_to_safe: bool,
    /// Whether the deadline stopped the search before it converged.
    pub out_of_time: bool,
}

/// A start of [`ActionSearch::refine_best_within`] already evaluated: `Q` there, its index
/// among the starts (its gradient is stored), and whether the curvature pair is set.
#[derive(Debug, Clone, Copy)]
struct Evaluated {
    value: f64,
    start: usize,
    pair: bool,
}

/// Whether `deadline` has passed (a monotonic clock read; never allocates).
#[inline]
fn expired(deadline: Option<Instant>) -> bool {
    deadline.is_some_and(|d| Instant::now() >= d)
}

/// Reusable state of the action search for one model size and action box.
#[derive(Debug, Clone)]
pub struct ActionSearch {
    action_box: ActionBox,
    config: SearchConfig,
    centre: Vec<f64>,
    half: Vec<f64>,
    lbfgs: BoundedLbfgs,
    options: LbfgsOptions,
    workspace: QWorkspace,
    u: Vec<f64>,
    u_lo: Vec<f64>,
    u_hi: Vec<f64>,
    a: Vec<f64>,
    grad: Vec<f64>,
    best_u: Vec<f64>,
    /// Gradient of `Q` (normalised coordinates, negated) at each evaluated warm start, row-major.
    start_grads: Vec<f64>,
    /// Scratch for the curvature pair between two warm starts.
    pair: Vec<f64>,
    /// Spread starts in normalised coordinates, row-major.
    spread_starts: Vec<f64>,
    /// Screening scratch: (value, start index) of every candidate.
    screened: Vec<(f64, usize)>,
    /// Candidate starts of one search in normalised coordinates (warm starts, then spread).
    candidates: Vec<f64>,
}

/// Most warm starts [`ActionSearch::search`] takes.
pub const MAX_WARM_STARTS: usize = 4;

impl ActionSearch {
    /// A search for models shaped like `dynamics` over `action_box`.
    pub fn new(
        dynamics: &DynamicsModel,
        action_box: ActionBox,
        config: SearchConfig,
    ) -> Result<Self, SearchError> {
        let da = dynamics.action_dim();
        action_box.validate(da)?;
        let centre: Vec<f64> = action_box
            .lo
            .iter()
            .zip(&action_box.hi)
            .map(|(l, h)| 0.5 * (l + h))
            .collect();
        let half: Vec<f64> = action_box
            .lo
            .iter()
            .zip(&action_box.hi)
            .map(|(l, h)| 0.5 * (h - l))
            .collect();
        let mut spread_starts = Vec::new();
        // The safe action first: it is always a sensible candidate.
        let mut safe = vec![0.0; da];
        action_box.safe_action(&mut safe);
        spread_starts.extend(
            safe.iter()
                .enumerate()
                .map(|(i, a)| (a - centre[i]) / half[i]),
        );
        if config.corner_starts && da <= 4 {
            for corner in 0..(1usize << da) {
                spread_starts
                    .extend((0..da).map(|i| if corner >> i & 1 == 1 { 1.0 } else { -1.0 }));
            }
        }
        for k in 1..=config.halton_starts {
            spread_starts.extend((0..da).map(|i| 2.0 * halton(k, i) - 1.0));
        }
        let candidate_count = spread_starts.len() / da + MAX_WARM_STARTS;
        Ok(Self {
            options: LbfgsOptions {
                max_iterations: config.max_iterations,
                gradient_tolerance: config.gradient_tolerance,
                value_tolerance: 1e-12,
                initial_step: config.initial_step,
                max_backtracks: 20,
                gain_tolerance: config.gain_tolerance,
            },
            config,
            centre,
            half,
            lbfgs: BoundedLbfgs::new(da, 6),
            workspace: QWorkspace::new(dynamics),
            u: vec![0.0; da],
            u_lo: vec![-1.0; da],
            u_hi: vec![1.0; da],
            a: vec![0.0; da],
            grad: vec![0.0; da],
            best_u: vec![0.0; da],
            start_grads: vec![0.0; MAX_WARM_STARTS * da],
            pair: vec![0.0; 2 * da],
            spread_starts,
            screened: Vec::with_capacity(candidate_count),
            candidates: vec![0.0; candidate_count * da],
            action_box,
        })
    }

    /// The action box searched over.
    pub fn action_box(&self) -> &ActionBox {
        &self.action_box
    }

    /// `Q(s, a)` through this search's workspace.
    pub fn value(&mut self, q: &ActionValue, s: &[f64], a: &[f64]) -> f64 {
        q.eval(s, a, &mut self.workspace)
    }

    /// `Q(s, a)` and its gradient through this search's workspace, discarded: brings what an
    /// evaluation reads into the cache (nothing the next search returns depends on it).
    pub fn touch(&mut self, q: &ActionValue, s: &[f64], a: &[f64]) -> f64 {
        q.eval_with_gradient(s, a, &mut self.workspace, &mut self.grad)
    }

    /// `Q(s, a)` with `∂Q/∂a` written into `grad`, through this search's workspace.
    pub fn value_and_gradient(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        a: &[f64],
        grad: &mut [f64],
    ) -> f64 {
        q.eval_with_gradient(s, a, &mut self.workspace, grad)
    }

    /// The next state's predicted mean from the last evaluation of `Q`.
    pub fn last_predicted_mean(&self) -> &[f64] {
        self.workspace.next_mean()
    }

    /// Climbs `Q(s, ·)` from `start` and writes the action reached into `out`.
    pub fn refine(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        start: &[f64],
        out: &mut [f64],
    ) -> SearchOutcome {
        self.refine_within(q, s, start, out, None)
    }

    /// [`Self::refine`] that stops when `deadline` passes and answers with the best action
    /// reached by then (the start's, at worst).
    pub fn refine_within(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        start: &[f64],
        out: &mut [f64],
        deadline: Option<Instant>,
    ) -> SearchOutcome {
        let da = self.u.len();
        for i in 0..da {
            self.u[i] = (start[i] - self.centre[i]) / self.half[i];
        }
        let (value, evaluations, out_of_time) = self.climb(q, s, deadline, None);
        self.finish(q, s, value, evaluations, out_of_time, out)
    }

    /// Evaluates `Q` and its gradient at each of `starts` (at most [`MAX_WARM_STARTS`], clamped
    /// into the box), climbs from the best of them without evaluating it again, and writes the
    /// action reached into `out`. With two or more starts the step and gradient change between
    /// the best and the runner-up seed the climb's curvature (when positive), so its first step
    /// is a quasi-Newton one. Stops at the deadline as [`Self::refine_within`] (the starts are
    /// evaluated whatever the deadline).
    pub fn refine_best_within(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        starts: &[&[f64]],
        out: &mut [f64],
        deadline: Option<Instant>,
    ) -> SearchOutcome {
        let da = self.u.len();
        let count = starts.len().clamp(1, MAX_WARM_STARTS);
        let (mut best, mut second) = (
            (f64::NEG_INFINITY, usize::MAX),
            (f64::NEG_INFINITY, usize::MAX),
        );
        let mut at_s = q.at_state(s, &mut self.workspace);
        for (w, start) in starts.iter().take(count).enumerate() {
            for i in 0..da {
                let u = ((start[i] - self.centre[i]) / self.half[i]).clamp(-1.0, 1.0);
                self.candidates[w * da + i] = u;
                self.a[i] = self.centre[i] + self.half[i] * u;
            }
            let v = at_s.eval_with_gradient(&self.a, &mut self.grad);
            let g = &mut self.start_grads[w * da..(w + 1) * da];
            for i in 0..da {
                g[i] = -self.grad[i] * self.half[i];
            }
            let finite = v.is_finite() && g.iter().all(|x| x.is_finite());
            let v = if finite { v } else { f64::NEG_INFINITY };
            if v > best.0 || best.1 == usize::MAX {
                second = best;
                best = (v, w);
            } else if v > second.0 || second.1 == usize::MAX {
                second = (v, w);
            }
        }
        let (b, evaluations) = (best.1, count);
        if best.0 == f64::NEG_INFINITY {
            self.u
                .copy_from_slice(&self.candidates[b * da..(b + 1) * da]);
            return self.finish(q, s, best.0, evaluations, false, out);
        }
        let has_pair = second.1 != usize::MAX && second.0 > f64::NEG_INFINITY;
        if has_pair {
            let r = second.1;
            for i in 0..da {
                self.pair[i] = self.candidates[b * da + i] - self.candidates[r * da + i];
                self.pair[da + i] = self.start_grads[b * da + i] - self.start_grads[r * da + i];
            }
        }
        self.u
            .copy_from_slice(&self.candidates[b * da..(b + 1) * da]);
        let (value, climbed, out_of_time) = self.climb(
            q,
            s,
            deadline,
            Some(Evaluated {
                value: best.0,
                start: b,
                pair: has_pair,
            }),
        );
        self.finish(q, s, value, evaluations + climbed, out_of_time, out)
    }

    /// Screens the warm starts (at most [`MAX_WARM_STARTS`]) and the spread starts by `Q`,
    /// refines the best `refine_best` of them, and writes the best action into `out`.
    pub fn search(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        warm_starts: &[&[f64]],
        out: &mut [f64],
    ) -> SearchOutcome {
        self.search_within(q, s, warm_starts, out, None)
    }

    /// [`Self::search`] that stops when `deadline` passes: it screens (in order: warm starts,
    /// safe action, corners, Halton points) and refines until then, and answers with the best
    /// action found (the first candidate's, at worst).
    pub fn search_within(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        warm_starts: &[&[f64]],
        out: &mut [f64],
        deadline: Option<Instant>,
    ) -> SearchOutcome {
        let da = self.u.len();
        let warm = warm_starts.len().min(MAX_WARM_STARTS);
        let count = warm + self.spread_starts.len() / da;
        for (w, start) in warm_starts.iter().take(warm).enumerate() {
            for i in 0..da {
                self.candidates[w * da + i] =
                    ((start[i] - self.centre[i]) / self.half[i]).clamp(-1.0, 1.0);
            }
        }
        self.candidates[warm * da..count * da].copy_from_slice(&self.spread_starts);
        let mut evaluations = 0;
        let mut out_of_time = false;
        self.screened.clear();
        let mut at_s = q.at_state(s, &mut self.workspace);
        for c in 0..count {
            if c > 0 && expired(deadline) {
                out_of_time = true;
                break;
            }
            for i in 0..da {
                self.a[i] = self.centre[i] + self.half[i] * self.candidates[c * da + i];
            }
            let v = at_s.eval(&self.a);
            evaluations += 1;
            self.screened
                .push((if v.is_finite() { v } else { f64::NEG_INFINITY }, c));
        }
        self.screened.sort_unstable_by(|x, y| y.0.total_cmp(&x.0));
        // The best screened candidate is the answer if the deadline leaves no refinement.
        let c = self.screened[0].1;
        let mut best = self.screened[0].0;
        self.best_u
            .copy_from_slice(&self.candidates[c * da..(c + 1) * da]);
        let screened = self.screened.len();
        for r in 0..self.config.refine_best.max(1).min(screened) {
            if out_of_time || expired(deadline) {
                out_of_time = true;
                break;
            }
            let c = self.screened[r].1;
            self.u
                .copy_from_slice(&self.candidates[c * da..(c + 1) * da]);
            let (value, evals, stopped) = self.climb(q, s, deadline, None);
            evaluations += evals;
            out_of_time |= stopped;
            if value > best {
                best = value;
                self.best_u.copy_from_slice(&self.u);
            }
        }
        self.u.copy_from_slice(&self.best_u);
        self.finish(q, s, best, evaluations, out_of_time, out)
    }

    /// Runs L-BFGS from `self.u` until it converges or `deadline` passes; returns the value
    /// reached (−∞ if never finite), the effort, and whether the deadline stopped it. With
    /// `evaluated`, `self.u` is the start `evaluated.start` of `refine_best_within`, whose value
    /// and gradient (and curvature pair) are not evaluated again.
    fn climb(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        deadline: Option<Instant>,
        evaluated: Option<Evaluated>,
    ) -> (f64, usize, bool) {
        let da = self.u.len();
        let Self {
            lbfgs,
            options,
            workspace,
            u,
            u_lo,
            u_hi,
            a,
            grad,
            centre,
            half,
            start_grads,
            pair,
            ..
        } = self;
        let stop = || expired(deadline);
        let mut at_s = q.at_state(s, workspace);
        // −Q and its gradient in the box's unit coordinates.
        let objective = |u: &[f64], g: &mut [f64]| {
            for i in 0..u.len() {
                a[i] = centre[i] + half[i] * u[i];
            }
            let v = at_s.eval_with_gradient(a, grad);
            for i in 0..u.len() {
                g[i] = -grad[i] * half[i];
            }
            -v
        };
        let report = match evaluated {
            None => lbfgs.minimize_until(u, u_lo, u_hi, options, stop, objective),
            Some(e) => {
                let (ps, py) = pair.split_at(da);
                lbfgs.minimize_from(
                    u,
                    -e.value,
                    &start_grads[e.start * da..(e.start + 1) * da],
                    e.pair.then_some((ps, py)),
                    u_lo,
                    u_hi,
                    options,
                    stop,
                    objective,
                )
            }
        };
        let value = if report.value.is_finite() {
            -report.value
        } else {
            f64::NEG_INFINITY
        };
        (
            value,
            report.evaluations,
            report.stop == StopReason::Stopped,
        )
    }

    fn finish(
        &mut self,
        q: &ActionValue,
        s: &[f64],
        value: f64,
        evaluations: usize,
        out_of_time: bool,
        out: &mut [f64],
    ) -> SearchOutcome {
        let finite = value.is_finite() && self.u.iter().all(|v| v.is_finite());
        if finite {
            for (i, o) in out.iter_mut().enumerate() {
                *o = (self.centre[i] + self.half[i] * self.u[i])
                    .clamp(self.action_box.lo[i], self.action_box.hi[i]);
            }
            SearchOutcome {
                value,
                evaluations,
                fell_back_to_safe: false,
                out_of_time,
            }
        } else {
            self.action_box.safe_action(out);
            let v = q.eval(s, out, &mut self.workspace);
            SearchOutcome {
                value: v,
                evaluations: evaluations + 1,
                fell_back_to_safe: true,
                out_of_time,
            }
        }
    }
}
