//! The topics of `recording.mcap`: their names, the JSON messages on each (written by the
//! recorder, read back by the replay and the tests) and the JSON Schema of each, so that
//! Foxglove and the `mcap` tools open the file as it is (message encoding `json`, schema
//! encoding `jsonschema`).
//!
//! Episodes count from 1, as in every file of a run folder; decisions and ticks within an
//! episode from 0. Message times (`log_time`) are the plant's wall clock at the end of the tick
//! (nanoseconds since the Unix epoch); transitions and models carry the time the recorder
//! received them.

use crate::ipc::{ModelHeader, TelemetryTick, TickSource, TransitionMsg};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;
use serde_json::{json, Value};

/// Every control tick: the plant's state after the tick.
pub const STATE: &str = "/pvi/state";
/// Every control tick: the action applied and where it came from.
pub const ACTION: &str = "/pvi/action";
/// Every decision: the state it was decided on, the action and the query's times.
pub const QUERY: &str = "/pvi/query";
/// Every decision interval: the transition the learner got.
pub const TRANSITION: &str = "/pvi/transition";
/// Every model the learner published, its body included.
pub const MODEL: &str = "/pvi/model";

/// Where a tick is in the run (shared by the per-tick messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct At {
    /// Episode, from 1.
    pub episode: u32,
    /// Decision within the episode, from 0.
    pub decision: u32,
    /// Control tick within the episode, from 0.
    pub tick: u32,
}

impl At {
    fn of(t: &TelemetryTick) -> Self {
        Self {
            episode: t.episode.saturating_add(1),
            decision: t.step,
            tick: t.tick,
        }
    }
}

/// A `/pvi/state` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StateMessage {
    /// Where in the run.
    #[serde(flatten)]
    pub at: At,
    /// Plant time at the end of the tick, ns since the Unix epoch.
    pub time_ns: u64,
    /// The plant's state after the tick (simulator: the true state; a bridge: its measurement).
    pub observation: Vec<f64>,
}

/// A `/pvi/action` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionMessage {
    /// Where in the run.
    #[serde(flatten)]
    pub at: At,
    /// The action applied during the tick.
    pub action: Vec<f64>,
    /// `policy`, `exploration`, `safe` (the controller's fallback) or `missed` (no answer by
    /// the deadline: the plant's safe action).
    pub source: String,
    /// Model version of the action (0: none).
    pub model_version: u64,
}

/// A `/pvi/query` message (one per decision).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QueryMessage {
    /// Where in the run (the decision's first tick).
    #[serde(flatten)]
    pub at: At,
    /// The learning state the action was decided on.
    pub state: Vec<f64>,
    /// The action applied.
    pub action: Vec<f64>,
    /// As in [`ActionMessage::source`].
    pub source: String,
    /// Model version the server answered with (0: none).
    pub model_version: u64,
    /// Query sent → action received, ns (absent when no answer came by the deadline).
    pub roundtrip_ns: Option<u64>,
    /// The server's compute time as its reply reported it, ns (absent likewise).
    pub compute_ns: Option<u64>,
}

/// A `/pvi/transition` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TransitionMessage {
    /// Episode, from 1.
    pub episode: u32,
    /// Decision within the episode, from 0.
    pub decision: u32,
    /// State at the start of the interval.
    pub state: Vec<f64>,
    /// Action held over the interval.
    pub action: Vec<f64>,
    /// State at its end.
    pub next_state: Vec<f64>,
    /// Reward of `next_state`.
    pub reward: f64,
    /// Length of the interval, s.
    pub dt: f64,
    /// Model version of the action (0: none).
    pub model_version: u64,
    /// No action arrived in time: the safe action was applied.
    pub fallback: bool,
}

