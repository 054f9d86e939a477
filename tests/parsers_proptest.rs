//! Property-based tests of the three input parsers: the run config (TOML file plus `KEY=VALUE`
//! overrides), the model JSON and the transitions CSV.
//!
//! Every parser must return `Ok` or `Err` for any input, never panic; every error about a file
//! must name the source it was given; valid data must round-trip exactly; and a model the loader
//! accepts must evaluate to finite action values.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::Config as PtConfig;

use pvi::config::{self, ConfigError};
use pvi::data::transitions::{from_csv_reader, Transitions, TransitionsError};
use pvi::learn::RunConfig;
use pvi::model::{LearnedModel, ModelError};
use pvi::policy::QWorkspace;

// ---------------------------------------------------------------------------------------------
// Shared fixtures
// ---------------------------------------------------------------------------------------------

const CSV_SOURCE: &str = "fuzz-transitions.csv";
const MODEL_SOURCE: &str = "fuzz-model.json";
const CONFIG_SOURCE: &str = "fuzz-run.toml";

fn config_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
}

/// The committed config files (the ones every command reads).
fn committed_configs() -> &'static [(String, String)] {
    static CONFIGS: OnceLock<Vec<(String, String)>> = OnceLock::new();
    CONFIGS.get_or_init(|| {
        ["mountain-car.toml", "robotino.toml"]
            .iter()
            .map(|n| {
                let text = std::fs::read_to_string(config_path(n))
                    .unwrap_or_else(|e| panic!("reading config/{n}: {e}"));
                (n.to_string(), text)
            })
            .collect()
    })
}

fn mountain_car_text() -> &'static str {
    &committed_configs()[0].1
}

/// A few valid models (JSON bytes), fitted once and shared by the mutation properties.
fn base_models() -> &'static [Vec<u8>] {
    static MODELS: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    MODELS.get_or_init(|| {
        [1u64, 2, 3]
            .iter()
            .map(|&seed| pvi::synthetic::robot_model(30, 40, seed).to_json_bytes())
            .collect()
    })
}

/// A valid transitions CSV to mutate: two episodes, awkward values.
fn base_csv() -> &'static [u8] {
    static CSV: OnceLock<Vec<u8>> = OnceLock::new();
    CSV.get_or_init(|| {
        let mut t = Transitions::new(2, 1);
        t.push_in_episode(0, &[0.1, -0.2], &[1.0], &[0.30000000000000004, -0.0])
            .unwrap();
        t.push_in_episode(0, &[1e300, 5e-324], &[-1.0 / 3.0], &[f64::MAX, 2.2e-308])
            .unwrap();
        t.push_in_episode(7, &[std::f64::consts::PI, 12.5], &[0.0], &[1e-7, 2.5])
            .unwrap();
        t.push_in_episode(7, &[-4.0, 123456.789], &[0.75], &[-4.25, 1e22])
            .unwrap();
        let mut out = Vec::new();
        t.to_csv_writer(&mut out, CSV_SOURCE).unwrap();
        out
    })
}

// ---------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------

/// `cases` times `PVI_PROPTEST_SCALE` (default 1): `PVI_PROPTEST_SCALE=50` fuzzes longer.
fn scaled(cases: u32) -> u32 {
    let scale = std::env::var("PVI_PROPTEST_SCALE")
        .ok()
        .and_then(|s| s.parse::<u32>().ok())
        .unwrap_or(1)
        .max(1);
    cases.saturating_mul(scale)
}

fn csv_bits(t: &Transitions) -> (Vec<u64>, Vec<u64>, Vec<u64>) {
    let b = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    (
        b(t.states_flat()),
        b(t.actions_flat()),
        b(t.next_states_flat()),
    )
}

fn row_bits(t: &Transitions, i: usize) -> Vec<u64> {
    t.state(i)
        .iter()
        .chain(t.action(i))
        .chain(t.next_state(i))
        .map(|x| x.to_bits())
        .collect()
}

/// A byte-level mutation of a valid file.
#[derive(Debug, Clone)]
enum Mutation {
    /// XOR the byte at the index with a non-zero mask.
    Flip(Index, u8),
    /// Insert a byte before the index.
    Insert(Index, u8),
    /// Delete the byte at the index.
    Delete(Index),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<Index>(), 1u8..=255).prop_map(|(i, m)| Mutation::Flip(i, m)),
        (any::<Index>(), any::<u8>()).prop_map(|(i, b)| Mutation::Insert(i, b)),
        any::<Index>().prop_map(Mutation::Delete),
    ]
}

fn apply_mutations(base: &[u8], mutations: &[Mutation]) -> Vec<u8> {
    let mut bytes = base.to_vec();
    for m in mutations {
        match m {
            Mutation::Flip(i, mask) if !bytes.is_empty() => {
                let i = i.index(bytes.len());
                bytes[i] ^= mask;
            }
            Mutation::Insert(i, b) => {
                let i = i.index(bytes.len() + 1);
                bytes.insert(i, *b);
            }
            Mutation::Delete(i) if !bytes.is_empty() => {
                let i = i.index(bytes.len());
                bytes.remove(i);
            }
            _ => {}
        }
    }
    bytes
}

