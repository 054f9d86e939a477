//! The per-episode record every command writes (`episodes.json`, `plant-summary.json`,
//! `summary.json`, `eval.json`) and the one table they are printed as.

use serde::{Deserialize, Serialize};

/// One episode: how it went, and what drove it. The same fields, serialised the same way, in
/// every file and command; a figure a command does not know is 0 (learner figures of the plant
/// process, deadline misses of an in-process run).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Episode number, from 1 (the first is a random one).
    pub episode: usize,
    /// Transitions collected in the run up to and including this episode.
    pub transitions: usize,
    /// Support points of the model that drove this episode (0 for random episodes).
    #[serde(default)]
    pub support_points: usize,
    /// VI sweeps of that model.
    #[serde(default)]
    pub vi_sweeps: usize,
    /// Learner seconds spent producing that model.
    #[serde(default)]
    pub learner_seconds: f64,
    /// Episode return: the sum of the rewards of the next states.
    #[serde(rename = "return")]
    pub episode_return: f64,
    /// Robot: distance of the true final position from the goal, metres (`None` for mountain
    /// car, and for a cut episode).
    pub final_error_m: Option<f64>,
    /// Whether the episode met the task's success criterion ([`crate::learn::Task::judge`]);
    /// a cut episode never does.
    pub success: bool,
    /// Decisions answered with the safe action by the controller (its search failed).
    #[serde(default)]
    pub safe_fallbacks: usize,
    /// Decisions whose action missed the deadline (the plant applied the safe action).
    #[serde(default)]
    pub deadline_misses: u64,
    /// Version of the model the last decision was computed with (0: none).
    #[serde(default)]
    pub model_version: u64,
    /// The episode was cut short (the plant died in it, or the robot stopped answering) and
    /// ended where it was; its final error is not known.
    #[serde(default)]
    pub cut: bool,
    /// The plant's own return (a Gymnasium environment's rewards summed), beside the task's;
    /// absent for a plant without one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_return: Option<f64>,
}

/// The header line of the episode table.
pub fn table_header() -> String {
    format!(
        "{:>7} {:>11} {:>7} {:>9} {:>10} {:>9} {:>12} {:>8} {:>5} {:>6}",
        "episode",
        "transitions",
        "support",
        "VI sweeps",
        "learner s",
        "return",
        "final err m",
        "success",
        "safe",
        "misses"
    )
}

/// One line of the episode table (` cut` at the end for a cut episode).
pub fn table_row(r: &EpisodeRecord) -> String {
    format!(
        "{:>7} {:>11} {:>7} {:>9} {:>10.2} {:>9.3} {:>12} {:>8} {:>5} {:>6}{}{}",
        r.episode,
        r.transitions,
        r.support_points,
        r.vi_sweeps,
        r.learner_seconds,
        r.episode_return,
        r.final_error_m
            .map_or("-".to_string(), |e| format!("{e:.4}")),
        r.success,
        r.safe_fallbacks,
        r.deadline_misses,
        if r.cut { " cut" } else { "" },
        r.env_return
            .map_or(String::new(), |e| format!("  (env return {e:.2})"))
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> EpisodeRecord {
        EpisodeRecord {
            episode: 2,
            transitions: 16,
            support_points: 40,
            vi_sweeps: 7,
            learner_seconds: 1.25,
            episode_return: 3.5,
            final_error_m: Some(0.0123),
            success: true,
            safe_fallbacks: 1,
            deadline_misses: 2,
            model_version: 1,
            cut: false,
            env_return: None,
        }
    }

    #[test]
    fn a_row_has_a_field_under_every_header_column() {
        let row = table_row(&record());
        let fields: Vec<&str> = row.split_whitespace().collect();
        assert_eq!(
            fields,
            ["2", "16", "40", "7", "1.25", "3.500", "0.0123", "true", "1", "2"]
        );
        // Right-aligned: every field ends where its header column ends.
        let header = table_header();
        assert_eq!(header.len(), row.len(), "{header}\n{row}");
        for name in [
            "transitions",
            "learner s",
            "final err m",
            "success",
            "misses",
        ] {
            let end = header.find(name).unwrap() + name.len();
            assert_ne!(row.as_bytes()[end - 1], b' ', "{name}");
            assert!(row.as_bytes().get(end).is_none_or(|b| *b == b' '), "{name}");
        }
        let cut = table_row(&EpisodeRecord {
            cut: true,
            final_error_m: None,
            success: false,
            ..record()
        });
        assert!(cut.ends_with(" cut") && cut.contains(" - "), "{cut}");
    }

    #[test]
    fn a_plant_summary_row_of_an_earlier_version_still_reads() {
        // `plant-summary.json` rows before the one record type: no learner figures.
        let old = r#"{"episode": 3, "transitions": 24, "final_error_m": null, "return": 1.5,
            "success": false, "deadline_misses": 1, "model_version": 2, "cut": true}"#;
        let r: EpisodeRecord = serde_json::from_str(old).unwrap();
        assert_eq!((r.episode, r.transitions, r.deadline_misses), (3, 24, 1));
        assert!(r.cut && r.support_points == 0 && r.safe_fallbacks == 0);
        let back: EpisodeRecord =
            serde_json::from_str(&serde_json::to_string(&record()).unwrap()).unwrap();
        assert_eq!(back, record());
    }
}
