//! The benchmark tasks: which plant, which part of its observation is the learning state, the
//! reward, the action box, the state box support points are spread over, and how a run is judged.

use crate::config::{check_range, ensure, ValidationError};
use crate::data::transitions::{Transitions, TransitionsError};
use crate::model::{PrecisionTerm, RewardSpec};
use crate::plant::mountain_car::{GOAL_POSITION, MAX_POSITION, MAX_SPEED, MIN_POSITION};
use crate::policy::ActionBox;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The default of `episodes.success_error_m`, metres.
pub const DEFAULT_SUCCESS_ERROR_M: f64 = 0.02;

/// Which benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskKind {
    /// Gymnasium's `MountainCarContinuous-v0`: reach `x ≥ 0.45` and stay on the slope.
    MountainCar,
    /// Omni-drive robot (Robotino 3): translate by a distance in one direction.
    Robotino,
    /// A Gymnasium environment (`plant.backend = "gymnasium"`): the saturating reward over
    /// chosen observation entries, success as the config defines it.
    Gymnasium,
}

impl TaskKind {
    /// The kind as the config spells it (`task.kind`).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::MountainCar => "mountain-car",
            TaskKind::Robotino => "robotino",
            TaskKind::Gymnasium => "gymnasium",
        }
    }
}

/// The first of `keys` (a name, the task kind it belongs to, whether it is given) that is given
/// but belongs to another kind than `kind`, with the kind it belongs to.
pub fn foreign_key<'a>(
    kind: TaskKind,
    keys: &[(&'a str, TaskKind, bool)],
) -> Option<(&'a str, TaskKind)> {
    keys.iter()
        .find(|(_, owner, given)| *given && *owner != kind)
        .map(|(name, owner, _)| (*name, *owner))
}

/// Direction of the robot's translation, in the frame of its start pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Direction {
    /// +x.
    Forward,
    /// −x.
    Backward,
    /// +y.
    Left,
    /// −y.
    Right,
}

impl Direction {
    /// Unit vector of the direction in the start frame.
    pub fn unit(self) -> [f64; 2] {
        match self {
            Direction::Forward => [1.0, 0.0],
            Direction::Backward => [-1.0, 0.0],
            Direction::Left => [0.0, 1.0],
            Direction::Right => [0.0, -1.0],
        }
    }
}

/// When a Gymnasium episode succeeds: one observation entry beyond a threshold, at some tick or
/// over the episode's last seconds (`[task.success]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuccessRule {
    /// Index into the observation.
    pub observation: usize,
    /// The entry must be at least this…
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub above: Option<f64>,
    /// …or at most this (give one of the two).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub below: Option<f64>,
    /// Held over the episode's last this many seconds (absent: reached at any tick, as the
    /// mountain car's goal).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_last_s: Option<f64>,
}

impl SuccessRule {
    /// Whether an observation meets the threshold.
    pub fn holds(&self, observation: &[f64]) -> bool {
        let Some(v) = observation.get(self.observation) else {
            return false;
        };
        self.above.is_none_or(|a| *v >= a) && self.below.is_none_or(|b| *v <= b)
    }
}

/// What the robot's learning state holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RobotState {
    /// `(x, y, θ)`: the paper's state. Motor lag makes it non-Markov.
    Pose,
    /// `(x, y, θ, vx, vy, ω)`: pose plus the body velocity the odometry reports (SPEC §9).
    PoseVelocity,
}

