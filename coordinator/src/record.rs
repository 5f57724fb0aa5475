//! The run log: every message the coordinator handled, in the order it handled them, and
//! every other change to its state ([`crate::journal`]), appended to
//! `runs/<name>/messages.log`; and the replay that rebuilds the whole state from it.
//!
//! ## Format
//! A file header `FLEETLOG` + format byte (2), then records:
//!
//! | bytes | field |
//! |---|---|
//! | 4 | record marker `FREC` |
//! | 4 | body length, little endian |
//! | 8 | FNV-1a 64 checksum of the body |
//! | 1 | disposition: 0 received, 1 applied to the map, 2 rejected, 3 published by the coordinator, 4 journal (a change that is not a message; key `journal`, body JSON) |
//! | 8 | fleet clock of the coordinator when handled, µs |
//! | 2 | key length |
//! | k | key (UTF-8) |
//! | rest | the payload bytes exactly as received; for a rejected input only a summary (size, FNV-1a hash, reason), so junk cannot fill the disk |
//!
//! Each record is written with a single `write` call on an unbuffered file, so a killed
//! process leaves every record it finished. A record that fails its checksum (a flipped
//! bit, a length a crash or a bad disk made nonsense of) is **skipped**, not the end: the
//! reader looks for the next marker whose record checks out and goes on, counting what it
//! skipped. Only bytes after the last good record are a torn tail (the record being
//! written when the process died); reopening the log cuts exactly those. The writer never
//! writes a body the reader would refuse (over 4 MiB). Format 1 (no markers, from older
//! builds) is still read, stopping at its first bad record; a log of another format is
//! moved aside when reopened, never appended to.

use crate::journal::{Change, JournalEvent, Lineage};
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"FLEETLOG";
const FORMAT: u8 = 2;
/// Format 1: records without markers.
const FORMAT_1: u8 = 1;
/// Start of every record (format 2).
const MARKER: &[u8; 4] = b"FREC";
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
    /// A change to the state that is not a message ([`crate::journal::JournalEvent`]).
    Journal = 4,
}

/// The key of journal records.
pub const JOURNAL_KEY: &str = "journal";

impl Disposition {
    fn from_byte(b: u8) -> Option<Self> {
        [Self::Received, Self::Applied, Self::Rejected, Self::Published, Self::Journal]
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
    /// File length after the last complete record.
    len: u64,
    records: u64,
    bytes: u64,
}

impl RunLog {
    /// Opens (creating the folder) `dir/messages.log` for appending; an existing log is
    /// continued, never truncated.
    pub fn open(dir: &Path) -> io::Result<Self> {
        Self::open_reading(dir).map(|(log, _)| log)
    }

    /// [`RunLog::open`], also returning what the log held (`None`: a new log).
    pub fn open_reading(dir: &Path) -> io::Result<(Self, Option<LogContents>)> {
        std::fs::create_dir_all(dir)?;
        let path = dir.join(LOG_FILE);
        // Read once: to check the format, and to find where the last good record ends.
        let mut existing = if path.exists() { Some(read_log(&path)) } else { None };
        if existing.as_ref().is_some_and(|c| !matches!(c, Ok(c) if c.format == FORMAT)) {
            // Another format (or not a log): keep it, start a new one.
            let aside = dir.join(format!("{LOG_FILE}.old-{}", std::process::id()));
            std::fs::rename(&path, &aside)?;
            tracing::warn!(moved_to = %aside.display(), "run log of another format moved aside");
            existing = None;
        }
        let mut file = OpenOptions::new().create(true).append(true).read(true).open(&path)?;
        let len = file.metadata()?.len();
        let held = match existing {
            // Continue after the last good record: a tail torn by a crash would hide every
            // record appended after it.
            Some(Ok(contents)) if len > 0 => {
                if contents.torn_tail_bytes > 0 {
                    file.set_len(len - contents.torn_tail_bytes as u64)?;
                }
                Some(contents)
            }
            _ => {
                let mut header = MAGIC.to_vec();
                header.push(FORMAT);
                file.write_all(&header)?;
                None
            }
        };
        let len = file.metadata()?.len();
        Ok((Self { file, path, len, records: 0, bytes: 0 }, held))
    }

