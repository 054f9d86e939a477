//! A durable, append-only log of transitions: framed, checksummed records after a header.
//!
//! File layout (little endian):
//! - header: `b"PVI-TLOG v1\n"` (12 bytes), `state_dim: u32`, `action_dim: u32`;
//! - records: `len: u32`, `fnv1a64(payload): u64`, `payload` (`len` bytes), where the payload is
//!   `episode: u32`, `step: u32` and then either the transition's `state`, `action` and
//!   `next_state` as f64s, or — for an episode-end marker, `step == u32::MAX` — `steps: u32`,
//!   the number of transitions the episode had.
//!
//! Each record is written with one `write` on a file opened for appending, so a crash leaves at
//! most a torn last record: [`read_log`] drops it and reports its size. Damage anywhere else
//! (a bad header, a bad record followed by more data) is an error naming the file and offset.

use super::transitions::Transitions;
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The magic line at the start of a log.
pub const MAGIC: &[u8; 12] = b"PVI-TLOG v1\n";
/// Bytes of the header.
pub const HEADER_LEN: usize = 20;
/// Bytes of a record's frame (length and checksum).
pub const FRAME_LEN: usize = 12;
/// The step value of an episode-end marker.
pub const END_MARK: u32 = u32::MAX;

/// Why a log could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// The file could not be opened, read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The header is missing or not a transitions log.
    #[error("{}: bad header at byte 0: {message}", path.display())]
    Header {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The log holds transitions of other dimensions.
    #[error(
        "{}: the log has state_dim {found_state}, action_dim {found_action}; expected {expected_state}, {expected_action}",
        path.display()
    )]
    Dims {
        /// The file.
        path: PathBuf,
        /// State dimension asked for.
        expected_state: usize,
        /// Action dimension asked for.
        expected_action: usize,
        /// State dimension in the file.
        found_state: usize,
        /// Action dimension in the file.
        found_action: usize,
    },
    /// A record before the last is damaged.
    #[error("{}: corrupt record at byte offset {offset}: {message}", path.display())]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Byte offset of the record's frame.
        offset: u64,
        /// What is wrong.
        message: String,
    },
}

impl LogError {
    /// The file the error is about.
    pub fn path(&self) -> &Path {
        match self {
            LogError::Io { path, .. }
            | LogError::Header { path, .. }
            | LogError::Dims { path, .. }
            | LogError::Corrupt { path, .. } => path,
        }
    }
}

/// 64-bit FNV-1a.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// What [`read_log`] found besides the transitions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogReadReport {
    /// Complete records read (transitions and episode-end markers).
    pub records: usize,
    /// Bytes of a torn last record that were dropped (0 if none).
    pub torn_tail_bytes: u64,
    /// Byte length of the valid part of the file (header and complete records).
    pub valid_len: u64,
    /// The step of each transition (parallel to the returned transitions).
    pub steps: Vec<u32>,
    /// Episode-end markers: (episode, transitions in the episode), in file order.
    pub episode_ends: Vec<(u32, u32)>,
}

fn header_bytes(ds: usize, da: usize) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..12].copy_from_slice(MAGIC);
    h[12..16].copy_from_slice(&(ds as u32).to_le_bytes());
    h[16..20].copy_from_slice(&(da as u32).to_le_bytes());
    h
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap_or_default())
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LogError + '_ {
    move |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Reads a log: its transitions and a report. The dimensions come from the header.
pub fn read_log(path: &Path) -> Result<(Transitions, LogReadReport), LogError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    parse(path, &bytes, None)
}

/// Reads a log and checks that its dimensions are `ds` and `da`.
pub fn read_log_with_dims(
    path: &Path,
    ds: usize,
    da: usize,
) -> Result<(Transitions, LogReadReport), LogError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    parse(path, &bytes, Some((ds, da)))
}

