//! Bridge to a real Festo Robotino (image V4+) through its REST API on HTTP port 80, or to
//! `robotino-sim`, which serves the simulator over the same API.
//!
//! # The API it uses
//!
//! - `GET /data/odometry` → `[x, y, rot, vx, vy, omega, seq]`: the pose in the robot's odometry
//!   frame (accumulated since power-on; m, m, rad), the body-frame velocity (m/s, m/s, rad/s)
//!   and an integer reading sequence number.
//! - `POST /data/omnidrive` with `[vx, vy, omega]`: the body velocity to drive. The robot stops
//!   when no command arrives for 200 ms.
//!
//! # Mapping to [`Plant`]
//!
//! - **Action**: the three motor speeds in rpm, as for [`RobotinoSim`](super::RobotinoSim).
//!   [`Plant::apply`] validates them, clamps them to `±motor_limit_rpm` and turns them into the
//!   body velocity the API takes with the omni-drive model
//!   ([`OmniDriveKinematics::body_from_wheel_speeds`]); that velocity is the held command.
//! - **Tick**: one control period: POST the held command, then (with `realtime = true`) sleep
//!   until the period's end on an absolute schedule, then GET the odometry. With
//!   `realtime = false` the two requests run back to back: that is for an emulator whose time
//!   advances per request (`robotino-sim --clock stepped`), or for a caller that paces the
//!   ticks itself.
//! - **Observation** `[x, y, θ, vx, vy, ω]`: the latest odometry pose expressed in the frame
//!   of the episode's start pose ([`pose_relative_to`]), and the reported body velocity.
//!   [`Plant::observe`] does not talk to the robot; it converts the reading of the last tick
//!   (or reset).
//! - **Reset**: a real robot is not teleported back. [`Plant::reset`] commands zero velocity,
//!   waits until the robot is at rest (speeds below `rest_speed_mps` / `rest_omega_radps` for
//!   `rest_readings` consecutive readings, or `rest_timeout_ms`), and takes the mean pose of
//!   those readings as the new episode's origin: the episode starts where the robot stands.
//! - **Ground truth**: the odometry ([`Plant::observe`]): the robot has nothing better. An
//!   emulator that knows the true pose can serve it (`truth_path`, e.g. `robotino-sim`'s
//!   `GET /data/truth`, which the real robot does not have); ground truth is then that pose
//!   relative to the true pose at the episode's start.
//!
//! # Keep-alive and stopping
//!
//! A background thread re-POSTs the current command whenever no command was sent for
//! `keepalive_ms` (< 200 ms), so the robot keeps its command while the runtime is busy. If no
//! [`Plant::tick`] comes for `command_timeout_ms` (e.g. while the learner fits between
//! episodes, or when a decision is late), the thread replaces the command by zero and stops the
//! robot; the next tick sends the held command again. The thread and the ticks share one mutex
//! around the POST itself, which keeps commands in order (a keep-alive can never land after a
//! newer command); it is uncontended while the runtime ticks, because the keep-alive then has
//! nothing to send. [`RobotinoRest::stop`] stops at once; any error, and dropping the plant,
//! also send zero velocity (best effort).
//!
//! # Errors, retries and outages
//!
//! Every error names the method and URL and what failed: connection refused, no answer within
//! the timeout, an HTTP status other than 200, malformed JSON, the wrong number of entries, a
//! non-finite number, or a sequence number going backwards. A request that failed for want of
//! the robot (refused, reset, lost, timed out) is sent again while `retry_budget_ms` (below the
//! robot's 200 ms watchdog) since its first attempt is not spent, so one lost request costs
//! nothing. If the robot stays silent, the call fails with [`PlantError::Unavailable`] (any
//! other failure is [`PlantError::Backend`]): the robot has stopped on its watchdog, the
//! keep-alive goes quiet, and [`Plant::wait_available`] polls until the robot answers
//! (zero velocity first) or `reconnect_timeout_s` has passed.

use super::kinematics::{pose_relative_to, OmniDriveGeometry, OmniDriveKinematics};
use crate::plant::{Plant, PlantError, PlantSpec};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The robot stops when it receives no command for this long (Robotino REST API).
pub const ROBOT_COMMAND_TIMEOUT_MS: u64 = 200;

/// Longest `reconnect_timeout_s` (a day).
pub const MAX_RECONNECT_TIMEOUT_S: f64 = 86_400.0;

/// First pause between two polls of an unavailable robot; it doubles up to
/// `reconnect_poll_max_ms`.
const FIRST_POLL_PAUSE: Duration = Duration::from_millis(20);

/// Pause before retrying a request that failed at once (refused): the robot's network stack
/// needs a moment, and a tight loop would only burn the budget.
const RETRY_PAUSE: Duration = Duration::from_millis(5);

/// Shortest timeout worth a retry: with less of the budget left the request is not sent again.
const MIN_RETRY_TIMEOUT: Duration = Duration::from_millis(10);

/// Names of the seven numbers of an odometry reading, in order.
pub const ODOMETRY_FIELDS: [&str; 7] = ["x", "y", "rot", "vx", "vy", "omega", "seq"];

