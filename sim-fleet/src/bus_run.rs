//! The simulated fleet against agent and coordinator *processes* over Zenoh
//! (`sim-fleet run --bus zenoh`).
//!
//! Virtual robots publish on the keys a real robot uses (`robot/<id>/scan`, `pose`,
//! `status`) and take their paths from `robot/<id>/path`. The simulated clock stays in
//! charge: after a scan, a robot starting to wait for a path, or a status round while a
//! robot waits, the simulator stops its clock until the coordinator's counters say every
//! input up to now has been handled (`processed_until`) and the paths of that decision
//! have arrived — so a decision takes no simulated time, whatever the machine's speed.
//! A wait that times out (lost message, restarting coordinator) is counted, never fatal.
//!
//! With `processes`, the coordinator and one agent per robot are started as child
//! processes connected to the simulator's loopback endpoint (multicast scouting off).
//! Fault hooks for tests: drop a fraction of scans and paths at random (seeded); duplicate,
//! reorder and delay them ([`crate::faults`], seeded; the simulator checks that no robot
//! drives a path older than one it already took); kill an agent at a simulated time; kill
//! and restart the coordinator (same `--state-dir`).

use crate::fleet::{BUMPER_S, Outcome, RunConfig, RunError, Sim};
use anyhow::{Context, Result, anyhow, bail};
use bus::{BusArgs, Counters};
use map_wire::{point_from_wire, pose_to_wire, region_from_wire};
use protocol::access::Role;
use protocol::keys::{KeySpace, RobotTopic, Topic};
use protocol::map_delta::{Followed, MapFollower};
use protocol::{
    ExplorationState, GlobalMap, NodeInfo, NodeRole, NodeStats, PoseCovariance, PoseEstimate,
    PoseSource, RobotId, RobotState, TargetAssignment,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;
use shared_map::SafeRegion;
use shared_map::nbv::DoneReason;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::faults::{FaultConfig, FaultCounts, FaultLayer};
use crate::mqtt_robots::{MqttRobots, MqttTarget};
use crate::worlds::WorldSpec;

/// Options of a run over Zenoh.
#[derive(Debug, Clone, Default)]
pub struct BusOptions {
    /// The simulator's own session (`--listen` empty: a free loopback port is picked).
    pub bus: BusArgs,
    /// Start the coordinator and the agents as child processes.
    pub processes: bool,
    /// Where the `agent` and `coordinator` binaries are (default: next to this one).
    pub bin_dir: Option<PathBuf>,
    /// Children's logs go here (default: a temporary folder).
    pub log_dir: Option<PathBuf>,
    /// Test hook: drop this fraction of scans (outgoing) and paths (incoming), seeded.
    pub drop_fraction: f64,
    /// Test hook: duplicate, reorder and delay scans (outgoing) and paths (incoming).
    pub faults: FaultConfig,
    /// Passed to the coordinator.
    pub state_dir: Option<PathBuf>,
    /// Passed to the coordinator (`None`: it records nothing).
    pub runs_dir: Option<PathBuf>,
    /// Passed to the coordinator.
    pub run_name: Option<String>,
    /// Test hook: kill the agent of this robot at this simulated time.
    pub kill_agent: Option<(RobotId, f64)>,
    /// Test hook: kill the coordinator at this simulated time and start it again.
    pub restart_coordinator_at: Option<f64>,
    /// Test hook: the first coordinator aborts itself at an injected point inside its
    /// snapshot or log writes (`POINT:N`, see the coordinator's `FLEET_CRASH_AT`); the
    /// simulator starts it again and the run goes on.
    pub crash_coordinator_at: Option<String>,
    /// Longest wait for the coordinator per synchronisation, milliseconds.
    pub sync_timeout_ms: u64,
    /// Longest wait for the coordinator and every robot's agent to come up, seconds
    /// (0: 30 s).
    pub startup_wait_s: u64,
    /// Start the coordinator with `--fresh` (its `--state-dir` snapshots set aside; a
    /// coordinator restarted by the test hook resumes as usual).
    pub fresh: bool,
    /// Keep the children's logs when they went to a temporary folder (by default it is
    /// removed after a run that went well, and kept, with a message naming it, otherwise).
    pub keep_logs: bool,
    /// A lab folder (`fleet-deploy secure`): every process is a client of the lab's router,
    /// each with its own identity's file.
    pub secure: Option<PathBuf>,
    /// `--bus mqtt`: the robots talk MQTT to a `fleet-bridge` instead of Zenoh.
    pub mqtt: Option<MqttRun>,
    /// Test hook: kill the bridge this run started (`kill -9`) at this simulated time and
    /// start it again on the same port.
    pub restart_bridge_at: Option<f64>,
}

/// How the robots reach MQTT (`--bus mqtt`).
#[derive(Debug, Clone, Default)]
pub struct MqttRun {
    /// An external bridge, `HOST:PORT` (needs `users`); `None`: the run starts
    /// `fleet-bridge` itself on `listen`.
    pub bridge: Option<String>,
    /// Where the bridge this run starts listens, `HOST:PORT` (port 0: a free one).
    pub listen: String,
    /// The users file the robots log in with (`None`: a new one in the log folder, with a
    /// fresh password per robot and one `viewer`).
    pub users: Option<PathBuf>,
}

/// The file of one identity in a lab folder, or an error naming what to do.
pub fn lab_identity_file(dir: &Path, role: Role) -> Result<PathBuf> {
    let path = dir.join(format!("{}.json5", role.username()));
    if !path.is_file() {
        bail!(
            "--secure {}: no {} (is it a folder written by `fleet-deploy secure`, with every \
             robot of this run in its --robots?)",
            dir.display(),
            path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
        );
    }
    Ok(path)
}

/// Message and timing figures of a run over Zenoh.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BusFigures {
    /// Messages / payload bytes the simulator published (robots).
    pub sim_messages: u64,
    /// See `sim_messages`.
    pub sim_bytes: u64,
    /// Messages / bytes the coordinator published (last counters heard).
    pub coordinator_messages: u64,
    /// See `coordinator_messages`.
    pub coordinator_bytes: u64,
    /// Messages / bytes all agents published (last counters heard).
    pub agent_messages: u64,
    /// See `agent_messages`.
    pub agent_bytes: u64,
    /// All published messages per m² of final map.
    pub messages_per_m2: f64,
    /// All published bytes per m² of final map.
    pub bytes_per_m2: f64,
    /// Coordinator decision time, median / 95th percentile, ms.
    pub decision_ms_p50: f64,
    /// See `decision_ms_p50`.
    pub decision_ms_p95: f64,
    /// Rejections the coordinator counted, by reason.
    pub coordinator_rejected: BTreeMap<String, u64>,
    /// Rejections the agents counted, by reason (summed).
    pub agent_rejected: BTreeMap<String, u64>,
    /// Synchronisations that timed out.
    pub sync_timeouts: u64,
    /// Scans / paths dropped by the test hook.
    pub dropped_scans: u64,
    /// See `dropped_scans`.
    pub dropped_paths: u64,
    /// What the duplicate/reorder/delay hook did (when it was on).
    pub faults: Option<FaultFigures>,
    /// Global map versions received.
    pub maps_received: u64,
    /// Global maps received that did not validate (not used for scoring).
    pub invalid_maps: u64,
    /// Payloads on the map key that were refused before they made a map (undecodable,
    /// implausible, a delta that does not apply, a part out of order): garbage from
    /// anyone who can publish there, or a lost part.
    pub refused_map_inputs: u64,
    /// Keyframes the queryable answered with that the follower took (at least the final
    /// one of every run).
    pub keyframes_queried: u64,
    /// Ticks at which the map could not be followed (a delta on a base not held: lost on
    /// the way, or a restarted coordinator; a delta that did not apply; a lost part):
    /// each made the simulator ask the queryable for a keyframe.
    pub map_gaps: u64,
    /// Set when the map the run was scored on is older than the coordinator's last one
    /// (held version, coordinator's version): the figures describe a stale map.
    pub stale_final_map: Option<(u64, u64)>,
    /// Area of the last global map before the coordinator was killed, and of the first one
    /// after its restart, m² (restart hook only).
    pub area_before_restart_m2: Option<f64>,
    /// See `area_before_restart_m2`.
    pub area_after_restart_m2: Option<f64>,
    /// Version of the last global map received before the coordinator was killed (a
    /// resumed coordinator that lost no change holds at least this one).
    pub map_version_before_restart: Option<u64>,
    /// Child processes that exited on their own during the run (name and status).
    pub children_exited: Vec<String>,
    /// Set when the run was cut short by a signal (which one).
    pub interrupted: Option<String>,
    /// Where the children's logs are (when they are kept).
    pub log_dir: Option<PathBuf>,
    /// Wall time, seconds.
    pub wall_s: f64,
    /// `--bus mqtt`: MQTT connections the robots made (first ones included) and lost.
    pub mqtt_connects: u64,
    /// See `mqtt_connects`.
    pub mqtt_disconnects: u64,
    /// `--bus mqtt`: ticks on which the robots' QoS 1 publications were not all
    /// acknowledged within the synchronisation timeout (the bridge down, say).
    pub mqtt_settle_timeouts: u64,
    /// `--bus mqtt`: where the bridge listened and the users file (for tests and operators).
    pub mqtt_bridge: Option<String>,
}

/// What the duplicate/reorder/delay hook did, and whether a robot drove a stale path.
#[derive(Debug, Clone, Default, Serialize)]
pub struct FaultFigures {
    /// The hook's settings.
    pub config: Option<FaultConfig>,
    /// Scans, on their way from the robots.
    pub scans: FaultCounts,
    /// Paths, on their way to the robots.
    pub paths: FaultCounts,
    /// Paths a robot refused because a newer plan of the same coordinator epoch had
    /// already reached it (the faults put them behind it).
    pub stale_paths_refused: u64,
    /// Paths a robot took although a newer plan of the same epoch had reached it, or it
    /// had taken that plan already: must be 0 (the simulator's own count, not the robot's).
    pub stale_paths_driven: u64,
}

