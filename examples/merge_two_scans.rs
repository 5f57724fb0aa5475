//! The smallest use of the geometry: two simulated scans of a room with a pillar become
//! local safe regions, and the second is merged into the first.
//!
//! `cargo run --example merge_two_scans`
//!
//! Every number is in metres (m² for areas), map frame: X east, Y north, headings from X,
//! counter-clockwise.
#![allow(clippy::print_stdout)]

use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::merge::{MergeConfig, merge};
use shared_map::metrics::{DEFAULT_FALSE_FREE_TOLERANCE_M, coverage};
use shared_map::scan::{ScanConfig, local_region};
use shared_map::world::{SimSensor, World};
use shared_map::{Point2, Pose2, SafeRegion};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Ground truth: a 5 × 3 m room with a 0.4 m pillar (the robots never see this).
    let room = vec![
        Point2::new(0.0, 0.0),
        Point2::new(5.0, 0.0),
        Point2::new(5.0, 3.0),
        Point2::new(0.0, 3.0),
    ];
    let pillar = World::round_island(Point2::new(2.5, 1.5), 0.4, 12);
    let world = World::new(room, vec![pillar])?;
    let walls = world.wall_index();
    // The seed's ranger: 180 bearings × 5 samples, 2 m range, VL53L0X noise. Seeded: the
    // same run every time.
    let sensor = SimSensor::default();
    let mut rng = StdRng::seed_from_u64(1);

    let mut map = SafeRegion::empty();
    for pose in [Pose2::new(1.0, 1.5, 0.0), Pose2::new(4.0, 1.0, 0.0)] {
        let scan = world.simulate_scan(&walls, pose, &sensor, &mut rng);
        // Solid edges where walls were seen, free edges where the view ended.
        let local = local_region(&scan, &ScanConfig::default())?;
        map = merge(&map, &local.region, &MergeConfig::default()).region;
        let c = coverage(&world, &map, DEFAULT_FALSE_FREE_TOLERANCE_M);
        println!(
            "scan at ({:.1}, {:.1}): local {:.2} m², map {:.2} m² = {:.1} % of the room, \
             walls {:.2} m, free edge {:.2} m, false-free {:.4} m²",
            pose.position.x,
            pose.position.y,
            local.region.area(),
            map.area(),
            100.0 * c.coverage,
            map.solid_edge_length(),
            map.free_edge_length(),
            c.false_free_m2
        );
    }
    Ok(())
}
