//! Faults under `pvi run` with `stack.restart.policy = "on-failure"`: a child killed with
//! SIGKILL mid-episode is restarted, picks up where it was (model file, transitions logs) and
//! the run completes with every transition the plant published in the learner's data set.
//!
//! A killed blackboard writer's entry handle stays registered (iceoryx2 0.10) for as long as the
//! board lives: the query and reply boards are therefore named after the policy server's
//! incarnation, which it announces; a restarted server announces new ones, a server that lost
//! its plant renews them, and the plant follows the announcement, so a restarted process takes
//! over on its first try.

use pvi::data::log::read_log;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[path = "common/scratch.rs"]
mod scratch;

fn scratch(name: &str) -> PathBuf {
    scratch::scratch_dir("faults", name)
}

fn config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino.toml")
}

fn json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_slice(&std::fs::read(path).ok()?).ok()
}

fn kill(pid: i32, signal: i32) {
    if pid > 0 {
        // SAFETY: kill(2) has no memory-safety preconditions.
        unsafe {
            libc::kill(pid, signal);
        }
    }
}

/// A `pvi run` that is killed, with its children, when dropped.
struct Run {
    /// The test's scratch folder: the run folder and the run's output.
    outer: PathBuf,
    /// The run folder.
    dir: PathBuf,
    child: Option<Child>,
}

impl Run {
    /// `pvi run` on the robot task, 3 episodes, every child restarted on failure after 1 s
    /// (the plant too), with `extra` arguments.
    fn start(name: &str, extra: &[&str]) -> Self {
        // The run folder must be new or empty: the run's output goes beside it.
        let outer = scratch(name);
        let dir = outer.join("run");
        let out = std::fs::File::create(outer.join("stdout.txt")).unwrap();
        let err = std::fs::File::create(outer.join("stderr.txt")).unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_pvi"))
            .args(["run", "--config"])
            .arg(config())
            .args(["--seed", "0", "--run-dir"])
            .arg(&dir)
            .args(["--set", "episodes.count=3"])
            .args(["--set", "stack.restart.policy=on-failure"])
            .args(["--set", "stack.restart.plant=on-failure"])
            .args(["--set", "stack.restart.backoff_ms=1000"])
            .args(["--set", "stack.peer_timeout_s=60"])
            .args([
                "--set",
                &format!("stack.ipc.prefix=pvi-fault-{name}-{}", std::process::id()),
            ])
            .args(extra)
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap();
        Run {
            outer,
            dir,
            child: Some(child),
        }
    }

    fn output(&self) -> String {
        let out = std::fs::read_to_string(self.outer.join("stdout.txt")).unwrap_or_default();
        let err = std::fs::read_to_string(self.outer.join("stderr.txt")).unwrap_or_default();
        format!("stdout:\n{out}\nstderr:\n{err}")
    }

    fn pid(&self, name: &str) -> i32 {
        json(&self.dir.join("pids.json"))
            .and_then(|p| p[name].as_i64())
            .unwrap_or(0) as i32
    }

