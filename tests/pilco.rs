//! PILCO's building blocks (`pvi::pilco`) against Monte Carlo: the moment-matched mean and
//! covariance of two GPs' predictions at a Gaussian input and the input–output covariance (from
//! 400,000 samples of the input, each prediction's own latent variance added to its variance),
//! and the expected saturating cost.

use nalgebra::{DMatrix, DVector};
use pvi::gp::bfgs::BfgsOptions;
use pvi::gp::{Gp, GpHyperparameters, GpWorkspace};
use pvi::pilco::{
    expected_saturating_cost, expected_saturating_cost_with_derivatives, predict_moments,
    predict_moments_with_derivatives, squash_moments, squash_moments_with_derivatives,
    squashed_policy_moments, ActionBox, LinearPolicy, MomentDerivatives, MomentError,
    MomentPrediction, PilcoProblem, Policy, PolicyDerivatives, RbfPolicy, SaturatingCost,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A sample of `N(mu, l lᵀ)` in two dimensions (`l` lower triangular), by Box–Muller.
fn gaussian_sample(rng: &mut ChaCha8Rng, mu: &[f64; 2], l: &DMatrix<f64>) -> [f64; 2] {
    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random_range(0.0..1.0));
    let r = (-2.0 * u1.ln()).sqrt();
    let z = [
        r * (std::f64::consts::TAU * u2).cos(),
        r * (std::f64::consts::TAU * u2).sin(),
    ];
    [
        mu[0] + l[(0, 0)] * z[0],
        mu[1] + l[(1, 0)] * z[0] + l[(1, 1)] * z[1],
    ]
}

/// Running sums of Monte Carlo samples: an input's offset from its mean and an output.
#[derive(Default)]
struct Sums {
    n: f64,
    y: [f64; 2],
    yy: [[f64; 2]; 2],
    xy: [[f64; 2]; 2],
}

impl Sums {
    fn add(&mut self, offset: [f64; 2], y: [f64; 2]) {
        self.n += 1.0;
        for a in 0..2 {
            self.y[a] += y[a];
            for b in 0..2 {
                self.yy[a][b] += y[a] * y[b];
                self.xy[a][b] += offset[a] * y[b];
            }
        }
    }

    /// The output's mean, entry `a`.
    fn mean(&self, a: usize) -> f64 {
        self.y[a] / self.n
    }

    /// The output's covariance, entries `a`, `b`.
    fn cov(&self, a: usize, b: usize) -> f64 {
        self.yy[a][b] / self.n - self.mean(a) * self.mean(b)
    }

    /// The covariance of input entry `a` and output entry `b`.
    fn input_cov(&self, a: usize, b: usize) -> f64 {
        self.xy[a][b] / self.n
    }
}

fn two_gps() -> (Gp, Gp) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = 12;
    let inputs: Vec<f64> = (0..2 * n).map(|_| rng.random_range(-1.5..1.5)).collect();
    let y1: Vec<f64> = inputs
        .chunks(2)
        .map(|x| (1.3 * x[0]).sin() + 0.5 * x[1] * x[1])
        .collect();
    let y2: Vec<f64> = inputs.chunks(2).map(|x| x[0] * x[1] - 0.3 * x[1]).collect();
    let h = |l: [f64; 2], sf: f64| GpHyperparameters {
        lengthscales: l.to_vec(),
        signal_std: sf,
        noise_std: 0.05,
    };
    (
        Gp::new(&inputs, 2, &y1, h([0.8, 1.1], 1.2)).unwrap(),
        Gp::new(&inputs, 2, &y2, h([1.4, 0.6], 0.9)).unwrap(),
    )
}

#[test]
fn moment_matching_matches_monte_carlo() {
    let (g1, g2) = two_gps();
    let mu = [0.2, -0.3];
    let sigma = DMatrix::from_row_slice(2, 2, &[0.09, 0.03, 0.03, 0.16]);
    let p = predict_moments(&[&g1, &g2], &mu, &sigma).unwrap();

    let l = sigma.clone().cholesky().unwrap().l();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut ws = GpWorkspace::new(g1.len(), 2);
    let samples = 400_000;
    let (mut sums, mut sv) = (Sums::default(), [0.0; 2]);
    for _ in 0..samples {
        let x = gaussian_sample(&mut rng, &mu, &l);
        let (m1, v1) = g1.predict(&x, &mut ws);
        let (m2, v2) = g2.predict(&x, &mut ws);
        sums.add([x[0] - mu[0], x[1] - mu[1]], [m1, m2]);
        sv[0] += v1;
        sv[1] += v2;
    }
    let s = samples as f64;
    // The GPs' own (latent) variance, averaged over the input, adds to each output's variance.
    let latent = |a: usize| sv[a] / s;
    for a in 0..2 {
        let mc_mean = sums.mean(a);
        for b in 0..2 {
            let mc_cov = sums.cov(a, b) + if a == b { latent(a) } else { 0.0 };
            assert!(
                (p.cov[(a, b)] - mc_cov).abs() < 0.01 * p.cov[(a, a)].max(p.cov[(b, b)]),
                "cov[{a}][{b}]: moment matching {} vs Monte Carlo {mc_cov}",
                p.cov[(a, b)]
            );
            let mc_xcov = sums.input_cov(a, b);
            assert!(
                (p.input_cov[(a, b)] - mc_xcov).abs() < 0.01 * p.input_cov.amax(),
                "cov[x{a}, f{b}]: moment matching {} vs Monte Carlo {mc_xcov}",
                p.input_cov[(a, b)]
            );
        }
        let sd = p.cov[(a, a)].sqrt() / s.sqrt();
        assert!(
            (p.mean[a] - mc_mean).abs() < 4.0 * sd,
            "mean {a}: moment matching {} vs Monte Carlo {mc_mean} (sd {sd})",
            p.mean[a]
        );
    }
}

