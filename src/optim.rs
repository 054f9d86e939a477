//! Box-constrained quasi-Newton minimisation (projected L-BFGS).
//!
//! One optimiser serves both the GP hyperparameter fit (a handful of log-space parameters) and
//! the action search on the policy's hot path, so it keeps every buffer in a reusable
//! [`BoundedLbfgs`] and never allocates inside [`BoundedLbfgs::minimize`].
//!
//! Method: the gradient is projected onto the box (components pushing out of an active bound
//! are zeroed), an L-BFGS two-loop recursion over the free variables gives the direction, and a
//! backtracking Armijo search along the projected path picks the step. When the quasi-Newton
//! direction is not a descent direction the memory is dropped and steepest descent is used.

/// Stopping rules and line-search constants for [`BoundedLbfgs::minimize`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsOptions {
    /// Maximum number of outer iterations.
    pub max_iterations: usize,
    /// Converged when the infinity norm of the projected gradient falls below this.
    pub gradient_tolerance: f64,
    /// Converged when an accepted step lowers `f` by less than `value_tolerance · max(1, |f|)`.
    pub value_tolerance: f64,
    /// Largest infinity-norm step of the first (steepest-descent) iteration.
    pub initial_step: f64,
    /// Maximum number of halvings in one line search.
    pub max_backtracks: usize,
    /// Converged when, with curvature information, the quasi-Newton step's predicted decrease
    /// `−½ gᵀd` is at most `gain_tolerance · max(1, |f|)` (0: never).
    pub gain_tolerance: f64,
}

impl Default for LbfgsOptions {
    fn default() -> Self {
        Self {
            max_iterations: 100,
            gradient_tolerance: 1e-6,
            value_tolerance: 1e-10,
            initial_step: 1.0,
            max_backtracks: 30,
            gain_tolerance: 0.0,
        }
    }
}

/// Why the minimisation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The projected gradient is below the tolerance.
    GradientTolerance,
    /// The last step changed the objective by less than the tolerance.
    ValueTolerance,
    /// No step along the search direction lowered the objective.
    LineSearchFailed,
    /// The iteration cap was reached.
    IterationCap,
    /// The objective at the start point was not finite.
    NonFiniteStart,
    /// The caller's stop condition (a compute budget) fired before another evaluation.
    Stopped,
    /// The predicted decrease of the next step is below the gain tolerance.
    GainTolerance,
}

/// Result of one minimisation: the objective at the returned point and how it ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LbfgsReport {
    /// Objective value at the returned point.
    pub value: f64,
    /// Outer iterations performed.
    pub iterations: usize,
    /// Objective evaluations performed (including line-search trials).
    pub evaluations: usize,
    /// Why the loop stopped.
    pub stop: StopReason,
}

/// A projected L-BFGS minimiser with preallocated buffers for problems of one dimension.
#[derive(Debug, Clone)]
pub struct BoundedLbfgs {
    dim: usize,
    memory: usize,
    s_hist: Vec<f64>,
    y_hist: Vec<f64>,
    rho: Vec<f64>,
    alpha: Vec<f64>,
    stored: usize,
    head: usize,
    grad: Vec<f64>,
    grad_trial: Vec<f64>,
    x_trial: Vec<f64>,
    direction: Vec<f64>,
    projected: Vec<f64>,
}

impl BoundedLbfgs {
    /// A minimiser for `dim` variables keeping `memory` correction pairs.
    pub fn new(dim: usize, memory: usize) -> Self {
        let memory = memory.max(1);
        Self {
            dim,
            memory,
            s_hist: vec![0.0; dim * memory],
            y_hist: vec![0.0; dim * memory],
            rho: vec![0.0; memory],
            alpha: vec![0.0; memory],
            stored: 0,
            head: 0,
            grad: vec![0.0; dim],
            grad_trial: vec![0.0; dim],
            x_trial: vec![0.0; dim],
            direction: vec![0.0; dim],
            projected: vec![0.0; dim],
        }
    }

    /// Number of variables this minimiser was built for.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Minimises `f` over the box `lo ≤ x ≤ hi`, starting from (and overwriting) `x`.
    ///
    /// `f(x, grad)` returns the objective and writes its gradient into `grad`; a non-finite
    /// value marks `x` as infeasible and makes the line search back off. All slices must have
    /// length [`Self::dim`]; `x` is first clamped into the box.
    pub fn minimize<F>(
        &mut self,
        x: &mut [f64],
        lo: &[f64],
        hi: &[f64],
        options: &LbfgsOptions,
        f: F,
    ) -> LbfgsReport
    where
        F: FnMut(&[f64], &mut [f64]) -> f64,
    {
        self.minimize_until(x, lo, hi, options, || false, f)
    }

