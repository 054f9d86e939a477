//! [`RobotinoRestConfig`]: the `[plant.robotino_rest]` table of the REST bridge and its range
//! checks.

use crate::plant::robotino::kinematics::OmniDriveGeometry;
use serde::{Deserialize, Serialize};

/// The robot stops when it receives no command for this long (Robotino REST API).
pub const ROBOT_COMMAND_TIMEOUT_MS: u64 = 200;

/// Longest `reconnect_timeout_s` (a day).
pub const MAX_RECONNECT_TIMEOUT_S: f64 = 86_400.0;

/// Configuration of [`RobotinoRest`](super::RobotinoRest) (the `[plant.robotino_rest]` table). Missing fields take
/// their defaults; unknown fields are rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotinoRestConfig {
    /// Base URL of the robot's REST API, e.g. `http://192.168.0.1` for a Robotino on port 80
    /// or `http://127.0.0.1:8080` for `robotino-sim`. Plain `http://` only (no TLS is built
    /// in). Default `http://127.0.0.1:8080`.
    pub url: String,
    /// Timeout of each HTTP request, end to end, in milliseconds. Default 50.
    pub request_timeout_ms: u64,
    /// A request that failed for want of the robot (connection refused, reset or lost, no
    /// answer in time) is sent again while less than this many milliseconds have passed since
    /// its first attempt (each retry's timeout cut to what is left), so one lost request costs
    /// no episode; below the robot's 200 ms watchdog. 0: no retry. Default 150.
    pub retry_budget_ms: u64,
    /// A robot that stays unavailable past the retry ends the episode (see
    /// [`PlantError::Unavailable`](crate::plant::PlantError::Unavailable)); [`Plant::wait_available`](crate::plant::Plant::wait_available) then polls it with a back-off
    /// doubling from 20 ms to `reconnect_poll_max_ms`, and gives up after this many seconds.
    /// Default 300.
    pub reconnect_timeout_s: f64,
    /// Longest pause between two polls of an unavailable robot, milliseconds. Default 1000.
    pub reconnect_poll_max_ms: u64,
    /// The keep-alive thread re-sends the command when none was sent for this long, in
    /// milliseconds; must be below the robot's 200 ms. Default 100.
    pub keepalive_ms: u64,
    /// When no [`Plant::tick`](crate::plant::Plant::tick) came for this long (milliseconds), the keep-alive thread stops
    /// the robot (sends zero velocity) until the next tick. Default 100.
    pub command_timeout_ms: u64,
    /// Control rate in Hz; one tick is `1 / control_hz` seconds. Default 50.
    pub control_hz: f64,
    /// Whether [`Plant::tick`](crate::plant::Plant::tick) sleeps until the end of its control period on an absolute
    /// schedule (a real robot). `false` runs the requests back to back, for an emulator whose
    /// time advances per request (`robotino-sim --clock stepped`) or a caller that paces the
    /// ticks. Default true.
    pub realtime: bool,
    /// Motor speed limit in rpm: actions are clamped to `±motor_limit_rpm`, and it is the
    /// action box. Default 3000.
    pub motor_limit_rpm: f64,
    /// Drive geometry, for turning wheel speeds into body velocity. Default: Robotino 3.
    pub geometry: OmniDriveGeometry,
    /// At rest means a linear speed `|(vx, vy)|` at most this, m/s. Default 0.002.
    pub rest_speed_mps: f64,
    /// At rest means an angular speed `|ω|` at most this, rad/s. Default 0.01.
    pub rest_omega_radps: f64,
    /// Consecutive readings at rest that end the wait in [`Plant::reset`](crate::plant::Plant::reset). Default 3.
    pub rest_readings: u32,
    /// Longest wait for rest in [`Plant::reset`](crate::plant::Plant::reset), milliseconds; the episode then starts from
    /// the last reading anyway (counted in [`RestStats::rest_timeouts`](super::RestStats::rest_timeouts)). Default 3000.
    pub rest_timeout_ms: u64,
    /// Path of an emulator's true-pose endpoint (`"/data/truth"` on `robotino-sim`; the real
    /// robot has none), in the odometry's format. When set, [`Plant::ground_truth`](crate::plant::Plant::ground_truth) reads it.
    /// Default: none.
    pub truth_path: Option<String>,
}

impl Default for RobotinoRestConfig {
    fn default() -> Self {
        Self {
            url: "http://127.0.0.1:8080".into(),
            request_timeout_ms: 50,
            retry_budget_ms: 150,
            reconnect_timeout_s: 300.0,
            reconnect_poll_max_ms: 1000,
            keepalive_ms: 100,
            command_timeout_ms: 100,
            control_hz: 50.0,
            realtime: true,
            motor_limit_rpm: 3000.0,
            geometry: OmniDriveGeometry::default(),
            rest_speed_mps: 0.002,
            rest_omega_radps: 0.01,
            rest_readings: 3,
            rest_timeout_ms: 3000,
            truth_path: None,
        }
    }
}

