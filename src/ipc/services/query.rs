//! The action-query channel: the policy server's and the plant's ends, the server's
//! announcement of its incarnation, and the boards of one incarnation from either side.

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::reader::EntryHandle;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;

use super::boards::{
    create_board, new_incarnation, open_board, session_seq_start, BoardPair, BoardValue,
};
use super::common::{
    create_node, open_err, open_pubsub, port_err, recv_err, send_err, service_name,
};
use super::history::HistoryThread;
use super::names::ServiceNames;
use super::node::IpcNode;
use super::wake::{open_listener, Wake};
use crate::ipc::error::IpcError;
use crate::ipc::messages::{ActionQuery, ActionReply, ServerAnnouncement};
use crate::ipc::peers::{peers_of, Peers};
use crate::ipc::variant::Svc;
use crate::ipc::wait::{wait_until, WaitStrategy};

/// How long [`IpcNode::policy_client`] waits for a policy server's announcement.
pub const ANNOUNCE_WAIT: Duration = Duration::from_secs(2);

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

/// The boards of one server incarnation from the server's side: it reads queries and writes
/// replies.
type ServerBoards = BoardPair<ActionQuery, ActionReply>;
/// The boards of one server incarnation from the plant's side: it writes queries and reads
/// replies.
type ClientBoards = BoardPair<ActionReply, ActionQuery>;

/// Creates the boards of a new incarnation.
fn create_server_boards(node: &Node<Svc>, names: &ServiceNames) -> Result<ServerBoards, IpcError> {
    let incarnation = new_incarnation();
    let (query_name, reply_name) = (
        names.policy_query(incarnation),
        names.policy_reply(incarnation),
    );
    let query_board = create_board(node, &query_name, ActionQuery::EMPTY)?;
    let reply_board = create_board(node, &reply_name, ActionReply::EMPTY)?;
    BoardPair::new(
        incarnation,
        (query_board, query_name),
        (reply_board, reply_name),
        "writer",
    )
}

/// Opens the boards of `incarnation`: fails while another plant writes its query board (or a
/// killed plant's entry is still registered there, until the server renews).
fn open_client_boards(
    node: &Node<Svc>,
    names: &ServiceNames,
    incarnation: u64,
) -> Result<ClientBoards, IpcError> {
    let (query_name, reply_name) = (
        names.policy_query(incarnation),
        names.policy_reply(incarnation),
    );
    let query_board = open_board(node, &query_name)?;
    let reply_board = open_board(node, &reply_name)?;
    BoardPair::new(
        incarnation,
        (reply_board, reply_name),
        (query_board, query_name),
        "writer (one plant per stack)",
    )
}

/// What both ends of the action-query channel hold besides their counters: the boards of the
/// incarnation they talk over, a listener on their own wake service (only when their strategy
/// blocks) and a notifier on the other end's. Field order is drop order (boards first).
struct QueryEnd<R: BoardValue, W: BoardValue> {
    boards: BoardPair<R, W>,
    listener: Option<Listener<Svc>>,
    wake: Wake,
    wait: WaitStrategy,
    /// The wake service this end listens on.
    heard: String,
    /// The wake service this end notifies.
    woken: String,
}

impl<R: BoardValue, W: BoardValue> QueryEnd<R, W> {
    /// The end on `boards` that listens on the wake service `heard` (if `wait` blocks) and
    /// notifies `woken`.
    fn new(
        node: &Node<Svc>,
        boards: BoardPair<R, W>,
        heard: &str,
        woken: &str,
        wait: WaitStrategy,
    ) -> Result<Self, IpcError> {
        Ok(Self {
            boards,
            listener: open_listener(node, heard, wait)?,
            wake: Wake::open(node, woken)?,
            wait,
            heard: heard.to_string(),
            woken: woken.to_string(),
        })
    }

