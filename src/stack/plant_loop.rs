//! The plant process: the episode runner ([`crate::learn::episode`]) at a fixed rate on
//! absolute deadlines, with the policy server as its source of decisions (a query per
//! decision; the safe action if no answer arrives by the deadline) and the transition log and
//! service as its sink; between episodes it waits for the learner's model, and a restarted
//! plant carries its run on from its log.

use super::lifecycle::{drive, open_process_node, Flow, StackTask};
use super::{read_json, write_json, PeerPolicy, StackError};
use crate::data::log::TransitionLog;
use crate::ipc::{
    EpisodeEvent, IpcNode, ModelSubscriber, PolicyClientPort, ReplyStatus, TelemetryPublisher,
    TelemetryTick, TickSource, TransitionMsg, TransitionPublisher,
};
use crate::latency::{LatencyRecorder, LatencySummary};
use crate::learn::episode::{
    self, DecisionSource, EpisodeEnd, Origin, Pacing, QueryTimes, Step, Tick,
};
use crate::learn::episode::{announce_cut, await_robot, TransitionSink};
use crate::learn::{EpisodeRecord, RunConfig};
use crate::plant::Plant;
use crate::run_dir::RunFile;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// What the plant process reports at the end (`plant-summary.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PlantReport {
    /// One record per episode (support points and learner time are the learner's business: 0
    /// here).
    pub episodes: Vec<EpisodeRecord>,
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
    /// Control ticks published as telemetry (`<prefix>/plant/telemetry`) by this incarnation.
    #[serde(default)]
    pub telemetry_ticks: u64,
    /// Ticks the telemetry queue had no room for (its publisher thread starved), dropped.
    #[serde(default)]
    pub telemetry_dropped: u64,
    /// How late the control ticks of this incarnation started after their due time on the
    /// absolute schedule (the tick jitter), ns.
    #[serde(default)]
    pub tick_lateness: LatencySummary,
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

/// Brings the figures of `report` up to date with the policy source's counts and recorders
/// and the sink's count (before it is written).
fn settle(report: &mut PlantReport, policy: &PolicyDecisions<'_>, sink: &Published<'_>) {
    report.queries = policy.queries;
    report.answered = policy.answered;
    report.roundtrip = policy.roundtrip.summary();
    report.compute = policy.compute.summary();
    report.roundtrip_histogram = buckets(policy.roundtrip.histogram());
    report.compute_histogram = buckets(policy.compute.histogram());
    report.transitions_published = sink.published;
    report.telemetry_ticks = sink.ticks;
    report.telemetry_dropped = sink.telemetry.dropped();
    report.tick_lateness = sink.lateness.summary();
}

/// The policy server over IPC as the plant's source of decisions: a query per decision,
/// answered by the deadline or replaced by the safe action.
struct PolicyDecisions<'a> {
    node: &'a IpcNode,
    client: PolicyClientPort,
    deadline: Duration,
    safe: Vec<f64>,
    /// The model of the last answer; before an episode, the one the learner published for it.
    model_version: u64,
    roundtrip: LatencyRecorder,
    compute: LatencyRecorder,
    queries: u64,
    answered: u64,
    /// Round trip and compute time of the last decision, if answered.
    last_query: Option<QueryTimes>,
    peer_timeout_s: f64,
    stop: &'a AtomicBool,
    report_every: Duration,
    last_report: Instant,
}