/// Checks an accepted model: `Q(s, a)` is finite on a few states and actions in its box.
/// Returns a description of the first non-finite value.
fn q_problem(model: &LearnedModel) -> Option<String> {
    let q = model.action_value(0)?;
    let policy = model.policy.as_ref()?;
    let value = &policy.plan.stages()[0];
    let ds = model.dynamics.state_dim();
    let da = model.dynamics.action_dim();
    let (lo, hi) = (&policy.action_box.lo, &policy.action_box.hi);
    let mut states: Vec<Vec<f64>> = vec![vec![0.0; ds], policy.reward_spec.goal.clone()];
    let support = value.support();
    for k in [0, value.len() / 2, value.len().saturating_sub(1)] {
        if k < value.len() {
            states.push(support[k * ds..(k + 1) * ds].to_vec());
        }
    }
    let mut actions: Vec<Vec<f64>> = Vec::new();
    for t in [0.0, 0.25, 0.5, 1.0] {
        // lo (1 - t) + hi t, which cannot overflow for finite bounds.
        actions.push((0..da).map(|c| lo[c] * (1.0 - t) + hi[c] * t).collect());
    }
    let mut safe = vec![0.0; da];
    policy.action_box.safe_action(&mut safe);
    actions.push(safe);
    let mut ws = QWorkspace::new(&model.dynamics);
    for s in &states {
        let v = value.eval(s);
        if !v.is_finite() {
            return Some(format!("V(s = {s:?}) = {v}"));
        }
        for a in &actions {
            let v = q.eval(s, a, &mut ws);
            if !v.is_finite() {
                return Some(format!(
                    "Q(s = {s:?}, a = {a:?}) = {v} (next mean {:?}, var {:?})",
                    ws.next_mean(),
                    ws.next_var()
                ));
            }
        }
    }
    None
}

/// The property every model load must satisfy: an error names the source (and a field, if it
/// is a validation error); an accepted model has finite `Q`.
fn check_model_outcome(result: Result<LearnedModel, ModelError>) -> Result<bool, TestCaseError> {
    match result {
        Ok(model) => {
            if let Some(problem) = q_problem(&model) {
                return Err(TestCaseError::fail(format!(
                    "accepted model gives a non-finite action value: {problem}"
                )));
            }
            Ok(true)
        }
        Err(e) => {
            let msg = e.to_string();
            prop_assert!(
                msg.contains(MODEL_SOURCE),
                "error does not name the source: {msg}"
            );
            if let ModelError::Invalid { field, .. } = &e {
                prop_assert!(!field.is_empty(), "{msg}");
                prop_assert!(msg.contains(&format!("`{field}`")), "{msg}");
            }
            Ok(false)
        }
    }
}

fn check_csv_error(e: &TransitionsError) -> Result<(), TestCaseError> {
    let msg = e.to_string();
    prop_assert!(
        msg.contains(CSV_SOURCE),
        "error does not name the source: {msg}"
    );
    Ok(())
}

fn check_config_error(e: &ConfigError, source: &str) -> Result<(), TestCaseError> {
    let msg = e.to_string();
    prop_assert!(
        msg.contains(source),
        "error does not name the source: {msg}"
    );
    Ok(())
}

/// The dotted key a config error is about, if it is about one.
fn error_key(e: &ConfigError) -> Option<&str> {
    match e {
        ConfigError::UnknownKey { key, .. }
        | ConfigError::MissingKey { key, .. }
        | ConfigError::BadValue { key, .. }
        | ConfigError::Invalid { key, .. } => Some(key),
        _ => None,
    }
}

fn load_mc(overrides: &[String]) -> Result<RunConfig, ConfigError> {
    config::from_str_with_overrides::<RunConfig>(mountain_car_text(), CONFIG_SOURCE, overrides)
}

