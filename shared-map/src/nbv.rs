//! Next-best-view decisions for a fleet (NBV §2.1, seed §4.6–4.7, §7).
//!
//! One call of [`decide`] turns the global map, the idle robots, the busy robots' targets,
//! the blacklist and the time into one target + path per idle robot, or an explicit
//! reason why exploration is over:
//!
//! 1. **Candidates** are sampled in the visibility range of free edges: a point `p` on a
//!    free edge (length-weighted), then `q = p + s·d` with `d` within the incidence limit of
//!    the edge's inward normal and `s` up to 80 % of the range. `q` must lie in the
//!    **reachable region** (the fix the seed names: it drew from the whole map), see `p`,
//!    and not be blacklisted.
//! 2. **Registration**: a view must overlap the map — candidates seeing less than
//!    `registration_min_solid_m` of wall are rejected.
//! 3. **Gain** A(q) by ray casting (see [`crate::visibility`]), kept as a set of weighted
//!    sample points of the potential view, so overlaps between views can be measured.
//! 4. **Assignment**, greedy and deterministic: repeatedly the (robot, candidate) pair
//!    with the best `g = A'(q)·e^(−λ·L(q))` wins, where `L` is the exact path length in that
//!    robot's reachable region (other robots, their targets and the routes busy robots
//!    still drive cut out as swept capsules; paths assigned in the same round kept apart) and `A'`
//!    the gain not already expected from assigned or busy targets. So two robots do not
//!    chase the same area, nor meet on the way.
//! 5. **No silent stop.** If sampling finds nothing because no view sees enough wall to
//!    register (the frontier of an open, barely known area), it samples again without that
//!    rule. If still nothing is assigned and nobody is busy, every free edge is probed for
//!    a reachable viewpoint with a line of sight to it, and probe views that add area are
//!    assigned. Only then is exploration over: free edge that robots can view but whose
//!    views add nothing is exhausted, free edge no robot can view from where it may go is
//!    unreachable. `Complete` when the free edge, or its unreachable part, is below
//!    `free_edge_limit_m`; otherwise `NothingReachable` with the unreachable length.
//!
//! The reachable region comes from the map eroded by the clearance. A caller that decides
//! again and again as the map grows keeps an [`ErodedMap`] and calls [`decide_with`]: the
//! erosion is then redone only where the map changed, instead of over the whole map on
//! every decision (it was most of a decision's time).
//!
//! Known weakness: A(q) assumes everything beyond a free edge is unknown out to the
//! range, so a thin free edge tucked along a wall keeps promising area until robots have
//! looked at it from several sides (seen: a 3-robot run of the two-room test world took
//! 38 rounds where 15 suffice once the region was smoother).

use crate::eroded_map::ErodedMap;
use crate::geom::{Point2, point_segment_distance};
use crate::planner::{Path, PlannerKind, RrtConfig, VisibilityGraph, rrt};
use crate::reachable::{Capsule, FreeShape, eroded, reachable_in};
use crate::region::SafeRegion;
use crate::robots::{BusyRobot, IdleRobot};
use crate::visibility::VisibilityIndex;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// NBV parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NbvConfig {
    /// Sensor range used for planning, metres.
    pub range_max_m: f64,
    /// Incidence limit τ, radians.
    pub incidence_limit_rad: f64,
    /// Robot bounding radius, metres.
    pub robot_radius_m: f64,
    /// Extra clearance to walls beyond the radius, metres.
    pub wall_margin_m: f64,
    /// Extra clearance between two robots beyond touching, metres.
    pub robot_margin_m: f64,
    /// Candidates accepted per decision.
    pub candidates: usize,
    /// Sampling attempts per accepted candidate before giving up.
    pub attempts_per_candidate: usize,
    /// λ of g(q) = A(q)·e^(−λL(q)), 1/m: large prefers near small gains.
    pub lambda_per_m: f64,
    /// Least wall length a view must see (registration overlap), metres.
    pub registration_min_solid_m: f64,
    /// Rays cast for A(q).
    pub gain_rays: usize,
    /// Candidates adding less than this are worthless, m².
    pub min_gain_m2: f64,
    /// Exploration is complete when less free edge than this is left, metres.
    pub free_edge_limit_m: f64,
    /// Free edges shorter than this are not sampled, metres.
    pub min_free_edge_m: f64,
    /// A failed target blocks candidates within this distance, metres.
    pub blacklist_radius_m: f64,
    /// ... for this long, seconds.
    pub blacklist_duration_s: f64,
    /// Path planner.
    pub planner: PlannerKind,
    /// RRT parameters (when `planner = "rrt"`).
    pub rrt: RrtConfig,
}

impl Default for NbvConfig {
    fn default() -> Self {
        Self {
            range_max_m: 2.0,
            incidence_limit_rad: 60f64.to_radians(),
            robot_radius_m: 0.08,
            wall_margin_m: 0.04,
            robot_margin_m: 0.05,
            candidates: 40,
            attempts_per_candidate: 6,
            lambda_per_m: 0.2,
            registration_min_solid_m: 0.3,
            gain_rays: 120,
            min_gain_m2: 0.02,
            free_edge_limit_m: 0.5,
            min_free_edge_m: 0.03,
            blacklist_radius_m: 0.3,
            blacklist_duration_s: 120.0,
            planner: PlannerKind::VisibilityGraph,
            rrt: RrtConfig::default(),
        }
    }
}