impl DecisionSource for PolicyDecisions<'_> {
    type Error = StackError;

    fn begin_episode(&mut self, _episode: u32, state: &[f64]) -> Result<(), StackError> {
        if self.model_version > 0 {
            // The robot is at rest: wait (without a deadline miss) until the policy server
            // answers with the new model, so no decision meets a server busy installing it.
            wait_for_policy_model(
                self.node,
                &mut self.client,
                state.len(),
                self.model_version,
                self.peer_timeout_s,
                self.stop,
            )?;
        }
        Ok(())
    }

    fn decide(
        &mut self,
        episode: u32,
        step: u32,
        state: &[f64],
        action: &mut [f64],
    ) -> Result<Origin, StackError> {
        let query = crate::ipc::ActionQuery::new(0, state)
            .map_err(|source| StackError::NotSendable {
                what: "state",
                source,
            })?
            .with_position(episode, step);
        let sent = Instant::now();
        self.queries += 1;
        self.client.send(query)?;
        self.last_query = None;
        match self.client.wait_reply(sent + self.deadline)? {
            Some(reply) if reply.action().len() == action.len() => {
                let roundtrip_ns = sent.elapsed().as_nanos() as u64;
                self.roundtrip.record(roundtrip_ns);
                self.compute.record(reply.compute_ns);
                self.last_query = Some(QueryTimes {
                    roundtrip_ns,
                    compute_ns: reply.compute_ns,
                });
                self.answered += 1;
                action.copy_from_slice(reply.action());
                self.model_version = reply.model_version;
                // `validate` refused unknown status codes.
                Ok(match reply.status() {
                    Some(ReplyStatus::Exploring) => Origin::Exploration,
                    Some(ReplyStatus::FallbackSafe) => Origin::Safe,
                    Some(ReplyStatus::Ok) | None => Origin::Policy,
                })
            }
            _ => {
                action.copy_from_slice(&self.safe);
                // A restarted server announced new boards: the next query goes there.
                follow_policy(self.node, &mut self.client);
                Ok(Origin::Missed)
            }
        }
    }

    fn model_version(&self) -> u64 {
        self.model_version
    }

    fn last_query(&self) -> Option<QueryTimes> {
        self.last_query
    }

    fn tick_done(&mut self) {
        if self.last_report.elapsed() >= self.report_every {
            println!("plant: round trip {}", self.roundtrip.interval_summary());
            self.roundtrip.rotate_interval();
            self.last_report = Instant::now();
        }
    }
}

/// The plant's sink: each transition into its log, then onto the transition service; each
/// tick onto the telemetry service.
struct Published<'a> {
    log: TransitionLog,
    publisher: &'a TransitionPublisher,
    telemetry: &'a TelemetryPublisher,
    /// Ticks queued for telemetry by this incarnation.
    ticks: u64,
    /// How late each tick started (the tick jitter).
    lateness: LatencyRecorder,
    /// Transitions published over the run.
    published: usize,
    /// Length of a decision interval, s.
    decision_seconds: f64,
}

impl TransitionSink<StackError> for Published<'_> {
    fn begin_episode(&mut self, episode: u32) -> Result<(), StackError> {
        Ok(self
            .publisher
            .send_episode_event(&EpisodeEvent::start(episode))?)
    }

    fn transition(&mut self, s: &Step<'_>) -> Result<(), StackError> {
        let msg = TransitionMsg::new(
            s.episode,
            s.step,
            s.state,
            s.action,
            s.next_state,
            s.reward,
            self.decision_seconds,
        )
        .map_err(|source| StackError::NotSendable {
            what: "transition",
            source,
        })?
        .with_model_version(s.model_version);
        // Logged first: what the plant published is in its log even if it dies now.
        self.log
            .append(s.episode, s.step, s.state, s.action, s.next_state)?;
        self.publisher.send_transition(&msg)?;
        self.published += 1;
        Ok(())
    }

    /// Queues the tick for the telemetry thread: no allocation, no lock, no wait.
    fn tick(&mut self, t: &Tick<'_>) -> Result<(), StackError> {
        self.lateness.record(t.late_ns);
        let source = match t.origin {
            Origin::Policy => TickSource::Policy,
            Origin::Exploration => TickSource::Exploration,
            Origin::Safe => TickSource::Safe,
            Origin::Missed => TickSource::Missed,
        };
        // A non-finite observation is not telemetry; the transition check reports it.
        let Ok(mut tick) = TelemetryTick::new(t.observation, t.state, t.action, source) else {
            return Ok(());
        };
        tick.time_ns = crate::ipc::messages::unix_time_ns();
        tick.model_version = t.model_version;
        (tick.episode, tick.step, tick.tick) = (t.episode, t.step, t.tick);
        if t.decided {
            tick.flags |= crate::ipc::messages::TICK_DECISION;
        }
        if let Some(q) = t.query {
            (tick.roundtrip_ns, tick.compute_ns) = (q.roundtrip_ns, q.compute_ns);
        }
        self.telemetry.publish(&tick);
        self.ticks += 1;
        Ok(())
    }
}

