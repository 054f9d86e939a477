//! Box-constrained quasi-Newton minimisation for a handful of variables and an expensive
//! objective: the optimiser of the GP hyperparameter fit (`D + 2` log parameters, each
//! evaluation a Cholesky factorisation). It follows scipy's L-BFGS-B, which scikit-learn's fit
//! uses, with the algebra done densely (at this size it costs nothing next to one evaluation):
//!
//! - **Step**: the generalised Cauchy point of the quadratic model on the
//!   projected steepest-descent path, then the model's minimiser over the variables left free
//!   there, projected into the box. The model's Hessian is the limited-memory BFGS matrix of the
//!   last [`BfgsOptions::memory`] correction pairs, built as a dense matrix; with no pairs yet
//!   (first iteration, or after a reset) it is `I` and the step at most 1, as in L-BFGS-B.
//! - **Line search** along `x + t d`, `0 < t ≤ t_max` (the box), for the strong Wolfe
//!   conditions (`c1 = 1e-4`, `c2 = 0.9`), with interpolation and extrapolation. A trial that
//!   fails the sufficient decrease needs no gradient, so it is asked for the value alone
//!   ([`Objective::value`]); the gradient at an acceptable point comes from
//!   [`Objective::gradient`] at that same point, which can reuse the value's work (for the
//!   likelihood: its Cholesky factor).
//! - **Stopping rules** of scipy's L-BFGS-B: the projected gradient's infinity norm below
//!   `gradient_tolerance`, or a relative reduction `(f_k − f_{k+1}) / max(|f_k|, |f_{k+1}|, 1)`
//!   below `value_tolerance`.
//!
//! The policy's action search keeps its own allocation-free projected L-BFGS
//! ([`crate::optim::BoundedLbfgs`]); this optimiser allocates small buffers (a few times
//! `(D + 2)²` values) per iteration, nothing next to one likelihood evaluation.

use crate::optim::StopReason;

/// An objective for [`minimize`]: the value at a point, and its gradient at the point of the
/// last value.
pub trait Objective {
    /// `f(x)`; a non-finite value marks `x` as infeasible (the line search backs off).
    fn value(&mut self, x: &[f64]) -> f64;
    /// Writes `∇f(x)` into `grad` for the `x` of the last [`Objective::value`] call, which
    /// [`minimize`] always makes first.
    fn gradient(&mut self, x: &[f64], grad: &mut [f64]);
}

/// Stopping rules and limits of [`minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BfgsOptions {
    /// Maximum number of iterations (accepted steps).
    pub max_iterations: usize,
    /// Converged when the infinity norm of the projected gradient is below this.
    pub gradient_tolerance: f64,
    /// Converged when a step lowers `f` by less than this, relative to `max(|f|, 1)`.
    pub value_tolerance: f64,
    /// Maximum number of objective values in one line search.
    pub max_line_search: usize,
    /// Correction pairs kept (the limited memory).
    pub memory: usize,
}

impl Default for BfgsOptions {
    /// scipy's L-BFGS-B defaults as scikit-learn's GP fit uses them (`ftol = 2.2e-9`,
    /// `gtol = 1e-5`, 20 line-search evaluations, 10 correction pairs), with a 200-iteration
    /// cap.
    fn default() -> Self {
        Self {
            max_iterations: 200,
            gradient_tolerance: 1e-5,
            value_tolerance: 1e7 * f64::EPSILON,
            max_line_search: 20,
            memory: 10,
        }
    }
}

/// How a [`minimize`] run went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BfgsReport {
    /// Objective value at the returned point.
    pub value: f64,
    /// Iterations (accepted steps).
    pub iterations: usize,
    /// Objective values computed (each a point; line-search trials included).
    pub evaluations: usize,
    /// Gradients computed (each at a point whose value was computed just before).
    pub gradients: usize,
    /// Why the run stopped.
    pub stop: StopReason,
}

/// Sufficient-decrease and curvature constants of the strong Wolfe conditions.
const C1: f64 = 1e-4;
const C2: f64 = 0.9;

