//! The next best view: one scan of an L-shaped corridor, then the decision for one idle
//! robot — where to scan next, what it is expected to reveal, and the path there.
//!
//! `cargo run --example plan_one_view`
#![allow(clippy::print_stdout)]

use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::merge::{MergeConfig, merge};
use shared_map::nbv::{Blacklist, NbvConfig, decide};
use shared_map::robots::IdleRobot;
use shared_map::scan::{ScanConfig, local_region};
use shared_map::world::{SimSensor, World};
use shared_map::{Point2, Pose2, SafeRegion};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // An L: 4 m east along y ∈ [0, 1], then 3 m north along x ∈ [3, 4].
    let corridor = [(0.0, 0.0), (4.0, 0.0), (4.0, 4.0), (3.0, 4.0), (3.0, 1.0), (0.0, 1.0)];
    let world = World::new(corridor.iter().map(|&(x, y)| Point2::new(x, y)).collect(), vec![])?;
    let mut rng = StdRng::seed_from_u64(7);
    let start = Pose2::new(0.5, 0.5, 0.0);
    let scan = world.simulate_scan(&world.wall_index(), start, &SimSensor::default(), &mut rng);
    let local = local_region(&scan, &ScanConfig::default())?;
    let map = merge(&SafeRegion::empty(), &local.region, &MergeConfig::default()).region;
    println!(
        "after one scan at (0.5, 0.5): {:.2} m² known, {:.2} m of free edge to explore",
        map.area(),
        map.free_edge_length()
    );

    // g(q) = A(q)·e^(−λ·L(q)): the area a view may reveal (unknown space counted as open,
    // so an upper bound), discounted by the length of the path to it.
    let cfg = NbvConfig::default();
    let robot = IdleRobot { id: 0, position: start.position };
    let decision = decide(&map, &[robot], &[], &Blacklist::default(), 0.0, &cfg, &mut rng);
    println!("{} candidate views considered", decision.candidates.len());
    match decision.assignments.first() {
        Some(a) => {
            println!(
                "robot {} goes to ({:.2}, {:.2}): A(q) {:.2} m² after {:.2} m of path",
                a.robot, a.target.x, a.target.y, a.gain_m2, a.path.length_m
            );
            for p in &a.path.waypoints {
                println!("  waypoint ({:.2}, {:.2})", p.x, p.y);
            }
        }
        None => println!("no view: {:?}", decision.done),
    }
    Ok(())
}
