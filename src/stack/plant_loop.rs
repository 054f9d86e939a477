//! The plant process: the control loop at a fixed rate on absolute deadlines. Each decision
//! tick it reads the state, asks the policy server for an action (the safe action if none
//! arrives by the deadline), applies it and, at the end of the decision interval, publishes
//! the transition; it runs the episodes and waits for the learner's model between them.

use super::{log_error, read_json, write_json, PeerPolicy, StackError};
use crate::ipc::{cleanup_stale_nodes, EpisodeEvent, IpcNode, PolicyClientPort, TransitionMsg};
use crate::latency::{LatencyRecorder, LatencySummary};
use crate::learn::{EpisodeRow, RunConfig, TaskKind};
use crate::plant::{Plant, PlantError};
use crate::run_dir::RunFile;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What the plant process reports at the end (`plant-summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlantReport {
    /// One row per episode (support points and learner time are the learner's business: 0 here).
    pub episodes: Vec<PlantEpisode>,
    /// Action queries sent.
    pub queries: u64,
    /// Queries whose action did not arrive by the deadline (the safe action was applied).
    pub deadline_misses: u64,
    /// Queries answered by the deadline (every other query is a deadline miss).
    #[serde(default)]
    pub answered: u64,
    /// Round trips (query sent to action received), ns.
    pub roundtrip: LatencySummary,
    /// Compute time of the answered queries, as the policy server reported it in each reply
    /// (so every incarnation of the server is in it), ns.
    #[serde(default)]
    pub compute: LatencySummary,
    /// Episodes (from 1) cut short when the plant died in them, or when the robot became
    /// unavailable in them ([`PlantError::Unavailable`]): ended in the log as far as they got
    /// (the learner learns from them), not run again.
    #[serde(default)]
    pub cut_episodes: Vec<usize>,
    /// The round-trip histogram as (value, count) pairs, so that a restarted plant carries it on.
    #[serde(default)]
    pub roundtrip_histogram: Vec<[u64; 2]>,
    /// The compute-time histogram as (value, count) pairs.
    #[serde(default)]
    pub compute_histogram: Vec<[u64; 2]>,
    /// Control ticks that started late by more than one period.
    pub overruns: u64,
    /// Whether every episode ran (false when stopped early).
    pub completed: bool,
    /// Transitions published over the run (all of them are in `plant-transitions.log`).
    #[serde(default)]
    pub transitions_published: usize,
    /// Times this plant started on an existing log (restarts).
    #[serde(default)]
    pub resumed: usize,
}

/// One episode as the plant saw it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlantEpisode {
    /// Episode number from 1.
    pub episode: usize,
    /// Transitions published so far in the run.
    pub transitions: usize,
    /// Robot: true final position error, m.
    pub final_error_m: Option<f64>,
    /// Sum of the rewards of the next states.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Mountain car: the goal was reached.
    pub success: bool,
    /// Deadline misses in this episode.
    pub deadline_misses: u64,
    /// Version of the model the policy server answered with at the end of the episode.
    pub model_version: u64,
    /// The plant died in this episode, or the robot became unavailable in it; it was ended
    /// where it was (see [`PlantReport::cut_episodes`]); its error is not known (the return is
    /// that of the decisions it made, 0 when the plant died).
    #[serde(default)]
    pub cut: bool,
}

impl From<&PlantEpisode> for EpisodeRow {
    fn from(p: &PlantEpisode) -> Self {
        EpisodeRow {
            episode: p.episode,
            transitions: p.transitions,
            support_points: 0,
            vi_sweeps: 0,
            learner_seconds: 0.0,
            episode_return: p.episode_return,
            final_error_m: p.final_error_m,
            success: p.success,
        }
    }
}

/// The non-empty buckets of `h` as (value, count) pairs.
fn buckets(h: &hdrhistogram::Histogram<u64>) -> Vec<[u64; 2]> {
    h.iter_recorded()
        .map(|v| [v.value_iterated_to(), v.count_at_value()])
        .collect()
}

/// Records the (value, count) pairs of an earlier incarnation's histogram into `recorder`.
fn replay(recorder: &mut LatencyRecorder, pairs: &[[u64; 2]]) {
    for &[value, count] in pairs {
        for _ in 0..count {
            recorder.record(value);
        }
    }
}

/// Brings the figures of `report` up to date with the recorders (before it is written).
fn settle(report: &mut PlantReport, roundtrip: &LatencyRecorder, compute: &LatencyRecorder) {
    report.roundtrip = roundtrip.summary();
    report.compute = compute.summary();
    report.roundtrip_histogram = buckets(roundtrip.histogram());
    report.compute_histogram = buckets(compute.histogram());
}

/// Sends one probe query; the reply's model version if a policy server answered in `wait`.
fn probe(
    client: &mut PolicyClientPort,
    state_dim: usize,
    wait: Duration,
) -> Result<Option<u64>, StackError> {
    let zeros = [0.0; crate::ipc::MAX_STATE_DIM];
    let query = crate::ipc::ActionQuery::new(0, &zeros[..state_dim])
        .map_err(|e| StackError::Peer(format!("probe not sendable: {e}")))?
        .with_position(0, super::PROBE_STEP);
    client.send(query)?;
    Ok(client
        .wait_reply(Instant::now() + wait)?
        .map(|r| r.model_version))
}

/// Connects to the policy server and checks that it answers, waiting or failing as the config says.
fn connect_policy(
    node: &IpcNode,
    config: &RunConfig,
    stop: &AtomicBool,
) -> Result<PolicyClientPort, StackError> {
    let started = Instant::now();
    let mut told = false;
    let state_dim = config.task().state_dim();
    let service = node.names().policy_announce.clone();
    let mut port: Option<PolicyClientPort> = None;
    loop {
        let error = match port.as_mut() {
            None => match node.policy_client() {
                Ok(p) => {
                    port = Some(p);
                    continue;
                }
                Err(e) => e.to_string(),
            },
            Some(p) => match probe(p, state_dim, Duration::from_millis(300))? {
                Some(_) => break,
                None => {
                    follow_policy(node, p);
                    "no answer to a probe query".to_string()
                }
            },
        };
        if config.stack.on_missing_peer == PeerPolicy::Fail {
            return Err(StackError::Peer(format!(
                "no policy server on `{service}` ({error}); start `policy --config …` first, or set stack.on_missing_peer = \"wait\""
            )));
        }
        if started.elapsed().as_secs_f64() > config.stack.peer_timeout_s
            || stop.load(Ordering::Relaxed)
        {
            return Err(StackError::Peer(format!(
                "no policy server on `{service}` after {:.0} s ({error})",
                started.elapsed().as_secs_f64()
            )));
        }
        if !told {
            eprintln!("plant: waiting for a policy server on `{service}` …");
            told = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    port.ok_or_else(|| StackError::Peer(format!("no policy server on `{service}`")))
}

/// Runs every episode of `config` on `plant`, publishing transitions; writes
/// `plant-roundtrip.hgrm`, `plant-roundtrip.hlog` and `plant-summary.json` into `run_dir`.
pub fn run_plant(
    config: &RunConfig,
    plant: &mut dyn Plant,
    run_dir: &Path,
    stop: &AtomicBool,
) -> Result<PlantReport, StackError> {
    let ipc = &config.stack.ipc;
    let removed = cleanup_stale_nodes(ipc)?;
    if removed > 0 {
        eprintln!("plant: removed the resources of {removed} dead iceoryx2 node(s)");
    }
    let node = IpcNode::new(ipc, "plant")?;
    let mut client = connect_policy(&node, config, stop)?;
    let transitions = node.transition_publisher()?;
    let models = node.model_subscriber()?;
    let task = config.task();
    let spec = plant.spec().clone();
    let (ds, da) = (task.state_dim(), task.action_dim());
    let period =
        Duration::from_secs_f64(1.0 / config.stack.control_hz.unwrap_or(1.0 / spec.tick_seconds));
    let deadline = Duration::from_secs_f64(config.stack.action_deadline_ms / 1000.0);
    let report_every = Duration::from_secs_f64(config.stack.report_every_s);

    let mut recorder = LatencyRecorder::new();
    let mut compute = LatencyRecorder::new();
    let mut observation = vec![0.0; spec.state_dim];
    let mut truth = vec![0.0; spec.state_dim];
    let (mut state, mut next) = (vec![0.0; ds], vec![0.0; ds]);
    let mut action = vec![0.0; da];
    let mut safe = vec![0.0; da];
    plant.safe_action(&mut safe);
    let mut report = PlantReport {
        episodes: Vec::new(),
        queries: 0,
        deadline_misses: 0,
        answered: 0,
        roundtrip: LatencySummary::default(),
        compute: LatencySummary::default(),
        cut_episodes: Vec::new(),
        roundtrip_histogram: Vec::new(),
        compute_histogram: Vec::new(),
        overruns: 0,
        completed: false,
        transitions_published: 0,
        resumed: 0,
    };
    let mut published = 0usize;
    let mut last_report = Instant::now();
    let mut model_version = 0u64;

    // A restarted plant resumes after the last episode of its log; an episode cut short by
    // the crash is ended (as far as it got) and the next one starts.
    let log_path = run_dir.join(RunFile::PlantLog.name());
    let mut first_episode = 0usize;
    if log_path.exists() {
        let (data, log) =
            crate::data::log::read_log_with_dims(&log_path, ds, da).map_err(log_error)?;
        if let Ok(Some(previous)) =
            read_json::<PlantReport>(&run_dir.join(RunFile::PlantSummary.name()))
        {
            report = previous;
            replay(&mut recorder, &report.roundtrip_histogram);
            replay(&mut compute, &report.compute_histogram);
        }
        report.resumed += 1;
        report.completed = false;
        published = data.len();
        let last_ended = log.episode_ends.iter().map(|(ep, _)| *ep).max();
        let last_seen = data.episodes().iter().copied().max();
        let mut log_file = crate::data::log::TransitionLog::create_or_append(&log_path, ds, da)
            .map_err(log_error)?;
        if let Some(cut) = last_seen.filter(|ep| last_ended.is_none_or(|e| *ep > e)) {
            let steps = data.episodes().iter().filter(|e| **e == cut).count() as u32;
            log_file.append_episode_end(cut, steps).map_err(log_error)?;
            log_file.sync().map_err(log_error)?;
            // The summary row is written before the log's episode end: a row means the
            // episode finished and only its end marker and event were lost with the crash.
            let finished = report
                .episodes
                .iter()
                .find(|r| r.episode == cut as usize + 1 && !r.cut);
            let end = match finished {
                Some(r) => {
                    EpisodeEvent::end(cut, steps, r.deadline_misses as u32, r.episode_return)
                }
                None => EpisodeEvent::end(cut, steps, 0, 0.0),
            }
            .map_err(|e| StackError::Peer(format!("episode end not sendable: {e}")))?;
            transitions.send_episode_event(&end)?;
            let cut = cut as usize + 1;
            if finished.is_some() {
                eprintln!("plant: episode {cut} had finished; recorded its end");
            } else if !report.cut_episodes.contains(&cut) {
                eprintln!("plant: episode {cut} was cut short after {steps} transitions; ended it");
                report.cut_episodes.push(cut);
                report.episodes.push(PlantEpisode {
                    episode: cut,
                    transitions: published,
                    final_error_m: None,
                    episode_return: 0.0,
                    success: false,
                    deadline_misses: 0,
                    model_version: 0,
                    cut: true,
                });
            }
        }
        first_episode = [last_ended, last_seen]
            .into_iter()
            .flatten()
            .max()
            .map_or(0, |e| e as usize + 1);
        println!(
            "plant: resuming at episode {} ({published} transitions in {}; {} torn bytes dropped)",
            first_episode + 1,
            log_path.display(),
            log.torn_tail_bytes
        );
    }
    let mut log =
        crate::data::log::TransitionLog::create_or_append(&log_path, ds, da).map_err(log_error)?;
    let mut stopped = false;

    'episodes: for episode in first_episode..config.episodes.count {
        if episode >= config.episodes.random {
            let wanted = (episode - config.episodes.random + 1) as u64;
            model_version = wait_for_model(&models, wanted, config.stack.peer_timeout_s, stop)?;
        }
        transitions.send_episode_event(&EpisodeEvent::start(episode as u32))?;
        // A robot gone between episodes (while the learner fitted, say) is waited for; the
        // episode then starts where it stands.
        loop {
            match plant.reset() {
                Ok(()) => break,
                Err(PlantError::Unavailable(reason)) => {
                    eprintln!(
                        "plant: the robot is unavailable before episode {}: {reason}; waiting for it to answer again …",
                        episode + 1
                    );
                    if !await_robot(plant, stop)? {
                        stopped = true;
                        break 'episodes;
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        plant.observe(&mut observation)?;
        task.state_of(&observation, &mut state);
        if model_version > 0 {
            // The robot is at rest: wait (without a deadline miss) until the policy server
            // answers with the new model, so no decision meets a server busy installing it.
            wait_for_policy_model(
                &node,
                &mut client,
                ds,
                model_version,
                config.stack.peer_timeout_s,
                stop,
            )?;
        }
        let (mut episode_return, mut misses, mut reached) = (0.0, 0u64, false);
        let mut step = 0u32;
        // Why the robot stopped answering in this episode, if it did.
        let mut outage: Option<String> = None;
        // A plant call; a robot that does not answer ends the tick loop (an unlabelled break:
        // use it directly in the loop's body).
        macro_rules! robot {
            ($outage:ident, $call:expr) => {
                match $call {
                    Ok(v) => v,
                    Err(PlantError::Unavailable(reason)) => {
                        $outage = Some(reason);
                        break;
                    }
                    Err(e) => return Err(e.into()),
                }
            };
        }
        let start = Instant::now();
        let ticks = task.decisions * task.decision_every;
        for tick in 0..ticks {
            if stop.load(Ordering::Relaxed) {
                plant.apply(&safe)?;
                stopped = true;
                break 'episodes;
            }
            if tick % task.decision_every == 0 {
                let query = crate::ipc::ActionQuery::new(0, &state)
                    .map_err(|e| StackError::Peer(format!("state not sendable: {e}")))?
                    .with_position(episode as u32, step);
                let sent = Instant::now();
                report.queries += 1;
                client.send(query)?;
                match client.wait_reply(sent + deadline)? {
                    Some(reply) if reply.action().len() == da => {
                        recorder.record(sent.elapsed().as_nanos() as u64);
                        compute.record(reply.compute_ns);
                        report.answered += 1;
                        action.copy_from_slice(reply.action());
                        model_version = reply.model_version;
                    }
                    _ => {
                        action.copy_from_slice(&safe);
                        misses += 1;
                        // A restarted server announced new boards: the next query goes there.
                        follow_policy(&node, &mut client);
                    }
                }
                robot!(outage, plant.apply(&action));
            }
            robot!(outage, plant.tick());
            robot!(outage, plant.ground_truth(&mut truth));
            reached |= task.at_goal(&truth);
            if tick % task.decision_every == task.decision_every - 1 {
                robot!(outage, plant.observe(&mut observation));
                task.state_of(&observation, &mut next);
                let reward = task.reward_of(&next);
                episode_return += reward;
                let msg = TransitionMsg::new(
                    episode as u32,
                    step,
                    &state,
                    &action,
                    &next,
                    reward,
                    period.as_secs_f64() * task.decision_every as f64,
                )
                .map_err(|e| StackError::Peer(format!("transition not sendable: {e}")))?
                .with_model_version(model_version);
                // Logged first: what the plant published is in its log even if it dies now.
                log.append(episode as u32, step, &state, &action, &next)
                    .map_err(log_error)?;
                transitions.send_transition(&msg)?;
                published += 1;
                state.copy_from_slice(&next);
                step += 1;
            }
            let due = start + period * (tick as u32 + 1);
            let now = Instant::now();
            if now < due && !spec.self_paced {
                std::thread::sleep(due - now);
            } else if now > due + period {
                report.overruns += 1;
            }
            if last_report.elapsed() >= report_every {
                println!("plant: round trip {}", recorder.interval_summary());
                recorder.rotate_interval();
                last_report = Instant::now();
            }
        }
        if outage.is_none() {
            match plant
                .apply(&safe)
                .and_then(|()| plant.ground_truth(&mut truth))
            {
                Ok(()) => {}
                Err(PlantError::Unavailable(reason)) => outage = Some(reason),
                Err(e) => return Err(e.into()),
            }
        }
        report.deadline_misses += misses;
        if let Some(reason) = outage {
            // The robot stopped on its own watchdog (the bridge retried within it, and sent
            // zero velocity where it could): end the episode where it got, and wait.
            eprintln!(
                "plant: the robot is unavailable in episode {}: {reason}",
                episode + 1
            );
            eprintln!(
                "plant: episode {} ended after {step} of {} decisions (cut); waiting for the robot to answer again …",
                episode + 1,
                task.decisions
            );
            log.append_episode_end(episode as u32, step)
                .map_err(log_error)?;
            log.sync().map_err(log_error)?;
            let end = EpisodeEvent::end(episode as u32, step, misses as u32, episode_return)
                .map_err(|e| StackError::Peer(format!("episode end not sendable: {e}")))?;
            transitions.send_episode_event(&end)?;
            report.cut_episodes.push(episode + 1);
            report.episodes.push(PlantEpisode {
                episode: episode + 1,
                transitions: published,
                final_error_m: None,
                episode_return,
                success: false,
                deadline_misses: misses,
                model_version,
                cut: true,
            });
            report.transitions_published = published;
            settle(&mut report, &recorder, &compute);
            write_json(&run_dir.join(RunFile::PlantSummary.name()), &report)?;
            if !await_robot(plant, stop)? {
                stopped = true;
                break 'episodes;
            }
            continue 'episodes;
        }
        let row = PlantEpisode {
            episode: episode + 1,
            transitions: published,
            final_error_m: task.position_error(&truth),
            episode_return,
            success: match task.kind {
                TaskKind::MountainCar => reached,
                TaskKind::Robotino => task
                    .position_error(&truth)
                    .is_some_and(|e| e <= config.episodes.success_error_m),
            },
            deadline_misses: misses,
            model_version,
            cut: false,
        };
        println!(
            "plant: episode {} done: return {:.3}, final error {}, deadline misses {}",
            row.episode,
            row.episode_return,
            row.final_error_m
                .map_or("-".into(), |e| format!("{e:.4} m")),
            misses
        );
        report.episodes.push(row);
        report.transitions_published = published;
        settle(&mut report, &recorder, &compute);
        // Kept current, so a restarted plant carries the earlier episodes on; written before
        // the log's episode end, so a crash between the two loses neither (see the resume).
        write_json(&run_dir.join(RunFile::PlantSummary.name()), &report)?;
        log.append_episode_end(episode as u32, step)
            .map_err(log_error)?;
        log.sync().map_err(log_error)?;
        let end = EpisodeEvent::end(episode as u32, step, misses as u32, episode_return)
            .map_err(|e| StackError::Peer(format!("episode end not sendable: {e}")))?;
        transitions.send_episode_event(&end)?;
    }
    report.transitions_published = published;
    report.completed = !stopped;
    settle(&mut report, &recorder, &compute);
    println!("plant: round trip over the run: {}", report.roundtrip);
    let hgrm = run_dir.join(RunFile::PlantRoundtripHgrm.name());
    recorder
        .write_hgrm(&hgrm)
        .map_err(|e| StackError::file(&hgrm, e))?;
    let hgrm = run_dir.join(RunFile::PlantComputeHgrm.name());
    compute
        .write_hgrm(&hgrm)
        .map_err(|e| StackError::file(&hgrm, e))?;
    let hlog = run_dir.join(RunFile::PlantRoundtripHlog.name());
    recorder
        .write_interval_log(&hlog, "plant-roundtrip")
        .map_err(|e| StackError::file(&hlog, e))?;
    write_json(&run_dir.join(RunFile::PlantSummary.name()), &report)?;
    Ok(report)
}

/// After [`PlantError::Unavailable`]: waits for the robot ([`Plant::wait_available`], up to the
/// backend's give-up time) and says when it is back. `Ok(false)`: stopped meanwhile.
fn await_robot(plant: &mut dyn Plant, stop: &AtomicBool) -> Result<bool, StackError> {
    match plant.wait_available(stop) {
        Ok(waited) => {
            eprintln!(
                "plant: the robot answers again after {:.1} s; zero velocity sent, next episode",
                waited.as_secs_f64()
            );
            Ok(true)
        }
        Err(_) if stop.load(Ordering::Relaxed) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

/// Moves `client` to the boards of a newly announced policy server (restarted, or renewed after
/// losing a plant), and says so; a server that is only slow or stopped announced nothing, and
/// the port stays. A failure to open the new boards is tried again at the next call.
fn follow_policy(node: &IpcNode, client: &mut PolicyClientPort) {
    match client.follow_server(node) {
        Ok(true) => eprintln!(
            "plant: following the policy server to its new incarnation {:016x}",
            client.server_incarnation()
        ),
        Ok(false) => {}
        Err(e) => eprintln!("plant: cannot follow the policy server yet: {e}"),
    }
}

/// Sends probe queries until a reply computed with model `version` (or newer) arrives.
fn wait_for_policy_model(
    node: &IpcNode,
    client: &mut PolicyClientPort,
    state_dim: usize,
    version: u64,
    timeout_s: f64,
    stop: &AtomicBool,
) -> Result<(), StackError> {
    let started = Instant::now();
    loop {
        match probe(client, state_dim, Duration::from_millis(50))? {
            Some(v) if v >= version => return Ok(()),
            Some(_) => {}
            None => follow_policy(node, client),
        }
        if stop.load(Ordering::Relaxed) {
            return Err(StackError::Peer(
                "stopped while waiting for the policy server".into(),
            ));
        }
        if started.elapsed().as_secs_f64() > timeout_s {
            return Err(StackError::Peer(format!(
                "the policy server did not answer with model version {version} within {timeout_s:.0} s"
            )));
        }
    }
}

/// Waits until the learner has published a model of at least version `wanted`.
fn wait_for_model(
    models: &crate::ipc::ModelSubscriber,
    wanted: u64,
    timeout_s: f64,
    stop: &AtomicBool,
) -> Result<u64, StackError> {
    let started = Instant::now();
    let mut told = false;
    let mut latest = 0;
    loop {
        if let Some(sample) = models.wait_latest(Instant::now() + Duration::from_millis(100))? {
            latest = sample.header().version;
        }
        if latest >= wanted {
            return Ok(latest);
        }
        if stop.load(Ordering::Relaxed) {
            return Err(StackError::Peer("stopped while waiting for a model".into()));
        }
        if started.elapsed().as_secs_f64() > timeout_s {
            return Err(StackError::Peer(format!(
                "no model version {wanted} from the learner after {timeout_s:.0} s (latest seen: {latest}); is `learner` running?"
            )));
        }
        if !told && started.elapsed() > Duration::from_secs(2) {
            eprintln!("plant: waiting for model version {wanted} from the learner …");
            told = true;
        }
    }
}
