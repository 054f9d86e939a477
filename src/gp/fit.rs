//! Hyperparameter fitting: maximise the log marginal likelihood in log space, from several
//! starts, inside bounds, with a noise floor.

use super::bfgs::{self, BfgsOptions, Objective};
use super::error::GpError;
use super::kernel::GpHyperparameters;
use super::likelihood::LmlEvaluator;
use super::likelihood::LmlWorkspace;
use super::regression::Gp;
use crate::optim::StopReason;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// Absolute box bounds on the hyperparameters (lengthscales and standard deviations).
#[derive(Debug, Clone, PartialEq)]
pub struct HyperBounds {
    /// `[lo, hi]` per input dimension for `ℓ_d`.
    pub lengthscales: Vec<[f64; 2]>,
    /// `[lo, hi]` for `σf`.
    pub signal_std: [f64; 2],
    /// `[lo, hi]` for `σn`; `lo` is the noise floor.
    pub noise_std: [f64; 2],
}

/// Bounds relative to the data's spread, turned into [`HyperBounds`] for each data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelativeBounds {
    /// `ℓ_d` within these multiples of the standard deviation of input column `d`.
    pub lengthscale: [f64; 2],
    /// `σf` within these multiples of the standard deviation of the targets.
    pub signal_std: [f64; 2],
    /// `σn` within these multiples of the standard deviation of the targets.
    pub noise_std: [f64; 2],
    /// Absolute lower bound on `σn` (the noise floor), whatever the data.
    pub noise_floor: f64,
}

impl Default for RelativeBounds {
    fn default() -> Self {
        Self {
            lengthscale: [0.05, 1e4],
            signal_std: [1e-3, 1e3],
            noise_std: [1e-4, 1.0],
            noise_floor: 1e-8,
        }
    }
}

impl RelativeBounds {
    /// Absolute bounds for inputs (row-major, `dim` columns) and targets.
    pub fn resolve(&self, inputs: &[f64], dim: usize, targets: &[f64]) -> HyperBounds {
        let y_scale = spread(targets.iter().copied());
        HyperBounds {
            lengthscales: (0..dim)
                .map(|d| {
                    let s = spread(inputs.iter().skip(d).step_by(dim).copied());
                    [self.lengthscale[0] * s, self.lengthscale[1] * s]
                })
                .collect(),
            signal_std: [self.signal_std[0] * y_scale, self.signal_std[1] * y_scale],
            noise_std: [
                (self.noise_std[0] * y_scale).max(self.noise_floor),
                (self.noise_std[1] * y_scale).max(self.noise_floor * 10.0),
            ],
        }
    }
}

/// How to fit: bounds, number of starts, optimiser limits and the seed of the random starts.
#[derive(Debug, Clone, PartialEq)]
pub struct FitOptions {
    /// Box bounds on the hyperparameters.
    pub bounds: HyperBounds,
    /// Random starts in addition to the data-driven initial guess.
    pub restarts: usize,
    /// Iteration cap of each L-BFGS run.
    pub max_iterations: usize,
    /// Seed of the random starts.
    pub seed: u64,
}

impl FitOptions {
    /// Default options with bounds resolved from the data by [`RelativeBounds::default`].
    pub fn for_data(inputs: &[f64], dim: usize, targets: &[f64]) -> Self {
        Self {
            bounds: RelativeBounds::default().resolve(inputs, dim, targets),
            restarts: 4,
            max_iterations: 200,
            seed: 0,
        }
    }
}

/// Fits the hyperparameters of a GP on `inputs` (row-major, `dim` columns) and `targets`,
/// and returns the GP conditioned at the best optimum found.
pub fn fit(
    inputs: &[f64],
    dim: usize,
    targets: &[f64],
    options: &FitOptions,
) -> Result<Gp, GpError> {
    let starts = starts(inputs, dim, targets, options)?;
    Ok(fit_from(inputs, dim, targets, options, &starts)?.gp)
}

