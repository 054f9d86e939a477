//! Service names and the typed ports of the three processes.
//!
//! | service (after `<prefix>/`) | pattern | payload | from → to |
//! |---|---|---|---|
//! | `policy/<incarnation>/query` | blackboard, one entry (newest wins) | [`ActionQuery`] | plant → policy |
//! | `policy/<incarnation>/reply` | blackboard, one entry (newest wins) | [`ActionReply`] | policy → plant |
//! | `policy/announce` | publish-subscribe, history 1 | [`ServerAnnouncement`] | policy → plant |
//! | `learner/transitions` | publish-subscribe, queue | [`TransitionMsg`] | plant → learner |
//! | `learner/episodes` | publish-subscribe, queue | [`EpisodeEvent`] | plant → learner |
//! | `learner/model` | publish-subscribe, history 1 | [`ModelHeader`] + `[u8]` | learner → policy |
//! | `plant/telemetry` | publish-subscribe, queue (safe overflow) | [`super::messages::TelemetryTick`] | plant → recorder |
//! | `…/wake` | event | – | wakes a blocked receiver of the service above |
//!
//! Queries and replies use blackboards because they are the only iceoryx2 0.10 pattern whose
//! write and read allocate nothing (publish-subscribe and request-response allocate a
//! reference-counted sample handle per send; see the module `ipc` documentation), and because
//! "newest wins" is what a control loop wants: a query the server had no time for is replaced,
//! not queued.
//!
//! The two boards belong to one *incarnation* of the policy server: a random 64-bit id it
//! picks when it opens its port, and again whenever it lost its plant
//! ([`PolicyServerPort::renew`]). It creates both boards under that id and announces the id on
//! `policy/announce`; a plant opens the announced boards and, when its queries go unanswered,
//! follows a newer announcement ([`PolicyClientPort::follow_server`]). A board is therefore
//! never written by a second writer: iceoryx2 0.10 keeps a killed writer's entry handle taken
//! for as long as the board lives (eclipse-iceoryx/iceoryx2 issue 2008), so a restarted
//! process could not take over a board its predecessor wrote, whatever the others do. With
//! fresh names a restarted server, or a restarted plant (the server renews on losing one),
//! takes over on its first try.
//!
//! Every sender notifies the matching wake service after each write; only receivers whose
//! [`WaitStrategy`] blocks create a listener, so with busy-spinning receivers a notification
//! costs no system call.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::{
    AllocationStrategy, CallbackProgression, NodeName, ServiceName, SignalHandlingMode,
    ZeroCopySend,
};
use iceoryx2::sample::Sample;
use iceoryx2::service::port_factory::PortFactory as _;

use super::config::IpcConfig;
use super::error::{Iceoryx2Error, IpcError};
use super::messages::{
    ActionQuery, ActionReply, EpisodeEvent, ModelHeader, ServerAnnouncement, TransitionMsg,
};
use super::peers::{peers_among, peers_of, Peers};
use super::variant::Svc;
use super::wait::{wait_until, WaitStrategy};

/// Readers a query or reply blackboard supports.
const BOARD_MAX_READERS: usize = 4;
/// Nodes that can open a query or reply blackboard.
const BOARD_MAX_NODES: usize = 16;
/// How long [`IpcNode::policy_client`] waits for a policy server's announcement.
pub const ANNOUNCE_WAIT: Duration = Duration::from_secs(2);
/// Subscriber queue of the episode-event service.
const EPISODE_BUFFER: usize = 256;
/// Highest event id used on the wake services.
const WAKE_EVENT_ID_MAX: usize = 1;
/// How often a [`HistoryThread`] serves late subscribers their history.
const HISTORY_REFRESH: Duration = Duration::from_millis(20);
/// Longest single block while waiting for a model (history arrives without a notification).
const MODEL_WAIT_SLICE: Duration = Duration::from_millis(25);

/// Every service name of one stack, derived from its prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The prefix all names start with.
    pub prefix: String,
    /// The policy server's announcement of its current incarnation (`<prefix>/policy/announce`).
    pub policy_announce: String,
    /// Wake-up of the policy server (`<prefix>/policy/query/wake`).
    pub policy_query_wake: String,
    /// Wake-up of the plant (`<prefix>/policy/reply/wake`).
    pub policy_reply_wake: String,
    /// Publish-subscribe variant of the queries, only for comparison in the bench
    /// (`<prefix>/policy/query-pubsub`).
    pub policy_query_pubsub: String,
    /// Publish-subscribe variant of the replies, only for comparison in the bench
    /// (`<prefix>/policy/reply-pubsub`).
    pub policy_reply_pubsub: String,
    /// Request-response variant of the action queries, only for comparison in the bench
    /// (`<prefix>/policy/rpc`).
    pub policy_rpc: String,
    /// Transitions, plant → learner (`<prefix>/learner/transitions`).
    pub transitions: String,
    /// Episode start/end events, plant → learner (`<prefix>/learner/episodes`).
    pub episodes: String,
    /// Wake-up of the learner for transitions and episode events (`<prefix>/learner/wake`).
    pub learner_wake: String,
    /// Serialised models, learner → policy (`<prefix>/learner/model`).
    pub model: String,
    /// Wake-up of model subscribers (`<prefix>/learner/model/wake`).
    pub model_wake: String,
    /// The plant's control ticks, plant → recorder (`<prefix>/plant/telemetry`; see
    /// [`super::telemetry`]).
    pub telemetry: String,
}

impl ServiceNames {
    /// The names under `prefix`, which must be non-empty, made of ASCII letters, digits and
    /// `_ - . /`, without a leading or trailing `/` or an empty segment.
    pub fn new(prefix: &str) -> Result<Self, IpcError> {
        let bad = |reason| IpcError::InvalidPrefix {
            prefix: prefix.to_string(),
            reason,
        };
        if prefix.is_empty() {
            return Err(bad("empty"));
        }
        if prefix.len() > 128 {
            return Err(bad("longer than 128 bytes"));
        }
        if !prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'))
        {
            return Err(bad("only ASCII letters, digits and _ - . / are allowed"));
        }
        if prefix.starts_with('/') || prefix.ends_with('/') || prefix.contains("//") {
            return Err(bad("leading, trailing or doubled '/'"));
        }
        let n = |suffix: &str| format!("{prefix}/{suffix}");
        let names = Self {
            prefix: prefix.to_string(),
            policy_announce: n("policy/announce"),
            policy_query_wake: n("policy/query/wake"),
            policy_reply_wake: n("policy/reply/wake"),
            policy_query_pubsub: n("policy/query-pubsub"),
            policy_reply_pubsub: n("policy/reply-pubsub"),
            policy_rpc: n("policy/rpc"),
            transitions: n("learner/transitions"),
            episodes: n("learner/episodes"),
            learner_wake: n("learner/wake"),
            model: n("learner/model"),
            model_wake: n("learner/model/wake"),
            telemetry: n("plant/telemetry"),
        };
        for name in names.all() {
            service_name(name)?;
        }
        Ok(names)
    }

