//! Benchmark of the learner's work between two episodes (Algorithm 1, lines 3–8: fit the
//! dynamics GPs, pick support points, run value iteration): the robot forward task of
//! `config/robotino.toml` and, as a second table, the mountain car of
//! `config/mountain-car.toml`. The loop runs episode by episode exactly as `pvi learn` does
//! (same seeds, same plant, same controller), and every `Learner::learn` call is timed: the
//! whole step and its dynamics fit (`LearnStats::fit_seconds`), per episode index and overall,
//! as percentiles from an HDR histogram (recorded in µs, printed in ms), with the support
//! points and value-iteration sweeps of the models.
//!
//! Run: `cargo bench --bench learner` (`-- --seeds N` robot seeds, default 5;
//! `-- --car-seeds N` mountain-car seeds, default 3; `-- --help`). `RAYON_NUM_THREADS` sets the
//! threads.

use hdrhistogram::Histogram;
use pvi::learn::run::learner_config_for_seed;
use pvi::learn::{run_episode, Learner, RunConfig};
use std::path::PathBuf;
use std::time::Instant;

fn histogram() -> Histogram<u64> {
    // 1 µs to 1 h, 3 significant digits.
    Histogram::new_with_bounds(1, 3_600_000_000, 3).unwrap_or_else(|e| panic!("histogram: {e}"))
}

/// Timings and model sizes of the learning steps that share an episode index (or all of them).
struct Steps {
    step_us: Histogram<u64>,
    fit_us: Histogram<u64>,
    support_points: Vec<usize>,
    vi_sweeps: Vec<usize>,
    /// Final position error (robot) of the episode the model then drove, metres.
    errors_m: Vec<f64>,
    /// Whether that episode succeeded.
    successes: usize,
}

impl Steps {
    fn new() -> Self {
        Self {
            step_us: histogram(),
            fit_us: histogram(),
            support_points: Vec::new(),
            vi_sweeps: Vec::new(),
            errors_m: Vec::new(),
            successes: 0,
        }
    }

    fn record(&mut self, step_us: u64, fit_us: u64, support: usize, sweeps: usize) {
        self.step_us
            .record(step_us.max(1))
            .unwrap_or_else(|e| panic!("record: {e}"));
        self.fit_us
            .record(fit_us.max(1))
            .unwrap_or_else(|e| panic!("record: {e}"));
        self.support_points.push(support);
        self.vi_sweeps.push(sweeps);
    }
}

fn ms(h: &Histogram<u64>, q: f64) -> f64 {
    h.value_at_quantile(q) as f64 / 1000.0
}

fn range(values: &[usize]) -> String {
    let mut v = values.to_vec();
    v.sort_unstable();
    match (v.first(), v.last()) {
        (Some(lo), Some(hi)) => format!("{lo}/{}/{hi}", v[v.len() / 2]),
        _ => "-".into(),
    }
}

fn print_row(label: &str, s: &Steps) {
    let (st, fit) = (&s.step_us, &s.fit_us);
    let error = if s.errors_m.is_empty() {
        "-".to_string()
    } else {
        let mut e = s.errors_m.clone();
        e.sort_by(f64::total_cmp);
        format!("{:.4}", e[e.len() / 2])
    };
    println!(
        "{label:<16} {:>3}  {:>8.1} {:>8.1} {:>8.1} {:>8.1}   {:>7.1} {:>7.1} {:>7.1} {:>7.1}   {:>11} {:>9}  {:>7}/{:<3} {:>9}",
        st.len(),
        ms(st, 0.5),
        ms(st, 0.9),
        ms(st, 0.99),
        st.max() as f64 / 1000.0,
        ms(fit, 0.5),
        ms(fit, 0.9),
        ms(fit, 0.99),
        fit.max() as f64 / 1000.0,
        range(&s.support_points),
        range(&s.vi_sweeps),
        s.successes,
        st.len(),
        error,
    );
}

