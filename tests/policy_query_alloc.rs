//! Hot-path rule of the policy server: once the model is installed and a few queries were
//! answered, answering a query — `wait_query`, `Controller::act`, `ActionReply::new`,
//! `send_reply` — allocates nothing on the server thread, with the single-start and the
//! multi-start search alike.
//!
//! The server thread mirrors the loop of `pvi::stack::policy_server` (which also polls the model
//! subscriber and records the compute time in an HDR histogram every query); those extras are
//! counted separately and must not allocate either. The client runs on the test thread and
//! checks every reply: status `Ok`, a finite 3-D action within the wheel-speed box, model
//! version 1.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use pvi::controller::{ActionSource, Controller, ControllerConfig};
use pvi::ipc::{
    ActionQuery, ActionReply, IpcConfig, IpcNode, PolicyClientPort, PolicyServerPort, ReplyStatus,
};
use pvi::latency::LatencyRecorder;
use pvi::policy::ActionBox;
use pvi::synthetic::robot_model;

#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::count_allocs;

const WARMUP: u64 = 100;
const MEASURED: u64 = 1000;
/// Queries per episode of the client's trajectory (step 0 resets the controller).
const EPISODE_STEPS: u64 = 100;

/// What the server thread saw during the measured phase.
#[derive(Debug, Default)]
struct ServerCounts {
    /// Queries answered.
    answered: u64,
    /// Allocations between waiting for a query and sending its reply (wait_query, reset,
    /// act, ActionReply::new, send_reply).
    query_path: u64,
    /// Allocations of the rest of the server's loop (model-subscriber polls, compute-time
    /// recording).
    loop_extras: u64,
    /// Answers that did not come from the policy.
    not_policy: u64,
}

/// One iteration of the policy server's loop, as `pvi::stack::policy_server` runs it.
struct Server {
    port: PolicyServerPort,
    models: pvi::ipc::ModelSubscriber,
    controller: Controller,
    recorder: LatencyRecorder,
    action: Vec<f64>,
    version: u64,
}

impl Server {
    /// Serves until `stop`, adding what it sees to `counts`.
    fn serve_until(&mut self, stop: &AtomicBool, counts: &mut ServerCounts) {
        while !stop.load(Ordering::Acquire) {
            // Between queries the real server looks for a new model.
            let ((), extra) = count_allocs(|| {
                let m = self.models.try_receive_latest().expect("model poll");
                assert!(m.is_none(), "nobody publishes models here");
            });
            counts.loop_extras += extra;
            let deadline = Some(Instant::now() + Duration::from_millis(5));
            let (query, allocs) = count_allocs(|| self.port.wait_query(deadline));
            counts.query_path += allocs;
            let Some(query) = query.expect("wait_query") else {
                continue;
            };
            let (pending, extra) = count_allocs(|| self.models.has_pending());
            counts.loop_extras += extra;
            assert!(!pending.expect("has_pending"));
            let ((source, compute_ns), allocs) = count_allocs(|| {
                let t0 = Instant::now();
                if query.step == 0 {
                    self.controller.reset_episode(query.state());
                }
                let decision =
                    self.controller
                        .act(query.state(), query.step as usize, &mut self.action);
                let status = match decision.source {
                    ActionSource::Policy => ReplyStatus::Ok,
                    ActionSource::Exploration => ReplyStatus::Exploring,
                    ActionSource::Safe => ReplyStatus::FallbackSafe,
                };
                let mut reply = ActionReply::new(query.seq, &self.action, status, self.version)
                    .expect("finite action");
                let compute_ns = t0.elapsed().as_nanos() as u64;
                reply.compute_ns = compute_ns;
                self.port.send_reply(&reply).expect("send_reply");
                (decision.source, compute_ns)
            });
            counts.query_path += allocs;
            let ((), extra) = count_allocs(|| self.recorder.record(compute_ns));
            counts.loop_extras += extra;
            counts.answered += 1;
            counts.not_policy += u64::from(source != ActionSource::Policy);
        }
    }
}

