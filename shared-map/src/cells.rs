//! Grid cells *along* a segment, for spatial hashing whose cost follows the segment's
//! length, never its bounding box.
//!
//! A bucket grid answers "which edges are near here" in constant time, but only if each
//! edge is filed under the cells it actually passes. Filing it under every cell of its
//! bounding box costs (Δx/c)·(Δy/c) keys: one diagonal edge 10 km long on a 0.25 m grid is
//! 1.6·10⁹ keys, which is how a 70-byte message could exhaust a process's memory.
//!
//! Here the segment is cut into pieces no longer than one cell; each piece's bounding box,
//! grown by `margin`, spans at most `2 + 2·margin/c` cells per axis, and the union of those
//! boxes covers every point within `margin` of the segment. So the key count is
//! `O((length/c + 1)·(1 + margin/c)²)`, linear in the length, and the set is a superset of
//! the cells the segment (or its `margin`-neighbourhood) meets, which is what a query
//! needs to be exact. A tiny extra margin absorbs rounding, so a point lying exactly on a
//! cell border is found from both sides.
//!
//! ```
//! use shared_map::cells::cells_along;
//! use shared_map::Point2;
//! let keys = cells_along(Point2::new(0.0, 0.0), Point2::new(10_000.0, 10_000.0), 0.0, 0.25);
//! assert!(keys.len() < 200_000, "{}", keys.len()); // the bounding box has 1.6·10⁹ cells
//! assert!(keys.contains(&(0, 0)) && keys.contains(&(40_000, 40_000)));
//! ```

use crate::geom::Point2;

/// Rounding slack added to every margin, metres.
const ROUNDING_M: f64 = 1e-9;

/// Sorted, de-duplicated keys `(⌊x/c⌋, ⌊y/c⌋)` of every cell of size `cell` within
/// `margin` of the segment `a → b`. `cell` must be positive and finite.
pub fn cells_along(a: Point2, b: Point2, margin: f64, cell: f64) -> Vec<(i64, i64)> {
    debug_assert!(cell > 0.0 && cell.is_finite());
    let grow = margin.max(0.0) + ROUNDING_M;
    let len = a.distance(b);
    // Pieces no longer than one cell; the count is bounded by the caller's geometry
    // checks (coordinates within ±10 km), and a non-finite length yields one piece.
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a step count: a finite, positive length over a positive cell"
    )]
    let pieces = if len.is_finite() { (len / cell).ceil().max(1.0) as usize } else { 1 };
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a grid key of coordinates checked finite and bounded"
    )]
    let key = |v: f64| (v / cell).floor() as i64;
    let mut keys = Vec::with_capacity(pieces * 4);
    let mut p = a;
    for i in 1..=pieces {
        let q = if i == pieces { b } else { a + (b - a) * (i as f64 / pieces as f64) };
        let (x0, x1) = (key(p.x.min(q.x) - grow), key(p.x.max(q.x) + grow));
        let (y0, y1) = (key(p.y.min(q.y) - grow), key(p.y.max(q.y) + grow));
        for x in x0..=x1 {
            for y in y0..=y1 {
                keys.push((x, y));
            }
        }
        p = q;
    }
    keys.sort_unstable();
    keys.dedup();
    keys
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_point_of_the_segment_is_covered() {
        let (a, b) = (Point2::new(-1.3, 0.7), Point2::new(4.9, -2.2));
        let cell = 0.25;
        let keys = cells_along(a, b, 0.0, cell);
        for k in 0..=1000 {
            let p = a + (b - a) * (f64::from(k) / 1000.0);
            #[expect(
                clippy::cast_possible_truncation,
                reason = "a grid key of coordinates checked finite and bounded"
            )]
            let key = ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
            assert!(keys.binary_search(&key).is_ok(), "{p:?} not covered");
        }
        // Linear, not the bounding box (25 × 12 cells).
        assert!(keys.len() < 100, "{}", keys.len());
    }

    #[test]
    fn the_margin_is_covered_too() {
        let keys = cells_along(Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), 0.3, 0.25);
        assert!(keys.binary_search(&(2, 1)).is_ok() && keys.binary_search(&(2, -2)).is_ok());
    }
}
