//! Which training points a GP's predictive variance is conditioned on, when not all of them:
//! greedy selection by the largest remaining variance (a pivoted Cholesky factorisation of the
//! noisy kernel matrix), for a group of GPs that share their training inputs.
//!
//! A GP's posterior variance conditioned on a subset of its data is the exact posterior
//! variance of a GP that saw only that subset: never below the full-data variance, and equal to
//! it where the left-out points add no information (points near chosen ones). Its prediction
//! costs `O(m²)` in the subset size `m` instead of `O(n²)`; the mean can stay on all `n` points
//! at `O(n)`.

use super::regression::Gp;

/// Indices of `m` of the training points that the GPs `gps` share, chosen one by one: each next
/// point is the one whose latent variance, given noisy observations of the points chosen before
/// it, is largest, summed over the GPs in units of each GP's signal variance (ties go to the
/// lowest index). Returns the indices in the order chosen; all `n` in index order when `m ≥ n`.
pub fn greedy_variance_subset(gps: &[&Gp], m: usize) -> Vec<usize> {
    let n = gps.first().map_or(0, |g| g.len());
    if m >= n {
        return (0..n).collect();
    }
    debug_assert!(gps.iter().all(|g| g.inputs() == gps[0].inputs()));
    let dim = gps[0].input_dim();
    let inputs = gps[0].inputs();
    let row = |i: usize| &inputs[i * dim..(i + 1) * dim];
    // Per GP: the residual diagonal of K + σn² I after the pivots so far, and the columns of the
    // partial factor (one row of n values per pivot).
    let noise: Vec<f64> = gps
        .iter()
        .map(|g| g.hyperparameters().noise_std.powi(2))
        .collect();
    let mut residual: Vec<Vec<f64>> = gps
        .iter()
        .zip(&noise)
        .map(|(g, s2)| vec![g.kernel().signal_var() + s2; n])
        .collect();
    let mut factor: Vec<Vec<f64>> = vec![Vec::with_capacity(m * n); gps.len()];
    let mut chosen = vec![false; n];
    let mut order = Vec::with_capacity(m);
    for t in 0..m {
        let score = |i: usize| -> f64 {
            gps.iter()
                .zip(&residual)
                .zip(&noise)
                .map(|((g, r), s2)| (r[i] - s2).max(0.0) / g.kernel().signal_var())
                .sum()
        };
        let mut pivot = usize::MAX;
        let mut best = f64::NEG_INFINITY;
        for i in (0..n).filter(|i| !chosen[*i]) {
            let s = score(i);
            if s > best {
                (pivot, best) = (i, s);
            }
        }
        chosen[pivot] = true;
        order.push(pivot);
        for (((g, r), l), s2) in gps.iter().zip(&mut residual).zip(&mut factor).zip(&noise) {
            let d = r[pivot].max(f64::MIN_POSITIVE).sqrt();
            let kernel = g.kernel();
            let start = l.len();
            for i in 0..n {
                let mut v = kernel.eval(row(i), row(pivot));
                if i == pivot {
                    v += s2;
                }
                for p in 0..t {
                    v -= l[p * n + i] * l[p * n + pivot];
                }
                l.push(v / d);
            }
            for (ri, li) in r.iter_mut().zip(&l[start..]) {
                *ri -= li * li;
            }
        }
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::{GpHyperparameters, GpWorkspace};

    fn gp(inputs: &[f64], lengthscales: [f64; 2], noise_std: f64) -> Gp {
        let n = inputs.len() / 2;
        let targets: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
        Gp::new(
            inputs,
            2,
            &targets,
            GpHyperparameters {
                lengthscales: lengthscales.to_vec(),
                signal_std: 1.3,
                noise_std,
            },
        )
        .unwrap()
    }

    /// Each pick maximises the summed variance that GPs trained on the points picked so far
    /// predict (each built from scratch with `Gp::new`), over the points left.
    #[test]
    fn each_pick_has_the_largest_variance_given_the_points_before_it() {
        let inputs: Vec<f64> = (0..14)
            .flat_map(|i| {
                let t = i as f64;
                [(t * 1.37).sin() * 1.5, (t * 0.61).cos() + 0.1 * t]
            })
            .collect();
        let a = gp(&inputs, [0.6, 0.9], 0.05);
        let b = gp(&inputs, [1.4, 0.3], 0.2);
        let order = greedy_variance_subset(&[&a, &b], 6);
        assert_eq!(order.len(), 6);
        for t in 1..order.len() {
            let seen = &order[..t];
            let sub_inputs: Vec<f64> = seen
                .iter()
                .flat_map(|i| inputs[2 * i..2 * i + 2].to_vec())
                .collect();
            let sub = |g: &Gp| {
                let targets = vec![0.0; seen.len()];
                Gp::new(&sub_inputs, 2, &targets, g.hyperparameters().clone()).unwrap()
            };
            let (sa, sb) = (sub(&a), sub(&b));
            let mut ws = GpWorkspace::new(seen.len(), 1);
            let score = |i: usize, ws: &mut GpWorkspace| {
                let x = &inputs[2 * i..2 * i + 2];
                sa.predict(x, ws).1 / a.kernel().signal_var()
                    + sb.predict(x, ws).1 / b.kernel().signal_var()
            };
            let picked = score(order[t], &mut ws);
            for i in (0..14).filter(|i| !seen.contains(i)) {
                let s = score(i, &mut ws);
                assert!(
                    s <= picked + 1e-9,
                    "step {t}: point {i} has variance {s}, above the picked {} ({picked})",
                    order[t]
                );
            }
        }
    }

    #[test]
    fn a_subset_as_large_as_the_data_is_all_of_it_in_order() {
        let inputs = [0.0, 0.0, 1.0, 0.5, -0.3, 2.0];
        let g = gp(&inputs, [1.0, 1.0], 0.1);
        assert_eq!(greedy_variance_subset(&[&g], 3), vec![0, 1, 2]);
        assert_eq!(greedy_variance_subset(&[&g], 7), vec![0, 1, 2]);
    }

    #[test]
    fn a_duplicate_point_is_picked_last() {
        // Point 2 repeats point 0: once 0 is in, 2 adds only the noise's worth of information.
        let inputs = [0.0, 0.0, 3.0, 3.0, 0.0, 0.0, -3.0, 3.0];
        let g = gp(&inputs, [1.0, 1.0], 0.01);
        let order = greedy_variance_subset(&[&g], 3);
        assert_eq!(order, vec![0, 1, 3]);
    }
}
