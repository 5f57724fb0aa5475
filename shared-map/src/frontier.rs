//! Nearest-frontier exploration on an occupancy grid: the baseline NBV has to beat.
//!
//! This is the classic method (Yamauchi 1997) as ROS users run it with `explore_lite` on a
//! `costmap_2d`/`gmapping` grid, fed the *same* scans and driving the *same* robot:
//!
//! 1. **Grid.** Cells of `resolution_m` hold log-odds of occupancy; 0 means never observed
//!    (unknown), < 0 free, > 0 occupied. Each bearing's samples are averaged exactly as
//!    the safe-region builder averages them (the majority decides between a hit and
//!    "out of range"). Cells along the ray get a *miss*; the wall is placed with the same
//!    conservative margin the safe region uses — cells from `r − margin(r)` to `r` get a
//!    *hit*, so a noisy far wall becomes a thick wall, not a hole. "Out of range" clears to
//!    the same trusted distance as a free curve. Rays between neighbouring bearings fill
//!    the fan up to the shorter of the two (the scan saw nothing nearer there either), so
//!    far cells between 2° bearings are not left as speckled unknowns.
//! 2. **Frontiers.** A frontier cell is a free cell with an unknown 4-neighbour; frontier
//!    cells are clustered 8-connected; clusters shorter than `min_frontier_m` are noise.
//! 3. **Where a robot may stand.** Free cells at least the robot's clearance (radius +
//!    wall margin) from every occupied *or unknown* cell, and clear of other robots and
//!    of the routes they are still driving (both move at once).
//! 4. **Goal.** For each idle robot, Dijkstra over those cells from the robot; the goal is
//!    the first cell within `goal_reach_m` of a frontier cell — the nearest frontier by
//!    path length, not by straight line. Several idle robots: the globally cheapest pair
//!    first, then the next robot avoids frontier cells near goals already taken.
//! 5. **Memory.** After a robot has scanned at a goal, frontier cells near that goal that
//!    are still there cannot be resolved from there (a gap the ranger cannot see through):
//!    they are blacklisted, as `explore_lite` blacklists goals that made no progress.
//!
//! Exploration is over when no idle robot can reach a frontier while none is busy.
//!
//! ```
//! use shared_map::frontier::{FrontierConfig, OccupancyGrid, CellState};
//! use shared_map::scan::{BearingReadings, RangeReading, ScanInput};
//! use shared_map::Pose2;
//! // A robot in the middle of a 2 m-radius round room.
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
//! let mut grid = OccupancyGrid::new(cfg.resolution_m);
//! grid.integrate(&scan, &cfg);
//! assert_eq!(grid.state_at(shared_map::Point2::new(0.5, 0.0)), CellState::Free);
//! assert_eq!(grid.state_at(shared_map::Point2::new(1.0, 0.0)), CellState::Occupied);
//! assert_eq!(grid.state_at(shared_map::Point2::new(1.5, 0.0)), CellState::Unknown);
//! // A closed room leaves no frontier.
//! assert!(grid.frontiers(&cfg).is_empty());
//! ```

use crate::geom::Point2;
use crate::label::EdgeLabel;
use crate::nbv::{BusyRobot, IdleRobot};
use crate::region::SafeRegion;
use crate::scan::{RangeReading, ScanInput};
use crate::sensor::RangeNoise;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};

/// Parameters of the frontier baseline. Robot and sensor values must match the NBV run it
/// is compared with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrontierConfig {
    /// Cell size, metres (ROS maps: 5 cm).
    pub resolution_m: f64,
    /// Log-odds added to a cell that holds a return (p = 0.7).
    pub hit_log_odds: f32,
    /// Log-odds added to a cell a ray passes (p = 0.4).
    pub miss_log_odds: f32,
    /// Log-odds are clamped to ± this.
    pub clamp_log_odds: f32,
    /// Range noise model (the same as the safe region's).
    pub noise: RangeNoise,
    /// Confidence sigmas of the wall margin (as `scan.confidence_sigmas`).
    pub confidence_sigmas: f64,
    /// Tolerated overshoot into a wall (as `scan.false_free_tolerance_m`), metres.
    pub false_free_tolerance_m: f64,
    /// Frontier clusters shorter than this are ignored, metres.
    pub min_frontier_m: f64,
    /// A goal is a standable cell within this of a frontier cell, metres (beyond the
    /// clearance).
    pub goal_reach_m: f64,
    /// Frontier cells within this of a goal already scanned are blacklisted, metres.
    pub blacklist_radius_m: f64,
    /// No goal closer than this to a spot already scanned at, metres.
    pub rescan_distance_m: f64,
    /// Frontier cells within this of another robot's goal are left to it, metres.
    pub claim_radius_m: f64,
    /// Robot radius, metres.
    pub robot_radius_m: f64,
    /// Extra clearance from walls and unknown space, metres.
    pub wall_margin_m: f64,
    /// Extra clearance between robots, metres.
    pub robot_margin_m: f64,
    /// A robot may leave a spot closer than its clearance to walls within this distance.
    pub escape_m: f64,
}

