//! The run folder: where one `pvi learn` or `pvi run` (and the processes of its stack) writes
//! its results. [`RunDir`] creates it (unique, named by its start time), names every file in it
//! ([`RunFile`]), reads and writes its JSON files and latency histograms, and writes
//! `run.json` ([`RunRecord`]: what produced the folder).
//!
//! A fresh run gets an empty folder: [`RunDir::create`] refuses a non-empty one unless the run
//! is resumed on purpose (`--resume`), so that no run silently mixes its files with, or
//! deletes, an earlier run's.

use crate::latency::LatencyRecorder;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Every file a run folder can hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RunFile {
    /// `run.json`: what produced the folder ([`RunRecord`]).
    Record,
    /// `model.json`: the latest learned model.
    Model,
    /// `transitions.csv`: every transition learned from.
    Transitions,
    /// `episodes.json`: `pvi learn`'s row per episode.
    Episodes,
    /// `plant-transitions.log`: the plant's log of every published transition.
    PlantLog,
    /// `learner-transitions.log`: the learner's log of every accepted transition.
    LearnerLog,
    /// `plant-summary.json`: the plant process's report.
    PlantSummary,
    /// `learner-summary.json`: the learner service's report.
    LearnerSummary,
    /// `policy-summary.json`: the policy server's report.
    PolicySummary,
    /// `summary.json`: `pvi run`'s summary of the whole run.
    Summary,
    /// `pids.json`: the process ids of `pvi run`'s children.
    Pids,
    /// `plant-roundtrip.hgrm`: the plant's query round trips (percentile distribution).
    PlantRoundtripHgrm,
    /// `plant-roundtrip.hlog`: the same as an interval log.
    PlantRoundtripHlog,
    /// `plant-compute.hgrm`: the policy compute times the replies reported.
    PlantComputeHgrm,
    /// `policy-compute.hgrm`: the policy server's compute times.
    PolicyComputeHgrm,
    /// `policy-compute.hlog`: the same as an interval log.
    PolicyComputeHlog,
    /// `eval.json`: the episodes `pvi eval` ran with the learned model.
    Evaluation,
    /// `recording.mcap`: the recorder's MCAP file (telemetry, transitions, models).
    Recording,
    /// `experiment.json`: `pvi experiment`'s summary over its seeds (the JSON `--json` prints).
    ExperimentSummary,
    /// `report`: the folder `pvi report` writes its figures and `index.html` into.
    ReportFolder,
    /// `report/index.html`: the page that shows the report's figures.
    ReportIndex,
    /// `report/learning`: error and return per episode (`.png` and `.svg`).
    LearningFigure,
    /// `report/paths`: the paths driven in each episode, or the car's position over time
    /// (`.png` and `.svg`).
    PathsFigure,
    /// `report/actions`: the actions over time in each episode (`.png` and `.svg`).
    ActionsFigure,
    /// `report/latency`: the percentile curves of the `.hgrm` files (`.png` and `.svg`).
    LatencyFigure,
}

impl RunFile {
    /// The file's name in the run folder.
    pub const fn name(self) -> &'static str {
        match self {
            RunFile::Record => "run.json",
            RunFile::Model => "model.json",
            RunFile::Transitions => "transitions.csv",
            RunFile::Episodes => "episodes.json",
            RunFile::PlantLog => "plant-transitions.log",
            RunFile::LearnerLog => "learner-transitions.log",
            RunFile::PlantSummary => "plant-summary.json",
            RunFile::LearnerSummary => "learner-summary.json",
            RunFile::PolicySummary => "policy-summary.json",
            RunFile::Summary => "summary.json",
            RunFile::Pids => "pids.json",
            RunFile::PlantRoundtripHgrm => "plant-roundtrip.hgrm",
            RunFile::PlantRoundtripHlog => "plant-roundtrip.hlog",
            RunFile::PlantComputeHgrm => "plant-compute.hgrm",
            RunFile::PolicyComputeHgrm => "policy-compute.hgrm",
            RunFile::PolicyComputeHlog => "policy-compute.hlog",
            RunFile::Evaluation => "eval.json",
            RunFile::Recording => "recording.mcap",
            RunFile::ExperimentSummary => "experiment.json",
            RunFile::ReportFolder => "report",
            RunFile::ReportIndex => "report/index.html",
            RunFile::LearningFigure => "report/learning",
            RunFile::PathsFigure => "report/paths",
            RunFile::ActionsFigure => "report/actions",
            RunFile::LatencyFigure => "report/latency",
        }
    }

    /// The `.hgrm` percentile files a run folder can hold, in the order a report shows them.
    pub const HISTOGRAMS: [RunFile; 3] = [
        RunFile::PlantRoundtripHgrm,
        RunFile::PlantComputeHgrm,
        RunFile::PolicyComputeHgrm,
    ];
}

