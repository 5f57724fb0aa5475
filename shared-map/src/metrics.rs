//! Coverage metrics of a safe region against a ground-truth [`World`].
//!
//! * **covered area**: area of the safe region inside the world's free space;
//! * **coverage**: covered area / free area of the reference free space (the whole world,
//!   or the connected component holding the robots' starts);
//! * **false-free area**: area of the safe region lying inside obstacles by more than a
//!   tolerance — the part of `region − dilate(free space, tolerance)`. Walls are placed
//!   from noisy readings, so a few centimetres of overlap are expected and harmless; area
//!   deeper inside a wall means the map calls an obstacle free, which must never happen.
//! * **erased obstacles**: islands whose *core* (their deepest point, furthest from their
//!   own boundary) lies in the safe region. The false-free area cannot see an obstacle
//!   narrower than twice the tolerance (a 3 cm table leg has no point 5 cm deep); this
//!   count does.

use crate::geom::Point2;
use crate::region::SafeRegion;
use crate::world::World;
use i_overlay::core::fill_rule::FillRule;
use i_overlay::core::overlay_rule::OverlayRule;
use i_overlay::float::single::SingleFloatOverlay;
use i_overlay::mesh::float::outline::offset::OutlineOffset;
use i_overlay::mesh::float::style::{LineJoin, OutlineStyle};
use serde::{Deserialize, Serialize};

/// Default false-free tolerance: 5 cm.
pub const DEFAULT_FALSE_FREE_TOLERANCE_M: f64 = 0.05;

/// Coverage of one region.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Coverage {
    /// Free area of the reference free space, m².
    pub free_area_m2: f64,
    /// Safe-region area inside it, m².
    pub covered_m2: f64,
    /// `covered_m2 / free_area_m2`.
    pub coverage: f64,
    /// Safe-region area more than the tolerance inside obstacles, m².
    pub false_free_m2: f64,
}

type Shapes = Vec<Vec<Vec<[f64; 2]>>>;

fn ring(points: &[Point2]) -> Vec<[f64; 2]> {
    points.iter().map(|p| [p.x, p.y]).collect()
}

fn world_shapes(world: &World) -> Shapes {
    let mut shape = vec![ring(&world.outer)];
    shape.extend(world.islands.iter().map(|i| ring(i)));
    // Normalise (islands may touch each other or the wall).
    shape.overlay(&Shapes::new(), OverlayRule::Subject, FillRule::EvenOdd)
}

pub(crate) fn region_shapes(region: &SafeRegion) -> Shapes {
    region.polygons().iter().map(|p| p.rings().map(|r| ring(r.vertices())).collect()).collect()
}

pub(crate) fn shapes_area(shapes: &Shapes) -> f64 {
    shapes
        .iter()
        .flatten()
        .map(|r| {
            let pts: Vec<Point2> = r.iter().map(|p| Point2::new(p[0], p[1])).collect();
            crate::geom::signed_area(&pts)
        })
        .sum()
}

fn shape_contains(shape: &[Vec<[f64; 2]>], p: Point2) -> bool {
    let pts = |r: &Vec<[f64; 2]>| r.iter().map(|q| Point2::new(q[0], q[1])).collect::<Vec<_>>();
    let mut rings = shape.iter();
    rings.next().is_some_and(|outer| crate::geom::point_in_ring(p, &pts(outer)))
        && !rings.any(|h| crate::geom::point_in_ring(p, &pts(h)))
}

/// Coverage of `region` over the whole free space of `world`.
pub fn coverage(world: &World, region: &SafeRegion, tolerance_m: f64) -> Coverage {
    measure(&world_shapes(world), region, tolerance_m)
}

/// Coverage over the connected piece of free space that holds `start` (areas the robots
/// can never reach do not count against them). Falls back to the whole free space when
/// `start` is not in free space.
pub fn coverage_from(
    world: &World,
    start: Point2,
    region: &SafeRegion,
    tolerance_m: f64,
) -> Coverage {
    let shapes = world_shapes(world);
    let reference: Shapes = match shapes.iter().find(|s| shape_contains(s, start)) {
        Some(s) => vec![s.clone()],
        None => shapes,
    };
    measure(&reference, region, tolerance_m)
}

