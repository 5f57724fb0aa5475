//! The Zenoh shell around [`coordinator::Coordinator`]: one ordered input stream, the
//! clock taken from input stamps, lock-step counters for simulators, snapshots and logs.

use anyhow::{Context, Result, anyhow};
use bus::{BusArgs, Counters, Rejected};
use coordinator::core::{RobotObservation, Snapshot};
use coordinator::record::{Disposition, RunLog};
use coordinator::{Coordinator, CoordinatorConfig, Strategy};
use protocol::check::Check;
use protocol::codec::{self, WireMessage};
use protocol::keys::{KeySpace, RobotTopic, Topic};
use protocol::{
    Control, ExplorationState, FailureReason, GlobalMap, LocalMap, NodeRole, NodeStats, PlanRef,
    PoseEstimate, RejectReason, RobotId, RobotState, RobotStatus, Scan, TargetAssignment,
    Timestamp,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::nbv::DoneReason;
use shared_map::{Point2, Pose2};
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
    /// Keep a snapshot of the map and assignments here and resume from it on start.
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Folder of run logs (`<runs-dir>/<name>/messages.log`).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Name of the run to record (default: `run-<unix seconds>`); `Control::StartRun`
    /// switches to a new one. `--no-record` records nothing.
    #[arg(long)]
    run_name: Option<String>,
    /// Record nothing.
    #[arg(long)]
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
    Sample { key: String, payload: Vec<u8> },
    Alive { key: String, alive: bool },
}

struct Shell {
    keys: KeySpace,
    core: Coordinator,
    rng: StdRng,
    counters: Arc<Counters>,
    /// Fleet clock: the latest input stamp, seconds.
    t: f64,
    /// The same, exact.
    clock: Timestamp,
    alive: BTreeSet<u16>,
    poses: BTreeMap<u16, Pose2>,
    last_seq: BTreeMap<u16, u32>,
    /// Scans seen whose local map has not arrived: (seq, stamp, when seen).
    pending: BTreeMap<u16, (u32, Timestamp, Instant)>,
    scan_wait: Duration,
    paused: bool,
    log: Option<RunLog>,
    runs_dir: PathBuf,
    state_dir: Option<PathBuf>,
    planning_ms: Vec<f64>,
    last_plans: Vec<PlanRef>,
    published_version: u64,
    snapshot_version: (u64, u32),
    latest_map: Arc<Mutex<Vec<u8>>>,
    view: viz::Viewer,
    /// Released targets: robot → (lost at, target).
    released: BTreeMap<u16, (f64, Point2)>,
    /// The input just handled is one a simulator may be waiting on.
    ack_due: bool,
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

impl Shell {
    fn record(&mut self, d: Disposition, key: &str, payload: &[u8]) {
        if let Some(log) = &mut self.log {
            #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
            let micros = (self.t * 1e6) as u64;
            if let Err(e) = log.append(d, micros, key, payload) {
                tracing::error!(path = %log.path().display(), "run log write failed: {e}; recording stopped");
                self.log = None;
            }
        }
    }

    fn open_log(&mut self, name: &str) {
        let dir = self.runs_dir.join(name);
        match RunLog::open(&dir) {
            Ok(log) => {
                tracing::info!(path = %log.path().display(), "recording run");
                self.log = Some(log);
            }
            Err(e) => {
                tracing::error!(dir = %dir.display(), "cannot open the run log: {e}; not recording")
            }
        }
    }

    async fn publish<M: WireMessage>(
        &mut self,
        session: &zenoh::Session,
        key: &str,
        msg: &M,
    ) -> Result<()> {
        let bytes = codec::encode(msg).map_err(|e| anyhow!("{e}"))?;
        self.record(Disposition::Published, key, &bytes);
        bus::put(session, key, msg, &self.counters).await?;
        Ok(())
    }

