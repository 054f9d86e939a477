//! A data set of transitions `(s, a, s')` and its CSV format.
//!
//! # CSV format
//!
//! The first non-comment line is a header naming every column; each further line is one
//! transition. The dimensions come from the header:
//!
//! | column            | meaning                                             |
//! |-------------------|-----------------------------------------------------|
//! | `s0 .. s{N-1}`    | state, `N = state_dim` (at least one)               |
//! | `a0 .. a{M-1}`    | action, `M = action_dim` (at least one)             |
//! | `n0 .. n{N-1}`    | next state (same dimension as the state)            |
//! | `episode`         | optional: episode index (non-negative integer), kept |
//! | `t`               | optional: time step within the episode, ignored     |
//!
//! Columns may come in any order. Indices are decimal without leading zeros (`s1`, not `s01`);
//! numbering must be contiguous from 0 (`s0,s2` is an error). Every other column name is an
//! error: the allow-list is exactly [`ALLOWED_EXTRA_COLUMNS`]. Without an `episode` column every
//! transition belongs to episode 0. Fields and header names are trimmed of surrounding
//! whitespace, lines starting with `#` are comments, and empty lines are skipped.
//!
//! Values are parsed with Rust's `f64` parser (`1`, `-0.5`, `1e-3`, ...) and must be finite.
//! [`Transitions::write_csv`] writes the columns as `episode, s*, a*, n*` with the shortest
//! representation that parses back to the same `f64`, so a write → read round trip is exact.
//!
//! # Named columns
//!
//! A run folder's `transitions.csv` ([`Transitions::write_named_csv`]) names its columns after
//! the task instead: `episode, step, x, v, force, next_x, next_v, reward`. A header with a
//! `next_…` column is read this way: every column `X` with a `next_X` is a state entry (in
//! header order), `next_X` its next-state entry, and every other column an action entry, but
//! for `episode`, `step`, `t` and `reward` (ignored on read: the reward follows from the
//! next state). Episodes count from 1 there, as in every other file of a run folder (read back
//! as [`Transitions::episode`] from 0); an episode 0 is an error.
//!
//! # Errors
//!
//! Every [`TransitionsError`] from the CSV functions names the source (the path for
//! [`read_csv`], the given `source_name` otherwise). Errors about a data value also give the
//! **file line number** (1-based, counting every line of the file, so with the header on the
//! first line the first transition is on line 2) and the column name.

use std::collections::BTreeMap;
use std::fmt;
use std::fs::File;
use std::io::{BufReader, Read, Write};
use std::path::Path;

/// Extra column names accepted by the CSV reader besides `s*`, `a*` and `n*`:
/// `episode` (kept as [`Transitions::episode`]) and `t` (time step, ignored on read, not
/// written).
pub const ALLOWED_EXTRA_COLUMNS: &[&str] = &["episode", "t"];

/// Column names of a file with named columns that are neither state nor action: `episode`,
/// and `step`, `t` and `reward` (ignored on read).
pub const NAMED_EXTRA_COLUMNS: &[&str] = &["episode", "step", "t", "reward"];

/// The prefix of a next-state column in a file with named columns.
pub const NEXT_PREFIX: &str = "next_";

/// Which of the three vectors of a transition a value belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Part {
    /// The state `s` (CSV columns `s0..`).
    State,
    /// The action `a` (CSV columns `a0..`).
    Action,
    /// The next state `s'` (CSV columns `n0..`).
    NextState,
}

impl Part {
    /// The CSV column prefix of this part: `s`, `a` or `n`.
    pub fn prefix(self) -> char {
        match self {
            Part::State => 's',
            Part::Action => 'a',
            Part::NextState => 'n',
        }
    }

    /// The CSV column name of component `index` of this part, e.g. `n1`.
    pub fn column(self, index: usize) -> String {
        format!("{}{}", self.prefix(), index)
    }

    fn from_prefix(c: char) -> Option<Part> {
        match c {
            's' => Some(Part::State),
            'a' => Some(Part::Action),
            'n' => Some(Part::NextState),
            _ => None,
        }
    }
}

impl fmt::Display for Part {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Part::State => "state",
            Part::Action => "action",
            Part::NextState => "next state",
        })
    }
}

