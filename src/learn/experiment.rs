//! Many seeds of one learning run, summarised the way the paper reports results: success rate,
//! episodes to success, final errors and learner time; each seed's run folder inside the
//! experiment's folder.

use super::outcome::{write_outcome, OutcomeError};
use super::record::EpisodeRecord;
use super::run::{learn, RunConfig, RunError, RunOutcome};
use super::task::TaskKind;
use crate::run_dir::{seed_folder_name, RunDir, RunRecord};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use thiserror::Error;

/// The summary of an experiment; `pvi experiment --json` prints it as one JSON object.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ExperimentSummary {
    /// `"mountain-car"` or `"robotino"`.
    pub task: TaskKind,
    /// The seeds run.
    pub seeds: Vec<u64>,
    /// Episodes per seed (the random ones included).
    pub episodes: usize,
    /// Fraction of seeds whose run succeeded (mountain car: the goal was reached in some
    /// episode; robot: the last episode ended within the success radius).
    pub success_rate: f64,
    /// Per seed: the first episode (counting from 1, the random one included) that succeeded.
    pub episodes_to_success: Vec<Option<usize>>,
    /// Per episode: how many seeds succeeded in that episode.
    pub successes_by_episode: Vec<usize>,
    /// Robot, per seed: final position error of the last episode, metres.
    pub final_error_m: Vec<Option<f64>>,
    /// Robot: median of `final_error_m`.
    pub median_final_error_m: Option<f64>,
    /// Robot: largest of `final_error_m`.
    pub worst_final_error_m: Option<f64>,
    /// Robot, per seed and episode: final position error, metres.
    pub error_by_episode_m: Vec<Vec<Option<f64>>>,
    /// Per seed and episode: learner seconds spent on that episode's model.
    pub learner_seconds: Vec<Vec<f64>>,
    /// Per seed and episode: the episode return.
    pub returns: Vec<Vec<f64>>,
    /// Transitions in the data set after the last episode.
    pub transitions: usize,
    /// Seeds that ran at the same time: above 1 they shared the cores, and each seed's
    /// `learner_seconds` include the waits that sharing caused.
    pub seeds_in_parallel: usize,
}

/// Why an experiment stopped: a seed's run failed, or its files could not be written.
#[derive(Debug, Error)]
pub enum ExperimentError {
    /// The seed's learning run failed.
    #[error("seed {seed}: {source}")]
    Run {
        /// The seed.
        seed: u64,
        /// Its run's error.
        #[source]
        source: RunError,
    },
    /// What the experiment does with a finished seed (write its folder) failed.
    #[error("seed {seed}: {source}")]
    SeedDone {
        /// The seed.
        seed: u64,
        /// The error, naming the file.
        #[source]
        source: OutcomeError,
    },
}

/// Runs `seeds`, at most `jobs` at a time: `jobs` workers take the next seed as they finish one
/// (each seed's learner still uses every core through the global rayon pool). Calls
/// `on_seed_done` with each finished seed's outcome, on the worker that ran it, and summarises
/// the seeds in seed order. The first failure (in seed order) stops the workers from taking
/// more seeds and is returned; the seeds already done have had `on_seed_done`.
pub fn run_experiment(
    config: &RunConfig,
    seeds: &[u64],
    jobs: usize,
    on_seed_done: impl Fn(u64, &RunOutcome) -> Result<(), OutcomeError> + Sync,
) -> Result<ExperimentSummary, ExperimentError> {
    let jobs = jobs.clamp(1, seeds.len().max(1));
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    type SeedResult = Result<Vec<EpisodeRecord>, ExperimentError>;
    let results: Mutex<Vec<Option<SeedResult>>> =
        Mutex::new((0..seeds.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= seeds.len() || failed.load(Ordering::Relaxed) {
                    break;
                }
                let seed = seeds[i];
                let result = learn(config, seed, |_| {})
                    .map_err(|source| ExperimentError::Run { seed, source })
                    .and_then(|outcome| {
                        on_seed_done(seed, &outcome)
                            .map_err(|source| ExperimentError::SeedDone { seed, source })?;
                        Ok(outcome.rows)
                    });
                if result.is_err() {
                    failed.store(true, Ordering::Relaxed);
                }
                results.lock().unwrap_or_else(|p| p.into_inner())[i] = Some(result);
            });
        }
    });
    let mut runs: Vec<Vec<EpisodeRecord>> = Vec::with_capacity(seeds.len());
    for result in results.into_inner().unwrap_or_else(|p| p.into_inner()) {
        match result {
            Some(r) => runs.push(r?),
            // Not started: an earlier failure stopped the workers; it is returned above.
            None => break,
        }
    }
    let mut summary = summarise(config, seeds, &runs);
    summary.seeds_in_parallel = jobs;
    Ok(summary)
}

