//! Thin obstacles (table legs, partitions) against the local region and the merge: what a
//! scan hits stays out of the map.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::scan::{BearingKind, ScanConfig, local_region};
use shared_map::scan::{BearingReadings, RangeReading, ScanInput};
use shared_map::{
    EdgeLabel, MergeConfig, Point2, Polygon, Pose2, Ring, SafeRegion, SimSensor, World, merge,
};

/// A 12-gon of diameter `d_m` around (`x`, `y`).
fn pole(x: f64, y: f64, d_m: f64) -> Vec<Point2> {
    World::round_island(Point2::new(x, y), d_m, 12)
}

/// A 6 × 4 m room with poles of 3, 3, 5, 8 and 3 cm and partitions of 3 and 5 cm.
fn furnished() -> World {
    World::new(
        rect(0.0, 0.0, 6.0, 4.0),
        vec![
            pole(1.5, 1.0, 0.03),
            pole(2.5, 3.0, 0.03),
            pole(4.0, 1.2, 0.05),
            pole(4.8, 2.8, 0.08),
            pole(3.2, 2.0, 0.03),
            rect(1.0, 2.6, 2.2, 2.63),
            rect(4.5, 0.6, 4.55, 1.8),
        ],
    )
    .unwrap()
}

fn centre(ring: &[Point2]) -> Point2 {
    ring.iter().fold(Point2::new(0.0, 0.0), |a, &p| a + p) * (1.0 / ring.len() as f64)
}

fn distance_to(ring: &[Point2], p: Point2) -> f64 {
    (0..ring.len())
        .map(|k| shared_map::geom::point_segment_distance(p, ring[k], ring[(k + 1) % ring.len()]))
        .fold(f64::INFINITY, f64::min)
}

struct Outcome {
    /// Obstacles hit precisely at least once whose centre is free in the final map.
    erased_at_end: Vec<usize>,
    /// Merges after which a pole already hit precisely (its centre outside the map then)
    /// had its centre inside the map again.
    poles_re_erased: usize,
}

/// `scans` seeded scans from random poses, merged in order.
fn explore(world: &World, seed: u64, scans: usize, merge_cfg: &MergeConfig) -> Outcome {
    let index = world.wall_index();
    let sensor = SimSensor::default();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut global = SafeRegion::empty();
    let mut hit = vec![false; world.islands.len()];
    let mut ever_hit = vec![false; world.islands.len()];
    let mut poles_re_erased = 0;
    for pose in random_poses(world, seed, scans, 0.15) {
        let scan = world.simulate_scan(&index, pose, &sensor, &mut rng);
        let local = local_region(&scan, &ScanConfig::default()).unwrap();
        let out = merge(&global, &local.region, merge_cfg);
        global = out.region;
        for (i, island) in world.islands.iter().enumerate() {
            let free = global.contains(centre(island));
            let is_pole = world.islands[i].len() == 12;
            poles_re_erased += usize::from(is_pole && hit[i] && free);
            // A precise reading: within 1.2 m its 3σ is inside the 5 cm tolerance, so
            // the scan uses it as measured (and a single hit keeps a wall).
            let seen = local.points.iter().any(|m| {
                m.kind == BearingKind::Hit
                    && distance_to(island, m.point) < 0.02
                    && m.point.distance(pose.position) < 1.2
            });
            hit[i] |= seen && !free;
            ever_hit[i] |= seen;
        }
    }
    let erased_at_end = (0..world.islands.len())
        .filter(|&i| ever_hit[i] && global.contains(centre(&world.islands[i])))
        .collect();
    Outcome { erased_at_end, poles_re_erased }
}

/// Poles of 3–8 cm and partitions of 3 and 5 cm, 60 scans from random poses, 8 seeds: at
/// the end no obstacle that a precise reading (within 1.2 m) ever hit has its centre free,
/// and no pole so hit is ever free again after that merge.
/// (Partitions thinner than twice the 5 cm false-free tolerance may be entered by up to the
/// tolerance on the way, by design: see the scan module.) Switching the carving of missed
/// obstacles off makes it fail: far scans pass poles between two rays.
#[test]
fn thin_obstacles_that_were_hit_stay_out_of_the_map() {
    let world = furnished();
    for seed in 0..8 {
        let o = explore(&world, seed, 60, &MergeConfig::default());
        assert!(o.erased_at_end.is_empty(), "seed {seed}: obstacles {:?} erased", o.erased_at_end);
        assert_eq!(o.poles_re_erased, 0, "seed {seed}: a pole seen once was erased later");
    }
}