fn parse(
    path: &Path,
    bytes: &[u8],
    dims: Option<(usize, usize)>,
) -> Result<(Transitions, LogReadReport), LogError> {
    let header = |message: String| LogError::Header {
        path: path.to_path_buf(),
        message,
    };
    if bytes.len() < HEADER_LEN {
        return Err(header(format!(
            "{} bytes, shorter than the {HEADER_LEN}-byte header",
            bytes.len()
        )));
    }
    if &bytes[..12] != MAGIC {
        return Err(header("not a PVI-TLOG v1 file".into()));
    }
    let (ds, da) = (u32_at(bytes, 12) as usize, u32_at(bytes, 16) as usize);
    if ds == 0 || da == 0 || ds > 4096 || da > 4096 {
        return Err(header(format!("implausible dims {ds}, {da}")));
    }
    if let Some((eds, eda)) = dims {
        if (eds, eda) != (ds, da) {
            return Err(LogError::Dims {
                path: path.to_path_buf(),
                expected_state: eds,
                expected_action: eda,
                found_state: ds,
                found_action: da,
            });
        }
    }
    let transition_len = 8 + 8 * (2 * ds + da);
    let marker_len = 12;
    let mut data = Transitions::new(ds, da);
    let mut report = LogReadReport::default();
    let mut at = HEADER_LEN;
    let (mut s, mut a, mut n) = (vec![0.0; ds], vec![0.0; da], vec![0.0; ds]);
    let corrupt = |offset: usize, message: String| LogError::Corrupt {
        path: path.to_path_buf(),
        offset: offset as u64,
        message,
    };
    while at < bytes.len() {
        let rest = bytes.len() - at;
        if rest < 4 {
            break; // torn length field
        }
        let len = u32_at(bytes, at) as usize;
        if len != transition_len && len != marker_len {
            return Err(corrupt(
                at,
                format!("record length {len}, expected {transition_len} or {marker_len}"),
            ));
        }
        if rest < FRAME_LEN + len {
            break; // incomplete last record
        }
        let sum = u64::from_le_bytes(bytes[at + 4..at + 12].try_into().unwrap_or_default());
        let payload = &bytes[at + FRAME_LEN..at + FRAME_LEN + len];
        let last = at + FRAME_LEN + len == bytes.len();
        if fnv1a64(payload) != sum {
            if last {
                break; // torn (or damaged) last record
            }
            return Err(corrupt(at, "checksum mismatch".into()));
        }
        let (episode, step) = (u32_at(payload, 0), u32_at(payload, 4));
        if len == marker_len {
            if step != END_MARK {
                return Err(corrupt(at, format!("marker record with step {step}")));
            }
            report.episode_ends.push((episode, u32_at(payload, 8)));
        } else {
            let f = |i: usize| {
                f64::from_le_bytes(
                    payload[8 + 8 * i..16 + 8 * i]
                        .try_into()
                        .unwrap_or_default(),
                )
            };
            for (j, x) in s.iter_mut().enumerate() {
                *x = f(j);
            }
            for (j, x) in a.iter_mut().enumerate() {
                *x = f(ds + j);
            }
            for (j, x) in n.iter_mut().enumerate() {
                *x = f(ds + da + j);
            }
            data.push_in_episode(episode, &s, &a, &n)
                .map_err(|e| corrupt(at, e.to_string()))?;
            report.steps.push(step);
        }
        report.records += 1;
        at += FRAME_LEN + len;
    }
    report.valid_len = at as u64;
    report.torn_tail_bytes = (bytes.len() - at) as u64;
    Ok((data, report))
}

/// An open log, appending.
#[derive(Debug)]
pub struct TransitionLog {
    path: PathBuf,
    file: File,
    state_dim: usize,
    action_dim: usize,
    buf: Vec<u8>,
}