/// Everything that can go wrong building, reading or writing a [`Transitions`] set.
///
/// The CSV variants carry `file` (the path or source name); value errors carry `line`, the
/// 1-based line number in the file (the header is the first non-comment line), and `column`,
/// the column name from the header.
#[derive(Debug, thiserror::Error)]
pub enum TransitionsError {
    /// A vector passed to [`Transitions::push`] has the wrong length.
    #[error("{part} has {found} components, expected {expected}")]
    WrongLength {
        /// Which vector.
        part: Part,
        /// The data set's dimension for that vector.
        expected: usize,
        /// The length passed.
        found: usize,
    },
    /// A value passed to [`Transitions::push`] is NaN or infinite.
    #[error("{part}[{index}] is not finite: {value}")]
    NotFinite {
        /// Which vector.
        part: Part,
        /// The 0-based component index.
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// [`Transitions::extend_from`] got a data set of other dimensions.
    #[error(
        "cannot merge transitions with state_dim {found_state}, action_dim {found_action} into a set \
         with state_dim {state_dim}, action_dim {action_dim}"
    )]
    DimensionMismatch {
        /// This set's state dimension.
        state_dim: usize,
        /// This set's action dimension.
        action_dim: usize,
        /// The other set's state dimension.
        found_state: usize,
        /// The other set's action dimension.
        found_action: usize,
    },
    /// The file could not be opened, read, created or written.
    #[error("{file}: cannot {op}: {source}")]
    Io {
        /// The path or source name.
        file: String,
        /// What was being done: `open`, `read`, `create` or `write`.
        op: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The CSV layer failed for a reason other than I/O (e.g. invalid UTF-8).
    #[error("{file}{}: malformed CSV: {message}", line_suffix(*.line))]
    Csv {
        /// The path or source name.
        file: String,
        /// The file line of the failing record, if known.
        line: Option<u64>,
        /// The CSV library's description.
        message: String,
    },
    /// The file has no header line (it is empty or holds only comments and blank lines).
    #[error("{file}: empty file, expected a header line naming the columns s0.., a0.., n0..")]
    Empty {
        /// The path or source name.
        file: String,
    },
    /// A required column is absent; `context` says why it is required.
    #[error("{file}: missing column `{column}` ({context})")]
    MissingColumn {
        /// The path or source name.
        file: String,
        /// The missing column name, e.g. `n1`.
        column: String,
        /// Why it is required, e.g. `state has 2 dims: s0,s1`.
        context: String,
    },
    /// The numbering of a part's columns skips an index.
    #[error("{file}: gap in {part} column numbering: found {found}, missing `{missing}`")]
    ColumnGap {
        /// The path or source name.
        file: String,
        /// The part whose numbering has a gap.
        part: Part,
        /// The first missing column name.
        missing: String,
        /// The columns present for that part, comma-separated in index order.
        found: String,
    },
    /// A column name appears twice in the header.
    #[error("{file}: duplicate column `{column}` (header fields {first} and {second})")]
    DuplicateColumn {
        /// The path or source name.
        file: String,
        /// The repeated name.
        column: String,
        /// 1-based position of the first occurrence in the header.
        first: usize,
        /// 1-based position of the second occurrence in the header.
        second: usize,
    },
    /// A column name that is neither `s*`, `a*`, `n*` nor in [`ALLOWED_EXTRA_COLUMNS`].
    #[error(
        "{file}: unknown column `{column}` (header field {position}); expected s0.., a0.., n0.. \
         or one of: episode, t"
    )]
    UnknownColumn {
        /// The path or source name.
        file: String,
        /// The unrecognised name.
        column: String,
        /// 1-based position in the header.
        position: usize,
    },
    /// A field that should hold a number does not parse as one.
    #[error("{file}: file line {line}, column `{column}`: not a number: `{value}`")]
    NonNumeric {
        /// The path or source name.
        file: String,
        /// 1-based file line.
        line: u64,
        /// The column name.
        column: String,
        /// The field's text.
        value: String,
    },
    /// A field parses as NaN or an infinity.
    #[error("{file}: file line {line}, column `{column}`: value is not finite: `{value}`")]
    NonFiniteValue {
        /// The path or source name.
        file: String,
        /// 1-based file line.
        line: u64,
        /// The column name.
        column: String,
        /// The field's text.
        value: String,
    },
    /// The `episode` field is not a non-negative integer that fits in `u32`.
    #[error(
        "{file}: file line {line}, column `episode`: expected a non-negative integer, got `{value}`"
    )]
    InvalidEpisode {
        /// The path or source name.
        file: String,
        /// 1-based file line.
        line: u64,
        /// The field's text.
        value: String,
    },
    /// A file with named columns holds an episode 0 (they count from 1 there).
    #[error(
        "{file}: file line {line}, column `episode`: episodes count from 1 in a file with named \
         columns (next_…), got 0"
    )]
    EpisodeZero {
        /// The path or source name.
        file: String,
        /// 1-based file line.
        line: u64,
    },
    /// A file with named columns has a `next_X` column without its `X`.
    #[error("{file}: column `{column}` (header field {position}) has no state column `{state}`")]
    NextWithoutState {
        /// The path or source name.
        file: String,
        /// The `next_…` column.
        column: String,
        /// The state column it needs.
        state: String,
        /// 1-based position in the header.
        position: usize,
    },
    /// Column names given to [`Transitions::write_named_csv`] that a reader could not tell
    /// apart.
    #[error("{file}: cannot name the columns {names:?}: {reason}")]
    BadColumnNames {
        /// The path or sink name.
        file: String,
        /// The names.
        names: Vec<String>,
        /// What is wrong with them.
        reason: String,
    },
    /// A data row has a different number of fields than the header.
    #[error("{file}: file line {line}: row has {found} fields, the header has {expected}")]
    RaggedRow {
        /// The path or source name.
        file: String,
        /// 1-based file line.
        line: u64,
        /// Number of header fields.
        expected: usize,
        /// Number of fields in this row.
        found: usize,
    },
}

fn line_suffix(line: Option<u64>) -> String {
    match line {
        Some(l) => format!(": file line {l}"),
        None => String::new(),
    }
}

/// One transition borrowed from a [`Transitions`] set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition<'a> {
    /// The state `s`.
    pub state: &'a [f64],
    /// The action `a`.
    pub action: &'a [f64],
    /// The next state `s'`.
    pub next_state: &'a [f64],
    /// The episode the transition was recorded in.
    pub episode: u32,
}

/// A set of transitions `(s, a, s')` with fixed state and action dimensions.
///
/// Stored as three row-major flat vectors (one row per transition) plus an episode index per
/// transition. All values are finite.
#[derive(Debug, Clone, PartialEq)]
pub struct Transitions {
    state_dim: usize,
    action_dim: usize,
    states: Vec<f64>,
    actions: Vec<f64>,
    next_states: Vec<f64>,
    episodes: Vec<u32>,
}

impl Transitions {
    /// An empty set for states of `state_dim` and actions of `action_dim` components.
    ///
    /// # Panics
    /// If either dimension is 0.
    pub fn new(state_dim: usize, action_dim: usize) -> Self {
        assert!(
            state_dim > 0 && action_dim > 0,
            "Transitions::new: state_dim ({state_dim}) and action_dim ({action_dim}) must be > 0"
        );
        Self {
            state_dim,
            action_dim,
            states: Vec::new(),
            actions: Vec::new(),
            next_states: Vec::new(),
            episodes: Vec::new(),
        }
    }

    /// Appends a transition to the current episode (that of the last transition, 0 when empty).
    ///
    /// Checks the three lengths and that every value is finite; on error nothing is appended and
    /// the error names the vector and the component index.
    pub fn push(&mut self, s: &[f64], a: &[f64], next: &[f64]) -> Result<(), TransitionsError> {
        let episode = self.episodes.last().copied().unwrap_or(0);
        self.push_in_episode(episode, s, a, next)
    }

