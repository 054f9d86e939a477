//! PILCO on the project's mountain car (issue 16, the paper's comparison): for each seed, one
//! episode of uniform random actions, then per episode one GP per state dimension fitted on all
//! transitions so far (inputs `[x, v, a]`, targets `Δx`, `Δv` per decision), a policy optimised
//! on the predicted cost (`pvi::pilco`), and one episode of that policy on the true plant.
//!
//! The task is `pvi experiment --config config/mountain-car.toml`'s: its plant seeded with the
//! seed (start states), its controller's exploration for the random episode, its decisions and
//! decision interval (one PILCO step = one decision, the action held `decision_every` ticks), its
//! action box, its GP fit settings (`learner.dynamics`, seeded as the run seeds them) and its
//! success rule (`Task::judge`: `x ≥ 0.45` at some tick), through the project's episode runner.
//!
//! Run: `cargo bench --bench pilco_mountain_car -- --seeds 10` (`-- --help` lists the options).

use nalgebra::{DMatrix, DVector};
use pvi::data::transitions::Transitions;
use pvi::dynamics::{DynamicsFitConfig, DynamicsModel};
use pvi::gp::bfgs::BfgsOptions;
use pvi::gp::{fit, FitOptions, Gp};
use pvi::learn::episode::{self, DecisionSource, Origin, Pacing};
use pvi::learn::run::learner_config_for_seed;
use pvi::learn::{RunConfig, Task, TaskKind};
use pvi::pilco::{
    optimise_policy, policy_action, ActionBox, LinearPolicy, PilcoProblem, Policy, RbfPolicy,
    SaturatingCost,
};
use pvi::plant::mountain_car::{START_HIGH, START_LOW};
use pvi::plant::PlantError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::Instant;

/// PILCO on the mountain car, for several seeds.
#[derive(clap::Parser)]
#[command(name = "pilco_mountain_car", bin_name = "pilco_mountain_car")]
struct Args {
    /// The run config (default: config/mountain-car.toml); its task must be the mountain car.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Number of seeds.
    #[arg(long, default_value_t = 10)]
    seeds: u64,
    /// First seed; seeds are first..first+seeds.
    #[arg(long, default_value_t = 0)]
    first_seed: u64,
    /// Episodes per seed, the random first one included.
    #[arg(long, default_value_t = 6)]
    episodes: usize,
    /// The policy: "rbf" (PILCO's RBF network) or "linear".
    #[arg(long, default_value = "rbf")]
    policy: PolicyKind,
    /// RBF centres (initialised at visited states).
    #[arg(long, default_value_t = 10)]
    centres: usize,
    /// Rollout horizon in decisions (default 40 of the task's 60: the goal is reached within
    /// 20-30 decisions, and the rollout's cost grows with it).
    #[arg(long, default_value_t = 40)]
    horizon: usize,
    /// Width of the saturating cost on x (default 0.5: at the task's 0.15 the predicted cost
    /// from the start is 1 at every step and its gradient zero, so the search never moves).
    #[arg(long, default_value_t = 0.5)]
    cost_width: f64,
    /// L-BFGS iteration cap of each policy optimisation.
    #[arg(long, default_value_t = 30)]
    iterations: usize,
    /// GP restarts per state dimension (default: the config's learner.dynamics.restarts).
    #[arg(long)]
    gp_restarts: Option<usize>,
    /// Largest signal-to-noise ratio σf/σn of a dynamics GP (PILCO's 500).
    #[arg(long, default_value_t = 500.0)]
    max_snr: f64,
    /// Writes the per-seed results and the summary as JSON here.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

/// Which policy PILCO optimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum PolicyKind {
    /// PILCO's RBF network.
    Rbf,
    /// `u = W x + b`.
    Linear,
}

