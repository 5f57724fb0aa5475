//! Polygon booleans on a fixed integer grid, with edge provenance.
//!
//! All booleans of the crate go through here. Coordinates are snapped to a 0.1 mm grid
//! (`i32`, ±100 km) and handed to `i_overlay`'s [`EdgeOverlay`], which carries a [`Tag`]
//! on every input edge through splitting and merging, so each output edge knows which
//! input edge it lies on: labels survive the boolean without any geometric re-matching.
//! Snapping to one grid also makes repeated merges exact and deterministic: a vertex that
//! came out of one boolean goes into the next one unchanged.

use crate::geom::Point2;
use crate::label::EdgeLabel;
use crate::region::{Polygon, Ring, SafeRegion};
use i_overlay::core::edge_data::{EdgeDataMerge, OverlayEdgeData};
use i_overlay::core::edge_overlay::{EdgeOverlay, InputEdge};
use i_overlay::core::fill_rule::FillRule;
use i_overlay::i_float::int::point::IntPoint;
use i_overlay::segm::boolean::ShapeCountBoolean;

pub(crate) use i_overlay::core::overlay::ShapeType;
pub(crate) use i_overlay::core::overlay_rule::OverlayRule;

/// Grid units per metre.
const UNITS_PER_M: f64 = 1e4;
/// Coordinates are clamped to ±LIMIT units (i_overlay's i32 engine allows ±2^30).
const LIMIT: f64 = 1.0e9;

/// Provenance of an edge inside a boolean.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Tag {
    /// A labelled edge of a region.
    Label(EdgeLabel),
    /// An artificial edge (a cutting shape's boundary). Becomes `Free` if it ends up on the
    /// boundary of a final region: nothing was *seen* there.
    Cut,
    /// The boundary of a band behind a known wall, carrying that wall's label: what lies
    /// beyond a band edge is the space just behind a wall, so on a final boundary it is
    /// solid.
    Band(EdgeLabel),
}

impl Tag {
    /// Combination for coincident edges: a wall seen by anyone wins (the more often and
    /// the more precisely seen), then the space behind a wall, then free, then cut.
    pub(crate) fn combine(a: Self, b: Self) -> Self {
        use EdgeLabel::{Free, Solid};
        match (a, b) {
            (
                Tag::Label(Solid { observations: x, sigma_mm: sx }),
                Tag::Label(Solid { observations: y, sigma_mm: sy }),
            ) => Tag::Label(Solid { observations: x.max(y), sigma_mm: sx.min(sy) }),
            (s @ Tag::Label(Solid { .. }), _) | (_, s @ Tag::Label(Solid { .. })) => s,
            (b @ Tag::Band(_), _) | (_, b @ Tag::Band(_)) => b,
            (Tag::Label(Free), _) | (_, Tag::Label(Free)) => Tag::Label(Free),
            (Tag::Cut, Tag::Cut) => Tag::Cut,
        }
    }

    pub(crate) fn label(self) -> EdgeLabel {
        match self {
            Tag::Label(l) | Tag::Band(l) => l,
            Tag::Cut => EdgeLabel::Free,
        }
    }
}

impl OverlayEdgeData for Tag {
    type Store = ();
    fn merge(ctx: EdgeDataMerge<ShapeCountBoolean, Self>, _store: &mut ()) -> Self {
        Tag::combine(ctx.lhs_data, ctx.rhs_data)
    }
}

/// A ring with tagged edges (boolean output before it becomes a [`Ring`]).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TaggedRing {
    pub(crate) points: Vec<Point2>,
    pub(crate) tags: Vec<Tag>,
}

/// Outer ring first, then holes.
pub(crate) type TaggedPolygon = Vec<TaggedRing>;

pub(crate) fn to_grid(p: Point2) -> IntPoint<i32> {
    // Rounded and clamped: the cast cannot overflow.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "clamped to the integer grid's range before the cast"
    )]
    let g = |v: f64| (v * UNITS_PER_M).round().clamp(-LIMIT, LIMIT) as i32;
    IntPoint::new(g(p.x), g(p.y))
}

pub(crate) fn from_grid(p: IntPoint<i32>) -> Point2 {
    Point2::new(f64::from(p.x) / UNITS_PER_M, f64::from(p.y) / UNITS_PER_M)
}

