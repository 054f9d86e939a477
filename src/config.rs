//! Config loading shared by every command: a TOML file, `KEY=VALUE` overrides, typed
//! deserialisation and validation, with errors that name the file, the line and the dotted key.
//!
//! # Pipeline
//!
//! 1. Every override is parsed with [`parse_override`] (before the file is read, so a bad
//!    command line fails fast).
//! 2. The file is parsed as a [`toml::Table`] (syntax errors give file, line and column).
//! 3. The overrides are applied in order with [`apply_overrides`]; a later override of the same
//!    key wins. Missing intermediate tables are created, so a key that is absent from the file
//!    but has a `#[serde(default)]` in the typed struct can still be set. Descending into a
//!    value that is not a table (`a.b=1` where `a = 3`) is an error.
//! 4. The table is deserialised into `T`. Config structs should use
//!    `#[serde(deny_unknown_fields)]`: that is what rejects a misspelt key, whether it comes
//!    from the file or from an override.
//! 5. [`Validate::validate`] checks value ranges; its [`ValidationError`] names the key.
//!
//! # Overrides
//!
//! `KEY=VALUE`, split at the first `=`. `KEY` is a dotted path of bare TOML keys
//! (`A-Z a-z 0-9 _ -`), e.g. `plant.noise.odometry_xy_std`. `VALUE` is parsed as a TOML value
//! (`0.5`, `3`, `true`, `"quoted string"`, `[1, 2]`, `{ x = 1 }`); if that fails it is taken as a
//! bare string, so `task.direction=left` works without quotes. Quote a string that would parse
//! as something else (`name="true"`, `date="2024-01-01"`). Integers are accepted for float
//! fields (`learner.gamma=1` is `1.0`).
//!
//! # Error locations
//!
//! Errors about a key give the line of that key in the file when it is there
//! (`run.toml:12: ...`). When the offending value was set (or replaced) by an override, the
//! message says which override instead, e.g. `(set by override `learner.gamma=1.5`)`.

use std::fmt;
use std::ops::{Bound, RangeBounds};
use std::path::Path;
use std::str::FromStr;

use serde::de::DeserializeOwned;

/// Everything that can go wrong loading a config; every variant about the file names it
/// (`file` is the path or source name), and every variant about a key names its dotted path.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The config file could not be read.
    #[error("{file}: cannot read config file: {source}")]
    Io {
        /// The path.
        file: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file is not valid TOML.
    #[error("{}: TOML syntax error: {message}", loc(.file, *.line, *.column))]
    Syntax {
        /// The path or source name.
        file: String,
        /// 1-based line of the error, if toml reported a position.
        line: Option<usize>,
        /// 1-based column (in characters) of the error, if toml reported a position.
        column: Option<usize>,
        /// toml's description of the error.
        message: String,
    },
    /// A key the config type does not have (rejected by `#[serde(deny_unknown_fields)]`).
    #[error("{}: unknown key `{key}`; {expected}{}", loc(.file, *.line, None), via_override(.origin))]
    UnknownKey {
        /// The path or source name.
        file: String,
        /// The dotted key, e.g. `learner.gama`.
        key: String,
        /// Line of the key in the file, if it is there.
        line: Option<usize>,
        /// The override that introduced the key, if any.
        origin: Option<String>,
        /// What serde expected instead, e.g. ``expected one of `gamma`, `tol` ``.
        expected: String,
    },
    /// A required key is absent.
    #[error("{file}: missing key `{key}`{}", via_override(.origin))]
    MissingKey {
        /// The path or source name.
        file: String,
        /// The dotted key, e.g. `learner.gamma`.
        key: String,
        /// The override that replaced the enclosing table, if any.
        origin: Option<String>,
    },
    /// A value of the wrong type, out of range for its type, or an unknown enum variant.
    #[error("{}: bad value for `{key}`: {message}{}", loc(.file, *.line, None), via_override(.origin))]
    BadValue {
        /// The path or source name.
        file: String,
        /// The dotted key (`<root>` for the document itself).
        key: String,
        /// Line of the key in the file, if it is there.
        line: Option<usize>,
        /// The override that set the value, if any.
        origin: Option<String>,
        /// serde's description, e.g. `invalid type: string "x", expected f64`.
        message: String,
    },
    /// A value that deserialised but failed [`Validate::validate`].
    #[error("{}: `{key}` {reason}{}", loc(.file, *.line, None), via_override(.origin))]
    Invalid {
        /// The path or source name.
        file: String,
        /// The dotted key, e.g. `learner.gamma`.
        key: String,
        /// Line of the key in the file, if it is there.
        line: Option<usize>,
        /// The override that set the value, if any.
        origin: Option<String>,
        /// What is wrong, e.g. `must be in (0, 1), got 1.5`.
        reason: String,
    },
    /// An override that is not `KEY=VALUE` with a well-formed dotted key.
    #[error("malformed override `{arg}`: {reason}")]
    MalformedOverride {
        /// The override as given.
        arg: String,
        /// What is wrong with it.
        reason: String,
    },
    /// An override whose key descends into a value that is not a table.
    #[error(
        "{file}: override `{arg}` cannot set a key inside `{key}`: it is {found}, not a table"
    )]
    OverrideNotATable {
        /// The path or source name.
        file: String,
        /// The override as given.
        arg: String,
        /// The dotted prefix that holds a non-table value.
        key: String,
        /// The TOML type found there, with an article (`an integer`, `a string`, ...).
        found: String,
    },
}

