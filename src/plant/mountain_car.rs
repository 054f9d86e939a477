//! Mountain car with the dynamics of Gymnasium's `MountainCarContinuous-v0` (SPEC §7).
//!
//! One [`Plant::tick`] is one Gymnasium step:
//!
//! ```text
//! force = clip(a, −1, 1)
//! v ← clip(v + 0.0015·force − 0.0025·cos(3x), −0.07, 0.07)
//! x ← clip(x + v, −1.2, 0.6)
//! if x == −1.2 and v < 0 { v ← 0 }
//! ```
//!
//! Episodes start at `x ~ U[−0.6, −0.4)`, `v = 0`. The observation is `[x, v]`, noise free.
//! Gymnasium computes in `f64` but stores the state as `float32` after each step; this
//! implementation keeps `f64` throughout (the SPEC's formula), so trajectories agree with
//! Gymnasium's to float32 rounding, not bit for bit.

use crate::plant::{Plant, PlantError, PlantSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Leftmost position (the wall), in position units.
pub const MIN_POSITION: f64 = -1.2;
/// Rightmost position.
pub const MAX_POSITION: f64 = 0.6;
/// Speed limit: the velocity is clipped to `±MAX_SPEED` per step.
pub const MAX_SPEED: f64 = 0.07;
/// Velocity gained per step per unit of force.
pub const POWER: f64 = 0.0015;
/// Gravity coefficient: the slope term is `−GRAVITY · cos(3x)`.
pub const GRAVITY: f64 = 0.0025;
/// Position at or beyond which the goal is reached (Gymnasium's `goal_position`).
pub const GOAL_POSITION: f64 = 0.45;
/// Lower end of the uniform start-position interval.
pub const START_LOW: f64 = -0.6;
/// Upper end of the uniform start-position interval.
pub const START_HIGH: f64 = -0.4;
/// Duration of one simulation step in seconds: Gymnasium's environment has no time unit, so one
/// step counts as one second (it sets the discount horizon of `learner.vi.horizon_s`).
pub const TICK_SECONDS: f64 = 1.0;

/// Configuration of [`MountainCar`]. The dynamics are fixed (they are Gymnasium's); only the
/// start can be changed.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MountainCarConfig {
    /// Fixed start position for every episode, in `[−1.2, 0.6]` (velocity still starts at 0).
    /// `None` (default) draws it uniformly from `[−0.6, −0.4)` as Gymnasium does.
    pub start_position: Option<f64>,
}

/// One step of the `MountainCarContinuous-v0` dynamics from `(x, v)` under the action `a`
/// (clipped to `[−1, 1]`); returns the next `(x, v)`.
pub fn step(x: f64, v: f64, a: f64) -> (f64, f64) {
    let force = a.clamp(-1.0, 1.0);
    let mut v = (v + POWER * force - GRAVITY * (3.0 * x).cos()).clamp(-MAX_SPEED, MAX_SPEED);
    let x = (x + v).clamp(MIN_POSITION, MAX_POSITION);
    if x == MIN_POSITION && v < 0.0 {
        v = 0.0;
    }
    (x, v)
}

/// The mountain car plant: state `[x, v]`, action `[force]` in `[−1, 1]`, one tick = one step.
#[derive(Debug, Clone)]
pub struct MountainCar {
    config: MountainCarConfig,
    spec: PlantSpec,
    rng: ChaCha8Rng,
    x: f64,
    v: f64,
    force: f64,
}

impl MountainCar {
    /// A mountain car at a start state drawn from `ChaCha8Rng::seed_from_u64(seed)` (or at the
    /// configured fixed start). Fails with [`PlantError::Backend`] if `start_position` is not a
    /// finite position in `[−1.2, 0.6]`.
    pub fn new(config: MountainCarConfig, seed: u64) -> Result<Self, PlantError> {
        if let Some(x) = config.start_position {
            if !(MIN_POSITION..=MAX_POSITION).contains(&x) {
                return Err(PlantError::Backend(format!(
                    "invalid mountain car config: start_position must lie in [{MIN_POSITION}, {MAX_POSITION}], got {x}"
                )));
            }
        }
        let spec = PlantSpec {
            state_dim: 2,
            action_dim: 1,
            action_lo: vec![-1.0],
            action_hi: vec![1.0],
            tick_seconds: TICK_SECONDS,
            self_paced: false,
            state_names: vec!["x".to_string(), "v".to_string()],
        };
        let mut car = Self {
            config,
            spec,
            rng: ChaCha8Rng::seed_from_u64(seed),
            x: 0.0,
            v: 0.0,
            force: 0.0,
        };
        car.start_episode();
        Ok(car)
    }

