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
//! The states follow a plausible robot trajectory (x sweeping 0 → 1 m over 1000 queries, small
//! y and θ, episode after episode; `step` and `episode` are set in the query).
//!
//! The server's work is a closure `FnMut(&ActionQuery) -> ActionReply` given to [`run_server`]:
//!
//! - `echo` ([`bare_compute`], the default): the state is sent back as the action;
//! - `busy:N` (`--compute-ns N`): busy-waits N ns, then echoes;
//! - `policy` (`--policy`): the real policy computation, as the policy server does it
//!   ([`policy_compute`], `pvi latency`'s [`Responder`]): a `Controller` holding `pvi::synthetic::robot_model(30, 250, 1)`
//!   answers with `Controller::act` (reset at step 0 of each trajectory) and `ActionReply::new`;
//!   `--multi-start` uses `ControllerConfig::multi_start = true` (screens the warm and spread
//!   starts, as the robot task configuration does).
//!
//! With `--policy` every transport/strategy pair is run twice in the same invocation, once with
//! `echo` (the bare floor, same payload and trajectory) and once with the policy, and a table
//! shows how far the policy's round trip is above the floor, the server-side compute
//! distribution (`compute_ns` as filled in by the server) and the rest of the round trip
//! (round trip − compute, per query). Without `--transports`/`--strategies`, `--policy` runs
//! the blackboard transport with `block`, `spinthenblock` and `busyspin`.
//!
//! ```text
//! cargo bench --bench ipc_roundtrip -- --help   # every argument, with its default
//! cargo bench --bench ipc_roundtrip -- [--queries N] [--rate-hz HZ] [--warmup N]
//!     [--transports board,pubsub,reqresp] [--strategies busyspin,spinthenblock,block]
//!     [--spin-ns NS] [--compute-ns NS] [--policy] [--multi-start] [--no-in-process]
//! ```
//!
//! With `--policy`, the policy computation is also timed in the bench process without IPC
//! (back to back, and paced at the query rate), to separate the search's own spread from the
//! effects of the transport and the wake-ups (`--no-in-process` skips this).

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
use pvi::controller::ControllerConfig;
use pvi::ipc::services::{open_wake_listener, open_wake_notifier};
use pvi::ipc::wait::{wait_until, DEFAULT_SPIN_NS};
use pvi::ipc::Svc;
use pvi::ipc::{
    ActionQuery, ActionReply, Iceoryx2Error, IpcConfig, IpcError, IpcNode, PayloadError,
    PolicyClientPort, PolicyServerPort, ReplyStatus, WaitStrategy, MAX_ACTION_DIM,
};
use pvi::stack::latency_probe::{reply_or_safe, stop_child, Responder};
use pvi::synthetic::WHEEL_RPM_LIMIT;

type BoxError = Box<dyn std::error::Error>;

/// The name of `value` on the command line.
fn arg_name(value: impl clap::ValueEnum) -> String {
    value
        .to_possible_value()
        .map_or_else(String::new, |v| v.get_name().to_string())
}

/// Transport under test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Transport {
    /// The stack's own ports: two blackboards plus wake events.
    Board,
    /// Two publish-subscribe services plus wake events.
    #[value(name = "pubsub")]
    PubSub,
    /// iceoryx2 request-response plus wake events.
    #[value(name = "reqresp")]
    ReqResp,
}

impl Transport {
    fn name(self) -> String {
        arg_name(self)
    }
}

/// A wait strategy of `--strategies`; `spinthenblock` spins `--spin-ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Strategy {
    /// Poll in a tight loop.
    Busyspin,
    /// Spin `--spin-ns`, then block on the wake event.
    Spinthenblock,
    /// Block on the wake event.
    Block,
}

impl Strategy {
    fn wait(self, spin_ns: u64) -> WaitStrategy {
        match self {
            Self::Busyspin => WaitStrategy::BusySpin,
            Self::Spinthenblock => WaitStrategy::SpinThenBlock { spin_ns },
            Self::Block => WaitStrategy::Block,
        }
    }
}