impl TransitionLog {
    /// Creates the log at `path`, or opens it for appending after checking its header and
    /// dimensions and cutting off a torn last record.
    pub fn create_or_append(path: &Path, ds: usize, da: usize) -> Result<Self, LogError> {
        let exists = std::fs::metadata(path)
            .map(|m| m.len() > 0)
            .unwrap_or(false);
        let file = if exists {
            let (_, report) = read_log_with_dims(path, ds, da)?;
            let file = OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(io(path))?;
            if report.torn_tail_bytes > 0 {
                file.set_len(report.valid_len).map_err(io(path))?;
            }
            file
        } else {
            let mut file = OpenOptions::new()
                .create(true)
                .truncate(true)
                .write(true)
                .open(path)
                .map_err(io(path))?;
            file.write_all(&header_bytes(ds, da)).map_err(io(path))?;
            file.sync_all().map_err(io(path))?;
            drop(file);
            OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(io(path))?
        };
        Ok(Self {
            path: path.to_path_buf(),
            file,
            state_dim: ds,
            action_dim: da,
            buf: Vec::with_capacity(FRAME_LEN + 8 + 8 * (2 * ds + da)),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn write_record(&mut self) -> Result<(), LogError> {
        let payload_len = self.buf.len() - FRAME_LEN;
        let sum = fnv1a64(&self.buf[FRAME_LEN..]);
        self.buf[..4].copy_from_slice(&(payload_len as u32).to_le_bytes());
        self.buf[4..12].copy_from_slice(&sum.to_le_bytes());
        let path = self.path.clone();
        self.file.write_all(&self.buf).map_err(io(&path))
    }

    /// Appends one transition (lengths must match the dims; values should be finite).
    pub fn append(
        &mut self,
        episode: u32,
        step: u32,
        s: &[f64],
        a: &[f64],
        next: &[f64],
    ) -> Result<(), LogError> {
        if s.len() != self.state_dim || a.len() != self.action_dim || next.len() != self.state_dim {
            return Err(LogError::Corrupt {
                path: self.path.clone(),
                offset: 0,
                message: format!(
                    "append: lengths {}, {}, {} do not match dims {}, {}",
                    s.len(),
                    a.len(),
                    next.len(),
                    self.state_dim,
                    self.action_dim
                ),
            });
        }
        self.buf.clear();
        self.buf.resize(FRAME_LEN, 0);
        self.buf.extend_from_slice(&episode.to_le_bytes());
        self.buf.extend_from_slice(&step.to_le_bytes());
        for x in s.iter().chain(a).chain(next) {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self.write_record()
    }

    /// Appends an episode-end marker: `episode` had `steps` transitions.
    pub fn append_episode_end(&mut self, episode: u32, steps: u32) -> Result<(), LogError> {
        self.buf.clear();
        self.buf.resize(FRAME_LEN, 0);
        self.buf.extend_from_slice(&episode.to_le_bytes());
        self.buf.extend_from_slice(&END_MARK.to_le_bytes());
        self.buf.extend_from_slice(&steps.to_le_bytes());
        self.write_record()
    }

    /// Flushes the records to the disk.
    pub fn sync(&mut self) -> Result<(), LogError> {
        let path = self.path.clone();
        self.file.sync_data().map_err(io(&path))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("pvi-log-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("t.log")
    }

    fn write_sample(path: &Path, n: u32) {
        let mut log = TransitionLog::create_or_append(path, 2, 1).unwrap();
        for i in 0..n {
            let x = i as f64;
            log.append(i / 3, i % 3, &[x, -x], &[0.5 * x], &[x + 1.0, 1e-300])
                .unwrap();
            if i % 3 == 2 {
                log.append_episode_end(i / 3, 3).unwrap();
            }
        }
        log.sync().unwrap();
    }

    #[test]
    fn round_trip_and_reopen_appends() {
        let path = scratch("round");
        write_sample(&path, 5);
        let (data, report) = read_log(&path).unwrap();
        assert_eq!(data.len(), 5);
        assert_eq!(report.records, 6);
        assert_eq!(report.torn_tail_bytes, 0);
        assert_eq!(report.steps, vec![0, 1, 2, 0, 1]);
        assert_eq!(report.episode_ends, vec![(0, 3)]);
        assert_eq!(data.state(4), &[4.0, -4.0]);
        assert_eq!(data.action(4), &[2.0]);
        assert_eq!(data.next_state(4), &[5.0, 1e-300]);
        assert_eq!(data.episode(4), 1);
        // Reopening appends after the existing records.
        let mut log = TransitionLog::create_or_append(&path, 2, 1).unwrap();
        log.append(1, 2, &[9.0, 9.0], &[9.0], &[9.0, 9.0]).unwrap();
        drop(log);
        let (data, _) = read_log(&path).unwrap();
        assert_eq!(data.len(), 6);
        assert_eq!(data.state(5), &[9.0, 9.0]);
        // Other dims are refused.
        let err = TransitionLog::create_or_append(&path, 3, 1).unwrap_err();
        assert!(matches!(err, LogError::Dims { .. }), "{err}");
    }

    #[test]
    fn a_torn_last_record_is_dropped_at_every_cut() {
        let path = scratch("torn");
        write_sample(&path, 4);
        let full = std::fs::read(&path).unwrap();
        let record = FRAME_LEN + 8 + 8 * 5;
        let last_start = full.len() - record;
        let (_, before) = read_log(&path).unwrap();
        assert_eq!(before.records, 5);
        for cut in last_start..full.len() {
            std::fs::write(&path, &full[..cut]).unwrap();
            let (data, report) = read_log(&path).unwrap();
            assert_eq!(data.len(), 3, "cut at {cut}");
            assert_eq!(report.records, 4, "cut at {cut}");
            assert_eq!(report.torn_tail_bytes, (cut - last_start) as u64);
            assert_eq!(report.valid_len, last_start as u64);
        }
        // A damaged checksum of the last record is a torn tail too.
        let mut bad = full.clone();
        let n = bad.len();
        bad[n - 1] ^= 0x40;
        std::fs::write(&path, &bad).unwrap();
        let (data, report) = read_log(&path).unwrap();
        assert_eq!((data.len(), report.torn_tail_bytes), (3, record as u64));
        // Reopening cuts the torn tail off, so new records follow the good ones.
        std::fs::write(&path, &full[..full.len() - 7]).unwrap();
        let mut log = TransitionLog::create_or_append(&path, 2, 1).unwrap();
        log.append(7, 0, &[1.0, 1.0], &[1.0], &[1.0, 1.0]).unwrap();
        drop(log);
        let (data, report) = read_log(&path).unwrap();
        assert_eq!((data.len(), report.torn_tail_bytes), (4, 0));
        assert_eq!(data.episode(3), 7);
    }

    #[test]
    fn damage_in_the_middle_or_header_is_an_error_naming_the_offset() {
        let path = scratch("middle");
        write_sample(&path, 4);
        let full = std::fs::read(&path).unwrap();
        let record = FRAME_LEN + 8 + 8 * 5;
        // Every byte of the second record (offset HEADER_LEN + record).
        let second = HEADER_LEN + record;
        for i in second..second + record {
            let mut bad = full.clone();
            bad[i] ^= 0x01;
            std::fs::write(&path, &bad).unwrap();
            let err = read_log(&path).unwrap_err();
            let text = err.to_string();
            assert!(
                matches!(err, LogError::Corrupt { offset, .. } if offset == second as u64),
                "byte {i}: {text}"
            );
            assert!(text.contains(&format!("byte offset {second}")), "{text}");
            assert!(text.contains("t.log"), "{text}");
        }
        let mut bad = full.clone();
        bad[3] = b'X';
        std::fs::write(&path, &bad).unwrap();
        let err = read_log(&path).unwrap_err();
        assert!(matches!(err, LogError::Header { .. }), "{err}");
        std::fs::write(&path, &full[..10]).unwrap();
        assert!(matches!(
            read_log(&path).unwrap_err(),
            LogError::Header { .. }
        ));
    }
}