/// How one start of a fit ended.
#[derive(Debug, Clone, PartialEq)]
pub struct StartOutcome {
    /// Log parameters where the optimiser stopped (`(log ℓ, log σf, log σn)`).
    pub log_params: Vec<f64>,
    /// The log marginal likelihood there (`−∞` when the start was not feasible).
    pub log_marginal_likelihood: f64,
    /// Likelihood evaluations (one Cholesky factorisation each), line-search trials included.
    pub evaluations: usize,
    /// Likelihood gradients (each from the factor of an evaluation at the same point).
    pub gradients: usize,
    /// Optimiser iterations.
    pub iterations: usize,
    /// Why the optimiser stopped.
    pub stop: StopReason,
}

/// A fitted GP and how every start of its fit went.
#[derive(Debug, Clone)]
pub struct FitReport {
    /// The GP conditioned at the best optimum.
    pub gp: Gp,
    /// One outcome per start, in the order of the starts.
    pub starts: Vec<StartOutcome>,
    /// Index of the start whose optimum `gp` uses.
    pub best: usize,
}

/// The log-space starts [`fit`] uses: the data-driven initial guess, then `options.restarts`
/// points drawn uniformly in the log bounds from `options.seed`.
pub fn starts(
    inputs: &[f64],
    dim: usize,
    targets: &[f64],
    options: &FitOptions,
) -> Result<Vec<Vec<f64>>, GpError> {
    let (lo, hi) = log_bounds(&options.bounds, dim)?;
    let mut starts = vec![initial_guess(inputs, dim, targets)];
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    for _ in 0..options.restarts {
        starts.push(
            lo.iter()
                .zip(&hi)
                .map(|(l, h)| rng.random_range(*l..=*h))
                .collect(),
        );
    }
    Ok(starts)
}

/// Fits from the given log-space starts (`options.restarts` and `options.seed` are not used)
/// and reports every start.
pub fn fit_from(
    inputs: &[f64],
    dim: usize,
    targets: &[f64],
    options: &FitOptions,
    starts: &[Vec<f64>],
) -> Result<FitReport, GpError> {
    let evaluator = LmlEvaluator::new(inputs, dim, targets)?;
    let (lo, hi) = log_bounds(&options.bounds, dim)?;
    if let Some(s) = starts.iter().find(|s| s.len() != dim + 2) {
        return Err(GpError::Dimension(format!(
            "a start of {} log parameters for {dim} inputs",
            s.len()
        )));
    }
    let bfgs_options = BfgsOptions {
        max_iterations: options.max_iterations,
        ..BfgsOptions::default()
    };
    let run = |start: &Vec<f64>| {
        let mut u = to_optimiser(start, dim);
        let mut objective = NegativeLml {
            evaluator: &evaluator,
            ws: evaluator.workspace(),
            theta: vec![0.0; dim + 2],
            dim,
        };
        let (u_lo, u_hi) = (to_optimiser(&lo, dim), to_optimiser(&hi, dim));
        let report = bfgs::minimize(&mut u, &u_lo, &u_hi, &bfgs_options, &mut objective);
        let x: Vec<f64> = u
            .iter()
            .enumerate()
            .map(|(i, v)| if i >= dim { v / VAR_SCALE } else { *v })
            .collect();
        StartOutcome {
            log_params: x,
            log_marginal_likelihood: if report.value.is_finite() {
                -report.value
            } else {
                f64::NEG_INFINITY
            },
            evaluations: report.evaluations,
            gradients: report.gradients,
            iterations: report.iterations,
            stop: report.stop,
        }
    };
    // Starts in parallel (each with its own workspace); faer runs sequentially inside: on two
    // cores that beat faer's own parallelism at n = 400 and 800, nested or with sequential starts.
    let outcomes: Vec<StartOutcome> = starts.par_iter().map(run).collect();
    // The first of equal optima, whatever the order the threads finished in.
    let best = outcomes
        .iter()
        .enumerate()
        .filter(|(_, o)| o.log_marginal_likelihood.is_finite())
        .min_by(|a, b| {
            b.1.log_marginal_likelihood
                .total_cmp(&a.1.log_marginal_likelihood)
        })
        .map(|(i, _)| i)
        .ok_or(GpError::NotPositiveDefinite {
            jitter: super::likelihood::JITTER_STEPS[super::likelihood::JITTER_STEPS.len() - 1],
        })?;
    let gp = Gp::new(
        inputs,
        dim,
        targets,
        GpHyperparameters::from_log_params(&outcomes[best].log_params),
    )?;
    Ok(FitReport {
        gp,
        starts: outcomes,
        best,
    })
}

