//! One decision: a frontier goal for each idle robot.
//!
//! 1. **Where a robot may stand.** Free cells at least the robot's clearance (radius + wall
//!    margin) from every occupied or unknown cell (an unknown pinhole whose four
//!    neighbours are free counts as free), and clear of the other robots and of the routes
//!    busy robots still drive (all move at once). A robot that stopped closer than its
//!    clearance to a wall may leave through free cells within `escape_m`.
//! 2. **Frontiers** from each idle robot ([`OccupancyGrid::frontiers_from`]), less those on
//!    the blacklist and those within `claim_radius_m` of a frontier another robot pursues.
//! 3. **Goal and cost.** Dijkstra from the robot over the cells it may cross; a frontier's
//!    goal is the reachable standable cell nearest its point (within `goal_search_m`).
//!    The cost is explore_lite's, `potential_scale · path · resolution − gain_scale ·
//!    size`, with the path length in metres (explore_lite takes the straight line to the
//!    frontier's nearest cell) and the size in metres.
//! 4. **Several idle robots.** The cheapest (robot, frontier) pair is assigned first; its
//!    route is then kept clear and its frontier claimed for the others, and the next
//!    cheapest pair among the rest follows.
//!
//! Exploration is over when no idle robot has a goal, no robot is busy, and no frontier is
//! only waiting for its blacklist entry to expire: a blacklist delays, it does not end
//! exploration, until a frontier has failed often enough to be given up
//! ([`crate::blacklist::GIVE_UP_AFTER`]). What is left then (no goal, or given up) is
//! reported as unreachable.

use crate::blacklist::FrontierBlacklist;
use crate::config::FrontierConfig;
use crate::fill::Cell;
use crate::grid::{CellState, OccupancyGrid};
use crate::search::Frontier;
use shared_map::Point2;
use shared_map::robots::{BusyRobot, IdleRobot};
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// A goal for one idle robot.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierAssignment {
    /// The idle robot's id.
    pub robot: u16,
    /// Where to scan next.
    pub target: Point2,
    /// The point of the frontier it is for (what claims and the blacklist use).
    pub frontier: Point2,
    /// The frontier's size, metres.
    pub size_m: f64,
    /// Waypoints from the robot to the target (robot position first).
    pub waypoints: Vec<Point2>,
    /// Path length, metres.
    pub length_m: f64,
    /// explore_lite's cost of the choice (lower is better).
    pub cost: f64,
}

/// The result of one frontier decision.
#[derive(Debug, Clone, PartialEq)]
pub struct FrontierDecision {
    /// Goals, at most one per idle robot.
    pub assignments: Vec<FrontierAssignment>,
    /// `Some(metres)` when exploration is over (no goal for any idle robot, none busy,
    /// none waiting for the blacklist): the frontier the idle robots found but could not
    /// reach or gave up.
    pub done: Option<f64>,
    /// Size of every frontier in the grid, reachable or not, metres.
    pub frontier_m: f64,
}

/// Per-cell masks of one decision.
struct Masks {
    /// Free, clear of walls and unknown cells by the clearance.
    standable: Vec<bool>,
    /// Free and at least the robot radius from walls and unknown cells.
    touchable: Vec<bool>,
}

