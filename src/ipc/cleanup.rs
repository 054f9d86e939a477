//! Removal of shared-memory resources left behind by iceoryx2 nodes whose process died.

use iceoryx2::config::Config;
use iceoryx2::node::{Node, NodeState, NodeView};
use iceoryx2::prelude::CallbackProgression;

use super::config::IpcConfig;
use super::error::{Iceoryx2Error, IpcError};
use super::variant::Svc;

/// Removes the resources of every dead iceoryx2 node (of any stack: a dead node is garbage
/// whoever owned it) and returns how many nodes were cleaned up by this call.
///
/// Meant to be called once at process start, before the ports are created, so that a process
/// restarting after a crash does not run into the port limits of its own dead predecessor (the
/// blackboards have a single writer). With iceoryx2's default configuration, creating a node or
/// opening a service also cleans up dead nodes; this call makes it explicit and independent of
/// that configuration. Nodes that another process is cleaning up at the same moment, or that
/// cannot be removed for lack of permissions, are skipped.
pub fn cleanup_stale_nodes(_config: &IpcConfig) -> Result<usize, IpcError> {
    let mut dead = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::NodeList {
        source: Iceoryx2Error::new(e),
    })?;

    let mut cleaned = 0;
    for view in dead {
        // A failure means someone else cleaned it up meanwhile, or it is left for a process
        // with the permissions (iceoryx2 logs the reason).
        if view.try_remove_stale_resources().is_ok() {
            cleaned += 1;
        }
    }
    Ok(cleaned)
}

/// Names of the dead nodes currently listed (diagnostics and tests).
pub fn dead_node_names() -> Result<Vec<String>, IpcError> {
    let mut names = Vec::new();
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let name = view
                .details()
                .as_ref()
                .map(|d| d.name().as_str().to_string())
                .unwrap_or_default();
            names.push(name);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| IpcError::NodeList {
        source: Iceoryx2Error::new(e),
    })?;
    Ok(names)
}