    /// All service names, in a fixed order.
    pub fn all(&self) -> [&str; 12] {
        [
            &self.policy_announce,
            &self.policy_query_wake,
            &self.policy_reply_wake,
            &self.policy_query_pubsub,
            &self.policy_reply_pubsub,
            &self.policy_rpc,
            &self.transitions,
            &self.episodes,
            &self.learner_wake,
            &self.model,
            &self.model_wake,
            &self.telemetry,
        ]
    }

    /// Action queries of policy-server incarnation `id`, plant → policy
    /// (`<prefix>/policy/<id as 16 hex digits>/query`).
    pub fn policy_query(&self, id: u64) -> String {
        format!("{}/policy/{id:016x}/query", self.prefix)
    }

    /// Action replies of policy-server incarnation `id`, policy → plant
    /// (`<prefix>/policy/<id as 16 hex digits>/reply`).
    pub fn policy_reply(&self, id: u64) -> String {
        format!("{}/policy/{id:016x}/reply", self.prefix)
    }
}

/// The iceoryx2 form of a service name.
pub(crate) fn service_name(name: &str) -> Result<ServiceName, IpcError> {
    ServiceName::new(name).map_err(|e| IpcError::InvalidName {
        name: name.to_string(),
        source: Iceoryx2Error::new(e),
    })
}

pub(crate) fn open_err(
    service: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    IpcError::OpenService {
        service: service.to_string(),
        source: Iceoryx2Error::new(e),
    }
}

pub(crate) fn port_err(
    service: &str,
    port: &'static str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    IpcError::CreatePort {
        service: service.to_string(),
        port,
        source: Iceoryx2Error::new(e),
    }
}

fn loan_err(service: &str, e: impl std::error::Error + Send + Sync + 'static) -> IpcError {
    IpcError::Loan {
        service: service.to_string(),
        source: Iceoryx2Error::new(e),
    }
}

pub(crate) fn send_err(
    service: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    IpcError::Send {
        service: service.to_string(),
        source: Iceoryx2Error::new(e),
    }
}

/// Appends every message queued on `sub` (of the service `service`) that `valid` accepts to
/// `out`; returns how many were appended and how many were invalid and skipped.
pub(crate) fn drain_valid<T: Copy + std::fmt::Debug + ZeroCopySend>(
    sub: &Subscriber<Svc, T, ()>,
    service: &str,
    valid: impl Fn(&T) -> bool,
    out: &mut Vec<T>,
) -> Result<(usize, usize), IpcError> {
    let (mut ok, mut bad) = (0, 0);
    loop {
        match sub.receive() {
            Ok(Some(sample)) => {
                let msg = *sample.payload();
                if valid(&msg) {
                    out.push(msg);
                    ok += 1;
                } else {
                    bad += 1;
                }
            }
            Ok(None) => return Ok((ok, bad)),
            Err(e) => return Err(recv_err(service, e)),
        }
    }
}

pub(crate) fn recv_err(
    service: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
    IpcError::Receive {
        service: service.to_string(),
        source: Iceoryx2Error::new(e),
    }
}

fn notify_err(service: &str, e: impl std::error::Error + Send + Sync + 'static) -> IpcError {
    IpcError::Notify {
        service: service.to_string(),
        source: Iceoryx2Error::new(e),
    }
}

pub(crate) fn create_node(node_name: &str) -> Result<Node<Svc>, IpcError> {
    let name = NodeName::new(node_name).map_err(|e| IpcError::InvalidName {
        name: node_name.to_string(),
        source: Iceoryx2Error::new(e),
    })?;
    NodeBuilder::new()
        .name(&name)
        // The processes handle their own signals; iceoryx2 must not install handlers.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| IpcError::Node {
            node: node_name.to_string(),
            source: Iceoryx2Error::new(e),
        })
}

/// Opens or creates a fixed-size publish-subscribe service with the stack's QoS.
macro_rules! open_pubsub {
    ($node:expr, $name:expr, $ty:ty, buffer = $buffer:expr, history = $history:expr) => {{
        let name: &str = $name;
        $node
            .service_builder(&service_name(name)?)
            .publish_subscribe::<$ty>()
            .max_publishers(2)
            .max_subscribers(4)
            .max_nodes(16)
            .history_size($history)
            .subscriber_max_buffer_size($buffer)
            .subscriber_max_borrowed_samples(2)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| open_err(name, e))?
    }};
}
pub(crate) use open_pubsub;

/// Sending half of a wake-up event service.
struct Wake {
    notifier: Notifier<Svc>,
}

impl Wake {
    fn open(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let service = open_event(node, name)?;
        let notifier = service
            .notifier_builder()
            .create()
            .map_err(|e| port_err(name, "notifier", e))?;
        Ok(Self { notifier })
    }

    /// Wakes every blocked listener; free when nobody listens.
    fn notify(&self, name: &str) -> Result<(), IpcError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| notify_err(name, e))
    }
}

fn open_event(
    node: &Node<Svc>,
    name: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Svc>, IpcError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .max_nodes(16)
        .event_id_max_value(WAKE_EVENT_ID_MAX)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// A notifier on the wake (event) service `name`, with the stack's QoS.
pub fn open_wake_notifier(node: &IpcNode, name: &str) -> Result<Notifier<Svc>, IpcError> {
    Ok(Wake::open(&node.node, name)?.notifier)
}

/// A listener on the wake (event) service `name` if `wait` blocks, with the stack's QoS.
pub fn open_wake_listener(
    node: &IpcNode,
    name: &str,
    wait: WaitStrategy,
) -> Result<Option<Listener<Svc>>, IpcError> {
    open_listener(&node.node, name, wait)
}

/// A listener on a wake service, only for strategies that block.
fn open_listener(
    node: &Node<Svc>,
    name: &str,
    wait: WaitStrategy,
) -> Result<Option<Listener<Svc>>, IpcError> {
    if !wait.blocks() {
        return Ok(None);
    }
    let service = open_event(node, name)?;
    let listener = service
        .listener_builder()
        .create()
        .map_err(|e| port_err(name, "listener", e))?;
    Ok(Some(listener))
}

/// One process's connection to the iceoryx2 services of a stack: an iceoryx2 node plus the
/// stack's names and settings, from which the ports are made.
pub struct IpcNode {
    node: Node<Svc>,
    names: ServiceNames,
    config: IpcConfig,
    node_name: String,
}

impl std::fmt::Debug for IpcNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcNode")
            .field("node_name", &self.node_name)
            .field("prefix", &self.names.prefix)
            .field("wait", &self.config.wait)
            .finish()
    }
}

