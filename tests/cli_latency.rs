//! `pvi latency` end to end: the probe spawns its server process, alternates echo and policy
//! queries over the stack's transport, and reports consistent tables; bad input exits 2 naming
//! what is wrong. Speed is not asserted (bench/RESULTS.md has measured runs).

use serde_json::Value;
use std::path::PathBuf;

#[path = "common/cli.rs"]
mod cli;
use cli::{config, pvi};

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pvi-cli-latency-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

const PERCENTILES: [&str; 5] = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"];

fn percentiles(v: &Value) -> Vec<i64> {
    PERCENTILES
        .iter()
        .map(|k| {
            v[*k]
                .as_i64()
                .unwrap_or_else(|| panic!("{k} missing in {v}"))
        })
        .collect()
}

#[test]
fn json_has_both_tables_their_difference_and_the_compute() {
    let cfg = config();
    let out = pvi(&[
        "latency",
        "--config",
        cfg.to_str().unwrap(),
        "--queries",
        "300",
        "--json",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(r["queries"], 300);
    assert!(r["model"].as_str().unwrap().contains("400 support points"));
    assert_eq!(r["echo_missed"], 0);
    assert_eq!(r["policy_missed"], 0);
    assert_eq!(
        r["policy_not_ok"], 0,
        "a synthetic model with a policy answers Ok"
    );
    for table in ["echo", "policy", "compute"] {
        assert_eq!(r[table]["count"], 300, "{table}");
        let p = percentiles(&r[table]);
        assert!(p[0] > 0, "{table}: {p:?}");
        assert!(
            p.windows(2).all(|w| w[0] <= w[1]),
            "{table} not monotone: {p:?}"
        );
    }
    let (echo, policy, compute) = (
        percentiles(&r["echo"]),
        percentiles(&r["policy"]),
        percentiles(&r["compute"]),
    );
    assert_eq!(
        percentiles(&r["difference"]),
        policy
            .iter()
            .zip(&echo)
            .map(|(p, e)| p - e)
            .collect::<Vec<_>>()
    );
    // Every policy query's compute is part of its round trip, so each order statistic is too.
    assert!(
        compute.iter().zip(&policy).all(|(c, p)| c <= p),
        "compute {compute:?} above round trip {policy:?}"
    );
}

#[test]
fn text_output_states_units_and_rows() {
    let cfg = config();
    let out = pvi(&[
        "latency",
        "--config",
        cfg.to_str().unwrap(),
        "--queries",
        "50",
        "--wait",
        "block",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in [
        "echo round trip",
        "policy round trip",
        "policy − echo",
        "policy compute",
        "µs",
        "p99.9",
        "wait block",
    ] {
        assert!(stdout.contains(row), "{row:?} missing in:\n{stdout}");
    }
}

#[test]
fn bad_input_exits_2_naming_it() {
    let dir = scratch("bad");
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(config())
        .unwrap()
        .replace("max_points = 400", "max_points = \"many\"");
    std::fs::write(&bad, text).unwrap();
    let out = pvi(&["latency", "--config", bad.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("learner.support.max_points"), "{stderr}");

    let cfg = config();
    let cfg = cfg.to_str().unwrap();
    let cases: [(&[&str], &str); 4] = [
        (&["--wait", "sometimes"], "--wait"),
        (&["--queries", "0"], "--queries"),
        (&["--rate", "0"], "--rate"),
        (&["--run-dir", dir.to_str().unwrap()], "model.json"),
    ];
    for (extra, named) in cases {
        let mut args = vec!["latency", "--config", cfg];
        args.extend_from_slice(extra);
        let out = pvi(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {stderr}");
        assert!(stderr.contains(named), "{extra:?}: {stderr}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_model_without_a_policy_is_refused() {
    let dir = scratch("nopolicy");
    let fixtures = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    let fit = pvi(&[
        "fit",
        "--transitions",
        fixtures.join("transitions_small.csv").to_str().unwrap(),
        "--out",
        dir.join("model.json").to_str().unwrap(),
        "--restarts",
        "1",
    ]);
    assert!(
        fit.status.success(),
        "{}",
        String::from_utf8_lossy(&fit.stderr)
    );
    let cfg = config();
    let out = pvi(&[
        "latency",
        "--config",
        cfg.to_str().unwrap(),
        "--run-dir",
        dir.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("no policy"), "{stderr}");
    std::fs::remove_dir_all(&dir).unwrap();
}
