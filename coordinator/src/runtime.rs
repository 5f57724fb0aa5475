//! The Zenoh shell around [`coordinator::Coordinator`]: one ordered input stream, the
//! clock taken from input stamps, lock-step counters for simulators, snapshots and logs.

use anyhow::{Context, Result, anyhow};
use bus::inbox::{Inbox, InboxLimits};
use bus::{BusArgs, Counters, Delivery, Rejected};
use coordinator::clock::FleetClock;
use coordinator::core::RobotObservation;
use coordinator::core::{FleetSettings, Snapshot};
use coordinator::journal::{Change, JournalEvent};
use coordinator::record::{self as run_log, Disposition, LogContents, RunLog};
use coordinator::{Coordinator, CoordinatorConfig, Driver, Strategy};
use map_wire::TargetPlan;
use protocol::check::Check;
use protocol::codec::{self, MessageKind, WireMessage};
use protocol::keys::{KeySpace, RobotTopic, Topic};
use protocol::source::{OutOfOrder, SeqGuard};
use protocol::{
    Control, ExplorationState, GlobalMap, LocalMap, NodeInfo, NodeRole, NodeStats, PlanRef,
    PoseEstimate, RejectReason, RobotId, RobotState, RobotStatus, Scan, SensorParams,
    TargetAssignment, Timestamp,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shared_map::Pose2;
use shared_map::nbv::DoneReason;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::sample::SampleKind;

/// `coordinator run` options.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    params: super::FleetParams,
    /// Seed of the candidate sampling.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Keep a snapshot of the map and assignments here and resume from it on start (an
    /// unfinished exploration is resumed; a finished one only with `--resume`).
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Start a new exploration even if `--state-dir` holds one: its snapshots are moved
    /// to `<state-dir>/replaced-<unix seconds>/`.
    #[arg(long, conflicts_with = "resume", requires = "state_dir")]
    fresh: bool,
    /// Resume the snapshot in `--state-dir`, also when its exploration is over; fails when
    /// there is none.
    #[arg(long, requires = "state_dir")]
    resume: bool,
    /// Leave (after a final snapshot) when standard input closes: set by a parent that
    /// starts this process, so it never outlives the parent.
    #[arg(long, hide = true)]
    exit_on_stdin_close: bool,
    /// Folder of run logs (`<runs-dir>/<name>/messages.log`).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Name of the run to record (default: the run of the snapshot resumed from, else
    /// `run-<unix seconds>-<pid>`); `Control::StartRun` switches to a new one (which starts
    /// from the whole current state; a name that has a log is refused). `--no-record`
    /// records nothing.
    #[arg(long)]
    run_name: Option<String>,
    /// Record nothing.
    #[arg(long, conflicts_with_all = ["runs_dir", "run_name"])]
    no_record: bool,
    /// How long to wait for the local map of a scan before planning without it, ms.
    #[arg(long, default_value_t = 1500)]
    scan_wait_ms: u64,
    /// Rerun view: `spawn`, `connect[=URL]`, `save=FILE.rrd` or `off`.
    #[arg(long, default_value = "off")]
    rerun: viz::RerunSink,
    #[command(flatten)]
    bus: BusArgs,
}

/// An input the loop handles, in arrival order.
enum Input {
    Sample(bus::Inbound),
    Alive { key: String, alive: bool },
}

struct Shell {
    keys: KeySpace,
    /// The decision logic and the bookkeeping shared with the in-process simulator.
    driver: Driver,
    rng: StdRng,
    counters: Arc<Counters>,
    /// Fleet clock: the latest input stamp in fleet time, seconds.
    t: f64,
    /// The same, exact.
    clock: Timestamp,
    /// Per-source stamps mapped onto one timeline (a skewed robot clock cannot own it).
    fleet_clock: FleetClock,
    /// How far a local map's vertices may lie from its scan pose, metres.
    reach_m: f32,
    alive: BTreeSet<RobotId>,
    poses: BTreeMap<RobotId, Pose2>,
    /// Order of merged local maps per robot (boot epoch, sequence).
    last_seq: BTreeMap<RobotId, SeqGuard>,
    /// Scans seen whose local map has not arrived: (boot, seq, stamp, when seen).
    pending: BTreeMap<RobotId, (u32, u32, Timestamp, Instant)>,
    /// The last scan per robot whose local map was waited for in vain.
    gave_up: BTreeMap<RobotId, (u32, u32)>,
    /// The last target published per robot and when (re-sent while the robot waits
    /// without it: targets go out droppable, so a stalled subscriber cannot stall us).
    sent: BTreeMap<RobotId, (TargetPlan, Instant)>,
    /// Robots whose target is due again.
    resend: BTreeSet<RobotId>,
    scan_wait: Duration,
    paused: bool,
    log: Option<RunLog>,
    /// Changes made to the core's state in its lineage (merges, resets, journal events;
    /// see `coordinator::journal`), counted across restarts.
    changes: u64,
    /// Whether every change is in the run log (a failed write, or a resume that could not
    /// tell where it stood, breaks it: snapshots then say nothing of the log).
    lineage_ok: bool,
    /// The run being recorded (kept in snapshots: a resumed coordinator goes on with it).
    run_name: Option<String>,
    /// Run-log writes that failed (the log stays open: the next record is tried).
    log_errors: u64,
    /// Whether a write worked since the last failure (logged once).
    log_recovered: bool,
    /// Snapshot writes failed since the last one that worked.
    snapshot_errors: u64,
    runs_dir: PathBuf,
    state_dir: Option<PathBuf>,
    last_plans: Vec<PlanRef>,
    published_version: u64,
    /// What the last snapshot written holds: (map version, last plan id, exploration
    /// over) — the end of exploration is news too (a finished map is refused on restart).
    snapshot_version: (u64, u32, bool),
    /// The latest version as a keyframe (one payload, or its parts), for the queryable.
    latest_map: bus::Served,
    /// Chooses delta or keyframe for each new version and encodes it once.
    map_sender: protocol::map_delta::MapSender,
    /// The run log lost a map record (or is new): it gets the next version's keyframe.
    log_needs_keyframe: bool,
    view: viz::Viewer,
    /// The latest camera sighting per (camera, marker), for the view only (bounded: any
    /// number of forged ids cannot grow it).
    sightings: BTreeMap<(protocol::CameraId, protocol::MarkerId), Pose2>,
    /// The input just handled is one a simulator may be waiting on.
    ack_due: bool,
    /// World, sensor and robot size this coordinator runs with (announced on
    /// `coordinator/info`).
    settings: FleetSettings,
    /// Drawn at start (announced: tells a restarted coordinator from the old one).
    run_id: u64,
    /// When this coordinator resumed, until every robot of its snapshot is back or
    /// [`RESUME_GRACE`] has passed (see `Shell::awaiting_agents`).
    resumed_at: Option<Instant>,
    /// When `coordinator/info` was last published.
    info_sent: Option<Instant>,
    /// Whether the end of exploration has been logged (once per end, not per decision).
    done_logged: bool,
    /// The settings came from a robot's announcement (no flag, no snapshot): while the
    /// map is empty, a robot of a new run may bring others.
    learned: bool,
}

fn stamp(t: f64) -> Timestamp {
    Timestamp::from_secs_f64(t)
}

fn decode<M: WireMessage + Check>(payload: &[u8]) -> Result<M, Rejected> {
    bus::decode::<M>(payload)
}

fn own(key_robot: RobotId, msg_robot: RobotId) -> Result<(), Rejected> {
    if key_robot == msg_robot {
        Ok(())
    } else {
        Err(Rejected {
            reason: RejectReason::IdMismatch,
            detail: format!("robot {msg_robot} in a message on robot {key_robot}'s key"),
        })
    }
}

fn order_rejection(e: OutOfOrder) -> Rejected {
    Rejected { reason: e.reason(), detail: format!("local map: {e}") }
}

/// Wait this long for a target to arrive before sending it again, wall clock.
const RESEND_AFTER: Duration = Duration::from_secs(2);
/// Camera sightings the view keeps (one per camera and marker).
const MAX_VIEWED_SIGHTINGS: usize = 256;

