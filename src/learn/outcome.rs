//! A finished in-process run into its run folder: `model.json`, `transitions.csv` and
//! `episodes.json` (what `pvi learn` writes, and `pvi experiment` for each seed).

use super::run::{RunConfig, RunOutcome};
use crate::run_dir::{RunDir, RunFile};

/// Why a run's files could not be written; the message names the file.
pub type OutcomeError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Writes `outcome` of a run of `config` into `dir`: the last model (if any), every transition
/// (columns named after the task) and the episode records.
pub fn write_outcome(
    dir: &RunDir,
    config: &RunConfig,
    outcome: &RunOutcome,
) -> Result<(), OutcomeError> {
    if let Some(model) = &outcome.model {
        model.save_json(&dir.file(RunFile::Model))?;
    }
    let csv = dir.file(RunFile::Transitions);
    config
        .task()
        .write_transitions(&outcome.transitions, &csv)
        .map_err(|e| format!("{}: {e}", csv.display()))?;
    dir.write_json(RunFile::Episodes, &outcome.rows)?;
    Ok(())
}
