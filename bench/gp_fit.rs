//! GP hyperparameter fits, timed: the pvi side of `scripts/gp_fit_compare.py` (which runs
//! scikit-learn on the same data, bounds and starts, alternating with this binary), or a
//! stand-alone run on synthetic data.
//!
//! - `cargo bench --bench gp_fit -- --job FILE [--repeats N]`: fits the data set in `FILE`
//!   (JSON written by the comparison script: `X` rows, `y`, `bounds` as `[lo, hi]` per
//!   lengthscale then signal and noise std, `starts` in log space, `max_iterations`) `N` times
//!   and prints one JSON line: wall time of each fit in seconds, the best LML and its log
//!   parameters, and per start the likelihood evaluations, iterations, stop reason and LML.
//! - `cargo bench --bench gp_fit [-- --quick]`: synthetic mountain-car-like data (2 inputs) of
//!   100, 200, 400 and 800 points, 5 starts each; prints the median fit time and evaluations.
//! - `-- --dynamics N [--repeats R]`: the robot's whole dynamics fit (`DynamicsModel::fit` with
//!   `config/robotino.toml`'s settings: 6 GPs of 6 inputs) on `N` synthetic transitions.
//! - `-- --eval N [--dim D]`: one likelihood evaluation with and without its gradient;
//!   `-- --parts N`: faer's Cholesky factor and inverse alone, sequential and on rayon.