    /// Handles one input; returns whether a simulator may be waiting on our counters.
    fn handle(&mut self, input: Input) -> bool {
        match input {
            Input::Alive { key, alive } => {
                let Some(Topic::AgentAlive(robot)) = self.keys.parse(&key) else { return false };
                if alive {
                    tracing::info!(%robot, "agent up");
                    self.alive.insert(robot.0);
                    self.core.found(robot);
                } else {
                    tracing::warn!(%robot, t_s = self.t, "agent lost (liveliness gone)");
                    self.alive.remove(&robot.0);
                    self.pending.remove(&robot.0);
                    if let Some(target) = self.core.lose(robot) {
                        tracing::warn!(%robot, t_s = self.t, x = target.x, y = target.y, "target released");
                        self.released.insert(robot.0, (self.t, target));
                    }
                }
                true
            }
            Input::Sample { key, payload } => {
                let Some(topic) = self.keys.parse(&key) else { return false };
                let result = self.handle_sample(topic, &payload);
                match result {
                    Ok(Some(d)) => {
                        self.counters.accepted(payload.len());
                        self.record(d, &key, &payload);
                    }
                    Ok(None) => {}
                    Err(r) => {
                        self.counters.reject(&key, &r);
                        self.record(Disposition::Rejected, &key, &payload);
                    }
                }
                std::mem::take(&mut self.ack_due)
            }
        }
    }

    fn advance(&mut self, s: Timestamp) {
        // The clock is kept in whole microseconds: a round trip through f64 seconds can
        // lose one, and a simulator waiting for `processed_until >= now` would wait forever.
        self.clock = self.clock.max(s);
        self.t = self.t.max(s.as_secs_f64());
    }

    fn known(&self, robot: RobotId) -> Result<(), Rejected> {
        if self.alive.contains(&robot.0) {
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
                self.advance(scan.stamp);
                self.ack_due = true;
                // Its local map travels through the agent and may overtake the scan: wait
                // only for maps not merged yet.
                let merged = self
                    .last_seq
                    .get(&robot.0)
                    .is_some_and(|&last| last >= scan.seq && scan.seq != 0);
                if self.alive.contains(&robot.0) && !merged {
                    self.pending.insert(robot.0, (scan.seq, scan.stamp, Instant::now()));
                }
                Ok(Some(Disposition::Received))
            }
            Topic::LocalMap(robot) => {
                let local: LocalMap = decode(payload)?;
                own(robot, local.robot)?;
                self.known(robot)?;
                if let Some(&last) = self.last_seq.get(&robot.0)
                    && local.scan_seq <= last
                    && local.scan_seq != 0
                {
                    return Err(Rejected {
                        reason: RejectReason::Stale,
                        detail: format!("local map of scan {} after scan {last}", local.scan_seq),
                    });
                }
                let region =
                    agent::wire::region_from_wire(&local.polygons).map_err(|e| Rejected {
                        reason: RejectReason::Invalid,
                        detail: format!("local map region: {e}"),
                    })?;
                self.advance(local.stamp);
                self.ack_due = true;
                self.last_seq.insert(robot.0, local.scan_seq);
                if self.pending.get(&robot.0).is_some_and(|p| p.0 <= local.scan_seq) {
                    self.pending.remove(&robot.0);
                }
                let at = agent::wire::pose_from_wire(local.pose);
                self.poses.entry(robot.0).or_insert(at);
                self.core.integrate_region(robot, &region, at.position, local.stamp.as_secs_f64());
                if self.view.is_enabled() {
                    self.view.set_sim_time(self.t);
                    self.view.global_map(self.core.map());
                }
                Ok(Some(Disposition::Applied))
            }
            Topic::RobotPose(robot) => {
                let pose: PoseEstimate = decode(payload)?;
                own(robot, pose.robot)?;
                self.advance(pose.stamp);
                self.poses.insert(robot.0, agent::wire::pose_from_wire(pose.pose));
                Ok(Some(Disposition::Received))
            }
            Topic::RobotStatus(robot) => {
                let status: RobotStatus = decode(payload)?;
                own(robot, status.robot)?;
                self.advance(status.stamp);
                let known =
                    self.alive.contains(&robot.0) || self.core.robots().contains_key(&robot.0);
                // A simulator waits for our word on waiting or failed robots only.
                self.ack_due |=
                    status.state == RobotState::WaitingForPath || status.failure.is_some();
                if let (true, Some(&pose)) = (known, self.poses.get(&robot.0)) {
                    self.core.observe(
                        robot,
                        RobotObservation {
                            pose,
                            waiting: status.state == RobotState::WaitingForPath,
                            stuck: matches!(status.failure, Some(FailureReason::Blocked)),
                        },
                    );
                }
                Ok(Some(Disposition::Received))
            }
            Topic::Control => {
                let control: Control = decode(payload)?;
                match control {
                    Control::Reset => {
                        tracing::warn!("reset: map cleared");
                        self.core.reset();
                        self.last_seq.clear();
                        return Ok(Some(Disposition::Applied));
                    }
                    Control::Pause => self.paused = true,
                    Control::Resume => self.paused = false,
                    Control::StartRun { name } => {
                        self.open_log(name.as_str());
                    }
                }
                Ok(Some(Disposition::Received))
            }
            Topic::MarkerPose(..) => {
                decode::<protocol::MarkerPose>(payload)?;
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
                    self.core.report_stalled(robot);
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
            Topic::GlobalMap => decode::<GlobalMap>(payload).map(|_| None),
            Topic::CoordinatorStats => decode::<NodeStats>(payload).map(|_| None),
            Topic::AgentAlive(_) => Ok(None),
        }
    }

