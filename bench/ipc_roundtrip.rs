//! Round-trip latency of an action query between two processes over iceoryx2.
//!
//! The bench process plays the plant; it spawns itself (`--child`) as the policy server. At a
//! fixed rate (absolute `Instant` deadlines: sleep until the tick, then send) it sends
//! `ActionQuery`s and waits for the `ActionReply`, recording every round trip in an HDR histogram,
//! for each transport and wait strategy:
//!
//! - `board`: the stack's own ports ([`pvi::ipc::PolicyClientPort`] / [`pvi::ipc::PolicyServerPort`],
//!   two blackboards plus wake events);
//! - `pubsub`: two publish-subscribe services plus wake events (bare iceoryx2);
//! - `reqresp`: iceoryx2 request-response (client / server / active request) plus wake events.
//!
//! The server's work is a closure `FnMut(&ActionQuery) -> ActionReply` ([`bare_compute`] by
//! default; `--compute-ns N` busy-waits N ns per query); a real policy computation can be
//! plugged into [`run_server`] and compared with the bare floor in the same run.
//!
//! ```text
//! cargo bench --bench ipc_roundtrip -- [--queries N] [--rate-hz HZ] [--warmup N]
//!     [--transports board,pubsub,reqresp] [--strategies busyspin,spinthenblock,block]
//!     [--spin-ns NS] [--compute-ns NS]
//! ```

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::ServiceName;
use pvi::ipc::services::{open_wake_listener, open_wake_notifier};
use pvi::ipc::wait::{wait_until, Svc, DEFAULT_SPIN_NS};
use pvi::ipc::{
    ActionQuery, ActionReply, IpcConfig, IpcError, IpcNode, PolicyClientPort, PolicyServerPort,
    ReplyStatus, WaitStrategy,
};

type BoxError = Box<dyn std::error::Error>;

/// Transport under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Transport {
    Board,
    PubSub,
    ReqResp,
}

impl Transport {
    fn parse(s: &str) -> Result<Self, BoxError> {
        match s {
            "board" => Ok(Self::Board),
            "pubsub" => Ok(Self::PubSub),
            "reqresp" => Ok(Self::ReqResp),
            other => Err(format!("unknown transport {other:?} (board, pubsub, reqresp)").into()),
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::Board => "board",
            Self::PubSub => "pubsub",
            Self::ReqResp => "reqresp",
        }
    }
}

/// The bare server computation: echoes the first state components as the action.
fn bare_compute(q: &ActionQuery) -> ActionReply {
    let s = q.state();
    let a = [s[0], s.get(1).copied().unwrap_or(0.0)];
    ActionReply::new(q.seq, &a, ReplyStatus::Ok, 1).unwrap_or_else(|_| fallback_reply(q.seq))
}

/// The reply sent when a computation produced nothing usable.
fn fallback_reply(seq: u64) -> ActionReply {
    match ActionReply::new(seq, &[0.0], ReplyStatus::FallbackSafe, 0) {
        Ok(r) => r,
        Err(_) => unreachable!("a constant finite action is valid"),
    }
}

/// Busy-waits `ns` nanoseconds, then runs [`bare_compute`] (a stand-in for a policy search).
fn spinning_compute(ns: u64) -> impl FnMut(&ActionQuery) -> ActionReply {
    move |q| {
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_nanos(ns) {
            std::hint::spin_loop();
        }
        bare_compute(q)
    }
}

fn svc_name(name: &str) -> Result<ServiceName, BoxError> {
    ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}").into())
}