/// An NBV parameter out of its range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("[nbv] {0}")]
pub struct NbvConfigError(pub &'static str);

impl NbvConfig {
    /// Checks every parameter at load time: finite, positive where it must be, and sizes
    /// bounded so one decision's cost stays bounded.
    ///
    /// ```
    /// use shared_map::nbv::NbvConfig;
    /// assert!(NbvConfig::default().validate().is_ok());
    /// assert!(NbvConfig { candidates: 0, ..NbvConfig::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<(), NbvConfigError> {
        let non_negative = [
            self.wall_margin_m,
            self.robot_margin_m,
            self.lambda_per_m,
            self.registration_min_solid_m,
            self.min_gain_m2,
            self.free_edge_limit_m,
            self.min_free_edge_m,
            self.blacklist_radius_m,
            self.blacklist_duration_s,
        ];
        if non_negative.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(NbvConfigError("lengths, areas, λ and durations must be finite and ≥ 0"));
        }
        if !(self.range_max_m.is_finite() && self.range_max_m > 0.0 && self.range_max_m < 1e3) {
            return Err(NbvConfigError("range_max_m must be in (0, 1000) m"));
        }
        if !(self.robot_radius_m.is_finite() && self.robot_radius_m > 0.0) {
            return Err(NbvConfigError("robot_radius_m must be > 0"));
        }
        if !(self.incidence_limit_rad > 0.0 && self.incidence_limit_rad < 89f64.to_radians()) {
            return Err(NbvConfigError("incidence_limit_rad must be in (0°, 89°)"));
        }
        if !(1..=10_000).contains(&self.candidates)
            || !(1..=1_000).contains(&self.attempts_per_candidate)
            || !(4..=100_000).contains(&self.gain_rays)
        {
            return Err(NbvConfigError(
                "candidates in 1..=10000, attempts_per_candidate in 1..=1000, gain_rays in 4..=100000",
            ));
        }
        Ok(())
    }

    /// Clearance of the robot centre to walls.
    pub fn clearance_m(&self) -> f64 {
        self.robot_radius_m + self.wall_margin_m
    }

    fn separation_m(&self) -> f64 {
        2.0 * self.robot_radius_m + self.robot_margin_m
    }
}

/// Targets that failed recently, with when they may be tried again, and views found
/// exhausted for good.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Blacklist {
    entries: Vec<(Point2, f64)>,
    exhausted: Vec<Point2>,
    /// Free-edge points a close, clear look did not resolve (see [`Blacklist::looked_at`]).
    unresolved: Vec<Point2>,
    /// Every view that ever disappointed (kept past expiry: the retry comes after it).
    disappointments: Vec<Point2>,
}

/// Points hashed on a 10 cm grid, for "is there one within a few cm" queries.
struct PointSet {
    cells: std::collections::HashMap<(i64, i64), Vec<Point2>>,
}

impl PointSet {
    const CELL_M: f64 = 0.1;

    fn new(points: &[Point2]) -> Self {
        let mut cells: std::collections::HashMap<(i64, i64), Vec<Point2>> =
            std::collections::HashMap::new();
        for &p in points {
            cells.entry(Self::key(p)).or_default().push(p);
        }
        Self { cells }
    }

    #[expect(
        clippy::cast_possible_truncation,
        reason = "a grid key of coordinates checked finite and bounded"
    )]
    fn key(p: Point2) -> (i64, i64) {
        ((p.x / Self::CELL_M).floor() as i64, (p.y / Self::CELL_M).floor() as i64)
    }

    /// Whether a point lies within `r` (≤ one cell) of `p`.
    fn near(&self, p: Point2, r: f64) -> bool {
        if self.cells.is_empty() {
            return false;
        }
        let (kx, ky) = Self::key(p);
        (-1..=1).any(|dx| {
            (-1..=1).any(|dy| {
                self.cells
                    .get(&(kx + dx, ky + dy))
                    .is_some_and(|v| v.iter().any(|q| q.distance(p) < r))
            })
        })
    }
}

/// Free-edge points closer than this to an unresolved point count as unresolved, metres.
const UNRESOLVED_RADIUS_M: f64 = 0.04;

impl Blacklist {
    /// Blocks the area around `target` until `now_s + blacklist_duration_s`.
    pub fn insert(&mut self, target: Point2, now_s: f64, cfg: &NbvConfig) {
        self.insert_for(target, now_s, cfg.blacklist_duration_s);
    }

    /// Blocks the area around `target` for `duration_s`.
    pub fn insert_for(&mut self, target: Point2, now_s: f64, duration_s: f64) {
        self.entries.push((target, now_s + duration_s));
    }