    /// [`Self::minimize`] that asks `should_stop()` before every evaluation after the first and, when
    /// it says yes, returns the best point accepted so far ([`StopReason::Stopped`]): an
    /// anytime minimisation under a compute budget.
    pub fn minimize_until<S, F>(
        &mut self,
        x: &mut [f64],
        lo: &[f64],
        hi: &[f64],
        options: &LbfgsOptions,
        should_stop: S,
        mut f: F,
    ) -> LbfgsReport
    where
        S: FnMut() -> bool,
        F: FnMut(&[f64], &mut [f64]) -> f64,
    {
        let n = self.dim;
        debug_assert!(x.len() == n && lo.len() == n && hi.len() == n);
        self.stored = 0;
        self.head = 0;
        for i in 0..n {
            x[i] = x[i].clamp(lo[i], hi[i]);
        }
        let value = f(x, &mut self.grad);
        self.iterate(x, value, 1, lo, hi, options, should_stop, f)
    }

    /// [`Self::minimize_until`] from a point `x` (inside the box) already evaluated: `value`
    /// and `grad` are `f` and its gradient there, not evaluated again. `pair`, the step
    /// `x − x'` and gradient change `∇f(x) − ∇f(x')` from another evaluated point `x'`, seeds
    /// the curvature memory when its curvature is positive (the first step is then a
    /// quasi-Newton step instead of a capped steepest-descent one). The report counts the
    /// evaluations made here.
    #[allow(clippy::too_many_arguments)]
    pub fn minimize_from<S, F>(
        &mut self,
        x: &mut [f64],
        value: f64,
        grad: &[f64],
        pair: Option<(&[f64], &[f64])>,
        lo: &[f64],
        hi: &[f64],
        options: &LbfgsOptions,
        should_stop: S,
        f: F,
    ) -> LbfgsReport
    where
        S: FnMut() -> bool,
        F: FnMut(&[f64], &mut [f64]) -> f64,
    {
        let n = self.dim;
        debug_assert!(x.len() == n && grad.len() == n && lo.len() == n && hi.len() == n);
        self.stored = 0;
        self.head = 0;
        self.grad.copy_from_slice(grad);
        if let Some((s, y)) = pair {
            self.remember(s, y);
        }
        self.iterate(x, value, 0, lo, hi, options, should_stop, f)
    }

    /// The iterations from `x`, where `f` is `value` and its gradient is in `self.grad`.
    #[allow(clippy::too_many_arguments)]
    fn iterate<S, F>(
        &mut self,
        x: &mut [f64],
        mut value: f64,
        mut evaluations: usize,
        lo: &[f64],
        hi: &[f64],
        options: &LbfgsOptions,
        mut should_stop: S,
        mut f: F,
    ) -> LbfgsReport
    where
        S: FnMut() -> bool,
        F: FnMut(&[f64], &mut [f64]) -> f64,
    {
        let n = self.dim;
        if !value.is_finite() || self.grad.iter().any(|g| !g.is_finite()) {
            return LbfgsReport {
                value,
                iterations: 0,
                evaluations,
                stop: StopReason::NonFiniteStart,
            };
        }
        let mut stop = StopReason::IterationCap;
        let mut iterations = 0;
        while iterations < options.max_iterations {
            iterations += 1;
            let pg_norm = self.project_gradient(x, lo, hi);
            if pg_norm < options.gradient_tolerance {
                stop = StopReason::GradientTolerance;
                break;
            }
            self.quasi_newton_direction();
            let slope = dot(&self.direction, &self.projected);
            if slope >= 0.0 || !slope.is_finite() {
                self.stored = 0;
                for i in 0..n {
                    self.direction[i] = -self.projected[i];
                }
            } else if self.stored > 0
                && -0.5 * slope <= options.gain_tolerance * value.abs().max(1.0)
            {
                stop = StopReason::GainTolerance;
                break;
            }
            // Without curvature information, cap the first step's size.
            let mut step = if self.stored == 0 {
                let dmax = self.direction.iter().fold(0.0f64, |m, d| m.max(d.abs()));
                if dmax > 0.0 {
                    (options.initial_step / dmax).min(1.0)
                } else {
                    1.0
                }
            } else {
                1.0
            };
            let mut accepted = false;
            let mut stopped = false;
            let mut trial_value = f64::INFINITY;
            for _ in 0..=options.max_backtracks {
                if should_stop() {
                    stopped = true;
                    break;
                }
                for i in 0..n {
                    self.x_trial[i] = (x[i] + step * self.direction[i]).clamp(lo[i], hi[i]);
                }
                trial_value = f(&self.x_trial, &mut self.grad_trial);
                evaluations += 1;
                // Armijo condition along the projected path.
                let mut decrease = 0.0;
                for i in 0..n {
                    decrease += self.grad[i] * (self.x_trial[i] - x[i]);
                }
                if trial_value.is_finite()
                    && self.grad_trial.iter().all(|g| g.is_finite())
                    && trial_value <= value + 1e-4 * decrease.min(0.0)
                {
                    accepted = true;
                    break;
                }
                step *= 0.5;
            }
            if stopped {
                stop = StopReason::Stopped;
                break;
            }
            if !accepted {
                if self.stored > 0 {
                    // Retry once from steepest descent before giving up.
                    self.stored = 0;
                    continue;
                }
                stop = StopReason::LineSearchFailed;
                break;
            }
            self.remember_pair(x);
            let change = value - trial_value;
            x.copy_from_slice(&self.x_trial);
            self.grad.copy_from_slice(&self.grad_trial);
            value = trial_value;
            if change.abs() <= options.value_tolerance * value.abs().max(1.0) {
                stop = StopReason::ValueTolerance;
                break;
            }
        }
        LbfgsReport {
            value,
            iterations,
            evaluations,
            stop,
        }
    }

