//! The reachable region: where the robot's *centre* may go.
//!
//! Planners treat the robot as a point, so the safe region is shrunk by the robot's
//! bounding radius plus a margin (seed §4.7). This is an inward **offset**, not a scale:
//! every edge moves inward by the clearance. Where edges separate (at corners of
//! obstacles that stick into free space: islands, door jambs) the offset lines are joined
//! by **arcs** around the corner: the exact Minkowski erosion by a disc, approximated by
//! chords every 0.5 rad. (The seed mitred these joins; a miter is conservative but runs
//! out `d / sin(θ/2)` from a sharp corner — metres from a thin spike — and cut real maps
//! into pieces in testing.)
//!
//! The map is first simplified with [`PRE_SIMPLIFY_M`] (offsetting costs with the vertex
//! count), the erosion goes that plus [`EXTRA_DEPTH_M`] deeper than asked, and the result
//! is simplified with a smaller tolerance ([`SIMPLIFY_M`]): every original wall point lies
//! within the first tolerance of the simplified map, every final boundary point within the
//! last one of the deeper erosion, and the arc chords cut at most 3 % of the clearance, so
//! the result stays at least the clearance from every wall, with far fewer vertices (a
//! jagged scanned wall would otherwise give the path planner hundreds of corners).
//! Other robots are cut out as capsules: where each stands, and the rest of its route swept
//! by its separation radius. If the shrunk region falls apart, only the piece
//! holding the robot is reachable.

use crate::geom::{Point2, point_in_ring, point_segment_distance, signed_area};
use crate::metrics::region_shapes;
use crate::raycast::SegmentIndex;
use crate::region::SafeRegion;
use crate::simplify::simplify_ring;
use i_overlay::core::fill_rule::FillRule;
use i_overlay::core::overlay_rule::OverlayRule;
use i_overlay::float::simplify::SimplifyShape;
use i_overlay::float::single::SingleFloatOverlay;
use i_overlay::mesh::float::outline::offset::OutlineOffset;
use i_overlay::mesh::float::style::{LineJoin, OutlineStyle};

/// An unlabelled polygon with holes.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FreeShape {
    /// Outer ring, counter-clockwise.
    pub outer: Vec<Point2>,
    /// Holes, clockwise.
    pub holes: Vec<Vec<Point2>>,
}

impl FreeShape {
    /// Area, m².
    pub fn area(&self) -> f64 {
        signed_area(&self.outer) + self.holes.iter().map(|h| signed_area(h)).sum::<f64>()
    }

    /// `true` when `p` is inside.
    pub fn contains(&self, p: Point2) -> bool {
        point_in_ring(p, &self.outer) && !self.holes.iter().any(|h| point_in_ring(p, h))
    }

    /// All rings, outer first.
    pub fn rings(&self) -> impl Iterator<Item = &Vec<Point2>> {
        std::iter::once(&self.outer).chain(self.holes.iter())
    }

    /// Every boundary segment.
    pub fn segments(&self) -> impl Iterator<Item = (Point2, Point2)> + '_ {
        self.rings().flat_map(|r| {
            let n = r.len();
            (0..n).map(move |i| (r[i], r[(i + 1) % n]))
        })
    }

    /// Distance from `p` to the boundary.
    pub fn boundary_distance(&self, p: Point2) -> f64 {
        self.segments().map(|(a, b)| point_segment_distance(p, a, b)).fold(f64::INFINITY, f64::min)
    }

    /// The boundary point nearest to `p`, nudged `inset` metres inside.
    pub fn nearest_inside(&self, p: Point2, inset: f64) -> Option<Point2> {
        let (a, b) = self.segments().min_by(|x, y| {
            point_segment_distance(p, x.0, x.1).total_cmp(&point_segment_distance(p, y.0, y.1))
        })?;
        let ab = b - a;
        let t = ((p - a).dot(ab) / ab.dot(ab).max(1e-18)).clamp(0.0, 1.0);
        let foot = a + ab * t;
        // Free space is on the left of boundary edges (outer CCW, holes CW).
        let inward = -(ab.normalized().right_normal());
        Some(foot + inward * inset)
    }
}

/// A [`FreeShape`] with a ray-cast index, for "is this straight move allowed" queries.
#[derive(Debug, Clone)]
pub struct IndexedShape {
    /// The shape.
    pub shape: FreeShape,
    index: SegmentIndex<()>,
}

impl IndexedShape {
    /// Indexes `shape`.
    pub fn new(shape: FreeShape) -> Self {
        let index =
            SegmentIndex::new(shape.segments().map(|(a, b)| (a, b, ())).collect::<Vec<_>>());
        Self { shape, index }
    }