    /// Restarts the start-state stream from `seed` (does not move the car).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// The configuration this plant was built with.
    pub fn config(&self) -> &MountainCarConfig {
        &self.config
    }

    /// Current state `[x, v]`.
    pub fn state(&self) -> [f64; 2] {
        [self.x, self.v]
    }

    /// Teleports the car to `(x, v)` (a simulator may), e.g. to evaluate a policy from given
    /// states. Fails with [`PlantError::Backend`] if `x ∉ [−1.2, 0.6]` or `|v| > 0.07`.
    pub fn set_state(&mut self, x: f64, v: f64) -> Result<(), PlantError> {
        if !(MIN_POSITION..=MAX_POSITION).contains(&x) || !(-MAX_SPEED..=MAX_SPEED).contains(&v) {
            return Err(PlantError::Backend(format!(
                "mountain car state out of range: x = {x} (must be in [{MIN_POSITION}, {MAX_POSITION}]), \
                 v = {v} (must be in [-{MAX_SPEED}, {MAX_SPEED}])"
            )));
        }
        self.x = x;
        self.v = v;
        Ok(())
    }

    /// Whether the car is at or beyond the goal, `x ≥ 0.45` (the SPEC's success condition).
    pub fn position_goal_reached(&self) -> bool {
        self.x >= GOAL_POSITION
    }

    /// The force (clipped action) currently held.
    pub fn force(&self) -> f64 {
        self.force
    }

    fn start_episode(&mut self) {
        self.x = match self.config.start_position {
            Some(x) => x,
            None => self.rng.random_range(START_LOW..START_HIGH),
        };
        self.v = 0.0;
        self.force = 0.0;
    }
}

impl Plant for MountainCar {
    fn spec(&self) -> &PlantSpec {
        &self.spec
    }

    /// Draws a new start state (`x ~ U[−0.6, −0.4)` or the fixed start, `v = 0`) and clears the
    /// held action.
    fn reset(&mut self) -> Result<(), PlantError> {
        self.start_episode();
        Ok(())
    }

