//! `robotino-sim`: the Robotino simulator ([`RobotinoSim`]) served over the Robotino REST API,
//! so the REST bridge (`plant.backend = "robotino-rest"`) can be run and tested without a robot.
//!
//! Endpoints (loopback by default):
//!
//! - `GET /data/odometry` → `[x, y, rot, vx, vy, omega, seq]`: the simulator's noisy odometry
//!   in its own world frame. It is never reset: the pose accumulates across episodes like a
//!   real robot's. `seq` counts the simulator's readings (one per control period).
//! - `POST /data/omnidrive` with `[vx, vy, omega]` (m/s, m/s, rad/s, body frame): the command,
//!   turned into wheel speeds (clamped to the motor limit) for the simulator. With no POST for
//!   200 ms the command becomes zero, as on the robot.
//! - `GET /data/truth` → the same format with the true pose and true body velocity. **Not part
//!   of the real API**: it is for judging runs (the bridge's `truth_path`).
//!
//! Time (`--clock`):
//!
//! - `realtime` (default): a thread advances the simulator one control period per
//!   `1 / control_hz` seconds of wall-clock time; GETs return the latest reading. The 200 ms
//!   rule uses wall-clock time.
//! - `stepped`: the simulator advances one control period per `GET /data/odometry` (and only
//!   then), before answering it; nothing else moves it. Runs are then deterministic for a seed
//!   and as fast as the client. The 200 ms rule counts simulated time: after 200 ms of
//!   simulated periods (10 at 50 Hz) without a POST the command becomes zero.
//!
//! Faults, for tests only (`--test-faults`; the real robot has nothing of the kind):
//!
//! - `POST /test/fault` with `{"refuse_ms": MS}` closes the listening socket for MS
//!   milliseconds, at once (before the answer to this request) or, with `"at_reading": SEQ`,
//!   right after answering the odometry reading SEQ: new connections are refused, and requests
//!   on connections a client kept open get no answer (as from a robot that went away). With
//!   `{"hang": N}` the next N requests to `/data/...` get no answer (closed after 5 s).
//! - `GET /test/fault` → `{"outages": N, "refusing": BOOL, "first_command_after_outage":
//!   [vx, vy, omega] or null}`: refusals started so far, whether one is under way or
//!   scheduled, and the first command POSTed after the latest outage (or hung request) ended.
//!
//! It prints `robotino-sim listening on http://ADDR:PORT ...` on stdout once it listens (with
//! `--port 0` the port is the one the system chose), and stops cleanly on SIGTERM or Ctrl-C.

use clap::{Parser, ValueEnum};
use pvi::exit::Failure;
use pvi::plant::robotino::{OmniDriveKinematics, RobotinoSim, RobotinoSimConfig};
use pvi::plant::{Plant, PlantError};
use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How simulated time advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Clock {
    /// With wall-clock time, one control period per `1 / control_hz` s.
    Realtime,
    /// One control period per `GET /data/odometry` (deterministic, fast).
    Stepped,
}

#[derive(Debug, Parser)]
#[command(
    name = "robotino-sim",
    about = "The Robotino simulator behind the Robotino REST API (GET /data/odometry, \
             POST /data/omnidrive; plus GET /data/truth, which the real robot does not have)",
    after_help = pvi::exit::EXIT_STATUS_HELP
)]
struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    bind: String,
    /// Port to listen on (0: any free port; the URL printed on stdout tells which).
    #[arg(long, default_value_t = 8080)]
    port: u16,
    /// Seed of the simulator's noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Simulator settings: a TOML file of the simulator's keys, or a run config whose
    /// `[plant.robotino]` table is used (e.g. config/robotino-rest.toml). Default: the
    /// simulator's defaults (SPEC §7 noise).
    #[arg(long)]
    config: Option<PathBuf>,
    /// How simulated time advances: `realtime` (wall clock) or `stepped` (one control period
    /// per odometry GET).
    #[arg(long, value_enum, default_value_t = Clock::Realtime)]
    clock: Clock,
    /// Serve `/test/fault` (refuse connections for a while, leave requests unanswered) and
    /// close every connection after its response. For tests of the bridge only.
    #[arg(long)]
    test_faults: bool,
}

/// The robot stops when it receives no command for this long.
const COMMAND_TIMEOUT: Duration = Duration::from_millis(200);

/// The emulated robot: the simulator, its latest reading and the command watchdog.
struct Robot {
    sim: RobotinoSim,
    kin: OmniDriveKinematics,
    clock: Clock,
    period_s: f64,
    /// Readings (control periods) so far; the `seq` of the latest reading.
    seq: u64,
    reading: [f64; 6],
    command_live: bool,
    last_post_wall: Instant,
    last_post_seq: u64,
    /// An outage ended and no command came since (`--test-faults`).
    awaiting_first_command: bool,
    /// The first command after the latest outage.
    first_command_after_outage: Option<[f64; 3]>,
}

