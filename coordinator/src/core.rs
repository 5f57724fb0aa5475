//! The coordinator's decision logic as a state machine: no clock, no I/O, no global RNG.
//! `sim-fleet` drives it in process; the `coordinator` binary drives it from Zenoh
//! messages. Time `t` (seconds on the fleet clock) and the RNG are passed in.
//!
//! It holds the global map (merged local maps), the view memory (blacklist of targets
//! that disappointed or failed, free edges looked at and left unresolved), one slot per
//! robot (last observed position and state, the target and path it was given), and turns
//! that into assignments:
//!
//! * after every merge, and every `replan_period_s` while a robot waits, it plans;
//! * a robot reported stuck (pressed against something / blocked) gets its target
//!   blacklisted and a *back-off* path: to the reachable region if it left it, else back to
//!   where its last path started;
//! * idle robots get next-best-view targets (or nearest frontiers) from `shared-map`;
//! * a robot whose agent is *lost* (liveliness gone) is never assigned; its target is
//!   released and it stays in the map as an obstacle at its last position.

use frontier::{FrontierBlacklist, FrontierConfig, OccupancyGrid, decide_frontier};
use map_wire::TargetPlan;
use protocol::{FailureReason, RobotId, RobotState, RobotStatus};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use shared_map::eroded_map::ErodedMap;
use shared_map::nbv::{Blacklist, CandidatePaths, DoneReason, ErodedView, NbvConfig, decide_with};
use shared_map::reachable::FreeShape;
use shared_map::robots::{BusyRobot, IdleRobot};
use shared_map::scan::ScanInput;
use shared_map::{MergeConfig, Point2, Pose2, SafeRegion, merge};
use std::collections::BTreeMap;

/// How targets are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Strategy {
    /// Next-best-view on the safe region (González-Baños & Latombe).
    #[default]
    Nbv,
    /// Frontiers on an occupancy grid with explore_lite's choice (the baseline, crate
    /// `frontier`; in process only).
    Frontier,
}

impl Strategy {
    /// Name in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nbv => "nbv",
            Self::Frontier => "frontier",
        }
    }
}

impl std::str::FromStr for Strategy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "nbv" => Ok(Self::Nbv),
            "frontier" => Ok(Self::Frontier),
            other => Err(format!("unknown strategy `{other}` (nbv or frontier)")),
        }
    }
}

/// Everything the coordinator core is tuned by.
#[derive(Debug, Clone, PartialEq)]
pub struct CoordinatorConfig {
    /// Strategy.
    pub strategy: Strategy,
    /// NBV parameters (robot size and clearances are used by both strategies).
    pub nbv: NbvConfig,
    /// Frontier parameters.
    pub frontier: FrontierConfig,
    /// Merge parameters.
    pub merge: MergeConfig,
    /// Plan again this often while a robot waits, seconds (blacklist entries expire, busy
    /// robots' routes free up).
    pub replan_period_s: f64,
}