fn measure(free: &Shapes, region: &SafeRegion, tolerance_m: f64) -> Coverage {
    let free_area = shapes_area(free);
    let safe = region_shapes(region);
    let covered = shapes_area(&safe.overlay(free, OverlayRule::Intersect, FillRule::NonZero));
    let grown = free.outline(&OutlineStyle::new(tolerance_m).line_join(LineJoin::Round(0.1)));
    let false_free = shapes_area(&safe.overlay(&grown, OverlayRule::Difference, FillRule::NonZero));
    Coverage {
        free_area_m2: free_area,
        covered_m2: covered,
        coverage: if free_area > 0.0 { covered / free_area } else { 0.0 },
        false_free_m2: false_free.max(0.0),
    }
}

/// Metres of wall along which `region` has *lost* the obstacle behind it: a point of the
/// obstacle (2, 10, 20, 35 or 50 mm behind the wall, sampled every centimetre along every
/// wall of `world`) lies inside `region` further than `tolerance_m` from the region's
/// boundary.
///
/// A map may place a wall up to the false-free tolerance beyond the surface, so obstacle
/// points *near* the map's boundary are the tolerance at work. One deep inside the map is
/// not: the map holds no wall where there is one — an erased pole, or a way through a
/// partition thinner than twice the tolerance that is itself wider than about twice the
/// tolerance (a narrower gap keeps its sides within the tolerance of every point in it;
/// the per-merge test in sim-fleet checks cross-sections for those). The false-free area
/// cannot see either (it only counts map area further than the tolerance from free space,
/// and such an obstacle has none). Cost: one BVH distance query per centimetre of wall, and
/// linear containment tests only where the map is far from a wall.
///
/// ```
/// use shared_map::metrics::lost_wall_m;
/// use shared_map::{EdgeLabel, Point2, Polygon, Ring, SafeRegion, World};
/// let p = Point2::new;
/// let rect = |x0: f64, y0: f64, x1: f64, y1: f64| vec![p(x0, y0), p(x1, y0), p(x1, y1), p(x0, y1)];
/// // A 2 cm partition 1 m long across a 4 × 4 m room.
/// let world = World::new(rect(0.0, 0.0, 4.0, 4.0), vec![rect(1.5, 1.99, 2.5, 2.01)]).unwrap();
/// let region = |holes: Vec<Vec<Point2>>| {
///     let outer = Ring::uniform(rect(0.1, 0.1, 3.9, 3.9), EdgeLabel::Free).unwrap();
///     // Holes run clockwise.
///     let holes = holes
///         .into_iter()
///         .map(|h| Ring::uniform(h.into_iter().rev().collect(), EdgeLabel::solid(0.01)).unwrap())
///         .collect();
///     SafeRegion::new(vec![Polygon { outer, holes }]).unwrap()
/// };
/// // The map keeps the partition, its walls placed up to 4 cm beyond the surface: nothing lost.
/// let kept = region(vec![rect(1.54, 2.0, 2.46, 2.001)]);
/// assert_eq!(lost_wall_m(&world, &kept, 0.05), 0.0);
/// // The map has lost it: all of it (both faces, 2 m of wall, and its ends) is lost.
/// let lost = lost_wall_m(&world, &region(vec![]), 0.05);
/// assert!((2.0..2.1).contains(&lost), "{lost}");
/// ```
pub fn lost_wall_m(world: &World, region: &SafeRegion, tolerance_m: f64) -> f64 {
    const STEP_M: f64 = 0.01;
    const DEPTHS_M: [f64; 5] = [0.002, 0.01, 0.02, 0.035, 0.05];
    let boundary = crate::raycast::SegmentIndex::new(region.edges().map(|e| (e.a, e.b, ())));
    if boundary.is_empty() {
        return 0.0;
    }
    let deepest = DEPTHS_M[DEPTHS_M.len() - 1];
    let lost_at = |p: Point2| {
        // The cheap test first: almost every obstacle point is near the map's boundary.
        boundary.distance(p) > tolerance_m && !world.is_free(p) && region.contains(p)
    };
    // A sample further than this from the boundary has every depth on one side of it: one
    // containment test decides (most of an unexplored world's walls end here).
    let far_m = tolerance_m + deepest;
    let mut lost = 0.0;
    for (a, b, _) in world.walls() {
        let len = a.distance(b);
        if len <= 0.0 {
            continue;
        }
        // Walls run with free space on their left: the obstacle is on the right.
        let (along, into) = ((b - a) * (1.0 / len), (b - a).normalized().right_normal());
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a sample count along one wall (a world is at most a few km across)"
        )]
        let samples = (len / STEP_M).ceil() as usize;
        for k in 0..samples {
            let s = a + along * ((k as f64 + 0.5) * len / samples as f64);
            if boundary.distance(s) > far_m && !region.contains(s) {
                continue;
            }
            if DEPTHS_M.iter().any(|&d| lost_at(s + into * d)) {
                lost += len / samples as f64;
            }
        }
    }
    lost
}