/// Runs `seeds` learning runs of the config and prints the table of learner steps.
fn bench(title: &str, file: &str, overrides: &[String], seeds: u64) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(file);
    let config: RunConfig =
        pvi::config::load(&path, overrides).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let task = config.task();
    let (count, random) = (config.episodes.count, config.episodes.random);
    // by_episode[e]: the learning steps after `e + 1` episodes of data.
    let mut by_episode: Vec<Steps> = (0..count).map(|_| Steps::new()).collect();
    let mut overall = Steps::new();
    let started = Instant::now();
    for seed in 0..seeds {
        // As `pvi::learn::learn` does it.
        let mut plant = config
            .make_plant(seed)
            .unwrap_or_else(|e| panic!("plant: {e}"));
        let mut controller = config.controller(&task, seed);
        let mut learner = Learner::new(task.clone(), learner_config_for_seed(&config, seed));
        for episode in 0..count {
            let mut learned_at = None;
            if episode >= random {
                let t = Instant::now();
                let (model, stats) = learner
                    .learn()
                    .unwrap_or_else(|e| panic!("seed {seed} episode {episode}: {e}"));
                let step_us = t.elapsed().as_micros() as u64;
                let fit_us = (stats.fit_seconds * 1e6).round() as u64;
                for s in [&mut by_episode[episode - 1], &mut overall] {
                    s.record(step_us, fit_us, stats.support_points, stats.vi_sweeps);
                }
                controller
                    .set_model(model)
                    .unwrap_or_else(|e| panic!("set_model: {e}"));
                learned_at = Some(episode - 1);
            }
            let result = run_episode(plant.as_mut(), &task, &mut controller, episode as u32)
                .unwrap_or_else(|e| panic!("episode: {e}"));
            learner
                .add(&result.transitions)
                .unwrap_or_else(|e| panic!("add: {e}"));
            if let Some(i) = learned_at {
                let success = result.outcome.success;
                for s in [&mut by_episode[i], &mut overall] {
                    s.errors_m.extend(result.final_error_m);
                    s.successes += usize::from(success);
                }
            }
        }
    }
    println!();
    println!(
        "== {title}: {seeds} seeds, {count} episodes ({random} random), {} decisions each, \
         {:.1} s in all",
        task.decisions,
        started.elapsed().as_secs_f64()
    );
    println!(
        "{:<16} {:>3}  {:>35}   {:>31}   {:>11} {:>9}  {:>11} {:>9}",
        "learner step",
        "n",
        "whole step ms: p50 p90 p99 max",
        "dynamics fit ms: p50 p90 p99 max",
        "support",
        "VI sweeps",
        "next ok",
        "next err m"
    );
    for (e, steps) in by_episode.iter().enumerate() {
        if !steps.step_us.is_empty() {
            print_row(&format!("after episode {}", e + 1), steps);
        }
    }
    print_row("overall", &overall);
    println!(
        "(support, VI sweeps: min/median/max; next ok: successes of the episode the model drove; \
         next err: its median final error)"
    );
}

/// The learner's work between two episodes, timed.
#[derive(clap::Parser)]
#[command(name = "learner", bin_name = "learner")]
struct Args {
    /// Learning runs (seeds 0..N) of the robot forward task.
    #[arg(long, value_name = "N", default_value_t = 5)]
    seeds: u64,
    /// Learning runs (seeds 0..N) of the mountain car.
    #[arg(long, value_name = "N", default_value_t = 3)]
    car_seeds: u64,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    println!("rayon threads: {}", rayon::current_num_threads());
    bench(
        "robot, 1 m forward (config/robotino.toml)",
        "robotino.toml",
        &["task.direction=forward".into()],
        args.seeds,
    );
    bench(
        "mountain car (config/mountain-car.toml)",
        "mountain-car.toml",
        &[],
        args.car_seeds,
    );
}
