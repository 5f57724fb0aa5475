//! The eroded map kept up to date as the map grows: erode only where the map changed.
//!
//! [`eroded`] offsets the whole map on every call, and the offset is most of an NBV
//! decision's time (about 10 µs per map vertex). But a merge changes the map only near the
//! scan, and erosion is *local*: whether a point `p` survives depends only on the map
//! within the erosion's reach `R` of `p` ([`erosion_reach_m`]: the depth plus the seam
//! weld and the simplifications). So after a change only points within `R` of it can
//! change their answer.
//!
//! [`ErodedMap::update`] finds what changed and re-erodes only there:
//!
//! 1. **What changed.** Boundary segments of the old and the new map, keyed on the
//!    0.1 mm grid every boolean works on, are compared as multisets. The segments in one
//!    map only (the symmetric difference) bound Δ, the area that is free in exactly one
//!    of the two maps: a point is in Δ when a ray from it crosses those segments an odd
//!    number of times (the segments both maps share cancel out).
//! 2. **The window.** On a grid of cells `C = R + 1 cm` wide (fixed, so seams of
//!    successive updates line up), the cells along those
//!    segments plus the cells whose centre lies in Δ (a scan-line fill) cover Δ. Grown by
//!    one ring of cells they give `W_in` (every point outside it is more than `R` from Δ,
//!    so its answer is unchanged); grown by one more, `W_out`.
//! 3. **Re-erode the window.** `erode(map ∩ W_out) ∩ W_in` is the new answer inside
//!    `W_in` (the cut along `W_out`'s border is a fake wall, but it lies more than `R`
//!    outside `W_in`). Outside `W_in` the old pieces stay: `(old − W_in) ∪ new`, the new
//!    part kept a millimetre past `W_in` so the two always overlap and join.
//!
//! Both parts are conservative erosions of the new map (each keeps every point at least
//! the clearance from every wall), so their union is too. It is not bit-identical to a
//! full [`eroded`]: the simplifications see different rings, and the two parts meet along
//! `W_in`'s border with sub-centimetre steps; the differential test bounds the difference.
//! Each seam adds a vertex or two where a piece's boundary crosses it (the cut, and a
//! step where the two parts' simplifications disagree), and seams from earlier updates
//! stay: left alone, the pieces gain vertices with every update (seen: 44 % more than a
//! whole-map erosion after 70 updates), and every extra reflex corner is a node of the
//! path planner's graph. Seam vertices are easy to count (they lie on the grid's lines),
//! so once more than [`MAX_SEAM_SHARE`] of the vertices are seam vertices, and whenever a
//! change is too big for a window to pay (most of the map), the whole map is eroded again.
//!
//! ```
//! use shared_map::eroded_map::ErodedMap;
//! use shared_map::reachable::{FreeShape, eroded};
//! use shared_map::{EdgeLabel, Point2, SafeRegion};
//! let p = Point2::new;
//! let room = vec![p(0.0, 0.0), p(20.0, 0.0), p(20.0, 10.0), p(0.0, 10.0)];
//! // The same hall with a 1 × 1 m alcove seen in its north wall.
//! let alcove = vec![p(9.5, 9.9), p(10.5, 9.9), p(10.5, 11.0), p(9.5, 11.0)];
//! let before = SafeRegion::from_rings(&[(room.clone(), vec![EdgeLabel::Free; 4])]);
//! let after = SafeRegion::from_rings(&[
//!     (room, vec![EdgeLabel::Free; 4]),
//!     (alcove, vec![EdgeLabel::Free; 4]),
//! ]);
//! let mut held = ErodedMap::new(0.2);
//! held.update(&before);
//! held.update(&after); // only the north strip is eroded again
//! assert_eq!((held.stats().full, held.stats().windowed), (1, 1));
//! let area = |pieces: &[FreeShape]| pieces.iter().map(FreeShape::area).sum::<f64>();
//! assert!((area(held.pieces()) - area(&eroded(&after, 0.2))).abs() < 1e-3);
//! ```