impl IpcNode {
    /// A node named `node_name` (e.g. `"plant"`) for the stack described by `config`.
    pub fn new(config: &IpcConfig, node_name: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&config.prefix)?;
        let node = create_node(node_name)?;
        Ok(Self {
            node,
            names,
            config: config.clone(),
            node_name: node_name.to_string(),
        })
    }

    /// The stack's service names.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The stack's settings.
    pub fn config(&self) -> &IpcConfig {
        &self.config
    }

    /// The underlying iceoryx2 node (for services this module does not cover).
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }

    /// The policy server's port: picks a fresh incarnation, creates its query and reply boards
    /// and announces it (see the module documentation); receives queries, sends replies.
    pub fn policy_server(&self) -> Result<PolicyServerPort, IpcError> {
        self.policy_server_with(self.config.wait)
    }

    /// The policy server's port with a wait strategy other than the configured one.
    pub fn policy_server_with(&self, wait: WaitStrategy) -> Result<PolicyServerPort, IpcError> {
        let n = &self.names;
        let boards = ServerBoards::create(&self.node, n)?;
        let announcer = Announcer::new(n, &format!("{}-announce", self.node_name))?;
        announcer.announce(boards.incarnation)?;
        Ok(PolicyServerPort {
            boards,
            own_node: *self.node.id(),
            query_listener: open_listener(&self.node, &n.policy_query_wake, wait)?,
            reply_wake: Wake::open(&self.node, &n.policy_reply_wake)?,
            announcer,
            wait,
            names: n.clone(),
            last_seq: 0,
            skipped: 0,
        })
    }

    /// The plant's port to the policy server: opens the boards of the incarnation the server
    /// announced (waiting up to [`ANNOUNCE_WAIT`] for an announcement); sends queries,
    /// receives replies.
    pub fn policy_client(&self) -> Result<PolicyClientPort, IpcError> {
        self.policy_client_with(self.config.wait)
    }

    /// The plant's port with a wait strategy other than the configured one.
    pub fn policy_client_with(&self, wait: WaitStrategy) -> Result<PolicyClientPort, IpcError> {
        let n = &self.names;
        let announcements = open_pubsub!(
            self.node,
            &n.policy_announce,
            ServerAnnouncement,
            buffer = 1,
            history = 1
        )
        .subscriber_builder()
        .buffer_size(1)
        .history_request(1)
        .create()
        .map_err(|e| port_err(&n.policy_announce, "subscriber", e))?;
        let give_up = Instant::now() + ANNOUNCE_WAIT;
        let announced = loop {
            if let Some(a) = newest_announcement(&announcements, &n.policy_announce)? {
                break a.incarnation;
            }
            if Instant::now() >= give_up {
                return Err(IpcError::NoServer {
                    service: n.policy_announce.clone(),
                });
            }
            // The history reaches a new subscriber when the announcer refreshes (every 20 ms).
            std::thread::sleep(Duration::from_millis(2));
        };
        Ok(PolicyClientPort {
            boards: ClientBoards::open(&self.node, n, announced)?,
            reply_listener: open_listener(&self.node, &n.policy_reply_wake, wait)?,
            query_wake: Wake::open(&self.node, &n.policy_query_wake)?,
            announcements,
            announced,
            wait,
            names: n.clone(),
            next_seq: session_seq_start(),
            pending: None,
            last_reply_seq: 0,
            stale: 0,
        })
    }
    /// The plant's port to the learner: sends transitions and episode events.
    pub fn transition_publisher(&self) -> Result<TransitionPublisher, IpcError> {
        let n = &self.names;
        let buffer = self.config.transition_buffer.max(1);
        let transitions = open_pubsub!(
            self.node,
            &n.transitions,
            TransitionMsg,
            buffer = buffer,
            history = 0
        );
        let episodes = open_pubsub!(
            self.node,
            &n.episodes,
            EpisodeEvent,
            buffer = EPISODE_BUFFER,
            history = 0
        );
        Ok(TransitionPublisher {
            transition_pub: transitions
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(|e| port_err(&n.transitions, "publisher", e))?,
            episode_pub: episodes
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(|e| port_err(&n.episodes, "publisher", e))?,
            wake: Wake::open(&self.node, &n.learner_wake)?,
            names: n.clone(),
        })
    }

    /// The learner's port from the plant: receives transitions and episode events.
    pub fn transition_subscriber(&self) -> Result<TransitionSubscriber, IpcError> {
        let n = &self.names;
        let buffer = self.config.transition_buffer.max(1);
        let transitions = open_pubsub!(
            self.node,
            &n.transitions,
            TransitionMsg,
            buffer = buffer,
            history = 0
        );
        let episodes = open_pubsub!(
            self.node,
            &n.episodes,
            EpisodeEvent,
            buffer = EPISODE_BUFFER,
            history = 0
        );
        Ok(TransitionSubscriber {
            own_node: *self.node.id(),
            transition_sub: transitions
                .subscriber_builder()
                .buffer_size(buffer)
                .create()
                .map_err(|e| port_err(&n.transitions, "subscriber", e))?,
            episode_sub: episodes
                .subscriber_builder()
                .buffer_size(EPISODE_BUFFER)
                .create()
                .map_err(|e| port_err(&n.episodes, "subscriber", e))?,
            listener: open_listener(&self.node, &n.learner_wake, self.config.wait)?,
            transitions,
            wait: self.config.wait,
            names: n.clone(),
        })
    }

    /// The policy server's port from the learner: receives the latest model.
    pub fn model_subscriber(&self) -> Result<ModelSubscriber, IpcError> {
        let n = &self.names;
        let service = open_model_service(&self.node, &n.model)?;
        let sub = service
            .subscriber_builder()
            .buffer_size(1)
            .history_request(1)
            .create()
            .map_err(|e| port_err(&n.model, "subscriber", e))?;
        Ok(ModelSubscriber {
            sub,
            listener: open_listener(&self.node, &n.model_wake, self.config.wait)?,
            names: n.clone(),
        })
    }
}