/// The name of seed `seed`'s run folder inside an experiment folder (`seed-7`).
pub fn seed_folder_name(seed: u64) -> String {
    format!("seed-{seed}")
}

/// Why a run folder could not be created, read or written.
#[derive(Debug, Error)]
pub enum RunDirError {
    /// A fresh run was given a folder that already holds files.
    #[error("{}: the run folder is not empty (it holds {entry}); {hint}", path.display())]
    NotEmpty {
        /// The folder.
        path: PathBuf,
        /// One of the entries found in it.
        entry: String,
        /// What to do instead.
        hint: &'static str,
    },
    /// `--resume` was given another config or seed than the run it would continue.
    #[error(
        "{}: --resume needs the run's own config and seed: {what} (run.json records the run's; start a new run for another)",
        path.display()
    )]
    ResumeMismatch {
        /// The folder.
        path: PathBuf,
        /// The first difference, e.g. "`episodes.count` was 2, now 3".
        what: String,
    },
    /// `--resume` named a folder that does not exist.
    #[error("{}: nothing to resume: the run folder does not exist", path.display())]
    NothingToResume {
        /// The folder.
        path: PathBuf,
    },
    /// A file or folder could not be created, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file could not be encoded or decoded.
    #[error("{}: {source}", path.display())]
    Json {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: serde_json::Error,
    },
}

impl RunDirError {
    /// The file or folder the error is about.
    pub fn path(&self) -> &Path {
        match self {
            RunDirError::NotEmpty { path, .. }
            | RunDirError::ResumeMismatch { path, .. }
            | RunDirError::NothingToResume { path }
            | RunDirError::Io { path, .. }
            | RunDirError::Json { path, .. } => path,
        }
    }

    /// Whether the error is the user's choice of folder (a usage error) rather than a failure
    /// of the file system.
    pub fn is_usage(&self) -> bool {
        matches!(
            self,
            RunDirError::NotEmpty { .. }
                | RunDirError::ResumeMismatch { .. }
                | RunDirError::NothingToResume { .. }
        )
    }