/// Configuration of [`RobotinoRest`] (the `[plant.robotino_rest]` table). Missing fields take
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
    /// [`PlantError::Unavailable`]); [`Plant::wait_available`] then polls it with a back-off
    /// doubling from 20 ms to `reconnect_poll_max_ms`, and gives up after this many seconds.
    /// Default 300.
    pub reconnect_timeout_s: f64,
    /// Longest pause between two polls of an unavailable robot, milliseconds. Default 1000.
    pub reconnect_poll_max_ms: u64,
    /// The keep-alive thread re-sends the command when none was sent for this long, in
    /// milliseconds; must be below the robot's 200 ms. Default 100.
    pub keepalive_ms: u64,
    /// When no [`Plant::tick`] came for this long (milliseconds), the keep-alive thread stops
    /// the robot (sends zero velocity) until the next tick. Default 100.
    pub command_timeout_ms: u64,
    /// Control rate in Hz; one tick is `1 / control_hz` seconds. Default 50.
    pub control_hz: f64,
    /// Whether [`Plant::tick`] sleeps until the end of its control period on an absolute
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
    /// Consecutive readings at rest that end the wait in [`Plant::reset`]. Default 3.
    pub rest_readings: u32,
    /// Longest wait for rest in [`Plant::reset`], milliseconds; the episode then starts from
    /// the last reading anyway (counted in [`RestStats::rest_timeouts`]). Default 3000.
    pub rest_timeout_ms: u64,
    /// Path of an emulator's true-pose endpoint (`"/data/truth"` on `robotino-sim`; the real
    /// robot has none), in the odometry's format. When set, [`Plant::ground_truth`] reads it.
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

/// One odometry reading as the API reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryReading {
    /// `[x, y, rot]` in the robot's odometry frame (m, m, rad).
    pub pose: [f64; 3],
    /// `[vx, vy, omega]` in the robot's own frame (m/s, m/s, rad/s).
    pub velocity: [f64; 3],
    /// The reading's sequence number.
    pub seq: u64,
}

/// Parses an odometry body `[x, y, rot, vx, vy, omega, seq]`. Accepts `NaN` / `Infinity`
/// spellings only to reject them with a clear message. The error says what is wrong (it does
/// not name the URL; [`RobotinoRest`] adds that).
pub fn parse_odometry(body: &str) -> Result<OdometryReading, String> {
    let text = body.trim();
    let numbers: Vec<f64> = match serde_json::from_str::<Vec<serde_json::Value>>(text) {
        Ok(values) => {
            let mut numbers = Vec::with_capacity(values.len());
            for (i, v) in values.iter().enumerate() {
                match v.as_f64() {
                    Some(x) => numbers.push(x),
                    None => {
                        let name = ODOMETRY_FIELDS.get(i).copied().unwrap_or("extra");
                        return Err(format!("entry {i} ({name}) is not a number: {v}"));
                    }
                }
            }
            numbers
        }
        // Servers that print non-finite floats write `NaN` or `Infinity`, which is not JSON:
        // recognise that case to say so, rather than "malformed JSON".
        Err(e) => match lenient_numbers(text) {
            Some(n) if n.iter().any(|x| !x.is_finite()) => n,
            _ => {
                return Err(format!(
                    "malformed JSON ({e}) in body `{}`",
                    excerpt(text, 80)
                ))
            }
        },
    };
    if numbers.len() != 7 {
        return Err(format!(
            "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got {}",
            numbers.len()
        ));
    }
    if let Some(i) = numbers.iter().position(|x| !x.is_finite()) {
        return Err(format!(
            "entry {i} ({}) is not finite: {}",
            ODOMETRY_FIELDS[i], numbers[i]
        ));
    }
    let s = numbers[6];
    if s < 0.0 || s.fract() != 0.0 || s > 9_007_199_254_740_992.0 {
        return Err(format!(
            "entry 6 (seq) must be a non-negative integer, got {s}"
        ));
    }
    Ok(OdometryReading {
        pose: [numbers[0], numbers[1], numbers[2]],
        velocity: [numbers[3], numbers[4], numbers[5]],
        seq: s as u64,
    })
}

/// `[a, b, …]` split at commas and parsed as Rust floats (which accept `NaN`, `inf`,
/// `Infinity`), or `None`.
fn lenient_numbers(text: &str) -> Option<Vec<f64>> {
    let inner = text.strip_prefix('[')?.strip_suffix(']')?;
    inner
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok())
        .collect()
}

fn excerpt(text: &str, max_chars: usize) -> String {
    if text.chars().count() <= max_chars {
        text.to_string()
    } else {
        let head: String = text.chars().take(max_chars).collect();
        format!("{head}…")
    }
}

/// The body velocity `[vx, vy, ω]` (m/s, m/s, rad/s) a wheel-speed action (rpm) commands:
/// validated (three finite entries), clamped to `±motor_limit_rpm`, through the inverse
/// omni-drive model.
pub fn body_command_from_wheel_speeds(
    kin: &OmniDriveKinematics,
    motor_limit_rpm: f64,
    action: &[f64],
) -> Result<[f64; 3], PlantError> {
    let rpm = super::checked_wheel_speeds(action, motor_limit_rpm)?;
    let (vx, vy, w) = kin.body_from_wheel_speeds(rpm);
    Ok([vx, vy, w])
}