/// A point input (Σ = 0) gives the GPs' own predictions: mean, latent variance, no covariance
/// between independent GPs, no input–output covariance.
#[test]
fn a_point_input_gives_the_gps_own_prediction() {
    let (g1, g2) = two_gps();
    let x = [0.4, 0.7];
    let p = predict_moments(&[&g1, &g2], &x, &DMatrix::zeros(2, 2)).unwrap();
    let mut ws = GpWorkspace::new(g1.len(), 2);
    for (a, gp) in [&g1, &g2].iter().enumerate() {
        let (m, v) = gp.predict(&x, &mut ws);
        assert!((p.mean[a] - m).abs() < 1e-10, "{} vs {m}", p.mean[a]);
        assert!((p.cov[(a, a)] - v).abs() < 1e-9, "{} vs {v}", p.cov[(a, a)]);
    }
    assert!(p.cov[(0, 1)].abs() < 1e-10);
    assert!(p.input_cov.amax() == 0.0);
}

#[test]
fn bad_inputs_are_named() {
    let (g1, _) = two_gps();
    let e = predict_moments(&[&g1], &[0.0], &DMatrix::zeros(2, 2)).unwrap_err();
    assert!(matches!(e, MomentError::Input(_)), "{e}");
    let e = predict_moments(&[&g1], &[f64::NAN, 0.0], &DMatrix::zeros(2, 2)).unwrap_err();
    assert!(e.to_string().contains("non-finite"), "{e}");
    let not_psd = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
    let e = predict_moments(&[&g1], &[0.0, 0.0], &not_psd).unwrap_err();
    assert!(e.to_string().contains("semi-definite"), "{e}");
    assert!(matches!(
        predict_moments(&[], &[0.0, 0.0], &DMatrix::zeros(2, 2)),
        Err(MomentError::Inputs(_))
    ));
}

/// A saturating cost with correlated weights and a correlated Gaussian state to take its
/// expectation under (the cost tests' example).
fn cost_example() -> (SaturatingCost, [f64; 2], DMatrix<f64>) {
    let cost = SaturatingCost {
        target: DVector::from_column_slice(&[0.5, -0.2]),
        weight: DMatrix::from_row_slice(2, 2, &[4.0, 0.5, 0.5, 2.0]),
    };
    let sigma = DMatrix::from_row_slice(2, 2, &[0.2, -0.05, -0.05, 0.1]);
    (cost, [0.1, 0.3], sigma)
}

/// The expected saturating cost against Monte Carlo (and, at Σ = 0, the cost itself).
#[test]
fn the_expected_saturating_cost_matches_monte_carlo() {
    let (cost, mu, sigma) = cost_example();
    let got = expected_saturating_cost(&cost, &mu, &sigma).unwrap();
    let l = sigma.clone().cholesky().unwrap().l();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (samples, mut sum, mut sum2) = (400_000, 0.0, 0.0);
    for _ in 0..samples {
        let x = gaussian_sample(&mut rng, &mu, &l);
        let c = cost.at(&x);
        sum += c;
        sum2 += c * c;
    }
    let s = samples as f64;
    let (mean, sd) = (sum / s, ((sum2 / s - (sum / s).powi(2)) / s).sqrt());
    assert!(
        (got - mean).abs() < 4.0 * sd,
        "{got} vs Monte Carlo {mean} (sd {sd})"
    );
    let at_mean = expected_saturating_cost(&cost, &mu, &DMatrix::zeros(2, 2)).unwrap();
    assert!((at_mean - cost.at(&mu)).abs() < 1e-15);
    assert!(expected_saturating_cost(&cost, &[0.0], &sigma).is_err());
}