    /// Appends a transition tagged with `episode`; same checks as [`Transitions::push`].
    pub fn push_in_episode(
        &mut self,
        episode: u32,
        s: &[f64],
        a: &[f64],
        next: &[f64],
    ) -> Result<(), TransitionsError> {
        for (part, v, dim) in [
            (Part::State, s, self.state_dim),
            (Part::Action, a, self.action_dim),
            (Part::NextState, next, self.state_dim),
        ] {
            if v.len() != dim {
                return Err(TransitionsError::WrongLength {
                    part,
                    expected: dim,
                    found: v.len(),
                });
            }
            if let Some((index, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(TransitionsError::NotFinite { part, index, value });
            }
        }
        self.states.extend_from_slice(s);
        self.actions.extend_from_slice(a);
        self.next_states.extend_from_slice(next);
        self.episodes.push(episode);
        Ok(())
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether the set holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Number of state components `N`.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Number of action components `M`.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// The state of transition `i`. Panics if `i >= len()`.
    pub fn state(&self, i: usize) -> &[f64] {
        &self.states[i * self.state_dim..(i + 1) * self.state_dim]
    }

    /// The action of transition `i`. Panics if `i >= len()`.
    pub fn action(&self, i: usize) -> &[f64] {
        &self.actions[i * self.action_dim..(i + 1) * self.action_dim]
    }

    /// The next state of transition `i`. Panics if `i >= len()`.
    pub fn next_state(&self, i: usize) -> &[f64] {
        &self.next_states[i * self.state_dim..(i + 1) * self.state_dim]
    }

    /// The episode index of transition `i`. Panics if `i >= len()`.
    pub fn episode(&self, i: usize) -> u32 {
        self.episodes[i]
    }

    /// Transition `i` as a borrowed [`Transition`]. Panics if `i >= len()`.
    pub fn get(&self, i: usize) -> Transition<'_> {
        Transition {
            state: self.state(i),
            action: self.action(i),
            next_state: self.next_state(i),
            episode: self.episodes[i],
        }
    }

    /// All states, row-major (`len() × state_dim`).
    pub fn states_flat(&self) -> &[f64] {
        &self.states
    }

    /// All actions, row-major (`len() × action_dim`).
    pub fn actions_flat(&self) -> &[f64] {
        &self.actions
    }

    /// All next states, row-major (`len() × state_dim`).
    pub fn next_states_flat(&self) -> &[f64] {
        &self.next_states
    }

    /// The episode index of every transition, in order.
    pub fn episodes(&self) -> &[u32] {
        &self.episodes
    }

    /// Iterates over the transitions in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Transition<'_>> + '_ {
        (0..self.len()).map(move |i| self.get(i))
    }

    /// Appends all transitions of `other`, keeping their episode indices.
    ///
    /// Fails (appending nothing) if the dimensions differ.
    pub fn extend_from(&mut self, other: &Transitions) -> Result<(), TransitionsError> {
        if other.state_dim != self.state_dim || other.action_dim != self.action_dim {
            return Err(TransitionsError::DimensionMismatch {
                state_dim: self.state_dim,
                action_dim: self.action_dim,
                found_state: other.state_dim,
                found_action: other.action_dim,
            });
        }
        self.states.extend_from_slice(&other.states);
        self.actions.extend_from_slice(&other.actions);
        self.next_states.extend_from_slice(&other.next_states);
        self.episodes.extend_from_slice(&other.episodes);
        Ok(())
    }

    /// The CSV header this set writes: `episode, s0.., a0.., n0..`.
    pub fn csv_header(&self) -> Vec<String> {
        let mut h = vec!["episode".to_string()];
        h.extend((0..self.state_dim).map(|i| Part::State.column(i)));
        h.extend((0..self.action_dim).map(|i| Part::Action.column(i)));
        h.extend((0..self.state_dim).map(|i| Part::NextState.column(i)));
        h
    }

    /// Writes the set as CSV to `path`, atomically (a crash leaves the old file or the new one);
    /// see the module docs for the format.
    pub fn write_csv(&self, path: &Path) -> Result<(), TransitionsError> {
        let name = path.display().to_string();
        let mut bytes = Vec::new();
        self.to_csv_writer(&mut bytes, &name)?;
        crate::durable::write_atomically(path, &bytes).map_err(|source| TransitionsError::Io {
            file: name,
            op: "write",
            source,
        })
    }

    /// Writes the set as CSV to `writer`; `sink_name` names it in errors.
    pub fn to_csv_writer<W: Write>(
        &self,
        writer: W,
        sink_name: &str,
    ) -> Result<(), TransitionsError> {
        self.write_rows(writer, sink_name, &self.csv_header(), None)
    }
}

impl Transitions {
    /// Writes the set as CSV with named columns to `path`, atomically: `episode` (from 1),
    /// `step` (from 0 within the episode), the state by `state_names`, the action by
    /// `action_names`, the next state (`next_` and the state's names) and `reward` of the next
    /// state (see the module docs).
    pub fn write_named_csv(
        &self,
        path: &Path,
        state_names: &[String],
        action_names: &[String],
        reward: impl Fn(&[f64]) -> f64,
    ) -> Result<(), TransitionsError> {
        let name = path.display().to_string();
        let mut bytes = Vec::new();
        self.to_named_csv_writer(&mut bytes, &name, state_names, action_names, reward)?;
        crate::durable::write_atomically(path, &bytes).map_err(|source| TransitionsError::Io {
            file: name,
            op: "write",
            source,
        })
    }

