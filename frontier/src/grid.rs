//! A log-odds occupancy grid fed the same scans as the safe region, clearing only what the
//! sensor could see.
//!
//! Cells hold log-odds of occupancy: 0 means never observed (unknown), < 0 free, > 0
//! occupied. One scan updates each cell at most once:
//!
//! * **Seen through (miss).** The cells whose centre lies inside the scan's local safe
//!   region (`shared_map::local_region` with the agents' own scan rules). That region is
//!   what the sensor could see: along a hit ray up to the wall (pulled in by its noise
//!   margin where the reading is far and noisy), along "out of range" only as far as the
//!   free-curve spirals from the neighbouring walls allow (a wall met at a grazing angle
//!   returns nothing, so a plain ray cast would clear straight through it), and never into
//!   a sector no bearing looked at. The robot's own footprint is free too.
//! * **Wall (hit).** The cell holding each averaged reading (the measured point, not a
//!   whole cell's band), and, where the reading was pulled in by a noise margin, the cells
//!   between the region's edge and that point (the wall is somewhere in there). Two
//!   neighbouring readings that the safe region would join into one wall (closer than the
//!   scan's `max_gap_m`, not a step in depth) are joined by a chord of hit cells, so a wall
//!   is a closed thin line, not a dotted one.
//!
//! **Sub-cell walls.** A wall cell is mostly not wall: the surface runs through it
//! somewhere. Each wall cell the scan's region boundary crosses along a seen wall keeps
//! that boundary as half-planes (the latest scan's), and the map the grid reports
//! ([`OccupancyGrid::free_region`]) includes the part of the occupied cell on the free side
//! of them. Planning still treats the whole cell as occupied. Without this a grid loses
//! half a cell along every wall (3 % of a 2 × 1.5 m room at 2.5 cm), which is
//! quantisation, not exploration.
//!
//! Hits and misses are symmetric (±0.85): evidence adds up, and a cell seen once as a wall
//! and once as free is as unsure as before; the latest evidence decides its sign then (a
//! cell observed once never goes back to unknown). One exception keeps obstacles: a
//! *precise* reading (one the noise margin does not pull in, ≤ ~1.2 m for the VL53L0X)
//! makes its cell occupied whatever misses came before (`l = max(l, 0) + hit`). Far rays
//! pass between the bearings around a 3 cm table leg many times and would otherwise
//! outvote the one close reading that hit it.
//!
//! ```
//! use frontier::{CellState, FrontierConfig, OccupancyGrid};
//! use shared_map::scan::{BearingReadings, RangeReading, ScanInput};
//! use shared_map::{Point2, Pose2};
//! // A robot in the middle of a round room of radius 1 m.
//! let scan = ScanInput {
//!     pose: Pose2::new(0.0, 0.0, 0.0),
//!     range_min_m: 0.03,
//!     range_max_m: 2.0,
//!     bearings: (0..180)
//!         .map(|i| BearingReadings {
//!             bearing_rad: f64::from(i) * 2f64.to_radians(),
//!             samples: vec![RangeReading::Range(1.0); 5],
//!         })
//!         .collect(),
//! };
//! let cfg = FrontierConfig::default();
//! let mut grid = OccupancyGrid::new(&cfg);
//! grid.integrate(&scan, &cfg).unwrap();
//! assert_eq!(grid.state_at(Point2::new(0.5, 0.0)), CellState::Free);
//! assert_eq!(grid.state_at(Point2::new(1.0, 0.0)), CellState::Occupied);
//! assert_eq!(grid.state_at(Point2::new(1.1, 0.0)), CellState::Unknown);
//! ```

use crate::config::FrontierConfig;
use crate::fill::{Cell, CellFrame, covered_cells};
use shared_map::scan::{BearingKind, MeasuredPoint, ScanError, ScanInput, placement_margin_m};
use shared_map::{EdgeLabel, Point2, SafeRegion, local_region};
use std::collections::BTreeMap;