/// The `[task]` table: which benchmark and its reward and timing.
///
/// Keys that belong to one kind (the robot's `direction`, `distance_m`, `state`, the reward
/// weights and the spread box; the car's `goal_x`) are options: absent means the kind's default
/// ([`TaskConfig::with_defaults`] fills them in), and [`TaskConfig::validate`] refuses one given
/// for the other kind, naming it. A recorded config (`run.json`) is read without that check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskConfig {
    /// `"mountain-car"` or `"robotino"`.
    pub kind: TaskKind,
    /// Robot: direction of the translation (default forward).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub direction: Option<Direction>,
    /// Robot: length of the translation, metres (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub distance_m: Option<f64>,
    /// Robot: what the learning state holds (default pose and velocity).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state: Option<RobotState>,
    /// Robot: reward weight of the heading error against the position error (0 ignores θ;
    /// default 0.5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub theta_weight: Option<f64>,
    /// Robot with `state = "pose-velocity"`: reward weight of the body velocity (rewards
    /// arriving at rest; 0 ignores the velocity; default 0.25).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_weight: Option<f64>,
    /// Mountain car: the goal position of the reward (the episode succeeds at `x ≥ 0.45`;
    /// default the track's end).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal_x: Option<f64>,
    /// Cost width `c` of the saturating reward (default 0.25 for the robot, 0.15 for the car).
    pub cost_width: Option<f64>,
    /// Width of a narrower bump mixed into the reward (none by default): it is steep where the
    /// wide one is flat, near the goal.
    #[serde(default)]
    pub precision_cost_width: Option<f64>,
    /// Share of the narrow bump in the reward (the wide one has the rest), in `(0, 1)`.
    #[serde(default = "default_precision_share")]
    pub precision_share: f64,
    /// Robot with `state = "pose-velocity"`: the body speeds the support points are spread
    /// over, along the direction of the goal, `[lowest, highest]` (m/s; negative is away from
    /// the goal; default `[-0.4, 0.8]`). The learner spreads a fixed number of points over the
    /// state box: a box no wider than the motions the task needs holds them denser where the
    /// plan has to be precise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_speed_mps: Option<[f64; 2]>,
    /// Robot with `state = "pose-velocity"`: the body speed across the direction of the goal the
    /// support points are spread over, `±` this (m/s; default 0.4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_lateral_speed_mps: Option<f64>,
    /// Robot with `state = "pose-velocity"`: the turn rate the support points are spread over,
    /// `±` this (rad/s; default 0.8).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_turn_rate_radps: Option<f64>,
    /// Gymnasium: the observation entries that form the learning state (default all).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_dims: Option<Vec<usize>>,
    /// Gymnasium: the observation entries among `state_dims` that are angles (radians). Each
    /// enters the learning state as its cosine and sine, so that the reward, the dynamics and
    /// the value see the angle wrapped: the reward's squared distance on it is
    /// `w² (2 − 2 cos(θ − θ_goal))` (≈ `w² (θ − θ_goal)²` near the goal), smooth across ±π, and
    /// its expectation stays in closed form. `goal`, `weights`, `spread_*` and `start_state` give
    /// one number for it (an angle; its spread is the whole circle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_dims: Option<Vec<usize>>,
    /// Gymnasium: the goal of the saturating reward, one entry per learning-state entry.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<Vec<f64>>,
    /// Gymnasium: the reward's weight per learning-state entry (0 drops it; default 1 each).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<f64>>,
    /// Gymnasium: the lower corner of the box support points are spread over, per
    /// learning-state entry (default the observation space's bounds, which must then be finite).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_low: Option<Vec<f64>>,
    /// Gymnasium: the upper corner of that box.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spread_high: Option<Vec<f64>>,
    /// Gymnasium: the learning state model rollouts start from (default the spread box's
    /// centre).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_state: Option<Vec<f64>>,
    /// Gymnasium: when an episode succeeds (absent: never; the returns still compare).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<SuccessRule>,
    /// Decisions (transitions) per episode.
    pub decisions: usize,
    /// Plant ticks per decision: the action is held this long (the mountain car's action repeat).
    pub decision_every: usize,
}

/// The robot's task keys when absent.
const ROBOT_DEFAULTS: RobotKeys = RobotKeys {
    direction: Direction::Forward,
    distance_m: 1.0,
    state: RobotState::PoseVelocity,
    theta_weight: 0.5,
    velocity_weight: 0.25,
    spread_speed_mps: [-0.4, 0.8],
    spread_lateral_speed_mps: 0.4,
    spread_turn_rate_radps: 0.8,
};

/// The robot-only keys of a [`TaskConfig`], resolved.
#[derive(Debug, Clone, Copy)]
struct RobotKeys {
    direction: Direction,
    distance_m: f64,
    state: RobotState,
    theta_weight: f64,
    velocity_weight: f64,
    spread_speed_mps: [f64; 2],
    spread_lateral_speed_mps: f64,
    spread_turn_rate_radps: f64,
}

fn default_precision_share() -> f64 {
    0.5
}

impl TaskConfig {
    /// The robot's direction (its default when absent).
    pub fn direction(&self) -> Direction {
        self.robot().direction
    }

    /// The robot's translation length, metres.
    pub fn distance_m(&self) -> f64 {
        self.robot().distance_m
    }

    /// The robot's keys, each given or its default.
    fn robot(&self) -> RobotKeys {
        let d = ROBOT_DEFAULTS;
        RobotKeys {
            direction: self.direction.unwrap_or(d.direction),
            distance_m: self.distance_m.unwrap_or(d.distance_m),
            state: self.state.unwrap_or(d.state),
            theta_weight: self.theta_weight.unwrap_or(d.theta_weight),
            velocity_weight: self.velocity_weight.unwrap_or(d.velocity_weight),
            spread_speed_mps: self.spread_speed_mps.unwrap_or(d.spread_speed_mps),
            spread_lateral_speed_mps: self
                .spread_lateral_speed_mps
                .unwrap_or(d.spread_lateral_speed_mps),
            spread_turn_rate_radps: self
                .spread_turn_rate_radps
                .unwrap_or(d.spread_turn_rate_radps),
        }
    }

    /// The narrow bump of the reward, if `precision_cost_width` is given.
    fn precision_term(&self) -> Option<PrecisionTerm> {
        self.precision_cost_width.map(|w| PrecisionTerm {
            cost_width: w,
            share: self.precision_share,
        })
    }

    /// The car's goal position (its default when absent).
    fn goal_x(&self) -> f64 {
        self.goal_x.unwrap_or(MAX_POSITION)
    }