/// One episode of one seed.
#[derive(Debug, Clone, Serialize)]
struct EpisodeRow {
    /// From 1; episode 1 is random.
    episode: usize,
    /// The task's success rule.
    goal_reached: bool,
    /// True final position.
    final_x: f64,
    /// GP fits and policy optimisation before the episode, wall seconds (0 for the random one).
    learner_seconds: f64,
    /// Predicted `J` after the optimisation (`None` for the random episode).
    predicted_cost: Option<f64>,
}

/// One seed's run.
#[derive(Debug, Clone, Serialize)]
struct SeedRun {
    seed: u64,
    episodes: Vec<EpisodeRow>,
    /// First episode (from 1) that reached the goal.
    first_success: Option<usize>,
    /// Why the seed ended early, if it did (its episodes are those run until then).
    error: Option<String>,
}

/// The settings used, for the JSON file.
#[derive(Debug, Clone, Serialize)]
struct Settings {
    config: String,
    policy: PolicyKind,
    centres: usize,
    horizon: usize,
    cost_width: f64,
    task_cost_width: f64,
    max_snr: f64,
    goal_x: f64,
    iterations: usize,
    gp_restarts: usize,
    episodes: usize,
    decisions: usize,
    decision_every: usize,
}

/// Either policy, so one source drives both.
#[derive(Clone)]
enum AnyPolicy {
    Rbf(RbfPolicy),
    Linear(LinearPolicy),
}

impl AnyPolicy {
    fn as_dyn(&self) -> &dyn Policy {
        match self {
            AnyPolicy::Rbf(p) => p,
            AnyPolicy::Linear(p) => p,
        }
    }
}

/// The optimised policy as the episode runner's decision source.
struct PilcoSource<'a> {
    policy: &'a dyn Policy,
    bounds: &'a ActionBox,
}

impl DecisionSource for PilcoSource<'_> {
    type Error = PlantError;
    fn begin_episode(&mut self, _episode: u32, _state: &[f64]) -> Result<(), PlantError> {
        Ok(())
    }
    fn decide(
        &mut self,
        _episode: u32,
        _step: u32,
        state: &[f64],
        action: &mut [f64],
    ) -> Result<Origin, PlantError> {
        match policy_action(self.policy, self.bounds, state) {
            Ok(a) => {
                action.copy_from_slice(a.as_slice());
                Ok(Origin::Policy)
            }
            Err(_) => {
                action.iter_mut().for_each(|a| *a = 0.0);
                Ok(Origin::Safe)
            }
        }
    }
    fn model_version(&self) -> u64 {
        1
    }
}

/// An RBF policy with `n` centres at visited states (drawn from `rng`), small random targets and
/// lengthscales of the state box's size.
fn initial_rbf(data: &Transitions, n: usize, task: &Task, rng: &mut ChaCha8Rng) -> RbfPolicy {
    let d = task.state_dim();
    let mut centres = DMatrix::zeros(n, d);
    for i in 0..n {
        let s = data.state(rng.random_range(0..data.len()));
        for k in 0..d {
            centres[(i, k)] = s[k];
        }
    }
    let targets = DMatrix::from_fn(n, 1, |_, _| rng.random_range(-0.1..0.1));
    let log_lengthscales = DVector::from_fn(d, |k, _| {
        (0.25 * (task.state_box.hi[k] - task.state_box.lo[k])).ln()
    });
    RbfPolicy {
        centres,
        targets,
        log_lengthscales,
        noise_std: 0.01,
    }
}

/// Box bounds on the policy's parameters: RBF centres in the state box, targets in ±10, log
/// lengthscales within 1/100 and 10 times the box; linear weights up to ±50 radians of the
/// squash across the box.
fn param_bounds(policy: &AnyPolicy, task: &Task) -> (Vec<f64>, Vec<f64>) {
    let (lo, hi) = (&task.state_box.lo, &task.state_box.hi);
    let d = lo.len();
    let (mut l, mut h) = (Vec::new(), Vec::new());
    match policy {
        AnyPolicy::Rbf(p) => {
            let n = p.centres.nrows();
            for _ in 0..n {
                l.extend_from_slice(lo);
                h.extend_from_slice(hi);
            }
            l.extend(std::iter::repeat_n(-10.0, n));
            h.extend(std::iter::repeat_n(10.0, n));
            for k in 0..d {
                let w = hi[k] - lo[k];
                l.push((0.01 * w).ln());
                h.push((10.0 * w).ln());
            }
        }
        AnyPolicy::Linear(_) => {
            for k in 0..d {
                let w = 50.0 / (hi[k] - lo[k]);
                l.push(-w);
                h.push(w);
            }
            l.push(-10.0);
            h.push(10.0);
        }
    }
    (l, h)
}

