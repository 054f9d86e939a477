//! Halton low-discrepancy points: deterministic, evenly spread samples of a box.

/// Primes used as the bases of the first dimensions.
const PRIMES: [usize; 16] = [2, 3, 5, 7, 11, 13, 17, 19, 23, 29, 31, 37, 41, 43, 47, 53];

/// Coordinate `dimension` of Halton point `index` (from 1), in `[0, 1)`: the radical inverse of
/// `index` in the `dimension`-th prime base (dimensions past the 16th reuse the bases).
pub fn halton(index: usize, dimension: usize) -> f64 {
    let base = PRIMES[dimension % PRIMES.len()];
    let (mut k, mut result, mut f) = (index, 0.0, 1.0 / base as f64);
    while k > 0 {
        result += f * (k % base) as f64;
        k /= base;
        f /= base as f64;
    }
    result
}

#[cfg(test)]
mod tests {
    use super::halton;

    #[test]
    fn first_points_are_the_radical_inverses() {
        // Base 2: 1 -> 0.5, 2 -> 0.25, 3 -> 0.75; base 3: 1 -> 1/3, 2 -> 2/3, 3 -> 1/9.
        let b2: Vec<f64> = (1..=3).map(|k| halton(k, 0)).collect();
        assert_eq!(b2, [0.5, 0.25, 0.75]);
        let b3: Vec<f64> = (1..=3).map(|k| halton(k, 1)).collect();
        assert!(
            (b3[0] - 1.0 / 3.0).abs() < 1e-15
                && (b3[1] - 2.0 / 3.0).abs() < 1e-15
                && (b3[2] - 1.0 / 9.0).abs() < 1e-15
        );
    }

    #[test]
    fn points_fill_the_unit_square_evenly() {
        // Every cell of a 10 x 10 grid gets between 5 and 15 of 1000 points.
        let mut counts = [[0usize; 10]; 10];
        for k in 1..=1000 {
            counts[(halton(k, 0) * 10.0) as usize][(halton(k, 1) * 10.0) as usize] += 1;
        }
        assert!(
            counts.iter().flatten().all(|c| (5..=15).contains(c)),
            "{counts:?}"
        );
    }
}
