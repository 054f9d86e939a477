//! The work between two episodes (Algorithm 1, lines 3–8): fit the dynamics GPs on all
//! transitions, pick support points, run value iteration, and package the model.

use super::task::Task;
use crate::config::{check_range, ensure, ValidationError};
use crate::data::transitions::{Transitions, TransitionsError};
use crate::dynamics::{DynamicsFitConfig, DynamicsModel};
use crate::gp::{GpError, GpHyperparameters};
use crate::halton::halton;
use crate::model::{LearnedModel, Policy};
use crate::policy::{ActionSearch, ActionValue, SearchConfig};
use crate::support::SupportSet;
use crate::value::ValueFunction;
use crate::vi::{value_iteration, ViConfig, ViError};
use serde::{Deserialize, Serialize};
use std::time::Instant;
use thiserror::Error;

/// Hyperparameters of the value GP (set, not learned).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValueGpConfig {
    /// One lengthscale per learning-state dimension; also the independence test's kernel.
    pub lengthscales: Vec<f64>,
    /// Signal standard deviation `σf`.
    #[serde(default = "one")]
    pub signal_std: f64,
    /// Noise standard deviation `σn`: large enough that the value GP does not overshoot (SPEC §9).
    #[serde(default = "default_value_noise")]
    pub noise_std: f64,
}

fn one() -> f64 {
    1.0
}
fn default_value_noise() -> f64 {
    0.1
}

/// How support points are chosen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupportConfig {
    /// Independence threshold `ν`: a point is admitted when `δ(s) > ν σf²`.
    pub threshold: f64,
    /// Halton candidates spread over the task's state box (0 disables).
    pub spread_candidates: usize,
    /// Add the states visited by rollouts of the policy on the learned model, then re-run VI.
    pub rollouts: bool,
    /// Most support points.
    pub max_points: usize,
}

impl Default for SupportConfig {
    fn default() -> Self {
        Self {
            threshold: 0.025,
            spread_candidates: 2000,
            rollouts: true,
            max_points: 600,
        }
    }
}

/// The `[learner]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// Dynamics GP fitting.
    #[serde(default)]
    pub dynamics: DynamicsFitConfig,
    /// The value GP.
    pub value: ValueGpConfig,
    /// Support points.
    #[serde(default)]
    pub support: SupportConfig,
    /// Value iteration (`gamma` lives here).
    #[serde(default)]
    pub vi: ViConfig,
}

impl LearnerConfig {
    /// Range checks, naming the key inside `[learner]`.
    pub fn validate(&self, state_dim: usize) -> Result<(), ValidationError> {
        ensure(
            self.value.lengthscales.len() == state_dim,
            "value.lengthscales",
            || {
                format!(
                    "has {} entries for a {state_dim}-dimensional state",
                    self.value.lengthscales.len()
                )
            },
        )?;
        for (i, l) in self.value.lengthscales.iter().enumerate() {
            check_range(&format!("value.lengthscales[{i}]"), *l, 1e-9..=1e9)?;
        }
        check_range("value.signal_std", self.value.signal_std, 1e-9..=1e9)?;
        check_range("value.noise_std", self.value.noise_std, 1e-9..=1e9)?;
        check_range("support.threshold", self.support.threshold, 0.0..1.0)?;
        ensure(self.support.max_points > 0, "support.max_points", || {
            "must be positive".into()
        })?;
        use std::ops::Bound::Excluded;
        check_range("vi.gamma", self.vi.gamma, (Excluded(0.0), Excluded(1.0)))?;
        check_range("vi.tolerance", self.vi.tolerance, 0.0..=1e9)?;
        ensure(self.vi.max_sweeps > 0, "vi.max_sweeps", || {
            "must be positive".into()
        })?;
        ensure(
            self.dynamics.max_iterations > 0,
            "dynamics.max_iterations",
            || "must be positive".into(),
        )?;
        let b = &self.dynamics.bounds;
        for (key, r) in [
            ("lengthscale", b.lengthscale),
            ("signal_std", b.signal_std),
            ("noise_std", b.noise_std),
        ] {
            ensure(
                r[0] > 0.0 && r[0] <= r[1] && r[1].is_finite(),
                &format!("dynamics.bounds.{key}"),
                || format!("must be [lo, hi] with 0 < lo <= hi, got {r:?}"),
            )?;
        }
        Ok(())
    }
}

