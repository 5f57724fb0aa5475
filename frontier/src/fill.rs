//! Which cells of a grid a polygon covers: scanline fill by cell centres.
//!
//! For each row of cells, the horizontal line through the cell centres crosses the rings'
//! edges at some x; sorted, the crossings pair up into spans inside the polygon (even–odd:
//! an outer ring and the holes inside it give the right spans without knowing which is
//! which). A cell is covered when its centre lies in a span. Cost: rows × edges, plus the
//! cells reported.
//!
//! ```
//! use frontier::fill::{CellFrame, covered_cells};
//! use shared_map::Point2;
//! let frame = CellFrame { origin: Point2::new(0.0, 0.0), resolution_m: 1.0, width: 10, height: 10 };
//! // A 3 × 2 rectangle from (1, 1): the centres (1.5..3.5, 1.5..2.5) are inside.
//! let rect = [
//!     Point2::new(1.0, 1.0),
//!     Point2::new(4.0, 1.0),
//!     Point2::new(4.0, 3.0),
//!     Point2::new(1.0, 3.0),
//! ];
//! let mut cells = Vec::new();
//! covered_cells(&frame, [&rect[..]], |c| cells.push(c));
//! assert_eq!(cells, vec![(1, 1), (2, 1), (3, 1), (1, 2), (2, 2), (3, 2)]);
//! ```

use shared_map::Point2;

/// Where a grid's cells lie: cell `(x, y)` spans `origin + [x, x+1) · resolution` along x
/// and likewise along y.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CellFrame {
    /// Map coordinates of the lower-left corner of cell (0, 0).
    pub origin: Point2,
    /// Cell size, metres.
    pub resolution_m: f64,
    /// Cells along x.
    pub width: usize,
    /// Cells along y.
    pub height: usize,
}

/// A cell index `(x, y)`.
pub type Cell = (usize, usize);

impl CellFrame {
    /// The centre of `cell`.
    pub fn centre(&self, (x, y): Cell) -> Point2 {
        self.origin
            + Point2::new(
                (x as f64 + 0.5) * self.resolution_m,
                (y as f64 + 0.5) * self.resolution_m,
            )
    }

    /// The cell holding `p`, if inside the grid.
    pub fn cell_of(&self, p: Point2) -> Option<Cell> {
        let fx = ((p.x - self.origin.x) / self.resolution_m).floor();
        let fy = ((p.y - self.origin.y) / self.resolution_m).floor();
        if fx >= 0.0 && fy >= 0.0 && fx < self.width as f64 && fy < self.height as f64 {
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "a cell index checked non-negative and within the grid above"
            )]
            Some((fx as usize, fy as usize))
        } else {
            None
        }
    }

    /// The first cell index whose centre is at or beyond `v` along an axis starting at
    /// `origin`, clamped to `0..=n`.
    fn first_centre_at_or_after(&self, v: f64, origin: f64, n: usize) -> usize {
        let k = ((v - origin) / self.resolution_m - 0.5).ceil();
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "clamped to 0..=n first"
        )]
        let k = k.clamp(0.0, n as f64) as usize;
        k
    }
}

/// Calls `f` once for every cell of `frame` whose centre lies inside `rings` (even–odd),
/// row by row from the bottom, left to right.
pub fn covered_cells<'a>(
    frame: &CellFrame,
    rings: impl IntoIterator<Item = &'a [Point2]>,
    mut f: impl FnMut(Cell),
) {
    // Horizontal edges never cross a row line (the crossing test below is half-open).
    let edges: Vec<(Point2, Point2)> = rings
        .into_iter()
        .flat_map(|ring| (0..ring.len()).map(move |i| (ring[i], ring[(i + 1) % ring.len()])))
        .collect();
    // A non-finite vertex leaves an odd number of crossings: cover nothing rather than
    // pair spans wrongly.
    if edges.iter().any(|(a, b)| !a.is_finite() || !b.is_finite()) {
        return;
    }
    let Some((lo, hi)) = edges.iter().fold(None, |acc: Option<(f64, f64)>, (a, b)| {
        let (l, h) = (a.y.min(b.y), a.y.max(b.y));
        Some(acc.map_or((l, h), |(x, y)| (x.min(l), y.max(h))))
    }) else {
        return;
    };
    let (row0, row1) = (
        frame.first_centre_at_or_after(lo, frame.origin.y, frame.height),
        frame.first_centre_at_or_after(hi, frame.origin.y, frame.height),
    );
    let mut xs: Vec<f64> = Vec::new();
    for row in row0..row1 {
        let yc = frame.origin.y + (row as f64 + 0.5) * frame.resolution_m;
        xs.clear();
        // Half-open in y, so a vertex on the line counts once.
        xs.extend(edges.iter().filter(|(a, b)| (a.y <= yc) != (b.y <= yc)).map(|(a, b)| {
            let t = (yc - a.y) / (b.y - a.y);
            a.x + t * (b.x - a.x)
        }));
        xs.sort_by(f64::total_cmp);
        for span in xs.chunks_exact(2) {
            let from = frame.first_centre_at_or_after(span[0], frame.origin.x, frame.width);
            let to = frame.first_centre_at_or_after(span[1], frame.origin.x, frame.width);
            for x in from..to {
                f((x, row));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hole_is_left_out_and_cells_outside_the_grid_are_never_reported() {
        let frame =
            CellFrame { origin: Point2::new(0.0, 0.0), resolution_m: 0.1, width: 20, height: 20 };
        let square = |c: f64, h: f64| {
            vec![
                Point2::new(c - h, c - h),
                Point2::new(c + h, c - h),
                Point2::new(c + h, c + h),
                Point2::new(c - h, c + h),
            ]
        };
        // A 3 m square (beyond the 2 m grid) with a 0.4 m hole at (1, 1).
        let (outer, hole) = (square(1.0, 1.5), square(1.0, 0.2));
        let mut n = 0;
        covered_cells(&frame, [&outer[..], &hole[..]], |(x, y)| {
            assert!(x < 20 && y < 20);
            let c = frame.centre((x, y));
            assert!((c.x - 1.0).abs() > 0.2 || (c.y - 1.0).abs() > 0.2, "{c:?} in the hole");
            n += 1;
        });
        assert_eq!(n, 400 - 16);
    }
}
