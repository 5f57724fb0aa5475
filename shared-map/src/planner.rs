//! Path planning inside a reachable region (where the robot centre may go).
//!
//! **Visibility graph (default).** In a polygon, a shortest path bends only at reflex
//! corners, touching each tangentially. The graph's nodes are the reflex vertices of the
//! region (nudged 1 mm inside, so a straight move between them is a proper inside-segment
//! test), edges are the pairs that see each other along a line tangent at both corners
//! (the *reduced* visibility graph: same shortest paths, far fewer ray casts). It is built once per map; a query runs one Dijkstra from the
//! start and then, per goal, takes the cheapest visible node. This gives the *exact*
//! shortest path length L(q) to every NBV candidate at once, deterministically, which is
//! what scoring needs — so it is the default.
//!
//! **RRT** (the seed's planner) is kept as an option: a tree grown from the start towards
//! uniform samples, with goal bias, then shortcut (greedily drop waypoints while a
//! straight move stays inside) and smoothed by random partial shortcuts; the shortest of
//! a few independent trees wins. One RRT per candidate is far slower than one Dijkstra for
//! all of them, its length is random, and uniform sampling rarely finds narrow passages
//! (measured on an explored two-room map over 40 queries: median 1.000× the exact length,
//! 98–100 % within 1.15×, the worst 1.06–1.19× where a tree went the long way round an
//! island).

use crate::geom::Point2;
use crate::reachable::{FreeShape, IndexedShape};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Which planner computes paths.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlannerKind {
    /// Exact shortest paths on the visibility graph.
    #[default]
    VisibilityGraph,
    /// RRT with goal bias and shortcutting.
    Rrt,
}

/// RRT parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RrtConfig {
    /// Tree growth step, metres.
    pub step_m: f64,
    /// Probability of sampling the goal.
    pub goal_bias: f64,
    /// Give up after this many samples.
    pub max_samples: usize,
    /// Random partial shortcuts after the greedy shortcut.
    pub smoothing_iterations: usize,
    /// Independent trees grown; the shortest result wins (shortcuts cannot move a path to
    /// the other side of an obstacle, a second tree can).
    pub restarts: usize,
}

impl Default for RrtConfig {
    fn default() -> Self {
        Self {
            step_m: 0.3,
            goal_bias: 0.1,
            max_samples: 4000,
            smoothing_iterations: 300,
            restarts: 3,
        }
    }
}

/// A planned path.
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Waypoints from start to goal, both included.
    pub waypoints: Vec<Point2>,
    /// Its length, metres.
    pub length_m: f64,
}

impl Path {
    fn from_points(waypoints: Vec<Point2>) -> Self {
        let length_m = waypoints.windows(2).map(|w| w[0].distance(w[1])).sum();
        Self { waypoints, length_m }
    }
}

/// Visibility-graph planner over one reachable region.
#[derive(Debug, Clone)]
pub struct VisibilityGraph {
    shape: IndexedShape,
    nodes: Vec<Point2>,
    adjacency: Vec<Vec<(u32, f64)>>,
}