/// Minimises `f` over the box `lo ≤ x ≤ hi`, starting from (and overwriting) `x`.
pub fn minimize<F: Objective>(
    x: &mut [f64],
    lo: &[f64],
    hi: &[f64],
    options: &BfgsOptions,
    f: &mut F,
) -> BfgsReport {
    let n = x.len();
    assert!(lo.len() == n && hi.len() == n, "bounds of the wrong size");
    for i in 0..n {
        x[i] = x[i].clamp(lo[i], hi[i]);
    }
    let mut report = BfgsReport {
        value: f.value(x),
        iterations: 0,
        evaluations: 1,
        gradients: 0,
        stop: StopReason::IterationCap,
    };
    let mut g = vec![0.0; n];
    if !report.value.is_finite() {
        report.stop = StopReason::NonFiniteStart;
        return report;
    }
    f.gradient(x, &mut g);
    report.gradients = 1;
    if g.iter().any(|v| !v.is_finite()) {
        report.stop = StopReason::NonFiniteStart;
        return report;
    }
    let mut memory = Memory::new(n, options.memory);
    let mut b = vec![0.0; n * n];
    let mut d = vec![0.0; n];
    let mut ls = LineSearch::new(n);
    while report.iterations < options.max_iterations {
        let pg = projected_gradient_norm(x, &g, lo, hi);
        if pg < options.gradient_tolerance {
            report.stop = StopReason::GradientTolerance;
            return report;
        }
        if memory.is_empty() {
            // No curvature yet (the first iteration, or after a reset): B = I and, below, a
            // step of at most 1 along x̄ − x, as L-BFGS-B does.
            set_identity(&mut b, n, 1.0);
        } else {
            memory.matrix(&mut b, &mut d);
        }
        if !lbfgsb_step(x, &g, lo, hi, &b, &mut d) && !memory.is_empty() {
            // B_FF lost positive definiteness to rounding: start the curvature again.
            memory.clear();
            continue;
        }
        let slope = dot(&g, &d);
        if slope.is_nan() || slope >= 0.0 {
            if !memory.is_empty() {
                // Not a descent direction: start the curvature again (steepest descent is one).
                memory.clear();
                continue;
            }
            report.stop = StopReason::GradientTolerance;
            return report;
        }
        let t_max = max_step(x, &d, lo, hi);
        let t_max = if memory.is_empty() {
            t_max.min(1.0)
        } else {
            t_max
        };
        let t0 = 1.0f64.min(t_max);
        let outcome = ls.search(x, report.value, &d, slope, t0, t_max, lo, hi, options, f);
        report.evaluations += outcome.evaluations;
        report.gradients += outcome.gradients;
        if !outcome.accepted {
            if !memory.is_empty() {
                // Retry once along steepest descent before giving up.
                memory.clear();
                continue;
            }
            report.stop = StopReason::LineSearchFailed;
            return report;
        }
        report.iterations += 1;
        memory.push(x, &ls.x_best, &g, &ls.g_best);
        let previous = report.value;
        x.copy_from_slice(&ls.x_best);
        g.copy_from_slice(&ls.g_best);
        report.value = ls.f_best;
        let reduction = previous - report.value;
        if reduction <= options.value_tolerance * previous.abs().max(report.value.abs()).max(1.0) {
            report.stop = StopReason::ValueTolerance;
            return report;
        }
    }
    report
}

/// The last `m` correction pairs `s = x⁺ − x`, `y = g⁺ − g` (those of positive curvature).
struct Memory {
    n: usize,
    m: usize,
    s: Vec<f64>,
    y: Vec<f64>,
    stored: usize,
    head: usize,
}

impl Memory {
    fn new(n: usize, m: usize) -> Self {
        let m = m.max(1);
        Self {
            n,
            m,
            s: vec![0.0; n * m],
            y: vec![0.0; n * m],
            stored: 0,
            head: 0,
        }
    }

    fn is_empty(&self) -> bool {
        self.stored == 0
    }

    fn clear(&mut self) {
        self.stored = 0;
        self.head = 0;
    }

    /// Stores the pair of the step `x → x⁺` when its curvature `sᵀy` is clearly positive.
    fn push(&mut self, x: &[f64], x_new: &[f64], g: &[f64], g_new: &[f64]) {
        let n = self.n;
        let slot = self.head;
        let (s, y) = (
            &mut self.s[slot * n..(slot + 1) * n],
            &mut self.y[slot * n..(slot + 1) * n],
        );
        for i in 0..n {
            s[i] = x_new[i] - x[i];
            y[i] = g_new[i] - g[i];
        }
        let sy = dot(s, y);
        if sy > 1e-10 * dot(s, s).sqrt() * dot(y, y).sqrt() && sy > 0.0 {
            self.head = (self.head + 1) % self.m;
            self.stored = (self.stored + 1).min(self.m);
        }
    }

