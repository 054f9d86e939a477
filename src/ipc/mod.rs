//! Inter-process communication between the plant, the learner and the policy server over
//! iceoryx2 zero-copy shared-memory services.
//!
//! - [`messages`]: the `#[repr(C)]` plain-data payloads and their validation.
//! - [`services`]: service names derived from a prefix, and typed ports for every process
//!   (policy server and client, transition stream, model distribution).
//! - [`telemetry`]: the plant's per-tick telemetry (a lock-free queue and a publisher thread).
//! - [`config`]: the `[stack.ipc]` settings shared by the processes of one stack.
//! - [`variant`]: the iceoryx2 service variant every port is built on.
//! - [`wait`]: how a receiver waits for data (busy spin, spin then block, block).
//! - [`cleanup_stale_nodes`]: removal of resources left behind by processes that died.
//! - [`peers`]: dead-node detection (is the process a port talks to still attached?).
//!
//! # Action queries
//!
//! Queries and replies travel over two single-entry iceoryx2 blackboards (newest value wins),
//! each with an event service that wakes a blocked receiver. The choice was made by measurement
//! (`cargo bench --bench ipc_roundtrip`, which compares the three candidates between two
//! processes):
//!
//! - publish-subscribe and request-response both allocate on every send in iceoryx2 0.10
//!   (`Publisher::loan_uninit` / `Client::loan_uninit` / `ActiveRequest::loan_uninit` create an
//!   `Rc` for the sample's shared state, and `Server::receive` an `Arc` loan counter per
//!   request), which breaks the rule that the query path allocates nothing after setup;
//! - the blackboard write (`update_with_copy`) and read (`get`) allocate nothing and take no
//!   lock (a two-cell sequence-counted copy), and with the default blocking wait its round
//!   trip had the lowest p99 of the three in every run (≈ 40–80 µs against 120–250 µs); with
//!   spinning waits the ranking changed from run to run with the load on the two cores.
//!
//! A plant and a policy server are the only writers of their board: one of each per prefix. The
//! boards are named after the server's incarnation, which it announces (see [`services`]), so
//! that no board is ever written by a second writer after its first one died.
//!
//! # Threads
//!
//! Ports built on [`iceoryx2::service::ipc::Service`] are single-threaded (`!Send`): create each
//! port on the thread that uses it. The exception is [`services::ModelPublisher`], which owns a
//! thread of its own and can be moved freely.
//!
//! # Logging
//!
//! iceoryx2 logs through its own logger (e.g. a warning when no iceoryx2 config file exists);
//! a process can silence it with `iceoryx2::prelude::set_log_level(LogLevel::Error)`.

#![warn(missing_docs)]

pub mod cleanup;
pub mod config;
pub mod error;
pub mod messages;
pub mod peers;
pub mod services;
pub mod telemetry;
pub mod variant;
pub mod wait;

pub use cleanup::cleanup_stale_nodes;
pub use config::IpcConfig;
pub use error::{Iceoryx2Error, IpcError};
pub use messages::{
    ActionQuery, ActionReply, EpisodeEvent, EpisodeKind, ModelHeader, PayloadError, ReplyStatus,
    ServerAnnouncement, TelemetryTick, TickSource, TransitionMsg, MAX_ACTION_DIM, MAX_STATE_DIM,
    TRANSITION_FALLBACK, TRANSITION_TERMINAL,
};
pub use peers::{PeerEvent, PeerId, PeerWatch, Peers};
pub use services::{
    IpcNode, ModelPublisher, ModelSample, ModelSubscriber, PolicyClientPort, PolicyServerPort,
    ServiceNames, TransitionPublisher, TransitionSubscriber,
};
pub use telemetry::{TelemetryPublisher, TelemetrySubscriber};
pub use variant::Svc;
pub use wait::WaitStrategy;

#[cfg(test)]
mod tests;