/// A parameter out of its range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid coordinator parameter: {0}")]
pub struct ConfigError(pub &'static str);

/// Grid cell size for the frontier baseline: 2.5 cm (walls as thin as the safe region's
/// tolerance), 2 cm for the short-range sensors of small arenas (the arena's 0.8 m), as a
/// user would configure it.
fn frontier_resolution_m(range_max_m: f64) -> f64 {
    (range_max_m / 40.0).clamp(0.02, 0.025)
}

impl CoordinatorConfig {
    /// Defaults scaled to a sensor of `range_max_m` and robots of `robot_radius_m`
    /// (`None`: the NBV default).
    pub fn for_sensor(
        strategy: Strategy,
        range_max_m: f64,
        robot_radius_m: Option<f64>,
    ) -> Result<Self, ConfigError> {
        if !(range_max_m > 0.1 && range_max_m < 60.0) {
            return Err(ConfigError("range_max_m must be in (0.1, 60) m"));
        }
        // Clearance from map walls: a map wall may lie up to the false-free tolerance (5 cm)
        // beyond the true one where readings are far and noisy (2 m VL53L0X), while a 0.8 m
        // sensor places walls within ~2 cm — and the arena's 0.30 m gap needs it small.
        let wall_margin_m = (0.025 * range_max_m).clamp(0.02, 0.05);
        let mut nbv = NbvConfig { range_max_m, wall_margin_m, ..NbvConfig::default() };
        if let Some(r) = robot_radius_m {
            if !(r > 0.01 && r < 2.0) {
                return Err(ConfigError("robot_radius_m must be in (0.01, 2) m"));
            }
            nbv.robot_radius_m = r;
        }
        // A robot must see past its own clearance to choose anywhere to go: with less,
        // one scan's map has no spot to drive to and exploration "ends" where it began.
        if range_max_m < 2.0 * nbv.clearance_m() {
            return Err(ConfigError(
                "range_max_m must be at least twice the robot's clearance (robot radius + wall margin): a shorter sensor sees no spot to drive to",
            ));
        }
        let frontier = FrontierConfig {
            robot_radius_m: nbv.robot_radius_m,
            wall_margin_m: nbv.wall_margin_m,
            robot_margin_m: nbv.robot_margin_m,
            resolution_m: frontier_resolution_m(range_max_m),
            // explore_lite's 0.75 m is for a robot half a metre wide; a user sets it to the
            // narrowest opening the robot fits through (its width plus wall margins, 0.26 m
            // here), so that passages like seed-complex's 0.55 m ones are not left unseen.
            min_frontier_size: 2.0 * nbv.clearance_m(),
            goal_search_m: 0.75 * range_max_m,
            claim_radius_m: 0.5 * range_max_m,
            blacklist_tolerance_m: 0.125 * range_max_m,
            ..FrontierConfig::default()
        };
        let cfg =
            Self { strategy, nbv, frontier, merge: MergeConfig::default(), replan_period_s: 30.0 };
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the NBV and merge tables (a bad value is an error at load, never a panic in
    /// a merge or a decision).
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.nbv.validate().map_err(|e| ConfigError(e.0))?;
        self.merge.validate().map_err(|e| ConfigError(e.0))?;
        self.frontier.validate().map_err(|e| ConfigError(e.0))?;
        if !(self.replan_period_s.is_finite() && self.replan_period_s > 0.0) {
            return Err(ConfigError("replan_period_s must be > 0"));
        }
        Ok(())
    }
}

/// What the coordinator last heard about a robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RobotObservation {
    /// Where it is.
    pub pose: Pose2,
    /// Waiting for a path.
    pub waiting: bool,
    /// Reports that it cannot make progress (pressed against something).
    pub stuck: bool,
}

impl RobotObservation {
    /// What a robot's status says, at `pose`: the one rule for every driver. Waiting means
    /// `WaitingForPath`; stuck means the robot reports `Blocked` (the firmware's bumper:
    /// pressed against something for 10 s).
    pub fn from_status(pose: Pose2, status: &RobotStatus) -> Self {
        Self {
            pose,
            waiting: status.state == RobotState::WaitingForPath,
            stuck: matches!(status.failure, Some(FailureReason::Blocked)),
        }
    }
}

/// The coordinator's memory of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotSlot {
    /// Last observed pose.
    pub pose: Pose2,
    /// Waiting for a path.
    pub waiting: bool,
    /// Reported stuck.
    pub stuck: bool,
    /// Its agent is gone: never assigned, an obstacle where it stands.
    pub lost: bool,
    /// The target it was sent to, until its scan there is merged.
    pub target: Option<Point2>,
    /// What that target promised, m².
    pub expected_gain_m2: f64,
    /// The path it was given (waypoints, target last).
    pub path: Vec<Point2>,
    /// Its latest plan id.
    pub plan_id: Option<u32>,
    /// Its agent reported it stalled on its path (kept until the next plan handles it).
    #[serde(default)]
    pub stall_reported: bool,
}

/// The map and target memory of one strategy.
#[derive(Debug, Clone)]
enum Explorer {
    Nbv {
        global: SafeRegion,
        blacklist: Blacklist,
    },
    Frontier {
        grid: OccupancyGrid,
        /// Frontiers that failed (stuck on the way, nothing new from the scan).
        blacklist: FrontierBlacklist,
        /// The frontier point each busy robot is on its way to.
        pursued: BTreeMap<RobotId, Point2>,
        /// The grid's free cells (what coverage is measured on).
        region: SafeRegion,
    },
}

/// One planning round's result.
#[derive(Debug, Clone, Default)]
pub struct Plan {
    /// Back-off moves for stuck robots (send these first).
    pub back_offs: Vec<TargetPlan>,
    /// New targets for idle robots.
    pub assignments: Vec<TargetPlan>,
    /// Set when exploration is over.
    pub done: Option<DoneReason>,
    /// Whether a decision ran (some robot was idle); the caller times it.
    pub decided: bool,
    /// Candidates with their gain (for the view).
    pub candidates: Vec<(Point2, f64)>,
    /// Paths planned to candidates (for the view).
    pub candidate_paths: CandidatePaths,
}

