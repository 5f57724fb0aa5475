//! Coverage metrics of a safe region against a ground-truth [`World`].
//!
//! * **covered area**: area of the safe region inside the world's free space;
//! * **coverage**: covered area / free area of the reference free space (the whole world,
//!   or the connected component holding the robots' starts);
//! * **false-free area**: area of the safe region lying inside obstacles by more than a
//!   tolerance — the part of `region − dilate(free space, tolerance)`. Walls are placed
//!   from noisy readings, so a few centimetres of overlap are expected and harmless; area
//!   deeper inside a wall means the map calls an obstacle free, which must never happen.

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
