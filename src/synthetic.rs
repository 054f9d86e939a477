//! Synthetic models of a chosen size, for benchmarks and tests that need a realistic model
//! without running the learner: a robot-like plant (pose `(x, y, θ)`, three wheel speeds).

use crate::data::transitions::Transitions;
use crate::dynamics::{DynamicsFitConfig, DynamicsModel};
use crate::gp::GpHyperparameters;
use crate::halton::halton;
use crate::model::{LearnedModel, Policy, RewardSpec};
use crate::plan::Plan;
use crate::policy::ActionBox;
use crate::value::{ValueFunction, ValuePrior};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Largest wheel speed of the synthetic robot, rpm.
pub const WHEEL_RPM_LIMIT: f64 = 3000.0;

/// Pose change of an omni-drive robot over `dt` seconds at constant wheel speeds (rpm), with
/// Robotino 3 geometry; the synthetic ground truth.
pub fn omni_drive_step(pose: [f64; 3], wheels: [f64; 3], dt: f64) -> [f64; 3] {
    let angles = [60f64.to_radians(), 180f64.to_radians(), 300f64.to_radians()];
    let (rb, rw, gear) = (0.175, 0.060, 32.0);
    let k = 60.0 * gear / (2.0 * std::f64::consts::PI * rw);
    // Least-squares inverse of m_i = k(−sin θ_i vx + cos θ_i vy + rb ω) for three wheels at 120°.
    let (mut vx, mut vy, mut w) = (0.0, 0.0, 0.0);
    for (a, m) in angles.iter().zip(wheels) {
        vx += -a.sin() * m * 2.0 / 3.0 / k;
        vy += a.cos() * m * 2.0 / 3.0 / k;
        w += m / (3.0 * rb * k);
    }
    let theta_mid = pose[2] + 0.5 * w * dt;
    let (s, c) = theta_mid.sin_cos();
    [
        pose[0] + (c * vx - s * vy) * dt,
        pose[1] + (s * vx + c * vy) * dt,
        pose[2] + w * dt,
    ]
}

/// A robot-sized learned model: `transitions` random transitions of the synthetic robot
/// (0.5 s decisions), `support_points` Halton-spread support points around a 1 m forward
/// task, and a value function (zero prior, discount 0.5) fitted to a smooth guess, with a
/// policy for the 1 m goal.
pub fn robot_model(transitions: usize, support_points: usize, seed: u64) -> LearnedModel {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut data = Transitions::new(3, 3);
    for _ in 0..transitions {
        let s = [
            rng.random_range(-0.1..1.1),
            rng.random_range(-0.1..0.1),
            rng.random_range(-0.1..0.1),
        ];
        let a = [
            rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT),
            rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT),
            rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT),
        ];
        let n = omni_drive_step(s, a, 0.5);
        // The data set was built from finite values of the right length.
        data.push(&s, &a, &n)
            .unwrap_or_else(|e| panic!("synthetic data: {e}"));
    }
    let config = DynamicsFitConfig {
        restarts: 1,
        max_iterations: 100,
        ..Default::default()
    };
    let dynamics =
        DynamicsModel::fit(&data, &config).unwrap_or_else(|e| panic!("synthetic fit: {e}"));
    let mut support = Vec::with_capacity(support_points * 3);
    for k in 1..=support_points {
        support.push(-0.2 + 1.4 * halton(k, 0));
        support.push(-0.3 + 0.6 * halton(k, 1));
        support.push(-0.3 + 0.6 * halton(k, 2));
    }
    let hyper = GpHyperparameters {
        lengthscales: vec![0.25, 0.25, 0.5],
        signal_std: 1.0,
        noise_std: 0.1,
    };
    let mut value = ValueFunction::new(3, 3, support, hyper, ValuePrior::Zero)
        .unwrap_or_else(|e| panic!("synthetic value: {e}"));
    let values: Vec<f64> = (0..value.len())
        .map(|i| {
            let p = value.support_point(i);
            2.0 * (-((p[0] - 1.0).powi(2) + p[1].powi(2)) / (2.0 * 0.4f64.powi(2))).exp()
        })
        .collect();
    let actions: Vec<f64> = (0..value.len() * 3)
        .map(|_| rng.random_range(-WHEEL_RPM_LIMIT..WHEEL_RPM_LIMIT))
        .collect();
    value
        .set_values(&values)
        .unwrap_or_else(|e| panic!("synthetic values: {e}"));
    value
        .set_actions(&actions)
        .unwrap_or_else(|e| panic!("synthetic actions: {e}"));
    let reward_spec = RewardSpec {
        goal: vec![1.0, 0.0, 0.0],
        weights: vec![1.0, 1.0, 0.0],
        cost_width: 0.25,
        precision: None,
    };
    let reward = reward_spec
        .to_reward()
        .unwrap_or_else(|e| panic!("synthetic reward: {e}"));
    LearnedModel {
        version: 1,
        dynamics,
        policy: Some(Policy {
            reward_spec,
            reward,
            action_box: ActionBox {
                lo: vec![-WHEEL_RPM_LIMIT; 3],
                hi: vec![WHEEL_RPM_LIMIT; 3],
            },
            plan: Plan::Discounted { gamma: 0.5, value },
        }),
    }
}