    /// The limited-memory BFGS matrix `B` (dense, row-major) of the stored pairs: `B₀ = θ I`
    /// with `θ = yᵀy / sᵀy` of the newest pair, then one BFGS update per pair, oldest first —
    /// the inverse of what the two-loop recursion applies. `bs` is scratch of length `n`.
    fn matrix(&self, b: &mut [f64], bs: &mut [f64]) {
        let (n, m) = (self.n, self.m);
        let pair = |k: usize| {
            let slot = (self.head + m - self.stored + k) % m;
            (
                &self.s[slot * n..(slot + 1) * n],
                &self.y[slot * n..(slot + 1) * n],
            )
        };
        let theta = if self.stored == 0 {
            1.0
        } else {
            let (s, y) = pair(self.stored - 1);
            dot(y, y) / dot(s, y)
        };
        set_identity(b, n, theta);
        for k in 0..self.stored {
            let (s, y) = pair(k);
            bfgs_update(b, s, y, dot(s, y), bs);
        }
    }
}

/// What one line search did; its best point is in the [`LineSearch`] buffers.
struct SearchOutcome {
    accepted: bool,
    evaluations: usize,
    gradients: usize,
}

/// Buffers of the line search: the trial point and the best acceptable point found.
struct LineSearch {
    x_trial: Vec<f64>,
    g_trial: Vec<f64>,
    x_best: Vec<f64>,
    g_best: Vec<f64>,
    f_best: f64,
}

impl LineSearch {
    fn new(n: usize) -> Self {
        Self {
            x_trial: vec![0.0; n],
            g_trial: vec![0.0; n],
            x_best: vec![0.0; n],
            g_best: vec![0.0; n],
            f_best: f64::INFINITY,
        }
    }

    /// The point `x + t d`, clamped into the box, in `x_trial`; coordinates within rounding of
    /// a bound are put on it, so that a variable that hit a bound is exactly on it.
    fn place(&mut self, x: &[f64], d: &[f64], t: f64, lo: &[f64], hi: &[f64]) {
        for i in 0..x.len() {
            let v = (x[i] + t * d[i]).clamp(lo[i], hi[i]);
            let tol = 1e-12 * (hi[i] - lo[i]).max(1e-300);
            self.x_trial[i] = if v - lo[i] <= tol {
                lo[i]
            } else if hi[i] - v <= tol {
                hi[i]
            } else {
                v
            };
        }
    }