use crate::cells::cells_along;
use crate::geom::Point2;
use crate::metrics::region_shapes;
use crate::reachable::{FreeShape, Shapes, eroded_shapes, erosion_reach_m, from_shapes, to_shapes};
use crate::region::SafeRegion;
use i_overlay::core::fill_rule::FillRule;
use i_overlay::core::overlay_rule::OverlayRule;
use i_overlay::float::simplify::SimplifyShape;
use i_overlay::float::single::SingleFloatOverlay;
use std::collections::{BTreeMap, HashSet};

/// A boundary segment on the 0.1 mm grid: `(ax, ay, bx, by)` in tenths of a millimetre.
type SegmentKey = (i64, i64, i64, i64);

/// Grid of the segment keys, metres (the booleans' grid).
const KEY_M: f64 = 1e-4;

/// A window covering more than this share of the map's cells erodes the whole map instead.
const FULL_SHARE: f64 = 0.5;

/// A window of more cells than this erodes the whole map instead (a bound on the work and
/// memory of one update, whatever the map).
const MAX_WINDOW_CELLS: f64 = 1_048_576.0;

/// Pieces with more than this share of their vertices on window seams are eroded afresh.
pub const MAX_SEAM_SHARE: f64 = 0.05;

/// A vertex this close to a grid line lies on a seam, metres, at least: the booleans snap
/// to a grid that grows with the map's extent (about 10⁻⁷ m at 50 m, 2·10⁻⁶ m at 1 km),
/// so the tolerance is also 10⁻⁸ of the largest coordinate. A vertex from anywhere else is
/// that close to a line about once in 10⁵ (10⁴ for a map 10 km across).
const ON_SEAM_M: f64 = 1e-6;

/// How an [`ErodedMap`] answered its updates.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ErosionStats {
    /// Whole-map erosions (the first, and changes too big for a window).
    pub full: u64,
    /// Updates that re-eroded a window.
    pub windowed: u64,
    /// Updates on an unchanged map (nothing eroded).
    pub unchanged: u64,
}

/// The map eroded by one clearance, updated where the map changes.
#[derive(Debug, Clone)]
pub struct ErodedMap {
    clearance_m: f64,
    /// The boundary segments of the map `pieces` belong to, sorted.
    segments: Vec<SegmentKey>,
    pieces: Vec<FreeShape>,
    stats: ErosionStats,
}

impl ErodedMap {
    /// An erosion by `clearance_m` of the empty map.
    pub fn new(clearance_m: f64) -> Self {
        Self {
            clearance_m,
            segments: Vec::new(),
            pieces: Vec::new(),
            stats: ErosionStats::default(),
        }
    }

    /// The clearance eroded by, metres.
    pub fn clearance_m(&self) -> f64 {
        self.clearance_m
    }

    /// The eroded pieces of the map last given to [`update`](Self::update).
    pub fn pieces(&self) -> &[FreeShape] {
        &self.pieces
    }

    /// How the updates were answered.
    pub fn stats(&self) -> ErosionStats {
        self.stats
    }

    /// Brings the pieces up to date with `map` (see the module docs).
    pub fn update(&mut self, map: &SafeRegion) -> &[FreeShape] {
        let mut segments = segment_keys(map);
        segments.sort_unstable();
        let changed = symmetric_difference(&self.segments, &segments);
        if changed.is_empty() {
            self.stats.unchanged += 1;
            return &self.pieces;
        }
        let first = self.segments.is_empty();
        self.segments = segments;
        if map.is_empty() {
            self.pieces.clear();
            self.stats.full += 1;
            return &self.pieces;
        }
        let reach_m = erosion_reach_m(self.clearance_m);
        let cell_m = cell_size_m(reach_m);
        let (seams, all) = seam_vertices(&self.pieces, cell_m);
        let seamed = seams as f64 > MAX_SEAM_SHARE * all as f64;
        let windows = if first || seamed { None } else { Windows::around(&changed, cell_m, map) };
        match windows {
            Some(w) => {
                let clip =
                    region_shapes(map).overlay(&w.outer, OverlayRule::Intersect, FillRule::NonZero);
                let new_part = eroded_shapes(clip, self.clearance_m).overlay(
                    &w.inner_overlap,
                    OverlayRule::Intersect,
                    FillRule::NonZero,
                );
                let old_part = to_shapes(&self.pieces).overlay(
                    &w.inner,
                    OverlayRule::Difference,
                    FillRule::NonZero,
                );
                self.pieces =
                    from_shapes(old_part.overlay(&new_part, OverlayRule::Union, FillRule::NonZero));
                self.stats.windowed += 1;
            }
            None => {
                self.pieces = from_shapes(eroded_shapes(region_shapes(map), self.clearance_m));
                self.stats.full += 1;
            }
        }
        &self.pieces
    }
}