impl Default for FrontierConfig {
    fn default() -> Self {
        Self {
            resolution_m: 0.05,
            hit_log_odds: 0.85,
            miss_log_odds: -0.4,
            clamp_log_odds: 3.5,
            noise: RangeNoise::default(),
            confidence_sigmas: 3.0,
            false_free_tolerance_m: 0.05,
            min_frontier_m: 0.3,
            goal_reach_m: 0.1,
            blacklist_radius_m: 0.4,
            claim_radius_m: 1.0,
            rescan_distance_m: 0.3,
            robot_radius_m: 0.1,
            wall_margin_m: 0.04,
            robot_margin_m: 0.05,
            escape_m: 0.3,
        }
    }
}

impl FrontierConfig {
    fn clearance_m(&self) -> f64 {
        self.robot_radius_m + self.wall_margin_m
    }
}

/// What a cell is believed to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CellState {
    /// Never observed (or evidence exactly balanced).
    Unknown,
    /// More misses than hits.
    Free,
    /// More hits than misses.
    Occupied,
}

/// A log-odds occupancy grid that grows to hold every scan.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    resolution_m: f64,
    /// Map coordinates of the lower-left corner of cell (0, 0).
    origin: Point2,
    width: usize,
    height: usize,
    log_odds: Vec<f32>,
}

type Cell = (usize, usize);

impl OccupancyGrid {
    /// An empty grid of `resolution_m` cells.
    pub fn new(resolution_m: f64) -> Self {
        Self { resolution_m, origin: Point2::new(0.0, 0.0), width: 0, height: 0, log_odds: vec![] }
    }

    /// Cells along x and y.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// The state of the cell holding `p` (unknown outside the grid).
    pub fn state_at(&self, p: Point2) -> CellState {
        self.cell_of(p).map_or(CellState::Unknown, |c| self.state(c))
    }

    fn state(&self, (x, y): Cell) -> CellState {
        let l = self.log_odds[y * self.width + x];
        if l < 0.0 {
            CellState::Free
        } else if l > 0.0 {
            CellState::Occupied
        } else {
            CellState::Unknown
        }
    }