/// Asserts that `overrides` are refused with an error about `key` that names it and the source.
fn assert_refused_naming(overrides: &[String], key: &str) -> Result<(), TestCaseError> {
    match load_mc(overrides) {
        Ok(c) => Err(TestCaseError::fail(format!(
            "{overrides:?} accepted: {:?}",
            (c.learner.vi.horizon_s, c.episodes.count, c.task.cost_width)
        ))),
        Err(e) => {
            let msg = e.to_string();
            prop_assert_eq!(error_key(&e), Some(key), "{:?}: {}", overrides, msg);
            prop_assert!(msg.contains(&format!("`{key}`")), "{msg}");
            prop_assert!(msg.contains(CONFIG_SOURCE), "{msg}");
            Ok(())
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Strategies
// ---------------------------------------------------------------------------------------------

/// Finite `f64` over the whole range: ordinary values, subnormals, ±0, extremes, random bits.
fn wide_f64() -> impl Strategy<Value = f64> {
    use proptest::num::f64 as pf;
    prop_oneof![
        3 => -1e3..1e3f64,
        3 => pf::POSITIVE | pf::NEGATIVE | pf::NORMAL | pf::SUBNORMAL | pf::ZERO,
        2 => any::<u64>().prop_map(f64::from_bits).prop_filter("finite", |x| x.is_finite()),
        1 => pf::POSITIVE | pf::NEGATIVE | pf::SUBNORMAL,
        1 => prop::sample::select(vec![
            0.0,
            -0.0,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
            f64::EPSILON,
            5e-324,
            -5e-324,
            1e308,
            1e-308,
            0.1,
            1.0 / 3.0,
            9007199254740993.0,
            123456789012345680000.0,
        ]),
    ]
}

fn episode_id() -> impl Strategy<Value = u32> {
    prop_oneof![3 => 0u32..5, 1 => any::<u32>()]
}

/// Random valid transitions: 1..=6 state dims, 1..=4 action dims, 0..50 rows.
fn transitions() -> impl Strategy<Value = Transitions> {
    (1usize..=6, 1usize..=4, 0usize..50).prop_flat_map(|(ds, da, n)| {
        let row = (
            prop::collection::vec(wide_f64(), ds),
            prop::collection::vec(wide_f64(), da),
            prop::collection::vec(wide_f64(), ds),
            episode_id(),
        );
        prop::collection::vec(row, n).prop_map(move |rows| {
            let mut t = Transitions::new(ds, da);
            for (s, a, n, e) in rows {
                t.push_in_episode(e, &s, &a, &n).unwrap();
            }
            t
        })
    })
}

/// Text that looks like a transitions CSV: header-ish names, numbers, separators, comments.
fn csv_like() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("s0".to_string()),
        Just("s1".to_string()),
        Just("s01".to_string()),
        Just("a0".to_string()),
        Just("a1".to_string()),
        Just("n0".to_string()),
        Just("n1".to_string()),
        Just("episode".to_string()),
        Just("t".to_string()),
        Just("\u{feff}".to_string()),
        Just(",".to_string()),
        Just(",,".to_string()),
        Just("\n".to_string()),
        Just("\r\n".to_string()),
        Just("#".to_string()),
        Just("\"".to_string()),
        Just(" ".to_string()),
        Just("NaN".to_string()),
        Just("inf".to_string()),
        Just("-0".to_string()),
        Just("1e400".to_string()),
        Just("4294967296".to_string()),
        Just("-1".to_string()),
        (-1e6..1e6f64).prop_map(|x| format!("{x}")),
        (0u64..100).prop_map(|x| x.to_string()),
        "[a-z0-9.+-]{1,6}",
    ];
    prop::collection::vec(token, 0..60).prop_map(|v| v.concat())
}

/// Text that looks like TOML.
fn toml_like() -> impl Strategy<Value = String> {
    let token = prop_oneof![
        Just("[task]\n".to_string()),
        Just("[learner.vi]\n".to_string()),
        Just("[[x]]\n".to_string()),
        Just("kind = \"mountain-car\"\n".to_string()),
        Just("kind = \"robotino\"\n".to_string()),
        Just("horizon_s = ".to_string()),
        Just("a.b.c = 1\n".to_string()),
        Just("=".to_string()),
        Just("\"".to_string()),
        Just("'''".to_string()),
        Just("\"\"\"".to_string()),
        Just("{ x = 1 }".to_string()),
        Just("[1, 2,".to_string()),
        Just("]".to_string()),
        Just("\n".to_string()),
        Just("\r\n".to_string()),
        Just("# c\n".to_string()),
        Just("\\u00e9".to_string()),
        Just("1979-05-27T07:32:00Z".to_string()),
        Just("é".to_string()),
        Just("\u{0}".to_string()),
        "[a-z_.]{1,8}",
        "[0-9.e+-]{1,8}",
    ];
    prop::collection::vec(token, 0..40).prop_map(|v| v.concat())
}

/// A bare TOML key segment.
fn identifier() -> impl Strategy<Value = String> {
    "[A-Za-z_][A-Za-z0-9_-]{0,15}"
}

/// A path to a node of a JSON value.
type JsonPath = Vec<PathSeg>;

#[derive(Debug, Clone)]
enum PathSeg {
    Key(String),
    Item(usize),
}

fn collect_paths(
    v: &serde_json::Value,
    path: &mut JsonPath,
    numbers: &mut Vec<JsonPath>,
    arrays: &mut Vec<JsonPath>,
) {
    match v {
        serde_json::Value::Number(_) => numbers.push(path.clone()),
        serde_json::Value::Array(items) => {
            arrays.push(path.clone());
            for (i, item) in items.iter().enumerate() {
                path.push(PathSeg::Item(i));
                collect_paths(item, path, numbers, arrays);
                path.pop();
            }
        }
        serde_json::Value::Object(map) => {
            for (k, item) in map {
                path.push(PathSeg::Key(k.clone()));
                collect_paths(item, path, numbers, arrays);
                path.pop();
            }
        }
        _ => {}
    }
}

fn node_mut<'a>(v: &'a mut serde_json::Value, path: &[PathSeg]) -> &'a mut serde_json::Value {
    path.iter().fold(v, |v, seg| match seg {
        PathSeg::Key(k) => &mut v[k.as_str()],
        PathSeg::Item(i) => &mut v[*i],
    })
}

fn path_string(path: &[PathSeg]) -> String {
    let mut s = String::new();
    for seg in path {
        match seg {
            PathSeg::Key(k) => {
                if !s.is_empty() {
                    s.push('.');
                }
                s.push_str(k);
            }
            PathSeg::Item(i) => s.push_str(&format!("[{i}]")),
        }
    }
    s
}