type ModelService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ModelHeader>;

fn open_model_service(node: &Node<Svc>, name: &str) -> Result<ModelService, IpcError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<[u8]>()
        .user_header::<ModelHeader>()
        .max_publishers(2)
        .max_subscribers(4)
        .max_nodes(16)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(2)
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| open_err(name, e))
}

/// Key of the single entry of the query and reply blackboards.
const BOARD_KEY: u64 = 0;

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<Svc, u64>;

/// Creates the blackboard `name` with one entry holding `initial`. The names of the query and
/// reply boards are new for every server incarnation, so the board does not exist yet; a
/// board of that name that does (an id drawn twice) is an error.
fn create_board<V: ZeroCopySend + Copy + 'static>(
    node: &Node<Svc>,
    name: &str,
    initial: V,
) -> Result<Board, IpcError> {
    node.service_builder(&service_name(name)?)
        .blackboard_creator::<u64>()
        .max_readers(BOARD_MAX_READERS)
        .max_nodes(BOARD_MAX_NODES)
        .add::<V>(BOARD_KEY, initial)
        .create()
        .map_err(|e| open_err(name, e))
}

/// Opens the existing blackboard `name` (created by the policy server).
fn open_board(node: &Node<Svc>, name: &str) -> Result<Board, IpcError> {
    node.service_builder(&service_name(name)?)
        .blackboard_opener::<u64>()
        .max_readers(BOARD_MAX_READERS)
        .max_nodes(BOARD_MAX_NODES)
        .open()
        .map_err(|e| open_err(name, e))
}

/// A board's reader port and its handle on the entry (the port must outlive the handle's use).
type BoardReader<V> = (Reader<Svc, u64>, EntryHandle<Svc, u64, V>);
/// A board's writer port and its handle on the entry.
type BoardWriter<V> = (Writer<Svc, u64>, EntryHandleMut<Svc, u64, V>);

/// A reader of `board` and its handle on the single entry.
fn board_reader<V: ZeroCopySend + Copy + 'static>(
    board: &Board,
    service: &str,
) -> Result<BoardReader<V>, IpcError> {
    let reader = board
        .reader_builder()
        .create()
        .map_err(|e| port_err(service, "reader", e))?;
    let entry = reader
        .entry::<V>(&BOARD_KEY)
        .map_err(|e| port_err(service, "reader entry", e))?;
    Ok((reader, entry))
}

/// The writer of `board` (`role` names who may hold it in errors) and its handle on the entry.
fn board_writer<V: ZeroCopySend + Copy + 'static>(
    board: &Board,
    service: &str,
    role: &'static str,
) -> Result<BoardWriter<V>, IpcError> {
    let writer = board
        .writer_builder()
        .create()
        .map_err(|e| port_err(service, role, e))?;
    let entry = writer
        .entry::<V>(&BOARD_KEY)
        .map_err(|e| port_err(service, "writer entry", e))?;
    Ok((writer, entry))
}

/// 64 bits that differ between processes, calls and moments (not cryptographic): the clock,
/// the pid and a per-process counter through the splitmix64 finaliser.
fn fresh_bits() -> u64 {
    static CALLS: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    let mut x = nanos
        ^ u64::from(std::process::id()).rotate_left(32)
        ^ CALLS.fetch_add(1, Ordering::Relaxed).rotate_left(48);
    x = (x ^ (x >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    x ^ (x >> 31)
}

/// First sequence number of a client session: derived from the clock so that a reply left on
/// the board by a previous session can never match a query of this one.
fn session_seq_start() -> u64 {
    // Random upper half, counter in the lower half (2^32 queries before it reaches the next
    // session's range); never 0, which means "no query".
    (fresh_bits() & 0xffff_ffff_0000_0000) | 1
}

/// A new policy-server incarnation id (never 0).
fn new_incarnation() -> u64 {
    fresh_bits().max(1)
}

/// The newest announcement queued on `sub`, if any (older ones are dropped).
fn newest_announcement(
    sub: &Subscriber<Svc, ServerAnnouncement, ()>,
    service: &str,
) -> Result<Option<ServerAnnouncement>, IpcError> {
    let mut newest = None;
    loop {
        match sub.receive() {
            Ok(Some(sample)) => newest = Some(*sample.payload()),
            Ok(None) => return Ok(newest),
            Err(e) => return Err(recv_err(service, e)),
        }
    }
}

/// The announcer of a policy server: a [`HistoryThread`] publishing the current incarnation.
struct Announcer {
    thread: HistoryThread<u64>,
}

impl Announcer {
    fn new(names: &ServiceNames, node_name: &str) -> Result<Self, IpcError> {
        let service = names.policy_announce.clone();
        let setup_service = service.clone();
        let node_name = node_name.to_string();
        let thread = HistoryThread::spawn(
            "pvi-announce",
            service,
            move || {
                let node = create_node(&node_name)?;
                let publisher = open_pubsub!(
                    node,
                    &setup_service,
                    ServerAnnouncement,
                    buffer = 1,
                    history = 1
                )
                .publisher_builder()
                .max_loaned_samples(1)
                .create()
                .map_err(|e| port_err(&setup_service, "publisher", e))?;
                Ok((node, publisher, setup_service))
            },
            |(_, publisher, service), incarnation| match incarnation {
                Some(id) => publisher
                    .send_copy(ServerAnnouncement::new(id))
                    .map(|_| ())
                    .map_err(|e| send_err(service, e)),
                None => {
                    let _ = publisher.update_connections();
                    Ok(())
                }
            },
        )?;
        Ok(Self { thread })
    }

    /// Announces `incarnation`; returns once it is in shared memory.
    fn announce(&self, incarnation: u64) -> Result<(), IpcError> {
        self.thread.send(incarnation)
    }
}

/// The query and reply boards of one server incarnation, from the server's side. Field order
/// is drop order: the entry handles before their ports, the ports before the services.
struct ServerBoards {
    query: EntryHandle<Svc, u64, ActionQuery>,
    reply: EntryHandleMut<Svc, u64, ActionReply>,
    _query_reader: Reader<Svc, u64>,
    _reply_writer: Writer<Svc, u64>,
    query_board: Board,
    reply_board: Board,
    incarnation: u64,
    query_name: String,
}

impl ServerBoards {
    /// Creates the boards of a new incarnation.
    fn create(node: &Node<Svc>, names: &ServiceNames) -> Result<Self, IpcError> {
        let incarnation = new_incarnation();
        let (query_name, reply_name) = (
            names.policy_query(incarnation),
            names.policy_reply(incarnation),
        );
        let query_board = create_board(node, &query_name, ActionQuery::EMPTY)?;
        let reply_board = create_board(node, &reply_name, ActionReply::EMPTY)?;
        let (query_reader, query) = board_reader(&query_board, &query_name)?;
        let (reply_writer, reply) = board_writer(&reply_board, &reply_name, "writer")?;
        Ok(Self {
            query,
            reply,
            _query_reader: query_reader,
            _reply_writer: reply_writer,
            query_board,
            reply_board,
            incarnation,
            query_name,
        })
    }
}

/// The query and reply boards of one server incarnation, from the plant's side.
struct ClientBoards {
    query: EntryHandleMut<Svc, u64, ActionQuery>,
    reply: EntryHandle<Svc, u64, ActionReply>,
    _query_writer: Writer<Svc, u64>,
    _reply_reader: Reader<Svc, u64>,
    _query_board: Board,
    _reply_board: Board,
    incarnation: u64,
    query_name: String,
    reply_name: String,
}

impl ClientBoards {
    /// Opens the boards of `incarnation`: fails while another plant writes its query board (or
    /// a killed plant's entry is still registered there, until the server renews).
    fn open(node: &Node<Svc>, names: &ServiceNames, incarnation: u64) -> Result<Self, IpcError> {
        let (query_name, reply_name) = (
            names.policy_query(incarnation),
            names.policy_reply(incarnation),
        );
        let query_board = open_board(node, &query_name)?;
        let reply_board = open_board(node, &reply_name)?;
        let (query_writer, query) =
            board_writer(&query_board, &query_name, "writer (one plant per stack)")?;
        let (reply_reader, reply) = board_reader(&reply_board, &reply_name)?;
        Ok(Self {
            query,
            reply,
            _query_writer: query_writer,
            _reply_reader: reply_reader,
            _query_board: query_board,
            _reply_board: reply_board,
            incarnation,
            query_name,
            reply_name,
        })
    }
}

/// The policy server's end of the action-query channel.
///
/// Queries and replies live on two iceoryx2 blackboards (one entry each, newest wins) of the
/// server's current incarnation: reading and writing them allocates nothing, unlike
/// publish-subscribe and request-response in iceoryx2 0.10, which allocate a reference-counted
/// handle for every sample sent.
pub struct PolicyServerPort {
    boards: ServerBoards,
    query_listener: Option<Listener<Svc>>,
    reply_wake: Wake,
    announcer: Announcer,
    own_node: UniqueNodeId,
    wait: WaitStrategy,
    names: ServiceNames,
    last_seq: u64,
    skipped: u64,
}

impl std::fmt::Debug for PolicyServerPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyServerPort")
            .field("service", &self.boards.query_name)
            .field("wait", &self.wait)
            .field("last_seq", &self.last_seq)
            .field("skipped", &self.skipped)
            .finish()
    }
}