    fn cell_of(&self, p: Point2) -> Option<Cell> {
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

    fn centre(&self, (x, y): Cell) -> Point2 {
        self.origin
            + Point2::new(
                (x as f64 + 0.5) * self.resolution_m,
                (y as f64 + 0.5) * self.resolution_m,
            )
    }

    /// Grows the grid (in 2 m steps) so that the box `min..max` lies inside.
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "grid sizes in cells of a map bounded to ±10 km"
    )]
    fn ensure(&mut self, min: Point2, max: Point2) {
        let res = self.resolution_m;
        let inside = self.width > 0
            && min.x >= self.origin.x
            && min.y >= self.origin.y
            && max.x < self.origin.x + self.width as f64 * res
            && max.y < self.origin.y + self.height as f64 * res;
        if inside {
            return;
        }
        let pad = 2.0;
        let snap = |v: f64| (v / res).floor() * res;
        let (mut lo, mut hi) = (Point2::new(snap(min.x - pad), snap(min.y - pad)), max);
        if self.width > 0 {
            let old_hi =
                self.origin + Point2::new(self.width as f64 * res, self.height as f64 * res);
            lo = Point2::new(lo.x.min(self.origin.x), lo.y.min(self.origin.y));
            hi = Point2::new(hi.x.max(old_hi.x), hi.y.max(old_hi.y));
        }
        // Old cells must stay aligned with new ones.
        if self.width > 0 {
            lo = Point2::new(
                self.origin.x - ((self.origin.x - lo.x) / res).ceil() * res,
                self.origin.y - ((self.origin.y - lo.y) / res).ceil() * res,
            );
        }
        let width = ((hi.x + pad - lo.x) / res).ceil() as usize;
        let height = ((hi.y + pad - lo.y) / res).ceil() as usize;
        let mut cells = vec![0.0f32; width * height];
        let (dx, dy) = (
            ((self.origin.x - lo.x) / res).round() as usize,
            ((self.origin.y - lo.y) / res).round() as usize,
        );
        for y in 0..self.height {
            let src = &self.log_odds[y * self.width..(y + 1) * self.width];
            let start = (y + dy) * width + dx;
            cells[start..start + self.width].copy_from_slice(src);
        }
        *self = Self { resolution_m: res, origin: lo, width, height, log_odds: cells };
    }

    fn add(&mut self, (x, y): Cell, delta: f32, clamp: f32) {
        let l = &mut self.log_odds[y * self.width + x];
        let v = (*l + delta).clamp(-clamp, clamp);
        // A cell observed once is never "unknown" again by cancellation.
        *l = if v == 0.0 { delta.signum() * f32::EPSILON } else { v };
    }

    /// The cells a ray from `from` to `to` passes, each once, in order (`to`'s cell included).
    fn ray_cells(&self, from: Point2, to: Point2) -> Vec<Cell> {
        let len = from.distance(to);
        let step = self.resolution_m * 0.25;
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a step count: a positive, bounded length over a positive step"
        )]
        let n = (len / step).ceil().max(1.0) as usize;
        let mut out: Vec<Cell> = Vec::with_capacity(n / 3 + 2);
        for i in 0..=n {
            let p = from + (to - from) * (i as f64 / n as f64);
            if let Some(c) = self.cell_of(p)
                && out.last() != Some(&c)
            {
                out.push(c);
            }
        }
        out
    }

    /// Adds one scan's evidence (see the module docs).
    pub fn integrate(&mut self, scan: &ScanInput, cfg: &FrontierConfig) {
        let origin = scan.pose.position;
        if !origin.is_finite() || scan.bearings.is_empty() {
            return;
        }
        let r_max = scan.range_max_m;
        self.ensure(origin - Point2::new(r_max, r_max), origin + Point2::new(r_max, r_max));
        let n_max = scan.bearings.iter().map(|b| b.samples.len()).max().unwrap_or(1).max(1);
        let margin = |r: f64, n: usize| {
            let s = cfg.confidence_sigmas * cfg.noise.sigma_m(r) / (n as f64).sqrt();
            (s - cfg.false_free_tolerance_m).max(0.0)
        };
        let r_free = (r_max - margin(r_max, n_max)).max(scan.range_min_m);
        // Per bearing: (angle, clear-to range, Some(hit range) if a wall).
        let mut rays: Vec<(f64, f64, Option<f64>)> = scan
            .bearings
            .iter()
            .filter_map(|b| {
                let (mut sum, mut valid, mut out) = (0.0, 0usize, 0usize);
                for s in &b.samples {
                    match *s {
                        RangeReading::Range(r) if r.is_finite() && r > r_max => out += 1,
                        RangeReading::Range(r) if r.is_finite() && r >= scan.range_min_m => {
                            sum += r;
                            valid += 1;
                        }
                        RangeReading::OutOfRange => out += 1,
                        RangeReading::Range(_) | RangeReading::Fault => {}
                    }
                }
                let angle = scan.pose.heading_rad + b.bearing_rad;
                if !angle.is_finite() {
                    return None;
                }
                if valid > 0 && valid >= out {
                    let r = sum / valid as f64;
                    Some((angle, (r - margin(r, valid)).max(0.0), Some(r)))
                } else if out > 0 {
                    Some((angle, r_free, None))
                } else {
                    None
                }
            })
            .collect();
        rays.sort_by(|a, b| {
            a.0.rem_euclid(std::f64::consts::TAU).total_cmp(&b.0.rem_euclid(std::f64::consts::TAU))
        });
        let (hit, miss, clamp) = (cfg.hit_log_odds, cfg.miss_log_odds, cfg.clamp_log_odds);
        // The wall of a hit lies somewhere in [clear, r]: those cells are hits, not misses.
        let mut hits: Vec<Cell> = Vec::new();
        for &(a, clear, wall) in &rays {
            if let Some(r) = wall {
                let dir = Point2::from_polar(1.0, a);
                hits.extend(self.ray_cells(origin + dir * clear, origin + dir * r));
            }
        }
        hits.sort_unstable();
        hits.dedup();
        // Rays that clear: every bearing, plus a fan between neighbouring bearings up to the
        // shorter of the two, at most half a cell apart at the far end (gaps wider than 3
        // nominal bearings are not filled: nothing was seen there). "Out of range" also
        // comes back from a wall hit at a grazing angle, so a ray involving one clears only
        // up to the first cell believed occupied (before or by this scan).
        let nominal = std::f64::consts::TAU / scan.bearings.len().max(1) as f64;
        let mut clearing: Vec<(f64, f64, bool)> =
            rays.iter().map(|&(a, clear, wall)| (a, clear, wall.is_none())).collect();
        for i in 0..rays.len() {
            let (a0, c0, w0) = rays[i];
            let (a1, c1, w1) = rays[(i + 1) % rays.len()];
            let gap = (a1 - a0).rem_euclid(std::f64::consts::TAU);
            if rays.len() < 2 || gap > 3.0 * nominal {
                continue;
            }
            let reach = c0.min(c1);
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "a step count: a positive, bounded length over a positive step"
            )]
            let subs = ((reach * gap) / (0.5 * self.resolution_m)).ceil().max(1.0) as usize;
            for k in 1..subs {
                let a = a0 + gap * (k as f64 / subs as f64);
                clearing.push((a, reach, w0.is_none() || w1.is_none()));
            }
        }
        let mut cleared: Vec<Cell> = Vec::new();
        // The robot stands in its own footprint: cells there are free whatever an earlier
        // noisy reading said, and must not stop a cautious ray.
        let body = cfg.robot_radius_m;
        for (a, reach, cautious) in clearing {
            for c in self.ray_cells(origin, origin + Point2::from_polar(reach, a)) {
                let in_body = self.centre(c).distance(origin) < body;
                if cautious
                    && !in_body
                    && (self.log_odds[c.1 * self.width + c.0] > 0.0
                        || hits.binary_search(&c).is_ok())
                {
                    break;
                }
                cleared.push(c);
            }
        }
        // One update per cell per scan (rays overlap near the robot); a cell this scan saw
        // as a wall is not also cleared by it.
        cleared.sort_unstable();
        cleared.dedup();
        for &c in &hits {
            self.add(c, hit, clamp);
        }
        for c in cleared {
            if hits.binary_search(&c).is_err() {
                self.add(c, miss, clamp);
            }
        }
    }

    /// Free cells as a safe region (all edges free), for coverage and false-free metrics.
    pub fn free_region(&self) -> SafeRegion {
        let res = self.resolution_m;
        let mut rings: Vec<(Vec<Point2>, Vec<EdgeLabel>)> = Vec::new();
        for y in 0..self.height {
            let mut x = 0;
            while x < self.width {
                if self.state((x, y)) != CellState::Free {
                    x += 1;
                    continue;
                }
                let start = x;
                while x < self.width && self.state((x, y)) == CellState::Free {
                    x += 1;
                }
                let (x0, x1, y0) = (
                    self.origin.x + start as f64 * res,
                    self.origin.x + x as f64 * res,
                    self.origin.y + y as f64 * res,
                );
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
        crate::overlay::normalize(&rings)
    }

    fn neighbours4(&self, (x, y): Cell) -> impl Iterator<Item = Cell> + '_ {
        let (w, h) = (self.width, self.height);
        [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)]
            .into_iter()
            .filter(move |&(a, b)| a < w && b < h)
    }

    /// The state planning uses: an unknown pinhole (all four neighbours free, left between
    /// rays) counts as free, so it neither makes a frontier nor blocks a robot.
    fn planning_state(&self, c: Cell) -> CellState {
        match self.state(c) {
            CellState::Unknown
                if self.neighbours4(c).count() == 4
                    && self.neighbours4(c).all(|n| self.state(n) == CellState::Free) =>
            {
                CellState::Free
            }
            s => s,
        }
    }

    fn is_frontier(&self, c: Cell) -> bool {
        self.planning_state(c) == CellState::Free
            && (self.neighbours4(c).any(|n| self.planning_state(n) == CellState::Unknown)
                || c.0 == 0
                || c.1 == 0
                || c.0 + 1 == self.width
                || c.1 + 1 == self.height)
    }

    /// Frontier clusters at least `min_frontier_m` long, largest first.
    pub fn frontiers(&self, cfg: &FrontierConfig) -> Vec<FrontierCluster> {
        let mut seen = vec![false; self.width * self.height];
        let mut out = Vec::new();
        for y in 0..self.height {
            for x in 0..self.width {
                if seen[y * self.width + x] || !self.is_frontier((x, y)) {
                    continue;
                }
                let mut cells = Vec::new();
                let mut queue = VecDeque::from([(x, y)]);
                seen[y * self.width + x] = true;
                while let Some(c) = queue.pop_front() {
                    cells.push(self.centre(c));
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            #[expect(
                                clippy::cast_possible_wrap,
                                clippy::cast_sign_loss,
                                clippy::cast_possible_truncation,
                                reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
                            )]
                            let (nx, ny) = ((c.0 as i64 + dx) as usize, (c.1 as i64 + dy) as usize);
                            if nx < self.width
                                && ny < self.height
                                && !seen[ny * self.width + nx]
                                && self.is_frontier((nx, ny))
                            {
                                seen[ny * self.width + nx] = true;
                                queue.push_back((nx, ny));
                            }
                        }
                    }
                }
                let length_m = cells.len() as f64 * self.resolution_m;
                if length_m >= cfg.min_frontier_m {
                    out.push(FrontierCluster { cells, length_m });
                }
            }
        }
        out.sort_by(|a, b| b.length_m.total_cmp(&a.length_m));
        out
    }
}

