//! Telemetry, recording and replay end to end: `pvi run` (two episodes of the robot task, the
//! smallest learning run) leaves a `recording.mcap` that the `mcap` crate's own reader opens,
//! with one state message per control tick and one transition per decision, matching the
//! run's `transitions.csv`; `pvi replay` reproduces every policy action, and sees a recorded
//! state that was edited; a recorder that is killed does not stop the run and leaves a file
//! readable up to its last flush; queueing a tick allocates nothing.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;
use std::sync::OnceLock;

#[path = "common/cli.rs"]
mod cli;
#[path = "common/counting_alloc.rs"]
mod counting_alloc;
use cli::{config, pvi};

/// Decisions per episode and ticks per decision of config/robotino.toml.
const DECISIONS: u64 = 8;
const TICKS_PER_DECISION: u64 = 25;
const EPISODES: u64 = 2;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("pvi-record-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.parent().unwrap()).unwrap();
    dir
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `pvi run` of `episodes` episodes into `dir` with `extra` overrides.
fn run_stack(dir: &Path, tag: &str, episodes: u64, extra: &[&str]) -> Output {
    let mut args: Vec<String> = vec!["run".into(), "--config".into()];
    args.push(config().display().to_string());
    args.extend(["--seed".into(), "0".into(), "--run-dir".into()]);
    args.push(dir.display().to_string());
    for set in [
        format!("stack.ipc.prefix=pvi-rec-test-{}-{tag}", std::process::id()),
        format!("episodes.count={episodes}"),
        // A compute budget that never runs out: a cut search depends on timing.
        "policy.budget_us=1000000".to_string(),
    ]
    .into_iter()
    .chain(extra.iter().map(|s| s.to_string()))
    {
        args.extend(["--set".into(), set]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    pvi(&args)
}

/// The recorded run all the tests below read (made once).
fn recorded() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = scratch("run");
        let out = run_stack(&dir, "run", EPISODES, &[]);
        assert!(out.status.success(), "{}", text(&out));
        dir
    })
}

/// Every message of an MCAP file, in file order, as (topic, JSON).
fn messages(bytes: &[u8]) -> Vec<(String, serde_json::Value)> {
    mcap::MessageStream::new(bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                serde_json::from_slice(&m.data).unwrap(),
            )
        })
        .collect()
}