/// How a numeric leaf or an array of the model JSON is edited.
#[derive(Debug, Clone)]
enum FieldEdit {
    /// Set a numeric leaf to this value.
    Number(Index, f64),
    /// Negate a numeric leaf (0 becomes -1).
    Negate(Index),
    /// Drop the last element of an array.
    Shorten(Index),
    /// Repeat the last element of an array.
    Lengthen(Index),
    /// Empty an array.
    Clear(Index),
}

fn field_edit() -> impl Strategy<Value = FieldEdit> {
    prop_oneof![
        3 => (any::<Index>(), prop::sample::select(vec![1e308, -1e308, -1.0, 1e154, 1e-308, 0.0]))
            .prop_map(|(i, x)| FieldEdit::Number(i, x)),
        2 => any::<Index>().prop_map(FieldEdit::Negate),
        1 => any::<Index>().prop_map(FieldEdit::Shorten),
        1 => any::<Index>().prop_map(FieldEdit::Lengthen),
        1 => any::<Index>().prop_map(FieldEdit::Clear),
    ]
}

/// Applies `edit` to the model JSON; returns the edited path for the failure message.
fn apply_field_edit(v: &mut serde_json::Value, edit: &FieldEdit) -> String {
    let (mut numbers, mut arrays) = (Vec::new(), Vec::new());
    collect_paths(v, &mut Vec::new(), &mut numbers, &mut arrays);
    match edit {
        FieldEdit::Number(i, x) => {
            let p = &numbers[i.index(numbers.len())];
            *node_mut(v, p) = serde_json::json!(*x);
            format!("{} = {x:e}", path_string(p))
        }
        FieldEdit::Negate(i) => {
            let p = &numbers[i.index(numbers.len())];
            let node = node_mut(v, p);
            let x = node.as_f64().unwrap_or(0.0);
            let neg = if x == 0.0 { -1.0 } else { -x };
            *node = serde_json::json!(neg);
            format!("{} = {neg:e} (was {x:e})", path_string(p))
        }
        FieldEdit::Shorten(i) | FieldEdit::Lengthen(i) | FieldEdit::Clear(i) => {
            let p = &arrays[i.index(arrays.len())];
            let arr = node_mut(v, p).as_array_mut().expect("an array path");
            match edit {
                FieldEdit::Shorten(_) => {
                    arr.pop();
                }
                FieldEdit::Lengthen(_) => {
                    let last = arr.last().cloned().unwrap_or(serde_json::json!(1.0));
                    arr.push(last);
                }
                _ => arr.clear(),
            }
            format!("{} now has {} elements", path_string(p), arr.len())
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Deterministic checks
// ---------------------------------------------------------------------------------------------

#[test]
fn committed_configs_parse() {
    for (name, text) in committed_configs() {
        let c: RunConfig =
            config::load(&config_path(name), &[]).unwrap_or_else(|e| panic!("config/{name}: {e}"));
        let d: RunConfig = config::from_str_with_overrides(text, name, &[])
            .unwrap_or_else(|e| panic!("config/{name}: {e}"));
        assert_eq!(c, d, "{name}");
    }
    let mc: RunConfig = config::load(&config_path("mountain-car.toml"), &[]).unwrap();
    assert_eq!(mc.learner.vi.objective, pvi::vi::Objective::Episode);
    assert_eq!(mc.episodes.count, 3);
    assert_eq!(mc.task.cost_width, Some(0.15));
    let rb: RunConfig = config::load(&config_path("robotino.toml"), &[]).unwrap();
    assert_eq!(rb.learner.vi.objective, pvi::vi::Objective::Episode);
    assert_eq!(rb.episodes.count, 5);
    assert_eq!(rb.task.cost_width, Some(0.25));
}

#[test]
fn valid_model_gives_finite_q() {
    for bytes in base_models() {
        let m = LearnedModel::from_json_bytes(bytes, MODEL_SOURCE).unwrap();
        assert_eq!(q_problem(&m), None);
    }
}

// ---------------------------------------------------------------------------------------------
// Properties: cheap parsers (256 cases each)
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(PtConfig { cases: scaled(256), failure_persistence: None, ..PtConfig::default() })]

    // ---- transitions CSV -------------------------------------------------------------------

    /// Any bytes: `Ok` or an error naming the source, never a panic.
    #[test]
    fn csv_arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        if let Err(e) = from_csv_reader(bytes.as_slice(), CSV_SOURCE) {
            check_csv_error(&e)?;
        }
    }

    /// CSV-looking text, with or without a valid header in front.
    #[test]
    fn csv_like_text_never_panics(body in csv_like(), with_header in any::<bool>()) {
        let text = if with_header { format!("episode,s0,s1,a0,n0,n1\n{body}") } else { body };
        match from_csv_reader(text.as_bytes(), CSV_SOURCE) {
            Ok(t) => {
                prop_assert!(t.states_flat().iter().chain(t.actions_flat())
                    .chain(t.next_states_flat()).all(|x| x.is_finite()));
            }
            Err(e) => check_csv_error(&e)?,
        }
    }

    /// Write → read is bit-exact, dimensions and episodes included.
    #[test]
    fn csv_round_trip_is_bit_exact(t in transitions()) {
        let mut bytes = Vec::new();
        t.to_csv_writer(&mut bytes, CSV_SOURCE).unwrap();
        let back = from_csv_reader(bytes.as_slice(), CSV_SOURCE)
            .map_err(|e| TestCaseError::fail(format!("{e}\n{}", String::from_utf8_lossy(&bytes))))?;
        prop_assert_eq!(back.state_dim(), t.state_dim());
        prop_assert_eq!(back.action_dim(), t.action_dim());
        prop_assert_eq!(back.len(), t.len());
        prop_assert_eq!(back.episodes(), t.episodes());
        prop_assert_eq!(csv_bits(&back), csv_bits(&t));
        // Writing again gives the same bytes.
        let mut again = Vec::new();
        back.to_csv_writer(&mut again, CSV_SOURCE).unwrap();
        prop_assert_eq!(again, bytes);
    }

    /// A valid file with 1..4 byte flips, insertions or deletions: never a panic.
    #[test]
    fn csv_mutated_never_panics(mutations in prop::collection::vec(mutation(), 1..4)) {
        let bytes = apply_mutations(base_csv(), &mutations);
        match from_csv_reader(bytes.as_slice(), CSV_SOURCE) {
            Ok(t) => prop_assert!(t.len() <= 5),
            Err(e) => check_csv_error(&e)?,
        }
    }

    /// A truncated file is refused naming the source, unless the cut falls where the rest is
    /// still a valid file: then it holds the first rows unchanged (the last one may have lost
    /// trailing digits of its last field).
    #[test]
    fn csv_truncated_refused_or_prefix(cut in any::<Index>()) {
        let base = base_csv();
        let full = from_csv_reader(base, CSV_SOURCE).unwrap();
        let bytes = &base[..cut.index(base.len())];
        match from_csv_reader(bytes, CSV_SOURCE) {
            Err(e) => check_csv_error(&e)?,
            Ok(t) => {
                let text = String::from_utf8_lossy(bytes);
                prop_assert_eq!(t.state_dim(), full.state_dim(), "{}", text);
                prop_assert_eq!(t.action_dim(), full.action_dim(), "{}", text);
                prop_assert!(t.len() <= full.len(), "{}", text);
                let ends_on_row = bytes.ends_with(b"\n");
                for i in 0..t.len() {
                    let (got, want) = (row_bits(&t, i), row_bits(&full, i));
                    prop_assert_eq!(t.episode(i), full.episode(i), "{}", text);
                    if i + 1 < t.len() || ends_on_row {
                        prop_assert_eq!(got, want, "row {} of {}", i, text);
                    } else {
                        let k = got.len() - 1;
                        prop_assert_eq!(&got[..k], &want[..k], "row {} of {}", i, text);
                    }
                }
            }
        }
    }

    // ---- config ------------------------------------------------------------------------------

    /// Any string as a config file: `Ok` or an error naming the source, never a panic.
    #[test]
    fn config_arbitrary_text_never_panics(text in any::<String>()) {
        if let Err(e) = config::from_str_with_overrides::<RunConfig>(&text, CONFIG_SOURCE, &[]) {
            check_config_error(&e, CONFIG_SOURCE)?;
        }
    }

    /// TOML-looking text, alone or appended to a committed config.
    #[test]
    fn config_toml_like_never_panics(body in toml_like(), append in any::<bool>()) {
        let text = if append { format!("{}\n{body}", mountain_car_text()) } else { body };
        if let Err(e) = config::from_str_with_overrides::<RunConfig>(&text, CONFIG_SOURCE, &[]) {
            check_config_error(&e, CONFIG_SOURCE)?;
        }
    }

    /// A committed config with 1..4 byte mutations (lossily back to UTF-8) or truncated.
    #[test]
    fn config_mutated_never_panics(
        which in 0usize..2,
        mutations in prop::collection::vec(mutation(), 1..4),
        cut in prop::option::of(any::<Index>()),
    ) {
        let base = committed_configs()[which].1.as_bytes();
        let mut bytes = apply_mutations(base, &mutations);
        if let Some(cut) = cut {
            bytes.truncate(cut.index(bytes.len() + 1));
        }
        let text = String::from_utf8_lossy(&bytes);
        if let Err(e) = config::from_str_with_overrides::<RunConfig>(&text, CONFIG_SOURCE, &[]) {
            check_config_error(&e, CONFIG_SOURCE)?;
        }
    }

    /// Any override string: `parse_override` and the loader never panic.
    #[test]
    fn overrides_arbitrary_never_panic(
        raw in prop::collection::vec(
            prop_oneof![any::<String>(), "[a-z._ -]{0,12}=[ -~]{0,16}"], 0..4),
    ) {
        for o in &raw {
            if let Ok((path, _)) = config::parse_override(o) {
                prop_assert!(!path.is_empty());
                prop_assert!(path.iter().all(|s| !s.is_empty()));
            }
        }
        let _ = load_mc(&raw);
    }

    /// A well-formed key with any value parses to that key; no `=` is malformed.
    #[test]
    fn parse_override_splits_key(
        keys in prop::collection::vec(identifier(), 1..4),
        value in "[^\n]{0,20}",
        no_eq in "[^=]{0,20}",
    ) {
        let (path, _) = config::parse_override(&format!("{}={value}", keys.join(".")))
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(path, keys);
        let is_malformed = matches!(
            config::parse_override(&no_eq),
            Err(ConfigError::MalformedOverride { .. })
        );
        prop_assert!(is_malformed);
    }

    /// In-range numeric overrides are accepted and land in the typed value.
    #[test]
    fn config_valid_overrides_reflected(
        horizon in prop_oneof![
            (0.0..1e6f64).prop_filter("horizon > 0", |g| *g > 0.0),
            prop::sample::select(vec![f64::MIN_POSITIVE, 5e-324, 1e-300, 0.5, 1e6 * (1.0 - f64::EPSILON)]),
        ],
        count in 1usize..20,
        cost_width in (0.01..1.0f64).prop_filter("in (0.01, 1)", |c| *c > 0.01),
        tolerance in prop::option::of(0.0..1e9f64),
        threshold in prop::option::of(0.0..1.0f64),
        decisions in prop::option::of(1usize..1000),
        robotino in any::<bool>(),
    ) {
        let mut overrides = vec![
            format!("learner.vi.horizon_s={horizon:?}"),
            format!("episodes.count={count}"),
            format!("task.cost_width = {cost_width:?}"),
        ];
        if let Some(t) = tolerance { overrides.push(format!("learner.vi.tolerance={t:?}")); }
        if let Some(t) = threshold { overrides.push(format!("learner.support.threshold={t:?}")); }
        if let Some(d) = decisions { overrides.push(format!("task.decisions={d}")); }
        let (name, text) = &committed_configs()[usize::from(robotino)];
        let c: RunConfig = config::from_str_with_overrides(text, name, &overrides)
            .map_err(|e| TestCaseError::fail(format!("{overrides:?}: {e}")))?;
        prop_assert_eq!(c.learner.vi.horizon_s.to_bits(), horizon.to_bits());
        prop_assert_eq!(c.episodes.count, count);
        prop_assert_eq!(c.task.cost_width.map(f64::to_bits), Some(cost_width.to_bits()));
        if let Some(t) = tolerance { prop_assert_eq!(c.learner.vi.tolerance.to_bits(), t.to_bits()); }
        if let Some(t) = threshold { prop_assert_eq!(c.learner.support.threshold.to_bits(), t.to_bits()); }
        if let Some(d) = decisions { prop_assert_eq!(c.task.decisions, d); }
    }

    /// `learner.vi.horizon_s` outside (0, 1e6), or not a number, is refused naming the key.
    #[test]
    fn config_bad_horizon_refused(
        value in prop_oneof![
            (1e6..1e308f64).prop_map(|g| format!("{g:?}")),
            (-1e308..=0.0f64).prop_map(|g| format!("{g:?}")),
            (1_000_000i64..i64::MAX).prop_map(|g| g.to_string()),
            (i64::MIN..=0i64).prop_map(|g| g.to_string()),
            Just("-0.0".to_string()),
            Just("nan".to_string()),
            Just("inf".to_string()),
            Just("-inf".to_string()),
            Just("true".to_string()),
            Just("[0.5]".to_string()),
            Just("{ x = 0.5 }".to_string()),
            "[a-zA-Z][a-zA-Z0-9_]{0,10}",
            "\"[0-9.]{1,5}\"",
        ],
    ) {
        assert_refused_naming(&[format!("learner.vi.horizon_s={value}")], "learner.vi.horizon_s")?;
    }

    /// `episodes.count` negative, zero, too large, fractional or not a number: refused naming it.
    #[test]
    fn config_bad_count_refused(
        value in prop_oneof![
            (i64::MIN..0i64).prop_map(|c| c.to_string()),
            Just("0".to_string()),
            (10_001i64..i64::MAX).prop_map(|c| c.to_string()),
            (-1e6..1e6f64).prop_map(|c| format!("{c:?}")),
            Just("18446744073709551616".to_string()),
            "[a-zA-Z][a-zA-Z0-9_]{0,10}",
            "\"[0-9]{1,5}\"",
        ],
    ) {
        assert_refused_naming(&[format!("episodes.count={value}")], "episodes.count")?;
    }

    /// `task.cost_width` outside [1e-4, 100], or not a number: refused naming it.
    #[test]
    fn config_bad_cost_width_refused(
        value in prop_oneof![
            (100.0..1e308f64).prop_filter("> 100", |c| *c > 100.0).prop_map(|c| format!("{c:?}")),
            (-1e308..1e-4f64).prop_map(|c| format!("{c:?}")),
            (i64::MIN..=0i64).prop_map(|c| c.to_string()),
            Just("nan".to_string()),
            "[a-zA-Z][a-zA-Z0-9_]{0,10}",
            "\"[0-9.]{1,5}\"",
        ],
    ) {
        assert_refused_naming(&[format!("task.cost_width={value}")], "task.cost_width")?;
    }

    /// An unknown key under `[learner]` (or `[learner.vi]`) is refused naming the dotted key,
    /// also when valid overrides come before it.
    #[test]
    fn config_unknown_key_refused(
        ident in identifier().prop_filter("not a known key", |k| ![
            "dynamics", "value", "support", "vi",
            "objective", "horizon_s", "tolerance", "max_sweeps", "clip_values", "reward_max",
            "search",
        ].contains(&k.as_str())),
        under_vi in any::<bool>(),
        horizon_first in any::<bool>(),
    ) {
        let key = if under_vi { format!("learner.vi.{ident}") } else { format!("learner.{ident}") };
        let mut overrides = Vec::new();
        if horizon_first { overrides.push("learner.vi.horizon_s=0.5".to_string()); }
        overrides.push(format!("{key}=1"));
        let e = load_mc(&overrides).expect_err("unknown key accepted");
        let is_unknown = matches!(e, ConfigError::UnknownKey { .. });
        prop_assert!(is_unknown, "{:?}", e);
        prop_assert_eq!(error_key(&e), Some(key.as_str()));
        let msg = e.to_string();
        prop_assert!(msg.contains(&format!("`{key}`")), "{msg}");
        prop_assert!(msg.contains(&format!("set by override `{key}=1`")), "{msg}");
    }

    // ---- model: byte level (cheap: the base models are fitted once) ---------------------------

    /// Any bytes as a model: an error naming the source, never a panic.
    #[test]
    fn model_arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
        prop_assert!(!check_model_outcome(LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE))?);
    }

    /// A valid model's JSON with 1..4 byte mutations: accepted with finite Q, or refused naming
    /// the source (and the field, for a validation error); never a panic.
    #[test]
    fn model_mutated_bytes(which in 0usize..3, mutations in prop::collection::vec(mutation(), 1..4)) {
        let bytes = apply_mutations(&base_models()[which], &mutations);
        check_model_outcome(LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE))?;
    }

    /// A truncated model is always refused, naming the source.
    #[test]
    fn model_truncated_refused(which in 0usize..3, cut in any::<Index>()) {
        let base = &base_models()[which];
        let bytes = &base[..cut.index(base.len())];
        let e = LearnedModel::from_json_bytes(bytes, MODEL_SOURCE)
            .err()
            .ok_or_else(|| TestCaseError::fail(format!("truncated at {} accepted", bytes.len())))?;
        let msg = e.to_string();
        prop_assert!(msg.contains(MODEL_SOURCE), "{msg}");
    }
}