impl Shell {
    /// The fleet clock as the run log writes it, µs.
    fn log_micros(&self) -> u64 {
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "microseconds of the fleet clock, finite and non-negative (`as` saturates)"
        )]
        let micros = (self.t * 1e6) as u64;
        micros
    }

    /// Records one journal event (a change, or a checkpoint) and counts a change.
    fn journal(&mut self, event: &JournalEvent) {
        let logged = self.record(Disposition::Journal, run_log::JOURNAL_KEY, &event.to_bytes());
        if event.is_change() {
            self.changes += 1;
            self.lineage_ok &= logged;
        }
    }

    /// Makes a change that is not a message, and journals it.
    fn apply_event(&mut self, event: JournalEvent) -> Option<coordinator::Round> {
        let change = Change::Event(event);
        let round = self.driver.apply(&change);
        if let Change::Event(event) = &change {
            self.journal(event);
        }
        round
    }

    /// Records one record; returns whether it is in the log. An `Applied` record is a
    /// change of the state (a merge, a reset) and counted.
    fn record(&mut self, d: Disposition, key: &str, payload: &[u8]) -> bool {
        let micros = self.log_micros();
        let logged = self.append_record(d, micros, key, payload);
        if d == Disposition::Applied {
            self.changes += 1;
            self.lineage_ok &= logged;
        }
        logged
    }

    fn append_record(&mut self, d: Disposition, micros: u64, key: &str, payload: &[u8]) -> bool {
        if let Some(log) = &mut self.log {
            let appended = log.append(d, micros, key, payload);
            if appended.is_ok() {
                crash_point("log-written");
            }
            let logged = appended.is_ok();
            match appended {
                Ok(()) if self.log_errors > 0 && !self.log_recovered => {
                    self.log_recovered = true;
                    tracing::info!(failed = self.log_errors, "run log writes work again");
                }
                Ok(()) => {}
                // Kept open: a full disk or a passing I/O error loses those records, not
                // the rest of the run (a record cut half-way is skipped by the reader).
                Err(e) => {
                    self.log_errors += 1;
                    self.log_recovered = false;
                    // Once per outage, then at every power of ten (a full disk fails
                    // every record, hundreds a second).
                    if is_power_of_ten(self.log_errors) {
                        tracing::error!(
                            path = %log.path().display(),
                            failed = self.log_errors,
                            "run log write failed: {e}; going on with the next record"
                        );
                    }
                }
            }
            logged
        } else {
            false
        }
    }

    /// Opens the run's log; returns what it held already (a resumed run).
    fn open_log(&mut self, name: &str) -> Option<LogContents> {
        let dir = self.runs_dir.join(name);
        match RunLog::open_reading(&dir) {
            Ok((log, held)) => {
                tracing::info!(path = %log.path().display(), "recording run");
                self.log = Some(log);
                self.run_name = Some(name.to_string());
                held
            }
            Err(e) => {
                tracing::error!(dir = %dir.display(), "cannot open the run log: {e}; not recording");
                None
            }
        }
    }

    /// Just resumed, with robots of the snapshot not back yet: their agents' liveliness
    /// tokens arrive within moments, and a plan for the first robot back alone would take
    /// the others for parked obstacles (a doorway blocked by them once ended exploration
    /// as `complete` at 59 %). Planning waits until all are back, or [`RESUME_GRACE`].
    fn awaiting_agents(&mut self) -> bool {
        let Some(at) = self.resumed_at else { return false };
        let missing = self.driver.core.robots().values().any(|s| s.lost);
        if missing && at.elapsed() < RESUME_GRACE {
            return true;
        }
        self.resumed_at = None;
        false
    }

    /// `Control::StartRun`: records on in a new run log, which starts from the whole
    /// current state (a `Base` event) so it replays alone. A name that already holds a
    /// log is refused (its changes are another run's).
    fn start_run(&mut self, name: &str) {
        if self.runs_dir.join(name).join(run_log::LOG_FILE).exists() {
            tracing::warn!(run = name, "start run refused: that run already has a log");
            return;
        }
        let (previous, previous_name) = (self.log.take(), self.run_name.clone());
        if self.open_log(name).is_some() || self.log.is_none() {
            (self.log, self.run_name) = (previous, previous_name);
            return;
        }
        drop(previous);
        self.record_info();
        self.journal_base();
        // The new log's map starts from a keyframe: its next deltas' bases are in the old
        // log.
        let latest: Vec<Vec<u8>> = self
            .latest_map
            .lock()
            .map(|l| l.iter().map(|b| b.to_bytes().to_vec()).collect())
            .unwrap_or_default();
        let key = self.keys.key(Topic::GlobalMap);
        for bytes in &latest {
            self.log_needs_keyframe |= !self.record(Disposition::Published, &key, bytes);
        }
        // Snapshots from now on count this log's changes.
        self.snapshot_version = (u64::MAX, 0, false);
        self.snapshot();
    }

    /// Records the settings the run is made with (for `coordinator replay`).
    fn record_info(&mut self) {
        let key = self.keys.key(Topic::CoordinatorInfo);
        if let Ok(bytes) = codec::encode(&self.info()) {
            self.record(Disposition::Published, &key, &bytes);
        }
    }

    /// Starts the lineage of a new log from the whole current state (a `Base` event).
    fn journal_base(&mut self) {
        let Some(state) = self.driver.core.snapshot(self.t) else { return };
        self.changes = 0;
        self.lineage_ok = true;
        let (range_max_m, robot_radius_m) =
            (self.settings.range_max_m, self.settings.robot_radius_m);
        self.apply_event(JournalEvent::Base {
            state: Box::new(state),
            range_max_m,
            robot_radius_m,
        });
    }

    /// Puts the state where it belongs in its run: a new exploration begins (its plan
    /// epoch journaled); a resumed one first re-applies the changes its run log holds
    /// after the snapshot's (a crash between a change and the next snapshot loses
    /// nothing the log has), then resumes. `resumed`: the snapshot's count of changes, if
    /// resumed. Then the settings are recorded, for `coordinator replay`.
    fn begin_or_resume(&mut self, resumed: Option<Option<u64>>, held: Option<&LogContents>) {
        match resumed {
            None => {
                let plan_epoch = self.driver.core.plan_epoch();
                let (range_max_m, robot_radius_m) =
                    (self.settings.range_max_m, self.settings.robot_radius_m);
                self.apply_event(JournalEvent::Begin { plan_epoch, range_max_m, robot_radius_m });
            }
            Some(at) => {
                self.changes = at.unwrap_or(0);
                self.lineage_ok = at.is_some() || self.log.is_none();
                if let (Some(k), Some(held)) = (at, held) {
                    let lineage = run_log::lineage(held, &self.keys);
                    // The log's own record of the state after k changes, if it has one,
                    // must be this state: else the counts do not line up.
                    let digest = self.driver.core.state_digest();
                    let agrees = run_log::checkpoint_at(held, k).is_none_or(|d| d == digest);
                    let k = usize::try_from(k).unwrap_or(usize::MAX);
                    if lineage.broken_at.is_none() && agrees && k <= lineage.changes.len() {
                        for c in &lineage.changes[k..] {
                            self.driver.apply(c);
                        }
                        let n = lineage.changes.len() - k;
                        self.changes = lineage.changes.len() as u64;
                        if n > 0 {
                            tracing::warn!(
                                changes = n,
                                map_version = self.driver.core.map_version(),
                                "re-applied what the run log holds after the snapshot (the \
                                 coordinator stopped between a change and its snapshot)"
                            );
                        }
                    } else {
                        tracing::warn!(
                            snapshot_changes = k,
                            log_changes = lineage.changes.len(),
                            broken = lineage.broken_at.is_some(),
                            checkpoint_agrees = agrees,
                            "the run log does not continue the snapshot: resuming from the \
                             snapshot alone (a replay will compare the map by area only)"
                        );
                        self.lineage_ok = false;
                    }
                }
                self.resumed_at = Some(Instant::now());
                let changes_before = self.lineage_ok.then_some(self.changes);
                if self.log.is_some() && held.is_none() {
                    // A new log for a resumed state (another --run-name, or the old log is
                    // gone): it starts from the whole resumed state, so it replays alone.
                    self.driver.apply(&Change::Event(JournalEvent::Resume { changes_before }));
                    self.journal_base();
                } else {
                    self.apply_event(JournalEvent::Resume { changes_before });
                }
                tracing::info!(
                    map_version = self.driver.core.map_version(),
                    area_m2 = self.driver.core.map().area(),
                    changes = self.changes,
                    "resumed"
                );
            }
        }
        self.record_info();
    }

    /// Records and publishes a target (droppable: re-sent while the robot waits for it).
    async fn publish_target(&mut self, session: &zenoh::Session, plan: &TargetPlan) {
        let a = plan.to_wire();
        let key = self.keys.key(Topic::Target(a.robot));
        match codec::encode(&a) {
            Ok(bytes) => {
                self.record(Disposition::Published, &key, &bytes);
                bus::publish_bytes(session, &key, bytes, &self.counters, Delivery::Droppable).await;
            }
            Err(e) => self.counters.publish_failed(&key, &e),
        }
        self.sent.insert(a.robot, (plan.clone(), Instant::now()));
    }

    /// Whether the local map of `robot`'s scan `seq` of boot `boot` is already merged (the
    /// one stale-sequence rule: a scan whose map is merged is not waited for, a map merged
    /// once is not merged again).
    fn merged(&self, robot: RobotId, boot: u32, seq: u32) -> bool {
        self.last_seq.get(&robot).is_some_and(|g| g.has_seen(boot, seq))
    }

    /// Handles one input; returns whether a simulator may be waiting on our counters.
    fn handle(&mut self, input: Input) -> bool {
        match input {
            Input::Alive { key, alive } => {
                let Some(Topic::AgentAlive(robot)) = self.keys.parse(&key) else { return false };
                if alive {
                    tracing::info!(%robot, "agent up");
                    self.alive.insert(robot);
                    self.apply_event(JournalEvent::Found { robot });
                } else {
                    tracing::warn!(%robot, t_s = self.t, "agent lost (liveliness gone)");
                    self.alive.remove(&robot);
                    self.pending.remove(&robot);
                    let released = self.driver.core.robots().get(&robot).and_then(|s| s.target);
                    self.apply_event(JournalEvent::Lose { robot, t_s: self.t });
                    if let Some(target) = released {
                        tracing::warn!(%robot, t_s = self.t, x = target.x, y = target.y, "target released");
                    }
                }
                true
            }
            Input::Sample(inbound) => {
                let len = inbound.len();
                let bus::Inbound { key, payload, oversized } = inbound;
                let Some(topic) = self.keys.parse(&key) else { return false };
                let result = match oversized {
                    Some(n) => Err(Rejected {
                        reason: RejectReason::Oversized,
                        detail: format!(
                            "payload of {n} bytes exceeds the {}-byte limit",
                            codec::MAX_MESSAGE_BYTES
                        ),
                    }),
                    None => self.handle_sample(topic, &payload),
                };
                match result {
                    Ok(Some(d)) => {
                        self.counters.accepted(len);
                        self.record(d, &key, &payload);
                    }
                    Ok(None) => {}
                    Err(r) => {
                        let n = self.counters.reject_counted(&key, &r);
                        // The first thousand rejections of a reason are recorded, then
                        // every thousandth: junk must not fill the disk either.
                        if n > 1000 && !n.is_multiple_of(1000) {
                            return std::mem::take(&mut self.ack_due);
                        }
                        let summary = coordinator::record::rejected_summary(
                            len,
                            &payload,
                            &format!("{:?}", r.reason),
                        );
                        self.record(Disposition::Rejected, &key, &summary);
                    }
                }
                std::mem::take(&mut self.ack_due)
            }
        }
    }

    /// Takes a stamp of `robot`'s clock; returns it in fleet time.
    fn advance(&mut self, robot: RobotId, s: Timestamp) -> Timestamp {
        // The clock is kept in whole microseconds: a round trip through f64 seconds can
        // lose one, and a simulator waiting for `processed_until >= now` would wait forever.
        let mapped = self.fleet_clock.observe(robot, s);
        self.clock = self.clock.max(self.fleet_clock.now());
        self.t = self.t.max(self.clock.as_secs_f64());
        mapped
    }

    fn known(&self, robot: RobotId) -> Result<(), Rejected> {
        if self.alive.contains(&robot) {
            Ok(())
        } else {
            Err(Rejected {
                reason: RejectReason::UnknownRobot,
                detail: format!("robot {robot} has no live agent"),
            })
        }
    }

    fn handle_sample(
        &mut self,
        topic: Topic,
        payload: &[u8],
    ) -> Result<Option<Disposition>, Rejected> {
        match topic {
            Topic::Scan(robot) => {
                let scan: Scan = decode(payload)?;
                own(robot, scan.robot)?;
                self.known(robot)?;
                // The agent refuses such a scan: no local map will come, so do not wait.
                if f64::from(scan.sensor.range_max_m)
                    > self.driver.core.config().nbv.range_max_m + 1e-3
                {
                    return Err(Rejected {
                        reason: RejectReason::SensorMismatch,
                        detail: format!(
                            "scan claims a {} m range, the fleet's sensor reaches {} m",
                            scan.sensor.range_max_m,
                            self.driver.core.config().nbv.range_max_m
                        ),
                    });
                }
                let at = self.advance(robot, scan.stamp);
                self.ack_due = true;
                // Its local map travels through the agent and may overtake the scan: wait
                // only for maps not merged yet, once per scan (a repeated or forged scan
                // whose map never comes must not hold planning back again and again).
                let merged = self.merged(robot, scan.boot, scan.seq);
                let id = (scan.boot, scan.seq);
                let waited = self.pending.get(&robot).is_some_and(|p| (p.0, p.1) == id)
                    || self.gave_up.get(&robot) == Some(&id);
                if self.alive.contains(&robot) && !merged && !waited {
                    self.pending.insert(robot, (scan.boot, scan.seq, at, Instant::now()));
                }
                Ok(Some(Disposition::Received))
            }
            Topic::LocalMap(robot) => {
                let local: LocalMap = decode(payload)?;
                own(robot, local.robot)?;
                self.known(robot)?;
                // Bounded before any geometry touches it: a few bytes must not buy
                // kilometres of walls or millions of vertices.
                local.within_reach(self.reach_m).map_err(|e| Rejected {
                    reason: RejectReason::BeyondRange,
                    detail: format!("local map: {e}"),
                })?;
                if self.merged(robot, local.scan_boot, local.scan_seq) {
                    return Err(Rejected {
                        reason: RejectReason::Stale,
                        detail: format!("local map of scan {} already merged", local.scan_seq),
                    });
                }
                let (region, at) = map_wire::local_map_from_wire(&local).map_err(|e| Rejected {
                    reason: RejectReason::Invalid,
                    detail: format!("local map region: {e}"),
                })?;
                self.last_seq
                    .entry(robot)
                    .or_default()
                    .admit(local.scan_boot, local.scan_seq)
                    .map_err(order_rejection)?;
                self.advance(robot, local.stamp);
                self.ack_due = true;
                if self
                    .pending
                    .get(&robot)
                    .is_some_and(|p| p.0 != local.scan_boot || p.1 <= local.scan_seq)
                {
                    self.pending.remove(&robot);
                }
                self.poses.entry(robot).or_insert(at);
                // Made at the time the run log records it with, so a replay makes it alike.
                let t_s = run_log::log_time_s(self.log_micros());
                let merge = Change::Merge { robot, region, scan_position: at.position, t_s };
                self.driver.apply(&merge);
                if self.view.is_enabled() {
                    self.view.set_sim_time(self.t);
                    self.view.global_map(self.driver.core.map());
                }
                Ok(Some(Disposition::Applied))
            }
            Topic::RobotPose(robot) => {
                let pose: PoseEstimate = decode(payload)?;
                own(robot, pose.robot)?;
                // Only robots with a live agent move the fleet clock (anyone can publish
                // on an invented robot's key).
                if self.alive.contains(&robot) {
                    self.advance(robot, pose.stamp);
                }
                self.poses.insert(robot, map_wire::pose_from_wire(pose.pose));
                Ok(Some(Disposition::Received))
            }
            Topic::RobotStatus(robot) => {
                let status: RobotStatus = decode(payload)?;
                own(robot, status.robot)?;
                if self.alive.contains(&robot) {
                    self.advance(robot, status.stamp);
                }
                let known =
                    self.alive.contains(&robot) || self.driver.core.robots().contains_key(&robot);
                // A robot waiting without the plan we sent it: the target was lost (or
                // dropped for a congested link); send it again.
                if status.state == RobotState::WaitingForPath
                    && let Some((sent, at)) = self.sent.get(&robot)
                    && status.plan_id != Some(sent.plan_id)
                    && at.elapsed() >= RESEND_AFTER
                {
                    self.resend.insert(robot);
                }
                // A simulator waits for our word on waiting or failed robots only.
                self.ack_due |=
                    status.state == RobotState::WaitingForPath || status.failure.is_some();
                if let (true, Some(&pose)) = (known, self.poses.get(&robot)) {
                    let obs = RobotObservation::from_status(pose, &status);
                    // A status that says what the slot holds already changes nothing: not
                    // journaled (most of a waiting robot's statuses).
                    let same = self.driver.core.robots().get(&robot).is_some_and(|s| {
                        (s.pose, s.waiting, s.stuck) == (obs.pose, obs.waiting, obs.stuck)
                    });
                    if !same {
                        self.apply_event(JournalEvent::Observe { robot, obs });
                    }
                }
                Ok(Some(Disposition::Received))
            }
            Topic::Control => {
                let control: Control = decode(payload)?;
                match control {
                    Control::Reset => {
                        tracing::warn!("reset: map cleared");
                        self.driver.apply(&Change::Reset);
                        self.last_seq.clear();
                        self.sent.clear();
                        return Ok(Some(Disposition::Applied));
                    }
                    Control::Pause => self.paused = true,
                    Control::Resume => self.paused = false,
                    Control::StartRun { name } => self.start_run(name.as_str()),
                }
                Ok(Some(Disposition::Received))
            }
            Topic::MarkerPose(camera, marker) => {
                let m: protocol::MarkerPose = decode(payload)?;
                if self.view.is_enabled()
                    && m.camera == camera
                    && m.marker == marker
                    && (self.sightings.len() < MAX_VIEWED_SIGHTINGS
                        || self.sightings.contains_key(&(camera, marker)))
                {
                    self.sightings.insert((camera, marker), map_wire::pose_from_wire(m.pose));
                    let shown: Vec<(u16, Pose2)> =
                        self.sightings.iter().map(|((_, id), p)| (id.0, *p)).collect();
                    self.view.markers(&shown);
                }
                Ok(Some(Disposition::Received))
            }
            Topic::Telemetry(_) => {
                decode::<protocol::Telemetry>(payload)?;
                Ok(Some(Disposition::Received))
            }
            Topic::RobotPath(robot) => {
                let p: TargetAssignment = decode(payload)?;
                own(robot, p.robot)?;
                Ok(Some(Disposition::Received))
            }
            Topic::AgentStats(_) => {
                decode::<NodeStats>(payload)?;
                Ok(Some(Disposition::Received))
            }
            Topic::AgentStatus(robot) => {
                let status: RobotStatus = decode(payload)?;
                own(robot, status.robot)?;
                self.known(robot)?;
                if status.failure.is_some() {
                    tracing::warn!(%robot, failure = ?status.failure, "agent reports its robot stalled");
                    self.apply_event(JournalEvent::Stalled { robot });
                }
                Ok(Some(Disposition::Received))
            }
            // Our own publications come back through the subscriber: checked (someone else
            // may publish garbage there), recorded when published.
            Topic::Target(robot) => {
                let p: TargetAssignment = decode(payload)?;
                own(robot, p.robot)?;
                Ok(None)
            }
            Topic::RobotInfo(robot) | Topic::AgentInfo(robot) => {
                let info: NodeInfo = decode(payload)?;
                let role = if matches!(topic, Topic::RobotInfo(_)) {
                    NodeRole::Robot(robot)
                } else {
                    NodeRole::Agent(robot)
                };
                if info.node != role {
                    return Err(Rejected {
                        reason: RejectReason::IdMismatch,
                        detail: format!("announcement of {:?} on the key of {role:?}", info.node),
                    });
                }
                self.compare(&info)?;
                Ok(Some(Disposition::Received))
            }
            // Keyframes, deltas and parts of a keyframe too large for one message.
            Topic::GlobalMap => match codec::peek_kind(payload) {
                Ok((MessageKind::MapDelta, _)) => {
                    decode::<protocol::map_delta::MapDelta>(payload).map(|_| None)
                }
                Ok((MessageKind::MessagePart, _)) => {
                    bus::decode::<codec::MessagePart>(payload).map(|_| None)
                }
                _ => decode::<GlobalMap>(payload).map(|_| None),
            },
            Topic::CoordinatorStats => decode::<NodeStats>(payload).map(|_| None),
            Topic::CoordinatorInfo => decode::<NodeInfo>(payload).map(|_| None),
            Topic::AgentAlive(_) | Topic::CoordinatorAlive => Ok(None),
        }
    }

    /// Checks a member's announcement against this coordinator's settings. A fresh map
    /// takes its world name from the first robot that names one.
    fn compare(&mut self, info: &NodeInfo) -> Result<(), Rejected> {
        // While nothing is mapped the map is of no world yet: a robot names it (again, for
        // a new simulation after one that was refused), and brings its sensor and size
        // when those were learned from robots in the first place.
        // (Announcements come about once a second per node: no O(map) work here.)
        let empty = self.driver.core.map().is_empty();
        if empty && matches!(info.node, NodeRole::Robot(_)) {
            if !info.world.is_empty() && self.settings.world != info.world {
                tracing::info!(world = %info.world, node = ?info.node, "world named by a robot");
                self.settings.world.clone_from(&info.world);
            }
            if self.learned && !self.settings_info().disagreements(info).is_empty() {
                self.relearn(info);
            }
        }
        let wrong = self.settings_info().disagreements(info);
        if wrong.is_empty() {
            return Ok(());
        }
        Err(Rejected {
            reason: RejectReason::ConfigMismatch,
            detail: format!(
                "{:?} announces other settings than this coordinator's ({}; ours first): \
                 restart one of them with matching --range-max-m / --robot-radius-m, or \
                 the coordinator with --fresh for another world",
                info.node,
                wrong.join(", ")
            ),
        })
    }

    /// Takes a robot's sensor and size for a map that is still empty (the settings were
    /// learned from robots, not given).
    fn relearn(&mut self, info: &NodeInfo) {
        let radius = if info.robot_radius_m > 0.0 {
            NodeInfo::metres(info.robot_radius_m)
        } else {
            self.settings.robot_radius_m
        };
        let range = NodeInfo::metres(info.sensor.range_max_m);
        // Checked here, made by the journal's rule (the same one a replay uses).
        match CoordinatorConfig::for_sensor(Strategy::Nbv, range, Some(radius)) {
            Ok(_) => {
                tracing::info!(
                    range_max_m = range,
                    robot_radius_m = radius,
                    node = ?info.node,
                    "empty map: sensor and robot size taken from a robot of a new run"
                );
                // The driver keeps its decision times and released targets.
                self.apply_event(JournalEvent::Relearn {
                    range_max_m: range,
                    robot_radius_m: radius,
                });
                self.settings.range_max_m = range;
                self.settings.range_min_m = NodeInfo::metres(info.sensor.range_min_m);
                self.settings.robot_radius_m = radius;
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
                )]
                {
                    self.reach_m = (range * 1.1 + 0.3) as f32;
                }
            }
            Err(e) => {
                tracing::warn!(node = ?info.node, "announced settings unusable ({e}); keeping ours");
            }
        }
    }

    /// This coordinator's announcement.
    fn info(&self) -> NodeInfo {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        NodeInfo {
            map_version: self.driver.core.map_version(),
            map_area_m2: self.driver.core.map().area() as f32,
            exploration: self.exploration(),
            ..self.settings_info()
        }
    }

    /// The settings part of [`Shell::info`] (what members are compared on), without the
    /// map's figures.
    fn settings_info(&self) -> NodeInfo {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        NodeInfo {
            node: NodeRole::Coordinator,
            run_id: self.run_id,
            world: self.settings.world.clone(),
            sensor: SensorParams {
                range_min_m: self.settings.range_min_m as f32,
                range_max_m: self.settings.range_max_m as f32,
            },
            robot_radius_m: self.settings.robot_radius_m as f32,
            map_version: 0,
            map_area_m2: 0.0,
            exploration: ExplorationState::Running,
        }
    }

    /// Handles the announcements that arrived (at most 256 per call; more are dropped by
    /// the channel, and a node repeats its own every second).
    fn take_announcements(&mut self, rx: &std::sync::mpsc::Receiver<bus::Inbound>) {
        for m in rx.try_iter().take(256) {
            let Some(topic) = self.keys.parse(&m.key) else { continue };
            let result = match m.oversized {
                Some(_) => m.decode::<NodeInfo>().map(|_| None),
                None => self.handle_sample(topic, &m.payload),
            };
            match result {
                Ok(_) => self.counters.accepted(m.len()),
                Err(r) => self.counters.reject(&m.key, &r),
            }
        }
    }

    /// Publishes `coordinator/info` about once a second.
    async fn announce(&mut self, session: &zenoh::Session) {
        if self.info_sent.is_some_and(|at| at.elapsed() < Duration::from_millis(900)) {
            return;
        }
        self.info_sent = Some(Instant::now());
        let key = self.keys.key(Topic::CoordinatorInfo);
        let info = self.info();
        bus::publish(session, &key, &info, &self.counters, Delivery::Droppable).await;
    }

    fn processed_until(&self) -> Timestamp {
        match self.pending.values().map(|p| p.2).min() {
            Some(oldest) => Timestamp { micros: oldest.micros.saturating_sub(1) },
            None => self.clock,
        }
    }

    fn exploration(&self) -> ExplorationState {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        match self.driver.core.done() {
            _ if self.paused => ExplorationState::Paused,
            Some(DoneReason::Complete { free_edge_m, .. }) => {
                ExplorationState::Complete { free_edge_m: free_edge_m as f32 }
            }
            Some(DoneReason::NothingReachable { free_edge_m }) => {
                ExplorationState::NothingReachable { free_edge_m: free_edge_m as f32 }
            }
            None => ExplorationState::Running,
        }
    }

    fn stats(&self) -> NodeStats {
        let mut sorted = self.driver.planning_ms().to_vec();
        sorted.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            if sorted.is_empty() {
                return 0.0;
            }
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "a percentile index within 0..len"
            )]
            let i = ((sorted.len() - 1) as f64 * q).round() as usize;
            #[expect(
                clippy::cast_possible_truncation,
                reason = "NodeStats carries milliseconds as f32"
            )]
            let v = sorted[i] as f32;
            v
        };
        let (accepted, bytes_in, published, bytes_out) = self.counters.traffic();
        NodeStats {
            node: NodeRole::Coordinator,
            stamp: self.clock,
            processed_until: self.processed_until(),
            map_version: self.driver.core.map_version(),
            accepted,
            bytes_in,
            published,
            bytes_out,
            rejected: self.counters.rejections(),
            exploration: self.exploration(),
            last_plans: self.last_plans.clone(),
            decision_ms_p50: pick(0.5),
            decision_ms_p95: pick(0.95),
        }
    }

    /// Drops waits for local maps that never came (lost scans, dead agents).
    fn expire_pending(&mut self) {
        let wait = self.scan_wait;
        let before = self.pending.len();
        let gave_up = &mut self.gave_up;
        self.pending.retain(|robot, (boot, seq, _, seen)| {
            let keep = seen.elapsed() < wait;
            if !keep {
                tracing::warn!(%robot, seq, "no local map for this scan: planning without it");
                gave_up.insert(*robot, (*boot, *seq));
            }
            keep
        });
        if self.pending.len() != before {
            tracing::debug!("pending scans expired");
        }
    }

    /// Plans if due, publishes what changed; `ack` publishes the counters even when
    /// nothing was planned (a simulator waits for them).
    async fn settle(&mut self, session: &zenoh::Session, ack: bool) {
        self.expire_pending();
        for robot in std::mem::take(&mut self.resend) {
            if let Some((a, _)) = self.sent.get(&robot).cloned() {
                tracing::info!(
                    %robot,
                    plan = a.plan_id,
                    "robot waits without its target: sending it again"
                );
                self.publish_target(session, &a).await;
            }
        }
        let mut planned = false;
        let round = if !self.paused && self.pending.is_empty() && !self.awaiting_agents() {
            // Journaled only when it ran: a round the core did not want changes nothing.
            let event = JournalEvent::Round { t_s: self.t, seed: self.rng.random() };
            let round = self.driver.apply(&Change::Event(event.clone()));
            if round.is_some() {
                self.journal(&event);
            }
            round
        } else {
            None
        };
        if let Some(round) = round {
            self.last_plans.clear();
            for a in round.deliveries() {
                self.last_plans.push(PlanRef { robot: a.robot, plan_id: a.plan_id });
            }
            // The snapshot that knows these plan ids is on disk before any of them is sent:
            // after a crash the resumed coordinator never issues an id a robot has seen.
            self.snapshot();
            for a in round.deliveries() {
                self.publish_target(session, a).await;
            }
            for adopted in &round.adopted {
                tracing::warn!(
                    lost_robot = %adopted.lost,
                    robot = %adopted.by,
                    lost_at_s = adopted.lost_at_s,
                    assigned_at_s = self.t,
                    "released target reassigned"
                );
            }
            let (plan, ms) = (round.plan, round.ms);
            match plan.done {
                Some(done) if !self.done_logged => {
                    self.done_logged = true;
                    tracing::info!(?done, t_s = self.t, "exploration over");
                }
                Some(_) => {}
                None if plan.decided => self.done_logged = false,
                None => {}
            }
            if self.view.is_enabled() && plan.decided {
                self.view.set_sim_time(self.t);
                self.view.planning_ms(ms);
                self.view.candidates(&plan.candidates);
            }
            planned = true;
        }
        if self.driver.core.map_version() != self.published_version {
            self.publish_map(session).await;
        }
        // Snapshot before acknowledging: whatever a simulator saw acknowledged survives a
        // crash of this process.
        self.snapshot();
        if planned || ack {
            let key = self.keys.key(Topic::CoordinatorStats);
            let stats = self.stats();
            bus::publish(session, &key, &stats, &self.counters, Delivery::Droppable).await;
        }
    }

    /// Sends the current map version (once: a version that cannot be sent is counted and
    /// skipped; the next one is built on the last one sent).
    async fn publish_map(&mut self, session: &zenoh::Session) {
        self.published_version = self.driver.core.map_version();
        let key = self.keys.key(Topic::GlobalMap);
        let map = self.driver.core.map();
        // A map that does not read back valid at the wire's precision would be refused by
        // every follower (and cost each a keyframe): not sent; the next merge moves on.
        let polygons = match map_wire::region_to_wire_valid(map) {
            Ok(polygons) => polygons,
            Err(e) => {
                let why = format!("map v{} not valid at f32: {e}", self.published_version);
                self.counters.publish_failed(&key, &why);
                return;
            }
        };
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        let global = GlobalMap {
            version: self.published_version,
            origin: self.run_id,
            stamp: stamp(self.t),
            polygons,
            area_m2: map.area() as f32,
            free_edge_m: map.free_edge_length() as f32,
        };
        // Encoded once per version, as a delta on the version sent before (or a
        // keyframe when the deltas since the last one add up to a keyframe): the log
        // and the publication share the bytes, the queryable serves the keyframe. A
        // keyframe over one message's limit goes in parts; only a map beyond the
        // contract's limits is counted and not sent (the coordinator goes on).
        match self.map_sender.next(&global) {
            Ok(publication) => {
                // A map record the log lost leaves its replay without a base: the log
                // (only the log) then gets this version's keyframe too.
                let mut logged = true;
                if self.log_needs_keyframe && !publication.keyframe {
                    for bytes in &publication.snapshot {
                        logged &= self.record(Disposition::Published, &key, bytes);
                    }
                }
                if let Ok(mut latest) = self.latest_map.lock() {
                    *latest = publication.snapshot.into_iter().map(Into::into).collect();
                }
                for bytes in publication.payloads {
                    logged &= self.record(Disposition::Published, &key, &bytes);
                    // A slow viewer misses a version rather than stalling us; it sees
                    // the gap in the next delta and asks the queryable for a keyframe.
                    bus::publish_bytes(session, &key, bytes, &self.counters, Delivery::Droppable)
                        .await;
                }
                self.log_needs_keyframe = self.log.is_some() && !logged;
            }
            Err(e) => self.counters.publish_failed(&key, &e),
        }
    }

    fn snapshot(&mut self) {
        let Some(dir) = &self.state_dir else { return };
        let version = (
            self.driver.core.map_version(),
            self.last_plans.last().map_or(0, |p| p.plan_id),
            self.driver.core.done().is_some(),
        );
        if version == self.snapshot_version {
            return;
        }
        let Some(mut snap) = self.driver.core.snapshot(self.t) else { return };
        snap.run.clone_from(&self.run_name);
        snap.fleet = Some(self.settings.clone());
        snap.finished = self.driver.core.done().map(|d| describe_done(&d));
        snap.log_events = (self.log.is_some() && self.lineage_ok).then_some(self.changes);
        let dir = dir.clone();
        // The log first: a snapshot never counts changes whose records a power cut could
        // take back.
        if let Some(log) = &self.log
            && let Err(e) = log.sync()
        {
            tracing::warn!(path = %log.path().display(), "run log fsync failed: {e}");
        }
        match write_snapshot(&dir, &snap) {
            Ok(()) => {
                // The state the snapshot holds, for a replay to compare with.
                let digest = self.driver.core.state_digest();
                self.journal(&JournalEvent::Checkpoint { changes: self.changes, digest });
                self.snapshot_version = version;
                if self.snapshot_errors > 0 {
                    tracing::info!(failed = self.snapshot_errors, "snapshots are written again");
                    self.snapshot_errors = 0;
                }
            }
            // A full disk: exploring goes on (the targets are sent regardless; every resume
            // moves plan ids ahead), the next change is tried again; one warning per
            // outage, then one at every power of ten.
            Err(e) => {
                self.snapshot_errors += 1;
                if is_power_of_ten(self.snapshot_errors) {
                    tracing::error!(
                        dir = %dir.display(),
                        failed = self.snapshot_errors,
                        "snapshot failed: {e:#}; exploring on, trying again at the next change"
                    );
                }
            }
        }
    }
}

