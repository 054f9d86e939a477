//! `pvi run`: starts the policy server, the learner and the plant as child processes with a
//! service prefix of their own, forwards their output line by line with a prefix, stops them
//! all when the plant finishes (or on Ctrl-C, or when one dies), and writes `summary.json`.

use super::learner_service::LearnerReport;
use super::plant_loop::PlantReport;
use super::policy_server::PolicyReport;
use super::{write_json, RestartPolicy, StackError};
use crate::latency::LatencySummary;
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// One episode of a stack run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SummaryEpisode {
    /// Episode number from 1.
    pub episode: usize,
    /// Transitions published by the plant so far.
    pub transitions: usize,
    /// Robot: true final position error, m.
    pub final_error_m: Option<f64>,
    /// Episode return.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Whether the episode met the task's criterion.
    pub success: bool,
    /// Learner seconds spent on the model that drove this episode (0 for random episodes).
    pub learner_seconds: f64,
}

/// The run's `summary.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunSummary {
    /// Per episode.
    pub episodes: Vec<SummaryEpisode>,
    /// Action queries the plant sent.
    pub queries: u64,
    /// Queries answered by the policy server.
    pub queries_answered: u64,
    /// Queries whose action missed the deadline.
    pub deadline_misses: u64,
    /// Round trip p50, ns.
    pub roundtrip_p50_ns: u64,
    /// Round trip p99, ns.
    pub roundtrip_p99_ns: u64,
    /// Policy compute p50, ns.
    pub compute_p50_ns: u64,
    /// Policy compute p99, ns.
    pub compute_p99_ns: u64,
    /// Full round-trip percentiles.
    pub roundtrip: LatencySummary,
    /// Full compute percentiles.
    pub compute: LatencySummary,
    /// Whether every episode ran.
    pub completed: bool,
    /// Restarts of each child by the supervisor.
    #[serde(default)]
    pub restarts: Restarts,
    /// Transitions the plant published (all in `plant-transitions.log`).
    #[serde(default)]
    pub transitions_published: usize,
    /// Transitions in the learner's data set at the end.
    #[serde(default)]
    pub transitions_in_learner: usize,
}

/// Restarts per child.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Restarts {
    /// The plant's.
    pub plant: u32,
    /// The learner's.
    pub learner: u32,
    /// The policy server's.
    pub policy: u32,
}

impl Restarts {
    fn of(&mut self, name: &str) -> &mut u32 {
        match name {
            "plant" => &mut self.plant,
            "learner" => &mut self.learner,
            _ => &mut self.policy,
        }
    }
}

/// How a child ended, for the log: "status 1", "signal 9".
fn describe(status: std::process::ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("status {code}"),
        (None, Some(signal)) => format!("signal {signal}"),
        _ => status.to_string(),
    }
}

struct Supervised {
    name: &'static str,
    child: Child,
    forwarders: Vec<std::thread::JoinHandle<()>>,
    /// Set while the child is dead and waiting for its restart.
    restart_at: Option<Instant>,
}

fn spawn(name: &'static str, program: &Path, args: &[String]) -> Result<Supervised, StackError> {
    let mut command = Command::new(program);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    super::process::stop_with_parent(&mut command);
    let mut child = command
        .spawn()
        .map_err(|e| StackError::Peer(format!("cannot start {}: {e}", program.display())))?;
    let mut forwarders = Vec::new();
    if let Some(out) = child.stdout.take() {
        forwarders.push(std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                println!("[{name}] {line}");
            }
        }));
    }
    if let Some(err) = child.stderr.take() {
        forwarders.push(std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{name}] {line}");
            }
        }));
    }
    println!("pvi run: started {name} pid {}", child.id());
    Ok(Supervised {
        name,
        child,
        forwarders,
        restart_at: None,
    })
}