    /// Gymnasium: fills in the keys the environment's observation space gives (the state
    /// entries, weights, spread box and start state), or names the one it cannot.
    pub fn resolve_gymnasium(
        &mut self,
        observation: &crate::plant::gymnasium::BoxSpace,
    ) -> Result<(), ValidationError> {
        if self.kind != TaskKind::Gymnasium {
            return Ok(());
        }
        let dims = self
            .state_dims
            .get_or_insert_with(|| (0..observation.dim).collect())
            .clone();
        for (i, &d) in dims.iter().enumerate() {
            ensure(d < observation.dim, "state_dims", || {
                format!(
                    "entry {i} is {d}: must index the observation, which has {} entries",
                    observation.dim
                )
            })?;
        }
        if self.weights.is_none() {
            self.weights = Some(vec![1.0; dims.len()]);
        }
        let angles = self.angle_dims.clone().unwrap_or_default();
        for (key, slot, bounds) in [
            ("spread_low", &mut self.spread_low, &observation.low),
            ("spread_high", &mut self.spread_high, &observation.high),
        ] {
            if slot.is_none() {
                let mut corner = Vec::with_capacity(dims.len());
                for &d in &dims {
                    if angles.contains(&d) {
                        // An angle's spread is the circle (its cosine and sine cover [-1, 1]).
                        let pi = std::f64::consts::PI;
                        corner.push(if key == "spread_low" { -pi } else { pi });
                        continue;
                    }
                    let b = bounds.get(d).copied().flatten();
                    let b = b.ok_or_else(|| {
                        ValidationError::new(
                            key,
                            format!(
                                "is required: observation entry {d} is unbounded in the environment's space, \
                                 so give the range support points are spread over (expected one \
                                 number per state entry)"
                            ),
                        )
                    })?;
                    corner.push(b);
                }
                *slot = Some(corner);
            }
        }
        if self.start_state.is_none() {
            let (lo, hi) = (self.spread_low.as_ref(), self.spread_high.as_ref());
            if let (Some(lo), Some(hi)) = (lo, hi) {
                self.start_state = Some(lo.iter().zip(hi).map(|(l, h)| 0.5 * (l + h)).collect());
            }
        }
        if let Some(rule) = &self.success {
            check_range("success.observation", rule.observation, 0..observation.dim)?;
        }
        Ok(())
    }

    /// The same config with every absent key of its kind set to its default: the resolved
    /// config a run records.
    pub fn with_defaults(mut self) -> Self {
        match self.kind {
            // Its defaults come from the environment ([`TaskConfig::resolve_gymnasium`]).
            TaskKind::Gymnasium => {}
            TaskKind::MountainCar => {
                self.goal_x = Some(self.goal_x());
            }
            TaskKind::Robotino => {
                let r = self.robot();
                self.direction = Some(r.direction);
                self.distance_m = Some(r.distance_m);
                self.state = Some(r.state);
                self.theta_weight = Some(r.theta_weight);
                self.velocity_weight = Some(r.velocity_weight);
                self.spread_speed_mps = Some(r.spread_speed_mps);
                self.spread_lateral_speed_mps = Some(r.spread_lateral_speed_mps);
                self.spread_turn_rate_radps = Some(r.spread_turn_rate_radps);
            }
        }
        self
    }

    /// Range checks, naming the key inside `[task]`; a key of the other kind of task is an
    /// error.
    pub fn validate(&self) -> Result<(), ValidationError> {
        use std::ops::Bound::{Excluded, Included};
        use TaskKind::{Gymnasium, MountainCar, Robotino};
        let keys = [
            ("state_dims", Gymnasium, self.state_dims.is_some()),
            ("angle_dims", Gymnasium, self.angle_dims.is_some()),
            ("goal", Gymnasium, self.goal.is_some()),
            ("weights", Gymnasium, self.weights.is_some()),
            ("spread_low", Gymnasium, self.spread_low.is_some()),
            ("spread_high", Gymnasium, self.spread_high.is_some()),
            ("start_state", Gymnasium, self.start_state.is_some()),
            ("success", Gymnasium, self.success.is_some()),
            ("direction", Robotino, self.direction.is_some()),
            ("distance_m", Robotino, self.distance_m.is_some()),
            ("state", Robotino, self.state.is_some()),
            ("theta_weight", Robotino, self.theta_weight.is_some()),
            ("velocity_weight", Robotino, self.velocity_weight.is_some()),
            (
                "spread_speed_mps",
                Robotino,
                self.spread_speed_mps.is_some(),
            ),
            (
                "spread_lateral_speed_mps",
                Robotino,
                self.spread_lateral_speed_mps.is_some(),
            ),
            (
                "spread_turn_rate_radps",
                Robotino,
                self.spread_turn_rate_radps.is_some(),
            ),
            ("goal_x", MountainCar, self.goal_x.is_some()),
        ];
        if let Some((key, owner)) = foreign_key(self.kind, &keys) {
            return Err(ValidationError::new(
                key,
                format!(
                    "applies only to kind = \"{}\", and this task is \"{}\"",
                    owner.name(),
                    self.kind.name()
                ),
            ));
        }
        ensure(self.decisions > 0, "decisions", || {
            "must be positive".into()
        })?;
        ensure(self.decision_every > 0, "decision_every", || {
            "must be positive".into()
        })?;
        if self.kind == TaskKind::Gymnasium {
            self.validate_gymnasium()?;
        } else if self.kind == TaskKind::MountainCar {
            check_range("goal_x", self.goal_x(), MIN_POSITION..=MAX_POSITION)?;
        } else {
            let r = self.robot();
            check_range("distance_m", r.distance_m, 0.01..=10.0)?;
            check_range("theta_weight", r.theta_weight, 0.0..=100.0)?;
            check_range("velocity_weight", r.velocity_weight, 0.0..=100.0)?;
            let [lo, hi] = r.spread_speed_mps;
            ensure(
                lo < hi && (-10.0..=10.0).contains(&lo) && (-10.0..=10.0).contains(&hi),
                "spread_speed_mps",
                || {
                    format!("must be [lowest, highest] with -10 <= lowest < highest <= 10 m/s, got [{lo}, {hi}]")
                },
            )?;
            check_range(
                "spread_lateral_speed_mps",
                r.spread_lateral_speed_mps,
                (Excluded(0.0), Included(10.0)),
            )?;
            check_range(
                "spread_turn_rate_radps",
                r.spread_turn_rate_radps,
                (Excluded(0.0), Included(100.0)),
            )?;
        }
        if let Some(c) = self.cost_width {
            check_range("cost_width", c, 1e-4..=100.0)?;
        }
        if let Some(c) = self.precision_cost_width {
            check_range("precision_cost_width", c, 1e-4..=100.0)?;
            check_range(
                "precision_share",
                self.precision_share,
                (Excluded(0.0), Excluded(1.0)),
            )?;
        }
        Ok(())
    }
}