/// The squashed action's moments against Monte Carlo.
#[test]
fn the_squashed_actions_moments_match_monte_carlo() {
    let (centre, half) = ([0.5, -1.0], [2.0, 3.0]);
    let m = [0.4, -1.1];
    let s = DMatrix::from_row_slice(2, 2, &[0.5, 0.2, 0.2, 0.3]);
    let p = squash_moments(&centre, &half, &m, &s).unwrap();
    let l = s.clone().cholesky().unwrap().l();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let samples = 400_000;
    let mut sums = Sums::default();
    for _ in 0..samples {
        let u = gaussian_sample(&mut rng, &m, &l);
        let a = [
            centre[0] + half[0] * u[0].sin(),
            centre[1] + half[1] * u[1].sin(),
        ];
        sums.add([u[0] - m[0], u[1] - m[1]], a);
    }
    let n = samples as f64;
    for i in 0..2 {
        let sd = (p.cov[(i, i)] / n).sqrt();
        assert!((p.mean[i] - sums.mean(i)).abs() < 4.0 * sd, "mean {i}");
        for j in 0..2 {
            let c = sums.cov(i, j);
            assert!(
                (p.cov[(i, j)] - c).abs() < 0.01 * p.cov.amax(),
                "cov {i}{j}: {} vs {c}",
                p.cov[(i, j)]
            );
            let x = sums.input_cov(i, j);
            assert!(
                (p.input_cov[(i, j)] - x).abs() < 0.01 * p.input_cov.amax(),
                "cov[u{i}, a{j}]: {} vs {x}",
                p.input_cov[(i, j)]
            );
        }
    }
}

/// An output and its derivatives flattened: `[mean; vec(cov); vec(input_cov)]`, and the
/// matching rows of the `μ` and `Σ` Jacobians.
fn stacked(p: &MomentPrediction) -> DVector<f64> {
    let mut v: Vec<f64> = p.mean.iter().copied().collect();
    v.extend(p.cov.iter());
    v.extend(p.input_cov.iter());
    DVector::from_vec(v)
}

fn stacked_jacobians(g: &MomentDerivatives) -> (DMatrix<f64>, DMatrix<f64>) {
    let rows = |a: &DMatrix<f64>, b: &DMatrix<f64>, c: &DMatrix<f64>| {
        let mut m = DMatrix::zeros(a.nrows() + b.nrows() + c.nrows(), a.ncols());
        m.rows_mut(0, a.nrows()).copy_from(a);
        m.rows_mut(a.nrows(), b.nrows()).copy_from(b);
        m.rows_mut(a.nrows() + b.nrows(), c.nrows()).copy_from(c);
        m
    };
    (
        rows(&g.mean_mu, &g.cov_mu, &g.input_cov_mu),
        rows(&g.mean_sigma, &g.cov_sigma, &g.input_cov_sigma),
    )
}

/// Step of the central differences. Their truncation error is `h²|f'''|/6 ≈ 1e-10` and their
/// rounding error `ε|f|/h ≈ 2e-11` for functions of order one, so an agreement within
/// [`FD_TOL`] (relative to `max(1, |J|)`) leaves a wide margin, while a wrong term of any
/// formula is off by orders of magnitude more.
const FD_STEP: f64 = 1e-5;
const FD_TOL: f64 = 1e-6;

/// A flat output of a Gaussian input's mean and covariance.
type GaussianMap<'a> = dyn Fn(&[f64], &DMatrix<f64>) -> DVector<f64> + 'a;

/// Checks `j_mu` and `j_sigma` (symmetric convention of `MomentDerivatives`) against central
/// differences of `f` at `(mu, sigma)`: `μ_k ± h`, and `Σ_kl = Σ_lk ± h` moved together (which
/// changes `f` by `h (J_kl + J_lk)` for `k ≠ l`, `h J_kk` on the diagonal).
fn check_against_differences(
    what: &str,
    f: &GaussianMap,
    mu: &[f64],
    sigma: &DMatrix<f64>,
    j_mu: &DMatrix<f64>,
    j_sigma: &DMatrix<f64>,
) {
    let d = mu.len();
    let h = FD_STEP;
    let close = |fd: &DVector<f64>, an: &DVector<f64>, name: String| {
        assert_eq!(fd.len(), an.len(), "{what} {name}: sizes");
        for r in 0..fd.len() {
            assert!(
                (fd[r] - an[r]).abs() <= FD_TOL * an[r].abs().max(1.0),
                "{what} {name}, output {r}: closed form {} vs differences {}",
                an[r],
                fd[r]
            );
        }
    };
    for k in 0..d {
        let (mut up, mut down) = (mu.to_vec(), mu.to_vec());
        up[k] += h;
        down[k] -= h;
        let fd = (f(&up, sigma) - f(&down, sigma)) / (2.0 * h);
        close(&fd, &j_mu.column(k).into_owned(), format!("d/dμ{k}"));
    }
    for k in 0..d {
        for l in k..d {
            let (mut up, mut down) = (sigma.clone(), sigma.clone());
            up[(k, l)] += h;
            down[(k, l)] -= h;
            if k != l {
                up[(l, k)] += h;
                down[(l, k)] -= h;
            }
            let fd = (f(mu, &up) - f(mu, &down)) / (2.0 * h);
            let mut an = j_sigma.column(k + l * d).into_owned();
            if k != l {
                an += j_sigma.column(l + k * d);
                assert_eq!(
                    j_sigma.column(k + l * d),
                    j_sigma.column(l + k * d),
                    "{what}: the Σ derivative is symmetrised"
                );
            }
            close(&fd, &an, format!("d/dΣ{k}{l}"));
        }
    }
}