/// Cells whose square comes closer than `radius_m` to the centre cell's centre.
fn disc_offsets(radius_m: f64, res: f64) -> Vec<(i64, i64)> {
    #[expect(
        clippy::cast_possible_truncation,
        reason = "a radius in cells: a bounded length over the resolution"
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

/// `cell` moved by `(dx, dy)`, if still inside a `w × h` grid.
fn offset((x, y): Cell, (dx, dy): (i64, i64), w: usize, h: usize) -> Option<Cell> {
    let nx = usize::try_from(i64::try_from(x).ok()? + dx).ok()?;
    let ny = usize::try_from(i64::try_from(y).ok()? + dy).ok()?;
    (nx < w && ny < h).then_some((nx, ny))
}

impl OccupancyGrid {
    /// The state planning uses: an unknown pinhole (all four neighbours free, left between
    /// two scans' cells) counts as free, so it blocks no robot.
    fn planning_free(&self, c: Cell) -> bool {
        match self.state(c) {
            CellState::Free => true,
            CellState::Unknown => {
                self.neighbours4(c).count() == 4
                    && self.neighbours4(c).all(|n| self.state(n) == CellState::Free)
            }
            CellState::Occupied => false,
        }
    }

    fn stamp(&self, mask: &mut [bool], c: Cell, offsets: &[(i64, i64)]) {
        let (w, h) = (self.frame().width, self.frame().height);
        for &o in offsets {
            if let Some(n) = offset(c, o, w, h) {
                mask[self.index(n)] = false;
            }
        }
    }

    fn stamp_path(&self, mask: &mut [bool], path: &[Point2], offsets: &[(i64, i64)]) {
        for pair in path.windows(2) {
            for c in self.segment_cells(pair[0], pair[1]) {
                self.stamp(mask, c, offsets);
            }
        }
        if let [only] = path
            && let Some(c) = self.frame().cell_of(*only)
        {
            self.stamp(mask, c, offsets);
        }
    }

    fn masks(&self, cfg: &FrontierConfig) -> Masks {
        let (w, h) = (self.frame().width, self.frame().height);
        let free: Vec<bool> = (0..self.len()).map(|i| self.planning_free((i % w, i / w))).collect();
        let mut standable = free.clone();
        let mut touchable = free.clone();
        let res = self.resolution_m();
        let clearance = disc_offsets(cfg.clearance_m(), res);
        let body = disc_offsets(cfg.robot_radius_m, res);
        for y in 0..h {
            for x in 0..w {
                let c = (x, y);
                // A blocked cell next to free space blocks a disc around it (others are
                // covered by their neighbours' discs); the grid's border is unknown beyond.
                let border = x == 0 || y == 0 || x + 1 == w || y + 1 == h;
                let edge = !free[self.index(c)] && self.neighbours4(c).any(|n| free[self.index(n)]);
                if edge || border {
                    self.stamp(&mut standable, c, &clearance);
                    self.stamp(&mut touchable, c, &body);
                }
            }
        }
        Masks { standable, touchable }
    }
}

/// Dijkstra distances (tenths of a cell: 10 straight, 14 diagonal) and parents from one
/// start cell.
struct Field {
    start: Cell,
    dist: Vec<u32>,
    parent: Vec<u32>,
}

impl Field {
    #[expect(
        clippy::cast_possible_truncation,
        reason = "cell indices fit u32: grids are bounded far below 2^32 cells"
    )]
    fn new(grid: &OccupancyGrid, start: Cell, ok: &dyn Fn(Cell) -> bool) -> Self {
        let (w, h) = (grid.frame().width, grid.frame().height);
        let mut dist = vec![u32::MAX; grid.len()];
        let mut parent = vec![u32::MAX; grid.len()];
        let mut heap = BinaryHeap::new();
        dist[grid.index(start)] = 0;
        heap.push(Reverse((0u32, grid.index(start))));
        while let Some(Reverse((d, i))) = heap.pop() {
            if d > dist[i] {
                continue;
            }
            let c = (i % w, i / w);
            for dy in -1i64..=1 {
                for dx in -1i64..=1 {
                    if dx == 0 && dy == 0 {
                        continue;
                    }
                    let Some(n) = offset(c, (dx, dy), w, h) else { continue };
                    if !ok(n) {
                        continue;
                    }
                    // No corner cutting past a blocked cell.
                    if dx != 0 && dy != 0 {
                        let (a, b) = (offset(c, (dx, 0), w, h), offset(c, (0, dy), w, h));
                        if !a.is_some_and(ok) || !b.is_some_and(ok) {
                            continue;
                        }
                    }
                    let nd = d + if dx != 0 && dy != 0 { 14 } else { 10 };
                    let j = grid.index(n);
                    if nd < dist[j] {
                        dist[j] = nd;
                        parent[j] = i as u32;
                        heap.push(Reverse((nd, j)));
                    }
                }
            }
        }
        Self { start, dist, parent }
    }

    /// A field that reaches nothing (a robot outside the grid).
    fn empty(grid: &OccupancyGrid) -> Self {
        Self {
            start: (usize::MAX, usize::MAX),
            dist: vec![u32::MAX; grid.len()],
            parent: vec![u32::MAX; grid.len()],
        }
    }

    fn length_m(&self, grid: &OccupancyGrid, c: Cell) -> f64 {
        f64::from(self.dist[grid.index(c)]) / 10.0 * grid.resolution_m()
    }

    fn cells_to(&self, grid: &OccupancyGrid, goal: Cell) -> Vec<Cell> {
        let w = grid.frame().width;
        let mut cells = vec![goal];
        let mut k = grid.index(goal);
        while self.parent[k] != u32::MAX {
            k = self.parent[k] as usize;
            cells.push((k % w, k / w));
        }
        cells.reverse();
        cells
    }
}