    /// A view at `target` revealed far less than it promised. The first time it is blocked
    /// for `retry_s`; if it disappoints again it is exhausted for good (A(q) is optimistic
    /// behind thin free edges, and looking again will not change that).
    pub fn disappointed(&mut self, target: Point2, now_s: f64, retry_s: f64, cfg: &NbvConfig) {
        let near = |p: &Point2| p.distance(target) < cfg.blacklist_radius_m;
        if self.disappointments.iter().any(near) || self.exhausted.iter().any(near) {
            self.exhausted.push(target);
        } else {
            self.insert_for(target, now_s, retry_s);
        }
        self.disappointments.push(target);
    }

    /// `true` when `p` is near a target blocked at `now_s`, or near an exhausted view.
    pub fn blocks(&self, p: Point2, now_s: f64, cfg: &NbvConfig) -> bool {
        self.is_exhausted(p, cfg)
            || self
                .entries
                .iter()
                .any(|&(t, until)| now_s < until && t.distance(p) < cfg.blacklist_radius_m)
    }

    /// `true` when `p` is near a view found exhausted.
    pub fn is_exhausted(&self, p: Point2, cfg: &NbvConfig) -> bool {
        self.exhausted.iter().any(|t| t.distance(p) < cfg.blacklist_radius_m)
    }

    /// Forgets expired entries (exhausted views stay).
    pub fn expire(&mut self, now_s: f64) {
        self.entries.retain(|&(_, until)| now_s < until);
    }

    /// Entries still held (target, until).
    pub fn entries(&self) -> &[(Point2, f64)] {
        &self.entries
    }

    /// Views found exhausted.
    pub fn exhausted(&self) -> &[Point2] {
        &self.exhausted
    }

    /// Free-edge memory, called with the map merged *after* a scan taken at `from`. Free
    /// edge still in plain view of the scan — within `reach_m`, below the incidence limit,
    /// nothing between — is something this sensor does not resolve by looking (a crack
    /// between wall sightings, a sliver behind a corner): it no longer promises area, is
    /// not sampled for candidates, and does not keep exploration going. Point memory alone
    /// (blacklisting targets) let robots chase the same edge from ever new viewpoints.
    ///
    /// Only free edge that was already there *before* the scan (in `before`, within
    /// 5 cm) counts: free edge this scan just made has not been looked at yet. The end of
    /// what a scan can claim along a corridor narrower than its incidence limit resolves
    /// (its walls turn too oblique to see) is new free edge a metre ahead after every scan;
    /// marked at once, a 0.4 m corridor was given up after its first metres and the run
    /// called `complete` at a third of the world.
    ///
    /// Callers use half the range after every scan (edges nearer than that are seen
    /// well), and three quarters of it after a view that revealed far less than it
    /// promised.
    pub fn looked_at(
        &mut self,
        map: &SafeRegion,
        before: &SafeRegion,
        from: Point2,
        reach_m: f64,
        cfg: &NbvConfig,
    ) {
        let index = VisibilityIndex::new(map);
        let known = PointSet::new(&self.unresolved);
        let reach = reach_m.min(cfg.range_max_m);
        let old_free: Vec<Point2> = free_edges_near(before, from, reach + 0.05, 0.025)
            .flat_map(|(e, n)| (0..=n).map(move |k| e.a + (e.b - e.a) * (k as f64 / n as f64)))
            .collect();
        let old_free = PointSet::new(&old_free);
        let mut added = Vec::new();
        for (e, n) in free_edges_near(map, from, reach, 0.05) {
            for k in 0..n {
                let p = e.a + (e.b - e.a) * ((k as f64 + 0.5) / n as f64);
                if p.distance(from) <= reach
                    && !known.near(p, 0.02)
                    && old_free.near(p, 0.05)
                    && index.is_visible(from, p, reach, cfg.incidence_limit_rad)
                {
                    added.push(p);
                }
            }
        }
        self.unresolved.extend(added);
    }

    /// Free-edge points found unresolved.
    pub fn unresolved(&self) -> &[Point2] {
        &self.unresolved
    }
}

/// The free edges of `region` that pass within `reach_m` of `from`, each with the number
/// of pieces of at most `step_m` it splits into (at least one).
fn free_edges_near(
    region: &SafeRegion,
    from: Point2,
    reach_m: f64,
    step_m: f64,
) -> impl Iterator<Item = (crate::region::Edge, usize)> + '_ {
    region
        .edges()
        .filter(move |e| e.label.is_free() && point_segment_distance(from, e.a, e.b) <= reach_m)
        .map(move |e| {
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "a step count: a positive, bounded length over a positive step"
            )]
            let n = (e.length() / step_m).ceil().max(1.0) as usize;
            (e, n)
        })
}

/// A scored candidate view.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Where to scan.
    pub position: Point2,
    /// A(q), m².
    pub gain_m2: f64,
    /// Wall length visible from it, metres.
    pub visible_solid_m: f64,
}

/// A target for one robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// The robot's id.
    pub robot: u16,
    /// Where to scan next.
    pub target: Point2,
    /// How to get there (start and target included).
    pub path: Path,
    /// Expected new area, after discounting other robots' views, m².
    pub gain_m2: f64,
    /// g(q).
    pub score: f64,
}