/// How long a resumed coordinator waits for the agents of its snapshot before planning
/// without the ones still missing (an agent that died stays a parked obstacle).
const RESUME_GRACE: Duration = Duration::from_secs(3);

const SNAPSHOT_FILE: &str = "snapshot.json";
/// The snapshot before the newest, kept as the fallback.
const PREVIOUS_SNAPSHOT_FILE: &str = "snapshot.prev.json";

/// Writes crash-safely: the new snapshot goes to a temporary file and is `fsync`ed; the
/// current one is hard-linked as the previous one; the new one replaces the current one
/// in one rename; the folder is `fsync`ed. At every instant a complete current snapshot
/// exists, and after a power cut the newest or the one before it.
/// 1, 10, 100, …: when a failure that repeats is worth another warning.
fn is_power_of_ten(n: u64) -> bool {
    n > 0 && 10u64.pow(n.ilog10()) == n
}

/// A write past the process's file-size limit (`ulimit -f`, `prlimit --fsize`) raises
/// SIGXFSZ, whose default action ends the process. Handled, the write fails with EFBIG
/// instead, which the snapshot and the run log treat like a full disk: counted, warned
/// about, retried. (Linux numbers SIGXFSZ 25.)
fn survive_file_size_limit() {
    #[cfg(target_os = "linux")]
    if let Ok(mut xfsz) = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::from_raw(25))
    {
        tokio::spawn(async move { while xfsz.recv().await.is_some() {} });
    }
}