fn loc(file: &str, line: Option<usize>, column: Option<usize>) -> String {
    match (line, column) {
        (Some(l), Some(c)) => format!("{file}:{l}:{c}"),
        (Some(l), None) => format!("{file}:{l}"),
        _ => file.to_string(),
    }
}

fn via_override(origin: &Option<String>) -> String {
    match origin {
        Some(o) => format!(" (set by override `{o}`)"),
        None => String::new(),
    }
}

/// A range check that failed in [`Validate::validate`]: the dotted key and what is wrong.
///
/// `reason` is phrased to follow the key: `` `learner.gamma` must be in (0, 1), got 1.5 ``.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` {reason}")]
pub struct ValidationError {
    /// Dotted key relative to the value that was validated.
    pub key: String,
    /// What is wrong, e.g. `must be in (0, 1), got 1.5`.
    pub reason: String,
}

impl ValidationError {
    /// An error for `key` with `reason`.
    pub fn new(key: impl Into<String>, reason: impl Into<String>) -> Self {
        Self {
            key: key.into(),
            reason: reason.into(),
        }
    }

    /// The same error with `prefix.` prepended to the key; for nested configs:
    /// `self.learner.validate().map_err(|e| e.within("learner"))`.
    pub fn within(mut self, prefix: &str) -> Self {
        self.key = if self.key.is_empty() {
            prefix.to_string()
        } else {
            format!("{prefix}.{}", self.key)
        };
        self
    }
}

/// Range and consistency checks of a typed config, run by [`load`] after deserialisation.
///
/// The default accepts everything, so a config without constraints needs only
/// `impl Validate for MyConfig {}`. Nested configs validate their parts and prefix the keys
/// with [`ValidationError::within`]; [`check_range`] and [`ensure`] build the errors.
pub trait Validate {
    /// Checks the values; the first problem found is returned, naming its dotted key.
    fn validate(&self) -> Result<(), ValidationError> {
        Ok(())
    }
}

/// `Ok` if `condition` holds, else a [`ValidationError`] for `key` with the lazily built reason.
pub fn ensure(
    condition: bool,
    key: &str,
    reason: impl FnOnce() -> String,
) -> Result<(), ValidationError> {
    if condition {
        Ok(())
    } else {
        Err(ValidationError::new(key, reason()))
    }
}

/// `Ok` if `value` lies in `range`, else ``must be in <range>, got <value>``.
///
/// Any `RangeBounds` works: `0.0..=1.0`, `1..`, or a `(Bound, Bound)` pair for open intervals,
/// e.g. `(Bound::Excluded(0.0), Bound::Excluded(1.0))` reads as `(0, 1)`. NaN is never in range.
pub fn check_range<T, R>(key: &str, value: T, range: R) -> Result<(), ValidationError>
where
    T: PartialOrd + fmt::Display,
    R: RangeBounds<T>,
{
    // `value != value` only for NaN-like values, which no range holds (not even `..`).
    let comparable = value.partial_cmp(&value) == Some(std::cmp::Ordering::Equal);
    if comparable && range.contains(&value) {
        return Ok(());
    }
    let lo = match range.start_bound() {
        Bound::Included(x) => format!("[{x}"),
        Bound::Excluded(x) => format!("({x}"),
        Bound::Unbounded => "(-inf".to_string(),
    };
    let hi = match range.end_bound() {
        Bound::Included(x) => format!("{x}]"),
        Bound::Excluded(x) => format!("{x})"),
        Bound::Unbounded => "inf)".to_string(),
    };
    Err(ValidationError::new(
        key,
        format!("must be in {lo}, {hi}, got {value}"),
    ))
}