    /// Flushes the log to the disk (`fsync`): records written so far survive a power cut.
    pub fn sync(&self) -> io::Result<()> {
        self.file.sync_data()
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
        let record = encode_record(disposition, t_micros, key, payload)?;
        if let Err(e) = self.file.write_all(&record) {
            // Half a record (a full disk) is cut off again, so the next one follows the
            // last complete record, and no payload bytes are left for the reader to
            // resynchronise inside.
            let _ = self.file.set_len(self.len);
            return Err(e);
        }
        self.len += record.len() as u64;
        self.records += 1;
        self.bytes += record.len() as u64;
        Ok(())
    }
}

/// One record as written: marker, length, checksum, body.
fn encode_record(
    disposition: Disposition,
    t_micros: u64,
    key: &str,
    payload: &[u8],
) -> io::Result<Vec<u8>> {
    let key_len =
        u16::try_from(key.len()).map_err(|_| io::Error::other("key longer than 65535 bytes"))?;
    let mut body = Vec::with_capacity(11 + key.len() + payload.len());
    body.push(disposition as u8);
    body.extend_from_slice(&t_micros.to_le_bytes());
    body.extend_from_slice(&key_len.to_le_bytes());
    body.extend_from_slice(key.as_bytes());
    body.extend_from_slice(payload);
    if body.len() > MAX_BODY {
        return Err(io::Error::other(format!(
            "record of {} bytes is over the {MAX_BODY}-byte limit",
            body.len()
        )));
    }
    let len = u32::try_from(body.len()).map_err(|_| io::Error::other("record too large"))?;
    let mut record = Vec::with_capacity(16 + body.len());
    record.extend_from_slice(MARKER);
    record.extend_from_slice(&len.to_le_bytes());
    record.extend_from_slice(&fnv1a(&body).to_le_bytes());
    record.extend_from_slice(&body);
    Ok(record)
}

/// A whole log read back.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    /// The file's format byte.
    pub format: u8,
    /// Good records, in order.
    pub records: Vec<Record>,
    /// Bad stretches skipped between good records.
    pub skipped_records: usize,
    /// Bytes in them.
    pub skipped_bytes: usize,
    /// Bytes after the last good record (a record cut by a crash).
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
    if bytes.len() < 9 || &bytes[..8] != MAGIC || !matches!(bytes[8], FORMAT | FORMAT_1) {
        return Err(LogError::NotALog(path));
    }
    let format = bytes[8];
    let mut at = 9;
    let mut out = LogContents { format, ..LogContents::default() };
    if format == FORMAT_1 {
        while at < bytes.len() {
            let Some(record) = parse_body(&bytes[at..]) else {
                out.torn_tail_bytes = bytes.len() - at;
                break;
            };
            at += record.1;
            out.records.push(record.0);
        }
        return Ok(out);
    }
    while at < bytes.len() {
        if let Some((record, used)) =
            bytes[at..].strip_prefix(MARKER.as_slice()).and_then(parse_body)
        {
            out.records.push(record);
            at += MARKER.len() + used;
            continue;
        }
        // Bad here: the next marker whose record checks out, if any.
        let next = (at + 1..bytes.len()).find(|&i| {
            bytes[i..].starts_with(MARKER) && parse_body(&bytes[i + MARKER.len()..]).is_some()
        });
        match next {
            Some(i) => {
                out.skipped_records += 1;
                out.skipped_bytes += i - at;
                at = i;
            }
            None => {
                out.torn_tail_bytes = bytes.len() - at;
                break;
            }
        }
    }
    Ok(out)
}