/// Test hook for the crash tests: with `FLEET_CRASH_AT=POINT:N` the process aborts (as
/// under `kill -9`: no destructor, no flush) the N-th time it reaches `point`:
/// `snapshot-written` (the new snapshot fsynced, not yet in place), `snapshot-renamed` (in
/// place, the folder not yet fsynced), `log-written` (a record appended, nothing after it).
fn crash_point(point: &str) {
    use std::sync::OnceLock;
    use std::sync::atomic::{AtomicU32, Ordering};
    static PLAN: OnceLock<Option<(String, u32)>> = OnceLock::new();
    static SEEN: AtomicU32 = AtomicU32::new(0);
    let plan = PLAN.get_or_init(|| {
        let value = std::env::var("FLEET_CRASH_AT").ok()?;
        let (name, n) = value.split_once(':')?;
        Some((name.to_string(), n.parse().ok()?))
    });
    if let Some((name, n)) = plan
        && name == point
        && SEEN.fetch_add(1, Ordering::Relaxed) + 1 == *n
    {
        eprintln!("crash hook: aborting at {point} #{n}");
        std::process::abort();
    }
}

fn write_snapshot(dir: &Path, snap: &Snapshot) -> Result<()> {
    use std::io::Write;
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!("{SNAPSHOT_FILE}.tmp"));
    let mut file = std::fs::File::create(&tmp)?;
    file.write_all(&serde_json::to_vec(snap)?)?;
    file.sync_all()?;
    drop(file);
    crash_point("snapshot-written");
    let current = dir.join(SNAPSHOT_FILE);
    if current.exists() {
        let link = dir.join(format!("{PREVIOUS_SNAPSHOT_FILE}.tmp"));
        let _ = std::fs::remove_file(&link);
        std::fs::hard_link(&current, &link)?;
        std::fs::rename(&link, dir.join(PREVIOUS_SNAPSHOT_FILE))?;
    }
    std::fs::rename(&tmp, &current)?;
    crash_point("snapshot-renamed");
    std::fs::File::open(dir)?.sync_all()?;
    Ok(())
}