/// The best (robot, frontier) pair of one round.
struct Choice {
    /// Index into this round's robots.
    robot: usize,
    /// Index into that robot's frontiers.
    frontier: usize,
    goal: Cell,
    cost: f64,
}

/// Chooses frontier goals for the idle robots (see the module docs). `pursued` holds the
/// frontier points busy robots are on their way to; `t_s` is the fleet time the blacklist
/// is read at.
pub fn decide_frontier(
    grid: &OccupancyGrid,
    idle: &[IdleRobot],
    busy: &[BusyRobot],
    pursued: &[Point2],
    blacklist: &FrontierBlacklist,
    t_s: f64,
    cfg: &FrontierConfig,
) -> FrontierDecision {
    let frontier_m = grid.all_frontiers(cfg).iter().map(|f| f.size_m).sum();
    let mut decision = FrontierDecision { assignments: Vec::new(), done: None, frontier_m };
    if grid.len() == 0 {
        decision.done = busy.iter().all(|b| b.parked).then_some(0.0);
        return decision;
    }
    let masks = grid.masks(cfg);
    let res = grid.resolution_m();
    let robot_disc = disc_offsets(2.0 * cfg.robot_radius_m + cfg.robot_margin_m, res);
    let mut claimed: Vec<Point2> = pursued.to_vec();
    let mut routes: Vec<Vec<Point2>> = busy
        .iter()
        .map(|b| std::iter::once(b.position).chain(b.remaining_path.iter().copied()).collect())
        .collect();
    // Each idle robot's frontiers (they depend on the grid only, not on this decision's
    // routes), found once: robot and its frontiers, for the robots not yet assigned.
    let mut remaining: Vec<(&IdleRobot, Vec<Frontier>)> =
        idle.iter().map(|r| (r, grid.frontiers_from(r.position, cfg))).collect();
    let mut unreachable: Vec<(Point2, f64)> = Vec::new();
    // Blacklisted frontiers not yet given up: exploration waits for them.
    let mut waiting_for_blacklist = false;
    let goal_disc = disc_offsets(cfg.goal_search_m, res);
    while !remaining.is_empty() {
        // Per remaining robot: the cells it may cross and its Dijkstra field.
        let mut fields: Vec<(Field, Vec<bool>)> = Vec::with_capacity(remaining.len());
        let mut best: Option<Choice> = None;
        for (k, (robot, found)) in remaining.iter().enumerate() {
            let mut pass = masks.standable.clone();
            for other in idle.iter().filter(|o| o.id != robot.id) {
                if let Some(c) = grid.frame().cell_of(other.position) {
                    grid.stamp(&mut pass, c, &robot_disc);
                }
            }
            for r in &routes {
                grid.stamp_path(&mut pass, r, &robot_disc);
            }
            let Some(start) = grid.frame().cell_of(robot.position) else {
                fields.push((Field::empty(grid), pass));
                continue;
            };
            let ok = |c: Cell| {
                c == start
                    || pass[grid.index(c)]
                    || (masks.touchable[grid.index(c)]
                        && grid.frame().centre(c).distance(robot.position) < cfg.escape_m)
            };
            let field = Field::new(grid, start, &ok);
            for (fi, f) in found.iter().enumerate() {
                if blacklist.given_up(f.point, cfg) {
                    note_unreachable(&mut unreachable, f);
                    continue;
                }
                if blacklist.contains(f.point, t_s, cfg) {
                    waiting_for_blacklist = true;
                    continue;
                }
                if claimed.iter().any(|c| c.distance(f.point) < cfg.claim_radius_m) {
                    continue;
                }
                let Some(goal) = nearest_goal(grid, &field, &pass, f.point, &goal_disc, cfg) else {
                    note_unreachable(&mut unreachable, f);
                    continue;
                };
                let cost = cfg.potential_scale * field.length_m(grid, goal) * res
                    - cfg.gain_scale * f.size_m;
                if best.as_ref().is_none_or(|b| cost < b.cost) {
                    best = Some(Choice { robot: k, frontier: fi, goal, cost });
                }
            }
            fields.push((field, pass));
        }
        let Some(choice) = best else { break };
        let (robot, mut found) = remaining.remove(choice.robot);
        let frontier = found.swap_remove(choice.frontier);
        let (field, pass) = &fields[choice.robot];
        let cells = field.cells_to(grid, choice.goal);
        let waypoints = string_pull(grid, robot.position, &cells, pass, &masks.touchable, cfg);
        let target = *waypoints.last().unwrap_or(&robot.position);
        claimed.push(frontier.point);
        routes.push(waypoints.clone());
        decision.assignments.push(FrontierAssignment {
            robot: robot.id,
            target,
            frontier: frontier.point,
            size_m: frontier.size_m,
            length_m: field.length_m(grid, choice.goal),
            waypoints,
            cost: choice.cost,
        });
    }
    if decision.assignments.is_empty() && busy.iter().all(|b| b.parked) && !waiting_for_blacklist {
        decision.done = Some(unreachable.iter().map(|(_, s)| s).sum());
    }
    decision
}