/// One record after its marker: length, checksum, body. `None` when it does not check out.
fn parse_body(b: &[u8]) -> Option<(Record, usize)> {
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

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fleet-log-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    fn raw_append(dir: &Path, bytes: &[u8]) {
        let mut f = OpenOptions::new()
            .append(true)
            .open(dir.join(LOG_FILE))
            .unwrap_or_else(|e| panic!("{e}"));
        f.write_all(bytes).unwrap_or_else(|e| panic!("{e}"));
    }

    #[test]
    fn replay_compares_the_rebuilt_map_with_the_published_one_vertex_for_vertex() {
        use protocol::codec::encode;
        use protocol::{NodeInfo, RobotId, fixtures, keys::Topic};
        let keys = protocol::keys::KeySpace::default();
        let cfg = || {
            crate::CoordinatorConfig::for_sensor(crate::Strategy::Nbv, 2.0, None)
                .unwrap_or_else(|e| panic!("{e:?}"))
        };
        // What the coordinator would publish after merging the fixture's local map.
        let local = fixtures::local_map();
        let mut live = crate::Coordinator::new(cfg());
        let (region, at) = map_wire::local_map_from_wire(&local).unwrap_or_else(|e| panic!("{e}"));
        live.integrate_region(RobotId(2), &region, at.position, 0.002);
        let published = protocol::GlobalMap {
            version: live.map_version(),
            polygons: map_wire::region_to_wire(live.map()),
            ..fixtures::global_map()
        };
        let info = |run_id| NodeInfo { run_id, ..fixtures::node_info() };
        let write = |name: &str, map: &protocol::GlobalMap, runs: &[u64]| {
            let dir = temp_dir(name);
            let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            let mut put = |d, key: String, bytes: Vec<u8>| {
                log.append(d, 1, &key, &bytes).unwrap_or_else(|e| panic!("{e}"));
            };
            for &run in runs {
                let bytes = encode(&info(run)).unwrap_or_else(|e| panic!("{e}"));
                put(Disposition::Published, keys.key(Topic::CoordinatorInfo), bytes);
            }
            let bytes = encode(&local).unwrap_or_else(|e| panic!("{e}"));
            put(Disposition::Applied, keys.key(Topic::LocalMap(RobotId(2))), bytes);
            let bytes = encode(map).unwrap_or_else(|e| panic!("{e}"));
            put(Disposition::Published, keys.key(Topic::GlobalMap), bytes);
            drop(log);
            let r = replay(&dir, &keys, cfg()).unwrap_or_else(|e| panic!("{e}"));
            let _ = std::fs::remove_dir_all(&dir);
            r
        };
        let same = write("exact-same", &published, &[7]);
        assert_eq!((same.exact, same.coordinator_runs, same.merged), (Some(true), 1, 1));
        // One vertex moved by a millimetre: not the same map, whatever the area says.
        let mut moved = published.clone();
        moved.polygons[0].outer.vertices[0].x_m += 0.001;
        let differs = write("exact-moved", &moved, &[7, 7]);
        assert_eq!((differs.exact, differs.coordinator_runs), (Some(false), 1));
        // A log spanning a restart (two coordinator processes) is told apart.
        let restarted = write("exact-restart", &moved, &[7, 8]);
        assert_eq!(restarted.coordinator_runs, 2);
        // The last map published is older than the merges logged (its record was lost):
        // nothing to compare with, rather than "differs".
        let older = protocol::GlobalMap { version: published.version - 1, ..published.clone() };
        let lost = write("exact-lost", &older, &[7]);
        assert_eq!(lost.exact, None);
    }

    #[test]
    fn replay_counts_a_plan_id_published_for_two_different_plans() {
        use protocol::{RobotId, fixtures, keys::Topic};
        let keys = protocol::keys::KeySpace::default();
        let dir = temp_dir("reused");
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        let key = keys.key(Topic::Target(RobotId(2)));
        let plan = fixtures::target_assignment();
        let mut other = plan.clone();
        other.target.x_m += 1.0;
        let mut later = plan.clone();
        later.plan_id += 1;
        // The same plan re-sent is fine; the same id for another plan is not.
        for p in [&plan, &plan, &later, &other] {
            let bytes = protocol::codec::encode(p).unwrap_or_else(|e| panic!("{e}"));
            log.append(Disposition::Published, 1, &key, &bytes).unwrap_or_else(|e| panic!("{e}"));
        }
        drop(log);
        let cfg = crate::CoordinatorConfig::for_sensor(crate::Strategy::Nbv, 2.0, None)
            .unwrap_or_else(|e| panic!("{e:?}"));
        let r = replay(&dir, &keys, cfg).unwrap_or_else(|e| panic!("{e}"));
        let _ = std::fs::remove_dir_all(&dir);
        assert_eq!((r.plans, r.reused_plan_ids), (2, 1));
    }

    #[test]
    fn records_round_trip_and_a_torn_tail_is_cut_off() {
        let dir = temp_dir("torn");
        let keys = protocol::keys::KeySpace::default();
        use protocol::{RobotId, keys::Topic};
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Applied, 5, &keys.key(Topic::LocalMap(RobotId(1))), &[1, 2, 3])
            .unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Rejected, 6, &keys.key(Topic::Scan(RobotId(1))), b"garbage")
            .unwrap_or_else(|e| panic!("{e}"));
        drop(log);
        // A crash in the middle of a record.
        raw_append(&dir, b"FREC\x28\x00\x00\x00\x01\x02\x03");
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.records.len(), 2);
        assert_eq!(back.records[0].payload, vec![1, 2, 3]);
        assert_eq!(back.records[1].disposition, Disposition::Rejected);
        assert_eq!((back.torn_tail_bytes, back.skipped_records), (11, 0));
        // Reopening cuts the torn tail and continues the log.
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Received, 7, "k", &[]).unwrap_or_else(|e| panic!("{e}"));
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((back.records.len(), back.torn_tail_bytes), (3, 0));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_bad_record_is_skipped_and_later_records_are_kept() {
        let dir = temp_dir("skip");
        drop(RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}")));
        let rec = |t: u64, key: &str| {
            encode_record(Disposition::Applied, t, key, &[7; 100]).unwrap_or_else(|e| panic!("{e}"))
        };
        // A good record; 5 MiB of junk that starts like a record (marker, a length over
        // the limit); a record with one flipped bit; good records again.
        let mut junk = b"FREC".to_vec();
        junk.extend_from_slice(&(5u32 << 20).to_le_bytes());
        junk.resize(5 << 20, 0xAB);
        let mut damaged = rec(3, "c");
        damaged[60] ^= 0x10;
        for part in [rec(1, "a"), junk, rec(2, "b"), damaged, rec(4, "d")] {
            raw_append(&dir, &part);
        }
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        let keys: Vec<&str> = back.records.iter().map(|r| r.key.as_str()).collect();
        assert_eq!(keys, ["a", "b", "d"], "junk and damage are skipped, not the end of the log");
        assert_eq!((back.skipped_records, back.torn_tail_bytes), (2, 0));
        assert_eq!(back.skipped_bytes, (5 << 20) + 128);
        // Reopening cuts nothing good; appending goes on.
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        log.append(Disposition::Applied, 5, "e", &[]).unwrap_or_else(|e| panic!("{e}"));
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.records.len(), 4);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A log that starts from a whole state (`Control::StartRun`'s `Base`) replays to the
    /// state the coordinator recorded at its checkpoint; one observation changed in the
    /// log, and the checkpoint no longer matches.
    #[test]
    fn a_log_from_a_base_state_replays_to_its_checkpoint_and_a_changed_event_does_not() {
        use crate::journal::{Change, JournalEvent};
        use protocol::RobotId;
        let cfg = || {
            crate::CoordinatorConfig::for_sensor(crate::Strategy::Nbv, 2.0, Some(0.08))
                .unwrap_or_else(|e| panic!("{e:?}"))
        };
        let obs = |x: f64, waiting: bool| JournalEvent::Observe {
            robot: RobotId(1),
            obs: crate::RobotObservation {
                pose: shared_map::Pose2::new(x, 0.5, 0.0),
                waiting,
                stuck: false,
            },
        };
        // The live side: some state, then the events the new log holds.
        let mut live = crate::Driver::new(crate::Coordinator::new(cfg()).with_plan_epoch(4));
        live.apply(&Change::Event(obs(0.3, false)));
        let base = JournalEvent::Base {
            state: Box::new(live.core.snapshot(1.0).unwrap_or_else(|| unreachable!("NBV"))),
            range_max_m: 2.0,
            robot_radius_m: 0.08,
        };
        let events = [base, obs(0.6, true), JournalEvent::Round { t_s: 40.0, seed: 9 }];
        for e in &events[1..] {
            live.apply(&Change::Event(e.clone()));
        }
        let checkpoint = JournalEvent::Checkpoint { changes: 3, digest: live.core.state_digest() };
        let write = |name: &str, events: &[JournalEvent]| {
            let dir = temp_dir(name);
            let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
            for e in events.iter().chain([&checkpoint]) {
                log.append(Disposition::Journal, 1, JOURNAL_KEY, &e.to_bytes())
                    .unwrap_or_else(|e| panic!("{e}"));
            }
            drop(log);
            let keys = protocol::keys::KeySpace::default();
            let r = replay(&dir, &keys, cfg()).unwrap_or_else(|e| panic!("{e}"));
            let _ = std::fs::remove_dir_all(&dir);
            r
        };
        let same = write("base-same", &events);
        assert_eq!((same.checkpoints, same.checkpoints_matched, same.changes), (1, 1, 3));
        assert!(!same.lineage_broken);
        let mut changed = events.clone();
        changed[1] = obs(0.9, true);
        let differs = write("base-changed", &changed);
        assert_eq!((differs.checkpoints, differs.checkpoints_matched), (1, 0));
    }

    #[test]
    fn the_writer_refuses_what_the_reader_would_skip() {
        let dir = temp_dir("big");
        let mut log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        let err = log.append(Disposition::Received, 1, "k", &vec![0; MAX_BODY]).unwrap_err();
        assert!(err.to_string().contains("limit"), "{err}");
        log.append(Disposition::Received, 2, "k", &[1]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read_log(&dir).unwrap_or_else(|e| panic!("{e}")).records.len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_format_1_log_is_read_and_moved_aside_when_reopened() {
        let dir = temp_dir("v1");
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut bytes = MAGIC.to_vec();
        bytes.push(FORMAT_1);
        let body = [&[0u8][..], &9u64.to_le_bytes(), &1u16.to_le_bytes(), b"k", &[7]].concat();
        bytes.extend_from_slice(&u32::try_from(body.len()).unwrap_or(0).to_le_bytes());
        bytes.extend_from_slice(&fnv1a(&body).to_le_bytes());
        bytes.extend_from_slice(&body);
        std::fs::write(dir.join(LOG_FILE), &bytes).unwrap_or_else(|e| panic!("{e}"));
        let back = read_log(&dir).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            (back.format, back.records.len(), back.records[0].payload.clone()),
            (1, 1, vec![7])
        );
        let log = RunLog::open(&dir).unwrap_or_else(|e| panic!("{e}"));
        drop(log);
        assert_eq!(read_log(&dir).unwrap_or_else(|e| panic!("{e}")).format, FORMAT);
        let aside = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{e}"))
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with("messages.log.old-"))
            .count();
        assert_eq!(aside, 1);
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
    /// Changes applied in all (merges, resets, journal events).
    pub changes: usize,
    /// The rebuilt map.
    pub map: shared_map::SafeRegion,
    /// Area of the last global map the coordinator published, m² (to compare with).
    pub recorded_area_m2: Option<f64>,
    /// Whether the rebuilt map, as sent on the wire, is the last published map vertex for
    /// vertex and label for label (`None`: no map was published).
    pub exact: Option<bool>,
    /// Snapshots the coordinator recorded a state digest for, and how many of them the
    /// rebuilt state matched at the same change (map, assignments, view memory, plan
    /// ids, counters). Zero for logs of builds before the journal.
    pub checkpoints: usize,
    /// See `checkpoints`.
    pub checkpoints_matched: usize,
    /// Set when the log cannot rebuild the state alone (a log write failed, a resume of
    /// an older build that did not re-apply what its snapshot missed): checkpoints after
    /// it are not compared, and the map only by area.
    pub lineage_broken: bool,
    /// Digest of the rebuilt state ([`crate::Coordinator::state_digest`]).
    pub state_digest: u64,
    /// Coordinator processes that announced themselves in the log.
    pub coordinator_runs: usize,
    /// Plans published (a re-send of the same plan counted once).
    pub plans: usize,
    /// Plan ids published twice for different plans (a robot takes each id once, so the
    /// second would be dropped as a duplicate): must be zero, across restarts too.
    pub reused_plan_ids: usize,
    /// Bytes cut off the end (a crash mid-record).
    pub torn_tail_bytes: usize,
    /// Bad records skipped on the way.
    pub skipped_records: usize,
}

/// The change a record made to the coordinator's state: `Ok(None)` for records that made
/// none, `Err` for an applied record that no longer decodes (the lineage is broken there).
fn change_of(r: &Record, keys: &protocol::keys::KeySpace) -> Result<Option<Change>, ()> {
    use protocol::keys::Topic;
    match r.disposition {
        Disposition::Applied => match keys.parse(&r.key) {
            Some(Topic::LocalMap(robot)) => {
                let local =
                    protocol::codec::decode::<protocol::LocalMap>(&r.payload).map_err(|_| ())?;
                let (region, at) = map_wire::local_map_from_wire(&local).map_err(|_| ())?;
                Ok(Some(Change::Merge {
                    robot,
                    region,
                    scan_position: at.position,
                    t_s: log_time_s(r.t_micros),
                }))
            }
            Some(Topic::Control) => Ok(Some(Change::Reset)),
            _ => Ok(None),
        },
        Disposition::Journal => match JournalEvent::from_bytes(&r.payload) {
            Some(e) if e.is_change() => Ok(Some(Change::Event(e))),
            Some(_) => Ok(None),
            None => Err(()),
        },
        _ => Ok(None),
    }
}

/// A record's time as the state saw it (merges are made at the logged time, so a replay
/// makes them at the same one).
pub fn log_time_s(t_micros: u64) -> f64 {
    t_micros as f64 / 1e6
}

/// The lineage a log holds (see [`Lineage`]). A log with a damaged stretch skipped is
/// broken from the start: the changes in it are gone, and every count after it is off.
pub fn lineage(log: &LogContents, keys: &protocol::keys::KeySpace) -> Lineage {
    let mut l = Lineage::default();
    if log.skipped_records > 0 {
        l.broken_at = Some(0);
    }
    for r in &log.records {
        match change_of(r, keys) {
            Ok(Some(c)) => l.push(c),
            Ok(None) => {}
            Err(()) => l.broken_at = l.broken_at.or(Some(l.changes.len())),
        }
    }
    l
}

/// The state digest the log recorded at a snapshot of `changes` changes (the last one).
pub fn checkpoint_at(log: &LogContents, changes: u64) -> Option<u64> {
    log.records
        .iter()
        .rev()
        .filter(|r| r.disposition == Disposition::Journal)
        .filter_map(|r| match JournalEvent::from_bytes(&r.payload)? {
            JournalEvent::Checkpoint { changes: c, digest } if c == changes => Some(digest),
            _ => None,
        })
        .next()
}

/// (origin, version) of a map publication: a keyframe's or a delta's (a part says only
/// once its keyframe is whole, so `None`).
fn published_id(payload: &[u8]) -> Option<(u64, u64)> {
    match protocol::codec::decode_any(payload).ok()? {
        protocol::codec::AnyMessage::GlobalMap(m) => Some((m.origin, m.version)),
        protocol::codec::AnyMessage::MapDelta(d) => Some((d.origin, d.version)),
        _ => None,
    }
}

/// Rebuilds the coordinator's state from a run log without robots: every change it made
/// (local maps merged, resets, and the journal: observations, losses, planning rounds with
/// their seeds, resumes) is made again, in the logged order, and the state is compared
/// with the digest the coordinator recorded at each snapshot.
pub fn replay(
    dir: &Path,
    keys: &protocol::keys::KeySpace,
    cfg: crate::CoordinatorConfig,
) -> Result<Replay, LogError> {
    use protocol::keys::Topic;
    let log = read_log(dir)?;
    let mut driver = crate::Driver::new(crate::Coordinator::new(cfg));
    let (mut merged, mut resets, mut changes) = (0, 0, 0usize);
    let (mut checkpoints, mut matched, mut broken) = (0, 0, false);
    // The map as published: keyframes, deltas and parts, followed as a receiver would.
    let mut recorded = protocol::map_delta::MapFollower::default();
    // (origin, version) of the last map publication whose header could be read.
    let mut last_published: Option<(u64, u64)> = None;
    let mut coordinators = std::collections::BTreeSet::new();
    let mut plans: std::collections::BTreeMap<u32, Vec<u8>> = std::collections::BTreeMap::new();
    let mut reused = 0;
    // A damaged stretch took changes with it (see `lineage`).
    broken |= log.skipped_records > 0;
    let mut journaled = false;
    for r in &log.records {
        journaled |= r.disposition == Disposition::Journal;
        match change_of(r, keys) {
            Err(()) => broken = true,
            Ok(Some(change)) => {
                // A resume from a state that did not include every change so far: the
                // changes after it are no one's, and this state cannot be undone.
                if let Change::Event(JournalEvent::Resume { changes_before }) = &change
                    && *changes_before != Some(changes as u64)
                {
                    broken = true;
                }
                merged += usize::from(matches!(change, Change::Merge { .. }));
                resets += usize::from(matches!(change, Change::Reset));
                driver.apply(&change);
                changes += 1;
            }
            Ok(None) => {}
        }
        match (r.disposition, keys.parse(&r.key)) {
            (Disposition::Journal, _) => {
                if let Some(JournalEvent::Checkpoint { changes: at, digest }) =
                    JournalEvent::from_bytes(&r.payload)
                    && !broken
                {
                    checkpoints += 1;
                    matched +=
                        usize::from(at == changes as u64 && digest == driver.core.state_digest());
                }
            }
            (Disposition::Published, Some(Topic::GlobalMap)) => {
                // Every publication is logged, so a delta always finds its base here; one
                // that does not (a damaged stretch, a record the disk refused) leaves the
                // follower behind, and then the comparison says nothing rather than
                // "differs" (see `last_published`). A restarted coordinator (another
                // origin) starts with a keyframe.
                let followed = recorded.accept(&r.payload);
                last_published = match published_id(&r.payload) {
                    Some(id) => Some(id),
                    // A part: the keyframe it belongs to, once whole; until then unknown
                    // (a log that ends inside a keyframe compares with nothing).
                    None => match followed {
                        Ok(protocol::map_delta::Followed::Updated(_)) => {
                            recorded.map().map(|m| (m.origin, m.version))
                        }
                        _ => Some((u64::MAX, u64::MAX)),
                    },
                };
            }
            (Disposition::Published, Some(Topic::Target(_))) => {
                if let Ok(a) = protocol::codec::decode::<protocol::TargetAssignment>(&r.payload) {
                    match plans.get(&a.plan_id) {
                        Some(seen) if *seen != r.payload => reused += 1,
                        Some(_) => {}
                        None => {
                            plans.insert(a.plan_id, r.payload.clone());
                        }
                    }
                }
            }
            (Disposition::Published, Some(Topic::CoordinatorInfo)) => {
                if let Ok(info) = protocol::codec::decode::<protocol::NodeInfo>(&r.payload) {
                    coordinators.insert(info.run_id);
                }
            }
            _ => {}
        }
    }
    // A log of a build before the journal, spanning a restart: merges made after the
    // last snapshot before a crash are in the log but were not in the resumed map.
    broken |= !journaled && coordinators.len() > 1;
    let core = &driver.core;
    Ok(Replay {
        records: log.records.len(),
        merged,
        resets,
        changes,
        exact: recorded
            .map()
            // The map as last published, of the version the rebuilt core has (a log
            // whose last map record was lost compares with nothing, not with an older map).
            .filter(|m| last_published.is_none_or(|id| id == (m.origin, m.version)))
            .filter(|m| m.version == core.map_version())
            .map(|m| map_wire::region_to_wire(core.map()) == m.polygons),
        recorded_area_m2: recorded.map().map(|m| f64::from(m.area_m2)),
        checkpoints,
        checkpoints_matched: matched,
        lineage_broken: broken,
        state_digest: core.state_digest(),
        coordinator_runs: coordinators.len(),
        plans: plans.len(),
        reused_plan_ids: reused,
        map: core.map().clone(),
        torn_tail_bytes: log.torn_tail_bytes,
        skipped_records: log.skipped_records,
    })
}

/// The coordinator's own announcement recorded in a run log (the first one: the settings
/// the run was made with), if the log has one and is readable.
pub fn recorded_info(dir: &Path, keys: &protocol::keys::KeySpace) -> Option<protocol::NodeInfo> {
    let log = read_log(dir).ok()?;
    let key = keys.key(protocol::keys::Topic::CoordinatorInfo);
    log.records
        .iter()
        .filter(|r| r.disposition == Disposition::Published && r.key == key)
        .find_map(|r| protocol::codec::decode::<protocol::NodeInfo>(&r.payload).ok())
}