/// The observation `[x, y, θ, vx, vy, ω]` of a reading in the frame of the episode's start
/// pose `origin` (odometry frame): the pose through [`pose_relative_to`], the velocities as
/// reported (they are body-frame already).
pub fn state_from_odometry(origin: [f64; 3], reading: &OdometryReading) -> [f64; 6] {
    let p = pose_relative_to(origin, reading.pose);
    let v = reading.velocity;
    [p[0], p[1], p[2], v[0], v[1], v[2]]
}

/// Count, mean and maximum of a request's round-trip time.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LatencyStats {
    /// Requests timed.
    pub count: u64,
    /// Mean round trip, microseconds.
    pub mean_us: f64,
    /// Longest round trip, microseconds.
    pub max_us: f64,
}

impl LatencyStats {
    fn record(&mut self, d: Duration) {
        let us = d.as_secs_f64() * 1e6;
        self.count += 1;
        self.mean_us += (us - self.mean_us) / self.count as f64;
        self.max_us = self.max_us.max(us);
    }
}

/// Counters of a [`RobotinoRest`] since it was created.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RestStats {
    /// Ticks completed.
    pub ticks: u64,
    /// Round trips of the per-tick `POST /data/omnidrive`.
    pub post: LatencyStats,
    /// Round trips of `GET /data/odometry` (ticks and resets).
    pub get: LatencyStats,
    /// Realtime ticks that ended more than one period late (the schedule was re-anchored).
    pub overruns: u64,
    /// Times the keep-alive thread stopped the robot because no tick came in time.
    pub watchdog_stops: u64,
    /// Commands the keep-alive thread re-sent.
    pub keepalive_posts: u64,
    /// Keep-alive requests that failed.
    pub keepalive_errors: u64,
    /// Resets that gave up waiting for rest.
    pub rest_timeouts: u64,
    /// Requests sent again after a failure for want of the robot (within `retry_budget_ms`).
    pub retries: u64,
    /// Times the robot stayed unavailable past the retry ([`PlantError::Unavailable`]).
    pub outages: u64,
    /// Times [`Plant::wait_available`] reached the robot again.
    pub reconnects: u64,
    /// Seconds spent in [`Plant::wait_available`].
    pub reconnect_wait_s: f64,
    /// Ticks whose odometry reading had the sequence number of the one before: the robot
    /// produced no new reading within the tick (e.g. `realtime = false` against a robot or
    /// `robotino-sim --clock realtime`, which then barely moves per tick).
    pub repeated_readings: u64,
}

/// What the keep-alive thread and the ticks share: the command on the wire and when it was
/// sent. The mutex is held around each POST, which keeps commands in order.
struct Link {
    command: [f64; 3],
    last_post: Instant,
    last_tick: Instant,
}