/// Why exploration is over.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum DoneReason {
    /// No view adds area, and the free edge no robot can see is below the limit: what free
    /// edge is left has been looked at from where robots can go (cracks, wall fragments).
    Complete {
        /// Free-edge length left in the map, metres.
        free_edge_m: f64,
        /// Of which no robot can get a view, metres (below the limit).
        unreachable_m: f64,
    },
    /// Free edges that no robot can get a view of remain, longer than the limit (behind
    /// gaps narrower than a robot, or near blacklisted targets).
    NothingReachable {
        /// Length of those free edges, metres.
        free_edge_m: f64,
    },
}

/// Why sampled viewpoints were rejected (for logs and tuning).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CandidateStats {
    /// Points sampled.
    pub sampled: usize,
    /// Outside the reachable region.
    pub unreachable: usize,
    /// Near a blacklisted target (for now).
    pub blacklisted: usize,
    /// Near a view found exhausted (for good).
    pub exhausted: usize,
    /// Sampled free-edge point found unresolved by an earlier close look.
    pub unresolved: usize,
    /// The free-edge point is not visible from them.
    pub not_visible: usize,
    /// Too little wall in view to register the scan.
    pub low_overlap: usize,
    /// Too little potential gain.
    pub low_gain: usize,
    /// Accepted.
    pub accepted: usize,
    /// No view saw enough wall; sampled again without the registration rule.
    pub relaxed_registration: bool,
    /// Viewpoints from the exhaustive free-edge probe that still add area (tried when
    /// sampling gave nothing to do).
    pub probe_views: usize,
    /// Nothing to do now only because the views that would add area are blacklisted:
    /// exploration is not over; decide again when the blacklist expires.
    pub waiting_for_blacklist: bool,
    /// Views that add area exist but idle robots block each other's way to all of them:
    /// not done (a robot must make way; see the issue notes).
    pub blocked_by_robots: bool,
}

/// The outcome of one decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// How candidate sampling went.
    pub candidate_stats: CandidateStats,
    /// One target per robot that got one.
    pub assignments: Vec<Assignment>,
    /// Idle robots left without a target (others may still reveal something).
    pub waiting: Vec<u16>,
    /// Set when exploration is over.
    pub done: Option<DoneReason>,
    /// Every candidate considered (for display).
    pub candidates: Vec<Candidate>,
    /// The path planned from each idle robot to each candidate it can reach (robot id,
    /// waypoints; for display: the planner's search, beside the chosen paths).
    pub candidate_paths: CandidatePaths,
}

/// Paths planned to candidates: (robot id, waypoints).
pub type CandidatePaths = Vec<(u16, Vec<Point2>)>;

/// Weighted sample points of the area a candidate may reveal.
struct View {
    samples: Vec<(Point2, f64)>,
}

fn potential_view(
    index: &VisibilityIndex,
    unresolved: &PointSet,
    q: Point2,
    cfg: &NbvConfig,
) -> View {
    let dtheta = TAU / cfg.gain_rays as f64;
    let step = 0.25;
    let mut samples = Vec::new();
    for k in 0..cfg.gain_rays {
        let dir = Point2::from_polar(1.0, k as f64 * dtheta);
        let Some(exit) = index.index().cast(q, dir, cfg.range_max_m) else { continue };
        if exit.data.is_solid() || unresolved.near(q + dir * exit.distance, UNRESOLVED_RADIUS_M) {
            continue;
        }
        let start = exit.distance + 1e-4;
        let end = index
            .index()
            .cast(q + dir * start, dir, (cfg.range_max_m - start).max(0.0))
            .map_or(cfg.range_max_m, |h| start + h.distance);
        // Annulus slice [exit, end], split into pieces of ~step with their areas.
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a step count: a positive, bounded length over a positive step, at least 1"
        )]
        let pieces = ((end - exit.distance) / step).ceil().max(1.0) as usize;
        for j in 0..pieces {
            let r0 = exit.distance + (end - exit.distance) * j as f64 / pieces as f64;
            let r1 = exit.distance + (end - exit.distance) * (j + 1) as f64 / pieces as f64;
            samples.push((q + dir * (0.5 * (r0 + r1)), 0.5 * dtheta * (r1 * r1 - r0 * r0)));
        }
    }
    View { samples }
}

/// Whether `target`'s scan would see sample `s` (within range, no known wall between).
fn sees(index: &VisibilityIndex, target: Point2, s: Point2, cfg: &NbvConfig) -> bool {
    let d = target.distance(s);
    if d > cfg.range_max_m {
        return false;
    }
    if d < 1e-9 {
        return true;
    }
    let dir = (s - target) * (1.0 / d);
    // Only walls block; free edges are transparent (what lies beyond is unknown).
    let mut from = 0.0;
    while let Some(hit) = index.index().cast(target + dir * from, dir, d - from) {
        if hit.data.is_solid() {
            return false;
        }
        from += hit.distance + 1e-4;
    }
    true
}

