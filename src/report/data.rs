//! What a report shows, read from a folder: a run folder of `pvi learn` or `pvi run` (its
//! `run.json`, episode records, `transitions.csv` and `.hgrm` files) or an experiment folder of
//! `pvi experiment` (its `run.json`, `experiment.json` and one run folder per seed).

use super::hgrm::{read_hgrm, PercentileCurve};
use super::ReportError;
use crate::data::transitions::read_csv;
use crate::learn::{EpisodeRecord, ExperimentSummary, RunConfig, Task};
use crate::run_dir::{read_json, seed_folder_name, RunFile, RunRecord};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The states and actions of one episode, as `transitions.csv` holds them: the state at each
/// decision, then the last transition's next state (per-tick detail is not in the file).
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Episode number, from 1 (as in every file).
    pub episode: usize,
    /// The learning state at each decision and, last, the final next state: one more entry than
    /// `actions`.
    pub states: Vec<Vec<f64>>,
    /// The action applied at each decision.
    pub actions: Vec<Vec<f64>>,
}

/// A run folder, read.
#[derive(Debug, Clone)]
pub struct RunData {
    /// The folder.
    pub dir: PathBuf,
    /// Its `run.json`.
    pub record: RunRecord,
    /// The resolved config `run.json` records.
    pub config: RunConfig,
    /// The task that config resolves to (kind, goal, success radius, state and action names).
    pub task: Task,
    /// One record per episode (`episodes.json` of `pvi learn`, `summary.json` of `pvi run`).
    pub episodes: Vec<EpisodeRecord>,
    /// One trajectory per episode in `transitions.csv`, in episode order (empty without it).
    pub trajectories: Vec<Trajectory>,
    /// The `.hgrm` files present, in [`RunFile::HISTOGRAMS`] order.
    pub latency: Vec<(RunFile, PercentileCurve)>,
}

/// An experiment folder, read.
#[derive(Debug, Clone)]
pub struct ExperimentData {
    /// The folder.
    pub dir: PathBuf,
    /// Its `run.json` (what produced the experiment).
    pub record: RunRecord,
    /// The resolved config `run.json` records.
    pub config: RunConfig,
    /// The task that config resolves to.
    pub task: Task,
    /// `experiment.json`: the summary over the seeds.
    pub summary: ExperimentSummary,
    /// The run folder of every seed the summary names, in its order.
    pub seeds: Vec<RunData>,
}

/// A folder a report can be made of.
#[derive(Debug, Clone)]
pub enum Folder {
    /// A run folder of `pvi learn` or `pvi run`.
    Run(Box<RunData>),
    /// An experiment folder of `pvi experiment`.
    Experiment(Box<ExperimentData>),
}

impl Folder {
    /// Reads the folder at `dir`: an experiment folder if it holds `experiment.json`, a run
    /// folder otherwise.
    pub fn load(dir: &Path) -> Result<Self, ReportError> {
        if !dir.is_dir() {
            return Err(ReportError::NotAFolder {
                path: dir.to_path_buf(),
                reason: "it does not exist or is not a folder".into(),
            });
        }
        if dir.join(RunFile::ExperimentSummary.name()).is_file() {
            ExperimentData::load(dir).map(|e| Folder::Experiment(Box::new(e)))
        } else {
            RunData::load(dir).map(|r| Folder::Run(Box::new(r)))
        }
    }
}

/// `summary.json` of `pvi run`: the part a report reads.
#[derive(Deserialize)]
struct StackSummary {
    episodes: Vec<EpisodeRecord>,
}

/// `run.json` of `dir` and the config and task it records.
fn read_record(dir: &Path) -> Result<(RunRecord, RunConfig, Task), ReportError> {
    let path = dir.join(RunFile::Record.name());
    let record: RunRecord = read_json(&path)?.ok_or_else(|| ReportError::NotAFolder {
        path: dir.to_path_buf(),
        reason: format!(
            "no {}: not a folder of pvi learn, pvi run or pvi experiment",
            RunFile::Record.name()
        ),
    })?;
    let config: RunConfig =
        serde_json::from_value(record.config.clone()).map_err(|e| ReportError::Data {
            path: path.clone(),
            reason: format!("its config: {e}"),
        })?;
    let task = config.task();
    Ok((record, config, task))
}