fn read_snapshot(path: &Path) -> Result<Snapshot> {
    let text = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_slice(&text).with_context(|| format!("parsing {}", path.display()))
}

/// The newest readable snapshot in `dir`: the current one, or (with a warning) the one
/// before it when the current one is missing or unreadable. `Ok(None)` when there is
/// none; an error when snapshots exist but none can be read.
fn load_snapshot(dir: &Path) -> Result<Option<Snapshot>> {
    let (current, previous) = (dir.join(SNAPSHOT_FILE), dir.join(PREVIOUS_SNAPSHOT_FILE));
    if !current.exists() && !previous.exists() {
        return Ok(None);
    }
    let newest = if current.exists() { Some(read_snapshot(&current)) } else { None };
    match newest {
        Some(Ok(snap)) => Ok(Some(snap)),
        newest => {
            let why = match &newest {
                Some(Err(e)) => format!("{e:#}"),
                _ => format!("{} is missing", current.display()),
            };
            if !previous.exists() {
                anyhow::bail!(
                    "cannot resume: {why}; no previous snapshot (remove the state folder to start afresh)"
                );
            }
            let snap = read_snapshot(&previous).with_context(|| {
                format!("cannot resume: {why}; the previous snapshot is unreadable too")
            })?;
            tracing::warn!("newest snapshot unusable ({why}); resuming from the previous one");
            Ok(Some(snap))
        }
    }
}