/// What a cell is believed to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellState {
    /// Never observed.
    Unknown,
    /// More evidence of free space than of a wall.
    Free,
    /// More evidence of a wall than of free space.
    Occupied,
}

/// What one scan changed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ScanUpdate {
    /// Cells unknown before and known after, as area, m².
    pub newly_known_m2: f64,
    /// Cells the scan marked as wall.
    pub hit_cells: usize,
    /// Cells the scan saw through.
    pub missed_cells: usize,
}

/// A log-odds occupancy grid that grows to hold every scan.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    frame: CellFrame,
    origin_offset_m: f64,
    log_odds: Vec<f32>,
    /// The seen-free part of wall cells, keyed by lattice cell (cell index plus the
    /// frame's offset from the lattice origin, so growing the grid moves nothing): the
    /// cell clipped by the local region of the latest scan that marked it as wall, as
    /// rings in the region's orientation (a hole's part winds clockwise and cancels).
    surfaces: BTreeMap<(i64, i64), Vec<Vec<Point2>>>,
}

/// Grids never grow beyond this many cells (200 MB; a 220 m square at 2.5 cm), so a bad
/// pose that slipped through cannot take the memory.
const MAX_CELLS: usize = 50_000_000;

impl OccupancyGrid {
    /// An empty grid with `cfg`'s cell size and offset.
    pub fn new(cfg: &FrontierConfig) -> Self {
        Self {
            frame: CellFrame {
                origin: Point2::new(cfg.origin_offset_m, cfg.origin_offset_m),
                resolution_m: cfg.resolution_m,
                width: 0,
                height: 0,
            },
            origin_offset_m: cfg.origin_offset_m,
            log_odds: Vec::new(),
            surfaces: BTreeMap::new(),
        }
    }