/// Counters of the core.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct CoreCounters {
    /// Local maps merged.
    pub merges: u64,
    /// Targets whose scan revealed less than a quarter of their promise.
    pub unproductive_views: u64,
    /// Targets given up because the robot was stuck.
    pub stuck_targets: u64,
    /// Targets released because their robot's agent was lost.
    pub released_targets: u64,
    /// Raw scans the frontier grid refused (what the safe region refuses too).
    #[serde(default)]
    pub scans_rejected: u64,
}

/// Everything needed to resume after a restart (NBV only: the frontier grid is not kept).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Format version of this struct.
    pub format: u32,
    /// Fleet clock at the snapshot, seconds.
    pub t_s: f64,
    /// The global map.
    pub global: SafeRegion,
    /// View memory.
    pub blacklist: Blacklist,
    /// Robot slots.
    pub robots: BTreeMap<RobotId, RobotSlot>,
    /// Last plan id handed out.
    pub plan_id: u32,
    /// The plan epoch its plans carry (kept on resume; 0 in snapshots older than it).
    #[serde(default)]
    pub plan_epoch: u32,
    /// Global map version.
    pub map_version: u64,
    /// Counters.
    pub counters: CoreCounters,
    /// The run log this state belongs to (set by the shell that records it), so a resumed
    /// coordinator appends to the run it resumes.
    #[serde(default)]
    pub run: Option<String>,
    /// The world, sensor and robot size the map was made with (set by the shell), so a
    /// resumed coordinator keeps them and refuses flags that contradict them.
    #[serde(default)]
    pub fleet: Option<FleetSettings>,
    /// Set when exploration was over at the snapshot (why, in words): a finished map is
    /// resumed only on request.
    #[serde(default)]
    pub finished: Option<String>,
    /// The rest of the core's state, so [`Coordinator::restore`] is exact (absent in
    /// snapshots older than it).
    #[serde(default)]
    pub pending: Option<PendingState>,
    /// State-changing run-log records this state includes (set by the shell that
    /// records it; see `record::Lineage`): a resumed coordinator re-applies those after it.
    #[serde(default)]
    pub log_events: Option<u64>,
}

/// The core's state besides map, memory and robots: what is due next.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PendingState {
    /// A plan is due at once.
    pub replan: bool,
    /// When the last plan ran, fleet seconds.
    pub last_plan_s: f64,
    /// Exploration over (why).
    pub done: Option<DoneReason>,
    /// Released targets waiting for a robot, with their promised gain.
    pub orphans: Vec<(Point2, f64)>,
}

/// What a fleet's map is made with: the world (or site) name, the sensor and the robot
/// size. Announced on `coordinator/info`, kept in snapshots.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FleetSettings {
    /// World or site name (empty: not known).
    pub world: String,
    /// Ranger minimum range, metres.
    pub range_min_m: f64,
    /// Ranger maximum range, metres.
    pub range_max_m: f64,
    /// Robot radius, metres.
    pub robot_radius_m: f64,
}

/// How far plan ids move ahead on every resume.
pub const PLAN_ID_JUMP_ON_RESUME: u32 = 1 << 16;

/// Snapshot format this build writes and reads.
pub const SNAPSHOT_FORMAT: u32 = 1;

/// The coordinator core.
#[derive(Debug, Clone)]
pub struct Coordinator {
    cfg: CoordinatorConfig,
    explorer: Explorer,
    robots: BTreeMap<RobotId, RobotSlot>,
    plan_id: u32,
    plan_epoch: u32,
    map_version: u64,
    replan: bool,
    last_plan_s: f64,
    done: Option<DoneReason>,
    counters: CoreCounters,
    /// Targets of robots whose agent was lost, with their promised gain: handed to the
    /// nearest live robot at the next plan (preempting it if it is busy).
    orphans: Vec<(Point2, f64)>,
    /// The map eroded by the robots' clearance, redone only where merges changed it
    /// (derived state: not in snapshots; started afresh by `resume` and `reset`).
    eroded: ErodedMap,
}

