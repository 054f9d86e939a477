//! Plain-data payloads exchanged between the plant, the learner and the policy server.
//!
//! Every payload is `#[repr(C)]`, `Copy` and free of pointers so that it can live in shared memory
//! ([`ZeroCopySend`]). Small vectors are stored inline in fixed-capacity arrays together with
//! their length; the constructors refuse vectors that are too long, empty or not finite, and the
//! accessors return slices of the valid part only (clamped to the capacity, so a corrupted length
//! read from shared memory can never cause an out-of-bounds access).
//!
//! The type names given to iceoryx2 (`#[type_name(...)]`) carry a layout version: a process built
//! with a different layout fails to open the service instead of misreading the bytes.

use iceoryx2::prelude::ZeroCopySend;

/// Capacity of every state vector carried in a payload.
pub const MAX_STATE_DIM: usize = 8;
/// Capacity of every action vector carried in a payload.
pub const MAX_ACTION_DIM: usize = 4;

/// Why a payload was refused.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PayloadError {
    /// A vector is longer than the capacity of its field.
    #[error("{field}: length {len} exceeds the capacity {cap}")]
    TooLong {
        /// Field name.
        field: &'static str,
        /// Length that was given.
        len: usize,
        /// Capacity of the field.
        cap: usize,
    },
    /// A vector is empty.
    #[error("{field} is empty")]
    Empty {
        /// Field name.
        field: &'static str,
    },
    /// A value is NaN or infinite.
    #[error("{field}[{index}] is not finite ({value})")]
    NotFinite {
        /// Field name.
        field: &'static str,
        /// Index of the first bad element (0 for scalars).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// Two vectors that must have the same length do not.
    #[error("{field}: length {len} differs from the expected {expected}")]
    LengthMismatch {
        /// Field name.
        field: &'static str,
        /// Length that was given.
        len: usize,
        /// Length that was required.
        expected: usize,
    },
    /// An enumerated field holds a value outside its range.
    #[error("{field}: unknown code {code}")]
    UnknownCode {
        /// Field name.
        field: &'static str,
        /// The raw value.
        code: u32,
    },
    /// The model body does not match its header (length or checksum).
    #[error("model body: {what} mismatch (header {expected}, body {actual})")]
    BodyMismatch {
        /// `"length"` or `"checksum"`.
        what: &'static str,
        /// Value announced in the header.
        expected: u64,
        /// Value found in the body.
        actual: u64,
    },
}

/// Checks `values` and copies it into a fixed-capacity array; returns the array and its length.
fn pack<const N: usize>(
    field: &'static str,
    values: &[f64],
) -> Result<([f64; N], u32), PayloadError> {
    check_vec(field, values, N)?;
    let mut out = [0.0; N];
    out[..values.len()].copy_from_slice(values);
    // N is a small const, so the length always fits in u32.
    Ok((out, values.len() as u32))
}

/// Checks length ≤ `cap`, non-empty and all finite.
fn check_vec(field: &'static str, values: &[f64], cap: usize) -> Result<(), PayloadError> {
    if values.len() > cap {
        return Err(PayloadError::TooLong {
            field,
            len: values.len(),
            cap,
        });
    }
    if values.is_empty() {
        return Err(PayloadError::Empty { field });
    }
    check_finite(field, values)
}

fn check_finite(field: &'static str, values: &[f64]) -> Result<(), PayloadError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(PayloadError::NotFinite {
            field,
            index,
            value: values[index],
        }),
        None => Ok(()),
    }
}

fn check_scalar(field: &'static str, value: f64) -> Result<(), PayloadError> {
    check_finite(field, &[value])
}

/// Valid prefix of an inline array; a corrupted length is clamped to the capacity.
fn view<const N: usize>(data: &[f64; N], len: u32) -> &[f64] {
    &data[..(len as usize).min(N)]
}

/// Checks a stored (array, length) pair as received from shared memory.
fn check_stored<const N: usize>(
    field: &'static str,
    data: &[f64; N],
    len: u32,
) -> Result<(), PayloadError> {
    let len = len as usize;
    if len > N {
        return Err(PayloadError::TooLong { field, len, cap: N });
    }
    check_vec(field, &data[..len], N)
}

