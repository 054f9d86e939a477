//! Many seeds of one learning run, summarised the way the paper reports results: success rate,
//! episodes to success, final errors and learner time.

use super::record::EpisodeRecord;
use super::run::{learn, RunConfig, RunError};
use super::task::TaskKind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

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

/// Runs `seeds`, at most `jobs` at a time (each seed's learner still uses every core), calls
/// `on_seed_done` as each seed finishes, and summarises them in seed order.
pub fn run_experiment(
    config: &RunConfig,
    seeds: &[u64],
    jobs: usize,
    on_seed_done: impl Fn(u64, &[EpisodeRecord]) + Sync,
) -> Result<ExperimentSummary, RunError> {
    let jobs = jobs.max(1);
    let mut runs: Vec<Vec<EpisodeRecord>> = Vec::with_capacity(seeds.len());
    for group in seeds.chunks(jobs) {
        let done: Vec<Vec<EpisodeRecord>> = group
            .par_iter()
            .map(|seed| {
                let rows = learn(config, *seed, |_| {})?.rows;
                on_seed_done(*seed, &rows);
                Ok(rows)
            })
            .collect::<Result<_, RunError>>()?;
        runs.extend(done);
    }
    let mut summary = summarise(config, seeds, &runs);
    summary.seeds_in_parallel = jobs.min(seeds.len()).max(1);
    Ok(summary)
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
            TaskKind::MountainCar => first.is_some(),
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