impl Coordinator {
    /// An empty map, no robots.
    pub fn new(cfg: CoordinatorConfig) -> Self {
        let explorer = Self::empty_explorer(&cfg);
        Self {
            explorer,
            robots: BTreeMap::new(),
            plan_id: 0,
            plan_epoch: 0,
            map_version: 0,
            replan: false,
            last_plan_s: 0.0,
            done: None,
            counters: CoreCounters::default(),
            orphans: Vec::new(),
            eroded: ErodedMap::new(cfg.nbv.clearance_m()),
            cfg,
        }
    }

    fn empty_explorer(cfg: &CoordinatorConfig) -> Explorer {
        match cfg.strategy {
            Strategy::Nbv => {
                Explorer::Nbv { global: SafeRegion::empty(), blacklist: Blacklist::default() }
            }
            Strategy::Frontier => Explorer::Frontier {
                grid: OccupancyGrid::new(&cfg.frontier),
                blacklist: FrontierBlacklist::default(),
                pursued: BTreeMap::new(),
                region: SafeRegion::empty(),
            },
        }
    }

    /// The same core with plan epoch `epoch` (a shell draws one when it starts a new
    /// exploration; a resumed core keeps its snapshot's): plans carry it, and robots
    /// compare plan ids only within one epoch.
    #[must_use]
    pub fn with_plan_epoch(mut self, epoch: u32) -> Self {
        self.plan_epoch = epoch;
        self
    }

    /// The plan epoch.
    pub fn plan_epoch(&self) -> u32 {
        self.plan_epoch
    }

    /// An empty core with configuration `cfg` that goes on with this one's plan epoch,
    /// plan ids and map version (settings re-learned while the map is empty: a robot that
    /// took a plan keeps taking the next ones).
    #[must_use]
    pub fn reconfigured(&self, cfg: CoordinatorConfig) -> Self {
        let mut core = Self::new(cfg).with_plan_epoch(self.plan_epoch);
        core.plan_id = self.plan_id;
        core.map_version = self.map_version;
        core
    }

    /// The configuration.
    pub fn config(&self) -> &CoordinatorConfig {
        &self.cfg
    }

    /// The global map (NBV) or the grid's free cells (frontier).
    pub fn map(&self) -> &SafeRegion {
        match &self.explorer {
            Explorer::Nbv { global, .. } => global,
            Explorer::Frontier { region, .. } => region,
        }
    }

    /// The map eroded by the robots' clearance, brought up to date.
    fn eroded_pieces(&mut self) -> &[FreeShape] {
        let map = match &self.explorer {
            Explorer::Nbv { global, .. } => global,
            Explorer::Frontier { region, .. } => region,
        };
        self.eroded.update(map)
    }

    /// How the erosion was kept up to date (whole-map, windowed, unchanged).
    pub fn erosion_stats(&self) -> shared_map::eroded_map::ErosionStats {
        self.eroded.stats()
    }

    /// Increases with every merge.
    pub fn map_version(&self) -> u64 {
        self.map_version
    }

    /// Free-edge (NBV) or frontier (grid) length, metres.
    pub fn frontier_m(&self) -> f64 {
        match &self.explorer {
            Explorer::Nbv { global, .. } => global.free_edge_length(),
            Explorer::Frontier { grid, .. } => {
                grid.all_frontiers(&self.cfg.frontier).iter().map(|f| f.size_m).sum()
            }
        }
    }

    /// Set when the last decision found exploration over.
    pub fn done(&self) -> Option<DoneReason> {
        self.done
    }

    /// Counters.
    pub fn counters(&self) -> CoreCounters {
        self.counters
    }

    /// The robots' slots.
    pub fn robots(&self) -> &BTreeMap<RobotId, RobotSlot> {
        &self.robots
    }

    /// Records what a robot reports about itself (adds it on first sight; a lost robot
    /// that reports again is still lost until [`Coordinator::found`]).
    pub fn observe(&mut self, robot: RobotId, obs: RobotObservation) {
        let slot = self.robots.entry(robot).or_insert_with(|| RobotSlot {
            pose: obs.pose,
            waiting: false,
            stuck: false,
            lost: false,
            target: None,
            expected_gain_m2: 0.0,
            path: Vec::new(),
            plan_id: None,
            stall_reported: false,
        });
        slot.pose = obs.pose;
        slot.waiting = obs.waiting;
        slot.stuck = obs.stuck;
    }