/// Whether the line through corner `v` towards `w` is tangent at `v`: both boundary
/// neighbours of `v` lie on one side of it. A shortest path only bends around a corner it
/// touches tangentially, so edges that are not tangent at both ends are never used.
fn tangent(v: Point2, neighbours: (Point2, Point2), w: Point2) -> bool {
    let d = w - v;
    d.cross(neighbours.0 - v) * d.cross(neighbours.1 - v) >= -1e-12
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Entry(f64, u32);
impl Eq for Entry {}
impl Ord for Entry {
    fn cmp(&self, o: &Self) -> Ordering {
        o.0.total_cmp(&self.0).then(o.1.cmp(&self.1))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}

impl VisibilityGraph {
    /// Builds the graph of `shape`.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "node indices are u32: a graph over one map's reflex corners has far fewer than 2^32 nodes"
    )]
    pub fn new(shape: FreeShape) -> Self {
        // (nudged node, corner, its boundary neighbours)
        let mut corners: Vec<(Point2, Point2, (Point2, Point2))> = Vec::new();
        for ring in shape.rings() {
            let n = ring.len();
            for i in 0..n {
                let (p, v, q) = (ring[(i + n - 1) % n], ring[i], ring[(i + 1) % n]);
                // Free space is on the left; a right turn is a reflex (concave) corner.
                if (v - p).cross(q - v) < 0.0 {
                    let left = |d: Point2| Point2::new(-d.y, d.x).normalized();
                    let inward = (left(v - p) + left(q - v)).normalized();
                    corners.push((v + inward * 1e-3, v, (p, q)));
                }
            }
        }
        // Vertices where rings touch (or a ring touches itself): there "just off the
        // corner" may already be inside another ring.
        let mut seen = std::collections::HashSet::new();
        let touching: std::collections::HashSet<(u64, u64)> = shape
            .rings()
            .flatten()
            .map(|v| (v.x.to_bits(), v.y.to_bits()))
            .filter(|k| !seen.insert(*k))
            .collect();
        let shape = IndexedShape::new(shape);
        // A node 1 mm in along the corner's bisector is inside unless another boundary
        // passes within that millimetre: one short ray cast from just off the corner, not
        // a containment test over the whole boundary per corner (except where rings touch).
        corners.retain(|c| {
            if touching.contains(&(c.1.x.to_bits(), c.1.y.to_bits())) {
                return shape.shape.contains(c.0);
            }
            let just_off = c.1 + (c.0 - c.1) * 1e-3;
            shape.segment_clear(just_off, c.0)
        });
        let nodes: Vec<Point2> = corners.iter().map(|c| c.0).collect();
        let mut adjacency = vec![Vec::new(); nodes.len()];
        for i in 0..nodes.len() {
            for j in i + 1..nodes.len() {
                let (a, b) = (&corners[i], &corners[j]);
                if !(tangent(a.1, a.2, b.1) && tangent(b.1, b.2, a.1)) {
                    continue;
                }
                // Nodes are inside by construction: one ray cast per pair.
                if shape.segment_clear(nodes[i], nodes[j]) {
                    let d = nodes[i].distance(nodes[j]);
                    adjacency[i].push((j as u32, d));
                    adjacency[j].push((i as u32, d));
                }
            }
        }
        Self { shape, nodes, adjacency }
    }

    /// The region planned in.
    pub fn shape(&self) -> &IndexedShape {
        &self.shape
    }

    /// Number of graph nodes (reflex corners).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Shortest paths from `start` to every goal (`None` where a goal is not reachable).
    #[expect(
        clippy::cast_possible_truncation,
        reason = "node indices are u32: a graph over one map's reflex corners has far fewer than 2^32 nodes"
    )]
    pub fn paths(&self, start: Point2, goals: &[Point2]) -> Vec<Option<Path>> {
        let n = self.nodes.len();
        if !self.shape.shape.contains(start) {
            return vec![None; goals.len()];
        }
        // Dijkstra from start over the nodes.
        let mut dist = vec![f64::INFINITY; n];
        let mut parent = vec![u32::MAX; n];
        let mut heap = BinaryHeap::new();
        for (i, &p) in self.nodes.iter().enumerate() {
            if self.shape.segment_clear(start, p) {
                dist[i] = start.distance(p);
                heap.push(Entry(dist[i], i as u32));
            }
        }
        while let Some(Entry(d, u)) = heap.pop() {
            if d > dist[u as usize] {
                continue;
            }
            for &(v, w) in &self.adjacency[u as usize] {
                let nd = d + w;
                if nd < dist[v as usize] {
                    dist[v as usize] = nd;
                    parent[v as usize] = u;
                    heap.push(Entry(nd, v));
                }
            }
        }
        let chain = |mut u: u32| {
            let mut pts = Vec::new();
            while u != u32::MAX {
                pts.push(self.nodes[u as usize]);
                u = parent[u as usize];
            }
            pts.push(start);
            pts.reverse();
            pts
        };
        let order: Vec<u32> = (0..n as u32).filter(|&i| dist[i as usize].is_finite()).collect();
        goals
            .iter()
            .map(|&g| {
                if !self.shape.shape.contains(g) {
                    return None;
                }
                if self.shape.segment_clear(start, g) {
                    return Some(Path::from_points(vec![start, g]));
                }
                // Cheapest node that sees the goal: test in order of the lower bound (each
                // bound computed once, ties in node order).
                let mut bounded: Vec<(f64, u32)> = order
                    .iter()
                    .map(|&u| (dist[u as usize] + self.nodes[u as usize].distance(g), u))
                    .collect();
                bounded.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                // Nodes are inside by construction and `g` was checked: one ray cast each.
                bounded
                    .iter()
                    .map(|&(_, u)| u)
                    .find(|&u| self.shape.segment_clear(self.nodes[u as usize], g))
                    .map(|u| {
                        let mut pts = chain(u);
                        pts.push(g);
                        Path::from_points(pts)
                    })
            })
            .collect()
    }
}