impl TaskConfig {
    /// The Gymnasium keys: given or resolved, one entry per learning-state entry, finite, a
    /// spread box the right way round, one success threshold.
    fn validate_gymnasium(&self) -> Result<(), ValidationError> {
        let dims = self.state_dims.as_ref().ok_or_else(|| {
            ValidationError::new(
                "state_dims",
                "is not resolved: load the config with the environment's spaces (pvi does)",
            )
        })?;
        ensure(!dims.is_empty(), "state_dims", || {
            "must list at least one observation entry".into()
        })?;
        let n = dims.len();
        for (i, a) in self.angle_dims.iter().flatten().enumerate() {
            ensure(dims.contains(a), "angle_dims", || {
                format!("entry {i} is {a}: must be one of state_dims {dims:?}")
            })?;
        }
        let goal = self.goal.as_ref().ok_or_else(|| {
            ValidationError::new(
                "goal",
                format!("is required for kind = \"gymnasium\": the reward's goal, expected {n} numbers (one per state entry)"),
            )
        })?;
        let vectors = [
            ("goal", Some(goal)),
            ("weights", self.weights.as_ref()),
            ("spread_low", self.spread_low.as_ref()),
            ("spread_high", self.spread_high.as_ref()),
            ("start_state", self.start_state.as_ref()),
        ];
        for (key, v) in vectors {
            let Some(v) = v else { continue };
            ensure(v.len() == n, key, || {
                format!("must have one entry per state entry ({n}), got {}", v.len())
            })?;
            for (i, x) in v.iter().enumerate() {
                check_range(&format!("{key}[{i}]"), *x, -1e9..=1e9)?;
            }
        }
        if let Some(w) = &self.weights {
            for (i, x) in w.iter().enumerate() {
                check_range(&format!("weights[{i}]"), *x, 0.0..=1e6)?;
            }
        }
        if let (Some(lo), Some(hi)) = (&self.spread_low, &self.spread_high) {
            for (i, (l, h)) in lo.iter().zip(hi).enumerate() {
                ensure(l < h, "spread_low", || {
                    format!("entry {i} must be below spread_high's ({h}), got {l}")
                })?;
            }
        }
        if let Some(rule) = &self.success {
            ensure(
                rule.above.is_some() != rule.below.is_some(),
                "success",
                || "must give one of `above` and `below`".into(),
            )?;
            for (key, v) in [("success.above", rule.above), ("success.below", rule.below)] {
                if let Some(v) = v {
                    check_range(key, v, -1e9..=1e9)?;
                }
            }
            if let Some(s) = rule.held_last_s {
                check_range("success.held_last_s", s, 0.0..=1e6)?;
            }
        }
        Ok(())
    }
}

/// A task resolved from its config: everything the learner and the episode runner need.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Which benchmark.
    pub kind: TaskKind,
    /// Indices of the plant observation that form the learning state.
    pub state_dims: Vec<usize>,
    /// Per entry of `state_dims`: whether it is an angle, which the learning state holds as its
    /// cosine and sine (two entries); empty: none is.
    pub angle_entries: Vec<bool>,
    /// Names of the learning-state entries.
    pub state_names: Vec<String>,
    /// Reward on the next learning state.
    pub reward: RewardSpec,
    /// Action bounds.
    pub action_box: ActionBox,
    /// Box over the learning state that spread support candidates cover.
    pub state_box: ActionBox,
    /// Start states of model rollouts (learning states).
    pub start_states: Vec<Vec<f64>>,
    /// Decisions per episode.
    pub decisions: usize,
    /// Plant ticks per decision.
    pub decision_every: usize,
    /// Length of one decision interval in seconds (`decision_every` plant ticks).
    pub decision_seconds: f64,
    /// Robot: the goal position `(x, y)` in the start frame.
    pub goal_xy: Option<[f64; 2]>,
    /// Robot: an episode succeeds when its true final position error is at most this, metres
    /// (`episodes.success_error_m`; [`Task::new`] sets the default, 0.02).
    pub success_error_m: f64,
    /// Gymnasium: the success rule, if the config has one.
    pub success: Option<SuccessRule>,
    /// Gymnasium: the plant ticks the success rule must hold at the end of an episode (0: it
    /// must be met at some tick).
    pub hold_ticks: usize,
}