    /// Its agent reports that it made no progress on its path: handled like a stuck robot
    /// (target blacklisted, back-off) at a plan that runs at once.
    pub fn report_stalled(&mut self, robot: RobotId) {
        if let Some(slot) = self.robots.get_mut(&robot)
            && !slot.lost
        {
            slot.stall_reported = true;
            self.replan = true;
        }
    }

    /// Its agent is back (liveliness token seen again).
    pub fn found(&mut self, robot: RobotId) {
        if let Some(slot) = self.robots.get_mut(&robot)
            && slot.lost
        {
            slot.lost = false;
            self.replan = true;
        }
    }

    /// Its agent is gone: the target is released (returned) and a plan is due now, so an
    /// idle robot can take over the view.
    pub fn lose(&mut self, robot: RobotId) -> Option<Point2> {
        let slot = self.robots.get_mut(&robot)?;
        slot.lost = true;
        slot.waiting = false;
        slot.path.clear();
        let released = slot.target.take();
        if let Some(target) = released {
            self.counters.released_targets += 1;
            self.orphans.push((target, slot.expected_gain_m2));
        }
        self.replan = true;
        released
    }

    /// Orphaned targets waiting for a robot.
    pub fn orphans(&self) -> usize {
        self.orphans.len()
    }

    /// Merges a robot's local region (NBV), scanned at `scan_position`, at time `t`.
    pub fn integrate_region(
        &mut self,
        robot: RobotId,
        local: &SafeRegion,
        scan_position: Point2,
        t: f64,
    ) {
        let Explorer::Nbv { global, blacklist } = &mut self.explorer else { return };
        let previous = std::mem::replace(global, SafeRegion::empty());
        let before = previous.area();
        *global = merge(&previous, local, &self.cfg.merge).region;
        self.map_version += 1;
        self.counters.merges += 1;
        let nbv = &self.cfg.nbv;
        let slot = self.robots.get_mut(&robot);
        // View memory: a target whose scan revealed far less than it promised (A(q) is
        // optimistic behind thin free edges) is not worth visiting again soon, and the
        // free edge in its view is unresolvable from here.
        let (target, expected) = match slot {
            Some(s) => {
                s.path.clear();
                (s.target.take(), s.expected_gain_m2)
            }
            None => (None, 0.0),
        };
        let disappointing = target.is_some_and(|target| {
            let poor = global.area() - before < 0.25 * expected;
            if poor {
                // Out for an hour; a second disappointment there exhausts it.
                blacklist.disappointed(target, t, 3600.0, nbv);
                self.counters.unproductive_views += 1;
            }
            poor
        });
        let reach = if disappointing { 0.75 } else { 0.5 } * nbv.range_max_m;
        blacklist.looked_at(global, &previous, scan_position, reach, nbv);
        self.replan = true;
    }

    /// Integrates a raw scan of `robot` at `t` into the occupancy grid (frontier
    /// strategy). A scan at a frontier's goal that made almost nothing known blacklists that
    /// frontier. A scan the grid refuses (as the safe region would) is counted as a
    /// rejected merge.
    pub fn integrate_scan(&mut self, robot: RobotId, input: &ScanInput, t: f64) {
        let Explorer::Frontier { grid, blacklist, pursued, region } = &mut self.explorer else {
            return;
        };
        let Ok(update) = grid.integrate(input, &self.cfg.frontier) else {
            // Nothing was seen: the robot's frontier is released (not failed), and it is
            // planned for again.
            self.counters.scans_rejected += 1;
            pursued.remove(&robot);
            if let Some(s) = self.robots.get_mut(&robot) {
                s.path.clear();
                s.target = None;
            }
            self.replan = true;
            return;
        };
        *region = grid.free_region();
        self.map_version += 1;
        self.counters.merges += 1;
        if let Some(s) = self.robots.get_mut(&robot) {
            s.path.clear();
            s.target = None;
        }
        if let Some(point) = pursued.remove(&robot)
            && update.newly_known_m2 < self.cfg.frontier.no_progress_m2
        {
            blacklist.insert(point, t, &self.cfg.frontier);
            self.counters.unproductive_views += 1;
        }
        self.replan = true;
    }

    /// Whether [`Coordinator::plan`] should run at `t`: after a merge or a robot loss, and
    /// every `replan_period_s` while a robot waits or is stuck.
    pub fn wants_plan(&self, t: f64) -> bool {
        self.replan
            || (t - self.last_plan_s >= self.cfg.replan_period_s
                && self.robots.values().any(|s| !s.lost && (s.waiting || s.stuck)))
    }