/// The paths' side of the hook: the faults, and per robot the newest plan (epoch, id) it
/// took, to tell a stale path from a new one independently of the robot's own rule.
struct PathFaults {
    layer: FaultLayer<TargetAssignment>,
    newest_taken: BTreeMap<RobotId, (u32, u32)>,
    /// Per robot, the newest plan handed to it, taken or not.
    newest_offered: BTreeMap<RobotId, (u32, u32)>,
    refused: u64,
    driven: u64,
}

/// A run over Zenoh: the usual outcome plus bus figures.
#[derive(Debug, Clone)]
pub struct BusOutcome {
    /// Report and final map (the coordinator's, as last received).
    pub outcome: Outcome,
    /// Figures.
    pub figures: BusFigures,
}

/// Child processes, killed when dropped. Each is started with a pipe as its standard
/// input and `--exit-on-stdin-close`: if this process dies in a way no destructor runs
/// (SIGKILL, abort), the pipes close and the children leave on their own.
struct Children {
    coordinator: Option<Child>,
    /// `fleet-bridge` (`--bus mqtt` without an external `--bridge`).
    bridge: Option<Child>,
    bridge_cmd: Option<Command>,
    agents: BTreeMap<RobotId, Child>,
    coordinator_cmd: Option<Command>,
    /// Whether the next coordinator start is the first one (`--fresh` applies to it only).
    coordinator_fresh: bool,
    /// The crash hook for the next coordinator start (the first one only).
    coordinator_crash: Option<String>,
    log_dir: PathBuf,
    /// Whether `log_dir` is ours to remove (a temporary folder, not `--log-dir`).
    temporary: bool,
    /// Remove the temporary folder when dropped (set once the run went well or was
    /// interrupted; a failed run keeps its logs).
    remove_logs: bool,
}

impl Children {
    /// The last `lines` lines of a child's log, for error messages.
    fn log_tail(&self, name: &str, lines: usize) -> String {
        let text =
            std::fs::read_to_string(self.log_dir.join(format!("{name}.log"))).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }

    /// An error for a coordinator that exited, with the end of its log.
    fn coordinator_failed(&mut self) -> Option<anyhow::Error> {
        let c = self.coordinator.as_mut()?;
        let status = c.try_wait().ok()??;
        self.coordinator = None;
        Some(anyhow!(
            "the coordinator exited ({status}); the end of its log ({}):\n{}",
            self.log_dir.join("coordinator.log").display(),
            self.log_tail("coordinator", 12)
        ))
    }
}

impl Children {
    /// Children that are no longer running.
    fn exited(&mut self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = self.coordinator.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            out.push(format!("coordinator exited: {status}"));
        }
        for (id, c) in &mut self.agents {
            if let Ok(Some(status)) = c.try_wait() {
                out.push(format!("agent {id} exited: {status}"));
            }
        }
        if let Some(c) = self.bridge.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            out.push(format!("fleet-bridge exited: {status}"));
        }
        out
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        // Asked first (their stdin closes: `--exit-on-stdin-close`), so they close their
        // sessions and release their liveliness tokens at once: killed, a client of a QUIC
        // router holds its token there until its lease ends, and the next run on that
        // router is refused as a second coordinator. Killed after 3 s.
        let mut children: Vec<&mut Child> = self
            .agents
            .values_mut()
            .chain(self.coordinator.as_mut())
            .chain(self.bridge.as_mut())
            .collect();
        for c in &mut children {
            drop(c.stdin.take());
        }
        let asked = Instant::now();
        while asked.elapsed() < Duration::from_secs(3)
            && children.iter_mut().any(|c| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(20));
        }
        for c in children {
            let _ = c.kill();
            let _ = c.wait();
        }
        if self.temporary && self.remove_logs {
            let _ = std::fs::remove_dir_all(&self.log_dir);
        }
    }
}

/// Set by the signal watcher: the signal that asks the run to stop (0: none).
static STOP_SIGNAL: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// The signal the run was asked to stop by, if any.
fn stop_requested() -> Option<&'static str> {
    match STOP_SIGNAL.load(std::sync::atomic::Ordering::Relaxed) {
        0 => None,
        2 => Some("SIGINT"),
        _ => Some("SIGTERM"),
    }
}

/// Exit status for a run stopped by `signal` (the shell convention, 128 + number).
pub fn interrupted_exit_code(signal: &str) -> i32 {
    if signal == "SIGINT" { 130 } else { 143 }
}

/// Watches SIGINT and SIGTERM for the run: instead of dying with its children left
/// behind, the simulator stops its loop, prints what it has, and cleans up.
fn watch_signals() {
    tokio::spawn(async {
        let why = bus::shutdown_signal(false).await;
        let n = if why.contains("SIGINT") { 2 } else { 15 };
        STOP_SIGNAL.store(n, std::sync::atomic::Ordering::Relaxed);
        tracing::warn!("{why}: stopping the run");
    });
}

fn free_loopback_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("finding a free loopback port")?;
    Ok(l.local_addr()?.port())
}

fn bin(dir: &Path, name: &str) -> Result<PathBuf> {
    let path = dir.join(name);
    if path.is_file() {
        Ok(path)
    } else {
        bail!("{} not found: build it (`cargo build -p {name}`) or pass --bin-dir", path.display())
    }
}

fn log_file(dir: &Path, name: &str) -> Result<Stdio> {
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join(format!("{name}.log")))
        .with_context(|| format!("creating {}/{name}.log", dir.display()))?;
    Ok(Stdio::from(f))
}

/// Where a child process joins the network.
#[derive(Debug, Clone, Copy)]
enum ChildNet<'a> {
    /// As a peer: the simulator's endpoint, and every endpoint the simulator was told to
    /// connect to (a router, other peers), so the children join the same network at once
    /// instead of waiting for gossip.
    Peer { endpoint: &'a str, also: &'a [String] },
    /// As a client of a lab's router, with its own identity's file from this folder.
    Lab(&'a Path),
}

/// A child's network options.
fn child_bus_args(cmd: &mut Command, net: ChildNet<'_>, role: Role, root: &str) -> Result<()> {
    match net {
        ChildNet::Peer { endpoint, also } => {
            cmd.args(["--connect", endpoint, "--no-multicast"]);
            for e in also {
                cmd.args(["--connect", e]);
            }
        }
        ChildNet::Lab(dir) => {
            cmd.arg("--zenoh-config").arg(lab_identity_file(dir, role)?);
        }
    }
    cmd.args(["--root", root, "--exit-on-stdin-close"]);
    cmd.stdin(Stdio::piped());
    Ok(())
}

fn reason_map(stats: &NodeStats, into: &mut BTreeMap<String, u64>) {
    for r in &stats.rejected {
        *into.entry(format!("{:?}", r.reason)).or_insert(0) += r.count;
    }
}

/// Runs one exploration over Zenoh.
pub fn run_on_bus(
    spec: &WorldSpec,
    cfg: &RunConfig,
    opts: &BusOptions,
    view: &viz::Viewer,
) -> Result<BusOutcome> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(run_async(spec, cfg, opts, view))
}

async fn run_async(
    spec: &WorldSpec,
    cfg: &RunConfig,
    opts: &BusOptions,
    view: &viz::Viewer,
) -> Result<BusOutcome> {
    let started = Instant::now();
    if cfg.strategy != crate::fleet::Strategy::Nbv {
        bail!("--bus zenoh runs the NBV strategy only (the frontier baseline runs in process)");
    }
    let mut run = Lockstep::start(spec, cfg, opts, view).await?;
    let mut heartbeat = crate::fleet::Heartbeat::new(cfg.heartbeat_s);
    while run.sim.t < cfg.max_sim_time_s && run.done.is_none() {
        heartbeat.beat(run.sim.t, run.coverage_now, run.sim.robots.iter().map(|r| r.scans).sum());
        if let Some(sig) = stop_requested() {
            run.figures.interrupted = Some(sig.to_string());
            break;
        }
        run.tick().await?;
    }
    run.finish(started).await
}

/// The simulator's subscriptions: callbacks into channels, so Zenoh's threads never wait
/// on the simulation loop. The subscriptions last as long as this.
struct Inputs {
    paths: Mailbox,
    coord_stats: Mailbox,
    agent_stats: Mailbox,
    maps: Mailbox,
    coord_info: Mailbox,
    agent_info: Mailbox,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Inputs {
    /// `mqtt_paths`: with `--bus mqtt`, paths come from the robots' MQTT connections, not
    /// from a Zenoh subscription.
    async fn subscribe(
        session: &zenoh::Session,
        keys: &KeySpace,
        mqtt_paths: Option<std::sync::mpsc::Receiver<bus::Inbound>>,
    ) -> Result<Self> {
        let mut subscribers = Vec::new();
        let mut one = async |key: String| -> Result<Mailbox> {
            let (mailbox, sub) = mailbox(session, &key).await?;
            subscribers.push(sub);
            Ok(mailbox)
        };
        let paths = match mqtt_paths {
            Some(rx) => Mailbox(rx),
            None => one(keys.all_robots(RobotTopic::RobotPath)).await?,
        };
        let coord_stats = one(keys.key(Topic::CoordinatorStats)).await?;
        let agent_stats = one(keys.all_robots(RobotTopic::AgentStats)).await?;
        let maps = one(keys.key(Topic::GlobalMap)).await?;
        let coord_info = one(keys.key(Topic::CoordinatorInfo)).await?;
        let agent_info = one(keys.all_robots(RobotTopic::AgentInfo)).await?;
        Ok(Self {
            paths,
            coord_stats,
            agent_stats,
            maps,
            coord_info,
            agent_info,
            _subscribers: subscribers,
        })
    }
}

/// One run over Zenoh in lock-step simulated time: [`Lockstep::start`] brings the nodes
/// up and checks them, [`Lockstep::tick`] is one 20 ms step (fault hooks, the nodes'
/// health, robots publishing, waiting for the coordinator's word, the newest map), and
/// [`Lockstep::finish`] collects the final map and figures.
struct Lockstep<'a> {
    /// First: fields drop in order, so on an error the children are killed before the
    /// session and subscriptions close (as they were before this was a struct).
    children: Children,
    cfg: &'a RunConfig,
    opts: &'a BusOptions,
    view: &'a viz::Viewer,
    sim: Sim<'a>,
    session: zenoh::Session,
    keys: KeySpace,
    counters: Counters,
    inputs: Inputs,
    announcer: Announcer,
    /// `--bus mqtt`: the robots' MQTT connections.
    mqtt: Option<std::sync::Arc<MqttRobots>>,
    coordinators: CoordinatorWatch,
    /// The coordinator's newest counters (lock-step: `processed_until`, `last_plans`).
    stats_latest: Option<NodeStats>,
    agents_latest: BTreeMap<RobotId, NodeStats>,
    drop_rng: StdRng,
    /// The duplicate/reorder/delay hook on scans (robot index, scan).
    scan_faults: FaultLayer<(usize, protocol::Scan)>,
    path_faults: PathFaults,
    figures: BusFigures,
    /// The newest valid global map received, and its version (what the figures score).
    map: SafeRegion,
    scored_version: u64,
    /// The newest global map version received, valid or not.
    map_version: u64,
    /// Follows the map key's keyframes, deltas and parts.
    follower: MapFollower,
    /// (origin, version) of the map last taken from the follower.
    followed: Option<(u64, u64)>,
    /// Every plan id whose path arrived.
    arrived: BTreeSet<u32>,
    last_state: Vec<Option<RobotState>>,
    /// Simulated time of each robot's last pose and status.
    last_report_s: Vec<f64>,
    next_status_s: f64,
    next_wait_sync_s: f64,
    done: Option<DoneReason>,
    killed_agent: bool,
    restarted: bool,
    restarted_bridge: bool,
    /// `--bus mqtt`: since when some robot has had no connection.
    mqtt_down_since: Option<Instant>,
    /// Longest wait for the coordinator's word.
    timeout: Duration,
    next_view_s: f64,
    coverage_now: f64,
}