    fn processed_until(&self) -> Timestamp {
        match self.pending.values().map(|p| p.1).min() {
            Some(oldest) => Timestamp { micros: oldest.micros.saturating_sub(1) },
            None => self.clock,
        }
    }

    fn exploration(&self) -> ExplorationState {
        #[allow(clippy::cast_possible_truncation)]
        match self.core.done() {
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
        let mut sorted = self.planning_ms.clone();
        sorted.sort_by(f64::total_cmp);
        let pick = |q: f64| {
            if sorted.is_empty() {
                return 0.0;
            }
            #[allow(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                clippy::cast_precision_loss
            )]
            let i = ((sorted.len() - 1) as f64 * q).round() as usize;
            #[allow(clippy::cast_possible_truncation)]
            let v = sorted[i] as f32;
            v
        };
        let (accepted, bytes_in, published, bytes_out) = self.counters.traffic();
        NodeStats {
            node: NodeRole::Coordinator,
            stamp: self.clock,
            processed_until: self.processed_until(),
            map_version: self.core.map_version(),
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
        self.pending.retain(|robot, (seq, _, seen)| {
            let keep = seen.elapsed() < wait;
            if !keep {
                tracing::warn!(robot, seq, "no local map for this scan: planning without it");
            }
            keep
        });
        if self.pending.len() != before {
            tracing::debug!("pending scans expired");
        }
    }

