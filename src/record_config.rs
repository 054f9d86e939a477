//! The `[record]` table of the run config: whether `pvi run` starts the recorder, and how the
//! plant's telemetry and the recording are buffered. Like [`crate::stack_config`] it sits below
//! [`crate::learn`] (whose run config holds it) and the recorder (which uses it).

use crate::config::{check_range, ValidationError};
use serde::{Deserialize, Serialize};

/// Settings of the telemetry and of the recorder (`recording.mcap`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// Whether `pvi run` starts the recorder as a fourth child (the plant publishes its
    /// telemetry either way).
    pub enabled: bool,
    /// Control ticks the plant's telemetry queue, and each subscriber's queue, hold; a
    /// subscriber further behind loses its oldest ticks (the plant never waits).
    pub buffer_ticks: usize,
    /// The recorder closes its current chunk and flushes the file this often, s: a killed
    /// recorder leaves a file readable up to its last flush.
    pub flush_every_s: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            buffer_ticks: 4096,
            flush_every_s: 1.0,
        }
    }
}

impl RecordConfig {
    /// Range checks, naming the key inside `[record]`.
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_range("buffer_ticks", self.buffer_ticks, 16..=1 << 20)?;
        check_range("flush_every_s", self.flush_every_s, 0.01..=3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_record_table_parses_defaults_and_refuses_bad_values() {
        let c: RecordConfig = toml::from_str("enabled = false\nflush_every_s = 0.5\n").unwrap();
        assert!(!c.enabled);
        assert_eq!(c.flush_every_s, 0.5);
        assert_eq!(c.buffer_ticks, RecordConfig::default().buffer_ticks);
        assert!(RecordConfig::default().validate().is_ok());
        let e = RecordConfig {
            flush_every_s: 0.0,
            ..RecordConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("flush_every_s"), "{e}");
        assert!(toml::from_str::<RecordConfig>("chunk = 3\n").is_err());
    }
}