impl<'a> Lockstep<'a> {
    /// Opens the session, starts the children (`--processes`), waits for a coordinator
    /// and every agent that match this simulation, and refuses a second coordinator.
    async fn start(
        spec: &'a WorldSpec,
        cfg: &'a RunConfig,
        opts: &'a BusOptions,
        view: &'a viz::Viewer,
    ) -> Result<Self> {
        let (mut sim, _) = Sim::new(spec, cfg).map_err(|e: RunError| anyhow!(e))?;
        let keys: KeySpace = opts.bus.keys()?;
        let mut bus_args = opts.bus.clone();
        if let Some(dir) = &opts.secure {
            // A client of the lab's router: it listens on nothing.
            bus_args.zenoh_config = Some(lab_identity_file(dir, Role::Simulator)?);
        } else if bus_args.listen.is_empty() {
            bus_args.listen = vec![format!("tcp/127.0.0.1:{}", free_loopback_port()?)];
        }
        let endpoint = bus_args.listen.first().cloned().unwrap_or_default();
        let session = bus_args.open().await.context("opening the simulator's Zenoh session")?;
        watch_signals();
        let counters = Counters::default();
        let (mqtt_tx, mqtt_rx) = std::sync::mpsc::channel();
        let inputs =
            Inputs::subscribe(&session, &keys, opts.mqtt.is_some().then_some(mqtt_rx)).await?;
        let mut announcer = Announcer::new(&sim, spec, &keys);
        // A new boot epoch per run, as a robot draws one at power-up: agents still running
        // from an earlier run take `seq = 0` as a restart, not as a stale scan.
        #[expect(
            clippy::cast_possible_truncation,
            reason = "the boot epoch is the run id folded to 32 bits"
        )]
        let boot = (announcer.run_id() ^ (announcer.run_id() >> 32)) as u32;
        for r in &mut sim.robots {
            r.core = r.core.clone().with_boot(boot);
        }

        let (log_dir, temporary) = match &opts.log_dir {
            Some(d) => (d.clone(), false),
            None => (std::env::temp_dir().join(format!("fleet-sim-{}", std::process::id())), true),
        };
        let mut children = Children {
            coordinator: None,
            bridge: None,
            bridge_cmd: None,
            agents: BTreeMap::new(),
            coordinator_cmd: None,
            coordinator_fresh: opts.fresh,
            coordinator_crash: opts.crash_coordinator_at.clone(),
            log_dir,
            temporary,
            remove_logs: false,
        };
        if opts.processes
            && let Err(e) = spawn_children(&mut children, &sim, cfg, opts, &endpoint, &keys)
        {
            // Nothing started (a missing binary): the folder holds no log worth keeping.
            children.remove_logs = children.coordinator.is_none() && children.agents.is_empty();
            return Err(e);
        }
        let mut mqtt_bridge = None;
        let mqtt = match &opts.mqtt {
            None => None,
            Some(m) => {
                let target = match start_bridge(&mut children, m, opts, &endpoint, &keys, &sim) {
                    Ok(t) => t,
                    Err(e) => {
                        children.remove_logs =
                            children.coordinator.is_none() && children.agents.is_empty();
                        return Err(e);
                    }
                };
                mqtt_bridge = Some(target.1.clone());
                let ids: Vec<RobotId> = sim.robots.iter().map(|r| r.id()).collect();
                let robots = MqttRobots::start(&target.0, &ids, &keys, &mqtt_tx)?;
                let since = Instant::now();
                while !robots.all_connected() {
                    if since.elapsed() > Duration::from_secs(opts.startup_wait_s.max(1)) {
                        let hint = if m.bridge.is_some() {
                            "is fleet-bridge running there, with these logins in its --users file?"
                                .to_string()
                        } else {
                            format!(
                                "its log: {}",
                                children.log_dir.join("fleet-bridge.log").display()
                            )
                        };
                        bail!(
                            "the robots could not log in to the bridge at {} within {} s ({}); {hint}",
                            target.1,
                            opts.startup_wait_s.max(1),
                            robots.not_connected().join("; ")
                        );
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                let robots = std::sync::Arc::new(robots);
                announcer.mqtt = Some(robots.clone());
                Some(robots)
            }
        };
        let mut coordinators = CoordinatorWatch::default();
        let startup =
            Duration::from_secs(if opts.startup_wait_s == 0 { 30 } else { opts.startup_wait_s });
        let coordinator_up = await_coordinator(
            &mut children,
            (&announcer, &session, &counters),
            (&inputs.coord_info, &inputs.coord_stats),
            startup,
            &bus_args,
            &mut coordinators,
        )
        .await;
        let agents_up = match coordinator_up {
            Ok(_) => await_agents(
                &mut children,
                (&announcer, &session, &counters),
                &inputs.agent_info,
                startup,
            )
            .await
            .map(|()| coordinator_up.ok()),
            Err(e) => Err(e),
        };
        let stats_latest = match agents_up {
            Ok(stats) => stats,
            Err(e) => {
                // Interrupted while starting: nothing went wrong that the logs would explain.
                if e.is::<Interrupted>() {
                    children.remove_logs = !opts.keep_logs;
                }
                return Err(e);
            }
        };
        // The coordinator sees the agents' liveliness tokens about as soon. Meanwhile, a
        // second coordinator on the root (one the first cannot see) announces itself too:
        // both are heard within about a second of each other.
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_millis(1200) {
            coordinators.drain(&inputs.coord_info);
            announcer.announce(&session, &counters).await;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        if coordinators.recent() > 1 {
            bail!(
                "{} coordinators announce themselves on root `{}`: stop all but one (each would \
                 hand out its own targets), or give each fleet its own --root",
                coordinators.recent(),
                keys.root()
            );
        }
        view.set_sim_time(0.0);
        view.ground_truth(&spec.world);
        let robots = sim.robots.len();
        let figures = BusFigures { mqtt_bridge, ..BusFigures::default() };
        Ok(Self {
            mqtt,
            cfg,
            opts,
            view,
            sim,
            session,
            keys,
            counters,
            inputs,
            announcer,
            children,
            coordinators,
            stats_latest,
            agents_latest: BTreeMap::new(),
            drop_rng: StdRng::seed_from_u64(cfg.seed ^ 0x00d5_0b5e_55ed),
            scan_faults: FaultLayer::new(opts.faults, cfg.seed ^ 0x5ca7_fa17),
            path_faults: PathFaults {
                layer: FaultLayer::new(opts.faults, cfg.seed ^ 0x9a7f_fa17),
                newest_taken: BTreeMap::new(),
                newest_offered: BTreeMap::new(),
                refused: 0,
                driven: 0,
            },
            figures,
            map: SafeRegion::empty(),
            scored_version: 0,
            map_version: 0,
            follower: MapFollower::default(),
            followed: None,
            arrived: BTreeSet::new(),
            last_state: vec![None; robots],
            last_report_s: vec![f64::NEG_INFINITY; robots],
            next_status_s: 0.0,
            next_wait_sync_s: 0.0,
            done: None,
            killed_agent: false,
            restarted: false,
            restarted_bridge: false,
            mqtt_down_since: None,
            timeout: Duration::from_millis(if opts.sync_timeout_ms == 0 {
                3000
            } else {
                opts.sync_timeout_ms
            }),
            next_view_s: 0.0,
            coverage_now: 0.0,
        })
    }

    /// One step of simulated time.
    async fn tick(&mut self) -> Result<()> {
        let t = self.sim.t;
        self.announcer.announce(&self.session, &self.counters).await;
        self.fault_hooks(t).await?;
        if self.hold_for_mqtt().await? {
            return Ok(());
        }
        self.watch_nodes(t)?;
        self.take_paths();
        let draw = self.view.is_enabled() && t >= self.next_view_s;
        if draw {
            self.next_view_s = t + 1.0;
            self.view.set_sim_time(t);
        }
        if self.publish_robots(t, draw).await? {
            self.wait_for_coordinator(t).await;
        }
        self.take_newest_map(t).await;
        drain_agent_stats(&self.inputs.agent_stats, &mut self.agents_latest);
        if let Some(s) = &self.stats_latest {
            self.done = match s.exploration {
                ExplorationState::Complete { free_edge_m } => Some(DoneReason::Complete {
                    free_edge_m: f64::from(free_edge_m),
                    unreachable_m: 0.0,
                }),
                ExplorationState::NothingReachable { free_edge_m } => {
                    Some(DoneReason::NothingReachable { free_edge_m: f64::from(free_edge_m) })
                }
                _ => None,
            };
        }
        self.sim.t += self.cfg.dt_s;
        Ok(())
    }

    /// The test hooks, in simulated time: an agent killed while its robot drives to a
    /// target (so there is one to hand over), the coordinator killed and restarted.
    async fn fault_hooks(&mut self, t: f64) -> Result<()> {
        if let Some((robot, at)) = self.opts.kill_agent
            && !self.killed_agent
            && t >= at
            && self
                .sim
                .robots
                .get(usize::from(robot.0))
                .is_some_and(|r| r.core.state() == RobotState::Following)
        {
            self.killed_agent = true;
            if let Some(mut c) = self.children.agents.remove(&robot) {
                let _ = c.kill();
                let _ = c.wait();
                tracing::warn!(%robot, t_s = t, "agent killed (test hook)");
            }
        }
        if let Some(at) = self.opts.restart_coordinator_at
            && !self.restarted
            && t >= at
        {
            if let Some(mut c) = self.children.coordinator.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
            tracing::warn!(t_s = t, "coordinator killed (test hook): restarting it");
            self.restart_coordinator().await?;
        }
        if let Some(at) = self.opts.restart_bridge_at
            && !self.restarted_bridge
            && t >= at
        {
            self.restarted_bridge = true;
            if let Some(mut c) = self.children.bridge.take() {
                let _ = c.kill();
                let _ = c.wait();
                tracing::warn!(t_s = t, "fleet-bridge killed (test hook): starting it again");
                spawn_bridge(&mut self.children)?;
            }
        }
        if self.opts.crash_coordinator_at.is_some()
            && !self.restarted
            && let Some(c) = self.children.coordinator.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            self.children.coordinator = None;
            tracing::warn!(t_s = t, %status, "coordinator crashed (test hook): restarting it");
            self.restart_coordinator().await?;
        }
        Ok(())
    }

    /// Starts the coordinator again (after the restart or crash hook) and holds the clock
    /// until the new one speaks and has seen the agents again.
    async fn restart_coordinator(&mut self) -> Result<()> {
        self.restarted = true;
        self.figures.area_before_restart_m2 = Some(self.map.area());
        self.figures.map_version_before_restart = Some(self.map_version);
        self.coordinators = CoordinatorWatch::default();
        spawn_coordinator(&mut self.children)?;
        let since = Instant::now();
        loop {
            if since.elapsed() > Duration::from_secs(30) {
                bail!("the restarted coordinator did not come up within 30 s");
            }
            if let Ok(Some(s)) = self.inputs.coord_stats.try_recv()
                && let Ok(st) = bus::decode::<NodeStats>(&s.payload)
                && since.elapsed() > Duration::from_millis(300)
            {
                self.stats_latest = Some(st);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        tokio::time::sleep(Duration::from_millis(1000)).await;
        Ok(())
    }

    /// Announcements are drained every tick (the mailboxes are unbounded); two
    /// coordinators answering on one root stop the run (they would hand out conflicting
    /// targets; peers that cannot see each other miss the liveliness check), and so does a
    /// coordinator child that exited. Once a simulated second.
    fn watch_nodes(&mut self, t: f64) -> Result<()> {
        self.coordinators.drain(&self.inputs.coord_info);
        while let Ok(Some(_)) = self.inputs.agent_info.try_recv() {}
        if t >= self.next_status_s && self.coordinators.concurrent() > 1 {
            bail!(
                "{} coordinators announce themselves on root `{}` at once: stop all but one \
                 (each would hand out its own targets), or give each fleet its own --root",
                self.coordinators.concurrent(),
                self.keys.root()
            );
        }
        if self.opts.processes && t >= self.next_status_s {
            // A coordinator that dies while the crash hook is armed is the hook's to
            // restart at the next tick: it may abort between that hook's look and this one
            // (seen once in CI: the run stopped as "the coordinator exited").
            let crash_armed = self.opts.crash_coordinator_at.is_some() && !self.restarted;
            if crash_armed
                && let Some(c) = self.children.coordinator.as_mut()
                && matches!(c.try_wait(), Ok(Some(_)))
            {
                return Ok(());
            }
            // Without its coordinator the run cannot go on (the restart hook replaces it
            // before this check).
            if let Some(e) = self.children.coordinator_failed() {
                return Err(e);
            }
            if self.figures.children_exited.is_empty() {
                self.figures.children_exited = self.children.exited();
                for c in &self.figures.children_exited {
                    tracing::error!("{c}");
                }
            }
        }
        Ok(())
    }

    /// Hands the paths that arrived (and those the fault hook held until now) to their
    /// robots.
    fn take_paths(&mut self) {
        deliver_paths(
            &self.inputs.paths,
            &mut self.sim.robots,
            &mut self.arrived,
            (self.opts.drop_fraction, &mut self.drop_rng, &mut self.figures.dropped_paths),
            &mut self.path_faults,
            self.sim.t,
            self.view,
        );
    }

    /// Steps every robot and publishes its scan (unless the drop hook loses it), and its
    /// pose and status on a change, once a simulated second, and while it is stuck.
    /// Returns whether the clock must wait for the coordinator: after a scan, when a robot
    /// starts waiting or is stuck, and every 5 s while one waits (the coordinator re-plans
    /// every 30 s for a waiting robot; a robot whose agent is gone waits for good).
    /// `--bus mqtt`: holds the clock while a robot has no connection to the bridge (it
    /// reconnects within about a second of the bridge coming back; simulated time running
    /// on meanwhile would put its next stamps minutes ahead, which the coordinator's clock
    /// takes as a skewed robot). Returns whether the tick is held; an error once the robots
    /// have been cut off for a minute.
    async fn hold_for_mqtt(&mut self) -> Result<bool> {
        let Some(m) = &self.mqtt else { return Ok(false) };
        if m.all_connected() {
            self.mqtt_down_since = None;
            return Ok(false);
        }
        // The bridge this run started is gone for good (not the restart hook's kill).
        if let Some(c) = self.children.bridge.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            bail!(
                "fleet-bridge exited ({status}); the end of its log ({}):\n{}",
                self.children.log_dir.join("fleet-bridge.log").display(),
                self.children.log_tail("fleet-bridge", 12)
            );
        }
        let since = *self.mqtt_down_since.get_or_insert_with(Instant::now);
        if since.elapsed() > Duration::from_secs(60) {
            bail!(
                "the robots have had no MQTT connection to the bridge for 60 s{}",
                self.figures.mqtt_bridge.as_ref().map_or(String::new(), |b| format!(" ({b})"))
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
        Ok(true)
    }

    /// Publishes robot `index`'s message on its topic: over Zenoh, or over the robot's
    /// MQTT connection (`--bus mqtt`).
    async fn robot_put<M: protocol::codec::WireMessage>(
        &self,
        index: usize,
        topic: Topic,
        msg: &M,
    ) -> Result<()> {
        match &self.mqtt {
            Some(m) => {
                let bytes = protocol::codec::encode(msg).map_err(|e| anyhow!("{topic:?}: {e}"))?;
                self.counters.published(bytes.len());
                m.publish(index, topic, bytes).await
            }
            None => {
                bus::put(&self.session, &self.keys.key(topic), msg, &self.counters).await?;
                Ok(())
            }
        }
    }

    async fn publish_robots(&mut self, t: f64, draw: bool) -> Result<bool> {
        let mut sync = false;
        // Scans the fault hook held until now: each is handled like a new scan, and its
        // robot reports this tick (the coordinator's clock reaches `now` only on a stamp
        // of `now`; a released scan carries an older one).
        let mut released = Vec::new();
        for (k, scan) in self.scan_faults.due(t) {
            sync = true;
            let robot = self.sim.robots[k].id();
            self.robot_put(k, Topic::Scan(robot), &scan).await?;
            released.push(k);
        }
        let someone_waits = self.last_state.contains(&Some(RobotState::WaitingForPath));
        let rounds = Rounds::at(t, self.next_status_s, self.next_wait_sync_s, someone_waits);
        if t >= self.next_status_s {
            self.next_status_s = t + 1.0;
        }
        if t >= self.next_wait_sync_s {
            self.next_wait_sync_s = t + 5.0;
        }
        for i in 0..self.sim.robots.len() {
            let tick = self.sim.step_robot(i, draw);
            let r = &self.sim.robots[i];
            let id = r.id();
            if draw {
                self.view.robot(id.0, tick.seen, self.sim.radius_m, Some(r.pose));
            }
            if let Some(scan) = tick.scan {
                sync = true;
                if self.opts.drop_fraction > 0.0
                    && self.drop_rng.random::<f64>() < self.opts.drop_fraction
                {
                    self.figures.dropped_scans += 1;
                } else {
                    #[expect(clippy::cast_possible_truncation, reason = "robot index < 2^16")]
                    let stream = i as u32;
                    for (k, scan) in self.scan_faults.offer(t, stream, (i, scan)) {
                        let robot = self.sim.robots[k].id();
                        self.robot_put(k, Topic::Scan(robot), &scan).await?;
                    }
                }
            }
            let r = &self.sim.robots[i];
            let state = r.core.state();
            let stuck = r.stuck_s >= BUMPER_S;
            let changed = self.last_state[i] != Some(state);
            let mine = rounds.for_robot(state == RobotState::Scanning, t - self.last_report_s[i]);
            let (report, hold) =
                report_and_hold(mine, changed, state == RobotState::WaitingForPath, stuck);
            let report = report || released.contains(&i);
            sync |= hold;
            if report {
                self.last_state[i] = Some(state);
                self.last_report_s[i] = t;
                let pose = PoseEstimate {
                    robot: id,
                    stamp: self.sim.now(),
                    pose: pose_to_wire(tick.seen),
                    covariance: PoseCovariance([4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-5]),
                    source: PoseSource::Camera,
                };
                self.robot_put(i, Topic::RobotPose(id), &pose).await?;
                let status = self.sim.status(i, tick.seen);
                self.robot_put(i, Topic::RobotStatus(id), &status).await?;
            }
        }
        if let Some(m) = &self.mqtt
            && !m.settle(self.timeout).await
        {
            self.figures.mqtt_settle_timeouts += 1;
        }
        Ok(sync)
    }

    /// Holds the clock until the coordinator has processed everything up to now and the
    /// paths of its last decision have arrived (plans for robots whose agent is gone are
    /// not waited for), or the timeout passes (counted, logged with what was missing).
    async fn wait_for_coordinator(&mut self, t: f64) {
        let now = self.sim.now();
        let since = Instant::now();
        loop {
            drain_coordinator_stats(&self.inputs.coord_stats, &mut self.stats_latest);
            self.take_paths();
            let handled = self.stats_latest.as_ref().is_some_and(|s| {
                s.processed_until >= now
                    && s.last_plans.iter().all(|p| {
                        self.arrived.contains(&p.plan_id)
                            || !live(&self.children, self.opts, p.robot)
                    })
            });
            if handled || stop_requested().is_some() {
                return;
            }
            if since.elapsed() > self.timeout {
                self.figures.sync_timeouts += 1;
                let waiting_for: Vec<String> = self
                    .stats_latest
                    .as_ref()
                    .map(|s| {
                        s.last_plans
                            .iter()
                            .filter(|p| !self.arrived.contains(&p.plan_id))
                            .map(|p| format!("plan {} of robot {}", p.plan_id, p.robot))
                            .collect()
                    })
                    .unwrap_or_default();
                tracing::warn!(
                    t_s = t,
                    processed_until_s = self.stats_latest.as_ref().map(|s| s.processed_until.as_secs_f64()),
                    waiting_for = %waiting_for.join(", "),
                    "no word from the coordinator: going on"
                );
                return;
            }
            tokio::time::sleep(Duration::from_micros(200)).await;
        }
    }

    /// Follows the map publications that arrived (checked like any input; a delta on a
    /// base not held makes us ask for a keyframe), then scores and draws the newest map.
    async fn take_newest_map(&mut self, t: f64) {
        let mut gap = false;
        while let Ok(Some(s)) = self.inputs.maps.try_recv() {
            gap |= self.follow_map(&s.payload, false);
        }
        if gap {
            self.figures.map_gaps += 1;
            self.query_map().await;
        }
        let Some(m) = self.take_followed() else { return };
        let Some(cov) = self.adopt_map(&m) else { return };
        self.figures.maps_received += 1;
        if self.restarted && self.figures.area_after_restart_m2.is_none() {
            self.figures.area_after_restart_m2 = Some(self.map.area());
        }
        self.coverage_now = cov;
        if self.view.is_enabled() {
            self.view.set_sim_time(t);
            self.view.global_map(&self.map);
            self.view.plots(
                Some(cov * 100.0),
                self.map.free_edge_length(),
                self.sim.robots.iter().map(|r| r.scans).sum(),
            );
        }
        if self.cfg.progress {
            eprintln!("t={t:7.1} s  map v{}  coverage={:5.1} %", m.version, cov * 100.0);
        }
    }

    /// The follower's map when it changed since the last call.
    fn take_followed(&mut self) -> Option<GlobalMap> {
        let m = self.follower.map()?;
        let id = (m.origin, m.version);
        if self.followed == Some(id) {
            return None;
        }
        self.followed = Some(id);
        self.map_version = m.version;
        Some(m.clone())
    }

    /// Takes one payload of the map key (`queried`: of the queryable's answer, which
    /// replaces the map held); returns whether a keyframe should be asked for.
    fn follow_map(&mut self, payload: &[u8], queried: bool) -> bool {
        let followed =
            if queried { self.follower.resync(payload) } else { self.follower.accept(payload) };
        match followed {
            Ok(Followed::Gap { .. }) => true,
            Ok(Followed::Updated(_)) if queried => {
                self.figures.keyframes_queried += 1;
                false
            }
            Ok(_) => false,
            Err(e) => {
                self.figures.refused_map_inputs += 1;
                tracing::warn!("global map publication refused: {e}");
                e.needs_keyframe() && !queried
            }
        }
    }

    /// Asks the coordinator's queryable for the latest keyframe (one reply, or its parts
    /// in order).
    async fn query_map(&mut self) {
        let key = self.keys.key(Topic::GlobalMap);
        match bus::get_all(&self.session, &key, Duration::from_secs(3)).await {
            Ok(payloads) => {
                for p in payloads {
                    self.follow_map(&p, true);
                }
            }
            Err(e) => tracing::warn!("asking for the global map failed: {e}"),
        }
    }

    /// Checks a global map as any input: a valid one becomes the map the figures score
    /// (its coverage returned), an invalid one is counted and named.
    fn adopt_map(&mut self, m: &GlobalMap) -> Option<f64> {
        match region_from_wire(&m.polygons) {
            Ok(region) => {
                self.map = region;
                self.scored_version = m.version;
                Some(self.sim.score(&self.map))
            }
            Err(e) => {
                self.figures.invalid_maps += 1;
                tracing::warn!("global map v{} does not validate: {e}", m.version);
                None
            }
        }
    }

    /// The final map (from the coordinator's queryable: map publications are latest-wins
    /// and the last ones may have been dropped on the way), the nodes' final counters, the
    /// figures and the report.
    async fn finish(mut self, started: Instant) -> Result<BusOutcome> {
        self.query_map().await;
        if let Some(m) = self.take_followed() {
            self.adopt_map(&m);
        }
        // Final counters: give the nodes a moment to publish them.
        let settle = Instant::now();
        while settle.elapsed() < Duration::from_millis(1200) {
            drain_coordinator_stats(&self.inputs.coord_stats, &mut self.stats_latest);
            drain_agent_stats(&self.inputs.agent_stats, &mut self.agents_latest);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let figures = &mut self.figures;
        // (An interrupted run stops mid-decision: its last map may well be on the way.)
        // Newer than the map scored: a version announced in the coordinator's counters,
        // or one that arrived and failed validation.
        let newest = self
            .stats_latest
            .as_ref()
            .map_or(self.map_version, |s| s.map_version.max(self.map_version));
        if newest > self.scored_version && figures.interrupted.is_none() {
            tracing::error!(
                held = self.scored_version,
                coordinator = newest,
                invalid = figures.invalid_maps,
                "the final map is not the coordinator's: the figures describe an older one"
            );
            figures.stale_final_map = Some((self.scored_version, newest));
        }
        if self.opts.faults.is_active() {
            figures.faults = Some(FaultFigures {
                config: Some(self.opts.faults),
                scans: self.scan_faults.counts(),
                paths: self.path_faults.layer.counts(),
                stale_paths_refused: self.path_faults.refused,
                stale_paths_driven: self.path_faults.driven,
            });
        }
        let (_, _, sim_messages, sim_bytes) = self.counters.traffic();
        figures.sim_messages = sim_messages;
        figures.sim_bytes = sim_bytes;
        if let Some(s) = &self.stats_latest {
            figures.coordinator_messages = s.published;
            figures.coordinator_bytes = s.bytes_out;
            figures.decision_ms_p50 = f64::from(s.decision_ms_p50);
            figures.decision_ms_p95 = f64::from(s.decision_ms_p95);
            reason_map(s, &mut figures.coordinator_rejected);
        }
        for s in self.agents_latest.values() {
            figures.agent_messages += s.published;
            figures.agent_bytes += s.bytes_out;
            reason_map(s, &mut figures.agent_rejected);
        }
        let area = self.map.area().max(1e-9);
        {
            figures.messages_per_m2 = (figures.sim_messages
                + figures.coordinator_messages
                + figures.agent_messages) as f64
                / area;
            figures.bytes_per_m2 =
                (figures.sim_bytes + figures.coordinator_bytes + figures.agent_bytes) as f64 / area;
        }
        figures.wall_s = started.elapsed().as_secs_f64();
        if let Some(m) = &self.mqtt {
            figures.mqtt_connects = m.figures.connects.load(std::sync::atomic::Ordering::Relaxed);
            figures.mqtt_disconnects =
                m.figures.disconnects.load(std::sync::atomic::Ordering::Relaxed);
        }
        let mut report = self.sim.report(
            &self.map,
            self.done,
            self.map.free_edge_length(),
            Vec::new(),
            coordinator::core::CoreCounters::default(),
            0,
        );
        report.planning_ms.p50 = figures.decision_ms_p50;
        report.planning_ms.p95 = figures.decision_ms_p95;
        if figures.interrupted.is_some() {
            report.done_reason = "interrupted".to_string();
        }
        // A temporary log folder goes unless asked for or needed to find out what went wrong.
        let children = &mut self.children;
        children.remove_logs = !self.opts.keep_logs && figures.children_exited.is_empty();
        if self.opts.processes && !(children.temporary && children.remove_logs) {
            figures.log_dir = Some(children.log_dir.clone());
        }
        let Lockstep { children, session, figures, map, view, mqtt, announcer, .. } = self;
        // The robots hang up first: the bridge going away under them is no news.
        drop(announcer);
        drop(mqtt);
        drop(children);
        let _ = session.close().await;
        view.flush();
        Ok(BusOutcome { outcome: Outcome { report, map }, figures })
    }
}

/// Which schedules are due at a tick: a status round once a simulated second, a wait
/// round every 5 s while some robot waits (the coordinator re-plans for a waiting robot
/// every 30 s, and the clock holds for it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Rounds {
    status: bool,
    wait: bool,
}

impl Rounds {
    /// The rounds due at `t`. A wait round is a status round for every robot too: the two
    /// schedules drift apart on 20 ms ticks, and a wait round on which nobody reported let
    /// the clock run free (office, 3 robots: 25 000 s simulated with nothing to do, 128 000
    /// inputs dropped by the coordinator's full queue), while one on which only the waiting
    /// robot reported stalled when its agent was gone (the coordinator takes the time only
    /// from robots with an agent, so it never caught up).
    fn at(t: f64, next_status_s: f64, next_wait_s: f64, someone_waits: bool) -> Self {
        let wait = t >= next_wait_s && someone_waits;
        Self { status: t >= next_status_s || wait, wait }
    }

    /// The rounds as one robot takes them: a robot scanning in place (most of a run)
    /// keeps only every [`SCANNING_REPORT_S`]-th status round, since its pose and status
    /// say nothing new until the scan ends (a state change, reported at once). Wait rounds
    /// stay everyone's: the coordinator takes the time from them.
    fn for_robot(self, scanning: bool, since_report_s: f64) -> Self {
        let keep = !scanning || since_report_s >= SCANNING_REPORT_S - 1e-9;
        Self { status: self.wait || (self.status && keep), wait: self.wait }
    }
}

/// Simulated seconds between the pose and status reports of a robot that scans in place
/// (1 s while it drives or waits). Robots' 1 Hz reports were most of a fleet's traffic.
/// Well under the agent's `max_stamp_jump_s` (5 s): status rounds fall up to a tick late,
/// and a gap over that cap is held as a jump (5 s here cost 20 000 rejected poses a run).
const SCANNING_REPORT_S: f64 = 3.0;

/// Whether a robot publishes its pose and status at this tick, and whether the clock then
/// holds for the coordinator's word. It reports on a state change, on a status round and
/// while stuck; the clock holds when it starts waiting, on a wait round while it waits,
/// and while it is stuck.
fn report_and_hold(rounds: Rounds, changed: bool, waiting: bool, stuck: bool) -> (bool, bool) {
    let hold = ((changed || rounds.wait) && waiting) || stuck;
    (changed || rounds.status || hold, hold)
}

/// Received samples of one subscription.
struct Mailbox(std::sync::mpsc::Receiver<bus::Inbound>);

impl Mailbox {
    /// The next sample, if one is waiting.
    fn try_recv(&self) -> Result<Option<bus::Inbound>, ()> {
        match self.0.try_recv() {
            Ok(m) => Ok(Some(m)),
            Err(std::sync::mpsc::TryRecvError::Empty) => Ok(None),
            Err(std::sync::mpsc::TryRecvError::Disconnected) => Err(()),
        }
    }
}

async fn mailbox(
    session: &zenoh::Session,
    key: &str,
) -> Result<(Mailbox, zenoh::pubsub::Subscriber<()>)> {
    let (tx, rx) = std::sync::mpsc::channel();
    let sub = bus::subscribe(session, key, move |m| {
        let _ = tx.send(m);
    })
    .await?;
    Ok((Mailbox(rx), sub))
}

/// Keeps the newest of the coordinator's counters that arrived.
fn drain_coordinator_stats(mailbox: &Mailbox, latest: &mut Option<NodeStats>) {
    while let Ok(Some(s)) = mailbox.try_recv() {
        if let Ok(st) = bus::decode::<NodeStats>(&s.payload) {
            *latest = Some(st);
        }
    }
}

/// Keeps the newest counters of every agent that arrived.
fn drain_agent_stats(mailbox: &Mailbox, latest: &mut BTreeMap<RobotId, NodeStats>) {
    while let Ok(Some(s)) = mailbox.try_recv() {
        if let Ok(st) = bus::decode::<NodeStats>(&s.payload)
            && let NodeRole::Agent(r) = st.node
        {
            latest.insert(r, st);
        }
    }
}

/// Hands the paths that arrived to their robots (unless the drop hook loses them, or the
/// fault hook holds them for later; those it releases at `t` go too) and remembers every
/// plan id seen.
fn deliver_paths(
    paths: &Mailbox,
    robots: &mut [crate::fleet::VirtualRobot],
    arrived: &mut BTreeSet<u32>,
    (drop_fraction, drop_rng, dropped): (f64, &mut StdRng, &mut u64),
    faults: &mut PathFaults,
    t: f64,
    view: &viz::Viewer,
) {
    let mut ready = faults.layer.due(t);
    while let Ok(Some(sample)) = paths.try_recv() {
        let Ok(a) = bus::decode::<TargetAssignment>(&sample.payload) else { continue };
        arrived.insert(a.plan_id);
        if drop_fraction > 0.0 && drop_rng.random::<f64>() < drop_fraction {
            *dropped += 1;
            continue;
        }
        let stream = u32::from(a.robot.0);
        ready.extend(faults.layer.offer(t, stream, a));
    }
    for a in ready {
        let Some(r) = robots.get_mut(usize::from(a.robot.0)) else { continue };
        // Stale (the oracle's rule, kept apart from the robot's own): older than a plan of
        // the same epoch already handed to the robot, or not newer than one it took.
        let same = |m: &BTreeMap<RobotId, (u32, u32)>| {
            m.get(&a.robot).filter(|(e, _)| *e == a.plan_epoch).map(|&(_, id)| id)
        };
        let older = same(&faults.newest_offered).is_some_and(|id| a.plan_id < id)
            || same(&faults.newest_taken).is_some_and(|id| a.plan_id < id);
        let repeat = same(&faults.newest_taken).is_some_and(|id| a.plan_id == id);
        if same(&faults.newest_offered).is_none_or(|id| a.plan_id > id) {
            faults.newest_offered.insert(a.robot, (a.plan_epoch, a.plan_id));
        }
        if !r.core.on_path(&a) {
            faults.refused += u64::from(older);
            continue;
        }
        faults.driven += u64::from(older || repeat);
        faults.newest_taken.insert(a.robot, (a.plan_epoch, a.plan_id));
        r.stuck_s = 0.0;
        if view.is_enabled() {
            let waypoints: Vec<shared_map::Point2> =
                a.path.iter().map(|&p| point_from_wire(p)).collect();
            if let Some(&last) = waypoints.last() {
                view.plan(a.robot.0, &waypoints, last);
            }
        }
    }
}

/// Whether a robot's agent is still running (plans for dead agents are not waited for).
fn live(children: &Children, opts: &BusOptions, robot: RobotId) -> bool {
    !opts.processes || children.agents.contains_key(&robot)
}

fn spawn_coordinator(children: &mut Children) -> Result<()> {
    let Some(base) = children.coordinator_cmd.as_ref() else { return Ok(()) };
    let mut cmd = child_from(base, &children.log_dir, "coordinator")?;
    if std::mem::take(&mut children.coordinator_fresh) {
        cmd.arg("--fresh");
    }
    if let Some(point) = children.coordinator_crash.take() {
        cmd.env("FLEET_CRASH_AT", point);
    }
    children.coordinator = Some(cmd.spawn().context("starting the coordinator")?);
    Ok(())
}

/// A fresh command from a child's recorded one (a `Command` cannot be run twice): same
/// program and arguments, standard input a pipe (`--exit-on-stdin-close`), standard error
/// appended to `<name>.log` in `log_dir`.
fn child_from(base: &Command, log_dir: &Path, name: &str) -> Result<Command> {
    let mut cmd = Command::new(base.get_program());
    cmd.args(base.get_args());
    cmd.stdin(Stdio::piped()).stdout(Stdio::null());
    cmd.stderr(log_file(log_dir, name)?);
    Ok(cmd)
}

/// Starts the coordinator and one agent per robot, all connected to `endpoint` (or each
/// with its identity's file of the lab folder, `--secure`).
fn spawn_children(
    children: &mut Children,
    sim: &Sim<'_>,
    cfg: &RunConfig,
    opts: &BusOptions,
    endpoint: &str,
    keys: &KeySpace,
) -> Result<()> {
    std::fs::create_dir_all(&children.log_dir)
        .with_context(|| format!("creating the log folder {}", children.log_dir.display()))?;
    let dir = match &opts.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?.parent().map(Path::to_path_buf).unwrap_or_default(),
    };
    let coordinator_bin = bin(&dir, "coordinator")?;
    let agent_bin = bin(&dir, "agent")?;
    let mut cmd = Command::new(&coordinator_bin);
    cmd.arg("run");
    let net = match &opts.secure {
        Some(dir) => ChildNet::Lab(dir),
        None => ChildNet::Peer { endpoint, also: &opts.bus.connect },
    };
    child_bus_args(&mut cmd, net, Role::Coordinator, keys.root())?;
    cmd.args([
        "--range-max-m",
        &sim.range_max_m.to_string(),
        "--robot-radius-m",
        &sim.radius_m.to_string(),
    ]);
    cmd.args(["--seed", &cfg.seed.to_string()]);
    if let Some(d) = &opts.state_dir {
        cmd.arg("--state-dir").arg(d);
    }
    match &opts.runs_dir {
        Some(d) => {
            cmd.arg("--runs-dir").arg(d);
            if let Some(n) = &opts.run_name {
                cmd.args(["--run-name", n]);
            }
        }
        None => {
            cmd.arg("--no-record");
        }
    }
    children.coordinator_cmd = Some(cmd);
    spawn_coordinator(children)?;
    for r in &sim.robots {
        let id = r.id();
        let mut cmd = Command::new(&agent_bin);
        cmd.args(["--robot-id", &id.to_string()]);
        cmd.args(["--range-max-m", &sim.range_max_m.to_string()]);
        child_bus_args(&mut cmd, net, Role::Agent(id), keys.root())?;
        cmd.stdout(Stdio::null()).stderr(log_file(&children.log_dir, &format!("agent-{id}"))?);
        children.agents.insert(id, cmd.spawn().context("starting an agent")?);
    }
    tracing::info!(
        logs = %children.log_dir.display(),
        agents = children.agents.len(),
        "coordinator and agents started"
    );
    Ok(())
}

/// `--bus mqtt`: the bridge the robots connect to. Without an external `--bridge`, starts
/// `fleet-bridge` (a peer on the simulator's endpoint) with a users file of its own, and
/// waits until it listens. Returns the target and where it listens (for the figures).
fn start_bridge(
    children: &mut Children,
    m: &MqttRun,
    opts: &BusOptions,
    endpoint: &str,
    keys: &KeySpace,
    sim: &Sim<'_>,
) -> Result<(MqttTarget, String)> {
    if let Some(address) = &m.bridge {
        let Some(users) = &m.users else {
            bail!("--bridge {address}: give the robots' logins with --mqtt-users FILE");
        };
        return Ok((MqttTarget::new(address, users)?, address.clone()));
    }
    if opts.secure.is_some() {
        bail!(
            "--bus mqtt --secure: start the lab's bridge yourself (fleet-bridge --zenoh-config \
             LAB/bridge.json5 --users LAB/mqtt-users.txt) and give --bridge HOST:PORT --mqtt-users"
        );
    }
    std::fs::create_dir_all(&children.log_dir)
        .with_context(|| format!("creating the log folder {}", children.log_dir.display()))?;
    let dir = match &opts.bin_dir {
        Some(d) => d.clone(),
        None => std::env::current_exe()?.parent().map(Path::to_path_buf).unwrap_or_default(),
    };
    let bridge_bin = bin(&dir, "fleet-bridge")?;
    let (host, port) = crate::mqtt_robots::host_port("--bridge-listen", &m.listen)?;
    let port = if port == 0 { free_loopback_port()? } else { port };
    let address = format!("{host}:{port}");
    let users = match &m.users {
        Some(u) => u.clone(),
        None => {
            let path = children.log_dir.join("mqtt-users.txt");
            let mut text =
                String::from("# MQTT logins of this run's robots (fleet-bridge --users)\n");
            for r in &sim.robots {
                text.push_str(&format!("robot-{}:{}\n", r.id(), deploy::lab::new_password()?));
            }
            text.push_str(&format!("viewer:{}\n", deploy::lab::new_password()?));
            deploy::lab::write_secret(&path, &text)?;
            path
        }
    };
    let mut cmd = Command::new(&bridge_bin);
    cmd.args(["--mqtt-listen", &address]).arg("--users").arg(&users);
    let ids: Vec<String> = sim.robots.iter().map(|r| r.id().to_string()).collect();
    cmd.args(["--robots", &ids.join(",")]);
    child_bus_args(
        &mut cmd,
        ChildNet::Peer { endpoint, also: &opts.bus.connect },
        Role::Simulator,
        keys.root(),
    )?;
    children.bridge_cmd = Some(cmd);
    spawn_bridge(children)?;
    // Up when it accepts connections (the robots would retry anyway; this makes a bridge
    // that cannot start an error with its log, not a silent wait).
    let since = Instant::now();
    while std::net::TcpStream::connect(&address).is_err() {
        if let Some(c) = children.bridge.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            bail!(
                "fleet-bridge exited ({status}); the end of its log ({}):\n{}",
                children.log_dir.join("fleet-bridge.log").display(),
                children.log_tail("fleet-bridge", 12)
            );
        }
        if since.elapsed() > Duration::from_secs(30) {
            bail!("fleet-bridge did not listen on {address} within 30 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    tracing::info!(mqtt = address, users = %users.display(), "fleet-bridge started");
    Ok((MqttTarget::new(&address, &users)?, address))
}

fn spawn_bridge(children: &mut Children) -> Result<()> {
    let Some(base) = children.bridge_cmd.as_ref() else { return Ok(()) };
    let mut cmd = child_from(base, &children.log_dir, "fleet-bridge")?;
    children.bridge = Some(cmd.spawn().context("starting fleet-bridge")?);
    Ok(())
}

/// The run was stopped by a signal before it could finish.
#[derive(Debug)]
pub struct Interrupted(pub &'static str);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "interrupted by {} before the run started", self.0)
    }
}

impl std::error::Error for Interrupted {}

/// What announces the robots while the simulator waits: the announcer, the session and
/// the counters it publishes with.
type Speaker<'a> = (&'a Announcer, &'a zenoh::Session, &'a Counters);

/// The robots' announcements on `robot/<n>/info` (world, sensor, size), re-sent about
/// once a second so nodes that join late hear them.
struct Announcer {
    infos: Vec<(String, NodeInfo)>,
    /// `--bus mqtt`: the robots announce themselves on their MQTT connections.
    mqtt: Option<std::sync::Arc<MqttRobots>>,
    last: std::cell::Cell<Option<Instant>>,
    root: String,
    coordinator_key: String,
    agent_keys: String,
}

impl Announcer {
    fn new(sim: &Sim<'_>, spec: &WorldSpec, keys: &KeySpace) -> Self {
        let run_id = bus::new_run_id();
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        let infos = sim
            .robots
            .iter()
            .map(|r| {
                let info = NodeInfo {
                    node: NodeRole::Robot(r.id()),
                    run_id,
                    world: NodeInfo::world_name(&spec.name),
                    sensor: sim.sensor(),
                    robot_radius_m: sim.radius_m as f32,
                    map_version: 0,
                    map_area_m2: 0.0,
                    exploration: ExplorationState::Running,
                };
                (keys.key(Topic::RobotInfo(r.id())), info)
            })
            .collect();
        Self {
            infos,
            mqtt: None,
            last: std::cell::Cell::new(None),
            root: keys.root().to_string(),
            coordinator_key: keys.key(Topic::CoordinatorInfo),
            agent_keys: keys.all_robots(RobotTopic::AgentInfo),
        }
    }

    /// This run's id (every robot announces it).
    fn run_id(&self) -> u64 {
        self.reference().map_or(0, |i| i.run_id)
    }

    /// What every robot of this simulation announces (they share world, sensor and size).
    fn reference(&self) -> Option<&NodeInfo> {
        self.infos.first().map(|(_, i)| i)
    }

    /// The flags that make a coordinator or agent match these robots.
    fn matching_flags(&self) -> String {
        self.reference().map_or_else(String::new, |i| {
            format!("--range-max-m {} --robot-radius-m {}", i.sensor.range_max_m, i.robot_radius_m)
        })
    }

    async fn announce(&self, session: &zenoh::Session, counters: &Counters) {
        if self.last.get().is_some_and(|at| at.elapsed() < Duration::from_secs(1)) {
            return;
        }
        self.last.set(Some(Instant::now()));
        for (i, (key, info)) in self.infos.iter().enumerate() {
            match (&self.mqtt, info.node) {
                (Some(m), NodeRole::Robot(r)) => {
                    if let Ok(bytes) = protocol::codec::encode(info) {
                        counters.published(bytes.len());
                        if let Err(e) = m.publish(i, Topic::RobotInfo(r), bytes).await {
                            tracing::warn!("{e}");
                        }
                    }
                }
                _ => {
                    bus::publish(session, key, info, counters, bus::Delivery::Droppable).await;
                }
            }
        }
    }
}

/// One round of a start-up wait: the robots announce themselves (about once a second),
/// and a signal or a coordinator child that exited ends the wait.
async fn startup_round(
    children: &mut Children,
    (announcer, session, counters): Speaker<'_>,
) -> Result<()> {
    announcer.announce(session, counters).await;
    if let Some(sig) = stop_requested() {
        return Err(Interrupted(sig).into());
    }
    match children.coordinator_failed() {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Waits until the coordinator announces itself and publishes counters, and checks it
/// runs with this simulation's sensor and robot size on an empty map. Fails, naming the
/// fix, on a mismatch, a map left from an earlier run, a coordinator child that exited,
/// or no coordinator within `limit`.
async fn await_coordinator(
    children: &mut Children,
    (announcer, session, counters): Speaker<'_>,
    (info_box, stats_box): (&Mailbox, &Mailbox),
    limit: Duration,
    bus_args: &BusArgs,
    watch: &mut CoordinatorWatch,
) -> Result<NodeStats> {
    let since = Instant::now();
    let mut told = since;
    let (mut info, mut stats): (Option<NodeInfo>, Option<NodeStats>) = (None, None);
    // A coordinator with an empty map takes world (and a learned sensor) from the robots'
    // announcements on its next tick: its first word may still be of the last run.
    let mut mismatch_since: Option<Instant> = None;
    loop {
        startup_round(children, (announcer, session, counters)).await?;
        while let Ok(Some(m)) = info_box.try_recv() {
            match bus::decode::<NodeInfo>(&m.payload) {
                Ok(i) if i.node == NodeRole::Coordinator => {
                    watch.heard(i.run_id);
                    info = Some(i);
                }
                _ => tracing::warn!(key = %m.key, "bad coordinator announcement ignored"),
            }
        }
        drain_coordinator_stats(stats_box, &mut stats);
        if let (Some(i), Some(st)) = (&info, &stats) {
            match check_coordinator(announcer, i) {
                Ok(()) => return Ok(st.clone()),
                Err(e) if i.map_area_m2 > 0.0 => return Err(e),
                Err(e) => {
                    let since = *mismatch_since.get_or_insert_with(Instant::now);
                    if since.elapsed() > Duration::from_secs(3) {
                        return Err(e);
                    }
                }
            }
        }
        if since.elapsed() > limit {
            // A client of a lab's router links to the router only: count it too.
            let peers = session.info().peers_zid().await.count()
                + session.info().routers_zid().await.count();
            let reached = if peers == 0 {
                "no Zenoh peer or router reached".to_string()
            } else {
                format!(
                    "{peers} Zenoh peer{} or router{} reached, none a coordinator on this root",
                    if peers == 1 { "" } else { "s" },
                    if peers == 1 { "" } else { "s" }
                )
            };
            bail!(
                "no coordinator on root `{}` after {} s ({reached}; nothing on {}; {}): start \
                 `coordinator run --root {}` with the same network options, or use --processes",
                announcer.root,
                limit.as_secs(),
                announcer.coordinator_key,
                bus_args.describe_peers(),
                announcer.root,
            );
        }
        if told.elapsed() >= Duration::from_secs(5) {
            told = Instant::now();
            tracing::info!(
                root = %announcer.root,
                waited_s = since.elapsed().as_secs(),
                "waiting for a coordinator ({})",
                bus_args.describe_peers()
            );
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn check_coordinator(announcer: &Announcer, info: &NodeInfo) -> Result<()> {
    let Some(ours) = announcer.reference() else { return Ok(()) };
    if !info.world.is_empty() && info.world != ours.world {
        bail!(
            "the coordinator on root `{}` holds a map of world {} ({:.2} m²), this simulation \
             is of world {}: restart it with --fresh (or another --state-dir) for a new exploration",
            announcer.root,
            info.world,
            info.map_area_m2,
            ours.world
        );
    }
    let wrong = ours.disagreements(info);
    if !wrong.is_empty() {
        bail!(
            "the coordinator on root `{}` runs with other settings than this simulation ({}; \
             the simulation's first): start it with `{}`, or with neither flag (it then takes \
             them from the robots' announcements)",
            announcer.root,
            wrong.join(", "),
            announcer.matching_flags()
        );
    }
    if info.map_area_m2 > 0.0 {
        bail!(
            "the coordinator on root `{}` already holds a map ({:.2} m², version {}, world {}) \
             from before this simulation (resumed from its --state-dir, or explored by an \
             earlier simulation), and this one starts from scratch: restart the coordinator \
             (with --fresh if it has a --state-dir; `sim-fleet run --processes --fresh` does it)",
            announcer.root,
            info.map_area_m2,
            info.map_version,
            if info.world.is_empty() { "unknown" } else { &info.world },
        );
    }
    Ok(())
}

/// How long an agent may keep announcing other settings than its robot's before the
/// simulator calls it misconfigured (agents announce once a second and re-learn their
/// robot's settings when it announces a new run).
const AGENT_SETTLE: Duration = Duration::from_secs(3);

/// Waits until every robot's agent announces itself with this simulation's sensor. Fails
/// naming the robots without an agent after `limit`, an agent with other settings, or an
/// agent child that exited.
async fn await_agents(
    children: &mut Children,
    (announcer, session, counters): Speaker<'_>,
    info_box: &Mailbox,
    limit: Duration,
) -> Result<()> {
    let robots: Vec<RobotId> = announcer
        .infos
        .iter()
        .filter_map(|(_, i)| match i.node {
            NodeRole::Robot(r) => Some(r),
            _ => None,
        })
        .collect();
    let since = Instant::now();
    let mut told = since;
    let mut up: BTreeSet<RobotId> = BTreeSet::new();
    // Agents announcing other settings: since when, and the error naming the fix.
    let mut disagreeing: BTreeMap<RobotId, Instant> = BTreeMap::new();
    let mut messages: BTreeMap<RobotId, String> = BTreeMap::new();
    loop {
        startup_round(children, (announcer, session, counters)).await?;
        let log_dir = children.log_dir.clone();
        let mut gone = None;
        for (id, c) in &mut children.agents {
            if let Ok(Some(status)) = c.try_wait() {
                gone = Some((*id, status));
            }
        }
        if let Some((id, status)) = gone {
            bail!(
                "the agent of robot {id} exited ({status}); the end of its log ({}):\n{}",
                log_dir.join(format!("agent-{id}.log")).display(),
                children.log_tail(&format!("agent-{id}"), 12)
            );
        }
        while let Ok(Some(m)) = info_box.try_recv() {
            let Ok(info) = bus::decode::<NodeInfo>(&m.payload) else { continue };
            let NodeRole::Agent(r) = info.node else { continue };
            if !robots.contains(&r) {
                continue;
            }
            let wrong = announcer
                .reference()
                .map(|ours| (ours.disagreements(&info), ours.sensor.range_max_m))
                .filter(|(wrong, _)| !wrong.is_empty());
            if let Some((wrong, range_max_m)) = wrong {
                up.remove(&r);
                disagreeing.entry(r).or_insert_with(Instant::now);
                messages.insert(
                    r,
                    format!(
                        "the agent of robot {r} runs with other settings than its robot ({}; \
                         the robot's first): restart it with `--range-max-m {range_max_m}`, or \
                         without --range-max-m and --config (it then takes the robot's)",
                        wrong.join(", ")
                    ),
                );
            } else {
                disagreeing.remove(&r);
                up.insert(r);
            }
        }
        // An agent that takes its settings from the robots announces the last run's until
        // it has heard this one's (about a second): only a disagreement that outlasts that
        // is an agent with other settings.
        if let Some((r, _)) = disagreeing
            .iter()
            .find(|(_, first)| first.elapsed() >= AGENT_SETTLE || since.elapsed() > limit)
        {
            bail!("{}", messages.remove(r).unwrap_or_default());
        }
        let missing: Vec<RobotId> = robots.iter().copied().filter(|r| !up.contains(r)).collect();
        if missing.is_empty() {
            return Ok(());
        }
        let list = missing.iter().map(RobotId::to_string).collect::<Vec<_>>().join(", ");
        if since.elapsed() > limit {
            bail!(
                "no agent for robot{} {list} after {} s (agents announce themselves on {}): \
                 start `agent --robot-id <id> --root {}` for each, with the same network \
                 options (or use --processes)",
                if missing.len() == 1 { "" } else { "s" },
                limit.as_secs(),
                announcer.agent_keys,
                announcer.root
            );
        }
        if told.elapsed() >= Duration::from_secs(5) {
            told = Instant::now();
            tracing::info!(robots = %list, waited_s = since.elapsed().as_secs(), "waiting for the agents of these robots");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Which coordinators (by run id) have announced themselves lately.
#[derive(Default)]
struct CoordinatorWatch {
    /// Run id → (last heard, times heard).
    heard: BTreeMap<u64, (Instant, u32)>,
}

impl CoordinatorWatch {
    /// Takes every coordinator announcement waiting in `mailbox`.
    fn drain(&mut self, mailbox: &Mailbox) {
        while let Ok(Some(m)) = mailbox.try_recv() {
            if let Ok(i) = bus::decode::<NodeInfo>(&m.payload)
                && i.node == NodeRole::Coordinator
            {
                self.heard(i.run_id);
            }
        }
    }

    /// How many coordinators announced themselves within the last 2.5 s (at start-up,
    /// when none can have been replaced yet).
    fn recent(&self) -> usize {
        self.heard.values().filter(|(at, _)| at.elapsed() < Duration::from_millis(2500)).count()
    }

    fn heard(&mut self, run_id: u64) {
        let e = self.heard.entry(run_id).or_insert((Instant::now(), 0));
        *e = (Instant::now(), e.1.saturating_add(1));
        // Old ones are forgotten (a coordinator that was replaced).
        self.heard.retain(|_, (at, _)| at.elapsed() < Duration::from_secs(10));
    }

    /// How many coordinators announced themselves at least twice, each within the last
    /// 2.5 s (one announces about once a second).
    fn concurrent(&self) -> usize {
        self.heard
            .values()
            .filter(|(at, n)| *n >= 2 && at.elapsed() < Duration::from_millis(2500))
            .count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_waiting_robot_reports_and_holds_the_clock_on_every_wait_round() {
        // A wait round that misses the status schedule (they drift apart) is a status
        // round for everyone, so the robots with agents give the coordinator the time.
        let due = Rounds::at(5.000_000_1, 5.000_000_2, 5.0, true);
        assert_eq!(due, Rounds { status: true, wait: true });
        assert_eq!(report_and_hold(due, false, true, false), (true, true));
        assert_eq!(report_and_hold(due, false, false, false), (true, false));
        // Nobody waits: no wait round.
        assert_eq!(Rounds::at(5.1, 5.2, 5.0, false), Rounds { status: false, wait: false });
        let at = |status, wait| Rounds { status, wait };
        // Waiting, between rounds: quiet, the clock runs.
        assert_eq!(report_and_hold(at(false, false), false, true, false), (false, false));
        // A status round while waiting reports without holding.
        assert_eq!(report_and_hold(at(true, false), false, true, false), (true, false));
        // Starting to wait holds; driving does not, not even on a wait round.
        assert_eq!(report_and_hold(at(false, false), true, true, false), (true, true));
        assert_eq!(report_and_hold(at(false, true), false, false, false), (false, false));
        assert_eq!(report_and_hold(at(true, true), false, false, false), (true, false));
        // Stuck: reports and holds every tick.
        assert_eq!(report_and_hold(at(false, false), false, false, true), (true, true));
    }

    #[test]
    fn a_scanning_robot_reports_every_third_status_round_and_every_wait_round() {
        let status = Rounds { status: true, wait: false };
        assert_eq!(status.for_robot(false, 1.0), status, "driving: every round");
        assert!(!status.for_robot(true, 1.0).status, "scanning, 1 s since");
        assert!(!status.for_robot(true, SCANNING_REPORT_S - 1.0).status);
        assert!(status.for_robot(true, SCANNING_REPORT_S).status);
        assert!(status.for_robot(true, f64::INFINITY).status, "never reported");
        let wait = Rounds { status: true, wait: true };
        assert_eq!(wait.for_robot(true, 1.0), wait, "a wait round is everyone's");
        let quiet = Rounds { status: false, wait: false };
        assert_eq!(quiet.for_robot(false, 9.0), quiet);
        // A scan that ends is a state change: reported at once, whatever the round.
        let (report, _) = report_and_hold(status.for_robot(true, 1.0), true, true, false);
        assert!(report);
        // Rounds come up to a tick late: the longest gap stays below the agent's jump cap.
        let cap_s = agent::AgentConfig::default().max_stamp_jump_s;
        assert!(SCANNING_REPORT_S + 1.0 < cap_s, "{SCANNING_REPORT_S} s vs the {cap_s} s cap");
    }

    #[test]
    fn two_coordinators_announcing_at_once_are_seen_and_a_replaced_one_is_not() {
        let mut w = CoordinatorWatch::default();
        w.heard(1);
        assert_eq!(w.concurrent(), 0, "one announcement proves nothing");
        w.heard(1);
        assert_eq!(w.concurrent(), 1);
        w.heard(2);
        w.heard(2);
        assert_eq!(w.concurrent(), 2);
        // One that fell silent long ago (killed and replaced) does not count.
        w.heard.insert(1, (Instant::now() - Duration::from_secs(5), 9));
        assert_eq!(w.concurrent(), 1);
    }
}
