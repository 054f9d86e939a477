//! `pvi run`: starts the policy server, the learner and the plant as child processes with a
//! service prefix of their own (and the recorder, `pvi record`, when `[record] enabled`),
//! forwards their output line by line with a prefix, stops them all when the plant finishes (or
//! on Ctrl-C, or when one dies), and writes `summary.json`.
//!
//! The recorder is not critical: the run needs none of its output. When it dies it is not
//! restarted (the file it leaves is readable up to its last flush, and a second file would
//! split the record); the run goes on and `summary.json` says what happened
//! ([`RunSummary::recorder_failure`]).

use super::child_events::{ChildEvent, ChildEvents};
use super::learner_service::LearnerReport;
use super::plant_loop::PlantReport;
use super::{RestartPolicy, StackError};
use crate::latency::LatencySummary;
use crate::learn::EpisodeRecord;
use crate::run_dir::{RunDir, RunFile};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The run's `summary.json`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RunSummary {
    /// Per episode: the plant's records, with the learner's figures of the model that drove
    /// each.
    pub episodes: Vec<EpisodeRecord>,
    /// Action queries the plant sent (over every plant incarnation; a plant that died loses the
    /// counts of the episode it died in).
    pub queries: u64,
    /// Queries answered by the deadline, by any incarnation of the policy server.
    pub queries_answered: u64,
    /// Queries whose action missed the deadline (`queries = queries_answered + deadline_misses`).
    pub deadline_misses: u64,
    /// Round trip p50, ns.
    pub roundtrip_p50_ns: u64,
    /// Round trip p99, ns.
    pub roundtrip_p99_ns: u64,
    /// Policy compute p50, ns.
    pub compute_p50_ns: u64,
    /// Policy compute p99, ns.
    pub compute_p99_ns: u64,
    /// Full round-trip percentiles (over every incarnation of plant and policy server).
    pub roundtrip: LatencySummary,
    /// Full compute percentiles, as the replies reported them (every policy-server incarnation).
    pub compute: LatencySummary,
    /// Whether every episode ran to its end and no process failed.
    pub completed: bool,
    /// Why the run is not complete, if it is not: the first failure (which process, and its
    /// last error: the file and the reason), or the episodes that were cut short.
    #[serde(default)]
    pub incomplete: Option<String>,
    /// Episodes (from 1) cut short because the plant died in them; they are not run again.
    #[serde(default)]
    pub cut_episodes: Vec<usize>,
    /// Restarts of each child by the supervisor.
    #[serde(default)]
    pub restarts: Restarts,
    /// Transitions the plant published (all in `plant-transitions.log`).
    #[serde(default)]
    pub transitions_published: usize,
    /// Transitions in the learner's data set at the end.
    #[serde(default)]
    pub transitions_in_learner: usize,
    /// The recorder died before the run ended (how it ended); the run went on without it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorder_failure: Option<String>,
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
    /// Whether the run depends on the child (all but the recorder).
    critical: bool,
    /// A non-critical child that ended (it is not restarted).
    ended: bool,
    child: Child,
    forwarders: Vec<std::thread::JoinHandle<()>>,
    /// The last line the child wrote to standard error (its error message when it failed).
    last_error: Arc<Mutex<Option<String>>>,
    /// When this incarnation started.
    started: Instant,
    /// Restarts in a row (reset when an incarnation ran `reset_after_s`).
    in_a_row: u32,
    /// Set while the child is dead and waiting for its restart.
    restart_at: Option<Instant>,
}

impl Supervised {
    /// "learner exited with status 1 (learner: /run/model.json: No space left on device)".
    /// (The last line is its reason only when the child exited by itself, not by a signal.)
    fn failure(&self, status: std::process::ExitStatus) -> String {
        let last = status
            .code()
            .and_then(|_| self.last_error.lock().ok().and_then(|l| l.clone()));
        match last {
            Some(line) => format!("{} exited with {} ({line})", self.name, describe(status)),
            None => format!("{} exited with {}", self.name, describe(status)),
        }
    }
}

