//! The payloads between the Gymnasium plant and its Python bridge (`python/gym_bridge.py`).
//!
//! Both sides lay them out as C structs; the bridge declares the same fields with `ctypes`, and
//! the type names carry a layout version so that a bridge of another layout fails to open the
//! services instead of misreading them.

use iceoryx2::prelude::ZeroCopySend;

/// Most observation entries a reply carries (the bridge refuses a larger space).
pub const MAX_OBS: usize = 32;
/// Most action entries a request carries.
pub const MAX_ACTION: usize = 16;
/// Bytes of an error message a reply carries.
pub const MAX_MESSAGE: usize = 512;

/// What a request asks the bridge to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RequestKind {
    /// `env.reset(seed=…)`.
    Reset = 1,
    /// `env.step(action)`.
    Step = 2,
    /// Close the environment and exit.
    Close = 3,
}

/// One request of the plant to the bridge.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::gym::GymRequest/v1")]
pub struct GymRequest {
    /// Sequence number; the reply repeats it.
    pub seq: u64,
    /// The seed of a reset, when `has_seed` is 1.
    pub seed: u64,
    /// A [`RequestKind`] code.
    pub kind: u32,
    /// Whether `seed` is given (a reset without one continues the env's random stream).
    pub has_seed: u32,
    /// Valid entries of `action`.
    pub action_len: u32,
    /// Layout padding (zero).
    pub pad: u32,
    /// The action of a step.
    pub action: [f64; MAX_ACTION],
}

impl GymRequest {
    /// A request of `kind` numbered `seq`, with no seed and no action.
    pub fn new(seq: u64, kind: RequestKind) -> Self {
        Self {
            seq,
            seed: 0,
            kind: kind as u32,
            has_seed: 0,
            action_len: 0,
            pad: 0,
            action: [0.0; MAX_ACTION],
        }
    }
}

/// The reply's status: the request was served.
pub const STATUS_OK: u32 = 0;
/// The reply's status: the request failed; `message` says why.
pub const STATUS_ERROR: u32 = 1;

/// The bridge's answer to the request with the same `seq`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
#[type_name("pvi::gym::GymReply/v1")]
pub struct GymReply {
    /// The request's sequence number.
    pub seq: u64,
    /// The environment's own reward of a step (0 after a reset).
    pub reward: f64,
    /// [`STATUS_OK`] or [`STATUS_ERROR`].
    pub status: u32,
    /// The environment ended the episode (its goal or failure).
    pub terminated: u32,
    /// The environment's time limit ended the episode.
    pub truncated: u32,
    /// Valid entries of `obs`.
    pub obs_len: u32,
    /// The observation after the request.
    pub obs: [f64; MAX_OBS],
    /// Valid bytes of `message`.
    pub message_len: u32,
    /// Layout padding (zero).
    pub pad: u32,
    /// UTF-8 error text of a failed request.
    pub message: [u8; MAX_MESSAGE],
}

impl GymReply {
    /// The valid part of the observation (the length clamped to the capacity).
    pub fn observation(&self) -> &[f64] {
        &self.obs[..(self.obs_len as usize).min(MAX_OBS)]
    }

    /// The error text (the length clamped to the capacity, invalid UTF-8 replaced).
    pub fn message(&self) -> String {
        let n = (self.message_len as usize).min(MAX_MESSAGE);
        String::from_utf8_lossy(&self.message[..n]).into_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The sizes the bridge's ctypes structs have (8-byte alignment, no implicit padding).
    #[test]
    fn the_layouts_are_those_the_bridge_declares() {
        assert_eq!(
            std::mem::size_of::<GymRequest>(),
            8 + 8 + 4 * 4 + 8 * MAX_ACTION
        );
        assert_eq!(
            std::mem::size_of::<GymReply>(),
            8 + 8 + 4 * 4 + 8 * MAX_OBS + 4 + 4 + MAX_MESSAGE
        );
        assert_eq!(std::mem::align_of::<GymReply>(), 8);
    }
}