impl Robot {
    fn new(config: RobotinoSimConfig, seed: u64, clock: Clock) -> Result<Self, PlantError> {
        let mut sim = RobotinoSim::new(config, seed)?;
        let kin = sim.kinematics().clone();
        let period_s = sim.spec().tick_seconds;
        let mut reading = [0.0; 6];
        sim.observe(&mut reading)?;
        Ok(Self {
            sim,
            kin,
            clock,
            period_s,
            seq: 0,
            reading,
            command_live: false,
            last_post_wall: Instant::now(),
            last_post_seq: 0,
            awaiting_first_command: false,
            first_command_after_outage: None,
        })
    }

    /// One control period: the 200 ms rule, the simulator's tick, a new odometry reading.
    fn step(&mut self) -> Result<(), PlantError> {
        if self.command_live {
            let stale = match self.clock {
                Clock::Realtime => self.last_post_wall.elapsed() >= COMMAND_TIMEOUT,
                Clock::Stepped => {
                    (self.seq - self.last_post_seq) as f64 * self.period_s
                        >= COMMAND_TIMEOUT.as_secs_f64() - 1e-9
                }
            };
            if stale {
                self.sim.apply(&[0.0; 3])?;
                self.command_live = false;
            }
        }
        self.sim.tick()?;
        self.sim.observe(&mut self.reading)?;
        self.seq += 1;
        Ok(())
    }

    fn set_command(&mut self, body: [f64; 3]) -> Result<(), PlantError> {
        let rpm = self.kin.wheel_speeds_from_body(body[0], body[1], body[2]);
        self.sim.apply(&rpm)?;
        self.command_live = true;
        self.last_post_wall = Instant::now();
        self.last_post_seq = self.seq;
        if std::mem::take(&mut self.awaiting_first_command) {
            self.first_command_after_outage = Some(body);
        }
        Ok(())
    }

    fn odometry_json(&self) -> String {
        reading_json(&self.reading, self.seq)
    }

    fn truth_json(&mut self) -> Result<String, PlantError> {
        let mut truth = [0.0; 6];
        self.sim.ground_truth(&mut truth)?;
        Ok(reading_json(&truth, self.seq))
    }
}

fn reading_json(r: &[f64; 6], seq: u64) -> String {
    serde_json::to_string(&(r[0], r[1], r[2], r[3], r[4], r[5], seq))
        .unwrap_or_else(|_| "[]".to_string())
}

/// `[vx, vy, omega]`: three finite numbers.
fn parse_command(body: &str) -> Result<[f64; 3], String> {
    let v: Vec<f64> = serde_json::from_str(body.trim())
        .map_err(|e| format!("expected a JSON array [vx, vy, omega] of numbers: {e}"))?;
    if v.len() != 3 {
        return Err(format!(
            "expected 3 numbers [vx, vy, omega], got {}",
            v.len()
        ));
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(format!("non-finite command {v:?}"));
    }
    Ok([v[0], v[1], v[2]])
}

fn lock(robot: &Mutex<Robot>) -> MutexGuard<'_, Robot> {
    robot.lock().unwrap_or_else(|e| e.into_inner())
}

/// Reads the simulator settings: a bare simulator table, or a run config's `[plant.robotino]`
/// (with the run's `plant.control_hz`).
fn load_config(path: &Path) -> Result<RobotinoSimConfig, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let table: toml::Table =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let plant = table.get("plant");
    let mut sub = plant
        .and_then(|p| p.get("robotino"))
        .and_then(|r| r.as_table())
        .cloned();
    // A run config's one control rate, `plant.control_hz`, is the simulator's tick rate too
    // (unless its own table sets one).
    if let (Some(t), Some(hz)) = (sub.as_mut(), plant.and_then(|p| p.get("control_hz"))) {
        t.entry("control_hz").or_insert_with(|| hz.clone());
    }
    let config: RobotinoSimConfig = match sub {
        Some(t) => t
            .try_into()
            .map_err(|e| format!("{}: [plant.robotino]: {e}", path.display()))?,
        None => table
            .try_into()
            .map_err(|e| format!("{}: {e}", path.display()))?,
    };
    config
        .validate()
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(config)
}

type Reply = (u16, String);