/// Sends SIGTERM, waits up to `grace`, then kills.
fn stop_child(s: &mut Supervised, grace: Duration) {
    if let Ok(None) = s.child.try_wait() {
        if let Ok(pid) = i32::try_from(s.child.id()) {
            // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions.
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
        let until = Instant::now() + grace;
        while Instant::now() < until {
            if let Ok(Some(_)) = s.child.try_wait() {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Ok(None) = s.child.try_wait() {
            eprintln!(
                "pvi run: {} did not stop within {grace:?}; killing it",
                s.name
            );
            let _ = s.child.kill();
        }
    }
    let _ = s.child.wait();
    for f in s.forwarders.drain(..) {
        let _ = f.join();
    }
}

/// Writes `pids.json` (`{"policy": pid, "learner": pid, "plant": pid}`; 0 while a child is
/// waiting for its restart) into the run folder.
fn write_pids(run_dir: &Path, children: &[Supervised]) -> Result<(), StackError> {
    let pids: std::collections::BTreeMap<&str, u32> = children
        .iter()
        .map(|c| {
            (
                c.name,
                if c.restart_at.is_some() {
                    0
                } else {
                    c.child.id()
                },
            )
        })
        .collect();
    write_json(&run_dir.join("pids.json"), &pids)
}

/// Waits until the learner's summary counts every transition the plant published (or `limit`).
fn wait_for_learner(run_dir: &Path, limit: Duration) {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        let plant: Option<PlantReport> = read_json(&run_dir.join("plant-summary.json"))
            .ok()
            .flatten();
        let learner: Option<LearnerReport> = read_json(&run_dir.join("learner-summary.json"))
            .ok()
            .flatten();
        if let (Some(p), Some(l)) = (plant, learner) {
            if l.transitions_in_data_set >= p.transitions_published {
                return;
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The folder of this executable, where the `plant`, `learner` and `policy` binaries live.
fn sibling(name: &str) -> Result<PathBuf, StackError> {
    let exe =
        std::env::current_exe().map_err(|e| StackError::Peer(format!("cannot locate pvi: {e}")))?;
    let path = exe.with_file_name(name);
    if path.exists() {
        Ok(path)
    } else {
        Err(StackError::Peer(format!(
            "{} not found next to {}: build all binaries (cargo build --release)",
            path.display(),
            exe.display()
        )))
    }
}

/// Runs the stack for the config at `config_path` and returns the summary (also written to
/// `run_dir/summary.json`).
pub fn run_stack(
    config_path: &Path,
    seed: u64,
    overrides: &[String],
    run_dir: &Path,
    stop: &AtomicBool,
) -> Result<RunSummary, StackError> {
    std::fs::create_dir_all(run_dir).map_err(|e| StackError::file(run_dir, e))?;
    // A fresh run: the files a restarted process resumes from belong to an earlier run.
    for name in [
        super::learner_service::PLANT_LOG,
        super::learner_service::LEARNER_LOG,
        "model.json",
        "plant-summary.json",
        "learner-summary.json",
        "policy-summary.json",
        "summary.json",
    ] {
        let path = run_dir.join(name);
        match std::fs::remove_file(&path) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(StackError::file(&path, e)),
        }
    }
    let mut args = vec![
        "--config".to_string(),
        config_path.display().to_string(),
        "--seed".to_string(),
        seed.to_string(),
        "--run-dir".to_string(),
        run_dir.display().to_string(),
    ];
    if !overrides.iter().any(|o| o.starts_with("stack.ipc.prefix=")) {
        args.push("--set".into());
        args.push(format!("stack.ipc.prefix=pvi-run-{}", std::process::id()));
    }
    for o in overrides {
        args.push("--set".into());
        args.push(o.clone());
    }
    let config: crate::learn::RunConfig =
        crate::config::load(config_path, overrides).map_err(|e| StackError::Peer(e.to_string()))?;
    let restart = config.stack.restart.clone();
    let programs = [
        ("policy", sibling("policy")?),
        ("learner", sibling("learner")?),
        ("plant", sibling("plant")?),
    ];
    let mut children = Vec::new();
    for (name, program) in &programs {
        children.push(spawn(name, program, &args)?);
    }
    write_pids(run_dir, &children)?;
    let mut restarts = Restarts::default();
    let mut failure = None;
    loop {
        if stop.load(Ordering::Relaxed) {
            failure = Some("interrupted".to_string());
            break;
        }
        let mut plant_done = false;
        let mut respawned = false;
        for c in children.iter_mut() {
            if let Some(at) = c.restart_at {
                if Instant::now() >= at {
                    let program = &programs
                        .iter()
                        .find(|(n, _)| *n == c.name)
                        .unwrap_or(&programs[0])
                        .1;
                    *c = spawn(c.name, program, &args)?;
                    respawned = true;
                }
                continue;
            }
            let Ok(Some(status)) = c.child.try_wait() else {
                continue;
            };
            if c.name == "plant" && status.success() {
                plant_done = true;
                continue;
            }
            let count = restarts.of(c.name);
            if restart.policy == RestartPolicy::OnFailure && *count < restart.max_restarts {
                *count += 1;
                let wait = restart.backoff(*count);
                println!(
                    "pvi run: {} exited with {}; restart {}/{} in {} ms",
                    c.name,
                    describe(status),
                    count,
                    restart.max_restarts,
                    wait.as_millis()
                );
                for f in c.forwarders.drain(..) {
                    let _ = f.join();
                }
                c.restart_at = Some(Instant::now() + wait);
            } else if c.name == "plant" {
                failure = Some(format!("plant exited with {}", describe(status)));
            } else {
                failure = Some(format!(
                    "{} exited with {} before the plant finished",
                    c.name,
                    describe(status)
                ));
            }
        }
        if respawned {
            write_pids(run_dir, &children)?;
        }
        if plant_done || failure.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    if failure.is_none() {
        // Let the learner take in the last episode before it is stopped.
        wait_for_learner(run_dir, Duration::from_secs(10));
    }
    // The plant first (it stops the robot), then the others.
    for name in ["plant", "learner", "policy"] {
        if let Some(c) = children.iter_mut().find(|c| c.name == name) {
            stop_child(c, Duration::from_secs(10));
        }
    }
    let mut summary = summarise(run_dir)?;
    summary.restarts = restarts;
    write_json(&run_dir.join("summary.json"), &summary)?;
    match failure {
        Some(reason) => Err(StackError::Peer(format!(
            "{reason}; partial summary in {}",
            run_dir.join("summary.json").display()
        ))),
        None => Ok(summary),
    }
}

pub(crate) fn read_json<T: for<'de> Deserialize<'de>>(
    path: &Path,
) -> Result<Option<T>, StackError> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|e| StackError::file(path, e)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(StackError::file(path, e)),
    }
}

/// Builds the run summary from the three processes' reports in `run_dir`.
pub fn summarise(run_dir: &Path) -> Result<RunSummary, StackError> {
    let plant: Option<PlantReport> = read_json(&run_dir.join("plant-summary.json"))?;
    let policy: Option<PolicyReport> = read_json(&run_dir.join("policy-summary.json"))?;
    let learner: Option<LearnerReport> = read_json(&run_dir.join("learner-summary.json"))?;
    let learner_in = learner.as_ref().map_or(0, |l| l.transitions_in_data_set);
    let steps = learner.map(|l| l.steps).unwrap_or_default();
    let episodes = plant
        .as_ref()
        .map(|p| {
            p.episodes
                .iter()
                .map(|e| SummaryEpisode {
                    episode: e.episode,
                    transitions: e.transitions,
                    final_error_m: e.final_error_m,
                    episode_return: e.episode_return,
                    success: e.success,
                    learner_seconds: steps
                        .iter()
                        .find(|s| s.after_episode + 1 == e.episode)
                        .map_or(0.0, |s| s.seconds),
                })
                .collect()
        })
        .unwrap_or_default();
    let roundtrip = plant.as_ref().map(|p| p.roundtrip).unwrap_or_default();
    let compute = policy.as_ref().map(|p| p.compute).unwrap_or_default();
    Ok(RunSummary {
        episodes,
        queries: plant.as_ref().map_or(0, |p| p.queries),
        queries_answered: policy.as_ref().map_or(0, |p| p.queries),
        deadline_misses: plant.as_ref().map_or(0, |p| p.deadline_misses),
        roundtrip_p50_ns: roundtrip.p50_ns,
        roundtrip_p99_ns: roundtrip.p99_ns,
        compute_p50_ns: compute.p50_ns,
        compute_p99_ns: compute.p99_ns,
        roundtrip,
        compute,
        transitions_published: plant.as_ref().map_or(0, |p| p.transitions_published),
        transitions_in_learner: learner_in,
        restarts: Restarts::default(),
        completed: plant.is_some_and(|p| p.completed),
    })
}