#[test]
fn without_carving_poles_between_rays_are_lost() {
    let world = furnished();
    let no_carve = MergeConfig { carve_clearance_m: 0.0, ..MergeConfig::default() };
    let lost: usize =
        (0..8).map(|seed| explore(&world, seed, 60, &no_carve).erased_at_end.len()).sum();
    assert!(lost > 0, "the carving test above would not notice carving switched off");
}

/// One noise-free scan of `world` from `pose`, 180 bearings × 5 samples.
fn clean_scan(world: &World, pose: Pose2) -> shared_map::scan::LocalRegion {
    let sensor = SimSensor {
        noise: shared_map::RangeNoise { table: vec![(0.0, 0.0)] },
        ..SimSensor::default()
    };
    let scan =
        world.simulate_scan(&world.wall_index(), pose, &sensor, &mut StdRng::seed_from_u64(1));
    local_region(&scan, &ScanConfig::default()).unwrap()
}

#[test]
fn a_pole_hit_by_one_ray_keeps_a_wall_and_its_place() {
    // 3 cm at 1 m: one bearing of 180 hits it, its neighbours pass on to the far wall.
    let world = World::new(rect(0.0, 0.0, 4.0, 4.0), vec![pole(2.0, 2.0, 0.03)]).unwrap();
    let local = clean_scan(&world, Pose2::new(1.0, 2.0, 0.0));
    let hits = local
        .points
        .iter()
        .filter(|m| m.kind == BearingKind::Hit && m.point.distance(Point2::new(2.0, 2.0)) < 0.03);
    assert_eq!(hits.count(), 1, "the test needs a single-hit pole");
    assert!(!local.region.contains(Point2::new(2.0, 2.0)), "the scan claims the pole as free");
    let wall_at_pole = local
        .region
        .edges()
        .any(|e| e.label.is_solid() && ((e.a + e.b) * 0.5).distance(Point2::new(2.0, 2.0)) < 0.03);
    assert!(
        wall_at_pole,
        "a single hit left no wall: a merge could make the pole an all-free hole"
    );
    // Nor any of it off the ray (1 cm to either side), nor the wedge past it.
    for side in [-1.0, 1.0] {
        let in_pole = Point2::new(1.0, 2.0) + Point2::from_polar(1.0, side * 0.6f64.to_radians());
        assert!(!local.region.contains(in_pole), "the scan claims {in_pole:?} of the pole");
        let beside = Point2::new(1.0, 2.0) + Point2::from_polar(1.02, side * 1.5f64.to_radians());
        assert!(!local.region.contains(beside), "the chord past the pole claims {beside:?}");
    }
}

#[test]
fn a_pole_just_in_front_of_a_wall_is_a_step_not_a_wall() {
    // A 3 cm pole 8 cm in front of a wall: the hits on pole and wall are closer than the
    // group gap, but the edge between them runs almost along the ray.
    let world = World::new(rect(0.0, 0.0, 3.1, 4.0), vec![pole(3.0, 2.0, 0.03)]).unwrap();
    let local = clean_scan(&world, Pose2::new(2.0, 2.0, 0.0));
    assert!(!local.region.contains(Point2::new(3.0, 2.0)));
    for side in [-1.0, 1.0] {
        let in_pole = Point2::new(2.0, 2.0) + Point2::from_polar(1.0, side * 0.6f64.to_radians());
        assert!(
            !local.region.contains(in_pole),
            "the wall edge across the pole claims {in_pole:?}"
        );
    }
}

fn free_ring(points: Vec<Point2>) -> Ring {
    let n = points.len();
    Ring::new(points, vec![EdgeLabel::Free; n]).unwrap()
}

/// A polygon of free edges; `holes` are given counter-clockwise and turned here.
fn free_polygon(outer: Vec<Point2>, holes: Vec<Vec<Point2>>) -> Polygon {
    let holes = holes
        .into_iter()
        .map(|mut h| {
            h.reverse();
            free_ring(h)
        })
        .collect();
    Polygon { outer: free_ring(outer), holes }
}

#[test]
fn a_round_unexplored_hole_stays_and_a_crack_is_closed() {
    // A map with two all-free holes: a 6 cm square (a pole could stand there) and a
    // 4 mm × 40 cm crack. Merging any scan nearby closes the crack only.
    let square = rect(1.0, 1.0, 1.06, 1.06);
    let crack = rect(2.0, 1.0, 2.4, 1.004);
    let global =
        SafeRegion::new(vec![free_polygon(rect(0.0, 0.0, 3.0, 2.0), vec![square, crack])]).unwrap();
    let local = SafeRegion::new(vec![free_polygon(rect(0.2, 0.2, 0.6, 0.6), vec![])]).unwrap();
    let merged = merge(&global, &local, &MergeConfig::default()).region;
    assert!(!merged.contains(Point2::new(1.03, 1.03)), "the small round hole was filled");
    assert!(merged.contains(Point2::new(2.2, 1.002)), "the crack was not closed");
}