// ---------------------------------------------------------------------------------------------
// Properties: models (fitting a model is the expensive part)
// ---------------------------------------------------------------------------------------------

proptest! {
    #![proptest_config(PtConfig { cases: scaled(32), failure_persistence: None, ..PtConfig::default() })]

    /// `robot_model` with a random seed round-trips through JSON: same `to_file()`, same bytes.
    #[test]
    fn model_round_trip(seed in any::<u64>()) {
        let model = pvi::synthetic::robot_model(30, 40, seed);
        let bytes = model.to_json_bytes();
        let back = LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE)
            .map_err(|e| TestCaseError::fail(format!("seed {seed}: {e}")))?;
        prop_assert_eq!(back.to_file(), model.to_file());
        prop_assert_eq!(back.to_json_bytes(), bytes);
        prop_assert_eq!(q_problem(&back), None);
    }
}

proptest! {
    #![proptest_config(PtConfig { cases: scaled(512), failure_persistence: None, ..PtConfig::default() })]

    /// One numeric leaf of a valid model's JSON set to ±1e308, -1, 0, ..., negated, or one array
    /// shortened, lengthened or emptied: the loader refuses naming a field (or the parse
    /// position), or accepts a model whose `Q` is finite. Never a panic.
    #[test]
    fn model_field_edits(which in 0usize..3, edits in prop::collection::vec(field_edit(), 1..3)) {
        let mut v: serde_json::Value = serde_json::from_slice(&base_models()[which]).unwrap();
        let what: Vec<String> = edits.iter().map(|e| apply_field_edit(&mut v, e)).collect();
        let bytes = serde_json::to_vec(&v).unwrap();
        let result = LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE);
        if let Err(ModelError::Parse { message, .. }) = &result {
            prop_assert!(message.contains("line"), "{message}");
        }
        check_model_outcome(result).map_err(|e| TestCaseError::fail(format!("{what:?}: {e}")))?;
    }
}