/// The window grid's cell size for an erosion reach, metres: one cell covers the reach.
fn cell_size_m(reach_m: f64) -> f64 {
    reach_m + 0.01
}

/// (vertices on a seam of the `cell_m` grid, all vertices) of `pieces`.
fn seam_vertices(pieces: &[FreeShape], cell_m: f64) -> (usize, usize) {
    let extent = pieces
        .iter()
        .flat_map(FreeShape::rings)
        .flatten()
        .fold(0.0f64, |m, p| m.max(p.x.abs()).max(p.y.abs()));
    let tolerance = ON_SEAM_M.max(1e-8 * extent);
    // The old part is cut on the line, the new part a millimetre past it.
    let on_line = |v: f64| {
        let off = ((v / cell_m).round() * cell_m - v).abs();
        off < tolerance || (off - OVERLAP_M).abs() < tolerance
    };
    let mut seams = 0;
    let mut all = 0;
    for p in pieces.iter().flat_map(FreeShape::rings).flatten() {
        all += 1;
        if on_line(p.x) || on_line(p.y) {
            seams += 1;
        }
    }
    (seams, all)
}

#[expect(
    clippy::cast_possible_truncation,
    reason = "map coordinates are bounded (±10 km, checked at the input), so keys fit i64"
)]
fn key(v: f64) -> i64 {
    (v / KEY_M).round() as i64
}

fn segment_keys(map: &SafeRegion) -> Vec<SegmentKey> {
    map.edges().map(|e| (key(e.a.x), key(e.a.y), key(e.b.x), key(e.b.y))).collect()
}

/// The segments in exactly one of two sorted multisets.
fn symmetric_difference(old: &[SegmentKey], new: &[SegmentKey]) -> Vec<SegmentKey> {
    let (mut i, mut j) = (0, 0);
    let mut out = Vec::new();
    while i < old.len() || j < new.len() {
        match (old.get(i), new.get(j)) {
            (Some(a), Some(b)) if a == b => {
                i += 1;
                j += 1;
            }
            (Some(a), Some(b)) if a < b => {
                out.push(*a);
                i += 1;
            }
            (Some(_), Some(b)) | (None, Some(b)) => {
                out.push(*b);
                j += 1;
            }
            (Some(a), None) => {
                out.push(*a);
                i += 1;
            }
            (None, None) => break,
        }
    }
    out
}

/// The windows of one update, as unions of grid squares.
struct Windows {
    /// `W_in`: where the old pieces are replaced.
    inner: Shapes,
    /// `W_in` grown by [`OVERLAP_M`]: where the new erosion is kept.
    inner_overlap: Shapes,
    /// `W_out`: the part of the map eroded again.
    outer: Shapes,
}

/// How far the new part reaches past the old part's cut, metres. The booleans snap each
/// result to their own grid, so two parts cut along the same line may end up a hair
/// apart: a corridor crossing the seam would fall into two pieces (seen). Overlapping
/// them by a millimetre makes the union join them; both parts are valid erosions there.
const OVERLAP_M: f64 = 1e-3;

