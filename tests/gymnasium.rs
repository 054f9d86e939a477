//! The Gymnasium plant against its Python bridge: tiny environments registered by a test module
//! (`tests/fixtures/gym/pvi_test_envs.py`), each error a user meets, a bridge killed in an
//! episode, and MountainCarContinuous-v0 against the built-in car.
//!
//! The bridge needs Python 3 with the pinned packages (`python/requirements-gym.txt`). The
//! tests use `$PVI_GYM_PYTHON` if set, else a virtual environment they make once in
//! `target/gym-venv` from those files; where Python 3 or the package index is not there, each
//! test prints why and skips.

use pvi::learn::run::RunConfig;
use pvi::plant::gymnasium::{describe, GymErrorKind, GymnasiumConfig, GymnasiumPlant, OnEnd};
use pvi::plant::mountain_car::{MountainCar, MountainCarConfig};
use pvi::plant::{Plant, PlantError};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use std::sync::OnceLock;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Whether `python` imports the bridge's packages.
fn has_packages(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import gymnasium, iceoryx2, numpy"])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// The interpreter with the bridge's packages, made once per test binary; or why there is none.
fn python() -> Result<PathBuf, String> {
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    PYTHON
        .get_or_init(|| {
            let found = find_python();
            if let Err(why) = &found {
                // Straight to the terminal (libtest captures eprintln! of passing tests): a CI log
                // says once why the bridge tests did not run.
                use std::io::Write;
                let _ = writeln!(
                    std::io::stderr(),
                    "tests/gymnasium.rs: skipping the Gymnasium bridge tests: {why}"
                );
            }
            found
        })
        .clone()
}

/// `$PVI_GYM_PYTHON`, or `target/gym-venv` (made from `python/requirements-gym.txt` if absent).
fn find_python() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("PVI_GYM_PYTHON") {
        let p = PathBuf::from(p);
        return if has_packages(&p) {
            Ok(p)
        } else {
            Err(format!("PVI_GYM_PYTHON={} lacks the packages", p.display()))
        };
    }
    let venv = repo().join("target/gym-venv");
    let python = venv.join("bin/python");
    if has_packages(&python) {
        return Ok(python);
    }
    let made = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&venv)
        .output()
        .map_err(|e| format!("python3 cannot be started ({e})"))?;
    if !made.status.success() {
        return Err(format!(
            "python3 -m venv failed: {}",
            String::from_utf8_lossy(&made.stderr).trim()
        ));
    }
    let pip = Command::new(&python)
        .args([
            "-m",
            "pip",
            "install",
            "--quiet",
            "--disable-pip-version-check",
            "-r",
        ])
        .arg(repo().join("python/requirements-gym.txt"))
        .output()
        .map_err(|e| format!("pip cannot be started ({e})"))?;
    if !pip.status.success() || !has_packages(&python) {
        return Err(format!(
            "pip install -r python/requirements-gym.txt failed (no package index?): {}",
            String::from_utf8_lossy(&pip.stderr).trim()
        ));
    }
    Ok(python)
}

/// The interpreter, or `None` after printing why the calling test skips.
macro_rules! python_or_skip {
    () => {
        match python() {
            Ok(p) => p,
            Err(why) => {
                eprintln!("skipping: the Gymnasium bridge needs Python 3 with its packages: {why}");
                return;
            }
        }
    };
}

fn fixtures() -> PathBuf {
    repo().join("tests/fixtures/gym")
}

/// A config of the test module's environment `id` with `kwargs`.
fn test_env(python: &Path, id: &str, kwargs: serde_json::Value) -> GymnasiumConfig {
    GymnasiumConfig {
        env: format!("pvi_test_envs:{id}"),
        kwargs: kwargs.as_object().cloned().unwrap_or_default(),
        python: python.display().to_string(),
        python_path: vec![fixtures()],
        start_timeout_s: 120.0,
        ..GymnasiumConfig::default()
    }
}

fn line(python: &Path) -> GymnasiumConfig {
    test_env(python, "PviLine-v0", serde_json::json!({}))
}

fn observe(plant: &mut dyn Plant) -> Vec<f64> {
    let mut out = vec![0.0; plant.spec().state_dim];
    plant.observe(&mut out).unwrap();
    out
}

#[test]
fn the_bridge_describes_a_test_modules_environment() {
    let python = python_or_skip!();
    let spaces = describe(&line(&python)).unwrap();
    assert_eq!(spaces.observation.dim, 2);
    assert_eq!(spaces.observation.low, vec![Some(-10.0), Some(0.0)]);
    assert_eq!(spaces.observation.high, vec![Some(10.0), Some(1000.0)]);
    assert_eq!(spaces.action.finite_bounds(), Ok((vec![-1.0], vec![1.0])));
    assert_eq!(spaces.step_seconds, Some(0.1));
}

