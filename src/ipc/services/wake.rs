//! Wake services: the event a sender notifies after each write, so that a receiver whose
//! [`WaitStrategy`] blocks can sleep until then.

use iceoryx2::node::Node;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;

use super::common::{notify_err, open_err, port_err, service_name};
use super::node::IpcNode;
use crate::ipc::error::IpcError;
use crate::ipc::variant::Svc;
use crate::ipc::wait::WaitStrategy;

/// Highest event id used on the wake services.
const WAKE_EVENT_ID_MAX: usize = 1;

/// Sending half of a wake-up event service.
pub(super) struct Wake {
    notifier: Notifier<Svc>,
}

impl Wake {
    pub(super) fn open(node: &Node<Svc>, name: &str) -> Result<Self, IpcError> {
        let service = open_event(node, name)?;
        let notifier = service
            .notifier_builder()
            .create()
            .map_err(|e| port_err(name, "notifier", e))?;
        Ok(Self { notifier })
    }

    /// Wakes every blocked listener; free when nobody listens.
    pub(super) fn notify(&self, name: &str) -> Result<(), IpcError> {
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
pub(super) fn open_listener(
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
