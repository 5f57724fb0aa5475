//! Explore-Bench's overlap ratio: how much of what the robots saw was seen by more than
//! one of them.
//!
//! Each robot's local regions are painted on its own 5 cm raster over the world; the
//! ratio is `Σᵢ |Sᵢ| / |S₁ ∪ … ∪ Sₙ| − 1`, where `Sᵢ` is everything robot `i` saw. 0 means
//! no two robots saw the same cell; with one robot it is always 0. Cells are painted by
//! their centres with a scan-line fill (even-odd over every ring of the region, which for
//! a valid region is its inside).

use shared_map::{Point2, SafeRegion, World};

/// Raster cell size, metres (coarser for worlds over [`MAX_CELLS`] cells).
const CELL_M: f64 = 0.05;
/// Cells per robot raster at most (2 MiB of bits).
const MAX_CELLS: usize = 1 << 24;

/// What each robot has seen, as bit rasters over the world's bounding box.
#[derive(Debug, Clone)]
pub(crate) struct SeenRaster {
    origin: Point2,
    cell: f64,
    cols: usize,
    rows: usize,
    per_robot: Vec<Vec<u64>>,
}

impl SeenRaster {
    pub(crate) fn new(world: &World, robots: usize) -> Self {
        let (mut lo, mut hi) = (world.outer[0], world.outer[0]);
        for p in &world.outer {
            lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        // At most MAX_CELLS per robot: a huge world gets coarser cells, never gigabytes.
        let extent = (hi.x - lo.x).max(1e-3) * (hi.y - lo.y).max(1e-3);
        let cell = CELL_M.max((extent / MAX_CELLS as f64).sqrt() * 1.01);
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "raster cells of a world bounded to 1 km (checked at load)"
        )]
        let (cols, rows) = (
            ((hi.x - lo.x) / cell).ceil() as usize + 1,
            ((hi.y - lo.y) / cell).ceil() as usize + 1,
        );
        let words = (cols * rows).div_ceil(64);
        Self { origin: lo, cell, cols, rows, per_robot: vec![vec![0; words]; robots] }
    }

    /// Paints `region` (seen by `robot`) onto that robot's raster.
    pub(crate) fn mark(&mut self, robot: usize, region: &SafeRegion) {
        let Some(bits) = self.per_robot.get_mut(robot) else { return };
        let edges: Vec<(Point2, Point2)> = region.edges().map(|e| (e.a, e.b)).collect();
        let (mut y_lo, mut y_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &(a, _) in &edges {
            y_lo = y_lo.min(a.y);
            y_hi = y_hi.max(a.y);
        }
        if edges.is_empty() {
            return;
        }
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "raster cells of a world bounded to 1 km (checked at load)"
        )]
        let row_range = {
            let first = ((y_lo - self.origin.y) / self.cell - 0.5).ceil().max(0.0) as usize;
            let last =
                (((y_hi - self.origin.y) / self.cell - 0.5).floor().max(-1.0) + 1.0) as usize;
            first..last.min(self.rows)
        };
        let mut xs: Vec<f64> = Vec::new();
        for row in row_range {
            let y = self.origin.y + (row as f64 + 0.5) * self.cell;
            xs.clear();
            for &(a, b) in &edges {
                // Half-open in y, so a vertex on the scan line counts once.
                if (a.y <= y) != (b.y <= y) {
                    xs.push(a.x + (y - a.y) * (b.x - a.x) / (b.y - a.y));
                }
            }
            xs.sort_by(f64::total_cmp);
            for span in xs.chunks_exact(2) {
                #[expect(
                    clippy::cast_possible_truncation,
                    clippy::cast_sign_loss,
                    reason = "raster cells of a world bounded to 1 km (checked at load)"
                )]
                let (c0, c1) = (
                    ((span[0] - self.origin.x) / self.cell - 0.5).ceil().max(0.0) as usize,
                    (((span[1] - self.origin.x) / self.cell - 0.5).floor() + 1.0).max(0.0) as usize,
                );
                for col in c0..c1.min(self.cols) {
                    let k = row * self.cols + col;
                    bits[k / 64] |= 1 << (k % 64);
                }
            }
        }
    }

    /// `Σ |Sᵢ| / |∪ Sᵢ| − 1` (0 when nothing was seen).
    pub(crate) fn ratio(&self) -> f64 {
        let words = self.per_robot.first().map_or(0, Vec::len);
        let (mut sum, mut union) = (0u64, 0u64);
        for w in 0..words {
            let mut any = 0u64;
            for bits in &self.per_robot {
                sum += u64::from(bits[w].count_ones());
                any |= bits[w];
            }
            union += u64::from(any.count_ones());
        }
        if union == 0 { 0.0 } else { sum as f64 / union as f64 - 1.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_map::{EdgeLabel, Polygon, Ring};

    fn square(x0: f64, y0: f64, x1: f64, y1: f64) -> SafeRegion {
        let pts = vec![
            Point2::new(x0, y0),
            Point2::new(x1, y0),
            Point2::new(x1, y1),
            Point2::new(x0, y1),
        ];
        SafeRegion::new(vec![Polygon {
            outer: Ring::uniform(pts, EdgeLabel::Free).unwrap(),
            holes: vec![],
        }])
        .unwrap()
    }

    #[test]
    fn half_shared_views_overlap_by_a_third() {
        let world = World::rectangle(Point2::new(0.0, 0.0), Point2::new(4.0, 2.0));
        let mut seen = SeenRaster::new(&world, 2);
        assert!(seen.ratio().abs() < 1e-12);
        seen.mark(0, &square(0.0, 0.0, 2.0, 2.0));
        assert!(seen.ratio().abs() < 1e-12, "one robot alone overlaps nothing");
        // The second robot sees [1, 3] × [0, 2]: half of it already seen by the first.
        seen.mark(1, &square(1.0, 0.0, 3.0, 2.0));
        let r = seen.ratio();
        assert!((r - (8.0 / 6.0 - 1.0)).abs() < 0.02, "{r}");
        // Seeing the same again changes nothing.
        seen.mark(1, &square(1.0, 0.0, 3.0, 2.0));
        assert!((seen.ratio() - r).abs() < 1e-12);
    }
}
