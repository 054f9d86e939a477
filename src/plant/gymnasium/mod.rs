//! Any Gymnasium environment as a plant (`plant.backend = "gymnasium"`).
//!
//! The plant starts `python/gym_bridge.py` (embedded in the binary) with the configured
//! interpreter, and exchanges reset and step requests with it over iceoryx2 services it creates
//! (the bridge opens them with iceoryx2's Python bindings). The plant keeps the control loop,
//! deadlines, safe action and transitions; the bridge only resets and steps the environment.
//!
//! - [`GymnasiumConfig`]: the `[plant.gymnasium]` table.
//! - [`describe`]: asks the bridge for the environment's spaces ([`GymSpaces`]) without opening
//!   a channel; the config loader records them in the run's resolved config.
//! - [`GymnasiumPlant`]: the plant, one bridge process per plant.

mod bridge;
pub mod messages;
mod process;

pub use bridge::GymnasiumPlant;

use serde::{Deserialize, Serialize};
use std::time::Duration;

/// The bridge script, run with `python -c` so that an installed binary needs no repo checkout.
pub const BRIDGE_SCRIPT: &str = include_str!("../../../python/gym_bridge.py");

/// The pinned install line of the bridge's Python packages (the README gives it too).
pub const INSTALL_LINE: &str = "pip install -r python/requirements-gym.txt";

/// The `[plant.gymnasium]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymnasiumConfig {
    /// A registered environment id (`Pendulum-v1`), or `module:Id` to import `module` first
    /// (from the working directory or `PYTHONPATH`) so that it registers `Id`.
    #[serde(default)]
    pub env: String,
    /// Keyword arguments of `gymnasium.make` (a table).
    #[serde(default)]
    pub kwargs: serde_json::Map<String, serde_json::Value>,
    /// The Python interpreter that has the bridge's packages (default `python3`).
    #[serde(default = "default_python")]
    pub python: String,
    /// Folders put in front of the bridge's `PYTHONPATH`: where the module of a `module:Id`
    /// environment lives.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub python_path: Vec<std::path::PathBuf>,
    /// Set as the environment's `unwrapped.state` after every reset (for an environment that
    /// starts at random, e.g. `[3.14159, 0.0]` hangs the pendulum down at rest).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_state: Option<Vec<f64>>,
    /// Added to the run seed for the first `reset(seed=…)` of the run; later resets continue
    /// the environment's random stream, as Gymnasium intends.
    #[serde(default)]
    pub seed: u64,
    /// What the plant sees once the environment ends its episode (`terminated` or its time
    /// limit) before the task's decisions are done.
    #[serde(default)]
    pub on_end: OnEnd,
    /// Longest wait for one reply of the bridge, seconds.
    #[serde(default = "default_step_timeout")]
    pub step_timeout_s: f64,
    /// Longest wait for the bridge to start (Python, Gymnasium and the environment), seconds.
    #[serde(default = "default_start_timeout")]
    pub start_timeout_s: f64,
    /// The environment's spaces, filled in when the config is loaded (a user does not write
    /// them); the plant refuses an environment whose spaces differ.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spaces: Option<GymSpaces>,
}

fn default_python() -> String {
    "python3".into()
}
fn default_step_timeout() -> f64 {
    10.0
}
fn default_start_timeout() -> f64 {
    60.0
}

impl Default for GymnasiumConfig {
    fn default() -> Self {
        Self {
            env: String::new(),
            kwargs: Default::default(),
            python: default_python(),
            python_path: Vec::new(),
            initial_state: None,
            seed: 0,
            on_end: OnEnd::default(),
            step_timeout_s: default_step_timeout(),
            start_timeout_s: default_start_timeout(),
            spaces: None,
        }
    }
}

impl GymnasiumConfig {
    /// The control rate of the environment's own time step (its `dt`), else one tick per
    /// second.
    pub fn default_control_hz(&self) -> f64 {
        self.spaces
            .as_ref()
            .and_then(|s| s.step_seconds)
            .map_or(1.0, |dt| 1.0 / dt)
    }

    /// The longest wait for one reply.
    pub fn step_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.step_timeout_s)
    }
    /// The longest wait for the bridge to start.
    pub fn start_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.start_timeout_s)
    }
}

