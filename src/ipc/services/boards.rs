//! The single-entry blackboards of the action-query channel: creating and opening them, their
//! reader and writer ends, and the fresh ids that name them.

use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::node::Node;
use iceoryx2::port::reader::{EntryHandle, Reader};
use iceoryx2::port::writer::{EntryHandleMut, Writer};
use iceoryx2::prelude::ZeroCopySend;

use super::common::{open_err, port_err, service_name};
use crate::ipc::error::IpcError;
use crate::ipc::variant::Svc;

/// Readers a query or reply blackboard supports.
const BOARD_MAX_READERS: usize = 4;
/// Nodes that can open a query or reply blackboard.
const BOARD_MAX_NODES: usize = 16;

/// Key of the single entry of the query and reply blackboards.
const BOARD_KEY: u64 = 0;

type Board = iceoryx2::service::port_factory::blackboard::PortFactory<Svc, u64>;

/// Creates the blackboard `name` with one entry holding `initial`. The names of the query and
/// reply boards are new for every server incarnation, so the board does not exist yet; a
/// board of that name that does (an id drawn twice) is an error.
pub(super) fn create_board<V: ZeroCopySend + Copy + 'static>(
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
pub(super) fn open_board(node: &Node<Svc>, name: &str) -> Result<Board, IpcError> {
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
pub(super) fn session_seq_start() -> u64 {
    // Random upper half, counter in the lower half (2^32 queries before it reaches the next
    // session's range); never 0, which means "no query".
    (fresh_bits() & 0xffff_ffff_0000_0000) | 1
}

/// A new policy-server incarnation id (never 0).
pub(super) fn new_incarnation() -> u64 {
    fresh_bits().max(1)
}

/// What a query or reply board holds: plain data iceoryx2 copies in and out of shared memory.
pub(super) trait BoardValue: ZeroCopySend + Copy + 'static {}
impl<T: ZeroCopySend + Copy + 'static> BoardValue for T {}

/// One end's view of the two boards of a server incarnation: it reads `R` from one and writes
/// `W` to the other (the server reads queries and writes replies, the plant the reverse), so
/// one type serves both ends of the query channel. Field order is drop order: the entry handles
/// before their ports, the ports before the services.
pub(super) struct BoardPair<R: BoardValue, W: BoardValue> {
    pub(super) read: EntryHandle<Svc, u64, R>,
    pub(super) write: EntryHandleMut<Svc, u64, W>,
    _reader: Reader<Svc, u64>,
    _writer: Writer<Svc, u64>,
    pub(super) read_board: Board,
    pub(super) write_board: Board,
    /// The server incarnation the boards belong to.
    pub(super) incarnation: u64,
    pub(super) read_name: String,
    pub(super) write_name: String,
}

impl<R: BoardValue, W: BoardValue> BoardPair<R, W> {
    /// The ends on `read` and `write` (each a board and its service name). The writer is taken
    /// first (`writer_role` names who may hold it in errors): when another process holds it,
    /// no reader is made.
    pub(super) fn new(
        incarnation: u64,
        (read_board, read_name): (Board, String),
        (write_board, write_name): (Board, String),
        writer_role: &'static str,
    ) -> Result<Self, IpcError> {
        let (writer, write) = board_writer(&write_board, &write_name, writer_role)?;
        let (reader, read) = board_reader(&read_board, &read_name)?;
        Ok(Self {
            read,
            write,
            _reader: reader,
            _writer: writer,
            read_board,
            write_board,
            incarnation,
            read_name,
            write_name,
        })
    }
}