/// One GP per state dimension on `(x, a) -> Δx` of all transitions, fitted as the project's
/// learner fits its dynamics (`learner.dynamics`: bounds relative to the data, restarts, L-BFGS
/// cap, seed + dimension), then with its noise raised to at least `σf / max_snr` where the fit
/// left it below (PILCO penalises signal-to-noise ratios above 500: on these noise-free
/// transitions the fits reach 10⁵, and the moment matching's sums cancel until the predicted
/// covariances are not positive semi-definite).
fn fit_dynamics(
    data: &Transitions,
    config: &DynamicsFitConfig,
    max_snr: f64,
) -> Result<Vec<Gp>, String> {
    let (ds, da) = (data.state_dim(), data.action_dim());
    let dim = ds + da;
    let all: Vec<usize> = (0..ds).collect();
    let inputs = DynamicsModel::inputs_of(data, &all);
    (0..ds)
        .map(|j| {
            let targets: Vec<f64> = (0..data.len())
                .map(|i| data.next_state(i)[j] - data.state(i)[j])
                .collect();
            let options = FitOptions {
                bounds: config.bounds.resolve(&inputs, dim, &targets),
                restarts: config.restarts,
                max_iterations: config.max_iterations,
                seed: config.seed.wrapping_add(j as u64),
            };
            let gp = fit(&inputs, dim, &targets, &options).map_err(|e| e.to_string())?;
            let mut h = gp.hyperparameters().clone();
            if h.noise_std * max_snr >= h.signal_std {
                return Ok(gp);
            }
            h.noise_std = h.signal_std / max_snr;
            Gp::new(&inputs, dim, &targets, h).map_err(|e| e.to_string())
        })
        .collect()
}