    /// [`Transitions::write_named_csv`] to `writer`; `sink_name` names it in errors.
    pub fn to_named_csv_writer<W: Write>(
        &self,
        writer: W,
        sink_name: &str,
        state_names: &[String],
        action_names: &[String],
        reward: impl Fn(&[f64]) -> f64,
    ) -> Result<(), TransitionsError> {
        let bad = |reason: String| TransitionsError::BadColumnNames {
            file: sink_name.to_string(),
            names: state_names.iter().chain(action_names).cloned().collect(),
            reason,
        };
        if state_names.len() != self.state_dim || action_names.len() != self.action_dim {
            return Err(bad(format!(
                "the set has {} state and {} action entries",
                self.state_dim, self.action_dim
            )));
        }
        let mut header = vec!["episode".to_string(), "step".to_string()];
        header.extend(state_names.iter().chain(action_names).cloned());
        header.extend(state_names.iter().map(|n| format!("{NEXT_PREFIX}{n}")));
        header.push("reward".into());
        let mut seen = std::collections::BTreeSet::new();
        for n in state_names.iter().chain(action_names) {
            if n.is_empty()
                || n.starts_with(NEXT_PREFIX)
                || NAMED_EXTRA_COLUMNS.contains(&n.as_str())
            {
                return Err(bad(format!(
                    "`{n}` is empty, reserved or starts with {NEXT_PREFIX}"
                )));
            }
            if !seen.insert(n.as_str()) {
                return Err(bad(format!("`{n}` is there twice")));
            }
        }
        self.write_rows(writer, sink_name, &header, Some(&reward))
    }
}

/// The reward of a next state, for the named format's `reward` column.
type RewardOf<'a> = dyn Fn(&[f64]) -> f64 + 'a;

impl Transitions {
    /// Writes `header`, then a row per transition: with `reward` (the named format) the
    /// episode from 1, the step within it, the values and the next state's reward; without, the
    /// episode as stored and the values.
    fn write_rows<W: Write>(
        &self,
        writer: W,
        sink_name: &str,
        header: &[String],
        reward: Option<&RewardOf<'_>>,
    ) -> Result<(), TransitionsError> {
        let mut w = csv::WriterBuilder::new().from_writer(writer);
        let map = |e: csv::Error| csv_error(e, sink_name, "write");
        w.write_record(header).map_err(map)?;
        let mut row: Vec<String> = Vec::with_capacity(header.len());
        let mut step = 0usize;
        for (i, t) in self.iter().enumerate() {
            step = if i > 0 && self.episodes[i - 1] == t.episode {
                step + 1
            } else {
                0
            };
            row.clear();
            match reward {
                Some(_) => {
                    row.push((u64::from(t.episode) + 1).to_string());
                    row.push(step.to_string());
                }
                None => row.push(t.episode.to_string()),
            }
            // `{:?}` is the shortest representation that round-trips (like `{}`), but switches to
            // exponent notation for very large or small magnitudes, which keeps fields short.
            row.extend(
                t.state
                    .iter()
                    .chain(t.action)
                    .chain(t.next_state)
                    .map(|v| format!("{v:?}")),
            );
            if let Some(reward) = reward {
                row.push(format!("{:?}", reward(t.next_state)));
            }
            w.write_record(&row).map_err(map)?;
        }
        w.flush().map_err(|source| TransitionsError::Io {
            file: sink_name.to_string(),
            op: "write",
            source,
        })
    }
}

impl<'a> IntoIterator for &'a Transitions {
    type Item = Transition<'a>;
    type IntoIter = Box<dyn ExactSizeIterator<Item = Transition<'a>> + 'a>;
    fn into_iter(self) -> Self::IntoIter {
        Box::new(self.iter())
    }
}

fn csv_error(e: csv::Error, file: &str, op: &'static str) -> TransitionsError {
    let line = e.position().map(|p| p.line());
    let message = e.to_string();
    match e.into_kind() {
        csv::ErrorKind::Io(source) => TransitionsError::Io {
            file: file.to_string(),
            op,
            source,
        },
        _ => TransitionsError::Csv {
            file: file.to_string(),
            line,
            message,
        },
    }
}

/// Reads a transitions CSV file; errors name `path`. See the module docs for the format.
pub fn read_csv(path: &Path) -> Result<Transitions, TransitionsError> {
    let name = path.display().to_string();
    let file = File::open(path).map_err(|source| TransitionsError::Io {
        file: name.clone(),
        op: "open",
        source,
    })?;
    from_csv_reader(BufReader::new(file), &name)
}

/// What a header field holds.
#[derive(Debug, Clone, Copy)]
enum Field {
    Value(Part, usize),
    Episode,
    Ignored,
}

/// Parses a column name into a [`Field`], or `None` if it is not recognised.
fn classify(name: &str) -> Option<Field> {
    match name {
        "episode" => return Some(Field::Episode),
        "t" => return Some(Field::Ignored),
        _ => {}
    }
    let mut chars = name.chars();
    let part = Part::from_prefix(chars.next()?)?;
    let digits = chars.as_str();
    let canonical = !digits.is_empty()
        && digits.bytes().all(|b| b.is_ascii_digit())
        && (digits == "0" || !digits.starts_with('0'));
    if !canonical {
        return None;
    }
    digits.parse().ok().map(|i| Field::Value(part, i))
}

/// The field of every header column of a file with named columns (see the module docs), in
/// header order; empty when the header has no `next_…` column.
fn named_classifier(
    header: &csv::StringRecord,
    source_name: &str,
) -> Result<Vec<Field>, TransitionsError> {
    let names: Vec<&str> = header
        .iter()
        .enumerate()
        .map(|(pos, n)| {
            if pos == 0 {
                n.trim_start_matches('\u{feff}')
            } else {
                n
            }
        })
        .collect();
    if !names.iter().any(|n| n.starts_with(NEXT_PREFIX)) {
        return Ok(Vec::new());
    }
    let is_state = |n: &str| names.contains(&format!("{NEXT_PREFIX}{n}").as_str());
    let states: Vec<&str> = names.iter().copied().filter(|n| is_state(n)).collect();
    let mut actions = 0;
    let mut fields = Vec::with_capacity(names.len());
    for (pos, name) in names.iter().enumerate() {
        let field = if let Some(state) = name.strip_prefix(NEXT_PREFIX) {
            let index = states.iter().position(|s| *s == state).ok_or_else(|| {
                TransitionsError::NextWithoutState {
                    file: source_name.to_string(),
                    column: name.to_string(),
                    state: state.to_string(),
                    position: pos + 1,
                }
            })?;
            Field::Value(Part::NextState, index)
        } else if let Some(index) = states.iter().position(|s| s == name) {
            Field::Value(Part::State, index)
        } else {
            match *name {
                "episode" => Field::Episode,
                "t" | "step" | "reward" => Field::Ignored,
                _ => {
                    actions += 1;
                    Field::Value(Part::Action, actions - 1)
                }
            }
        };
        fields.push(field);
    }
    Ok(fields)
}