    fn next_plan(
        &mut self,
        robot: RobotId,
        target: Pose2,
        path: &[Point2],
        gain_m2: f64,
    ) -> TargetPlan {
        self.plan_id += 1;
        TargetPlan {
            robot,
            plan_id: self.plan_id,
            plan_epoch: self.plan_epoch,
            map_version: self.map_version,
            target,
            path: path.to_vec(),
            expected_gain_m2: gain_m2,
        }
    }

    /// One planning round at `t`.
    pub fn plan(&mut self, t: f64, rng: &mut StdRng) -> Plan {
        self.last_plan_s = t;
        self.replan = false;
        let mut plan = Plan::default();
        let nbv = self.cfg.nbv.clone();
        // Watchdog: a robot pressed against something has failed its target: blacklist it
        // and back off, then plan again from where the robot stands.
        let stuck: Vec<RobotId> = self
            .robots
            .iter()
            .filter(|(_, s)| (s.stuck || s.stall_reported) && !s.lost)
            .map(|(&id, _)| id)
            .collect();
        if !stuck.is_empty() {
            let pieces = self.eroded_pieces().to_vec();
            for id in stuck {
                let Some(slot) = self.robots.get_mut(&id) else { continue };
                if let Some(target) = slot.target.take() {
                    match &mut self.explorer {
                        Explorer::Nbv { blacklist, .. } => blacklist.insert(target, t, &nbv),
                        Explorer::Frontier { blacklist, pursued, .. } => {
                            if let Some(point) = pursued.remove(&id) {
                                blacklist.insert(point, t, &self.cfg.frontier);
                            }
                        }
                    }
                }
                self.counters.stuck_targets += 1;
                slot.stuck = false;
                slot.stall_reported = false;
                // Back off first: to the reachable region if the robot left it, else to
                // where its last path started (the map is wrong here).
                let position = slot.pose.position;
                let back = match shared_map::reachable::reachable_in(
                    &pieces,
                    position,
                    nbv.clearance_m(),
                    &[],
                ) {
                    Some(reach) if !reach.robot_inside => reach.entry,
                    _ => slot.path.first().copied().unwrap_or(position),
                };
                slot.path.clear();
                slot.waiting = false;
                let heading = slot.pose.heading_rad;
                let a = self.next_plan(
                    id,
                    Pose2 { position: back, heading_rad: heading },
                    &[back],
                    0.0,
                );
                if let Some(slot) = self.robots.get_mut(&id) {
                    slot.plan_id = Some(a.plan_id);
                }
                plan.back_offs.push(a);
            }
        }
        self.adopt_orphans(&mut plan);
        let idle: Vec<IdleRobot> = self
            .robots
            .iter()
            .filter(|(_, s)| s.waiting && !s.lost)
            .map(|(&id, s)| IdleRobot { id: id.0, position: s.pose.position })
            .collect();
        if idle.is_empty() {
            return plan;
        }
        if self.map().is_empty() {
            // Nothing known (after a reset): that is not "complete". Waiting robots scan
            // again where they stand (a path to their own position).
            for r in &idle {
                let id = RobotId(r.id);
                let heading = self.robots.get(&id).map_or(0.0, |s| s.pose.heading_rad);
                let here = Pose2 { position: r.position, heading_rad: heading };
                let a = self.next_plan(id, here, &[r.position], 0.0);
                if let Some(slot) = self.robots.get_mut(&id) {
                    slot.waiting = false;
                    slot.plan_id = Some(a.plan_id);
                }
                plan.assignments.push(a);
            }
            return plan;
        }
        let busy: Vec<BusyRobot> = self
            .robots
            .values()
            .filter(|s| !s.waiting || s.lost)
            .map(|s| {
                let at = s.pose.position;
                // What is left of its route: from the waypoint it approaches on.
                let ahead = s.path.iter().position(|p| p.distance(at) < 0.05).unwrap_or(0);
                let mut remaining = vec![at];
                remaining.extend(s.path.iter().skip(ahead).copied());
                BusyRobot {
                    position: at,
                    target: s.target.unwrap_or(at),
                    remaining_path: remaining,
                    parked: s.lost,
                }
            })
            .collect();
        plan.decided = true;
        let chosen: Vec<(u16, Point2, Vec<Point2>, f64)> = match &mut self.explorer {
            Explorer::Nbv { global, blacklist } => {
                blacklist.expire(t);
                self.eroded.update(global);
                let view = ErodedView { map: global, eroded: &self.eroded };
                let d = decide_with(view, &idle, &busy, blacklist, t, &nbv, rng);
                plan.candidates = d.candidates.iter().map(|c| (c.position, c.gain_m2)).collect();
                plan.candidate_paths = d.candidate_paths;
                plan.done = d.done;
                d.assignments
                    .into_iter()
                    .map(|a| (a.robot, a.target, a.path.waypoints, a.gain_m2))
                    .collect()
            }
            Explorer::Frontier { grid, blacklist, pursued, .. } => {
                // Frontiers of robots still on their way (a lost robot's is released).
                pursued.retain(|id, _| self.robots.get(id).is_some_and(|s| !s.lost && !s.waiting));
                let claimed: Vec<Point2> = pursued.values().copied().collect();
                let d =
                    decide_frontier(grid, &idle, &busy, &claimed, blacklist, t, &self.cfg.frontier);
                // Same rule as NBV: done is complete when what no robot can reach is short.
                plan.done = d.done.map(|unreachable_m| {
                    if unreachable_m < nbv.free_edge_limit_m {
                        DoneReason::Complete { free_edge_m: d.frontier_m, unreachable_m }
                    } else {
                        DoneReason::NothingReachable { free_edge_m: unreachable_m }
                    }
                });
                for a in &d.assignments {
                    pursued.insert(RobotId(a.robot), a.frontier);
                }
                d.assignments.into_iter().map(|a| (a.robot, a.target, a.waypoints, 0.0)).collect()
            }
        };
        for (robot, target, waypoints, gain) in chosen {
            let id = RobotId(robot);
            let a = self.send_to(id, target, waypoints, gain);
            plan.assignments.push(a);
        }
        self.done = plan.done;
        plan
    }