impl Published<'_> {
    /// Ends `episode` after `steps` transitions: its end in the log (synced), then the end
    /// event for the learner.
    fn end_episode(
        &mut self,
        episode: u32,
        steps: u32,
        misses: u64,
        episode_return: f64,
    ) -> Result<(), StackError> {
        self.log.append_episode_end(episode, steps)?;
        self.log.sync()?;
        let end =
            EpisodeEvent::end(episode, steps, misses as u32, episode_return).map_err(|source| {
                StackError::NotSendable {
                    what: "episode end",
                    source,
                }
            })?;
        Ok(self.publisher.send_episode_event(&end)?)
    }
}

/// Sends one probe query; the reply's model version if a policy server answered in `wait`.
fn probe(
    client: &mut PolicyClientPort,
    state_dim: usize,
    wait: Duration,
) -> Result<Option<u64>, StackError> {
    let zeros = [0.0; crate::ipc::MAX_STATE_DIM];
    let query = crate::ipc::ActionQuery::new(0, &zeros[..state_dim])
        .map_err(|source| StackError::NotSendable {
            what: "probe",
            source,
        })?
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
            return Err(StackError::NoPolicyServer {
                service,
                waited_s: None,
                reason: error,
            });
        }
        if started.elapsed().as_secs_f64() > config.stack.peer_timeout_s
            || stop.load(Ordering::Relaxed)
        {
            return Err(StackError::NoPolicyServer {
                service,
                waited_s: Some(started.elapsed().as_secs_f64()),
                reason: error,
            });
        }
        if !told {
            eprintln!("plant: waiting for a policy server on `{service}` …");
            told = true;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    port.ok_or_else(|| StackError::NoPolicyServer {
        service,
        waited_s: Some(started.elapsed().as_secs_f64()),
        reason: "no port".into(),
    })
}

/// Runs every episode of `config` on `plant`, publishing transitions; writes
/// `plant-roundtrip.hgrm`, `plant-roundtrip.hlog` and `plant-summary.json` into `run_dir`.
/// ([`PlantTask`] driven by [`drive`], on services opened here: the task borrows them.)
pub fn run_plant(
    config: &RunConfig,
    plant: &mut dyn Plant,
    run_dir: &Path,
    stop: &AtomicBool,
) -> Result<PlantReport, StackError> {
    let ipc = &config.stack.ipc;
    let node = open_process_node(ipc, "plant")?;
    let client = connect_policy(&node, config, stop)?;
    let transitions = node.transition_publisher()?;
    let mut telemetry =
        TelemetryPublisher::new(ipc, "plant-telemetry", config.record.buffer_ticks)?;
    let models = node.model_subscriber()?;
    let ports = PlantPorts {
        node: &node,
        transitions: &transitions,
        telemetry: &telemetry,
        models: &models,
    };
    let task = PlantTask::start(config, plant, run_dir, ports, client, stop)?;
    let end = drive(task, stop)?;
    // The last ticks go out before the reports are written (and the process ends).
    telemetry.finish()?;
    end.write(run_dir)
}

/// The services the plant's task works on, opened by [`run_plant`].
#[derive(Clone, Copy)]
struct PlantPorts<'a> {
    node: &'a IpcNode,
    transitions: &'a TransitionPublisher,
    telemetry: &'a TelemetryPublisher,
    models: &'a ModelSubscriber,
}

