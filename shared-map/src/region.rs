//! The safe region: polygons with holes whose every boundary edge carries an
//! [`EdgeLabel`].
//!
//! Invariants (checked by [`SafeRegion::validate`], guaranteed for every region this crate
//! builds): each ring has ≥ 3 vertices and one label per edge; outer rings are
//! counter-clockwise and holes clockwise, so free space is always on the **left** of an
//! edge and its right-hand normal points into the unknown or into the wall; no two edges
//! cross. Islands (free-standing obstacles) are holes.

use crate::geom::{Point2, perimeter, point_in_ring, segment_intersection, signed_area};
use crate::label::EdgeLabel;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// A closed boundary ring. Edge `i` runs from `vertices[i]` to `vertices[(i+1) % n]`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Ring {
    vertices: Vec<Point2>,
    labels: Vec<EdgeLabel>,
}

/// One labelled boundary edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Edge {
    /// Start (free space on the left when walking from `a` to `b`).
    pub a: Point2,
    /// End.
    pub b: Point2,
    /// What lies beyond.
    pub label: EdgeLabel,
}

impl Edge {
    /// Length in metres.
    pub fn length(&self) -> f64 {
        self.a.distance(self.b)
    }
}

/// Why a region or ring is not valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegionError {
    /// `vertices` and `labels` differ in length.
    #[error("ring has {vertices} vertices but {labels} labels")]
    LabelCount {
        /// Vertex count.
        vertices: usize,
        /// Label count.
        labels: usize,
    },
    /// Fewer than 3 vertices.
    #[error("ring has only {0} vertices")]
    TooFewVertices(usize),
    /// A coordinate is NaN or infinite.
    #[error("ring has a non-finite vertex")]
    NonFinite,
    /// An outer ring is not counter-clockwise or a hole not clockwise.
    #[error("polygon {polygon}: ring {ring} has the wrong orientation (signed area {area})")]
    Orientation {
        /// Polygon index.
        polygon: usize,
        /// Ring index (0 = outer).
        ring: usize,
        /// Its signed area.
        area: f64,
    },
    /// Two edges cross.
    #[error("edges cross near ({x:.4}, {y:.4})")]
    SelfIntersection {
        /// Crossing point x.
        x: f64,
        /// Crossing point y.
        y: f64,
    },
    /// A hole is not inside its outer ring.
    #[error("polygon {0}: a hole lies outside its outer ring")]
    HoleOutside(usize),
    /// A hole lies inside another hole of the same polygon (an island needs a polygon of
    /// its own: a hole in a hole would read as free under some fill rules).
    #[error("polygon {0}: a hole lies inside another hole")]
    NestedHoles(usize),
    /// Two polygons overlap: one lies in the other's free area, not in one of its holes.
    #[error("polygons {0} and {1} overlap")]
    Overlap(usize, usize),
}

impl Ring {
    /// A ring from vertices and one label per edge.
    pub fn new(vertices: Vec<Point2>, labels: Vec<EdgeLabel>) -> Result<Self, RegionError> {
        if vertices.len() != labels.len() {
            return Err(RegionError::LabelCount { vertices: vertices.len(), labels: labels.len() });
        }
        if vertices.len() < 3 {
            return Err(RegionError::TooFewVertices(vertices.len()));
        }
        if !vertices.iter().all(|p| p.is_finite()) {
            return Err(RegionError::NonFinite);
        }
        Ok(Self { vertices, labels })
    }

    /// A ring with every edge labelled `label`.
    pub fn uniform(vertices: Vec<Point2>, label: EdgeLabel) -> Result<Self, RegionError> {
        let labels = vec![label; vertices.len()];
        Self::new(vertices, labels)
    }

    /// The vertices.
    pub fn vertices(&self) -> &[Point2] {
        &self.vertices
    }

