//! `agent`: one robot's agent as a Zenoh process.
//!
//! Subscribes to its robot's scans, pose estimates and status and to the coordinator's
//! targets; publishes local maps, forwards paths to the robot (again while the robot has
//! not acknowledged them), declares the liveliness token `agent/<robot>/alive` the
//! coordinator watches, and publishes its counters on `agent/<robot>/stats`. Bad input is
//! logged with its key and reason, counted, and dropped.

use agent::{Agent, AgentConfig, AgentFile, Rejection};
use anyhow::{Context, Result, bail};
use bus::inbox::{Inbox, InboxLimits};
use bus::{BusArgs, Counters, Delivery, Inbound, Rejected};
use clap::Parser;
use protocol::keys::{KeySpace, Topic};
use protocol::{
    Control, ExplorationState, NodeInfo, NodeRole, NodeStats, PoseEstimate, RejectReason, RobotId,
    RobotStatus, Scan, SensorParams, TargetAssignment,
};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "fleet agent: one robot's scans to local maps, the coordinator's paths to the robot",
    // `--robot-id -1` is a bad value, not an unknown option.
    allow_negative_numbers = true
)]
struct Args {
    /// The robot this agent serves.
    #[arg(long)]
    robot_id: u16,
    /// ArUco marker the robot wears (default: the robot id).
    #[arg(long)]
    marker_id: Option<u16>,
    /// Config file (`[agent]`, `[scan]`; documented in agent/config/default.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The robot's ranger maximum range, metres (overrides `sensor_range_max_m`; scans
    /// claiming more are refused). Default: the config file's, and without `--config` what
    /// the robot announces on `robot/<id>/info` (the agent waits for it).
    #[arg(long)]
    range_max_m: Option<f64>,
    /// Leave when standard input closes: set by a parent that starts this process, so it
    /// never outlives the parent.
    #[arg(long, hide = true)]
    exit_on_stdin_close: bool,
    #[command(flatten)]
    bus: BusArgs,
}

fn to_rejected(r: Rejection) -> Rejected {
    Rejected { reason: r.reason, detail: r.detail }
}

