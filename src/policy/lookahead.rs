//! The search done ahead of a query (the preparation phase of a real-time iteration): the
//! optimum `a*(s')` at the state `s'` the model predicts for the next decision, with its
//! first-order sensitivity there, so that the query at the state that actually arrives
//! (`s ≈ s'`) is answered by the feedback law `a*(s') + (da*/ds)(s − s')` without evaluating
//! `Q`.
//!
//! `da*/ds = (−∂²Q/∂a²)⁻¹ ∂²Q/∂a∂s` (the implicit function theorem at an optimum where
//! `∂Q/∂a = 0`), restricted to the action entries not held at a bound of the box (held entries
//! stay there); both second derivatives are forward differences of the analytic action
//! gradient. The answer's value is `Q(s', a*) + (∂Q/∂s)(s − s')` (the envelope theorem). The
//! law's error is second order in `s − s'`; a trust region bounds it. It follows the basin of
//! `a*(s')`: where the best action switches basins between `s'` and `s`, the law keeps to the
//! old one (bench/RESULTS.md measures how often). Nothing allocates after construction.

use super::q::ActionValue;
use super::search::{ActionBox, ActionSearch};

/// Forward-difference step of the action, as a share of the box's half width.
const ACTION_STEP: f64 = 1e-5;

/// Forward-difference step of each state entry (in the state's own units, at least 1).
const STATE_STEP: f64 = 1e-6;

/// What [`Lookahead::answer`] found for a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LookaheadAnswer {
    /// No search was done ahead for this decision.
    None,
    /// The state lies outside the trust region.
    Far,
    /// The feedback law's action was written; its predicted `Q`.
    Ready(f64),
}

/// Scratch of [`Lookahead::prepare`].
#[derive(Debug, Clone)]
struct Scratch {
    grad0: Vec<f64>,
    grad: Vec<f64>,
    probe: Vec<f64>,
    hessian: Vec<f64>,
    cross: Vec<f64>,
    /// The action entries the box does not hold, in order.
    free: Vec<usize>,
    /// Cholesky factor (lower, row-major `nf × nf`) of `−∂²Q/∂a²` over the free entries.
    factor: Vec<f64>,
    rhs: Vec<f64>,
}

/// The optimum searched ahead for one decision, and its sensitivity to the state.
#[derive(Debug, Clone)]
pub struct Lookahead {
    ready: bool,
    step: usize,
    /// The action box's bounds.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// The predicted state `s'`.
    state: Vec<f64>,
    /// Half width of the trust region per state entry.
    band: Vec<f64>,
    /// The optimum at `s'`.
    action: Vec<f64>,
    /// `da*/ds`, row-major `da × ds` (zero rows for entries the box holds).
    gain: Vec<f64>,
    /// `Q(s', a*)` and `∂Q/∂s` there.
    value: f64,
    value_slope: Vec<f64>,
    scratch: Scratch,
}

impl Lookahead {
    /// Buffers for states of `state_dim` entries and actions in `action_box`.
    pub fn new(state_dim: usize, action_box: &ActionBox) -> Self {
        let (ds, da) = (state_dim, action_box.dim());
        Self {
            ready: false,
            step: 0,
            lo: action_box.lo.clone(),
            hi: action_box.hi.clone(),
            state: vec![0.0; ds],
            band: vec![0.0; ds],
            action: vec![0.0; da],
            gain: vec![0.0; da * ds],
            value: 0.0,
            value_slope: vec![0.0; ds],
            scratch: Scratch {
                grad0: vec![0.0; da],
                grad: vec![0.0; da],
                probe: vec![0.0; ds.max(da)],
                hessian: vec![0.0; da * da],
                cross: vec![0.0; da * ds],
                free: Vec::with_capacity(da),
                factor: vec![0.0; da * da],
                rhs: vec![0.0; da],
            },
        }
    }

    /// Forgets the prepared decision.
    pub fn clear(&mut self) {
        self.ready = false;
    }

    /// The predicted state and the search's optimum there, when decision `step` is prepared.
    pub fn prepared(&self, step: usize) -> Option<(&[f64], &[f64])> {
        (self.ready && self.step == step).then_some((&self.state[..], &self.action[..]))
    }