/// The newest query on the board if it was not seen yet; updates `last_seq` and `skipped`.
fn take_new_query(
    entry: &EntryHandle<Svc, u64, ActionQuery>,
    last_seq: &mut u64,
    skipped: &mut u64,
    service: &str,
) -> Result<Option<ActionQuery>, IpcError> {
    let q: ActionQuery = *entry.get();
    if q.seq == 0 || q.seq == *last_seq {
        return Ok(None);
    }
    let gap = q.seq.wrapping_sub(*last_seq);
    if *last_seq != 0 && (2..1 << 20).contains(&gap) {
        *skipped += gap - 1;
    }
    *last_seq = q.seq;
    match q.validate() {
        Ok(()) => Ok(Some(q)),
        Err(e) => Err(IpcError::payload(service, e)),
    }
}

impl PolicyServerPort {
    /// The newest query, if one arrived since the last call. Queries overwritten before they
    /// were read (the plant moved on) are counted in [`Self::skipped_queries`]. An invalid query
    /// is an error (and is not returned again).
    pub fn try_receive_query(&mut self) -> Result<Option<ActionQuery>, IpcError> {
        take_new_query(
            &self.boards.query,
            &mut self.last_seq,
            &mut self.skipped,
            &self.boards.query_name,
        )
    }

    /// Waits for the next query until `deadline` (`None`: no limit) with the port's strategy.
    pub fn wait_query(
        &mut self,
        deadline: Option<Instant>,
    ) -> Result<Option<ActionQuery>, IpcError> {
        let Self {
            boards,
            query_listener,
            wait,
            names,
            last_seq,
            skipped,
            ..
        } = self;
        wait_until(
            *wait,
            query_listener.as_ref(),
            &names.policy_query_wake,
            deadline,
            || take_new_query(&boards.query, last_seq, skipped, &boards.query_name),
        )
    }

    /// Publishes `reply` to the plant (it replaces any earlier reply).
    pub fn send_reply(&self, reply: &ActionReply) -> Result<(), IpcError> {
        self.boards.reply.update_with_copy(*reply);
        self.reply_wake.notify(&self.names.policy_reply_wake)
    }

    /// Waits for a query (until `deadline`), answers it with `compute` and sends the reply with
    /// the query's sequence number and the measured compute time filled in. Returns the answered
    /// query, or `None` if none arrived in time.
    pub fn serve<F: FnMut(&ActionQuery) -> ActionReply>(
        &mut self,
        deadline: Option<Instant>,
        mut compute: F,
    ) -> Result<Option<ActionQuery>, IpcError> {
        let Some(query) = self.wait_query(deadline)? else {
            return Ok(None);
        };
        let t0 = Instant::now();
        let mut reply = compute(&query);
        reply.compute_ns = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
        reply.seq = query.seq;
        self.send_reply(&reply)?;
        Ok(Some(query))
    }

    /// Queries overwritten by a newer one before the server read them (over every incarnation
    /// of this port).
    pub fn skipped_queries(&self) -> u64 {
        self.skipped
    }

    /// The port's wait strategy.
    pub fn wait_strategy(&self) -> WaitStrategy {
        self.wait
    }

    /// The current incarnation (names the boards).
    pub fn incarnation(&self) -> u64 {
        self.boards.incarnation
    }

    /// The query board of the current incarnation (`<prefix>/policy/<id>/query`).
    pub fn query_service(&self) -> &str {
        &self.boards.query_name
    }

    /// The other nodes attached to the query board: the plant, when one is connected (dead-node
    /// detection; lists shared memory, so not for the query path).
    pub fn clients(&self) -> Result<Peers, IpcError> {
        peers_of(&self.boards.query_board, &self.own_node)
    }