/// The plant process as a [`StackTask`]: [`PlantTask::start`] resumes from the run folder's
/// log, each step runs one episode (after waiting for the model that drives it), and
/// stopping settles the report.
struct PlantTask<'a> {
    config: &'a RunConfig,
    plant: &'a mut dyn Plant,
    run_dir: &'a Path,
    models: &'a ModelSubscriber,
    stop: &'a AtomicBool,
    task: crate::learn::Task,
    policy: PolicyDecisions<'a>,
    sink: Published<'a>,
    pacing: Pacing,
    report: PlantReport,
    /// The next episode to run (from 0).
    next_episode: usize,
    /// The run was stopped before its end.
    stopped: bool,
}

/// What the plant's task leaves when it stops: the report and the latency histograms, written
/// by [`PlantEnd::write`] once the telemetry is flushed.
struct PlantEnd {
    report: PlantReport,
    roundtrip: LatencyRecorder,
    compute: LatencyRecorder,
}

impl<'a> PlantTask<'a> {
    /// Configures the task: the policy client as its source of decisions, the transition log
    /// and services as its sink, and (a restart) the report and log of the earlier incarnation.
    fn start(
        config: &'a RunConfig,
        plant: &'a mut dyn Plant,
        run_dir: &'a Path,
        ports: PlantPorts<'a>,
        client: PolicyClientPort,
        stop: &'a AtomicBool,
    ) -> Result<Self, StackError> {
        let node = ports.node;
        let transitions = ports.transitions;
        let telemetry = ports.telemetry;
        let task = config.task();
        let (ds, da) = (task.state_dim(), task.action_dim());
        // The run's one control rate (resolved at load; an unresolved config's stack key, else the
        // plant's own tick).
        let period = Duration::from_secs_f64(
            1.0 / config
                .plant
                .control_hz
                .or(config.stack.control_hz)
                .unwrap_or(1.0 / plant.spec().tick_seconds),
        );
        let mut safe = vec![0.0; da];
        plant.safe_action(&mut safe);
        let mut policy = PolicyDecisions {
            node,
            client,
            deadline: Duration::from_secs_f64(config.stack.action_deadline_ms / 1000.0),
            safe,
            model_version: 0,
            roundtrip: LatencyRecorder::new(),
            compute: LatencyRecorder::new(),
            queries: 0,
            answered: 0,
            last_query: None,
            peer_timeout_s: config.stack.peer_timeout_s,
            stop,
            report_every: Duration::from_secs_f64(config.stack.report_every_s),
            last_report: Instant::now(),
        };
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
            telemetry_ticks: 0,
            telemetry_dropped: 0,
            tick_lateness: LatencySummary::default(),
        };
        let log_path = run_dir.join(RunFile::PlantLog.name());
        let (first_episode, published) = if log_path.exists() {
            resume(run_dir, ds, da, &mut report, &mut policy, transitions)?
        } else {
            (0, 0)
        };
        let sink = Published {
            log: TransitionLog::create_or_append(&log_path, ds, da)?,
            publisher: transitions,
            telemetry,
            ticks: 0,
            lateness: LatencyRecorder::new(),
            published,
            decision_seconds: period.as_secs_f64() * task.decision_every as f64,
        };
        let pacing = Pacing {
            period: Some(period),
            label: "plant",
        };
        Ok(Self {
            config,
            plant,
            run_dir,
            models: ports.models,
            stop,
            task,
            policy,
            sink,
            pacing,
            report,
            next_episode: first_episode,
            stopped: false,
        })
    }

    fn summary_path(&self) -> std::path::PathBuf {
        self.run_dir.join(RunFile::PlantSummary.name())
    }
}

impl<'a> StackTask for PlantTask<'a> {
    type Report = PlantEnd;