    /// The edge labels (`labels()[i]` belongs to the edge leaving `vertices()[i]`).
    pub fn labels(&self) -> &[EdgeLabel] {
        &self.labels
    }

    /// Number of vertices (= number of edges).
    pub fn len(&self) -> usize {
        self.vertices.len()
    }

    /// `true` for a ring without vertices (never produced by this crate).
    pub fn is_empty(&self) -> bool {
        self.vertices.is_empty()
    }

    /// The labelled edges in order.
    pub fn edges(&self) -> impl Iterator<Item = Edge> + '_ {
        let n = self.vertices.len();
        (0..n).map(move |i| Edge {
            a: self.vertices[i],
            b: self.vertices[(i + 1) % n],
            label: self.labels[i],
        })
    }

    /// Signed area (> 0 counter-clockwise).
    pub fn signed_area(&self) -> f64 {
        signed_area(&self.vertices)
    }

    /// Perimeter.
    pub fn perimeter(&self) -> f64 {
        perimeter(&self.vertices)
    }

    pub(crate) fn labels_mut(&mut self) -> &mut [EdgeLabel] {
        &mut self.labels
    }
}

/// One connected piece of safe region.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Polygon {
    /// Outer boundary, counter-clockwise.
    pub outer: Ring,
    /// Holes (islands, unexplored pockets), clockwise.
    pub holes: Vec<Ring>,
}

impl Polygon {
    /// Area of the polygon minus its holes.
    pub fn area(&self) -> f64 {
        self.outer.signed_area() + self.holes.iter().map(Ring::signed_area).sum::<f64>()
    }

    /// Outer ring first, then the holes.
    pub fn rings(&self) -> impl Iterator<Item = &Ring> {
        std::iter::once(&self.outer).chain(self.holes.iter())
    }

    /// `true` when `p` is inside the outer ring and outside every hole.
    pub fn contains(&self, p: Point2) -> bool {
        point_in_ring(p, self.outer.vertices())
            && !self.holes.iter().any(|h| point_in_ring(p, h.vertices()))
    }
}

/// The known-free area: a set of disjoint labelled polygons with holes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct SafeRegion {
    polygons: Vec<Polygon>,
}

impl SafeRegion {
    /// The empty region (nothing known yet).
    pub fn empty() -> Self {
        Self::default()
    }

    /// A region from polygons, checked with [`validate`](Self::validate).
    pub fn new(polygons: Vec<Polygon>) -> Result<Self, RegionError> {
        let region = Self { polygons };
        region.validate()?;
        Ok(region)
    }

    /// Without validation: for polygons this crate just built.
    pub(crate) fn from_polygons_unchecked(polygons: Vec<Polygon>) -> Self {
        Self { polygons }
    }

    /// The union of labelled rings (each counter-clockwise; they may overlap or touch) as a
    /// valid region, through the boolean engine. `labels[i]` labels the edge leaving
    /// `points[i]`.
    ///
    /// ```
    /// use shared_map::{EdgeLabel, Point2, SafeRegion};
    /// let square = |x: f64| {
    ///     let p = vec![
    ///         Point2::new(x, 0.0),
    ///         Point2::new(x + 1.0, 0.0),
    ///         Point2::new(x + 1.0, 1.0),
    ///         Point2::new(x, 1.0),
    ///     ];
    ///     (p, vec![EdgeLabel::Free; 4])
    /// };
    /// // Two unit squares sharing an edge: one 2 m² rectangle.
    /// let r = SafeRegion::from_rings(&[square(0.0), square(1.0)]);
    /// assert_eq!(r.polygons().len(), 1);
    /// assert!((r.area() - 2.0).abs() < 1e-6);
    /// ```
    pub fn from_rings(rings: &[(Vec<Point2>, Vec<EdgeLabel>)]) -> Self {
        crate::overlay::normalize(rings)
    }