    /// Writes `value` to the other end's board (it replaces the earlier one) and wakes it.
    fn post(&self, value: W) -> Result<(), IpcError> {
        self.boards.write.update_with_copy(value);
        self.wake.notify(&self.woken)
    }

    /// Polls `take` on this end's board (its entry and service name) with the end's strategy
    /// until it returns something or `deadline` passes (`None`: no limit).
    fn wait_for<T>(
        &self,
        deadline: Option<Instant>,
        mut take: impl FnMut(&EntryHandle<Svc, u64, R>, &str) -> Result<Option<T>, IpcError>,
    ) -> Result<Option<T>, IpcError> {
        wait_until(
            self.wait,
            self.listener.as_ref(),
            &self.heard,
            deadline,
            || take(&self.boards.read, &self.boards.read_name),
        )
    }
}

/// The policy server's end of the action-query channel.
///
/// Queries and replies live on two iceoryx2 blackboards (one entry each, newest wins) of the
/// server's current incarnation: reading and writing them allocates nothing, unlike
/// publish-subscribe and request-response in iceoryx2 0.10, which allocate a reference-counted
/// handle for every sample sent.
pub struct PolicyServerPort {
    end: QueryEnd<ActionQuery, ActionReply>,
    announcer: Announcer,
    own_node: UniqueNodeId,
    names: ServiceNames,
    last_seq: u64,
    skipped: u64,
}

impl std::fmt::Debug for PolicyServerPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyServerPort")
            .field("service", &self.end.boards.read_name)
            .field("wait", &self.end.wait)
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
            &self.end.boards.read,
            &mut self.last_seq,
            &mut self.skipped,
            &self.end.boards.read_name,
        )
    }

    /// Waits for the next query until `deadline` (`None`: no limit) with the port's strategy.
    pub fn wait_query(
        &mut self,
        deadline: Option<Instant>,
    ) -> Result<Option<ActionQuery>, IpcError> {
        let Self {
            end,
            last_seq,
            skipped,
            ..
        } = self;
        end.wait_for(deadline, |entry, service| {
            take_new_query(entry, last_seq, skipped, service)
        })
    }

    /// Publishes `reply` to the plant (it replaces any earlier reply).
    pub fn send_reply(&self, reply: &ActionReply) -> Result<(), IpcError> {
        self.end.post(*reply)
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
        self.end.wait
    }

    /// The current incarnation (names the boards).
    pub fn incarnation(&self) -> u64 {
        self.end.boards.incarnation
    }

    /// The query board of the current incarnation (`<prefix>/policy/<id>/query`).
    pub fn query_service(&self) -> &str {
        &self.end.boards.read_name
    }

    /// The other nodes attached to the query board: the plant, when one is connected (dead-node
    /// detection; lists shared memory, so not for the query path).
    pub fn clients(&self) -> Result<Peers, IpcError> {
        peers_of(&self.end.boards.read_board, &self.own_node)
    }

    /// Removes the resources of every dead node attached to the query or reply board (all of
    /// them, not only its ports on these boards), waiting up to `timeout` for a process already
    /// doing it.
    pub fn clean_up_dead_clients(&self, timeout: Duration) {
        use iceoryx2::service::port_factory::PortFactory;
        self.end
            .boards
            .read_board
            .blocking_cleanup_dead_nodes(timeout);
        self.end
            .boards
            .write_board
            .blocking_cleanup_dead_nodes(timeout);
    }

    /// Starts a new incarnation on `node` (the node this port was made on): new boards,
    /// announced to the plants; the old ones are let go of. For a lost plant, whose query-board
    /// entry iceoryx2 0.10 would keep taken for as long as the old board lives: the restarted
    /// plant takes the new board on its first try.
    pub fn renew(&mut self, node: &IpcNode) -> Result<(), IpcError> {
        self.end.boards = create_server_boards(&node.node, &self.names)?;
        self.last_seq = 0;
        self.announcer.announce(self.end.boards.incarnation)
    }
}

