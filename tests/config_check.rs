//! The one validation pass over a run config (`pvi::stack::check`): every numeric key of every
//! section is refused out of range, from the file and from `--set`, with an error that names
//! the file and line or the override, the key and the range; `pvi run` refuses before any
//! child starts, and each stack binary at its start. Cross-checks between sections too.

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "common/scratch.rs"]
mod scratch;

fn config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino.toml")
}

fn scratch(name: &str) -> PathBuf {
    scratch::scratch_dir("config", name)
}

/// A numeric place in the config: a dotted key, and the index when it is an array element.
#[derive(Debug, Clone)]
struct NumericKey {
    path: Vec<String>,
    index: Option<usize>,
    integer: bool,
}

impl NumericKey {
    fn dotted(&self) -> String {
        self.path.join(".")
    }
}

fn walk(value: &toml::Value, path: &mut Vec<String>, out: &mut Vec<NumericKey>) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                path.push(k.clone());
                walk(v, path, out);
                path.pop();
            }
        }
        toml::Value::Integer(_) | toml::Value::Float(_) => out.push(NumericKey {
            path: path.clone(),
            index: None,
            integer: value.is_integer(),
        }),
        toml::Value::Array(a) => {
            if let Some(first) = a.first().filter(|v| v.is_integer() || v.is_float()) {
                out.push(NumericKey {
                    path: path.clone(),
                    index: Some(0),
                    integer: first.is_integer(),
                });
            }
        }
        _ => {}
    }
}

/// The config file as a table, and every numeric key of the loaded config (defaults included,
/// plus the optional ones the file leaves unset).
fn numeric_keys() -> (toml::Table, Vec<NumericKey>) {
    let text = std::fs::read_to_string(config()).unwrap();
    let table: toml::Table = text.parse().unwrap();
    let loaded = pvi::stack::check::load_run_config(&config(), &[]).unwrap();
    let value = toml::Value::try_from(&loaded).unwrap();
    let mut keys = Vec::new();
    walk(&value, &mut Vec::new(), &mut keys);
    for (k, integer) in [
        ("stack.control_hz", false),
        ("plant.mountain_car.start_position", false),
        ("stack.ipc.wait.spinthenblock.spin_ns", true),
    ] {
        keys.push(NumericKey {
            path: k.split('.').map(str::to_string).collect(),
            index: None,
            integer,
        });
    }
    (table, keys)
}

/// The values out of range for `key` (what each key's range is, by its meaning).
fn bad_values(key: &NumericKey) -> Vec<&'static str> {
    let k = key.dotted();
    if k.ends_with("state_inputs") || k.ends_with("planar_pose") {
        return vec!["-1", "99"];
    }
    if key.integer {
        if k.ends_with(".seed") {
            // Any u64 is a seed: only what is no u64 is out of range.
            return vec!["-1", "1e30"];
        }
        return vec!["-1", "1000000000000000"];
    }
    // A motor acceleration limit of inf disables it (documented): it is bounded below only.
    if k.ends_with("accel_limit_rpm_per_s") {
        return vec!["nan", "-inf", "-1e300", "0"];
    }
    vec!["nan", "inf", "-inf", "-1e300", "1e300"]
}

