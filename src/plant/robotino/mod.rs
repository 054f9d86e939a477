//! The Festo Robotino 3 omni-drive robot: its kinematics and a simulator.
//!
//! - [`kinematics`]: wheel speeds ↔ body velocity for a three-wheeled omni drive (SPEC §7),
//!   robot ↔ world frame transforms and angle wrapping. Shared by the simulator and by any
//!   hardware bridge (which turns the policy's wheel speeds into the body velocity the Robotino
//!   REST API takes).
//! - [`sim`]: [`RobotinoSim`], a [`Plant`](crate::plant::Plant) whose action is the three motor
//!   speed set points in rpm and whose observation is the odometry `[x, y, θ, vx, vy, ω]`, with
//!   set-point ramping, motor lag, wheel slip and odometry noise.
//! - [`rest`]: [`RobotinoRest`], a [`Plant`](crate::plant::Plant) bridge to a real Robotino
//!   (or to `robotino-sim`) through its REST API, with the same action and observation.

pub mod kinematics;
pub mod rest;
pub mod sim;

pub use kinematics::{
    body_displacement, compose_pose, pose_relative_to, robot_to_world, world_to_robot, wrap_angle,
    OmniDriveGeometry, OmniDriveKinematics,
};
pub use rest::{RobotinoRest, RobotinoRestConfig};

use crate::plant::{PlantError, PlantSpec};

/// What every Robotino backend presents: three wheel speeds within `±motor_limit_rpm` in, the
/// odometry `[x, y, θ, vx, vy, ω]` out, one tick every `tick_seconds`.
pub fn robotino_spec(motor_limit_rpm: f64, tick_seconds: f64, self_paced: bool) -> PlantSpec {
    PlantSpec {
        state_dim: 6,
        action_dim: 3,
        action_lo: vec![-motor_limit_rpm; 3],
        action_hi: vec![motor_limit_rpm; 3],
        tick_seconds,
        self_paced,
        state_names: ["x", "y", "theta", "vx", "vy", "omega"]
            .iter()
            .map(|s| s.to_string())
            .collect(),
    }
}

/// A wheel-speed action (rpm) checked for three finite entries and clamped to
/// `±motor_limit_rpm`: what both the simulator and the bridge apply.
pub fn checked_wheel_speeds(action: &[f64], motor_limit_rpm: f64) -> Result<[f64; 3], PlantError> {
    if action.len() != 3 {
        return Err(PlantError::InvalidAction(format!(
            "robotino action must have 3 wheel speeds, got {} entries",
            action.len()
        )));
    }
    if let Some(i) = action.iter().position(|a| !a.is_finite()) {
        return Err(PlantError::InvalidAction(format!(
            "robotino wheel speed {i} is not finite: {}",
            action[i]
        )));
    }
    Ok([0, 1, 2].map(|i| action[i].clamp(-motor_limit_rpm, motor_limit_rpm)))
}
pub use sim::{BodyRampConfig, RobotinoSim, RobotinoSimConfig};
