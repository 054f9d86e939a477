//! The error type of the IPC layer.

use super::messages::PayloadError;

/// Everything that can fail in the IPC layer; each variant names the service (or node) involved
/// and what failed. Built only on failure paths (it owns `String`s).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IpcError {
    /// The service prefix is not usable in a service name.
    #[error("invalid service prefix {prefix:?}: {reason}")]
    InvalidPrefix {
        /// The prefix that was refused.
        prefix: String,
        /// Why it was refused.
        reason: &'static str,
    },
    /// A derived service name or node name was refused by iceoryx2.
    #[error("invalid name {name:?}: {detail}")]
    InvalidName {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The iceoryx2 node could not be created.
    #[error("node {node:?}: creation failed: {detail}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A service could not be opened or created (e.g. incompatible QoS or payload type).
    #[error("service {service:?}: open or create failed: {detail}")]
    OpenService {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("service {service:?}: creating the {port} failed: {detail}")]
    CreatePort {
        /// Service name.
        service: String,
        /// Kind of port.
        port: &'static str,
        /// iceoryx2's reason.
        detail: String,
    },
    /// No shared-memory sample could be loaned for sending.
    #[error("service {service:?}: loan failed: {detail}")]
    Loan {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// A sample could not be delivered.
    #[error("service {service:?}: send failed: {detail}")]
    Send {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// Receiving a sample failed.
    #[error("service {service:?}: receive failed: {detail}")]
    Receive {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// Waking the receivers through the event service failed.
    #[error("service {service:?}: notify failed: {detail}")]
    Notify {
        /// Event service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// Waiting on the event service failed.
    #[error("service {service:?}: wait failed: {detail}")]
    Wait {
        /// Event service name.
        service: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// No policy server announced itself in time.
    #[error("service {service:?}: no policy server announced itself")]
    NoServer {
        /// The announcement service.
        service: String,
    },
    /// A payload was refused (on sending) or a received payload is invalid.
    #[error("service {service:?}: invalid payload: {source}")]
    Payload {
        /// Service name.
        service: String,
        /// What is wrong with it.
        #[source]
        source: PayloadError,
    },
    /// The list of iceoryx2 nodes could not be read.
    #[error("listing iceoryx2 nodes failed: {detail}")]
    NodeList {
        /// iceoryx2's reason.
        detail: String,
    },
    /// The background thread of the model publisher is gone.
    #[error("service {service:?}: publisher thread stopped")]
    PublisherThread {
        /// Service name.
        service: String,
    },
}

impl IpcError {
    /// A payload error attributed to `service`.
    pub fn payload(service: &str, source: PayloadError) -> Self {
        Self::Payload {
            service: service.to_string(),
            source,
        }
    }
}