fn ipc_err(service: &str, what: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Send {
        service: service.to_string(),
        detail: format!("{what}: {e:?}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Plant side

/// Publish-subscribe client (bare iceoryx2).
struct PubSubClient {
    publisher: Publisher<Svc, ActionQuery, ()>,
    subscriber: Subscriber<Svc, ActionReply, ()>,
    wake: Notifier<Svc>,
    listener: Option<Listener<Svc>>,
    wait: WaitStrategy,
    wake_name: String,
    name: String,
}

/// Request-response client (bare iceoryx2).
struct ReqRespClient {
    client: Client<Svc, ActionQuery, (), ActionReply, ()>,
    wake: Notifier<Svc>,
    listener: Option<Listener<Svc>>,
    wait: WaitStrategy,
    wake_name: String,
    name: String,
}

// One instance per run: the size difference between the variants does not matter.
#[allow(clippy::large_enum_variant)]
enum PlantSide {
    Board(PolicyClientPort),
    PubSub(PubSubClient),
    ReqResp(ReqRespClient),
}

impl PlantSide {
    fn new(node: &IpcNode, transport: Transport, wait: WaitStrategy) -> Result<Self, BoxError> {
        let n = node.names().clone();
        Ok(match transport {
            Transport::Board => Self::Board(node.policy_client_with(wait)?),
            Transport::PubSub => {
                let q = open_query_pubsub(node, &n.policy_query_pubsub)?;
                let r = open_reply_pubsub(node, &n.policy_reply_pubsub)?;
                Self::PubSub(PubSubClient {
                    publisher: q.publisher_builder().create()?,
                    subscriber: r.subscriber_builder().create()?,
                    wake: open_wake_notifier(node, &n.policy_query_wake)?,
                    listener: open_wake_listener(node, &n.policy_reply_wake, wait)?,
                    wait,
                    wake_name: n.policy_reply_wake.clone(),
                    name: n.policy_query_pubsub.clone(),
                })
            }
            Transport::ReqResp => {
                let s = open_rpc(node, &n.policy_rpc)?;
                Self::ReqResp(ReqRespClient {
                    client: s.client_builder().create()?,
                    wake: open_wake_notifier(node, &n.policy_query_wake)?,
                    listener: open_wake_listener(node, &n.policy_reply_wake, wait)?,
                    wait,
                    wake_name: n.policy_reply_wake.clone(),
                    name: n.policy_rpc.clone(),
                })
            }
        })
    }

    /// One query and its reply; `None` if no reply arrived before `deadline`.
    fn round_trip(
        &mut self,
        query: ActionQuery,
        deadline: Instant,
    ) -> Result<Option<ActionReply>, IpcError> {
        match self {
            Self::Board(port) => {
                port.send(query)?;
                port.wait_reply(deadline)
            }
            Self::PubSub(c) => {
                let seq = query.seq;
                let sample = c
                    .publisher
                    .loan_uninit()
                    .map_err(|e| ipc_err(&c.name, "loan", e))?;
                sample
                    .write_payload(query)
                    .send()
                    .map_err(|e| ipc_err(&c.name, "send", e))?;
                c.wake.notify().map_err(|e| ipc_err(&c.name, "notify", e))?;
                let sub = &c.subscriber;
                let name = &c.name;
                wait_until(
                    c.wait,
                    c.listener.as_ref(),
                    &c.wake_name,
                    Some(deadline),
                    || {
                        while let Some(s) =
                            sub.receive().map_err(|e| ipc_err(name, "receive", e))?
                        {
                            if s.payload().seq == seq {
                                return Ok(Some(*s.payload()));
                            }
                        }
                        Ok(None)
                    },
                )
            }
            Self::ReqResp(c) => {
                let req = c
                    .client
                    .loan_uninit()
                    .map_err(|e| ipc_err(&c.name, "loan", e))?;
                let pending: PendingResponse<Svc, ActionQuery, (), ActionReply, ()> = req
                    .write_payload(query)
                    .send()
                    .map_err(|e| ipc_err(&c.name, "send", e))?;
                c.wake.notify().map_err(|e| ipc_err(&c.name, "notify", e))?;
                let name = &c.name;
                wait_until(
                    c.wait,
                    c.listener.as_ref(),
                    &c.wake_name,
                    Some(deadline),
                    || match pending.receive().map_err(|e| ipc_err(name, "receive", e))? {
                        Some(r) => Ok(Some(*r.payload())),
                        None => Ok(None),
                    },
                )
            }
        }
    }
}

type QueryPubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, ActionQuery, ()>;
type ReplyPubSub =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, ActionReply, ()>;
type Rpc = iceoryx2::service::port_factory::request_response::PortFactory<
    Svc,
    ActionQuery,
    (),
    ActionReply,
    (),
>;

fn open_query_pubsub(node: &IpcNode, name: &str) -> Result<QueryPubSub, BoxError> {
    Ok(node
        .node()
        .service_builder(&svc_name(name)?)
        .publish_subscribe::<ActionQuery>()
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .open_or_create()?)
}

fn open_reply_pubsub(node: &IpcNode, name: &str) -> Result<ReplyPubSub, BoxError> {
    Ok(node
        .node()
        .service_builder(&svc_name(name)?)
        .publish_subscribe::<ActionReply>()
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .open_or_create()?)
}

fn open_rpc(node: &IpcNode, name: &str) -> Result<Rpc, BoxError> {
    Ok(node
        .node()
        .service_builder(&svc_name(name)?)
        .request_response::<ActionQuery, ActionReply>()
        .open_or_create()?)
}

// ---------------------------------------------------------------------------------------------
// Policy-server side

/// Serves queries with `compute` until `stop` is set, on the given transport and strategy.
///
/// This is the hook for comparing a real policy computation with the bare floor: pass the
/// policy's `FnMut(&ActionQuery) -> ActionReply` instead of [`bare_compute`].
fn run_server<F: FnMut(&ActionQuery) -> ActionReply>(
    node: &IpcNode,
    transport: Transport,
    wait: WaitStrategy,
    stop: &AtomicBool,
    ready: impl FnOnce(),
    mut compute: F,
) -> Result<u64, BoxError> {
    let n = node.names().clone();
    let slice = Duration::from_millis(50);
    let mut served = 0u64;
    match transport {
        Transport::Board => {
            let mut port: PolicyServerPort = node.policy_server_with(wait)?;
            ready();
            while !stop.load(Ordering::Relaxed) {
                if port
                    .serve(Some(Instant::now() + slice), &mut compute)?
                    .is_some()
                {
                    served += 1;
                }
            }
        }
        Transport::PubSub => {
            let q = open_query_pubsub(node, &n.policy_query_pubsub)?;
            let r = open_reply_pubsub(node, &n.policy_reply_pubsub)?;
            let sub = q.subscriber_builder().create()?;
            let publisher = r.publisher_builder().create()?;
            let wake = open_wake_notifier(node, &n.policy_reply_wake)?;
            let listener = open_wake_listener(node, &n.policy_query_wake, wait)?;
            ready();
            while !stop.load(Ordering::Relaxed) {
                let got = wait_until(
                    wait,
                    listener.as_ref(),
                    &n.policy_query_wake,
                    Some(Instant::now() + slice),
                    || {
                        let mut newest = None;
                        while let Some(s) = sub
                            .receive()
                            .map_err(|e| ipc_err(&n.policy_query_pubsub, "receive", e))?
                        {
                            newest = Some(*s.payload());
                        }
                        Ok(newest)
                    },
                )?;
                if let Some(query) = got {
                    let t0 = Instant::now();
                    let mut reply = compute(&query);
                    reply.compute_ns = t0.elapsed().as_nanos() as u64;
                    reply.seq = query.seq;
                    publisher.loan_uninit()?.write_payload(reply).send()?;
                    wake.notify()?;
                    served += 1;
                }
            }
        }
        Transport::ReqResp => {
            let s = open_rpc(node, &n.policy_rpc)?;
            let server: Server<Svc, ActionQuery, (), ActionReply, ()> =
                s.server_builder().create()?;
            let wake = open_wake_notifier(node, &n.policy_reply_wake)?;
            let listener = open_wake_listener(node, &n.policy_query_wake, wait)?;
            ready();
            while !stop.load(Ordering::Relaxed) {
                let got = wait_until(
                    wait,
                    listener.as_ref(),
                    &n.policy_query_wake,
                    Some(Instant::now() + slice),
                    || {
                        server
                            .receive()
                            .map_err(|e| ipc_err(&n.policy_rpc, "receive", e))
                    },
                )?;
                if let Some(active) = got {
                    let query = *active.payload();
                    let t0 = Instant::now();
                    let mut reply = compute(&query);
                    reply.compute_ns = t0.elapsed().as_nanos() as u64;
                    reply.seq = query.seq;
                    active.loan_uninit()?.write_payload(reply).send()?;
                    drop(active);
                    wake.notify()?;
                    served += 1;
                }
            }
        }
    }
    Ok(served)
}

/// Child mode: serve until the parent closes our stdin.
fn child_main(args: &Args) -> Result<(), BoxError> {
    let cfg = IpcConfig::with_prefix(args.prefix.clone()).with_wait(args.child_strategy);
    let node = IpcNode::new(&cfg, "bench-policy")?;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut sink = Vec::new();
            let _ = std::io::stdin().read_to_end(&mut sink);
            stop.store(true, Ordering::Relaxed);
        });
    }
    let ready = || {
        println!("READY");
        let _ = std::io::stdout().flush();
    };
    let served = if args.compute_ns > 0 {
        run_server(
            &node,
            args.child_transport,
            args.child_strategy,
            &stop,
            ready,
            spinning_compute(args.compute_ns),
        )?
    } else {
        run_server(
            &node,
            args.child_transport,
            args.child_strategy,
            &stop,
            ready,
            bare_compute,
        )?
    };
    eprintln!("child served {served} queries");
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Parent

struct Args {
    child: bool,
    queries: u64,
    warmup: u64,
    rate_hz: f64,
    transports: Vec<Transport>,
    strategies: Vec<WaitStrategy>,
    compute_ns: u64,
    prefix: String,
    child_transport: Transport,
    child_strategy: WaitStrategy,
}

fn parse_args() -> Result<Args, BoxError> {
    let mut a = Args {
        child: false,
        queries: 20_000,
        warmup: 500,
        rate_hz: 1000.0,
        transports: vec![Transport::Board, Transport::PubSub, Transport::ReqResp],
        strategies: Vec::new(),
        compute_ns: 0,
        prefix: String::new(),
        child_transport: Transport::Board,
        child_strategy: WaitStrategy::Block,
    };
    let mut spin_ns = DEFAULT_SPIN_NS;
    let mut strategy_names: Vec<String> =
        vec!["busyspin".into(), "spinthenblock".into(), "block".into()];
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut val = || it.next().ok_or_else(|| format!("{arg} needs a value"));
        match arg.as_str() {
            "--child" => a.child = true,
            "--queries" => a.queries = val()?.parse()?,
            "--warmup" => a.warmup = val()?.parse()?,
            "--rate-hz" => a.rate_hz = val()?.parse()?,
            "--compute-ns" => a.compute_ns = val()?.parse()?,
            "--spin-ns" => spin_ns = val()?.parse()?,
            "--prefix" => a.prefix = val()?,
            "--transport" => a.child_transport = Transport::parse(&val()?)?,
            "--strategy" => a.child_strategy = val()?.parse()?,
            "--transports" => {
                a.transports = val()?
                    .split(',')
                    .map(Transport::parse)
                    .collect::<Result<_, _>>()?
            }
            "--strategies" => strategy_names = val()?.split(',').map(str::to_string).collect(),
            // Passed by `cargo bench`.
            "--bench" => {}
            other => return Err(format!("unknown argument {other:?}").into()),
        }
    }
    for s in strategy_names {
        let parsed: WaitStrategy = if s == "spinthenblock" {
            WaitStrategy::SpinThenBlock { spin_ns }
        } else {
            s.parse()?
        };
        a.strategies.push(parsed);
    }
    if !(a.rate_hz > 0.0 && a.rate_hz.is_finite()) {
        return Err("--rate-hz must be positive".into());
    }
    Ok(a)
}