/// Remembers `f` as found but left (no goal, or given up), once.
fn note_unreachable(unreachable: &mut Vec<(Point2, f64)>, f: &Frontier) {
    if !unreachable.iter().any(|(p, _)| p.distance(f.point) < 1e-9) {
        unreachable.push((f.point, f.size_m));
    }
}

/// The reachable standable cell nearest `point` within `goal_search_m` (ties: the shorter
/// path).
fn nearest_goal(
    grid: &OccupancyGrid,
    field: &Field,
    pass: &[bool],
    point: Point2,
    disc: &[(i64, i64)],
    cfg: &FrontierConfig,
) -> Option<Cell> {
    let frame = grid.frame();
    let centre = frame.cell_of(point)?;
    let mut best: Option<(f64, u32, Cell)> = None;
    for &o in disc {
        let Some(c) = offset(centre, o, frame.width, frame.height) else { continue };
        let i = grid.index(c);
        if field.dist[i] == u32::MAX || !(pass[i] || c == field.start) {
            continue;
        }
        let d = frame.centre(c).distance(point);
        if d <= cfg.goal_search_m
            && best.is_none_or(|(bd, bl, _)| {
                d < bd - 1e-12 || ((d - bd).abs() <= 1e-12 && field.dist[i] < bl)
            })
        {
            best = Some((d, field.dist[i], c));
        }
    }
    best.map(|(_, _, c)| c)
}