    /// Strong-Wolfe search on `φ(t) = f(x + t d)`, `0 < t ≤ t_max`, from `t0`.
    #[allow(clippy::too_many_arguments)]
    fn search<F: Objective>(
        &mut self,
        x: &[f64],
        f0: f64,
        d: &[f64],
        slope0: f64,
        t0: f64,
        t_max: f64,
        lo: &[f64],
        hi: &[f64],
        options: &BfgsOptions,
        f: &mut F,
    ) -> SearchOutcome {
        let mut out = SearchOutcome {
            accepted: false,
            evaluations: 0,
            gradients: 0,
        };
        // The bracket: `lo` is the best point satisfying sufficient decrease (t = 0 at first),
        // `hi` (when known) a point beyond the minimiser along the ray.
        let (mut t_lo, mut f_lo, mut s_lo) = (0.0, f0, slope0);
        let mut hi_point: Option<(f64, f64, Option<f64>)> = None;
        let mut t = t0.min(t_max);
        for _ in 0..options.max_line_search.max(1) {
            self.place(x, d, t, lo, hi);
            let ft = f.value(&self.x_trial);
            out.evaluations += 1;
            if !ft.is_finite() || ft > f0 + C1 * t * slope0 || ft >= f_lo && t_lo > 0.0 {
                hi_point = Some((t, ft, None));
            } else {
                f.gradient(&self.x_trial, &mut self.g_trial);
                out.gradients += 1;
                let st = dot(&self.g_trial, d);
                if !self.g_trial.iter().all(|v| v.is_finite()) {
                    hi_point = Some((t, f64::INFINITY, None));
                } else {
                    // An acceptable point, better than t_lo.
                    self.x_best.copy_from_slice(&self.x_trial);
                    self.g_best.copy_from_slice(&self.g_trial);
                    self.f_best = ft;
                    out.accepted = true;
                    if st.abs() <= -C2 * slope0 {
                        return out;
                    }
                    match hi_point {
                        // Past the minimiser: the old lo is now on the far side.
                        None if st > 0.0 => hi_point = Some((t_lo, f_lo, Some(s_lo))),
                        // The minimiser lies between t and the old lo.
                        Some((th, _, _)) if (th - t) * st >= 0.0 => {
                            hi_point = Some((t_lo, f_lo, Some(s_lo)))
                        }
                        _ => {}
                    }
                    (t_lo, f_lo, s_lo) = (t, ft, st);
                    if hi_point.is_none() {
                        // Still descending steeply: extrapolate, or stop on the bound.
                        if t >= t_max {
                            return out;
                        }
                        t = (4.0 * t).min(t_max);
                        continue;
                    }
                }
            }
            // Interpolate inside the bracket [t_lo, t_hi] (either order).
            let (th, fh, sh) = hi_point.unwrap_or((t_max, f64::INFINITY, None));
            let width = th - t_lo;
            if width.abs() <= 1e-14 * t_lo.abs().max(th.abs()).max(1e-300) {
                return out;
            }
            let trial = if fh.is_finite() {
                match sh {
                    Some(sh) => cubic_minimiser(t_lo, f_lo, s_lo, th, fh, sh),
                    None => quadratic_minimiser(t_lo, f_lo, s_lo, th, fh),
                }
            } else {
                None
            };
            // Safeguard: stay within [10 %, 90 %] of the bracket from t_lo (halve without a model).
            // A bracket narrower than rounding of x: no better point can be told apart.
            let dmax = d.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            if width.abs() * dmax <= 1e-10 * x.iter().fold(1.0f64, |m, v| m.max(v.abs())) {
                return out;
            }
            let (a, b) = (t_lo + 0.1 * width, t_lo + 0.9 * width);
            let (lo_t, hi_t) = if a < b { (a, b) } else { (b, a) };
            t = match trial {
                Some(v) if v.is_finite() => v.clamp(lo_t, hi_t),
                _ => t_lo + 0.5 * width,
            };
        }
        out
    }
}

/// Minimiser of the quadratic through `(a, fa)` with slope `sa` and `(b, fb)`.
fn quadratic_minimiser(a: f64, fa: f64, sa: f64, b: f64, fb: f64) -> Option<f64> {
    let h = b - a;
    let curvature = (fb - fa - sa * h) / (h * h);
    (curvature > 0.0).then(|| a - sa / (2.0 * curvature))
}