/// The plant's end of the action-query channel (see [`PolicyServerPort`]).
pub struct PolicyClientPort {
    end: QueryEnd<ActionReply, ActionQuery>,
    announcements: Subscriber<Svc, ServerAnnouncement, ()>,
    announced: u64,
    names: ServiceNames,
    next_seq: u64,
    pending: Option<u64>,
    last_reply_seq: u64,
    stale: u64,
}

impl std::fmt::Debug for PolicyClientPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyClientPort")
            .field("service", &self.end.boards.write_name)
            .field("wait", &self.end.wait)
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
            .map_err(|e| IpcError::payload(&self.end.boards.write_name, e))?;
        self.send(query)
    }

    /// Sends `query` (its `seq` is replaced by the port's next sequence number, which is
    /// returned); the query is re-validated.
    pub fn send(&mut self, mut query: ActionQuery) -> Result<u64, IpcError> {
        query
            .validate()
            .map_err(|e| IpcError::payload(&self.end.boards.write_name, e))?;
        let seq = self.next_seq;
        self.next_seq = match self.next_seq.wrapping_add(1) {
            0 => 1,
            s => s,
        };
        query.seq = seq;
        self.pending = Some(seq);
        self.end.post(query)?;
        Ok(seq)
    }

    /// The reply to the last query sent, if it has arrived. Replies to older queries are
    /// discarded and counted in [`Self::stale_replies`]; an invalid reply is an error.
    pub fn try_receive_reply(&mut self) -> Result<Option<ActionReply>, IpcError> {
        take_reply(
            &self.end.boards.read,
            &mut self.pending,
            &mut self.last_reply_seq,
            &mut self.stale,
            &self.end.boards.read_name,
        )
    }

    /// Waits for the reply to the last query until `deadline` with the port's strategy;
    /// `None` if it did not arrive in time (the caller then applies the safe action).
    pub fn wait_reply(&mut self, deadline: Instant) -> Result<Option<ActionReply>, IpcError> {
        let Self {
            end,
            pending,
            last_reply_seq,
            stale,
            ..
        } = self;
        if pending.is_none() {
            return Ok(None);
        }
        end.wait_for(Some(deadline), |entry, service| {
            take_reply(entry, pending, last_reply_seq, stale, service)
        })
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
        if self.announced == self.end.boards.incarnation {
            return Ok(false);
        }
        self.end.boards = open_client_boards(&node.node, &self.names, self.announced)?;
        self.last_reply_seq = 0;
        Ok(true)
    }

    /// The server incarnation whose boards this port uses.
    pub fn server_incarnation(&self) -> u64 {
        self.end.boards.incarnation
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
        self.end.wait
    }
}

impl IpcNode {
    /// The policy server's port: picks a fresh incarnation, creates its query and reply boards
    /// and announces it (see the module documentation); receives queries, sends replies.
    pub fn policy_server(&self) -> Result<PolicyServerPort, IpcError> {
        self.policy_server_with(self.config.wait)
    }

    /// The policy server's port with a wait strategy other than the configured one.
    pub fn policy_server_with(&self, wait: WaitStrategy) -> Result<PolicyServerPort, IpcError> {
        let n = &self.names;
        let boards = create_server_boards(&self.node, n)?;
        let announcer = Announcer::new(n, &format!("{}-announce", self.node_name))?;
        announcer.announce(boards.incarnation)?;
        Ok(PolicyServerPort {
            own_node: *self.node.id(),
            end: QueryEnd::new(
                &self.node,
                boards,
                &n.policy_query_wake,
                &n.policy_reply_wake,
                wait,
            )?,
            announcer,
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
            end: QueryEnd::new(
                &self.node,
                open_client_boards(&self.node, n, announced)?,
                &n.policy_reply_wake,
                &n.policy_query_wake,
                wait,
            )?,
            announcements,
            announced,
            names: n.clone(),
            next_seq: session_seq_start(),
            pending: None,
            last_reply_seq: 0,
            stale: 0,
        })
    }
}