/// What the server does with a query.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Work {
    /// Send the state back as the action ([`bare_compute`]): the bare floor.
    Echo,
    /// Busy-wait this many nanoseconds, then echo ([`spinning_compute`]).
    Busy(u64),
    /// The real policy computation ([`policy_compute`]) on the robot-sized synthetic model.
    Policy {
        /// `ControllerConfig::multi_start`.
        multi_start: bool,
    },
}

/// The child's `--work` (a [`Work`] without its busy time, which is `--compute-ns`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum WorkKind {
    /// [`Work::Echo`].
    Echo,
    /// [`Work::Busy`] for `--compute-ns`.
    Busy,
    /// [`Work::Policy`], single start.
    Policy,
    /// [`Work::Policy`] with multi-start.
    PolicyMs,
}

impl Work {
    /// Short name, as the tables print it.
    fn name(self) -> String {
        match self {
            Self::Echo => "echo".to_string(),
            Self::Busy(ns) => format!("busy:{ns}"),
            Self::Policy { multi_start: false } => "policy".to_string(),
            Self::Policy { multi_start: true } => "policy-ms".to_string(),
        }
    }

    /// The child's `--work` and, for [`Work::Busy`], its `--compute-ns`.
    fn kind(self) -> (WorkKind, Option<u64>) {
        match self {
            Self::Echo => (WorkKind::Echo, None),
            Self::Busy(ns) => (WorkKind::Busy, Some(ns)),
            Self::Policy { multi_start: false } => (WorkKind::Policy, None),
            Self::Policy { multi_start: true } => (WorkKind::PolicyMs, None),
        }
    }

    /// The work of a `--work` and `--compute-ns`.
    fn of_kind(kind: WorkKind, compute_ns: u64) -> Self {
        match kind {
            WorkKind::Echo => Self::Echo,
            WorkKind::Busy => Self::Busy(compute_ns),
            WorkKind::Policy => Self::Policy { multi_start: false },
            WorkKind::PolicyMs => Self::Policy { multi_start: true },
        }
    }
}

/// Queries per trajectory (x goes from 0 to 1 m over one trajectory, then starts again).
const TRAJECTORY_STEPS: u64 = 1000;

/// The `i`-th query of the plant: a pose along the trajectory, with episode and step set
/// (`seq` is filled in by the caller).
fn trajectory_query(i: u64) -> Result<ActionQuery, PayloadError> {
    let step = i % TRAJECTORY_STEPS;
    let episode = i / TRAJECTORY_STEPS;
    let u = step as f64 / (TRAJECTORY_STEPS - 1) as f64;
    let phase = 2.0 * std::f64::consts::PI * u;
    let state = [u, 0.03 * phase.sin(), 0.05 * (0.5 * phase).sin()];
    Ok(ActionQuery::new(0, &state)?.with_position(episode as u32, step as u32))
}