    /// Removes the resources of every dead node attached to the query or reply board (all of
    /// them, not only its ports on these boards), waiting up to `timeout` for a process already
    /// doing it.
    pub fn clean_up_dead_clients(&self, timeout: Duration) {
        use iceoryx2::service::port_factory::PortFactory;
        self.boards.query_board.blocking_cleanup_dead_nodes(timeout);
        self.boards.reply_board.blocking_cleanup_dead_nodes(timeout);
    }

    /// Starts a new incarnation on `node` (the node this port was made on): new boards,
    /// announced to the plants; the old ones are let go of. For a lost plant, whose query-board
    /// entry iceoryx2 0.10 would keep taken for as long as the old board lives: the restarted
    /// plant takes the new board on its first try.
    pub fn renew(&mut self, node: &IpcNode) -> Result<(), IpcError> {
        self.boards = ServerBoards::create(&node.node, &self.names)?;
        self.last_seq = 0;
        self.announcer.announce(self.boards.incarnation)
    }
}

/// The plant's end of the action-query channel (see [`PolicyServerPort`]).
pub struct PolicyClientPort {
    boards: ClientBoards,
    reply_listener: Option<Listener<Svc>>,
    query_wake: Wake,
    announcements: Subscriber<Svc, ServerAnnouncement, ()>,
    announced: u64,
    wait: WaitStrategy,
    names: ServiceNames,
    next_seq: u64,
    pending: Option<u64>,
    last_reply_seq: u64,
    stale: u64,
}

impl std::fmt::Debug for PolicyClientPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyClientPort")
            .field("service", &self.boards.query_name)
            .field("wait", &self.wait)
            .field("pending", &self.pending)
            .field("stale", &self.stale)
            .finish()
    }
}

/// The reply to `pending` if it is on the board; other new replies are counted as stale.
fn take_reply(
    entry: &EntryHandle<Svc, u64, ActionReply>,
    pending: &mut Option<u64>,
    last_reply_seq: &mut u64,
    stale: &mut u64,
    service: &str,
) -> Result<Option<ActionReply>, IpcError> {
    let r: ActionReply = *entry.get();
    if r.seq == 0 || r.seq == *last_reply_seq {
        return Ok(None);
    }
    *last_reply_seq = r.seq;
    if Some(r.seq) != *pending {
        *stale += 1;
        return Ok(None);
    }
    *pending = None;
    match r.validate() {
        Ok(()) => Ok(Some(r)),
        Err(e) => Err(IpcError::payload(service, e)),
    }
}

impl PolicyClientPort {
    /// Sends a query for `state` and returns its sequence number; a reply to an earlier query
    /// that arrives later is discarded.
    pub fn send_query(&mut self, state: &[f64]) -> Result<u64, IpcError> {
        let query = ActionQuery::new(0, state)
            .map_err(|e| IpcError::payload(&self.boards.query_name, e))?;
        self.send(query)
    }

    /// Sends `query` (its `seq` is replaced by the port's next sequence number, which is
    /// returned); the query is re-validated.
    pub fn send(&mut self, mut query: ActionQuery) -> Result<u64, IpcError> {
        query
            .validate()
            .map_err(|e| IpcError::payload(&self.boards.query_name, e))?;
        let seq = self.next_seq;
        self.next_seq = match self.next_seq.wrapping_add(1) {
            0 => 1,
            s => s,
        };
        query.seq = seq;
        self.pending = Some(seq);
        self.boards.query.update_with_copy(query);
        self.query_wake.notify(&self.names.policy_query_wake)?;
        Ok(seq)
    }

    /// The reply to the last query sent, if it has arrived. Replies to older queries are
    /// discarded and counted in [`Self::stale_replies`]; an invalid reply is an error.
    pub fn try_receive_reply(&mut self) -> Result<Option<ActionReply>, IpcError> {
        take_reply(
            &self.boards.reply,
            &mut self.pending,
            &mut self.last_reply_seq,
            &mut self.stale,
            &self.boards.reply_name,
        )
    }

    /// Waits for the reply to the last query until `deadline` with the port's strategy;
    /// `None` if it did not arrive in time (the caller then applies the safe action).
    pub fn wait_reply(&mut self, deadline: Instant) -> Result<Option<ActionReply>, IpcError> {
        let Self {
            boards,
            reply_listener,
            wait,
            names,
            pending,
            last_reply_seq,
            stale,
            ..
        } = self;
        if pending.is_none() {
            return Ok(None);
        }
        wait_until(
            *wait,
            reply_listener.as_ref(),
            &names.policy_reply_wake,
            Some(deadline),
            || {
                take_reply(
                    &boards.reply,
                    pending,
                    last_reply_seq,
                    stale,
                    &boards.reply_name,
                )
            },
        )
    }

    /// Sends a query for `state` and waits for its reply until `deadline`.
    pub fn query(
        &mut self,
        state: &[f64],
        deadline: Instant,
    ) -> Result<Option<ActionReply>, IpcError> {
        self.send_query(state)?;
        self.wait_reply(deadline)
    }

    /// Follows the policy server to the incarnation it announced last, on `node` (the node
    /// this port was made on): when that is not the one this port talks to (the server was
    /// restarted, or renewed its boards after losing a plant), opens its boards. Returns whether
    /// it switched; an error leaves the port on its old boards (try again later). Cheap when
    /// nothing was announced (no system call, no allocation): call it when a reply is late.
    pub fn follow_server(&mut self, node: &IpcNode) -> Result<bool, IpcError> {
        if let Some(a) = newest_announcement(&self.announcements, &self.names.policy_announce)? {
            self.announced = a.incarnation;
        }
        if self.announced == self.boards.incarnation {
            return Ok(false);
        }
        self.boards = ClientBoards::open(&node.node, &self.names, self.announced)?;
        self.last_reply_seq = 0;
        Ok(true)
    }

    /// The server incarnation whose boards this port uses.
    pub fn server_incarnation(&self) -> u64 {
        self.boards.incarnation
    }

    /// Sequence number of the query still waiting for its reply, if any.
    pub fn pending(&self) -> Option<u64> {
        self.pending
    }

    /// Replies discarded because they answered an older query.
    pub fn stale_replies(&self) -> u64 {
        self.stale
    }

    /// The port's wait strategy.
    pub fn wait_strategy(&self) -> WaitStrategy {
        self.wait
    }
}
/// The plant's end of the transition stream to the learner.
pub struct TransitionPublisher {
    transition_pub: Publisher<Svc, TransitionMsg, ()>,
    episode_pub: Publisher<Svc, EpisodeEvent, ()>,
    wake: Wake,
    names: ServiceNames,
}