/// Minimiser of the cubic through `(a, fa, sa)` and `(b, fb, sb)` (Nocedal & Wright 3.59).
fn cubic_minimiser(a: f64, fa: f64, sa: f64, b: f64, fb: f64, sb: f64) -> Option<f64> {
    let d1 = sa + sb - 3.0 * (fa - fb) / (a - b);
    let disc = d1 * d1 - sa * sb;
    if disc.is_nan() || disc < 0.0 {
        return None;
    }
    let d2 = (b - a).signum() * disc.sqrt();
    let denom = sb - sa + 2.0 * d2;
    (denom != 0.0).then(|| b - (b - a) * (sb + d2 - d1) / denom)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn set_identity(b: &mut [f64], n: usize, scale: f64) {
    b.iter_mut().for_each(|v| *v = 0.0);
    for i in 0..n {
        b[i * n + i] = scale;
    }
}

/// Whether variable `i` is held on its bound by a gradient pushing outward.
fn blocked(x: f64, g: f64, lo: f64, hi: f64) -> bool {
    (x <= lo && g > 0.0) || (x >= hi && g < 0.0)
}

fn projected_gradient_norm(x: &[f64], g: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
    (0..x.len())
        .filter(|&i| !blocked(x[i], g[i], lo[i], hi[i]))
        .fold(0.0f64, |m, i| m.max(g[i].abs()))
}

/// The largest `t` with `x + t d` inside the box.
fn max_step(x: &[f64], d: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
    let mut t = f64::INFINITY;
    for i in 0..x.len() {
        if d[i] > 0.0 {
            t = t.min((hi[i] - x[i]) / d[i]);
        } else if d[i] < 0.0 {
            t = t.min((lo[i] - x[i]) / d[i]);
        }
    }
    t.max(0.0)
}

/// The step `d = x̄ − x` of L-BFGS-B (Byrd, Lu, Nocedal & Zhu 1995, with the projection of
/// Morales & Nocedal 2011) for the quadratic model `m(z) = gᵀz + ½ zᵀ B z` on the box:
///
/// 1. the generalised Cauchy point `x_c`, the first minimiser of `m` along the projected
///    steepest-descent path `P(x − t g)`;
/// 2. with the variables on a bound at `x_c` fixed, the minimiser of `m` over the others,
///    `x̂_F = x_c,F − B_FF⁻¹ r_F` (`r = g + B (x_c − x)`), projected into the box — or, when the
///    projection is not a descent direction, cut back to the box along `x̂ − x_c`.
///
/// `B` is dense (row-major, `n × n`): with a handful of variables this is exact and cheap.
/// Returns `false` when `B_FF` is not positive definite (then `d` is the Cauchy step).
fn lbfgsb_step(x: &[f64], g: &[f64], lo: &[f64], hi: &[f64], b: &[f64], d: &mut [f64]) -> bool {
    let n = x.len();
    let bmul = |v: &[f64], i: usize| -> f64 { (0..n).map(|j| b[i * n + j] * v[j]).sum() };
    // 1. Cauchy point: z = x_c − x, built segment by segment.
    let mut t_break = vec![f64::INFINITY; n];
    let mut p = vec![0.0; n];
    for i in 0..n {
        t_break[i] = if g[i] < 0.0 {
            (x[i] - hi[i]) / g[i]
        } else if g[i] > 0.0 {
            (x[i] - lo[i]) / g[i]
        } else {
            f64::INFINITY
        };
        if t_break[i] > 0.0 {
            p[i] = -g[i];
        }
    }
    let z = d;
    z.iter_mut().for_each(|v| *v = 0.0);
    let mut t_prev = 0.0;
    let mut bp = vec![0.0; n];
    loop {
        for i in 0..n {
            bp[i] = bmul(&p, i);
        }
        let f1 = dot(g, &p) + dot(z, &bp);
        let f2 = dot(&p, &bp);
        if f1 >= 0.0 || p.iter().all(|v| *v == 0.0) {
            break;
        }
        let step = if f2 > 0.0 { -f1 / f2 } else { f64::INFINITY };
        let next = (0..n)
            .filter(|&i| p[i] != 0.0)
            .map(|i| t_break[i])
            .fold(f64::INFINITY, f64::min);
        if step < next - t_prev {
            for i in 0..n {
                z[i] += step * p[i];
            }
            break;
        }
        if !next.is_finite() {
            // Unbounded model along the path (cannot happen with finite bounds): stop here.
            break;
        }
        for i in 0..n {
            if p[i] != 0.0 {
                if t_break[i] <= next {
                    z[i] = if g[i] < 0.0 {
                        hi[i] - x[i]
                    } else {
                        lo[i] - x[i]
                    };
                    p[i] = 0.0;
                } else {
                    z[i] += (next - t_prev) * p[i];
                }
            }
        }
        t_prev = next;
    }
    // 2. Subspace minimisation over the variables strictly inside the box at x_c.
    let idx: Vec<usize> = (0..n)
        .filter(|&i| {
            let c = x[i] + z[i];
            c > lo[i] && c < hi[i]
        })
        .collect();
    let m = idx.len();
    if m == 0 {
        return true;
    }
    let r: Vec<f64> = idx.iter().map(|&i| g[i] + bmul(z, i)).collect();
    let mut l = vec![0.0; m * m];
    for (a, &i) in idx.iter().enumerate() {
        for (c, &j) in idx.iter().enumerate() {
            l[a * m + c] = b[i * n + j];
        }
    }
    let Some(du) = cholesky_solve(&mut l, m, &r) else {
        return false;
    };
    // du solves B_FF du = r; the step is −du.
    let mut projected = z.to_vec();
    for (a, &i) in idx.iter().enumerate() {
        projected[i] = (x[i] + z[i] - du[a]).clamp(lo[i], hi[i]) - x[i];
    }
    if dot(g, &projected) < 0.0 {
        z.copy_from_slice(&projected);
        return true;
    }
    let mut alpha = 1.0f64;
    for (a, &i) in idx.iter().enumerate() {
        let c = x[i] + z[i];
        if -du[a] > 0.0 {
            alpha = alpha.min((hi[i] - c) / -du[a]);
        } else if -du[a] < 0.0 {
            alpha = alpha.min((lo[i] - c) / -du[a]);
        }
    }
    for (a, &i) in idx.iter().enumerate() {
        z[i] -= alpha.max(0.0) * du[a];
    }
    true
}

/// Solves `A u = r` for symmetric positive definite `A` (row-major `m × m`, overwritten by its
/// Cholesky factor); `None` when `A` is not positive definite.
fn cholesky_solve(l: &mut [f64], m: usize, r: &[f64]) -> Option<Vec<f64>> {
    for c in 0..m {
        let mut diag = l[c * m + c];
        for k in 0..c {
            diag -= l[c * m + k] * l[c * m + k];
        }
        if diag.is_nan() || diag <= 0.0 || !diag.is_finite() {
            return None;
        }
        let diag = diag.sqrt();
        l[c * m + c] = diag;
        for row in (c + 1)..m {
            let mut v = l[row * m + c];
            for k in 0..c {
                v -= l[row * m + k] * l[c * m + k];
            }
            l[row * m + c] = v / diag;
        }
    }
    let mut u = r.to_vec();
    for row in 0..m {
        for k in 0..row {
            u[row] -= l[row * m + k] * u[k];
        }
        u[row] /= l[row * m + row];
    }
    for row in (0..m).rev() {
        for k in (row + 1)..m {
            u[row] -= l[k * m + row] * u[k];
        }
        u[row] /= l[row * m + row];
    }
    Some(u)
}

/// `B ← B − (B s)(B s)ᵀ / sᵀ B s + y yᵀ / sᵀ y`; `bs` is scratch of length `n`.
fn bfgs_update(b: &mut [f64], s: &[f64], y: &[f64], sy: f64, bs: &mut [f64]) {
    let n = s.len();
    for i in 0..n {
        bs[i] = (0..n).map(|j| b[i * n + j] * s[j]).sum();
    }
    let sbs = dot(s, bs);
    if sbs.is_nan() || sbs <= 0.0 {
        return;
    }
    for i in 0..n {
        for j in 0..n {
            b[i * n + j] += y[i] * y[j] / sy - bs[i] * bs[j] / sbs;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closure pair as an [`Objective`], counting calls and checking the value-first contract.
    struct Counted<F: FnMut(&[f64], &mut [f64]) -> f64> {
        f: F,
        last: Vec<f64>,
        values: usize,
    }

    impl<F: FnMut(&[f64], &mut [f64]) -> f64> Objective for Counted<F> {
        fn value(&mut self, x: &[f64]) -> f64 {
            self.values += 1;
            self.last = x.to_vec();
            let mut g = vec![0.0; x.len()];
            (self.f)(x, &mut g)
        }
        fn gradient(&mut self, x: &[f64], grad: &mut [f64]) {
            assert_eq!(
                x,
                &self.last[..],
                "gradient asked at another point than the value"
            );
            (self.f)(x, grad);
        }
    }

    fn counted<F: FnMut(&[f64], &mut [f64]) -> f64>(f: F) -> Counted<F> {
        Counted {
            f,
            last: Vec::new(),
            values: 0,
        }
    }

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let (a, b) = (x[0], x[1]);
        g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
        g[1] = 200.0 * (b - a * a);
        (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
    }

    #[test]
    fn finds_the_rosenbrock_minimum_in_few_evaluations() {
        let mut x = [-1.2, 1.0];
        let options = BfgsOptions {
            gradient_tolerance: 1e-8,
            value_tolerance: 0.0,
            ..Default::default()
        };
        let mut f = counted(rosenbrock);
        let r = minimize(&mut x, &[-5.0, -5.0], &[5.0, 5.0], &options, &mut f);
        assert!(
            (x[0] - 1.0).abs() < 1e-6 && (x[1] - 1.0).abs() < 1e-6,
            "{x:?} {r:?}"
        );
        assert_eq!(r.stop, StopReason::GradientTolerance);
        assert_eq!(r.evaluations, f.values);
        // BFGS with a Wolfe search needs ~35-45 evaluations here; the projected L-BFGS with
        // Armijo backtracking in `optim` needs over 100.
        assert!(r.evaluations < 70, "{r:?}");
    }

    #[test]
    fn a_quadratic_with_active_bounds_ends_on_its_kkt_point() {
        // Minimum of the quadratic at (2, -3, 0.5), coupled; the box cuts x0 to 1 and x1 to -1.
        let q = |x: &[f64], g: &mut [f64]| {
            let e = [x[0] - 2.0, x[1] + 3.0, x[2] - 0.5];
            let h = [[2.0, 0.5, 0.0], [0.5, 1.0, 0.3], [0.0, 0.3, 3.0]];
            let mut v = 0.0;
            for i in 0..3 {
                g[i] = (0..3).map(|j| h[i][j] * e[j]).sum();
                v += 0.5 * e[i] * g[i];
            }
            v
        };
        let mut x = [0.0, 0.0, 0.0];
        let lo = [-1.0, -1.0, -1.0];
        let hi = [1.0, 1.0, 1.0];
        let r = minimize(&mut x, &lo, &hi, &BfgsOptions::default(), &mut counted(q));
        // KKT: x0 = 1 and x1 = -1 on their bounds; x2 minimises the quadratic in x2 alone:
        // 0.3 (x1 + 3) + 3 (x2 − 0.5) = 0 → x2 = 0.5 − 0.2 = 0.3.
        assert_eq!([x[0], x[1]], [1.0, -1.0], "{r:?}");
        assert!((x[2] - 0.3).abs() < 1e-5, "{x:?} {r:?}");
        let mut g = [0.0; 3];
        q(&x, &mut g);
        assert!(g[0] < 0.0 && g[1] > 0.0, "the bounds must be active: {g:?}");
    }

    #[test]
    fn stops_on_the_relative_value_rule_of_lbfgsb() {
        // A flat valley: f = 1000 + 1e-7 (x − 3)²; from 0 no step can lower f by more than
        // 9e-7 < 2.2e-9 · 1000, so the first step ends the run, short of the minimiser.
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = 2e-7 * (x[0] - 3.0);
            1000.0 + 1e-7 * (x[0] - 3.0).powi(2)
        };
        let mut x = [0.0];
        let r = minimize(
            &mut x,
            &[-10.0],
            &[10.0],
            &BfgsOptions {
                gradient_tolerance: 1e-12,
                ..Default::default()
            },
            &mut counted(f),
        );
        assert_eq!(r.stop, StopReason::ValueTolerance, "{r:?}");
        assert_eq!(r.iterations, 1, "{r:?}");
        assert!((x[0] - 3.0).abs() > 1.0, "{x:?}");
    }

    #[test]
    fn backs_off_from_an_infeasible_region_and_reports_a_non_finite_start() {
        // Infinite for x > 0.5: the minimiser of −x must stay feasible and get close to 0.5.
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = -1.0;
            if x[0] > 0.5 {
                f64::INFINITY
            } else {
                -x[0]
            }
        };
        let mut x = [0.0];
        let r = minimize(
            &mut x,
            &[-1.0],
            &[1.0],
            &BfgsOptions::default(),
            &mut counted(f),
        );
        assert!(x[0] <= 0.5 && x[0] > 0.4, "{x:?} {r:?}");
        let mut x = [0.0];
        let nan = |_: &[f64], g: &mut [f64]| {
            g[0] = 0.0;
            f64::NAN
        };
        let r = minimize(
            &mut x,
            &[-1.0],
            &[1.0],
            &BfgsOptions::default(),
            &mut counted(nan),
        );
        assert_eq!(r.stop, StopReason::NonFiniteStart);
    }

    #[test]
    fn interpolation_formulas_recover_exact_minimisers() {
        // Quadratic f = (t − 0.3)², known at 0 (value, slope) and 1 (value).
        let q = quadratic_minimiser(0.0, 0.09, -0.6, 1.0, 0.49).unwrap();
        assert!((q - 0.3).abs() < 1e-12);
        // Cubic f = t³ − 3t (minimum at 1), known at 0 and 2 with slopes.
        let c = cubic_minimiser(0.0, 0.0, -3.0, 2.0, 2.0, 9.0).unwrap();
        assert!((c - 1.0).abs() < 1e-12, "{c}");
    }
}