    /// Plans if due, publishes what changed; `ack` publishes the counters even when
    /// nothing was planned (a simulator waits for them).
    async fn settle(&mut self, session: &zenoh::Session, ack: bool) -> Result<()> {
        self.expire_pending();
        let mut planned = false;
        if !self.paused && self.pending.is_empty() && self.core.wants_plan(self.t) {
            let started = Instant::now();
            let plan = self.core.plan(self.t, &mut self.rng);
            let ms = started.elapsed().as_secs_f64() * 1e3;
            if plan.decided {
                self.planning_ms.push(ms);
            }
            self.last_plans.clear();
            for a in plan.back_offs.iter().chain(&plan.assignments) {
                self.last_plans.push(PlanRef { robot: a.robot, plan_id: a.plan_id });
                let key = self.keys.key(Topic::Target(a.robot));
                self.publish(session, &key, a).await?;
            }
            for a in &plan.assignments {
                let target = Point2::new(f64::from(a.target.x_m), f64::from(a.target.y_m));
                let adopted: Vec<u16> = self
                    .released
                    .iter()
                    .filter(|(_, (_, p))| p.distance(target) < 1e-3)
                    .map(|(&r, _)| r)
                    .collect();
                for lost in adopted {
                    if let Some((at, _)) = self.released.remove(&lost) {
                        tracing::warn!(
                            lost_robot = lost,
                            robot = %a.robot,
                            lost_at_s = at,
                            assigned_at_s = self.t,
                            "released target reassigned"
                        );
                    }
                }
            }
            if let Some(done) = plan.done {
                tracing::info!(?done, t_s = self.t, "exploration over");
            }
            if self.view.is_enabled() && plan.decided {
                self.view.set_sim_time(self.t);
                self.view.planning_ms(ms);
                self.view.candidates(&plan.candidates);
            }
            planned = true;
        }
        if self.core.map_version() != self.published_version {
            self.published_version = self.core.map_version();
            let map = self.core.map();
            #[allow(clippy::cast_possible_truncation)]
            let global = GlobalMap {
                version: self.core.map_version(),
                stamp: stamp(self.t),
                polygons: agent::wire::region_to_wire(map),
                area_m2: map.area() as f32,
                free_edge_m: map.free_edge_length() as f32,
            };
            let key = self.keys.key(Topic::GlobalMap);
            if let Ok(bytes) = codec::encode(&global)
                && let Ok(mut latest) = self.latest_map.lock()
            {
                *latest = bytes;
            }
            // Latest wins: a slow viewer misses a version rather than stalling us.
            if let Ok(bytes) = codec::encode(&global) {
                self.record(Disposition::Published, &key, &bytes);
            }
            bus::put_latest(session, &key, &global, &self.counters).await?;
        }
        // Snapshot before acknowledging: whatever a simulator saw acknowledged survives a
        // crash of this process.
        self.snapshot();
        if planned || ack {
            let key = self.keys.key(Topic::CoordinatorStats);
            let stats = self.stats();
            bus::put_latest(session, &key, &stats, &self.counters).await?;
        }
        Ok(())
    }

