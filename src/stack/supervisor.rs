//! `pvi run`: starts the policy server, the learner and the plant as child processes with a
//! service prefix of their own, forwards their output line by line with a prefix, stops them
//! all when the plant finishes (or on Ctrl-C, or when one dies), and writes `summary.json`.

use super::learner_service::LearnerReport;
use super::plant_loop::PlantReport;
use super::policy_server::PolicyReport;
use super::{write_json, StackError};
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
}

struct Supervised {
    name: &'static str,
    child: Child,
    forwarders: Vec<std::thread::JoinHandle<()>>,
}

fn spawn(name: &'static str, program: &Path, args: &[String]) -> Result<Supervised, StackError> {
    let mut child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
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
    Ok(Supervised {
        name,
        child,
        forwarders,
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
    let mut children = vec![
        spawn("policy", &sibling("policy")?, &args)?,
        spawn("learner", &sibling("learner")?, &args)?,
    ];
    children.push(spawn("plant", &sibling("plant")?, &args)?);
    let mut failure = None;
    loop {
        if stop.load(Ordering::Relaxed) {
            failure = Some("interrupted".to_string());
            break;
        }
        let mut plant_done = false;
        for c in children.iter_mut() {
            if let Ok(Some(status)) = c.child.try_wait() {
                if c.name == "plant" {
                    plant_done = true;
                    if !status.success() {
                        failure = Some(format!("plant exited with {status}"));
                    }
                } else {
                    failure = Some(format!(
                        "{} exited with {status} before the plant finished",
                        c.name
                    ));
                }
            }
        }
        if plant_done || failure.is_some() {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // The plant first (it stops the robot), then the others.
    for name in ["plant", "learner", "policy"] {
        if let Some(c) = children.iter_mut().find(|c| c.name == name) {
            stop_child(c, Duration::from_secs(10));
        }
    }
    let summary = summarise(run_dir)?;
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
        completed: plant.is_some_and(|p| p.completed),
    })
}