/// What the plant sees after the environment ends its episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OnEnd {
    /// Its last state holds (absorbing, reward 0) until the next reset.
    #[default]
    Hold,
    /// The environment keeps stepping (for one, like the mountain car, whose dynamics go on
    /// past its goal; Gymnasium may warn once).
    Continue,
}

impl OnEnd {
    pub(crate) fn as_arg(self) -> &'static str {
        match self {
            OnEnd::Hold => "hold",
            OnEnd::Continue => "continue",
        }
    }
}

/// A flat `Box` space: its length and bounds (`None` for an infinite bound).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpace {
    /// Number of entries.
    pub dim: usize,
    /// Lower bounds.
    pub low: Vec<Option<f64>>,
    /// Upper bounds.
    pub high: Vec<Option<f64>>,
}

impl BoxSpace {
    /// The bounds as numbers, or the first infinite one's index.
    pub fn finite_bounds(&self) -> Result<(Vec<f64>, Vec<f64>), usize> {
        let mut lo = Vec::with_capacity(self.dim);
        let mut hi = Vec::with_capacity(self.dim);
        for i in 0..self.dim {
            match (
                self.low.get(i).copied().flatten(),
                self.high.get(i).copied().flatten(),
            ) {
                (Some(l), Some(h)) => {
                    lo.push(l);
                    hi.push(h);
                }
                _ => return Err(i),
            }
        }
        Ok((lo, hi))
    }
}

/// What the bridge reports of an environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GymSpaces {
    /// The observation space.
    pub observation: BoxSpace,
    /// The action space.
    pub action: BoxSpace,
    /// The environment's time step (`dt` or `tau`), seconds, where it has one.
    pub step_seconds: Option<f64>,
    /// The environment's own episode limit (its `TimeLimit`), steps.
    pub max_episode_steps: Option<u64>,
}

/// What went wrong with a Gymnasium environment or its bridge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GymErrorKind {
    /// The interpreter cannot be started.
    NoPython,
    /// Gymnasium (or iceoryx2) is not installed for the interpreter.
    MissingPackage,
    /// The environment id is not registered, or its module cannot be imported.
    UnknownEnv,
    /// The action space is not a continuous `Box`.
    DiscreteAction,
    /// The observation space is not a flat `Box`.
    BadObservation,
    /// The action space is a `Box` PVI cannot use (not flat, too long, unbounded).
    BadAction,
    /// The environment raised.
    EnvError,
    /// The bridge said something the plant does not understand, or the other way round.
    Protocol,
    /// The bridge process exited.
    Died,
    /// The bridge did not answer in time.
    Timeout,
}

impl GymErrorKind {
    fn from_bridge(kind: &str) -> Self {
        match kind {
            "missing-package" => Self::MissingPackage,
            "unknown-env" => Self::UnknownEnv,
            "discrete-action" => Self::DiscreteAction,
            "bad-observation" => Self::BadObservation,
            "bad-action" => Self::BadAction,
            "env-error" => Self::EnvError,
            _ => Self::Protocol,
        }
    }
}

/// An error of a Gymnasium environment or its bridge, with what the user can do about it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{message}")]
pub struct GymError {
    /// What kind of failure.
    pub kind: GymErrorKind,
    /// The full explanation.
    pub message: String,
}

impl GymError {
    fn new(kind: GymErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl From<GymError> for crate::plant::PlantError {
    fn from(e: GymError) -> Self {
        crate::plant::PlantError::Backend(e.message)
    }
}

/// The environment's spaces, from a `--describe` run of the bridge (no channel opened).
pub fn describe(config: &GymnasiumConfig) -> Result<GymSpaces, GymError> {
    let mut bridge = process::BridgeProcess::spawn(config, None)?;
    let spaces = bridge.handshake(config.start_timeout())?;
    bridge.reap();
    Ok(spaces)
}

/// The spaces of `found` against those the config recorded (`expected`), or why they differ.
pub(crate) fn check_same_spaces(expected: &GymSpaces, found: &GymSpaces) -> Result<(), GymError> {
    if expected == found {
        return Ok(());
    }
    Err(GymError::new(
        GymErrorKind::Protocol,
        format!(
            "the environment's spaces changed since the config was loaded: recorded {}, the bridge reports {}",
            serde_json::to_string(expected).unwrap_or_default(),
            serde_json::to_string(found).unwrap_or_default()
        ),
    ))
}