    /// Holds the force `clip(action[0], −1, 1)`; rejects a wrong length or a non-finite value.
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        if action.len() != 1 {
            return Err(PlantError::InvalidAction(format!(
                "mountain car action must have 1 entry, got {}",
                action.len()
            )));
        }
        if !action[0].is_finite() {
            return Err(PlantError::InvalidAction(format!(
                "mountain car force is not finite: {}",
                action[0]
            )));
        }
        self.force = action[0].clamp(-1.0, 1.0);
        Ok(())
    }

    /// One Gymnasium step under the held force.
    fn tick(&mut self) -> Result<(), PlantError> {
        (self.x, self.v) = step(self.x, self.v, self.force);
        Ok(())
    }

    /// Writes `[x, v]`.
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        if out.len() != 2 {
            return Err(PlantError::Backend(format!(
                "mountain car observation buffer must have length 2, got {}",
                out.len()
            )));
        }
        out[0] = self.x;
        out[1] = self.v;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixed(x0: f64) -> MountainCar {
        MountainCar::new(
            MountainCarConfig {
                start_position: Some(x0),
            },
            0,
        )
        .unwrap()
    }

    #[test]
    fn four_steps_by_hand() {
        // From x = −0.5, v = 0 under full throttle a = 1:
        // step 1: cos(−1.5) = 0.0707372016677029
        //   v = 0 + 0.0015 − 0.0025·0.0707372016677029 = 0.0013231569958307428
        //   x = −0.5 + v = −0.49867684300416926
        // step 2: cos(3x) = 0.07469616138732578 → v = 0.002636416592362428, x = −0.49604042641180685
        // step 3: cos(3x) = 0.0825808968309302 → v = 0.003929964350285103, x = −0.49211046206152176
        // step 4: cos(3x) = 0.09432450833221374 → v = 0.00519415307945457, x = −0.48691630898206717
        let expected = [
            (-0.498_676_843_004_169_26, 0.001_323_156_995_830_742_8),
            (-0.496_040_426_411_806_85, 0.002_636_416_592_362_428),
            (-0.492_110_462_061_521_76, 0.003_929_964_350_285_103),
            (-0.486_916_308_982_067_17, 0.005_194_153_079_454_57),
        ];
        let mut car = fixed(-0.5);
        car.reset().unwrap();
        assert_eq!(car.state(), [-0.5, 0.0]);
        car.apply(&[1.0]).unwrap();
        let mut obs = [0.0; 2];
        for (k, &(x, v)) in expected.iter().enumerate() {
            car.tick().unwrap();
            car.observe(&mut obs).unwrap();
            assert!((obs[0] - x).abs() < 1e-15, "step {k}: x {} vs {x}", obs[0]);
            assert!((obs[1] - v).abs() < 1e-15, "step {k}: v {} vs {v}", obs[1]);
        }
        // Step 1 spelled out from the formula, to tie the numbers to it.
        let v1 = 0.0015 - 0.0025 * 0.070_737_201_667_702_9;
        assert!((expected[0].1 - v1).abs() < 1e-17);
    }

    #[test]
    fn velocity_clip_wall_rule_and_right_edge() {
        // Velocity clip: x = −0.9, v = 0.0695, a = 1: cos(−2.7) = −0.90407,
        // v = 0.0695 + 0.0015 + 0.0022602 = 0.07326 → clipped to 0.07; x = −0.83.
        assert_eq!(step(-0.9, 0.0695, 1.0).1, 0.07);
        assert!((step(-0.9, 0.0695, 1.0).0 - -0.83).abs() < 1e-15);
        // Left wall: x = −1.15, v = −0.07, a = −1: cos(−3.45) = −0.95282,
        // v = −0.07 − 0.0015 + 0.0023820 = −0.069118, x = −1.219 → −1.2 and v < 0 → v = 0.
        let (x, v) = step(-1.15, -0.07, -1.0);
        assert_eq!(x, -1.2);
        assert_eq!(v, 0.0);
        // Speed also clips downward: from −0.0695 at x = −0.2 (cos(−0.6) = 0.82534):
        // v = −0.0695 − 0.0015 − 0.0020633 → −0.07.
        assert_eq!(step(-0.2, -0.0695, -1.0).1, -0.07);
        // Right edge: position clips at 0.6, velocity is kept (cos(1.74) = −0.16840).
        let (x, v) = step(0.58, 0.05, 0.0);
        assert_eq!(x, 0.6);
        assert!((v - (0.05 + 0.0025 * 0.168_397_447_949_077_02)).abs() < 1e-15);
        // At the wall with a positive velocity nothing is zeroed.
        let (x, v) = step(-1.2, 0.0, 1.0);
        assert!(x > -1.2 && v > 0.0);
    }

    #[test]
    fn action_is_clipped_and_validated() {
        let run = |a: f64| {
            let mut car = fixed(-0.5);
            car.apply(&[a]).unwrap();
            for _ in 0..5 {
                car.tick().unwrap();
            }
            car.state()
        };
        assert_eq!(run(2.0), run(1.0));
        assert_eq!(run(-7.0), run(-1.0));
        assert_ne!(run(0.5), run(1.0));
        let mut car = fixed(-0.5);
        car.apply(&[3.0]).unwrap();
        assert_eq!(car.force(), 1.0);
        assert!(matches!(car.apply(&[]), Err(PlantError::InvalidAction(_))));
        assert!(matches!(
            car.apply(&[0.1, 0.2]),
            Err(PlantError::InvalidAction(_))
        ));
        match car.apply(&[f64::NAN]) {
            Err(PlantError::InvalidAction(m)) => assert!(m.contains("not finite")),
            other => panic!("expected InvalidAction, got {other:?}"),
        }
        assert_eq!(car.force(), 1.0, "a rejected action keeps the held force");
        let mut out = [0.0; 2];
        car.safe_action(&mut out[..1]);
        assert_eq!(out[0], 0.0);
        assert!(car.observe(&mut [0.0; 3]).is_err());
    }

    #[test]
    fn random_starts_are_uniform_seeded_and_at_rest() {
        let mut car = MountainCar::new(MountainCarConfig::default(), 11).unwrap();
        let mut xs = Vec::new();
        for _ in 0..4000 {
            car.apply(&[1.0]).unwrap();
            car.tick().unwrap();
            car.reset().unwrap();
            let [x, v] = car.state();
            assert!((START_LOW..START_HIGH).contains(&x));
            assert_eq!(v, 0.0);
            xs.push(x);
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        // U[−0.6, −0.4): mean −0.5, std 0.2/√12 = 0.057735.
        assert!(
            (mean + 0.5).abs() < 4.0 * 0.057_735 / n.sqrt(),
            "mean {mean}"
        );
        assert!((var.sqrt() / 0.057_735 - 1.0).abs() < 0.05);
        // After reset the held force is cleared: a tick is the free dynamics.
        let [x0, _] = car.state();
        car.tick().unwrap();
        assert_eq!(car.state(), {
            let (x, v) = step(x0, 0.0, 0.0);
            [x, v]
        });
        let start = |seed| {
            MountainCar::new(MountainCarConfig::default(), seed)
                .unwrap()
                .state()
        };
        assert_eq!(start(5), start(5));
        assert_ne!(start(5), start(6));
    }

    #[test]
    fn spec_goal_and_config() {
        let mut car = fixed(0.0);
        let s = car.spec();
        assert_eq!((s.state_dim, s.action_dim), (2, 1));
        assert_eq!(
            (s.action_lo.clone(), s.action_hi.clone()),
            (vec![-1.0], vec![1.0])
        );
        assert_eq!(s.tick_seconds, 1.0);
        assert!(!car.position_goal_reached());
        car.set_state(0.45, 0.0).unwrap();
        assert!(car.position_goal_reached());
        car.set_state(0.4499, 0.01).unwrap();
        assert!(!car.position_goal_reached());
        assert!(car.set_state(0.7, 0.0).is_err());
        assert!(car.set_state(0.0, 0.08).is_err());
        assert!(car.set_state(f64::NAN, 0.0).is_err());
        // Full throttle from the valley floor alone does not reach the goal; bang-bang on the
        // sign of v does, within Gymnasium's 999-step limit.
        let mut car = fixed(-0.5);
        car.apply(&[1.0]).unwrap();
        for _ in 0..300 {
            car.tick().unwrap();
            assert!(!car.position_goal_reached());
        }
        let mut car = fixed(-0.5);
        let mut reached = None;
        for t in 0..999 {
            let a = if car.state()[1] >= 0.0 { 1.0 } else { -1.0 };
            car.apply(&[a]).unwrap();
            car.tick().unwrap();
            if car.position_goal_reached() {
                reached = Some(t);
                break;
            }
        }
        assert!(reached.is_some());
        let c: MountainCarConfig = toml::from_str("start_position = -0.45").unwrap();
        assert_eq!(c.start_position, Some(-0.45));
        assert_eq!(
            toml::from_str::<MountainCarConfig>("").unwrap(),
            MountainCarConfig::default()
        );
        assert!(toml::from_str::<MountainCarConfig>("start = 1.0").is_err());
        let bad = MountainCarConfig {
            start_position: Some(1.0),
        };
        assert!(matches!(
            MountainCar::new(bad, 0),
            Err(PlantError::Backend(_))
        ));
        let bad = MountainCarConfig {
            start_position: Some(f64::NAN),
        };
        assert!(MountainCar::new(bad, 0).is_err());
    }
}