/// Starts `program` as the child `name`, its end watched by `events`.
fn spawn(
    name: &'static str,
    program: &Path,
    args: &[String],
    events: &ChildEvents,
) -> Result<Supervised, StackError> {
    let mut command = Command::new(program);
    command
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    super::process::stop_with_parent(&mut command);
    let mut child = command.spawn().map_err(|source| StackError::Spawn {
        program: program.to_path_buf(),
        source,
    })?;
    let mut forwarders = Vec::new();
    let last_error = Arc::new(Mutex::new(None));
    if let Some(out) = child.stdout.take() {
        forwarders.push(std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                println!("[{name}] {line}");
            }
        }));
    }
    if let Some(err) = child.stderr.take() {
        let last = Arc::clone(&last_error);
        forwarders.push(std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{name}] {line}");
                if !line.trim().is_empty() {
                    if let Ok(mut l) = last.lock() {
                        *l = Some(line);
                    }
                }
            }
        }));
    }
    events.watch(child.id());
    println!("pvi run: started {name} pid {}", child.id());
    Ok(Supervised {
        name,
        critical: true,
        ended: false,
        child,
        forwarders,
        last_error,
        started: Instant::now(),
        in_a_row: 0,
        restart_at: None,
    })
}

/// Sends SIGTERM, waits up to `grace` for the child to end, then kills it.
fn stop_child(s: &mut Supervised, grace: Duration, events: &ChildEvents) {
    if let Ok(None) = s.child.try_wait() {
        if let Ok(pid) = i32::try_from(s.child.id()) {
            // SAFETY: kill(2) on our own child's pid has no memory-safety preconditions (the
            // child is not reaped yet, so the pid is still its own).
            unsafe {
                libc::kill(pid, libc::SIGTERM);
            }
        }
        let until = Instant::now() + grace;
        // Any event (this child's end, another's, a signal) is a reason to look again.
        while matches!(s.child.try_wait(), Ok(None))
            && Instant::now() < until
            && events.next(Some(until)).is_some()
        {}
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
fn write_pids(run_dir: &RunDir, children: &[Supervised]) -> Result<(), StackError> {
    let pids: std::collections::BTreeMap<&str, u32> = children
        .iter()
        .map(|c| {
            (
                c.name,
                if c.restart_at.is_some() || c.ended {
                    0
                } else {
                    c.child.id()
                },
            )
        })
        .collect();
    Ok(run_dir.write_json(RunFile::Pids, &pids)?)
}

/// Waits until the learner's summary counts every transition the plant published (or `limit`,
/// or a stop signal). The summary is a file the learner rewrites: it is read every 50 ms.
fn wait_for_learner(run_dir: &RunDir, limit: Duration, events: &ChildEvents) {
    const READ_EVERY: Duration = Duration::from_millis(50);
    let until = Instant::now() + limit;
    while Instant::now() < until {
        let plant: Option<PlantReport> = run_dir.read_json(RunFile::PlantSummary).ok().flatten();
        let learner: Option<LearnerReport> =
            run_dir.read_json(RunFile::LearnerSummary).ok().flatten();
        if let (Some(p), Some(l)) = (plant, learner) {
            if l.transitions_in_data_set >= p.transitions_published {
                return;
            }
        }
        if events.next(Some(Instant::now() + READ_EVERY)) == Some(ChildEvent::Stop) {
            return;
        }
    }
}

/// The folder of this executable, where the `plant`, `learner` and `policy` binaries live.
fn sibling(name: &str) -> Result<PathBuf, StackError> {
    let exe = std::env::current_exe().map_err(|e| StackError::Binaries {
        reason: format!("cannot locate pvi: {e}"),
        source: Some(e),
    })?;
    let path = exe.with_file_name(name);
    if path.exists() {
        Ok(path)
    } else {
        Err(StackError::Binaries {
            reason: format!(
                "{} not found next to {}: build all binaries (cargo build --release)",
                path.display(),
                exe.display()
            ),
            source: None,
        })
    }
}

/// Runs the stack for the config at `config_path` and returns the summary (also written to
/// `summary.json` in `run_dir`). A fresh run is given an empty folder ([`RunDir::create`]); in
/// a resumed one the children carry on from the files that are there, as restarted ones do.
pub fn run_stack(
    config_path: &Path,
    seed: u64,
    overrides: &[String],
    run_dir: &RunDir,
    stop: &AtomicBool,
) -> Result<RunSummary, StackError> {
    let mut args = vec![
        "--config".to_string(),
        config_path.display().to_string(),
        "--seed".to_string(),
        seed.to_string(),
        "--run-dir".to_string(),
        run_dir.path().display().to_string(),
    ];
    if !overrides.iter().any(|o| o.starts_with("stack.ipc.prefix=")) {
        args.push("--set".into());
        args.push(format!("stack.ipc.prefix=pvi-run-{}", std::process::id()));
    }
    for o in overrides {
        args.push("--set".into());
        args.push(o.clone());
    }
    let config = super::check::load_run_config(config_path, overrides)?;
    let restart = config.stack.restart.clone();
    let programs = [
        ("policy", sibling("policy")?),
        ("learner", sibling("learner")?),
        ("plant", sibling("plant")?),
    ];
    let summary_path = run_dir.file(RunFile::Summary);
    // Room for the summary, kept until it is written: a run that fills the disk still ends
    // with one.
    let reserve =
        crate::durable::Reserve::new(&summary_path, summary_room(&config)).map_err(|source| {
            StackError::Reserve {
                path: run_dir.path().to_path_buf(),
                source,
            }
        })?;
    let events = ChildEvents::new().map_err(StackError::Signals)?;
    let mut children = Vec::new();
    for (name, program) in &programs {
        children.push(spawn(name, program, &args, &events)?);
    }
    if config.record.enabled {
        let record_args: Vec<String> = std::iter::once("record".to_string())
            .chain(args.iter().cloned())
            .collect();
        let mut recorder = spawn("recorder", &sibling("pvi")?, &record_args, &events)?;
        recorder.critical = false;
        children.push(recorder);
    }
    let mut recorder_failure = None;
    note_pids(run_dir, &children);
    let mut restarts = Restarts::default();
    // The first failure of any child, even one that was restarted: what the run reports when
    // it fails.
    let mut first_failure: Option<String> = None;
    let mut failure = None;
    let reset_after = Duration::from_secs_f64(restart.reset_after_s);
    loop {
        if stop.load(Ordering::Relaxed) {
            failure = Some("interrupted".to_string());
            break;
        }
        let mut plant_done = false;
        let mut respawned = false;
        for c in children.iter_mut() {
            if c.ended {
                continue;
            }
            if let Some(at) = c.restart_at {
                if Instant::now() >= at {
                    let program = &programs
                        .iter()
                        .find(|(n, _)| *n == c.name)
                        .unwrap_or(&programs[0])
                        .1;
                    let in_a_row = c.in_a_row;
                    *c = spawn(c.name, program, &args, &events)?;
                    c.in_a_row = in_a_row;
                    respawned = true;
                }
                continue;
            }
            let Ok(Some(status)) = c.child.try_wait() else {
                continue;
            };
            for f in c.forwarders.drain(..) {
                let _ = f.join();
            }
            if c.name == "plant" && status.success() {
                plant_done = true;
                continue;
            }
            let what = c.failure(status);
            if !c.critical {
                eprintln!(
                    "pvi run: {what}; the run goes on without it (not restarted; what it wrote is readable up to its last flush)"
                );
                c.ended = true;
                recorder_failure = Some(what);
                respawned = true; // pids.json: it is gone
                continue;
            }
            first_failure.get_or_insert_with(|| what.clone());
            if c.started.elapsed() >= reset_after {
                c.in_a_row = 0;
            }
            if restart.policy_of(c.name) == RestartPolicy::OnFailure
                && c.in_a_row < restart.max_restarts
            {
                c.in_a_row += 1;
                *restarts.of(c.name) += 1;
                let wait = restart.backoff(c.in_a_row);
                println!(
                    "pvi run: {what}; restart {} (in a row {}/{}) in {} ms",
                    restarts.of(c.name),
                    c.in_a_row,
                    restart.max_restarts,
                    wait.as_millis()
                );
                c.restart_at = Some(Instant::now() + wait);
            } else {
                failure = Some(if c.name == "plant" {
                    what
                } else {
                    format!("{what} before the plant finished")
                });
            }
        }
        if respawned {
            note_pids(run_dir, &children);
        }
        if plant_done || failure.is_some() {
            break;
        }
        // Sleep until a child ends, a signal comes, or the next restart is due.
        let next_restart = children.iter().filter_map(|c| c.restart_at).min();
        let _ = events.next(next_restart);
    }
    if failure.is_none() {
        // Let the learner take in the last episode before it is stopped.
        wait_for_learner(run_dir, Duration::from_secs(10), &events);
    }
    // The plant first (it stops the robot), then the others; the recorder last, so that it
    // takes in the last transitions and models.
    for name in ["plant", "learner", "policy", "recorder"] {
        if let Some(c) = children.iter_mut().find(|c| c.name == name) {
            stop_child(c, Duration::from_secs(10), &events);
        }
    }
    // The iceoryx2 resources of the children that were killed.
    if let Err(e) = crate::ipc::cleanup_stale_nodes(&config.stack.ipc) {
        eprintln!("pvi run: {e}");
    }
    let (mut summary, unreadable) = match summarise(run_dir) {
        Ok(summary) => (summary, None),
        Err(e) => (RunSummary::default(), Some(e.to_string())),
    };
    summary.restarts = restarts;
    summary.recorder_failure = recorder_failure;
    let failure = match (failure, unreadable) {
        (Some(f), _) => Some(f),
        (None, Some(u)) => Some(format!("a report could not be read: {u}")),
        (None, None) => None,
    };
    // The first failure is the cause: a later one (a child stopped by the failed run) follows
    // from it.
    let failure = failure.map(|f| match &first_failure {
        Some(first) if *first != f && !f.starts_with(first.as_str()) => {
            format!("{first} (then: {f})")
        }
        _ => f,
    });
    if let Some(f) = &failure {
        summary.completed = false;
        summary.incomplete = Some(f.clone());
    } else if !summary.cut_episodes.is_empty() {
        summary.completed = false;
        summary.incomplete = Some(format!(
            "episode(s) {:?} were cut (the plant died, or the robot stopped answering) and ended \
             where they were; they were not run again",
            summary.cut_episodes
        ));
    }
    reserve.release();
    let written = run_dir.write_json(RunFile::Summary, &summary);
    match (failure, written) {
        (None, Ok(())) => Ok(summary),
        (Some(reason), Ok(())) => Err(StackError::Incomplete {
            reason,
            summary: summary_path,
        }),
        (Some(reason), Err(e)) => Err(StackError::IncompleteWithoutSummary {
            reason,
            source: Box::new(e.into()),
        }),
        (None, Err(e)) => Err(e.into()),
    }
}

/// Bytes set aside for `summary.json`: its fixed part and a row per episode, with room to spare.
fn summary_room(config: &crate::learn::RunConfig) -> usize {
    16 * 1024 + 512 * config.episodes.count
}

/// Writes `pids.json` (see [`write_pids`]); a failure is reported and the run goes on (the
/// file is for people and tests watching the run).
fn note_pids(run_dir: &RunDir, children: &[Supervised]) {
    if let Err(e) = write_pids(run_dir, children) {
        eprintln!("pvi run: cannot update pids.json: {e}");
    }
}

/// Builds the run summary from the three processes' reports in `run_dir`. A report that is
/// missing counts as empty; one that cannot be read is an error naming the file.
pub fn summarise(run_dir: &RunDir) -> Result<RunSummary, StackError> {
    let plant: Option<PlantReport> = run_dir.read_json(RunFile::PlantSummary)?;
    let learner: Option<LearnerReport> = run_dir.read_json(RunFile::LearnerSummary)?;
    let learner_in = learner.as_ref().map_or(0, |l| l.transitions_in_data_set);
    let steps = learner.map(|l| l.steps).unwrap_or_default();
    let episodes = plant
        .as_ref()
        .map(|p| {
            p.episodes
                .iter()
                .map(|e| {
                    let step = steps.iter().find(|s| s.after_episode + 1 == e.episode);
                    EpisodeRecord {
                        support_points: step.map_or(0, |s| s.support_points),
                        vi_sweeps: step.map_or(0, |s| s.vi_sweeps),
                        learner_seconds: step.map_or(0.0, |s| s.seconds),
                        ..e.clone()
                    }
                })
                .collect()
        })
        .unwrap_or_default();
    let roundtrip = plant.as_ref().map(|p| p.roundtrip).unwrap_or_default();
    let compute = plant.as_ref().map(|p| p.compute).unwrap_or_default();
    Ok(RunSummary {
        episodes,
        queries: plant.as_ref().map_or(0, |p| p.queries),
        queries_answered: plant.as_ref().map_or(0, |p| p.answered),
        deadline_misses: plant.as_ref().map_or(0, |p| p.deadline_misses),
        roundtrip_p50_ns: roundtrip.p50_ns,
        roundtrip_p99_ns: roundtrip.p99_ns,
        compute_p50_ns: compute.p50_ns,
        compute_p99_ns: compute.p99_ns,
        roundtrip,
        compute,
        transitions_published: plant.as_ref().map_or(0, |p| p.transitions_published),
        transitions_in_learner: learner_in,
        recorder_failure: None,
        restarts: Restarts::default(),
        cut_episodes: plant
            .as_ref()
            .map(|p| p.cut_episodes.clone())
            .unwrap_or_default(),
        incomplete: None,
        completed: plant.is_some_and(|p| p.completed && p.cut_episodes.is_empty()),
    })
}