/// A request for an action at a state (plant → policy server).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::ActionQuery/v1")]
pub struct ActionQuery {
    /// Sequence number chosen by the plant; the reply carries it back.
    pub seq: u64,
    /// Time the plant allows for the answer, in nanoseconds after sending (0: unspecified).
    pub budget_ns: u64,
    state: [f64; MAX_STATE_DIM],
    state_dim: u32,
    /// Episode the query belongs to.
    pub episode: u32,
    /// Decision index within the episode.
    pub step: u32,
    _reserved: u32,
}

impl ActionQuery {
    /// Placeholder held by a fresh query board: sequence number 0 means "no query".
    pub(crate) const EMPTY: Self = Self {
        seq: 0,
        budget_ns: 0,
        state: [0.0; MAX_STATE_DIM],
        state_dim: 0,
        episode: 0,
        step: 0,
        _reserved: 0,
    };

    /// A validated query for `state` (length 1..=[`MAX_STATE_DIM`], all finite).
    pub fn new(seq: u64, state: &[f64]) -> Result<Self, PayloadError> {
        let (state, state_dim) = pack::<MAX_STATE_DIM>("state", state)?;
        Ok(Self {
            seq,
            budget_ns: 0,
            state,
            state_dim,
            episode: 0,
            step: 0,
            _reserved: 0,
        })
    }

    /// The same query with episode and step set.
    pub fn with_position(mut self, episode: u32, step: u32) -> Self {
        self.episode = episode;
        self.step = step;
        self
    }

    /// The same query with a time budget for the answer.
    pub fn with_budget_ns(mut self, budget_ns: u64) -> Self {
        self.budget_ns = budget_ns;
        self
    }

    /// The state the action is asked for.
    pub fn state(&self) -> &[f64] {
        view(&self.state, self.state_dim)
    }

    /// Re-checks a query received from another process.
    pub fn validate(&self) -> Result<(), PayloadError> {
        check_stored("state", &self.state, self.state_dim)
    }
}

/// How the policy server produced the action of a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ReplyStatus {
    /// The optimised action of the current model.
    Ok = 0,
    /// An exploratory action (perturbed or sampled on purpose).
    Exploring = 1,
    /// The safe fallback action (no model yet, or the search failed).
    FallbackSafe = 2,
}

impl ReplyStatus {
    /// The status encoded by `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Ok),
            1 => Some(Self::Exploring),
            2 => Some(Self::FallbackSafe),
            _ => None,
        }
    }

    /// The wire code of the status.
    pub fn code(self) -> u32 {
        self as u32
    }
}

/// The policy server's answer to an [`ActionQuery`] (policy server → plant).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::ActionReply/v1")]
pub struct ActionReply {
    /// Sequence number of the query this answers.
    pub seq: u64,
    action: [f64; MAX_ACTION_DIM],
    /// Version of the model that computed the action (0: no model).
    pub model_version: u64,
    /// Time the server spent computing the action, in nanoseconds.
    pub compute_ns: u64,
    action_dim: u32,
    status: u32,
}

impl ActionReply {
    /// Placeholder held by a fresh reply board: sequence number 0 means "no reply".
    pub(crate) const EMPTY: Self = Self {
        seq: 0,
        action: [0.0; MAX_ACTION_DIM],
        model_version: 0,
        compute_ns: 0,
        action_dim: 0,
        status: 0,
    };

    /// A validated reply carrying `action` (length 1..=[`MAX_ACTION_DIM`], all finite).
    pub fn new(
        seq: u64,
        action: &[f64],
        status: ReplyStatus,
        model_version: u64,
    ) -> Result<Self, PayloadError> {
        let (action, action_dim) = pack::<MAX_ACTION_DIM>("action", action)?;
        Ok(Self {
            seq,
            action,
            model_version,
            compute_ns: 0,
            action_dim,
            status: status.code(),
        })
    }

