//! `pvi latency`: the policy query round trip over the stack's own transport against a bare
//! echo over the same transport, measured in one run on the user's machine.
//!
//! The probe (the plant's side) spawns one server process that holds the policy (the run
//! folder's model, or a synthetic robot model of the config's size) and serves the stack's
//! policy boards. Queries alternate one by one between the two kinds: a query of an even
//! `episode` is echoed (the reply carries the last action, same payload), one of an odd
//! `episode` is answered by the controller as the policy server does. Both kinds cross the same
//! processes, boards, wake-ups and wait strategy, so their difference is what the policy adds.

use crate::controller::{ActionSource, Controller, ControllerConfig, Decision};
use crate::ipc::{
    cleanup_stale_nodes, ActionQuery, ActionReply, IpcConfig, IpcNode, PolicyClientPort,
    ReplyStatus, WaitStrategy,
};
use crate::latency::{LatencyRecorder, LatencySummary};
use crate::learn::RunConfig;
use crate::model::LearnedModel;
use serde::Serialize;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Queries of each kind sent before recording starts.
const WARMUP: u64 = 200;
/// Longest wait for one reply; a query not answered by then counts as missed.
const REPLY_TIMEOUT: Duration = Duration::from_secs(1);
/// Seed of the synthetic model and of the controller's exploration.
const SEED: u64 = 7;

/// The model the probe's server answers with.
pub struct ProbeModel {
    /// The model (with a policy).
    pub model: LearnedModel,
    /// Where it came from, for the report.
    pub source: String,
}

/// The model of a probe: `run_dir`'s `model.json`, or a synthetic robot model with the config's
/// support-point cap and as many transitions as the config's episodes collect.
pub fn probe_model(config: &RunConfig, run_dir: Option<&Path>) -> Result<ProbeModel, BoxError> {
    match run_dir {
        Some(dir) => {
            let path = dir.join("model.json");
            let model =
                LearnedModel::load_json(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            if model.policy.is_none() {
                return Err(format!(
                    "{}: the model has dynamics but no policy (value function)",
                    path.display()
                )
                .into());
            }
            Ok(ProbeModel {
                model,
                source: path.display().to_string(),
            })
        }
        None => {
            let points = config.learner.support.max_points;
            let transitions = (config.episodes.count * config.task().decisions)
                .clamp(1, super::check::MAX_LEARNER_TRANSITIONS);
            Ok(ProbeModel {
                model: crate::synthetic::robot_model(transitions, points, SEED),
                source: format!(
                    "synthetic robot model ({transitions} transitions, {points} support points)"
                ),
            })
        }
    }
}

/// Where the probe's episodes start: the midpoint of the first two support points of the first
/// stage (inside the region the model was learned on).
fn probe_start(model: &LearnedModel) -> Result<Vec<f64>, BoxError> {
    let policy = model.policy.as_ref().ok_or("the model has no policy")?;
    let value = policy
        .plan
        .stages()
        .first()
        .ok_or("the model's plan has no value function")?;
    let n = value.len();
    if n == 0 {
        return Err("the model's value function has no support points".into());
    }
    let (a, b) = (value.support_point(0), value.support_point(1 % n));
    Ok(a.iter().zip(b).map(|(x, y)| 0.5 * (x + y)).collect())
}

/// The states of the probe's policy queries: episodes from one start that follow the model's
/// own prediction for each action answered (plus a small fixed offset, as a plant's noise
/// would), so the policy's queries land where a plant driven by it would; a policy that
/// prepares the next decision ([`crate::controller::LookaheadConfig`]) sees its predictions
/// come true as on the plant.
struct ProbePath<'m> {
    model: &'m LearnedModel,
    start: Vec<f64>,
    state: Vec<f64>,
    workspace: crate::dynamics::DynamicsWorkspace,
    mean: Vec<f64>,
    var: Vec<f64>,
    tick: usize,
}

impl<'m> ProbePath<'m> {
    fn new(model: &'m LearnedModel, start: &[f64]) -> Self {
        let n = start.len();
        Self {
            model,
            start: start.to_vec(),
            state: start.to_vec(),
            workspace: model.dynamics.workspace(),
            mean: vec![0.0; n],
            var: vec![0.0; n],
            tick: 0,
        }
    }

    fn state(&self) -> &[f64] {
        &self.state
    }

    /// Back to the start (a new episode).
    fn restart(&mut self) {
        self.state.copy_from_slice(&self.start);
    }