    /// A new plan sending robot `id` to `target` along `waypoints`, remembered in its slot.
    fn send_to(
        &mut self,
        id: RobotId,
        target: Point2,
        waypoints: Vec<Point2>,
        gain_m2: f64,
    ) -> TargetPlan {
        let heading = self.robots.get(&id).map_or(0.0, |s| s.pose.heading_rad);
        let a = self.next_plan(
            id,
            Pose2 { position: target, heading_rad: heading },
            &waypoints,
            gain_m2,
        );
        if let Some(slot) = self.robots.get_mut(&id) {
            slot.target = Some(target);
            slot.expected_gain_m2 = gain_m2;
            slot.path = waypoints;
            slot.waiting = false;
            slot.plan_id = Some(a.plan_id);
        }
        a
    }

    /// Hands each orphaned target to the nearest live robot that has a path to it (idle
    /// robots first, else the busy robot closest to it, whose own target is given up: the
    /// view the lost robot was heading for is the one already planned and promised).
    fn adopt_orphans(&mut self, plan: &mut Plan) {
        if self.orphans.is_empty() {
            return;
        }
        if matches!(self.explorer, Explorer::Frontier { .. }) {
            // A lost robot's frontier is released (no longer claimed): the next frontier
            // decision hands it to whoever is cheapest, with its own bookkeeping.
            self.orphans.clear();
            return;
        }
        let clearance = self.cfg.nbv.clearance_m();
        let pieces = self.eroded_pieces().to_vec();
        for (target, gain) in std::mem::take(&mut self.orphans) {
            let mut best: Option<(bool, f64, RobotId, Vec<Point2>)> = None;
            for (&id, s) in self.robots.iter().filter(|(_, s)| !s.lost) {
                let at = s.pose.position;
                let Some(reach) = shared_map::reachable::reachable_in(&pieces, at, clearance, &[])
                else {
                    continue;
                };
                let graph = shared_map::planner::VisibilityGraph::new(reach.shape.clone());
                let Some(Some(path)) = graph.paths(reach.entry, &[target]).into_iter().next()
                else {
                    continue;
                };
                let mut waypoints = path.waypoints;
                if !reach.robot_inside {
                    waypoints.insert(0, at);
                }
                // Idle robots first, then by path length.
                let key = (!s.waiting, path.length_m);
                if best.as_ref().is_none_or(|b| key < (b.0, b.1)) {
                    best = Some((key.0, key.1, id, waypoints));
                }
            }
            let Some((_, _, id, waypoints)) = best else {
                // Nobody can get there now; the next NBV decision samples it again anyway.
                continue;
            };
            let a = self.send_to(id, target, waypoints, gain);
            plan.assignments.push(a);
        }
    }