    /// Runs the next episode; done after the last one, or when the run was stopped.
    fn step(&mut self) -> Result<Flow, StackError> {
        let config = self.config;
        let episode = self.next_episode;
        if episode >= config.episodes.count {
            return Ok(Flow::Done);
        }
        self.next_episode += 1;
        if episode >= config.episodes.random {
            let wanted = (episode - config.episodes.random + 1) as u64;
            self.policy.model_version =
                wait_for_model(self.models, wanted, config.stack.peer_timeout_s, self.stop)?;
        }
        let e = episode as u32;
        let outcome = episode::run(
            &mut *self.plant,
            &self.task,
            &mut self.policy,
            &mut self.sink,
            e,
            self.pacing,
            self.stop,
        )?;
        self.report.overruns += outcome.overruns;
        let row = outcome.record(e, self.sink.published);
        match &outcome.end {
            EpisodeEnd::Stopped => {
                self.stopped = true;
                return Ok(Flow::Done);
            }
            EpisodeEnd::Cut(reason) => {
                // The robot stopped on its own watchdog (the bridge retried within it, and
                // sent zero velocity where it could): end the episode where it got, and wait.
                self.report.deadline_misses += outcome.deadline_misses;
                announce_cut(
                    "plant",
                    self.plant.unavailable_words(),
                    e,
                    outcome.steps,
                    self.task.decisions,
                    reason,
                );
                self.sink.end_episode(
                    e,
                    outcome.steps,
                    outcome.deadline_misses,
                    outcome.episode_return,
                )?;
                self.report.cut_episodes.push(episode + 1);
                self.report.episodes.push(row);
                settle(&mut self.report, &self.policy, &self.sink);
                write_json(&self.summary_path(), &self.report)?;
                if !await_robot(&mut *self.plant, self.stop, "plant")? {
                    self.stopped = true;
                    return Ok(Flow::Done);
                }
            }
            EpisodeEnd::Completed => {
                self.report.deadline_misses += outcome.deadline_misses;
                println!(
                    "plant: episode {} done: return {:.3}, final error {}, deadline misses {}",
                    row.episode,
                    row.episode_return,
                    row.final_error_m
                        .map_or("-".into(), |e| format!("{e:.4} m")),
                    row.deadline_misses
                );
                self.report.episodes.push(row);
                settle(&mut self.report, &self.policy, &self.sink);
                // Kept current, so a restarted plant carries the earlier episodes on; written
                // before the log's episode end, so a crash between the two loses neither (see
                // the resume).
                write_json(&self.summary_path(), &self.report)?;
                self.sink.end_episode(
                    e,
                    outcome.steps,
                    outcome.deadline_misses,
                    outcome.episode_return,
                )?;
            }
        }
        Ok(Flow::Continue)
    }

    /// Settles the report (completed: every episode ran); the files are written by
    /// [`PlantEnd::write`] after the telemetry is flushed.
    fn stop(mut self) -> Result<PlantEnd, StackError> {
        self.report.completed = !self.stopped && self.next_episode >= self.config.episodes.count;
        settle(&mut self.report, &self.policy, &self.sink);
        Ok(PlantEnd {
            report: self.report,
            roundtrip: self.policy.roundtrip,
            compute: self.policy.compute,
        })
    }
}

impl PlantEnd {
    /// Writes the round-trip and compute histograms and `plant-summary.json` into `run_dir`.
    fn write(self, run_dir: &Path) -> Result<PlantReport, StackError> {
        let Self {
            report,
            mut roundtrip,
            compute,
        } = self;
        println!("plant: round trip over the run: {}", report.roundtrip);
        println!(
            "plant: tick lateness over the run: {}",
            report.tick_lateness
        );
        let hgrm = run_dir.join(RunFile::PlantRoundtripHgrm.name());
        roundtrip
            .write_hgrm(&hgrm)
            .map_err(|e| StackError::io(&hgrm, e))?;
        let hgrm = run_dir.join(RunFile::PlantComputeHgrm.name());
        compute
            .write_hgrm(&hgrm)
            .map_err(|e| StackError::io(&hgrm, e))?;
        let hlog = run_dir.join(RunFile::PlantRoundtripHlog.name());
        roundtrip
            .write_interval_log(&hlog, "plant-roundtrip")
            .map_err(|e| StackError::io(&hlog, e))?;
        write_json(&run_dir.join(RunFile::PlantSummary.name()), &report)?;
        Ok(report)
    }
}

