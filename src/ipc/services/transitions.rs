//! The transition stream, plant → learner: transitions and episode start/end events.

use std::time::Instant;

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::service::port_factory::PortFactory as _;

use super::common::{
    drain_valid, loan_err, open_err, open_pubsub, port_err, recv_err, send_err, service_name,
};
use super::names::ServiceNames;
use super::node::IpcNode;
use super::wake::{open_listener, Wake};
use crate::ipc::error::IpcError;
use crate::ipc::messages::{EpisodeEvent, TransitionMsg};
use crate::ipc::peers::{peers_among, Peers};
use crate::ipc::variant::Svc;
use crate::ipc::wait::{wait_until, WaitStrategy};

/// Subscriber queue of the episode-event service.
const EPISODE_BUFFER: usize = 256;

/// The transition service's port factory.
type TransitionService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, TransitionMsg, ()>;
/// The episode-event service's port factory.
type EpisodeService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, EpisodeEvent, ()>;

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
        let service = &self.names.transitions;
        send_checked(&self.transition_pub, *msg, msg.validate(), service)?;
        self.wake.notify(&self.names.learner_wake)
    }

    /// Sends an episode start or end. Send the end only after the episode's last transition:
    /// the learner then finds all of them queued.
    pub fn send_episode_event(&self, event: &EpisodeEvent) -> Result<(), IpcError> {
        let service = &self.names.episodes;
        send_checked(&self.episode_pub, *event, event.validate(), service)?;
        self.wake.notify(&self.names.learner_wake)
    }
}

/// Publishes `msg` on `service` if its check `valid` passed.
fn send_checked<T: std::fmt::Debug + iceoryx2::prelude::ZeroCopySend>(
    publisher: &Publisher<Svc, T, ()>,
    msg: T,
    valid: Result<(), crate::ipc::PayloadError>,
    service: &str,
) -> Result<(), IpcError> {
    valid.map_err(|e| IpcError::payload(service, e))?;
    let sample = publisher.loan_uninit().map_err(|e| loan_err(service, e))?;
    sample
        .write_payload(msg)
        .send()
        .map_err(|e| send_err(service, e))?;
    Ok(())
}

/// The learner's end of the transition stream.
pub struct TransitionSubscriber {
    transition_sub: Subscriber<Svc, TransitionMsg, ()>,
    episode_sub: Subscriber<Svc, EpisodeEvent, ()>,
    listener: Option<Listener<Svc>>,
    transitions: TransitionService,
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

impl IpcNode {
    /// Opens (or creates) the transition and episode-event services, which both ends open
    /// alike; returns them with the subscriber queue length of the transitions.
    fn transition_services(&self) -> Result<(TransitionService, EpisodeService, usize), IpcError> {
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
        Ok((transitions, episodes, buffer))
    }

    /// The plant's port to the learner: sends transitions and episode events.
    pub fn transition_publisher(&self) -> Result<TransitionPublisher, IpcError> {
        let n = &self.names;
        let (transitions, episodes, _) = self.transition_services()?;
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
        let (transitions, episodes, buffer) = self.transition_services()?;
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
}
