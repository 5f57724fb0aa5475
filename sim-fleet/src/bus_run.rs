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
//! Fault hooks for tests: drop a fraction of scans and paths at random (seeded), kill an
//! agent at a simulated time, kill and restart the coordinator (same `--state-dir`).

use crate::fleet::{Outcome, RunConfig, RunError, Sim};
use agent::wire::{point_from_wire, pose_to_wire, region_from_wire};
use anyhow::{Context, Result, anyhow, bail};
use bus::{BusArgs, Counters};
use protocol::keys::{KeySpace, RobotTopic, Topic};
use protocol::{
    ExplorationState, FailureReason, GlobalMap, NodeRole, NodeStats, PoseCovariance, PoseEstimate,
    PoseSource, RobotState, RobotStatus, TargetAssignment,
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
    /// Passed to the coordinator.
    pub state_dir: Option<PathBuf>,
    /// Passed to the coordinator (`None`: it records nothing).
    pub runs_dir: Option<PathBuf>,
    /// Passed to the coordinator.
    pub run_name: Option<String>,
    /// Test hook: kill the agent of this robot at this simulated time.
    pub kill_agent: Option<(u16, f64)>,
    /// Test hook: kill the coordinator at this simulated time and start it again.
    pub restart_coordinator_at: Option<f64>,
    /// Longest wait for the coordinator per synchronisation, milliseconds.
    pub sync_timeout_ms: u64,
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
    /// Global map versions received.
    pub maps_received: u64,
    /// Global maps received that did not validate (not used for scoring).
    pub invalid_maps: u64,
    /// Set when the map the run was scored on is older than the coordinator's last one
    /// (held version, coordinator's version): the figures describe a stale map.
    pub stale_final_map: Option<(u64, u64)>,
    /// Area of the last global map before the coordinator was killed, and of the first one
    /// after its restart, m² (restart hook only).
    pub area_before_restart_m2: Option<f64>,
    /// See `area_before_restart_m2`.
    pub area_after_restart_m2: Option<f64>,
    /// Child processes that exited on their own during the run (name and status).
    pub children_exited: Vec<String>,
    /// Wall time, seconds.
    pub wall_s: f64,
}

/// A run over Zenoh: the usual outcome plus bus figures.
#[derive(Debug, Clone)]
pub struct BusOutcome {
    /// Report and final map (the coordinator's, as last received).
    pub outcome: Outcome,
    /// Figures.
    pub figures: BusFigures,
}

