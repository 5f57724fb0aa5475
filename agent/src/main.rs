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
use protocol::keys::Topic;
use protocol::{
    Control, ExplorationState, NodeRole, NodeStats, PoseEstimate, RobotId, RobotStatus, Scan,
    TargetAssignment,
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
    /// claiming more are refused).
    #[arg(long)]
    range_max_m: Option<f64>,
    #[command(flatten)]
    bus: BusArgs,
}

fn to_rejected(r: Rejection) -> Rejected {
    Rejected { reason: r.reason, detail: r.detail }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> Result<()> {
    bus::init_logging();
    let args = Args::parse();
    let cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            AgentFile::parse(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => AgentConfig::default(),
    };
    let cfg = AgentConfig {
        sensor_range_max_m: args.range_max_m.unwrap_or(cfg.sensor_range_max_m),
        ..cfg
    };
    if !(cfg.sensor_range_max_m.is_finite()
        && cfg.sensor_range_max_m > 0.0
        && cfg.sensor_range_max_m <= 100.0)
    {
        bail!(
            "--range-max-m / sensor_range_max_m must be in (0, 100] m, not {}",
            cfg.sensor_range_max_m
        );
    }
    let robot = RobotId(args.robot_id);
    let keys = args.bus.keys()?;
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
                "robot {robot} already has an agent (liveliness token {alive} is held): refusing to start a second one"
            );
        }
    }
    let _token =
        session.liveliness().declare_token(&alive).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let (local_key, path_key, stats_key) = (
        keys.key(Topic::LocalMap(robot)),
        keys.key(Topic::RobotPath(robot)),
        keys.key(Topic::AgentStats(robot)),
    );
    let status_key = keys.key(Topic::AgentStatus(robot));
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
        marker_key,
    ] {
        subscriptions.push(bus::subscribe_into(&session, &key, &inbox, &counters, Some).await?);
    }
    let mut agent = Agent::new(robot, cfg.clone());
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
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("interrupted: leaving (liveliness token released)");
                break;
            }
        }
    }
    Ok(())
}