/// User + system CPU time of a process, from `/proc/<pid>/stat` (Linux), in clock ticks.
fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After the command: state is field 3 (index 0 here); utime 14 → 11, stime 15 → 12.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

const CLOCK_TICKS_PER_S: f64 = 100.0;

struct Outcome {
    rtt: Histogram<u64>,
    compute: Histogram<u64>,
    lateness: Histogram<u64>,
    misses: u64,
    parent_cpu: Option<f64>,
    child_cpu: Option<f64>,
}

fn spawn_child(
    prefix: &str,
    transport: Transport,
    wait: WaitStrategy,
    compute_ns: u64,
) -> Result<Child, BoxError> {
    // `/proc/self/exe` still names this binary if `cargo` re-links the file meanwhile (the
    // target directory is shared); elsewhere fall back to the path.
    let proc_exe = std::path::PathBuf::from("/proc/self/exe");
    let exe = if proc_exe.exists() {
        proc_exe
    } else {
        std::env::current_exe()?
    };
    let mut child = Command::new(exe)
        .args([
            "--child",
            "--prefix",
            prefix,
            "--transport",
            transport.name(),
            "--strategy",
            &wait.to_string(),
            "--compute-ns",
            &compute_ns.to_string(),
        ])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()?;
    let stdout = child.stdout.take().ok_or("child stdout missing")?;
    let mut line = String::new();
    BufReader::new(stdout).read_line(&mut line)?;
    if line.trim() != "READY" {
        let _ = child.kill();
        let _ = child.wait();
        return Err(format!("child did not get ready (said {line:?})").into());
    }
    Ok(child)
}

