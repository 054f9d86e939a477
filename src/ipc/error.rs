//! The error type of the IPC layer.

use super::messages::PayloadError;
use std::error::Error;
use std::sync::Arc;

/// An error from iceoryx2 (or from the system beneath it), kept as the source of an
/// [`IpcError`]. It is shown, and compared, by the name iceoryx2 gives it (`AlreadyExists`,
/// `IncompatibleTypes`…); the error itself is [`Iceoryx2Error::get`] and the source of this one,
/// to downcast.
#[derive(Clone)]
pub struct Iceoryx2Error {
    text: String,
    error: Arc<dyn Error + Send + Sync + 'static>,
}

impl Iceoryx2Error {
    /// An iceoryx2 error, shown by its variant's name (its `Debug` form: iceoryx2's `Display`
    /// adds the type's name to it).
    pub fn new(error: impl Error + Send + Sync + 'static) -> Self {
        Self {
            text: format!("{error:?}"),
            error: Arc::new(error),
        }
    }

    /// A system error (a thread that could not be started), shown by its message.
    pub fn system(error: std::io::Error) -> Self {
        Self {
            text: error.to_string(),
            error: Arc::new(error),
        }
    }

    /// The error.
    pub fn get(&self) -> &(dyn Error + Send + Sync + 'static) {
        &*self.error
    }
}

impl std::fmt::Display for Iceoryx2Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl std::fmt::Debug for Iceoryx2Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.text)
    }
}

impl PartialEq for Iceoryx2Error {
    fn eq(&self, other: &Self) -> bool {
        self.text == other.text
    }
}

impl Error for Iceoryx2Error {
    fn source(&self) -> Option<&(dyn Error + 'static)> {
        Some(&*self.error)
    }
}

/// Everything that can fail in the IPC layer; each variant names the service (or node) involved
/// and what failed. Built only on failure paths (it owns `String`s); the iceoryx2 error
/// behind one is its [`std::error::Error::source`].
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
    #[error("invalid name {name:?}: {source}")]
    InvalidName {
        /// The name.
        name: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// The iceoryx2 node could not be created.
    #[error("node {node:?}: creation failed: {source}")]
    Node {
        /// Node name.
        node: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// A service could not be opened or created (e.g. incompatible QoS or payload type).
    #[error("service {service:?}: open or create failed: {source}")]
    OpenService {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// A port (publisher, subscriber, notifier, listener) could not be created.
    #[error("service {service:?}: creating the {port} failed: {source}")]
    CreatePort {
        /// Service name.
        service: String,
        /// Kind of port.
        port: &'static str,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// No shared-memory sample could be loaned for sending.
    #[error("service {service:?}: loan failed: {source}")]
    Loan {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// A sample could not be delivered.
    #[error("service {service:?}: send failed: {source}")]
    Send {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// Receiving a sample failed.
    #[error("service {service:?}: receive failed: {source}")]
    Receive {
        /// Service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// Waking the receivers through the event service failed.
    #[error("service {service:?}: notify failed: {source}")]
    Notify {
        /// Event service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
    },
    /// Waiting on the event service failed.
    #[error("service {service:?}: wait failed: {source}")]
    Wait {
        /// Event service name.
        service: String,
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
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
    #[error("listing iceoryx2 nodes failed: {source}")]
    NodeList {
        /// iceoryx2's reason.
        #[source]
        source: Iceoryx2Error,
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
