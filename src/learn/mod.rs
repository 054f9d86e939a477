//! Learning the benchmark tasks end to end in one process (Algorithm 1): the tasks, the
//! episode runner, the learner's work between episodes, and the run that ties them together.
//! The three-process stack reuses these pieces.

pub mod episode;
pub mod experiment;
pub mod learner;
pub mod run;
pub mod task;

pub use episode::{run_episode, EpisodeResult, EpisodeRow};
pub use experiment::{run_experiment, ExperimentSummary};
pub use learner::{LearnError, LearnStats, Learner, LearnerConfig};
pub use run::{learn, RunConfig, RunError, RunEvent, RunOutcome};
pub use task::{Direction, RobotState, Task, TaskConfig, TaskKind};
