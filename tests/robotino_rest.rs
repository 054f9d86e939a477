//! The Robotino REST bridge ([`RobotinoRest`]) against `robotino-sim` (started as a child with
//! `--port 0 --clock stepped`) and against tiny fake servers that misbehave on purpose.
//!
//! Every child process and server thread is owned by a guard that stops it on drop, so nothing
//! is left running when an assertion fails.

use pvi::controller::{Controller, ControllerConfig};
use pvi::data::transitions::Transitions;
use pvi::learn::{run_episode, RunConfig};
use pvi::plant::robotino::rest::{
    body_command_from_wheel_speeds, parse_odometry, state_from_odometry, OdometryReading,
};
use pvi::plant::robotino::{OmniDriveKinematics, RobotinoRest, RobotinoRestConfig};
use pvi::plant::{Plant, PlantError, PlantSpec};
use std::f64::consts::PI;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

const K: f64 = 5_092.958_178_940_651; // 60 · 32 / (2π · 0.06) rpm per m/s
const RB: f64 = 0.175;
const CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/robotino-rest.toml");
const SIM_CONFIG: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/config/robotino.toml");

// ---------------------------------------------------------------------------------------------
// robotino-sim as a child process

/// A running `robotino-sim`; killed (and reaped) on drop.
struct Emulator {
    child: Child,
    url: String,
}

impl Emulator {
    fn start(args: &[&str]) -> Emulator {
        let child = Command::new(env!("CARGO_BIN_EXE_robotino-sim"))
            .args(["--port", "0"])
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start robotino-sim");
        // The guard exists before anything can fail, so the child never outlives the test.
        let mut emu = Emulator {
            child,
            url: String::new(),
        };
        let stdout = emu.child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        let line = rx
            .recv_timeout(Duration::from_secs(20))
            .expect("robotino-sim printed its URL");
        let url = line
            .split_whitespace()
            .find(|w| w.starts_with("http://"))
            .unwrap_or_else(|| panic!("no URL in robotino-sim's first line: {line:?}"));
        emu.url = url.to_string();
        emu
    }