/// How a coordinator starts: restored exactly from a snapshot, not yet resumed (see
/// `Shell::begin_or_resume`), with its clock, the run it was recording and its count of
/// changes; or fresh, with a new plan epoch.
struct Start {
    core: Coordinator,
    t_s: f64,
    run: Option<String>,
    /// Resumed: the snapshot's count of changes (`Some(None)`: not known).
    resumed: Option<Option<u64>>,
}

/// The coordinator to start with: from `snapshot` (with its clock and the run it was
/// recording), else a fresh one.
fn core_from(cfg: CoordinatorConfig, snapshot: Option<Snapshot>) -> Result<Start> {
    if let Some(snap) = snapshot {
        let t = snap.t_s;
        let run = snap.run.clone();
        tracing::info!(
            area_m2 = snap.global.area(),
            map_version = snap.map_version,
            t_s = t,
            run = run.as_deref().unwrap_or("-"),
            world = snap.fleet.as_ref().map_or("-", |f| f.world.as_str()),
            "resuming from snapshot"
        );
        let resumed = Some(snap.log_events);
        return Ok(Start { core: Coordinator::restore(cfg, snap)?, t_s: t, run, resumed });
    }
    let core = Coordinator::new(cfg).with_plan_epoch(new_plan_epoch());
    Ok(Start { core, t_s: 0.0, run: None, resumed: None })
}

/// A plan epoch for a new exploration: the clock's nanoseconds and the process id folded
/// to 32 bits (never the 0 of snapshots that predate epochs).
fn new_plan_epoch() -> u32 {
    let id = bus::new_run_id();
    #[expect(clippy::cast_possible_truncation, reason = "folded to 32 bits on purpose")]
    let folded = (id ^ (id >> 32)) as u32;
    folded.max(1)
}

/// Why exploration ended, in words (kept in snapshots).
fn describe_done(d: &DoneReason) -> String {
    match d {
        DoneReason::Complete { free_edge_m, .. } => {
            format!("complete, {:.2} m of free edge left", free_edge_m.max(0.0))
        }
        DoneReason::NothingReachable { free_edge_m } => {
            format!("nothing reachable, {:.2} m of free edge out of reach", free_edge_m.max(0.0))
        }
    }
}

fn unix_secs() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// The snapshot to start from. `--fresh` starts empty (the caller sets the folder's
/// snapshots aside once it owns the root); `--resume` insists on one; without either an unfinished exploration is resumed
/// and a finished one refused (a second run with the same folder must not "complete"
/// at once on the old map).
fn starting_snapshot(dir: Option<&Path>, fresh: bool, resume: bool) -> Result<Option<Snapshot>> {
    let Some(dir) = dir else { return Ok(None) };
    if fresh {
        return Ok(None);
    }
    let snap = load_snapshot(dir)?;
    match &snap {
        None if resume => anyhow::bail!(
            "--resume: {} holds no snapshot to resume (leave --resume out to start a new exploration)",
            dir.display()
        ),
        Some(s) if !resume => {
            if let Some(why) = &s.finished {
                anyhow::bail!(
                    "{} holds a finished exploration ({why}; map {:.2} m², world {}, run {}): \
                     pass --fresh to start a new one (the old snapshots are moved to a \
                     replaced-* folder), or --resume to reopen this one",
                    dir.display(),
                    s.global.area(),
                    s.fleet.as_ref().map_or("unknown", |f| f.world.as_str()),
                    s.run.as_deref().unwrap_or("unnamed"),
                );
            }
        }
        _ => {}
    }
    Ok(snap)
}

/// Moves the snapshots of `dir` into `dir/replaced-<unix seconds>/`.
fn set_aside(dir: &Path) -> Result<()> {
    let files: Vec<PathBuf> = [SNAPSHOT_FILE, PREVIOUS_SNAPSHOT_FILE]
        .iter()
        .map(|f| dir.join(f))
        .filter(|p| p.exists())
        .collect();
    if files.is_empty() {
        return Ok(());
    }
    let aside = dir.join(format!("replaced-{}-{}", unix_secs(), std::process::id()));
    std::fs::create_dir_all(&aside).with_context(|| format!("creating {}", aside.display()))?;
    for f in files {
        let to = aside.join(f.file_name().unwrap_or_default());
        std::fs::rename(&f, &to).with_context(|| format!("moving {} aside", f.display()))?;
    }
    std::fs::File::open(dir)?.sync_all()?;
    tracing::info!(to = %aside.display(), "--fresh: the earlier snapshots are set aside");
    Ok(())
}

/// The sensor flags, checked before anything starts.
fn check_flags(params: &super::FleetParams) -> Result<()> {
    let default_radius = shared_map::nbv::NbvConfig::default().robot_radius_m;
    let range = params.range_max_m.unwrap_or(2.0);
    let radius = params.robot_radius_m.unwrap_or(default_radius);
    CoordinatorConfig::for_sensor(Strategy::Nbv, range, Some(radius))
        .map_err(|e| anyhow!("--range-max-m / --robot-radius-m: {e}"))?;
    Ok(())
}

/// Settings known without asking the robots: `--range-max-m` (with `--robot-radius-m`,
/// else the snapshot's radius, else the NBV default), else the resumed snapshot's. Flags
/// that contradict the snapshot's map are refused. `None`: learn them from the robots.
fn settings_without_robots(
    params: &super::FleetParams,
    snap: Option<&Snapshot>,
) -> Result<Option<FleetSettings>> {
    let kept = snap.and_then(|s| s.fleet.clone());
    if let Some(k) = &kept {
        let clash = |flag: &str, given: Option<f64>, kept: f64| match given {
            Some(v) if (v - kept).abs() > 1e-3 => Err(anyhow!(
                "{flag} {v} contradicts the snapshot being resumed (its map was made with \
                 {kept}): leave {flag} out, give {kept}, or pass --fresh for a new exploration"
            )),
            _ => Ok(()),
        };
        clash("--range-max-m", params.range_max_m, k.range_max_m)?;
        clash("--robot-radius-m", params.robot_radius_m, k.robot_radius_m)?;
        return Ok(kept);
    }
    let default_radius = shared_map::nbv::NbvConfig::default().robot_radius_m;
    Ok(params.range_max_m.map(|range_max_m| FleetSettings {
        world: String::new(),
        range_min_m: 0.0,
        range_max_m,
        robot_radius_m: params.robot_radius_m.unwrap_or(default_radius),
    }))
}