/// The bare server computation: echoes the state (up to the action capacity) as the action.
fn bare_compute(q: &ActionQuery) -> ActionReply {
    let s = q.state();
    reply_or_safe(q.seq, &s[..s.len().min(MAX_ACTION_DIM)], ReplyStatus::Ok, 1)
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

/// The real policy computation, as `pvi latency`'s server answers a query
/// ([`Responder::policy`]: `Controller::act`, reset at step 0 of a trajectory, and the reply)
/// with the robot-sized synthetic model (30 transitions, 6 GP inputs, 250 support points; 3-D
/// pose, 3 wheel speeds in ±3000 rpm). Builds the model (a GP fit: done before the server
/// reports ready).
fn policy_work(multi_start: bool) -> Result<Responder, BoxError> {
    let config = ControllerConfig {
        multi_start,
        ..Default::default()
    };
    Responder::new(pvi::synthetic::robot_model(30, 250, 1), config, 7).map_err(|e| e as BoxError)
}

/// The server's closure for [`Work::Policy`] (see [`policy_work`]).
fn policy_compute(multi_start: bool) -> Result<impl FnMut(&ActionQuery) -> ActionReply, BoxError> {
    let mut work = policy_work(multi_start)?;
    Ok(move |q: &ActionQuery| work.policy(q).0)
}

/// Whether a reply is what `work` must produce: status `Ok`, and for the policy a finite
/// 3-D action within the wheel-speed box.
fn reply_ok(work: Work, r: &ActionReply) -> bool {
    if r.status() != Some(ReplyStatus::Ok) {
        return false;
    }
    match work {
        Work::Echo | Work::Busy(_) => true,
        Work::Policy { .. } => {
            r.action().len() == 3
                && r.action()
                    .iter()
                    .all(|a| a.is_finite() && a.abs() <= WHEEL_RPM_LIMIT)
        }
    }
}

fn svc_name(name: &str) -> Result<ServiceName, BoxError> {
    ServiceName::new(name).map_err(|e| format!("service name {name:?}: {e:?}").into())
}

/// An iceoryx2 error of the candidate transports, as the stack's ports report theirs.
fn ipc_err(
    service: &str,
    what: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    let service = service.to_string();
    let source = Iceoryx2Error::new(e);
    match what {
        "loan" => IpcError::Loan { service, source },
        "notify" => IpcError::Notify { service, source },
        "receive" => IpcError::Receive { service, source },
        _ => IpcError::Send { service, source },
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
    let cfg = IpcConfig::with_prefix(args.prefix.clone()).with_wait(args.strategy);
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
    let (t, w) = (args.transport, args.strategy);
    let served = match Work::of_kind(args.work, args.compute_ns) {
        Work::Echo => run_server(&node, t, w, &stop, ready, bare_compute)?,
        Work::Busy(ns) => run_server(&node, t, w, &stop, ready, spinning_compute(ns))?,
        Work::Policy { multi_start } => {
            let compute = policy_compute(multi_start)?;
            run_server(&node, t, w, &stop, ready, compute)?
        }
    };
    if args.verbose {
        eprintln!("child served {served} queries");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Parent

/// Round-trip latency of an action query between two processes over iceoryx2.
#[derive(clap::Parser)]
#[command(name = "ipc_roundtrip", bin_name = "ipc_roundtrip")]
struct Args {
    /// Queries per case.
    #[arg(long, default_value_t = 20_000)]
    queries: u64,
    /// Queries sent before recording starts.
    #[arg(long, default_value_t = 500)]
    warmup: u64,
    /// Query rate.
    #[arg(long, default_value_t = 1000.0)]
    rate_hz: f64,
    /// Transports to compare, comma separated (default: all three; with --policy: board).
    #[arg(long, value_delimiter = ',', ignore_case = true)]
    transports: Option<Vec<Transport>>,
    /// Wait strategies, comma separated (default: busyspin,spinthenblock,block; with
    /// --policy: block,spinthenblock,busyspin).
    #[arg(long, value_delimiter = ',', ignore_case = true)]
    strategies: Option<Vec<Strategy>>,
    /// Spin time of spinthenblock, ns.
    #[arg(long, default_value_t = DEFAULT_SPIN_NS)]
    spin_ns: u64,
    /// The server busy-waits this long per query, then echoes.
    #[arg(long, default_value_t = 0, conflicts_with_all = ["policy", "multi_start"])]
    compute_ns: u64,
    /// Also run every case with the real policy computation.
    #[arg(long)]
    policy: bool,
    /// The policy with multi-start search (implies --policy).
    #[arg(long)]
    multi_start: bool,
    /// Skip timing the policy computation in this process without IPC.
    #[arg(long)]
    no_in_process: bool,
    /// Say more.
    #[arg(long)]
    verbose: bool,
    /// Service prefix (the child gets the parent's).
    #[arg(long, default_value = "")]
    prefix: String,
    /// Run as the policy-server child (the bench starts it).
    #[arg(long, hide = true)]
    child: bool,
    /// The child's transport.
    #[arg(long, hide = true, default_value = "board")]
    transport: Transport,
    /// The child's wait strategy (as `WaitStrategy` prints it).
    #[arg(long, hide = true, default_value = "block")]
    strategy: WaitStrategy,
    /// The child's work (busy waits --compute-ns per query).
    #[arg(long, hide = true, default_value = "echo")]
    work: WorkKind,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

impl Args {
    /// The command line, with `--rate-hz` checked (exit status 2 otherwise, as clap's own
    /// usage errors).
    fn parse() -> Self {
        use clap::{CommandFactory, Parser};
        let args = <Self as Parser>::parse();
        if !(args.rate_hz > 0.0 && args.rate_hz.is_finite()) {
            Self::command()
                .error(
                    clap::error::ErrorKind::ValueValidation,
                    format!(
                        "--rate-hz must be positive and finite, got {}",
                        args.rate_hz
                    ),
                )
                .exit();
        }
        args
    }

    fn policy(&self) -> bool {
        self.policy || self.multi_start
    }

    /// What the server does, in this order, for every transport and strategy.
    fn works(&self) -> Vec<Work> {
        if self.policy() {
            vec![
                Work::Echo,
                Work::Policy {
                    multi_start: self.multi_start,
                },
            ]
        } else if self.compute_ns > 0 {
            vec![Work::Busy(self.compute_ns)]
        } else {
            vec![Work::Echo]
        }
    }

    /// The transports to compare: the policy comparison concentrates on the stack's own.
    fn transports(&self) -> Vec<Transport> {
        match (&self.transports, self.policy()) {
            (Some(t), _) => t.clone(),
            (None, true) => vec![Transport::Board],
            (None, false) => vec![Transport::Board, Transport::PubSub, Transport::ReqResp],
        }
    }

    /// The wait strategies to compare.
    fn strategies(&self) -> Vec<WaitStrategy> {
        use Strategy::{Block, Busyspin, Spinthenblock};
        let names = match (&self.strategies, self.policy()) {
            (Some(s), _) => s.clone(),
            (None, true) => vec![Block, Spinthenblock, Busyspin],
            (None, false) => vec![Busyspin, Spinthenblock, Block],
        };
        names.iter().map(|s| s.wait(self.spin_ns)).collect()
    }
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
    transport: Transport,
    wait: WaitStrategy,
    work: Work,
    /// Round trip of every answered query.
    rtt: Histogram<u64>,
    /// Server compute time (`compute_ns`) of every answered query.
    compute: Histogram<u64>,
    /// Round trip − compute of every answered query: the transport and the wake-ups.
    rest: Histogram<u64>,
    lateness: Histogram<u64>,
    misses: u64,
    /// Replies that are not what the work must produce (see [`reply_ok`]).
    bad: u64,
    parent_cpu: Option<f64>,
    child_cpu: Option<f64>,
    /// 1-minute load average at the end of the case.
    load1: String,
}

fn spawn_child(
    prefix: &str,
    transport: Transport,
    wait: WaitStrategy,
    work: Work,
    verbose: bool,
) -> Result<Child, BoxError> {
    // `/proc/self/exe` still names this binary if `cargo` re-links the file meanwhile (the
    // target directory is shared); elsewhere fall back to the path.
    let proc_exe = std::path::PathBuf::from("/proc/self/exe");
    let exe = if proc_exe.exists() {
        proc_exe
    } else {
        std::env::current_exe()?
    };
    let mut cmd = Command::new(exe);
    let (kind, compute_ns) = work.kind();
    cmd.args([
        "--child",
        "--prefix",
        prefix,
        "--transport",
        &transport.name(),
        "--strategy",
        &wait.to_string(),
        "--work",
        &arg_name(kind),
    ]);
    if let Some(ns) = compute_ns {
        cmd.args(["--compute-ns", &ns.to_string()]);
    }
    if verbose {
        cmd.arg("--verbose");
    }
    let mut child = cmd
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

fn histogram() -> Result<Histogram<u64>, BoxError> {
    Ok(Histogram::<u64>::new_with_bounds(1, 10_000_000_000, 3)?)
}

fn run_case(
    args: &Args,
    run: usize,
    transport: Transport,
    wait: WaitStrategy,
    work: Work,
) -> Result<Outcome, BoxError> {
    let prefix = format!("pvi-bench/{}-{run}", std::process::id());
    let cfg = IpcConfig::with_prefix(prefix.clone()).with_wait(wait);
    let node = IpcNode::new(&cfg, "bench-plant")?;
    // The server first: the blackboard plant opens the boards the server announces (it waits
    // up to 2 s for the announcement; a server process slower to start is waited for here).
    let child = spawn_child(&prefix, transport, wait, work, args.verbose)?;
    let child_pid = child.id();
    let t_plant = Instant::now();
    let mut plant = loop {
        match PlantSide::new(&node, transport, wait) {
            Ok(p) => break p,
            Err(e) if t_plant.elapsed() > Duration::from_secs(10) => {
                stop_child(child);
                return Err(e);
            }
            Err(_) => std::thread::sleep(Duration::from_millis(10)),
        }
    };
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let mut seq = 1u64;
    let mut next_query = |i: u64| -> Result<ActionQuery, BoxError> {
        seq += 1;
        let mut q = trajectory_query(i)?;
        q.seq = seq;
        Ok(q)
    };

    // Connection: until the server answers.
    let t_connect = Instant::now();
    loop {
        let q = next_query(0)?;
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

    let mut rtt = histogram()?;
    let mut compute = histogram()?;
    let mut rest = histogram()?;
    let mut lateness = histogram()?;
    let mut misses = 0u64;
    let mut bad = 0u64;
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
        let q = next_query(i)?;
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
                rest.record(dt.saturating_sub(r.compute_ns).max(1))?;
                if !reply_ok(work, &r) {
                    bad += 1;
                }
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
        transport,
        wait,
        work,
        rtt,
        compute,
        rest,
        lateness,
        misses,
        bad,
        parent_cpu,
        child_cpu,
        load1: loadavg()
            .split_whitespace()
            .next()
            .unwrap_or("?")
            .to_string(),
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

/// p50, p90, p99, p99.9 and max of `h` in µs, as table cells.
fn quantiles_us(h: &Histogram<u64>) -> String {
    if h.is_empty() {
        return format!("{:>8} {:>8} {:>8} {:>9} {:>8}", "-", "-", "-", "-", "-");
    }
    format!(
        "{:>8.1} {:>8.1} {:>8.1} {:>9.1} {:>8.1}",
        us(h.value_at_quantile(0.5)),
        us(h.value_at_quantile(0.9)),
        us(h.value_at_quantile(0.99)),
        us(h.value_at_quantile(0.999)),
        us(h.max())
    )
}

fn print_case(o: &Outcome) {
    let pct = |x: Option<f64>| x.map_or("?".to_string(), |v| format!("{:.0}%", v * 100.0));
    let srv_p50 = if o.compute.is_empty() {
        "-".to_string()
    } else {
        format!("{:.1}", us(o.compute.value_at_quantile(0.5)))
    };
    println!(
        "{:<8} {:<20} {:<9} {:>7} {:>5} {:>4} {} {:>8} {:>9.1} {:>7} {:>7} {:>5}",
        o.transport.name(),
        o.wait.to_string(),
        o.work.name(),
        o.rtt.len(),
        o.misses,
        o.bad,
        quantiles_us(&o.rtt),
        srv_p50,
        us(o.lateness.value_at_quantile(0.99)),
        pct(o.parent_cpu),
        pct(o.child_cpu),
        o.load1,
    );
}

/// Side-by-side table of every non-floor work against the first work (the floor) of the same
/// transport and strategy.
fn print_comparison(outcomes: &[Outcome], floor: Work) {
    println!();
    println!("round trip above the bare floor (echo, same transport, strategy, payload, trajectory), µs:");
    println!(
        "{:<8} {:<20} {:<9} {:>8} {:>8} {:>8} {:>9} {:>8} {:>9} {:>9} {:>5}",
        "transp", "strategy", "work", "p50", "p90", "p99", "p99.9", "max", "Δp50", "Δp99", "miss"
    );
    for o in outcomes.iter().filter(|o| o.work == floor) {
        let delta = |x: &Outcome, q: f64| {
            if x.rtt.is_empty() || o.rtt.is_empty() {
                "-".to_string()
            } else {
                format!(
                    "{:+.1}",
                    us(x.rtt.value_at_quantile(q)) - us(o.rtt.value_at_quantile(q))
                )
            }
        };
        let same = outcomes
            .iter()
            .filter(|x| x.transport == o.transport && x.wait == o.wait);
        for x in same {
            let (d50, d99) = if x.work == floor {
                ("floor".to_string(), "floor".to_string())
            } else {
                (delta(x, 0.5), delta(x, 0.99))
            };
            println!(
                "{:<8} {:<20} {:<9} {} {:>9} {:>9} {:>5}",
                x.transport.name(),
                x.wait.to_string(),
                x.work.name(),
                quantiles_us(&x.rtt),
                d50,
                d99,
                x.misses
            );
        }
    }
    println!();
    println!("server compute (compute_ns filled in by the server) and the rest of the round trip");
    println!("(round trip − compute of the same query: transport + wake-ups), µs:");
    println!(
        "{:<8} {:<20} {:<9} {:<7} {:>8} {:>8} {:>8} {:>9} {:>8}",
        "transp", "strategy", "work", "part", "p50", "p90", "p99", "p99.9", "max"
    );
    for x in outcomes.iter().filter(|x| x.work != floor) {
        for (part, h) in [("compute", &x.compute), ("rest", &x.rest)] {
            println!(
                "{:<8} {:<20} {:<9} {:<7} {}",
                x.transport.name(),
                x.wait.to_string(),
                x.work.name(),
                part,
                quantiles_us(h)
            );
        }
    }
}

/// The policy computation timed in this process, without IPC.
struct InProcess {
    label: &'static str,
    compute: Histogram<u64>,
    evaluations: Histogram<u64>,
    bad: u64,
}

/// Times [`Responder::policy`] in this process over the same trajectory as the plant sends
/// (warm-up, then `queries`): `paced` sleeps until each tick like the plant does (the server
/// core idles between queries, as with a blocking server), otherwise back to back (hot caches,
/// no idling).
fn run_in_process(args: &Args, multi_start: bool, paced: bool) -> Result<InProcess, BoxError> {
    let mut work = policy_work(multi_start)?;
    let mut compute = histogram()?;
    let mut evaluations = Histogram::<u64>::new_with_bounds(1, 1_000_000, 3)?;
    let mut bad = 0;
    let period = Duration::from_secs_f64(1.0 / args.rate_hz);
    let start = Instant::now();
    for i in 0..args.warmup + args.queries {
        if paced {
            let tick = start + period.mul_f64(i as f64);
            let now = Instant::now();
            if tick > now {
                std::thread::sleep(tick - now);
            }
        }
        let mut q = trajectory_query(i)?;
        q.seq = i + 1;
        let t0 = Instant::now();
        let (reply, decision) = work.policy(&q);
        let dt = t0.elapsed().as_nanos() as u64;
        std::hint::black_box(&reply);
        if i < args.warmup {
            continue;
        }
        compute.record(dt.max(1))?;
        evaluations.record((decision.evaluations as u64).max(1))?;
        if !reply_ok(Work::Policy { multi_start }, &reply) {
            bad += 1;
        }
    }
    Ok(InProcess {
        label: if paced { "paced" } else { "hot" },
        compute,
        evaluations,
        bad,
    })
}

fn print_in_process(work: Work, rate_hz: f64, results: &[InProcess]) {
    println!();
    println!(
        "{} compute in this process without IPC (same model, controller config, trajectory), µs;",
        work.name()
    );
    println!(
        "hot = back to back, paced = sleeping until each tick at {rate_hz} Hz like the plant; \
         ev = Q evaluations per query:"
    );
    println!(
        "{:<9} {:<6} {:>8} {:>8} {:>8} {:>9} {:>8} {:>6} {:>6} {:>6} {:>6} {:>4}",
        "work",
        "mode",
        "p50",
        "p90",
        "p99",
        "p99.9",
        "max",
        "ev p50",
        "ev p90",
        "ev p99",
        "ev max",
        "bad"
    );
    for r in results {
        println!(
            "{:<9} {:<6} {} {:>6} {:>6} {:>6} {:>6} {:>4}",
            work.name(),
            r.label,
            quantiles_us(&r.compute),
            r.evaluations.value_at_quantile(0.5),
            r.evaluations.value_at_quantile(0.9),
            r.evaluations.value_at_quantile(0.99),
            r.evaluations.max(),
            r.bad
        );
    }
}

fn main() {
    let args = Args::parse();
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
    let works = args.works();
    let work_names: Vec<String> = works.iter().map(|w| w.name()).collect();
    println!(
        "ipc_roundtrip: {} queries at {} Hz (+{} warm-up) per case, server work {}, {} CPUs",
        args.queries,
        args.rate_hz,
        args.warmup,
        work_names.join(" then "),
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(0)
    );
    if works.iter().any(|w| matches!(w, Work::Policy { .. })) {
        println!(
            "policy: robot_model(30, 250, 1) (30 transitions, 6 GP inputs, 250 support points), \
             Controller::act, reset at step 0 of every {TRAJECTORY_STEPS}-query trajectory"
        );
    }
    println!("load average at start: {}", loadavg());
    println!(
        "{:<8} {:<20} {:<9} {:>7} {:>5} {:>4} {:>8} {:>8} {:>8} {:>9} {:>8} {:>8} {:>9} {:>7} {:>7} {:>5}",
        "transp",
        "strategy",
        "work",
        "count",
        "miss",
        "bad",
        "p50 µs",
        "p90 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "srv p50",
        "late p99",
        "cpu plt",
        "cpu srv",
        "load1"
    );
    let mut run = 0;
    let mut failed = false;
    let mut outcomes = Vec::new();
    let strategies = args.strategies();
    for t in args.transports() {
        for &w in &strategies {
            for &work in &works {
                run += 1;
                match run_case(&args, run, t, w, work) {
                    Ok(o) => {
                        print_case(&o);
                        failed |= o.bad > 0;
                        outcomes.push(o);
                    }
                    Err(e) => {
                        failed = true;
                        println!(
                            "{:<8} {:<20} {:<9} failed: {e}",
                            t.name(),
                            w.to_string(),
                            work.name()
                        );
                    }
                }
            }
        }
    }
    println!("load average at end: {}", loadavg());
    println!(
        "round trip = send query .. reply read, on the plant side; miss = no reply within one period;\n\
         bad = reply not Ok (or, for the policy, an action not finite / outside ±{WHEEL_RPM_LIMIT} rpm);\n\
         srv p50 = server compute time; late p99 = how late the plant woke for its tick;\n\
         cpu = CPU time / wall time of the plant and of the server process during the measured run;\n\
         load1 = 1-minute load average at the end of the case"
    );
    if works.len() > 1 {
        print_comparison(&outcomes, works[0]);
    }
    if !args.no_in_process {
        for &work in &works {
            let Work::Policy { multi_start } = work else {
                continue;
            };
            let mut results = Vec::new();
            for paced in [false, true] {
                match run_in_process(&args, multi_start, paced) {
                    Ok(r) => {
                        failed |= r.bad > 0;
                        results.push(r);
                    }
                    Err(e) => {
                        failed = true;
                        println!("{} in process failed: {e}", work.name());
                    }
                }
            }
            print_in_process(work, args.rate_hz, &results);
            println!("load average after the in-process runs: {}", loadavg());
        }
    }
    if failed {
        std::process::exit(1);
    }
}