/// Connected frontier cells.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierCluster {
    /// Cell centres.
    pub cells: Vec<Point2>,
    /// Cells × resolution, metres.
    pub length_m: f64,
}

/// A goal for one idle robot.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierAssignment {
    /// The idle robot's id.
    pub robot: u16,
    /// Where to scan next.
    pub target: Point2,
    /// Waypoints from the robot to the target (robot position first).
    pub waypoints: Vec<Point2>,
    /// Path length, metres.
    pub length_m: f64,
}

/// The result of one frontier decision.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierDecision {
    /// Goals, at most one per idle robot.
    pub assignments: Vec<FrontierAssignment>,
    /// `Some(length, m)` when exploration is over (no robot busy, no frontier reachable):
    /// the frontier left that was never tried (not blacklisted) — unreachable frontier.
    pub done: Option<f64>,
    /// Frontier length of all clusters (incl. blacklisted ones), metres.
    pub frontier_m: f64,
}

/// Per-cell masks of one decision.
struct Masks {
    /// Free, clear of walls/unknown by the clearance.
    standable: Vec<bool>,
    /// Free and at least the robot radius from walls/unknown (a robot that stopped closer
    /// than its clearance may leave through these).
    free: Vec<bool>,
}

fn disc_offsets(radius_m: f64, res: f64) -> Vec<(i64, i64)> {
    // Cells whose square comes closer than `radius_m` to the centre cell's centre.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a radius in cells: a positive, bounded length over the resolution"
    )]
    let k = (radius_m / res).ceil() as i64 + 1;
    let mut out = Vec::new();
    for dy in -k..=k {
        for dx in -k..=k {
            let (ex, ey) = (
                ((dx.abs() as f64) - 0.5).max(0.0) * res,
                ((dy.abs() as f64) - 0.5).max(0.0) * res,
            );
            if ex.hypot(ey) < radius_m {
                out.push((dx, dy));
            }
        }
    }
    out
}

