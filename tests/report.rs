//! `pvi report` on a run folder and on an experiment folder: the figures (PNG and SVG) and
//! `index.html` are written, the SVGs parse as XML (roxmltree), and the series each figure
//! plots match the run's own files, read here independently (`episodes.json` with serde_json,
//! `transitions.csv` split by hand, the `.hgrm` samples from the recorder that wrote them).

use pvi::report::data::{ExperimentData, Folder, RunData};
use pvi::report::{actions, latency, learning, paths};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "common/scratch.rs"]
mod scratch;

fn scratch(name: &str) -> PathBuf {
    scratch::scratch_dir("report", name)
}

fn config(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("config")
        .join(name)
}

/// Runs `pvi args…` in `cwd`; asserts success and returns (stdout, stderr).
fn pvi(cwd: &Path, args: &[&str]) -> (String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .current_dir(cwd)
        .args(args)
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(out.status.success(), "pvi {args:?}:\n{stdout}\n{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    (stdout, stderr)
}

/// `pvi learn` of `config_file` with `sets` (and `flags`) into `dir`.
fn learn(dir: &Path, config_file: &str, seed: &str, sets: &[&str], flags: &[&str]) {
    let config = config(config_file);
    let mut args = vec![
        "learn",
        "--seed",
        seed,
        "--config",
        config.to_str().unwrap(),
        "--run-dir",
        dir.to_str().unwrap(),
    ];
    for s in sets {
        args.extend(["--set", s]);
    }
    args.extend(flags);
    pvi(dir.parent().unwrap(), &args);
}

/// Every figure `stems` in `report` as a PNG (its signature) and an SVG that parses, with an
/// `<svg>` root of the figure's size and text in it; `index.html` shows each PNG.
fn assert_figures(report: &Path, stems: &[&str]) {
    let index = std::fs::read_to_string(report.join("index.html")).unwrap();
    assert!(index.starts_with("<!DOCTYPE html>"), "{index}");
    for stem in stems {
        let png = std::fs::read(report.join(format!("{stem}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stem}.png");
        let svg = std::fs::read_to_string(report.join(format!("{stem}.svg"))).unwrap();
        let doc = roxmltree::Document::parse(&svg)
            .unwrap_or_else(|e| panic!("{stem}.svg does not parse: {e}"));
        let root = doc.root_element();
        assert_eq!(root.tag_name().name(), "svg", "{stem}.svg");
        assert!(root.attribute("width").is_some(), "{stem}.svg");
        let texts: Vec<&str> = doc
            .descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text())
            .collect();
        assert!(texts.len() > 5, "{stem}.svg has no labels: {texts:?}");
        assert!(
            index.contains(&format!("src=\"{stem}.png\"")),
            "index.html does not show {stem}.png"
        );
    }
}

/// `episodes.json` of `dir`, read as plain JSON.
fn episodes(dir: &Path) -> Vec<Value> {
    let v: Value =
        serde_json::from_slice(&std::fs::read(dir.join("episodes.json")).unwrap()).unwrap();
    v.as_array().unwrap().clone()
}

/// `transitions.csv` of `dir` as (header, rows of fields), split by hand.
fn csv(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(dir.join("transitions.csv")).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines
        .map(|l| l.split(',').map(String::from).collect())
        .collect();
    (header, rows)
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap()
}

fn num(s: &str) -> f64 {
    s.parse().unwrap()
}

/// The paths' and actions' series match `transitions.csv` row by row: per episode the state of
/// each row, then the last row's next state; the actions the rows' action columns.
fn assert_trajectories_match_csv(
    dir: &Path,
    run: &RunData,
    state: &[&str],
    action: &[&str],
) -> usize {
    let (header, rows) = csv(dir);
    let ep = column(&header, "episode");
    let series = paths::run_series(run);
    let acts = actions::series(run);
    let mut episodes: Vec<String> = rows.iter().map(|r| r[ep].clone()).collect();
    episodes.dedup();
    assert_eq!(series.lines.len(), episodes.len());
    assert_eq!(acts.episodes.len(), episodes.len());
    assert_eq!(
        acts.names,
        action.iter().map(|s| s.to_string()).collect::<Vec<_>>()
    );
    for (i, e) in episodes.iter().enumerate() {
        let mine: Vec<&Vec<String>> = rows.iter().filter(|r| &r[ep] == e).collect();
        let line = &series.lines[i];
        assert!(
            line.label.starts_with(&format!("episode {e}")),
            "{}",
            line.label
        );
        assert_eq!(line.states.len(), mine.len() + 1, "episode {e}");
        assert_eq!(line.times.len(), line.states.len());
        for (k, row) in mine.iter().enumerate() {
            for (d, name) in state.iter().enumerate() {
                assert_eq!(
                    line.states[k][d],
                    num(&row[column(&header, name)]),
                    "{e} {k}"
                );
            }
            for (d, name) in action.iter().enumerate() {
                assert_eq!(
                    acts.episodes[i].actions[k][d],
                    num(&row[column(&header, name)])
                );
            }
        }
        let last = mine.last().unwrap();
        for (d, name) in state.iter().enumerate() {
            let next = num(&last[column(&header, &format!("next_{name}"))]);
            assert_eq!(line.states[mine.len()][d], next, "episode {e}: final state");
        }
    }
    episodes.len()
}

#[test]
fn a_mountain_car_run_report_plots_its_files() {
    let outer = scratch("car");
    let dir = outer.join("run");
    learn(&dir, "mountain-car.toml", "1", &["episodes.count=2"], &[]);
    // `pvi learn` ends with the report; `pvi report` writes it again.
    assert!(dir.join("report").join("index.html").exists());
    std::fs::remove_dir_all(dir.join("report")).unwrap();
    let (stdout, _) = pvi(&outer, &["report", dir.to_str().unwrap()]);
    assert!(stdout.contains("index.html"), "{stdout}");
    let report = dir.join("report");
    assert_figures(&report, &["learning", "paths", "actions"]);
    // `pvi learn` has no latency files, so no latency figure.
    assert!(!report.join("latency.png").exists());

    let run = match Folder::load(&dir).unwrap() {
        Folder::Run(run) => run,
        Folder::Experiment(_) => panic!("a run folder read as an experiment"),
    };
    // The learning curve: the returns of episodes.json; the highest x of each episode's rows.
    let line = learning::line("run", &[&run]);
    let records = episodes(&dir);
    assert_eq!(line.returns.len(), records.len());
    let (header, rows) = csv(&dir);
    for (e, record) in records.iter().enumerate() {
        let s = line.returns[e].unwrap();
        assert_eq!(s.median, record["return"].as_f64().unwrap());
        assert_eq!((s.n, s.min, s.max), (1, s.median, s.median));
        assert!(line.error_m[e].is_none(), "the car has no final error");
        let episode = (e + 1).to_string();
        let highest = rows
            .iter()
            .filter(|r| r[0] == episode)
            .flat_map(|r| {
                [
                    num(&r[column(&header, "x")]),
                    num(&r[column(&header, "next_x")]),
                ]
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(line.highest_x[e].unwrap().median, highest);
    }
    let n = assert_trajectories_match_csv(&dir, &run, &["x", "v"], &["force"]);
    assert_eq!(n, 2);
    // The car's time axis is in simulator steps: 60 decisions of 5.
    let series = paths::run_series(&run);
    assert_eq!(series.lines[0].times.last(), Some(&300.0));
    assert!(series.goal.is_none());
    std::fs::remove_dir_all(&outer).ok();
}

#[test]
fn a_robot_run_report_plots_errors_paths_and_latency() {
    let outer = scratch("robot");
    let dir = outer.join("run");
    learn(
        &dir,
        "robotino.toml",
        "0",
        &["episodes.count=2"],
        &["--no-report"],
    );
    assert!(!dir.join("report").exists(), "--no-report wrote a report");
    // Latency files as `pvi run` writes them, from known samples.
    let mut recorder = pvi::latency::LatencyRecorder::new();
    for us in 1..=1000u64 {
        recorder.record(us * 1000);
    }
    recorder.record(5_000_000);
    std::fs::write(
        dir.join("plant-roundtrip.hgrm"),
        recorder.percentile_distribution(),
    )
    .unwrap();
    let (_, _) = pvi(&outer, &["report", dir.to_str().unwrap()]);
    assert_figures(
        &dir.join("report"),
        &["learning", "paths", "actions", "latency"],
    );
    let run = RunData::load(&dir).unwrap();
    // The error panel: episodes.json's final errors.
    let line = learning::line("run", &[&run]);
    for (e, record) in episodes(&dir).iter().enumerate() {
        assert_eq!(
            line.error_m[e].map(|s| s.median),
            record["final_error_m"].as_f64()
        );
    }
    // The goal and the 2 cm circle: from the config (1 m forward).
    let series = paths::run_series(&run);
    assert_eq!(series.goal, Some([1.0, 0.0]));
    assert_eq!(series.success_error_m, 0.02);
    let n = assert_trajectories_match_csv(
        &dir,
        &run,
        &["x", "y", "theta", "vx", "vy", "omega"],
        &["wheel0_rpm", "wheel1_rpm", "wheel2_rpm"],
    );
    assert_eq!(n, 2);
    // 8 decisions of 0.5 s.
    assert_eq!(series.lines[0].times.last(), Some(&4.0));
    // The latency curve in µs, as the recorder saw the samples: 1001 of them, the median
    // 500 µs and the largest 5 ms (three significant digits).
    let latency = latency::series(&run).unwrap();
    assert_eq!(latency.unit, "µs");
    assert!(latency.unit_stated);
    let curve = &latency.lines[0];
    assert_eq!(curve.file, "plant-roundtrip.hgrm");
    assert_eq!(curve.count, 1001);
    assert!((curve.at(0.5) - 500.0).abs() <= 2.0, "{}", curve.at(0.5));
    assert!((curve.max - 5000.0).abs() <= 5.0, "{}", curve.max);
    std::fs::remove_dir_all(&outer).ok();
}

#[test]
fn pvi_experiment_writes_a_folder_with_the_seeds_the_summary_and_the_report() {
    let outer = scratch("experiment");
    let dir = outer.join("exp");
    let config = config("robotino.toml");
    let (stdout, stderr) = pvi(
        &outer,
        &[
            "experiment",
            "--seeds",
            "2",
            "--jobs",
            "1",
            "--json",
            "--config",
            config.to_str().unwrap(),
            "--set",
            "episodes.count=2",
            "--out",
            dir.to_str().unwrap(),
        ],
    );
    // stdout is the summary alone, the same as experiment.json.
    let printed: Value = serde_json::from_str(stdout.trim()).unwrap();
    let stored: Value =
        serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
    assert_eq!(printed, stored);
    assert_eq!(stored["seeds_in_parallel"], 1);
    // Not a terminal: a plain line per seed, in order with --jobs 1.
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.starts_with("experiment: seed "))
        .collect();
    assert_eq!(lines.len(), 2, "{stderr}");
    assert!(lines[0].contains("seed 0 done (1/2"), "{stderr}");
    let record: Value =
        serde_json::from_slice(&std::fs::read(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(record["program"], "pvi experiment");
    assert_eq!(record["config"]["episodes"]["count"], 2);
    // Each seed's folder is a run folder with its own seed, and its own report.
    for seed in [0u64, 1] {
        let seed_dir = dir.join(format!("seed-{seed}"));
        let r: Value =
            serde_json::from_slice(&std::fs::read(seed_dir.join("run.json")).unwrap()).unwrap();
        assert_eq!(r["seed"], seed);
        assert_eq!(episodes(&seed_dir).len(), 2);
        assert!(seed_dir.join("model.json").is_file());
        assert_figures(&seed_dir.join("report"), &["learning", "paths", "actions"]);
        // The summary's returns are this seed's episodes.json.
        let returns: Vec<f64> = episodes(&seed_dir)
            .iter()
            .map(|e| e["return"].as_f64().unwrap())
            .collect();
        let summary_returns: Vec<f64> = stored["returns"][seed as usize]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(returns, summary_returns);
    }
    assert_figures(&dir.join("report"), &["learning", "paths"]);
    let index = std::fs::read_to_string(dir.join("report/index.html")).unwrap();
    assert!(
        index.contains("../seed-1/report/index.html") && index.contains("one at a time"),
        "{index}"
    );

    // The experiment's learning curve: per episode the median and range over the seeds'
    // episodes.json (two seeds: the median is their mean).
    let exp = ExperimentData::load(&dir).unwrap();
    let seeds: Vec<&RunData> = exp.seeds.iter().collect();
    let line = learning::line(&exp.variant(), &seeds);
    assert_eq!(exp.variant(), "robot forward 1 m, episodes.count=2");
    for e in 0..2 {
        let values: Vec<f64> = [0, 1]
            .iter()
            .map(|s| {
                episodes(&dir.join(format!("seed-{s}")))[e]["final_error_m"]
                    .as_f64()
                    .unwrap()
            })
            .collect();
        let s = line.error_m[e].unwrap();
        assert_eq!(s.n, 2);
        assert_eq!(s.min, values[0].min(values[1]));
        assert_eq!(s.max, values[0].max(values[1]));
        assert!((s.median - 0.5 * (values[0] + values[1])).abs() <= 1e-15);
    }
    // The paths figure: each seed's last episode, from its transitions.csv.
    let paths = paths::seeds_series(
        exp.seeds
            .iter()
            .enumerate()
            .map(|(i, r)| (format!("seed-{i}"), r)),
    )
    .unwrap();
    assert_eq!(paths.lines.len(), 2);
    for (i, line) in paths.lines.iter().enumerate() {
        let (header, rows) = csv(&dir.join(format!("seed-{i}")));
        let last = rows.last().unwrap();
        let end = line.states.last().unwrap();
        assert_eq!(end[0], num(&last[column(&header, "next_x")]));
        assert_eq!(end[1], num(&last[column(&header, "next_y")]));
        assert!(line.label.ends_with("episode 2"), "{}", line.label);
    }

    // --no-report: the folder without report/; a folder in use is refused.
    let bare = outer.join("bare");
    pvi(
        &outer,
        &[
            "experiment",
            "--seeds",
            "1",
            "--quiet",
            "--no-report",
            "--config",
            config.to_str().unwrap(),
            "--set",
            "episodes.count=1",
            "--out",
            bare.to_str().unwrap(),
        ],
    );
    assert!(bare.join("experiment.json").is_file());
    assert!(!bare.join("report").exists() && !bare.join("seed-0/report").exists());
    let again = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .current_dir(&outer)
        .args(["experiment", "--seeds", "1", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&bare)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    std::fs::remove_dir_all(&outer).ok();
}

#[test]
fn a_folder_that_is_not_a_run_is_a_usage_error_naming_it() {
    let dir = scratch("empty");
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["report"])
        .arg(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&dir.display().to_string()) && stderr.contains("run.json"),
        "{stderr}"
    );
    // A broken transitions file is named, with its line.
    let run = dir.join("run");
    learn(
        &run,
        "mountain-car.toml",
        "1",
        &["episodes.count=1"],
        &["--no-report"],
    );
    std::fs::write(
        run.join("transitions.csv"),
        "episode,step,x,v,force,next_x,next_v,reward\n1,0,0.1,zero,0.5,0.1,0.0,0.2\n",
    )
    .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_pvi"))
        .args(["report"])
        .arg(&run)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("transitions.csv") && !stderr.contains("panicked"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `pvi experiment` of the robot config (2 seeds, 2 episodes) toward `direction` into `dir`.
fn experiment(outer: &Path, dir: &Path, direction: &str) {
    let config = config("robotino.toml");
    let direction = format!("task.direction={direction}");
    pvi(
        outer,
        &[
            "experiment",
            "--seeds",
            "2",
            "--quiet",
            "--no-report",
            "--config",
            config.to_str().unwrap(),
            "--set",
            "episodes.count=2",
            "--set",
            &direction,
            "--out",
            dir.to_str().unwrap(),
        ],
    );
}

/// Two experiments compared in one report: a line per experiment, labelled by its variant, and a
/// table with each experiment's median final error as its experiment.json has it. One folder
/// with --out, several without, and a run of another task kind are refused as usage errors.
#[test]
fn several_experiments_compare_in_one_learning_figure() {
    let outer = scratch("compare");
    let (forward, left, out) = (
        outer.join("forward"),
        outer.join("left"),
        outer.join("both"),
    );
    experiment(&outer, &forward, "forward");
    experiment(&outer, &left, "left");
    let (stdout, _) = pvi(
        &outer,
        &[
            "report",
            forward.to_str().unwrap(),
            left.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(stdout.contains("index.html"), "{stdout}");
    let report = out.join("report");
    assert_figures(&report, &["learning"]);
    let svg = std::fs::read_to_string(report.join("learning.svg")).unwrap();
    for label in ["robot forward 1 m", "robot left 1 m"] {
        assert!(svg.contains(label), "the figure has no line {label:?}");
    }
    let index = std::fs::read_to_string(report.join("index.html")).unwrap();
    for dir in [&forward, &left] {
        let summary: Value =
            serde_json::from_slice(&std::fs::read(dir.join("experiment.json")).unwrap()).unwrap();
        let median = summary["median_final_error_m"].as_f64().unwrap() * 100.0;
        assert!(
            index.contains(&format!("<td>{median:.2}</td>")),
            "{}: median {median:.2} cm not in the page",
            dir.display()
        );
    }
    let usage = |args: &[&Path], out: Option<&Path>| {
        let mut command = Command::new(env!("CARGO_BIN_EXE_pvi"));
        command.arg("report").args(args);
        if let Some(out) = out {
            command.arg("--out").arg(out);
        }
        let result = command.output().unwrap();
        let stderr = String::from_utf8_lossy(&result.stderr).into_owned();
        assert_eq!(result.status.code(), Some(2), "{stderr}");
        stderr
    };
    assert!(usage(&[&forward], Some(&out)).contains("two or more"));
    assert!(usage(&[&forward, &left], None).contains("--out"));
    let car = outer.join("car");
    learn(
        &car,
        "mountain-car.toml",
        "1",
        &["episodes.count=1"],
        &["--no-report"],
    );
    let stderr = usage(&[&forward, &car], Some(&out));
    assert!(
        stderr.contains("one task kind") && stderr.contains("car"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&outer).ok();
}