/// Reset, apply and tick reach the environment: the observation follows x' = x + 0.1 a (the
/// env's closed form), actions are clamped into the box, the env's reward comes back, and the
/// run seed reaches the first reset.
#[test]
fn the_plant_steps_the_environment_and_seeds_its_first_reset() {
    let python = python_or_skip!();
    let mut plant = GymnasiumPlant::new(line(&python), 7, 0.1).unwrap();
    assert_eq!(plant.spec().action_lo, vec![-1.0]);
    plant.reset().unwrap();
    let start = observe(&mut plant);
    assert_eq!(start[1], 0.0);
    assert!(start[0].abs() <= 1.0);
    let mut x = start[0];
    for (k, a) in [0.3, -0.5, 2.0, 1.0].iter().enumerate() {
        plant.apply(&[*a]).unwrap();
        plant.tick().unwrap();
        x += 0.1 * a.clamp(-1.0, 1.0);
        let obs = observe(&mut plant);
        assert!((obs[0] - x).abs() < 1e-12, "step {k}: {} vs {x}", obs[0]);
        assert_eq!(obs[1], (k + 1) as f64);
        assert!((plant.env_reward().unwrap() + x * x).abs() < 1e-12);
    }
    // The same seed draws the same start; another seed another (and later resets differ).
    let mut same = GymnasiumPlant::new(line(&python), 7, 0.1).unwrap();
    same.reset().unwrap();
    assert_eq!(observe(&mut same)[0], start[0]);
    let mut other = GymnasiumPlant::new(line(&python), 8, 0.1).unwrap();
    other.reset().unwrap();
    assert_ne!(observe(&mut other)[0], start[0]);
    plant.reset().unwrap();
    assert_ne!(observe(&mut plant)[0], start[0]);
    // A NaN or a wrong-length action is refused before it reaches the env.
    assert!(matches!(
        plant.apply(&[f64::NAN]),
        Err(PlantError::InvalidAction(_))
    ));
    assert!(matches!(
        plant.apply(&[0.0, 0.0]),
        Err(PlantError::InvalidAction(_))
    ));
}

#[test]
fn an_initial_state_override_sets_the_start() {
    let python = python_or_skip!();
    let config = GymnasiumConfig {
        initial_state: Some(vec![0.25]),
        ..line(&python)
    };
    let mut plant = GymnasiumPlant::new(config, 0, 0.1).unwrap();
    for _ in 0..2 {
        plant.reset().unwrap();
        assert_eq!(observe(&mut plant), vec![0.25, 0.0]);
        plant.apply(&[1.0]).unwrap();
        plant.tick().unwrap();
    }
}

/// Each error a user meets is its own kind, with a message that says what to do.
#[test]
fn each_user_error_is_named() {
    let python = python_or_skip!();
    let kind_and_message = |config: GymnasiumConfig| {
        let e = describe(&config).unwrap_err();
        (e.kind, e.message)
    };
    let (kind, message) = kind_and_message(GymnasiumConfig {
        env: "NoSuchEnv-v9".into(),
        ..line(&python)
    });
    assert_eq!(kind, GymErrorKind::UnknownEnv, "{message}");
    assert!(message.contains("NoSuchEnv-v9"), "{message}");
    let (kind, message) = kind_and_message(GymnasiumConfig {
        env: "no_such_module:Thing-v0".into(),
        ..line(&python)
    });
    assert_eq!(kind, GymErrorKind::UnknownEnv, "{message}");
    assert!(message.contains("no_such_module"), "{message}");
    let (kind, message) =
        kind_and_message(test_env(&python, "PviDiscrete-v0", serde_json::json!({})));
    assert_eq!(kind, GymErrorKind::DiscreteAction, "{message}");
    assert!(message.contains("continuous Box"), "{message}");
    let (kind, message) = kind_and_message(test_env(&python, "PviDict-v0", serde_json::json!({})));
    assert_eq!(kind, GymErrorKind::BadObservation, "{message}");
    assert!(message.contains("flat Box"), "{message}");
    let (kind, message) = kind_and_message(GymnasiumConfig {
        python: "/nonexistent/python3".into(),
        ..line(&python)
    });
    assert_eq!(kind, GymErrorKind::NoPython, "{message}");
    assert!(message.contains("/nonexistent/python3"), "{message}");
    let mut hidden = line(&python);
    hidden
        .python_path
        .insert(0, fixtures().join("no_gymnasium"));
    let (kind, message) = kind_and_message(hidden);
    assert_eq!(kind, GymErrorKind::MissingPackage, "{message}");
    assert!(
        message.contains("pip install -r python/requirements-gym.txt"),
        "{message}"
    );
}