/// `key` set to `bad` in `table` (a copy), for the file or as an override value.
fn with_value(table: &toml::Table, key: &NumericKey, bad: &str) -> (toml::Table, String) {
    let bad_value: toml::Value = format!("x = {bad}").parse::<toml::Table>().unwrap()["x"].clone();
    let loaded = pvi::stack::check::load_run_config(&config(), &[]).unwrap();
    let full = toml::Value::try_from(&loaded).unwrap();
    let mut value = bad_value.clone();
    if let Some(i) = key.index {
        let mut current = &full;
        for seg in &key.path {
            current = &current[seg.as_str()];
        }
        let mut array = current.as_array().unwrap().clone();
        array[i] = bad_value;
        value = toml::Value::Array(array);
    }
    let mut t = table.clone();
    let (last, parents) = key.path.split_last().unwrap();
    // spin_ns lives in an inline table of the wait strategy, which replaces "block".
    if parents.last().map(String::as_str) == Some("spinthenblock") {
        let mut wait = toml::Table::new();
        let mut stb = toml::Table::new();
        stb.insert(last.clone(), value.clone());
        wait.insert("spinthenblock".into(), toml::Value::Table(stb));
        t["stack"]["ipc"]
            .as_table_mut()
            .unwrap()
            .insert("wait".into(), toml::Value::Table(wait));
        let set = format!("stack.ipc.wait={{ spinthenblock = {{ spin_ns = {bad} }} }}");
        return (t, set);
    }
    let mut cur = &mut t;
    for seg in parents {
        cur = cur
            .entry(seg.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .unwrap();
    }
    cur.insert(last.clone(), value.clone());
    let shown = match &value {
        toml::Value::Array(a) => {
            let items: Vec<String> = a.iter().map(|v| v.to_string()).collect();
            format!("[{}]", items.join(", "))
        }
        v => v.to_string(),
    };
    (t, format!("{}={shown}", key.dotted()))
}

/// Checks that `message` refuses `key` and says where and why.
fn assert_names(message: &str, key: &NumericKey, place: &str, case: &str) {
    let k = key.dotted();
    let k = if k.starts_with("stack.ipc.wait") {
        "stack.ipc.wait".to_string()
    } else {
        k
    };
    assert!(
        message.contains(&k),
        "{case}: the key `{k}` is not named: {message}"
    );
    assert!(
        message.contains(place),
        "{case}: `{place}` is not named: {message}"
    );
    assert!(
        ["must", "expected", "got"]
            .iter()
            .any(|w| message.contains(w)),
        "{case}: no range in: {message}"
    );
}

#[test]
fn every_numeric_key_is_refused_out_of_range_from_the_file_and_from_set() {
    let (table, keys) = numeric_keys();
    assert!(keys.len() > 60, "only {} numeric keys found", keys.len());
    let dir = scratch("keys");
    let file = dir.join("bad.toml");
    let mut checked = 0;
    let mut accepted = Vec::new();
    for key in &keys {
        for bad in bad_values(key) {
            let (t, set) = with_value(&table, key, bad);
            std::fs::write(&file, toml::to_string(&t).unwrap()).unwrap();
            let case = format!("{} = {bad} in the file", key.dotted());
            match pvi::stack::check::load_run_config(&file, &[]) {
                Ok(_) => accepted.push(case),
                Err(e) => assert_names(&e.to_string(), key, &file.display().to_string(), &case),
            }
            let case = format!("--set {set}");
            match pvi::stack::check::load_run_config(&config(), std::slice::from_ref(&set)) {
                Ok(_) => accepted.push(case),
                Err(e) => assert_names(&e.to_string(), key, &set, &case),
            }
            checked += 2;
        }
    }
    assert!(accepted.is_empty(), "accepted out of range: {accepted:#?}");
    println!(
        "{} numeric keys, {checked} out-of-range values refused",
        keys.len()
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// Runs `pvi run` with `args`; its stdout, stderr, and whether it failed.
fn pvi_run(dir: &Path, args: &[String]) -> (String, String, bool) {
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .arg("run")
        .args(args)
        .arg("--run-dir")
        .arg(dir)
        .output()
        .unwrap();
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        !out.status.success(),
    )
}

#[test]
fn pvi_run_refuses_every_out_of_range_key_before_any_child_starts() {
    let (table, keys) = numeric_keys();
    let dir = scratch("run");
    let file = dir.join("bad.toml");
    let run_dir = dir.join("run");
    for key in &keys {
        let bad = bad_values(key)[0];
        let (t, set) = with_value(&table, key, bad);
        std::fs::write(&file, toml::to_string(&t).unwrap()).unwrap();
        for (args, place) in [
            (
                vec!["--config".to_string(), file.display().to_string()],
                file.display().to_string(),
            ),
            (
                vec![
                    "--config".to_string(),
                    config().display().to_string(),
                    "--set".to_string(),
                    set.clone(),
                ],
                set.clone(),
            ),
        ] {
            let (stdout, stderr, failed) = pvi_run(&run_dir, &args);
            let case = format!("pvi run {args:?}");
            assert!(failed, "{case}: accepted");
            assert!(
                !stdout.contains("started"),
                "{case}: a child started: {stdout}"
            );
            assert!(!run_dir.join("pids.json").exists(), "{case}");
            let last = stderr.lines().last().unwrap_or_default();
            assert!(last.starts_with("pvi: "), "{case}: {stderr}");
            assert_names(last, key, &place, &case);
            assert!(!stderr.contains("panicked"), "{case}: {stderr}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn each_stack_binary_checks_the_whole_config_at_start() {
    let dir = scratch("bins");
    for bin in ["plant", "learner", "policy"] {
        let exe = PathBuf::from(env!("CARGO_BIN_EXE_pvi")).with_file_name(bin);
        for set in [
            "stack.action_deadline_ms=-1",
            "stack.peer_timeout_s=-1",
            "stack.report_every_s=nan",
            "stack.control_hz=inf",
        ] {
            let out = Command::new(&exe)
                .arg("--config")
                .arg(config())
                .arg("--run-dir")
                .arg(&dir)
                .args(["--set", set])
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success(), "{bin} {set}: accepted");
            let key = set.split('=').next().unwrap();
            assert!(
                stderr.contains(&format!("`{key}` must be in"))
                    && stderr.contains(&format!("(set by override `{set}`)")),
                "{bin} {set}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{bin} {set}: {stderr}");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn sections_are_checked_against_each_other_before_any_child_starts() {
    let dir = scratch("cross");
    let mc = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/mountain-car.toml");
    let rest = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino-rest.toml");
    for (config, set, needle) in [
        (
            mc.clone(),
            "plant.backend=robotino-rest",
            "`plant.backend` is \"robotino-rest\", which drives only the robotino task",
        ),
        (
            rest.clone(),
            "plant.robotino_rest.motor_limit_rpm=2000",
            "`plant.robotino_rest.motor_limit_rpm` must equal plant.robotino.motor_limit_rpm = 3000",
        ),
        (
            mc.clone(),
            "task.direction=left",
            "`task.direction` applies only to kind = \"robotino\", and this task is \"mountain-car\"",
        ),
        (
            config(),
            "task.goal_x=0.3",
            "`task.goal_x` applies only to kind = \"mountain-car\", and this task is \"robotino\"",
        ),
        (
            mc.clone(),
            "plant.robotino.motor_limit_rpm=2000",
            "`plant.robotino` applies only to task.kind = \"robotino\", and this task is \"mountain-car\"",
        ),
        (
            config(),
            "plant.mountain_car.start_position=-0.5",
            "`plant.mountain_car` applies only to task.kind = \"mountain-car\", and this task is \"robotino\"",
        ),
        (
            config(),
            "episodes.count=1000",
            "`episodes.count` × task.decisions = 1000 × 8 = 8000 transitions: more than the learner's limit of 4000",
        ),
        (
            config(),
            "learner.dynamics.state_inputs=[3, 4, 9]",
            "`learner.dynamics.state_inputs[2]` must be in [0, 6), got 9",
        ),
    ] {
        let args = vec![
            "--config".to_string(),
            config.display().to_string(),
            "--set".to_string(),
            set.to_string(),
        ];
        let (stdout, stderr, failed) = pvi_run(&dir.join("run"), &args);
        assert!(failed, "{set}: accepted");
        assert!(!stdout.contains("started"), "{set}: {stdout}");
        let last = stderr.lines().last().unwrap_or_default();
        assert!(last.contains(needle), "{set}: {stderr}");
        assert!(last.contains(&format!("(set by override `{set}`)")), "{set}: {last}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Exit status 2 for a bad config (every binary and command that takes one, from the file and
/// from `--set`), naming the key; 1 for a run that fails; both documented in `--help`.
#[test]
fn a_bad_config_exits_with_status_2_naming_the_key_and_a_failed_run_with_1() {
    let dir = scratch("status");
    let bin = |name: &str| PathBuf::from(env!("CARGO_BIN_EXE_pvi")).with_file_name(name);
    let file = dir.join("bad.toml");
    let mut table: toml::Table =
        toml::from_str(&std::fs::read_to_string(config()).unwrap()).expect("robotino.toml");
    table["stack"]
        .as_table_mut()
        .unwrap()
        .insert("action_deadline_ms".into(), toml::Value::Float(-1.0));
    std::fs::write(&file, toml::to_string(&table).unwrap()).unwrap();
    let runs = dir.join("runs");
    for (program, command) in [
        ("pvi", Some("learn")),
        ("pvi", Some("run")),
        ("pvi", Some("experiment")),
        ("plant", None),
        ("learner", None),
        ("policy", None),
    ] {
        for (config, set) in [
            (config(), Some("stack.action_deadline_ms=-1")),
            (file.clone(), None),
        ] {
            let mut c = Command::new(bin(program));
            c.current_dir(&dir)
                .args(command)
                .arg("--config")
                .arg(&config);
            if let Some(set) = set {
                c.args(["--set", set]);
            }
            if command != Some("experiment") {
                c.arg("--run-dir").arg(runs.join(program));
            }
            let out = c.output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            let case = format!("{program} {command:?} {set:?}");
            assert_eq!(out.status.code(), Some(2), "{case}: {stderr}");
            assert!(
                stderr.contains("`stack.action_deadline_ms` must be in"),
                "{case}: {stderr}"
            );
            assert!(!stderr.contains("panicked"), "{case}: {stderr}");
        }
    }
    // A run that fails (a robot bridge nobody answers) is status 1.
    let rest = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino-rest.toml");
    let out = Command::new(bin("pvi"))
        .current_dir(&dir)
        .args(["learn", "--config"])
        .arg(&rest)
        .args(["--set", "plant.robotino_rest.url=http://127.0.0.1:9"])
        .arg("--run-dir")
        .arg(runs.join("refused"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("127.0.0.1:9"), "{stderr}");
    for program in ["pvi", "plant", "learner", "policy", "robotino-sim"] {
        let out = Command::new(bin(program)).arg("--help").output().unwrap();
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(
            help.contains("Exit status:") && help.contains("2  usage or configuration error"),
            "{program} --help: {help}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_control_rate_has_one_key_and_the_older_ones_still_set_it() {
    let load = |file: &PathBuf, set: &[&str]| {
        let set: Vec<String> = set.iter().map(|s| s.to_string()).collect();
        pvi::stack::check::load_run_config(file, &set)
    };
    // An older key from the command line wins over the file's `plant.control_hz`, and reaches
    // every table that reads a rate, and the task's decision length.
    let c = load(&config(), &["plant.robotino.control_hz=100"]).unwrap();
    assert_eq!(c.plant.control_hz, Some(100.0));
    assert_eq!(c.plant.robotino.control_hz, 100.0);
    assert_eq!(c.plant.robotino_rest.control_hz, 100.0);
    let task = c.task();
    let base = load(&config(), &[]).unwrap().task();
    assert!((task.decision_seconds * 2.0 - base.decision_seconds).abs() < 1e-12);
    let car = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/mountain-car.toml");
    let c = load(&car, &["stack.control_hz=200"]).unwrap();
    assert_eq!(c.plant.control_hz, Some(200.0));
    // A file that gives two different rates is refused, naming both keys.
    let dir = scratch("two-rates");
    let text = std::fs::read_to_string(config()).unwrap().replace(
        "[plant.robotino]\n",
        "[plant.robotino]\ncontrol_hz = 20.0\n",
    );
    let file = dir.join("two-rates.toml");
    std::fs::write(&file, text).unwrap();
    let e = load(&file, &[]).unwrap_err().to_string();
    assert!(
        e.contains("plant.control_hz") && e.contains("plant.robotino.control_hz is 20"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).ok();
}