/// The closed-form derivatives of the moment matching (mean, covariance with the latent
/// variance, input–output covariance) against central differences, and its values against
/// the plain prediction.
#[test]
fn moment_matching_derivatives_match_finite_differences() {
    let (g1, g2) = two_gps();
    let gps = [&g1, &g2];
    let mu = [0.2, -0.3];
    let sigma = DMatrix::from_row_slice(2, 2, &[0.09, 0.03, 0.03, 0.16]);
    let (p, g) = predict_moments_with_derivatives(&gps, &mu, &sigma).unwrap();
    let plain = predict_moments(&gps, &mu, &sigma).unwrap();
    assert!((stacked(&p) - stacked(&plain)).amax() < 1e-12);
    let (j_mu, j_sigma) = stacked_jacobians(&g);
    let f = |m: &[f64], s: &DMatrix<f64>| stacked(&predict_moments(&gps, m, s).unwrap());
    check_against_differences("moment matching", &f, &mu, &sigma, &j_mu, &j_sigma);
    assert!(matches!(
        predict_moments_with_derivatives(&gps, &[0.0], &sigma),
        Err(MomentError::Input(_))
    ));
    // Three inputs, all correlated (the joint of a state and an action).
    let (g1, g2) = pendulum_gps();
    let gps = [&g1, &g2];
    let mu = [0.3, -0.2, 0.4];
    let sigma = DMatrix::from_row_slice(
        3,
        3,
        &[0.05, 0.01, -0.02, 0.01, 0.04, 0.015, -0.02, 0.015, 0.1],
    );
    let (_, g) = predict_moments_with_derivatives(&gps, &mu, &sigma).unwrap();
    let (j_mu, j_sigma) = stacked_jacobians(&g);
    let f = |m: &[f64], s: &DMatrix<f64>| stacked(&predict_moments(&gps, m, s).unwrap());
    check_against_differences("moment matching in 3-D", &f, &mu, &sigma, &j_mu, &j_sigma);
}

/// The squashing's derivatives (mean, covariance, `Cov[u, a]`) against central differences,
/// at a correlated input of two actions; and its named errors.
#[test]
fn squash_derivatives_match_finite_differences() {
    let (centre, half) = ([0.5, -1.0], [2.0, 3.0]);
    let m = [0.4, -1.1];
    let s = DMatrix::from_row_slice(2, 2, &[0.5, 0.2, 0.2, 0.3]);
    let (p, g) = squash_moments_with_derivatives(&centre, &half, &m, &s).unwrap();
    assert_eq!(p, squash_moments(&centre, &half, &m, &s).unwrap());
    let (j_mu, j_sigma) = stacked_jacobians(&g);
    let f = |m: &[f64], s: &DMatrix<f64>| stacked(&squash_moments(&centre, &half, m, s).unwrap());
    check_against_differences("squash", &f, &m, &s, &j_mu, &j_sigma);
    assert!(matches!(
        squash_moments(&centre, &half[..1], &m, &s),
        Err(MomentError::Parameters(_))
    ));
    assert!(matches!(
        squash_moments(&centre, &half, &[0.0, f64::INFINITY], &s),
        Err(MomentError::Input(_))
    ));
}

/// The expected saturating cost's derivatives against central differences.
#[test]
fn expected_cost_derivatives_match_finite_differences() {
    let (cost, mu, sigma) = cost_example();
    let c = expected_saturating_cost_with_derivatives(&cost, &mu, &sigma).unwrap();
    let j_mu = DMatrix::from_row_slice(1, 2, c.d_mean.as_slice());
    let j_sigma = DMatrix::from_row_slice(1, 4, c.d_cov.as_slice());
    let f = |m: &[f64], s: &DMatrix<f64>| {
        DVector::from_element(1, expected_saturating_cost(&cost, m, s).unwrap())
    };
    check_against_differences("expected cost", &f, &mu, &sigma, &j_mu, &j_sigma);
    assert!(matches!(
        expected_saturating_cost_with_derivatives(&cost, &[0.0, f64::NAN], &sigma),
        Err(MomentError::Input(_))
    ));
}