#[allow(clippy::too_many_arguments)]
fn sample_candidates(
    map: &SafeRegion,
    index: &VisibilityIndex,
    unresolved: &PointSet,
    reachable: &[FreeShape],
    blacklist: &Blacklist,
    now_s: f64,
    cfg: &NbvConfig,
    rng: &mut impl Rng,
    stats: &mut CandidateStats,
) -> Vec<(Candidate, View)> {
    let free: Vec<_> =
        map.edges().filter(|e| e.label.is_free() && e.length() >= cfg.min_free_edge_m).collect();
    let total: f64 = free.iter().map(|e| e.length()).sum();
    let mut out = Vec::new();
    if total <= 0.0 {
        return out;
    }
    let attempts = cfg.candidates * cfg.attempts_per_candidate;
    for _ in 0..attempts {
        if out.len() >= cfg.candidates {
            break;
        }
        // Length-weighted free edge, uniform point on it.
        let mut pick = rng.random::<f64>() * total;
        let edge = free.iter().find(|e| {
            pick -= e.length();
            pick <= 0.0
        });
        let Some(edge) = edge.or(free.last()) else { break };
        let p = edge.a + (edge.b - edge.a) * rng.random::<f64>();
        if unresolved.near(p, UNRESOLVED_RADIUS_M) {
            stats.unresolved += 1;
            continue;
        }
        let inward = -(edge.b - edge.a).normalized().right_normal();
        let turn = rng.random_range(-cfg.incidence_limit_rad..=cfg.incidence_limit_rad);
        let dir = Point2::from_polar(1.0, inward.angle() + turn);
        let s = rng.random_range(
            cfg.clearance_m()..=(0.8 * cfg.range_max_m).max(cfg.clearance_m() * 1.01),
        );
        let q = p + dir * s;
        stats.sampled += 1;
        if let Some(c) =
            evaluate(q, Some(p), index, unresolved, reachable, blacklist, now_s, cfg, stats)
        {
            out.push(c);
        }
    }
    out
}

/// Probes every free edge for viewpoints in `reachable` within range with a line of sight
/// to it (a ring of points around three points of each edge). Returns one viewpoint per
/// viewable edge point and the length of free edge no such viewpoint sees.
fn probe_free_edges(
    map: &SafeRegion,
    index: &VisibilityIndex,
    unresolved: &PointSet,
    reachable: &[FreeShape],
    cfg: &NbvConfig,
) -> (Vec<Point2>, f64) {
    let sees = |q: Point2, p: Point2| {
        let d = q.distance(p);
        let dir = (p - q) * (1.0 / d.max(1e-12));
        index.index().cast(q, dir, d).is_none_or(|hit| hit.distance >= d - 0.03)
    };
    let (mut viewpoints, mut unviewable) = (Vec::new(), 0.0);
    for e in map.edges().filter(|e| e.label.is_free()) {
        let mut seen = false;
        for t in [0.25, 0.5, 0.75] {
            let p = e.a + (e.b - e.a) * t;
            if unresolved.near(p, UNRESOLVED_RADIUS_M) {
                // Looked at closely already: tried, not unreachable.
                seen = true;
                continue;
            }
            let view = (0..16).find_map(|k| {
                let dir = Point2::from_polar(1.0, f64::from(k) * TAU / 16.0);
                [0.15, 0.35, 0.6, 0.9].iter().find_map(|&f| {
                    let q = p + dir * (f * cfg.range_max_m).max(cfg.clearance_m());
                    (reachable.iter().any(|r| r.contains(q)) && sees(q, p)).then_some(q)
                })
            });
            if let Some(q) = view {
                seen = true;
                viewpoints.push(q);
            }
        }
        if !seen {
            unviewable += e.length();
        }
    }
    (viewpoints, unviewable)
}

/// Checks and scores one viewpoint `q` (looking at free-edge point `p`, if given).
#[allow(clippy::too_many_arguments)]
fn evaluate(
    q: Point2,
    p: Option<Point2>,
    index: &VisibilityIndex,
    unresolved: &PointSet,
    reachable: &[FreeShape],
    blacklist: &Blacklist,
    now_s: f64,
    cfg: &NbvConfig,
    stats: &mut CandidateStats,
) -> Option<(Candidate, View)> {
    if !reachable.iter().any(|r| r.contains(q)) {
        stats.unreachable += 1;
        return None;
    }
    if p.is_some_and(|p| !index.is_visible(q, p, cfg.range_max_m, cfg.incidence_limit_rad)) {
        stats.not_visible += 1;
        return None;
    }
    let visible_solid_m =
        index.visible_solid_length(q, cfg.range_max_m, cfg.incidence_limit_rad, cfg.gain_rays);
    if visible_solid_m < cfg.registration_min_solid_m {
        stats.low_overlap += 1;
        return None;
    }
    let view = potential_view(index, unresolved, q, cfg);
    let gain_m2: f64 = view.samples.iter().map(|s| s.1).sum();
    if gain_m2 < cfg.min_gain_m2 {
        stats.low_gain += 1;
        return None;
    }
    // Last, so only views that would otherwise be taken count as blocked by the blacklist.
    if blacklist.is_exhausted(q, cfg) {
        stats.exhausted += 1;
        return None;
    }
    if blacklist.blocks(q, now_s, cfg) {
        stats.blacklisted += 1;
        return None;
    }
    stats.accepted += 1;
    Some((Candidate { position: q, gain_m2, visible_solid_m }, view))
}