impl RobotinoRestConfig {
    /// Checks every field's range; the error names the offending field.
    pub fn validate(&self) -> Result<(), String> {
        self.geometry.validate()?;
        let url = self.url.trim();
        match url.strip_prefix("http://") {
            Some(rest) if !rest.is_empty() && !rest.starts_with('/') => {}
            Some(_) => return Err(format!("url has no host: `{}`", self.url)),
            None if url.starts_with("https://") => {
                return Err(format!(
                    "url `{}`: https is not supported (built without TLS); use http://",
                    self.url
                ))
            }
            None => return Err(format!("url must start with http://, got `{}`", self.url)),
        }
        let ranges = [
            ("request_timeout_ms", self.request_timeout_ms, 1, 10_000),
            (
                "retry_budget_ms",
                self.retry_budget_ms,
                0,
                ROBOT_COMMAND_TIMEOUT_MS - 1,
            ),
            (
                "reconnect_poll_max_ms",
                self.reconnect_poll_max_ms,
                1,
                60_000,
            ),
            (
                "keepalive_ms",
                self.keepalive_ms,
                1,
                ROBOT_COMMAND_TIMEOUT_MS - 1,
            ),
            ("command_timeout_ms", self.command_timeout_ms, 1, 60_000),
            ("rest_readings", u64::from(self.rest_readings), 1, 10_000),
            ("rest_timeout_ms", self.rest_timeout_ms, 1, 600_000),
        ];
        for (name, v, lo, hi) in ranges {
            if !(lo..=hi).contains(&v) {
                let why = if name == "keepalive_ms" || name == "retry_budget_ms" {
                    " (the robot stops after 200 ms without a command)"
                } else {
                    ""
                };
                return Err(format!("{name} must be in {lo}..={hi}{why}, got {v}"));
            }
        }
        if !(self.control_hz.is_finite() && self.control_hz > 0.0 && self.control_hz <= 1000.0) {
            return Err(format!(
                "control_hz must be in (0, 1000], got {}",
                self.control_hz
            ));
        }
        let t = self.reconnect_timeout_s;
        if !(t.is_finite() && t > 0.0 && t <= MAX_RECONNECT_TIMEOUT_S) {
            return Err(format!(
                "reconnect_timeout_s must be in (0, {MAX_RECONNECT_TIMEOUT_S}], got {t}"
            ));
        }
        for (name, v) in [
            ("motor_limit_rpm", self.motor_limit_rpm),
            ("rest_speed_mps", self.rest_speed_mps),
            ("rest_omega_radps", self.rest_omega_radps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if let Some(p) = &self.truth_path {
            if !p.starts_with('/') {
                return Err(format!("truth_path must start with `/`, got `{p}`"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_defaults_validation_and_toml() {
        let d = RobotinoRestConfig::default();
        d.validate().unwrap();
        assert!(d.keepalive_ms < ROBOT_COMMAND_TIMEOUT_MS && d.realtime);
        let c: RobotinoRestConfig =
            toml::from_str("url = \"http://10.0.0.2\"\nkeepalive_ms = 150\n").unwrap();
        assert_eq!(c.url, "http://10.0.0.2");
        assert_eq!(c.keepalive_ms, 150);
        assert_eq!(c.request_timeout_ms, 50);
        c.validate().unwrap();
        assert!(toml::from_str::<RobotinoRestConfig>("keepalive = 1").is_err());
        let bad = |f: fn(&mut RobotinoRestConfig), key: &str| {
            let mut c = RobotinoRestConfig::default();
            f(&mut c);
            let e = c.validate().unwrap_err();
            assert!(e.contains(key), "{key}: {e}");
        };
        bad(|c| c.keepalive_ms = 200, "keepalive_ms");
        bad(|c| c.keepalive_ms = 0, "keepalive_ms");
        bad(|c| c.retry_budget_ms = 200, "retry_budget_ms");
        bad(|c| c.reconnect_timeout_s = 0.0, "reconnect_timeout_s");
        bad(|c| c.reconnect_timeout_s = f64::NAN, "reconnect_timeout_s");
        bad(|c| c.reconnect_timeout_s = 1e9, "reconnect_timeout_s");
        bad(|c| c.reconnect_poll_max_ms = 0, "reconnect_poll_max_ms");
        bad(|c| c.request_timeout_ms = 0, "request_timeout_ms");
        bad(|c| c.url = "robot:80".into(), "url");
        bad(|c| c.url = "http://".into(), "url");
        bad(|c| c.url = "https://robot".into(), "https");
        bad(|c| c.control_hz = f64::NAN, "control_hz");
        bad(|c| c.motor_limit_rpm = 0.0, "motor_limit_rpm");
        bad(|c| c.rest_readings = 0, "rest_readings");
        bad(|c| c.truth_path = Some("data/truth".into()), "truth_path");
        bad(|c| c.geometry.rw = -1.0, "geometry.rw");
    }
}
