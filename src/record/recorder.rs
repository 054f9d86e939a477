//! The recorder process (`pvi record`, or the fourth child of `pvi run`): subscribes to the
//! plant's telemetry, the transitions and the learner's models, and writes them to
//! `recording.mcap` in the run folder (topics and schemas in [`super::topics`]).
//!
//! The file is chunked and indexed (the `mcap` crate's writer, uncompressed); every
//! `record.flush_every_s` the current chunk is closed and the file flushed, so a recorder that
//! is killed leaves a file that readers open up to its last flush (without the summary at the
//! end, which only a clean stop writes). A folder that already holds a recording (a resumed
//! run, a second recorder) gets `recording-2.mcap`, `recording-3.mcap`…: a recording is never
//! overwritten.

use super::topics::{
    self, ActionMessage, ModelMessage, QueryMessage, StateMessage, TransitionMessage,
};
use super::RecordError;
use crate::ipc::messages::unix_time_ns;
use crate::ipc::{cleanup_stale_nodes, IpcNode, TelemetrySubscriber, TelemetryTick, TransitionMsg};
use crate::learn::RunConfig;
use crate::run_dir::{RunDir, RunFile};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// How often the recorder looks for new data.
const POLL: Duration = Duration::from_millis(5);
/// Target size of an MCAP chunk, bytes (a chunk also ends at every flush).
const CHUNK_BYTES: u64 = 256 * 1024;

/// What the recorder wrote (it prints the figures when it stops).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RecorderReport {
    /// The file written.
    pub file: PathBuf,
    /// Control ticks recorded (one `/pvi/state` and one `/pvi/action` message each).
    pub ticks: u64,
    /// Decisions recorded (`/pvi/query`).
    pub queries: u64,
    /// Transitions recorded.
    pub transitions: u64,
    /// Models recorded.
    pub models: u64,
    /// Ticks missing from the sequence the plant published (the recorder fell behind by more
    /// than its queue, `record.buffer_ticks`, or started late).
    pub ticks_missed: u64,
    /// Invalid ticks or transitions refused.
    pub invalid: u64,
}

/// The first free name among `recording.mcap`, `recording-2.mcap`, … in `run_dir`.
fn free_recording_path(run_dir: &RunDir) -> PathBuf {
    let first = run_dir.file(RunFile::Recording);
    if !first.exists() {
        return first;
    }
    (2u32..)
        .map(|n| run_dir.path().join(format!("recording-{n}.mcap")))
        .find(|p| !p.exists())
        .unwrap_or(first)
}

/// An MCAP writer with the recording's channels registered.
struct McapOut {
    writer: mcap::Writer<BufWriter<std::fs::File>>,
    channels: [u16; 5],
    sequence: u32,
    path: PathBuf,
}