/// Child processes, killed when dropped.
struct Children {
    coordinator: Option<Child>,
    agents: BTreeMap<u16, Child>,
    coordinator_cmd: Option<Command>,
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
        out
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for c in self.agents.values_mut().chain(self.coordinator.as_mut()) {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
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

fn child_bus_args(cmd: &mut Command, endpoint: &str, root: &str) {
    cmd.args(["--connect", endpoint, "--no-multicast", "--root", root]);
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
    let (mut sim, coord_cfg) = Sim::new(spec, cfg).map_err(|e: RunError| anyhow!(e))?;
    let keys: KeySpace = opts.bus.keys()?;
    let mut bus_args = opts.bus.clone();
    if bus_args.listen.is_empty() {
        bus_args.listen = vec![format!("tcp/127.0.0.1:{}", free_loopback_port()?)];
    }
    let endpoint = bus_args.listen[0].clone();
    let session = bus_args.open().await.context("opening the simulator's Zenoh session")?;
    let counters = Counters::default();
    // Callbacks into channels: Zenoh's threads never wait on the simulation loop.
    let (paths, _paths_sub) = mailbox(&session, &keys.all_robots(RobotTopic::RobotPath)).await?;
    let (coord_stats, _stats_sub) = mailbox(&session, &keys.key(Topic::CoordinatorStats)).await?;
    let (agent_stats, _agent_sub) =
        mailbox(&session, &keys.all_robots(RobotTopic::AgentStats)).await?;
    let (maps, _maps_sub) = mailbox(&session, &keys.key(Topic::GlobalMap)).await?;

    // Children.
    let mut children =
        Children { coordinator: None, agents: BTreeMap::new(), coordinator_cmd: None };
    let log_dir = match &opts.log_dir {
        Some(d) => d.clone(),
        None => std::env::temp_dir().join(format!("fleet-sim-{}", std::process::id())),
    };
    if opts.processes {
        std::fs::create_dir_all(&log_dir)?;
        let dir = match &opts.bin_dir {
            Some(d) => d.clone(),
            None => std::env::current_exe()?.parent().map(Path::to_path_buf).unwrap_or_default(),
        };
        let coordinator_bin = bin(&dir, "coordinator")?;
        let agent_bin = bin(&dir, "agent")?;
        let mut cmd = Command::new(&coordinator_bin);
        cmd.arg("run");
        child_bus_args(&mut cmd, &endpoint, keys.root());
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
        spawn_coordinator(&mut children, &log_dir)?;
        for r in &sim.robots {
            let id = r.id().0;
            let mut cmd = Command::new(&agent_bin);
            cmd.args(["--robot-id", &id.to_string()]);
            cmd.args(["--range-max-m", &sim.range_max_m.to_string()]);
            child_bus_args(&mut cmd, &endpoint, keys.root());
            cmd.stdout(Stdio::null()).stderr(log_file(&log_dir, &format!("agent-{id}"))?);
            children.agents.insert(id, cmd.spawn().context("starting an agent")?);
        }
        tracing::info!(logs = %log_dir.display(), "coordinator and {} agents started", children.agents.len());
    }

    // Wait until the coordinator speaks (and has seen every agent) before starting the clock.
    let mut stats_latest: Option<NodeStats> = None;
    let boot = Instant::now();
    while stats_latest.is_none() {
        if boot.elapsed() > Duration::from_secs(30) {
            bail!(
                "no coordinator counters on {} after 30 s: is a coordinator running on this network?",
                keys.key(Topic::CoordinatorStats)
            );
        }
        if let Ok(Some(s)) = coord_stats.try_recv()
            && let Ok(st) = bus::decode::<NodeStats>(&s.payload)
        {
            stats_latest = Some(st);
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // Start the clock once every robot's agent is up (its counters arrive), or after 30 s
    // with a warning (robots without an agent wait for paths that never come).
    let mut agents_latest: BTreeMap<u16, NodeStats> = BTreeMap::new();
    let boot = Instant::now();
    while agents_latest.len() < sim.robots.len() && boot.elapsed() < Duration::from_secs(30) {
        drain_agent_stats(&agent_stats, &mut agents_latest);
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    if agents_latest.len() < sim.robots.len() {
        tracing::warn!(
            up = agents_latest.len(),
            robots = sim.robots.len(),
            "not every robot has an agent after 30 s: starting anyway"
        );
    }
    // The coordinator sees their liveliness tokens about as soon.
    tokio::time::sleep(Duration::from_millis(300)).await;

    let mut drop_rng = StdRng::seed_from_u64(cfg.seed ^ 0x00d5_0b5e_55ed);
    let mut figures = BusFigures::default();
    let mut map = SafeRegion::empty();
    let mut map_version = 0u64;
    let mut arrived: BTreeSet<u32> = BTreeSet::new();
    let mut last_state: Vec<Option<RobotState>> = vec![None; sim.robots.len()];
    let mut next_status_s = 0.0;
    let mut next_wait_sync_s = 0.0;
    let mut done: Option<DoneReason> = None;
    let mut killed_agent = false;
    let mut restarted = false;
    let timeout =
        Duration::from_millis(if opts.sync_timeout_ms == 0 { 3000 } else { opts.sync_timeout_ms });
    view.set_sim_time(0.0);
    view.ground_truth(&spec.world);
    let mut next_view_s = 0.0;

    while sim.t < cfg.max_sim_time_s && done.is_none() {
        let t = sim.t;
        // Fault hooks, in simulated time.
        // The agent is killed while its robot drives to a target (so there is one to hand over).
        if let Some((robot, at)) = opts.kill_agent
            && !killed_agent
            && t >= at
            && sim
                .robots
                .get(usize::from(robot))
                .is_some_and(|r| r.core.state() == RobotState::Following)
        {
            killed_agent = true;
            if let Some(mut c) = children.agents.remove(&robot) {
                let _ = c.kill();
                let _ = c.wait();
                tracing::warn!(robot, t_s = t, "agent killed (test hook)");
            }
        }
        if let Some(at) = opts.restart_coordinator_at
            && !restarted
            && t >= at
        {
            restarted = true;
            figures.area_before_restart_m2 = Some(map.area());
            if let Some(mut c) = children.coordinator.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
            tracing::warn!(t_s = t, "coordinator killed (test hook): restarting it");
            spawn_coordinator(&mut children, &log_dir)?;
            // Hold the clock until the new one speaks and has seen the agents again.
            let since = Instant::now();
            loop {
                if since.elapsed() > Duration::from_secs(30) {
                    bail!("the restarted coordinator did not come up within 30 s");
                }
                if let Ok(Some(s)) = coord_stats.try_recv()
                    && let Ok(st) = bus::decode::<NodeStats>(&s.payload)
                    && since.elapsed() > Duration::from_millis(300)
                {
                    stats_latest = Some(st);
                    break;
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
            tokio::time::sleep(Duration::from_millis(1000)).await;
        }

        if opts.processes && figures.children_exited.is_empty() && t >= next_status_s {
            figures.children_exited = children.exited();
            for c in &figures.children_exited {
                tracing::error!("{c}");
            }
        }
        // Paths that arrived.
        deliver_paths(
            &paths,
            &mut sim.robots,
            &mut arrived,
            opts.drop_fraction,
            &mut drop_rng,
            &mut figures.dropped_paths,
            view,
        );
        let draw = view.is_enabled() && t >= next_view_s;
        if draw {
            next_view_s = t + 1.0;
            view.set_sim_time(t);
        }
        let mut sync = false;
        let status_round = t >= next_status_s;
        if status_round {
            next_status_s = t + 1.0;
        }
        let wait_round = t >= next_wait_sync_s;
        if wait_round {
            next_wait_sync_s = t + 5.0;
        }
        for (i, last) in last_state.iter_mut().enumerate() {
            let tick = sim.step_robot(i, draw);
            let r = &sim.robots[i];
            let id = r.id();
            if draw {
                view.robot(id.0, tick.seen, sim.radius_m, Some(r.pose));
            }
            if let Some(scan) = tick.scan {
                sync = true;
                if opts.drop_fraction > 0.0 && drop_rng.random::<f64>() < opts.drop_fraction {
                    figures.dropped_scans += 1;
                } else {
                    bus::put(&session, &keys.key(Topic::Scan(id)), &scan, &counters).await?;
                }
            }
            let state = r.core.state();
            let stuck = r.stuck_s >= 10.0;
            let changed = *last != Some(state);
            if changed || status_round || stuck {
                if changed && state == RobotState::WaitingForPath {
                    sync = true;
                }
                // While a robot waits the coordinator re-plans every 30 s: wait for its word
                // every 5 s (not every status round; a robot whose agent is gone waits for good).
                if wait_round && state == RobotState::WaitingForPath {
                    sync = true;
                }
                if stuck {
                    sync = true;
                }
                *last = Some(state);
                let now = sim.now();
                let pose = PoseEstimate {
                    robot: id,
                    stamp: now,
                    pose: pose_to_wire(tick.seen),
                    covariance: PoseCovariance([4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-5]),
                    source: PoseSource::Camera,
                };
                bus::put(&session, &keys.key(Topic::RobotPose(id)), &pose, &counters).await?;
                let mut status: RobotStatus = r.core.status(now, &pose_to_wire(tick.seen), 12.0);
                if stuck {
                    // The firmware's bumper: pressed against something for 10 s.
                    status.failure = Some(FailureReason::Blocked);
                }
                bus::put(&session, &keys.key(Topic::RobotStatus(id)), &status, &counters).await?;
            }
        }
        if sync {
            let now = sim.now();
            let since = Instant::now();
            loop {
                // Counters, maps, paths.
                drain_coordinator_stats(&coord_stats, &mut stats_latest);
                deliver_paths(
                    &paths,
                    &mut sim.robots,
                    &mut arrived,
                    opts.drop_fraction,
                    &mut drop_rng,
                    &mut figures.dropped_paths,
                    view,
                );
                let handled = stats_latest.as_ref().is_some_and(|s| {
                    s.processed_until >= now
                        && s.last_plans.iter().all(|p| {
                            arrived.contains(&p.plan_id) || !live(&children, opts, p.robot.0)
                        })
                });
                if handled {
                    break;
                }
                if since.elapsed() > timeout {
                    figures.sync_timeouts += 1;
                    tracing::warn!(
                        t_s = t,
                        processed_until_s = stats_latest.as_ref().map(|s| s.processed_until.as_secs_f64()),
                        plans = ?stats_latest.as_ref().map(|s| s.last_plans.clone()),
                        "no word from the coordinator: going on"
                    );
                    break;
                }
                tokio::time::sleep(Duration::from_micros(200)).await;
            }
        }
        // Newest global map.
        let mut newest: Option<GlobalMap> = None;
        while let Ok(Some(s)) = maps.try_recv() {
            if let Ok(m) = bus::decode::<GlobalMap>(&s.payload)
                && m.version > map_version
            {
                map_version = m.version;
                newest = Some(m);
            }
        }
        if let Some(m) = newest {
            match region_from_wire(&m.polygons) {
                Ok(region) => {
                    figures.maps_received += 1;
                    if restarted && figures.area_after_restart_m2.is_none() {
                        figures.area_after_restart_m2 = Some(region.area());
                    }
                    map = region;
                    let cov = sim.score(&map);
                    if view.is_enabled() {
                        view.set_sim_time(t);
                        view.global_map(&map);
                        view.plots(
                            Some(cov * 100.0),
                            map.free_edge_length(),
                            sim.robots.iter().map(|r| r.scans).sum(),
                        );
                    }
                    if cfg.progress {
                        eprintln!(
                            "t={t:7.1} s  map v{}  coverage={:5.1} %",
                            m.version,
                            cov * 100.0
                        );
                    }
                }
                Err(e) => {
                    figures.invalid_maps += 1;
                    tracing::warn!("global map v{} does not validate: {e}", m.version);
                }
            }
        }
        drain_agent_stats(&agent_stats, &mut agents_latest);
        if let Some(s) = &stats_latest {
            done = match s.exploration {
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
        sim.t += cfg.dt_s;
    }
    // The final map from the coordinator's queryable: map publications are latest-wins and
    // the last ones may have been dropped on the way here.
    if let Ok(replies) =
        session.get(keys.key(Topic::GlobalMap)).timeout(Duration::from_secs(3)).await
    {
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            let Ok(m) = bus::decode::<GlobalMap>(&sample.payload().to_bytes()) else { continue };
            if m.version > map_version
                && let Ok(region) = region_from_wire(&m.polygons)
            {
                map_version = m.version;
                map = region;
                sim.score(&map);
            }
        }
    }
    // Final counters: give the nodes a moment to publish them.
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(1200) {
        drain_coordinator_stats(&coord_stats, &mut stats_latest);
        drain_agent_stats(&agent_stats, &mut agents_latest);
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    if let Some(s) = &stats_latest
        && s.map_version > map_version
    {
        tracing::error!(
            held = map_version,
            coordinator = s.map_version,
            "the final map is not the coordinator's: the figures describe an older one"
        );
        figures.stale_final_map = Some((map_version, s.map_version));
    }
    let (_, _, sim_messages, sim_bytes) = counters.traffic();
    figures.sim_messages = sim_messages;
    figures.sim_bytes = sim_bytes;
    if let Some(s) = &stats_latest {
        figures.coordinator_messages = s.published;
        figures.coordinator_bytes = s.bytes_out;
        figures.decision_ms_p50 = f64::from(s.decision_ms_p50);
        figures.decision_ms_p95 = f64::from(s.decision_ms_p95);
        reason_map(s, &mut figures.coordinator_rejected);
    }
    for s in agents_latest.values() {
        figures.agent_messages += s.published;
        figures.agent_bytes += s.bytes_out;
        reason_map(s, &mut figures.agent_rejected);
    }
    let area = map.area().max(1e-9);
    #[allow(clippy::cast_precision_loss)]
    {
        figures.messages_per_m2 =
            (figures.sim_messages + figures.coordinator_messages + figures.agent_messages) as f64
                / area;
        figures.bytes_per_m2 =
            (figures.sim_bytes + figures.coordinator_bytes + figures.agent_bytes) as f64 / area;
    }
    figures.wall_s = started.elapsed().as_secs_f64();
    let report = sim.report(
        &map,
        done,
        map.free_edge_length(),
        Vec::new(),
        coordinator::core::CoreCounters::default(),
        0,
    );
    let mut report = report;
    report.planning_ms.p50 = figures.decision_ms_p50;
    report.planning_ms.p95 = figures.decision_ms_p95;
    drop(children);
    let _ = session.close().await;
    let _ = coord_cfg;
    view.flush();
    Ok(BusOutcome { outcome: Outcome { report, map }, figures })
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
fn drain_agent_stats(mailbox: &Mailbox, latest: &mut BTreeMap<u16, NodeStats>) {
    while let Ok(Some(s)) = mailbox.try_recv() {
        if let Ok(st) = bus::decode::<NodeStats>(&s.payload)
            && let NodeRole::Agent(r) = st.node
        {
            latest.insert(r.0, st);
        }
    }
}

/// Hands the paths that arrived to their robots (unless the drop hook loses them) and
/// remembers every plan id seen.
fn deliver_paths(
    paths: &Mailbox,
    robots: &mut [crate::fleet::VirtualRobot],
    arrived: &mut BTreeSet<u32>,
    drop_fraction: f64,
    drop_rng: &mut StdRng,
    dropped: &mut u64,
    view: &viz::Viewer,
) {
    while let Ok(Some(sample)) = paths.try_recv() {
        let Ok(a) = bus::decode::<TargetAssignment>(&sample.payload) else { continue };
        arrived.insert(a.plan_id);
        if drop_fraction > 0.0 && drop_rng.random::<f64>() < drop_fraction {
            *dropped += 1;
            continue;
        }
        if let Some(r) = robots.get_mut(usize::from(a.robot.0))
            && r.core.on_path(&a)
        {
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
}

/// Whether a robot's agent is still running (plans for dead agents are not waited for).
fn live(children: &Children, opts: &BusOptions, robot: u16) -> bool {
    !opts.processes || children.agents.contains_key(&robot)
}

fn spawn_coordinator(children: &mut Children, log_dir: &Path) -> Result<()> {
    let Some(cmd) = children.coordinator_cmd.as_mut() else { return Ok(()) };
    cmd.stdout(Stdio::null()).stderr(log_file(log_dir, "coordinator")?);
    children.coordinator = Some(cmd.spawn().context("starting the coordinator")?);
    Ok(())
}
