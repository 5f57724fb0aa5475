//! Frontiers, found as `explore_lite` finds them: a breadth-first search outward from the
//! robot through free space.
//!
//! A *frontier cell* is an unknown cell with a free 4-neighbour. The search starts at the
//! free cell nearest the robot and walks free cells (4-connected); each frontier cell it
//! meets that is not yet part of a frontier starts one, grown through 8-connected frontier
//! cells. Only frontiers at least `min_frontier_size` long (cells × resolution) count. A
//! frontier keeps its cells, its size, its centroid, its cell nearest the robot (what
//! explore_lite calls `middle`) and [`Frontier::point`], the cell nearest the centroid:
//! the centroid of a curved frontier may lie in known space far from it, the point does
//! not.
//!
//! Frontiers behind walls, reached from the robot through no free cell, are not found: no
//! robot can get there through known space anyway.

use crate::config::FrontierConfig;
use crate::fill::Cell;
use crate::grid::{CellState, OccupancyGrid};
use shared_map::Point2;
use std::collections::VecDeque;

/// One frontier.
#[derive(Debug, Clone, PartialEq)]
pub struct Frontier {
    /// Centres of its cells.
    pub cells: Vec<Point2>,
    /// Cells × resolution, metres.
    pub size_m: f64,
    /// Mean of its cell centres.
    pub centroid: Point2,
    /// Its cell nearest the centroid: where it is, for goals, claims and the blacklist.
    pub point: Point2,
    /// Straight-line distance from the search's start to its nearest cell, metres.
    pub min_distance_m: f64,
}

impl OccupancyGrid {
    fn is_frontier_cell(&self, c: Cell) -> bool {
        self.state(c) == CellState::Unknown
            && self.neighbours4(c).any(|n| self.state(n) == CellState::Free)
    }

    /// The free cell nearest `p` within `radius_m` (breadth-first over any cells), if any.
    fn nearest_free(&self, p: Point2, radius_m: f64) -> Option<Cell> {
        let start = self.frame().cell_of(p)?;
        if self.state(start) == CellState::Free {
            return Some(start);
        }
        let mut seen = vec![false; self.len()];
        seen[self.index(start)] = true;
        let mut queue = VecDeque::from([start]);
        while let Some(c) = queue.pop_front() {
            for n in self.neighbours4(c) {
                let i = self.index(n);
                if seen[i] || self.frame().centre(n).distance(p) > radius_m {
                    continue;
                }
                if self.state(n) == CellState::Free {
                    return Some(n);
                }
                seen[i] = true;
                queue.push_back(n);
            }
        }
        None
    }

    /// The frontier that `initial` starts, flagging its cells in `flag`.
    fn grow_frontier(&self, initial: Cell, reference: Point2, flag: &mut [bool]) -> Frontier {
        let frame = *self.frame();
        let mut cells = Vec::new();
        let mut queue = VecDeque::from([initial]);
        flag[self.index(initial)] = true;
        while let Some(c) = queue.pop_front() {
            cells.push(frame.centre(c));
            for n in self.neighbours8(c) {
                let i = self.index(n);
                if !flag[i] && self.is_frontier_cell(n) {
                    flag[i] = true;
                    queue.push_back(n);
                }
            }
        }
        let centroid =
            cells.iter().fold(Point2::new(0.0, 0.0), |a, &p| a + p) * (1.0 / cells.len() as f64);
        let nearest = |to: Point2| {
            cells.iter().copied().min_by(|a, b| a.distance(to).total_cmp(&b.distance(to)))
        };
        let point = nearest(centroid).unwrap_or(centroid);
        let min_distance_m = nearest(reference).map_or(f64::INFINITY, |c| c.distance(reference));
        Frontier {
            size_m: cells.len() as f64 * frame.resolution_m,
            cells,
            centroid,
            point,
            min_distance_m,
        }
    }

