//! One episode on a plant: observe, decide, hold the action for `decision_every` ticks, record
//! the transition, until the episode's decisions are used up.

use super::task::Task;
use crate::controller::{ActionSource, Controller};
use crate::data::transitions::Transitions;
use crate::plant::{Plant, PlantError};
use serde::Serialize;

/// What an episode produced and how it is judged.
#[derive(Debug, Clone)]
pub struct EpisodeResult {
    /// The transitions, tagged with the episode number.
    pub transitions: Transitions,
    /// Sum of the rewards of the next states.
    pub episode_return: f64,
    /// Robot: distance of the true final position from the goal, metres.
    pub final_error_m: Option<f64>,
    /// Mountain car: whether `x ≥ 0.45` was reached at any tick.
    pub reached_goal: bool,
    /// The true final observation (the last one seen, in a cut episode).
    pub final_truth: Vec<f64>,
    /// Decisions where the controller fell back to the safe action.
    pub safe_fallbacks: usize,
    /// Why the episode was cut short: the robot became unavailable
    /// ([`PlantError::Unavailable`]). The transitions are those made until then, the final
    /// error and truth are not known, and the caller waits for the robot
    /// ([`Plant::wait_available`]) before the next episode.
    pub cut: Option<String>,
}

/// Per-episode figures, as printed and written to the run folder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeRow {
    /// Episode number, from 1 (the first is the random one).
    pub episode: usize,
    /// Transitions in the data set after this episode.
    pub transitions: usize,
    /// Support points of the model that drove this episode (0 for random episodes).
    pub support_points: usize,
    /// VI sweeps of that model.
    pub vi_sweeps: usize,
    /// Learner seconds spent producing that model.
    pub learner_seconds: f64,
    /// Episode return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Robot: final position error, metres.
    pub final_error_m: Option<f64>,
    /// Whether the episode met the task's success criterion.
    pub success: bool,
}

/// Runs one episode of `task` on `plant` with `controller`. A robot that becomes unavailable
/// ends the episode where it got ([`EpisodeResult::cut`]; at the reset: with no transition).
pub fn run_episode(
    plant: &mut dyn Plant,
    task: &Task,
    controller: &mut Controller,
    episode: u32,
) -> Result<EpisodeResult, PlantError> {
    let spec = plant.spec().clone();
    let (ds, da) = (task.state_dim(), task.action_dim());
    let mut observation = vec![0.0; spec.state_dim];
    let mut truth = vec![0.0; spec.state_dim];
    let (mut state, mut next) = (vec![0.0; ds], vec![0.0; ds]);
    let mut action = vec![0.0; da];
    let mut transitions = Transitions::new(ds, da);
    let mut episode_return = 0.0;
    let mut reached_goal = false;
    let mut safe_fallbacks = 0;
    let unavailable = |reason: String| EpisodeResult {
        transitions: Transitions::new(ds, da),
        episode_return: 0.0,
        final_error_m: None,
        reached_goal: false,
        final_truth: Vec::new(),
        safe_fallbacks: 0,
        cut: Some(reason),
    };
    match plant.reset() {
        Ok(()) => {}
        Err(PlantError::Unavailable(reason)) => return Ok(unavailable(reason)),
        Err(e) => return Err(e),
    }
    controller.reset_episode();
    plant.observe(&mut observation)?;
    task.state_of(&observation, &mut state);
    let mut cut = None;
    'decisions: for step in 0..task.decisions {
        let decision = controller.act(&state, step, &mut action);
        if decision.source == ActionSource::Safe {
            safe_fallbacks += 1;
        }
        let held = plant.apply(&action).and_then(|()| {
            for _ in 0..task.decision_every {
                plant.tick()?;
                plant.ground_truth(&mut truth)?;
                reached_goal |= task.at_goal(&truth);
            }
            plant.observe(&mut observation)
        });
        match held {
            Ok(()) => {}
            Err(PlantError::Unavailable(reason)) => {
                cut = Some(reason);
                break 'decisions;
            }
            Err(e) => return Err(e),
        }
        task.state_of(&observation, &mut next);
        transitions
            .push_in_episode(episode, &state, &action, &next)
            .map_err(|e| PlantError::Backend(format!("observation rejected: {e}")))?;
        episode_return += task.reward_of(&next);
        state.copy_from_slice(&next);
    }
    if cut.is_none() {
        match plant.ground_truth(&mut truth) {
            Ok(()) => {}
            Err(PlantError::Unavailable(reason)) => cut = Some(reason),
            Err(e) => return Err(e),
        }
    }
    let final_error_m = if cut.is_some() {
        None
    } else {
        task.position_error(&truth)
    };
    Ok(EpisodeResult {
        transitions,
        episode_return,
        final_error_m,
        reached_goal,
        final_truth: truth,
        safe_fallbacks,
        cut,
    })
}
