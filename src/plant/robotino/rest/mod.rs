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

mod config;
mod link;
mod protocol;

pub use config::{RobotinoRestConfig, MAX_RECONNECT_TIMEOUT_S, ROBOT_COMMAND_TIMEOUT_MS};
pub use protocol::{parse_odometry, OdometryReading, ODOMETRY_FIELDS};

use super::kinematics::{pose_relative_to, OmniDriveKinematics};
use crate::plant::{Plant, PlantError, PlantSpec};
use link::{keepalive_loop, Failure, Http, Link, Shared};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// First pause between two polls of an unavailable robot; it doubles up to
/// `reconnect_poll_max_ms`.
const FIRST_POLL_PAUSE: Duration = Duration::from_millis(20);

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