/// One boolean operation being assembled.
pub(crate) struct Boolean {
    overlay: EdgeOverlay<i32, Tag>,
}

impl Boolean {
    pub(crate) fn new(capacity: usize) -> Self {
        let mut overlay = EdgeOverlay::new(capacity);
        // Merge collinear output edges with equal tags (keeps maps compact), and drop
        // zero-area slivers (area in grid units², ×2 as i_overlay counts it: ~1 mm²).
        overlay.options.preserve_output_collinear = false;
        overlay.options.min_output_area = 200;
        Self { overlay }
    }

    /// Adds a closed ring; `tag(i)` tags the edge leaving vertex `i`.
    pub(crate) fn add_ring(
        &mut self,
        points: &[Point2],
        tag: impl Fn(usize) -> Tag,
        shape: ShapeType,
    ) {
        let n = points.len();
        for i in 0..n {
            let (a, b) = (to_grid(points[i]), to_grid(points[(i + 1) % n]));
            if a != b {
                self.overlay.add_edge(InputEdge { a, b, data: tag(i) }, shape);
            }
        }
    }

    /// Adds every ring of `region` with its labels.
    pub(crate) fn add_region(&mut self, region: &SafeRegion, shape: ShapeType) {
        for ring in region.rings() {
            self.add_ring(ring.vertices(), |i| Tag::Label(ring.labels()[i]), shape);
        }
    }

    /// Runs the boolean and returns tagged polygons.
    ///
    /// Fill rule *positive*: a point is inside a shape where its rings wind around it a
    /// positive number of times. Valid regions (outer rings counter-clockwise, holes
    /// clockwise) come out the same under every rule; the difference is in broken input.
    /// Under non-zero or even-odd a clockwise hole nested inside another hole (winding −1)
    /// would be filled: free space invented where two scans both said "obstacle". Under
    /// this rule it stays outside, and so does a loop an outer ring makes backwards (a
    /// backwards loop of a hole still winds positive and is filled). Every stand-alone ring
    /// added (bands, cut shapes, scan rings) is counter-clockwise.
    pub(crate) fn run(mut self, rule: OverlayRule) -> Vec<TaggedPolygon> {
        let shapes = self.overlay.build_vector_shapes(rule, FillRule::Positive);
        shapes
            .into_iter()
            .filter_map(|shape| {
                let mut rings = shape.into_iter().map(|path| TaggedRing {
                    points: path.iter().map(|e| from_grid(e.a)).collect(),
                    tags: path.iter().map(|e| e.data).collect(),
                });
                let outer = rings.next().filter(|r| r.points.len() >= 3)?;
                let mut poly = vec![outer];
                poly.extend(rings.filter(|r| r.points.len() >= 3));
                Some(poly)
            })
            .collect()
    }
}

/// Turns tagged boolean output into a region (`Cut` edges become `Free`).
pub(crate) fn into_region(polygons: Vec<TaggedPolygon>) -> SafeRegion {
    let ring = |r: TaggedRing| {
        let labels = r.tags.iter().map(|t| t.label()).collect();
        Ring::new(r.points, labels).unwrap_or_else(|e| unreachable!("boolean output ring: {e}"))
    };
    SafeRegion::from_polygons_unchecked(
        polygons
            .into_iter()
            .map(|p| {
                let mut rings = p.into_iter().map(ring);
                let outer = rings.next().unwrap_or_else(|| unreachable!("non-empty polygon"));
                Polygon { outer, holes: rings.collect() }
            })
            .collect(),
    )
}

/// A region rebuilt from possibly self-intersecting labelled rings (positive fill: see
/// [`Boolean::run`]).
pub(crate) fn normalize(rings: &[(Vec<Point2>, Vec<EdgeLabel>)]) -> SafeRegion {
    let mut b = Boolean::new(rings.iter().map(|r| r.0.len()).sum());
    for (points, labels) in rings {
        b.add_ring(points, |i| Tag::Label(labels[i]), ShapeType::Subject);
    }
    into_region(b.run(OverlayRule::Subject))
}

/// Area of a tagged polygon (outer minus holes).
pub(crate) fn tagged_area(poly: &TaggedPolygon) -> f64 {
    poly.iter().map(|r| crate::geom::signed_area(&r.points)).sum()
}