impl RunData {
    /// Reads the run folder at `dir`: `run.json` must be there, and the episode records
    /// (`episodes.json`, or `summary.json` of `pvi run`); `transitions.csv` and the `.hgrm`
    /// files are read when present.
    pub fn load(dir: &Path) -> Result<Self, ReportError> {
        let (record, config, task) = read_record(dir)?;
        let episodes = match read_json::<Vec<EpisodeRecord>>(&dir.join(RunFile::Episodes.name()))? {
            Some(rows) => rows,
            None => {
                read_json::<StackSummary>(&dir.join(RunFile::Summary.name()))?
                    .ok_or_else(|| ReportError::Data {
                        path: dir.to_path_buf(),
                        reason: format!(
                            "no episode records: neither {} nor {}",
                            RunFile::Episodes.name(),
                            RunFile::Summary.name()
                        ),
                    })?
                    .episodes
            }
        };
        let csv = dir.join(RunFile::Transitions.name());
        let trajectories = if csv.is_file() {
            read_trajectories(&csv, &task)?
        } else {
            Vec::new()
        };
        let mut latency = Vec::new();
        for file in RunFile::HISTOGRAMS {
            let path = dir.join(file.name());
            if path.is_file() {
                latency.push((file, read_hgrm(&path)?));
            }
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            record,
            config,
            task,
            episodes,
            trajectories,
            latency,
        })
    }
}

impl ExperimentData {
    /// Reads the experiment folder at `dir`: `run.json`, `experiment.json` and the run folder
    /// of each seed it names (`seed-<n>/`).
    pub fn load(dir: &Path) -> Result<Self, ReportError> {
        let (record, config, task) = read_record(dir)?;
        let path = dir.join(RunFile::ExperimentSummary.name());
        let summary: ExperimentSummary = read_json(&path)?.ok_or_else(|| ReportError::Data {
            path: path.clone(),
            reason: "missing".into(),
        })?;
        let seeds = summary
            .seeds
            .iter()
            .map(|seed| RunData::load(&dir.join(seed_folder_name(*seed))))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            dir: dir.to_path_buf(),
            record,
            config,
            task,
            summary,
            seeds,
        })
    }

    /// What tells this experiment from another of the same config: the task (the robot's
    /// direction and distance, or the car) and the `--set` overrides, e.g.
    /// `robotino forward 1 m, task.decisions=12`.
    pub fn variant(&self) -> String {
        let mut label = match self.task.kind {
            crate::learn::TaskKind::MountainCar => "mountain car".to_string(),
            crate::learn::TaskKind::Gymnasium => {
                format!("gymnasium {}", self.config.plant.gymnasium.env)
            }
            crate::learn::TaskKind::Robotino => {
                let t = &self.config.task;
                let direction = serde_json::to_value(t.direction())
                    .ok()
                    .and_then(|v| v.as_str().map(str::to_string))
                    .unwrap_or_default();
                format!("robot {direction} {} m", t.distance_m())
            }
        };
        for o in &self.record.overrides {
            if !o.starts_with("task.direction=") {
                label.push_str(", ");
                label.push_str(o);
            }
        }
        label
    }
}

/// The trajectories of `transitions.csv` at `path`: consecutive rows of one episode form one,
/// in file order.
fn read_trajectories(path: &Path, task: &Task) -> Result<Vec<Trajectory>, ReportError> {
    let data = read_csv(path).map_err(|e| ReportError::Data {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    if data.state_dim() != task.state_dim() || data.action_dim() != task.action_dim() {
        return Err(ReportError::Data {
            path: path.to_path_buf(),
            reason: format!(
                "{} state and {} action columns, but the run's task has {} and {}",
                data.state_dim(),
                data.action_dim(),
                task.state_dim(),
                task.action_dim()
            ),
        });
    }
    let mut out: Vec<Trajectory> = Vec::new();
    for (i, t) in data.iter().enumerate() {
        // Stored from 0; every file counts from 1.
        let episode = t.episode as usize + 1;
        let continues = i > 0 && data.episode(i - 1) == t.episode;
        if !continues {
            out.push(Trajectory {
                episode,
                states: Vec::new(),
                actions: Vec::new(),
            });
        }
        let current = out.last_mut().expect("pushed above");
        if continues {
            // The state of this decision replaces the previous next state.
            current.states.pop();
        }
        current.states.push(t.state.to_vec());
        current.actions.push(t.action.to_vec());
        current.states.push(t.next_state.to_vec());
    }
    Ok(out)
}
