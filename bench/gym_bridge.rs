//! The Gymnasium bridge's cost per step: the round trip plant → Python → plant of
//! [`GymnasiumPlant::tick`] (request, wake-up, `env.step` in the bridge, reply, wake-up), against
//! the environment's own `env.step` timed inside Python, in the same run.
//!
//! Two environments, alternated in rounds so that the shared cores' noise falls on both:
//! `PviLine-v0` (the tests' one-line integrator, `tests/fixtures/gym`: its step is nearly free,
//! so its round trip is the bridge's own cost) and `Pendulum-v1`.
//!
//! ```text
//! cargo bench --bench gym_bridge -- [--steps N] [--rounds R] [--python PATH]
//! ```
//! The interpreter defaults to `$PVI_GYM_PYTHON`, else `target/gym-venv/bin/python` (made by
//! `cargo test --release --test gymnasium`, or by `python3 -m venv target/gym-venv &&
//! target/gym-venv/bin/pip install -r python/requirements-gym.txt`).

use clap::Parser;
use hdrhistogram::Histogram;
use pvi::plant::gymnasium::{GymnasiumConfig, GymnasiumPlant, OnEnd};
use pvi::plant::Plant;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

#[derive(Parser)]
struct Args {
    /// Steps per environment and round.
    #[arg(long, default_value_t = 2000)]
    steps: u64,
    /// Rounds, each environment once per round.
    #[arg(long, default_value_t = 5)]
    rounds: u64,
    /// The interpreter with the bridge's packages.
    #[arg(long)]
    python: Option<PathBuf>,
    /// Ignored (cargo bench passes it).
    #[arg(long, hide = true)]
    bench: bool,
}

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `env.step` alone, timed in Python: (p50, p99) in µs over `steps` steps.
fn python_step_cost(python: &PathBuf, env: &str, steps: u64) -> (f64, f64) {
    let script = format!(
        "import sys, time, numpy as np, gymnasium as gym\n\
         sys.path.insert(0, {fixtures:?})\n\
         import pvi_test_envs\n\
         e = gym.make({env:?}); e.reset(seed=0); a = np.zeros(e.action_space.shape, e.action_space.dtype)\n\
         t = []\n\
         for _ in range({steps}):\n    s = time.perf_counter_ns(); e.step(a); t.append(time.perf_counter_ns() - s)\n\
         t.sort(); print(t[len(t)//2] / 1e3, t[len(t)*99//100] / 1e3)\n",
        fixtures = repo().join("tests/fixtures/gym").display().to_string(),
    );
    let out = Command::new(python)
        .args(["-c", &script])
        .output()
        .expect("python");
    let text = String::from_utf8_lossy(&out.stdout);
    let mut it = text
        .split_whitespace()
        .map(|v| v.parse::<f64>().unwrap_or(f64::NAN));
    (it.next().unwrap_or(f64::NAN), it.next().unwrap_or(f64::NAN))
}

fn main() {
    let args = Args::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    let python = args
        .python
        .or_else(|| std::env::var_os("PVI_GYM_PYTHON").map(PathBuf::from))
        .unwrap_or_else(|| repo().join("target/gym-venv/bin/python"));
    let envs = ["pvi_test_envs:PviLine-v0", "Pendulum-v1"];
    let mut plants: Vec<GymnasiumPlant> = envs
        .iter()
        .map(|env| {
            let config = GymnasiumConfig {
                env: env.to_string(),
                python: python.display().to_string(),
                python_path: vec![repo().join("tests/fixtures/gym")],
                // Keep stepping past Pendulum-v1's 200-step limit: held steps skip env.step.
                on_end: OnEnd::Continue,
                ..GymnasiumConfig::default()
            };
            GymnasiumPlant::new(config, 0, 0.05).unwrap_or_else(|e| {
                eprintln!("gym_bridge bench: {e}");
                std::process::exit(2)
            })
        })
        .collect();
    let mut hist: Vec<Histogram<u64>> = envs
        .iter()
        .map(|_| Histogram::new_with_bounds(1, 10_000_000_000, 3).unwrap())
        .collect();
    for plant in &mut plants {
        plant.reset().unwrap();
        for _ in 0..200 {
            plant.tick().unwrap();
        }
    }
    for _ in 0..args.rounds {
        for (plant, h) in plants.iter_mut().zip(&mut hist) {
            plant.reset().unwrap();
            for _ in 0..args.steps {
                let start = Instant::now();
                plant.tick().unwrap();
                h.record(start.elapsed().as_nanos() as u64).unwrap();
            }
        }
    }
    let loadavg = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "Gymnasium bridge, {} steps per env in {} alternating rounds; load average {}",
        args.steps * args.rounds,
        args.rounds,
        loadavg
            .split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!("| env | round trip p50 | p90 | p99 | p99.9 | env.step alone p50 | p99 | bridge p50 (round trip − step) |");
    println!("|---|---|---|---|---|---|---|---|");
    for (env, h) in envs.iter().zip(&hist) {
        let us = |q: f64| h.value_at_quantile(q) as f64 / 1e3;
        let id = env.rsplit(':').next().unwrap_or(env);
        let (step50, step99) = python_step_cost(&python, id, 5000);
        println!(
            "| {id} | {:.1} µs | {:.1} µs | {:.1} µs | {:.1} µs | {step50:.1} µs | {step99:.1} µs | {:.1} µs |",
            us(0.5),
            us(0.9),
            us(0.99),
            us(0.999),
            us(0.5) - step50
        );
    }
}
