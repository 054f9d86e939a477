//! The learner process: collects the plant's transitions, and at each episode end fits the
//! dynamics, picks support points, runs value iteration, writes the model to disk and
//! publishes it (the policy server and the plant pick it up; a late subscriber gets the latest).

use super::{write_json, StackError};
use crate::data::transitions::Transitions;
use crate::ipc::{
    cleanup_stale_nodes, EpisodeKind, IpcNode, ModelHeader, ModelPublisher, TransitionMsg,
};
use crate::learn::{LearnStats, Learner, RunConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// The wire format code of a JSON model body.
pub const MODEL_FORMAT_JSON: u32 = 1;

/// One learning step as the learner reports it (`learner-summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LearnerStep {
    /// The episode whose data ended the step (from 1).
    pub after_episode: usize,
    /// Model version published.
    pub model_version: u64,
    /// Learner figures.
    pub transitions: usize,
    /// Support points.
    pub support_points: usize,
    /// VI sweeps.
    pub vi_sweeps: usize,
    /// Whole step, s.
    pub seconds: f64,
    /// Dynamics fit, s.
    pub fit_seconds: f64,
}

impl LearnerStep {
    fn new(after_episode: usize, version: u64, s: &LearnStats) -> Self {
        Self {
            after_episode,
            model_version: version,
            transitions: s.transitions,
            support_points: s.support_points,
            vi_sweeps: s.vi_sweeps,
            seconds: s.seconds,
            fit_seconds: s.fit_seconds,
        }
    }
}

/// What the learner reports when it stops.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct LearnerReport {
    /// Transitions received.
    pub transitions_received: usize,
    /// Invalid transitions refused.
    pub transitions_refused: usize,
    /// The learning steps.
    pub steps: Vec<LearnerStep>,
}

/// Collects transitions and learns at every episode end until `stop` is set or the last
/// episode's data is in; writes `model.json`, `transitions.csv` and `learner-summary.json`.
pub fn run_learner(
    config: &RunConfig,
    seed: u64,
    run_dir: &Path,
    stop: &AtomicBool,
) -> Result<LearnerReport, StackError> {
    let ipc = &config.stack.ipc;
    cleanup_stale_nodes(ipc)?;
    let node = IpcNode::new(ipc, "learner")?;
    let subscriber = node.transition_subscriber()?;
    let publisher = ModelPublisher::new(ipc, "learner-model")?;
    let task = config.task();
    let mut learner = Learner::new(
        task.clone(),
        crate::learn::run::learner_config_for_seed(config, seed),
    );
    let mut report = LearnerReport::default();
    let mut by_episode: BTreeMap<u32, Transitions> = BTreeMap::new();
    let mut ended: BTreeMap<u32, (u32, Instant)> = BTreeMap::new();
    let mut inbox: Vec<TransitionMsg> = Vec::with_capacity(1024);
    println!("learner: listening on `{}`", node.names().transitions);
    while !stop.load(Ordering::Relaxed) {
        match subscriber.wait(Some(Instant::now() + Duration::from_millis(100))) {
            Ok(_) => {}
            Err(crate::ipc::IpcError::Interrupted { .. }) => break,
            Err(e) => return Err(e.into()),
        }
        inbox.clear();
        let (_, bad) = subscriber.drain_transitions(&mut inbox)?;
        report.transitions_refused += bad;
        for msg in &inbox {
            let entry = by_episode
                .entry(msg.episode)
                .or_insert_with(|| Transitions::new(task.state_dim(), task.action_dim()));
            match entry.push_in_episode(msg.episode, msg.state(), msg.action(), msg.next_state()) {
                Ok(()) => report.transitions_received += 1,
                Err(e) => {
                    report.transitions_refused += 1;
                    eprintln!(
                        "learner: refused a transition of episode {}: {e}",
                        msg.episode
                    );
                }
            }
        }
        while let Some(event) = subscriber.try_receive_episode_event()? {
            if event.kind() == Some(EpisodeKind::End) {
                ended.insert(event.episode, (event.transitions, Instant::now()));
            }
        }
        // An episode is complete when all its transitions are in (or after a grace period).
        let complete: Vec<u32> = ended
            .iter()
            .filter(|(ep, (n, at))| {
                by_episode.get(ep).map_or(0, |t| t.len()) >= *n as usize
                    || at.elapsed() > Duration::from_secs(2)
            })
            .map(|(ep, _)| *ep)
            .collect();
        for ep in complete {
            ended.remove(&ep);
            let data = by_episode
                .remove(&ep)
                .unwrap_or_else(|| Transitions::new(task.state_dim(), task.action_dim()));
            learner.add(&data)?;
            let csv = run_dir.join("transitions.csv");
            learner
                .data()
                .write_csv(&csv)
                .map_err(|e| StackError::file(&csv, e))?;
            let next = ep as usize + 1;
            if next >= config.episodes.count || next < config.episodes.random {
                continue;
            }
            println!(
                "learner: learning from {} transitions after episode {next} …",
                learner.data().len()
            );
            let (model, stats) = learner.learn()?;
            let path = run_dir.join("model.json");
            model
                .save_json(&path)
                .map_err(|e| StackError::file(&path, e))?;
            let body = model.to_json_bytes();
            let header = ModelHeader::for_body(model.version, MODEL_FORMAT_JSON, &body)
                .with_dims(task.state_dim() as u32, task.action_dim() as u32)
                .with_episode(ep);
            publisher.publish(header, &body)?;
            println!(
                "learner: published model version {} ({} support points, {} VI sweeps, {:.2} s)",
                model.version, stats.support_points, stats.vi_sweeps, stats.seconds
            );
            report
                .steps
                .push(LearnerStep::new(next, model.version, &stats));
            write_json(&run_dir.join("learner-summary.json"), &report)?;
        }
    }
    write_json(&run_dir.join("learner-summary.json"), &report)?;
    Ok(report)
}