/// An environment that raises in `step`: the plant's error names the exception and where it
/// was raised, and the bridge goes on serving (a reset works).
#[test]
fn an_environment_that_raises_in_step_is_a_clear_error() {
    let python = python_or_skip!();
    let config = test_env(&python, "PviLine-v0", serde_json::json!({"fail_after": 2}));
    let mut plant = GymnasiumPlant::new(config, 0, 0.1).unwrap();
    plant.reset().unwrap();
    plant.apply(&[0.5]).unwrap();
    plant.tick().unwrap();
    plant.tick().unwrap();
    let err = plant.tick().unwrap_err().to_string();
    assert!(
        err.contains("env-error: RuntimeError: the test env fails after 2 steps")
            && err.contains("pvi_test_envs.py:"),
        "{err}"
    );
    plant.reset().unwrap();
    assert_eq!(observe(&mut plant)[1], 0.0);
}

/// A bridge killed in an episode: the next tick reports which process died (the episode is
/// cut, as for a robot that stops answering), and the plant starts a new bridge when asked.
#[test]
fn a_bridge_killed_mid_episode_is_reported_and_replaced() {
    let python = python_or_skip!();
    let mut plant = GymnasiumPlant::new(line(&python), 0, 0.1).unwrap();
    plant.reset().unwrap();
    plant.apply(&[0.5]).unwrap();
    plant.tick().unwrap();
    let pid = plant.bridge_pid();
    let killed = Command::new("kill")
        .args(["-9", &pid.to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
    let err = plant.tick().unwrap_err();
    let PlantError::Unavailable(reason) = &err else {
        panic!("expected the plant to be unavailable, got {err}");
    };
    assert!(
        reason.contains(&format!("pid {pid}")) && reason.contains("died"),
        "{reason}"
    );
    let mut safe = [1.0];
    plant.safe_action(&mut safe);
    assert_eq!(safe, [0.0]);
    plant.wait_available(&AtomicBool::new(false)).unwrap();
    assert_ne!(plant.bridge_pid(), pid);
    plant.reset().unwrap();
    plant.tick().unwrap();
    assert_eq!(observe(&mut plant)[1], 1.0);
}

/// MountainCarContinuous-v0 through the bridge against the built-in car from the same start
/// under the same actions, for a whole episode's 300 ticks (past the goal: `on_end =
/// "continue"`). Gymnasium stores the car's state as float32 after every step, so each step
/// rounds x and v to 2⁻²⁴ relative (x ≤ 1.2: 7e-8; v ≤ 0.07: 4e-9); the errors add up over
/// the episode, and the car's cos(3x) gravity term spreads them only weakly. Measured: at most
/// 1.7e-7 in x and 1.1e-8 in v over the episode; the test allows about ten times that.
#[test]
fn mountain_car_through_the_bridge_matches_the_built_in_car() {
    let python = python_or_skip!();
    let start = -0.52;
    let gym = GymnasiumConfig {
        env: "MountainCarContinuous-v0".into(),
        python: python.display().to_string(),
        initial_state: Some(vec![start, 0.0]),
        on_end: OnEnd::Continue,
        start_timeout_s: 120.0,
        ..GymnasiumConfig::default()
    };
    let mut bridged = GymnasiumPlant::new(gym, 0, 1.0).unwrap();
    let mut built_in = MountainCar::new(
        MountainCarConfig {
            start_position: Some(start),
        },
        0,
    )
    .unwrap();
    bridged.reset().unwrap();
    built_in.reset().unwrap();
    // A bang-bang swing with a deterministic jitter: it reaches the goal and the wall.
    let mut worst = [0.0f64; 2];
    let mut reached = false;
    for tick in 0..300u32 {
        let v = observe(&mut built_in)[1];
        let jitter = (tick.wrapping_mul(2654435761) % 1000) as f64 / 1000.0 * 0.4 - 0.2;
        let a: f64 = (if v >= 0.0 { 1.0 } else { -1.0 }) * 0.9 + jitter;
        for plant in [&mut bridged as &mut dyn Plant, &mut built_in] {
            plant.apply(&[a]).unwrap();
            plant.tick().unwrap();
        }
        let (g, b) = (observe(&mut bridged), observe(&mut built_in));
        for d in 0..2 {
            worst[d] = worst[d].max((g[d] - b[d]).abs());
        }
        reached |= b[0] >= 0.45;
    }
    eprintln!(
        "largest deviation over 300 ticks: x {:.2e}, v {:.2e}",
        worst[0], worst[1]
    );
    assert!(reached, "the test's swing must reach the goal");
    assert!(worst[0] < 2e-6 && worst[1] < 2e-7, "{worst:?}");
}

/// A whole in-process run on the test environment through the config loader: the spaces are
/// resolved into the config, the task's defaults come from them, the env's return is recorded
/// beside the task's, and the success rule is judged.
#[test]
fn a_gymnasium_task_learns_through_the_config_loader() {
    let python = python_or_skip!();
    let dir = std::env::temp_dir().join(format!("pvi-gym-task-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("line.toml");
    let text = std::fs::read_to_string(repo().join("config/gym-pendulum.toml"))
        .unwrap()
        .replace("state_dims = [0, 1, 2]", "state_dims = [0]")
        .replace("goal = [1.0, 0.0, 0.0]", "goal = [0.0]")
        .replace("weights = [1.0, 1.0, 0.0]", "weights = [1.0]")
        .replace("spread_low = [-1.0, -1.0, -8.0]", "spread_low = [-1.5]")
        .replace("spread_high = [1.0, 1.0, 8.0]", "spread_high = [1.5]")
        .replace("start_state = [-1.0, 0.0, 0.0]", "start_state = [0.8]")
        .replace("lengthscales = [0.25, 0.25, 1.0]", "lengthscales = [0.3]")
        .replace("above = 0.95", "below = 0.1");
    std::fs::write(&file, text).unwrap();
    let set = |k: &str, v: &str| format!("{k}={v}");
    let overrides = [
        set("plant.gymnasium.env", "\"pvi_test_envs:PviLine-v0\""),
        set("plant.gymnasium.kwargs", "{}"),
        set("plant.gymnasium.initial_state", "[0.8]"),
        set(
            "plant.gymnasium.python",
            &format!("\"{}\"", python.display()),
        ),
        set(
            "plant.gymnasium.python_path",
            &format!("[\"{}\"]", fixtures().display()),
        ),
        set("task.decisions", "15"),
        set("task.decision_every", "1"),
        set("task.success.held_last_s", "0.5"),
        set("episodes.count", "3"),
        set("learner.support.spread_candidates", "200"),
    ];
    let config: RunConfig = pvi::stack::check::load_run_config(&file, &overrides).unwrap();
    let spaces = config.plant.gymnasium.spaces.as_ref().unwrap();
    assert_eq!(spaces.step_seconds, Some(0.1));
    assert_eq!(config.plant.control_hz, Some(10.0));
    let task = config.task();
    assert_eq!(task.state_dims, vec![0]);
    assert_eq!(task.action_box.lo, vec![-1.0]);
    assert_eq!(task.hold_ticks, 5);
    let outcome = pvi::learn::run::learn(&config, 0, |_| {}).unwrap();
    assert_eq!(outcome.rows.len(), 3);
    for row in &outcome.rows {
        let env = row.env_return.expect("the env's return is recorded");
        assert!(env < 0.0 && env.is_finite());
    }
    // From x = 0.8 at 0.1 m per decision, |x| <= 0.1 over the last 5 of 15 decisions takes a
    // policy that drives to 0 and stops there: the learned ones do.
    let last = outcome.rows.last().unwrap();
    assert!(last.success, "{:?}", outcome.rows);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every number of the Gymnasium tables is range-checked when the config is loaded, naming
/// the key: the bridge's own keys before the bridge starts, the task's after it reported the
/// spaces.
#[test]
fn each_gymnasium_key_out_of_range_is_named() {
    let python = python_or_skip!();
    let file = repo().join("config/gym-pendulum.toml");
    let with_python = |extra: &[&str]| {
        let mut set = vec![format!("plant.gymnasium.python=\"{}\"", python.display())];
        set.extend(extra.iter().map(|s| s.to_string()));
        pvi::stack::check::load_run_config(&file, &set)
    };
    let config = with_python(&[]).unwrap();
    let task = config.task();
    assert_eq!(task.state_dims, vec![0, 1, 2]);
    assert_eq!(task.action_box.hi, vec![2.0]);
    assert_eq!(config.plant.control_hz, Some(20.0));
    // 1 s of 0.05 s env steps.
    assert_eq!(task.hold_ticks, 20);
    for (set, key) in [
        (
            "plant.gymnasium.step_timeout_s=0.0",
            "plant.gymnasium.step_timeout_s",
        ),
        (
            "plant.gymnasium.start_timeout_s=1e9",
            "plant.gymnasium.start_timeout_s",
        ),
        (
            "plant.gymnasium.initial_state=[nan, 0.0]",
            "plant.gymnasium.initial_state[0]",
        ),
        ("plant.gymnasium.env=\"\"", "plant.gymnasium.env"),
        ("task.goal=[1.0, inf, 0.0]", "task.goal[1]"),
        ("task.goal=[1.0, 0.0]", "task.goal"),
        ("task.weights=[1.0, -1.0, 0.0]", "task.weights[1]"),
        ("task.spread_low=[-1.0, 2.0, -8.0]", "task.spread_low"),
        ("task.state_dims=[0, 3]", "task.state_dims"),
        ("task.success.above=nan", "task.success.above"),
        ("task.success.below=0.0", "task.success"),
        ("task.success.held_last_s=-1.0", "task.success.held_last_s"),
        ("task.success.observation=3", "task.success.observation"),
    ] {
        let err = with_python(&[set]).unwrap_err().to_string();
        assert!(err.contains(key), "--set {set}: {err}");
    }
    // A Gymnasium key on another task, and the table without its backend, are refused.
    let robot = repo().join("config/robotino.toml");
    let err = pvi::stack::check::load_run_config(&robot, &["task.goal=[1.0]".into()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("task.goal") && err.contains("gymnasium"),
        "{err}"
    );
    let car = repo().join("config/mountain-car.toml");
    let err = pvi::stack::check::load_run_config(&car, &["plant.gymnasium.seed=3".into()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("plant.gymnasium") && err.contains("backend"),
        "{err}"
    );
}

/// The three-process stack on a Gymnasium plant, its bridge killed in episode 2: the plant
/// names the dead process, cuts the episode, starts a new bridge and runs the last episode; the
/// run finishes, and its summary carries the env's returns.
#[test]
fn the_stack_survives_a_killed_bridge() {
    use std::io::{BufRead, BufReader};
    let python = python_or_skip!();
    let dir = std::env::temp_dir().join(format!("pvi-gym-stack-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    // A kwargs value no other process has: it finds this run's bridge on the command line.
    let marker = format!("{}.5", std::process::id());
    let mut child = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["run", "--config"])
        .arg(repo().join("config/gym-mountain-car.toml"))
        .arg("--run-dir")
        .arg(&dir)
        .args([
            "--set",
            &format!("plant.gymnasium.python=\"{}\"", python.display()),
        ])
        .args([
            "--set",
            &format!("plant.gymnasium.kwargs={{goal_velocity = -{marker}}}"),
        ])
        .args(["--set", "episodes.count=3", "--set", "record.enabled=false"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The children's lines (prefixed `[plant]` …) come on stdout, pvi run's own on stderr.
    let stderr = child.stderr.take().unwrap();
    let errors = std::thread::spawn(move || {
        BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<_>>()
    });
    let stdout = child.stdout.take().unwrap();
    let mut seen = Vec::new();
    let mut killed = None;
    for line in BufReader::new(stdout).lines().map_while(Result::ok) {
        if killed.is_none() && line.contains("policy: installed model version 1") {
            let out = Command::new("pgrep")
                .args(["-f", &format!("goal_velocity\":-{marker}")])
                .output()
                .unwrap();
            let pid = String::from_utf8_lossy(&out.stdout).trim().to_string();
            assert!(
                !pid.is_empty() && !pid.contains('\n'),
                "bridge pid: {pid:?}"
            );
            Command::new("kill").args(["-9", &pid]).status().unwrap();
            killed = Some(pid);
        }
        seen.push(line);
    }
    let status = child.wait().unwrap();
    seen.extend(errors.join().unwrap());
    let log = seen.join("\n");
    assert!(status.success(), "{log}");
    let pid = killed.expect("the run learned a model");
    assert!(
        log.contains(&format!("the gymnasium bridge (pid {pid}")) && log.contains("died"),
        "{log}"
    );
    assert!(log.contains("a new bridge serves the environment"), "{log}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let episodes = summary["episodes"].as_array().expect("episodes").clone();
    assert_eq!(episodes.len(), 3, "{summary}");
    assert!(episodes.iter().any(|e| e["cut"] == true), "{summary}");
    let last = episodes.last().unwrap();
    assert!(
        last["env_return"].is_number() && last["cut"] == false,
        "{summary}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