/// An RBF policy of five centres on two states and two actions.
fn rbf_policy() -> RbfPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut r = |n: usize, lo: f64, hi: f64| -> Vec<f64> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    RbfPolicy {
        centres: DMatrix::from_row_slice(5, 2, &r(10, -1.0, 1.0)),
        targets: DMatrix::from_row_slice(5, 2, &r(10, -1.0, 1.0)),
        log_lengthscales: DVector::from_column_slice(&[0.7f64.ln(), 0.9f64.ln()]),
        noise_std: 0.1,
    }
}

fn linear_policy() -> LinearPolicy {
    LinearPolicy {
        weight: DMatrix::from_row_slice(2, 2, &[0.8, -0.4, 0.3, 1.1]),
        bias: DVector::from_column_slice(&[0.2, -0.5]),
    }
}

/// The RBF policy's (unsquashed) output moments against Monte Carlo of the deterministic
/// network: no latent variance.
#[test]
fn rbf_policy_moments_match_monte_carlo() {
    let policy = rbf_policy();
    let mu = [0.2, -0.3];
    let sigma = DMatrix::from_row_slice(2, 2, &[0.09, 0.03, 0.03, 0.16]);
    let (p, _) = policy.raw_moments(&mu, &sigma).unwrap();
    let l = sigma.clone().cholesky().unwrap().l();
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let samples = 200_000;
    let mut sums = Sums::default();
    for _ in 0..samples {
        let x = gaussian_sample(&mut rng, &mu, &l);
        let u = policy.raw_action(&x).unwrap();
        sums.add([x[0] - mu[0], x[1] - mu[1]], [u[0], u[1]]);
    }
    let n = samples as f64;
    for a in 0..2 {
        let sd = (p.cov[(a, a)] / n).sqrt();
        assert!(
            (p.mean[a] - sums.mean(a)).abs() < 4.0 * sd,
            "mean {a}: {} vs {}",
            p.mean[a],
            sums.mean(a)
        );
        for b in 0..2 {
            let c = sums.cov(a, b);
            assert!(
                (p.cov[(a, b)] - c).abs() < 0.02 * p.cov.amax(),
                "cov {a}{b}: {} vs {c}",
                p.cov[(a, b)]
            );
            let x = sums.input_cov(a, b);
            assert!(
                (p.input_cov[(a, b)] - x).abs() < 0.02 * p.input_cov.amax(),
                "cov[x{a}, u{b}]: {} vs {x}",
                p.input_cov[(a, b)]
            );
        }
    }
}

/// The squashed policy's derivatives with respect to the state's moments and the parameters
/// against central differences (`θ_p ± h`, tolerance as for the state's).
fn check_policy_derivatives(what: &str, policy: &mut dyn Policy) {
    let bounds = ActionBox {
        centre: vec![0.1, -0.2],
        half: vec![1.5, 2.0],
    };
    let mu = [0.2, -0.3];
    let sigma = DMatrix::from_row_slice(2, 2, &[0.09, 0.03, 0.03, 0.16]);
    let (_, g): (MomentPrediction, PolicyDerivatives) =
        squashed_policy_moments(policy, &bounds, &mu, &sigma).unwrap();
    let (j_mu, j_sigma) = stacked_jacobians(&g.state);
    {
        let p: &dyn Policy = policy;
        let f = |m: &[f64], s: &DMatrix<f64>| {
            stacked(&squashed_policy_moments(p, &bounds, m, s).unwrap().0)
        };
        check_against_differences(what, &f, &mu, &sigma, &j_mu, &j_sigma);
    }
    let theta = policy.params();
    let j_theta = stacked_jacobians(&MomentDerivatives {
        mean_mu: g.mean_theta.clone(),
        mean_sigma: g.mean_theta.clone(),
        cov_mu: g.cov_theta.clone(),
        cov_sigma: g.cov_theta.clone(),
        input_cov_mu: g.input_cov_theta.clone(),
        input_cov_sigma: g.input_cov_theta.clone(),
    })
    .0;
    for k in 0..theta.len() {
        let mut at = |dt: f64| {
            let mut t = theta.clone();
            t[k] += dt;
            policy.set_params(&t).unwrap();
            stacked(
                &squashed_policy_moments(policy, &bounds, &mu, &sigma)
                    .unwrap()
                    .0,
            )
        };
        let fd = (at(FD_STEP) - at(-FD_STEP)) / (2.0 * FD_STEP);
        for r in 0..fd.len() {
            let an = j_theta[(r, k)];
            assert!(
                (fd[r] - an).abs() <= FD_TOL * an.abs().max(1.0),
                "{what} d/dθ{k}, output {r}: closed form {an} vs differences {}",
                fd[r]
            );
        }
    }
    policy.set_params(&theta).unwrap();
}

#[test]
fn linear_policy_derivatives_match_finite_differences() {
    check_policy_derivatives("linear policy", &mut linear_policy());
}

#[test]
fn rbf_policy_derivatives_match_finite_differences() {
    check_policy_derivatives("RBF policy", &mut rbf_policy());
}

