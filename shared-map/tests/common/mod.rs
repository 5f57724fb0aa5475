//! Test support: seeded worlds, poses and scans.
#![allow(dead_code, clippy::unwrap_used)]

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use shared_map::geom::point_segment_distance;
use shared_map::scan::{ScanConfig, local_region};
use shared_map::{MergeConfig, Point2, Pose2, SafeRegion, SimSensor, World, merge};

pub fn rect(x0: f64, y0: f64, x1: f64, y1: f64) -> Vec<Point2> {
    vec![Point2::new(x0, y0), Point2::new(x1, y0), Point2::new(x1, y1), Point2::new(x0, y1)]
}

/// A rectangular room of `w × h` with up to `islands` rectangular islands, kept ≥ 0.7 m
/// from the walls and from each other so a robot fits everywhere.
pub fn random_world(seed: u64, w: f64, h: f64, islands: usize) -> World {
    let mut rng = StdRng::seed_from_u64(seed);
    let mut boxes: Vec<(f64, f64, f64, f64)> = Vec::new();
    for _ in 0..islands * 20 {
        if boxes.len() == islands {
            break;
        }
        let (bw, bh) = (rng.random_range(0.25..0.9), rng.random_range(0.25..0.9));
        let x0 = rng.random_range(0.7..(w - 0.7 - bw).max(0.71));
        let y0 = rng.random_range(0.7..(h - 0.7 - bh).max(0.71));
        let (x1, y1) = (x0 + bw, y0 + bh);
        if x1 > w - 0.7 || y1 > h - 0.7 {
            continue;
        }
        if boxes.iter().any(|&(a0, b0, a1, b1)| {
            x0 < a1 + 0.7 && a0 < x1 + 0.7 && y0 < b1 + 0.7 && b0 < y1 + 0.7
        }) {
            continue;
        }
        boxes.push((x0, y0, x1, y1));
    }
    World::new(rect(0.0, 0.0, w, h), boxes.iter().map(|&(a, b, c, d)| rect(a, b, c, d)).collect())
        .unwrap()
}

pub fn wall_clearance(world: &World, p: Point2) -> f64 {
    world.walls().map(|(a, b, _)| point_segment_distance(p, a, b)).fold(f64::INFINITY, f64::min)
}

/// Free points with at least `clearance` to every wall on a grid of `spacing`.
pub fn grid_poses(world: &World, spacing: f64, clearance: f64) -> Vec<Pose2> {
    let xs = world.outer.iter().map(|p| p.x);
    let ys = world.outer.iter().map(|p| p.y);
    let (x0, x1) = (xs.clone().fold(f64::INFINITY, f64::min), xs.fold(f64::NEG_INFINITY, f64::max));
    let (y0, y1) = (ys.clone().fold(f64::INFINITY, f64::min), ys.fold(f64::NEG_INFINITY, f64::max));
    let mut out = Vec::new();
    let mut y = y0 + clearance;
    while y <= y1 - clearance + 1e-9 {
        let mut x = x0 + clearance;
        while x <= x1 - clearance + 1e-9 {
            let p = Point2::new(x, y);
            if world.is_free(p) && wall_clearance(world, p) >= clearance {
                out.push(Pose2 { position: p, heading_rad: 0.3 * x + y });
            }
            x += spacing;
        }
        y += spacing;
    }
    out
}

/// `n` random free poses with at least `clearance` to every wall.
pub fn random_poses(world: &World, seed: u64, n: usize, clearance: f64) -> Vec<Pose2> {
    let mut rng = StdRng::seed_from_u64(seed);
    let xs: Vec<f64> = world.outer.iter().map(|p| p.x).collect();
    let ys: Vec<f64> = world.outer.iter().map(|p| p.y).collect();
    let (x0, x1) = (
        xs.iter().copied().fold(f64::INFINITY, f64::min),
        xs.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let (y0, y1) = (
        ys.iter().copied().fold(f64::INFINITY, f64::min),
        ys.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    );
    let mut out = Vec::new();
    while out.len() < n {
        let p = Point2::new(rng.random_range(x0..x1), rng.random_range(y0..y1));
        if world.is_free(p) && wall_clearance(world, p) >= clearance {
            out.push(Pose2 { position: p, heading_rad: rng.random_range(-3.1..3.1) });
        }
    }
    out
}

/// Local regions of seeded noisy scans at `poses`.
pub fn local_regions(world: &World, poses: &[Pose2], seed: u64) -> Vec<SafeRegion> {
    let index = world.wall_index();
    let mut rng = StdRng::seed_from_u64(seed);
    let sensor = SimSensor::default();
    poses
        .iter()
        .map(|&pose| {
            let scan = world.simulate_scan(&index, pose, &sensor, &mut rng);
            local_region(&scan, &ScanConfig::default()).unwrap().region
        })
        .collect()
}

/// Merges `locals` in order, checking validity after every step.
pub fn merge_all(locals: &[SafeRegion]) -> SafeRegion {
    let cfg = MergeConfig::default();
    let mut global = SafeRegion::empty();
    for (k, local) in locals.iter().enumerate() {
        let out = merge(&global, local, &cfg);
        if let Err(e) = out.region.validate() {
            panic!("merge {k} produced an invalid region: {e}");
        }
        if std::env::var("MERGE_DEBUG").is_ok() {
            let small = out.region.polygons().iter().filter(|p| p.area() < 0.01).count();
            eprintln!(
                "merge {k}: polygons {} small {small} stats {:?}",
                out.region.polygons().len(),
                out.stats
            );
        }
        global = out.region;
    }
    global
}

/// The hostile shape for nesting checks: one polygon whose outer ring is a comb of `teeth`
/// notches (4 vertices each), with a small square island inside each notch. Valid: every
/// island lies outside the comb, in a notch.
pub fn comb_with_islands(teeth: usize) -> SafeRegion {
    use shared_map::{EdgeLabel, Polygon, Ring};
    let free = |pts: Vec<Point2>| Ring::uniform(pts, EdgeLabel::Free).unwrap();
    // Teeth point up from a base at y = 0..1; notch k spans x in [2k+1, 2k+2], y in [1, 3].
    let mut outer = vec![Point2::new(0.0, 0.0), Point2::new(2.0 * teeth as f64 + 1.0, 0.0)];
    for k in (0..teeth).rev() {
        let x = 2.0 * k as f64;
        outer.extend([
            Point2::new(x + 3.0, 3.0),
            Point2::new(x + 2.0, 3.0),
            Point2::new(x + 2.0, 1.0),
            Point2::new(x + 1.0, 1.0),
        ]);
    }
    outer.push(Point2::new(1.0, 3.0));
    outer.push(Point2::new(0.0, 3.0));
    let mut polygons = vec![Polygon { outer: free(outer), holes: vec![] }];
    for k in 0..teeth {
        let x = 2.0 * k as f64 + 1.25;
        polygons.push(Polygon { outer: free(rect(x, 1.5, x + 0.5, 2.0)), holes: vec![] });
    }
    SafeRegion::new(polygons).unwrap()
}