    /// `true` when the straight segment `a → b` stays inside the shape (both ends inside,
    /// no boundary crossed).
    pub fn segment_inside(&self, a: Point2, b: Point2) -> bool {
        self.shape.contains(a) && self.shape.contains(b) && self.segment_clear(a, b)
    }

    /// `true` when `a → b` crosses no boundary: [`segment_inside`](Self::segment_inside)
    /// for ends already known to be inside (one ray cast, no containment tests).
    pub fn segment_clear(&self, a: Point2, b: Point2) -> bool {
        let d = a.distance(b);
        d < 1e-9 || self.index.cast(a, (b - a) * (1.0 / d), d).is_none()
    }

    /// The ray-cast index of the boundary.
    pub fn index(&self) -> &SegmentIndex<()> {
        &self.index
    }
}

/// The reachable part of a safe region.
#[derive(Debug, Clone, PartialEq)]
pub struct Reachable {
    /// Where the robot centre may go.
    pub shape: FreeShape,
    /// `false` when the robot itself is closer than the clearance to a boundary; `entry`
    /// is then the nearest point of `shape`, to be reached first by a short straight move.
    pub robot_inside: bool,
    /// The robot position, or the nearest point inside `shape`.
    pub entry: Point2,
}

/// Where another robot stands or will drive: every point within `radius_m` of the segment
/// `from → to` (a disc when the ends coincide). Cut out of the reachable region.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Capsule {
    /// One end.
    pub from: Point2,
    /// The other end.
    pub to: Point2,
    /// Radius, metres.
    pub radius_m: f64,
}

impl Capsule {
    /// The disc of `radius_m` around `centre`.
    pub fn disc(centre: Point2, radius_m: f64) -> Self {
        Self { from: centre, to: centre, radius_m }
    }

    /// A polygon containing the capsule (counter-clockwise): the convex hull of the
    /// octagons circumscribing its end discs, which is the segment swept by such an
    /// octagon, so it contains the segment swept by the disc.
    ///
    /// ```
    /// use shared_map::Point2;
    /// use shared_map::reachable::Capsule;
    /// let c = Capsule { from: Point2::new(0.0, 0.0), to: Point2::new(2.0, 0.0), radius_m: 0.5 };
    /// let hull = c.outline();
    /// assert!(hull.len() <= 16);
    /// // Contains every point of the swept disc, and not much more.
    /// let inside = |p: Point2| shared_map::geom::point_in_ring(p, &hull);
    /// assert!(inside(Point2::new(1.0, 0.49)) && inside(Point2::new(-0.49, 0.0)));
    /// assert!(!inside(Point2::new(1.0, 0.6)));
    /// ```
    pub fn outline(&self) -> Vec<Point2> {
        let k = 1.0 / (std::f64::consts::PI / 8.0).cos();
        let octagon = |c: Point2| {
            (0..8).map(move |i| {
                c + Point2::from_polar(
                    self.radius_m * k,
                    f64::from(i) * std::f64::consts::FRAC_PI_4 + std::f64::consts::PI / 8.0,
                )
            })
        };
        if self.from.distance(self.to) < 1e-9 {
            return octagon(self.from).collect();
        }
        convex_hull(octagon(self.from).chain(octagon(self.to)).collect())
    }

    /// Corners of the box around the capsule's outline.
    fn bounds(&self) -> (Point2, Point2) {
        let r = self.radius_m * 1.1;
        let lo = Point2::new(self.from.x.min(self.to.x) - r, self.from.y.min(self.to.y) - r);
        let hi = Point2::new(self.from.x.max(self.to.x) + r, self.from.y.max(self.to.y) + r);
        (lo, hi)
    }
}

/// Convex hull, counter-clockwise (Andrew's monotone chain).
fn convex_hull(mut points: Vec<Point2>) -> Vec<Point2> {
    points.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    // One half of the hull from points in order: each point drops the last ones that no
    // longer turn left. The lower half from left to right, the upper one back.
    let half = |ordered: &mut dyn Iterator<Item = Point2>| {
        let mut chain: Vec<Point2> = Vec::new();
        for p in ordered {
            while let [.., a, b] = chain[..] {
                if (b - a).cross(p - b) > 0.0 {
                    break;
                }
                chain.pop();
            }
            chain.push(p);
        }
        chain.pop(); // the other half starts there
        chain
    };
    let mut hull = half(&mut points.iter().copied());
    hull.extend(half(&mut points.iter().rev().copied()));
    hull
}

/// Simplification tolerance of the eroded boundary, metres (every jagged corner of a
/// scanned wall would otherwise be a node of the path planner's graph).
pub const SIMPLIFY_M: f64 = 0.01;
/// Extra erosion depth covering the simplification and the arc chords, metres.
pub const EXTRA_DEPTH_M: f64 = 0.015;