    /// The next state after `action` (none: the query went unanswered, the state stays).
    fn advance(&mut self, action: Option<&[f64]>) {
        let Some(action) = action else {
            return;
        };
        let dynamics = &self.model.dynamics;
        if action.len() != dynamics.action_dim() {
            return;
        }
        dynamics.predict(
            &self.state,
            action,
            &mut self.workspace,
            &mut self.mean,
            &mut self.var,
        );
        if self.mean.iter().any(|m| !m.is_finite()) {
            return self.restart();
        }
        self.tick += 1;
        for (i, (s, m)) in self.state.iter_mut().zip(&self.mean).enumerate() {
            // ±1e-3 of the entry's predicted standard deviation, at least ±1e-4.
            let sign = if (self.tick + i).is_multiple_of(2) {
                1.0
            } else {
                -1.0
            };
            *s = m + sign * 1e-3 * self.var[i].sqrt().max(0.1);
        }
    }
}

/// The probe server's two answers: the bare echo and the policy's, as the policy server gives
/// it (also used by `bench/ipc_roundtrip.rs`). Allocation-free per query.
pub struct Responder {
    controller: Controller,
    action: Vec<f64>,
    version: u64,
}

impl Responder {
    /// A responder with `model` (it must have a policy) and the policy settings `config`.
    pub fn new(model: LearnedModel, config: ControllerConfig, seed: u64) -> Result<Self, BoxError> {
        let version = model.version;
        let policy = model.policy.as_ref().ok_or("the model has no policy")?;
        let action_box = policy.action_box.clone();
        let state_dim = policy.plan.stages().first().map_or(0, |v| v.state_dim());
        let action = vec![0.0; action_box.dim()];
        let mut controller = Controller::new(state_dim, action_box, config, seed);
        controller.set_model(model)?;
        Ok(Self {
            controller,
            action,
            version,
        })
    }

    /// The echo: the last action sent (the payload of a policy reply), status `Ok`.
    pub fn echo(&self, q: &ActionQuery) -> ActionReply {
        self.reply(q.seq, ReplyStatus::Ok)
    }

    /// The policy's answer, as the policy server gives it (a new episode at step 0, then
    /// `Controller::act`), and what the controller did.
    pub fn policy(&mut self, q: &ActionQuery) -> (ActionReply, Decision) {
        if q.step == 0 {
            self.controller.reset_episode(q.state());
        }
        let decision = self
            .controller
            .act(q.state(), q.step as usize, &mut self.action);
        let status = match decision.source {
            ActionSource::Policy => ReplyStatus::Ok,
            ActionSource::Exploration => ReplyStatus::Exploring,
            ActionSource::Safe => ReplyStatus::FallbackSafe,
        };
        (self.reply(q.seq, status), decision)
    }

    /// The search ahead the last policy answer left
    /// ([`Controller::think_ahead_after_reply`]): call it once the reply is out.
    pub fn think_ahead_after_reply(&mut self) {
        self.controller.think_ahead_after_reply();
    }

    fn reply(&self, seq: u64, status: ReplyStatus) -> ActionReply {
        reply_or_safe(seq, &self.action, status, self.version)
    }
}

/// The reply `(seq, action, status, version)`, or the safe fallback (a zero action) if
/// `action` cannot be sent (not finite, or too long).
pub fn reply_or_safe(seq: u64, action: &[f64], status: ReplyStatus, version: u64) -> ActionReply {
    ActionReply::new(seq, action, status, version).unwrap_or_else(|_| {
        ActionReply::new(seq, &[0.0], ReplyStatus::FallbackSafe, version)
            .unwrap_or_else(|_| unreachable!("a constant finite action is valid"))
    })
}

/// Server side: serves the policy boards under `prefix` until stdin closes (the probe's
/// child process). Prints `READY` once the boards are announced.
pub fn serve(
    config: &RunConfig,
    run_dir: Option<&Path>,
    prefix: &str,
    wait: WaitStrategy,
) -> Result<(), BoxError> {
    let ProbeModel { model, .. } = probe_model(config, run_dir)?;
    let mut responder = Responder::new(model, config.policy.clone(), SEED)?;
    let node = IpcNode::new(
        &IpcConfig::with_prefix(prefix).with_wait(wait),
        "latency-server",
    )?;
    let mut port = node.policy_server_with(wait)?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut sink = Vec::new();
            let _ = std::io::stdin().read_to_end(&mut sink);
            stop.store(true, Ordering::Relaxed);
        });
    }
    println!("READY");
    std::io::stdout().flush()?;
    while !stop.load(Ordering::Relaxed) {
        let served = port.serve(
            Some(Instant::now() + Duration::from_millis(50)),
            |q: &ActionQuery| {
                if q.episode.is_multiple_of(2) {
                    responder.echo(q)
                } else {
                    responder.policy(q).0
                }
            },
        )?;
        // As the policy server: the next decision's search once the reply is out (an echo
        // leaves none).
        if served.is_some() {
            responder.think_ahead_after_reply();
        }
    }
    Ok(())
}