use pvi::gp::fit::{starts, RelativeBounds};
use pvi::gp::{fit_from, FitOptions, FitReport, HyperBounds, LmlEvaluator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Deserialize;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A data set and fit settings written by the comparison script.
#[derive(Deserialize)]
struct Job {
    #[serde(rename = "X")]
    x: Vec<Vec<f64>>,
    y: Vec<f64>,
    bounds: Vec<[f64; 2]>,
    starts: Vec<Vec<f64>>,
    max_iterations: usize,
}

/// GP hyperparameter fits, timed.
///
/// The first of --dynamics, --parts, --eval, --job given chooses the run; none of them: the
/// synthetic fits.
#[derive(clap::Parser)]
#[command(name = "gp_fit", bin_name = "gp_fit")]
struct Args {
    /// Fits the data set in this JSON file (written by scripts/gp_fit_compare.py) and prints
    /// one JSON line.
    #[arg(long, value_name = "PATH")]
    job: Option<PathBuf>,
    /// How many times to fit (default 1 with --job, 5 with --dynamics).
    #[arg(long, value_name = "N")]
    repeats: Option<usize>,
    /// Synthetic fits: one fit per size (otherwise 3 below 800 points).
    #[arg(long)]
    quick: bool,
    /// Times the robot's whole dynamics fit (config/robotino.toml's settings) on N synthetic
    /// transitions.
    #[arg(long, value_name = "N")]
    dynamics: Option<usize>,
    /// Times faer's Cholesky factor and inverse alone on an N-point kernel matrix.
    #[arg(long, value_name = "N")]
    parts: Option<usize>,
    /// Times one likelihood evaluation, with and without its gradient, at N points.
    #[arg(long, value_name = "N")]
    eval: Option<usize>,
    /// Inputs of the --eval data.
    #[arg(long, value_name = "D", default_value_t = 2)]
    dim: usize,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn timed_fits(
    x: &[f64],
    dim: usize,
    y: &[f64],
    options: &FitOptions,
    starts: &[Vec<f64>],
    repeats: usize,
) -> (Vec<f64>, FitReport) {
    let mut times = Vec::with_capacity(repeats);
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let report =
            fit_from(x, dim, y, options, starts).unwrap_or_else(|e| panic!("fit failed: {e}"));
        times.push(t.elapsed().as_secs_f64());
        last = Some(report);
    }
    (times, last.unwrap_or_else(|| unreachable!()))
}

fn run_job(path: &Path, repeats: usize) {
    let name = path.display();
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{name}: {e}"));
    let job: Job = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
    let dim = job.x.first().map_or(0, Vec::len);
    let x: Vec<f64> = job.x.concat();
    let options = FitOptions {
        bounds: HyperBounds {
            lengthscales: job.bounds[..dim].to_vec(),
            signal_std: job.bounds[dim],
            noise_std: job.bounds[dim + 1],
        },
        restarts: 0,
        max_iterations: job.max_iterations,
        seed: 0,
    };
    let (times, report) = timed_fits(&x, dim, &job.y, &options, &job.starts, repeats);
    let best = &report.starts[report.best];
    let out = json!({
        "times_s": times,
        "lml": report.gp.log_marginal_likelihood(),
        "log_params": best.log_params,
        "threads": rayon::current_num_threads(),
        "starts": report.starts.iter().map(|s| json!({
            "lml": s.log_marginal_likelihood,
            "evaluations": s.evaluations,
            "gradients": s.gradients,
            "iterations": s.iterations,
            "stop": format!("{:?}", s.stop),
            "log_params": s.log_params,
        })).collect::<Vec<_>>(),
    });
    println!("{out}");
}

fn synthetic(quick: bool) {
    println!(
        "GP fits, mountain-car-like data (2 inputs), 5 starts, {} rayon threads",
        rayon::current_num_threads()
    );
    for n in [100usize, 200, 400, 800] {
        let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
        let x: Vec<f64> = (0..n)
            .flat_map(|_| [rng.random_range(-1.2..0.6), rng.random_range(-0.07..0.07)])
            .collect();
        let y: Vec<f64> = x
            .chunks(2)
            .map(|r| {
                -0.0025 * (3.0 * r[0]).cos()
                    + 0.001 * r[1] * r[0].sin()
                    + 1e-4 * rng.random_range(-1.0..1.0)
            })
            .collect();
        let options = FitOptions {
            bounds: RelativeBounds::default().resolve(&x, 2, &y),
            ..FitOptions::for_data(&x, 2, &y)
        };
        let starts = starts(&x, 2, &y, &options).unwrap_or_else(|e| panic!("{e}"));
        let repeats = if quick || n >= 800 { 1 } else { 3 };
        let (mut times, report) = timed_fits(&x, 2, &y, &options, &starts, repeats);
        times.sort_by(f64::total_cmp);
        let evals: Vec<usize> = report.starts.iter().map(|s| s.evaluations).collect();
        println!(
            "n={n:<4} median {:>9.1} ms over {repeats}  LML {:.6}  evaluations per start {evals:?}",
            times[times.len() / 2] * 1e3,
            report.gp.log_marginal_likelihood()
        );
    }
}

/// Median time of one likelihood evaluation, with and without its gradient, at `n` points.
fn evaluations(n: usize, dim: usize) {
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let x: Vec<f64> = (0..n * dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    let y: Vec<f64> = x
        .chunks(dim)
        .map(|r| (2.0 * r[0]).sin() + 0.01 * rng.random_range(-1.0..1.0))
        .collect();
    let evaluator = LmlEvaluator::new(&x, dim, &y).unwrap_or_else(|e| panic!("{e}"));
    let mut ws = evaluator.workspace();
    let mut p = vec![(0.5f64).ln(); dim];
    p.extend([0.0, (0.05f64).ln()]);
    let mut g = vec![0.0; dim + 2];
    let repeats = (2e8 / (n * n * n) as f64).clamp(5.0, 2000.0) as usize;
    for with_gradient in [false, true] {
        let mut t: Vec<f64> = (0..repeats)
            .map(|_| {
                let t = Instant::now();
                let grad = if with_gradient {
                    Some(&mut g[..])
                } else {
                    None
                };
                std::hint::black_box(evaluator.eval_in(&mut ws, &p, grad).ok());
                t.elapsed().as_secs_f64()
            })
            .collect();
        t.sort_by(f64::total_cmp);
        println!(
            "n={n:<5} D={dim} LML{}: median {:.3} ms, p90 {:.3} ms over {repeats}",
            if with_gradient {
                " + gradient"
            } else {
                "           "
            },
            t[t.len() / 2] * 1e3,
            t[t.len() * 9 / 10] * 1e3
        );
    }
}

/// Median times of faer's Cholesky factor and inverse on an SE kernel matrix of `n` points.
fn parts(n: usize) {
    use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
    use faer::linalg::cholesky::llt;
    use faer::{Mat, Par};
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let k = Mat::from_fn(n, n, |i, j| {
        (-0.5 * (x[i] - x[j]).powi(2) / 0.25).exp() + if i == j { 1e-2 } else { 0.0 }
    });
    for par in [Par::Seq, Par::rayon(0)] {
        let mut mem = MemBuffer::new(StackReq::any_of(&[
            llt::factor::cholesky_in_place_scratch::<f64>(n, par, Default::default()),
            llt::inverse::inverse_scratch::<f64>(n, par),
        ]));
        let mut l = k.clone();
        let mut inv = Mat::<f64>::zeros(n, n);
        let repeats = (4e8 / (n * n * n) as f64).clamp(5.0, 2000.0) as usize;
        let (mut tc, mut ti) = (Vec::new(), Vec::new());
        for _ in 0..repeats {
            l.copy_from(&k);
            let t = Instant::now();
            llt::factor::cholesky_in_place(
                l.as_mut(),
                Default::default(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .unwrap_or_else(|e| panic!("{e}"));
            tc.push(t.elapsed().as_secs_f64());
            let t = Instant::now();
            llt::inverse::inverse(inv.as_mut(), l.as_ref(), par, MemStack::new(&mut mem));
            ti.push(t.elapsed().as_secs_f64());
        }
        tc.sort_by(f64::total_cmp);
        ti.sort_by(f64::total_cmp);
        println!(
            "n={n:<5} {par:?}: cholesky {:.3} ms, inverse {:.3} ms (medians of {repeats})",
            tc[repeats / 2] * 1e3,
            ti[repeats / 2] * 1e3
        );
    }
}

/// Times `DynamicsModel::fit` with `config/robotino.toml`'s `[learner.dynamics]` on `n`
/// synthetic robot transitions (6-D state: pose and body velocity, 3 wheel speeds; 6 GPs of
/// 6 inputs), `repeats` times.
fn dynamics(n: usize, repeats: usize) {
    use pvi::data::transitions::Transitions;
    use pvi::dynamics::DynamicsModel;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("config/robotino.toml");
    let run: pvi::learn::RunConfig =
        pvi::config::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // As a run of seed 0 fits it: the named action map resolved from the robot's geometry.
    let config = pvi::learn::run::learner_config_for_seed(&run, 0).dynamics;
    let mut rng = ChaCha8Rng::seed_from_u64(n as u64);
    let mut data = Transitions::new(6, 3);
    let dt = 0.02;
    for _ in 0..n {
        let s: Vec<f64> = (0..6)
            .map(|d| {
                if d < 3 {
                    rng.random_range(-0.5..1.5)
                } else {
                    rng.random_range(-0.3..0.3)
                }
            })
            .collect();
        let a: Vec<f64> = (0..3).map(|_| rng.random_range(-3000.0..3000.0)).collect();
        // Body velocity relaxes toward a linear response to the wheels; the pose integrates it.
        let target = [
            (a[0] - a[2]) * 1e-4,
            (a[0] - 2.0 * a[1] + a[2]) * 6e-5,
            (a[0] + a[1] + a[2]) * 1e-4,
        ];
        let mut next = s.clone();
        for k in 0..3 {
            next[3 + k] =
                s[3 + k] + 0.6 * (target[k] - s[3 + k]) + 1e-3 * rng.random_range(-1.0..1.0);
        }
        let (c, sn) = (s[2].cos(), s[2].sin());
        next[0] = s[0] + dt * (c * s[3] - sn * s[4]);
        next[1] = s[1] + dt * (sn * s[3] + c * s[4]);
        next[2] = s[2] + dt * s[5];
        data.push(&s, &a, &next)
            .unwrap_or_else(|e| panic!("transition: {e}"));
    }
    let mut times = Vec::new();
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let model = DynamicsModel::fit(&data, &config).unwrap_or_else(|e| panic!("{e}"));
        times.push(t.elapsed().as_secs_f64());
        std::hint::black_box(model);
    }
    times.sort_by(f64::total_cmp);
    println!(
        "dynamics fit, robotino config ({} restarts), n={n}, 6 GPs x 6 inputs, {} rayon threads: median {:.1} ms, max {:.1} ms over {}",
        config.restarts,
        rayon::current_num_threads(),
        times[times.len() / 2] * 1e3,
        times[times.len() - 1] * 1e3,
        times.len()
    );
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    if let Some(n) = args.dynamics {
        return dynamics(n, args.repeats.unwrap_or(5));
    }
    if let Some(n) = args.parts {
        return parts(n);
    }
    if let Some(n) = args.eval {
        return evaluations(n, args.dim);
    }
    match &args.job {
        Some(path) => run_job(path, args.repeats.unwrap_or(1)),
        None => synthetic(args.quick),
    }
}