fn stop_child(mut child: Child) {
    drop(child.stdin.take());
    let t0 = Instant::now();
    loop {
        match child.try_wait() {
            Ok(Some(_)) => return,
            Ok(None) if t0.elapsed() < Duration::from_secs(3) => {
                std::thread::sleep(Duration::from_millis(10))
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return;
            }
        }
    }
}

fn run_case(
    args: &Args,
    run: usize,
    transport: Transport,
    wait: WaitStrategy,
) -> Result<Outcome, BoxError> {
    let prefix = format!("pvi-bench/{}-{run}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(wait);
    let node = IpcNode::new(&cfg, "bench-plant")?;
    // The plant side first, so the child finds the services; then the server.
    let mut plant = PlantSide::new(&node, transport, wait)?;
    let child = spawn_child(&prefix, transport, wait, args.compute_ns)?;
    let child_pid = child.id();
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let state = [0.1, -0.2, 0.3, 0.0];
    let mut seq = 1u64;
    let next_query = |seq: &mut u64| -> Result<ActionQuery, BoxError> {
        *seq += 1;
        Ok(ActionQuery::new(*seq, &state)?)
    };

    // Connection: until the server answers.
    let t_connect = Instant::now();
    loop {
        let q = next_query(&mut seq)?;
        if plant
            .round_trip(q, Instant::now() + Duration::from_millis(20))?
            .is_some()
        {
            break;
        }
        if t_connect.elapsed() > Duration::from_secs(5) {
            stop_child(child);
            return Err("server never answered".into());
        }
    }

    let mut rtt = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let mut compute = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let mut lateness = Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?;
    let mut misses = 0u64;
    let parent_cpu0 = cpu_ticks(std::process::id());
    let child_cpu0 = cpu_ticks(child_pid);
    let total = args.warmup + args.queries;
    let start = Instant::now();
    let mut measured_start = start;
    for i in 0..total {
        let tick = start + period.mul_f64(i as f64);
        let now = Instant::now();
        if tick > now {
            std::thread::sleep(tick - now);
        }
        if i == args.warmup {
            measured_start = Instant::now();
        }
        let q = next_query(&mut seq)?;
        let t0 = Instant::now();
        // The reply is due within one period of sending.
        let reply = plant.round_trip(q, t0 + period)?;
        let dt = t0.elapsed().as_nanos() as u64;
        if i < args.warmup {
            continue;
        }
        lateness.record((t0.saturating_duration_since(tick).as_nanos() as u64).max(1))?;
        match reply {
            Some(r) => {
                rtt.record(dt.max(1))?;
                compute.record(r.compute_ns.max(1))?;
            }
            None => misses += 1,
        }
    }
    let seconds = measured_start.elapsed().as_secs_f64();
    let cpu = |a: Option<u64>, b: Option<u64>| match (a, b) {
        (Some(a), Some(b)) => Some((b.saturating_sub(a)) as f64 / CLOCK_TICKS_PER_S / seconds),
        _ => None,
    };
    let parent_cpu = cpu(parent_cpu0, cpu_ticks(std::process::id()));
    let child_cpu = cpu(child_cpu0, cpu_ticks(child_pid));
    stop_child(child);
    Ok(Outcome {
        rtt,
        compute,
        lateness,
        misses,
        parent_cpu,
        child_cpu,
    })
}

/// The 1/5/15-minute load averages (Linux), to judge how quiet the machine was.
fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".to_string())
}

