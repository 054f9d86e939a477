//! The plant interface, and its backends: simulators and hardware bridges behind one trait.
//!
//! A plant is driven tick by tick at its control rate. The runtime (in-process learner or the
//! plant process) decides when to tick and when to ask for a new action; the backend only knows
//! how to apply a command, advance one control period, and report its state.

pub mod gymnasium;
pub mod mountain_car;
pub mod robotino;

use std::sync::atomic::AtomicBool;
use std::time::Duration;
use thiserror::Error;

/// Static facts about a plant: dimensions, action box and control period.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantSpec {
    /// Length of the observation vector [`Plant::observe`] writes.
    pub state_dim: usize,
    /// Length of the action vector [`Plant::apply`] takes.
    pub action_dim: usize,
    /// Lower action bounds, one per action dimension.
    pub action_lo: Vec<f64>,
    /// Upper action bounds, one per action dimension.
    pub action_hi: Vec<f64>,
    /// Duration of one control tick in seconds.
    pub tick_seconds: f64,
    /// Whether [`Plant::tick`] itself waits for the next control period (a hardware bridge in
    /// real time): a runtime then does not pace the loop a second time.
    pub self_paced: bool,
    /// Names of the observation entries, for logs and CSV headers.
    pub state_names: Vec<String>,
}

/// Why a plant could not do what it was asked.
#[derive(Debug, Error)]
pub enum PlantError {
    /// The action had the wrong length or a non-finite entry.
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// The backend (hardware link, remote simulator) failed.
    #[error("plant backend failed: {0}")]
    Backend(String),
    /// The robot does not answer (connection refused, timed out or lost, also after the
    /// backend's bounded retry): it stopped on its own watchdog, and the backend sent zero
    /// velocity where it could. The episode cannot go on, but the run can, once
    /// [`Plant::wait_available`] reports the robot back.
    #[error("robot unavailable: {0}")]
    Unavailable(String),
}

/// How the runtime's messages name a plant that stopped answering ([`PlantError::Unavailable`])
/// and what [`Plant::wait_available`] did once it was back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnavailableWords {
    /// What stopped answering, e.g. `"the robot"`.
    pub subject: &'static str,
    /// What was done on its return, e.g. `"zero velocity sent"`.
    pub on_return: &'static str,
}

impl UnavailableWords {
    /// A robot behind a hardware bridge.
    pub const ROBOT: Self = Self {
        subject: "the robot",
        on_return: "zero velocity sent",
    };
}

/// A controllable system: simulator or hardware bridge.
pub trait Plant: Send {
    /// Dimensions, action box and control period.
    fn spec(&self) -> &PlantSpec;
    /// Starts an episode and returns with the plant at rest at its start state.
    fn reset(&mut self) -> Result<(), PlantError>;
    /// Sets the command applied from now on (held until the next call).
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError>;
    /// Advances one control period (a simulator integrates; a bridge keeps its command alive).
    fn tick(&mut self) -> Result<(), PlantError>;
    /// Writes the current observation into `out` (length `spec().state_dim`).
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError>;
    /// Writes the noise-free observation where the backend knows it (a simulator's true
    /// state); a hardware bridge reports its measurement. Results are judged on this.
    fn ground_truth(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        self.observe(out)
    }
    /// After [`PlantError::Unavailable`]: waits until the robot answers again (polling with a
    /// bounded back-off, up to the backend's give-up time, or until `stop` is set), sends it zero
    /// velocity as its first command and returns how long it waited. The next
    /// [`Plant::reset`] starts an episode from where the robot stands. A backend that never
    /// reports the condition cannot wait for it: the default is an error.
    fn wait_available(&mut self, stop: &AtomicBool) -> Result<Duration, PlantError> {
        let _ = stop;
        Err(PlantError::Backend(
            "this plant backend cannot wait for an unavailable plant".into(),
        ))
    }
    /// The plant's own reward of the last tick, where it has one (a Gymnasium environment's):
    /// recorded beside the task's reward for comparison, never learned from.
    fn env_reward(&self) -> Option<f64> {
        None
    }
    /// How messages name this plant when it is unavailable (default: a robot).
    fn unavailable_words(&self) -> UnavailableWords {
        UnavailableWords::ROBOT
    }
    /// The action that brings the plant to a safe stop.
    fn safe_action(&self, out: &mut [f64]) {
        out.iter_mut().for_each(|a| *a = 0.0);
    }
}