/// Shrinks `region` by `clearance_m` and returns the piece holding (or, failing that,
/// nearest to within `clearance_m`) the robot at `robot`. `None` when nothing is left.
pub fn reachable_region(region: &SafeRegion, robot: Point2, clearance_m: f64) -> Option<Reachable> {
    reachable_region_with(region, robot, clearance_m, &[])
}

/// [`reachable_region`] with other robots' capsules cut out.
pub fn reachable_region_with(
    region: &SafeRegion,
    robot: Point2,
    clearance_m: f64,
    obstacles: &[Capsule],
) -> Option<Reachable> {
    reachable_in(&eroded(region, clearance_m), robot, clearance_m, obstacles)
}

/// [`reachable_region_with`] on pieces already eroded by `clearance_m` (erode once, then
/// pick for many robots).
pub fn reachable_in(
    eroded_pieces: &[FreeShape],
    robot: Point2,
    clearance_m: f64,
    obstacles: &[Capsule],
) -> Option<Reachable> {
    let pieces = without(eroded_pieces.to_vec(), obstacles);
    if let Some(shape) = pieces.iter().find(|s| s.contains(robot)) {
        return Some(Reachable { shape: shape.clone(), robot_inside: true, entry: robot });
    }
    let (shape, d) = pieces
        .into_iter()
        .map(|s| {
            let d = s.boundary_distance(robot);
            (s, d)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    if d > clearance_m + EXTRA_DEPTH_M + PRE_SIMPLIFY_M {
        return None;
    }
    let entry = shape.nearest_inside(robot, 1e-3)?;
    Some(Reachable { shape, robot_inside: false, entry })
}

pub(crate) type Shapes = Vec<Vec<Vec<[f64; 2]>>>;

pub(crate) fn to_shapes(pieces: &[FreeShape]) -> Shapes {
    pieces
        .iter()
        .map(|s| s.rings().map(|r| r.iter().map(|p| [p.x, p.y]).collect()).collect())
        .collect()
}

pub(crate) fn from_shapes(shapes: Shapes) -> Vec<FreeShape> {
    shapes
        .into_iter()
        .filter_map(|shape| {
            let mut rings = shape
                .into_iter()
                .map(|r| r.into_iter().map(|p| Point2::new(p[0], p[1])).collect::<Vec<_>>());
            let outer = rings.next()?;
            Some(FreeShape { outer, holes: rings.collect() })
        })
        .filter(|s| s.area() > 1e-6)
        .collect()
}

fn without(pieces: Vec<FreeShape>, capsules: &[Capsule]) -> Vec<FreeShape> {
    // Only capsules whose box meets some piece's box can cut it: a box test each, never a
    // pass over the boundary per capsule (64 robots' routes are thousands of them).
    let boxes: Vec<(Point2, Point2)> = pieces
        .iter()
        .map(|p| {
            p.outer.iter().fold(
                (
                    Point2::new(f64::INFINITY, f64::INFINITY),
                    Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
                ),
                |(lo, hi), q| {
                    (
                        Point2::new(lo.x.min(q.x), lo.y.min(q.y)),
                        Point2::new(hi.x.max(q.x), hi.y.max(q.y)),
                    )
                },
            )
        })
        .collect();
    let cutters: Shapes = capsules
        .iter()
        .filter(|c| {
            let (lo, hi) = c.bounds();
            boxes
                .iter()
                .any(|(plo, phi)| lo.x <= phi.x && hi.x >= plo.x && lo.y <= phi.y && hi.y >= plo.y)
        })
        .map(|c| vec![c.outline().into_iter().map(|p| [p.x, p.y]).collect()])
        .collect();
    if cutters.is_empty() {
        return pieces;
    }
    from_shapes(to_shapes(&pieces).overlay(&cutters, OverlayRule::Difference, FillRule::NonZero))
}

/// Every ring of `shapes` simplified (Douglas–Peucker) with `tolerance`; the result may
/// self-touch and is normalised by the caller.
fn simplified(shapes: Shapes, tolerance: f64) -> Shapes {
    shapes
        .into_iter()
        .map(|shape| {
            shape
                .into_iter()
                .map(|ring| {
                    let pts: Vec<Point2> = ring.iter().map(|p| Point2::new(p[0], p[1])).collect();
                    simplify_ring(&pts, tolerance, |_, _| true)
                        .into_iter()
                        .map(|i| [pts[i].x, pts[i].y])
                        .collect()
                })
                .collect()
        })
        .collect()
}

/// Gaps between free pieces narrower than twice this are welded before eroding, metres.
pub const SEAM_M: f64 = 0.0025;

/// Tolerance of the simplification applied to the map before eroding it, metres (the
/// erosion goes that much deeper, so the result stays conservative).
pub const PRE_SIMPLIFY_M: f64 = 0.005;

/// Every piece of `region` shrunk by at least `clearance_m` (see the module docs).
pub fn eroded(region: &SafeRegion, clearance_m: f64) -> Vec<FreeShape> {
    if region.is_empty() {
        return Vec::new();
    }
    from_shapes(eroded_shapes(region_shapes(region), clearance_m))
}

/// How far from a point of the map a change can still move [`eroded`]'s answer there,
/// metres: the erosion depth plus the seam weld and both simplifications.
pub(crate) fn erosion_reach_m(clearance_m: f64) -> f64 {
    // The erosion depth, the weld's growth before it, the pre-simplification on both
    // sides (a wall moved out, a wall moved in) and the final one.
    clearance_m + EXTRA_DEPTH_M + 2.0 * PRE_SIMPLIFY_M + 2.0 * SEAM_M + SIMPLIFY_M
}

/// [`eroded`] on plain shapes (free space under the non-zero rule), normalised.
pub(crate) fn eroded_shapes(shapes: Shapes, clearance_m: f64) -> Shapes {
    // Offsetting costs with the vertex count; a scanned wall has many. Simplify first
    // (every original boundary point stays within PRE_SIMPLIFY_M of the simplified one)
    // and erode that much deeper.
    let coarse = simplified(shapes, PRE_SIMPLIFY_M).simplify_shape(FillRule::NonZero);
    // Close hairline gaps first: merges can leave two pieces of free space a millimetre
    // or two apart along a free edge (a seam, not a wall), which erosion would turn into a
    // wall across a doorway. Growing by SEAM_M and eroding that much deeper welds them;
    // real walls are centimetres thick in the map, far beyond 2 × SEAM_M.
    let welded = coarse.outline(&OutlineStyle::new(SEAM_M).line_join(LineJoin::Bevel));
    let depth = clearance_m + EXTRA_DEPTH_M + PRE_SIMPLIFY_M + SEAM_M;
    let style = OutlineStyle::new(-depth).line_join(LineJoin::Round(0.5));
    let shapes = simplified(welded.outline(&style), SIMPLIFY_M);
    // Simplification may make rings touch or cross: normalise.
    shapes.simplify_shape(FillRule::NonZero)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::label::EdgeLabel;

    fn room(w: f64, h: f64) -> SafeRegion {
        let v = vec![
            Point2::new(0.0, 0.0),
            Point2::new(w, 0.0),
            Point2::new(w, h),
            Point2::new(0.0, h),
        ];
        SafeRegion::from_rings(&[(v, vec![EdgeLabel::Free; 4])])
    }

    #[test]
    fn a_route_across_the_room_cuts_it_where_a_disc_does_not() {
        let map = room(6.0, 2.0);
        let (robot, east) = (Point2::new(1.0, 1.0), Point2::new(5.0, 1.0));
        let reach = |cut: &[Capsule]| reachable_region_with(&map, robot, 0.15, cut).unwrap();
        // A robot standing in the middle leaves room to pass above and below it.
        let disc = reach(&[Capsule::disc(Point2::new(3.0, 1.0), 0.3)]);
        assert!(disc.shape.contains(east));
        // One driving across the room from wall to wall does not.
        let route =
            Capsule { from: Point2::new(3.0, -1.0), to: Point2::new(3.0, 3.0), radius_m: 0.3 };
        let cut = reach(&[route]);
        assert!(
            !cut.shape.contains(east) && cut.shape.contains(Point2::new(2.4, 1.9 - 0.15 - 0.05))
        );
        // Exactly the swept width (with the octagon's 8 % at most) is gone, no more.
        let west = cut.shape.area();
        // The erosion's net depth on a straight wall (the weld's growth comes back off).
        let depth = 0.15 + EXTRA_DEPTH_M + PRE_SIMPLIFY_M;
        let h = 2.0 - 2.0 * depth;
        assert!(west <= (3.0 - 0.3 - depth) * h + 1e-3, "{west}");
        assert!(west >= (3.0 - 0.3 * 1.09 - depth) * h - 0.05, "{west}");
        // Far away, it cuts nothing.
        let far =
            Capsule { from: Point2::new(30.0, -1.0), to: Point2::new(30.0, 3.0), radius_m: 0.3 };
        assert!((reach(&[far]).shape.area() - reach(&[]).shape.area()).abs() < 1e-9);
    }
}
