//! Transitions and their file formats.

pub mod log;
pub mod transitions;