#[test]
fn the_recording_has_a_state_per_tick_and_a_transition_per_decision() {
    let dir = recorded();
    let bytes = std::fs::read(dir.join("recording.mcap")).unwrap();
    // Chunked and indexed: the summary lists the chunks, the channels and their schemas.
    let summary = mcap::Summary::read(&bytes).unwrap().expect("a summary");
    assert!(!summary.chunk_indexes.is_empty());
    let topics: Vec<(&str, &str, &str)> = summary
        .channels
        .values()
        .map(|c| {
            let schema = c.schema.as_ref().expect("every channel has a schema");
            (
                c.topic.as_str(),
                c.message_encoding.as_str(),
                schema.encoding.as_str(),
            )
        })
        .collect();
    // Every channel names the entries of the vectors its messages hold (the robot's task).
    for c in summary.channels.values() {
        let m = &c.metadata;
        assert_eq!(m["state_names"], "x,y,theta,vx,vy,omega", "{}", c.topic);
        assert_eq!(
            m["action_names"], "wheel0_rpm,wheel1_rpm,wheel2_rpm",
            "{}",
            c.topic
        );
        assert_eq!(m["state_observation_entries"], "0,1,2,3,4,5", "{}", c.topic);
    }
    for topic in [
        "/pvi/state",
        "/pvi/action",
        "/pvi/query",
        "/pvi/transition",
        "/pvi/model",
    ] {
        assert!(
            topics.contains(&(topic, "json", "jsonschema")),
            "{topic}: {topics:?}"
        );
    }

    let all = messages(&bytes);
    let mut per_episode: BTreeMap<(String, u64), u64> = BTreeMap::new();
    for (topic, m) in &all {
        if topic != "/pvi/model" {
            *per_episode
                .entry((topic.clone(), m["episode"].as_u64().unwrap()))
                .or_default() += 1;
        }
    }
    for episode in 1..=EPISODES {
        let count = |topic: &str| per_episode.get(&(topic.to_string(), episode)).copied();
        assert_eq!(count("/pvi/state"), Some(DECISIONS * TICKS_PER_DECISION));
        assert_eq!(count("/pvi/action"), Some(DECISIONS * TICKS_PER_DECISION));
        assert_eq!(count("/pvi/query"), Some(DECISIONS));
        assert_eq!(count("/pvi/transition"), Some(DECISIONS));
    }
    // The ticks of an episode come in order, each once.
    let ticks: Vec<(u64, u64)> = all
        .iter()
        .filter(|(t, _)| t == "/pvi/state")
        .map(|(_, m)| (m["episode"].as_u64().unwrap(), m["tick"].as_u64().unwrap()))
        .collect();
    let expected: Vec<(u64, u64)> = (1..=EPISODES)
        .flat_map(|e| (0..DECISIONS * TICKS_PER_DECISION).map(move |t| (e, t)))
        .collect();
    assert_eq!(ticks, expected);

    // The transitions are the ones the learner wrote to transitions.csv (episode, step,
    // state..., action..., next state..., reward), bit for bit.
    let csv = std::fs::read_to_string(dir.join("transitions.csv")).unwrap();
    let rows: Vec<Vec<f64>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    let recorded: Vec<Vec<f64>> = all
        .iter()
        .filter(|(t, _)| t == "/pvi/transition")
        .map(|(_, m)| {
            let mut row = vec![
                m["episode"].as_f64().unwrap(),
                m["decision"].as_f64().unwrap(),
            ];
            for key in ["state", "action", "next_state"] {
                row.extend(
                    m[key]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|v| v.as_f64().unwrap()),
                );
            }
            row.push(m["reward"].as_f64().unwrap());
            row
        })
        .collect();
    assert_eq!(recorded, rows);
    // Each decision's query holds the state and action of its transition.
    let queries: Vec<&serde_json::Value> = all
        .iter()
        .filter(|(t, _)| t == "/pvi/query")
        .map(|(_, m)| m)
        .collect();
    let transitions: Vec<&serde_json::Value> = all
        .iter()
        .filter(|(t, _)| t == "/pvi/transition")
        .map(|(_, m)| m)
        .collect();
    for (q, t) in queries.iter().zip(&transitions) {
        assert_eq!(q["state"], t["state"]);
        assert_eq!(q["action"], t["action"]);
    }
    // Episode 1 explores; the learner's model drives episode 2 and is in the recording.
    assert!(queries[..DECISIONS as usize]
        .iter()
        .all(|q| q["source"] == "exploration"));
    let models: Vec<u64> = all
        .iter()
        .filter(|(t, _)| t == "/pvi/model")
        .map(|(_, m)| m["version"].as_u64().unwrap())
        .collect();
    assert_eq!(models, vec![1]);
}