/// Whether two polylines come closer than `d` anywhere (segments that cross are at 0).
fn paths_closer_than(a: &[Point2], b: &[Point2], d: f64) -> bool {
    a.windows(2).any(|s| {
        b.windows(2).any(|t| {
            crate::geom::segment_intersection(s[0], s[1], t[0], t[1]).is_some()
                || point_segment_distance(s[0], t[0], t[1]) < d
                || point_segment_distance(s[1], t[0], t[1]) < d
                || point_segment_distance(t[0], s[0], s[1]) < d
                || point_segment_distance(t[1], s[0], s[1]) < d
        })
    })
}

/// The map as one decision sees it: the eroded free space and the visibility index.
struct PlanningMap<'a> {
    pieces: &'a [FreeShape],
    index: &'a VisibilityIndex,
}

/// The robots of one decision: those to assign and those already on their way.
#[derive(Clone, Copy)]
struct Robots<'a> {
    idle: &'a [IdleRobot],
    busy: &'a [BusyRobot],
}

/// The best (robot, candidate) pair of one greedy step, by index.
#[derive(Debug, Clone, Copy)]
struct Pick {
    robot: usize,
    candidate: usize,
    score: f64,
    gain_m2: f64,
}

/// What `robot` must keep clear of: the other idle robots, and every busy robot, its
/// target and the rest of its route (each leg swept by the separation: both move at once).
fn keep_out(robot: &IdleRobot, robots: Robots<'_>, separation_m: f64) -> Vec<Capsule> {
    let disc = |centre| Capsule::disc(centre, separation_m);
    let mut out: Vec<Capsule> =
        robots.idle.iter().filter(|o| o.id != robot.id).map(|o| disc(o.position)).collect();
    for b in robots.busy {
        out.push(disc(b.position));
        out.push(disc(b.target));
        out.extend(b.remaining_path.windows(2).map(|w| Capsule {
            from: w[0],
            to: w[1],
            radius_m: separation_m,
        }));
    }
    out
}

/// `robot`'s paths to every candidate through its reachable region (others cut out), or
/// `None` where there is none. A robot outside its region (too close to a wall) first
/// steps to the region's entry.
fn paths_to_candidates(
    map: &PlanningMap<'_>,
    robot: &IdleRobot,
    keep_out: &[Capsule],
    goals: &[Point2],
    cfg: &NbvConfig,
    rng: &mut impl Rng,
) -> Vec<Option<Path>> {
    let Some(reach) = reachable_in(map.pieces, robot.position, cfg.clearance_m(), keep_out) else {
        return vec![None; goals.len()];
    };
    let paths = match cfg.planner {
        PlannerKind::VisibilityGraph => {
            VisibilityGraph::new(reach.shape.clone()).paths(reach.entry, goals)
        }
        PlannerKind::Rrt => {
            let shape = crate::reachable::IndexedShape::new(reach.shape.clone());
            goals.iter().map(|&g| rrt(&shape, reach.entry, g, &cfg.rrt, rng)).collect()
        }
    };
    paths
        .into_iter()
        .map(|p| {
            p.map(|mut p| {
                if !reach.robot_inside {
                    p.waypoints.insert(0, robot.position);
                    p.length_m += robot.position.distance(reach.entry);
                }
                p
            })
        })
        .collect()
}

/// The state of the greedy assignment: which view samples some target already sees, and
/// the targets and paths taken so far.
struct Greedy<'a> {
    index: &'a VisibilityIndex,
    candidates: &'a [(Candidate, View)],
    cfg: &'a NbvConfig,
    separation_m: f64,
    /// Per candidate, per view sample: seen from a target already given.
    covered: Vec<Vec<bool>>,
    taken: Vec<Point2>,
    /// Paths assigned in this round: robots drive them at the same time.
    taken_paths: Vec<Vec<Point2>>,
}

impl<'a> Greedy<'a> {
    fn new(
        index: &'a VisibilityIndex,
        candidates: &'a [(Candidate, View)],
        busy: &[BusyRobot],
        cfg: &'a NbvConfig,
    ) -> Self {
        let covered = candidates.iter().map(|c| vec![false; c.1.samples.len()]).collect();
        let mut greedy = Self {
            index,
            candidates,
            cfg,
            separation_m: cfg.separation_m(),
            covered,
            taken: busy.iter().map(|b| b.target).collect(),
            taken_paths: Vec::new(),
        };
        for b in busy {
            greedy.mark_seen_from(b.target);
        }
        greedy
    }

    /// Marks every view sample `target` sees: other robots' views no longer promise it.
    fn mark_seen_from(&mut self, target: Point2) {
        for (ci, (c, view)) in self.candidates.iter().enumerate() {
            if c.position.distance(target) > 2.0 * self.cfg.range_max_m {
                continue;
            }
            for (si, &(s, _)) in view.samples.iter().enumerate() {
                if !self.covered[ci][si] && sees(self.index, target, s, self.cfg) {
                    self.covered[ci][si] = true;
                }
            }
        }
    }