impl OccupancyGrid {
    fn masks(&self, cfg: &FrontierConfig) -> Masks {
        let n = self.width * self.height;
        let free: Vec<bool> = (0..n)
            .map(|i| self.planning_state((i % self.width, i / self.width)) == CellState::Free)
            .collect();
        let mut standable = free.clone();
        let mut touchable = free.clone();
        let offsets = disc_offsets(cfg.clearance_m(), self.resolution_m);
        let body = disc_offsets(cfg.robot_radius_m, self.resolution_m);
        for y in 0..self.height {
            for x in 0..self.width {
                // Non-free cells next to free space block a disc of the clearance around them.
                let is_free = |c: Cell| free[c.1 * self.width + c.0];
                if is_free((x, y)) || !self.neighbours4((x, y)).any(is_free) {
                    continue;
                }
                self.stamp(&mut standable, (x, y), &offsets);
                self.stamp(&mut touchable, (x, y), &body);
            }
        }
        // The grid border is unknown beyond.
        for y in 0..self.height {
            for x in 0..self.width {
                if x == 0 || y == 0 || x + 1 == self.width || y + 1 == self.height {
                    self.stamp(&mut standable, (x, y), &offsets);
                    self.stamp(&mut touchable, (x, y), &body);
                }
            }
        }
        Masks { standable, free: touchable }
    }

