//! Helpers of the tests that run the `pvi` binary: the robot config and one command's output.
//! Included with `#[path = "common/cli.rs"] mod cli;`.

use std::path::PathBuf;
use std::process::{Command, Output};

/// `config/robotino.toml` of this repository.
pub fn config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino.toml")
}

/// Runs `pvi` with `args` and returns its output.
pub fn pvi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(args)
        .output()
        .unwrap()
}
