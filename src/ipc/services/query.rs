//! The action-query channel: the policy server's and the plant's ends, the server's
//! announcement of its incarnation, and the boards of one incarnation from either side.

use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::writer::{EntryHandleMut, Writer};

use super::boards::{
    board_reader, board_writer, create_board, new_incarnation, open_board, session_seq_start, Board,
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
pub(super) fn newest_announcement(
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
pub(super) struct Announcer {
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
pub(super) struct ServerBoards {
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
pub(super) struct ClientBoards {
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
pub(super) fn take_new_query(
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
pub(super) fn take_reply(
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

impl IpcNode {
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
}