    /// Prepares decision `step` at the predicted state `state` whose optimum `action` a search
    /// found: differentiates `Q` there and stores the feedback law. A query whose state lies
    /// within `band` of `state` (per entry) is answered by it. Leaves nothing prepared when a
    /// derivative is not finite or the curvature over the free entries is not negative
    /// definite.
    pub fn prepare(
        &mut self,
        search: &mut ActionSearch,
        q: &ActionValue,
        step: usize,
        state: &[f64],
        band: &[f64],
        action: &[f64],
    ) {
        self.ready = false;
        self.step = step;
        self.state.copy_from_slice(state);
        self.band.copy_from_slice(band);
        self.action.copy_from_slice(action);
        let (ds, da) = (state.len(), action.len());
        let (lo, hi, x) = (&self.lo, &self.hi, &mut self.scratch);
        let v0 = search.value_and_gradient(q, state, action, &mut x.grad0);
        if !v0.is_finite() || x.grad0.iter().any(|g| !g.is_finite()) {
            return;
        }
        // The entries free of the box: not at a bound that the gradient pushes against.
        x.free.clear();
        for i in 0..da {
            let tol = 1e-9 * (hi[i] - lo[i]);
            let held_low = action[i] <= lo[i] + tol && x.grad0[i] <= 0.0;
            let held_high = action[i] >= hi[i] - tol && x.grad0[i] >= 0.0;
            if !(held_low || held_high) {
                x.free.push(i);
            }
        }
        // −∂²Q/∂a∂a_j by forward differences, stepping into the box.
        for j in 0..da {
            let mut h = ACTION_STEP * 0.5 * (hi[j] - lo[j]);
            if action[j] + h > hi[j] {
                h = -h;
            }
            x.probe[..da].copy_from_slice(action);
            x.probe[j] = action[j] + h;
            let h = x.probe[j] - action[j];
            let v = search.value_and_gradient(q, state, &x.probe[..da], &mut x.grad);
            if !v.is_finite() {
                return;
            }
            for i in 0..da {
                x.hessian[i * da + j] = -(x.grad[i] - x.grad0[i]) / h;
            }
        }
        // ∂Q/∂s_k and ∂²Q/∂a∂s_k.
        for k in 0..ds {
            let h = STATE_STEP * state[k].abs().max(1.0);
            x.probe[..ds].copy_from_slice(state);
            x.probe[k] = state[k] + h;
            let h = x.probe[k] - state[k];
            let v = search.value_and_gradient(q, &x.probe[..ds], action, &mut x.grad);
            if !v.is_finite() {
                return;
            }
            self.value_slope[k] = (v - v0) / h;
            for i in 0..da {
                x.cross[i * ds + k] = (x.grad[i] - x.grad0[i]) / h;
            }
        }
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(finite(&x.hessian) && finite(&x.cross) && finite(&self.value_slope)) {
            return;
        }
        // The symmetrised −H over the free entries, factorised.
        let nf = x.free.len();
        for r in 0..nf {
            for c in 0..nf {
                let (i, j) = (x.free[r], x.free[c]);
                x.factor[r * nf + c] = 0.5 * (x.hessian[i * da + j] + x.hessian[j * da + i]);
            }
        }
        if !cholesky_in_place(&mut x.factor[..nf * nf], nf) {
            return;
        }
        // da*/ds over the free entries: solve (−H_FF) X = C_F column by column.
        self.gain.fill(0.0);
        for k in 0..ds {
            for (r, &i) in x.free.iter().enumerate() {
                x.rhs[r] = x.cross[i * ds + k];
            }
            solve_cholesky(&x.factor, nf, &mut x.rhs[..nf]);
            for (r, &i) in x.free.iter().enumerate() {
                self.gain[i * ds + k] = x.rhs[r];
            }
        }
        self.value = v0;
        self.ready = finite(&self.gain);
    }

    /// The answer to a query of decision `step` at `state`, written into `out` when the
    /// decision was prepared and `state` lies within the trust region (`|s − s'| ≤ band` per
    /// entry): the feedback law, clamped into the box, and its predicted value.
    pub fn answer(&self, step: usize, state: &[f64], out: &mut [f64]) -> LookaheadAnswer {
        if !self.ready || step != self.step {
            return LookaheadAnswer::None;
        }
        let far = state
            .iter()
            .zip(&self.state)
            .zip(&self.band)
            .any(|((s, p), b)| (s - p).abs() > *b || (s - p).is_nan());
        if far {
            return LookaheadAnswer::Far;
        }
        let ds = self.state.len();
        for (i, o) in out.iter_mut().enumerate() {
            let row = &self.gain[i * ds..(i + 1) * ds];
            *o = (self.action[i] + self.along_offset(row, state)).clamp(self.lo[i], self.hi[i]);
        }
        LookaheadAnswer::Ready(self.value + self.along_offset(&self.value_slope, state))
    }

    /// `row · (state − s')`.
    fn along_offset(&self, row: &[f64], state: &[f64]) -> f64 {
        row.iter()
            .zip(state.iter().zip(&self.state))
            .map(|(g, (s, p))| g * (s - p))
            .sum()
    }
}

/// Lower Cholesky factor of the `n × n` row-major symmetric `m`, in place (the upper triangle is
/// left as it was); false when `m` is not positive definite. The matrices here are at most the
/// action dimension (≤ a handful), so a plain loop beats any library's call overhead and keeps
/// the path allocation-free.
fn cholesky_in_place(m: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = m[j * n + j];
        for k in 0..j {
            d -= m[j * n + k] * m[j * n + k];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        m[j * n + j] = d;
        for i in j + 1..n {
            let mut x = m[i * n + j];
            for k in 0..j {
                x -= m[i * n + k] * m[j * n + k];
            }
            m[i * n + j] = x / d;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place for the lower factor `l` (`n × n`, row-major).
fn solve_cholesky(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut x = b[i];
        for k in 0..i {
            x -= l[i * n + k] * b[k];
        }
        b[i] = x / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut x = b[i];
        for k in i + 1..n {
            x -= l[k * n + i] * b[k];
        }
        b[i] = x / l[i * n + i];
    }
}