/// Parses one `KEY=VALUE` override into the key path and the value (see the module docs).
pub fn parse_override(s: &str) -> Result<(Vec<String>, toml::Value), ConfigError> {
    let bad = |reason: String| ConfigError::MalformedOverride {
        arg: s.to_string(),
        reason,
    };
    let Some((key, value)) = s.split_once('=') else {
        return Err(bad("expected KEY=VALUE (no `=` found)".to_string()));
    };
    let key = key.trim();
    if key.is_empty() {
        return Err(bad("empty key".to_string()));
    }
    let mut path = Vec::new();
    for seg in key.split('.') {
        let seg = seg.trim();
        if seg.is_empty() {
            return Err(bad(format!("empty segment in key `{key}`")));
        }
        if !seg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(format!(
                "key segment `{seg}` may only contain A-Z a-z 0-9 _ -"
            )));
        }
        path.push(seg.to_string());
    }
    let value = value.trim();
    let value =
        toml::Value::from_str(value).unwrap_or_else(|_| toml::Value::String(value.to_string()));
    Ok((path, value))
}

fn type_with_article(v: &toml::Value) -> String {
    let t = v.type_str();
    let article = if t.starts_with(['a', 'e', 'i', 'o', 'u']) {
        "an"
    } else {
        "a"
    };
    format!("{article} {t}")
}

fn set_path(
    table: &mut toml::Table,
    path: &[String],
    value: toml::Value,
    arg: &str,
    source_name: &str,
) -> Result<(), ConfigError> {
    let (last, parents) = path.split_last().expect("override paths are non-empty");
    let mut cur = table;
    for (depth, seg) in parents.iter().enumerate() {
        let entry = cur
            .entry(seg.clone())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        let found = type_with_article(entry);
        cur = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(ConfigError::OverrideNotATable {
                    file: source_name.to_string(),
                    arg: arg.to_string(),
                    key: path[..=depth].join("."),
                    found,
                });
            }
        };
    }
    cur.insert(last.clone(), value);
    Ok(())
}

/// Applies `KEY=VALUE` overrides to `table` in order; `source_name` names the file in errors.
pub fn apply_overrides(
    table: &mut toml::Table,
    overrides: &[String],
    source_name: &str,
) -> Result<(), ConfigError> {
    let parsed = overrides
        .iter()
        .map(|o| parse_override(o))
        .collect::<Result<Vec<_>, _>>()?;
    for ((path, value), arg) in parsed.into_iter().zip(overrides) {
        set_path(table, &path, value, arg, source_name)?;
    }
    Ok(())
}

/// Parses `text` as TOML, mapping a syntax error to [`ConfigError::Syntax`].
fn parse_table(text: &str, source_name: &str) -> Result<toml::Table, ConfigError> {
    toml::Table::from_str(text).map_err(|e| {
        let (line, column) = match e.span() {
            Some(span) => {
                let (l, c) = line_col(text, span.start);
                (Some(l), Some(c))
            }
            None => (None, None),
        };
        let mut message = e.message().trim_end().to_string();
        // Quote the offending text when it is short, e.g. the key of a "duplicate key" error.
        if let Some(snippet) = e.span().and_then(|sp| text.get(sp)) {
            let snippet = snippet.trim();
            if !snippet.is_empty() && snippet.len() <= 40 && !snippet.contains('\n') {
                message.push_str(&format!(" (at `{snippet}`)"));
            }
        }
        ConfigError::Syntax {
            file: source_name.to_string(),
            line,
            column,
            message,
        }
    })
}