    /// Writes the projected gradient into `self.projected` and returns its infinity norm.
    fn project_gradient(&mut self, x: &[f64], lo: &[f64], hi: &[f64]) -> f64 {
        let mut norm = 0.0f64;
        for i in 0..self.dim {
            let g = self.grad[i];
            let blocked = (x[i] <= lo[i] && g > 0.0) || (x[i] >= hi[i] && g < 0.0);
            self.projected[i] = if blocked { 0.0 } else { g };
            norm = norm.max(self.projected[i].abs());
        }
        norm
    }

    /// Two-loop recursion: `direction = −H · projected`, restricted to the free variables.
    fn quasi_newton_direction(&mut self) {
        let n = self.dim;
        for i in 0..n {
            self.direction[i] = -self.projected[i];
        }
        if self.stored == 0 {
            return;
        }
        let m = self.memory;
        // Newest to oldest.
        for k in 0..self.stored {
            let slot = (self.head + m - 1 - k) % m;
            let s = &self.s_hist[slot * n..(slot + 1) * n];
            let y = &self.y_hist[slot * n..(slot + 1) * n];
            let mut a = 0.0;
            for i in 0..n {
                if self.projected[i] != 0.0 {
                    a += s[i] * self.direction[i];
                }
            }
            a *= self.rho[slot];
            self.alpha[slot] = a;
            for i in 0..n {
                if self.projected[i] != 0.0 {
                    self.direction[i] -= a * y[i];
                }
            }
        }
        let newest = (self.head + m - 1) % m;
        let s = &self.s_hist[newest * n..(newest + 1) * n];
        let y = &self.y_hist[newest * n..(newest + 1) * n];
        let gamma = dot(s, y) / dot(y, y);
        if gamma.is_finite() && gamma > 0.0 {
            self.direction.iter_mut().for_each(|d| *d *= gamma);
        }
        // Oldest to newest.
        for k in (0..self.stored).rev() {
            let slot = (self.head + m - 1 - k) % m;
            let s = &self.s_hist[slot * n..(slot + 1) * n];
            let y = &self.y_hist[slot * n..(slot + 1) * n];
            let mut b = 0.0;
            for i in 0..n {
                if self.projected[i] != 0.0 {
                    b += y[i] * self.direction[i];
                }
            }
            b *= self.rho[slot];
            let a = self.alpha[slot];
            for i in 0..n {
                if self.projected[i] != 0.0 {
                    self.direction[i] += (a - b) * s[i];
                }
            }
        }
        for i in 0..n {
            if self.projected[i] == 0.0 {
                self.direction[i] = 0.0;
            }
        }
    }