fn us(ns: u64) -> f64 {
    ns as f64 / 1000.0
}

fn main() {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("ipc_roundtrip: {e}");
            std::process::exit(2);
        }
    };
    if args.child {
        if let Err(e) = child_main(&args) {
            eprintln!("ipc_roundtrip child: {e}");
            std::process::exit(1);
        }
        return;
    }
    match pvi::ipc::cleanup_stale_nodes(&IpcConfig::default()) {
        Ok(n) if n > 0 => println!("cleaned up {n} dead iceoryx2 node(s)"),
        Ok(_) => {}
        Err(e) => eprintln!("stale-node cleanup failed: {e}"),
    }
    println!(
        "ipc_roundtrip: {} queries at {} Hz (+{} warm-up) per case, server compute {}, {} CPUs",
        args.queries,
        args.rate_hz,
        args.warmup,
        if args.compute_ns > 0 {
            format!("busy {} ns", args.compute_ns)
        } else {
            "bare echo".to_string()
        },
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0)
    );
    println!("load average at start: {}", loadavg());
    println!(
        "{:<8} {:<20} {:>7} {:>5} {:>8} {:>8} {:>8} {:>9} {:>8} {:>8} {:>9} {:>7} {:>7}",
        "transp",
        "strategy",
        "count",
        "miss",
        "p50 µs",
        "p90 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "srv p50",
        "late p99",
        "cpu plt",
        "cpu srv"
    );
    let mut run = 0;
    let mut failed = false;
    for &t in &args.transports {
        for &w in &args.strategies {
            run += 1;
            match run_case(&args, run, t, w) {
                Ok(o) => {
                    let h = &o.rtt;
                    let pct = |x: Option<f64>| {
                        x.map_or("?".to_string(), |v| format!("{:.0}%", v * 100.0))
                    };
                    println!(
                        "{:<8} {:<20} {:>7} {:>5} {:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>8.1} {:>8.1} {:>9.1} {:>7} {:>7}",
                        t.name(),
                        w.to_string(),
                        h.len(),
                        o.misses,
                        us(h.value_at_quantile(0.5)),
                        us(h.value_at_quantile(0.9)),
                        us(h.value_at_quantile(0.99)),
                        us(h.value_at_quantile(0.999)),
                        us(h.max()),
                        us(o.compute.value_at_quantile(0.5)),
                        us(o.lateness.value_at_quantile(0.99)),
                        pct(o.parent_cpu),
                        pct(o.child_cpu),
                    );
                }
                Err(e) => {
                    failed = true;
                    println!("{:<8} {:<20} failed: {e}", t.name(), w.to_string());
                }
            }
        }
    }
    println!("load average at end: {}", loadavg());
    println!(
        "round trip = send query .. reply read, on the plant side; miss = no reply within one period;\n\
         srv p50 = server compute time; late p99 = how late the plant woke for its tick;\n\
         cpu = CPU time / wall time of the plant and of the server process during the measured run"
    );
    if failed {
        std::process::exit(1);
    }
}
