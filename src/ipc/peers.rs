//! Dead-node detection: which other processes are attached to a service, and whether the one a
//! port was talking to is still there.
//!
//! iceoryx2 registers every node that holds a port of a service in the service's dynamic
//! config, and tells a live node from one whose process died (its monitor lock is released by
//! the kernel when the process ends, however it ends). A process that died is listed as dead
//! until some process removes its resources (see [`super::cleanup_stale_nodes`]); after that it
//! is not listed at all. [`PeerWatch`] turns successive listings into "arrived" / "lost".

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::service::port_factory::PortFactory;

use super::error::{Iceoryx2Error, IpcError};
use super::variant::Svc;

/// Identity of one iceoryx2 node, unique on the machine (a restarted process has a new one).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct PeerId(UniqueNodeId);

/// The nodes other than one's own attached to a service at one moment.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Peers {
    /// Live nodes.
    pub alive: Vec<PeerId>,
    /// Nodes whose process died and whose resources are not removed yet.
    pub dead: usize,
}

/// Lists the nodes other than `own` attached to the service behind `factory`.
pub(crate) fn peers_of<F: PortFactory<Service = Svc>>(
    factory: &F,
    own: &UniqueNodeId,
) -> Result<Peers, IpcError> {
    peers_among(factory, own, |_| true)
}

/// Lists the nodes other than `own` attached to the service behind `factory` for which `keep`
/// holds (e.g. those that hold a publisher: the plant, not a recorder that also listens).
pub(crate) fn peers_among<F: PortFactory<Service = Svc>>(
    factory: &F,
    own: &UniqueNodeId,
    keep: impl Fn(&UniqueNodeId) -> bool,
) -> Result<Peers, IpcError> {
    let mut peers = Peers::default();
    factory
        .nodes(|state| {
            match state {
                NodeState::Alive(view) if view.id() != own && keep(view.id()) => {
                    peers.alive.push(PeerId(*view.id()))
                }
                NodeState::Dead(view) if view.id() != own && keep(view.id()) => peers.dead += 1,
                _ => {}
            }
            CallbackProgression::Continue
        })
        .map_err(|e| IpcError::NodeList {
            source: Iceoryx2Error::new(e),
        })?;
    Ok(peers)
}

/// What changed about the watched peer since the previous check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PeerEvent {
    /// Nothing: still connected, or still waiting for a peer.
    Unchanged,
    /// A peer attached (the first one seen since the watch started or was reset).
    Arrived(PeerId),
    /// The peer is gone: its process died (`died`), or it left without a trace (its node was
    /// already cleaned up by someone else, or it detached). The watch is reset.
    Lost {
        /// A dead node was still attached to the service.
        died: bool,
    },
}

/// Follows the one peer a port serves (the plant, for the policy server and the learner)
/// across periodic [`Peers`] listings.
///
/// A peer counts as present from the first listing that shows it alive, or from the first
/// message it sent ([`Self::saw_traffic`]) when the listing came too late to see it. It is lost
/// when a dead node is attached, when the node seen is no longer alive (a restarted process has
/// a new id), or when messages arrived but no live peer is attached any more.
#[derive(Debug, Clone, Default)]
pub struct PeerWatch {
    peer: Option<PeerId>,
    traffic: bool,
}

impl PeerWatch {
    /// A watch that has seen no peer yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that a message from the peer arrived.
    pub fn saw_traffic(&mut self) {
        self.traffic = true;
    }

    /// Whether a peer has been seen (listed or heard from) since the watch started or was lost.
    pub fn connected(&self) -> bool {
        self.peer.is_some() || self.traffic
    }

    /// Forgets the peer, as after a reconnection.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Compares `peers` with what the watch knew; see [`PeerEvent`].
    pub fn update(&mut self, peers: &Peers) -> PeerEvent {
        let lost = if peers.dead > 0 {
            Some(true)
        } else {
            match self.peer {
                Some(id) if !peers.alive.contains(&id) => Some(false),
                None if self.traffic && peers.alive.is_empty() => Some(false),
                _ => None,
            }
        };
        if let Some(died) = lost {
            self.reset();
            return PeerEvent::Lost { died };
        }
        match (self.peer, peers.alive.first()) {
            (None, Some(&id)) => {
                self.peer = Some(id);
                PeerEvent::Arrived(id)
            }
            _ => PeerEvent::Unchanged,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Ids of real nodes (the type has no public constructor).
    fn ids(n: usize) -> Vec<PeerId> {
        (0..n)
            .map(|i| {
                let name = iceoryx2::prelude::NodeName::new(&format!("peer-watch-{i}")).unwrap();
                let node = iceoryx2::node::NodeBuilder::new()
                    .name(&name)
                    .signal_handling_mode(iceoryx2::prelude::SignalHandlingMode::Disabled)
                    .create::<Svc>()
                    .unwrap();
                PeerId(*node.id())
            })
            .collect()
    }

    fn alive(ids: &[PeerId]) -> Peers {
        Peers {
            alive: ids.to_vec(),
            dead: 0,
        }
    }

    #[test]
    fn a_watch_waits_then_follows_the_first_peer() {
        let id = ids(2);
        let mut w = PeerWatch::new();
        assert_eq!(w.update(&Peers::default()), PeerEvent::Unchanged);
        assert!(!w.connected());
        assert_eq!(w.update(&alive(&id[..1])), PeerEvent::Arrived(id[0]));
        assert!(w.connected());
        assert_eq!(w.update(&alive(&id)), PeerEvent::Unchanged);
        assert_eq!(w.update(&alive(&id[..1])), PeerEvent::Unchanged);
    }

    #[test]
    fn a_dead_node_on_the_service_is_a_lost_peer() {
        let id = ids(1);
        let mut w = PeerWatch::new();
        w.update(&alive(&id));
        let dead = Peers {
            alive: Vec::new(),
            dead: 1,
        };
        assert_eq!(w.update(&dead), PeerEvent::Lost { died: true });
        assert!(!w.connected(), "a lost peer resets the watch");
    }

    #[test]
    fn a_peer_replaced_by_a_new_process_is_lost_then_the_new_one_arrives() {
        let id = ids(2);
        let mut w = PeerWatch::new();
        w.update(&alive(&id[..1]));
        // Someone else cleaned up the dead node; a restarted peer is attached.
        assert_eq!(w.update(&alive(&id[1..])), PeerEvent::Lost { died: false });
        assert_eq!(w.update(&alive(&id[1..])), PeerEvent::Arrived(id[1]));
    }

    #[test]
    fn traffic_without_a_listed_peer_is_lost_once_nobody_is_attached() {
        let mut w = PeerWatch::new();
        // Nobody attached and nothing heard: still waiting, not lost.
        assert_eq!(w.update(&Peers::default()), PeerEvent::Unchanged);
        w.saw_traffic();
        assert!(w.connected());
        assert_eq!(w.update(&Peers::default()), PeerEvent::Lost { died: false });
        assert_eq!(w.update(&Peers::default()), PeerEvent::Unchanged);
    }
}