    /// The action to apply.
    pub fn action(&self) -> &[f64] {
        view(&self.action, self.action_dim)
    }

    /// How the action was produced; `None` if the wire code is unknown.
    pub fn status(&self) -> Option<ReplyStatus> {
        ReplyStatus::from_code(self.status)
    }

    /// Re-checks a reply received from another process.
    pub fn validate(&self) -> Result<(), PayloadError> {
        check_stored("action", &self.action, self.action_dim)?;
        if self.status().is_none() {
            return Err(PayloadError::UnknownCode {
                field: "status",
                code: self.status,
            });
        }
        Ok(())
    }
}

/// Bit of [`TransitionMsg::flags`]: the episode ended with this transition (terminal state).
pub const TRANSITION_TERMINAL: u32 = 1;
/// Bit of [`TransitionMsg::flags`]: no action arrived in time and the safe action was applied.
pub const TRANSITION_FALLBACK: u32 = 2;

/// One observed transition `(s, a, s')` over a decision interval (plant → learner).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::TransitionMsg/v1")]
pub struct TransitionMsg {
    state: [f64; MAX_STATE_DIM],
    action: [f64; MAX_ACTION_DIM],
    next_state: [f64; MAX_STATE_DIM],
    /// Reward observed for the transition (as computed by the plant).
    pub reward: f64,
    /// Length of the decision interval, in seconds.
    pub dt: f64,
    /// Version of the model whose action was applied (0: none).
    pub model_version: u64,
    /// Episode number.
    pub episode: u32,
    /// Decision index within the episode.
    pub step: u32,
    state_dim: u32,
    action_dim: u32,
    /// Bit set of `TRANSITION_*` flags.
    pub flags: u32,
    _reserved: u32,
}

impl TransitionMsg {
    /// A validated transition; `state` and `next_state` must have the same length.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        episode: u32,
        step: u32,
        state: &[f64],
        action: &[f64],
        next_state: &[f64],
        reward: f64,
        dt: f64,
    ) -> Result<Self, PayloadError> {
        let (s, state_dim) = pack::<MAX_STATE_DIM>("state", state)?;
        let (a, action_dim) = pack::<MAX_ACTION_DIM>("action", action)?;
        let (ns, _) = pack::<MAX_STATE_DIM>("next_state", next_state)?;
        if next_state.len() != state.len() {
            return Err(PayloadError::LengthMismatch {
                field: "next_state",
                len: next_state.len(),
                expected: state.len(),
            });
        }
        check_scalar("reward", reward)?;
        check_scalar("dt", dt)?;
        Ok(Self {
            state: s,
            action: a,
            next_state: ns,
            reward,
            dt,
            model_version: 0,
            episode,
            step,
            state_dim,
            action_dim,
            flags: 0,
            _reserved: 0,
        })
    }

    /// The same transition with `flags` (`TRANSITION_*` bits) set.
    pub fn with_flags(mut self, flags: u32) -> Self {
        self.flags = flags;
        self
    }

    /// The same transition with the version of the model that chose the action.
    pub fn with_model_version(mut self, model_version: u64) -> Self {
        self.model_version = model_version;
        self
    }

    /// State at the start of the interval.
    pub fn state(&self) -> &[f64] {
        view(&self.state, self.state_dim)
    }

    /// Action applied during the interval.
    pub fn action(&self) -> &[f64] {
        view(&self.action, self.action_dim)
    }

    /// State at the end of the interval.
    pub fn next_state(&self) -> &[f64] {
        view(&self.next_state, self.state_dim)
    }

    /// Whether the transition ended the episode.
    pub fn is_terminal(&self) -> bool {
        self.flags & TRANSITION_TERMINAL != 0
    }

    /// Whether the safe fallback action was applied.
    pub fn is_fallback(&self) -> bool {
        self.flags & TRANSITION_FALLBACK != 0
    }

    /// Re-checks a transition received from another process.
    pub fn validate(&self) -> Result<(), PayloadError> {
        check_stored("state", &self.state, self.state_dim)?;
        check_stored("action", &self.action, self.action_dim)?;
        check_stored("next_state", &self.next_state, self.state_dim)?;
        check_scalar("reward", self.reward)?;
        check_scalar("dt", self.dt)
    }
}