    /// The lattice key of grid cell `(x, y)`.
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_possible_wrap,
        reason = "lattice offsets of a grid bounded to MAX_CELLS; cell indices far below 2^63"
    )]
    fn lattice((x, y): Cell, frame: &CellFrame, offset_m: f64) -> (i64, i64) {
        let ox = ((frame.origin.x - offset_m) / frame.resolution_m).round() as i64;
        let oy = ((frame.origin.y - offset_m) / frame.resolution_m).round() as i64;
        (x as i64 + ox, y as i64 + oy)
    }

    /// Where the cells lie.
    pub fn frame(&self) -> &CellFrame {
        &self.frame
    }

    /// Cell size, metres.
    pub fn resolution_m(&self) -> f64 {
        self.frame.resolution_m
    }

    /// The state of the cell holding `p` (unknown outside the grid).
    pub fn state_at(&self, p: Point2) -> CellState {
        self.frame.cell_of(p).map_or(CellState::Unknown, |c| self.state(c))
    }

    /// The state of `cell` (which must lie inside the grid).
    pub fn state(&self, (x, y): Cell) -> CellState {
        let l = self.log_odds[y * self.frame.width + x];
        if l < 0.0 {
            CellState::Free
        } else if l > 0.0 {
            CellState::Occupied
        } else {
            CellState::Unknown
        }
    }

    /// Cells of each state: (unknown, free, occupied).
    pub fn counts(&self) -> (usize, usize, usize) {
        self.log_odds.iter().fold((0, 0, 0), |(u, f, o), &l| {
            if l < 0.0 {
                (u, f + 1, o)
            } else if l > 0.0 {
                (u, f, o + 1)
            } else {
                (u + 1, f, o)
            }
        })
    }

    /// Grows the grid (in 2 m steps) so that the box `min..max` lies inside; old cells keep
    /// their place. Returns false (and grows nothing) past [`MAX_CELLS`].
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "cell counts of a grid bounded to MAX_CELLS, checked before the casts"
    )]
    fn ensure(&mut self, min: Point2, max: Point2) -> bool {
        let f = self.frame;
        let res = f.resolution_m;
        let top = |o: f64, n: usize| o + n as f64 * res;
        if f.width > 0
            && min.x >= f.origin.x
            && min.y >= f.origin.y
            && max.x < top(f.origin.x, f.width)
            && max.y < top(f.origin.y, f.height)
        {
            return true;
        }
        let pad = 2.0;
        // Cell borders stay on origin_offset + k·res, so old and new cells line up.
        let snap_down =
            |v: f64| self.origin_offset_m + ((v - self.origin_offset_m) / res).floor() * res;
        let (mut lo, mut hi) = (
            Point2::new(snap_down(min.x - pad), snap_down(min.y - pad)),
            Point2::new(max.x + pad, max.y + pad),
        );
        if f.width > 0 {
            lo = Point2::new(lo.x.min(f.origin.x), lo.y.min(f.origin.y));
            hi = Point2::new(
                hi.x.max(top(f.origin.x, f.width)),
                hi.y.max(top(f.origin.y, f.height)),
            );
        }
        let (w, h) = (((hi.x - lo.x) / res).ceil(), ((hi.y - lo.y) / res).ceil());
        if !(w.is_finite() && h.is_finite()) || w * h > MAX_CELLS as f64 {
            return false;
        }
        let (width, height) = (w as usize, h as usize);
        let mut cells = vec![0.0f32; width * height];
        if f.width > 0 {
            let (dx, dy) = (
                ((f.origin.x - lo.x) / res).round() as usize,
                ((f.origin.y - lo.y) / res).round() as usize,
            );
            for y in 0..f.height {
                let src = &self.log_odds[y * f.width..(y + 1) * f.width];
                let start = (y + dy) * width + dx;
                cells[start..start + f.width].copy_from_slice(src);
            }
        }
        self.frame = CellFrame { origin: lo, resolution_m: res, width, height };
        self.log_odds = cells;
        true
    }

    fn add(&mut self, (x, y): Cell, delta: f32, clamp: f32) {
        let l = &mut self.log_odds[y * self.frame.width + x];
        let v = (*l + delta).clamp(-clamp, clamp);
        // A cell observed once is never "unknown" again by cancellation: the latest
        // evidence decides.
        *l = if v == 0.0 { delta.signum() * f32::EPSILON } else { v };
    }

    /// The cells a segment passes, each once, in order (both ends' cells included).
    pub(crate) fn segment_cells(&self, from: Point2, to: Point2) -> Vec<Cell> {
        let len = from.distance(to);
        let step = self.frame.resolution_m * 0.25;
        let longest = 4.0 * (self.frame.width + self.frame.height + 1) as f64;
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a step count, clamped to four per cell of the grid's width and height"
        )]
        let n = (len / step).ceil().clamp(1.0, longest) as usize;
        let mut out: Vec<Cell> = Vec::with_capacity(n / 3 + 2);
        for i in 0..=n {
            let p = from + (to - from) * (i as f64 / n as f64);
            if let Some(c) = self.frame.cell_of(p)
                && out.last() != Some(&c)
            {
                out.push(c);
            }
        }
        out
    }

    /// Adds one scan's evidence (see the module docs). A scan the safe region rejects
    /// (non-finite pose or samples, bad limits) changes nothing and returns its error.
    pub fn integrate(
        &mut self,
        scan: &ScanInput,
        cfg: &FrontierConfig,
    ) -> Result<ScanUpdate, ScanError> {
        let local = local_region(scan, &cfg.scan)?;
        let origin = scan.pose.position;
        let hits_at: Vec<&MeasuredPoint> =
            local.points.iter().filter(|p| p.kind == BearingKind::Hit).collect();
        let (mut min, mut max) = (origin, origin);
        for p in
            local.region.rings().flat_map(|r| r.vertices()).chain(hits_at.iter().map(|p| &p.point))
        {
            min = Point2::new(min.x.min(p.x), min.y.min(p.y));
            max = Point2::new(max.x.max(p.x), max.y.max(p.y));
        }
        if !self.ensure(min, max) {
            return Err(ScanError::BadConfig("scan reaches beyond the grid's size limit"));
        }
        let (hits, precise) = self.wall_cells(&local.points, origin, scan.range_min_m, cfg);
        let mut missed: Vec<Cell> = Vec::new();
        covered_cells(&self.frame, local.region.rings().map(|r| r.vertices()), |c| missed.push(c));
        // The robot stands in its own footprint.
        let disc: Vec<Point2> = (0..16)
            .map(|k| {
                origin
                    + Point2::from_polar(
                        cfg.robot_radius_m,
                        f64::from(k) * std::f64::consts::TAU / 16.0,
                    )
            })
            .collect();
        covered_cells(&self.frame, [&disc[..]], |c| missed.push(c));
        missed.sort_unstable();
        missed.dedup();
        missed.retain(|c| hits.binary_search(c).is_err());
        let before: usize =
            hits.iter().chain(&missed).filter(|&&c| self.state(c) == CellState::Unknown).count();
        self.record_surfaces(&local.region, &hits);
        for &c in &hits {
            if precise.binary_search(&c).is_ok() {
                let i = self.index(c);
                self.log_odds[i] = self.log_odds[i].max(0.0);
            }
            self.add(c, cfg.hit_log_odds, cfg.clamp_log_odds);
        }
        for &c in &missed {
            self.add(c, cfg.miss_log_odds, cfg.clamp_log_odds);
        }
        let res = self.frame.resolution_m;
        Ok(ScanUpdate {
            newly_known_m2: before as f64 * res * res,
            hit_cells: hits.len(),
            missed_cells: missed.len(),
        })
    }

    /// Keeps, for each cell this scan marks as wall, the part of it the scan's region
    /// covers (the cell clipped by the region's rings), replacing what an earlier scan left;
    /// a wall cell the region does not reach keeps nothing.
    fn record_surfaces(&mut self, region: &SafeRegion, hits: &[Cell]) {
        let res = self.frame.resolution_m;
        // Each ring with its bounding box, once per scan.
        let rings: Vec<(&[Point2], Point2, Point2)> = region
            .rings()
            .map(|ring| {
                let v = ring.vertices();
                let (mut lo, mut hi) = (v[0], v[0]);
                for p in v {
                    lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
                    hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
                }
                (v, lo, hi)
            })
            .collect();
        for &c in hits {
            let key = Self::lattice(c, &self.frame, self.origin_offset_m);
            let o = self.frame.origin;
            let (x0, y0) = (o.x + c.0 as f64 * res, o.y + c.1 as f64 * res);
            let mut parts: Vec<Vec<Point2>> = Vec::new();
            for &(v, lo, hi) in &rings {
                if hi.x <= x0 || lo.x >= x0 + res || hi.y <= y0 || lo.y >= y0 + res {
                    continue;
                }
                let part = clip_to_cell(v, x0, y0, res);
                if part.len() >= 3 && shared_map::geom::signed_area(&part).abs() > 1e-10 {
                    parts.push(part);
                }
            }
            if parts.is_empty() {
                self.surfaces.remove(&key);
            } else {
                self.surfaces.insert(key, parts);
            }
        }
    }

    /// The cells one scan marks as wall, sorted: each reading's cell, the band it was
    /// pulled in by, and chords between readings the safe region joins into one wall; and,
    /// sorted, the cells of precise readings (no noise margin).
    fn wall_cells(
        &self,
        points: &[MeasuredPoint],
        origin: Point2,
        range_min_m: f64,
        cfg: &FrontierConfig,
    ) -> (Vec<Cell>, Vec<Cell>) {
        let placed = |p: &MeasuredPoint| {
            let r = p.point.distance(origin);
            let near = (r - placement_margin_m(&cfg.scan, r, p.samples.max(1))).max(range_min_m);
            origin + (p.point - origin) * (near / r.max(1e-9))
        };
        let mut hits: Vec<Cell> = Vec::new();
        let mut precise: Vec<Cell> = Vec::new();
        for p in points.iter().filter(|p| p.kind == BearingKind::Hit) {
            let near = placed(p);
            if near.distance(p.point) < 1e-9
                && let Some(c) = self.frame.cell_of(p.point)
            {
                precise.push(c);
            }
            hits.extend(self.segment_cells(near, p.point));
        }
        let n = points.len();
        for i in 0..n {
            let (a, b) = (&points[i], &points[(i + 1) % n]);
            if n < 2 || a.kind != BearingKind::Hit || b.kind != BearingKind::Hit {
                continue;
            }
            if !joined(a.point, b.point, origin, cfg) {
                continue;
            }
            hits.extend(self.segment_cells(a.point, b.point));
            let quad = [placed(a), a.point, b.point, placed(b)];
            if quad[0].distance(quad[1]) > 1e-6 || quad[2].distance(quad[3]) > 1e-6 {
                covered_cells(&self.frame, [&quad[..]], |c| hits.push(c));
            }
        }
        hits.sort_unstable();
        hits.dedup();
        precise.sort_unstable();
        precise.dedup();
        (hits, precise)
    }

    /// Free cells as a safe region (all edges free), for coverage and false-free metrics.
    pub fn free_region(&self) -> SafeRegion {
        let res = self.frame.resolution_m;
        let (w, h) = (self.frame.width, self.frame.height);
        let mut rings: Vec<(Vec<Point2>, Vec<EdgeLabel>)> = Vec::new();
        for y in 0..h {
            let mut x = 0;
            while x < w {
                if self.state((x, y)) != CellState::Free {
                    x += 1;
                    continue;
                }
                let start = x;
                while x < w && self.state((x, y)) == CellState::Free {
                    x += 1;
                }
                let o = self.frame.origin;
                let (x0, x1, y0) =
                    (o.x + start as f64 * res, o.x + x as f64 * res, o.y + y as f64 * res);
                rings.push((
                    vec![
                        Point2::new(x0, y0),
                        Point2::new(x1, y0),
                        Point2::new(x1, y0 + res),
                        Point2::new(x0, y0 + res),
                    ],
                    vec![EdgeLabel::Free; 4],
                ));
            }
        }
        for (&(lx, ly), parts) in &self.surfaces {
            let Some(c) = self.cell_of_lattice(lx, ly) else { continue };
            if self.state(c) != CellState::Occupied {
                continue;
            }
            for part in parts {
                rings.push((part.clone(), vec![EdgeLabel::Free; part.len()]));
            }
        }
        SafeRegion::from_rings(&rings)
    }

    fn cell_of_lattice(&self, lx: i64, ly: i64) -> Option<Cell> {
        let (ox, oy) = Self::lattice((0, 0), &self.frame, self.origin_offset_m);
        let x = usize::try_from(lx - ox).ok()?;
        let y = usize::try_from(ly - oy).ok()?;
        (x < self.frame.width && y < self.frame.height).then_some((x, y))
    }

    /// Up to four in-grid 4-neighbours of `cell`.
    pub(crate) fn neighbours4(&self, (x, y): Cell) -> impl Iterator<Item = Cell> + '_ {
        let (w, h) = (self.frame.width, self.frame.height);
        [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)]
            .into_iter()
            .filter(move |&(a, b)| a < w && b < h)
    }

    /// Up to eight in-grid 8-neighbours of `cell`.
    pub(crate) fn neighbours8(&self, (x, y): Cell) -> impl Iterator<Item = Cell> + '_ {
        let (w, h) = (self.frame.width, self.frame.height);
        (0..9usize)
            .filter(|&k| k != 4)
            .map(move |k| ((x + k % 3).wrapping_sub(1), (y + k / 3).wrapping_sub(1)))
            .filter(move |&(a, b)| a < w && b < h)
    }

    /// Index of `cell` in row-major order.
    pub(crate) fn index(&self, (x, y): Cell) -> usize {
        y * self.frame.width + x
    }

    /// Number of cells.
    pub(crate) fn len(&self) -> usize {
        self.log_odds.len()
    }
}