/// 1-based line and column (in characters) of byte offset `at` in `text`.
fn line_col(text: &str, at: usize) -> (usize, usize) {
    let at = at.min(text.len());
    let at = (0..=at)
        .rev()
        .find(|&i| text.is_char_boundary(i))
        .unwrap_or(0);
    let before = &text[..at];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

/// The line of dotted key `path` in `text`, if the whole path is spelled out in the file.
fn key_line(text: &str, path: &[String]) -> Option<usize> {
    let doc = toml::de::DeTable::parse(text).ok()?;
    let mut table = doc.get_ref();
    let mut line = None;
    for (i, seg) in path.iter().enumerate() {
        let (k, v) = table
            .iter()
            .find(|(k, _)| k.get_ref().as_ref() == seg.as_str())?;
        line = Some(line_col(text, k.span().start).0);
        if i + 1 < path.len() {
            table = v.get_ref().as_table()?;
        }
    }
    line
}

/// Where an error about `key` came from: the last override whose path is a prefix of `key`.
fn override_origin(key: &[String], overrides: &[(Vec<String>, &str)]) -> Option<String> {
    overrides
        .iter()
        .rev()
        .find(|(p, _)| key.starts_with(p))
        .map(|(_, arg)| arg.to_string())
}

/// Context for turning deserialisation and validation failures into [`ConfigError`]s.
struct Source<'a> {
    text: &'a str,
    name: &'a str,
    overrides: Vec<(Vec<String>, &'a str)>,
}

impl Source<'_> {
    /// Line of `key` in the file and the override responsible, if any (which hides the line).
    fn locate(&self, key: &[String]) -> (Option<usize>, Option<String>) {
        if let Some(o) = override_origin(key, &self.overrides) {
            return (None, Some(o));
        }
        match key_line(self.text, key) {
            Some(line) => (Some(line), None),
            // Not in the file: an override below it created it (`a.new.b=1` creates `a.new`).
            None => (
                None,
                self.overrides
                    .iter()
                    .rev()
                    .find(|(p, _)| p.starts_with(key))
                    .map(|(_, arg)| arg.to_string()),
            ),
        }
    }

    fn de_error(&self, e: toml::de::Error) -> ConfigError {
        let message = e.message().to_string();
        // toml keeps the key path private but prints it as "in `a.b`" after the message when the
        // error carries no source span, which is the case when deserialising from a `Table`.
        let display = e.to_string();
        let mut path: Vec<String> = display
            .strip_prefix(message.as_str())
            .map(str::trim)
            .and_then(|rest| rest.strip_prefix("in `"))
            .and_then(|rest| rest.strip_suffix('`'))
            .map(|keys| keys.split('.').map(str::to_string).collect())
            .unwrap_or_default();
        let file = self.name.to_string();
        let quoted = |prefix: &str| -> Option<(String, String)> {
            let rest = message.strip_prefix(prefix)?.strip_prefix('`')?;
            let (name, tail) = rest.split_once('`')?;
            Some((
                name.to_string(),
                tail.trim_start_matches([',', ' ']).to_string(),
            ))
        };
        if let Some((field, expected)) = quoted("unknown field ") {
            path.push(field);
            let (line, origin) = self.locate(&path);
            ConfigError::UnknownKey {
                file,
                key: path.join("."),
                line,
                origin,
                expected,
            }
        } else if let Some((field, _)) = quoted("missing field ") {
            path.push(field);
            let origin = override_origin(&path, &self.overrides);
            ConfigError::MissingKey {
                file,
                key: path.join("."),
                origin,
            }
        } else {
            let (line, origin) = self.locate(&path);
            let key = if path.is_empty() {
                "<root>".to_string()
            } else {
                path.join(".")
            };
            ConfigError::BadValue {
                file,
                key,
                line,
                origin,
                message,
            }
        }
    }

    fn invalid(&self, e: ValidationError) -> ConfigError {
        // An array element (`learner.value.lengthscales[0]`) is where its array is.
        let path: Vec<String> = e
            .key
            .split('.')
            .map(|seg| {
                seg.split_once('[')
                    .map_or(seg, |(name, _)| name)
                    .to_string()
            })
            .collect();
        let (line, origin) = self.locate(&path);
        ConfigError::Invalid {
            file: self.name.to_string(),
            key: e.key,
            line,
            origin,
            reason: e.reason,
        }
    }
}

/// Parses TOML `text` (named `source_name` in errors), applies `overrides`, deserialises into
/// `T` and validates it. [`load`] is this on a file's contents.
pub fn from_str_with_overrides<T>(
    text: &str,
    source_name: &str,
    overrides: &[String],
) -> Result<T, ConfigError>
where
    T: DeserializeOwned + Validate,
{
    from_str_validated(text, source_name, overrides, |v: &T| v.validate())
}

/// [`from_str_with_overrides`] with `validate` in place of [`Validate::validate`]: its errors
/// are located like those of `Validate` (file and line, or the override).
pub fn from_str_validated<T>(
    text: &str,
    source_name: &str,
    overrides: &[String],
    validate: impl FnOnce(&T) -> Result<(), ValidationError>,
) -> Result<T, ConfigError>
where
    T: DeserializeOwned,
{
    from_str_prepared(text, source_name, overrides, |_| Ok(()), validate)
}

/// [`from_str_validated`] with `prepare` run on the deserialised value before `validate`: it
/// fills in what the file leaves to be discovered (a Gymnasium environment's spaces), and its
/// errors are located like `validate`'s.
pub fn from_str_prepared<T>(
    text: &str,
    source_name: &str,
    overrides: &[String],
    prepare: impl FnOnce(&mut T) -> Result<(), ValidationError>,
    validate: impl FnOnce(&T) -> Result<(), ValidationError>,
) -> Result<T, ConfigError>
where
    T: DeserializeOwned,
{
    let parsed = overrides
        .iter()
        .map(|o| parse_override(o))
        .collect::<Result<Vec<_>, _>>()?;
    let mut table = parse_table(text, source_name)?;
    let mut paths = Vec::with_capacity(parsed.len());
    for ((path, value), arg) in parsed.into_iter().zip(overrides) {
        set_path(&mut table, &path, value, arg, source_name)?;
        paths.push((path, arg.as_str()));
    }
    let source = Source {
        text,
        name: source_name,
        overrides: paths,
    };
    let mut value = T::deserialize(table).map_err(|e| source.de_error(e))?;
    prepare(&mut value).map_err(|e| source.invalid(e))?;
    validate(&value).map_err(|e| source.invalid(e))?;
    Ok(value)
}