// ---------------------------------------------------------------------------------------------
// The validation gaps `model_field_edits` found, one minimal edit each: the loader must refuse
// the edited model naming the field, or accept it with finite `Q` and `V`.
// ---------------------------------------------------------------------------------------------

fn check_single_edit(path: &[PathSeg], value: f64) {
    let mut v: serde_json::Value = serde_json::from_slice(&base_models()[0]).unwrap();
    *node_mut(&mut v, path) = serde_json::json!(value);
    let bytes = serde_json::to_vec(&v).unwrap();
    let what = format!("{} = {value:e}", path_string(path));
    match LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE) {
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains(MODEL_SOURCE), "{what}: {msg}");
            assert!(matches!(e, ModelError::Invalid { .. }), "{what}: {msg}");
        }
        Ok(m) => assert_eq!(q_problem(&m), None, "{what} accepted"),
    }
}

fn json_path(segs: &[&str]) -> JsonPath {
    segs.iter()
        .map(|s| match s.parse::<usize>() {
            Ok(i) => PathSeg::Item(i),
            Err(_) => PathSeg::Key(s.to_string()),
        })
        .collect()
}

/// A value lengthscale above `sqrt(f64::MAX)` ≈ 1.34e154 is finite but its square is not.
#[test]
fn gap_value_lengthscale_square_overflows() {
    let p = json_path(&["policy", "value", "hyperparameters", "lengthscales", "0"]);
    check_single_edit(&p, 2e154);
}