struct Shared {
    link: Mutex<Link>,
    stop: AtomicBool,
    /// The robot did not answer (after the retry): the keep-alive has nothing to keep alive
    /// (the robot stopped on its own watchdog) and stays quiet until
    /// [`Plant::wait_available`] has reached it, so that call's zero velocity is the first
    /// command the robot sees when it is back.
    offline: AtomicBool,
    watchdog_stops: AtomicU64,
    keepalive_posts: AtomicU64,
    keepalive_errors: AtomicU64,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Link> {
        // A panic while holding the lock cannot leave the three floats inconsistent.
        self.link.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A failed request: the message (method, URL, what failed), and whether it failed for want of
/// the robot (refused, reset, lost, timed out: worth a retry) rather than by a wrong answer.
#[derive(Debug, Clone)]
struct Failure {
    message: String,
    unavailable: bool,
}

impl Failure {
    fn answer(message: String) -> Self {
        Self {
            message,
            unavailable: false,
        }
    }

    /// The plant error: [`PlantError::Unavailable`] for a robot that does not answer.
    fn into_plant_error(self) -> PlantError {
        if self.unavailable {
            PlantError::Unavailable(self.message)
        } else {
            PlantError::Backend(self.message)
        }
    }
}

/// The HTTP side: an agent with the timeouts set, the retry budget, and the endpoint URLs.
#[derive(Clone)]
struct Http {
    agent: ureq::Agent,
    timeout: Duration,
    retry_budget: Duration,
    /// Requests sent again after a failure (shared by the clones).
    retries: Arc<AtomicU64>,
    base: String,
    odometry_url: String,
    omnidrive_url: String,
    truth_url: Option<String>,
}

impl Http {
    fn new(config: &RobotinoRestConfig) -> Self {
        let timeout = Duration::from_millis(config.request_timeout_ms);
        let agent = ureq::Agent::config_builder()
            .timeout_global(Some(timeout))
            .http_status_as_error(false)
            // Never route the robot's LAN (or loopback) through an environment proxy.
            .proxy(None)
            .build()
            .new_agent();
        let base = config.url.trim().trim_end_matches('/').to_string();
        Self {
            agent,
            timeout,
            retry_budget: Duration::from_millis(config.retry_budget_ms),
            retries: Arc::new(AtomicU64::new(0)),
            odometry_url: format!("{base}/data/odometry"),
            omnidrive_url: format!("{base}/data/omnidrive"),
            truth_url: config.truth_path.as_ref().map(|p| format!("{base}{p}")),
            base,
        }
    }

    fn describe(&self, method: &str, url: &str, timeout: Duration, e: ureq::Error) -> Failure {
        let ms = timeout.as_millis();
        let (what, unavailable) = match e {
            ureq::Error::Timeout(t) => (
                format!("no answer within {ms} ms (request_timeout_ms; {t} timeout)"),
                true,
            ),
            ureq::Error::Io(io) => match io.kind() {
                std::io::ErrorKind::ConnectionRefused => (
                    "connection refused (is the robot or robotino-sim running?)".to_string(),
                    true,
                ),
                std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock => (
                    format!("no answer within {ms} ms (request_timeout_ms)"),
                    true,
                ),
                std::io::ErrorKind::ConnectionReset
                | std::io::ErrorKind::ConnectionAborted
                | std::io::ErrorKind::BrokenPipe
                | std::io::ErrorKind::UnexpectedEof
                | std::io::ErrorKind::NotConnected
                | std::io::ErrorKind::HostUnreachable
                | std::io::ErrorKind::NetworkUnreachable
                | std::io::ErrorKind::NetworkDown => (format!("connection lost ({io})"), true),
                _ => (format!("I/O error: {io}"), false),
            },
            ureq::Error::HostNotFound => ("host not found".to_string(), false),
            ureq::Error::ConnectionFailed => ("connection failed".to_string(), true),
            ureq::Error::BadUri(u) => (format!("bad URL: {u}"), false),
            other => (format!("request failed: {other}"), false),
        };
        Failure {
            message: format!("robotino REST {method} {url}: {what}"),
            unavailable,
        }
    }

    fn status_error(method: &str, url: &str, status: u16, body: &str) -> Failure {
        Failure::answer(format!(
            "robotino REST {method} {url}: HTTP status {status} (expected 200){}",
            if body.trim().is_empty() {
                String::new()
            } else {
                format!(", body `{}`", excerpt(body.trim(), 80))
            }
        ))
    }

    /// Runs `attempt` (given its timeout) and, while it fails for want of the robot and at
    /// least [`MIN_RETRY_TIMEOUT`] of the retry budget since the first attempt is left, runs it
    /// again with the rest of the budget as its timeout. The error is the first failure's (the
    /// cause), with how many attempts failed.
    fn retrying<T>(
        &self,
        mut attempt: impl FnMut(&Self, Duration) -> Result<T, Failure>,
    ) -> Result<T, Failure> {
        let first = Instant::now();
        let mut attempts = 1u32;
        let mut timeout = self.timeout;
        let mut cause: Option<Failure> = None;
        loop {
            let started = Instant::now();
            match attempt(self, timeout) {
                Ok(v) => return Ok(v),
                Err(e) => {
                    let mut e = match cause.take() {
                        Some(c) if e.unavailable => c,
                        _ => e,
                    };
                    // A refusal comes back at once: pause before the next try.
                    let pause = if started.elapsed() < RETRY_PAUSE {
                        RETRY_PAUSE
                    } else {
                        Duration::ZERO
                    };
                    let left = self
                        .retry_budget
                        .saturating_sub(first.elapsed())
                        .saturating_sub(pause);
                    if !e.unavailable || left < MIN_RETRY_TIMEOUT.min(self.timeout) {
                        if attempts > 1 {
                            e.message = format!(
                                "{} ({attempts} attempts in {} ms; retry_budget_ms = {})",
                                e.message,
                                first.elapsed().as_millis(),
                                self.retry_budget.as_millis()
                            );
                        }
                        return Err(e);
                    }
                    cause = Some(e);
                    std::thread::sleep(pause);
                    timeout = self.timeout.min(left);
                    attempts += 1;
                    self.retries.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }

    /// POSTs `[vx, vy, ω]` to `/data/omnidrive` once, with this timeout.
    fn post_once(&self, command: [f64; 3], timeout: Duration) -> Result<(), Failure> {
        let url = &self.omnidrive_url;
        let body = serde_json::to_string(&command).map_err(|e| {
            Failure::answer(format!(
                "robotino REST POST {url}: cannot encode command {command:?}: {e}"
            ))
        })?;
        let mut resp = self
            .agent
            .post(url)
            .config()
            .timeout_global(Some(timeout))
            .build()
            .content_type("application/json")
            .send(body.as_str())
            .map_err(|e| self.describe("POST", url, timeout, e))?;
        let status = resp.status().as_u16();
        // Read the body so the connection goes back to the pool.
        let text = resp
            .body_mut()
            .read_to_string()
            .map_err(|e| self.describe("POST", url, timeout, e))?;
        if status != 200 {
            return Err(Self::status_error("POST", url, status, &text));
        }
        Ok(())
    }

    /// POSTs `[vx, vy, ω]` to `/data/omnidrive`, retried within the budget.
    fn post_command(&self, command: [f64; 3]) -> Result<(), Failure> {
        self.retrying(|h, t| h.post_once(command, t))
    }

    /// GETs an odometry-format reading from `url` once, with this timeout.
    fn get_once(&self, url: &str, timeout: Duration) -> Result<OdometryReading, Failure> {
        let mut resp = self
            .agent
            .get(url)
            .config()
            .timeout_global(Some(timeout))
            .build()
            .call()
            .map_err(|e| self.describe("GET", url, timeout, e))?;
        let status = resp.status().as_u16();
        let text = resp
            .body_mut()
            .read_to_string()
            .map_err(|e| self.describe("GET", url, timeout, e))?;
        if status != 200 {
            return Err(Self::status_error("GET", url, status, &text));
        }
        parse_odometry(&text).map_err(|e| Failure::answer(format!("robotino REST GET {url}: {e}")))
    }

    /// GETs an odometry-format reading from `url`, retried within the budget.
    fn get_reading(&self, url: &str) -> Result<OdometryReading, Failure> {
        self.retrying(|h, t| h.get_once(url, t))
    }
}

/// The keep-alive thread's loop: re-send the command when it is due, stop the robot when the
/// ticks stall, until told to stop.
fn keepalive_loop(shared: Arc<Shared>, http: Http, keepalive: Duration, command_timeout: Duration) {
    while !shared.stop.load(Ordering::Acquire) {
        if shared.offline.load(Ordering::Acquire) {
            std::thread::park_timeout(keepalive);
            continue;
        }
        let wake = {
            let mut link = shared.lock();
            let now = Instant::now();
            let moving = link.command != [0.0; 3];
            let stalled = moving && now.duration_since(link.last_tick) >= command_timeout;
            if stalled {
                link.command = [0.0; 3];
                shared.watchdog_stops.fetch_add(1, Ordering::Relaxed);
            }
            if stalled || now.duration_since(link.last_post) >= keepalive {
                // One attempt: a retry would hold the link (and a tick) for the retry budget.
                match http.post_once(link.command, http.timeout) {
                    Ok(()) => {
                        link.last_post = Instant::now();
                        shared.keepalive_posts.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(_) => {
                        // Retry soon; the runtime's own requests report the failure.
                        let now = Instant::now();
                        link.last_post = now.checked_sub(keepalive / 2).unwrap_or(now);
                        shared.keepalive_errors.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            let now = Instant::now();
            let mut due = (link.last_post + keepalive).saturating_duration_since(now);
            if link.command != [0.0; 3] {
                due = due.min((link.last_tick + command_timeout).saturating_duration_since(now));
            }
            due
        };
        std::thread::park_timeout(wake.max(Duration::from_millis(1)));
    }
}

/// A Robotino driven through its REST API, behind the [`Plant`] trait (see the module
/// documentation). Action: three motor speeds in rpm; observation `[x, y, θ, vx, vy, ω]`
/// relative to the episode's start pose.
pub struct RobotinoRest {
    config: RobotinoRestConfig,
    kin: OmniDriveKinematics,
    spec: PlantSpec,
    http: Http,
    shared: Arc<Shared>,
    keepalive: Option<JoinHandle<()>>,
    /// Held body-velocity command `[vx, vy, ω]`.
    command: [f64; 3],
    /// Episode origin in the odometry frame.
    origin: [f64; 3],
    /// True pose at the episode's start (emulator truth only).
    truth_origin: [f64; 3],
    /// Latest reading.
    last: OdometryReading,
    period: Duration,
    schedule_start: Instant,
    schedule_ticks: u32,
    /// The schedule starts at the first tick after a reset (a full first period).
    schedule_pending: bool,
    stats: RestStats,
}

impl std::fmt::Debug for RobotinoRest {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RobotinoRest")
            .field("url", &self.config.url)
            .field("command", &self.command)
            .field("origin", &self.origin)
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
}

impl RobotinoRest {
    /// Connects: validates the configuration, sends zero velocity, reads the odometry once
    /// (its pose is the origin until the first [`Plant::reset`]) and starts the keep-alive
    /// thread. Fails with [`PlantError::Backend`] naming the field or the URL.
    pub fn new(config: RobotinoRestConfig) -> Result<Self, PlantError> {
        config
            .validate()
            .map_err(|e| PlantError::Backend(format!("invalid robotino-rest config: {e}")))?;
        let kin = OmniDriveKinematics::new(config.geometry)
            .map_err(|e| PlantError::Backend(format!("invalid robotino-rest config: {e}")))?;
        let tick = 1.0 / config.control_hz;
        let spec = super::robotino_spec(config.motor_limit_rpm, tick, config.realtime);
        let http = Http::new(&config);
        // A robot that is not there at the start is an error (not a wait): check the URL.
        http.post_command([0.0; 3])
            .map_err(|e| PlantError::Backend(e.message))?;
        let now = Instant::now();
        let mut get = LatencyStats::default();
        let last = http
            .get_reading(&http.odometry_url)
            .map_err(|e| PlantError::Backend(e.message))?;
        get.record(now.elapsed());
        let truth_origin = match &http.truth_url {
            Some(url) => {
                http.get_reading(url)
                    .map_err(|e| {
                        PlantError::Backend(format!(
                            "{} (truth_path is set; a real robot has no truth endpoint)",
                            e.message
                        ))
                    })?
                    .pose
            }
            None => last.pose,
        };
        let shared = Arc::new(Shared {
            link: Mutex::new(Link {
                command: [0.0; 3],
                last_post: now,
                last_tick: now,
            }),
            stop: AtomicBool::new(false),
            offline: AtomicBool::new(false),
            watchdog_stops: AtomicU64::new(0),
            keepalive_posts: AtomicU64::new(0),
            keepalive_errors: AtomicU64::new(0),
        });
        let keepalive = {
            let (shared, http) = (Arc::clone(&shared), http.clone());
            let ka = Duration::from_millis(config.keepalive_ms);
            let ct = Duration::from_millis(config.command_timeout_ms);
            std::thread::Builder::new()
                .name("robotino-keepalive".into())
                .spawn(move || keepalive_loop(shared, http, ka, ct))
                .map_err(|e| {
                    PlantError::Backend(format!("cannot start the keep-alive thread: {e}"))
                })?
        };
        Ok(Self {
            period: Duration::from_secs_f64(tick),
            config,
            kin,
            spec,
            http,
            shared,
            keepalive: Some(keepalive),
            command: [0.0; 3],
            origin: last.pose,
            truth_origin,
            last,
            schedule_start: Instant::now(),
            schedule_ticks: 0,
            schedule_pending: true,
            stats: RestStats {
                get,
                ..Default::default()
            },
        })
    }

    /// The configuration this bridge was built with.
    pub fn config(&self) -> &RobotinoRestConfig {
        &self.config
    }

    /// The drive kinematics used to turn wheel speeds into body velocity.
    pub fn kinematics(&self) -> &OmniDriveKinematics {
        &self.kin
    }

    /// The held body-velocity command `[vx, vy, ω]` (m/s, m/s, rad/s).
    pub fn command(&self) -> [f64; 3] {
        self.command
    }

    /// The episode's origin: the start pose in the robot's odometry frame.
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// The latest odometry reading, as reported (odometry frame).
    pub fn last_reading(&self) -> OdometryReading {
        self.last
    }

    /// Counters and request latencies since construction.
    pub fn stats(&self) -> RestStats {
        RestStats {
            watchdog_stops: self.shared.watchdog_stops.load(Ordering::Relaxed),
            keepalive_posts: self.shared.keepalive_posts.load(Ordering::Relaxed),
            keepalive_errors: self.shared.keepalive_errors.load(Ordering::Relaxed),
            retries: self.http.retries.load(Ordering::Relaxed),
            ..self.stats
        }
    }

    /// Stops the robot now: the held command becomes zero and is sent. The runtime calls this
    /// on a missed deadline; the next [`Plant::apply`] sets a new command.
    pub fn stop(&mut self) -> Result<(), PlantError> {
        self.command = [0.0; 3];
        self.send(false).map_err(|e| self.fail(e))
    }

    /// Sends the held command under the link lock; `tick` marks a control tick for the
    /// watchdog.
    fn send(&mut self, tick: bool) -> Result<(), Failure> {
        let mut link = self.shared.lock();
        link.command = self.command;
        let start = Instant::now();
        if tick {
            link.last_tick = start;
        }
        let result = self.http.post_command(self.command);
        let end = Instant::now();
        if result.is_ok() {
            link.last_post = end;
            // The robot answers: the keep-alive has a command to keep alive again.
            self.shared.offline.store(false, Ordering::Release);
        }
        if tick {
            // A tick that spent its time on a retry is still a tick: the keep-alive must not
            // take the wait for a stall and stop the robot right after it.
            link.last_tick = end;
        }
        drop(link);
        if tick && result.is_ok() {
            self.stats.post.record(end - start);
        }
        result
    }

    /// Stops the robot (best effort: one attempt) and turns `failure` into the error; a robot
    /// that does not answer is marked offline (see [`Plant::wait_available`]).
    fn fail(&mut self, failure: Failure) -> PlantError {
        self.command = [0.0; 3];
        {
            let mut link = self.shared.lock();
            link.command = [0.0; 3];
            if self.http.post_once([0.0; 3], self.http.timeout).is_ok() {
                link.last_post = Instant::now();
            }
        }
        if failure.unavailable {
            self.shared.offline.store(true, Ordering::Release);
            self.stats.outages += 1;
        }
        failure.into_plant_error()
    }

    /// Reads the odometry, checks the sequence number and keeps the reading.
    fn read_odometry(&mut self) -> Result<OdometryReading, Failure> {
        let start = Instant::now();
        let r = self.http.get_reading(&self.http.odometry_url)?;
        self.stats.get.record(start.elapsed());
        if r.seq < self.last.seq {
            return Err(Failure::answer(format!(
                "robotino REST GET {}: sequence number went backwards: {} after {} \
                 (robot restarted, or odometry reset by another client?)",
                self.http.odometry_url, r.seq, self.last.seq
            )));
        }
        self.last = r;
        Ok(r)
    }

    /// Sleeps until the end of the current control period of the absolute schedule
    /// (realtime only); re-anchors the schedule when more than a period late.
    fn wait_for_period_end(&mut self) {
        if !self.config.realtime {
            return;
        }
        self.schedule_ticks = self.schedule_ticks.saturating_add(1);
        let target = self.schedule_start + self.period * self.schedule_ticks;
        let now = Instant::now();
        if now < target {
            std::thread::sleep(target - now);
        } else if now - target > self.period {
            self.stats.overruns += 1;
            self.schedule_start = now;
            self.schedule_ticks = 0;
        }
    }

    fn restart_schedule(&mut self) {
        self.schedule_start = Instant::now();
        self.schedule_ticks = 0;
    }

    fn at_rest(&self, r: &OdometryReading) -> bool {
        let [vx, vy, w] = r.velocity;
        vx.hypot(vy) <= self.config.rest_speed_mps && w.abs() <= self.config.rest_omega_radps
    }

    fn reset_inner(&mut self) -> Result<(), Failure> {
        self.command = [0.0; 3];
        self.send(false)?;
        self.restart_schedule();
        let started = Instant::now();
        let timeout = Duration::from_millis(self.config.rest_timeout_ms);
        let need = self.config.rest_readings as usize;
        let mut window: Vec<[f64; 3]> = Vec::with_capacity(need);
        let mut seen = None;
        loop {
            let r = self.read_odometry()?;
            if seen != Some(r.seq) {
                seen = Some(r.seq);
                if self.at_rest(&r) {
                    window.push(r.pose);
                } else {
                    window.clear();
                }
                if window.len() >= need {
                    break;
                }
            } else if !self.config.realtime {
                // The same reading again: the robot has not produced a new one yet.
                std::thread::sleep(Duration::from_millis(1));
            }
            if started.elapsed() >= timeout {
                self.stats.rest_timeouts += 1;
                break;
            }
            self.wait_for_period_end();
        }
        self.origin = if window.is_empty() {
            self.last.pose
        } else {
            mean_pose(&window)
        };
        if let Some(url) = self.http.truth_url.clone() {
            self.truth_origin = self.http.get_reading(&url)?.pose;
        }
        self.schedule_pending = true;
        Ok(())
    }
}

/// Mean of poses, with the circular mean for the angle.
fn mean_pose(poses: &[[f64; 3]]) -> [f64; 3] {
    let n = poses.len() as f64;
    let (mut x, mut y, mut s, mut c) = (0.0, 0.0, 0.0, 0.0);
    for p in poses {
        x += p[0];
        y += p[1];
        s += p[2].sin();
        c += p[2].cos();
    }
    [x / n, y / n, s.atan2(c)]
}

fn check_len(out: &[f64]) -> Result<(), PlantError> {
    if out.len() != 6 {
        return Err(PlantError::Backend(format!(
            "robotino observation buffer must have length 6, got {}",
            out.len()
        )));
    }
    Ok(())
}

impl Plant for RobotinoRest {
    fn spec(&self) -> &PlantSpec {
        &self.spec
    }

    /// Commands zero velocity, waits for rest, and makes the current pose the episode's
    /// origin (the robot is not moved back).
    fn reset(&mut self) -> Result<(), PlantError> {
        self.reset_inner().map_err(|e| self.fail(e))
    }

    /// Holds the body velocity of the three motor speeds in rpm (clamped to
    /// `±motor_limit_rpm`) as the command; sent by the next tick. An invalid action stops the
    /// robot.
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        match body_command_from_wheel_speeds(&self.kin, self.config.motor_limit_rpm, action) {
            Ok(c) => {
                self.command = c;
                Ok(())
            }
            Err(e) => {
                self.command = [0.0; 3];
                let _ = self.send(false);
                Err(e)
            }
        }
    }

    /// One control period: POST the command, wait for the period's end (realtime), GET the
    /// odometry.
    fn tick(&mut self) -> Result<(), PlantError> {
        if std::mem::take(&mut self.schedule_pending) {
            self.restart_schedule();
        }
        if let Err(e) = self.send(true) {
            return Err(self.fail(e));
        }
        self.wait_for_period_end();
        let previous = self.last.seq;
        match self.read_odometry() {
            Ok(r) if r.seq == previous => self.stats.repeated_readings += 1,
            Ok(_) => {}
            Err(e) => return Err(self.fail(e)),
        }
        self.stats.ticks += 1;
        Ok(())
    }

    /// Writes the latest reading relative to the episode's origin (no request).
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        check_len(out)?;
        out.copy_from_slice(&state_from_odometry(self.origin, &self.last));
        Ok(())
    }

    /// The odometry ([`Plant::observe`]), or with `truth_path` the emulator's true pose
    /// relative to its value at the episode's start (one request).
    fn ground_truth(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        check_len(out)?;
        let Some(url) = self.http.truth_url.clone() else {
            return self.observe(out);
        };
        match self.http.get_reading(&url) {
            Ok(r) => {
                out.copy_from_slice(&state_from_odometry(self.truth_origin, &r));
                Ok(())
            }
            Err(e) => Err(self.fail(e)),
        }
    }

    /// Polls the robot (a zero-velocity POST, then an odometry GET, one attempt each) with a
    /// pause doubling from 20 ms to `reconnect_poll_max_ms`, until both answer, `stop` is set,
    /// or `reconnect_timeout_s` has passed (an error naming the URL, the time waited and the
    /// last failure). The zero velocity is the first command the robot gets when it is back
    /// (the keep-alive is quiet meanwhile). The reading is taken as it is, so a robot that
    /// restarted (its sequence number and odometry begin again) is accepted; the next
    /// [`Plant::reset`] takes the pose it stands at as the episode's origin.
    fn wait_available(&mut self, stop: &AtomicBool) -> Result<Duration, PlantError> {
        let started = Instant::now();
        let limit = Duration::from_secs_f64(self.config.reconnect_timeout_s);
        let max_pause = Duration::from_millis(self.config.reconnect_poll_max_ms);
        let mut pause = FIRST_POLL_PAUSE.min(max_pause);
        self.command = [0.0; 3];
        loop {
            let attempt = {
                let mut link = self.shared.lock();
                link.command = [0.0; 3];
                let posted = self.http.post_once([0.0; 3], self.http.timeout);
                if posted.is_ok() {
                    link.last_post = Instant::now();
                }
                posted
            }
            .and_then(|()| {
                self.http
                    .get_once(&self.http.odometry_url, self.http.timeout)
            });
            let last_error = match attempt {
                Ok(reading) => {
                    self.last = reading;
                    let now = Instant::now();
                    self.shared.lock().last_tick = now;
                    self.shared.offline.store(false, Ordering::Release);
                    if let Some(h) = &self.keepalive {
                        h.thread().unpark();
                    }
                    self.schedule_pending = true;
                    let waited = started.elapsed();
                    self.stats.reconnects += 1;
                    self.stats.reconnect_wait_s += waited.as_secs_f64();
                    return Ok(waited);
                }
                Err(e) => e.message,
            };
            let waited = started.elapsed();
            if stop.load(Ordering::Relaxed) {
                return Err(PlantError::Backend(format!(
                    "robotino REST {}: stopped while waiting for the robot ({:.1} s; last error: {last_error})",
                    self.http.base,
                    waited.as_secs_f64()
                )));
            }
            if waited >= limit {
                return Err(PlantError::Backend(format!(
                    "robotino REST {}: the robot did not answer for {:.1} s \
                     (plant.robotino_rest.reconnect_timeout_s = {}); giving up. Last error: {last_error}",
                    self.http.base,
                    waited.as_secs_f64(),
                    self.config.reconnect_timeout_s
                )));
            }
            // Sleep in slices, so a stop request is seen within 50 ms.
            let until = Instant::now() + pause.min(limit - waited);
            while !stop.load(Ordering::Relaxed) {
                let now = Instant::now();
                if now >= until {
                    break;
                }
                std::thread::sleep((until - now).min(Duration::from_millis(50)));
            }
            pause = (pause * 2).min(max_pause);
        }
    }
}

impl Drop for RobotinoRest {
    /// Stops the keep-alive thread and sends zero velocity (best effort).
    fn drop(&mut self) {
        self.shared.lock().command = [0.0; 3];
        self.shared.stop.store(true, Ordering::Release);
        if let Some(handle) = self.keepalive.take() {
            handle.thread().unpark();
            let _ = handle.join();
        }
        self.command = [0.0; 3];
        let _ = self.send(false);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn parses_odometry_and_names_what_is_wrong() {
        let r = parse_odometry(" [1.5, -2, 0.25, 0.1, 0, -0.5, 42]\n").unwrap();
        assert_eq!(r.pose, [1.5, -2.0, 0.25]);
        assert_eq!(r.velocity, [0.1, 0.0, -0.5]);
        assert_eq!(r.seq, 42);
        let e = parse_odometry("[1, 2, 3, 4, 5]").unwrap_err();
        assert_eq!(e, "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got 5");
        assert!(parse_odometry("{\"x\": 1}")
            .unwrap_err()
            .starts_with("malformed JSON"));
        assert!(parse_odometry("")
            .unwrap_err()
            .starts_with("malformed JSON"));
        assert_eq!(
            parse_odometry("[0, 0, 0, 0, -inf, 0, 1]").unwrap_err(),
            "entry 4 (vy) is not finite: -inf"
        );
        assert_eq!(
            parse_odometry("[0, 0, 0, 0, 0, 0, -1]").unwrap_err(),
            "entry 6 (seq) must be a non-negative integer, got -1"
        );
        assert_eq!(
            parse_odometry("[0, 0, \"a\", 0, 0, 0, 1]").unwrap_err(),
            "entry 2 (rot) is not a number: \"a\""
        );
        // Long bodies are cut in the message.
        let long = format!("[{}", "1,".repeat(200));
        assert!(parse_odometry(&long).unwrap_err().ends_with("…`"));
    }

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

    #[test]
    fn mean_pose_uses_the_circular_mean() {
        let m = mean_pose(&[[1.0, 2.0, PI - 0.1], [3.0, 4.0, -PI + 0.1]]);
        assert!((m[0] - 2.0).abs() < 1e-12 && (m[1] - 3.0).abs() < 1e-12);
        assert!((m[2].abs() - PI).abs() < 1e-12, "{m:?}");
    }

    #[test]
    fn latency_stats_accumulate() {
        let mut s = LatencyStats::default();
        s.record(Duration::from_micros(100));
        s.record(Duration::from_micros(300));
        assert_eq!(s.count, 2);
        assert!((s.mean_us - 200.0).abs() < 1e-9 && (s.max_us - 300.0).abs() < 1e-9);
    }

    #[test]
    fn unreachable_robot_is_a_clear_error() {
        // Bind and release a port: nothing listens there now.
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let url = format!("http://127.0.0.1:{port}");
        let err = RobotinoRest::new(RobotinoRestConfig {
            url: url.clone(),
            ..Default::default()
        })
        .unwrap_err();
        let PlantError::Backend(m) = err else {
            panic!("expected a backend error");
        };
        assert!(m.contains(&format!("POST {url}/data/omnidrive")), "{m}");
        assert!(m.contains("connection refused"), "{m}");
    }
}
