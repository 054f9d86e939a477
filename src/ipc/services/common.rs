//! What every channel file shares: iceoryx2 names and nodes, the error conversions, the
//! stack's publish-subscribe QoS and draining a subscriber.

use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::{NodeName, ServiceName, SignalHandlingMode, ZeroCopySend};

use crate::ipc::error::{Iceoryx2Error, IpcError};
use crate::ipc::variant::Svc;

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

pub(super) fn loan_err(
    service: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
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

pub(super) fn notify_err(
    service: &str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> IpcError {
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