/// Writes seed `seed`'s run folder (`seed-<n>/`, [`seed_folder_name`]) inside the experiment
/// folder `dir`: a `run.json` (program `pvi experiment`, the config file, overrides and this
/// seed) and what `pvi learn` writes ([`write_outcome`]), so `pvi report` and `pvi eval` read it
/// as a run folder.
pub fn write_seed_folder(
    dir: &RunDir,
    config_file: &Path,
    overrides: &[String],
    config: &RunConfig,
    seed: u64,
    outcome: &RunOutcome,
) -> Result<(), OutcomeError> {
    let seed_dir = RunDir::create_fresh(&dir.path().join(seed_folder_name(seed)))?;
    seed_dir.write_record(RunRecord::now(
        "pvi experiment",
        config_file,
        overrides,
        seed,
        false,
        config,
    )?)?;
    write_outcome(&seed_dir, config, outcome)
}

/// Summarises per-seed episode rows.
pub fn summarise(
    config: &RunConfig,
    seeds: &[u64],
    runs: &[Vec<EpisodeRecord>],
) -> ExperimentSummary {
    let episodes = config.episodes.count;
    let kind = config.task.kind;
    let episodes_to_success: Vec<Option<usize>> = runs
        .iter()
        .map(|rows| rows.iter().find(|r| r.success).map(|r| r.episode))
        .collect();
    let succeeded = runs
        .iter()
        .zip(&episodes_to_success)
        .filter(|(rows, first)| match kind {
            TaskKind::MountainCar | TaskKind::Gymnasium => first.is_some(),
            TaskKind::Robotino => rows.last().is_some_and(|r| r.success),
        })
        .count();
    let final_error_m: Vec<Option<f64>> = runs
        .iter()
        .map(|rows| rows.last().and_then(|r| r.final_error_m))
        .collect();
    let mut errors: Vec<f64> = final_error_m.iter().flatten().copied().collect();
    errors.sort_by(f64::total_cmp);
    let median = (!errors.is_empty()).then(|| {
        let m = errors.len() / 2;
        if errors.len() % 2 == 1 {
            errors[m]
        } else {
            0.5 * (errors[m - 1] + errors[m])
        }
    });
    ExperimentSummary {
        task: kind,
        seeds: seeds.to_vec(),
        episodes,
        success_rate: succeeded as f64 / runs.len().max(1) as f64,
        episodes_to_success,
        successes_by_episode: (0..episodes)
            .map(|e| {
                runs.iter()
                    .filter(|rows| rows.get(e).is_some_and(|r| r.success))
                    .count()
            })
            .collect(),
        median_final_error_m: median,
        worst_final_error_m: errors.last().copied(),
        final_error_m,
        error_by_episode_m: runs
            .iter()
            .map(|rows| rows.iter().map(|r| r.final_error_m).collect())
            .collect(),
        learner_seconds: runs
            .iter()
            .map(|rows| rows.iter().map(|r| r.learner_seconds).collect())
            .collect(),
        returns: runs
            .iter()
            .map(|rows| rows.iter().map(|r| r.episode_return).collect())
            .collect(),
        seeds_in_parallel: 1,
        transitions: runs
            .first()
            .and_then(|rows| rows.last())
            .map_or(0, |r| r.transitions),
    }
}
