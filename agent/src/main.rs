//! `agent`: one robot's agent as a Zenoh process.
//!
//! Subscribes to its robot's scans, pose estimates and status and to the coordinator's
//! targets; publishes local maps, forwards paths to the robot (again while the robot has
//! not acknowledged them), declares the liveliness token `agent/<robot>/alive` the
//! coordinator watches, and publishes its counters on `agent/<robot>/stats`. Bad input is
//! logged with its key and reason, counted, and dropped.

use agent::{Agent, AgentConfig, AgentFile, Rejection};
use anyhow::{Context, Result, bail};
use bus::{BusArgs, Counters, Rejected};
use clap::Parser;
use protocol::keys::Topic;
use protocol::{
    Control, ExplorationState, NodeRole, NodeStats, PoseEstimate, RobotId, RobotStatus, Scan,
    TargetAssignment,
};
use std::path::PathBuf;
use std::time::Duration;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "fleet agent: one robot's scans to local maps, the coordinator's paths to the robot"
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
    let sub = |topic: Topic| {
        let key = keys.key(topic);
        let session = session.clone();
        async move { session.declare_subscriber(key).await.map_err(|e| anyhow::anyhow!("{e}")) }
    };
    let scans = sub(Topic::Scan(robot)).await?;
    let poses = sub(Topic::RobotPose(robot)).await?;
    let statuses = sub(Topic::RobotStatus(robot)).await?;
    let targets = sub(Topic::Target(robot)).await?;
    let controls = sub(Topic::Control).await?;
    let marker_key =
        keys.marker_from_any_camera(protocol::MarkerId(args.marker_id.unwrap_or(robot.0)));
    let markers =
        session.declare_subscriber(marker_key).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    let stats_sub = sub(Topic::CoordinatorStats).await?;
    let (local_key, path_key, stats_key) = (
        keys.key(Topic::LocalMap(robot)),
        keys.key(Topic::RobotPath(robot)),
        keys.key(Topic::AgentStats(robot)),
    );
    let status_key = keys.key(Topic::AgentStatus(robot));
    let counters = Counters::default();
    let mut agent = Agent::new(robot, cfg.clone());
    let mut exploration = ExplorationState::Running;
    let mut latest = protocol::Timestamp::default();
    let mut map_version = 0;
    let mut stats_timer =
        tokio::time::interval(Duration::from_secs_f64(cfg.stats_period_s.max(0.05)));
    tracing::info!(%robot, root = keys.root(), "agent up");
    loop {
        tokio::select! {
            Ok(sample) = scans.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                let scan = match bus::decode::<Scan>(&bytes) {
                    Ok(s) => s,
                    Err(r) => { counters.reject(&key, &r); continue; }
                };
                match agent.on_scan(&scan) {
                    Ok(local) => {
                        counters.accepted(bytes.len());
                        latest = latest.max(scan.stamp);
                        bus::put(&session, &local_key, &local.wire, &counters).await?;
                    }
                    Err(r) => counters.reject(&key, &to_rejected(r)),
                }
            }
            Ok(sample) = poses.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match bus::decode::<PoseEstimate>(&bytes).and_then(|p| agent.on_pose(&p).map_err(to_rejected)) {
                    Ok(()) => counters.accepted(bytes.len()),
                    Err(r) => counters.reject(&key, &r),
                }
            }
            Ok(sample) = statuses.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match bus::decode::<RobotStatus>(&bytes).and_then(|s| agent.on_status(&s).map_err(to_rejected)) {
                    Ok(out) => {
                        counters.accepted(bytes.len());
                        if let Some(plan) = out.resend {
                            tracing::debug!(plan = plan.plan_id, "re-sending the unacknowledged path");
                            bus::put(&session, &path_key, &plan, &counters).await?;
                        }
                        if let Some(report) = out.stalled {
                            tracing::warn!(plan = ?report.plan_id, "robot stalled on its path: asking for a new plan");
                            bus::put(&session, &status_key, &report, &counters).await?;
                        }
                    }
                    Err(r) => counters.reject(&key, &r),
                }
            }
            Ok(sample) = targets.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match bus::decode::<TargetAssignment>(&bytes).and_then(|t| agent.on_target(t).map_err(to_rejected)) {
                    Ok(forward) => {
                        counters.accepted(bytes.len());
                        if let Some(plan) = forward {
                            bus::put(&session, &path_key, &plan, &counters).await?;
                        }
                    }
                    Err(r) => counters.reject(&key, &r),
                }
            }
            Ok(sample) = markers.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match bus::decode::<protocol::MarkerPose>(&bytes).and_then(|m| agent.on_marker(&m).map_err(to_rejected)) {
                    Ok(()) => counters.accepted(bytes.len()),
                    Err(r) => counters.reject(&key, &r),
                }
            }
            Ok(sample) = controls.recv_async() => {
                let key = sample.key_expr().as_str().to_string();
                let bytes = sample.payload().to_bytes();
                match bus::decode::<Control>(&bytes) {
                    Ok(c) => { counters.accepted(bytes.len()); tracing::info!(?c, "control"); }
                    Err(r) => counters.reject(&key, &r),
                }
            }
            Ok(sample) = stats_sub.recv_async() => {
                let bytes = sample.payload().to_bytes();
                // The coordinator's state, repeated in our stats; garbage here is counted too.
                match bus::decode::<NodeStats>(&bytes) {
                    Ok(s) => { exploration = s.exploration; map_version = s.map_version; }
                    Err(r) => counters.reject(sample.key_expr().as_str(), &r),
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
                bus::put_latest(&session, &stats_key, &stats, &counters).await?;
            }
            _ = tokio::signal::ctrl_c() => {
                tracing::info!("interrupted: leaving (liveliness token released)");
                break;
            }
        }
    }
    Ok(())
}