/// A `/pvi/model` message, written with the model's body verbatim (see [`ModelMessage::body`]).
#[derive(Debug, Serialize, Deserialize)]
pub struct ModelMessage {
    /// Model version.
    pub version: u64,
    /// Episode after which it was trained (as the learner's header says).
    pub episode: u32,
    /// Length of the body in bytes.
    pub body_len: u64,
    /// FNV-1a 64 checksum of the body.
    pub checksum: u64,
    /// The model as the learner published it (the `model.json` format), byte for byte.
    pub model: Box<RawValue>,
}

impl ModelMessage {
    /// The message for a received model; `None` when the body is not JSON.
    pub fn new(header: &ModelHeader, body: &[u8]) -> Option<Self> {
        let text = std::str::from_utf8(body).ok()?;
        let model = RawValue::from_string(text.to_string()).ok()?;
        Some(Self {
            version: header.version,
            episode: header.episode,
            body_len: header.body_len,
            checksum: header.checksum,
            model,
        })
    }

    /// The model's body, byte for byte as published.
    pub fn body(&self) -> &[u8] {
        self.model.get().as_bytes()
    }
}

/// The name recordings use for a tick source.
pub fn source_name(source: Option<TickSource>) -> &'static str {
    source.map_or("unknown", TickSource::name)
}

impl StateMessage {
    /// The message of a tick.
    pub fn of(t: &TelemetryTick) -> Self {
        Self {
            at: At::of(t),
            time_ns: t.time_ns,
            observation: t.observation().to_vec(),
        }
    }
}

impl ActionMessage {
    /// The message of a tick.
    pub fn of(t: &TelemetryTick) -> Self {
        Self {
            at: At::of(t),
            action: t.action().to_vec(),
            source: source_name(t.source()).to_string(),
            model_version: t.model_version,
        }
    }
}

impl QueryMessage {
    /// The message of a decision tick.
    pub fn of(t: &TelemetryTick) -> Self {
        let answered = t.source() != Some(TickSource::Missed);
        Self {
            at: At::of(t),
            state: t.state().to_vec(),
            action: t.action().to_vec(),
            source: source_name(t.source()).to_string(),
            model_version: t.model_version,
            roundtrip_ns: answered.then_some(t.roundtrip_ns),
            compute_ns: answered.then_some(t.compute_ns),
        }
    }
}

impl TransitionMessage {
    /// The message of a transition.
    pub fn of(t: &TransitionMsg) -> Self {
        Self {
            episode: t.episode.saturating_add(1),
            decision: t.step,
            state: t.state().to_vec(),
            action: t.action().to_vec(),
            next_state: t.next_state().to_vec(),
            reward: t.reward,
            dt: t.dt,
            model_version: t.model_version,
            fallback: t.is_fallback(),
        }
    }
}

fn int(description: &str) -> Value {
    json!({"type": "integer", "minimum": 0, "description": description})
}

fn vector(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "description": description})
}

fn source_schema() -> Value {
    json!({
        "type": "string",
        "enum": ["policy", "exploration", "safe", "missed"],
        "description": "where the action came from: the learned policy, exploration, the controller's safe fallback, or the plant's safe action after a missed deadline"
    })
}

/// An object schema named `title` with `properties`, all of them required.
fn object(title: &str, description: &str, properties: Value) -> Value {
    let required: Vec<String> = properties
        .as_object()
        .map(|p| p.keys().cloned().collect())
        .unwrap_or_default();
    json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
    })
}