impl Task {
    /// Resolves a task for a plant with `action_lo`/`action_hi` bounds whose control tick
    /// lasts `tick_seconds`.
    pub fn new(
        config: &TaskConfig,
        action_lo: &[f64],
        action_hi: &[f64],
        tick_seconds: f64,
    ) -> Self {
        let decision_seconds = tick_seconds * config.decision_every as f64;
        let action_box = ActionBox {
            lo: action_lo.to_vec(),
            hi: action_hi.to_vec(),
        };
        match config.kind {
            TaskKind::MountainCar => {
                let c = config.cost_width.unwrap_or(0.15);
                Task {
                    kind: TaskKind::MountainCar,
                    state_dims: vec![0, 1],
                    angle_entries: Vec::new(),
                    state_names: vec!["x".into(), "v".into()],
                    reward: RewardSpec {
                        goal: vec![config.goal_x(), 0.0],
                        weights: vec![1.0, 0.0],
                        cost_width: c,
                        precision: config.precision_term(),
                    },
                    action_box,
                    state_box: ActionBox {
                        lo: vec![MIN_POSITION, -MAX_SPEED],
                        hi: vec![MAX_POSITION, MAX_SPEED],
                    },
                    start_states: vec![vec![-0.6, 0.0], vec![-0.5, 0.0], vec![-0.4, 0.0]],
                    decisions: config.decisions,
                    decision_every: config.decision_every,
                    decision_seconds,
                    goal_xy: None,
                    success_error_m: DEFAULT_SUCCESS_ERROR_M,
                    success: None,
                    hold_ticks: 0,
                }
            }
            TaskKind::Robotino => {
                let c = config.cost_width.unwrap_or(0.25);
                let r = config.robot();
                let u = r.direction.unit();
                let goal = [u[0] * r.distance_m, u[1] * r.distance_m];
                let margin = 0.3;
                let (mut lo, mut hi) = (
                    vec![goal[0].min(0.0) - margin, goal[1].min(0.0) - margin, -0.4],
                    vec![goal[0].max(0.0) + margin, goal[1].max(0.0) + margin, 0.4],
                );
                let mut names: Vec<String> = ["x", "y", "theta"].map(String::from).to_vec();
                let mut dims = vec![0, 1, 2];
                let mut goal_state = vec![goal[0], goal[1], 0.0];
                let mut weights = vec![1.0, 1.0, r.theta_weight];
                if r.state == RobotState::PoseVelocity {
                    dims.extend([3, 4, 5]);
                    names.extend(["vx", "vy", "omega"].map(String::from));
                    goal_state.extend([0.0; 3]);
                    let w = r.velocity_weight;
                    weights.extend([w, w, 0.0]);
                    let [slow, fast] = r.spread_speed_mps;
                    let across = r.spread_lateral_speed_mps;
                    for along in u {
                        let (l, h) = if along > 0.0 {
                            (slow * along, fast * along)
                        } else if along < 0.0 {
                            (fast * along, slow * along)
                        } else {
                            (-across, across)
                        };
                        lo.push(l);
                        hi.push(h);
                    }
                    let turn = r.spread_turn_rate_radps;
                    lo.push(-turn);
                    hi.push(turn);
                }
                let start = vec![0.0; dims.len()];
                Task {
                    kind: TaskKind::Robotino,
                    state_dims: dims,
                    angle_entries: Vec::new(),
                    state_names: names,
                    reward: RewardSpec {
                        goal: goal_state,
                        weights,
                        cost_width: c,
                        precision: config.precision_term(),
                    },
                    action_box,
                    state_box: ActionBox { lo, hi },
                    start_states: vec![start],
                    decisions: config.decisions,
                    decision_every: config.decision_every,
                    decision_seconds,
                    goal_xy: Some(goal),
                    success_error_m: DEFAULT_SUCCESS_ERROR_M,
                    success: None,
                    hold_ticks: 0,
                }
            }
            TaskKind::Gymnasium => {
                let dims = config.state_dims.clone().unwrap_or_default();
                let n = dims.len();
                let or_zeros = |v: &Option<Vec<f64>>| v.clone().unwrap_or_else(|| vec![0.0; n]);
                let lo = or_zeros(&config.spread_low);
                let hi = config.spread_high.clone().unwrap_or_else(|| vec![1.0; n]);
                let start = config
                    .start_state
                    .clone()
                    .unwrap_or_else(|| lo.iter().zip(&hi).map(|(l, h)| 0.5 * (l + h)).collect());
                let hold_ticks = config
                    .success
                    .and_then(|r| r.held_last_s)
                    // Less a hair: 0.5 s of 0.1 s ticks is 5 ticks, not ceil(5.000000000000001).
                    .map_or(0, |s| (s / tick_seconds - 1e-9).ceil().max(1.0) as usize);
                let angles = config.angle_dims.clone().unwrap_or_default();
                let angle_entries: Vec<bool> = dims.iter().map(|d| angles.contains(d)).collect();
                let weights = config.weights.clone().unwrap_or_else(|| vec![1.0; n]);
                // Each angle entry becomes (cos, sin): its goal and start as the point on the
                // circle, its weight on both, its spread [-1, 1] on both.
                let expand = |v: &[f64], angle: &dyn Fn(f64) -> [f64; 2]| -> Vec<f64> {
                    v.iter()
                        .zip(&angle_entries)
                        .flat_map(|(x, is_angle)| {
                            if *is_angle {
                                angle(*x).to_vec()
                            } else {
                                vec![*x]
                            }
                        })
                        .collect()
                };
                let on_circle = |t: f64| [t.cos(), t.sin()];
                let names: Vec<String> = dims
                    .iter()
                    .zip(&angle_entries)
                    .flat_map(|(d, is_angle)| {
                        if *is_angle {
                            vec![format!("cos_obs{d}"), format!("sin_obs{d}")]
                        } else {
                            vec![format!("obs{d}")]
                        }
                    })
                    .collect();
                let (lo, hi) = (expand(&lo, &|_| [-1.0; 2]), expand(&hi, &|_| [1.0; 2]));
                let start = expand(&start, &on_circle);
                let goal = expand(&or_zeros(&config.goal), &on_circle);
                let weights = expand(&weights, &|w| [w, w]);
                Task {
                    angle_entries,
                    kind: TaskKind::Gymnasium,
                    state_names: names,
                    state_dims: dims,
                    reward: RewardSpec {
                        goal,
                        weights,
                        cost_width: config.cost_width.unwrap_or(0.25),
                        precision: config.precision_term(),
                    },
                    action_box,
                    state_box: ActionBox { lo, hi },
                    start_states: vec![start],
                    decisions: config.decisions,
                    decision_every: config.decision_every,
                    decision_seconds,
                    goal_xy: None,
                    success_error_m: DEFAULT_SUCCESS_ERROR_M,
                    success: config.success,
                    hold_ticks,
                }
            }
        }
    }