/// The cell path as waypoints the follower can drive: from each waypoint, straight to the
/// furthest later cell in line of sight over cells the path may cross.
fn string_pull(
    grid: &OccupancyGrid,
    from: Point2,
    cells: &[Cell],
    pass: &[bool],
    touchable: &[bool],
    cfg: &FrontierConfig,
) -> Vec<Point2> {
    let start = cells.first().copied();
    let ok = |c: Cell| {
        Some(c) == start
            || pass[grid.index(c)]
            || (touchable[grid.index(c)] && grid.frame().centre(c).distance(from) < cfg.escape_m)
    };
    let points: Vec<Point2> = std::iter::once(from)
        .chain(cells.iter().skip(1).map(|&c| grid.frame().centre(c)))
        .collect();
    let mut waypoints = vec![points[0]];
    let mut i = 0;
    while i + 1 < points.len() {
        let mut j = points.len() - 1;
        while j > i + 1 && !grid.segment_cells(points[i], points[j]).into_iter().all(ok) {
            j -= 1;
        }
        waypoints.push(points[j]);
        i = j;
    }
    waypoints
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{corridor, scan_at as scan};

    fn cfg() -> FrontierConfig {
        FrontierConfig { min_frontier_size: 0.3, ..FrontierConfig::default() }
    }

    #[test]
    fn two_robots_take_the_two_ends_of_a_corridor_each_its_own() {
        let cfg = cfg();
        let mut grid = OccupancyGrid::new(&cfg);
        grid.integrate(&scan(0.0, 0.0, corridor), &cfg).unwrap();
        let idle = [
            IdleRobot { id: 0, position: Point2::new(-0.3, 0.0) },
            IdleRobot { id: 1, position: Point2::new(0.3, 0.0) },
        ];
        let d = decide_frontier(&grid, &idle, &[], &[], &FrontierBlacklist::default(), 0.0, &cfg);
        assert_eq!(d.assignments.len(), 2, "{d:?}");
        for a in &d.assignments {
            let own_side = if a.robot == 0 { a.target.x < -0.5 } else { a.target.x > 0.5 };
            assert!(own_side, "nearest by path: {a:?}");
            assert!(a.target.y.abs() <= 0.5 - cfg.clearance_m() + 0.02, "{:?}", a.target);
            assert!(a.cost < 0.0 && a.length_m > 0.5, "{a:?}");
            // From the robot, every waypoint leg over free cells only.
            assert_eq!(a.waypoints[0], idle[usize::from(a.robot)].position);
            assert!(a.waypoints.len() >= 2, "{a:?}");
            for leg in a.waypoints.windows(2) {
                for c in grid.segment_cells(leg[0], leg[1]) {
                    assert_eq!(grid.state(c), CellState::Free, "leg {leg:?} crosses {c:?}");
                }
            }
        }
        assert!(d.done.is_none());
        assert!(d.frontier_m > 1.5, "{}", d.frontier_m);
    }

    #[test]
    fn blacklisted_and_claimed_frontiers_are_skipped_and_exploration_ends() {
        let cfg = cfg();
        let mut grid = OccupancyGrid::new(&cfg);
        grid.integrate(&scan(0.0, 0.0, corridor), &cfg).unwrap();
        let me = [IdleRobot { id: 3, position: Point2::new(0.0, 0.0) }];
        let free = decide_frontier(&grid, &me, &[], &[], &FrontierBlacklist::default(), 0.0, &cfg);
        let first = free.assignments[0].frontier;
        // The other end is pursued by a busy robot: only `first`'s side is left.
        let other = grid
            .all_frontiers(&cfg)
            .into_iter()
            .map(|f| f.point)
            .find(|p| p.x * first.x < 0.0)
            .unwrap();
        let busy = [BusyRobot {
            position: Point2::new(-5.0, 0.0),
            target: other,
            remaining_path: vec![],
            parked: false,
        }];
        let mut list = FrontierBlacklist::default();
        list.insert(first, 0.0, &cfg);
        let d = decide_frontier(&grid, &me, &busy, &[other], &list, 10.0, &cfg);
        assert!(d.assignments.is_empty() && d.done.is_none(), "busy robot still out: {d:?}");
        // With nobody busy and both ends failed once: not over, only waiting for the
        // blacklist (it delays, it does not end exploration)…
        list.insert(other, 0.0, &cfg);
        let d = decide_frontier(&grid, &me, &[], &[], &list, 10.0, &cfg);
        assert!(d.assignments.is_empty() && d.done.is_none(), "{d:?}");
        // …which expires.
        let d = decide_frontier(&grid, &me, &[], &[], &list, 1e4, &cfg);
        assert_eq!(d.assignments.len(), 1);
        // Failed three times each: given up, over, and reported as left unreachable.
        for t in [1e4, 1e5] {
            list.insert(first, t, &cfg);
            list.insert(other, t, &cfg);
        }
        let d = decide_frontier(&grid, &me, &[], &[], &list, 1e5 + 1.0, &cfg);
        let both: f64 = grid.all_frontiers(&cfg).iter().map(|f| f.size_m).sum();
        assert!(d.done.is_some_and(|m| (m - both).abs() < 1e-9), "{d:?}");
    }

    #[test]
    fn frontiers_without_a_goal_are_reported_unreachable_and_a_blacklisted_one_delays_the_end() {
        // No standable cell lies within 1 cm of a frontier: no goal for either end.
        let cfg = FrontierConfig { goal_search_m: 0.01, ..cfg() };
        let mut grid = OccupancyGrid::new(&cfg);
        grid.integrate(&scan(0.0, 0.0, corridor), &cfg).unwrap();
        let me = [IdleRobot { id: 0, position: Point2::new(0.0, 0.0) }];
        let ends = grid.all_frontiers(&cfg);
        assert_eq!(ends.len(), 2);
        let d = decide_frontier(&grid, &me, &[], &[], &FrontierBlacklist::default(), 0.0, &cfg);
        assert!(d.assignments.is_empty(), "{d:?}");
        let both: f64 = ends.iter().map(|f| f.size_m).sum();
        assert!(d.done.is_some_and(|m| (m - both).abs() < 1e-9), "{d:?}");
        // One end blacklisted (failed once): exploration waits for it.
        let mut list = FrontierBlacklist::default();
        list.insert(ends[0].point, 0.0, &cfg);
        let d = decide_frontier(&grid, &me, &[], &[], &list, 0.0, &cfg);
        assert!(d.done.is_none(), "{d:?}");
        // After it expires, both are unreachable again.
        let d = decide_frontier(&grid, &me, &[], &[], &list, 1e4, &cfg);
        assert!(d.done.is_some_and(|m| (m - both).abs() < 1e-9), "{d:?}");
    }
}