fn handle(robot: &Mutex<Robot>, request: &mut tiny_http::Request) -> Reply {
    let path = request.url().split('?').next().unwrap_or("").to_string();
    let method = request.method().clone();
    match (method, path.as_str()) {
        (tiny_http::Method::Get, "/data/odometry") => {
            let mut r = lock(robot);
            if r.clock == Clock::Stepped {
                if let Err(e) = r.step() {
                    return (500, format!("simulator failed: {e}"));
                }
            }
            (200, r.odometry_json())
        }
        (tiny_http::Method::Get, "/data/truth") => match lock(robot).truth_json() {
            Ok(s) => (200, s),
            Err(e) => (500, format!("simulator failed: {e}")),
        },
        (tiny_http::Method::Post, "/data/omnidrive") => {
            let mut body = String::new();
            if let Err(e) = request.as_reader().take(4096).read_to_string(&mut body) {
                return (400, format!("cannot read the body: {e}"));
            }
            match parse_command(&body) {
                Ok(c) => match lock(robot).set_command(c) {
                    Ok(()) => (200, String::new()),
                    Err(e) => (500, format!("simulator failed: {e}")),
                },
                Err(e) => (400, e),
            }
        }
        (_, "/data/odometry" | "/data/truth" | "/data/omnidrive") => {
            (405, "method not allowed".to_string())
        }
        _ => (404, format!("no such endpoint: {path}")),
    }
}

/// The test-only faults (`--test-faults`) and what they did.
#[derive(Default)]
struct Faults {
    /// Refuse connections for this many ms, before the next request.
    refuse_now: Option<u64>,
    /// Refuse connections for `.1` ms once the odometry reading `.0` has been answered.
    refuse_at: Option<(u64, u64)>,
    /// Requests to `/data/...` to leave unanswered.
    hang: u64,
    /// The unanswered ones, closed 5 s after they came.
    held: Vec<(Instant, tiny_http::Request)>,
    /// Refusals so far.
    outages: u64,
    /// When a refusal under way ends.
    reopen_at: Option<Instant>,
}

impl Faults {
    /// Counts a refusal of `ms` milliseconds (the listener is closed) and when it ends.
    fn start_outage(&mut self, robot: &Mutex<Robot>, ms: u64) {
        self.outages += 1;
        self.reopen_at = Some(Instant::now() + Duration::from_millis(ms));
        let mut r = lock(robot);
        r.awaiting_first_command = true;
        r.first_command_after_outage = None;
    }

    /// `POST /test/fault` (schedule a fault) and `GET /test/fault` (what happened).
    fn control(&mut self, robot: &Mutex<Robot>, request: &mut tiny_http::Request) -> Reply {
        if *request.method() == tiny_http::Method::Get {
            let r = lock(robot);
            let body = serde_json::json!({
                "outages": self.outages,
                "refusing": self.refuse_now.is_some() || self.refuse_at.is_some(),
                "first_command_after_outage": r.first_command_after_outage,
            });
            return (200, body.to_string());
        }
        let mut body = String::new();
        if let Err(e) = request.as_reader().take(4096).read_to_string(&mut body) {
            return (400, format!("cannot read the body: {e}"));
        }
        let v: serde_json::Value = match serde_json::from_str(&body) {
            Ok(v) => v,
            Err(e) => return (400, format!("expected a JSON object: {e}")),
        };
        let field = |k: &str| v.get(k).and_then(serde_json::Value::as_u64);
        match (field("refuse_ms"), field("at_reading"), field("hang")) {
            (Some(ms), None, None) => self.refuse_now = Some(ms),
            (Some(ms), Some(at), None) => self.refuse_at = Some((at, ms)),
            (None, None, Some(n)) => self.hang += n,
            _ => {
                return (
                    400,
                    "expected {\"refuse_ms\": MS[, \"at_reading\": SEQ]} or {\"hang\": N}"
                        .to_string(),
                )
            }
        }
        lock(robot).first_command_after_outage = None;
        (200, String::new())
    }
}