    fn stepped(seed: u64) -> Emulator {
        Emulator::start(&["--clock", "stepped", "--seed", &seed.to_string()])
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Bridge settings for the emulator: stepped time, and a generous timeout (loaded CI machine).
fn emu_config(url: &str) -> RobotinoRestConfig {
    RobotinoRestConfig {
        url: url.to_string(),
        realtime: false,
        request_timeout_ms: 1000,
        truth_path: Some("/data/truth".into()),
        ..Default::default()
    }
}

fn observe(plant: &mut dyn Plant) -> [f64; 6] {
    let mut o = [0.0; 6];
    plant.observe(&mut o).expect("observe");
    o
}

fn truth(plant: &mut dyn Plant) -> [f64; 6] {
    let mut o = [0.0; 6];
    plant.ground_truth(&mut o).expect("ground truth");
    o
}

fn drive(plant: &mut dyn Plant, body: (f64, f64, f64), ticks: usize) {
    let kin = OmniDriveKinematics::default();
    let rpm = kin.wheel_speeds_from_body(body.0, body.1, body.2);
    plant.apply(&rpm).expect("apply");
    for _ in 0..ticks {
        plant.tick().expect("tick");
    }
}

fn get(url: &str) -> (u16, String) {
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .proxy(None)
        .timeout_global(Some(Duration::from_secs(5)))
        .build()
        .new_agent();
    let mut r = agent.get(url).call().expect("GET");
    let status = r.status().as_u16();
    (status, r.body_mut().read_to_string().unwrap_or_default())
}

fn post(url: &str, body: &str) -> (u16, String) {
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .proxy(None)
        .timeout_global(Some(Duration::from_secs(5)))
        .build()
        .new_agent();
    let mut r = agent
        .post(url)
        .content_type("application/json")
        .send(body)
        .expect("POST");
    let status = r.status().as_u16();
    (status, r.body_mut().read_to_string().unwrap_or_default())
}

// ---------------------------------------------------------------------------------------------
// A fake robot: tiny_http in a thread, scripted odometry, recorded commands

#[derive(Clone, Debug)]
enum Odometry {
    /// Serve `pose`, `velocity` and the next sequence number.
    Good,
    /// Answer every odometry GET with this status and body.
    Reply(u16, String),
    /// Never answer odometry GETs.
    Hang,
}

struct FakeState {
    mode: Odometry,
    pose: [f64; 3],
    velocity: [f64; 3],
    seq: u64,
    posts: Vec<(Instant, [f64; 3])>,
}

/// A fake Robotino REST server; stopped and joined on drop.
struct FakeRobot {
    url: String,
    state: Arc<Mutex<FakeState>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeRobot {
    fn start(pose: [f64; 3]) -> FakeRobot {
        let server = tiny_http::Server::http("127.0.0.1:0").expect("fake server");
        let addr = server.server_addr().to_ip().expect("ip address");
        let state = Arc::new(Mutex::new(FakeState {
            mode: Odometry::Good,
            pose,
            velocity: [0.0; 3],
            seq: 100,
            posts: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (state, stop) = (Arc::clone(&state), Arc::clone(&stop));
            std::thread::spawn(move || {
                let mut parked = Vec::new();
                while !stop.load(Ordering::Relaxed) {
                    let Ok(Some(mut req)) = server.recv_timeout(Duration::from_millis(5)) else {
                        continue;
                    };
                    let path = req.url().to_string();
                    let (status, body) = match (req.method().clone(), path.as_str()) {
                        (tiny_http::Method::Post, "/data/omnidrive") => {
                            let mut body = String::new();
                            let _ = req.as_reader().read_to_string(&mut body);
                            let v: Vec<f64> = serde_json::from_str(&body).unwrap_or_default();
                            let c = if v.len() == 3 {
                                [v[0], v[1], v[2]]
                            } else {
                                [f64::NAN; 3]
                            };
                            state.lock().unwrap().posts.push((Instant::now(), c));
                            (200, String::new())
                        }
                        (tiny_http::Method::Get, "/data/odometry") => {
                            let mut s = state.lock().unwrap();
                            match s.mode.clone() {
                                Odometry::Good => {
                                    s.seq += 1;
                                    let (p, v) = (s.pose, s.velocity);
                                    let body = serde_json::to_string(&(
                                        p[0], p[1], p[2], v[0], v[1], v[2], s.seq,
                                    ))
                                    .unwrap();
                                    (200, body)
                                }
                                Odometry::Reply(status, body) => (status, body),
                                Odometry::Hang => {
                                    parked.push(req);
                                    continue;
                                }
                            }
                        }
                        _ => (404, "no such endpoint".to_string()),
                    };
                    let _ = req
                        .respond(tiny_http::Response::from_string(body).with_status_code(status));
                }
            })
        };
        FakeRobot {
            url: format!("http://{addr}"),
            state,
            stop,
            thread: Some(thread),
        }
    }

    fn set(&self, f: impl FnOnce(&mut FakeState)) {
        f(&mut self.state.lock().unwrap());
    }

    fn posts(&self) -> Vec<(Instant, [f64; 3])> {
        self.state.lock().unwrap().posts.clone()
    }

    fn last_post(&self) -> [f64; 3] {
        self.posts().last().expect("a command was posted").1
    }
}

impl Drop for FakeRobot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn fake_config(url: &str) -> RobotinoRestConfig {
    RobotinoRestConfig {
        url: url.to_string(),
        realtime: false,
        request_timeout_ms: 1000,
        ..Default::default()
    }
}

fn backend_message(e: PlantError) -> String {
    match e {
        PlantError::Backend(m) => m,
        other => panic!("expected a backend error, got {other:?}"),
    }
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

// ---------------------------------------------------------------------------------------------
// Conversions

#[test]
fn wheel_speeds_to_body_velocity_follow_the_spec() {
    let kin = OmniDriveKinematics::default();
    let angles = [60f64, 180.0, 300.0].map(f64::to_radians);
    let m = [-1000.0, 500.0, 1500.0];
    let [vx, vy, w] = body_command_from_wheel_speeds(&kin, 3000.0, &m).unwrap();
    // Hand-computed (closed form of the inverse for wheels at 60°, 180°, 300°):
    // vx = (m2 − m0)/(√3 k), vy = (m0 + m2 − 2 m1)/(3k), ω = (m0 + m1 + m2)/(3 k rb).
    assert!(close(vx, 0.283_406_150_661_596_6, 1e-12), "vx {vx}");
    assert!(close(vy, -0.032_724_923_474_893_68, 1e-12), "vy {vy}");
    assert!(close(w, 0.373_999_125_427_356_4, 1e-12), "ω {w}");
    // And back through SPEC §7: m_i = k (−sin θ_i vx + cos θ_i vy + rb ω).
    for i in 0..3 {
        let mi = K * (-angles[i].sin() * vx + angles[i].cos() * vy + RB * w);
        assert!(close(mi, m[i], 1e-9), "wheel {i}: {mi} vs {}", m[i]);
    }
    // Clamped to the motor limit first: [4000, 0, −5000] drives like [3000, 0, −3000], i.e.
    // straight backwards at 6000/(√3 k) = 0.680 m/s.
    let c = body_command_from_wheel_speeds(&kin, 3000.0, &[4000.0, 0.0, -5000.0]).unwrap();
    assert!(close(c[0], -0.680_174_761_587_831_7, 1e-12) && close(c[1], 0.0, 1e-12));
    assert!(close(c[2], 0.0, 1e-12));
    assert!(matches!(
        body_command_from_wheel_speeds(&kin, 3000.0, &[1.0, 2.0]),
        Err(PlantError::InvalidAction(_))
    ));
    assert!(matches!(
        body_command_from_wheel_speeds(&kin, 3000.0, &[1.0, f64::NAN, 0.0]),
        Err(PlantError::InvalidAction(_))
    ));
}

#[test]
fn odometry_to_state_relative_to_the_start_pose() {
    // Start pose (2, −1, 30°); a later odometry pose (2.5, −0.2, 1.0 rad):
    // d = (0.5, 0.8) in the odometry frame, rotated by −30° into the start frame:
    // x = cos30°·0.5 + sin30°·0.8 = 0.8330127, y = −sin30°·0.5 + cos30°·0.8 = 0.4428203,
    // θ = 1.0 − π/6 = 0.4764012. Velocities are body-frame already and pass through.
    let origin = [2.0, -1.0, PI / 6.0];
    let r = OdometryReading {
        pose: [2.5, -0.2, 1.0],
        velocity: [0.1, -0.05, 0.2],
        seq: 7,
    };
    let s = state_from_odometry(origin, &r);
    let expected = [
        0.833_012_701_892_219_3,
        0.442_820_323_027_551,
        0.476_401_224_401_701_2,
        0.1,
        -0.05,
        0.2,
    ];
    for i in 0..6 {
        assert!(close(s[i], expected[i], 1e-12), "{i}: {s:?}");
    }
    // The angle wraps: from θ0 = 3.0 to θ = −3.0 is a turn of 2π − 6 = +0.2832 rad.
    let r = OdometryReading {
        pose: [0.0, 0.0, -3.0],
        velocity: [0.0; 3],
        seq: 0,
    };
    let s = state_from_odometry([0.0, 0.0, 3.0], &r);
    assert!(close(s[2], 0.283_185_307_179_586_2, 1e-12), "{s:?}");
}

#[test]
fn bridge_converts_commands_and_odometry_through_http() {
    // The same numbers, through the plant and a fake robot that stands at (2, −1, 30°).
    let fake = FakeRobot::start([2.0, -1.0, PI / 6.0]);
    let mut plant = RobotinoRest::new(fake_config(&fake.url)).unwrap();
    let spec: PlantSpec = plant.spec().clone();
    assert_eq!((spec.state_dim, spec.action_dim), (6, 3));
    assert_eq!(spec.action_hi, vec![3000.0; 3]);
    assert!(close(spec.tick_seconds, 0.02, 1e-15));
    plant.reset().unwrap();
    assert_eq!(plant.origin(), [2.0, -1.0, PI / 6.0]);
    assert!(observe(&mut plant).iter().all(|v| v.abs() < 1e-12));
    assert_eq!(fake.last_post(), [0.0; 3], "reset commands zero velocity");

    plant.apply(&[-1000.0, 500.0, 1500.0]).unwrap();
    fake.set(|s| {
        s.pose = [2.5, -0.2, 1.0];
        s.velocity = [0.1, -0.05, 0.2];
    });
    plant.tick().unwrap();
    let c = fake.last_post();
    assert!(close(c[0], 0.283_406_150_661_596_6, 1e-12), "{c:?}");
    assert!(close(c[1], -0.032_724_923_474_893_68, 1e-12), "{c:?}");
    assert!(close(c[2], 0.373_999_125_427_356_4, 1e-12), "{c:?}");
    let o = observe(&mut plant);
    let expected = [
        0.833_012_701_892_219_3,
        0.442_820_323_027_551,
        0.476_401_224_401_701_2,
    ];
    for i in 0..3 {
        assert!(close(o[i], expected[i], 1e-12), "{o:?}");
    }
    assert_eq!(&o[3..], &[0.1, -0.05, 0.2]);
    // No truth endpoint configured: ground truth is the odometry.
    assert_eq!(truth(&mut plant), o);

    // An invalid action is rejected and stops the robot.
    assert!(matches!(
        plant.apply(&[1.0, f64::INFINITY, 0.0]),
        Err(PlantError::InvalidAction(_))
    ));
    assert_eq!(fake.last_post(), [0.0; 3]);
    assert_eq!(plant.command(), [0.0; 3]);
    // Dropping the plant stops the robot too.
    plant.apply(&[500.0, 500.0, 500.0]).unwrap();
    plant.tick().unwrap();
    assert_ne!(fake.last_post(), [0.0; 3]);
    drop(plant);
    assert_eq!(fake.last_post(), [0.0; 3], "drop sends zero velocity");
}

#[test]
fn keepalive_resends_and_stops_when_ticks_stall() {
    let fake = FakeRobot::start([0.0; 3]);
    let mut plant = RobotinoRest::new(fake_config(&fake.url)).unwrap();
    plant.reset().unwrap();
    // Ticks at 50 Hz: the keep-alive has nothing to send (every tick sends the command).
    let cfg = RobotinoRestConfig {
        realtime: true,
        ..fake_config(&fake.url)
    };
    let mut paced = RobotinoRest::new(cfg).unwrap();
    paced.reset().unwrap();
    paced.apply(&[100.0, 100.0, 100.0]).unwrap();
    let before = paced.stats().keepalive_posts;
    for _ in 0..25 {
        paced.tick().unwrap();
    }
    assert_eq!(paced.stats().keepalive_posts, before, "{:?}", paced.stats());
    drop(paced);

    // One tick with a command, then nobody ticks for 700 ms (the learner fits, say).
    plant.apply(&[-1000.0, 0.0, 1000.0]).unwrap();
    plant.tick().unwrap();
    let t0 = Instant::now();
    let cmd = plant.command();
    std::thread::sleep(Duration::from_millis(700));
    let posts: Vec<_> = fake.posts().into_iter().filter(|p| p.0 >= t0).collect();
    assert!(posts.len() >= 5, "keep-alive posts: {posts:?}");
    let mut prev = t0;
    for (t, c) in &posts {
        let gap = t.duration_since(prev);
        assert!(
            gap < Duration::from_millis(190),
            "gap {gap:?} between commands"
        );
        assert_eq!(*c, [0.0; 3], "a stalled plant is stopped");
        prev = *t;
    }
    let first = posts[0].0.duration_since(t0);
    assert!(
        first >= Duration::from_millis(90) && first < Duration::from_millis(190),
        "stopped after {first:?} (command_timeout_ms = 100)"
    );
    let stats = plant.stats();
    assert_eq!(stats.watchdog_stops, 1, "{stats:?}");
    assert!(stats.keepalive_posts >= 5 && stats.keepalive_errors == 0);
    // The next tick sends the held command again.
    plant.tick().unwrap();
    assert_eq!(fake.last_post(), cmd);
    // stop(): zero now, and held.
    plant.stop().unwrap();
    assert_eq!(fake.last_post(), [0.0; 3]);
    plant.tick().unwrap();
    assert_eq!(fake.last_post(), [0.0; 3]);
}

// ---------------------------------------------------------------------------------------------
// Faults

#[test]
fn bad_answers_give_clear_errors() {
    let fake = FakeRobot::start([1.0, 2.0, 0.5]);
    let cfg = RobotinoRestConfig {
        request_timeout_ms: 50,
        ..fake_config(&fake.url)
    };
    let mut plant = RobotinoRest::new(cfg).unwrap();
    plant.reset().unwrap();
    let odometry = format!("{}/data/odometry", fake.url);
    let cases: Vec<(Odometry, &str)> = vec![
        (
            Odometry::Reply(200, "[1.0, 2.0, 0.5, 0.0,".into()),
            "malformed JSON",
        ),
        (
            Odometry::Reply(200, "<html>ok</html>".into()),
            "malformed JSON",
        ),
        (
            Odometry::Reply(200, "[1, 2, 3, 4, 5]".into()),
            "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got 5",
        ),
        (
            Odometry::Reply(200, "[1, 2, 3, 4, 5, 6, 7, 8]".into()),
            "expected 7 numbers [x,y,rot,vx,vy,omega,seq], got 8",
        ),
        (
            Odometry::Reply(200, "[1, 2, NaN, 0, 0, 0, 9]".into()),
            "entry 2 (rot) is not finite: NaN",
        ),
        (
            Odometry::Reply(200, "[1, 2, 0, Infinity, 0, 0, 9]".into()),
            "entry 3 (vx) is not finite: inf",
        ),
        (
            Odometry::Reply(200, "[1, 2, 0, null, 0, 0, 9]".into()),
            "entry 3 (vx) is not a number: null",
        ),
        (
            Odometry::Reply(200, "[1, 2, 0, 0, 0, 0, 9.5]".into()),
            "seq) must be a non-negative integer",
        ),
        (
            Odometry::Reply(500, "internal error".into()),
            "HTTP status 500 (expected 200)",
        ),
        (Odometry::Reply(404, String::new()), "HTTP status 404"),
        (Odometry::Hang, "no answer within 50 ms"),
    ];
    for (mode, expected) in cases {
        fake.set(|s| s.mode = mode.clone());
        plant.apply(&[300.0, 0.0, -300.0]).unwrap();
        let t = Instant::now();
        let err = plant.tick().expect_err("a bad answer is an error");
        let took = t.elapsed();
        // A robot that does not answer is unavailable (after the retry); a wrong answer is
        // a backend error.
        let err = match (err, &mode) {
            (PlantError::Unavailable(m), Odometry::Hang) => m,
            (PlantError::Unavailable(m), _) => panic!("{mode:?}: unavailable: {m}"),
            (e, _) => backend_message(e),
        };
        assert!(err.contains(expected), "{mode:?}: {err}");
        assert!(err.contains(&odometry), "the error names the URL: {err}");
        assert!(err.contains("GET"), "{err}");
        assert!(took < Duration::from_secs(2), "{mode:?} took {took:?}");
        eprintln!("{mode:?} -> {err}");
        // The failed tick stopped the robot.
        assert_eq!(fake.last_post(), [0.0; 3], "{mode:?}");
        assert_eq!(plant.command(), [0.0; 3]);
        fake.set(|s| s.mode = Odometry::Good);
        plant.tick().expect("recovers once the answers are good");
    }
    // The sequence number going backwards (the robot restarted under us).
    fake.set(|s| s.seq = 3);
    let err = backend_message(plant.tick().unwrap_err());
    assert!(
        err.contains("sequence number went backwards: 4 after"),
        "{err}"
    );
    assert!(err.contains(&odometry), "{err}");

    // Errors at connection time, for the POST too.
    // (A port that was bound and released: nothing listens there now.)
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("http://127.0.0.1:{port}");
    let err = backend_message(RobotinoRest::new(fake_config(&url)).unwrap_err());
    assert!(
        err.contains("connection refused") && err.contains(&format!("POST {url}/data/omnidrive")),
        "{err}"
    );
    // A server that accepts connections and never answers.
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!("http://{}", silent.local_addr().unwrap());
    let cfg = RobotinoRestConfig {
        request_timeout_ms: 50,
        ..fake_config(&url)
    };
    let t = Instant::now();
    let err = backend_message(RobotinoRest::new(cfg).unwrap_err());
    assert!(
        err.contains("no answer within") && err.contains("attempts in") && err.contains(&url),
        "{err}"
    );
    assert!(t.elapsed() < Duration::from_secs(2));
    eprintln!("silent server -> {err}");
    // Bad configurations name the key.
    for (cfg, key) in [
        (
            RobotinoRestConfig {
                keepalive_ms: 200,
                ..Default::default()
            },
            "keepalive_ms",
        ),
        (
            RobotinoRestConfig {
                url: "https://robot".into(),
                ..Default::default()
            },
            "https",
        ),
        (
            RobotinoRestConfig {
                control_hz: 0.0,
                ..Default::default()
            },
            "control_hz",
        ),
    ] {
        let err = backend_message(RobotinoRest::new(cfg).unwrap_err());
        assert!(err.contains(key), "{err}");
    }
    assert!(parse_odometry("[0,0,0,0,0,0,1]").is_ok());
}

#[test]
fn emulator_killed_mid_episode_is_unavailable_and_keeps_the_data() {
    let mut emu = Emulator::stepped(3);
    let mut plant = RobotinoRest::new(emu_config(&emu.url)).unwrap();
    let url = emu.url.clone();
    plant.reset().unwrap();
    // The runtime's loop, as in `run_episode`: the transitions live in a buffer the caller owns.
    let mut data = Transitions::new(6, 3);
    let (mut s, mut next) = ([0.0; 6], [0.0; 6]);
    plant.observe(&mut s).unwrap();
    let action = [-800.0, 0.0, 800.0];
    let mut failure = None;
    'episode: for decision in 0..8 {
        if decision == 3 {
            emu.kill();
        }
        plant.apply(&action).unwrap();
        for _ in 0..10 {
            if let Err(e) = plant.tick() {
                failure = Some(e);
                break 'episode;
            }
        }
        plant.observe(&mut next).unwrap();
        data.push_in_episode(0, &s, &action, &next).unwrap();
        s = next;
    }
    let err = match failure.expect("ticks fail once robotino-sim is gone") {
        PlantError::Unavailable(m) => m,
        other => panic!("expected the robot unavailable, got {other:?}"),
    };
    assert!(err.contains(&url), "{err}");
    assert!(
        err.contains("connection refused") || err.contains("connection lost"),
        "{err}"
    );
    eprintln!("killed emulator -> {err}");
    assert_eq!(data.len(), 3, "the transitions before the failure are kept");
    assert!(
        data.next_state(2)[0] > 0.05,
        "the robot moved: {:?}",
        data.next_state(2)
    );

    // Through `run_episode`: the episode is cut where it was (no panic, no error), with the
    // transitions made until then.
    let emu = Emulator::stepped(4);
    let plant = RobotinoRest::new(emu_config(&emu.url)).unwrap();
    let url = emu.url.clone();
    let mut killer = KillAfter {
        inner: plant,
        emu: Some(emu),
        ticks_left: 30,
    };
    let config: RunConfig = pvi::config::load(
        std::path::Path::new(CONFIG),
        &[format!("plant.robotino_rest.url={url}")],
    )
    .unwrap();
    let task = config.task();
    let mut controller = Controller::new(
        task.state_dim(),
        task.action_box.clone(),
        ControllerConfig::default(),
        0,
    );
    let result = run_episode(&mut killer, &task, &mut controller, 0).expect("a cut episode");
    let err = result.cut.expect("cut");
    assert!(err.contains(&url), "{err}");
    assert_eq!(
        result.transitions.len(),
        1,
        "30 ticks: one decision of 25 made it"
    );
    assert!(result.final_error_m.is_none());
    drop(killer);
}

/// A plant that kills the emulator after some ticks.
struct KillAfter {
    inner: RobotinoRest,
    emu: Option<Emulator>,
    ticks_left: usize,
}

impl Plant for KillAfter {
    fn spec(&self) -> &PlantSpec {
        self.inner.spec()
    }
    fn reset(&mut self) -> Result<(), PlantError> {
        self.inner.reset()
    }
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        self.inner.apply(action)
    }
    fn tick(&mut self) -> Result<(), PlantError> {
        if self.ticks_left == 0 {
            if let Some(e) = self.emu.as_mut() {
                e.kill();
            }
        }
        self.ticks_left = self.ticks_left.saturating_sub(1);
        self.inner.tick()
    }
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        self.inner.observe(out)
    }
}

// ---------------------------------------------------------------------------------------------
// Against robotino-sim

#[test]
fn emulator_serves_the_rest_api() {
    let emu = Emulator::stepped(1);
    let (status, body) = get(&format!("{}/data/odometry", emu.url));
    assert_eq!(status, 200);
    let r0 = parse_odometry(&body).unwrap();
    assert_eq!(r0.seq, 1, "one reading per GET in stepped time");
    assert!(r0.pose.iter().all(|p| p.abs() < 0.01) && r0.velocity == [0.0; 3]);
    // Forward at 0.3 m/s; the 200 ms rule: 10 periods later (simulated time) it stops.
    assert_eq!(
        post(&format!("{}/data/omnidrive", emu.url), "[0.3, 0, 0]").0,
        200
    );
    let mut vx = Vec::new();
    for _ in 0..40 {
        let r = parse_odometry(&get(&format!("{}/data/odometry", emu.url)).1).unwrap();
        vx.push(r.velocity[0]);
    }
    assert!(vx[9] > 0.15, "driving: {vx:?}");
    assert!(
        vx[9] > vx[10],
        "stops after 200 ms without a command: {vx:?}"
    );
    assert!(vx[39].abs() < 1e-3, "at rest: {vx:?}");
    let t = parse_odometry(&get(&format!("{}/data/truth", emu.url)).1).unwrap();
    assert_eq!(t.seq, 41, "the truth does not advance time");
    assert!(t.pose[0] > 0.02, "{t:?}");
    for (body, status) in [("[1, 2]", 400), ("[1, \"a\", 3]", 400), ("nonsense", 400)] {
        let (s, msg) = post(&format!("{}/data/omnidrive", emu.url), body);
        assert_eq!(s, status, "{body}: {msg}");
    }
    assert_eq!(get(&format!("{}/nothing", emu.url)).0, 404);

    // Wall-clock time: about 50 readings a second, and the 200 ms rule in real time. Awaited
    // conditions with generous deadlines, not fixed sleeps: a loaded machine delays every step.
    let emu = Emulator::start(&["--clock", "realtime"]);
    let odometry = || parse_odometry(&get(&format!("{}/data/odometry", emu.url)).1).unwrap();
    let a = odometry();
    let started = Instant::now();
    // Keep commanding (each command renews the 200 ms rule) until the robot moves.
    let moving = loop {
        post(&format!("{}/data/omnidrive", emu.url), "[0.2, 0, 0]");
        std::thread::sleep(Duration::from_millis(20));
        let r = odometry();
        if r.velocity[0] > 0.1 {
            break r;
        }
        assert!(
            started.elapsed() < Duration::from_secs(5),
            "never moved: {r:?}"
        );
    };
    let last_command = Instant::now();
    // Without commands the 200 ms rule stops it: not before 200 ms, and within a few seconds.
    let b = loop {
        let r = odometry();
        if r.velocity[0].abs() < 1e-3 {
            break r;
        }
        assert!(
            last_command.elapsed() < Duration::from_secs(5),
            "not stopped by the 200 ms rule: {r:?}"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    let stopped_after = last_command.elapsed();
    assert!(
        stopped_after >= Duration::from_millis(200),
        "stopped {stopped_after:?} after the last command (moving {moving:?})"
    );
    // Readings follow the wall clock, one per 20 ms period: never more (give or take the
    // periods the first and last request straddle), and not far fewer (the emulator drops the
    // backlog of a stalled machine rather than replaying it, so a loaded machine loses some).
    let elapsed = started.elapsed().as_secs_f64();
    let readings = (b.seq - a.seq) as f64;
    assert!(
        readings <= 50.0 * elapsed + 3.0 && readings >= 0.5 * 50.0 * elapsed - 3.0,
        "{readings} readings in {elapsed:.3} s"
    );
}

#[test]
fn bridge_drives_the_emulator_and_episodes_start_where_they_stand() {
    let emu = Emulator::stepped(7);
    let mut plant = RobotinoRest::new(emu_config(&emu.url)).unwrap();
    let t = Instant::now();
    plant.reset().unwrap();
    let o = observe(&mut plant);
    assert!(o[..3].iter().all(|v| v.abs() < 0.005), "start ≈ 0: {o:?}");
    let first_origin = plant.origin();

    // Episode 1: forward at 0.3 m/s for 1 s of control ticks. The ramp (240 rpm a period to
    // 1528 rpm) and the 50 ms motor lag cost ≈ 0.11 s: x ≈ 0.3 · 0.89 ≈ 0.27 m.
    drive(&mut plant, (0.3, 0.0, 0.0), 50);
    let o = observe(&mut plant);
    let tr = truth(&mut plant);
    eprintln!("after 1 s forward: odometry {o:?}, truth {tr:?}");
    assert!(o[0] > 0.22 && o[0] < 0.30, "{o:?}");
    assert!(o[1].abs() < 0.01 && o[2].abs() < 0.02, "{o:?}");
    assert!(close(o[3], 0.3, 0.01), "{o:?}");
    assert!(
        close(tr[0], o[0], 0.005) && close(tr[1], o[1], 0.005),
        "{tr:?}"
    );

    // Episode 2 starts where episode 1 ended (after braking), not back at the origin.
    plant.reset().unwrap();
    let o = observe(&mut plant);
    assert!(o[..3].iter().all(|v| v.abs() < 0.005), "{o:?}");
    assert!(o[3..].iter().all(|v| v.abs() < 0.01), "at rest: {o:?}");
    let origin = plant.origin();
    let moved = origin[0] - first_origin[0];
    assert!(
        moved > 0.25 && moved < 0.35,
        "start moved {moved} m forward"
    );
    assert!(truth(&mut plant)[..3].iter().all(|v| v.abs() < 1e-9));

    // Turn ≈ 0.7 rad, then an episode whose +x is the new heading.
    drive(&mut plant, (0.0, 0.0, PI / 4.0), 50);
    plant.reset().unwrap();
    let heading = plant.origin()[2];
    assert!(heading > 0.6 && heading < 0.85, "heading {heading}");
    let start = plant.origin();
    drive(&mut plant, (0.3, 0.0, 0.0), 50);
    let o = observe(&mut plant);
    let tr = truth(&mut plant);
    assert!(o[0] > 0.22 && o[0] < 0.30 && o[1].abs() < 0.01, "{o:?}");
    assert!(
        close(tr[0], o[0], 0.005) && close(tr[1], o[1], 0.005),
        "{tr:?}"
    );
    // In the odometry frame it went along the heading.
    let p = plant.last_reading().pose;
    let (dx, dy) = (p[0] - start[0], p[1] - start[1]);
    assert!(close(dy.atan2(dx), heading, 0.05), "moved ({dx}, {dy})");
    let stats = plant.stats();
    eprintln!(
        "{} ticks in {:.2} s; POST mean {:.0} µs max {:.0} µs; GET mean {:.0} µs max {:.0} µs",
        stats.ticks,
        t.elapsed().as_secs_f64(),
        stats.post.mean_us,
        stats.post.max_us,
        stats.get.mean_us,
        stats.get.max_us
    );
    assert_eq!(stats.rest_timeouts, 0, "{stats:?}");
    assert_eq!(
        stats.repeated_readings, 0,
        "stepped time: a new reading per tick"
    );
}

#[test]
fn realtime_ticks_keep_the_control_period() {
    let emu = Emulator::start(&["--clock", "realtime", "--seed", "2"]);
    let cfg = RobotinoRestConfig {
        realtime: true,
        ..emu_config(&emu.url)
    };
    let mut plant = RobotinoRest::new(cfg).unwrap();
    plant.reset().unwrap();
    let t = Instant::now();
    drive(&mut plant, (0.2, 0.0, 0.0), 50);
    let took = t.elapsed();
    let o = observe(&mut plant);
    let stats = plant.stats();
    eprintln!(
        "50 realtime ticks in {took:?}; {o:?}; POST mean {:.0} µs max {:.0} µs, \
         GET mean {:.0} µs max {:.0} µs; {} repeated readings",
        stats.post.mean_us,
        stats.post.max_us,
        stats.get.mean_us,
        stats.get.max_us,
        stats.repeated_readings
    );
    assert!(
        took >= Duration::from_millis(990) && took < Duration::from_millis(1300),
        "{took:?}"
    );
    assert!(o[0] > 0.12 && o[0] < 0.21, "{o:?}");
    // A tick more than a period late re-anchors the schedule; on an idle machine none is, on a
    // loaded one (a parallel build) one occasionally is.
    assert!(stats.overruns <= 2, "{stats:?}");
}

// ---------------------------------------------------------------------------------------------
// Learning through the bridge

#[test]
fn learns_the_forward_task_through_the_bridge() {
    let emu = Emulator::stepped(0);
    let overrides = [
        format!("plant.robotino_rest.url={}", emu.url),
        "plant.robotino_rest.realtime=false".to_string(),
        "plant.robotino_rest.request_timeout_ms=1000".to_string(),
        "plant.robotino_rest.truth_path=/data/truth".to_string(),
        "episodes.count=5".to_string(),
    ];
    let config: RunConfig = pvi::config::load(std::path::Path::new(CONFIG), &overrides).unwrap();
    // Same task and learner as the simulator's config, so results compare.
    let sim: RunConfig = pvi::config::load(std::path::Path::new(SIM_CONFIG), &[]).unwrap();
    assert_eq!(config.task, sim.task);
    assert_eq!(config.learner, sim.learner);
    assert_eq!(config.policy, sim.policy);
    assert_eq!(config.episodes, sim.episodes);
    let t = Instant::now();
    let outcome = pvi::learn::learn(&config, 0, |_| {}).expect("learning through the bridge");
    for row in &outcome.rows {
        eprintln!(
            "episode {} transitions {} return {:.3} final error {:?} success {}",
            row.episode, row.transitions, row.episode_return, row.final_error_m, row.success
        );
    }
    eprintln!("learned in {:.1} s", t.elapsed().as_secs_f64());
    let last = outcome.rows.last().unwrap();
    let err = last.final_error_m.unwrap();
    assert!(err <= 0.02, "final error {err} m (truth)");
    assert_eq!(outcome.transitions.len(), 40);
}

#[test]
fn pvi_learn_runs_against_the_emulator() {
    let emu = Emulator::stepped(5);
    let run_dir = std::env::temp_dir().join(format!("pvi-robotino-rest-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["learn", "--config", CONFIG, "--run-dir"])
        .arg(&run_dir)
        .args([
            "--set",
            &format!("plant.robotino_rest.url={}", emu.url),
            "--set",
            "plant.robotino_rest.realtime=false",
            "--set",
            "plant.robotino_rest.request_timeout_ms=1000",
            "--set",
            "episodes.count=2",
        ])
        .output()
        .expect("run pvi learn");
    let _ = std::fs::remove_dir_all(&run_dir);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("run folder"), "{stdout}");
    // With the emulator gone, the error names the URL.
    let url = emu.url.clone();
    drop(emu);
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["learn", "--config", CONFIG, "--run-dir"])
        .arg(&run_dir)
        .args(["--set", &format!("plant.robotino_rest.url={url}")])
        .output()
        .expect("run pvi learn");
    let _ = std::fs::remove_dir_all(&run_dir);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains(&url) && stderr.contains("connection refused"),
        "{stderr}"
    );
}

/// The whole three-process stack with the `robotino-rest` backend against `robotino-sim`
/// (stepped clock: the emulator advances one control period per tick of the bridge, which
/// the plant process paces at 50 Hz) learns the forward task.
#[test]
fn the_stack_learns_through_the_bridge() {
    let emu = Emulator::stepped(3);
    let dir = std::env::temp_dir().join(format!("pvi-rest-stack-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = format!("{}/config/robotino-rest.toml", env!("CARGO_MANIFEST_DIR"));
    let output = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["run", "--config", &config, "--seed", "0", "--run-dir"])
        .arg(&dir)
        .args(["--set", &format!("plant.robotino_rest.url={}", emu.url)])
        .args(["--set", "plant.robotino_rest.realtime=false"])
        .args(["--set", "plant.robotino_rest.request_timeout_ms=1000"])
        .args(["--set", "plant.robotino_rest.truth_path=\"/data/truth\""])
        .args([
            "--set",
            &format!("stack.ipc.prefix=pvi-rest-{}", std::process::id()),
        ])
        .output()
        .expect("run pvi");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "stdout:\n{stdout}\nstderr:\n{stderr}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary"))
            .expect("json");
    let episodes = summary["episodes"].as_array().expect("episodes");
    let first = episodes[0]["final_error_m"].as_f64().expect("error");
    let last = episodes.last().expect("episodes")["final_error_m"]
        .as_f64()
        .expect("error");
    assert!(first > 0.2, "random episode ended {first} m from the goal");
    assert!(
        last <= 0.02,
        "final error {last} m through the bridge: {summary}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

const KILLED_BRIDGE_ENV: &str = "PVI_KILLED_BRIDGE_URL";

/// Child role (only when started by the test below): a plant on the REST bridge driving
/// forward at control rate until it is killed.
#[test]
fn killed_bridge_child_entry() {
    let Ok(url) = std::env::var(KILLED_BRIDGE_ENV) else {
        return;
    };
    let config = RobotinoRestConfig {
        url,
        realtime: true,
        truth_path: Some("/data/truth".into()),
        ..Default::default()
    };
    let mut plant = RobotinoRest::new(config).expect("bridge");
    plant.reset().expect("reset");
    let started = Instant::now();
    let mut told = false;
    loop {
        drive(&mut plant, (0.2, 0.0, 0.0), 1);
        if !told && started.elapsed() > Duration::from_millis(500) {
            println!("PVI_CHILD_DRIVING");
            told = true;
        }
    }
}

#[test]
fn a_killed_plant_leaves_the_robot_to_its_watchdog_which_stops_it() {
    let emu = Emulator::start(&["--seed", "1"]);
    let mut child = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "killed_bridge_child_entry",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(KILLED_BRIDGE_ENV, &emu.url)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn child");
    let stdout = child.stdout.take().expect("child stdout");
    let driving = BufReader::new(stdout)
        .lines()
        .any(|l| l.is_ok_and(|l| l.contains("PVI_CHILD_DRIVING")));
    let speed = || {
        let t = parse_odometry(&get(&format!("{}/data/truth", emu.url)).1).expect("truth");
        t.velocity[0].hypot(t.velocity[1])
    };
    let moving = speed();
    child.kill().expect("SIGKILL the plant");
    let killed = Instant::now();
    child.wait().expect("reap");
    assert!(driving, "the child never drove");
    assert!(moving > 0.1, "the robot was not moving: {moving} m/s");
    // No command arrives any more: the robot's 200 ms rule stops it, then the motors spin down.
    let mut still = f64::INFINITY;
    while killed.elapsed() < Duration::from_secs(3) {
        still = speed();
        if still < 0.005 {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let stopped_after = killed.elapsed();
    assert!(
        still < 0.005,
        "still moving at {still} m/s 3 s after the kill"
    );
    eprintln!("robot at rest {stopped_after:?} after the plant was killed");
}

// ---------------------------------------------------------------------------------------------
// Outages: retry within the watchdog, wait for a robot that comes back (robotino-sim
// --test-faults)

impl Emulator {
    /// A stepped emulator that takes `/test/fault` requests.
    fn faulty(seed: u64) -> Emulator {
        Emulator::start(&[
            "--clock",
            "stepped",
            "--seed",
            &seed.to_string(),
            "--test-faults",
        ])
    }

    /// Schedules a fault (`POST /test/fault`).
    fn fault(&self, body: &str) {
        let (status, text) = post(&format!("{}/test/fault", self.url), body);
        assert_eq!(status, 200, "{body}: {text}");
    }

    /// What the faults did (`GET /test/fault`).
    fn fault_status(&self) -> serde_json::Value {
        let (status, text) = get(&format!("{}/test/fault", self.url));
        assert_eq!(status, 200, "{text}");
        serde_json::from_str(&text).expect("fault status")
    }
}

/// A plant that has the emulator misbehave before given ticks.
struct FaultAt {
    inner: RobotinoRest,
    emu: Emulator,
    faults: Vec<(usize, &'static str)>,
    ticks: usize,
}

impl Plant for FaultAt {
    fn spec(&self) -> &PlantSpec {
        self.inner.spec()
    }
    fn reset(&mut self) -> Result<(), PlantError> {
        self.inner.reset()
    }
    fn apply(&mut self, action: &[f64]) -> Result<(), PlantError> {
        self.inner.apply(action)
    }
    fn tick(&mut self) -> Result<(), PlantError> {
        for (_, body) in self.faults.iter().filter(|(t, _)| *t == self.ticks) {
            self.emu.fault(body);
        }
        self.ticks += 1;
        self.inner.tick()
    }
    fn observe(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        self.inner.observe(out)
    }
    fn ground_truth(&mut self, out: &mut [f64]) -> Result<(), PlantError> {
        self.inner.ground_truth(out)
    }
    fn wait_available(
        &mut self,
        stop: &std::sync::atomic::AtomicBool,
    ) -> Result<Duration, PlantError> {
        self.inner.wait_available(stop)
    }
}

fn robotino_task_and_controller() -> (pvi::learn::Task, Controller) {
    let config: RunConfig = pvi::config::load(std::path::Path::new(CONFIG), &[]).unwrap();
    let task = config.task();
    let controller = Controller::new(
        task.state_dim(),
        task.action_box.clone(),
        ControllerConfig::default(),
        0,
    );
    (task, controller)
}

/// One request left unanswered (timed out) and one refused: each is retried within the retry
/// budget, and the episode is the one an undisturbed emulator with the same seed gives,
/// transition for transition (the stepped emulator advances per answered odometry request).
#[test]
fn a_lost_request_is_retried_and_the_episode_is_unaffected() {
    let config = |url: &str| RobotinoRestConfig {
        request_timeout_ms: 80,
        retry_budget_ms: 190,
        ..emu_config(url)
    };
    let mut runs = Vec::new();
    for faults in [
        vec![],
        vec![(30, r#"{"hang": 1}"#), (90, r#"{"refuse_ms": 10}"#)],
    ] {
        let emu = Emulator::faulty(11);
        let inner = RobotinoRest::new(config(&emu.url)).unwrap();
        let mut plant = FaultAt {
            inner,
            emu,
            faults,
            ticks: 0,
        };
        let (task, mut controller) = robotino_task_and_controller();
        let result = run_episode(&mut plant, &task, &mut controller, 0).expect("episode");
        let stats = plant.inner.stats();
        let status = plant.emu.fault_status();
        runs.push((result, stats, status));
    }
    let (clean, clean_stats, _) = &runs[0];
    let (faulty, faulty_stats, status) = &runs[1];
    eprintln!("clean {clean_stats:?}\nfaulty {faulty_stats:?}\n{status}");
    assert!(
        clean.cut.is_none() && faulty.cut.is_none(),
        "{:?}",
        faulty.cut
    );
    assert_eq!(clean_stats.retries, 0);
    assert!(faulty_stats.retries >= 2, "{faulty_stats:?}");
    assert_eq!(faulty_stats.outages, 0);
    assert_eq!(status["outages"], 1, "the refusal happened: {status}");
    assert_eq!(faulty.transitions.len(), 8);
    assert_eq!(
        faulty.transitions, clean.transitions,
        "the retried requests changed the episode"
    );
    assert_eq!(faulty.final_error_m, clean.final_error_m);
    assert!(faulty.final_error_m.is_some());
}

/// In-process: a robot refusing connections for 600 ms (past the retry and the 200 ms
/// watchdog) cuts the episode where it was; `wait_available` polls until it answers, and the
/// first command it gets then is zero velocity; the next episode runs in full.
#[test]
fn a_robot_gone_past_the_watchdog_cuts_the_episode_and_is_waited_for() {
    let emu = Emulator::faulty(12);
    let config = RobotinoRestConfig {
        request_timeout_ms: 80,
        ..emu_config(&emu.url)
    };
    let inner = RobotinoRest::new(config).unwrap();
    let mut plant = FaultAt {
        inner,
        emu,
        faults: vec![(60, r#"{"refuse_ms": 600}"#)],
        ticks: 0,
    };
    let (task, mut controller) = robotino_task_and_controller();
    let cut = run_episode(&mut plant, &task, &mut controller, 0).expect("episode");
    let reason = cut.cut.clone().expect("the episode was cut");
    assert!(reason.contains(&plant.emu.url), "{reason}");
    // New connections are refused; one the bridge kept open gets no answer.
    assert!(
        reason.contains("connection refused")
            || reason.contains("connection lost")
            || reason.contains("no answer within"),
        "{reason}"
    );
    // Ticks 0..59 answered: two decisions of 25 ticks made it.
    assert_eq!(cut.transitions.len(), 2, "{reason}");
    assert!(cut.final_error_m.is_none());
    let stats = plant.inner.stats();
    assert_eq!(stats.outages, 1, "{stats:?}");
    assert!(stats.retries >= 1, "retried before giving up: {stats:?}");
    let waited = plant
        .wait_available(&AtomicBool::new(false))
        .expect("the robot comes back");
    let status = plant.emu.fault_status();
    eprintln!("{reason}\nwaited {waited:?}\n{status}");
    assert_eq!(
        status["first_command_after_outage"],
        serde_json::json!([0.0, 0.0, 0.0]),
        "{status}"
    );
    assert!(waited < Duration::from_secs(5), "{waited:?}");
    let next = run_episode(&mut plant, &task, &mut controller, 1).expect("next episode");
    assert!(next.cut.is_none(), "{:?}", next.cut);
    assert_eq!(next.transitions.len(), 8);
    assert_eq!(plant.inner.stats().reconnects, 1);
}

/// A robot gone for longer than `reconnect_timeout_s`: the wait gives up with an error naming
/// the URL and the time waited; a stop request ends the wait early.
#[test]
fn a_robot_gone_past_the_give_up_time_is_an_error_naming_the_url() {
    let emu = Emulator::faulty(13);
    let config = RobotinoRestConfig {
        reconnect_timeout_s: 0.4,
        ..emu_config(&emu.url)
    };
    let mut plant = RobotinoRest::new(config).unwrap();
    plant.reset().unwrap();
    plant.apply(&[500.0, 0.0, -500.0]).unwrap();
    plant.tick().unwrap();
    emu.fault(r#"{"refuse_ms": 60000}"#);
    let err = plant.tick().expect_err("the robot is gone");
    assert!(matches!(err, PlantError::Unavailable(_)), "{err:?}");
    let t = Instant::now();
    let err = backend_message(plant.wait_available(&AtomicBool::new(false)).unwrap_err());
    let took = t.elapsed();
    eprintln!("give-up -> {err}");
    assert!(err.contains(&emu.url), "{err}");
    assert!(err.contains("did not answer for 0."), "{err}");
    assert!(err.contains("reconnect_timeout_s = 0.4"), "{err}");
    assert!(err.contains("connection refused"), "{err}");
    assert!(took >= Duration::from_millis(400), "{took:?}");
    let stop = AtomicBool::new(true);
    let err = backend_message(plant.wait_available(&stop).unwrap_err());
    assert!(err.contains("stopped while waiting"), "{err}");
}

/// `pvi run` on the bridge with the stepped emulator, `--set`s added.
fn pvi_run_on(emu: &Emulator, dir: &std::path::Path, extra: &[&str]) -> std::process::Output {
    let _ = std::fs::remove_dir_all(dir);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_pvi"));
    cmd.args(["run", "--config", CONFIG, "--seed", "0", "--run-dir"])
        .arg(dir)
        .args(["--set", &format!("plant.robotino_rest.url={}", emu.url)])
        .args(["--set", "plant.robotino_rest.realtime=false"])
        .args(["--set", "plant.robotino_rest.request_timeout_ms=200"])
        .args(["--set", "plant.robotino_rest.truth_path=\"/data/truth\""])
        .args([
            "--set",
            &format!(
                "stack.ipc.prefix=pvi-rest-{}-{}",
                std::process::id(),
                dir.file_name().unwrap().to_string_lossy()
            ),
        ]);
    for s in extra {
        cmd.args(["--set", s]);
    }
    cmd.output().expect("run pvi")
}

/// The plant process: the robot refuses connections for 800 ms in the middle of episode 1; the
/// plant says so, ends the episode (cut), waits, the robot's first command when it is back is
/// zero velocity, and the run goes on to its last episode and exits successfully.
#[test]
fn the_stack_waits_for_a_robot_that_went_away() {
    let emu = Emulator::faulty(3);
    // Reading 100: tick ~97 of episode 1's 200 (the reset takes a few readings).
    emu.fault(r#"{"refuse_ms": 800, "at_reading": 100}"#);
    let dir = std::env::temp_dir().join(format!("pvi-rest-outage-{}", std::process::id()));
    let out = pvi_run_on(&emu, &dir, &["episodes.count=2"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let all = format!("stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(out.status.success(), "{all}");
    for line in stderr.lines().filter(|l| l.contains("robot")) {
        eprintln!("{line}");
    }
    assert!(
        stderr.contains("plant: the robot is unavailable in episode 1")
            && stderr.contains(&emu.url),
        "{all}"
    );
    assert!(
        stderr
            .contains("plant: episode 1 ended after 3 of 8 decisions (cut); waiting for the robot"),
        "{all}"
    );
    assert!(
        stderr.contains("plant: the robot answers again after"),
        "{all}"
    );
    let status = emu.fault_status();
    assert_eq!(status["outages"], 1, "{status}");
    assert_eq!(
        status["first_command_after_outage"],
        serde_json::json!([0.0, 0.0, 0.0]),
        "the first command after the outage: {status}"
    );
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).expect("summary"))
            .expect("json");
    assert_eq!(summary["cut_episodes"], serde_json::json!([1]), "{summary}");
    let episodes = summary["episodes"].as_array().expect("episodes");
    assert_eq!(episodes.len(), 2, "{summary}");
    assert_eq!(episodes[0]["cut"], true, "{summary}");
    assert_eq!(episodes[1]["cut"], false, "{summary}");
    assert!(episodes[1]["final_error_m"].is_f64(), "{summary}");
    // The cut episode's three transitions and the full second episode's eight.
    assert_eq!(summary["transitions_published"], 11, "{summary}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The plant process: a robot gone for longer than `reconnect_timeout_s` ends the run, with an
/// error naming the URL and the time waited as `pvi run`'s final line.
#[test]
fn the_stack_gives_up_on_a_robot_gone_too_long() {
    let emu = Emulator::faulty(4);
    emu.fault(r#"{"refuse_ms": 60000, "at_reading": 30}"#);
    let dir = std::env::temp_dir().join(format!("pvi-rest-gone-{}", std::process::id()));
    let out = pvi_run_on(
        &emu,
        &dir,
        &[
            "episodes.count=1",
            "plant.robotino_rest.reconnect_timeout_s=0.5",
        ],
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    let last = stderr.lines().last().unwrap_or_default();
    eprintln!("final line: {last}");
    assert!(
        last.contains("plant") && last.contains(&emu.url) && last.contains("did not answer for 0."),
        "final line: {last}\n{stderr}"
    );
    assert!(last.contains("reconnect_timeout_s = 0.5"), "{last}");
    assert!(
        stderr.contains("plant: the robot is unavailable in episode 1"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