    /// Learning-state dimension.
    pub fn state_dim(&self) -> usize {
        self.state_dims.len() + self.angle_entries.iter().filter(|a| **a).count()
    }

    /// Action dimension.
    pub fn action_dim(&self) -> usize {
        self.action_box.dim()
    }

    /// Names of the action entries, for files: the car's `force`, the robot's wheel speeds.
    pub fn action_names(&self) -> Vec<String> {
        match self.kind {
            TaskKind::MountainCar => vec!["force".into()],
            TaskKind::Robotino => (0..self.action_dim())
                .map(|i| format!("wheel{i}_rpm"))
                .collect(),
            TaskKind::Gymnasium => (0..self.action_dim())
                .map(|i| format!("action{i}"))
                .collect(),
        }
    }

    /// Writes `data` as a run folder's `transitions.csv` at `path`: columns named after the
    /// task's state and action entries, episodes from 1, and the reward of each next state
    /// ([`Transitions::write_named_csv`]).
    pub fn write_transitions(
        &self,
        data: &Transitions,
        path: &Path,
    ) -> Result<(), TransitionsError> {
        data.write_named_csv(path, &self.state_names, &self.action_names(), |next| {
            self.reward_of(next)
        })
    }

    /// Extracts the learning state from a plant observation.
    pub fn state_of(&self, observation: &[f64], out: &mut [f64]) {
        if self.angle_entries.is_empty() {
            for (o, d) in out.iter_mut().zip(&self.state_dims) {
                *o = observation[*d];
            }
            return;
        }
        let mut k = 0;
        for (d, is_angle) in self.state_dims.iter().zip(&self.angle_entries) {
            let x = observation[*d];
            if *is_angle {
                let from = k.min(out.len());
                if let [c, s, ..] = &mut out[from..] {
                    (*c, *s) = (x.cos(), x.sin());
                }
                k += 2;
            } else {
                if let Some(o) = out.get_mut(k) {
                    *o = x;
                }
                k += 1;
            }
        }
    }

    /// The saturating reward of a learning state.
    pub fn reward_of(&self, state: &[f64]) -> f64 {
        self.reward.eval(state)
    }

    /// Robot: distance of a true observation's position from the goal, metres.
    pub fn position_error(&self, truth: &[f64]) -> Option<f64> {
        self.goal_xy
            .map(|g| ((truth[0] - g[0]).powi(2) + (truth[1] - g[1]).powi(2)).sqrt())
    }

    /// The task's success rule for an episode that ran to its end: the goal reached at some
    /// tick (mountain car, and a Gymnasium rule without `held_last_s`), held over the last
    /// `hold_ticks` ticks (`goal_streak` is how many ticks it has held at the end), or the true
    /// final position within [`Task::success_error_m`] of the goal (robot). A cut episode is
    /// never a success; the episode runner does not ask.
    pub fn judge(
        &self,
        reached_goal: bool,
        goal_streak: usize,
        final_error_m: Option<f64>,
    ) -> bool {
        match self.kind {
            TaskKind::MountainCar => reached_goal,
            TaskKind::Robotino => final_error_m.is_some_and(|e| e <= self.success_error_m),
            TaskKind::Gymnasium => match self.success {
                None => false,
                Some(_) if self.hold_ticks > 0 => goal_streak >= self.hold_ticks,
                Some(_) => reached_goal,
            },
        }
    }