    /// Cells whose centre lies within `radius_m` of any of `points`.
    fn near_points(&self, points: &[Point2], radius_m: f64) -> Vec<bool> {
        let mut mask = vec![false; self.width * self.height];
        #[expect(
            clippy::cast_possible_truncation,
            reason = "a radius in cells: a positive, bounded length over the resolution"
        )]
        let k = (radius_m / self.resolution_m).ceil() as i64 + 1;
        for &p in points {
            let Some((cx, cy)) = self.cell_of(p) else { continue };
            for dy in -k..=k {
                for dx in -k..=k {
                    #[expect(
                        clippy::cast_possible_wrap,
                        clippy::cast_sign_loss,
                        clippy::cast_possible_truncation,
                        reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
                    )]
                    let (x, y) = ((cx as i64 + dx) as usize, (cy as i64 + dy) as usize);
                    if x < self.width
                        && y < self.height
                        && self.centre((x, y)).distance(p) < radius_m
                    {
                        mask[y * self.width + x] = true;
                    }
                }
            }
        }
        mask
    }

    fn stamp(&self, mask: &mut [bool], (x, y): Cell, offsets: &[(i64, i64)]) {
        for &(dx, dy) in offsets {
            #[expect(
                clippy::cast_possible_wrap,
                clippy::cast_sign_loss,
                clippy::cast_possible_truncation,
                reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
            )]
            let (nx, ny) = ((x as i64 + dx) as usize, (y as i64 + dy) as usize);
            if nx < self.width && ny < self.height {
                mask[ny * self.width + nx] = false;
            }
        }
    }

    fn stamp_path(&self, mask: &mut [bool], path: &[Point2], offsets: &[(i64, i64)]) {
        let mut prev: Option<Point2> = None;
        for &p in path {
            let from = prev.unwrap_or(p);
            for c in self.ray_cells(from, p) {
                self.stamp(mask, c, offsets);
            }
            prev = Some(p);
        }
    }

    /// Dijkstra from `start` over `pass` cells (plus free cells within the escape distance
    /// of the start); returns the first goal cell reached and the path to it.
    fn nearest_goal(
        &self,
        start: Point2,
        pass: &[bool],
        free: &[bool],
        goal: &[bool],
        cfg: &FrontierConfig,
    ) -> Option<(Vec<Cell>, f64)> {
        let s = self.cell_of(start)?;
        let w = self.width;
        let ok = |c: Cell| {
            pass[c.1 * w + c.0]
                || (free[c.1 * w + c.0] && self.centre(c).distance(start) < cfg.escape_m)
        };
        let mut dist = vec![u32::MAX; w * self.height];
        let mut parent = vec![u32::MAX; w * self.height];
        let mut heap = BinaryHeap::new();
        let idx = |c: Cell| c.1 * w + c.0;
        dist[idx(s)] = 0;
        heap.push(Reverse((0u32, idx(s))));
        while let Some(Reverse((d, i))) = heap.pop() {
            if d > dist[i] {
                continue;
            }
            let c = (i % w, i / w);
            if goal[i] && pass[i] {
                let mut cells = vec![c];
                let mut k = i;
                while parent[k] != u32::MAX {
                    k = parent[k] as usize;
                    cells.push((k % w, k / w));
                }
                cells.reverse();
                return Some((cells, f64::from(d) / 10.0 * self.resolution_m));
            }
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    #[expect(
                        clippy::cast_possible_wrap,
                        clippy::cast_sign_loss,
                        clippy::cast_possible_truncation,
                        reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
                    )]
                    let n = ((c.0 as i64 + dx) as usize, (c.1 as i64 + dy) as usize);
                    if n.0 >= w || n.1 >= self.height || !ok(n) {
                        continue;
                    }
                    // No corner cutting between two blocked cells.
                    if dx != 0 && dy != 0 {
                        #[expect(
                            clippy::cast_possible_wrap,
                            clippy::cast_sign_loss,
                            clippy::cast_possible_truncation,
                            reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
                        )]
                        let (a, b) =
                            (((c.0 as i64 + dx) as usize, c.1), (c.0, (c.1 as i64 + dy) as usize));
                        if !ok(a) || !ok(b) {
                            continue;
                        }
                    }
                    let step = if dx != 0 && dy != 0 { 14 } else { 10 };
                    let nd = d + step;
                    if nd < dist[idx(n)] {
                        dist[idx(n)] = nd;
                        #[expect(
                            clippy::cast_possible_truncation,
                            reason = "cell indices are u32: a grid far below 2^32 cells"
                        )]
                        {
                            parent[idx(n)] = i as u32;
                        }
                        heap.push(Reverse((nd, idx(n))));
                    }
                }
            }
        }
        None
    }

    /// Straight segment `a → b` stays on `ok` cells.
    fn clear_line(&self, a: Point2, b: Point2, ok: &dyn Fn(Cell) -> bool) -> bool {
        self.ray_cells(a, b).into_iter().all(ok)
    }
}