/// The 1-based file line on which `record` starts.
///
/// The CSV reader's position is where it started reading the record, which precedes the blank
/// and comment lines it skipped on the way; step over those.
fn record_line(input: &[u8], record: &csv::StringRecord) -> u64 {
    let Some(pos) = record.position() else {
        return 0;
    };
    let mut line = pos.line();
    let mut i = pos.byte() as usize;
    while i < input.len() {
        let rest = &input[i..];
        let skip = if rest[0] == b'#' {
            rest.iter().position(|&b| b == b'\n').map(|p| p + 1)
        } else if rest.starts_with(b"\n") {
            Some(1)
        } else if rest.starts_with(b"\r\n") {
            Some(2)
        } else {
            break;
        };
        match skip {
            Some(n) => {
                i += n;
                line += 1;
            }
            None => break,
        }
    }
    line
}

/// Reads transitions CSV from `reader`; `source_name` names the source in errors.
/// See the module docs for the format.
pub fn from_csv_reader<R: Read>(
    reader: R,
    source_name: &str,
) -> Result<Transitions, TransitionsError> {
    let file = || source_name.to_string();
    // The whole input is read up front so that line numbers can be exact: the CSV reader reports
    // where a record's read started, which is before any blank or comment lines it skipped.
    let mut input = Vec::new();
    let mut reader = reader;
    reader
        .read_to_end(&mut input)
        .map_err(|source| TransitionsError::Io {
            file: file(),
            op: "read",
            source,
        })?;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .comment(Some(b'#'))
        .from_reader(input.as_slice());
    let mut record = csv::StringRecord::new();
    let read = |rdr: &mut csv::Reader<&[u8]>, record: &mut csv::StringRecord| {
        rdr.read_record(record)
            .map_err(|e| csv_error(e, source_name, "read"))
    };

    if !read(&mut rdr, &mut record)? {
        return Err(TransitionsError::Empty { file: file() });
    }

    // Header.
    let named = record.iter().any(|n| n.starts_with(NEXT_PREFIX));
    let classify_named = named_classifier(&record, source_name)?;
    let mut fields = Vec::with_capacity(record.len());
    let mut names: Vec<String> = Vec::with_capacity(record.len());
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut present: [BTreeMap<usize, usize>; 3] = Default::default(); // index -> field position
    for (pos, raw) in record.iter().enumerate() {
        let name = if pos == 0 {
            raw.trim_start_matches('\u{feff}')
        } else {
            raw
        };
        if let Some(&first) = seen.get(name) {
            return Err(TransitionsError::DuplicateColumn {
                file: file(),
                column: name.to_string(),
                first: first + 1,
                second: pos + 1,
            });
        }
        seen.insert(name.to_string(), pos);
        names.push(name.to_string());
        let field = if named {
            classify_named.get(pos).copied()
        } else {
            classify(name)
        };
        let field = field.ok_or_else(|| TransitionsError::UnknownColumn {
            file: file(),
            column: name.to_string(),
            position: pos + 1,
        })?;
        if let Field::Value(part, i) = field {
            present[part as usize].insert(i, pos);
        }
        fields.push(field);
    }
    let n_fields = fields.len();

    let list = |part: Part| {
        present[part as usize]
            .keys()
            .map(|&i| part.column(i))
            .collect::<Vec<_>>()
            .join(",")
    };
    // Gaps within one part: an index below that part's largest index is missing.
    for part in [Part::State, Part::Action, Part::NextState] {
        let idx = &present[part as usize];
        if let Some((&max, _)) = idx.last_key_value() {
            if let Some(missing) = (0..max).find(|i| !idx.contains_key(i)) {
                return Err(TransitionsError::ColumnGap {
                    file: file(),
                    part,
                    missing: part.column(missing),
                    found: list(part),
                });
            }
        }
    }
    let n_s = present[Part::State as usize].len();
    let n_a = present[Part::Action as usize].len();
    let n_n = present[Part::NextState as usize].len();
    if n_a == 0 {
        return Err(TransitionsError::MissingColumn {
            file: file(),
            column: Part::Action.column(0),
            context: "at least one action column is required".to_string(),
        });
    }
    if n_s == 0 && n_n == 0 {
        return Err(TransitionsError::MissingColumn {
            file: file(),
            column: Part::State.column(0),
            context: "at least one state column is required".to_string(),
        });
    }
    if n_n < n_s {
        return Err(TransitionsError::MissingColumn {
            file: file(),
            column: Part::NextState.column(n_n),
            context: format!("state has {n_s} dims: {}", list(Part::State)),
        });
    }
    if n_s < n_n {
        return Err(TransitionsError::MissingColumn {
            file: file(),
            column: Part::State.column(n_s),
            context: format!("next state has {n_n} dims: {}", list(Part::NextState)),
        });
    }

    let mut out = Transitions::new(n_s, n_a);
    let mut s = vec![0.0; n_s];
    let mut a = vec![0.0; n_a];
    let mut n = vec![0.0; n_s];
    while read(&mut rdr, &mut record)? {
        let line = record_line(&input, &record);
        if record.len() != n_fields {
            return Err(TransitionsError::RaggedRow {
                file: file(),
                line,
                expected: n_fields,
                found: record.len(),
            });
        }
        let mut episode = 0u32;
        for ((field, text), name) in fields.iter().zip(record.iter()).zip(&names) {
            match *field {
                Field::Ignored => {}
                Field::Episode => {
                    episode = text.parse().map_err(|_| TransitionsError::InvalidEpisode {
                        file: file(),
                        line,
                        value: text.to_string(),
                    })?;
                    if named {
                        episode = episode
                            .checked_sub(1)
                            .ok_or_else(|| TransitionsError::EpisodeZero { file: file(), line })?;
                    }
                }
                Field::Value(part, i) => {
                    let v: f64 = text.parse().map_err(|_| TransitionsError::NonNumeric {
                        file: file(),
                        line,
                        column: name.clone(),
                        value: text.to_string(),
                    })?;
                    if !v.is_finite() {
                        return Err(TransitionsError::NonFiniteValue {
                            file: file(),
                            line,
                            column: name.clone(),
                            value: text.to_string(),
                        });
                    }
                    match part {
                        Part::State => s[i] = v,
                        Part::Action => a[i] = v,
                        Part::NextState => n[i] = v,
                    }
                }
            }
        }
        out.push_in_episode(episode, &s, &a, &n)
            .expect("lengths and finiteness checked while parsing");
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Transitions, TransitionsError> {
        from_csv_reader(text.as_bytes(), "test.csv")
    }

    fn sample() -> Transitions {
        let mut t = Transitions::new(2, 1);
        t.push(&[0.1, -0.2], &[1.0], &[0.1 + 0.2, -0.0]).unwrap();
        t.push_in_episode(
            1,
            &[1e300, 5e-324],
            &[-1.0 / 3.0],
            &[f64::MAX, f64::MIN_POSITIVE],
        )
        .unwrap();
        t.push(
            &[std::f64::consts::PI, 123_456_789.123_456_79],
            &[0.0],
            &[1e-7, 2.5],
        )
        .unwrap();
        t
    }

    fn bits(t: &Transitions) -> Vec<u64> {
        t.states_flat()
            .iter()
            .chain(t.actions_flat())
            .chain(t.next_states_flat())
            .map(|v| v.to_bits())
            .collect()
    }

    #[test]
    fn push_and_access() {
        let t = sample();
        assert_eq!(t.len(), 3);
        assert!(!t.is_empty());
        assert_eq!(t.state_dim(), 2);
        assert_eq!(t.action_dim(), 1);
        assert_eq!(t.state(0), &[0.1, -0.2]);
        assert_eq!(t.action(1), &[-1.0 / 3.0]);
        assert_eq!(t.next_state(2), &[1e-7, 2.5]);
        assert_eq!(t.episodes(), &[0, 1, 1]);
        let v: Vec<_> = t.iter().collect();
        assert_eq!(v.len(), 3);
        assert_eq!(v[2].state, t.state(2));
        assert_eq!(v[2].episode, 1);
        assert_eq!((&t).into_iter().count(), 3);
        assert!(Transitions::new(1, 1).is_empty());
    }

    #[test]
    fn push_checks_lengths_and_finiteness() {
        let mut t = Transitions::new(2, 1);
        let e = t.push(&[0.0, 0.0], &[0.0, 1.0], &[0.0, 0.0]).unwrap_err();
        assert!(matches!(
            e,
            TransitionsError::WrongLength {
                part: Part::Action,
                expected: 1,
                found: 2
            }
        ));
        assert!(
            e.to_string()
                .contains("action has 2 components, expected 1"),
            "{e}"
        );
        let e = t.push(&[0.0], &[0.0], &[0.0, 0.0]).unwrap_err();
        assert!(matches!(
            e,
            TransitionsError::WrongLength {
                part: Part::State,
                ..
            }
        ));
        let e = t.push(&[0.0, 0.0], &[0.0], &[0.0, f64::NAN]).unwrap_err();
        assert!(matches!(
            e,
            TransitionsError::NotFinite {
                part: Part::NextState,
                index: 1,
                ..
            }
        ));
        assert!(e.to_string().contains("next state[1]"), "{e}");
        let e = t
            .push(&[f64::INFINITY, 0.0], &[0.0], &[0.0, 0.0])
            .unwrap_err();
        assert!(matches!(
            e,
            TransitionsError::NotFinite {
                part: Part::State,
                index: 0,
                ..
            }
        ));
        assert!(t.is_empty(), "failed pushes append nothing");
    }

    #[test]
    fn extend_from_checks_dims() {
        let mut a = sample();
        let b = sample();
        a.extend_from(&b).unwrap();
        assert_eq!(a.len(), 6);
        assert_eq!(a.state(4), b.state(1));
        assert_eq!(a.episode(4), 1);
        let e = a.extend_from(&Transitions::new(3, 1)).unwrap_err();
        assert!(matches!(
            e,
            TransitionsError::DimensionMismatch { found_state: 3, .. }
        ));
        assert_eq!(a.len(), 6);
    }

    #[test]
    fn round_trip_is_exact() {
        let t = sample();
        let mut buf = Vec::new();
        t.to_csv_writer(&mut buf, "mem").unwrap();
        let text = String::from_utf8(buf).unwrap();
        assert!(text.starts_with("episode,s0,s1,a0,n0,n1\n"), "{text}");
        let back = parse(&text).unwrap();
        assert_eq!(bits(&back), bits(&t));
        assert_eq!(back.episodes(), t.episodes());
        assert_eq!(back, t);
        // -0.0 keeps its sign.
        assert!(back.next_state(0)[1].is_sign_negative());
    }

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn named_columns_round_trip_exactly_with_episodes_from_one_and_the_reward() {
        let t = sample();
        let mut buf = Vec::new();
        let reward = |next: &[f64]| if next[1] > 2.0 { 1.0 } else { 0.25 };
        t.to_named_csv_writer(
            &mut buf,
            "mem",
            &names(&["x", "v"]),
            &names(&["force"]),
            reward,
        )
        .unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "episode,step,x,v,force,next_x,next_v,reward");
        // Episodes from 1; steps from 0 within each; the reward of each next state.
        let column = |i: usize| {
            lines[1..]
                .iter()
                .map(|l| l.split(',').nth(i).unwrap())
                .collect::<Vec<_>>()
        };
        assert_eq!(column(0), ["1", "2", "2"]);
        assert_eq!(column(1), ["0", "0", "1"]);
        assert_eq!(column(7), ["0.25", "0.25", "1.0"]);
        let back = parse(&text).unwrap();
        assert_eq!(bits(&back), bits(&t));
        assert_eq!(back.episodes(), t.episodes());
        // Columns in any order: states are the names with a next_ partner, in header order.
        let shuffled = "reward,next_v,force,v,episode,next_x,x\n0.5,2,3,4,1,6,7\n";
        let back = parse(shuffled).unwrap();
        assert_eq!(
            (back.state(0), back.action(0)),
            (&[4.0, 7.0][..], &[3.0][..])
        );
        assert_eq!((back.next_state(0), back.episode(0)), (&[2.0, 6.0][..], 0));
    }

    #[test]
    fn named_columns_refuse_episode_zero_and_a_next_state_without_its_state() {
        let err = parse("episode,x,force,next_x\n0,1,2,3\n").unwrap_err();
        assert!(
            matches!(err, TransitionsError::EpisodeZero { line: 2, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("count from 1"), "{err}");
        let err = parse("episode,x,force,next_x,next_y\n1,1,2,3,4\n").unwrap_err();
        assert!(
            err.to_string().contains("`next_y`") && err.to_string().contains("`y`"),
            "{err}"
        );
        let err = parse("episode,x,next_x\n1,1,2\n").unwrap_err();
        assert!(
            matches!(err, TransitionsError::MissingColumn { .. }),
            "{err}"
        );
        // Names a reader could not tell apart are refused by the writer.
        let t = sample();
        for (s, a) in [
            (["x", "x"], ["f"]),
            (["x", "next_v"], ["f"]),
            (["x", "v"], ["reward"]),
        ] {
            let err = t
                .to_named_csv_writer(Vec::new(), "mem", &names(&s), &names(&a), |_| 0.0)
                .unwrap_err();
            assert!(
                matches!(err, TransitionsError::BadColumnNames { .. }),
                "{err}"
            );
        }
    }

    #[test]
    fn round_trip_random_values_through_file() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut t = Transitions::new(3, 2);
        for ep in 0..4u32 {
            for _ in 0..50 {
                let mut r = |_| {
                    let v = f64::from_bits(rng.random::<u64>());
                    if v.is_finite() {
                        v
                    } else {
                        rng.random::<f64>() - 0.5
                    }
                };
                let s: Vec<f64> = (0..3).map(&mut r).collect();
                let a: Vec<f64> = (0..2).map(&mut r).collect();
                let n: Vec<f64> = (0..3).map(&mut r).collect();
                t.push_in_episode(ep, &s, &a, &n).unwrap();
            }
        }
        let dir = std::env::temp_dir().join(format!("pvi-transitions-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("rt.csv");
        t.write_csv(&path).unwrap();
        let back = read_csv(&path).unwrap();
        std::fs::remove_file(&path).ok();
        std::fs::remove_dir(&dir).ok();
        assert_eq!(bits(&back), bits(&t));
        assert_eq!(back.episodes(), t.episodes());
    }

    #[test]
    fn column_order_independent_and_extras() {
        let a = parse("s0,s1,a0,n0,n1\n1,2,3,4,5\n6,7,8,9,10\n").unwrap();
        let b = parse(" n1 , a0, t, s1,episode,n0,s0\n5,3,0,2,0,4,1\n10,8,1,7,0,9,6\n").unwrap();
        assert_eq!(a, b);
        assert_eq!(b.state(1), &[6.0, 7.0]);
        assert_eq!(b.action(0), &[3.0]);
        assert_eq!(b.next_state(1), &[9.0, 10.0]);
        let c = parse("# comment\n\ns0,a0,n0,episode\n# note\n1,2,3,4\n\n5,6,7,4\n").unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(c.episodes(), &[4, 4]);
    }

    #[test]
    fn reference_fixture_parses() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/csv/transitions_ok.csv");
        let t = read_csv(&path).unwrap();
        assert_eq!((t.state_dim(), t.action_dim(), t.len()), (3, 3, 4));
        assert_eq!(t.episodes(), &[0, 0, 1, 1]);
        assert_eq!(t.next_state(3), &[1.0, 0.0, -0.002]);
    }

    #[test]
    fn io_error_names_path() {
        let e = read_csv(Path::new("/nonexistent/dir/x.csv")).unwrap_err();
        assert!(
            matches!(&e, TransitionsError::Io { file, op: "open", .. } if file == "/nonexistent/dir/x.csv")
        );
        assert!(e.to_string().contains("/nonexistent/dir/x.csv"), "{e}");
        let e = sample()
            .write_csv(Path::new("/nonexistent/dir/y.csv"))
            .unwrap_err();
        assert!(e.to_string().contains("/nonexistent/dir/y.csv"), "{e}");
    }

    #[test]
    fn empty_file() {
        for text in ["", "\n\n", "# only a comment\n"] {
            let e = parse(text).unwrap_err();
            assert!(
                matches!(&e, TransitionsError::Empty { file } if file == "test.csv"),
                "{e:?}"
            );
            assert!(e.to_string().starts_with("test.csv: empty file"), "{e}");
        }
        // A header with no data rows is a valid, empty set.
        let t = parse("s0,a0,n0\n").unwrap();
        assert!(t.is_empty());
    }

    #[test]
    fn missing_column() {
        let e = parse("s0,s1,a0,n0\n").unwrap_err();
        match &e {
            TransitionsError::MissingColumn {
                file,
                column,
                context,
            } => {
                assert_eq!(file, "test.csv");
                assert_eq!(column, "n1");
                assert_eq!(context, "state has 2 dims: s0,s1");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            e.to_string(),
            "test.csv: missing column `n1` (state has 2 dims: s0,s1)"
        );
        let e = parse("s0,a0,n0,n1\n").unwrap_err();
        assert!(matches!(&e, TransitionsError::MissingColumn { column, .. } if column == "s1"));
        assert!(
            e.to_string().contains("next state has 2 dims: n0,n1"),
            "{e}"
        );
        let e = parse("s0,n0\n").unwrap_err();
        assert!(matches!(&e, TransitionsError::MissingColumn { column, .. } if column == "a0"));
        let e = parse("a0\n").unwrap_err();
        assert!(matches!(&e, TransitionsError::MissingColumn { column, .. } if column == "s0"));
    }

    #[test]
    fn gap_in_numbering() {
        let e = parse("s0,s2,a0,n0,n1,n2\n").unwrap_err();
        match &e {
            TransitionsError::ColumnGap {
                file,
                part,
                missing,
                found,
            } => {
                assert_eq!(file, "test.csv");
                assert_eq!(*part, Part::State);
                assert_eq!(missing, "s1");
                assert_eq!(found, "s0,s2");
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.starts_with("test.csv:") && msg.contains("s0,s2") && msg.contains("`s1`"));
        let e = parse("s0,a1,n0\n").unwrap_err();
        assert!(matches!(&e, TransitionsError::ColumnGap { missing, .. } if missing == "a0"));
    }

    #[test]
    fn duplicate_and_unknown_columns() {
        let e = parse("s0,a0,n0,a0\n").unwrap_err();
        assert!(matches!(
            &e,
            TransitionsError::DuplicateColumn { file, column, first: 2, second: 4 }
                if file == "test.csv" && column == "a0"
        ));
        assert!(e.to_string().contains("duplicate column `a0`"), "{e}");
        for (header, bad, pos) in [
            ("s0,a0,n0,reward\n", "reward", 4),
            ("s0,s01,a0,n0\n", "s01", 2),
            ("s0,a0,n0,\n", "", 4),
            ("x,s0,a0,n0\n", "x", 1),
        ] {
            let e = parse(header).unwrap_err();
            match &e {
                TransitionsError::UnknownColumn {
                    file,
                    column,
                    position,
                } => {
                    assert_eq!(
                        (file.as_str(), column.as_str(), *position),
                        ("test.csv", bad, pos)
                    );
                }
                other => panic!("{header}: {other:?}"),
            }
            assert!(
                e.to_string().contains(&format!("unknown column `{bad}`")),
                "{e}"
            );
        }
    }

    #[test]
    fn non_numeric_value_names_line_and_column() {
        let e = parse("s0,s1,a0,n0,n1\n1,2,3,4,5\n1,abc,3,4,5\n").unwrap_err();
        match &e {
            TransitionsError::NonNumeric {
                file,
                line,
                column,
                value,
            } => {
                assert_eq!(file, "test.csv");
                assert_eq!(*line, 3);
                assert_eq!(column, "s1");
                assert_eq!(value, "abc");
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert_eq!(
            msg,
            "test.csv: file line 3, column `s1`: not a number: `abc`"
        );
        // Lines count comments and blank lines too.
        let e = parse("# c\ns0,a0,n0\n\n1,2,\n").unwrap_err();
        assert!(
            matches!(
                &e,
                TransitionsError::NonNumeric { line: 4, column, value, .. } if column == "n0" && value.is_empty()
            ),
            "{e:?}"
        );
    }

    #[test]
    fn line_numbers_count_comments_blank_lines_and_crlf() {
        let text = "# a\r\n\r\ns0,a0,n0\r\n# b\r\n\r\n1,2,3\r\n\n# c\n1,x,3\n";
        let e = parse(text).unwrap_err();
        assert!(
            matches!(&e, TransitionsError::NonNumeric { line: 9, column, .. } if column == "a0"),
            "{e:?}"
        );
        let e = parse("s0,a0,n0\n1,2,3\n1,2,3,4").unwrap_err();
        assert!(
            matches!(&e, TransitionsError::RaggedRow { line: 3, .. }),
            "{e:?}"
        );
    }

    #[test]
    fn non_finite_value() {
        for bad in ["NaN", "inf", "-inf", "infinity", "1e999"] {
            let e = parse(&format!("a0,s0,n0\n1,2,3\n1,2,{bad}\n")).unwrap_err();
            match &e {
                TransitionsError::NonFiniteValue {
                    file,
                    line,
                    column,
                    value,
                } => {
                    assert_eq!(
                        (file.as_str(), *line, column.as_str()),
                        ("test.csv", 3, "n0")
                    );
                    assert_eq!(value, bad);
                }
                other => panic!("{bad}: {other:?}"),
            }
            assert!(e.to_string().contains("file line 3, column `n0`"), "{e}");
        }
    }

    #[test]
    fn invalid_episode() {
        let e = parse("episode,s0,a0,n0\n-1,1,2,3\n").unwrap_err();
        assert!(
            matches!(&e, TransitionsError::InvalidEpisode { line: 2, value, .. } if value == "-1")
        );
        assert!(e.to_string().contains("column `episode`"), "{e}");
        assert!(parse("episode,s0,a0,n0\n1.5,1,2,3\n").is_err());
    }

    #[test]
    fn ragged_row() {
        for (row, found) in [("1,2\n", 2), ("1,2,3,4\n", 4)] {
            let e = parse(&format!("s0,a0,n0\n1,2,3\n{row}")).unwrap_err();
            match &e {
                TransitionsError::RaggedRow {
                    file,
                    line,
                    expected,
                    found: f,
                } => {
                    assert_eq!(
                        (file.as_str(), *line, *expected, *f),
                        ("test.csv", 3, 3, found)
                    );
                }
                other => panic!("{other:?}"),
            }
            assert!(e.to_string().contains("file line 3"), "{e}");
        }
    }

    #[test]
    fn invalid_utf8_is_a_csv_error_naming_file() {
        let bytes: &[u8] = b"s0,a0,n0\n1,2,\xff\n";
        let e = from_csv_reader(bytes, "bin.csv").unwrap_err();
        assert!(
            matches!(&e, TransitionsError::Csv { file, .. } if file == "bin.csv"),
            "{e:?}"
        );
        assert!(e.to_string().starts_with("bin.csv"), "{e}");
    }
}
