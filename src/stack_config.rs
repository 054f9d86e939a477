//! The `[stack]` table of the run config: IPC settings, deadlines and peer handling. It sits
//! below [`crate::learn`] (whose run config holds it) and [`crate::stack`] (which uses it).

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
///
/// A child that dies waits `backoff_ms` before its first restart, twice that before the next
/// one and so on, never more than `max_backoff_ms`. A child that ran `reset_after_s` before it
/// died starts afresh: its wait is `backoff_ms` again and its restarts in a row count from 0.
/// The run ends when a child dies after `max_restarts` restarts in a row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartConfig {
    /// Whether to restart the policy server and the learner (default: on failure; both reload
    /// their state from the run folder).
    pub policy: RestartPolicy,
    /// Whether to restart the plant (default: never). On real hardware a plant that died left
    /// the robot stopped by its own watchdog, wherever it was; a person should look before it
    /// drives again. The simulator configs restart it.
    pub plant: RestartPolicy,
    /// Restarts in a row allowed per process (a child that ran `reset_after_s` is not in a row).
    pub max_restarts: u32,
    /// Wait before the first restart of a process, ms; doubled on each further one in a row.
    pub backoff_ms: u64,
    /// Longest wait before a restart, ms.
    pub max_backoff_ms: u64,
    /// A child that ran this long before it died counts as having run well, s.
    pub reset_after_s: f64,
}

impl Default for RestartConfig {
    fn default() -> Self {
        Self {
            policy: RestartPolicy::OnFailure,
            plant: RestartPolicy::Never,
            max_restarts: 3,
            backoff_ms: 200,
            max_backoff_ms: 5_000,
            reset_after_s: 30.0,
        }
    }
}

impl RestartConfig {
    /// The wait before restart number `n` in a row (from 1): doubling from `backoff_ms`,
    /// capped at `max_backoff_ms`.
    pub fn backoff(&self, n: u32) -> std::time::Duration {
        let factor = 1u64 << n.saturating_sub(1).min(20);
        let ms = self
            .backoff_ms
            .saturating_mul(factor)
            .min(self.max_backoff_ms);
        std::time::Duration::from_millis(ms)
    }

    /// The restart policy of the child `name` (`"plant"`, `"learner"` or `"policy"`).
    pub fn policy_of(&self, name: &str) -> RestartPolicy {
        if name == "plant" {
            self.plant
        } else {
            self.policy
        }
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
        check_range("peer_timeout_s", self.peer_timeout_s, 0.1..=86_400.0)?;
        check_range("report_every_s", self.report_every_s, 0.1..=86_400.0)?;
        let r = &self.restart;
        check_range("restart.max_restarts", r.max_restarts, 0..=1000)?;
        check_range("restart.backoff_ms", r.backoff_ms, 0..=600_000)?;
        check_range(
            "restart.max_backoff_ms",
            r.max_backoff_ms,
            r.backoff_ms..=600_000,
        )?;
        check_range("restart.reset_after_s", r.reset_after_s, 0.1..=86_400.0)?;
        check_range(
            "ipc.transition_buffer",
            self.ipc.transition_buffer,
            1..=1 << 20,
        )?;
        check_range(
            "ipc.model_initial_bytes",
            self.ipc.model_initial_bytes,
            1..=1 << 30,
        )?;
        if let crate::ipc::WaitStrategy::SpinThenBlock { spin_ns } = self.ipc.wait {
            check_range("ipc.wait.spinthenblock.spin_ns", spin_ns, 0..=1_000_000_000)?;
        }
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
            "[restart]\npolicy = \"never\"\nplant = \"on-failure\"\nmax_restarts = 2\nbackoff_ms = 150\nmax_backoff_ms = 1000\n",
        )
        .unwrap();
        assert_eq!(c.restart.policy_of("policy"), RestartPolicy::Never);
        assert_eq!(c.restart.policy_of("learner"), RestartPolicy::Never);
        assert_eq!(c.restart.policy_of("plant"), RestartPolicy::OnFailure);
        assert_eq!(c.restart.max_restarts, 2);
        let waits: Vec<u128> = (1..=6).map(|n| c.restart.backoff(n).as_millis()).collect();
        assert_eq!(waits, vec![150, 300, 600, 1000, 1000, 1000]);
        // Defaults: policy server and learner restart, the plant does not; the wait is capped.
        let d = StackConfig::default().restart;
        assert_eq!(d.policy_of("policy"), RestartPolicy::OnFailure);
        assert_eq!(d.policy_of("learner"), RestartPolicy::OnFailure);
        assert_eq!(d.policy_of("plant"), RestartPolicy::Never);
        assert_eq!(d.backoff(100).as_millis(), 5000);
        assert!(StackConfig::default().validate().is_ok());
        assert!(toml::from_str::<StackConfig>("[restart]\npolicy = \"always\"\n").is_err());
    }
}