    /// Clears the map and the view memory (`Control::Reset`); robots and plan ids stay.
    pub fn reset(&mut self) {
        self.explorer = Self::empty_explorer(&self.cfg);
        self.eroded = ErodedMap::new(self.cfg.nbv.clearance_m());
        self.map_version += 1;
        self.done = None;
        for s in self.robots.values_mut() {
            s.target = None;
            s.path.clear();
        }
        self.replan = true;
    }

    /// The state to resume from (`None` for the frontier strategy, whose grid is not kept).
    pub fn snapshot(&self, t_s: f64) -> Option<Snapshot> {
        let Explorer::Nbv { global, blacklist } = &self.explorer else { return None };
        Some(Snapshot {
            format: SNAPSHOT_FORMAT,
            t_s,
            global: global.clone(),
            blacklist: blacklist.clone(),
            robots: self.robots.clone(),
            plan_id: self.plan_id,
            plan_epoch: self.plan_epoch,
            map_version: self.map_version,
            counters: self.counters,
            run: None,
            fleet: None,
            finished: None,
            pending: Some(PendingState {
                replan: self.replan,
                last_plan_s: self.last_plan_s,
                done: self.done,
                orphans: self.orphans.clone(),
            }),
            log_events: None,
        })
    }

    /// A digest of the whole state (map, view memory, robot slots, plan ids, counters,
    /// what is due): equal digests, equal states. FNV-1a 64 of the snapshot's JSON, clock
    /// and shell fields left out. 0 for the frontier strategy.
    pub fn state_digest(&self) -> u64 {
        let Some(snap) = self.snapshot(0.0) else { return 0 };
        serde_json::to_vec(&snap)
            .unwrap_or_default()
            .iter()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
                (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
            })
    }

    /// The state exactly as in `snap` (as if no restart happened: robots keep their
    /// liveness). [`Coordinator::from_snapshot`] is this plus [`Coordinator::resume`].
    pub fn restore(cfg: CoordinatorConfig, snap: Snapshot) -> Result<Self, ConfigError> {
        if snap.format != SNAPSHOT_FORMAT {
            return Err(ConfigError("snapshot format not supported by this build"));
        }
        if cfg.strategy != Strategy::Nbv {
            return Err(ConfigError("snapshots hold NBV state only"));
        }
        // Older snapshots: a plan due at once, nothing else pending.
        let pending = snap.pending.unwrap_or(PendingState {
            replan: true,
            last_plan_s: snap.t_s,
            done: None,
            orphans: Vec::new(),
        });
        Ok(Self {
            eroded: ErodedMap::new(cfg.nbv.clearance_m()),
            cfg,
            explorer: Explorer::Nbv { global: snap.global, blacklist: snap.blacklist },
            robots: snap.robots,
            plan_id: snap.plan_id,
            plan_epoch: snap.plan_epoch,
            map_version: snap.map_version,
            replan: pending.replan,
            last_plan_s: pending.last_plan_s,
            done: pending.done,
            counters: snap.counters,
            orphans: pending.orphans,
        })
    }

    /// What a restart does to the state: every robot starts out lost until its agent's
    /// liveliness token is seen again (targets given before stay claimed), plan ids move
    /// [`PLAN_ID_JUMP_ON_RESUME`] ahead (no id a robot may have seen is issued again, even
    /// when the last snapshot missed some), exploration is open again and a plan is due.
    pub fn resume(&mut self) {
        for s in self.robots.values_mut() {
            s.lost = true;
        }
        self.plan_id = self.plan_id.saturating_add(PLAN_ID_JUMP_ON_RESUME);
        self.replan = true;
        self.done = None;
        self.orphans.clear();
        // The windowed erosion depends on which map versions it saw: a restored core and
        // one that ran on (a journal replay) start it afresh at the same point, so both plan
        // alike from here.
        self.eroded = ErodedMap::new(self.cfg.nbv.clearance_m());
    }

    /// Resumes from a snapshot (NBV): [`Coordinator::restore`], then
    /// [`Coordinator::resume`].
    pub fn from_snapshot(cfg: CoordinatorConfig, snap: Snapshot) -> Result<Self, ConfigError> {
        let mut core = Self::restore(cfg, snap)?;
        core.resume();
        Ok(core)
    }
}
