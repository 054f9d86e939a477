//! The `[stack]` table of the run config: IPC settings, deadlines and peer handling.

use crate::config::{check_range, ValidationError};
use crate::ipc::IpcConfig;
use serde::{Deserialize, Serialize};

/// What a process does when a peer it needs is not there.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PeerPolicy {
    /// Say so and keep waiting (up to `peer_timeout_s`).
    Wait,
    /// Stop at once with a message.
    Fail,
}

/// When `pvi run` restarts a child that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// A child that dies ends the run.
    Never,
    /// A child that dies (or exits with an error) before the plant finished is restarted.
    OnFailure,
}

/// The `[stack.restart]` table: how `pvi run` restarts the plant, learner and policy server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartConfig {
    /// Whether to restart.
    pub policy: RestartPolicy,
    /// Restarts allowed per process in a run.
    pub max_restarts: u32,
    /// Wait before the first restart of a process, ms; doubled on each further one.
    pub backoff_ms: u64,
}

impl Default for RestartConfig {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::Never,
            max_restarts: 3,
            backoff_ms: 200,
        }
    }
}

impl RestartConfig {
    /// The wait before restart number `n` (from 1).
    pub fn backoff(&self, n: u32) -> std::time::Duration {
        let factor = 1u64 << n.saturating_sub(1).min(20);
        std::time::Duration::from_millis(self.backoff_ms.saturating_mul(factor))
    }
}

/// Settings of the three-process stack.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StackConfig {
    /// Service prefix, wait strategy and buffer sizes.
    pub ipc: IpcConfig,
    /// The plant's control rate in Hz (default: the plant's own tick rate).
    pub control_hz: Option<f64>,
    /// Longest wait for an action after a query, ms; past it the plant applies the safe action.
    pub action_deadline_ms: f64,
    /// What the plant does when no policy server is there at start.
    pub on_missing_peer: PeerPolicy,
    /// How long a waiting process waits for a peer (or a model) before giving up, s.
    pub peer_timeout_s: f64,
    /// How often the processes print their latency percentiles, s.
    pub report_every_s: f64,
    /// Restarts of dead children under `pvi run`.
    pub restart: RestartConfig,
}

impl Default for StackConfig {
    fn default() -> Self {
        Self {
            ipc: IpcConfig::default(),
            control_hz: None,
            action_deadline_ms: 5.0,
            on_missing_peer: PeerPolicy::Wait,
            peer_timeout_s: 60.0,
            report_every_s: 10.0,
            restart: RestartConfig::default(),
        }
    }
}

impl StackConfig {
    /// Range checks, naming the key inside `[stack]`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if let Some(hz) = self.control_hz {
            check_range("control_hz", hz, 0.1..=100_000.0)?;
        }
        check_range(
            "action_deadline_ms",
            self.action_deadline_ms,
            0.001..=10_000.0,
        )?;
        check_range("peer_timeout_s", self.peer_timeout_s, 0.0..=86_400.0)?;
        check_range("report_every_s", self.report_every_s, 0.1..=86_400.0)?;
        check_range(
            "restart.max_restarts",
            self.restart.max_restarts as f64,
            0.0..=1000.0,
        )?;
        check_range(
            "restart.backoff_ms",
            self.restart.backoff_ms as f64,
            0.0..=600_000.0,
        )?;
        crate::ipc::ServiceNames::new(&self.ipc.prefix)
            .map(|_| ())
            .map_err(|e| ValidationError::new("ipc.prefix", e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_restart_table_parses_and_the_backoff_doubles() {
        let c: StackConfig = toml::from_str(
            "[restart]\npolicy = \"on-failure\"\nmax_restarts = 2\nbackoff_ms = 150\n",
        )
        .unwrap();
        assert_eq!(c.restart.policy, RestartPolicy::OnFailure);
        assert_eq!(c.restart.max_restarts, 2);
        let waits: Vec<u128> = (1..=3).map(|n| c.restart.backoff(n).as_millis()).collect();
        assert_eq!(waits, vec![150, 300, 600]);
        assert_eq!(StackConfig::default().restart.policy, RestartPolicy::Never);
        assert!(toml::from_str::<StackConfig>("[restart]\npolicy = \"always\"\n").is_err());
    }
}
