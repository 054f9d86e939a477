//! The run's one control rate, `plant.control_hz`: the robot's tick (its simulator's step, or
//! one command and one reading of the REST robot) and the pace at which the stack runs the
//! plant (mountain car's tick is a simulated second whatever the pace).
//!
//! The keys that set it before this one, `plant.robotino.control_hz`,
//! `plant.robotino_rest.control_hz` and `stack.control_hz`, keep working in files and in
//! `--set`: an override of any of them sets `plant.control_hz` too ([`with_control_rate_aliases`]),
//! and in a file they count when they are away from their defaults. Two keys that give
//! different rates are an error naming both. The resolved rate is written back into every
//! table that reads one ([`apply_control_rate`]), so a recorded config says it once per table,
//! consistently.

use super::run::RunConfig;
use super::task::TaskKind;
use crate::config::ValidationError;
use crate::plant::robotino::{RobotinoRestConfig, RobotinoSimConfig};

/// The control-rate key.
pub const CONTROL_RATE_KEY: &str = "plant.control_hz";

/// The keys that set the control rate before [`CONTROL_RATE_KEY`]; still read.
pub const OLDER_CONTROL_RATE_KEYS: [&str; 3] = [
    "plant.robotino.control_hz",
    "plant.robotino_rest.control_hz",
    "stack.control_hz",
];

/// `overrides` with `plant.control_hz=VALUE` added after each override of an older
/// control-rate key, so that `--set plant.robotino.control_hz=100` on a file that sets
/// `plant.control_hz = 50` means 100, as it did before the key existed.
pub fn with_control_rate_aliases(overrides: &[String]) -> Vec<String> {
    let mut out = Vec::with_capacity(overrides.len());
    for o in overrides {
        out.push(o.clone());
        if let Some((key, value)) = o.split_once('=') {
            if OLDER_CONTROL_RATE_KEYS.contains(&key.trim()) {
                out.push(format!("{CONTROL_RATE_KEY}={value}"));
            }
        }
    }
    out
}

/// The control rate `config` asks for, Hz: the one value its control-rate keys give, or the
/// plant's default (the robot's 50 Hz; mountain car one tick per second, real time; a
/// Gymnasium environment its own time step, else one tick per second). Two keys
/// that disagree are an error on the first, naming the second.
pub fn control_rate(config: &RunConfig) -> Result<f64, ValidationError> {
    let robot_sim_default = RobotinoSimConfig::default().control_hz;
    let robot_rest_default = RobotinoRestConfig::default().control_hz;
    let plant = &config.plant;
    let given = [
        (CONTROL_RATE_KEY, plant.control_hz),
        (
            OLDER_CONTROL_RATE_KEYS[0],
            Some(plant.robotino.control_hz).filter(|hz| *hz != robot_sim_default),
        ),
        (
            OLDER_CONTROL_RATE_KEYS[1],
            Some(plant.robotino_rest.control_hz).filter(|hz| *hz != robot_rest_default),
        ),
        (OLDER_CONTROL_RATE_KEYS[2], config.stack.control_hz),
    ];
    let mut chosen: Option<(&str, f64)> = None;
    for (key, hz) in given {
        let Some(hz) = hz else { continue };
        match chosen {
            None => chosen = Some((key, hz)),
            Some((first, rate)) if rate != hz => {
                return Err(ValidationError::new(
                    first,
                    format!(
                        "is {rate}, and {key} is {hz}: both set the control rate; give one \
                         (expected {CONTROL_RATE_KEY} alone)"
                    ),
                ))
            }
            Some(_) => {}
        }
    }
    Ok(match (chosen, config.task.kind) {
        (Some((_, hz)), _) => hz,
        (None, TaskKind::Robotino) => robot_sim_default,
        (None, TaskKind::MountainCar) => 1.0 / crate::plant::mountain_car::TICK_SECONDS,
        // A Gymnasium environment's own time step, else one tick per second.
        (None, TaskKind::Gymnasium) => config.plant.gymnasium.default_control_hz(),
    })
}

/// Writes `hz` into every table of `config` that reads the control rate: `plant.control_hz`,
/// and for the robot both backends' tables; `stack.control_hz` is cleared (the stack reads
/// `plant.control_hz`).
pub fn apply_control_rate(config: &mut RunConfig, hz: f64) {
    config.plant.control_hz = Some(hz);
    config.stack.control_hz = None;
    if config.task.kind == TaskKind::Robotino {
        config.plant.robotino.control_hz = hz;
        config.plant.robotino_rest.control_hz = hz;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> RunConfig {
        let text =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/robotino.toml"))
                .unwrap();
        toml::from_str(&text).unwrap()
    }

    #[test]
    fn an_older_key_alone_sets_the_rate_and_agreeing_keys_are_one_rate() {
        let mut c = robot();
        c.plant.control_hz = None;
        c.plant.robotino.control_hz = 100.0;
        assert_eq!(control_rate(&c).unwrap(), 100.0);
        c.stack.control_hz = Some(100.0);
        assert_eq!(control_rate(&c).unwrap(), 100.0);
        apply_control_rate(&mut c, 100.0);
        assert_eq!(c.plant.robotino_rest.control_hz, 100.0);
        assert_eq!(c.plant.control_hz, Some(100.0));
        assert_eq!(control_rate(&c).unwrap(), 100.0);
    }

    #[test]
    fn two_keys_that_disagree_are_an_error_naming_both() {
        let mut c = robot();
        c.plant.control_hz = Some(50.0);
        c.plant.robotino_rest.control_hz = 20.0;
        let e = control_rate(&c).unwrap_err();
        assert_eq!(e.key, CONTROL_RATE_KEY);
        assert!(
            e.reason.contains("plant.robotino_rest.control_hz is 20"),
            "{}",
            e.reason
        );
    }

    #[test]
    fn no_key_gives_the_plants_own_rate() {
        let mut c = robot();
        c.plant.control_hz = None;
        assert_eq!(control_rate(&c).unwrap(), 50.0);
        c.task.kind = TaskKind::MountainCar;
        assert_eq!(control_rate(&c).unwrap(), 1.0);
    }

    #[test]
    fn an_override_of_an_older_key_also_sets_the_new_one() {
        let given = vec![
            "task.decisions=3".to_string(),
            "stack.control_hz = 200".to_string(),
        ];
        assert_eq!(
            with_control_rate_aliases(&given),
            vec![
                "task.decisions=3".to_string(),
                "stack.control_hz = 200".to_string(),
                "plant.control_hz= 200".to_string(),
            ]
        );
    }
}