/// The reward's lengthscale is `cost_width / |weight|`: a huge cost width overflows its square.
#[test]
fn gap_reward_cost_width_square_overflows() {
    check_single_edit(&json_path(&["policy", "reward", "cost_width"]), 2e154);
}

/// ... and so does a tiny non-zero reward weight (`0.25 / 1e-160` squared is infinite).
#[test]
fn gap_reward_tiny_weight_square_overflows() {
    check_single_edit(&json_path(&["policy", "reward", "weights", "0"]), 1e-160);
}

/// A finite value of 1e308 gives non-finite weights `β = (K + σn² I)⁻¹ V`.
#[test]
fn gap_value_weights_overflow() {
    check_single_edit(
        &json_path(&["policy", "value", "stages", "0", "values", "0"]),
        1e308,
    );
}

/// Exhaustive over one model: every edit of [`model_field_edits`] (and a few more magnitudes) on
/// every numeric leaf and array is either refused by the loader or gives a finite `Q` and `V`.
/// On failure it lists, grouped by field (indices as `[i]`), the accepted edits that do not.
#[test]
fn every_accepted_single_field_edit_predicts_finitely() {
    use std::collections::BTreeMap;
    let base: serde_json::Value = serde_json::from_slice(&base_models()[0]).unwrap();
    let (mut numbers, mut arrays) = (Vec::new(), Vec::new());
    collect_paths(&base, &mut Vec::new(), &mut numbers, &mut arrays);
    let generic = |p: &[PathSeg]| {
        let mut out = String::new();
        let mut in_index = false;
        for c in path_string(p).chars() {
            match c {
                '[' => {
                    in_index = true;
                    out.push_str("[i]");
                }
                ']' => in_index = false,
                _ if in_index => {}
                _ => out.push(c),
            }
        }
        out
    };
    // field -> (edit labels that break it, leaves hit, first example)
    let mut gaps: BTreeMap<String, (Vec<String>, usize, String)> = BTreeMap::new();
    let (mut accepted, mut refused, mut total) = (0, 0, 0);
    let (mut parse_refusals, mut parse_example) = (0, String::new());
    let mut try_edit = |v: serde_json::Value, field: String, label: String, what: String| {
        total += 1;
        let bytes = serde_json::to_vec(&v).unwrap();
        match LearnedModel::from_json_bytes(&bytes, MODEL_SOURCE) {
            Ok(m) => {
                accepted += 1;
                if let Some(p) = q_problem(&m) {
                    let entry = gaps
                        .entry(field)
                        .or_insert_with(|| (Vec::new(), 0, format!("{what}: {p}")));
                    if !entry.0.contains(&label) {
                        entry.0.push(label);
                    }
                    entry.1 += 1;
                }
            }
            Err(e) => {
                refused += 1;
                if let ModelError::Parse { .. } = e {
                    parse_refusals += 1;
                    if parse_example.is_empty() {
                        parse_example = format!("{what}: {e}");
                    }
                }
            }
        }
    };
    for p in &numbers {
        let x = node_mut(&mut base.clone(), p).as_f64().unwrap_or(0.0);
        let neg = if x == 0.0 { -1.0 } else { -x };
        for (label, y) in [
            ("1e308", 1e308),
            ("-1e308", -1e308),
            ("1e300", 1e300),
            ("1e200", 1e200),
            ("2e154", 2e154),
            ("1e154", 1e154),
            ("1e100", 1e100),
            ("-1", -1.0),
            ("0", 0.0),
            ("1e-160", 1e-160),
            ("1e-200", 1e-200),
            ("1e-308", 1e-308),
            ("negated", neg),
        ] {
            let mut v = base.clone();
            *node_mut(&mut v, p) = serde_json::json!(y);
            try_edit(
                v,
                generic(p),
                label.into(),
                format!("{} = {y:e}", path_string(p)),
            );
        }
    }
    for p in &arrays {
        for op in ["shorten", "lengthen", "clear"] {
            let mut v = base.clone();
            let arr = node_mut(&mut v, p).as_array_mut().unwrap();
            match op {
                "shorten" => {
                    arr.pop();
                }
                "lengthen" => {
                    let last = arr.last().cloned().unwrap_or(serde_json::json!(1.0));
                    arr.push(last);
                }
                _ => arr.clear(),
            }
            let what = format!("{} now has {} elements", path_string(p), arr.len());
            try_edit(v, generic(p), op.into(), what);
        }
    }
    println!(
        "{total} edits: {accepted} accepted, {refused} refused ({parse_refusals} by the JSON \
         parser, which names a position, not the field; e.g. {parse_example})"
    );
    let report: Vec<String> = gaps
        .iter()
        .map(|(field, (labels, hits, example))| {
            format!("{field}: {hits} edits, values {labels:?}; e.g. {example}")
        })
        .collect();
    assert!(
        report.is_empty(),
        "accepted model edits with a non-finite Q or V:\n{}",
        report.join("\n")
    );
    // The scan did exercise both sides of the loader.
    assert!(
        accepted > 0 && refused > 0,
        "{accepted} accepted, {refused} refused"
    );
}
