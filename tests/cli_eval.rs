//! `pvi eval`: a run folder's learned model driven with no learning and no exploration.

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

fn pvi(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(args)
        .output()
        .unwrap()
}

/// A learned robot model over 5 more episodes, on new noise: every final error within 2 cm, the
/// model file untouched (nothing was learned), `eval.json` holding one row per episode.
#[test]
fn eval_runs_the_learned_robot_model_without_learning() {
    let dir = std::env::temp_dir().join(format!("pvi-cli-eval-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config/robotino.toml");
    let learned = pvi(&[
        "learn".as_ref(),
        "--config".as_ref(),
        config.as_os_str(),
        "--run-dir".as_ref(),
        dir.as_os_str(),
    ]);
    assert!(
        learned.status.success(),
        "{}",
        String::from_utf8_lossy(&learned.stderr)
    );
    let model_before = std::fs::read(dir.join("model.json")).unwrap();

    let out = pvi(&[
        "eval".as_ref(),
        dir.as_os_str(),
        "--episodes".as_ref(),
        "5".as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("5/5 episodes succeeded"), "{stdout}");
    assert_eq!(std::fs::read(dir.join("model.json")).unwrap(), model_before);
    let rows: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.join("eval.json")).unwrap()).unwrap();
    assert_eq!(rows.len(), 5);
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r["episode"].as_u64(), Some(i as u64 + 1));
        let e = r["final_error_m"].as_f64().unwrap();
        assert!(e <= 0.02, "episode {}: {e} m", i + 1);
        assert_eq!(r["safe_fallbacks"].as_u64(), Some(0), "{r}");
    }
    // A bad override of the run's config exits 2 naming the key; a folder without run.json too.
    let bad = pvi(&[
        "eval".as_ref(),
        dir.as_os_str(),
        "--set".as_ref(),
        "task.cost_width=-1".as_ref(),
    ]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("task.cost_width"));
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let none = pvi(&["eval".as_ref(), empty.as_os_str()]);
    assert_eq!(none.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&none.stderr).contains("run.json"));
    std::fs::remove_dir_all(&dir).ok();
}