/// Runs one seed, pushing a row per episode onto `rows` (and printing it); an error ends the
/// seed where it got.
fn run_seed(
    args: &Args,
    config: &RunConfig,
    task: &Task,
    seed: u64,
    rows: &mut Vec<EpisodeRow>,
) -> Result<(), String> {
    let mut plant = config.make_plant(seed).map_err(|e| e.to_string())?;
    let mut dynamics = learner_config_for_seed(config, seed).dynamics;
    if let Some(r) = args.gp_restarts {
        dynamics.restarts = r;
    }
    let bounds = ActionBox::from(&task.action_box);
    let width = args.cost_width;
    let goal_x = task.reward.goal[0];
    let mut weight = DMatrix::zeros(2, 2);
    weight[(0, 0)] = 1.0 / (width * width);
    let cost = SaturatingCost {
        target: DVector::from_column_slice(&[goal_x, 0.0]),
        weight,
    };
    // The plant's start distribution: x ~ U[START_LOW, START_HIGH), v = 0 (a hair of variance).
    let start_mean = DVector::from_column_slice(&[0.5 * (START_LOW + START_HIGH), 0.0]);
    let start_cov = DMatrix::from_diagonal(&DVector::from_column_slice(&[
        (START_HIGH - START_LOW).powi(2) / 12.0,
        1e-8,
    ]));
    let horizon = args.horizon;
    let options = BfgsOptions {
        max_iterations: args.iterations,
        ..BfgsOptions::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9115c0);
    let mut explorer = config.controller(task, seed);
    let mut data = Transitions::new(task.state_dim(), task.action_dim());
    let mut policy: Option<AnyPolicy> = None;
    let pacing = Pacing {
        period: None,
        label: "pilco",
    };
    let stop = AtomicBool::new(false);
    for ep in 0..args.episodes {
        let mut episode_data = Transitions::new(task.state_dim(), task.action_dim());
        let (outcome, learner_seconds, predicted) = if ep == 0 {
            let o = episode::run(
                plant.as_mut(),
                task,
                &mut explorer,
                &mut episode_data,
                ep as u32,
                pacing,
                &stop,
            )
            .map_err(|e| e.to_string())?;
            (o, 0.0, None)
        } else {
            let t0 = Instant::now();
            let fitted = fit_dynamics(&data, &dynamics, args.max_snr)?;
            let gps: Vec<&Gp> = fitted.iter().collect();
            let problem = PilcoProblem {
                dynamics: gps,
                cost: cost.clone(),
                start_mean: start_mean.clone(),
                start_cov: start_cov.clone(),
                horizon,
                action_box: bounds.clone(),
            };
            let mut p = policy.take().unwrap_or_else(|| match args.policy {
                PolicyKind::Rbf => AnyPolicy::Rbf(initial_rbf(&data, args.centres, task, &mut rng)),
                PolicyKind::Linear => {
                    AnyPolicy::Linear(LinearPolicy::zeros(task.state_dim(), task.action_dim()))
                }
            });
            let (lo, hi) = param_bounds(&p, task);
            // Warm-started parameters outside the bounds are clipped in.
            let theta: Vec<f64> = p
                .as_dyn()
                .params()
                .iter()
                .zip(lo.iter().zip(&hi))
                .map(|(v, (l, h))| v.clamp(*l, *h))
                .collect();
            let r = match &mut p {
                AnyPolicy::Rbf(q) => {
                    q.set_params(&theta).map_err(|e| e.to_string())?;
                    optimise_policy(&problem, q, &lo, &hi, &options)
                }
                AnyPolicy::Linear(q) => {
                    q.set_params(&theta).map_err(|e| e.to_string())?;
                    optimise_policy(&problem, q, &lo, &hi, &options)
                }
            }
            .map_err(|e| format!("policy optimisation: {e}"))?;
            let secs = t0.elapsed().as_secs_f64();
            let mut source = PilcoSource {
                policy: p.as_dyn(),
                bounds: &bounds,
            };
            let o = episode::run(
                plant.as_mut(),
                task,
                &mut source,
                &mut episode_data,
                ep as u32,
                pacing,
                &stop,
            )
            .map_err(|e| e.to_string())?;
            policy = Some(p);
            (o, secs, Some(r.final_cost))
        };
        data.extend_from(&episode_data).map_err(|e| e.to_string())?;
        let row = EpisodeRow {
            episode: ep + 1,
            goal_reached: outcome.success,
            final_x: outcome.final_truth.first().copied().unwrap_or(f64::NAN),
            learner_seconds,
            predicted_cost: predicted,
        };
        println!(
            "seed {seed:>3} episode {:>2}: goal {:<5} final x {:>7.3}  learner {:>6.2} s  predicted J {}",
            row.episode,
            row.goal_reached,
            row.final_x,
            row.learner_seconds,
            row.predicted_cost
                .map_or("-".to_string(), |c| format!("{c:.2}"))
        );
        rows.push(row);
    }
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn main() {
    if let Err(e) = real_main() {
        eprintln!("pilco_mountain_car: {e}");
        std::process::exit(1);
    }
}

fn real_main() -> Result<(), String> {
    let args = <Args as clap::Parser>::parse();
    if args.seeds == 0 || args.episodes < 2 {
        return Err("--seeds must be at least 1 and --episodes at least 2".into());
    }
    if args.policy == PolicyKind::Rbf && args.centres == 0 {
        return Err("--centres must be at least 1".into());
    }
    if args.iterations == 0 || args.horizon == 0 {
        return Err("--iterations and --horizon must be at least 1".into());
    }
    if !(args.max_snr.is_finite() && args.max_snr > 0.0) {
        return Err(format!("--max-snr must be positive, got {}", args.max_snr));
    }
    if !(args.cost_width.is_finite() && args.cost_width > 0.0) {
        return Err(format!(
            "--cost-width must be positive, got {}",
            args.cost_width
        ));
    }
    let path = args.config.clone().unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/mountain-car.toml")
    });
    let config: RunConfig = pvi::config::load(&path, &[]).map_err(|e| e.to_string())?;
    if config.task.kind != TaskKind::MountainCar {
        return Err(format!(
            "{}: the task is {}, not the mountain car",
            path.display(),
            config.task.kind.name()
        ));
    }
    let task = config.task();
    let settings = Settings {
        config: path.display().to_string(),
        policy: args.policy,
        centres: args.centres,
        horizon: args.horizon,
        cost_width: args.cost_width,
        task_cost_width: task.reward.cost_width,
        max_snr: args.max_snr,
        goal_x: task.reward.goal[0],
        iterations: args.iterations,
        gp_restarts: args.gp_restarts.unwrap_or(config.learner.dynamics.restarts),
        episodes: args.episodes,
        decisions: task.decisions,
        decision_every: task.decision_every,
    };
    println!(
        "settings: {}",
        serde_json::to_string(&settings).unwrap_or_default()
    );
    let started = Instant::now();
    let mut runs = Vec::new();
    for seed in args.first_seed..args.first_seed + args.seeds {
        let t = Instant::now();
        let mut rows = Vec::new();
        let error = run_seed(&args, &config, &task, seed, &mut rows).err();
        if let Some(e) = &error {
            eprintln!(
                "seed {seed}: {e}; counted as not reaching the goal after episode {}",
                rows.len()
            );
        }
        let run = SeedRun {
            seed,
            first_success: rows.iter().find(|r| r.goal_reached).map(|r| r.episode),
            episodes: rows,
            error,
        };
        println!(
            "seed {seed:>3}: first success {}  ({:.1} s)",
            run.first_success
                .map_or("never".to_string(), |e| format!("episode {e}")),
            t.elapsed().as_secs_f64()
        );
        runs.push(run);
    }
    let n = runs.len();
    let mut by_episode = Vec::new();
    println!("\nepisode  goal this episode  goal by episode  median learner s");
    for k in 1..=args.episodes {
        let this = runs
            .iter()
            .filter(|r| r.episodes.get(k - 1).is_some_and(|e| e.goal_reached))
            .count();
        let by = runs
            .iter()
            .filter(|r| r.first_success.is_some_and(|f| f <= k))
            .count();
        let secs = median(
            runs.iter()
                .filter_map(|r| r.episodes.get(k - 1).map(|e| e.learner_seconds))
                .collect(),
        );
        println!("{k:>7}  {this:>11}/{n:<5}  {by:>9}/{n:<5}  {secs:>16.2}");
        by_episode.push(serde_json::json!({
            "episode": k,
            "goal_this_episode": this,
            "goal_by_episode": by,
            "median_learner_seconds": secs,
        }));
    }
    let by4 = runs
        .iter()
        .filter(|r| r.first_success.is_some_and(|f| f <= 4))
        .count();
    println!(
        "\nissue 16's bar (goal by episode 4 in at least 7 of 10 seeds): {by4}/{n}; {:.1} s in all",
        started.elapsed().as_secs_f64()
    );
    if let Some(file) = &args.json {
        let out = serde_json::json!({
            "settings": settings,
            "seeds": runs,
            "by_episode": by_episode,
            "goal_by_episode_4": by4,
            "total_seconds": started.elapsed().as_secs_f64(),
        });
        let text = serde_json::to_string_pretty(&out).map_err(|e| e.to_string())?;
        std::fs::write(file, text).map_err(|e| format!("{}: {e}", file.display()))?;
    }
    Ok(())
}
