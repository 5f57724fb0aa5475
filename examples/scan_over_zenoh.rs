//! One robot's side of the bus: publish a pose and a scan on the fleet's keys, receive the
//! global map the agent and the coordinator make of it.
//!
//! Start a coordinator and robot 0's agent first (settings given, so nobody waits for a
//! robot's announcement), then this:
//!
//! ```text
//! coordinator run --listen tcp/127.0.0.1:7450 --no-multicast --range-max-m 2 --robot-radius-m 0.08 --no-record
//! agent --robot-id 0 --connect tcp/127.0.0.1:7450 --no-multicast --range-max-m 2
//! cargo run --example scan_over_zenoh -- --connect tcp/127.0.0.1:7450 --no-multicast
//! ```
//!
//! It prints the map's version and area and exits 0 once a map holding its scan (the spot
//! it scanned from) arrives,
//! or exits 1 after `--timeout-s`.
#![allow(clippy::print_stdout)]

use clap::Parser;
use protocol::keys::Topic;
use protocol::map_delta::{Followed, MapFollower};
use protocol::{PoseCovariance, PoseEstimate, PoseSource, RobotId, Timestamp, codec};
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::world::{SimSensor, World};
use shared_map::{Point2, Pose2};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Cli {
    #[command(flatten)]
    bus: bus::BusArgs,
    /// Give up after this long without a map, seconds.
    #[arg(long, default_value_t = 30.0)]
    timeout_s: f64,
}

#[tokio::main(flavor = "multi_thread", worker_threads = 1)]
async fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cli = Cli::parse();
    let keys = cli.bus.keys()?;
    let session = cli.bus.open().await?;
    let robot = RobotId(0);

    // Every map the coordinator publishes: a keyframe, or a delta on the version before,
    // followed (and checked like any network input) as a viewer would. A delta on a base
    // we missed is a gap: the coordinator's queryable serves the latest keyframe.
    let (maps, received) = mpsc::channel();
    let mut follower = MapFollower::default();
    let _sub = bus::subscribe(&session, &keys.key(Topic::GlobalMap), move |input| {
        let _ = maps.send(input.payload);
    })
    .await?;

    // The robot stands in a 4 × 3 m room and turns once: a simulated scan, converted to
    // the wire at the seam (millimetres, f32) as a robot's firmware would send it.
    let world = World::rectangle(Point2::new(0.0, 0.0), Point2::new(4.0, 3.0));
    let pose = Pose2::new(1.5, 1.5, 0.0);
    let mut rng = StdRng::seed_from_u64(1);
    let scan = world.simulate_scan(&world.wall_index(), pose, &SimSensor::default(), &mut rng);

    let deadline = Instant::now() + Duration::from_secs_f64(cli.timeout_s);
    let mut robot_clock_s = 1.0;
    while Instant::now() < deadline {
        // The agent takes a scan only from a robot whose pose it has heard (forged scans
        // come without one), and only scans stamped near that pose. Both are sent again
        // until the map comes back: the first puts may go out before the peers have met.
        let stamp = Timestamp::from_secs_f64(robot_clock_s);
        let estimate = PoseEstimate {
            robot,
            stamp,
            pose: map_wire::pose_to_wire(pose),
            covariance: PoseCovariance([0.0; 6]),
            source: PoseSource::Camera,
        };
        session.put(keys.key(Topic::RobotPose(robot)), codec::encode(&estimate)?).await?;
        let wire = map_wire::scan_to_wire(robot, 1, 0, stamp, &scan);
        session.put(keys.key(Topic::Scan(robot)), codec::encode(&wire)?).await?;
        robot_clock_s += 0.5;
        let wait_until = Instant::now() + Duration::from_millis(500);
        while let Ok(payload) =
            received.recv_timeout(wait_until.saturating_duration_since(Instant::now()))
        {
            let followed = follower.accept(&payload);
            if matches!(followed, Ok(Followed::Gap { .. }))
                || followed.is_err_and(|e| e.needs_keyframe())
            {
                let key = keys.key(Topic::GlobalMap);
                for reply in bus::get_all(&session, &key, Duration::from_secs(3)).await? {
                    let _ = follower.resync(&reply);
                }
            }
            let Some(map) = follower.map() else { continue };
            let region = map_wire::region_from_wire(&map.polygons)?;
            // Ours once it holds the spot the robot scanned from (a map of an earlier run
            // elsewhere is not the answer to this scan).
            if region.contains(pose.position) {
                println!(
                    "global map v{}: {:.2} m² known ({:.2} m² of the room), {:.2} m of free edge",
                    map.version,
                    region.area(),
                    world.free_area(),
                    region.free_edge_length()
                );
                return Ok(());
            }
        }
    }
    Err(format!("no map with the scan in it within {} s", cli.timeout_s).into())
}
