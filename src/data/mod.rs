//! Transitions and their file formats.

pub mod transitions;