    /// Whether a true observation is at the goal: the car's `x ≥ 0.45`, a Gymnasium task's
    /// success threshold.
    pub fn at_goal(&self, truth: &[f64]) -> bool {
        match self.kind {
            TaskKind::MountainCar => truth[0] >= GOAL_POSITION,
            TaskKind::Robotino => false,
            TaskKind::Gymnasium => self.success.is_some_and(|r| r.holds(truth)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot_config(direction: &str, extra: &str) -> TaskConfig {
        toml::from_str(&format!(
            "kind = \"robotino\"\ndirection = \"{direction}\"\ndecisions = 8\ndecision_every = 25\n{extra}"
        ))
        .unwrap()
    }

    fn robot_task(config: &TaskConfig) -> Task {
        Task::new(config, &[-3000.0; 3], &[3000.0; 3], 0.02)
    }

    /// The support box's velocities: the along-goal range points toward the goal in every
    /// direction, the other axis and the turn rate are symmetric.
    #[test]
    fn the_spread_box_points_its_speed_range_at_the_goal() {
        let cases = [
            ("forward", [(-0.4, 0.8), (-0.4, 0.4)]),
            ("backward", [(-0.8, 0.4), (-0.4, 0.4)]),
            ("left", [(-0.4, 0.4), (-0.4, 0.8)]),
            ("right", [(-0.4, 0.4), (-0.8, 0.4)]),
        ];
        for (direction, [vx, vy]) in cases {
            let config = robot_config(direction, "");
            config.validate().unwrap();
            let task = robot_task(&config);
            let b = &task.state_box;
            assert_eq!((b.lo[3], b.hi[3]), vx, "{direction} vx");
            assert_eq!((b.lo[4], b.hi[4]), vy, "{direction} vy");
            assert_eq!((b.lo[5], b.hi[5]), (-0.8, 0.8), "{direction} omega");
            let goal = task.goal_xy.unwrap();
            for d in 0..2 {
                assert!(b.lo[d] < goal[d].min(0.0) && goal[d].max(0.0) < b.hi[d]);
            }
        }
        let wide = robot_config(
            "forward",
            "spread_speed_mps = [-0.8, 0.8]\nspread_lateral_speed_mps = 0.8\nspread_turn_rate_radps = 1.0",
        );
        let b = robot_task(&wide).state_box;
        assert_eq!(&b.lo[3..], &[-0.8, -0.8, -1.0]);
        assert_eq!(&b.hi[3..], &[0.8, 0.8, 1.0]);
    }

    #[test]
    fn a_spread_speed_range_the_wrong_way_round_is_an_error() {
        let err = robot_config("left", "spread_speed_mps = [0.8, -0.4]")
            .validate()
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("spread_speed_mps") && err.contains("must"),
            "{err}"
        );
    }

    fn car_config(extra: &str) -> TaskConfig {
        toml::from_str(&format!(
            "kind = \"mountain-car\"\ndecisions = 100\ndecision_every = 5\n{extra}"
        ))
        .unwrap()
    }

    #[test]
    fn a_key_of_the_other_kind_of_task_is_an_error_naming_it() {
        for key in [
            "direction = \"left\"",
            "distance_m = 2.0",
            "state = \"pose\"",
            "theta_weight = 1.0",
            "velocity_weight = 0.0",
            "spread_speed_mps = [-0.2, 0.4]",
            "spread_lateral_speed_mps = 0.2",
            "spread_turn_rate_radps = 0.5",
        ] {
            let name = key.split(' ').next().unwrap();
            let err = car_config(key).validate().unwrap_err();
            assert_eq!(err.key, name, "{key}");
            assert!(err.reason.contains("only to kind = \"robotino\""), "{err}");
        }
        car_config("goal_x = 0.3").validate().unwrap();
        let err = robot_config("forward", "goal_x = 0.3")
            .validate()
            .unwrap_err();
        assert_eq!(err.key, "goal_x");
        assert!(
            err.reason.contains("only to kind = \"mountain-car\""),
            "{err}"
        );
    }

    /// The resolved config records every key of its kind and none of the other's, and resolves
    /// to the same task as the config it came from.
    #[test]
    fn defaults_fill_in_the_keys_of_the_kind_only() {
        let robot = robot_config("left", "theta_weight = 2.0").with_defaults();
        robot.validate().unwrap();
        let json = serde_json::to_value(&robot).unwrap();
        for key in [
            "direction",
            "distance_m",
            "state",
            "spread_speed_mps",
            "velocity_weight",
        ] {
            assert!(json.get(key).is_some(), "robot: {key} missing");
        }
        assert!(json.get("goal_x").is_none());
        assert_eq!(json["theta_weight"], 2.0);
        assert_eq!(json["direction"], "left");
        assert_eq!(
            robot_task(&robot),
            robot_task(&robot_config("left", "theta_weight = 2.0"))
        );
        let car = car_config("").with_defaults();
        car.validate().unwrap();
        let json = serde_json::to_value(&car).unwrap();
        assert_eq!(json["goal_x"], MAX_POSITION);
        assert!(json.get("direction").is_none() && json.get("spread_speed_mps").is_none());
    }

    /// A config recorded by an earlier version (every robot key on a mountain car, as
    /// `run.json` held them) still reads: the check is for what a user writes, not for records.
    #[test]
    fn a_recorded_config_with_the_other_kinds_keys_still_resolves() {
        let old = serde_json::json!({
            "kind": "mountain-car", "direction": "forward", "distance_m": 1.0, "state": "pose-velocity",
            "theta_weight": 0.5, "velocity_weight": 0.25, "goal_x": 0.6, "cost_width": 0.15,
            "precision_share": 0.5, "spread_speed_mps": [-0.4, 0.8], "spread_lateral_speed_mps": 0.4,
            "spread_turn_rate_radps": 0.8, "decisions": 100, "decision_every": 5
        });
        let config: TaskConfig = serde_json::from_value(old).unwrap();
        let task = Task::new(&config, &[-1.0], &[1.0], 0.1);
        assert_eq!(
            task,
            Task::new(&car_config("goal_x = 0.6"), &[-1.0], &[1.0], 0.1)
        );
    }

    /// A Gymnasium task's success rule: reached at a tick, or held for the last seconds (in
    /// ticks, rounded up), on the true observation's entry.
    #[test]
    fn a_gymnasium_success_rule_is_reached_or_held() {
        let config: TaskConfig = toml::from_str(
            "kind = \"gymnasium\"\nstate_dims = [0, 2]\ngoal = [1.0, 0.0]\nspread_low = [-1.0, -8.0]\n\
             spread_high = [1.0, 8.0]\ndecisions = 40\ndecision_every = 2\n\
             [success]\nobservation = 0\nabove = 0.95\nheld_last_s = 0.12",
        )
        .unwrap();
        config.validate().unwrap();
        let task = Task::new(&config, &[-2.0], &[2.0], 0.05);
        assert_eq!(task.hold_ticks, 3, "0.12 s of 0.05 s ticks");
        assert_eq!(
            task.start_states,
            vec![vec![0.0, 0.0]],
            "the spread box's centre"
        );
        assert_eq!(task.reward.weights, vec![1.0, 1.0]);
        assert!(task.at_goal(&[0.96, 0.0, 5.0]) && !task.at_goal(&[0.94, 0.3, 0.0]));
        assert!(!task.judge(true, 2, None) && task.judge(false, 3, None));
        let reached = TaskConfig {
            success: config.success.map(|r| SuccessRule {
                held_last_s: None,
                below: Some(-0.5),
                above: None,
                ..r
            }),
            ..config.clone()
        };
        let task = Task::new(&reached, &[-2.0], &[2.0], 0.05);
        assert_eq!(task.hold_ticks, 0);
        assert!(task.at_goal(&[-0.6]) && !task.at_goal(&[-0.4]));
        assert!(task.judge(true, 0, None) && !task.judge(false, 100, None));
        let none = TaskConfig {
            success: None,
            ..config
        };
        assert!(!Task::new(&none, &[-2.0], &[2.0], 0.05).judge(true, 100, None));
    }

    /// A declared angle enters the learning state as (cos, sin): the reward is a function of the
    /// wrapped difference to the goal, `exp(-w² (2 − 2 cos(θ − θ_goal)) / (2c²))` (closed form),
    /// the same a turn of 2π later, and smooth across ±π.
    #[test]
    fn a_declared_angle_is_wrapped_in_the_state_and_the_reward() {
        let config: TaskConfig = toml::from_str(
            "kind = \"gymnasium\"\nstate_dims = [0, 1]\nangle_dims = [0]\ngoal = [0.5, 0.0]\n\
             weights = [2.0, 0.0]\nspread_low = [-3.0, -8.0]\nspread_high = [3.0, 8.0]\n\
             start_state = [3.14159, 0.0]\ncost_width = 0.7\ndecisions = 10\ndecision_every = 1",
        )
        .unwrap();
        config.validate().unwrap();
        let task = Task::new(&config, &[-2.0], &[2.0], 0.05);
        assert_eq!(task.state_dim(), 3);
        assert_eq!(task.state_names, ["cos_obs0", "sin_obs0", "obs1"]);
        assert_eq!(task.state_box.lo, vec![-1.0, -1.0, -8.0]);
        assert_eq!(task.state_box.hi, vec![1.0, 1.0, 8.0]);
        let (w, c, goal) = (2.0f64, 0.7f64, 0.5f64);
        let mut state = [0.0; 3];
        for k in 0..200 {
            let theta = -10.0 + 0.1 * k as f64;
            task.state_of(&[theta, 3.0], &mut state);
            assert_eq!(state, [theta.cos(), theta.sin(), 3.0]);
            let closed = (-(w * w) * (2.0 - 2.0 * (theta - goal).cos()) / (2.0 * c * c)).exp();
            let reward = task.reward_of(&state);
            assert!(
                (reward - closed).abs() < 1e-12,
                "θ = {theta}: {reward} vs {closed}"
            );
            let mut turned = [0.0; 3];
            task.state_of(&[theta + std::f64::consts::TAU, 3.0], &mut turned);
            assert!((task.reward_of(&turned) - reward).abs() < 1e-12);
        }
        let bad = TaskConfig {
            angle_dims: Some(vec![2]),
            ..config
        };
        assert_eq!(bad.validate().unwrap_err().key, "angle_dims");
    }
}