impl Windows {
    /// The windows around the change bounded by `changed`, or `None` when they would
    /// cover most of `map` (erode it whole).
    fn around(changed: &[SegmentKey], cell_m: f64, map: &SafeRegion) -> Option<Self> {
        let point = |x: i64, y: i64| Point2::new(x as f64 * KEY_M, y as f64 * KEY_M);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a grid key of bounded map coordinates"
        )]
        let cell_of = |v: f64| (v / cell_m).floor() as i64;
        // At most this many cells: a window that would cover most of the map does not
        // pay, and its cell sets are never built.
        let map_cells = map.area() / (cell_m * cell_m);
        let budget = (FULL_SHARE * map_cells).clamp(1.0, MAX_WINDOW_CELLS);
        // Cells along the changed segments, and where each crosses a row of cell centres
        // (the scan line through the row, nudged off the 0.1 mm grid so it never meets a
        // vertex): the work follows the changed length, never a bounding box.
        let mut delta: HashSet<(i64, i64)> = HashSet::new();
        // Rows in order: the budget check below must not depend on hash order.
        let mut rows: BTreeMap<i64, Vec<f64>> = BTreeMap::new();
        let row_y = |row: i64| (row as f64 + 0.5) * cell_m + 1.234_567e-5;
        for &(ax, ay, bx, by) in changed {
            let (a, b) = (point(ax, ay), point(bx, by));
            delta.extend(cells_along(a, b, 1e-3, cell_m));
            let (lo, hi) = (a.y.min(b.y), a.y.max(b.y));
            for row in cell_of(lo - cell_m)..=cell_of(hi) {
                let y = row_y(row);
                if (a.y > y) != (b.y > y) {
                    rows.entry(row).or_default().push(a.x + (y - a.y) / (b.y - a.y) * (b.x - a.x));
                }
            }
            if delta.len() as f64 > budget {
                return None;
            }
        }
        // Cells whose centre lies in Δ: between pairs of crossings on each row.
        for (row, mut xs) in rows {
            xs.sort_by(f64::total_cmp);
            for pair in xs.chunks_exact(2) {
                #[expect(
                    clippy::cast_possible_truncation,
                    reason = "a grid key of bounded map coordinates"
                )]
                let (first, last) = (
                    (pair[0] / cell_m - 0.5).ceil() as i64,
                    (pair[1] / cell_m - 0.5).floor() as i64,
                );
                // A run longer than the budget fails it whatever it shares with `delta`:
                // never extend by more than the budget.
                if (last - first + 1) as f64 > budget {
                    return None;
                }
                delta.extend((first..=last).map(|col| (col, row)));
                if delta.len() as f64 > budget {
                    return None;
                }
            }
        }
        // `outer` contains `inner`: growing stops as soon as either passes the budget.
        let inner = grown(&delta, 1, budget)?;
        let outer = grown(&inner, 1, budget)?;
        Some(Self {
            inner: squares(&inner, cell_m, 0.0),
            inner_overlap: squares(&inner, cell_m, OVERLAP_M),
            outer: squares(&outer, cell_m, 0.0),
        })
    }
}

/// `cells` and every cell within `k` cells of them (8-neighbourhood), or `None` once that
/// is more than `budget` cells.
fn grown(cells: &HashSet<(i64, i64)>, k: i64, budget: f64) -> Option<HashSet<(i64, i64)>> {
    let mut out = HashSet::with_capacity(cells.len() * 4);
    for &(x, y) in cells {
        for dx in -k..=k {
            for dy in -k..=k {
                out.insert((x + dx, y + dy));
            }
        }
        if out.len() as f64 > budget {
            return None;
        }
    }
    Some(out)
}

/// The union of the grid squares `cells`, each grown by `grow_m`, normalised.
fn squares(cells: &HashSet<(i64, i64)>, cell_m: f64, grow_m: f64) -> Shapes {
    let mut sorted: Vec<_> = cells.iter().copied().collect();
    // A fixed order: the union's output must not depend on the hash order.
    sorted.sort_unstable();
    let shapes: Shapes = sorted
        .into_iter()
        .map(|(x, y)| {
            let (x0, x1) = (x as f64 * cell_m - grow_m, (x + 1) as f64 * cell_m + grow_m);
            let (y0, y1) = (y as f64 * cell_m - grow_m, (y + 1) as f64 * cell_m + grow_m);
            vec![vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]]]
        })
        .collect();
    shapes.simplify_shape(FillRule::NonZero)
}