    fn snapshot(&mut self) {
        let Some(dir) = &self.state_dir else { return };
        let version = (self.core.map_version(), self.last_plans.last().map_or(0, |p| p.plan_id));
        if version == self.snapshot_version {
            return;
        }
        let Some(snap) = self.core.snapshot(self.t) else { return };
        match write_snapshot(dir, &snap) {
            Ok(()) => self.snapshot_version = version,
            Err(e) => tracing::error!(dir = %dir.display(), "snapshot failed: {e:#}"),
        }
    }
}

const SNAPSHOT_FILE: &str = "snapshot.json";

/// Writes atomically: a killed process leaves the previous snapshot or the new one.
fn write_snapshot(dir: &Path, snap: &Snapshot) -> Result<()> {
    std::fs::create_dir_all(dir)?;
    let tmp = dir.join(format!("{SNAPSHOT_FILE}.tmp"));
    std::fs::write(&tmp, serde_json::to_vec(snap)?)?;
    std::fs::rename(&tmp, dir.join(SNAPSHOT_FILE))?;
    Ok(())
}

fn load_snapshot(dir: &Path) -> Result<Option<Snapshot>> {
    let path = dir.join(SNAPSHOT_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let snap =
        serde_json::from_slice(&text).with_context(|| format!("parsing {}", path.display()))?;
    Ok(Some(snap))
}

fn core_from(cfg: CoordinatorConfig, state_dir: Option<&Path>) -> Result<(Coordinator, f64)> {
    if let Some(dir) = state_dir
        && let Some(snap) = load_snapshot(dir)?
    {
        let t = snap.t_s;
        tracing::info!(
            dir = %dir.display(),
            area_m2 = snap.global.area(),
            map_version = snap.map_version,
            t_s = t,
            "resuming from snapshot"
        );
        return Ok((Coordinator::from_snapshot(cfg, snap)?, t));
    }
    Ok((Coordinator::new(cfg), 0.0))
}

/// Runs until Ctrl-C.
pub async fn run(args: RunArgs) -> Result<()> {
    let cfg = args.params.config()?;
    debug_assert_eq!(cfg.strategy, Strategy::Nbv);
    let keys = args.bus.keys()?;
    let (core, t0) = core_from(cfg, args.state_dir.as_deref())?;
    let view = match args.rerun {
        viz::RerunSink::Off => viz::Viewer::off(),
        ref sink => viz::Viewer::open("fleet-coordinator", sink).unwrap_or_else(|e| {
            tracing::warn!("Rerun view unavailable: {e}");
            viz::Viewer::off()
        }),
    };
    let session = args.bus.open().await.context("opening the Zenoh session")?;
    let latest_map = Arc::new(Mutex::new(Vec::new()));
    let mut shell = Shell {
        keys: keys.clone(),
        core,
        rng: StdRng::seed_from_u64(args.seed),
        counters: Arc::new(Counters::default()),
        t: t0,
        clock: stamp(t0),
        alive: BTreeSet::new(),
        poses: BTreeMap::new(),
        last_seq: BTreeMap::new(),
        pending: BTreeMap::new(),
        scan_wait: Duration::from_millis(args.scan_wait_ms),
        paused: false,
        log: None,
        runs_dir: args.runs_dir.clone(),
        state_dir: args.state_dir.clone(),
        planning_ms: Vec::new(),
        last_plans: Vec::new(),
        published_version: u64::MAX,
        snapshot_version: (0, 0),
        latest_map: latest_map.clone(),
        view,
        released: BTreeMap::new(),
        ack_due: false,
    };
    if !args.no_record {
        let name = args.run_name.clone().unwrap_or_else(|| {
            let secs = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            format!("run-{secs}")
        });
        if protocol::RunName::new(&name).is_err() {
            anyhow::bail!("--run-name `{name}`: use letters, digits, `-`, `_`, `.`");
        }
        shell.open_log(&name);
    }
    // Late joiners (viewers, restarted agents) get the latest map on request.
    let map_key = keys.key(Topic::GlobalMap);
    let queryable = session.declare_queryable(&map_key).await.map_err(|e| anyhow!("{e}"))?;
    let served = latest_map.clone();
    tokio::spawn(async move {
        while let Ok(query) = queryable.recv_async().await {
            let bytes = served.lock().map(|b| b.clone()).unwrap_or_default();
            if !bytes.is_empty() {
                let key = query.key_expr().clone();
                if let Err(e) = query.reply(key, bytes).await {
                    tracing::warn!("map query reply failed: {e}");
                }
            }
        }
    });
    // One ordered input stream: every subscription's callback feeds the same channel (never
    // blocking Zenoh). Our own publications (targets, global map, counters) are not
    // subscribed: a process must not wait on itself.
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<Input>();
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
        let tx = tx.clone();
        subscriptions.push(
            bus::subscribe(&session, &key, move |m| {
                let _ = tx.send(Input::Sample { key: m.key, payload: m.payload });
            })
            .await?,
        );
    }
    let alive_tx = tx.clone();
    let _alive = session
        .liveliness()
        .declare_subscriber(keys.all_robots(RobotTopic::AgentAlive))
        .history(true)
        .callback(move |sample| {
            let key = sample.key_expr().as_str().to_string();
            let _ = alive_tx.send(Input::Alive { key, alive: sample.kind() == SampleKind::Put });
        })
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut tick = tokio::time::interval(Duration::from_millis(500));
    tracing::info!(root = keys.root(), "coordinator up");
    loop {
        let (input, ack) = tokio::select! {
            Some(input) = rx.recv() => (Some(input), false),
            _ = tick.tick() => {
                shell.snapshot();
                (None, true)
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("interrupted: final snapshot, leaving");
                shell.snapshot();
                break;
            }
        };
        let ack = match input {
            Some(input) => shell.handle(input) || ack,
            None => ack,
        };
        shell.settle(&session, ack).await?;
    }
    Ok(())
}
