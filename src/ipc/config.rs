//! The settings every process of one stack shares (`[stack.ipc]`): service prefix, wait
//! strategy and buffer sizes.

use super::wait::WaitStrategy;
use serde::{Deserialize, Serialize};

/// Settings shared by all processes of one stack.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    /// Prefix of every service name, so that several stacks can run side by side.
    pub prefix: String,
    /// How receivers wait for data.
    pub wait: WaitStrategy,
    /// Transitions the learner's subscriber can queue before the oldest are overwritten.
    pub transition_buffer: usize,
    /// Model body size (bytes) the model publisher reserves at start; larger models still fit
    /// (the shared memory grows), this only avoids reallocations.
    pub model_initial_bytes: usize,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            prefix: "pvi".to_string(),
            wait: WaitStrategy::default(),
            transition_buffer: 4096,
            model_initial_bytes: 1 << 20,
        }
    }
}

impl IpcConfig {
    /// The default settings with another service prefix.
    pub fn with_prefix(prefix: impl Into<String>) -> Self {
        Self {
            prefix: prefix.into(),
            ..Self::default()
        }
    }

    /// The same settings with another wait strategy.
    pub fn with_wait(mut self, wait: WaitStrategy) -> Self {
        self.wait = wait;
        self
    }
}
