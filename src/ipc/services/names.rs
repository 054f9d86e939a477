//! The service names of one stack, derived from its prefix (the table in [`super`]).

use super::common::service_name;
use crate::ipc::error::IpcError;

/// Every service name of one stack, derived from its prefix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The prefix all names start with.
    pub prefix: String,
    /// The policy server's announcement of its current incarnation (`<prefix>/policy/announce`).
    pub policy_announce: String,
    /// Wake-up of the policy server (`<prefix>/policy/query/wake`).
    pub policy_query_wake: String,
    /// Wake-up of the plant (`<prefix>/policy/reply/wake`).
    pub policy_reply_wake: String,
    /// Publish-subscribe variant of the queries, only for comparison in the bench
    /// (`<prefix>/policy/query-pubsub`).
    pub policy_query_pubsub: String,
    /// Publish-subscribe variant of the replies, only for comparison in the bench
    /// (`<prefix>/policy/reply-pubsub`).
    pub policy_reply_pubsub: String,
    /// Request-response variant of the action queries, only for comparison in the bench
    /// (`<prefix>/policy/rpc`).
    pub policy_rpc: String,
    /// Transitions, plant → learner (`<prefix>/learner/transitions`).
    pub transitions: String,
    /// Episode start/end events, plant → learner (`<prefix>/learner/episodes`).
    pub episodes: String,
    /// Wake-up of the learner for transitions and episode events (`<prefix>/learner/wake`).
    pub learner_wake: String,
    /// Serialised models, learner → policy (`<prefix>/learner/model`).
    pub model: String,
    /// Wake-up of model subscribers (`<prefix>/learner/model/wake`).
    pub model_wake: String,
    /// The plant's control ticks, plant → recorder (`<prefix>/plant/telemetry`; see
    /// [`crate::ipc::telemetry`]).
    pub telemetry: String,
}

impl ServiceNames {
    /// The names under `prefix`, which must be non-empty, made of ASCII letters, digits and
    /// `_ - . /`, without a leading or trailing `/` or an empty segment.
    pub fn new(prefix: &str) -> Result<Self, IpcError> {
        let bad = |reason| IpcError::InvalidPrefix {
            prefix: prefix.to_string(),
            reason,
        };
        if prefix.is_empty() {
            return Err(bad("empty"));
        }
        if prefix.len() > 128 {
            return Err(bad("longer than 128 bytes"));
        }
        if !prefix
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.' | '/'))
        {
            return Err(bad("only ASCII letters, digits and _ - . / are allowed"));
        }
        if prefix.starts_with('/') || prefix.ends_with('/') || prefix.contains("//") {
            return Err(bad("leading, trailing or doubled '/'"));
        }
        let n = |suffix: &str| format!("{prefix}/{suffix}");
        let names = Self {
            prefix: prefix.to_string(),
            policy_announce: n("policy/announce"),
            policy_query_wake: n("policy/query/wake"),
            policy_reply_wake: n("policy/reply/wake"),
            policy_query_pubsub: n("policy/query-pubsub"),
            policy_reply_pubsub: n("policy/reply-pubsub"),
            policy_rpc: n("policy/rpc"),
            transitions: n("learner/transitions"),
            episodes: n("learner/episodes"),
            learner_wake: n("learner/wake"),
            model: n("learner/model"),
            model_wake: n("learner/model/wake"),
            telemetry: n("plant/telemetry"),
        };
        for name in names.all() {
            service_name(name)?;
        }
        Ok(names)
    }

    /// All service names, in a fixed order.
    pub fn all(&self) -> [&str; 12] {
        [
            &self.policy_announce,
            &self.policy_query_wake,
            &self.policy_reply_wake,
            &self.policy_query_pubsub,
            &self.policy_reply_pubsub,
            &self.policy_rpc,
            &self.transitions,
            &self.episodes,
            &self.learner_wake,
            &self.model,
            &self.model_wake,
            &self.telemetry,
        ]
    }

    /// Action queries of policy-server incarnation `id`, plant → policy
    /// (`<prefix>/policy/<id as 16 hex digits>/query`).
    pub fn policy_query(&self, id: u64) -> String {
        format!("{}/policy/{id:016x}/query", self.prefix)
    }

    /// Action replies of policy-server incarnation `id`, policy → plant
    /// (`<prefix>/policy/<id as 16 hex digits>/reply`).
    pub fn policy_reply(&self, id: u64) -> String {
        format!("{}/policy/{id:016x}/reply", self.prefix)
    }
}
