//! The run log: every message the coordinator handled, in the order it handled them,
//! appended to `runs/<name>/messages.log`; and the replay that rebuilds the global map
//! from it.
//!
//! ## Format
//! A file header `FLEETLOG` + format byte, then records:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | body length, little endian |
//! | 8 | FNV-1a 64 checksum of the body |
//! | 1 | disposition: 0 received, 1 applied to the map, 2 rejected, 3 published by the coordinator |
//! | 8 | fleet clock of the coordinator when handled, µs |
//! | 2 | key length |
//! | k | key (UTF-8) |
//! | rest | the payload bytes exactly as received; for a rejected input only a summary (size, FNV-1a hash, reason), so junk cannot fill the disk |
//!
//! Each record is written with a single `write` call on an unbuffered file, so a killed
//! process leaves every record it finished; a reader stops at the first short or
//! checksum-failing record and says so (the tail is the record being written).

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"FLEETLOG";
const FORMAT: u8 = 1;
/// File name inside a run folder.
pub const LOG_FILE: &str = "messages.log";
/// Largest record body accepted by the reader (a bound on what a corrupt length can ask).
const MAX_BODY: usize = 4 * 1024 * 1024;

/// What the coordinator did with a recorded message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Disposition {
    /// Received and used for bookkeeping only (status, poses, scans).
    Received = 0,
    /// Changed the map (a merged local map, a reset).
    Applied = 1,
    /// Dropped (undecodable, invalid, unknown robot, …).
    Rejected = 2,
    /// Published by the coordinator itself (global maps, targets).
    Published = 3,
}

impl Disposition {
    fn from_byte(b: u8) -> Option<Self> {
        [Self::Received, Self::Applied, Self::Rejected, Self::Published]
            .into_iter()
            .find(|d| *d as u8 == b)
    }
}

/// One record.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    /// What happened to it.
    pub disposition: Disposition,
    /// Coordinator clock, µs.
    pub t_micros: u64,
    /// Zenoh key.
    pub key: String,
    /// Payload as received.
    pub payload: Vec<u8>,
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes
        .iter()
        .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// What a rejected input is recorded as: its size, hash and reason, never its body (a
/// flood of 8 MiB junk must not fill the disk).
pub fn rejected_summary(payload_len: usize, payload: &[u8], reason: &str) -> Vec<u8> {
    format!("rejected {payload_len} bytes, fnv1a {:016x}: {reason}", fnv1a(payload)).into_bytes()
}

/// Appends records to a run's log.
#[derive(Debug)]
pub struct RunLog {
    file: File,
    path: PathBuf,
    records: u64,
    bytes: u64,
}

impl RunLog {
    /// Opens (creating the folder) `dir/messages.log` for appending; an existing log is
    /// continued, never truncated.
    pub fn open(dir: &Path) -> io::Result<Self> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(LOG_FILE);
        let mut file = OpenOptions::new().create(true).append(true).read(true).open(&path)?;
        let len = file.metadata()?.len();
        if len > 0 {
            // Continue after the last complete record: a tail torn by a crash would hide
            // every record appended after it.
            let contents = read_log(&path).map_err(|e| io::Error::other(e.to_string()))?;
            if contents.torn_tail_bytes > 0 {
                file.set_len(len - contents.torn_tail_bytes as u64)?;
            }
        }
        if len == 0 {
            let mut header = MAGIC.to_vec();
            header.push(FORMAT);
            file.write_all(&header)?;
        }
        Ok(Self { file, path, records: 0, bytes: 0 })
    }

    /// The log file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records and bytes written by this handle.
    pub fn written(&self) -> (u64, u64) {
        (self.records, self.bytes)
    }

    /// Appends one record (one `write`).
    pub fn append(
        &mut self,
        disposition: Disposition,
        t_micros: u64,
        key: &str,
        payload: &[u8],
    ) -> io::Result<()> {
        let key_len = u16::try_from(key.len())
            .map_err(|_| io::Error::other("key longer than 65535 bytes"))?;
        let mut body = Vec::with_capacity(11 + key.len() + payload.len());
        body.push(disposition as u8);
        body.extend_from_slice(&t_micros.to_le_bytes());
        body.extend_from_slice(&key_len.to_le_bytes());
        body.extend_from_slice(key.as_bytes());
        body.extend_from_slice(payload);
        let len = u32::try_from(body.len()).map_err(|_| io::Error::other("record too large"))?;
        let mut record = Vec::with_capacity(12 + body.len());
        record.extend_from_slice(&len.to_le_bytes());
        record.extend_from_slice(&fnv1a(&body).to_le_bytes());
        record.extend_from_slice(&body);
        self.file.write_all(&record)?;
        self.records += 1;
        self.bytes += record.len() as u64;
        Ok(())
    }
}

/// A whole log read back.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    /// Complete records, in order.
    pub records: Vec<Record>,
    /// Bytes after the last complete record (a record cut by a crash, or corruption).
    pub torn_tail_bytes: usize,
}

/// Why a log cannot be read at all.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// I/O.
    #[error("{path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: io::Error,
    },
    /// Not a fleet run log.
    #[error("{0}: not a fleet run log (bad header)")]
    NotALog(PathBuf),
}