/// Chooses the nearest reachable frontier for each idle robot (see the module docs).
/// `blacklist` holds goals already scanned at.
pub fn decide_frontier(
    grid: &OccupancyGrid,
    idle: &[IdleRobot],
    busy: &[BusyRobot],
    blacklist: &[Point2],
    cfg: &FrontierConfig,
) -> FrontierDecision {
    let clusters = grid.frontiers(cfg);
    let frontier_m = clusters.iter().map(|c| c.length_m).sum();
    let masks = grid.masks(cfg);
    let robot_offsets =
        disc_offsets(2.0 * cfg.robot_radius_m + cfg.robot_margin_m, grid.resolution_m);
    let mut claimed: Vec<Point2> = busy.iter().map(|b| b.target).collect();
    let mut routes: Vec<Vec<Point2>> = busy
        .iter()
        .map(|b| {
            let mut r = vec![b.position];
            r.extend(&b.remaining_path);
            r
        })
        .collect();
    let mut assignments: Vec<FrontierAssignment> = Vec::new();
    let reach_offsets = disc_offsets(cfg.clearance_m() + cfg.goal_reach_m, grid.resolution_m);
    // Once per decision (the blacklist grows with every scan): frontier cells not yet
    // tried, and cells too close to a spot already scanned at to be a goal.
    let untried: Vec<Point2> = clusters
        .iter()
        .flat_map(|c| &c.cells)
        .filter(|c| !blacklist.iter().any(|b| b.distance(**c) < cfg.blacklist_radius_m))
        .copied()
        .collect();
    let rescan = grid.near_points(blacklist, cfg.rescan_distance_m);
    let mut remaining: Vec<&IdleRobot> = idle.iter().collect();
    while !remaining.is_empty() {
        // Goal cells: standable cells near an untried frontier cell no other robot claimed.
        let mut goal = vec![false; masks.free.len()];
        for c in &untried {
            if claimed.iter().any(|b| b.distance(*c) < cfg.claim_radius_m) {
                continue;
            }
            if let Some(cell) = grid.cell_of(*c) {
                for &(dx, dy) in &reach_offsets {
                    #[expect(
                        clippy::cast_possible_wrap,
                        clippy::cast_sign_loss,
                        clippy::cast_possible_truncation,
                        reason = "grid cells: a neighbour of a cell inside the grid (checked next); grids are far below 2^31 cells a side"
                    )]
                    let (nx, ny) = ((cell.0 as i64 + dx) as usize, (cell.1 as i64 + dy) as usize);
                    if nx < grid.width && ny < grid.height {
                        goal[ny * grid.width + nx] = true;
                    }
                }
            }
        }
        // Never scan twice at the same spot.
        for (g, &near) in goal.iter_mut().zip(&rescan) {
            *g &= !near;
        }
        // Nearest goal per remaining robot; the cheapest pair wins this round.
        let mut best: Option<(usize, Vec<Cell>, f64, Vec<bool>)> = None;
        for (k, robot) in remaining.iter().enumerate() {
            let mut pass = masks.standable.clone();
            for other in idle.iter().filter(|o| o.id != robot.id) {
                if let Some(c) = grid.cell_of(other.position) {
                    grid.stamp(&mut pass, c, &robot_offsets);
                }
            }
            // Busy robots' routes and the paths assigned so far in this decision.
            for r in &routes {
                grid.stamp_path(&mut pass, r, &robot_offsets);
            }
            if let Some((cells, len)) =
                grid.nearest_goal(robot.position, &pass, &masks.free, &goal, cfg)
                && best.as_ref().is_none_or(|b| len < b.2)
            {
                best = Some((k, cells, len, pass));
            }
        }
        let Some((k, cells, len, pass)) = best else { break };
        let robot = remaining.remove(k);
        // String-pull the cell path into waypoints the follower can drive.
        let w = grid.width;
        let ok = |c: Cell| {
            pass[c.1 * w + c.0]
                || (masks.free[c.1 * w + c.0]
                    && grid.centre(c).distance(robot.position) < cfg.escape_m)
        };
        let points: Vec<Point2> = std::iter::once(robot.position)
            .chain(cells.iter().skip(1).map(|&c| grid.centre(c)))
            .collect();
        let mut waypoints = vec![points[0]];
        let mut i = 0;
        while i + 1 < points.len() {
            let mut j = points.len() - 1;
            while j > i + 1 && !grid.clear_line(points[i], points[j], &ok) {
                j -= 1;
            }
            waypoints.push(points[j]);
            i = j;
        }
        let target = *waypoints.last().unwrap_or(&robot.position);
        claimed.push(target);
        routes.push(waypoints.clone());
        assignments.push(FrontierAssignment { robot: robot.id, target, waypoints, length_m: len });
    }
    let untried_m = untried.len() as f64 * grid.resolution_m;
    let done = (assignments.is_empty() && busy.iter().all(|b| b.parked)).then_some(untried_m);
    FrontierDecision { assignments, done, frontier_m }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scan::BearingReadings;

    fn scan_at(x: f64, y: f64, range: impl Fn(f64) -> Option<f64>) -> ScanInput {
        ScanInput {
            pose: crate::Pose2::new(x, y, 0.0),
            range_min_m: 0.03,
            range_max_m: 2.0,
            bearings: (0..180)
                .map(|i| {
                    let a = f64::from(i) * 2f64.to_radians();
                    BearingReadings {
                        bearing_rad: a,
                        samples: vec![
                            range(a).map_or(RangeReading::OutOfRange, RangeReading::Range);
                            5
                        ],
                    }
                })
                .collect(),
        }
    }

    #[test]
    fn open_space_has_a_frontier_ring_and_a_reachable_goal() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(cfg.resolution_m);
        grid.integrate(&scan_at(0.0, 0.0, |_| None), &cfg);
        let clusters = grid.frontiers(&cfg);
        assert_eq!(clusters.len(), 1, "one ring");
        // ≈ the trusted free radius (1.92 m) as a ring of cells.
        assert!(
            clusters[0].length_m > 2.0 * std::f64::consts::PI * 1.5,
            "{}",
            clusters[0].length_m
        );
        let d = decide_frontier(
            &grid,
            &[IdleRobot { id: 7, position: Point2::new(0.0, 0.0) }],
            &[],
            &[],
            &cfg,
        );
        assert_eq!(d.assignments.len(), 1);
        let a = &d.assignments[0];
        assert_eq!(a.robot, 7);
        let r = a.target.norm();
        assert!(r > 1.5 && r < 1.95, "goal near the ring: {r}");
        assert!(d.done.is_none());
        // Blacklisting the whole ring ends exploration.
        let ring: Vec<Point2> = clusters[0].cells.clone();
        let d = decide_frontier(
            &grid,
            &[IdleRobot { id: 7, position: Point2::new(0.0, 0.0) }],
            &[],
            &ring,
            &cfg,
        );
        assert!(d.assignments.is_empty());
        assert!(d.done.is_some());
    }

    #[test]
    fn growing_keeps_old_cells_in_place() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(cfg.resolution_m);
        grid.integrate(&scan_at(0.0, 0.0, |_| Some(1.0)), &cfg);
        let before = grid.free_region().area();
        let probe = Point2::new(0.98, 0.0);
        let state = grid.state_at(probe);
        grid.ensure(Point2::new(-20.0, -20.0), Point2::new(30.0, 30.0));
        assert_eq!(grid.state_at(probe), state);
        assert!((grid.free_region().area() - before).abs() < 1e-9);
        // Free area ≈ the disc inside the wall margin.
        assert!(before > 2.5 && before < std::f64::consts::PI, "{before}");
    }

    #[test]
    fn two_robots_take_different_frontiers() {
        let cfg = FrontierConfig::default();
        let mut grid = OccupancyGrid::new(cfg.resolution_m);
        // A 1 m wide corridor along x, open at both ends beyond the range.
        let corridor = |a: f64| {
            let s = a.sin();
            (s.abs() > 0.2).then(|| 0.5 / s.abs())
        };
        grid.integrate(&scan_at(0.0, 0.0, corridor), &cfg);
        let idle = [
            IdleRobot { id: 0, position: Point2::new(-0.3, 0.0) },
            IdleRobot { id: 1, position: Point2::new(0.3, 0.0) },
        ];
        let d = decide_frontier(&grid, &idle, &[], &[], &cfg);
        assert_eq!(d.assignments.len(), 2);
        let xs: Vec<f64> = d.assignments.iter().map(|a| a.target.x).collect();
        assert!(xs[0] * xs[1] < 0.0, "opposite ends: {xs:?}");
        for a in &d.assignments {
            assert!(a.target.y.abs() < 0.5 - cfg.clearance_m() + 0.03, "{:?}", a.target);
            let end_is_own_side = if a.robot == 0 { a.target.x < 0.0 } else { a.target.x > 0.0 };
            assert!(end_is_own_side, "nearest by path: {a:?}");
        }
    }
}
