//! [`IpcNode`]: one process's iceoryx2 node with the stack's names and settings. The ports
//! are made by the `impl IpcNode` blocks of the channel files.

use iceoryx2::node::Node;

use super::common::create_node;
use super::names::ServiceNames;
use crate::ipc::config::IpcConfig;
use crate::ipc::error::IpcError;
use crate::ipc::variant::Svc;

/// One process's connection to the iceoryx2 services of a stack: an iceoryx2 node plus the
/// stack's names and settings, from which the ports are made.
pub struct IpcNode {
    pub(super) node: Node<Svc>,
    pub(super) names: ServiceNames,
    pub(super) config: IpcConfig,
    pub(super) node_name: String,
}

impl std::fmt::Debug for IpcNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcNode")
            .field("node_name", &self.node_name)
            .field("prefix", &self.names.prefix)
            .field("wait", &self.config.wait)
            .finish()
    }
}

impl IpcNode {
    /// A node named `node_name` (e.g. `"plant"`) for the stack described by `config`.
    pub fn new(config: &IpcConfig, node_name: &str) -> Result<Self, IpcError> {
        let names = ServiceNames::new(&config.prefix)?;
        let node = create_node(node_name)?;
        Ok(Self {
            node,
            names,
            config: config.clone(),
            node_name: node_name.to_string(),
        })
    }

    /// The stack's service names.
    pub fn names(&self) -> &ServiceNames {
        &self.names
    }

    /// The stack's settings.
    pub fn config(&self) -> &IpcConfig {
        &self.config
    }

    /// The underlying iceoryx2 node (for services this module does not cover).
    pub fn node(&self) -> &Node<Svc> {
        &self.node
    }
}
