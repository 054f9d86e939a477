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
//! | `plant/telemetry` | publish-subscribe, queue (safe overflow) | [`crate::ipc::messages::TelemetryTick`] | plant → recorder |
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
//!
//! One file a job, each depending only on the ones listed before it: `common` (names, nodes,
//! errors, QoS), `names`, `node`, `wake`, `boards`, `history`, then the channels `query`,
//! `transitions` and `model`, each of which adds the constructors of its ports to [`IpcNode`].
//!
//! [`ActionQuery`]: crate::ipc::messages::ActionQuery
//! [`ActionReply`]: crate::ipc::messages::ActionReply
//! [`ServerAnnouncement`]: crate::ipc::messages::ServerAnnouncement
//! [`TransitionMsg`]: crate::ipc::messages::TransitionMsg
//! [`EpisodeEvent`]: crate::ipc::messages::EpisodeEvent
//! [`ModelHeader`]: crate::ipc::messages::ModelHeader
//! [`WaitStrategy`]: crate::ipc::wait::WaitStrategy

mod boards;
mod common;
mod history;
mod model;
mod names;
mod node;
mod query;
mod transitions;
mod wake;

pub(crate) use common::{
    create_node, drain_valid, open_err, open_pubsub, port_err, send_err, service_name,
};
pub use model::{ModelPublisher, ModelSample, ModelSubscriber};
pub use names::ServiceNames;
pub use node::IpcNode;
pub use query::{PolicyClientPort, PolicyServerPort, ANNOUNCE_WAIT};
pub use transitions::{TransitionPublisher, TransitionSubscriber};
pub use wake::{open_wake_listener, open_wake_notifier};