#[test]
fn nested_holes_and_overlapping_polygons_are_invalid() {
    let (hole, inner) = (rect(1.0, 1.0, 3.0, 3.0), rect(1.5, 1.5, 2.5, 2.5));
    let room = || rect(0.0, 0.0, 4.0, 4.0);
    let nested = SafeRegion::new(vec![free_polygon(room(), vec![hole.clone(), inner.clone()])]);
    assert!(matches!(nested, Err(shared_map::RegionError::NestedHoles(0))), "{nested:?}");
    let overlap = SafeRegion::new(vec![
        free_polygon(room(), vec![]),
        free_polygon(rect(1.0, 1.0, 2.0, 2.0), vec![]),
    ]);
    assert!(matches!(overlap, Err(shared_map::RegionError::Overlap(0, 1))), "{overlap:?}");
    // An island inside a hole is a polygon of its own: valid.
    let island =
        SafeRegion::new(vec![free_polygon(room(), vec![hole]), free_polygon(inner, vec![])]);
    assert!(island.is_ok(), "{island:?}");
}

#[test]
fn a_scan_with_one_close_reading_claims_no_more_than_its_ranges() {
    // Synthetic: 1.5 m everywhere, one bearing at 0.5 m (an object of unknown width).
    let bearings = (0..180)
        .map(|k| BearingReadings {
            bearing_rad: f64::from(k) * 2f64.to_radians(),
            samples: vec![RangeReading::Range(if k == 45 { 0.5 } else { 1.5 }); 5],
        })
        .collect();
    let scan = ScanInput {
        pose: Pose2::new(0.0, 0.0, 0.0),
        range_min_m: 0.03,
        range_max_m: 2.0,
        bearings,
    };
    let local = local_region(&scan, &ScanConfig::default()).unwrap();
    // Between bearing 45 (90°) and its neighbours, nothing beyond 0.5 m is claimed.
    for deg in [88.5, 89.5, 90.5, 91.5] {
        let p = Point2::from_polar(0.55, f64::to_radians(deg));
        assert!(!local.region.contains(p), "{deg}° at 0.55 m is claimed");
    }
    assert!(local.region.contains(Point2::from_polar(1.3, f64::to_radians(80.0))));
}

#[test]
fn a_comb_with_an_island_in_every_notch_is_valid_and_one_more_inside_it_is_not() {
    // Network input: thousands of islands next to one long ring (cost follows the edges
    // near each probe; `cargo bench -p shared-map -- validate` has the figure).
    let comb = comb_with_islands(300);
    assert_eq!(comb.polygons().len(), 301);
    let mut polygons = comb.polygons().to_vec();
    // An island inside a tooth (the comb's own free area) overlaps it.
    polygons.push(Polygon {
        outer: Ring::uniform(rect(0.2, 0.2, 0.4, 0.4), EdgeLabel::Free).unwrap(),
        holes: vec![],
    });
    let err = SafeRegion::new(polygons).unwrap_err();
    assert!(matches!(err, shared_map::RegionError::Overlap(0, 301)), "{err:?}");
}

#[test]
fn a_step_steeper_than_any_wall_reading_is_not_joined_into_one_wall() {
    // A block whose top face lies just below the robot's 0° ray, with the room's wall 12 cm
    // behind its front face: the last hit on the block's front and the first on the far
    // wall are closer than the group gap, and the edge between them runs 85° off the ray.
    // Joined as one wall, that edge would cut the block's corner.
    let world = World::new(rect(0.0, 0.0, 1.42, 4.0), vec![rect(1.3, 1.0, 1.4, 1.998)]).unwrap();
    let corner = [Point2::new(1.33, 1.995), Point2::new(1.36, 1.996)];
    let region = |cfg: &ScanConfig| {
        let sensor = SimSensor {
            noise: shared_map::RangeNoise { table: vec![(0.0, 0.0)] },
            ..SimSensor::default()
        };
        let scan = world.simulate_scan(
            &world.wall_index(),
            Pose2::new(1.0, 2.0, 0.0),
            &sensor,
            &mut StdRng::seed_from_u64(1),
        );
        local_region(&scan, cfg).unwrap().region
    };
    let with_rule = region(&ScanConfig::default());
    for p in corner {
        assert!(!with_rule.contains(p), "the block's corner {p:?} is claimed");
    }
    // The rule is what keeps it: with it off the corner is claimed.
    let without = region(&ScanConfig {
        max_wall_incidence_rad: 89.9f64.to_radians(),
        ..ScanConfig::default()
    });
    assert!(corner.iter().any(|&p| without.contains(p)), "the test does not exercise the rule");
}