/// Reads `dir/messages.log` (or `dir` itself when it is a file).
pub fn read_log(dir: &Path) -> Result<LogContents, LogError> {
    let path = if dir.is_dir() { dir.join(LOG_FILE) } else { dir.to_path_buf() };
    let mut bytes = Vec::new();
    File::open(&path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| LogError::Io { path: path.clone(), source })?;
    if bytes.len() < 9 || &bytes[..8] != MAGIC || bytes[8] != FORMAT {
        return Err(LogError::NotALog(path));
    }
    let mut at = 9;
    let mut out = LogContents::default();
    while at < bytes.len() {
        let Some(record) = parse_record(&bytes[at..]) else {
            out.torn_tail_bytes = bytes.len() - at;
            break;
        };
        at += record.1;
        out.records.push(record.0);
    }
    Ok(out)
}

fn parse_record(b: &[u8]) -> Option<(Record, usize)> {
    let len = u32::from_le_bytes(b.get(..4)?.try_into().ok()?) as usize;
    if !(11..=MAX_BODY).contains(&len) {
        return None;
    }
    let sum = u64::from_le_bytes(b.get(4..12)?.try_into().ok()?);
    let body = b.get(12..12 + len)?;
    if fnv1a(body) != sum {
        return None;
    }
    let disposition = Disposition::from_byte(body[0])?;
    let t_micros = u64::from_le_bytes(body[1..9].try_into().ok()?);
    let key_len = u16::from_le_bytes(body[9..11].try_into().ok()?) as usize;
    let key = std::str::from_utf8(body.get(11..11 + key_len)?).ok()?.to_string();
    let payload = body[11 + key_len..].to_vec();
    Some((Record { disposition, t_micros, key, payload }, 12 + len))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_and_a_torn_tail_is_cut_off() {
        let dir = std::env::temp_dir().join(format!("fleet-log-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let keys = protocol::keys::KeySpace::default();
        use protocol::{RobotId, keys::Topic};
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Applied, 5, &keys.key(Topic::LocalMap(RobotId(1))), &[1, 2, 3])
            .unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Rejected, 6, &keys.key(Topic::Scan(RobotId(1))), b"garbage")
            .unwrap_or_else(|e| panic!("{e}"));
        drop(log);
        // A crash in the middle of a record.
        let mut f = OpenOptions::new()
            .append(true)
            .open(dir.join(LOG_FILE))
            .unwrap_or_else(|e| panic!("{e}"));
        f.write_all(&[40, 0, 0, 0, 1, 2, 3]).unwrap_or_else(|e| panic!("{e}"));
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.records.len(), 2);
        assert_eq!(back.records[0].payload, vec![1, 2, 3]);
        assert_eq!(back.records[1].disposition, Disposition::Rejected);
        assert_eq!(back.torn_tail_bytes, 7);
        // Reopening continues the log.
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Received, 7, "k", &[]).unwrap_or_else(|e| panic!("{e}"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// What a replay rebuilt.
#[derive(Debug, Clone, PartialEq)]
pub struct Replay {
    /// Records in the log.
    pub records: usize,
    /// Local maps merged again.
    pub merged: usize,
    /// Resets applied.
    pub resets: usize,
    /// The rebuilt map.
    pub map: shared_map::SafeRegion,
    /// Area of the last global map the coordinator published, m² (to compare with).
    pub recorded_area_m2: Option<f64>,
    /// Bytes cut off the end (a crash mid-record).
    pub torn_tail_bytes: usize,
}

/// Rebuilds the global map from a run log without robots: every local map the coordinator
/// merged (and every reset it applied) is applied again, in the logged order.
pub fn replay(
    dir: &Path,
    keys: &protocol::keys::KeySpace,
    cfg: crate::CoordinatorConfig,
) -> Result<Replay, LogError> {
    use protocol::keys::Topic;
    let log = read_log(dir)?;
    let mut core = crate::Coordinator::new(cfg);
    let (mut merged, mut resets, mut recorded) = (0, 0, None);
    for r in &log.records {
        let topic = keys.parse(&r.key);
        #[allow(clippy::cast_precision_loss)]
        let t = r.t_micros as f64 / 1e6;
        match (r.disposition, topic) {
            (Disposition::Applied, Some(Topic::LocalMap(robot))) => {
                let Ok(local) = protocol::codec::decode::<protocol::LocalMap>(&r.payload) else {
                    continue;
                };
                let Ok(region) = agent::wire::region_from_wire(&local.polygons) else { continue };
                let at = agent::wire::pose_from_wire(local.pose).position;
                core.integrate_region(robot, &region, at, t);
                merged += 1;
            }
            (Disposition::Applied, Some(Topic::Control)) => {
                core.reset();
                resets += 1;
            }
            (Disposition::Published, Some(Topic::GlobalMap)) => {
                if let Ok(map) = protocol::codec::decode::<protocol::GlobalMap>(&r.payload) {
                    recorded = Some(f64::from(map.area_m2));
                }
            }
            _ => {}
        }
    }
    Ok(Replay {
        records: log.records.len(),
        merged,
        resets,
        map: core.map().clone(),
        recorded_area_m2: recorded,
        torn_tail_bytes: log.torn_tail_bytes,
    })
}