/// `ring` clipped to the cell `[x0, x0 + res] × [y0, y0 + res]` (Sutherland–Hodgman: the
/// window is convex, the ring may not be; a ring leaving and re-entering the cell comes
/// out as one ring joined along the cell's border, with the same area and orientation).
fn clip_to_cell(ring: &[Point2], x0: f64, y0: f64, res: f64) -> Vec<Point2> {
    let mut out = ring.to_vec();
    for (p, n) in [
        (Point2::new(x0, y0), Point2::new(-1.0, 0.0)),
        (Point2::new(x0 + res, y0), Point2::new(1.0, 0.0)),
        (Point2::new(x0, y0), Point2::new(0.0, -1.0)),
        (Point2::new(x0, y0 + res), Point2::new(0.0, 1.0)),
    ] {
        if out.is_empty() {
            break;
        }
        out = clip_half_plane(&out, p, n);
    }
    out
}

/// The part of polygon `poly` where `(x − p)·n ≤ 0` (Sutherland–Hodgman against one
/// plane).
fn clip_half_plane(poly: &[Point2], p: Point2, n: Point2) -> Vec<Point2> {
    let side = |q: Point2| (q - p).dot(n);
    let mut out = Vec::with_capacity(poly.len() + 1);
    for i in 0..poly.len() {
        let (a, b) = (poly[i], poly[(i + 1) % poly.len()]);
        let (sa, sb) = (side(a), side(b));
        if sa <= 0.0 {
            out.push(a);
        }
        if (sa <= 0.0) != (sb <= 0.0) {
            out.push(a + (b - a) * (sa / (sa - sb)));
        }
    }
    out
}

