//! NBV planning: the whole exploration loop without the simulator, λ trade-off, gaps
//! narrower than the robot, symmetric junctions, blacklisting, RRT vs exact paths.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::geom::point_segment_distance;
use shared_map::metrics::{DEFAULT_FALSE_FREE_TOLERANCE_M, coverage};
use shared_map::nbv::{Blacklist, DoneReason, IdleRobot, NbvConfig, decide};
use shared_map::scan::{ScanConfig, local_region};
use shared_map::{MergeConfig, Point2, Pose2, SafeRegion, SimSensor, World, merge};

/// Two rooms (8 × 6 m) joined by a 0.9 m door in a 10 cm wall, with an island.
fn two_rooms() -> World {
    let p = Point2::new;
    World::new(
        vec![
            p(0.0, 0.0),
            p(4.0, 0.0),
            p(4.0, 2.5),
            p(4.1, 2.5),
            p(4.1, 0.0),
            p(8.0, 0.0),
            p(8.0, 6.0),
            p(4.1, 6.0),
            p(4.1, 3.4),
            p(4.0, 3.4),
            p(4.0, 6.0),
            p(0.0, 6.0),
        ],
        vec![rect(5.8, 3.8, 6.5, 4.4)],
    )
    .unwrap()
}

struct Run {
    global: SafeRegion,
    done: Option<DoneReason>,
    scans: usize,
    path_m: f64,
}

/// Scan → merge → decide → jump to the target, until the decision says done.
fn explore(world: &World, start: Pose2, cfg: &NbvConfig, seed: u64, max_scans: usize) -> Run {
    let index = world.wall_index();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut pose = start;
    let mut global = SafeRegion::empty();
    let mut run = Run { global: SafeRegion::empty(), done: None, scans: 0, path_m: 0.0 };
    for _ in 0..max_scans {
        let scan = world.simulate_scan(&index, pose, &SimSensor::default(), &mut rng);
        run.scans += 1;
        let local = local_region(&scan, &ScanConfig::default()).unwrap();
        global = merge(&global, &local.region, &MergeConfig::default()).region;
        let decision = decide(
            &global,
            &[IdleRobot { id: 0, position: pose.position }],
            &[],
            &Blacklist::default(),
            0.0,
            cfg,
            &mut rng,
        );
        if let Some(done) = decision.done {
            if std::env::var("NBV_DEBUG").is_ok() {
                let mut o = String::new();
                for (a, b, _) in world.walls() {
                    o += &format!("W {} {} {} {}\n", a.x, a.y, b.x, b.y);
                }
                for e in global.edges() {
                    o += &format!(
                        "{} {} {} {} {}\n",
                        if e.label.is_free() { "F" } else { "S" },
                        e.a.x,
                        e.a.y,
                        e.b.x,
                        e.b.y
                    );
                }
                o += &format!("P {} {}\n", pose.position.x, pose.position.y);
                for piece in shared_map::reachable::eroded(&global, cfg.clearance_m()) {
                    for (a, b) in piece.segments() {
                        o += &format!("R {} {} {} {}\n", a.x, a.y, b.x, b.y);
                    }
                }
                std::fs::write("/tmp/map_edges.txt", o).unwrap();
                eprintln!("done with {} candidates", decision.candidates.len());
            }
            run.done = Some(done);
            break;
        }
        let a = &decision.assignments[0];
        // Every move keeps the robot's radius away from the *true* walls.
        for w in a.path.waypoints.windows(2) {
            for (p, q, _) in world.walls() {
                for s in [w[0], w[1], (w[0] + w[1]) * 0.5] {
                    assert!(
                        point_segment_distance(s, p, q) >= cfg.robot_radius_m,
                        "path point {s:?} hits a wall"
                    );
                }
            }
            assert!(world.is_free(w[0]) && world.is_free(w[1]));
        }
        run.path_m += a.path.length_m;
        pose = Pose2 { position: a.target, heading_rad: pose.heading_rad + 0.7 };
    }
    run.global = global;
    run
}

#[test]
fn exploring_rooms_with_an_island_reaches_full_coverage_before_complete() {
    let world = two_rooms();
    let run = explore(&world, Pose2::new(1.0, 1.0, 0.0), &NbvConfig::default(), 1, 120);
    let cov = coverage(&world, &run.global, DEFAULT_FALSE_FREE_TOLERANCE_M);
    eprintln!(
        "scans {} path {:.1} m done {:?} coverage {:?} vertices {}",
        run.scans,
        run.path_m,
        run.done,
        cov,
        run.global.vertex_count()
    );
    assert!(matches!(run.done, Some(DoneReason::Complete { .. })), "{:?}", run.done);
    assert!(cov.coverage >= 0.99, "{cov:?}");
    assert!(cov.false_free_m2 <= 1e-3, "{cov:?}");
}