    fn io(path: &Path, source: std::io::Error) -> Self {
        RunDirError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// A run folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates a new, unique folder `<parent>/<kind>-<UTC date>-<time>` (e.g.
    /// `runs/learn-2026-12-15-113058`); when another run took that name in the same second,
    /// `-2`, `-3`… is appended. Creating the folder is what claims the name, so two runs
    /// started at once never share one.
    pub fn create_unique(parent: &Path, kind: &str) -> Result<Self, RunDirError> {
        Self::create_unique_at(parent, kind, unix_ms() / 1000)
    }

    /// [`Self::create_unique`] for a run started at Unix time `secs`.
    fn create_unique_at(parent: &Path, kind: &str, secs: u64) -> Result<Self, RunDirError> {
        std::fs::create_dir_all(parent).map_err(|e| RunDirError::io(parent, e))?;
        let stamp = folder_stamp(secs);
        for n in 1u32.. {
            let name = if n == 1 {
                format!("{kind}-{stamp}")
            } else {
                format!("{kind}-{stamp}-{n}")
            };
            let path = parent.join(name);
            match std::fs::create_dir(&path) {
                Ok(()) => return Ok(Self { path }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(RunDirError::io(&path, e)),
            }
        }
        unreachable!("u32 names exhausted")
    }

    /// The folder at `path` for a run of its own: created if missing; an existing folder must
    /// be empty unless `resume` (continue the run that is in it), and `resume` needs an existing
    /// folder.
    pub fn create(path: &Path, resume: bool) -> Result<Self, RunDirError> {
        if resume {
            if !path.is_dir() {
                return Err(RunDirError::NothingToResume {
                    path: path.to_path_buf(),
                });
            }
            return Ok(Self {
                path: path.to_path_buf(),
            });
        }
        Self::create_empty(
            path,
            "give a new --run-dir, or pass --resume to continue the run in it",
        )
    }

    /// The folder at `path` for a run that cannot be resumed (`pvi learn`): created if
    /// missing, refused if it holds anything.
    pub fn create_fresh(path: &Path) -> Result<Self, RunDirError> {
        Self::create_empty(path, "give a new or empty --run-dir")
    }

    fn create_empty(path: &Path, hint: &'static str) -> Result<Self, RunDirError> {
        std::fs::create_dir_all(path).map_err(|e| RunDirError::io(path, e))?;
        let mut entries = std::fs::read_dir(path).map_err(|e| RunDirError::io(path, e))?;
        if let Some(entry) = entries.next() {
            let entry = entry.map_err(|e| RunDirError::io(path, e))?;
            return Err(RunDirError::NotEmpty {
                path: path.to_path_buf(),
                entry: entry.file_name().to_string_lossy().into_owned(),
                hint,
            });
        }
        Ok(Self {
            path: path.to_path_buf(),
        })
    }

    /// The folder at `path` shared with the other processes of a stack (created if missing,
    /// used as it is otherwise: a restarted process resumes from its files).
    pub fn open(path: &Path) -> Result<Self, RunDirError> {
        std::fs::create_dir_all(path).map_err(|e| RunDirError::io(path, e))?;
        Ok(Self {
            path: path.to_path_buf(),
        })
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The path of `file` in the folder.
    pub fn file(&self, file: RunFile) -> PathBuf {
        self.path.join(file.name())
    }

    /// Writes `value` as pretty JSON to `file`, atomically.
    pub fn write_json<T: Serialize>(&self, file: RunFile, value: &T) -> Result<(), RunDirError> {
        write_json(&self.file(file), value)
    }

    /// Reads the JSON `file`; `None` if it does not exist.
    pub fn read_json<T: for<'de> Deserialize<'de>>(
        &self,
        file: RunFile,
    ) -> Result<Option<T>, RunDirError> {
        read_json(&self.file(file))
    }

    /// Writes `recorder`'s percentile distribution to `hgrm` and, if given, its interval log
    /// (tagged `tag`) to `hlog`, both atomically.
    pub fn write_histogram(
        &self,
        recorder: &mut LatencyRecorder,
        hgrm: RunFile,
        hlog: Option<(RunFile, &str)>,
    ) -> Result<(), RunDirError> {
        let path = self.file(hgrm);
        recorder
            .write_hgrm(&path)
            .map_err(|e| RunDirError::io(&path, e))?;
        if let Some((hlog, tag)) = hlog {
            let path = self.file(hlog);
            recorder
                .write_interval_log(&path, tag)
                .map_err(|e| RunDirError::io(&path, e))?;
        }
        Ok(())
    }

    /// Writes `run.json`. When the folder already holds one (a resumed run), the starts it
    /// records are kept in the new record's [`RunRecord::earlier`], and the resumed run must
    /// have the same resolved config and seed as the run it continues (the processes resume
    /// from files that run wrote; another episode count, say, would leave the learner's log and
    /// the plant's out of step; the `[stack]` and `[record]` tables may differ): otherwise
    /// [`RunDirError::ResumeMismatch`], naming the first key that differs, and nothing is
    /// written.
    pub fn write_record(&self, mut record: RunRecord) -> Result<(), RunDirError> {
        if let Some(mut previous) = self.read_json::<RunRecord>(RunFile::Record)? {
            // The [stack] table (service prefix, deadlines, restarts) and the [record] table
            // may change: the files the processes resume from do not depend on them.
            let without_stack = |config: &serde_json::Value| {
                let mut c = config.clone();
                if let Some(table) = c.as_object_mut() {
                    table.remove("stack");
                    table.remove("record");
                }
                c
            };
            let mismatch = if previous.seed != record.seed {
                Some(format!("seed was {}, now {}", previous.seed, record.seed))
            } else {
                first_difference(
                    "",
                    &without_stack(&previous.config),
                    &without_stack(&record.config),
                )
            };
            if let Some(what) = mismatch {
                return Err(RunDirError::ResumeMismatch {
                    path: self.path.clone(),
                    what,
                });
            }
            let mut earlier = std::mem::take(&mut previous.earlier);
            earlier.push(previous);
            earlier.append(&mut record.earlier);
            record.earlier = earlier;
        }
        self.write_json(RunFile::Record, &record)
    }
}

/// `run.json`: what produced a run folder, written when the run starts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// The command, e.g. `pvi learn`.
    pub program: String,
    /// The program's version (the crate version).
    pub version: String,
    /// Start time, UTC, RFC 3339 with milliseconds.
    pub started: String,
    /// Start time, milliseconds since the Unix epoch.
    pub started_unix_ms: u64,
    /// The whole command line.
    pub command_line: Vec<String>,
    /// The config file given.
    pub config_file: String,
    /// The `--set` overrides, in order.
    pub overrides: Vec<String>,
    /// The seed the run used.
    pub seed: u64,
    /// Whether the run continued an earlier one in the same folder (`--resume`).
    pub resumed: bool,
    /// The resolved config (file, defaults and overrides), as the run used it.
    pub config: serde_json::Value,
    /// The records of the earlier starts in this folder, oldest first (a resumed run).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub earlier: Vec<RunRecord>,
}

impl RunRecord {
    /// The record of a run starting now: `program` (`pvi learn`), the config file and
    /// overrides given, the seed and the resolved `config`.
    pub fn now<C: Serialize>(
        program: &str,
        config_file: &Path,
        overrides: &[String],
        seed: u64,
        resumed: bool,
        config: &C,
    ) -> Result<Self, RunDirError> {
        let ms = unix_ms();
        Ok(Self {
            program: program.to_string(),
            version: env!("CARGO_PKG_VERSION").to_string(),
            started: rfc3339_ms(ms),
            started_unix_ms: ms,
            command_line: std::env::args().collect(),
            config_file: config_file.display().to_string(),
            overrides: overrides.to_vec(),
            seed,
            resumed,
            config: serde_json::to_value(config).map_err(|source| RunDirError::Json {
                path: PathBuf::from(RunFile::Record.name()),
                source,
            })?,
            earlier: Vec::new(),
        })
    }
}

/// The first key (in key order) at which two JSON values differ, as "`a.b` was X, now Y".
fn first_difference(at: &str, was: &serde_json::Value, now: &serde_json::Value) -> Option<String> {
    use serde_json::Value;
    if let (Value::Object(a), Value::Object(b)) = (was, now) {
        let mut keys: Vec<&String> = a.keys().chain(b.keys()).collect();
        keys.sort();
        keys.dedup();
        let null = Value::Null;
        return keys.into_iter().find_map(|k| {
            let key = if at.is_empty() {
                k.clone()
            } else {
                format!("{at}.{k}")
            };
            first_difference(&key, a.get(k).unwrap_or(&null), b.get(k).unwrap_or(&null))
        });
    }
    (was != now).then(|| format!("`{at}` was {was}, now {now}"))
}

/// Writes `value` as pretty JSON to `path`, atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), RunDirError> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|source| RunDirError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    crate::durable::write_atomically(path, &bytes).map_err(|e| RunDirError::io(path, e))
}

/// Reads the JSON file at `path`; `None` if it does not exist.
pub fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<Option<T>, RunDirError> {
    match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice(&bytes)
            .map(Some)
            .map_err(|source| RunDirError::Json {
                path: path.to_path_buf(),
                source,
            }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(RunDirError::io(path, e)),
    }
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The proleptic Gregorian (year, month, day) of `days` since 1970-01-01 (H. Hinnant's
/// `civil_from_days`).
fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// (year, month, day, hour, minute, second) of Unix time `secs`, UTC.
fn utc(secs: u64) -> (i64, u32, u32, u64, u64, u64) {
    let (y, mo, d) = civil_from_days((secs / 86_400) as i64);
    let s = secs % 86_400;
    (y, mo, d, s / 3600, s / 60 % 60, s % 60)
}

/// `2026-12-15-113058`: a folder-name-safe UTC time stamp.
fn folder_stamp(secs: u64) -> String {
    let (y, mo, d, h, mi, s) = utc(secs);
    format!("{y:04}-{mo:02}-{d:02}-{h:02}{mi:02}{s:02}")
}

/// `2026-12-15T11:30:58.123Z`.
fn rfc3339_ms(ms: u64) -> String {
    let (y, mo, d, h, mi, s) = utc(ms / 1000);
    format!(
        "{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{:03}Z",
        ms % 1000
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pvi-rundir-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn dates_match_known_instants() {
        // Published instants: the epoch, a leap day, the 10^9 s mark, the 2038 limit.
        assert_eq!(rfc3339_ms(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(rfc3339_ms(951_825_600_000), "2000-02-29T12:00:00.000Z");
        assert_eq!(rfc3339_ms(1_000_000_000_123), "2001-09-09T01:46:40.123Z");
        assert_eq!(rfc3339_ms(2_147_483_647_000), "2038-01-19T03:14:07.000Z");
        assert_eq!(folder_stamp(1_000_000_000), "2001-09-09-014640");
        // Every day of 400 years in order: day numbers and dates advance together.
        let mut last = civil_from_days(-1);
        for days in 0..146_097 {
            let (y, m, d) = civil_from_days(days);
            let next_day = (y, m, d) == (last.0, last.1, last.2 + 1);
            let leap = y % 4 == 0 && (y % 100 != 0 || y % 400 == 0);
            let last_leap = last.0 % 4 == 0 && (last.0 % 100 != 0 || last.0 % 400 == 0);
            let length = [
                31,
                if last_leap { 29 } else { 28 },
                31,
                30,
                31,
                30,
                31,
                31,
                30,
                31,
                30,
                31,
            ];
            let next_month = d == 1
                && last.2 == length[last.1 as usize - 1]
                && ((y, m) == (last.0, last.1 + 1) || (m == 1 && y == last.0 + 1));
            assert!(next_day || next_month, "{last:?} -> {:?}", (y, m, d));
            if (m, d) == (2, 29) {
                assert!(leap, "{y}-02-29");
            }
            last = (y, m, d);
        }
        assert_eq!(last, (2369, 12, 31));
    }

    #[test]
    fn two_folders_created_in_the_same_second_differ() {
        let parent = scratch("unique");
        let second = 1_000_000_000;
        let dirs: Vec<RunDir> = (0..3)
            .map(|_| RunDir::create_unique_at(&parent, "learn", second).unwrap())
            .collect();
        let names: Vec<String> = dirs
            .iter()
            .map(|d| d.path().file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "learn-2001-09-09-014640",
                "learn-2001-09-09-014640-2",
                "learn-2001-09-09-014640-3"
            ]
        );
        assert!(dirs.iter().all(|d| d.path().is_dir()));
        // Now: a name of the same shape.
        let now = RunDir::create_unique(&parent, "run").unwrap();
        let name = now
            .path()
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        assert_eq!(name.len(), "run-2026-12-15-113058".len(), "{name}");
        assert!(name.starts_with("run-20"), "{name}");
        std::fs::remove_dir_all(&parent).unwrap();
    }

    #[test]
    fn a_non_empty_folder_is_refused_unless_resumed() {
        let dir = scratch("nonempty");
        let fresh = RunDir::create(&dir, false).unwrap();
        fresh.write_json(RunFile::Model, &1).unwrap();
        let e = RunDir::create(&dir, false).unwrap_err();
        let text = e.to_string();
        assert!(e.is_usage(), "{e:?}");
        assert!(
            text.contains(&dir.display().to_string())
                && text.contains("not empty")
                && text.contains("model.json")
                && text.contains("--resume"),
            "{text}"
        );
        let resumed = RunDir::create(&dir, true).unwrap();
        assert_eq!(resumed.read_json::<i32>(RunFile::Model).unwrap(), Some(1));
        std::fs::remove_dir_all(&dir).unwrap();
        let e = RunDir::create(&dir, true).unwrap_err();
        assert!(matches!(e, RunDirError::NothingToResume { .. }), "{e:?}");
        let fresh = RunDir::create_fresh(&dir).unwrap();
        fresh.write_json(RunFile::Episodes, &1).unwrap();
        let text = RunDir::create_fresh(&dir).unwrap_err().to_string();
        assert!(
            text.contains("episodes.json") && !text.contains("--resume"),
            "{text}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_resumed_record_keeps_the_earlier_starts() {
        let dir = RunDir::create(&scratch("record"), false).unwrap();
        let config = serde_json::json!({"episodes": {"count": 3}});
        let first = RunRecord::now("pvi run", Path::new("a.toml"), &[], 1, false, &config).unwrap();
        dir.write_record(first.clone()).unwrap();
        let second = RunRecord::now(
            "pvi run",
            Path::new("a.toml"),
            &["episodes.count=4".to_string()],
            1,
            true,
            &config,
        )
        .unwrap();
        dir.write_record(second).unwrap();
        let third = RunRecord::now("pvi run", Path::new("a.toml"), &[], 1, true, &config).unwrap();
        dir.write_record(third).unwrap();
        let back: RunRecord = dir.read_json(RunFile::Record).unwrap().unwrap();
        assert!(back.resumed);
        assert_eq!(back.earlier.len(), 2);
        // Another config or seed is refused, naming the difference; run.json stays as it was.
        let other = serde_json::json!({"episodes": {"count": 4}});
        let e = dir
            .write_record(
                RunRecord::now("pvi run", Path::new("a.toml"), &[], 1, true, &other).unwrap(),
            )
            .unwrap_err();
        assert!(e.is_usage(), "{e:?}");
        assert!(
            e.to_string().contains("`episodes.count` was 3, now 4"),
            "{e}"
        );
        let e = dir
            .write_record(
                RunRecord::now("pvi run", Path::new("a.toml"), &[], 2, true, &config).unwrap(),
            )
            .unwrap_err();
        assert!(e.to_string().contains("seed was 1, now 2"), "{e}");
        let kept: RunRecord = dir.read_json(RunFile::Record).unwrap().unwrap();
        assert_eq!(kept, back);
        assert_eq!(back.earlier[0], first);
        assert_eq!(back.earlier[1].overrides, vec!["episodes.count=4"]);
        std::fs::remove_dir_all(dir.path()).unwrap();
    }

    #[test]
    fn every_file_has_its_own_name() {
        use RunFile::*;
        // The variants written out again on purpose: the test reads the enum independently of
        // any list the code keeps.
        let all = [
            Record,
            Model,
            Transitions,
            Episodes,
            PlantLog,
            LearnerLog,
            PlantSummary,
            LearnerSummary,
            PolicySummary,
            Summary,
            Pids,
            PlantRoundtripHgrm,
            PlantRoundtripHlog,
            PlantComputeHgrm,
            PolicyComputeHgrm,
            PolicyComputeHlog,
            Evaluation,
            Recording,
            ExperimentSummary,
            ReportFolder,
            ReportIndex,
            LearningFigure,
            PathsFigure,
            ActionsFigure,
            LatencyFigure,
        ];
        let names: std::collections::BTreeSet<&str> = all.iter().map(|f| f.name()).collect();
        assert_eq!(names.len(), all.len());
    }
}