/// What an [`EpisodeEvent`] marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum EpisodeKind {
    /// The episode begins (no transition of it was sent yet).
    Start = 0,
    /// The episode is over (all of its transitions were sent before this event).
    End = 1,
}

impl EpisodeKind {
    /// The kind encoded by `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Start),
            1 => Some(Self::End),
            _ => None,
        }
    }
}

/// A policy server's announcement of the incarnation whose query and reply boards it serves
/// (policy server → plant; see [`crate::ipc::services`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::ServerAnnouncement/v1")]
pub struct ServerAnnouncement {
    /// The incarnation: names the boards (never 0).
    pub incarnation: u64,
    /// Process id of the server (diagnostics).
    pub pid: u32,
    _reserved: u32,
}

impl ServerAnnouncement {
    /// The announcement of `incarnation` by this process.
    pub fn new(incarnation: u64) -> Self {
        Self {
            incarnation,
            pid: std::process::id(),
            _reserved: 0,
        }
    }
}

/// Start or end of an episode (plant → learner).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::EpisodeEvent/v1")]
pub struct EpisodeEvent {
    /// Sum of the rewards of the episode so far (0 at start).
    pub total_reward: f64,
    /// Episode number.
    pub episode: u32,
    kind: u32,
    /// Transitions sent in this episode (0 at start).
    pub transitions: u32,
    /// Decisions whose action did not arrive in time.
    pub missed_deadlines: u32,
}

impl EpisodeEvent {
    /// The start of `episode`.
    pub fn start(episode: u32) -> Self {
        Self {
            total_reward: 0.0,
            episode,
            kind: EpisodeKind::Start as u32,
            transitions: 0,
            missed_deadlines: 0,
        }
    }

    /// The end of `episode`, after `transitions` transitions; `total_reward` must be finite.
    pub fn end(
        episode: u32,
        transitions: u32,
        missed_deadlines: u32,
        total_reward: f64,
    ) -> Result<Self, PayloadError> {
        check_scalar("total_reward", total_reward)?;
        Ok(Self {
            total_reward,
            episode,
            kind: EpisodeKind::End as u32,
            transitions,
            missed_deadlines,
        })
    }

    /// Start or end; `None` if the wire code is unknown.
    pub fn kind(&self) -> Option<EpisodeKind> {
        EpisodeKind::from_code(self.kind)
    }

    /// Re-checks an event received from another process.
    pub fn validate(&self) -> Result<(), PayloadError> {
        if self.kind().is_none() {
            return Err(PayloadError::UnknownCode {
                field: "kind",
                code: self.kind,
            });
        }
        check_scalar("total_reward", self.total_reward)
    }
}

/// Where the action of a [`TelemetryTick`] came from (the wire code of its `source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum TickSource {
    /// The learned policy.
    Policy = 0,
    /// Exploration (no model yet).
    Exploration = 1,
    /// The controller's safe action (its search failed, or the state was invalid).
    Safe = 2,
    /// No action arrived by the deadline: the plant applied the safe action.
    Missed = 3,
}

impl TickSource {
    /// The source encoded by `code`, if any.
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(Self::Policy),
            1 => Some(Self::Exploration),
            2 => Some(Self::Safe),
            3 => Some(Self::Missed),
            _ => None,
        }
    }

    /// The name used in recordings: `policy`, `exploration`, `safe` or `missed`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Policy => "policy",
            Self::Exploration => "exploration",
            Self::Safe => "safe",
            Self::Missed => "missed",
        }
    }
}

/// Wall-clock time now, nanoseconds since the Unix epoch (0 if the clock is before it): the
/// time stamp of [`TelemetryTick::time_ns`] and of the recorder's log times.
pub fn unix_time_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// Bit of [`TelemetryTick::flags`]: a decision was made at this tick (a query was sent).
pub const TICK_DECISION: u32 = 1;