    /// This region with every vertex moved by `snap` (the wire rounds coordinates to
    /// `f32`), still valid. Rounding moves a vertex by up to half a unit in the last place
    /// (~0.24 µm at 4 m), enough to push it across an edge it nearly touches: booleans
    /// leave such near-contacts, and the receiver would reject the whole map. Vertices that
    /// snap together merge; a ring that collapses is dropped; if any crossing is left, the
    /// snapped rings are rebuilt through the boolean engine (which resolves crossings) and
    /// snapped again, a few times at most. Errs only if that does not settle.
    ///
    /// ```
    /// use shared_map::{EdgeLabel, Point2, SafeRegion};
    /// use shared_map::region::{Polygon, Ring};
    /// let solid = EdgeLabel::Solid { observations: 1, sigma_mm: 5 };
    /// let square = |x0: f64, y0: f64, x1: f64, y1: f64| {
    ///     let v = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
    ///     let ring = Ring::new(v.iter().map(|&(x, y)| Point2::new(x, y)).collect(), vec![solid; 4]);
    ///     Polygon { outer: ring.unwrap(), holes: vec![] }
    /// };
    /// // Two rooms 0.1 nm apart: valid in f64; rounded to f32 their walls overlap.
    /// let region =
    ///     SafeRegion::new(vec![square(0.0, 0.0, 1.0, 1.0), square(1.0 + 1e-10, 0.2, 2.0, 0.8)])
    ///         .unwrap();
    /// let to_f32 = |p: Point2| Point2::new(f64::from(p.x as f32), f64::from(p.y as f32));
    /// let rounded: Vec<Polygon> = region
    ///     .polygons()
    ///     .iter()
    ///     .map(|p| {
    ///         let v = p.outer.vertices().iter().map(|&q| to_f32(q)).collect();
    ///         Polygon { outer: Ring::new(v, p.outer.labels().to_vec()).unwrap(), holes: vec![] }
    ///     })
    ///     .collect();
    /// assert!(SafeRegion::new(rounded).is_err(), "plain rounding breaks it");
    /// let snapped = region.snapped(to_f32).unwrap();
    /// assert!(snapped.validate().is_ok());
    /// assert!(snapped.rings().flat_map(|r| r.vertices()).all(|&p| to_f32(p) == p));
    /// assert!((snapped.area() - region.area()).abs() < 1e-6);
    /// ```
    pub fn snapped(&self, snap: impl Fn(Point2) -> Point2) -> Result<SafeRegion, RegionError> {
        let snap_ring = |ring: &Ring| -> Option<(Vec<Point2>, Vec<EdgeLabel>)> {
            let points: Vec<Point2> = ring.vertices.iter().map(|&p| snap(p)).collect();
            let n = points.len();
            // Edge i from points[i] to points[i + 1]: drop the zero-length ones (the edge
            // before keeps its label and now ends where the dropped one went).
            let (mut kept_points, mut kept_labels) = (Vec::with_capacity(n), Vec::with_capacity(n));
            for i in 0..n {
                if points[i] != points[(i + 1) % n] {
                    kept_points.push(points[i]);
                    kept_labels.push(ring.labels[i]);
                }
            }
            (kept_points.len() >= 3 && signed_area(&kept_points).abs() > 0.0)
                .then_some((kept_points, kept_labels))
        };
        let mut current = self.clone();
        let mut last_error = None;
        for attempt in 0..4 {
            let mut polygons = Vec::with_capacity(current.polygons.len());
            for poly in &current.polygons {
                let Some((vertices, labels)) = snap_ring(&poly.outer) else { continue };
                let holes = poly
                    .holes
                    .iter()
                    .filter_map(snap_ring)
                    .map(|(vertices, labels)| Ring { vertices, labels })
                    .collect();
                polygons.push(Polygon { outer: Ring { vertices, labels }, holes });
            }
            let candidate = Self { polygons };
            match candidate.validate() {
                Ok(()) => return Ok(candidate),
                Err(e) if attempt < 3 => {
                    last_error = Some(e);
                    let rings: Vec<(Vec<Point2>, Vec<EdgeLabel>)> =
                        candidate.rings().map(|r| (r.vertices.clone(), r.labels.clone())).collect();
                    current = crate::overlay::normalize(&rings);
                }
                Err(e) => last_error = Some(e),
            }
        }
        Err(last_error.unwrap_or_else(|| unreachable!("four attempts made")))
    }