impl std::fmt::Debug for TransitionPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TransitionPublisher")
            .field("service", &self.names.transitions)
            .finish()
    }
}

impl TransitionPublisher {
    /// Sends one transition (re-validated first).
    pub fn send_transition(&self, msg: &TransitionMsg) -> Result<(), IpcError> {
        msg.validate()
            .map_err(|e| IpcError::payload(&self.names.transitions, e))?;
        let sample = self
            .transition_pub
            .loan_uninit()
            .map_err(|e| loan_err(&self.names.transitions, e))?;
        sample
            .write_payload(*msg)
            .send()
            .map_err(|e| send_err(&self.names.transitions, e))?;
        self.wake.notify(&self.names.learner_wake)
    }

    /// Sends an episode start or end. Send the end only after the episode's last transition:
    /// the learner then finds all of them queued.
    pub fn send_episode_event(&self, event: &EpisodeEvent) -> Result<(), IpcError> {
        event
            .validate()
            .map_err(|e| IpcError::payload(&self.names.episodes, e))?;
        let sample = self
            .episode_pub
            .loan_uninit()
            .map_err(|e| loan_err(&self.names.episodes, e))?;
        sample
            .write_payload(*event)
            .send()
            .map_err(|e| send_err(&self.names.episodes, e))?;
        self.wake.notify(&self.names.learner_wake)
    }
}

/// The learner's end of the transition stream.
pub struct TransitionSubscriber {
    transition_sub: Subscriber<Svc, TransitionMsg, ()>,
    episode_sub: Subscriber<Svc, EpisodeEvent, ()>,
    listener: Option<Listener<Svc>>,
    transitions:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, TransitionMsg, ()>,
    own_node: UniqueNodeId,
    wait: WaitStrategy,
    names: ServiceNames,
}

impl std::fmt::Debug for TransitionSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TransitionSubscriber")
            .field("service", &self.names.transitions)
            .field("wait", &self.wait)
            .finish()
    }
}

impl TransitionSubscriber {
    /// The other nodes that publish on the transition service: the plant, when one is connected
    /// (dead-node detection; a recorder listening beside the learner is not one of them).
    pub fn publishers(&self) -> Result<Peers, IpcError> {
        let mut publishing = Vec::new();
        self.transitions.dynamic_config().list_publishers(|p| {
            publishing.push(p.node_id);
            CallbackProgression::Continue
        });
        peers_among(&self.transitions, &self.own_node, |id| {
            publishing.contains(id)
        })
    }

    /// The oldest queued transition, if any; an invalid one is an error (and is consumed).
    pub fn try_receive_transition(&self) -> Result<Option<TransitionMsg>, IpcError> {
        match self.transition_sub.receive() {
            Ok(Some(sample)) => {
                let msg = *sample.payload();
                msg.validate()
                    .map_err(|e| IpcError::payload(&self.names.transitions, e))?;
                Ok(Some(msg))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(recv_err(&self.names.transitions, e)),
        }
    }

    /// The oldest queued episode event, if any.
    pub fn try_receive_episode_event(&self) -> Result<Option<EpisodeEvent>, IpcError> {
        match self.episode_sub.receive() {
            Ok(Some(sample)) => {
                let ev = *sample.payload();
                ev.validate()
                    .map_err(|e| IpcError::payload(&self.names.episodes, e))?;
                Ok(Some(ev))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(recv_err(&self.names.episodes, e)),
        }
    }

    /// Appends every queued valid transition to `out` and returns how many were appended;
    /// invalid ones are skipped and counted in the second number.
    pub fn drain_transitions(
        &self,
        out: &mut Vec<TransitionMsg>,
    ) -> Result<(usize, usize), IpcError> {
        drain_valid(
            &self.transition_sub,
            &self.names.transitions,
            |m| m.validate().is_ok(),
            out,
        )
    }

    /// Waits until a transition or an episode event is queued, or `deadline` passes
    /// (`None`: no limit); returns whether something is queued.
    pub fn wait(&self, deadline: Option<Instant>) -> Result<bool, IpcError> {
        let r = wait_until(
            self.wait,
            self.listener.as_ref(),
            &self.names.learner_wake,
            deadline,
            || {
                let t = self
                    .transition_sub
                    .has_samples()
                    .map_err(|e| recv_err(&self.names.transitions, e))?;
                let e = self
                    .episode_sub
                    .has_samples()
                    .map_err(|e| recv_err(&self.names.episodes, e))?;
                Ok((t || e).then_some(()))
            },
        )?;
        Ok(r.is_some())
    }
}

/// A received model: header and serialised body, read in place from shared memory.
pub struct ModelSample {
    sample: Sample<Svc, [u8], ModelHeader>,
}

impl std::fmt::Debug for ModelSample {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelSample")
            .field("header", self.header())
            .finish()
    }
}

impl ModelSample {
    /// The model's header.
    pub fn header(&self) -> &ModelHeader {
        self.sample.user_header()
    }

    /// The serialised model (already checked against the header's length and checksum).
    pub fn body(&self) -> &[u8] {
        self.sample.payload()
    }
}

/// The policy server's end of the model distribution (latest model wins).
pub struct ModelSubscriber {
    sub: Subscriber<Svc, [u8], ModelHeader>,
    listener: Option<Listener<Svc>>,
    names: ServiceNames,
}

impl std::fmt::Debug for ModelSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelSubscriber")
            .field("service", &self.names.model)
            .finish()
    }
}

impl ModelSubscriber {
    /// Whether a model is waiting to be received (cheap, allocates nothing: the policy server
    /// checks it before answering each query, so a query never meets a stale model).
    pub fn has_pending(&self) -> Result<bool, IpcError> {
        self.sub
            .has_samples()
            .map_err(|e| recv_err(&self.names.model, e))
    }

    /// The newest model received since the last call, if any (older ones are dropped). A
    /// subscriber created after the publication still gets the latest model (service history)
    /// within a few tens of milliseconds. A body that fails its checksum is an error.
    pub fn try_receive_latest(&self) -> Result<Option<ModelSample>, IpcError> {
        let mut latest = None;
        loop {
            match self.sub.receive() {
                Ok(Some(sample)) => latest = Some(sample),
                Ok(None) => break,
                Err(e) => return Err(recv_err(&self.names.model, e)),
            }
        }
        match latest {
            Some(sample) => {
                let model = ModelSample { sample };
                model
                    .header()
                    .verify_body(model.body())
                    .map_err(|e| IpcError::payload(&self.names.model, e))?;
                Ok(Some(model))
            }
            None => Ok(None),
        }
    }