/// What to measure.
#[derive(Debug, Clone)]
pub struct ProbeOptions {
    /// Recorded queries of each kind.
    pub queries: u64,
    /// Query rate (both kinds together), Hz.
    pub rate_hz: f64,
    /// Wait strategy of both sides.
    pub wait: WaitStrategy,
}

/// Signed differences policy − echo at each percentile, ns.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Difference {
    /// At the median.
    pub p50_ns: i64,
    /// At the 90th percentile.
    pub p90_ns: i64,
    /// At the 99th percentile.
    pub p99_ns: i64,
    /// At the 99.9th percentile.
    pub p999_ns: i64,
    /// Of the largest samples.
    pub max_ns: i64,
}

impl Difference {
    fn between(policy: &LatencySummary, echo: &LatencySummary) -> Self {
        let d = |a: u64, b: u64| a as i64 - b as i64;
        Self {
            p50_ns: d(policy.p50_ns, echo.p50_ns),
            p90_ns: d(policy.p90_ns, echo.p90_ns),
            p99_ns: d(policy.p99_ns, echo.p99_ns),
            p999_ns: d(policy.p999_ns, echo.p999_ns),
            max_ns: d(policy.max_ns, echo.max_ns),
        }
    }
}

/// The figures of one probe (`pvi latency --json`).
#[derive(Debug, Clone, Serialize)]
pub struct ProbeReport {
    /// The model served.
    pub model: String,
    /// Recorded queries asked of each kind.
    pub queries: u64,
    /// Query rate, Hz.
    pub rate_hz: f64,
    /// Wait strategy of both sides.
    pub wait: String,
    /// Round trip of the echoed queries.
    pub echo: LatencySummary,
    /// Round trip of the policy queries.
    pub policy: LatencySummary,
    /// Policy − echo round trip at each percentile.
    pub difference: Difference,
    /// Server compute time of the policy queries (`compute_ns` of the replies).
    pub compute: LatencySummary,
    /// Echo queries with no reply within 1 s.
    pub echo_missed: u64,
    /// Policy queries with no reply within 1 s.
    pub policy_missed: u64,
    /// Policy replies that were not `Ok` (exploration or the safe fallback).
    pub policy_not_ok: u64,
    /// Load averages (1, 5, 15 min) at the start and at the end, "?" off Linux.
    pub load_average: [String; 2],
}

/// The server child; closing its stdin stops it, and dropping the guard waits for it (and kills
/// it if it does not stop within 3 s).
struct ServerChild(Option<Child>);

impl Drop for ServerChild {
    fn drop(&mut self) {
        if let Some(child) = self.0.take() {
            stop_child(child);
        }
    }
}

/// Stops a server child started with a piped stdin: closes its stdin (its signal to stop),
/// waits up to 3 s for it to exit, then kills it.
pub fn stop_child(mut child: Child) {
    drop(child.stdin.take());
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return,
            Ok(None) if t0.elapsed() < Duration::from_secs(3) => {
                std::thread::sleep(Duration::from_millis(5))
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return;
            }
        }
    }
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".to_string())
}