#[test]
fn replay_reproduces_every_policy_action() {
    let dir = recorded();
    let out = pvi(&["replay", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", text(&out));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["decisions"], EPISODES * DECISIONS, "{report}");
    assert_eq!(report["skipped_exploration"], DECISIONS, "{report}");
    let compared = report["compared"].as_u64().unwrap();
    let missed = report["skipped_missed"].as_u64().unwrap();
    let safe = report["skipped_safe"].as_u64().unwrap();
    assert_eq!(compared + missed + safe, DECISIONS, "{report}");
    assert!(compared > 0);
    assert_eq!(report["reproduced"], compared, "{report}");
    assert_eq!(report["first_divergence"], serde_json::Value::Null);
}

#[test]
fn replay_reports_an_edited_state_as_the_first_divergence() {
    let dir = recorded();
    let copy = scratch("edited");
    std::fs::create_dir_all(&copy).unwrap();
    std::fs::copy(dir.join("run.json"), copy.join("run.json")).unwrap();
    // Episode 2, decision 3: 5 cm further along x.
    let bytes = std::fs::read(dir.join("recording.mcap")).unwrap();
    let mut writer = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(copy.join("recording.mcap")).unwrap(),
    ))
    .unwrap();
    let mut edited = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let mut m = m.unwrap();
        if m.channel.topic == "/pvi/query" {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if v["episode"] == 2 && v["decision"] == 3 {
                assert_eq!(v["source"], "policy", "{v}");
                let x = v["state"][0].as_f64().unwrap();
                v["state"][0] = serde_json::json!(x + 0.05);
                m.data = serde_json::to_vec(&v).unwrap().into();
                edited += 1;
            }
        }
        writer.write(&m).unwrap();
    }
    writer.finish().unwrap();
    drop(writer);
    assert_eq!(edited, 1);
    let out = pvi(&["replay", copy.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(1), "{}", text(&out));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("first divergence: episode 2, decision 3 (model version 1): expected ["),
        "{}",
        text(&out)
    );
}

#[test]
fn a_killed_recorder_does_not_stop_the_run_and_its_file_reads_up_to_its_last_flush() {
    let dir = scratch("killed");
    let child = {
        let dir = dir.clone();
        std::thread::spawn(move || run_stack(&dir, "killed", 1, &["record.flush_every_s=0.05"]))
    };
    // Kill the recorder once it has flushed some ticks.
    let recording = dir.join("recording.mcap");
    let started = std::time::Instant::now();
    let pid = loop {
        let pids: Option<serde_json::Value> = std::fs::read(dir.join("pids.json"))
            .ok()
            .and_then(|b| serde_json::from_slice(&b).ok());
        let flushed = std::fs::metadata(&recording).map_or(0, |m| m.len()) > 20_000;
        if let (Some(pid), true) = (pids.and_then(|p| p["recorder"].as_i64()), flushed) {
            break pid;
        }
        assert!(started.elapsed().as_secs() < 60, "no recorder running");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    // SAFETY: kill(2) on the recorder's pid, read from the run's pids.json.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGKILL) }, 0);
    let out = child.join().unwrap();
    assert!(out.status.success(), "{}", text(&out));
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap();
    assert!(summary["completed"].as_bool().unwrap(), "{summary}");
    let failure = summary["recorder_failure"].as_str().unwrap();
    assert!(failure.contains("signal 9"), "{summary}");
    // No summary at the end, but the chunks flushed before the kill read.
    let bytes = std::fs::read(&recording).unwrap();
    assert!(mcap::Summary::read(&bytes).is_err() || mcap::Summary::read(&bytes).unwrap().is_none());
    let recording = pvi::record::replay::read_recording(&recording).unwrap();
    assert!(recording.truncated);
    let states = recording.counts.get("/pvi/state").copied().unwrap_or(0);
    assert!(
        states > 0 && states < DECISIONS * TICKS_PER_DECISION,
        "{states}"
    );
}

#[test]
fn queueing_a_tick_allocates_nothing() {
    use pvi::ipc::{IpcConfig, TelemetryPublisher, TelemetryTick, TickSource};
    let config = IpcConfig::with_prefix(format!("pvi-rec-alloc-{}", std::process::id()));
    let publisher = TelemetryPublisher::new(&config, "alloc-telemetry", 64).unwrap();
    let (queued, allocs) = counting_alloc::count_allocs(|| {
        let mut queued = 0;
        for n in 0..1000u32 {
            let mut tick =
                TelemetryTick::new(&[1.0, 2.0, 3.0], &[1.0], &[0.5, 0.5], TickSource::Policy)
                    .unwrap();
            tick.tick = n;
            queued += u32::from(publisher.publish(&tick));
        }
        queued
    });
    assert!(queued > 0);
    assert_eq!(allocs, 0, "{allocs} allocations queueing 1000 ticks");
}