/// The topics in the order the recorder registers them: (topic, schema name, JSON Schema).
pub fn schemas() -> [(&'static str, &'static str, Value); 5] {
    let at = |mut p: Value| {
        if let Some(m) = p.as_object_mut() {
            m.insert("episode".into(), int("episode, from 1"));
            m.insert(
                "decision".into(),
                int("decision within the episode, from 0"),
            );
            m.insert(
                "tick".into(),
                int("control tick within the episode, from 0"),
            );
        }
        p
    };
    let mut query = at(json!({
        "state": vector("the learning state the action was decided on"),
        "action": vector("the action applied"),
        "source": source_schema(),
        "model_version": int("model version of the answer (0: none)"),
        "roundtrip_ns": {"type": ["integer", "null"], "description": "query sent to action received, ns (null: no answer by the deadline)"},
        "compute_ns": {"type": ["integer", "null"], "description": "the policy server's compute time, ns (null: no answer)"},
    }));
    let query = object("pvi.Query", "one decision of the plant", query.take());
    [
        (
            STATE,
            "pvi.State",
            object(
                "pvi.State",
                "the plant's state after one control tick",
                at(json!({
                    "time_ns": int("plant wall clock at the end of the tick, ns since the Unix epoch"),
                    "observation": vector("the plant's state (simulator: true state; bridge: measurement)"),
                })),
            ),
        ),
        (
            ACTION,
            "pvi.Action",
            object(
                "pvi.Action",
                "the action applied during one control tick",
                at(json!({
                    "action": vector("the action applied"),
                    "source": source_schema(),
                    "model_version": int("model version of the action (0: none)"),
                })),
            ),
        ),
        (QUERY, "pvi.Query", query),
        (
            TRANSITION,
            "pvi.Transition",
            object(
                "pvi.Transition",
                "one decision interval as the learner receives it",
                json!({
                    "episode": int("episode, from 1"),
                    "decision": int("decision within the episode, from 0"),
                    "state": vector("state at the start of the interval"),
                    "action": vector("action held over the interval"),
                    "next_state": vector("state at the end of the interval"),
                    "reward": {"type": "number"},
                    "dt": {"type": "number", "description": "length of the interval, s"},
                    "model_version": int("model version of the action (0: none)"),
                    "fallback": {"type": "boolean", "description": "no action by the deadline: the safe action was applied"},
                }),
            ),
        ),
        (
            MODEL,
            "pvi.Model",
            object(
                "pvi.Model",
                "a model the learner published, with its body (the model.json format)",
                json!({
                    "version": int("model version"),
                    "episode": int("episode after which it was trained"),
                    "body_len": int("length of the body, bytes"),
                    "checksum": int("FNV-1a 64 of the body"),
                    "model": {"type": "object", "description": "the learned model (model.json)"},
                }),
            ),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_requires_exactly_the_fields_its_message_writes() {
        let tick = {
            let mut t =
                TelemetryTick::new(&[1.0, 2.0], &[1.5], &[0.5], TickSource::Missed).unwrap();
            t.flags = crate::ipc::messages::TICK_DECISION;
            t
        };
        let transition = TransitionMsg::new(0, 1, &[0.0], &[1.0], &[0.5], 0.25, 0.5).unwrap();
        let body = br#"{"version": 3, "x": [1.0]}"#;
        let model = ModelMessage::new(&ModelHeader::for_body(3, 1, body), body).expect("JSON body");
        assert_eq!(model.body(), body);
        let messages = [
            serde_json::to_value(StateMessage::of(&tick)).unwrap(),
            serde_json::to_value(ActionMessage::of(&tick)).unwrap(),
            serde_json::to_value(QueryMessage::of(&tick)).unwrap(),
            serde_json::to_value(TransitionMessage::of(&transition)).unwrap(),
            serde_json::to_value(&model).unwrap(),
        ];
        for ((topic, _, schema), message) in schemas().iter().zip(&messages) {
            let mut required: Vec<&str> = schema["required"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_str().unwrap())
                .collect();
            let mut written: Vec<&str> = message
                .as_object()
                .unwrap()
                .keys()
                .map(|k| k.as_str())
                .collect();
            required.sort_unstable();
            written.sort_unstable();
            assert_eq!(required, written, "{topic}");
        }
        // A missed deadline has no round trip; episodes count from 1.
        assert_eq!(messages[2]["roundtrip_ns"], Value::Null);
        assert_eq!(messages[2]["episode"], 1);
        assert_eq!(messages[2]["source"], "missed");
    }
}