    /// Stores the correction pair of the step from `x` to `x_trial` when its curvature is positive.
    fn remember_pair(&mut self, x: &[f64]) {
        let n = self.dim;
        let slot = self.head;
        for i in 0..n {
            self.s_hist[slot * n + i] = self.x_trial[i] - x[i];
            self.y_hist[slot * n + i] = self.grad_trial[i] - self.grad[i];
        }
        self.accept_slot();
    }

    /// Stores the correction pair `(s, y)` when its curvature is positive.
    fn remember(&mut self, s: &[f64], y: &[f64]) {
        let n = self.dim;
        let slot = self.head;
        self.s_hist[slot * n..(slot + 1) * n].copy_from_slice(s);
        self.y_hist[slot * n..(slot + 1) * n].copy_from_slice(y);
        self.accept_slot();
    }

    /// Keeps the pair written at `head` when its curvature `sᵀy` is positive.
    fn accept_slot(&mut self) {
        let n = self.dim;
        let slot = self.head;
        let s = &self.s_hist[slot * n..(slot + 1) * n];
        let y = &self.y_hist[slot * n..(slot + 1) * n];
        let (sy, ss, yy) = (dot(s, y), dot(s, s), dot(y, y));
        if sy > 1e-12 * (ss * yy).sqrt() && sy > 0.0 {
            self.rho[slot] = 1.0 / sy;
            self.head = (self.head + 1) % self.memory;
            self.stored = (self.stored + 1).min(self.memory);
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rosenbrock(x: &[f64], g: &mut [f64]) -> f64 {
        let (a, b) = (x[0], x[1]);
        g[0] = -2.0 * (1.0 - a) - 400.0 * a * (b - a * a);
        g[1] = 200.0 * (b - a * a);
        (1.0 - a).powi(2) + 100.0 * (b - a * a).powi(2)
    }

    #[test]
    fn finds_the_unconstrained_rosenbrock_minimum() {
        let mut opt = BoundedLbfgs::new(2, 8);
        let mut x = [-1.2, 1.0];
        let options = LbfgsOptions {
            max_iterations: 500,
            gradient_tolerance: 1e-8,
            value_tolerance: 0.0,
            ..Default::default()
        };
        let report = opt.minimize(&mut x, &[-5.0, -5.0], &[5.0, 5.0], &options, rosenbrock);
        assert!(
            (x[0] - 1.0).abs() < 1e-5 && (x[1] - 1.0).abs() < 1e-5,
            "{x:?} {report:?}"
        );
    }

    #[test]
    fn a_stop_condition_returns_the_best_accepted_point_after_that_many_evaluations() {
        let options = LbfgsOptions {
            max_iterations: 500,
            gradient_tolerance: 1e-8,
            value_tolerance: 0.0,
            ..Default::default()
        };
        let (lo, hi) = ([-5.0, -5.0], [5.0, 5.0]);
        for budget in [1usize, 2, 5, 17] {
            let mut opt = BoundedLbfgs::new(2, 8);
            let mut x = [-1.2, 1.0];
            let calls = std::cell::Cell::new(0usize);
            let mut best = f64::INFINITY;
            let mut g = [0.0; 2];
            let report = opt.minimize_until(
                &mut x,
                &lo,
                &hi,
                &options,
                || calls.get() >= budget,
                |x, g| {
                    calls.set(calls.get() + 1);
                    let v = rosenbrock(x, g);
                    best = best.min(v);
                    v
                },
            );
            assert_eq!(report.stop, StopReason::Stopped, "{budget}: {report:?}");
            assert_eq!(report.evaluations, budget);
            // The returned point is one that was evaluated, and no worse than the start.
            assert!((rosenbrock(&x, &mut g) - report.value).abs() < 1e-12);
            assert!(report.value <= rosenbrock(&[-1.2, 1.0], &mut g));
            assert!(report.value >= best);
        }
        // Without a stop the same run goes on to the minimum.
        let mut opt = BoundedLbfgs::new(2, 8);
        let mut x = [-1.2, 1.0];
        let report = opt.minimize_until(&mut x, &lo, &hi, &options, || false, rosenbrock);
        assert_ne!(report.stop, StopReason::Stopped);
        assert!((x[0] - 1.0).abs() < 1e-5, "{x:?}");
    }

    #[test]
    fn a_start_already_evaluated_is_not_evaluated_again_and_a_seeded_pair_steps_at_once() {
        // A quadratic with curvature 4 and 1: from a pair on it, the first quasi-Newton step
        // is a secant step, not a capped steepest descent.
        let quad = |x: &[f64], g: &mut [f64]| {
            g[0] = 4.0 * (x[0] - 0.3);
            g[1] = x[1] + 0.2;
            2.0 * (x[0] - 0.3).powi(2) + 0.5 * (x[1] + 0.2).powi(2)
        };
        let (lo, hi) = ([-1.0, -1.0], [1.0, 1.0]);
        let options = LbfgsOptions {
            gradient_tolerance: 1e-10,
            value_tolerance: 0.0,
            initial_step: 1e-3,
            ..Default::default()
        };
        let (mut g0, mut g1) = ([0.0; 2], [0.0; 2]);
        let x0 = [0.9, 0.8];
        let x1 = [0.8, 0.7];
        let v0 = quad(&x0, &mut g0);
        quad(&x1, &mut g1);
        let pair_s = [x0[0] - x1[0], x0[1] - x1[1]];
        let pair_y = [g0[0] - g1[0], g0[1] - g1[1]];
        let calls = std::cell::Cell::new(0usize);
        let counted = |x: &[f64], g: &mut [f64]| {
            calls.set(calls.get() + 1);
            quad(x, g)
        };
        let mut opt = BoundedLbfgs::new(2, 4);
        let mut x = x0;
        let seeded = opt.minimize_from(
            &mut x,
            v0,
            &g0,
            Some((&pair_s, &pair_y)),
            &lo,
            &hi,
            &options,
            || false,
            counted,
        );
        assert_eq!(
            seeded.evaluations,
            calls.get(),
            "only new evaluations count"
        );
        assert!(
            (x[0] - 0.3).abs() < 1e-8 && (x[1] + 0.2).abs() < 1e-8,
            "{x:?}"
        );
        // Without the pair the first step is capped at 1e-3: many more evaluations.
        let mut x = x0;
        let plain = opt.minimize(&mut x, &lo, &hi, &options, quad);
        assert!(
            seeded.evaluations < plain.evaluations,
            "{seeded:?} {plain:?}"
        );
        // The gain tolerance stops once the next step would gain less than it (× max(1, |f|)).
        let mut x = x0;
        let lazy = LbfgsOptions {
            gain_tolerance: 1e-6,
            ..options
        };
        let report = opt.minimize_from(
            &mut x,
            v0,
            &g0,
            Some((&pair_s, &pair_y)),
            &lo,
            &hi,
            &lazy,
            || false,
            quad,
        );
        assert!(report.value <= 1e-5, "{report:?}");
        assert!(
            report.evaluations <= seeded.evaluations,
            "{report:?} {seeded:?}"
        );
    }

    #[test]
    fn stops_on_an_active_bound_with_the_kkt_sign() {
        // Minimum of the unconstrained quadratic is at (2, -3); the box cuts it to (1, -1).
        let quad = |x: &[f64], g: &mut [f64]| {
            g[0] = 2.0 * (x[0] - 2.0);
            g[1] = 2.0 * (x[1] + 3.0);
            (x[0] - 2.0).powi(2) + (x[1] + 3.0).powi(2)
        };
        let mut opt = BoundedLbfgs::new(2, 4);
        let mut x = [0.0, 0.0];
        let report = opt.minimize(
            &mut x,
            &[-1.0, -1.0],
            &[1.0, 1.0],
            &LbfgsOptions::default(),
            quad,
        );
        assert_eq!(x, [1.0, -1.0]);
        assert_eq!(report.stop, StopReason::GradientTolerance);
    }

    #[test]
    fn reports_a_non_finite_start() {
        let mut opt = BoundedLbfgs::new(1, 2);
        let mut x = [0.0];
        let report = opt.minimize(&mut x, &[-1.0], &[1.0], &LbfgsOptions::default(), |_, g| {
            g[0] = 0.0;
            f64::NAN
        });
        assert_eq!(report.stop, StopReason::NonFiniteStart);
    }

    #[test]
    fn backs_off_from_an_infeasible_region() {
        // The objective is infinite for x > 0.5: the minimiser must stay feasible.
        let f = |x: &[f64], g: &mut [f64]| {
            g[0] = -1.0;
            if x[0] > 0.5 {
                f64::INFINITY
            } else {
                -x[0]
            }
        };
        let mut opt = BoundedLbfgs::new(1, 2);
        let mut x = [0.0];
        let report = opt.minimize(&mut x, &[-1.0], &[1.0], &LbfgsOptions::default(), f);
        assert!(x[0] <= 0.5 && x[0] > 0.4, "{x:?} {report:?}");
    }
}