/// `−L(θ)` for the optimiser: a failed factorisation is an infeasible point, and the gradient
/// reuses the factor of the value at the same point.
struct NegativeLml<'a> {
    evaluator: &'a LmlEvaluator,
    ws: LmlWorkspace,
    theta: Vec<f64>,
    dim: usize,
}

/// The optimiser works in `(log ℓ, log σf², log σn²)`: the log variances are `VAR_SCALE` times
/// the log standard deviations of [`GpHyperparameters::to_log_params`]. In these coordinates
/// (scikit-learn's) its first, curvature-free steps reach the likelihood's basin in fewer
/// evaluations on the data sets of `scripts/gp_fit_compare.py`.
const VAR_SCALE: f64 = 2.0;

/// `(log ℓ, log σf, log σn)` to the optimiser's `(log ℓ, log σf², log σn²)` (exact: × 2).
fn to_optimiser(theta: &[f64], dim: usize) -> Vec<f64> {
    theta
        .iter()
        .enumerate()
        .map(|(i, v)| if i >= dim { VAR_SCALE * v } else { *v })
        .collect()
}

impl Objective for NegativeLml<'_> {
    fn value(&mut self, x: &[f64]) -> f64 {
        for (i, (t, u)) in self.theta.iter_mut().zip(x).enumerate() {
            *t = if i >= self.dim { u / VAR_SCALE } else { *u };
        }
        match self.evaluator.value_in(&mut self.ws, &self.theta) {
            Ok(lml) => -lml,
            Err(_) => f64::INFINITY,
        }
    }

    fn gradient(&mut self, _x: &[f64], grad: &mut [f64]) {
        match self.evaluator.gradient_in(&mut self.ws, grad) {
            Ok(()) => grad
                .iter_mut()
                .enumerate()
                .for_each(|(i, g)| *g = if i >= self.dim { -*g / VAR_SCALE } else { -*g }),
            Err(_) => grad.iter_mut().for_each(|g| *g = f64::NAN),
        }
    }
}

/// The bounds in log space, checked: `(lo, hi)` over `(log ℓ, log σf, log σn)`.
fn log_bounds(b: &HyperBounds, dim: usize) -> Result<(Vec<f64>, Vec<f64>), GpError> {
    if b.lengthscales.len() != dim {
        return Err(GpError::Dimension(format!(
            "{} lengthscale bounds for {dim} inputs",
            b.lengthscales.len()
        )));
    }
    let mut lo: Vec<f64> = b.lengthscales.iter().map(|r| r[0]).collect();
    let mut hi: Vec<f64> = b.lengthscales.iter().map(|r| r[1]).collect();
    lo.extend([b.signal_std[0], b.noise_std[0]]);
    hi.extend([b.signal_std[1], b.noise_std[1]]);
    for (i, (l, h)) in lo.iter().zip(&hi).enumerate() {
        if !(l.is_finite() && h.is_finite() && *l > 0.0 && l <= h) {
            return Err(GpError::InvalidValue(format!("bound {i} is [{l}, {h}]")));
        }
    }
    Ok((
        lo.iter().map(|v| v.ln()).collect(),
        hi.iter().map(|v| v.ln()).collect(),
    ))
}

/// The SPEC's initial guess in log space: `ℓ = std(X)`, `σf = std(y)`, `σn = std(y)/10`.
pub fn initial_guess(inputs: &[f64], dim: usize, targets: &[f64]) -> Vec<f64> {
    let y_scale = spread(targets.iter().copied());
    let mut p: Vec<f64> = (0..dim)
        .map(|d| spread(inputs.iter().skip(d).step_by(dim).copied()).ln())
        .collect();
    p.push(y_scale.ln());
    p.push((y_scale / 10.0).ln());
    p
}

/// Standard deviation of the values, or 1 for constant (or empty) data.
fn spread(values: impl Iterator<Item = f64> + Clone) -> f64 {
    let (n, sum) = values
        .clone()
        .fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
    if n == 0 {
        return 1.0;
    }
    let mean = sum / n as f64;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
    let sd = var.sqrt();
    if sd.is_finite() && sd > 1e-12 * mean.abs().max(1e-300) && sd > 0.0 {
        sd
    } else {
        1.0
    }
}