/// Policies name bad parameters and states instead of panicking.
#[test]
fn policies_name_bad_inputs() {
    let mut rbf = rbf_policy();
    assert!(matches!(
        rbf.set_params(&[0.0; 3]),
        Err(MomentError::Parameters(_))
    ));
    let mut theta = rbf.params();
    theta[0] = f64::NAN;
    assert!(matches!(
        rbf.set_params(&theta),
        Err(MomentError::Parameters(_))
    ));
    assert!(matches!(rbf.raw_action(&[0.0]), Err(MomentError::Input(_))));
    let lin = linear_policy();
    let not_psd = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
    assert!(matches!(
        lin.raw_moments(&[0.0, 0.0], &not_psd),
        Err(MomentError::Input(_))
    ));
    let mut bad = lin.clone();
    bad.bias = DVector::zeros(3);
    assert!(matches!(
        bad.raw_action(&[0.0, 0.0]),
        Err(MomentError::Parameters(_))
    ));
    let bad_box = ActionBox {
        centre: vec![0.0],
        half: vec![1.0],
    };
    assert!(matches!(
        squashed_policy_moments(&lin, &bad_box, &[0.0, 0.0], &DMatrix::zeros(2, 2)),
        Err(MomentError::Parameters(_))
    ));
    assert!(matches!(
        pvi::pilco::policy_action(&lin, &bad_box, &[0.0, 0.0]),
        Err(MomentError::Parameters(_))
    ));
}

/// The toy plant of the rollout tests: a damped pendulum-like system, state `[θ, ω]`, one
/// torque, `Δθ = dt ω`, `Δω = dt (u − 2 sin θ − 0.2 ω)`, `dt = 0.1`.
fn pendulum_step(x: &[f64], u: f64) -> [f64; 2] {
    let dt = 0.1;
    [dt * x[1], dt * (u - 2.0 * x[0].sin() - 0.2 * x[1])]
}

/// Two GPs (one per state change) trained on 60 random transitions of [`pendulum_step`]. The
/// noise of 0.01 keeps `K + σn² I` well conditioned: at 0.002 the latent variance's
/// `tr((K + σn² I)⁻¹ Q)` cancels to a rounding error of about `1e-12` in `J`, which central
/// differences divide by their step into `1e-7`, above their tolerance.
fn pendulum_gps() -> (Gp, Gp) {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let n = 60;
    let inputs: Vec<f64> = (0..n)
        .flat_map(|_| {
            [
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(-2.0..2.0),
            ]
        })
        .collect();
    let deltas: Vec<[f64; 2]> = inputs.chunks(3).map(|x| pendulum_step(x, x[2])).collect();
    let h = |l: [f64; 3], sf: f64| GpHyperparameters {
        lengthscales: l.to_vec(),
        signal_std: sf,
        noise_std: 0.01,
    };
    let y0: Vec<f64> = deltas.iter().map(|d| d[0]).collect();
    let y1: Vec<f64> = deltas.iter().map(|d| d[1]).collect();
    (
        Gp::new(&inputs, 3, &y0, h([10.0, 3.0, 10.0], 0.3)).unwrap(),
        Gp::new(&inputs, 3, &y1, h([1.5, 3.0, 3.0], 0.4)).unwrap(),
    )
}

fn pendulum_problem<'a>(gps: &'a (Gp, Gp), horizon: usize) -> PilcoProblem<'a> {
    PilcoProblem {
        dynamics: vec![&gps.0, &gps.1],
        cost: SaturatingCost {
            target: DVector::from_column_slice(&[0.0, 0.0]),
            weight: DMatrix::from_diagonal(&DVector::from_column_slice(&[4.0, 1.0])),
        },
        start_mean: DVector::from_column_slice(&[0.6, -0.2]),
        start_cov: DMatrix::from_row_slice(2, 2, &[0.02, 0.005, 0.005, 0.03]),
        horizon,
        action_box: ActionBox {
            centre: vec![0.0],
            half: vec![1.5],
        },
    }
}

fn pendulum_linear_policy() -> LinearPolicy {
    LinearPolicy {
        weight: DMatrix::from_row_slice(1, 2, &[-0.8, -0.5]),
        bias: DVector::from_column_slice(&[0.1]),
    }
}

fn pendulum_rbf_policy() -> RbfPolicy {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let mut r = |n: usize, lo: f64, hi: f64| -> Vec<f64> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    RbfPolicy {
        centres: DMatrix::from_row_slice(4, 2, &r(8, -1.0, 1.0)),
        targets: DMatrix::from_row_slice(4, 1, &r(4, -0.5, 0.5)),
        log_lengthscales: DVector::from_column_slice(&[0.0, 0.0]),
        noise_std: 0.1,
    }
}