/// Loads the config at `path`: reads it, applies `overrides` (`KEY=VALUE`, see the module docs),
/// deserialises into `T` and runs [`Validate::validate`]. Errors name the file and the key.
pub fn load<T>(path: &Path, overrides: &[String]) -> Result<T, ConfigError>
where
    T: DeserializeOwned + Validate,
{
    load_validated(path, overrides, |v: &T| v.validate())
}

/// [`load`] with `validate` in place of [`Validate::validate`] (errors located the same way).
pub fn load_validated<T>(
    path: &Path,
    overrides: &[String],
    validate: impl FnOnce(&T) -> Result<(), ValidationError>,
) -> Result<T, ConfigError>
where
    T: DeserializeOwned,
{
    load_prepared(path, overrides, |_| Ok(()), validate)
}

/// [`load_validated`] with `prepare` run before `validate` ([`from_str_prepared`]).
pub fn load_prepared<T>(
    path: &Path,
    overrides: &[String],
    prepare: impl FnOnce(&mut T) -> Result<(), ValidationError>,
    validate: impl FnOnce(&T) -> Result<(), ValidationError>,
) -> Result<T, ConfigError>
where
    T: DeserializeOwned,
{
    // Check the command line before touching the file.
    for o in overrides {
        parse_override(o)?;
    }
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: name.clone(),
        source,
    })?;
    from_str_prepared(&text, &name, overrides, prepare, validate)
}