/// What one learning step did and how long it took.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LearnStats {
    /// Transitions the dynamics were fitted on.
    pub transitions: usize,
    /// Support points of the value function.
    pub support_points: usize,
    /// Value-iteration sweeps (all rounds).
    pub vi_sweeps: usize,
    /// Whether the last value-iteration round converged.
    pub vi_converged: bool,
    /// Seconds spent fitting the dynamics.
    pub fit_seconds: f64,
    /// Seconds of the whole step.
    pub seconds: f64,
}

/// Why a learning step failed.
#[derive(Debug, Error)]
pub enum LearnError {
    /// No transitions yet.
    #[error("no transitions to learn from")]
    NoData,
    /// Transitions of the wrong shape.
    #[error(transparent)]
    Data(#[from] TransitionsError),
    /// A GP could not be fitted or built.
    #[error("GP: {0}")]
    Gp(#[from] GpError),
    /// Value iteration failed.
    #[error("value iteration: {0}")]
    Vi(#[from] ViError),
}

/// Accumulates transitions and turns them into models.
pub struct Learner {
    task: Task,
    config: LearnerConfig,
    data: Transitions,
    version: u64,
    previous: Option<LearnedModel>,
}

impl Learner {
    /// A learner for `task` with no data yet.
    pub fn new(task: Task, config: LearnerConfig) -> Self {
        let data = Transitions::new(task.state_dim(), task.action_dim());
        Self {
            task,
            config,
            data,
            version: 0,
            previous: None,
        }
    }

    /// All transitions so far.
    pub fn data(&self) -> &Transitions {
        &self.data
    }

    /// Adds transitions (same dimensions as the task).
    pub fn add(&mut self, transitions: &Transitions) -> Result<(), LearnError> {
        self.data.extend_from(transitions)?;
        Ok(())
    }

    /// The latest model, if any.
    pub fn model(&self) -> Option<&LearnedModel> {
        self.previous.as_ref()
    }

    /// Fits the dynamics, picks support points, runs value iteration; returns the new model.
    pub fn learn(&mut self) -> Result<(LearnedModel, LearnStats), LearnError> {
        if self.data.is_empty() {
            return Err(LearnError::NoData);
        }
        let started = Instant::now();
        let (ds, da) = (self.task.state_dim(), self.task.action_dim());
        let dynamics = DynamicsModel::fit(&self.data, &self.config.dynamics)?;
        let fit_seconds = started.elapsed().as_secs_f64();
        let reward = self
            .task
            .reward
            .to_se_sum()
            .map_err(|e| GpError::InvalidValue(e.to_string()))?;
        let hyper = GpHyperparameters {
            lengthscales: self.config.value.lengthscales.clone(),
            signal_std: self.config.value.signal_std,
            noise_std: self.config.value.noise_std,
        };
        let mut support = SupportSet::new(&hyper, self.config.support.threshold);
        let cap = self.config.support.max_points;
        for i in 0..self.data.len() {
            for s in [self.data.state(i), self.data.next_state(i)] {
                if support.len() < cap {
                    support.try_admit(s);
                }
            }
        }
        for s in &self.task.start_states {
            if support.len() < cap {
                support.try_admit(s);
            }
        }
        let mut candidate = vec![0.0; ds];
        let b = &self.task.state_box;
        for k in 1..=self.config.support.spread_candidates {
            if support.len() >= cap {
                break;
            }
            for d in 0..ds {
                candidate[d] = b.lo[d] + (b.hi[d] - b.lo[d]) * halton(k, d);
            }
            support.try_admit(&candidate);
        }

        let mut vi_sweeps = 0;
        let mut value = self.value_function(&support, &hyper)?;
        let report = value_iteration(
            &dynamics,
            &reward,
            &mut value,
            &self.task.action_box,
            &self.config.vi,
        )?;
        vi_sweeps += report.sweeps;
        let mut vi_converged = report.converged;

        if self.config.support.rollouts && support.len() < cap {
            let before = support.len();
            self.rollouts(&dynamics, &reward, &value, &mut support)?;
            if support.len() > before {
                let mut grown = self.value_function(&support, &hyper)?;
                // Start the second round from the first round's values and actions.
                let warm_values: Vec<f64> = (0..grown.len())
                    .map(|i| value.eval(grown.support_point(i)))
                    .collect();
                let mut warm_actions = Vec::with_capacity(grown.len() * da);
                for i in 0..grown.len() {
                    warm_actions.extend_from_slice(
                        value.action(value.nearest_support(grown.support_point(i))),
                    );
                }
                grown.set_values(&warm_values)?;
                grown.set_actions(&warm_actions)?;
                let report = value_iteration(
                    &dynamics,
                    &reward,
                    &mut grown,
                    &self.task.action_box,
                    &self.config.vi,
                )?;
                vi_sweeps += report.sweeps;
                vi_converged = report.converged;
                value = grown;
            }
        }

        self.version += 1;
        let model = LearnedModel {
            version: self.version,
            dynamics,
            policy: Some(Policy {
                reward_spec: self.task.reward.clone(),
                reward,
                gamma: self.config.vi.gamma,
                action_box: self.task.action_box.clone(),
                value,
            }),
        };
        let stats = LearnStats {
            transitions: self.data.len(),
            support_points: model.policy.as_ref().map_or(0, |p| p.value.len()),
            vi_sweeps,
            vi_converged,
            fit_seconds,
            seconds: started.elapsed().as_secs_f64(),
        };
        self.previous = Some(model.clone());
        Ok((model, stats))
    }

    /// A value function on the admitted points, warm-started from the previous model's.
    fn value_function(
        &self,
        support: &SupportSet,
        hyper: &GpHyperparameters,
    ) -> Result<ValueFunction, GpError> {
        let da = self.task.action_dim();
        let mut value = ValueFunction::new(
            self.task.state_dim(),
            da,
            support.points().to_vec(),
            hyper.clone(),
        )?;
        if let Some(previous) = self.previous.as_ref().and_then(|m| m.policy.as_ref()) {
            let old = &previous.value;
            let values: Vec<f64> = (0..value.len())
                .map(|i| old.eval(value.support_point(i)))
                .collect();
            let mut actions = Vec::with_capacity(value.len() * da);
            for i in 0..value.len() {
                actions.extend_from_slice(old.action(old.nearest_support(value.support_point(i))));
            }
            value.set_values(&values)?;
            value.set_actions(&actions)?;
        }
        Ok(value)
    }

    /// Mean-propagation rollouts of the current policy on the learned model from the start
    /// states; every visited state is offered to the support set.
    fn rollouts(
        &self,
        dynamics: &DynamicsModel,
        reward: &crate::expectation::SeSum,
        value: &ValueFunction,
        support: &mut SupportSet,
    ) -> Result<(), LearnError> {
        let q = ActionValue {
            dynamics,
            reward,
            value: Some(value.as_se_sum()),
            gamma: self.config.vi.gamma,
        };
        let mut search = ActionSearch::new(
            dynamics,
            self.task.action_box.clone(),
            SearchConfig::default(),
        )
        .map_err(ViError::from)?;
        let (ds, da) = (self.task.state_dim(), self.task.action_dim());
        let mut ws = crate::dynamics::DynamicsModel::workspace(dynamics);
        let (mut mean, mut var) = (vec![0.0; ds], vec![0.0; ds]);
        let mut action = vec![0.0; da];
        for start in &self.task.start_states {
            let mut s = start.clone();
            for _ in 0..self.task.decisions {
                let stored = value.action(value.nearest_support(&s)).to_vec();
                search.search(&q, &s, &[&stored], &mut action);
                dynamics.predict(&s, &action, &mut ws, &mut mean, &mut var);
                if mean.iter().any(|v| !v.is_finite()) {
                    break;
                }
                s.copy_from_slice(&mean);
                if support.len() >= self.config.support.max_points {
                    return Ok(());
                }
                support.try_admit(&s);
            }
        }
        Ok(())
    }
}