    /// The polygons.
    pub fn polygons(&self) -> &[Polygon] {
        &self.polygons
    }

    pub(crate) fn polygons_mut(&mut self) -> &mut [Polygon] {
        &mut self.polygons
    }

    pub(crate) fn polygons_vec_mut(&mut self) -> &mut Vec<Polygon> {
        &mut self.polygons
    }

    /// `true` when nothing is known.
    pub fn is_empty(&self) -> bool {
        self.polygons.is_empty()
    }

    /// Every ring of every polygon.
    pub fn rings(&self) -> impl Iterator<Item = &Ring> {
        self.polygons.iter().flat_map(Polygon::rings)
    }

    /// Every labelled edge.
    pub fn edges(&self) -> impl Iterator<Item = Edge> + '_ {
        self.rings().flat_map(Ring::edges)
    }

    /// Total area, m².
    pub fn area(&self) -> f64 {
        self.polygons.iter().map(Polygon::area).sum()
    }

    /// Total length of free (unexplored) edges, metres.
    pub fn free_edge_length(&self) -> f64 {
        self.edges().filter(|e| e.label.is_free()).map(|e| e.length()).sum()
    }

    /// Total length of solid (wall) edges, metres.
    pub fn solid_edge_length(&self) -> f64 {
        self.edges().filter(|e| e.label.is_solid()).map(|e| e.length()).sum()
    }

    /// Total number of vertices.
    pub fn vertex_count(&self) -> usize {
        self.rings().map(Ring::len).sum()
    }

    /// `true` when `p` lies inside the region.
    pub fn contains(&self, p: Point2) -> bool {
        self.polygons.iter().any(|poly| poly.contains(p))
    }

    /// Checks every invariant in the module docs. Near-linear: edges are bucketed on a grid
    /// before the pairwise crossing test.
    pub fn validate(&self) -> Result<(), RegionError> {
        for (pi, poly) in self.polygons.iter().enumerate() {
            for (ri, ring) in poly.rings().enumerate() {
                Ring::new(ring.vertices.clone(), ring.labels.clone())?;
                let area = ring.signed_area();
                if (ri == 0) != (area > 0.0) {
                    return Err(RegionError::Orientation { polygon: pi, ring: ri, area });
                }
            }
        }
        let edges: Vec<Edge> = self.edges().collect();
        let grid = EdgeGrid::new(&edges);
        grid.check_crossings()?;
        self.check_nesting(&grid)
    }

    /// With no two edges crossing, rings are either disjoint or nested, so one point just
    /// inside each ring decides: a hole's outside must lie in its polygon's outer ring, its
    /// inside in no other hole of its polygon; a polygon's inside in no other polygon's
    /// free area. Point-in-ring tests count crossings of a ray along the edge grid, so the
    /// cost follows the edges near each ray, not rings × vertices (a comb with thousands
    /// of islands in its notches is network input too).
    fn check_nesting(&self, grid: &EdgeGrid<'_>) -> Result<(), RegionError> {
        // Ring numbers in `edges()` order: polygon by polygon, outer ring first.
        let mut ring_of_edge: Vec<usize> = Vec::with_capacity(grid.edges.len());
        let mut first_ring: Vec<usize> = Vec::with_capacity(self.polygons.len());
        let mut rings = 0;
        for poly in &self.polygons {
            first_ring.push(rings);
            for ring in poly.rings() {
                ring_of_edge.extend(std::iter::repeat_n(rings, ring.len()));
                rings += 1;
            }
        }
        // For a probe: the rings around it (an odd number of crossings along a ray).
        let around = |p: Point2| -> Vec<usize> {
            let mut count: HashMap<usize, usize> = HashMap::new();
            for e in grid.crossings(p) {
                *count.entry(ring_of_edge[e]).or_default() += 1;
            }
            let mut odd: Vec<usize> =
                count.into_iter().filter(|&(_, c)| c % 2 == 1).map(|(r, _)| r).collect();
            odd.sort_unstable();
            odd
        };
        for (pi, poly) in self.polygons.iter().enumerate() {
            let outer = first_ring[pi];
            let holes = outer + 1..=outer + poly.holes.len();
            for (hi, hole) in poly.holes.iter().enumerate() {
                let this = outer + 1 + hi;
                if !around(probe(hole, false)).contains(&outer) {
                    return Err(RegionError::HoleOutside(pi));
                }
                if around(probe(hole, true)).iter().any(|&r| r != this && holes.contains(&r)) {
                    return Err(RegionError::NestedHoles(pi));
                }
            }
        }
        for (pi, poly) in self.polygons.iter().enumerate() {
            let inside = around(probe(&poly.outer, true));
            for (pj, other) in self.polygons.iter().enumerate() {
                let outer = first_ring[pj];
                if pj == pi || !inside.contains(&outer) {
                    continue;
                }
                let holes = outer + 1..=outer + other.holes.len();
                if !inside.iter().any(|r| holes.contains(r)) {
                    return Err(RegionError::Overlap(pi.min(pj), pi.max(pj)));
                }
            }
        }
        Ok(())
    }
}