/// The file at `path` as an untyped table with `overrides` applied: the effective config, e.g.
/// to save next to a run's results.
pub fn load_table(path: &Path, overrides: &[String]) -> Result<toml::Table, ConfigError> {
    for o in overrides {
        parse_override(o)?;
    }
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
        file: name.clone(),
        source,
    })?;
    let mut table = parse_table(&text, &name)?;
    apply_overrides(&mut table, overrides, &name)?;
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, PartialEq, Clone, Copy)]
    #[serde(rename_all = "lowercase")]
    enum Direction {
        Forward,
        Backward,
        Left,
        Right,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Task {
        direction: Direction,
        #[serde(default = "default_episodes")]
        episodes: u8,
    }

    fn default_episodes() -> u8 {
        3
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Learner {
        gamma: f64,
        #[serde(default)]
        name: String,
        #[serde(default)]
        lengthscales: Vec<f64>,
    }

    impl Validate for Learner {
        fn validate(&self) -> Result<(), ValidationError> {
            check_range(
                "gamma",
                self.gamma,
                (Bound::Excluded(0.0), Bound::Excluded(1.0)),
            )?;
            ensure(
                self.lengthscales.iter().all(|&l| l > 0.0),
                "lengthscales",
                || format!("must all be > 0, got {:?}", self.lengthscales),
            )
        }
    }

    #[derive(Debug, Deserialize, PartialEq, Default)]
    #[serde(deny_unknown_fields)]
    struct Noise {
        #[serde(default)]
        odometry_xy_std: f64,
        #[serde(default)]
        wheel_rel_std: f64,
    }

    #[derive(Debug, Deserialize, PartialEq, Default)]
    #[serde(deny_unknown_fields)]
    struct Plant {
        #[serde(default)]
        noise: Noise,
        #[serde(default)]
        realtime: bool,
    }

    #[derive(Debug, Deserialize, PartialEq)]
    #[serde(deny_unknown_fields)]
    struct Cfg {
        task: Task,
        learner: Learner,
        #[serde(default)]
        plant: Plant,
    }

    impl Validate for Cfg {
        fn validate(&self) -> Result<(), ValidationError> {
            self.learner.validate().map_err(|e| e.within("learner"))
        }
    }

    const TEXT: &str = "\
# test config
[task]
direction = \"forward\"

[learner]
gamma = 0.5
lengthscales = [1.0, 2.0]

[plant.noise]
odometry_xy_std = 0.001
";

    fn load_str(text: &str, overrides: &[&str]) -> Result<Cfg, ConfigError> {
        let o: Vec<String> = overrides.iter().map(|s| s.to_string()).collect();
        from_str_with_overrides(text, "run.toml", &o)
    }

    fn fixture(name: &str) -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/config")
            .join(name)
    }

    #[test]
    fn plain_load() {
        let c = load_str(TEXT, &[]).unwrap();
        assert_eq!(c.task.direction, Direction::Forward);
        assert_eq!(c.task.episodes, 3);
        assert_eq!(c.learner.gamma, 0.5);
        assert_eq!(c.plant.noise.odometry_xy_std, 0.001);
        assert!(!c.plant.realtime);
    }

    #[test]
    fn load_from_file_with_overrides() {
        let c: Cfg = load(
            &fixture("valid.toml"),
            &["task.direction=left".into(), "learner.gamma=0.25".into()],
        )
        .unwrap();
        assert_eq!(c.task.direction, Direction::Left);
        assert_eq!(c.learner.gamma, 0.25);
        assert_eq!(c.plant.noise.wheel_rel_std, 0.01);
        let t = load_table(&fixture("valid.toml"), &["plant.realtime=true".into()]).unwrap();
        assert_eq!(t["plant"]["realtime"].as_bool(), Some(true));
    }

    #[test]
    fn nested_overrides_and_coercion() {
        let c = load_str(
            TEXT,
            &[
                "task.direction=left",  // bare string
                "learner.gamma=1",      // integer into f64
                "learner.gamma = 0.75", // later override wins, spaces trimmed
                "plant.noise.odometry_xy_std=0",
                "plant.noise.wheel_rel_std=2e-2", // absent from the file, has a default
                "plant.realtime=true",            // table `plant` exists only implicitly
                "learner.name=\"a b = c\"",       // quoted string containing `=`
                "learner.lengthscales=[0.5, 3]",
                "task.episodes=5",
            ],
        )
        .unwrap();
        assert_eq!(c.task.direction, Direction::Left);
        assert_eq!(c.learner.gamma, 0.75);
        assert_eq!(c.plant.noise.odometry_xy_std, 0.0);
        assert_eq!(c.plant.noise.wheel_rel_std, 0.02);
        assert!(c.plant.realtime);
        assert_eq!(c.learner.name, "a b = c");
        assert_eq!(c.learner.lengthscales, vec![0.5, 3.0]);
        assert_eq!(c.task.episodes, 5);
        // Inline table replaces a whole sub-table; creating missing intermediate tables works.
        let c = load_str(
            "[task]\ndirection = \"right\"\n[learner]\ngamma = 0.5\n",
            &["plant.noise={ odometry_xy_std = 0.5 }"],
        )
        .unwrap();
        assert_eq!(c.plant.noise.odometry_xy_std, 0.5);
        assert_eq!(c.task.direction, Direction::Right);
    }

    #[test]
    fn parse_override_values() {
        let (p, v) = parse_override("a.b-c.d_e=3").unwrap();
        assert_eq!(p, ["a", "b-c", "d_e"]);
        assert_eq!(v, toml::Value::Integer(3));
        assert_eq!(parse_override("x=0.5").unwrap().1, toml::Value::Float(0.5));
        assert_eq!(
            parse_override("x=true").unwrap().1,
            toml::Value::Boolean(true)
        );
        assert_eq!(
            parse_override("x=left").unwrap().1,
            toml::Value::String("left".into())
        );
        assert_eq!(
            parse_override("x=\"true\"").unwrap().1,
            toml::Value::String("true".into())
        );
        assert_eq!(
            parse_override("x=").unwrap().1,
            toml::Value::String(String::new())
        );
        assert_eq!(
            parse_override("x=a=b").unwrap().1,
            toml::Value::String("a=b".into())
        );
        assert!(parse_override("x=[1, 2]").unwrap().1.is_array());
        assert!(parse_override("x={ y = 1 }").unwrap().1.is_table());
    }

    #[test]
    fn malformed_overrides() {
        for (arg, needle) in [
            ("foo", "no `=`"),
            ("=3", "empty key"),
            ("  =3", "empty key"),
            ("a..b=1", "empty segment"),
            (".a=1", "empty segment"),
            ("a.=1", "empty segment"),
            ("a b=1", "may only contain"),
        ] {
            let e = parse_override(arg).unwrap_err();
            match &e {
                ConfigError::MalformedOverride { arg: a, reason } => {
                    assert_eq!(a, arg);
                    assert!(reason.contains(needle), "{arg}: {reason}");
                }
                other => panic!("{arg}: {other:?}"),
            }
            assert!(
                e.to_string()
                    .starts_with(&format!("malformed override `{arg}`")),
                "{e}"
            );
            // `load` rejects it before reading the file (which does not exist here).
            let e = load::<Cfg>(Path::new("/nonexistent.toml"), &[arg.to_string()]).unwrap_err();
            assert!(matches!(e, ConfigError::MalformedOverride { .. }), "{e:?}");
        }
    }

    #[test]
    fn override_into_non_table() {
        let e = load_str("a = 3\n", &["a.b=1"]).unwrap_err();
        match &e {
            ConfigError::OverrideNotATable {
                file,
                arg,
                key,
                found,
            } => {
                assert_eq!(
                    (file.as_str(), arg.as_str(), key.as_str(), found.as_str()),
                    ("run.toml", "a.b=1", "a", "an integer")
                );
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            e.to_string(),
            "run.toml: override `a.b=1` cannot set a key inside `a`: it is an integer, not a table"
        );
        let e = load_str(TEXT, &["learner.lengthscales.x.y=1"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::OverrideNotATable { key, found, .. }
                if key == "learner.lengthscales" && found == "an array"),
            "{e:?}"
        );
    }

    #[test]
    fn unknown_key_in_file_names_file_line_and_key() {
        let text = TEXT.replace("gamma = 0.5", "gamma = 0.5\ngama = 0.9");
        let e = load_str(&text, &[]).unwrap_err();
        match &e {
            ConfigError::UnknownKey {
                file,
                key,
                line,
                origin,
                expected,
            } => {
                assert_eq!(file, "run.toml");
                assert_eq!(key, "learner.gama");
                assert_eq!(*line, Some(7));
                assert!(origin.is_none());
                assert!(expected.contains("gamma"), "{expected}");
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(
            msg.starts_with("run.toml:7: unknown key `learner.gama`"),
            "{msg}"
        );
        // Top level and deeply nested (dotted key syntax in the file).
        let e = load_str(&format!("extra = 1\n{TEXT}"), &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { key, line: Some(1), .. } if key == "extra"),
            "{e:?}"
        );
        let e = load_str(&format!("{TEXT}foo.bar = 1\n"), &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { key, line: Some(11), .. } if key == "plant.noise.foo"),
            "{e:?}"
        );
    }

    #[test]
    fn unknown_key_from_override() {
        let e = load_str(TEXT, &["plant.noise.odometry_std=0"]).unwrap_err();
        match &e {
            ConfigError::UnknownKey {
                key, line, origin, ..
            } => {
                assert_eq!(key, "plant.noise.odometry_std");
                assert_eq!(*line, None);
                assert_eq!(origin.as_deref(), Some("plant.noise.odometry_std=0"));
            }
            other => panic!("{other:?}"),
        }
        let msg = e.to_string();
        assert!(msg.starts_with("run.toml: unknown key `plant.noise.odometry_std`"));
        assert!(msg.contains("(set by override `plant.noise.odometry_std=0`)"));
        // An override that creates an unknown table is named too.
        let e = load_str(TEXT, &["learner.extra.x=1"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::UnknownKey { key, line: None, origin: Some(o), .. }
                if key == "learner.extra" && o == "learner.extra.x=1"),
            "{e:?}"
        );
    }

    #[test]
    fn wrong_type_names_key() {
        let text = TEXT.replace("gamma = 0.5", "gamma = \"high\"");
        let e = load_str(&text, &[]).unwrap_err();
        match &e {
            ConfigError::BadValue {
                file,
                key,
                line,
                message,
                origin,
            } => {
                assert_eq!((file.as_str(), key.as_str()), ("run.toml", "learner.gamma"));
                assert_eq!(*line, Some(6));
                assert!(origin.is_none());
                assert!(message.contains("invalid type"), "{message}");
            }
            other => panic!("{other:?}"),
        }
        assert!(
            e.to_string()
                .starts_with("run.toml:6: bad value for `learner.gamma`: invalid type"),
            "{e}"
        );
        // From an override: a bare string that is not a number.
        let e = load_str(TEXT, &["learner.gamma=0.5x"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { key, origin: Some(o), .. }
                if key == "learner.gamma" && o == "learner.gamma=0.5x"),
            "{e:?}"
        );
        // Unknown enum variant, a table where a value is expected, out of range for u8.
        let e = load_str(TEXT, &["task.direction=up"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { key, .. } if key == "task.direction"),
            "{e:?}"
        );
        assert!(e.to_string().contains("unknown variant `up`"), "{e}");
        let e = load_str(TEXT, &["task=3"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { key, .. } if key == "task"),
            "{e:?}"
        );
        let e = load_str(TEXT, &["task.episodes=300"]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { key, .. } if key == "task.episodes"),
            "{e:?}"
        );
        let e = load_str(&TEXT.replace("[1.0, 2.0]", "[1.0, \"x\"]"), &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::BadValue { key, line: Some(7), .. } if key == "learner.lengthscales"),
            "{e:?}"
        );
    }

    #[test]
    fn missing_key_names_key() {
        let e = load_str(&TEXT.replace("gamma = 0.5\n", ""), &[]).unwrap_err();
        match &e {
            ConfigError::MissingKey { file, key, origin } => {
                assert_eq!((file.as_str(), key.as_str()), ("run.toml", "learner.gamma"));
                assert!(origin.is_none());
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(e.to_string(), "run.toml: missing key `learner.gamma`");
        let e = load_str(TEXT, &["learner={}"]).unwrap_err();
        assert!(
            e.to_string()
                .ends_with("missing key `learner.gamma` (set by override `learner={}`)"),
            "{e}"
        );
        let e = load_str("[learner]\ngamma = 0.5\n", &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::MissingKey { key, .. } if key == "task"),
            "{e:?}"
        );
    }

    #[test]
    fn syntax_error_names_file_line_and_column() {
        let text = "[task]\ndirection = \"left\"\n[learner]\ngamma = = 0.5\n";
        let e = load_str(text, &[]).unwrap_err();
        match &e {
            ConfigError::Syntax {
                file,
                line,
                column,
                message,
            } => {
                assert_eq!(file, "run.toml");
                assert_eq!(*line, Some(4));
                assert!(column.is_some());
                assert!(!message.is_empty());
            }
            other => panic!("{other:?}"),
        }
        assert!(e.to_string().starts_with("run.toml:4:"), "{e}");
        // Duplicate keys are syntax errors too.
        let e = load_str("[learner]\ngamma = 0.5\ngamma = 0.6\n", &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Syntax { line: Some(3), .. }),
            "{e:?}"
        );
        assert!(e.to_string().contains("gamma"), "{e}");
        // From a file.
        let path = fixture("syntax_error.toml");
        let e = load::<Cfg>(&path, &[]).unwrap_err();
        let name = path.display().to_string();
        assert!(
            matches!(&e, ConfigError::Syntax { file, line: Some(3), .. } if *file == name),
            "{e:?}"
        );
        assert!(e.to_string().starts_with(&format!("{name}:3:")), "{e}");
    }

    #[test]
    fn unreadable_file_names_path() {
        let e = load::<Cfg>(Path::new("/nonexistent/run.toml"), &[]).unwrap_err();
        assert!(matches!(&e, ConfigError::Io { file, .. } if file == "/nonexistent/run.toml"));
        assert!(
            e.to_string()
                .starts_with("/nonexistent/run.toml: cannot read"),
            "{e}"
        );
    }

    #[test]
    fn validation_error_names_key() {
        let e = load_str(&TEXT.replace("gamma = 0.5", "gamma = 1.5"), &[]).unwrap_err();
        match &e {
            ConfigError::Invalid {
                file,
                key,
                line,
                origin,
                reason,
            } => {
                assert_eq!((file.as_str(), key.as_str()), ("run.toml", "learner.gamma"));
                assert_eq!(*line, Some(6));
                assert!(origin.is_none());
                assert_eq!(reason, "must be in (0, 1), got 1.5");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(
            e.to_string(),
            "run.toml:6: `learner.gamma` must be in (0, 1), got 1.5"
        );
        let e = load_str(TEXT, &["learner.gamma=1"]).unwrap_err();
        assert_eq!(
            e.to_string(),
            "run.toml: `learner.gamma` must be in (0, 1), got 1 (set by override `learner.gamma=1`)"
        );
        let e = load_str(TEXT, &["learner.lengthscales=[1, -1]"]).unwrap_err();
        assert!(matches!(&e, ConfigError::Invalid { key, .. } if key == "learner.lengthscales"));
        let e = load::<Cfg>(&fixture("invalid_gamma.toml"), &[]).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Invalid { key, line: Some(5), .. } if key == "learner.gamma"),
            "{e:?}"
        );
    }

    #[test]
    fn range_helpers() {
        assert!(check_range("k", 0.5, 0.0..=1.0).is_ok());
        assert!(check_range("k", f64::NAN, ..).is_err());
        assert_eq!(
            check_range("k", 0usize, 1..).unwrap_err().to_string(),
            "`k` must be in [1, inf), got 0"
        );
        assert_eq!(
            check_range("k", 2.0, ..=1.5).unwrap_err().reason,
            "must be in (-inf, 1.5], got 2"
        );
        assert_eq!(
            ValidationError::new("x", "r").within("b").within("a").key,
            "a.b.x"
        );
        assert!(ensure(true, "k", || unreachable!()).is_ok());
    }

    #[test]
    fn apply_overrides_on_a_table() {
        let mut t = toml::Table::new();
        apply_overrides(&mut t, &["a.b.c=1".into(), "a.d=x".into()], "mem").unwrap();
        assert_eq!(t["a"]["b"]["c"].as_integer(), Some(1));
        assert_eq!(t["a"]["d"].as_str(), Some("x"));
    }
}