/// The rollout's state moments against Monte Carlo of the same model for three steps: each
/// sample draws `x_0 ~ N(μ_0, Σ_0)`, applies the squashed policy at its own state, and moves by
/// a draw of each GP's posterior at `[x; a]` (its mean plus its latent standard deviation
/// times a fresh standard normal; the GPs independently, and afresh at every step, as the
/// moment matching assumes). Compared: `E[x_t]` and `Cov[x_t]`, `t = 1, 2, 3`. The moment
/// matching is exact for one GP step from a Gaussian input; what remains is its Gaussian
/// approximation of `[x; a]` and of `x_t`, small at this spread, so the mean must agree within
/// four standard errors plus 0.5% of its standard deviation and the covariance within 1.5% of
/// its largest entry (about three standard errors, `√(2/n) ≈ 0.45%`). Measured: mean errors of
/// about two standard errors, covariance errors below 0.5%.
#[test]
fn rollout_state_moments_match_monte_carlo() {
    let gps = pendulum_gps();
    let problem = pendulum_problem(&gps, 3);
    let policy = pendulum_linear_policy();
    let predicted = problem.rollout(&policy).unwrap();
    assert_eq!(predicted.states.len(), 4);
    let l0 = problem.start_cov.clone().cholesky().unwrap().l();
    let mu0 = [problem.start_mean[0], problem.start_mean[1]];
    let identity = DMatrix::<f64>::identity(2, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(51);
    let mut ws = GpWorkspace::new(gps.0.len(), 3);
    let samples = 100_000;
    let mut sums: Vec<Sums> = (0..3).map(|_| Sums::default()).collect();
    for _ in 0..samples {
        let mut x = gaussian_sample(&mut rng, &mu0, &l0);
        for sum in sums.iter_mut() {
            let a = pvi::pilco::policy_action(&policy, &problem.action_box, &x).unwrap();
            let input = [x[0], x[1], a[0]];
            let z = gaussian_sample(&mut rng, &[0.0, 0.0], &identity);
            let (m0, v0) = gps.0.predict(&input, &mut ws);
            let (m1, v1) = gps.1.predict(&input, &mut ws);
            x = [x[0] + m0 + v0.sqrt() * z[0], x[1] + m1 + v1.sqrt() * z[1]];
            sum.add([0.0, 0.0], x);
        }
    }
    let n = samples as f64;
    for (t, sum) in sums.iter().enumerate() {
        let s = &predicted.states[t + 1];
        for a in 0..2 {
            let sd = s.cov[(a, a)].sqrt();
            assert!(
                (s.mean[a] - sum.mean(a)).abs() < 4.0 * sd / n.sqrt() + 0.005 * sd,
                "step {}, mean {a}: moment matching {} vs Monte Carlo {}",
                t + 1,
                s.mean[a],
                sum.mean(a)
            );
            for b in 0..2 {
                let c = sum.cov(a, b);
                assert!(
                    (s.cov[(a, b)] - c).abs() < 0.015 * s.cov.amax(),
                    "step {}, cov {a}{b}: moment matching {} vs Monte Carlo {c}",
                    t + 1,
                    s.cov[(a, b)]
                );
            }
        }
    }
}

/// `dJ/dθ` of the rollout against central differences of `J`, for both policies over six
/// steps (`J` is a sum of six costs below one, so the tolerance of the single functions holds).
#[test]
fn rollout_gradient_matches_finite_differences() {
    let gps = pendulum_gps();
    let problem = pendulum_problem(&gps, 6);
    let mut linear = pendulum_linear_policy();
    let mut rbf = pendulum_rbf_policy();
    for (what, policy) in [
        ("linear", &mut linear as &mut dyn Policy),
        ("RBF", &mut rbf as &mut dyn Policy),
    ] {
        let r = problem.rollout_with_gradient(policy).unwrap();
        let plain = problem.rollout(policy).unwrap();
        assert!(
            (r.total - plain.total).abs() < 1e-10,
            "{what}: {} vs {}",
            r.total,
            plain.total
        );
        assert!((r.total - r.costs.iter().sum::<f64>()).abs() < 1e-12);
        let theta = policy.params();
        assert_eq!(r.gradient.len(), theta.len());
        for k in 0..theta.len() {
            let mut at = |dt: f64| {
                let mut t = theta.clone();
                t[k] += dt;
                policy.set_params(&t).unwrap();
                problem.rollout(policy).unwrap().total
            };
            let fd = (at(FD_STEP) - at(-FD_STEP)) / (2.0 * FD_STEP);
            let an = r.gradient[k];
            assert!(
                (fd - an).abs() <= FD_TOL * an.abs().max(1.0),
                "{what} dJ/dθ{k}: chain rule {an} vs differences {fd}"
            );
        }
        policy.set_params(&theta).unwrap();
    }
}

/// A rollout names a set-up that disagrees with itself.
#[test]
fn rollouts_name_bad_set_ups() {
    let gps = pendulum_gps();
    let mut problem = pendulum_problem(&gps, 3);
    let wrong_policy = LinearPolicy::zeros(3, 1);
    assert!(matches!(
        problem.rollout(&wrong_policy),
        Err(MomentError::Rollout(_))
    ));
    problem.dynamics.pop();
    assert!(matches!(
        problem.rollout(&pendulum_linear_policy()),
        Err(MomentError::Rollout(_))
    ));
}

/// The true plant of the policy-search test: a double integrator, state `[p, v]`, force `u`,
/// `v' = v + dt u`, `p' = p + dt v'`, `dt = 0.2`; returns the change `[p' − p, v' − v]`.
fn integrator_change(x: &[f64], u: f64) -> [f64; 2] {
    let dt = 0.2;
    let v = x[1] + dt * u;
    [dt * v, dt * u]
}

/// GPs fitted (the project's multi-start fit) to 80 random transitions of the double
/// integrator observed with noise of standard deviation 0.005.
fn integrator_gps() -> (Gp, Gp) {
    let mut rng = ChaCha8Rng::seed_from_u64(61);
    let n = 80;
    let inputs: Vec<f64> = (0..n)
        .flat_map(|_| {
            [
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.2..1.2),
            ]
        })
        .collect();
    let identity = DMatrix::<f64>::identity(2, 2);
    let mut ys = [Vec::new(), Vec::new()];
    for x in inputs.chunks(3) {
        let d = integrator_change(x, x[2]);
        let z = gaussian_sample(&mut rng, &[0.0, 0.0], &identity);
        ys[0].push(d[0] + 0.005 * z[0]);
        ys[1].push(d[1] + 0.005 * z[1]);
    }
    let fit = |y: &[f64]| {
        pvi::gp::fit(&inputs, 3, y, &pvi::gp::FitOptions::for_data(&inputs, 3, y)).unwrap()
    };
    (fit(&ys[0]), fit(&ys[1]))
}