/// A point next to the middle of `ring`'s longest edge: inside the area the ring encloses
/// (`inside`; for a hole, the hole) or just outside it. The offset is a thousandth of that
/// edge, at least 10 µm: beyond the f32 pinch tolerance of the crossing check, so a pinch
/// at the edge's middle cannot put the probe on the wrong side.
pub(crate) fn probe(ring: &Ring, inside: bool) -> Point2 {
    let e = ring
        .edges()
        .max_by(|a, b| a.length().total_cmp(&b.length()))
        .unwrap_or_else(|| unreachable!("≥3 vertices"));
    let mid = (e.a + e.b) * 0.5;
    let right = (e.b - e.a).normalized().right_normal();
    // A clockwise ring (a hole) encloses the area on its right, a counter-clockwise one
    // (an outer ring) the area on its left.
    let enclosed_side = if ring.signed_area() > 0.0 { -1.0 } else { 1.0 };
    let side = if inside { enclosed_side } else { -enclosed_side };
    mid + right * (side * (e.length() * 1e-3).max(1e-5).min(0.25 * e.length()))
}

/// Every edge of a region on a grid of cells twice the mean edge length, each edge filed
/// under the cells it passes (never its bounding box).
struct EdgeGrid<'a> {
    edges: &'a [Edge],
    cell: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
    /// Smallest and largest occupied column and row.
    cols: (i64, i64),
    rows: (i64, i64),
}

impl<'a> EdgeGrid<'a> {
    fn new(edges: &'a [Edge]) -> Self {
        let total: f64 = edges.iter().map(Edge::length).sum();
        // (The floor only guards against zero: a millimetre floor put every edge of a map
        // folded into a millimetre in one bucket, a quadratic check.)
        let cell = (total / edges.len().max(1) as f64).max(1e-7) * 2.0;
        let mut buckets: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        let (mut cols, mut rows) = ((i64::MAX, i64::MIN), (i64::MAX, i64::MIN));
        for (i, e) in edges.iter().enumerate() {
            for key in crate::cells::cells_along(e.a, e.b, 0.0, cell) {
                cols = (cols.0.min(key.0), cols.1.max(key.0));
                rows = (rows.0.min(key.1), rows.1.max(key.1));
                buckets.entry(key).or_default().push(i);
            }
        }
        Self { edges, cell, buckets, cols, rows }
    }