/// Indices of `world`'s islands whose core — the deepest point found on a grid of 65 × 65
/// samples over the island (a point just inside its longest edge when no sample falls
/// inside a thin diagonal one) — lies inside `region`: obstacles the map has erased.
///
/// ```
/// use shared_map::metrics::erased_obstacles;
/// use shared_map::{EdgeLabel, Point2, Polygon, Ring, SafeRegion, World};
/// let p = Point2::new;
/// let square = |a: f64, b: f64| vec![p(a, a), p(b, a), p(b, b), p(a, b)];
/// let world = World::new(square(0.0, 4.0), vec![square(1.99, 2.01)]).unwrap();
/// let all_free = SafeRegion::new(vec![Polygon {
///     outer: Ring::uniform(square(0.1, 3.9), EdgeLabel::Free).unwrap(),
///     holes: vec![],
/// }])
/// .unwrap();
/// assert_eq!(erased_obstacles(&world, &all_free), vec![0]);
/// assert!(erased_obstacles(&world, &SafeRegion::empty()).is_empty());
/// ```
pub fn erased_obstacles(world: &World, region: &SafeRegion) -> Vec<usize> {
    world
        .islands
        .iter()
        .enumerate()
        .filter(|(_, island)| core_point(island).is_some_and(|c| region.contains(c)))
        .map(|(i, _)| i)
        .collect()
}

/// The sample inside `ring` furthest from its boundary.
fn core_point(ring: &[Point2]) -> Option<Point2> {
    let (mut lo, mut hi) = (
        Point2::new(f64::INFINITY, f64::INFINITY),
        Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for p in ring {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let depth = |p: Point2| {
        (0..ring.len())
            .map(|k| crate::geom::point_segment_distance(p, ring[k], ring[(k + 1) % ring.len()]))
            .fold(f64::INFINITY, f64::min)
    };
    let steps = 64;
    let mut best: Option<(f64, Point2)> = None;
    for i in 0..=steps {
        for j in 0..=steps {
            let (fx, fy) = (f64::from(i) / f64::from(steps), f64::from(j) / f64::from(steps));
            let p = Point2::new(lo.x + (hi.x - lo.x) * fx, lo.y + (hi.y - lo.y) * fy);
            if crate::geom::point_in_ring(p, ring) {
                let d = depth(p);
                if best.is_none_or(|(b, _)| d > b) {
                    best = Some((d, p));
                }
            }
        }
    }
    best.map(|(_, p)| p).or_else(|| {
        // No sample inside (a thin diagonal island): next to the middle of its longest
        // edge, on the inside (islands run clockwise: inside on the right; either way the
        // point is checked).
        let n = ring.len();
        let k = (0..n).max_by(|&i, &j| {
            ring[i].distance(ring[(i + 1) % n]).total_cmp(&ring[j].distance(ring[(j + 1) % n]))
        })?;
        let (a, b) = (ring[k], ring[(k + 1) % n]);
        let mid = (a + b) * 0.5;
        let nudge = (b - a).normalized().right_normal() * (a.distance(b) * 1e-3).max(1e-5);
        [mid + nudge, mid - nudge].into_iter().find(|&p| crate::geom::point_in_ring(p, ring))
    })
}