/// Whether the safe region would make one wall of two neighbouring readings: close enough
/// that no robot passes between them, and not a step in depth (the edge between them meets
/// the ray no more steeply than `max_wall_incidence_rad`).
fn joined(a: Point2, b: Point2, origin: Point2, cfg: &FrontierConfig) -> bool {
    let edge = b - a;
    let len = edge.norm();
    if len > cfg.scan.max_gap_m {
        return false;
    }
    if len < 1e-9 {
        return true;
    }
    let ray = ((a + b) * 0.5 - origin).normalized();
    // cos of the angle between the ray and the edge normal.
    let cos_incidence = edge.cross(ray).abs() / len;
    cos_incidence >= cfg.scan.max_wall_incidence_rad.cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::scan_at;

    /// Range to the line y = d (above the robot) along angle `a`, if it meets it within
    /// the sensor's 2 m and at no more than `max_incidence` from its normal.
    fn wall_above(d: f64, max_incidence: f64) -> impl Fn(f64) -> Option<f64> {
        move |a: f64| {
            let s = a.sin();
            let incidence = (std::f64::consts::FRAC_PI_2 - a).abs();
            (s > 0.0 && incidence <= max_incidence).then(|| d / s).filter(|r| *r <= 2.0)
        }
    }

    #[test]
    fn a_wall_hit_marks_one_thin_line_with_free_space_before_it_and_nothing_behind() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        // A wall 0.8 m north, seen within 45° of its normal (precise: no noise margin).
        grid.integrate(&scan_at(0.0, 0.0, wall_above(0.8, 45f64.to_radians())), &cfg).unwrap();
        let f = *grid.frame();
        let mut columns = 0;
        for x in 0..f.width {
            let xc = f.centre((x, 0)).x;
            if xc.abs() > 0.7 {
                continue;
            }
            columns += 1;
            let occupied: Vec<f64> = (0..f.height)
                .filter(|&y| grid.state((x, y)) == CellState::Occupied)
                .map(|y| f.centre((x, y)).y)
                .collect();
            // One cell thick, holding the wall line.
            assert_eq!(occupied.len(), 1, "column x = {xc:.3}: {occupied:?}");
            assert!((occupied[0] - 0.8).abs() <= 0.5 * cfg.resolution_m + 1e-9, "{occupied:?}");
            // Free right up to it, unknown behind it.
            let below = Point2::new(xc, occupied[0] - cfg.resolution_m);
            assert_eq!(grid.state_at(below), CellState::Free, "{below:?}");
            for k in 1..20 {
                let behind = Point2::new(xc, occupied[0] + f64::from(k) * cfg.resolution_m);
                assert_eq!(grid.state_at(behind), CellState::Unknown, "{behind:?}");
            }
        }
        assert!(columns > 50, "{columns}");
    }

    #[test]
    fn a_grazing_out_of_range_ray_clears_nothing_past_the_spiral_bound() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        // The same wall, seen only up to the incidence limit τ = 60° from its normal:
        // further along it returns "out of range" although the wall is there (grazing).
        let tau = cfg.scan.incidence_limit_rad;
        grid.integrate(&scan_at(0.0, 0.0, wall_above(0.8, tau)), &cfg).unwrap();
        let lambda = tau.tan();
        // The last hit on the east side is at θ_a = 30° from x. Clockwise of it the free
        // curve is the spiral r(θ) = r_a·e^{λ(θ_a − θ)}, capped by the trusted range.
        let theta_a = std::f64::consts::FRAC_PI_2 - tau;
        let r_a = 0.8 / theta_a.sin();
        let f = *grid.frame();
        let mut behind_wall_free = 0;
        for y in 0..f.height {
            for x in 0..f.width {
                let c = f.centre((x, y));
                if grid.state((x, y)) != CellState::Free {
                    continue;
                }
                if c.y > 0.8 + cfg.resolution_m {
                    behind_wall_free += 1;
                }
                let theta = c.y.atan2(c.x);
                if theta > 0.0 && theta < theta_a - 0.01 {
                    let bound = (r_a * (lambda * (theta_a - theta)).exp()).min(2.0);
                    assert!(
                        c.norm() <= bound + 1.5 * cfg.resolution_m,
                        "free cell at {c:?} (θ = {:.1}°) beyond the spiral bound {bound:.3} m",
                        theta.to_degrees()
                    );
                }
            }
        }
        assert_eq!(behind_wall_free, 0, "free cells behind the wall");
        // The 28° bearing read "out of range"; a plain ray cast would clear it out to the
        // trusted 1.92 m, 7 cm through the wall (y = 0.87 at 1.85 m).
        assert_eq!(grid.state_at(Point2::from_polar(1.85, 28f64.to_radians())), CellState::Unknown);
        assert_eq!(grid.state_at(Point2::from_polar(1.5, 28f64.to_radians())), CellState::Free);
    }

    #[test]
    fn growing_keeps_old_cells_in_place_and_evidence_is_symmetric() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        grid.integrate(&scan_at(0.0, 0.0, |_| Some(1.0)), &cfg).unwrap();
        let before = grid.free_region().area();
        let probe = Point2::new(0.5, 0.3);
        assert_eq!(grid.state_at(probe), CellState::Free);
        // A second scan far away grows the grid.
        grid.integrate(&scan_at(9.0, -7.0, |_| Some(1.0)), &cfg).unwrap();
        assert_eq!(grid.state_at(probe), CellState::Free);
        assert!((grid.free_region().area() - 2.0 * before).abs() < 0.05);
        // ≈ the unit disc less the wall cells.
        assert!(before > 2.9 && before < std::f64::consts::PI, "{before}");
        // Cell borders stay on the offset lattice.
        let o = grid.frame().origin;
        let k = (o.x - cfg.origin_offset_m) / cfg.resolution_m;
        assert!((k - k.round()).abs() < 1e-6, "{o:?}");
        // One hit then one miss: the latest evidence decides (never unknown again).
        let c = grid.frame().cell_of(probe).unwrap();
        grid.add(c, cfg.hit_log_odds, cfg.clamp_log_odds);
        assert_eq!(grid.state(c), CellState::Occupied);
        // Exactly cancelled (symmetric magnitudes): the least evidence of the latest sign.
        assert!(grid.log_odds[grid.index(c)].to_bits() == f32::EPSILON.to_bits());
    }

    #[test]
    fn walls_inside_cells_cost_no_coverage_and_claim_nothing_past_the_wall() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        // A 2.2 × 1.6 m room seen from its middle (the seed's single-view room).
        let (w, h) = (2.2, 1.6);
        // Along a direction with component `c`, the wall `half` away is `half / |c|` out.
        let reach = |half: f64, c: f64| if c.abs() > 1e-12 { half / c.abs() } else { f64::MAX };
        let room = move |a: f64| Some(reach(w / 2.0, a.cos()).min(reach(h / 2.0, a.sin())));
        let input = scan_at(0.0, 0.0, room);
        grid.integrate(&input, &cfg).unwrap();
        let region = local_region(&input, &cfg.scan).unwrap().region;
        let free = grid.free_region();
        // Within 0.5 % of what the safe region claims from the same scan…
        let (a, b) = (free.area(), region.area());
        assert!((a - b).abs() <= 0.005 * b, "grid {a:.4} m², safe region {b:.4} m²");
        // …and nothing outside the room.
        for p in free.rings().flat_map(|r| r.vertices()) {
            assert!(p.x.abs() <= w / 2.0 + 1e-6 && p.y.abs() <= h / 2.0 + 1e-6, "{p:?}");
        }
        // Without the sub-cell walls the grid's free cells alone lose ~half a cell per
        // wall cell.
        let cells_only = {
            let mut g = grid.clone();
            g.surfaces.clear();
            g.free_region().area()
        };
        assert!(b - cells_only > 0.5 * 0.5 * cfg.resolution_m * 2.0 * (w + h), "{cells_only}");
    }

    #[test]
    fn one_precise_hit_brings_back_a_pole_that_far_scans_saw_through() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        let pole = Point2::new(0.6, 0.0);
        // Three scans in open space cleared the pole's cell…
        for _ in 0..3 {
            grid.integrate(&scan_at(0.0, 0.0, |_| None), &cfg).unwrap();
        }
        assert_eq!(grid.state_at(pole), CellState::Free);
        // …then one bearing of a scan hits it from 0.6 m.
        let c = grid.frame().cell_of(pole).unwrap();
        grid.integrate(&scan_at(0.0, 0.0, |a: f64| (a.abs() < 1e-9).then_some(0.6)), &cfg).unwrap();
        assert_eq!(grid.state(c), CellState::Occupied, "the pole is back");
        // A far (imprecise) reading adds evidence only: three misses outvote it.
        let far = Point2::new(1.9, 0.0);
        let mut g = OccupancyGrid::new(&cfg);
        for _ in 0..3 {
            g.integrate(&scan_at(0.0, 0.0, |_| None), &cfg).unwrap();
        }
        let before = g.state_at(Point2::new(1.85, 0.0));
        g.integrate(&scan_at(0.0, 0.0, |a: f64| (a.abs() < 1e-9).then_some(1.9)), &cfg).unwrap();
        assert_eq!(before, CellState::Free);
        assert_eq!(g.state_at(far), CellState::Free, "one far reading does not undo three scans");
    }

    #[test]
    fn a_scan_the_safe_region_rejects_changes_nothing() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(&cfg);
        let mut bad = scan_at(0.0, 0.0, |_| Some(1.0));
        bad.pose.position.x = f64::NAN;
        assert!(grid.integrate(&bad, &cfg).is_err());
        assert_eq!(grid.counts(), (0, 0, 0));
        let far = scan_at(1e6, 0.0, |_| Some(1.0));
        assert!(grid.integrate(&far, &cfg).is_ok());
        let very_far = scan_at(-1e6, 0.0, |_| Some(1.0));
        assert!(grid.integrate(&very_far, &cfg).is_err(), "a 2000 km grid is refused");
    }
}