/// Sends the queries `from..from + n` of the trajectory and checks every reply; returns how
/// many arrived.
fn client_run(client: &mut PolicyClientPort, action_box: &ActionBox, from: u64, n: u64) -> u64 {
    let mut ok = 0;
    for i in from..from + n {
        let step = i % EPISODE_STEPS;
        let u = step as f64 / (EPISODE_STEPS - 1) as f64;
        let state = [u, 0.03 * (6.0 * u).sin(), 0.05 * (3.0 * u).sin()];
        let query = ActionQuery::new(0, &state)
            .expect("valid state")
            .with_position((i / EPISODE_STEPS) as u32, step as u32);
        client.send(query).expect("send");
        // Generous: a debug build's multi-start search takes milliseconds.
        let Some(r) = client
            .wait_reply(Instant::now() + Duration::from_secs(5))
            .expect("wait_reply")
        else {
            continue;
        };
        ok += 1;
        assert_eq!(r.status(), Some(ReplyStatus::Ok), "query {i}: {r:?}");
        assert_eq!(r.model_version, 1);
        let a = r.action();
        assert_eq!(a.len(), 3, "query {i}: {r:?}");
        for (k, v) in a.iter().enumerate() {
            assert!(
                v.is_finite() && *v >= action_box.lo[k] && *v <= action_box.hi[k],
                "query {i}: action {a:?} outside {action_box:?}"
            );
        }
    }
    ok
}

fn run(name: &str, multi_start: bool) {
    let prefix = format!("pvi-policy-alloc-test/{}-{name}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix);
    let model = robot_model(30, 250, 1);
    let action_box = model.policy.as_ref().expect("policy").action_box.clone();
    let stop = Arc::new(AtomicBool::new(false));
    let phase = Arc::new(Barrier::new(2));
    let server = {
        let (cfg, stop, phase, action_box) =
            (cfg.clone(), stop.clone(), phase.clone(), action_box.clone());
        std::thread::spawn(move || {
            let node = IpcNode::new(&cfg, "alloc-policy").expect("server node");
            let version = model.version;
            let config = ControllerConfig {
                multi_start,
                ..Default::default()
            };
            let mut controller = Controller::new(3, action_box.clone(), config, 5);
            controller.set_model(model).expect("set_model");
            let mut server = Server {
                port: node.policy_server().expect("server port"),
                models: node.model_subscriber().expect("model subscriber"),
                controller,
                recorder: LatencyRecorder::new(),
                action: vec![0.0; action_box.dim()],
                version,
            };
            phase.wait(); // ports exist
            server.serve_until(&stop, &mut ServerCounts::default()); // warm-up
            phase.wait(); // warm-up over
            stop.store(false, Ordering::Release);
            phase.wait(); // measured phase starts
            let mut counts = ServerCounts::default();
            server.serve_until(&stop, &mut counts);
            counts
        })
    };

    let node = IpcNode::new(&cfg, "alloc-plant").expect("client node");
    let mut client = node.policy_client().expect("client port");
    phase.wait();
    let warm = client_run(&mut client, &action_box, 0, WARMUP);
    assert_eq!(warm, WARMUP, "warm-up answered {warm}/{WARMUP}");
    stop.store(true, Ordering::Release);
    phase.wait();
    phase.wait();
    let (ok, client_allocs) =
        count_allocs(|| client_run(&mut client, &action_box, WARMUP, MEASURED));
    stop.store(true, Ordering::Release);
    let counts = server.join().expect("server thread");
    println!(
        "{name} (multi_start {multi_start}): {ok}/{MEASURED} replies; server: {} answered, \
         query-path allocations {}, loop-extra allocations {}, non-policy answers {}; \
         client allocations {client_allocs}",
        counts.answered, counts.query_path, counts.loop_extras, counts.not_policy
    );
    assert_eq!(ok, MEASURED, "all measured queries must be answered");
    assert_eq!(counts.answered, MEASURED);
    assert_eq!(counts.not_policy, 0);
    assert_eq!(
        counts.query_path, 0,
        "{name}: the query path allocated {} times in {MEASURED} queries",
        counts.query_path
    );
    assert_eq!(
        counts.loop_extras, 0,
        "{name}: model polls / compute recording allocated {} times",
        counts.loop_extras
    );
}

#[test]
fn policy_query_path_allocates_nothing_single_start() {
    run("single-start", false);
}

#[test]
fn policy_query_path_allocates_nothing_multi_start() {
    run("multi-start", true);
}

#[test]
fn the_counter_sees_allocations() {
    let ((), n) = count_allocs(|| {
        std::hint::black_box(vec![1u8; 64]);
    });
    assert_eq!(n, 1);
}