    /// Waits until a model is available or `deadline` passes.
    pub fn wait_latest(&self, deadline: Instant) -> Result<Option<ModelSample>, IpcError> {
        loop {
            if let Some(m) = self.try_receive_latest()? {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let slice = (deadline - now).min(MODEL_WAIT_SLICE);
            match &self.listener {
                Some(l) if slice >= Duration::from_micros(2) => {
                    let wait_deadline = Some(now + slice);
                    // Wakes on a publication; history for a late subscriber arrives silently,
                    // hence the bounded slice.
                    let _: Option<()> = wait_until(
                        WaitStrategy::Block,
                        Some(l),
                        &self.names.model_wake,
                        wait_deadline,
                        || Ok(None),
                    )?;
                }
                _ => std::thread::sleep(slice.min(Duration::from_millis(1))),
            }
        }
    }
}

/// A publisher on a thread (and iceoryx2 node) of its own that keeps serving its latest sample
/// to subscribers that connect later: iceoryx2 delivers a service's history only when the
/// publisher updates its connections, which the thread does every [`HISTORY_REFRESH`]. The
/// handle can be moved between threads. Commands `C` are handed to the thread one at a time;
/// [`Self::send`] returns the thread's result.
struct HistoryThread<C> {
    cmd: Option<mpsc::Sender<C>>,
    done: mpsc::Receiver<Result<(), IpcError>>,
    thread: Option<JoinHandle<()>>,
    service: String,
}

impl<C: Send + 'static> HistoryThread<C> {
    /// Starts the thread: `setup` makes its ports (on the thread: they are `!Send`), then
    /// `step` runs with `Some(command)` for each command and `None` to refresh the connections.
    fn spawn<S, Setup, Step>(
        thread_name: &str,
        service: String,
        setup: Setup,
        mut step: Step,
    ) -> Result<Self, IpcError>
    where
        Setup: FnOnce() -> Result<S, IpcError> + Send + 'static,
        Step: FnMut(&S, Option<C>) -> Result<(), IpcError> + Send + 'static,
    {
        let (cmd_tx, cmd_rx) = mpsc::channel::<C>();
        let (done_tx, done_rx) = mpsc::channel::<Result<(), IpcError>>();
        let thread = std::thread::Builder::new()
            .name(thread_name.to_string())
            .spawn(move || {
                let state = match setup() {
                    Ok(state) => state,
                    Err(e) => {
                        let _ = done_tx.send(Err(e));
                        return;
                    }
                };
                if done_tx.send(Ok(())).is_err() {
                    return;
                }
                loop {
                    match cmd_rx.recv_timeout(HISTORY_REFRESH) {
                        Ok(cmd) => {
                            if done_tx.send(step(&state, Some(cmd))).is_err() {
                                return;
                            }
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {
                            let _ = step(&state, None);
                        }
                        Err(mpsc::RecvTimeoutError::Disconnected) => return,
                    }
                }
            })
            .map_err(|e| IpcError::CreatePort {
                service: service.clone(),
                port: "publisher thread",
                source: Iceoryx2Error::system(e),
            })?;
        let mut this = Self {
            cmd: Some(cmd_tx),
            done: done_rx,
            thread: Some(thread),
            service,
        };
        match this.done.recv() {
            Ok(Ok(())) => Ok(this),
            Ok(Err(e)) => {
                this.stop();
                Err(e)
            }
            Err(_) => {
                this.stop();
                Err(this.lost())
            }
        }
    }

    fn lost(&self) -> IpcError {
        IpcError::PublisherThread {
            service: self.service.clone(),
        }
    }

    /// Hands `cmd` to the thread and returns its outcome.
    fn send(&self, cmd: C) -> Result<(), IpcError> {
        let tx = self.cmd.as_ref().ok_or_else(|| self.lost())?;
        tx.send(cmd).map_err(|_| self.lost())?;
        self.done.recv().map_err(|_| self.lost())?
    }

    fn stop(&mut self) {
        self.cmd = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl<C> Drop for HistoryThread<C> {
    fn drop(&mut self) {
        self.cmd = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The learner's end of the model distribution. It owns a thread (with its own iceoryx2 node,
/// a [`HistoryThread`]) that publishes and keeps serving the latest model to subscribers that
/// connect later; the handle itself can be moved between threads.
pub struct ModelPublisher {
    thread: HistoryThread<(ModelHeader, Vec<u8>)>,
}

impl std::fmt::Debug for ModelPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelPublisher")
            .field("service", &self.thread.service)
            .finish()
    }
}

impl ModelPublisher {
    /// Starts the publisher thread with a node named `node_name`.
    pub fn new(config: &IpcConfig, node_name: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&config.prefix)?;
        let initial_bytes = config.model_initial_bytes.max(1);
        let node_name = node_name.to_string();
        let thread = HistoryThread::spawn(
            "pvi-model-pub",
            names.model.clone(),
            move || {
                let node = create_node(&node_name)?;
                let service = open_model_service(&node, &names.model)?;
                let publisher = service
                    .publisher_builder()
                    .initial_max_slice_len(initial_bytes)
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .max_loaned_samples(1)
                    .create()
                    .map_err(|e| port_err(&names.model, "publisher", e))?;
                let wake = Wake::open(&node, &names.model_wake)?;
                Ok((node, publisher, wake, names))
            },
            |(_, publisher, wake, names), cmd: Option<(ModelHeader, Vec<u8>)>| {
                let Some((header, body)) = cmd else {
                    // Delivers the history (latest model) to subscribers that connected meanwhile.
                    let _ = publisher.update_connections();
                    return Ok(());
                };
                let mut sample = publisher
                    .loan_slice_uninit(body.len())
                    .map_err(|e| loan_err(&names.model, e))?;
                *sample.user_header_mut() = header;
                sample
                    .write_from_slice(&body)
                    .send()
                    .map_err(|e| send_err(&names.model, e))?;
                wake.notify(&names.model_wake)
            },
        )?;
        Ok(Self { thread })
    }

    /// Publishes `body` as the latest model; `header.body_len` and `header.checksum` are filled
    /// in from `body`. Returns once the model is in shared memory.
    pub fn publish(&self, header: ModelHeader, body: &[u8]) -> Result<(), IpcError> {
        let mut header = header;
        let filled = ModelHeader::for_body(header.version, header.format, body);
        header.body_len = filled.body_len;
        header.checksum = filled.checksum;
        self.thread.send((header, body.to_vec()))
    }
}
