//! The HTTP link to the robot: the agent and its timeouts, one request and its retries within
//! the budget, what a failure means, and the keep-alive thread that holds the command on the
//! wire.

use super::config::RobotinoRestConfig;
use super::protocol::{command_body, excerpt, parse_odometry, OdometryReading};
use crate::plant::PlantError;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Pause before retrying a request that failed at once (refused): the robot's network stack
/// needs a moment, and a tight loop would only burn the budget.
const RETRY_PAUSE: Duration = Duration::from_millis(5);

/// Shortest timeout worth a retry: with less of the budget left the request is not sent again.
const MIN_RETRY_TIMEOUT: Duration = Duration::from_millis(10);

/// What the keep-alive thread and the ticks share: the command on the wire and when it was
/// sent. The mutex is held around each POST, which keeps commands in order.
pub(super) struct Link {
    pub(super) command: [f64; 3],
    pub(super) last_post: Instant,
    pub(super) last_tick: Instant,
}

pub(super) struct Shared {
    pub(super) link: Mutex<Link>,
    pub(super) stop: AtomicBool,
    /// The robot did not answer (after the retry): the keep-alive has nothing to keep alive
    /// (the robot stopped on its own watchdog) and stays quiet until
    /// [`Plant::wait_available`](crate::plant::Plant::wait_available) has reached it, so that call's zero velocity is the first
    /// command the robot sees when it is back.
    pub(super) offline: AtomicBool,
    pub(super) watchdog_stops: AtomicU64,
    pub(super) keepalive_posts: AtomicU64,
    pub(super) keepalive_errors: AtomicU64,
}

impl Shared {
    pub(super) fn lock(&self) -> MutexGuard<'_, Link> {
        // A panic while holding the lock cannot leave the three floats inconsistent.
        self.link.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A failed request: the message (method, URL, what failed), and whether it failed for want of
/// the robot (refused, reset, lost, timed out: worth a retry) rather than by a wrong answer.
#[derive(Debug, Clone)]
pub(super) struct Failure {
    pub(super) message: String,
    pub(super) unavailable: bool,
}

impl Failure {
    pub(super) fn answer(message: String) -> Self {
        Self {
            message,
            unavailable: false,
        }
    }

    /// The plant error: [`PlantError::Unavailable`](crate::plant::PlantError::Unavailable) for a robot that does not answer.
    pub(super) fn into_plant_error(self) -> PlantError {
        if self.unavailable {
            PlantError::Unavailable(self.message)
        } else {
            PlantError::Backend(self.message)
        }
    }
}

/// The HTTP side: an agent with the timeouts set, the retry budget, and the endpoint URLs.
#[derive(Clone)]
pub(super) struct Http {
    agent: ureq::Agent,
    pub(super) timeout: Duration,
    retry_budget: Duration,
    /// Requests sent again after a failure (shared by the clones).
    pub(super) retries: Arc<AtomicU64>,
    pub(super) base: String,
    pub(super) odometry_url: String,
    omnidrive_url: String,
    pub(super) truth_url: Option<String>,
}

impl Http {
    pub(super) fn new(config: &RobotinoRestConfig) -> Self {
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

    /// The body of the answer to `method url` sent with `timeout`, or the failure: the
    /// request's, or a status other than 200. The body is read in full either way, so that
    /// the connection goes back to the pool.
    fn answer_text(
        &self,
        method: &str,
        url: &str,
        timeout: Duration,
        sent: Result<ureq::http::Response<ureq::Body>, ureq::Error>,
    ) -> Result<String, Failure> {
        let mut resp = sent.map_err(|e| self.describe(method, url, timeout, e))?;
        let status = resp.status().as_u16();
        let text = resp
            .body_mut()
            .read_to_string()
            .map_err(|e| self.describe(method, url, timeout, e))?;
        if status != 200 {
            return Err(Self::status_error(method, url, status, &text));
        }
        Ok(text)
    }

    /// POSTs `[vx, vy, ω]` to `/data/omnidrive` once, with this timeout.
    pub(super) fn post_once(&self, command: [f64; 3], timeout: Duration) -> Result<(), Failure> {
        let url = &self.omnidrive_url;
        let body = command_body(command).map_err(|e| {
            Failure::answer(format!(
                "robotino REST POST {url}: cannot encode command {command:?}: {e}"
            ))
        })?;
        let sent = self
            .agent
            .post(url)
            .config()
            .timeout_global(Some(timeout))
            .build()
            .content_type("application/json")
            .send(body.as_str());
        self.answer_text("POST", url, timeout, sent).map(|_| ())
    }

    /// POSTs `[vx, vy, ω]` to `/data/omnidrive`, retried within the budget.
    pub(super) fn post_command(&self, command: [f64; 3]) -> Result<(), Failure> {
        self.retrying(|h, t| h.post_once(command, t))
    }

    /// GETs an odometry-format reading from `url` once, with this timeout.
    pub(super) fn get_once(
        &self,
        url: &str,
        timeout: Duration,
    ) -> Result<OdometryReading, Failure> {
        let sent = self
            .agent
            .get(url)
            .config()
            .timeout_global(Some(timeout))
            .build()
            .call();
        let text = self.answer_text("GET", url, timeout, sent)?;
        parse_odometry(&text).map_err(|e| Failure::answer(format!("robotino REST GET {url}: {e}")))
    }

    /// GETs an odometry-format reading from `url`, retried within the budget.
    pub(super) fn get_reading(&self, url: &str) -> Result<OdometryReading, Failure> {
        self.retrying(|h, t| h.get_once(url, t))
    }
}

/// The keep-alive thread's loop: re-send the command when it is due, stop the robot when the
/// ticks stall, until told to stop.
pub(super) fn keepalive_loop(
    shared: Arc<Shared>,
    http: Http,
    keepalive: Duration,
    command_timeout: Duration,
) {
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