fn main() -> std::process::ExitCode {
    bus::init_logging();
    let args = Args::parse();
    let rt =
        match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
            Ok(rt) => rt,
            Err(e) => {
                tracing::error!("starting the async runtime: {e}");
                return std::process::ExitCode::FAILURE;
            }
        };
    match rt.block_on(run(args)) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            tracing::error!("{}", bus::error_line(e.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}

async fn run(args: Args) -> Result<()> {
    let cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            AgentFile::parse(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => AgentConfig::default(),
    };
    let range_given = args.range_max_m.is_some() || args.config.is_some();
    let cfg = AgentConfig {
        sensor_range_max_m: args.range_max_m.unwrap_or(cfg.sensor_range_max_m),
        ..cfg
    };
    check_range(cfg.sensor_range_max_m)?;
    let robot = RobotId(args.robot_id);
    let keys = args.bus.keys()?;
    args.bus.check_identity(&protocol::access::Role::Agent(robot).username())?;
    let session = args.bus.open().await.context("opening the Zenoh session")?;
    let alive = keys.key(Topic::AgentAlive(robot));
    // One agent per robot: a second one would fight over the robot's paths. Peers found
    // through gossip need a moment to link up before the query can reach them.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let existing = session
        .liveliness()
        .get(&alive)
        .timeout(Duration::from_millis(1500))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    while let Ok(reply) = existing.recv_async().await {
        if reply.result().is_ok() {
            bail!(
                "robot {robot} already has an agent (liveliness token {alive} is held): refusing to start a second one (an agent that died without closing its session holds it until its lease ends, 10 s by default)"
            );
        }
    }
    let mut shutdown = std::pin::pin!(bus::shutdown_signal(args.exit_on_stdin_close));
    // What the robot says of itself: its sensor (taken when no flag or file sets it), its
    // size and world (announced again as ours, for the coordinator and simulator to check).
    let mut robot_info: Option<NodeInfo> = None;
    let mut cfg = if range_given {
        cfg
    } else {
        let info = tokio::select! {
            info = robot_announcement(&session, &keys, robot) => info?,
            why = &mut shutdown => {
                tracing::info!("{why}: leaving");
                return Ok(());
            }
        };
        let range = NodeInfo::metres(info.sensor.range_max_m);
        check_range(range).context("the robot's announcement")?;
        tracing::info!(%robot, range_max_m = range, world = %info.world, "sensor taken from the robot's announcement");
        robot_info = Some(info);
        AgentConfig { sensor_range_max_m: range, ..cfg }
    };
    let _token =
        session.liveliness().declare_token(&alive).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let (local_key, path_key, stats_key) = (
        keys.key(Topic::LocalMap(robot)),
        keys.key(Topic::RobotPath(robot)),
        keys.key(Topic::AgentStats(robot)),
    );
    let status_key = keys.key(Topic::AgentStatus(robot));
    let info_key = keys.key(Topic::AgentInfo(robot));
    let counters = Arc::new(Counters::default());
    // Every input through one bounded queue, filed by key (see `bus::inbox`): a flood on
    // one key drops that key's oldest inputs, counted, and the agent's memory stays capped.
    let inbox: Arc<Inbox<Inbound>> = Arc::new(Inbox::new(InboxLimits {
        total_weight: 32 * 1024 * 1024,
        ..InboxLimits::default()
    }));
    let marker_key =
        keys.marker_from_any_camera(protocol::MarkerId(args.marker_id.unwrap_or(robot.0)));
    let mut subscriptions = Vec::new();
    for key in [
        keys.key(Topic::Scan(robot)),
        keys.key(Topic::RobotPose(robot)),
        keys.key(Topic::RobotStatus(robot)),
        keys.key(Topic::Target(robot)),
        keys.key(Topic::Control),
        keys.key(Topic::CoordinatorStats),
        keys.key(Topic::RobotInfo(robot)),
        marker_key,
    ] {
        subscriptions.push(bus::subscribe_into(&session, &key, &inbox, &counters, Some).await?);
    }
    let mut agent = Agent::new(robot, cfg.clone());
    #[expect(
        clippy::cast_possible_truncation,
        reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
    )]
    let mut sensor_range_m = cfg.sensor_range_max_m as f32;
    // The robot's run id as last announced: a new one means it restarted (a new
    // simulation, a power cycle), and what this agent remembers of it is void.
    let mut robot_run: Option<u64> = robot_info.as_ref().map(|i| i.run_id);
    let run_id = bus::new_run_id();
    let mut exploration = ExplorationState::Running;
    let mut latest = protocol::Timestamp::default();
    let mut map_version = 0;
    let mut stats_timer =
        tokio::time::interval(Duration::from_secs_f64(cfg.stats_period_s.max(0.05)));
    tracing::info!(%robot, root = keys.root(), "agent up");
    loop {
        tokio::select! {
            m = inbox.pop() => {
                let Some(topic) = keys.parse(&m.key) else { continue };
                let key = m.key.as_str();
                match topic {
                    Topic::Scan(_) => {
                        let scan = match m.decode::<Scan>() {
                            Ok(s) => s,
                            Err(r) => { counters.reject(key, &r); continue; }
                        };
                        match agent.on_scan(&scan) {
                            Ok(local) => {
                                counters.accepted(m.len());
                                latest = latest.max(scan.stamp);
                                // Counted and retried a few times; the coordinator plans
                                // without a map that never came (its scan wait), so a
                                // lasting failure stalls nothing.
                                for attempt in 1..=3 {
                                    if bus::publish(&session, &local_key, &local.wire, &counters, Delivery::Droppable).await {
                                        break;
                                    }
                                    tracing::warn!(attempt, seq = scan.seq, "local map not published; retrying");
                                    tokio::time::sleep(Duration::from_millis(100)).await;
                                }
                            }
                            Err(r) => counters.reject(key, &to_rejected(r)),
                        }
                    }
                    Topic::RobotPose(_) => {
                        match m.decode::<PoseEstimate>().and_then(|p| agent.on_pose(&p).map_err(to_rejected)) {
                            Ok(()) => counters.accepted(m.len()),
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    Topic::RobotStatus(_) => {
                        match m.decode::<RobotStatus>().and_then(|s| agent.on_status(&s).map_err(to_rejected)) {
                            Ok(out) => {
                                counters.accepted(m.len());
                                if let Some(plan) = out.resend {
                                    tracing::debug!(plan = plan.plan_id, "re-sending the unacknowledged path");
                                    bus::publish(&session, &path_key, &plan, &counters, Delivery::Droppable).await;
                                }
                                if let Some(report) = out.stalled {
                                    tracing::warn!(plan = ?report.plan_id, "robot stalled on its path: asking for a new plan");
                                    bus::publish(&session, &status_key, &report, &counters, Delivery::Droppable).await;
                                }
                            }
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    Topic::Target(_) => {
                        match m.decode::<TargetAssignment>().and_then(|t| agent.on_target(t).map_err(to_rejected)) {
                            Ok(forward) => {
                                counters.accepted(m.len());
                                if let Some(plan) = forward {
                                    bus::publish(&session, &path_key, &plan, &counters, Delivery::Droppable).await;
                                }
                            }
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    Topic::MarkerPose(..) => {
                        match m.decode::<protocol::MarkerPose>().and_then(|mk| agent.on_marker(&mk).map_err(to_rejected)) {
                            Ok(()) => counters.accepted(m.len()),
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    Topic::Control => match m.decode::<Control>() {
                        Ok(c) => { counters.accepted(m.len()); tracing::info!(?c, "control"); }
                        Err(r) => counters.reject(key, &r),
                    },
                    Topic::RobotInfo(_) => {
                        match m.decode::<NodeInfo>() {
                            Ok(info) if info.node != NodeRole::Robot(robot) => counters.reject(key, &Rejected {
                                reason: RejectReason::IdMismatch,
                                detail: format!("announcement of {:?} on robot {robot}'s key", info.node),
                            }),
                            Ok(info) => {
                                if robot_run.is_some_and(|r| r != info.run_id) {
                                    if !range_given {
                                        let range = NodeInfo::metres(info.sensor.range_max_m);
                                        if check_range(range).is_ok() {
                                            cfg.sensor_range_max_m = range;
                                            #[expect(clippy::cast_possible_truncation, reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative")]
                                            { sensor_range_m = range as f32; }
                                        }
                                    }
                                    tracing::info!(%robot, world = %info.world, range_max_m = cfg.sensor_range_max_m, "the robot restarted (new run id): starting over with it");
                                    agent = Agent::new(robot, cfg.clone());
                                    robot_info = None;
                                }
                                robot_run = Some(info.run_id);
                                let ours = own_info(robot, run_id, sensor_range_m, None);
                                let wrong = ours.disagreements(&info);
                                if wrong.is_empty() {
                                    counters.accepted(m.len());
                                    robot_info = Some(info);
                                } else {
                                    counters.reject(key, &Rejected {
                                        reason: RejectReason::ConfigMismatch,
                                        detail: format!("the robot announces other settings ({}; ours first): start the agent with the robot's --range-max-m, or without it to take the robot's", wrong.join(", ")),
                                    });
                                }
                            }
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    Topic::CoordinatorStats => {
                        // The coordinator's state, repeated in our stats; garbage here is
                        // counted too.
                        match m.decode::<NodeStats>() {
                            Ok(s) => { exploration = s.exploration; map_version = s.map_version; }
                            Err(r) => counters.reject(key, &r),
                        }
                    }
                    _ => {}
                }
            }
            _ = stats_timer.tick() => {
                let (accepted, bytes_in, published, bytes_out) = counters.traffic();
                let stats = NodeStats {
                    node: NodeRole::Agent(robot),
                    stamp: latest,
                    processed_until: latest,
                    map_version,
                    accepted,
                    bytes_in,
                    published,
                    bytes_out,
                    rejected: counters.rejections(),
                    exploration,
                    last_plans: agent.plan().map(|p| protocol::PlanRef { robot, plan_id: p.plan_id }).into_iter().collect(),
                    decision_ms_p50: 0.0,
                    decision_ms_p95: 0.0,
                };
                bus::publish(&session, &stats_key, &stats, &counters, Delivery::Droppable).await;
                let info = own_info(robot, run_id, sensor_range_m, robot_info.as_ref());
                bus::publish(&session, &info_key, &info, &counters, Delivery::Droppable).await;
            }
            why = &mut shutdown => {
                tracing::info!("{why}: leaving (liveliness token released)");
                break;
            }
        }
    }
    Ok(())
}

/// The sensor range checked as the config file's `sensor_range_max_m` is (one rule).
fn check_range(range_max_m: f64) -> Result<()> {
    AgentConfig { sensor_range_max_m: range_max_m, ..AgentConfig::default() }
        .validate()
        .with_context(|| format!("--range-max-m {range_max_m}"))
}

/// This agent's announcement: its sensor, and the robot's size and world as the robot
/// announced them (unknown until it has).
fn own_info(
    robot: RobotId,
    run_id: u64,
    range_max_m: f32,
    robot_info: Option<&NodeInfo>,
) -> NodeInfo {
    NodeInfo {
        node: NodeRole::Agent(robot),
        run_id,
        world: robot_info.map(|i| i.world.clone()).unwrap_or_default(),
        sensor: SensorParams {
            range_min_m: robot_info.map_or(0.0, |i| i.sensor.range_min_m.min(range_max_m * 0.5)),
            range_max_m,
        },
        robot_radius_m: robot_info.map_or(0.0, |i| i.robot_radius_m),
        map_version: 0,
        map_area_m2: 0.0,
        exploration: ExplorationState::Running,
    }
}

/// Waits for the robot's first valid announcement on `robot/<id>/info`, saying every 10 s
/// what it waits for.
async fn robot_announcement(
    session: &zenoh::Session,
    keys: &KeySpace,
    robot: RobotId,
) -> Result<NodeInfo> {
    let (tx, rx) = std::sync::mpsc::sync_channel(16);
    let key = keys.key(Topic::RobotInfo(robot));
    let _sub = bus::subscribe(session, &key, move |m| {
        let _ = tx.try_send(m);
    })
    .await?;
    tracing::info!(%key, "waiting for the robot to announce its sensor (or pass --range-max-m)");
    let since = std::time::Instant::now();
    let mut told = since;
    loop {
        while let Ok(m) = rx.try_recv() {
            match m.decode::<NodeInfo>() {
                Ok(info) if info.node == NodeRole::Robot(robot) => return Ok(info),
                Ok(info) => {
                    tracing::warn!(node = ?info.node, "announcement on robot {robot}'s key ignored")
                }
                Err(r) => tracing::warn!(%key, "bad announcement ignored: {r}"),
            }
        }
        if told.elapsed() >= Duration::from_secs(10) {
            told = std::time::Instant::now();
            tracing::warn!(%key, waited_s = since.elapsed().as_secs(), "still no announcement from the robot: is it on this root? Give --range-max-m to start without it");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}
