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
}

impl TaskKind {
    /// The kind as the config spells it (`task.kind`).
    pub fn name(self) -> &'static str {
        match self {
            TaskKind::MountainCar => "mountain-car",
            TaskKind::Robotino => "robotino",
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

    /// The car's goal position (its default when absent).
    fn goal_x(&self) -> f64 {
        self.goal_x.unwrap_or(MAX_POSITION)
    }

    /// The same config with every absent key of its kind set to its default: the resolved
    /// config a run records.
    pub fn with_defaults(mut self) -> Self {
        match self.kind {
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
        use TaskKind::{MountainCar, Robotino};
        let keys = [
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
        if self.kind == TaskKind::MountainCar {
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

/// A task resolved from its config: everything the learner and the episode runner need.
#[derive(Debug, Clone, PartialEq)]
pub struct Task {
    /// Which benchmark.
    pub kind: TaskKind,
    /// Indices of the plant observation that form the learning state.
    pub state_dims: Vec<usize>,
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
                    state_names: vec!["x".into(), "v".into()],
                    reward: RewardSpec {
                        goal: vec![config.goal_x(), 0.0],
                        weights: vec![1.0, 0.0],
                        cost_width: c,
                        precision: config.precision_cost_width.map(|w| PrecisionTerm {
                            cost_width: w,
                            share: config.precision_share,
                        }),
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
                    state_names: names,
                    reward: RewardSpec {
                        goal: goal_state,
                        weights,
                        cost_width: c,
                        precision: config.precision_cost_width.map(|w| PrecisionTerm {
                            cost_width: w,
                            share: config.precision_share,
                        }),
                    },
                    action_box,
                    state_box: ActionBox { lo, hi },
                    start_states: vec![start],
                    decisions: config.decisions,
                    decision_every: config.decision_every,
                    decision_seconds,
                    goal_xy: Some(goal),
                    success_error_m: DEFAULT_SUCCESS_ERROR_M,
                }
            }
        }
    }

    /// Learning-state dimension.
    pub fn state_dim(&self) -> usize {
        self.state_dims.len()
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
        for (o, d) in out.iter_mut().zip(&self.state_dims) {
            *o = observation[*d];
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
    /// tick (mountain car), or the true final position within [`Task::success_error_m`] of
    /// the goal (robot). A cut episode is never a success; the episode runner does not ask.
    pub fn judge(&self, reached_goal: bool, final_error_m: Option<f64>) -> bool {
        match self.kind {
            TaskKind::MountainCar => reached_goal,
            TaskKind::Robotino => final_error_m.is_some_and(|e| e <= self.success_error_m),
        }
    }

    /// Mountain car: whether a true observation is at the goal (`x ≥ 0.45`).
    pub fn at_goal(&self, truth: &[f64]) -> bool {
        match self.kind {
            TaskKind::MountainCar => truth[0] >= GOAL_POSITION,
            TaskKind::Robotino => false,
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
}