impl McapOut {
    fn create(path: &Path, config: &RunConfig) -> Result<Self, RecordError> {
        let file = std::fs::File::create_new(path).map_err(|e| RecordError::io(path, e))?;
        let mcap_err = |e| RecordError::mcap(path, e);
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(concat!("pvi ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::new(file))
            .map_err(mcap_err)?;
        // The names of the vectors' entries: `state`, `next_state` (the learning state),
        // `action`, and which entries of the plant's `observation` form the learning state.
        let task = config.task();
        let mut metadata = BTreeMap::new();
        metadata.insert("task".to_string(), format!("{:?}", config.task.kind));
        metadata.insert("prefix".to_string(), config.stack.ipc.prefix.clone());
        metadata.insert("state_names".to_string(), task.state_names.join(","));
        metadata.insert("action_names".to_string(), task.action_names().join(","));
        let dims: Vec<String> = task.state_dims.iter().map(usize::to_string).collect();
        metadata.insert("state_observation_entries".to_string(), dims.join(","));
        let mut channels = [0u16; 5];
        for (slot, (topic, schema_name, schema)) in channels.iter_mut().zip(topics::schemas()) {
            let data = serde_json::to_vec(&schema).map_err(|e| RecordError::json(topic, e))?;
            let schema_id = writer
                .add_schema(schema_name, "jsonschema", &data)
                .map_err(mcap_err)?;
            *slot = writer
                .add_channel(schema_id, topic, "json", &metadata)
                .map_err(mcap_err)?;
        }
        Ok(Self {
            writer,
            channels,
            sequence: 0,
            path: path.to_path_buf(),
        })
    }

    /// Writes `message` on channel number `index` of [`topics::schemas`] at `log_time` (ns).
    fn write<T: Serialize>(
        &mut self,
        index: usize,
        log_time: u64,
        message: &T,
    ) -> Result<(), RecordError> {
        let data = serde_json::to_vec(message).map_err(|e| RecordError::json("message", e))?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id: self.channels[index],
            sequence: self.sequence,
            log_time,
            publish_time: log_time,
        };
        self.writer
            .write_to_known_channel(&header, &data)
            .map_err(|e| RecordError::mcap(&self.path, e))
    }

    /// Closes the current chunk and flushes the file.
    fn flush(&mut self) -> Result<(), RecordError> {
        self.writer
            .flush()
            .map_err(|e| RecordError::mcap(&self.path, e))
    }

    /// Writes the summary and the footer.
    fn finish(mut self) -> Result<(), RecordError> {
        self.writer
            .finish()
            .map_err(|e| RecordError::mcap(&self.path, e))?;
        use std::io::Write;
        let mut inner = self.writer.into_inner();
        inner.flush().map_err(|e| RecordError::io(&self.path, e))
    }
}

/// Records until `stop` is set, then drains what is queued and finishes the file.
pub fn run_recorder(
    config: &RunConfig,
    run_dir: &RunDir,
    stop: &AtomicBool,
) -> Result<RecorderReport, RecordError> {
    let ipc = &config.stack.ipc;
    cleanup_stale_nodes(ipc)?;
    let node = IpcNode::new(ipc, "recorder")?;
    let telemetry = TelemetrySubscriber::new(&node, config.record.buffer_ticks)?;
    let transitions = node.transition_subscriber()?;
    let models = node.model_subscriber()?;
    let path = free_recording_path(run_dir);
    let mut out = McapOut::create(&path, config)?;
    println!(
        "recorder: recording `{}` into {}",
        node.names().telemetry,
        path.display()
    );
    let mut report = RecorderReport {
        file: path.clone(),
        ..RecorderReport::default()
    };
    let flush_every = Duration::from_secs_f64(config.record.flush_every_s);
    let mut last_flush = Instant::now();
    let mut ticks: Vec<TelemetryTick> = Vec::with_capacity(config.record.buffer_ticks);
    let mut inbox: Vec<TransitionMsg> = Vec::with_capacity(1024);
    let mut last_model = 0u64;
    let mut next_tick: Option<(u32, u32)> = None;
    loop {
        // Read before the drain: data queued before a stop is still recorded.
        let stopping = stop.load(Ordering::Relaxed);
        ticks.clear();
        let (_, bad) = telemetry.drain(&mut ticks)?;
        report.invalid += bad as u64;
        for t in &ticks {
            if let Some((episode, tick)) = next_tick {
                if t.episode == episode && t.tick > tick {
                    report.ticks_missed += u64::from(t.tick - tick);
                }
            }
            next_tick = Some((t.episode, t.tick + 1));
            out.write(0, t.time_ns, &StateMessage::of(t))?;
            out.write(1, t.time_ns, &ActionMessage::of(t))?;
            report.ticks += 1;
            if t.is_decision() {
                out.write(2, t.time_ns, &QueryMessage::of(t))?;
                report.queries += 1;
            }
        }
        inbox.clear();
        let (_, bad) = transitions.drain_transitions(&mut inbox)?;
        report.invalid += bad as u64;
        for t in &inbox {
            out.write(3, unix_time_ns(), &TransitionMessage::of(t))?;
            report.transitions += 1;
        }
        // The episode events are the learner's business; their queue is emptied.
        while transitions.try_receive_episode_event()?.is_some() {}
        if let Some(sample) = models.try_receive_latest()? {
            let header = *sample.header();
            if header.version > last_model {
                last_model = header.version;
                match ModelMessage::new(&header, sample.body()) {
                    Some(message) => {
                        out.write(4, unix_time_ns(), &message)?;
                        report.models += 1;
                    }
                    None => eprintln!(
                        "recorder: model version {} is not JSON; not recorded",
                        header.version
                    ),
                }
            }
        }
        if stopping {
            break;
        }
        if last_flush.elapsed() >= flush_every {
            out.flush()?;
            last_flush = Instant::now();
        }
        std::thread::sleep(POLL);
    }
    out.finish()?;
    println!(
        "recorder: {} ticks, {} queries, {} transitions, {} models in {} ({} ticks missed)",
        report.ticks,
        report.queries,
        report.transitions,
        report.models,
        path.display(),
        report.ticks_missed
    );
    Ok(report)
}