/// One control tick of the plant (plant → recorder, monitors): when, where in the run, the
/// plant's state after the tick, the action applied and where it came from, and for a decision
/// tick the state it was decided on and the query's round trip and compute times.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::TelemetryTick/v1")]
pub struct TelemetryTick {
    /// Wall-clock time at the end of the tick, nanoseconds since the Unix epoch.
    pub time_ns: u64,
    /// Version of the model of the action (0: none).
    pub model_version: u64,
    /// Decision ticks that were answered: query sent → action received, ns (0 otherwise).
    pub roundtrip_ns: u64,
    /// Decision ticks that were answered: the server's compute time, ns (0 otherwise).
    pub compute_ns: u64,
    observation: [f64; MAX_STATE_DIM],
    state: [f64; MAX_STATE_DIM],
    action: [f64; MAX_ACTION_DIM],
    /// Episode, from 0.
    pub episode: u32,
    /// Decision index within the episode, from 0.
    pub step: u32,
    /// Control tick within the episode, from 0.
    pub tick: u32,
    observation_dim: u32,
    state_dim: u32,
    action_dim: u32,
    source: u32,
    /// Bit set of `TICK_*` flags.
    pub flags: u32,
}

impl TelemetryTick {
    /// A validated tick: `observation` is the plant's state after the tick (the simulator's
    /// true state, a bridge's measurement), `state` the learning state the held action was
    /// decided on, `action` the action applied.
    pub fn new(
        observation: &[f64],
        state: &[f64],
        action: &[f64],
        source: TickSource,
    ) -> Result<Self, PayloadError> {
        let mut tick = Self {
            time_ns: 0,
            model_version: 0,
            roundtrip_ns: 0,
            compute_ns: 0,
            observation: [0.0; MAX_STATE_DIM],
            state: [0.0; MAX_STATE_DIM],
            action: [0.0; MAX_ACTION_DIM],
            episode: 0,
            step: 0,
            tick: 0,
            observation_dim: 0,
            state_dim: 0,
            action_dim: 0,
            source: source as u32,
            flags: 0,
        };
        (tick.observation, tick.observation_dim) = pack("observation", observation)?;
        (tick.state, tick.state_dim) = pack("state", state)?;
        (tick.action, tick.action_dim) = pack("action", action)?;
        Ok(tick)
    }

    /// The plant's state after the tick.
    pub fn observation(&self) -> &[f64] {
        view(&self.observation, self.observation_dim)
    }

    /// The learning state the held action was decided on.
    pub fn state(&self) -> &[f64] {
        view(&self.state, self.state_dim)
    }

    /// The action applied during the tick.
    pub fn action(&self) -> &[f64] {
        view(&self.action, self.action_dim)
    }

    /// Where the action came from; `None` if the wire code is unknown.
    pub fn source(&self) -> Option<TickSource> {
        TickSource::from_code(self.source)
    }

    /// Whether a decision was made (a query sent) at this tick.
    pub fn is_decision(&self) -> bool {
        self.flags & TICK_DECISION != 0
    }

    /// Re-checks a tick received from another process.
    pub fn validate(&self) -> Result<(), PayloadError> {
        check_stored("observation", &self.observation, self.observation_dim)?;
        check_stored("state", &self.state, self.state_dim)?;
        check_stored("action", &self.action, self.action_dim)?;
        if self.source().is_none() {
            return Err(PayloadError::UnknownCode {
                field: "source",
                code: self.source,
            });
        }
        Ok(())
    }
}

/// 64-bit FNV-1a hash, the checksum of a model body.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Metadata travelling in front of a serialised model (learner → policy server).
///
/// The body itself is a byte slice (`[u8]`) in the same sample; `body_len` and `checksum` let the
/// receiver verify it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::ipc::ModelHeader/v1")]
pub struct ModelHeader {
    /// Model version, increasing with every publication.
    pub version: u64,
    /// Length of the body in bytes.
    pub body_len: u64,
    /// FNV-1a 64 checksum of the body ([`fnv1a64`]).
    pub checksum: u64,
    /// Episode after which the model was trained.
    pub episode: u32,
    /// Identifier of the body's serialisation format (defined by the model module).
    pub format: u32,
    /// State dimension of the model.
    pub state_dim: u32,
    /// Action dimension of the model.
    pub action_dim: u32,
}