/// RRT from `start` to `goal` in `shape`, shortcut and smoothed. `None` when no path was
/// found within the sample budget.
pub fn rrt(
    shape: &IndexedShape,
    start: Point2,
    goal: Point2,
    cfg: &RrtConfig,
    rng: &mut impl Rng,
) -> Option<Path> {
    if !shape.shape.contains(start) || !shape.shape.contains(goal) {
        return None;
    }
    if shape.segment_inside(start, goal) {
        return Some(Path::from_points(vec![start, goal]));
    }
    let (lo, hi) = shape.shape.outer.iter().fold(
        (
            Point2::new(f64::INFINITY, f64::INFINITY),
            Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
        ),
        |(lo, hi), p| {
            (Point2::new(lo.x.min(p.x), lo.y.min(p.y)), Point2::new(hi.x.max(p.x), hi.y.max(p.y)))
        },
    );
    let mut tree: Vec<(Point2, usize)> = vec![(start, usize::MAX)];
    for _ in 0..cfg.max_samples {
        let sample = if rng.random::<f64>() < cfg.goal_bias {
            goal
        } else {
            Point2::new(rng.random_range(lo.x..=hi.x), rng.random_range(lo.y..=hi.y))
        };
        let (near, _) = tree
            .iter()
            .enumerate()
            .map(|(i, (p, _))| (i, p.distance(sample)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap_or((0, 0.0));
        let from = tree[near].0;
        let d = from.distance(sample);
        if d < 1e-9 {
            continue;
        }
        let to = if d > cfg.step_m { from + (sample - from) * (cfg.step_m / d) } else { sample };
        if !shape.segment_inside(from, to) {
            continue;
        }
        tree.push((to, near));
        if shape.segment_inside(to, goal) {
            let mut pts = vec![goal];
            let mut i = tree.len() - 1;
            while i != usize::MAX {
                pts.push(tree[i].0);
                i = tree[i].1;
            }
            pts.reverse();
            let smoothed = smooth(shape, shortcut(shape, &pts), cfg.smoothing_iterations, rng);
            return Some(Path::from_points(shortcut(shape, &smoothed.waypoints)));
        }
    }
    None
}

/// Greedy shortcut: from each kept waypoint jump to the farthest one still in view.
pub fn shortcut(shape: &IndexedShape, pts: &[Point2]) -> Vec<Point2> {
    let mut out = vec![pts[0]];
    let mut i = 0;
    while i + 1 < pts.len() {
        let j = (i + 1..pts.len())
            .rev()
            .find(|&j| shape.segment_inside(pts[i], pts[j]))
            .unwrap_or(i + 1);
        out.push(pts[j]);
        i = j;
    }
    out
}

/// Random partial shortcuts: join two random points of the path when the straight move
/// between them stays inside.
fn smooth(
    shape: &IndexedShape,
    mut pts: Vec<Point2>,
    iterations: usize,
    rng: &mut impl Rng,
) -> Path {
    for _ in 0..iterations {
        if pts.len() < 3 {
            break;
        }
        let (mut a, mut b) =
            (rng.random_range(0..pts.len() - 1), rng.random_range(0..pts.len() - 1));
        if a == b {
            continue;
        }
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        let (ta, tb) = (rng.random::<f64>(), rng.random::<f64>());
        let pa = pts[a] + (pts[a + 1] - pts[a]) * ta;
        let pb = pts[b] + (pts[b + 1] - pts[b]) * tb;
        if shape.segment_inside(pa, pb) {
            let mut next = pts[..=a].to_vec();
            next.push(pa);
            next.push(pb);
            next.extend_from_slice(&pts[b + 1..]);
            next.dedup_by(|x, y| x.distance(*y) < 1e-9);
            pts = next;
        }
    }
    Path::from_points(pts)
}