    /// Polls `cond` every 20 ms until it holds; panics with the run's output after `limit`.
    fn wait_until(&mut self, what: &str, limit: Duration, mut cond: impl FnMut(&Path) -> bool) {
        let until = Instant::now() + limit;
        while !cond(&self.dir) {
            if let Some(status) = self.child.as_mut().unwrap().try_wait().unwrap() {
                panic!("pvi run ended ({status}) before {what}\n{}", self.output());
            }
            assert!(
                Instant::now() < until,
                "timed out waiting for {what}\n{}",
                self.output()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Waits for `pvi run` to finish; its exit status.
    fn finish(&mut self, limit: Duration) -> std::process::ExitStatus {
        let until = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.as_mut().unwrap().try_wait().unwrap() {
                return status;
            }
            assert!(
                Instant::now() < until,
                "pvi run did not finish in {limit:?}\n{}",
                self.output()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Waits for `name` to run, in episode 2 (index 1) with 1 to 4 of its 8 transitions
    /// published, and after model version 1 is on disk; then SIGKILLs it. Its pid.
    fn kill_mid_episode_2(&mut self, name: &str) -> i32 {
        self.wait_until(
            "the plant in the middle of episode 2",
            Duration::from_secs(90),
            |dir| {
                dir.join("model.json").exists()
                    && read_log(&dir.join("plant-transitions.log")).is_ok_and(|(data, _)| {
                        let n = data.episodes().iter().filter(|e| **e == 1).count();
                        (1..=4).contains(&n)
                    })
            },
        );
        let pid = self.pid(name);
        assert!(pid > 0, "no pid for {name}\n{}", self.output());
        kill(pid, libc::SIGKILL);
        pid
    }

    fn summary(&self) -> serde_json::Value {
        json(&self.dir.join("summary.json"))
            .unwrap_or_else(|| panic!("no summary.json\n{}", self.output()))
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        for name in ["plant", "learner", "policy"] {
            kill(self.pid(name), libc::SIGKILL);
        }
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
        // Keep the folder of a failed test for a look; remove it otherwise.
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.outer);
        }
    }
}

/// The checks every faulted run must pass: the learner has what the plant sent, every query
/// is accounted for, and the summary says whether the run is complete.
fn check_accounts(run: &Run, published: std::ops::RangeInclusive<u64>) -> serde_json::Value {
    let summary = run.summary();
    let out = run.output();
    let cut = summary["cut_episodes"].as_array().unwrap();
    assert_eq!(
        summary["completed"].as_bool().unwrap(),
        cut.is_empty(),
        "{summary}\n{out}"
    );
    assert_eq!(summary["incomplete"].is_null(), cut.is_empty(), "{summary}");
    let sent = summary["transitions_published"].as_u64().unwrap();
    assert!(published.contains(&sent), "{sent} published: {summary}");
    assert_eq!(
        summary["transitions_in_learner"].as_u64().unwrap(),
        sent,
        "{summary}\n{out}"
    );
    // Every query the plant sent was answered in time or missed, over every incarnation.
    let (queries, answered, misses) = (
        summary["queries"].as_u64().unwrap(),
        summary["queries_answered"].as_u64().unwrap(),
        summary["deadline_misses"].as_u64().unwrap(),
    );
    assert_eq!(queries, answered + misses, "{summary}");
    assert_eq!(summary["roundtrip"]["count"].as_u64(), Some(answered));
    assert_eq!(summary["compute"]["count"].as_u64(), Some(answered));
    // One row per episode, each episode once.
    let rows: Vec<u64> = summary["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["episode"].as_u64().unwrap())
        .collect();
    assert_eq!(rows, vec![1, 2, 3], "{summary}");
    // The plant's log holds exactly what it published; the learner's CSV what it learned from.
    let (data, report) = read_log(&run.dir.join("plant-transitions.log")).unwrap();
    assert_eq!(data.len() as u64, sent);
    assert_eq!(report.torn_tail_bytes, 0);
    let csv = pvi::data::transitions::read_csv(&run.dir.join("transitions.csv")).unwrap();
    assert_eq!(csv.len() as u64, sent);
    assert!(!out.contains("panicked"), "{out}");
    summary
}

/// The final position error of the last episode, m.
fn last_error_m(summary: &serde_json::Value) -> f64 {
    let rows = summary["episodes"].as_array().unwrap();
    rows.last().unwrap()["final_error_m"].as_f64().unwrap()
}

#[test]
fn a_killed_policy_server_is_restarted_and_reloads_the_model() {
    let mut run = Run::start("policy", &[]);
    let old = run.kill_mid_episode_2("policy");
    run.wait_until("a new policy pid", Duration::from_secs(30), |dir| {
        json(&dir.join("pids.json"))
            .and_then(|p| p["policy"].as_i64())
            .is_some_and(|p| p > 0 && p as i32 != old)
    });
    let status = run.finish(Duration::from_secs(120));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert!(
        out.contains("pvi run: policy exited with signal 9; restart 1 (in a row 1/3) in 1000 ms"),
        "{out}"
    );
    assert!(
        out.contains("[policy] policy: installed model version 1 from")
            && out.contains("model.json"),
        "{out}"
    );
    let summary = check_accounts(&run, 24..=24);
    assert_eq!(summary["restarts"]["policy"].as_u64(), Some(1), "{summary}");
    assert_eq!(summary["restarts"]["learner"].as_u64(), Some(0));
    // The policy was down for over a decision interval of episode 2: the plant applied the
    // safe action there.
    let plant = json(&run.dir.join("plant-summary.json")).unwrap();
    assert!(
        plant["episodes"][1]["deadline_misses"].as_u64().unwrap() > 0,
        "{plant}"
    );
    assert!(summary["deadline_misses"].as_u64().unwrap() > 0);
    assert_eq!(summary["episodes"].as_array().unwrap().len(), 3);
}

#[test]
fn a_killed_learner_is_restarted_and_recovers_what_it_missed() {
    let mut run = Run::start("learner", &[]);
    run.kill_mid_episode_2("learner");
    let status = run.finish(Duration::from_secs(120));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert!(
        out.contains("pvi run: learner exited with signal 9; restart 1 (in a row 1/3) in 1000 ms"),
        "{out}"
    );
    assert!(out.contains("[learner] learner: resumed from"), "{out}");
    assert!(
        out.contains("[learner] learner: loaded model version 1"),
        "{out}"
    );
    let summary = check_accounts(&run, 24..=24);
    assert_eq!(
        summary["restarts"]["learner"].as_u64(),
        Some(1),
        "{summary}"
    );
    let learner = json(&run.dir.join("learner-summary.json")).unwrap();
    assert_eq!(learner["resumed"].as_u64(), Some(1), "{learner}");
    // Down for over 1 s of a 4 s episode: some of episode 2 came from the plant's log.
    assert!(
        learner["transitions_recovered"].as_u64().unwrap() > 0,
        "{learner}"
    );
    // The restarted learner numbered on: version 2 after episode 2.
    let model = pvi::model::LearnedModel::load_json(&run.dir.join("model.json")).unwrap();
    assert_eq!(model.version, 2);
    assert_eq!(summary["episodes"].as_array().unwrap().len(), 3);
}

#[test]
fn a_killed_plant_is_restarted_and_runs_the_remaining_episodes() {
    let mut run = Run::start("plant", &[]);
    run.kill_mid_episode_2("plant");
    let status = run.finish(Duration::from_secs(120));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert!(
        out.contains("pvi run: plant exited with signal 9; restart 1 (in a row 1/3) in 1000 ms"),
        "{out}"
    );
    assert!(
        out.contains("[plant] plant: resuming at episode 3"),
        "{out}"
    );
    // Episode 2 was cut after 1 to 4 transitions (one more may have been logged as it died).
    let summary = check_accounts(&run, 17..=21);
    assert_eq!(summary["restarts"]["plant"].as_u64(), Some(1), "{summary}");
    let (_, report) = read_log(&run.dir.join("plant-transitions.log")).unwrap();
    let ended: Vec<u32> = report.episode_ends.iter().map(|(e, _)| *e).collect();
    assert_eq!(ended, vec![0, 1, 2]);
    // Episodes 1 and 3 ran to the end; 2 was cut short, and the summary says so.
    assert_eq!(summary["cut_episodes"], serde_json::json!([2]), "{summary}");
    assert_eq!(summary["episodes"][1]["cut"].as_bool(), Some(true));
    assert_eq!(summary["completed"].as_bool(), Some(false));
    assert!(
        summary["incomplete"]
            .as_str()
            .unwrap()
            .contains("episode(s) [2]"),
        "{summary}"
    );
    let model = pvi::model::LearnedModel::load_json(&run.dir.join("model.json")).unwrap();
    assert_eq!(model.version, 2, "a model was learned from the cut episode");
    // The policy server and the learner noticed (dead-node detection) and kept their state:
    // the policy server kept model 1 for the restarted plant, the learner its transitions.
    assert!(out.contains("[policy] policy: lost the plant"), "{out}");
    assert!(out.contains("[learner] learner: lost the plant"), "{out}");
    let policy = json(&run.dir.join("policy-summary.json")).unwrap();
    assert_eq!(policy["plant_losses"].as_u64(), Some(1), "{policy}");
    assert_eq!(policy["models_installed"].as_u64(), Some(2), "{policy}");
    let learner = json(&run.dir.join("learner-summary.json")).unwrap();
    assert_eq!(learner["plant_losses"].as_u64(), Some(1), "{learner}");
    assert_eq!(learner["resumed"].as_u64(), Some(0), "{learner}");
    assert_eq!(summary["restarts"]["policy"].as_u64(), Some(0));
    assert_eq!(summary["restarts"]["learner"].as_u64(), Some(0));
}

/// Whether process `pid` has ended (gone, or a zombie nobody reaped yet).
fn ended(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => true,
        // The state follows the parenthesised command name.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| rest.trim_start().starts_with('Z')),
    }
}

#[test]
fn a_killed_supervisor_takes_its_children_down_cleanly() {
    let mut run = Run::start("supervisor", &[]);
    run.wait_until("episode 2 under way", Duration::from_secs(90), |dir| {
        dir.join("model.json").exists()
            && read_log(&dir.join("plant-transitions.log"))
                .is_ok_and(|(data, _)| data.episodes().iter().filter(|e| **e == 1).count() >= 1)
    });
    let pids: Vec<i32> = ["plant", "learner", "policy"]
        .iter()
        .map(|n| run.pid(n))
        .collect();
    assert!(pids.iter().all(|p| *p > 0), "{pids:?}");
    let mut supervisor = run.child.take().unwrap();
    supervisor.kill().unwrap();
    supervisor.wait().unwrap();
    // The children get SIGTERM from the kernel (parent-death signal) and stop.
    let until = Instant::now() + Duration::from_secs(20);
    for pid in &pids {
        wait_ended(*pid, until);
    }
    // They stopped cleanly, with their output gone: each wrote its closing summary (the policy
    // server's is written only then), the plant's log ends on a whole record, and the plant
    // reports the run as not completed.
    for name in ["plant", "learner", "policy"] {
        assert!(
            json(&run.dir.join(format!("{name}-summary.json"))).is_some(),
            "no {name}-summary.json"
        );
    }
    assert!(run.dir.join("policy-compute.hgrm").exists());
    let plant = json(&run.dir.join("plant-summary.json")).unwrap();
    assert_eq!(plant["completed"].as_bool(), Some(false), "{plant}");
    let (_, report) = read_log(&run.dir.join("plant-transitions.log")).unwrap();
    assert_eq!(report.torn_tail_bytes, 0);
}

/// Starts `policy` (the real binary) on its own service prefix and run folder with its standard
/// output on a pipe, reads that until the server is serving, then closes the pipe: from then on
/// every write to standard output fails. `orphan`: started through a shell that exits when its
/// standard input is closed, which leaves the server without its parent (as when `pvi run` is
/// killed). The server's pid and the child to reap.
fn policy_with_closed_output(dir: &Path, orphan: bool) -> (i32, Child) {
    use std::io::{BufRead, BufReader};
    let policy = PathBuf::from(env!("CARGO_BIN_EXE_pvi")).with_file_name("policy");
    let prefix = format!(
        "pvi-fault-output-{}-{}",
        std::process::id(),
        if orphan { "orphan" } else { "hangup" }
    );
    let args = [
        "--config".to_string(),
        config().display().to_string(),
        "--run-dir".to_string(),
        dir.display().to_string(),
        "--set".to_string(),
        format!("stack.ipc.prefix={prefix}"),
    ];
    let mut command = if orphan {
        // `$0` is the program, `$@` its arguments; the shell prints the server's pid and exits
        // when its standard input closes.
        let mut c = Command::new("sh");
        c.args(["-c", "\"$0\" \"$@\" </dev/null & echo \"pid $!\"; read _"])
            .arg(&policy)
            .args(&args);
        c
    } else {
        let mut c = Command::new(&policy);
        c.args(&args);
        c
    };
    let mut child = command
        .stdin(if orphan {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut pid = if orphan { 0 } else { child.id() as i32 };
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(p) = line.strip_prefix("pid ") {
            pid = p.trim().parse().unwrap();
        }
        if line.contains("policy: serving on") {
            break;
        }
    }
    drop(lines);
    assert!(pid > 0);
    (pid, child)
}

/// Waits until `until` for `pid` to end.
fn wait_ended(pid: i32, until: Instant) {
    while !ended(pid) {
        assert!(Instant::now() < until, "process {pid} still running");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn a_process_whose_parent_died_stops_cleanly_without_its_output() {
    let dir = scratch("orphan-output");
    let (pid, mut shell) = policy_with_closed_output(&dir, true);
    drop(shell.stdin.take());
    shell.wait().unwrap();
    // The parent-death signal `pvi run` arranges for its children.
    kill(pid, libc::SIGTERM);
    wait_ended(pid, Instant::now() + Duration::from_secs(10));
    // It got to the end of its shutdown: the summary is written last.
    assert!(dir.join("policy-compute.hgrm").exists());
    assert!(json(&dir.join("policy-summary.json")).is_some());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_process_whose_terminal_hung_up_stops_cleanly_without_its_output() {
    let dir = scratch("hangup-output");
    let (pid, mut child) = policy_with_closed_output(&dir, false);
    kill(pid, libc::SIGHUP);
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");
    assert!(json(&dir.join("policy-summary.json")).is_some());
    std::fs::remove_dir_all(&dir).ok();
}

/// Episodes the plant has finished (rows of `plant-summary.json`).
fn episodes_done(dir: &Path) -> usize {
    json(&dir.join("plant-summary.json"))
        .and_then(|p| p["episodes"].as_array().map(|e| e.len()))
        .unwrap_or(0)
}

/// Transitions of episode `index` (from 0) in the plant's log.
fn logged_in_episode(dir: &Path, index: u32) -> usize {
    read_log(&dir.join("plant-transitions.log")).map_or(0, |(data, _)| {
        data.episodes().iter().filter(|e| **e == index).count()
    })
}

#[test]
fn two_policy_kills_mid_episode_and_between_episodes_cost_two_restarts() {
    let mut run = Run::start("policy2", &["--set", "stack.restart.max_restarts=3"]);
    let first = run.kill_mid_episode_2("policy");
    // The second kill between episodes 2 and 3: the plant waits for the next model (the
    // learner fits), then for the policy server to answer with it.
    run.wait_until(
        "episode 2 done, episode 3 not begun, a new policy server",
        Duration::from_secs(60),
        |dir| {
            episodes_done(dir) == 2
                && logged_in_episode(dir, 2) == 0
                && json(&dir.join("pids.json"))
                    .and_then(|p| p["policy"].as_i64())
                    .is_some_and(|p| p > 0 && p as i32 != first)
        },
    );
    kill(run.pid("policy"), libc::SIGKILL);
    let status = run.finish(Duration::from_secs(120));
    let out = run.output();
    assert!(status.success(), "{out}");
    // One kill, one restart: no restarted server failed to take over its services.
    assert_eq!(
        out.matches("pvi run: policy exited with").count(),
        2,
        "{out}"
    );
    assert!(out.contains("restart 2 (in a row 2/3)"), "{out}");
    assert!(!out.contains("HandleAlreadyExists"), "{out}");
    assert!(
        out.contains("[plant] plant: following the policy server to its new incarnation"),
        "{out}"
    );
    let summary = check_accounts(&run, 24..=24);
    assert_eq!(summary["restarts"]["policy"].as_u64(), Some(2), "{summary}");
    assert_eq!(summary["restarts"]["learner"].as_u64(), Some(0));
    assert_eq!(summary["restarts"]["plant"].as_u64(), Some(0));
    assert!(summary["completed"].as_bool().unwrap());
    // The run still learned: the last episode ends within 2 cm.
    assert!(last_error_m(&summary) <= 0.02, "{summary}");
}

#[test]
fn a_frozen_policy_server_and_a_frozen_learner_carry_on_when_resumed() {
    let mut run = Run::start("frozen", &[]);
    // The policy server stopped (SIGSTOP) for 1.5 s in the middle of episode 2: the plant
    // applies the safe action meanwhile; resumed (SIGCONT), the server answers again.
    run.wait_until("the plant in episode 2", Duration::from_secs(90), |dir| {
        dir.join("model.json").exists() && (1..=3).contains(&logged_in_episode(dir, 1))
    });
    let policy = run.pid("policy");
    kill(policy, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1500));
    kill(policy, libc::SIGCONT);
    // The learner stopped for 2 s while it fits after episode 2; the plant waits for the model.
    run.wait_until("episode 2 done", Duration::from_secs(60), |dir| {
        episodes_done(dir) >= 2
    });
    let learner = run.pid("learner");
    kill(learner, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(2000));
    kill(learner, libc::SIGCONT);
    let status = run.finish(Duration::from_secs(120));
    let out = run.output();
    assert!(status.success(), "{out}");
    assert!(!out.contains("exited with"), "no child ended: {out}");
    let summary = check_accounts(&run, 24..=24);
    assert_eq!(
        summary["restarts"],
        serde_json::json!({"plant": 0, "learner": 0, "policy": 0}),
        "{summary}"
    );
    // The same processes ran the whole run.
    assert_eq!(run.pid("policy"), policy);
    assert_eq!(run.pid("learner"), learner);
    let plant = json(&run.dir.join("plant-summary.json")).unwrap();
    assert!(
        plant["episodes"][1]["deadline_misses"].as_u64().unwrap() > 0,
        "{plant}"
    );
    assert!(last_error_m(&summary) <= 0.02, "{summary}");
}

/// The names of the iceoryx2 services whose name starts with `prefix`.
fn services_under(prefix: &str) -> Vec<String> {
    use iceoryx2::prelude::CallbackProgression;
    use iceoryx2::service::Service as _;
    let mut names = Vec::new();
    iceoryx2::service::ipc::Service::list(iceoryx2::config::Config::global_config(), |s| {
        let name = s.static_details.name().as_str().to_string();
        if name.starts_with(prefix) {
            names.push(name);
        }
        CallbackProgression::Continue
    })
    .unwrap();
    names
}

#[test]
fn random_kills_of_random_children_for_a_whole_run_lose_nothing() {
    use rand::{Rng, SeedableRng};
    let prefix = format!("pvi-fault-chaos-{}", std::process::id());
    let mut run = Run::start(
        "chaos",
        &[
            "--set",
            "stack.restart.max_restarts=20",
            "--set",
            "stack.restart.backoff_ms=100",
            "--set",
            "stack.restart.max_backoff_ms=400",
        ],
    );
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(12);
    let mut kills = std::collections::BTreeMap::<&str, u64>::new();
    let mut pids = std::collections::BTreeSet::new();
    let until = Instant::now() + Duration::from_secs(150);
    let status = loop {
        // A kill every 1.5 to 3.5 s, of a child picked at random (a child waiting for its
        // restart is skipped).
        let pause = Duration::from_millis(rng.random_range(1500..3500));
        let next = Instant::now() + pause;
        let mut finished = None;
        while Instant::now() < next {
            if let Some(status) = run.child.as_mut().unwrap().try_wait().unwrap() {
                finished = Some(status);
                break;
            }
            for name in ["plant", "learner", "policy"] {
                pids.insert(run.pid(name));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some(status) = finished {
            break status;
        }
        assert!(
            Instant::now() < until,
            "the run did not end\n{}",
            run.output()
        );
        // Only while the episodes run: once the plant is done, `pvi run` stops its children.
        if episodes_done(&run.dir) >= 3 {
            continue;
        }
        let name = ["plant", "learner", "policy"][rng.random_range(0..3)];
        let pid = run.pid(name);
        if pid > 0 && !ended(pid) {
            kill(pid, libc::SIGKILL);
            *kills.entry(name).or_default() += 1;
        }
    };
    let out = run.output();
    assert!(status.success(), "kills {kills:?}\n{out}");
    let summary = check_accounts(&run, 17..=24);
    for name in ["plant", "learner", "policy"] {
        assert_eq!(
            summary["restarts"][name].as_u64(),
            Some(kills.get(name).copied().unwrap_or(0)),
            "{name}: kills {kills:?}, {summary}\n{out}"
        );
    }
    assert!(kills.values().sum::<u64>() >= 3, "kills {kills:?}");
    // No process of the run is left, and no iceoryx2 service of its prefix.
    pids.remove(&0);
    for pid in &pids {
        assert!(ended(*pid), "process {pid} still running");
    }
    let left = services_under(&prefix);
    assert!(left.is_empty(), "services left: {left:?}");
    println!("chaos: kills {kills:?}; summary {summary}");
}

/// A tmpfs of `size` mounted at `dir` (this test runs as root), unmounted when dropped.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Self {
        std::fs::create_dir_all(dir).unwrap();
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .status()
            .expect("mount(8)");
        assert!(
            status.success(),
            "cannot mount a tmpfs at {} (root needed)",
            dir.display()
        );
        Tmpfs {
            dir: dir.to_path_buf(),
        }
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
    }
}

#[test]
fn a_full_disk_ends_the_run_with_the_first_failure_and_an_incomplete_summary() {
    let outer = scratch("disk-full");
    let dir = outer.join("run");
    let _disk = Tmpfs::mount(&dir, "200k");
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["run", "--config"])
        .arg(config())
        .args(["--seed", "0", "--run-dir"])
        .arg(&dir)
        .args(["--set", "episodes.count=3"])
        .args(["--set", "stack.restart.backoff_ms=100"])
        .args([
            "--set",
            &format!("stack.ipc.prefix=pvi-fault-disk-{}", std::process::id()),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    // The final line is the first failure: which process, which file, why.
    let last = stderr.lines().last().unwrap();
    println!("final line: {last}");
    assert!(last.starts_with("pvi: "), "{stderr}");
    assert!(
        ["plant", "learner", "policy"]
            .iter()
            .any(|p| last.contains(&format!("{p} exited with status 1 ({p}: {}", dir.display()))),
        "{last}"
    );
    assert!(last.contains("No space left on device"), "{last}");
    assert!(last.contains("summary (completed: false)"), "{last}");
    // The summary is there, says the run is incomplete, and why.
    let summary = json(&dir.join("summary.json")).expect("summary.json");
    assert_eq!(summary["completed"].as_bool(), Some(false), "{summary}");
    let why = summary["incomplete"].as_str().unwrap();
    assert!(why.contains("No space left on device"), "{summary}");
    // No temporary file is left behind.
    let left: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-") || n.ends_with(".reserve"))
        .collect();
    assert!(left.is_empty(), "left: {left:?}\n{stderr}");
}