/// The cost of the policy on the true plant: the mean over 20 start states drawn from the
/// problem's start distribution of `Σ_{t=1..H} c(x_t)`, with the squashed policy's action.
fn closed_loop_cost(problem: &PilcoProblem<'_>, policy: &dyn Policy) -> f64 {
    let l = problem.start_cov.clone().cholesky().unwrap().l();
    let mu0 = [problem.start_mean[0], problem.start_mean[1]];
    let mut rng = ChaCha8Rng::seed_from_u64(71);
    let runs = 20;
    let mut total = 0.0;
    for _ in 0..runs {
        let mut x = gaussian_sample(&mut rng, &mu0, &l);
        for _ in 0..problem.horizon {
            let a = pvi::pilco::policy_action(policy, &problem.action_box, &x).unwrap();
            let d = integrator_change(&x, a[0]);
            x = [x[0] + d[0], x[1] + d[1]];
            total += problem.cost.at(&x);
        }
    }
    total / runs as f64
}

/// Policy search on the double integrator: from the zero policy (which leaves the system at
/// its start, a unit away from the target), L-BFGS on `J(θ)` of the fitted GPs must find a
/// linear policy whose predicted `J` is below half the initial one, and whose cost on the true
/// plant (not the GPs) is below half the zero policy's too.
#[test]
fn policy_search_lowers_the_predicted_and_the_true_cost() {
    let gps = integrator_gps();
    let problem = PilcoProblem {
        dynamics: vec![&gps.0, &gps.1],
        cost: SaturatingCost {
            target: DVector::from_column_slice(&[0.0, 0.0]),
            weight: DMatrix::from_diagonal(&DVector::from_column_slice(&[4.0, 0.5])),
        },
        start_mean: DVector::from_column_slice(&[1.0, 0.0]),
        start_cov: DMatrix::from_diagonal(&DVector::from_column_slice(&[0.01, 0.01])),
        horizon: 25,
        action_box: ActionBox {
            centre: vec![0.0],
            half: vec![1.0],
        },
    };
    let mut policy = LinearPolicy::zeros(2, 1);
    let initial_true = closed_loop_cost(&problem, &policy);
    let options = BfgsOptions {
        max_iterations: 60,
        ..BfgsOptions::default()
    };
    let r = pvi::pilco::optimise_policy(&problem, &mut policy, &[-5.0; 3], &[5.0; 3], &options)
        .unwrap();
    let final_true = closed_loop_cost(&problem, &policy);
    eprintln!(
        "predicted J {} -> {}, true cost {initial_true} -> {final_true}, {:?}",
        r.initial_cost, r.final_cost, r.report
    );
    assert!(
        r.final_cost < 0.5 * r.initial_cost,
        "predicted J {} -> {}",
        r.initial_cost,
        r.final_cost
    );
    assert!(
        final_true < 0.5 * initial_true,
        "true cost {initial_true} -> {final_true}"
    );
}