/// A restarted plant resumes after the last episode of its log: the earlier report and
/// histograms are carried on, and an episode cut short by the crash is ended (as far as it
/// got) so that the next one starts. Returns the first episode to run (from 0) and the
/// transitions published so far.
fn resume(
    run_dir: &Path,
    ds: usize,
    da: usize,
    report: &mut PlantReport,
    policy: &mut PolicyDecisions<'_>,
    transitions: &TransitionPublisher,
) -> Result<(usize, usize), StackError> {
    let log_path = run_dir.join(RunFile::PlantLog.name());
    let (data, log) = crate::data::log::read_log_with_dims(&log_path, ds, da)?;
    if let Ok(Some(previous)) =
        read_json::<PlantReport>(&run_dir.join(RunFile::PlantSummary.name()))
    {
        *report = previous;
        replay(&mut policy.roundtrip, &report.roundtrip_histogram);
        replay(&mut policy.compute, &report.compute_histogram);
        policy.queries = report.queries;
        policy.answered = report.answered;
    }
    report.resumed += 1;
    report.completed = false;
    let published = data.len();
    let last_ended = log.episode_ends.iter().map(|(ep, _)| *ep).max();
    let last_seen = data.episodes().iter().copied().max();
    let mut log_file = TransitionLog::create_or_append(&log_path, ds, da)?;
    if let Some(cut) = last_seen.filter(|ep| last_ended.is_none_or(|e| *ep > e)) {
        let steps = data.episodes().iter().filter(|e| **e == cut).count() as u32;
        log_file.append_episode_end(cut, steps)?;
        log_file.sync()?;
        // The summary row is written before the log's episode end: a row means the
        // episode finished and only its end marker and event were lost with the crash.
        let finished = report
            .episodes
            .iter()
            .find(|r| r.episode == cut as usize + 1 && !r.cut);
        let end = match finished {
            Some(r) => EpisodeEvent::end(cut, steps, r.deadline_misses as u32, r.episode_return),
            None => EpisodeEvent::end(cut, steps, 0, 0.0),
        }
        .map_err(|source| StackError::NotSendable {
            what: "episode end",
            source,
        })?;
        transitions.send_episode_event(&end)?;
        let cut = cut as usize + 1;
        if finished.is_some() {
            eprintln!("plant: episode {cut} had finished; recorded its end");
        } else if !report.cut_episodes.contains(&cut) {
            eprintln!("plant: episode {cut} was cut short after {steps} transitions; ended it");
            report.cut_episodes.push(cut);
            report.episodes.push(EpisodeRecord {
                episode: cut,
                transitions: published,
                support_points: 0,
                vi_sweeps: 0,
                learner_seconds: 0.0,
                episode_return: 0.0,
                final_error_m: None,
                success: false,
                safe_fallbacks: 0,
                deadline_misses: 0,
                model_version: 0,
                cut: true,
                env_return: None,
            });
        }
    }
    let first_episode = [last_ended, last_seen]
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
    Ok((first_episode, published))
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
            return Err(StackError::StoppedWaiting {
                waiting_for: "the policy server",
            });
        }
        if started.elapsed().as_secs_f64() > timeout_s {
            return Err(StackError::NoPolicyModel { version, timeout_s });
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
            return Err(StackError::StoppedWaiting {
                waiting_for: "a model",
            });
        }
        if started.elapsed().as_secs_f64() > timeout_s {
            return Err(StackError::NoModel {
                wanted,
                latest,
                timeout_s,
            });
        }
        if !told && started.elapsed() > Duration::from_secs(2) {
            eprintln!("plant: waiting for model version {wanted} from the learner …");
            told = true;
        }
    }
}
