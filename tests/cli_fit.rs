//! `pvi fit` end to end: a transitions CSV in, `model.json` out, with likelihoods at least as
//! good as scikit-learn's fitted optimum, and malformed files refused with file, row and column.

use serde_json::Value;
use std::path::PathBuf;
use std::process::Command;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pvi-cli-fit-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn fit_writes_the_model_with_sklearn_grade_likelihoods() {
    let dir = scratch("ok");
    let out = dir.join("model.json");
    let status = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["fit", "--transitions"])
        .arg(fixtures().join("transitions_small.csv"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let model: Value = serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let oracle: Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("transitions_small_sklearn.json")).unwrap(),
    )
    .unwrap();
    let dynamics = model["dynamics"].as_array().unwrap();
    assert_eq!(dynamics.len(), 2);
    for (j, d) in dynamics.iter().enumerate() {
        assert_eq!(d["lengthscales"].as_array().unwrap().len(), 3, "s0, s1, a0");
        assert!(d["signal_std"].as_f64().unwrap() > 0.0 && d["noise_std"].as_f64().unwrap() > 0.0);
        let ours = d["log_marginal_likelihood"].as_f64().unwrap();
        let theirs = oracle["dims"][j]["log_marginal_likelihood"]
            .as_f64()
            .unwrap();
        assert!(
            ours >= theirs - 1e-6 * theirs.abs(),
            "dim {j}: ours {ours} < sklearn {theirs}"
        );
    }
    // The model loads back through the validating loader.
    pvi::model::LearnedModel::load_json(&out).unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn malformed_transitions_are_refused_naming_file_row_and_column() {
    let dir = scratch("bad");
    let cases = [
        ("missing.csv", "s0,s1,a0,n0\n1,2,3,4\n", "n1"),
        ("text.csv", "s0,a0,n0\n1,2,3\n1,x,3\n", "a0"),
        ("nan.csv", "s0,a0,n0\n1,2,3\n1,2,NaN\n", "n0"),
        ("ragged.csv", "s0,a0,n0\n1,2,3\n1,2\n", "line 3"),
    ];
    for (name, text, needle) in cases {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        let output = Command::new(env!("CARGO_BIN_EXE_pvi"))
            .args(["fit", "--transitions"])
            .arg(&path)
            .arg("--out")
            .arg(dir.join("never.json"))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&output.stderr);
        assert!(!output.status.success(), "{name} was accepted");
        assert!(
            stderr.contains(name) && stderr.contains(needle),
            "{name}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
    assert!(!dir.join("never.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn fit_refuses_more_transitions_than_its_limit_or_fits_a_chosen_subset() {
    let dir = scratch("limit");
    let out = dir.join("model.json");
    let csv = fixtures().join("transitions_small.csv");
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() - 1;
    assert!(rows > 10, "{rows} rows");
    // Over the limit: refused, naming the file, the count, the limit and the two ways out.
    let refused = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["fit", "--transitions"])
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .args(["--max-transitions", "10"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        stderr.contains(&format!(
            "{}: {rows} transitions, more than --max-transitions 10",
            csv.display()
        )) && stderr.contains("--subset"),
        "{stderr}"
    );
    assert!(!out.exists());
    // --subset: every k-th transition, at most the limit, said so.
    let fitted = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["fit", "--transitions"])
        .arg(&csv)
        .arg("--out")
        .arg(&out)
        .args(["--max-transitions", "10", "--subset"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&fitted.stdout);
    assert!(
        fitted.status.success(),
        "{}",
        String::from_utf8_lossy(&fitted.stderr)
    );
    let step = rows.div_ceil(10);
    let kept = rows.div_ceil(step);
    assert!(kept <= 10);
    assert!(
        stdout.contains(&format!("fitting every {step}-th transition"))
            && stdout.contains(&format!("{kept} of {rows}")),
        "{stdout}"
    );
    assert!(
        stdout.contains(&format!("on {kept} transitions")),
        "{stdout}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `pvi fit --config` fits with the config's learner settings (for the robot: the velocity
/// inputs, the heading frame, the linear mean and the body-twist action map), as the learner
/// does; without it, every state and action is an input. A config whose task does not match
/// the file's state is refused with exit status 2.
#[test]
fn fit_with_a_config_uses_the_learners_dynamics_settings() {
    let dir = scratch("config");
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("config");
    let run = dir.join("run");
    let learned = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["learn", "--config"])
        .arg(config.join("robotino.toml"))
        .args(["--set", "episodes.count=2", "--run-dir"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(
        learned.status.success(),
        "{}",
        String::from_utf8_lossy(&learned.stderr)
    );
    let csv = run.join("transitions.csv");
    let fit = |extra: &[&std::ffi::OsStr], out: &std::path::Path| {
        Command::new(env!("CARGO_BIN_EXE_pvi"))
            .args(["fit", "--restarts", "1", "--transitions"])
            .arg(&csv)
            .arg("--out")
            .arg(out)
            .args(extra)
            .output()
            .unwrap()
    };
    let with = dir.join("with.json");
    let o = fit(
        &[
            "--config".as_ref(),
            config.join("robotino.toml").as_os_str(),
        ],
        &with,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let model: Value = serde_json::from_str(&std::fs::read_to_string(&with).unwrap()).unwrap();
    let training = &model["training"];
    assert_eq!(training["state_inputs"], serde_json::json!([3, 4, 5]));
    assert_eq!(training["planar_pose"], serde_json::json!([0, 1, 2]));
    assert_eq!(training["action_map"].as_array().map(Vec::len), Some(9));
    for d in model["dynamics"].as_array().unwrap() {
        assert_eq!(d["lengthscales"].as_array().unwrap().len(), 6);
        assert!(d["linear_mean"].is_object(), "{d}");
    }
    pvi::model::LearnedModel::load_json(&with).unwrap();

    let without = dir.join("without.json");
    let o = fit(&[], &without);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let model: Value = serde_json::from_str(&std::fs::read_to_string(&without).unwrap()).unwrap();
    assert!(model["training"]["action_map"].is_null());
    for d in model["dynamics"].as_array().unwrap() {
        assert_eq!(d["lengthscales"].as_array().unwrap().len(), 9);
    }

    let wrong = dir.join("wrong.json");
    let o = fit(
        &[
            "--config".as_ref(),
            config.join("mountain-car.toml").as_os_str(),
        ],
        &wrong,
    );
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("transitions.csv") && err.contains("6 state columns"),
        "{err}"
    );
    assert!(!wrong.exists());
    std::fs::remove_dir_all(&dir).ok();
}