    /// The frontiers reachable through free cells from `from`, at least
    /// `min_frontier_size` long, in the order the search met them. Empty when no free cell
    /// lies within the robot's clearance of `from`.
    pub fn frontiers_from(&self, from: Point2, cfg: &FrontierConfig) -> Vec<Frontier> {
        let Some(start) = self.nearest_free(from, cfg.clearance_m() + cfg.escape_m) else {
            return Vec::new();
        };
        let mut visited = vec![false; self.len()];
        let mut flag = vec![false; self.len()];
        let mut out = Vec::new();
        visited[self.index(start)] = true;
        let mut queue = VecDeque::from([start]);
        while let Some(c) = queue.pop_front() {
            for n in self.neighbours4(c) {
                let i = self.index(n);
                if self.state(n) == CellState::Free {
                    if !visited[i] {
                        visited[i] = true;
                        queue.push_back(n);
                    }
                } else if !flag[i] && self.is_frontier_cell(n) {
                    let f = self.grow_frontier(n, from, &mut flag);
                    if f.size_m >= cfg.min_frontier_size {
                        out.push(f);
                    }
                }
            }
        }
        out
    }

    /// Every frontier of the grid at least `min_frontier_size` long, reachable or not
    /// (for reports: how much boundary is left).
    pub fn all_frontiers(&self, cfg: &FrontierConfig) -> Vec<Frontier> {
        let mut flag = vec![false; self.len()];
        let mut out = Vec::new();
        let (w, h) = (self.frame().width, self.frame().height);
        for y in 0..h {
            for x in 0..w {
                let i = self.index((x, y));
                if !flag[i] && self.is_frontier_cell((x, y)) {
                    let f = self.grow_frontier((x, y), Point2::new(0.0, 0.0), &mut flag);
                    if f.size_m >= cfg.min_frontier_size {
                        out.push(f);
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{corridor, scan_at};

    fn scan(x: f64, range: impl Fn(f64) -> Option<f64>) -> shared_map::scan::ScanInput {
        scan_at(x, 0.0, range)
    }

    #[test]
    fn a_corridor_has_a_frontier_at_each_open_end_and_a_closed_room_none() {
        let cfg = FrontierConfig { min_frontier_size: 0.3, ..FrontierConfig::default() };
        let mut grid = OccupancyGrid::new(&cfg);
        // A 1 m wide corridor along x, open beyond the range at both ends.
        grid.integrate(&scan(0.0, corridor), &cfg).unwrap();
        let found = grid.frontiers_from(Point2::new(0.0, 0.0), &cfg);
        assert_eq!(found.len(), 2, "{:?}", found.iter().map(|f| f.point).collect::<Vec<_>>());
        let mut xs: Vec<f64> = found.iter().map(|f| f.point.x).collect();
        xs.sort_by(f64::total_cmp);
        assert!(xs[0] < -1.0 && xs[1] > 1.0, "{xs:?}");
        for f in &found {
            assert!(f.point.y.abs() < 0.5, "{:?}", f.point);
            assert!(f.size_m >= 0.3 && f.size_m < 1.6, "{}", f.size_m);
            assert!(
                (f.min_distance_m - f.cells.iter().map(|c| c.norm()).fold(f64::MAX, f64::min))
                    .abs()
                    < 1e-9
            );
        }
        assert_eq!(grid.all_frontiers(&cfg).len(), 2);
        let mut room = OccupancyGrid::new(&cfg);
        room.integrate(&scan(0.0, |_| Some(1.0)), &cfg).unwrap();
        assert!(room.frontiers_from(Point2::new(0.0, 0.0), &cfg).is_empty());
    }

    #[test]
    fn a_frontier_reached_through_no_free_cell_is_not_found() {
        let cfg = FrontierConfig { min_frontier_size: 0.3, ..FrontierConfig::default() };
        let mut grid = OccupancyGrid::new(&cfg);
        // Two closed-off scans: a room at x = 0 and open space at x = 6.
        grid.integrate(&scan(0.0, |_| Some(1.0)), &cfg).unwrap();
        grid.integrate(&scan(6.0, |_| None), &cfg).unwrap();
        assert!(grid.frontiers_from(Point2::new(0.0, 0.0), &cfg).is_empty());
        assert_eq!(grid.frontiers_from(Point2::new(6.0, 0.0), &cfg).len(), 1);
        assert_eq!(grid.all_frontiers(&cfg).len(), 1);
    }
}