    /// Whether `path` to candidate `q` comes too close to a target or path taken in this
    /// round (busy ones are already cut out of the reachable region): neither end there nor
    /// pass through.
    fn blocked(&self, q: Point2, path: &Path) -> bool {
        let sep = self.separation_m;
        self.taken.iter().any(|&t| {
            t.distance(q) < sep
                || path.waypoints.windows(2).any(|w| point_segment_distance(t, w[0], w[1]) < sep)
        }) || self.taken_paths.iter().any(|other| paths_closer_than(&path.waypoints, other, sep))
    }

    /// Candidate `ci`'s view not yet expected from a target given, m².
    fn gain_m2(&self, ci: usize) -> f64 {
        self.candidates[ci]
            .1
            .samples
            .iter()
            .zip(&self.covered[ci])
            .filter(|(_, c)| !**c)
            .map(|(s, _)| s.1)
            .sum()
    }

    /// The best pair among the `open` robots: g(q) = A'(q)·e^(−λL(q)); ties broken by
    /// robot order then candidate order (deterministic).
    fn best(&self, open: &[usize], per_robot: &[(IdleRobot, Vec<Option<Path>>)]) -> Option<Pick> {
        let mut best: Option<Pick> = None;
        for &ri in open {
            for (ci, path) in per_robot[ri].1.iter().enumerate() {
                let Some(path) = path else { continue };
                if self.blocked(self.candidates[ci].0.position, path) {
                    continue;
                }
                let gain_m2 = self.gain_m2(ci);
                if gain_m2 < self.cfg.min_gain_m2 {
                    continue;
                }
                let score = gain_m2 * (-self.cfg.lambda_per_m * path.length_m).exp();
                if best.is_none_or(|b| score > b.score) {
                    best = Some(Pick { robot: ri, candidate: ci, score, gain_m2 });
                }
            }
        }
        best
    }
}

/// Assigns candidates to idle robots greedily: best g(q) first, each target's view
/// discounted from the others', robots kept apart. Returns the assignments, the robots
/// left waiting and every path searched (for display).
fn assign(
    map: &PlanningMap<'_>,
    candidates: &[(Candidate, View)],
    robots: Robots<'_>,
    cfg: &NbvConfig,
    rng: &mut impl Rng,
) -> (Vec<Assignment>, Vec<u16>, CandidatePaths) {
    let goals: Vec<Point2> = candidates.iter().map(|c| c.0.position).collect();
    let per_robot: Vec<(IdleRobot, Vec<Option<Path>>)> = robots
        .idle
        .iter()
        .map(|robot| {
            let keep = keep_out(robot, robots, cfg.separation_m());
            (*robot, paths_to_candidates(map, robot, &keep, &goals, cfg, rng))
        })
        .collect();

    let mut greedy = Greedy::new(map.index, candidates, robots.busy, cfg);
    let mut assignments: Vec<Assignment> = Vec::new();
    let mut open: Vec<usize> = (0..per_robot.len()).collect();
    while let Some(pick) = greedy.best(&open, &per_robot) {
        let (robot, paths) = &per_robot[pick.robot];
        let path =
            paths[pick.candidate].clone().unwrap_or_else(|| unreachable!("scored paths exist"));
        let target = candidates[pick.candidate].0.position;
        greedy.taken_paths.push(path.waypoints.clone());
        assignments.push(Assignment {
            robot: robot.id,
            target,
            path,
            gain_m2: pick.gain_m2,
            score: pick.score,
        });
        greedy.taken.push(target);
        open.retain(|&r| r != pick.robot);
        if open.is_empty() {
            break;
        }
        // Only robots still to assign care what this target will see.
        greedy.mark_seen_from(target);
    }
    let waiting: Vec<u16> = open.iter().map(|&ri| per_robot[ri].0.id).collect();
    let searched = per_robot
        .iter()
        .flat_map(|(r, paths)| paths.iter().flatten().map(|p| (r.id, p.waypoints.clone())))
        .collect();
    (assignments, waiting, searched)
}

/// Plans the next targets. Deterministic for a given `rng` state. See the module docs.
pub fn decide(
    map: &SafeRegion,
    idle: &[IdleRobot],
    busy: &[BusyRobot],
    blacklist: &Blacklist,
    now_s: f64,
    cfg: &NbvConfig,
    rng: &mut impl Rng,
) -> Decision {
    let pieces = eroded(map, cfg.clearance_m());
    decide_on(map, &pieces, Robots { idle, busy }, blacklist, now_s, cfg, rng)
}

/// A map and its erosion, kept up to date by the caller across decisions.
#[derive(Debug, Clone, Copy)]
pub struct ErodedView<'a> {
    /// The global map.
    pub map: &'a SafeRegion,
    /// The same map eroded ([`ErodedMap::update`] with `map`).
    pub eroded: &'a ErodedMap,
}

