//! The run folder from the command line: two `pvi learn` started together get two folders,
//! each with a `run.json` saying what produced it; a fresh run refuses a folder that holds
//! files, naming it; `--resume` needs a folder to resume, and the run's own config.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "common/scratch.rs"]
mod scratch;

fn scratch(name: &str) -> PathBuf {
    scratch::scratch_dir("rundir", name)
}

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
}

fn pvi(cwd: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_pvi"));
    c.current_dir(cwd);
    c
}

#[test]
fn two_pvi_learn_started_together_get_two_folders_each_with_its_run_json() {
    let dir = scratch("together");
    let start = || {
        pvi(&dir)
            .args(["learn", "--seed", "7", "--config"])
            .arg(config("mountain-car.toml"))
            .args(["--set", "episodes.count=1"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let (a, b) = (start(), start());
    for child in [a, b] {
        let out = child.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let mut folders: Vec<PathBuf> = std::fs::read_dir(dir.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    folders.sort();
    assert_eq!(folders.len(), 2, "{folders:?}");
    for folder in &folders {
        let name = folder.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("learn-20"), "{name}");
        let record: Value =
            serde_json::from_slice(&std::fs::read(folder.join("run.json")).unwrap()).unwrap();
        assert_eq!(record["program"], "pvi learn");
        assert_eq!(record["version"], env!("CARGO_PKG_VERSION"));
        assert_eq!(record["seed"], 7);
        assert_eq!(record["overrides"], serde_json::json!(["episodes.count=1"]));
        assert!(record["config_file"]
            .as_str()
            .unwrap()
            .ends_with("mountain-car.toml"));
        // The resolved config: the override applied, the file's values and the defaults in.
        assert_eq!(record["config"]["episodes"]["count"], 1);
        assert_eq!(record["config"]["task"]["decisions"], 60);
        let started = record["started"].as_str().unwrap();
        assert!(
            started.len() == "2026-12-15T11:30:58.123Z".len() && started.ends_with('Z'),
            "{started}"
        );
        assert!(record["started_unix_ms"].as_u64().unwrap() > 1_700_000_000_000);
        // The folder is named after the start time (date and time of day, UTC).
        let stamp = started[..19].replace(['T', ':'], "-");
        let (date, time) = stamp.split_at(10);
        assert!(
            name.starts_with(&format!("learn-{date}-{}", time[1..].replace('-', ""))),
            "{name} vs {started}"
        );
        assert!(folder.join("episodes.json").exists());
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_fresh_run_refuses_a_folder_that_holds_files_and_names_it() {
    let dir = scratch("nonempty");
    let run_dir = dir.join("run");
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(run_dir.join("model.json"), "earlier").unwrap();
    for command in ["learn", "run"] {
        let out = pvi(&dir)
            .args([command, "--config"])
            .arg(config("mountain-car.toml"))
            .arg("--run-dir")
            .arg(&run_dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "pvi {command}: {stderr}");
        assert!(
            stderr.contains(&format!(
                "{}: the run folder is not empty",
                run_dir.display()
            )) && stderr.contains("model.json"),
            "pvi {command}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    // Nothing was touched.
    assert_eq!(
        std::fs::read_to_string(run_dir.join("model.json")).unwrap(),
        "earlier"
    );
    assert_eq!(std::fs::read_dir(&run_dir).unwrap().count(), 1);
    // --resume needs a folder to resume.
    let missing = dir.join("missing");
    let out = pvi(&dir)
        .args(["run", "--resume", "--config"])
        .arg(config("mountain-car.toml"))
        .arg("--run-dir")
        .arg(&missing)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("{}: nothing to resume", missing.display())),
        "{stderr}"
    );
    assert!(!missing.exists());
    // --resume needs the run's own config: another episode count is refused, naming it.
    let earlier = dir.join("earlier");
    let out = pvi(&dir)
        .args(["learn", "--config"])
        .arg(config("mountain-car.toml"))
        .args(["--set", "episodes.count=1", "--run-dir"])
        .arg(&earlier)
        .output()
        .unwrap();
    assert!(out.status.success());
    let record = std::fs::read(earlier.join("run.json")).unwrap();
    let out = pvi(&dir)
        .args(["run", "--resume", "--config"])
        .arg(config("mountain-car.toml"))
        .args(["--set", "episodes.count=2", "--run-dir"])
        .arg(&earlier)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(
            "--resume needs the run's own config and seed: `episodes.count` was 1, now 2"
        ),
        "{stderr}"
    );
    assert!(!String::from_utf8_lossy(&out.stdout).contains("started"));
    assert_eq!(std::fs::read(earlier.join("run.json")).unwrap(), record);
    std::fs::remove_dir_all(&dir).ok();
}