/// Waits for the first robot announcing itself on `robot/<n>/info` and takes its sensor
/// (and size, unless `--robot-radius-m` is given) and world.
async fn learn_settings(
    session: &zenoh::Session,
    keys: &KeySpace,
    params: &super::FleetParams,
) -> Result<FleetSettings> {
    let (tx, rx) = std::sync::mpsc::sync_channel(64);
    let key = keys.all_robots(RobotTopic::RobotInfo);
    let _sub = bus::subscribe(session, &key, move |m| {
        let _ = tx.try_send(m);
    })
    .await?;
    let since = Instant::now();
    let mut told = Duration::ZERO;
    tracing::info!(
        %key,
        "waiting for a robot to announce its sensor (or start with --range-max-m and --robot-radius-m)"
    );
    loop {
        while let Ok(m) = rx.try_recv() {
            let Some(Topic::RobotInfo(robot)) = keys.parse(&m.key) else { continue };
            match bus::decode::<NodeInfo>(&m.payload) {
                Ok(info) if info.node == NodeRole::Robot(robot) => {
                    let radius = params
                        .robot_radius_m
                        .or((info.robot_radius_m > 0.0)
                            .then(|| NodeInfo::metres(info.robot_radius_m)))
                        .unwrap_or(shared_map::nbv::NbvConfig::default().robot_radius_m);
                    let settings = FleetSettings {
                        world: info.world.clone(),
                        range_min_m: NodeInfo::metres(info.sensor.range_min_m),
                        range_max_m: NodeInfo::metres(info.sensor.range_max_m),
                        robot_radius_m: radius,
                    };
                    // A network message must not end the coordinator: settings it cannot
                    // run with are ignored, and the wait goes on.
                    if let Err(e) = CoordinatorConfig::for_sensor(
                        Strategy::Nbv,
                        settings.range_max_m,
                        Some(settings.robot_radius_m),
                    ) {
                        tracing::warn!(%robot, "announced settings unusable ({e}); still waiting");
                        continue;
                    }
                    tracing::info!(
                        %robot,
                        world = %settings.world,
                        range_max_m = settings.range_max_m,
                        robot_radius_m = settings.robot_radius_m,
                        "sensor and robot size taken from the robot's announcement"
                    );
                    return Ok(settings);
                }
                Ok(info) => {
                    tracing::warn!(key = %m.key, node = ?info.node, "announcement on another robot's key ignored")
                }
                Err(r) => tracing::warn!(key = %m.key, "bad announcement ignored: {r}"),
            }
        }
        if since.elapsed() >= told + Duration::from_secs(10) {
            told = since.elapsed();
            if told > Duration::from_secs(1) {
                tracing::warn!(
                    %key,
                    waited_s = told.as_secs(),
                    "still no robot announcement: are robots (or sim-fleet) on this root? \
                     Give --range-max-m to start without one"
                );
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// One coordinator per root: two would hand out conflicting targets and fight over the
/// map. Refuses when another coordinator's liveliness token is held, else declares it.
/// A killed coordinator's token goes when its session does (a few hundred ms on loopback);
/// the query is repeated for up to 3 s so a restart right after a crash is not refused.
async fn claim_the_root(
    session: &zenoh::Session,
    keys: &KeySpace,
) -> Result<zenoh::liveliness::LivelinessToken> {
    let alive = keys.key(Topic::CoordinatorAlive);
    // Peers found through gossip need a moment to link up before a query can reach them.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let since = Instant::now();
    loop {
        let replies = session
            .liveliness()
            .get(&alive)
            .timeout(Duration::from_millis(1000))
            .await
            .map_err(|e| anyhow!("{e}"))?;
        let mut held = false;
        while let Ok(reply) = replies.recv_async().await {
            held |= reply.result().is_ok();
        }
        if !held {
            break;
        }
        if since.elapsed() > Duration::from_secs(3) {
            anyhow::bail!(
                "root `{}` already has a coordinator (liveliness token {alive} is held): \
                 refusing to start a second one; stop it, or use another --root (a coordinator \
                 that died without closing its session holds it until its lease ends, 10 s by \
                 default)",
                keys.root()
            );
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    session.liveliness().declare_token(&alive).await.map_err(|e| anyhow!("{e}"))
}

/// Runs until Ctrl-C.
pub async fn run(args: RunArgs) -> Result<()> {
    // Everything that can be checked without the network, before anything starts.
    let keys = args.bus.keys()?;
    survive_file_size_limit();
    args.bus.validate()?;
    if let Some(dir) = &args.state_dir {
        bus::check_writable_dir(dir, "--state-dir").map_err(anyhow::Error::msg)?;
    }
    if !args.no_record {
        bus::check_writable_dir(&args.runs_dir, "--runs-dir").map_err(anyhow::Error::msg)?;
    }
    if let Some(name) = &args.run_name
        && protocol::RunName::new(name).is_err()
    {
        anyhow::bail!("--run-name `{name}`: use letters, digits, `-`, `_`, `.`");
    }
    check_flags(&args.params)?;
    let snapshot = starting_snapshot(args.state_dir.as_deref(), args.fresh, args.resume)?;
    let known = settings_without_robots(&args.params, snapshot.as_ref())?;
    let learned = known.is_none();
    if !args.no_record {
        let resumed_run = snapshot.as_ref().and_then(|s| s.run.as_deref());
        if let Some(name) = &args.run_name
            && resumed_run != Some(name.as_str())
            && args.runs_dir.join(name).join(coordinator::record::LOG_FILE).exists()
        {
            anyhow::bail!(
                "--run-name {name}: {} already holds a recorded run (appending another \
                 exploration to it would make its replay meaningless): choose another name, \
                 or resume that run from its --state-dir",
                args.runs_dir.join(name).display()
            );
        }
    }
    let view = match args.rerun {
        viz::RerunSink::Off => viz::Viewer::off(),
        ref sink => viz::Viewer::open("fleet-coordinator", sink).unwrap_or_else(|e| {
            tracing::warn!("Rerun view unavailable: {e}");
            viz::Viewer::off()
        }),
    };
    args.bus.check_identity(&protocol::access::Role::Coordinator.username())?;
    let session = args.bus.open().await.context("opening the Zenoh session")?;
    let _token = claim_the_root(&session, &keys).await?;
    // Only now, as the root's one coordinator: a second `--fresh` coordinator that is
    // refused must not have moved the running one's snapshots.
    if args.fresh
        && let Some(dir) = &args.state_dir
    {
        set_aside(dir)?;
    }
    let mut shutdown = std::pin::pin!(bus::shutdown_signal(args.exit_on_stdin_close));
    let settings = match known {
        Some(s) => s,
        None => tokio::select! {
            s = learn_settings(&session, &keys, &args.params) => s?,
            why = &mut shutdown => {
                tracing::info!("{why}: leaving");
                return Ok(());
            }
        },
    };
    let cfg = CoordinatorConfig::for_sensor(
        Strategy::Nbv,
        settings.range_max_m,
        Some(settings.robot_radius_m),
    )?;
    // Local-map vertices lie within the ranger's reach of the scan pose (walls at most at
    // the range, free curves inside it); a margin covers float rounding and placement.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
    )]
    let reach_m = (cfg.nbv.range_max_m * 1.1 + 0.3) as f32;
    let Start { core, t_s: t0, run: resumed_run, resumed } = core_from(cfg, snapshot)?;
    let latest_map = Arc::new(Mutex::new(Vec::new()));
    let mut shell = Shell {
        keys: keys.clone(),
        driver: Driver::new(core),
        rng: StdRng::seed_from_u64(args.seed),
        counters: Arc::new(Counters::default()),
        t: t0,
        clock: stamp(t0),
        fleet_clock: if t0 > 0.0 {
            FleetClock::starting_at(stamp(t0))
        } else {
            FleetClock::default()
        },
        reach_m,
        alive: BTreeSet::new(),
        poses: BTreeMap::new(),
        last_seq: BTreeMap::new(),
        pending: BTreeMap::new(),
        gave_up: BTreeMap::new(),
        sent: BTreeMap::new(),
        resend: BTreeSet::new(),
        scan_wait: Duration::from_millis(args.scan_wait_ms),
        paused: false,
        log: None,
        changes: 0,
        lineage_ok: true,
        runs_dir: args.runs_dir.clone(),
        state_dir: args.state_dir.clone(),
        last_plans: Vec::new(),
        published_version: u64::MAX,
        snapshot_version: (0, 0, false),
        log_errors: 0,
        log_recovered: true,
        snapshot_errors: 0,
        run_name: None,
        latest_map: latest_map.clone(),
        map_sender: protocol::map_delta::MapSender::default(),
        log_needs_keyframe: false,
        view,
        sightings: BTreeMap::new(),
        ack_due: false,
        settings,
        run_id: bus::new_run_id(),
        resumed_at: None,
        info_sent: None,
        done_logged: false,
        learned,
    };
    let mut held = None;
    if !args.no_record {
        // A resumed coordinator appends to the run it resumes (one run, one log), unless
        // told otherwise.
        // The pid too: two coordinators started in one second never share a log.
        let name = args
            .run_name
            .clone()
            .or(resumed_run)
            .unwrap_or_else(|| format!("run-{}-{}", unix_secs(), std::process::id()));
        held = shell.open_log(&name);
    }
    shell.begin_or_resume(resumed, held.as_ref());
    drop(held);
    // Late joiners (viewers, restarted agents) and receivers that lost a delta get the
    // latest version as a keyframe on request (in parts, in order, when it is large).
    bus::serve_latest(&session, &keys.key(Topic::GlobalMap), latest_map.clone()).await?;
    // One ordered input stream: every subscription's callback feeds the same channel (never
    // blocking Zenoh). Our own publications (targets, global map, counters) are not
    // subscribed: a process must not wait on itself.
    // Bounded per source (key): a flood on one key evicts its own oldest inputs, never
    // another robot's, and the queue's memory is capped (see `bus::inbox`).
    let inbox: Arc<Inbox<Input>> = Arc::new(Inbox::new(InboxLimits::default()));
    let mut subscriptions = Vec::new();
    let inputs = [
        keys.all_robots(RobotTopic::Scan),
        keys.all_robots(RobotTopic::RobotPose),
        keys.all_robots(RobotTopic::RobotStatus),
        keys.all_robots(RobotTopic::Telemetry),
        keys.all_robots(RobotTopic::RobotPath),
        keys.all_robots(RobotTopic::LocalMap),
        keys.all_robots(RobotTopic::AgentStats),
        keys.all_robots(RobotTopic::AgentStatus),
        keys.all_marker_poses(),
        keys.key(Topic::Control),
    ];
    for key in inputs {
        let keys = keys.clone();
        subscriptions.push(
            bus::subscribe_into(&session, &key, &inbox, &shell.counters, move |m| {
                // Keys outside the table (a `*` matched an invented chunk) are not queued.
                keys.parse(&m.key).is_some().then_some(Input::Sample(m))
            })
            .await?,
        );
    }
    // Announcements (about one per node per second) stay out of the ordered stream: they
    // change no map and hold no simulator's clock, and handled as inputs they made every
    // one of them a point where planning could run. A bounded channel, read each tick.
    let (info_tx, info_rx) = std::sync::mpsc::sync_channel::<bus::Inbound>(256);
    for key in [keys.all_robots(RobotTopic::RobotInfo), keys.all_robots(RobotTopic::AgentInfo)] {
        let tx = info_tx.clone();
        subscriptions.push(
            bus::subscribe(&session, &key, move |m| {
                let _ = tx.try_send(m);
            })
            .await?,
        );
    }
    let alive_inbox = inbox.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.all_robots(RobotTopic::AgentAlive))
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let source = format!("liveliness {key}");
            let input = Input::Alive { key, alive: sample.kind() == SampleKind::Put };
            let _ = alive_inbox.push(&source, input, 0);
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    tracing::info!(
        root = keys.root(),
        world = %shell.settings.world,
        range_max_m = shell.settings.range_max_m,
        robot_radius_m = shell.settings.robot_radius_m,
        "coordinator up"
    );
    shell.announce(&session).await;
    loop {
        let (input, ack) = tokio::select! {
            input = inbox.pop() => (Some(input), false),
            _ = tick.tick() => {
                shell.take_announcements(&info_rx);
                shell.snapshot();
                shell.announce(&session).await;
                (None, true)
            }
            why = &mut shutdown => {
                tracing::info!("{why}: final snapshot, leaving");
                shell.snapshot();
                break;
            }
        };
        let ack = match input {
            Some(input) => shell.handle(input) || ack,
            None => ack,
        };
        shell.settle(&session, ack).await;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn snap(plan_id: u32) -> Snapshot {
        let cfg = CoordinatorConfig::for_sensor(Strategy::Nbv, 2.0, None)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut s =
            Coordinator::new(cfg).snapshot(1.0).unwrap_or_else(|| unreachable!("NBV by default"));
        s.plan_id = plan_id;
        s
    }

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fleet-snap-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn the_newest_snapshot_is_used_and_the_previous_is_kept() {
        let dir = temp_dir("newest");
        assert!(load_snapshot(&dir).unwrap_or_else(|e| panic!("{e:#}")).is_none());
        write_snapshot(&dir, &snap(3)).unwrap_or_else(|e| panic!("{e:#}"));
        write_snapshot(&dir, &snap(7)).unwrap_or_else(|e| panic!("{e:#}"));
        let loaded = load_snapshot(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(loaded.map(|s| s.plan_id), Some(7));
        assert_eq!(
            read_snapshot(&dir.join(PREVIOUS_SNAPSHOT_FILE)).map(|s| s.plan_id).ok(),
            Some(3)
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_corrupt_or_missing_newest_snapshot_falls_back_and_plan_ids_move_ahead() {
        let dir = temp_dir("fallback");
        write_snapshot(&dir, &snap(3)).unwrap_or_else(|e| panic!("{e:#}"));
        write_snapshot(&dir, &snap(7)).unwrap_or_else(|e| panic!("{e:#}"));
        // A torn write of the newest (a disk that lied about fsync, a bad sector).
        std::fs::write(dir.join(SNAPSHOT_FILE), b"{\"format\": 1, \"t_s\"")
            .unwrap_or_else(|e| panic!("{e}"));
        let loaded = load_snapshot(&dir).unwrap_or_else(|e| panic!("{e:#}")).map(|s| s.plan_id);
        assert_eq!(loaded, Some(3));
        // Plans up to 7 may have been sent from the lost snapshot: the resumed coordinator
        // never issues them again.
        let cfg = CoordinatorConfig::for_sensor(Strategy::Nbv, 2.0, None)
            .unwrap_or_else(|e| panic!("{e}"));
        let start = starting_snapshot(Some(&dir), false, false).unwrap_or_else(|e| panic!("{e:#}"));
        let mut core = core_from(cfg, start).unwrap_or_else(|e| panic!("{e:#}")).core;
        core.resume();
        let resumed = core.snapshot(0.0).map(|s| s.plan_id);
        assert_eq!(resumed, Some(3 + coordinator::core::PLAN_ID_JUMP_ON_RESUME));
        // A missing newest one (deleted by hand) falls back the same way.
        std::fs::remove_file(dir.join(SNAPSHOT_FILE)).unwrap_or_else(|e| panic!("{e}"));
        let loaded = load_snapshot(&dir).unwrap_or_else(|e| panic!("{e:#}")).map(|s| s.plan_id);
        assert_eq!(loaded, Some(3));
        // Both unreadable: a clear error, not a fresh start over a broken state.
        std::fs::write(dir.join(PREVIOUS_SNAPSHOT_FILE), b"junk").unwrap_or_else(|e| panic!("{e}"));
        let err = load_snapshot(&dir).map(|_| ()).unwrap_err();
        assert!(format!("{err:#}").contains("unreadable too"), "{err:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    fn params(range: Option<f64>, radius: Option<f64>) -> super::super::FleetParams {
        super::super::FleetParams { range_max_m: range, robot_radius_m: radius }
    }

    #[test]
    fn a_finished_snapshot_is_refused_unless_fresh_or_resume() {
        let dir = temp_dir("finished");
        let mut s = snap(4);
        s.finished = Some("complete, 0.10 m of free edge left".into());
        s.fleet = Some(FleetSettings {
            world: "two-rooms".into(),
            range_min_m: 0.03,
            range_max_m: 2.0,
            robot_radius_m: 0.08,
        });
        write_snapshot(&dir, &s).unwrap_or_else(|e| panic!("{e:#}"));
        let err = starting_snapshot(Some(&dir), false, false).map(|_| ()).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("finished exploration") && text.contains("--fresh"), "{text}");
        assert!(text.contains("two-rooms"), "{text}");
        // --resume reopens it.
        let resumed =
            starting_snapshot(Some(&dir), false, true).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(resumed.map(|s| s.plan_id), Some(4));
        // --fresh starts empty and keeps the old snapshots aside.
        let fresh = starting_snapshot(Some(&dir), true, false).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(fresh.is_none());
        assert!(dir.join(SNAPSHOT_FILE).exists(), "nothing moves before the root is ours");
        set_aside(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert!(!dir.join(SNAPSHOT_FILE).exists());
        let aside: Vec<_> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{e}"))
            .filter_map(Result::ok)
            .filter(|e| e.file_name().to_string_lossy().starts_with("replaced-"))
            .collect();
        assert_eq!(aside.len(), 1);
        assert!(aside[0].path().join(SNAPSHOT_FILE).exists());
        // Nothing left to resume: --resume says so.
        let err = starting_snapshot(Some(&dir), false, true).map(|_| ()).unwrap_err();
        assert!(format!("{err:#}").contains("no snapshot"), "{err:#}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn settings_come_from_flags_or_the_snapshot_and_contradictions_are_refused() {
        // No flags, no snapshot: learn from the robots.
        assert!(
            settings_without_robots(&params(None, None), None)
                .unwrap_or_else(|e| panic!("{e:#}"))
                .is_none()
        );
        let s = settings_without_robots(&params(Some(0.8), None), None)
            .unwrap_or_else(|e| panic!("{e:#}"))
            .unwrap_or_else(|| panic!("flags give the sensor"));
        assert!((s.range_max_m - 0.8).abs() < 1e-12);
        let mut kept = snap(1);
        kept.fleet = Some(FleetSettings {
            world: "arena".into(),
            range_min_m: 0.03,
            range_max_m: 0.8,
            robot_radius_m: 0.05,
        });
        let s = settings_without_robots(&params(None, None), Some(&kept))
            .unwrap_or_else(|e| panic!("{e:#}"))
            .unwrap_or_else(|| panic!("the snapshot gives the sensor"));
        assert_eq!(s.world, "arena");
        let err = settings_without_robots(&params(Some(2.0), None), Some(&kept)).unwrap_err();
        assert!(format!("{err:#}").contains("contradicts the snapshot"), "{err:#}");
    }
}