/// [`decide`] on a map whose erosion the caller keeps ([`ErodedMap`]): the same decision
/// up to the windowed erosion's sub-centimetre differences. An erosion by another
/// clearance than `cfg`'s is not used (the map is eroded afresh).
pub fn decide_with(
    view: ErodedView<'_>,
    idle: &[IdleRobot],
    busy: &[BusyRobot],
    blacklist: &Blacklist,
    now_s: f64,
    cfg: &NbvConfig,
    rng: &mut impl Rng,
) -> Decision {
    let robots = Robots { idle, busy };
    if (view.eroded.clearance_m() - cfg.clearance_m()).abs() > 1e-12 {
        let pieces = eroded(view.map, cfg.clearance_m());
        return decide_on(view.map, &pieces, robots, blacklist, now_s, cfg, rng);
    }
    decide_on(view.map, view.eroded.pieces(), robots, blacklist, now_s, cfg, rng)
}

fn decide_on(
    map: &SafeRegion,
    pieces: &[FreeShape],
    Robots { idle, busy }: Robots<'_>,
    blacklist: &Blacklist,
    now_s: f64,
    cfg: &NbvConfig,
    rng: &mut impl Rng,
) -> Decision {
    let free_edge_m = map.free_edge_length();
    let index = VisibilityIndex::new(map);
    let mut candidate_stats = CandidateStats::default();
    let unresolved = PointSet::new(&blacklist.unresolved);
    let mut candidates = sample_candidates(
        map,
        &index,
        &unresolved,
        pieces,
        blacklist,
        now_s,
        cfg,
        rng,
        &mut candidate_stats,
    );
    if candidates.is_empty() && candidate_stats.low_overlap > 0 {
        // At the frontier of an open, barely known area few views see enough wall to
        // register. Poses are known (camera), so prefer such views but do not stop for
        // want of them.
        candidate_stats.relaxed_registration = true;
        let relaxed = NbvConfig { registration_min_solid_m: 0.0, ..cfg.clone() };
        candidates = sample_candidates(
            map,
            &index,
            &unresolved,
            pieces,
            blacklist,
            now_s,
            &relaxed,
            rng,
            &mut candidate_stats,
        );
    }
    let (mut assignments, mut waiting, mut candidate_paths) = assign(
        &PlanningMap { pieces, index: &index },
        &candidates,
        Robots { idle, busy },
        cfg,
        rng,
    );

    let mut done = None;
    if assignments.is_empty() && busy.iter().all(|b| b.parked) {
        // Before calling it done: every free edge is probed for a reachable viewpoint, and
        // any probe view that still adds area is assigned. Only free edge that no robot can
        // view, or whose views add nothing, is left behind.
        let reachable: Vec<_> = pieces
            .iter()
            .filter(|p| {
                idle.iter().any(|r| {
                    p.contains(r.position) || p.boundary_distance(r.position) < cfg.clearance_m()
                })
            })
            .cloned()
            .collect();
        let (viewpoints, unreachable_m) =
            probe_free_edges(map, &index, &unresolved, &reachable, cfg);
        let relaxed = NbvConfig { registration_min_solid_m: 0.0, ..cfg.clone() };
        let mut probe_stats = CandidateStats::default();
        let mut extra: Vec<(Candidate, View)> = viewpoints
            .into_iter()
            .filter_map(|q| {
                evaluate(
                    q,
                    None,
                    &index,
                    &unresolved,
                    &reachable,
                    blacklist,
                    now_s,
                    &relaxed,
                    &mut probe_stats,
                )
            })
            .collect();
        extra.sort_by(|a, b| b.0.gain_m2.total_cmp(&a.0.gain_m2));
        extra.truncate(cfg.candidates);
        candidate_stats.probe_views = extra.len();
        if !extra.is_empty() {
            (assignments, waiting, candidate_paths) = assign(
                &PlanningMap { pieces, index: &index },
                &extra,
                Robots { idle, busy },
                cfg,
                rng,
            );
            candidates.extend(extra);
        }
        if assignments.is_empty() && idle.len() > 1 && candidate_stats.probe_views > 0 {
            // Views that add area exist in the robots' own free pieces, yet no robot got
            // one: idle robots block each other (each is cut out of the others' regions).
            // Exploration is not over — saying so would be a false `Complete`.
            candidate_stats.blocked_by_robots = true;
        } else if assignments.is_empty()
            && candidate_stats.blacklisted + probe_stats.blacklisted > 0
        {
            // Views that would add area exist but are blacklisted for now: wait and decide
            // again later (a blacklist delays, it never ends exploration).
            candidate_stats.waiting_for_blacklist = true;
        } else if assignments.is_empty() {
            done = Some(
                if free_edge_m < cfg.free_edge_limit_m || unreachable_m < cfg.free_edge_limit_m {
                    DoneReason::Complete { free_edge_m, unreachable_m }
                } else {
                    DoneReason::NothingReachable { free_edge_m: unreachable_m }
                },
            );
        }
    }
    Decision {
        candidate_stats,
        assignments,
        waiting,
        done,
        candidates: candidates.into_iter().map(|c| c.0).collect(),
        candidate_paths,
    }
}
