//! Helpers of the tests that write files: a fresh scratch folder per test, and the repository's
//! config files. Included with `#[path = "common/scratch.rs"] mod scratch;`.

use std::path::PathBuf;

/// An empty folder `pvi-<suite>-<pid>-<name>` under the system's temporary folder (an earlier
/// run's is removed first).
pub fn scratch_dir(suite: &str, name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pvi-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