/// Runs the probe: spawns `server` (a command that runs [`serve`] on the same model, with the
/// prefix and wait given as its last arguments `--prefix P --wait W`), alternates echo and
/// policy queries, and returns the figures; `stop` set (a signal) ends it with an error, the
/// server stopped.
pub fn run_probe(
    config: &RunConfig,
    model: &ProbeModel,
    options: &ProbeOptions,
    mut server: Command,
    stop: &AtomicBool,
) -> Result<ProbeReport, BoxError> {
    if options.queries == 0 {
        return Err("--queries must be at least 1".into());
    }
    if !(options.rate_hz > 0.0 && options.rate_hz.is_finite()) {
        return Err(format!(
            "--rate must be a positive number of Hz, not {}",
            options.rate_hz
        )
        .into());
    }
    let start = probe_start(&model.model)?;
    let prefix = format!("pvi-latency/{}", std::process::id());
    let ipc = IpcConfig::with_prefix(prefix.clone()).with_wait(options.wait);
    let _ = cleanup_stale_nodes(&ipc);
    let node = IpcNode::new(&ipc, "latency-probe")?;
    let load_start = loadavg();
    let mut child = server
        .args(["--prefix", &prefix, "--wait", &options.wait.to_string()])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let stdout = child.stdout.take().ok_or("server stdout missing")?;
    let _guard = ServerChild(Some(child));
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    if line.trim() != "READY" {
        return Err(format!(
            "the server process did not start (it said {:?})",
            line.trim()
        )
        .into());
    }
    let t0 = Instant::now();
    let mut port: PolicyClientPort = loop {
        match node.policy_client_with(options.wait) {
            Ok(p) => break p,
            Err(e) if t0.elapsed() > Duration::from_secs(10) => return Err(e.into()),
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    };
    let decisions = config.task().decisions.max(1) as u64;
    let mut path = ProbePath::new(&model.model, &start);
    let position = |i: u64| -> (u32, u32) {
        let n = i / 2;
        if i.is_multiple_of(2) {
            (0, 0)
        } else {
            ((1 + 2 * (n / decisions)) as u32, (n % decisions) as u32)
        }
    };
    // Connection: until the server answers.
    let t_connect = Instant::now();
    loop {
        port.send(ActionQuery::new(0, &start)?.with_position(0, 0))?;
        if port
            .wait_reply(Instant::now() + Duration::from_millis(20))?
            .is_some()
        {
            break;
        }
        if t_connect.elapsed() > Duration::from_secs(5) {
            return Err("the server process never answered".into());
        }
    }
    let mut echo = LatencyRecorder::new();
    let mut policy = LatencyRecorder::new();
    let mut compute = LatencyRecorder::new();
    let (mut echo_missed, mut policy_missed, mut policy_not_ok) = (0, 0, 0);
    let period = Duration::from_secs_f64(1.0 / options.rate_hz);
    let total = 2 * (WARMUP + options.queries);
    let start = Instant::now();
    for i in 0..total {
        if stop.load(Ordering::Relaxed) {
            return Err("interrupted".into());
        }
        let tick = start + period.mul_f64(i as f64);
        let now = Instant::now();
        if tick > now {
            std::thread::sleep(tick - now);
        }
        let (episode, step) = position(i);
        let is_policy = i % 2 == 1;
        if is_policy && step == 0 {
            path.restart();
        }
        let q = ActionQuery::new(0, path.state())?.with_position(episode, step);
        let sent = Instant::now();
        let seq = port.send(q)?;
        let reply = port.wait_reply(sent + REPLY_TIMEOUT)?;
        let dt = sent.elapsed().as_nanos() as u64;
        if is_policy {
            path.advance(reply.as_ref().filter(|r| r.seq == seq).map(|r| r.action()));
        }
        if i < 2 * WARMUP {
            continue;
        }
        match reply.filter(|r| r.seq == seq) {
            Some(r) if is_policy => {
                policy.record(dt.max(1));
                compute.record(r.compute_ns.max(1));
                if r.status() != Some(ReplyStatus::Ok) {
                    policy_not_ok += 1;
                }
            }
            Some(_) => echo.record(dt.max(1)),
            None if is_policy => policy_missed += 1,
            None => echo_missed += 1,
        }
    }
    let (echo, policy, compute) = (echo.summary(), policy.summary(), compute.summary());
    Ok(ProbeReport {
        model: model.source.clone(),
        queries: options.queries,
        rate_hz: options.rate_hz,
        wait: options.wait.to_string(),
        difference: Difference::between(&policy, &echo),
        echo,
        policy,
        compute,
        echo_missed,
        policy_missed,
        policy_not_ok,
        load_average: [load_start, loadavg()],
    })
}

/// The report as the tables `pvi latency` prints (µs).
pub fn format_report(r: &ProbeReport) -> String {
    let us = |ns: u64| ns as f64 / 1000.0;
    let sus = |ns: i64| ns as f64 / 1000.0;
    let mut out = format!(
        "pvi latency: {} queries of each kind at {} Hz, alternating, wait {}; model: {}\n\
         load average at start {}, at end {}\n\n\
         {:<22} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>6}\n",
        r.queries,
        r.rate_hz,
        r.wait,
        r.model,
        r.load_average[0],
        r.load_average[1],
        "µs",
        "count",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max",
        "missed"
    );
    let row = |name: &str, s: &LatencySummary, missed: String| {
        format!(
            "{:<22} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>9.1} {:>6}\n",
            name,
            s.count,
            us(s.p50_ns),
            us(s.p90_ns),
            us(s.p99_ns),
            us(s.p999_ns),
            us(s.max_ns),
            missed
        )
    };
    out += &row("echo round trip", &r.echo, r.echo_missed.to_string());
    out += &row("policy round trip", &r.policy, r.policy_missed.to_string());
    let d = &r.difference;
    out += &format!(
        "{:<22} {:>7} {:>+9.1} {:>+9.1} {:>+9.1} {:>+9.1} {:>+9.1}\n",
        "policy − echo",
        "",
        sus(d.p50_ns),
        sus(d.p90_ns),
        sus(d.p99_ns),
        sus(d.p999_ns),
        sus(d.max_ns)
    );
    out += &row("policy compute", &r.compute, "-".to_string());
    out += "\nround trip = query sent .. reply read, in this process; compute = the server's own time\n\
            per policy query; missed = no reply within 1 s";
    if r.policy_not_ok > 0 {
        out += &format!(
            "\n{} policy replies were not Ok (exploration or the safe action)",
            r.policy_not_ok
        );
    }
    out
}