    /// Edges crossed by a ray from `p` along the axis that leaves the grid soonest (each
    /// counted once, in the cell holding the crossing; half-open, so a vertex on the ray
    /// counts once). Any ray's crossing parity decides point-in-ring; the shortest keeps
    /// a probe beside a long comb from walking all its teeth.
    fn crossings(&self, p: Point2) -> Vec<usize> {
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a grid key of coordinates checked finite and bounded"
        )]
        let key = |v: f64| (v / self.cell).floor() as i64;
        let (col, row) = (key(p.x), key(p.y));
        // (cells to walk, along x?, towards +?)
        let options = [
            (self.cols.1 - col, true, true),
            (col - self.cols.0, true, false),
            (self.rows.1 - row, false, true),
            (row - self.rows.0, false, false),
        ];
        let (steps, along_x, forward) =
            options.into_iter().min_by_key(|o| o.0.max(0)).unwrap_or((0, true, true));
        let mut out = Vec::new();
        for k in 0..=steps.max(0) {
            let (c, r) = match (along_x, forward) {
                (true, true) => (col + k, row),
                (true, false) => (col - k, row),
                (false, true) => (col, row + k),
                (false, false) => (col, row - k),
            };
            let Some(ids) = self.buckets.get(&(c, r)) else { continue };
            for &i in ids {
                let e = self.edges[i];
                // Swap axes for a vertical ray: the same test in (y, x).
                let (a, b, q) = if along_x {
                    (e.a, e.b, p)
                } else {
                    (Point2::new(e.a.y, e.a.x), Point2::new(e.b.y, e.b.x), Point2::new(p.y, p.x))
                };
                if (a.y > q.y) == (b.y > q.y) {
                    continue;
                }
                let t = a.x + (q.y - a.y) * (b.x - a.x) / (b.y - a.y);
                let ahead = if forward { t > q.x } else { t < q.x };
                let here = key(t) == if along_x { c } else { r };
                if ahead && here {
                    out.push(i);
                }
            }
        }
        out
    }

    /// Fails on any proper crossing or collinear overlap between two edges.
    fn check_crossings(&self) -> Result<(), RegionError> {
        check_crossings_in(self.edges, &self.buckets)
    }
}

