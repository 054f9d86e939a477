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
pub use sim::{BodyRampConfig, RobotinoSim, RobotinoSimConfig};