/// Closes the listening socket of `server` and waits (up to 2 s) until connections to `addr`
/// are refused (tiny_http's accept thread lets go of it a moment later).
fn close_listener(server: Option<tiny_http::Server>, addr: std::net::SocketAddr) {
    drop(server);
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(2) {
        match std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(100)) {
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
}

/// Listens on `addr` again after a refusal (retrying for up to 5 s).
fn listen_again(addr: std::net::SocketAddr) -> Result<tiny_http::Server, String> {
    let t = Instant::now();
    loop {
        match tiny_http::Server::http(addr) {
            Ok(s) => return Ok(s),
            Err(e) if t.elapsed() > Duration::from_secs(5) => {
                return Err(format!("cannot listen on {addr} again: {e}"))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
}

/// Advances the simulator with wall-clock time until `stop` is set.
fn realtime_loop(robot: Arc<Mutex<Robot>>, stop: Arc<AtomicBool>, period: Duration) {
    let mut start = Instant::now();
    let mut k: u32 = 0;
    while !stop.load(Ordering::Relaxed) {
        k = k.saturating_add(1);
        let target = start + period * k;
        let now = Instant::now();
        if now < target {
            std::thread::sleep(target - now);
        } else if now - target > period * 10 {
            // Far behind (the machine stalled): do not replay the backlog at once.
            start = now;
            k = 0;
        }
        if let Err(e) = lock(&robot).step() {
            eprintln!("robotino-sim: simulator failed: {e}");
            stop.store(true, Ordering::Relaxed);
        }
    }
}

fn run(args: Args) -> Result<(), Failure> {
    let config = match &args.config {
        Some(p) => load_config(p).map_err(Failure::usage)?,
        None => RobotinoSimConfig::default(),
    };
    let period = Duration::from_secs_f64(1.0 / config.control_hz);
    let robot = Arc::new(Mutex::new(
        Robot::new(config, args.seed, args.clock).map_err(Failure::usage)?,
    ));
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        // A second signal while shutting down exits at once.
        signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))
            .and_then(|_| signal_hook::flag::register(sig, Arc::clone(&stop)))
            .map_err(|e| Failure::runtime_in("cannot install the signal handler", e))?;
    }
    let server = tiny_http::Server::http((args.bind.as_str(), args.port)).map_err(|e| {
        Failure::runtime_in(format!("cannot listen on {}:{}", args.bind, args.port), e)
    })?;
    let addr = server
        .server_addr()
        .to_ip()
        .ok_or_else(|| Failure::runtime("the server has no IP address"))?;
    println!(
        "robotino-sim listening on http://{addr} (clock {:?}, seed {})",
        args.clock, args.seed
    );
    std::io::stdout()
        .flush()
        .map_err(|e| Failure::runtime_in("standard output", e))?;
    let ticker = (args.clock == Clock::Realtime).then(|| {
        let (robot, stop) = (Arc::clone(&robot), Arc::clone(&stop));
        std::thread::spawn(move || realtime_loop(robot, stop, period))
    });
    let mut faults = Faults::default();
    // None while connections are refused (`--test-faults`).
    let mut server = Some(server);
    while !stop.load(Ordering::Relaxed) {
        faults
            .held
            .retain(|(t, _)| t.elapsed() < Duration::from_secs(5));
        let Some(listening) = server.as_ref() else {
            match faults.reopen_at {
                Some(t) if Instant::now() < t => std::thread::sleep(Duration::from_millis(2)),
                _ => {
                    server = Some(listen_again(addr).map_err(Failure::runtime)?);
                    faults.reopen_at = None;
                }
            }
            continue;
        };
        let mut request = match listening.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(r)) => r,
            Ok(None) => continue,
            Err(e) => {
                eprintln!("robotino-sim: accept failed: {e}");
                continue;
            }
        };
        let (status, body) = if !args.test_faults {
            handle(&robot, &mut request)
        } else if request.url().starts_with("/test/fault") {
            let reply = faults.control(&robot, &mut request);
            if let Some(ms) = faults.refuse_now.take() {
                // Refused before the test hears back, so its next request is refused.
                close_listener(server.take(), addr);
                faults.start_outage(&robot, ms);
            }
            reply
        } else if faults.hang > 0 && request.url().starts_with("/data/") {
            faults.hang -= 1;
            lock(&robot).awaiting_first_command = true;
            faults.held.push((Instant::now(), request));
            continue;
        } else {
            let reply = handle(&robot, &mut request);
            if let Some((at, ms)) = faults.refuse_at {
                if request.url().starts_with("/data/odometry") && lock(&robot).seq >= at {
                    faults.refuse_at = None;
                    faults.refuse_now = Some(ms);
                }
            }
            reply
        };
        let content_type = if status == 200 {
            "application/json"
        } else {
            "text/plain; charset=utf-8"
        };
        let mut response = tiny_http::Response::from_string(body).with_status_code(status);
        if let Ok(h) = tiny_http::Header::from_bytes("Content-Type", content_type) {
            response = response.with_header(h);
        }
        // A client that went away is not our problem.
        let _ = request.respond(response);
        if let Some(ms) = faults.refuse_now.take() {
            close_listener(server.take(), addr);
            faults.start_outage(&robot, ms);
        }
    }
    if let Some(t) = ticker {
        let _ = t.join();
    }
    let seq = lock(&robot).seq;
    eprintln!("robotino-sim: stopped after {seq} readings");
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(failure) => failure.report("robotino-sim"),
    }
}