/// Fails on any proper crossing or collinear overlap between two edges (touching at a
/// vertex is allowed: boolean results may pinch at a point). Pairs are only tested within
/// a grid cell.
fn check_crossings_in(
    edges: &[Edge],
    buckets: &HashMap<(i64, i64), Vec<usize>>,
) -> Result<(), RegionError> {
    let eps = 1e-9;
    for ids in buckets.values() {
        for (k, &i) in ids.iter().enumerate() {
            for &j in &ids[k + 1..] {
                let (e, f) = (edges[i], edges[j]);
                let r = e.b - e.a;
                let s = f.b - f.a;
                if r.cross(s).abs() < 1e-14 {
                    // Parallel: invalid only if collinear and overlapping along a length.
                    if (f.a - e.a).cross(r).abs() < 1e-12 && r.dot(r) > 0.0 {
                        let t0 = (f.a - e.a).dot(r) / r.dot(r);
                        let t1 = (f.b - e.a).dot(r) / r.dot(r);
                        let (lo, hi) = (t0.min(t1), t0.max(t1));
                        if hi.min(1.0) - lo.max(0.0) > eps {
                            let p = e.a + r * lo.max(0.0);
                            return Err(RegionError::SelfIntersection { x: p.x, y: p.y });
                        }
                    }
                } else if let Some((t, u)) = segment_intersection(e.a, e.b, f.a, f.b)
                    && t > eps
                    && t < 1.0 - eps
                    && u > eps
                    && u < 1.0 - eps
                {
                    let p = e.a + r * t;
                    // Maps travel as f32: a vertex that touches another edge (booleans
                    // leave such pinches) can land a fraction of a micrometre on its far
                    // side. A crossing that close to an end point is that touch.
                    let tol = 1e-6 + 2.5e-7 * p.x.abs().max(p.y.abs());
                    if [e.a, e.b, f.a, f.b].iter().any(|q| q.distance(p) <= tol) {
                        continue;
                    }
                    return Err(RegionError::SelfIntersection { x: p.x, y: p.y });
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_touch_moved_by_f32_rounding_is_not_a_crossing_but_a_real_crossing_is() {
        // A ring whose fourth vertex touches the first edge, then lands 0.2 µm past it
        // (what an f32 round trip of coordinates near 4 m can do).
        let ring = |dip_m: f64| {
            Ring::uniform(
                vec![
                    Point2::new(4.0, 4.0),
                    Point2::new(5.0, 4.0),
                    Point2::new(5.0, 5.0),
                    Point2::new(4.5, 4.0 - dip_m),
                    Point2::new(4.0, 5.0),
                ],
                EdgeLabel::Free,
            )
        };
        let crossings = |r: Ring| {
            let edges = r.edges().collect::<Vec<_>>();
            EdgeGrid::new(&edges).check_crossings()
        };
        let near = ring(2e-7).unwrap_or_else(|e| panic!("{e}"));
        assert!(crossings(near).is_ok());
        let far = ring(0.1).unwrap_or_else(|e| panic!("{e}"));
        assert!(crossings(far).is_err(), "a crossing 0.1 m deep");
    }

    fn square(x0: f64, y0: f64, s: f64) -> Vec<Point2> {
        vec![
            Point2::new(x0, y0),
            Point2::new(x0 + s, y0),
            Point2::new(x0 + s, y0 + s),
            Point2::new(x0, y0 + s),
        ]
    }

    #[test]
    fn square_with_hole_is_valid_and_measured() {
        let outer = Ring::uniform(square(0.0, 0.0, 4.0), EdgeLabel::solid(0.01)).unwrap();
        let mut hole_pts = square(1.0, 1.0, 1.0);
        hole_pts.reverse();
        let hole = Ring::uniform(hole_pts, EdgeLabel::solid(0.01)).unwrap();
        let region = SafeRegion::new(vec![Polygon { outer, holes: vec![hole] }]).unwrap();
        assert!((region.area() - 15.0).abs() < 1e-12);
        assert!((region.solid_edge_length() - 20.0).abs() < 1e-12);
        assert!(region.contains(Point2::new(3.0, 3.0)));
        assert!(!region.contains(Point2::new(1.5, 1.5)));
    }

    #[test]
    fn bow_tie_and_wrong_orientation_are_rejected() {
        let bow = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(1.0, 0.0),
            Point2::new(0.0, 1.0),
        ];
        let ring = Ring::uniform(bow, EdgeLabel::Free).unwrap();
        let err = SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }]).unwrap_err();
        assert!(matches!(
            err,
            RegionError::Orientation { .. } | RegionError::SelfIntersection { .. }
        ));

        let mut cw = square(0.0, 0.0, 1.0);
        cw.reverse();
        let ring = Ring::uniform(cw, EdgeLabel::Free).unwrap();
        let err = SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }]).unwrap_err();
        assert!(matches!(err, RegionError::Orientation { .. }));
    }

    #[test]
    fn ring_constructor_checks_its_inputs() {
        assert!(Ring::new(square(0.0, 0.0, 1.0), vec![EdgeLabel::Free; 3]).is_err());
        assert!(
            Ring::uniform(vec![Point2::new(0.0, 0.0), Point2::new(1.0, 0.0)], EdgeLabel::Free)
                .is_err()
        );
        assert!(Ring::uniform(vec![Point2::new(f64::NAN, 0.0); 3], EdgeLabel::Free).is_err());
    }
}