impl ModelHeader {
    /// A header describing `body` (length and checksum filled in).
    pub fn for_body(version: u64, format: u32, body: &[u8]) -> Self {
        Self {
            version,
            body_len: body.len() as u64,
            checksum: fnv1a64(body),
            episode: 0,
            format,
            state_dim: 0,
            action_dim: 0,
        }
    }

    /// The same header with the model's dimensions set.
    pub fn with_dims(mut self, state_dim: u32, action_dim: u32) -> Self {
        self.state_dim = state_dim;
        self.action_dim = action_dim;
        self
    }

    /// The same header with the training episode set.
    pub fn with_episode(mut self, episode: u32) -> Self {
        self.episode = episode;
        self
    }

    /// Checks that `body` has the announced length and checksum.
    pub fn verify_body(&self, body: &[u8]) -> Result<(), PayloadError> {
        let len = body.len() as u64;
        if len != self.body_len {
            return Err(PayloadError::BodyMismatch {
                what: "length",
                expected: self.body_len,
                actual: len,
            });
        }
        let sum = fnv1a64(body);
        if sum != self.checksum {
            return Err(PayloadError::BodyMismatch {
                what: "checksum",
                expected: self.checksum,
                actual: sum,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn query_accepts_valid_state() {
        let q = ActionQuery::new(7, &[1.0, -2.0, 3.5]).expect("valid");
        assert_eq!(q.seq, 7);
        assert_eq!(q.state(), &[1.0, -2.0, 3.5]);
        assert!(q.validate().is_ok());
    }

    #[test]
    fn query_refuses_nan_and_inf() {
        let e = ActionQuery::new(0, &[0.0, f64::NAN]).unwrap_err();
        assert!(matches!(
            e,
            PayloadError::NotFinite {
                field: "state",
                index: 1,
                ..
            }
        ));
        assert!(ActionQuery::new(0, &[f64::INFINITY]).is_err());
    }

    #[test]
    fn too_long_dims_refused() {
        let long = [0.0; MAX_STATE_DIM + 1];
        assert_eq!(
            ActionQuery::new(0, &long).unwrap_err(),
            PayloadError::TooLong {
                field: "state",
                len: MAX_STATE_DIM + 1,
                cap: MAX_STATE_DIM
            }
        );
        let long_a = [0.0; MAX_ACTION_DIM + 1];
        assert!(matches!(
            ActionReply::new(0, &long_a, ReplyStatus::Ok, 1),
            Err(PayloadError::TooLong {
                field: "action",
                ..
            })
        ));
        assert!(matches!(
            TransitionMsg::new(0, 0, &[0.0], &long_a, &[0.0], 0.0, 0.1),
            Err(PayloadError::TooLong {
                field: "action",
                ..
            })
        ));
        // Exactly at capacity is fine.
        assert!(ActionQuery::new(0, &[0.0; MAX_STATE_DIM]).is_ok());
        assert!(ActionReply::new(0, &[0.0; MAX_ACTION_DIM], ReplyStatus::Ok, 1).is_ok());
    }

    #[test]
    fn empty_refused() {
        assert_eq!(
            ActionQuery::new(0, &[]).unwrap_err(),
            PayloadError::Empty { field: "state" }
        );
        assert!(ActionReply::new(0, &[], ReplyStatus::FallbackSafe, 0).is_err());
    }

    #[test]
    fn reply_status_round_trip() {
        for s in [
            ReplyStatus::Ok,
            ReplyStatus::Exploring,
            ReplyStatus::FallbackSafe,
        ] {
            let r = ActionReply::new(3, &[0.5], s, 9).expect("valid");
            assert_eq!(r.status(), Some(s));
            assert_eq!(r.action(), &[0.5]);
            assert!(r.validate().is_ok());
        }
        assert_eq!(ReplyStatus::from_code(17), None);
    }

    #[test]
    fn corrupted_lengths_are_clamped_and_refused() {
        let mut q = ActionQuery::new(0, &[1.0]).expect("valid");
        q.state_dim = 1000;
        assert_eq!(q.state().len(), MAX_STATE_DIM);
        assert!(q.validate().is_err());
        let mut r = ActionReply::new(0, &[1.0], ReplyStatus::Ok, 0).expect("valid");
        r.status = 99;
        assert!(matches!(
            r.validate(),
            Err(PayloadError::UnknownCode {
                field: "status",
                code: 99
            })
        ));
    }

    #[test]
    fn transition_checks() {
        let t = TransitionMsg::new(2, 5, &[0.0, 1.0], &[0.3], &[0.1, 1.1], 0.5, 0.1)
            .expect("valid")
            .with_flags(TRANSITION_TERMINAL);
        assert_eq!(t.state(), &[0.0, 1.0]);
        assert_eq!(t.action(), &[0.3]);
        assert_eq!(t.next_state(), &[0.1, 1.1]);
        assert!(t.is_terminal());
        assert!(!t.is_fallback());
        assert!(t.validate().is_ok());
        assert!(matches!(
            TransitionMsg::new(0, 0, &[0.0, 1.0], &[0.3], &[0.1], 0.0, 0.1),
            Err(PayloadError::LengthMismatch { .. })
        ));
        assert!(matches!(
            TransitionMsg::new(0, 0, &[0.0], &[0.3], &[f64::NAN], 0.0, 0.1),
            Err(PayloadError::NotFinite {
                field: "next_state",
                ..
            })
        ));
        assert!(matches!(
            TransitionMsg::new(0, 0, &[0.0], &[0.3], &[0.0], f64::NAN, 0.1),
            Err(PayloadError::NotFinite {
                field: "reward",
                ..
            })
        ));
    }

    #[test]
    fn episode_events() {
        let s = EpisodeEvent::start(4);
        assert_eq!(s.kind(), Some(EpisodeKind::Start));
        let e = EpisodeEvent::end(4, 30, 1, 12.5).expect("valid");
        assert_eq!(e.kind(), Some(EpisodeKind::End));
        assert_eq!(e.transitions, 30);
        assert!(EpisodeEvent::end(4, 30, 1, f64::NAN).is_err());
    }

    #[test]
    fn telemetry_ticks_check_their_vectors_and_source() {
        let t = TelemetryTick::new(&[1.0, 2.0, 3.0], &[1.0, 2.0], &[0.5], TickSource::Missed)
            .expect("valid");
        assert_eq!(t.observation(), &[1.0, 2.0, 3.0]);
        assert_eq!(t.state(), &[1.0, 2.0]);
        assert_eq!(t.action(), &[0.5]);
        assert_eq!(t.source(), Some(TickSource::Missed));
        assert!(t.validate().is_ok());
        assert!(TelemetryTick::new(&[f64::NAN], &[1.0], &[0.5], TickSource::Policy).is_err());
        let mut bad = t;
        bad.source = 9;
        assert!(matches!(
            bad.validate(),
            Err(PayloadError::UnknownCode {
                field: "source",
                code: 9
            })
        ));
        for s in [
            TickSource::Policy,
            TickSource::Exploration,
            TickSource::Safe,
            TickSource::Missed,
        ] {
            assert_eq!(TickSource::from_code(s as u32), Some(s));
        }
    }

    #[test]
    fn model_header_verifies_body() {
        let body = b"some model bytes";
        let h = ModelHeader::for_body(3, 1, body).with_dims(2, 1);
        assert!(h.verify_body(body).is_ok());
        assert!(matches!(
            h.verify_body(b"some model bytez"),
            Err(PayloadError::BodyMismatch {
                what: "checksum",
                ..
            })
        ));
        assert!(matches!(
            h.verify_body(b"short"),
            Err(PayloadError::BodyMismatch { what: "length", .. })
        ));
    }
}
