//! Support points admitted one by one by the kernel independence test
//! `δ(s) = k(s,s) − k_sᵀ K_sp⁻¹ k_s > ν · σf²`.
//!
//! `δ(s)` is the squared distance, in the kernel's feature space, of `φ(s)` from the span of the
//! admitted points' features. The Cholesky factor of `K_sp` grows by one row per admitted
//! point, so each test and each admission costs O(n²).

use crate::gp::{GpHyperparameters, SeArd};

/// Relative jitter on the diagonal of `K_sp`, for a factor that stays well conditioned.
const JITTER: f64 = 1e-10;

/// A growing set of mutually independent states under an SE kernel.
#[derive(Debug, Clone)]
pub struct SupportSet {
    kernel: SeArd,
    dim: usize,
    threshold: f64,
    points: Vec<f64>,
    /// Lower Cholesky factor of `K_sp + jitter·I`, packed by rows (row `i` holds `i + 1` values).
    chol: Vec<f64>,
    scratch_k: Vec<f64>,
    scratch_v: Vec<f64>,
}

impl SupportSet {
    /// An empty set for `dim`-dimensional states under the kernel of `hyper` (its noise is
    /// ignored), admitting points whose novelty exceeds `threshold · σf²`.
    pub fn new(hyper: &GpHyperparameters, threshold: f64) -> Self {
        Self {
            kernel: SeArd::new(hyper),
            dim: hyper.input_dim(),
            threshold,
            points: Vec::new(),
            chol: Vec::new(),
            scratch_k: Vec::new(),
            scratch_v: Vec::new(),
        }
    }

    /// Number of admitted points.
    pub fn len(&self) -> usize {
        self.points.len() / self.dim.max(1)
    }

    /// Whether no point has been admitted.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The admitted points, row-major.
    pub fn points(&self) -> &[f64] {
        &self.points
    }

    /// State dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// `δ(s) = k(s,s) − k_sᵀ K_sp⁻¹ k_s`, the novelty of `s` against the admitted points.
    pub fn novelty(&mut self, s: &[f64]) -> f64 {
        self.solve_against(s);
        let v2: f64 = self.scratch_v.iter().map(|v| v * v).sum();
        self.kernel.signal_var() - v2
    }

    /// Admits `s` if it passes the independence test; returns whether it was admitted.
    /// Non-finite states and states of the wrong length are never admitted.
    pub fn try_admit(&mut self, s: &[f64]) -> bool {
        if s.len() != self.dim || s.iter().any(|v| !v.is_finite()) {
            return false;
        }
        let delta = self.novelty(s);
        if delta <= self.threshold * self.kernel.signal_var() {
            return false;
        }
        let diag = (self.kernel.signal_var() * (1.0 + JITTER) - self.squared_norm_v()).sqrt();
        if !(diag.is_finite() && diag > 0.0) {
            return false;
        }
        self.chol.extend_from_slice(&self.scratch_v);
        self.chol.push(diag);
        self.points.extend_from_slice(s);
        true
    }

    fn squared_norm_v(&self) -> f64 {
        self.scratch_v.iter().map(|v| v * v).sum()
    }

    /// Fills `scratch_v = L⁻¹ k_s` by forward substitution over the packed factor.
    fn solve_against(&mut self, s: &[f64]) {
        let n = self.len();
        self.scratch_k.clear();
        for i in 0..n {
            let p = &self.points[i * self.dim..(i + 1) * self.dim];
            self.scratch_k.push(self.kernel.eval(s, p));
        }
        self.scratch_v.clear();
        for i in 0..n {
            let row = &self.chol[i * (i + 1) / 2..i * (i + 1) / 2 + i + 1];
            let mut acc = self.scratch_k[i];
            for (l, v) in row[..i].iter().zip(&self.scratch_v) {
                acc -= l * v;
            }
            self.scratch_v.push(acc / row[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{DMatrix, DVector};

    fn hyper() -> GpHyperparameters {
        GpHyperparameters {
            lengthscales: vec![0.3, 0.5],
            signal_std: 1.5,
            noise_std: 0.0,
        }
    }

    /// δ computed directly: k(s,s) − k_sᵀ K⁻¹ k_s with an explicit inverse.
    fn direct_novelty(points: &[[f64; 2]], s: &[f64; 2]) -> f64 {
        let kernel = SeArd::new(&hyper());
        let n = points.len();
        let k = DMatrix::from_fn(n, n, |i, j| kernel.eval(&points[i], &points[j]));
        let ks = DVector::from_fn(n, |i, _| kernel.eval(&points[i], s));
        let inv = k.try_inverse().unwrap();
        kernel.eval(s, s) - (ks.transpose() * inv * &ks)[(0, 0)]
    }

    #[test]
    fn novelty_matches_the_direct_formula() {
        let points = [[0.0, 0.0], [0.4, 0.1], [-0.3, 0.6], [0.2, -0.5]];
        let mut set = SupportSet::new(&hyper(), 0.0);
        for p in &points {
            assert!(set.try_admit(p));
        }
        for s in [[0.1, 0.2], [1.0, -1.0], [0.39, 0.11]] {
            let fast = set.novelty(&s);
            let direct = direct_novelty(&points, &s);
            assert!((fast - direct).abs() < 1e-8, "{s:?}: {fast} vs {direct}");
        }
    }

    #[test]
    fn admits_only_points_above_the_threshold() {
        let mut set = SupportSet::new(&hyper(), 0.025);
        assert!(set.try_admit(&[0.0, 0.0]));
        // A point almost on top of an admitted one is not novel.
        assert!(!set.try_admit(&[0.001, 0.0]));
        // A far point is.
        assert!(set.try_admit(&[2.0, 2.0]));
        assert_eq!(set.len(), 2);
        assert!(!set.try_admit(&[f64::NAN, 0.0]));
        assert!(!set.try_admit(&[0.0]));
        // Every admitted point passed the test against the ones before it.
        let threshold = 0.025 * 1.5f64.powi(2);
        let pts: Vec<[f64; 2]> = set.points().chunks(2).map(|c| [c[0], c[1]]).collect();
        assert!(direct_novelty(&pts[..1], &pts[1]) > threshold);
    }

    #[test]
    fn a_dense_grid_keeps_a_bounded_number_of_points() {
        let mut set = SupportSet::new(&hyper(), 0.025);
        let mut tried = 0;
        for i in 0..50 {
            for j in 0..50 {
                tried += 1;
                set.try_admit(&[i as f64 / 49.0, j as f64 / 49.0]);
            }
        }
        // Coverage of the unit square at these lengthscales needs far fewer than the 2500 tried.
        assert!(set.len() > 4 && set.len() < 100, "{} of {tried}", set.len());
        // No candidate left out is novel against the set.
        let threshold = 0.025 * 1.5f64.powi(2);
        for i in 0..50 {
            let s = [i as f64 / 49.0, 0.5];
            assert!(set.novelty(&s) <= threshold + 1e-9);
        }
    }
}
