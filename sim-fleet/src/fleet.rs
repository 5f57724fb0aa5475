//! One simulated exploration run, in simulated time.
//!
//! Each *virtual robot* is `firmware_core::Robot` (the code the ESP32 runs) on an ideal
//! omni body: wheel speeds are integrated every `dt`. Its ranger is a simulated VL53L0X
//! (ray cast on the true world, σ from the datasheet table, whole millimetres, dropout past
//! the incidence limit, out of range beyond the limit, one sample per timing budget), its
//! pose comes from a simulated ceiling camera (true pose + Gaussian noise). Wall and
//! robot–robot contacts are counted and the move that caused them is undone: never
//! passed through silently.
//!
//! The coordinator logic runs in process: each scan becomes a local region (`shared-map`)
//! merged into the global map, and whenever a robot waits for a path the NBV decision
//! assigns targets. The run ends when the decision says exploration is done (or at the
//! time limit), and the [`Report`] says why.

use firmware_core::kinematics::{WheelSpeeds, body_to_global, wheels_to_body};
use firmware_core::robot::{Inputs, Robot, RobotConfig};
use protocol::{
    Point2 as WirePoint, Pose2 as WirePose, RangeSample, RobotId, Scan, SensorParams,
    TargetAssignment, Timestamp,
};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;
use shared_map::frontier::{FrontierConfig, OccupancyGrid, decide_frontier};
use shared_map::geom::point_segment_distance;
use shared_map::metrics::{DEFAULT_FALSE_FREE_TOLERANCE_M, coverage_from};
use shared_map::nbv::{Blacklist, BusyRobot, DoneReason, IdleRobot, NbvConfig, decide};
use shared_map::raycast::SegmentIndex;
use shared_map::scan::{BearingReadings, RangeReading, ScanConfig, ScanInput, local_region};
use shared_map::world::gaussian;
use shared_map::{MergeConfig, Point2, Pose2, RangeNoise, SafeRegion, merge};
use std::time::Instant;

use crate::worlds::WorldSpec;

/// Run parameters.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Number of robots.
    pub agents: usize,
    /// Seed of every random choice (noise, candidate sampling).
    pub seed: u64,
    /// Stop after this much simulated time, seconds.
    pub max_sim_time_s: f64,
    /// Control period, seconds.
    pub dt_s: f64,
    /// Bearings per scan.
    pub bearings: u16,
    /// Samples per bearing.
    pub samples_per_bearing: u8,
    /// Ranger timing budget per sample, seconds (the seed used 100 ms).
    pub timing_budget_s: f64,
    /// Camera position noise σ, metres.
    pub camera_sigma_m: f64,
    /// Camera heading noise σ, radians.
    pub camera_heading_sigma_rad: f64,
    /// Ranger incidence dropout, radians.
    pub incidence_dropout_rad: f64,
    /// Print a progress line per scan.
    pub progress: bool,
    /// Start poses, one per robot (default: the world's).
    pub starts: Option<Vec<Pose2>>,
    /// Robot radius override, metres.
    pub robot_radius_m: Option<f64>,
    /// Ranger maximum range override, metres.
    pub range_max_m: Option<f64>,
    /// Wheel-speed noise of the simulated motors: each tick each wheel turns at the
    /// commanded speed × (1 + N(0, σ)); σ as a fraction.
    pub wheel_noise_frac: f64,
    /// Physical wheel-speed limit of the simulated motors, rad/s (the firmware scales its
    /// commands below its own limit; a motor never exceeds this one).
    pub wheel_limit_rad_s: f64,
    /// Exploration strategy.
    pub strategy: Strategy,
}

/// How targets are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Strategy {
    /// Next-best-view on the safe region (González-Baños & Latombe).
    #[default]
    Nbv,
    /// Nearest frontier on an occupancy grid (the explore_lite baseline).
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

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            agents: 2,
            seed: 1,
            max_sim_time_s: 86_400.0,
            dt_s: 0.02,
            bearings: 180,
            samples_per_bearing: 5,
            timing_budget_s: 0.1,
            camera_sigma_m: 0.002,
            camera_heading_sigma_rad: 0.003,
            incidence_dropout_rad: 75f64.to_radians(),
            progress: false,
            starts: None,
            robot_radius_m: None,
            range_max_m: None,
            wheel_noise_frac: 0.03,
            wheel_limit_rad_s: 12.0,
            strategy: Strategy::Nbv,
        }
    }
}

/// Per-robot figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotReport {
    /// Robot id.
    pub id: u16,
    /// Scans taken.
    pub scans: usize,
    /// Distance driven, metres.
    pub path_length_m: f64,
}

/// Contacts counted.
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct Collisions {
    /// With walls or islands.
    pub wall: usize,
    /// Between robots.
    pub robot: usize,
}

/// Wall-clock planning time of the decisions, milliseconds (machine dependent: not part of
/// the deterministic outcome).
#[derive(Debug, Clone, Copy, Serialize, PartialEq, Default)]
pub struct PlanningMs {
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

/// The outcome of a run (`--report FILE.json`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Report {
    /// World name.
    pub world: String,
    /// Number of robots.
    pub agents: usize,
    /// Seed.
    pub seed: u64,
    /// Exploration strategy.
    pub strategy: String,
    /// Why the run ended: `complete`, `nothing_reachable`, or `time_limit`.
    pub done_reason: String,
    /// Free-edge length left, metres.
    pub free_edge_m: f64,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// Share of the reachable ground-truth free area inside the final map.
    pub coverage: f64,
    /// Map area more than 5 cm inside obstacles, m².
    pub false_free_m2: f64,
    /// Ground-truth free area (the piece holding the starts), m².
    pub free_area_m2: f64,
    /// First simulated time with coverage ≥ 90 %, seconds.
    pub t90_s: Option<f64>,
    /// First simulated time with coverage ≥ 99 %, seconds.
    pub t99_s: Option<f64>,
    /// Scans taken by all robots.
    pub scans: usize,
    /// Distance driven by all robots, metres.
    pub path_length_m: f64,
    /// Per robot.
    pub per_robot: Vec<RobotReport>,
    /// Merges that failed (the merge cannot fail; kept for comparison with the seed).
    pub merge_failures: usize,
    /// Contacts.
    pub collisions: Collisions,
    /// Decision time.
    pub planning_ms: PlanningMs,
    /// (simulated time s, coverage) after every merge.
    pub coverage_curve: Vec<(f64, f64)>,
    /// Final map vertex count.
    pub map_vertices: usize,
    /// Targets whose scan revealed less than a quarter of what they promised (then
    /// blacklisted for a while).
    pub unproductive_views: usize,
    /// Targets given up because the robot was stuck against something for 10 s.
    pub stuck_targets: usize,
}

struct VirtualRobot {
    core: Robot,
    pose: Pose2,
    pending: Option<(f64, f64)>,
    target: Option<Point2>,
    expected_gain_m2: f64,
    path: Vec<Point2>,
    in_contact: bool,
    stuck_s: f64,
    scans: usize,
    path_m: f64,
}

/// The map and target memory of one strategy.
enum Explorer {
    Nbv {
        global: SafeRegion,
        blacklist: Blacklist,
    },
    Frontier {
        grid: OccupancyGrid,
        /// Goals already scanned at (their leftover frontier is blacklisted).
        scanned_goals: Vec<Point2>,
        cfg: FrontierConfig,
        /// The grid's free cells (what coverage is measured on).
        region: SafeRegion,
    },
}

/// Grid cell size for the frontier baseline: ROS's usual 5 cm, finer for short-range
/// sensors in small arenas (2 cm at the arena's 0.8 m), as a user would configure it.
fn frontier_resolution_m(range_max_m: f64) -> f64 {
    (range_max_m / 40.0).clamp(0.02, 0.05)
}

/// One decision, whichever strategy made it.
struct Decided {
    assignments: Vec<Assignment>,
    done: Option<DoneReason>,
    /// Candidates with their gain (for the view).
    candidates: Vec<(Point2, f64)>,
    /// Paths planned to candidates (for the view).
    searched: shared_map::nbv::CandidatePaths,
}

/// A target for one robot, whichever strategy chose it.
struct Assignment {
    robot: u32,
    target: Point2,
    waypoints: Vec<Point2>,
    gain_m2: f64,
}

impl Explorer {
    fn map(&self) -> &SafeRegion {
        match self {
            Self::Nbv { global, .. } => global,
            Self::Frontier { region, .. } => region,
        }
    }

    /// Free-edge (NBV) or frontier (grid) length, metres.
    fn frontier_m(&self) -> f64 {
        match self {
            Self::Nbv { global, .. } => global.free_edge_length(),
            Self::Frontier { grid, cfg, .. } => {
                grid.frontiers(cfg).iter().map(|c| c.length_m).sum()
            }
        }
    }

    fn decide(
        &mut self,
        idle: &[IdleRobot],
        busy: &[BusyRobot],
        t: f64,
        nbv: &NbvConfig,
        rng: &mut StdRng,
    ) -> Decided {
        match self {
            Self::Nbv { global, blacklist } => {
                blacklist.expire(t);
                let d = decide(global, idle, busy, blacklist, t, nbv, rng);
                let candidates = d.candidates.iter().map(|c| (c.position, c.gain_m2)).collect();
                let a = d
                    .assignments
                    .into_iter()
                    .map(|a| Assignment {
                        robot: a.robot,
                        target: a.target,
                        waypoints: a.path.waypoints,
                        gain_m2: a.gain_m2,
                    })
                    .collect();
                Decided { assignments: a, done: d.done, candidates, searched: d.candidate_paths }
            }
            Self::Frontier { grid, scanned_goals, cfg, .. } => {
                let d = decide_frontier(grid, idle, busy, scanned_goals, cfg);
                let a = d
                    .assignments
                    .into_iter()
                    .map(|a| Assignment {
                        robot: a.robot,
                        target: a.target,
                        waypoints: a.waypoints,
                        gain_m2: 0.0,
                    })
                    .collect();
                // Same rule as NBV: done is complete when what no robot can reach is short.
                let done = d.done.map(|unreachable_m| {
                    if unreachable_m < nbv.free_edge_limit_m {
                        DoneReason::Complete { free_edge_m: d.frontier_m, unreachable_m }
                    } else {
                        DoneReason::NothingReachable { free_edge_m: unreachable_m }
                    }
                });
                Decided { assignments: a, done, candidates: Vec::new(), searched: Vec::new() }
            }
        }
    }
}

fn wire_pose(p: Pose2) -> WirePose {
    #[allow(clippy::cast_possible_truncation)]
    WirePose {
        x_m: p.position.x as f32,
        y_m: p.position.y as f32,
        heading_rad: p.heading_rad as f32,
    }
}

/// Every valid sample of a scan as a map point (for the view).
fn raw_points(scan: &ScanInput) -> Vec<Point2> {
    scan.bearings
        .iter()
        .flat_map(|b| {
            b.samples.iter().filter_map(move |s| match *s {
                RangeReading::Range(r) => Some(
                    scan.pose.position
                        + Point2::from_polar(r, scan.pose.heading_rad + b.bearing_rad),
                ),
                _ => None,
            })
        })
        .collect()
}

/// `protocol::Scan` → the geometry's scan (the conversion every agent does at its edge).
pub fn scan_input(scan: &Scan) -> ScanInput {
    ScanInput {
        pose: Pose2::new(
            f64::from(scan.pose.x_m),
            f64::from(scan.pose.y_m),
            f64::from(scan.pose.heading_rad),
        ),
        range_min_m: f64::from(scan.sensor.range_min_m),
        range_max_m: f64::from(scan.sensor.range_max_m),
        bearings: scan
            .bearings
            .iter()
            .map(|b| BearingReadings {
                bearing_rad: f64::from(b.bearing_rad),
                samples: b
                    .samples
                    .iter()
                    .map(|s| match *s {
                        RangeSample::Mm(mm) => RangeReading::Range(f64::from(mm) / 1000.0),
                        RangeSample::OutOfRange => RangeReading::OutOfRange,
                        RangeSample::Fault => RangeReading::Fault,
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// One simulated VL53L0X sample from `pose` along its heading: true range + N(0, σ(r)) with
/// σ from the datasheet table, whole millimetres; out of range beyond `range_max_m` or past
/// the incidence dropout, a fault below 3 cm.
pub fn range_sample(
    walls: &SegmentIndex<usize>,
    pose: Pose2,
    range_max_m: f64,
    cfg: &RunConfig,
    rng: &mut StdRng,
) -> RangeSample {
    let noise = RangeNoise::default();
    let dir = Point2::from_polar(1.0, pose.heading_rad);
    match walls.cast(pose.position, dir, range_max_m * 1.5) {
        Some(hit) if hit.cos_incidence >= cfg.incidence_dropout_rad.cos() => {
            let r = hit.distance + gaussian(rng) * noise.sigma_m(hit.distance);
            if r < 0.03 {
                RangeSample::Fault
            } else if r > range_max_m {
                RangeSample::OutOfRange
            } else {
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
                RangeSample::Mm((r * 1000.0).round() as u16)
            }
        }
        _ => RangeSample::OutOfRange,
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// A run's report and the final map.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// The report.
    pub report: Report,
    /// The final global map.
    pub map: SafeRegion,
}

/// Why a run cannot start.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RunError {
    /// `starts` does not give one pose per robot.
    #[error("{given} start poses for {agents} robots: give one --start per robot")]
    StartCount {
        /// Poses given.
        given: usize,
        /// Robots.
        agents: usize,
    },
    /// A start is in an obstacle or closer to a wall than the robot radius.
    #[error(
        "start {index} at ({x:.2}, {y:.2}) is not in free space at least one robot radius from every wall"
    )]
    StartBlocked {
        /// Which start.
        index: usize,
        /// Its x.
        x: f64,
        /// Its y.
        y: f64,
    },
    /// Two starts overlap.
    #[error("starts {0} and {1} are closer than two robot radii")]
    StartsOverlap(usize, usize),
    /// Nonsensical override.
    #[error("invalid run parameter: {0}")]
    Invalid(&'static str),
}

/// The world's starts, and for more robots than it has, deterministic extra starts
/// beside them: the first free spot on rings of 0.3 m steps around the given starts that
/// keeps clear of walls (radius + 5 cm) and of every other robot (2 radii + 10 cm).
pub fn extra_starts(spec: &WorldSpec, agents: usize, radius_m: f64) -> Vec<Pose2> {
    let mut starts: Vec<Pose2> = spec.starts.iter().take(agents).copied().collect();
    let ok = |p: Point2, taken: &[Pose2]| {
        spec.world.is_free(p)
            && spec
                .world
                .walls()
                .all(|(a, b, _)| point_segment_distance(p, a, b) >= radius_m + 0.05)
            && taken.iter().all(|s| s.position.distance(p) >= 2.0 * radius_m + 0.1)
    };
    'robots: while starts.len() < agents {
        for ring in 1..=20 {
            for base in 0..spec.starts.len().max(1) {
                let centre = spec.starts.get(base).map_or(Point2::new(0.0, 0.0), |s| s.position);
                for k in 0..12 {
                    let p = centre
                        + Point2::from_polar(
                            0.3 * f64::from(ring),
                            f64::from(k) * std::f64::consts::TAU / 12.0,
                        );
                    if ok(p, &starts) {
                        #[allow(clippy::cast_precision_loss)]
                        starts.push(Pose2 { position: p, heading_rad: 0.5 * starts.len() as f64 });
                        continue 'robots;
                    }
                }
            }
        }
        // No room: repeat a start; `run` reports the overlap clearly.
        starts.push(spec.starts[starts.len() % spec.starts.len()]);
    }
    starts
}

/// Runs one exploration of `spec` with `cfg`.
pub fn run(spec: &WorldSpec, cfg: &RunConfig) -> Result<Outcome, RunError> {
    run_with_view(spec, cfg, &viz::Viewer::off())
}

/// [`run`], drawing it in Rerun: ground truth once, the maps after every merge, robots and
/// camera markers once a simulated second, decisions when they are made.
pub fn run_with_view(
    spec: &WorldSpec,
    cfg: &RunConfig,
    view: &viz::Viewer,
) -> Result<Outcome, RunError> {
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let walls = spec.world.wall_index();
    let range_max_m = cfg.range_max_m.unwrap_or(spec.range_max_m);
    if !(range_max_m > 0.1 && range_max_m < 60.0) {
        return Err(RunError::Invalid("range_max_m must be in (0.1, 60) m"));
    }
    // Clearance from map walls: a map wall may lie up to the false-free tolerance (5 cm)
    // beyond the true one where readings are far and noisy (2 m VL53L0X), while a 0.8 m
    // sensor places walls within ~2 cm — and the arena's 0.30 m gap needs that margin small.
    let wall_margin_m = (0.025 * range_max_m).clamp(0.02, 0.05);
    let mut nbv = NbvConfig { range_max_m, wall_margin_m, ..NbvConfig::default() };
    if let Some(r) = cfg.robot_radius_m {
        if !(r > 0.01 && r < 2.0) {
            return Err(RunError::Invalid("robot_radius_m must be in (0.01, 2) m"));
        }
        nbv.robot_radius_m = r;
    }
    let radius = nbv.robot_radius_m;
    let starts: Vec<Pose2> = match &cfg.starts {
        Some(s) if s.len() != cfg.agents => {
            return Err(RunError::StartCount { given: s.len(), agents: cfg.agents });
        }
        Some(s) => s.clone(),
        None => extra_starts(spec, cfg.agents, radius),
    };
    for (i, s) in starts.iter().enumerate() {
        let clear =
            spec.world.walls().all(|(a, b, _)| point_segment_distance(s.position, a, b) >= radius);
        if !(s.position.is_finite() && spec.world.is_free(s.position) && clear) {
            return Err(RunError::StartBlocked { index: i, x: s.position.x, y: s.position.y });
        }
        if let Some(j) = (0..i).find(|&j| starts[j].position.distance(s.position) < 2.0 * radius) {
            return Err(RunError::StartsOverlap(j, i));
        }
    }
    #[allow(clippy::cast_possible_truncation)]
    let sensor = SensorParams { range_min_m: 0.03, range_max_m: range_max_m as f32 };
    let robot_cfg = RobotConfig {
        bearings: cfg.bearings,
        samples_per_bearing: cfg.samples_per_bearing,
        sensor,
        ..RobotConfig::default()
    };
    let mut robots: Vec<VirtualRobot> = (0..cfg.agents)
        .map(|i| {
            let start = starts[i];
            let mut core = Robot::new(RobotId(u16::try_from(i).unwrap_or(u16::MAX)), robot_cfg);
            core.start();
            VirtualRobot {
                core,
                pose: start,
                pending: None,
                target: None,
                expected_gain_m2: 0.0,
                path: Vec::new(),
                in_contact: false,
                stuck_s: 0.0,
                scans: 0,
                path_m: 0.0,
            }
        })
        .collect();
    let reference = starts[0].position;
    let (scan_cfg, merge_cfg) = (ScanConfig::default(), MergeConfig::default());
    let mut explorer = match cfg.strategy {
        Strategy::Nbv => {
            Explorer::Nbv { global: SafeRegion::empty(), blacklist: Blacklist::default() }
        }
        Strategy::Frontier => Explorer::Frontier {
            grid: OccupancyGrid::new(frontier_resolution_m(range_max_m)),
            scanned_goals: Vec::new(),
            cfg: FrontierConfig {
                robot_radius_m: nbv.robot_radius_m,
                wall_margin_m: nbv.wall_margin_m,
                robot_margin_m: nbv.robot_margin_m,
                // explore_lite's minimum frontier size is in metres; scale it with the
                // sensor (0.3 m at the VL53L0X's 2 m) so small arenas are not cut short.
                min_frontier_m: 0.2 * range_max_m,
                // A scan sees 2 m; a goal a quarter of that from the frontier is close
                // enough (standing on it drives robots into corners).
                goal_reach_m: 0.25 * range_max_m,
                // Every frontier cell that made a goal a goal is within this of it: still
                // there after the scan means not resolvable from there.
                blacklist_radius_m: nbv.clearance_m()
                    + 0.25 * range_max_m
                    + 2.0 * frontier_resolution_m(range_max_m),
                resolution_m: frontier_resolution_m(range_max_m),
                ..FrontierConfig::default()
            },
            region: SafeRegion::empty(),
        },
    };
    let mut collisions = Collisions::default();
    let mut planning = Vec::new();
    let mut curve = Vec::new();
    let (mut t90, mut t99) = (None, None);
    let mut plan_id = 0u32;
    let mut done: Option<DoneReason> = None;
    let mut replan = false;
    let mut last_plan = 0.0f64;
    let mut stuck_targets = 0usize;
    let mut unproductive = 0usize;
    let mut t = 0.0;
    let mut trails: Vec<Vec<Point2>> = robots.iter().map(|r| vec![r.pose.position]).collect();
    let mut next_view_s = 0.0;
    let mut scans_total = 0usize;
    view.set_sim_time(0.0);
    view.ground_truth(&spec.world);
    view.event(&format!(
        "{} · {} robots · seed {} · strategy {}",
        spec.name,
        cfg.agents,
        cfg.seed,
        cfg.strategy.name()
    ));
    while t < cfg.max_sim_time_s && done.is_none() {
        let draw_robots = view.is_enabled() && t >= next_view_s;
        if draw_robots {
            next_view_s = t + 1.0;
            view.set_sim_time(t);
        }
        let mut markers: Vec<(u16, Pose2)> = Vec::new();
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let now = Timestamp { micros: (t * 1e6) as u64 };
        for i in 0..robots.len() {
            let r = &mut robots[i];
            // Camera pose estimate.
            let seen = Pose2 {
                position: r.pose.position
                    + Point2::new(gaussian(&mut rng), gaussian(&mut rng)) * cfg.camera_sigma_m,
                heading_rad: r.pose.heading_rad + gaussian(&mut rng) * cfg.camera_heading_sigma_rad,
            };
            if draw_robots {
                let id = u16::try_from(i).unwrap_or(u16::MAX);
                view.robot(id, seen, radius, Some(r.pose));
                markers.push((id, seen));
                if trails[i].last().is_none_or(|p| p.distance(r.pose.position) > 0.05) {
                    trails[i].push(r.pose.position);
                }
            }
            let range = match r.pending {
                Some((due, _)) if due <= t => {
                    r.pending = None;
                    Some(range_sample(&walls, r.pose, range_max_m, cfg, &mut rng))
                }
                _ => None,
            };
            let out = r.core.step(&Inputs { now, pose: wire_pose(seen), range });
            if out.request_sample && r.pending.is_none() {
                r.pending = Some((t + cfg.timing_budget_s, 0.0));
            }
            // Integrate the body; undo and count any move into a wall or another robot.
            #[allow(clippy::cast_possible_truncation)]
            let wheels = WheelSpeeds(out.wheels.0.map(|w| {
                let noisy = f64::from(w) * (1.0 + gaussian(&mut rng) * cfg.wheel_noise_frac);
                noisy.clamp(-cfg.wheel_limit_rad_s, cfg.wheel_limit_rad_s) as f32
            }));
            #[allow(clippy::cast_possible_truncation)]
            let (vx, vy, w) = body_to_global(
                wheels_to_body(&robot_cfg.geometry, wheels),
                r.pose.heading_rad as f32,
            );
            let next = Pose2 {
                position: r.pose.position + Point2::new(f64::from(vx), f64::from(vy)) * cfg.dt_s,
                heading_rad: r.pose.heading_rad + f64::from(w) * cfg.dt_s,
            };
            let moved = next.position.distance(r.pose.position);
            let wall = spec
                .world
                .walls()
                .any(|(a, b, _)| point_segment_distance(next.position, a, b) < radius);
            let other = (0..robots.len())
                .filter(|&j| j != i)
                .any(|j| robots[j].pose.position.distance(next.position) < 2.0 * radius);
            let r = &mut robots[i];
            if moved > 1e-9 && (wall || other) {
                // One contact per event, not per blocked tick.
                if !r.in_contact {
                    if wall {
                        collisions.wall += 1;
                    } else {
                        collisions.robot += 1;
                    }
                }
                r.in_contact = true;
                r.stuck_s += cfg.dt_s;
            } else {
                r.in_contact = false;
                r.stuck_s = 0.0;
                r.path_m += moved;
                r.pose = next;
            }
            if let Some(scan) = out.scan {
                r.scans += 1;
                let input = scan_input(&scan);
                match &mut explorer {
                    Explorer::Nbv { global, blacklist } => {
                        let before = global.area();
                        if let Ok(local) = local_region(&input, &scan_cfg) {
                            *global = merge(global, &local.region, &merge_cfg).region;
                            if view.is_enabled() {
                                let averaged: Vec<Point2> = local
                                    .points
                                    .iter()
                                    .filter(|p| p.samples > 0)
                                    .map(|p| p.point)
                                    .collect();
                                view.set_sim_time(t);
                                view.scan(&local.region, &raw_points(&input), &averaged);
                            }
                        }
                        // View memory: a target whose scan revealed far less than it promised
                        // (A(q) is optimistic behind thin free edges) is not worth visiting
                        // again soon, and the free edge in its view is unresolvable from here.
                        let disappointing = r.target.take().is_some_and(|target| {
                            let poor = global.area() - before < 0.25 * r.expected_gain_m2;
                            if poor {
                                // Out for an hour; a second disappointment there exhausts it.
                                blacklist.disappointed(target, t, 3600.0, &nbv);
                                unproductive += 1;
                            }
                            poor
                        });
                        let reach = if disappointing { 0.75 } else { 0.5 } * nbv.range_max_m;
                        blacklist.looked_at(global, r.pose.position, reach, &nbv);
                    }
                    Explorer::Frontier { grid, scanned_goals, cfg: fcfg, region } => {
                        grid.integrate(&input, fcfg);
                        *region = grid.free_region();
                        // Frontier cells still near a goal just scanned at cannot be
                        // resolved from there.
                        if let Some(target) = r.target.take() {
                            scanned_goals.push(target);
                        }
                    }
                }
                let global = explorer.map();
                scans_total += 1;
                r.path.clear();
                let cov =
                    coverage_from(&spec.world, reference, global, DEFAULT_FALSE_FREE_TOLERANCE_M)
                        .coverage;
                curve.push((t, cov));
                if view.is_enabled() {
                    view.set_sim_time(t);
                    #[allow(clippy::cast_possible_truncation)]
                    view.set_scan(scans_total as u64);
                    view.global_map(global);
                    view.plots(Some(cov * 100.0), explorer.frontier_m(), scans_total);
                    view.trail(u16::try_from(i).unwrap_or(u16::MAX), &trails[i]);
                }
                if cov >= 0.9 && t90.is_none() {
                    t90 = Some(t);
                }
                if cov >= 0.99 && t99.is_none() {
                    t99 = Some(t);
                }
                if cfg.progress {
                    let scans: usize = robots.iter().map(|r| r.scans).sum();
                    eprintln!(
                        "t={t:7.1} s  scans={scans:3}  coverage={:5.1} %  free edge={:5.2} m",
                        cov * 100.0,
                        explorer.frontier_m()
                    );
                }
                replan = true;
            }
        }
        // Coordinator: assign robots that wait for a path, after every scan and every 30 s
        // while some wait (blacklist entries expire; busy robots' routes free up).
        let waiting = robots
            .iter()
            .any(|r| r.core.state() == protocol::RobotState::WaitingForPath || r.stuck_s >= 10.0);
        if waiting && t - last_plan >= 30.0 {
            replan = true;
        }
        if replan {
            last_plan = t;
            replan = false;
            // Watchdog: a robot pressed against something for 10 s has failed its target:
            // blacklist it and plan again from where the robot stands.
            let stuck: Vec<usize> =
                (0..robots.len()).filter(|&i| robots[i].stuck_s >= 10.0).collect();
            if !stuck.is_empty() {
                let pieces = shared_map::reachable::eroded(explorer.map(), nbv.clearance_m());
                for i in stuck {
                    let r = &mut robots[i];
                    if let Some(target) = r.target.take() {
                        match &mut explorer {
                            Explorer::Nbv { blacklist, .. } => blacklist.insert(target, t, &nbv),
                            Explorer::Frontier { scanned_goals, .. } => scanned_goals.push(target),
                        }
                    }
                    stuck_targets += 1;
                    r.stuck_s = 0.0;
                    // Back off first: to the reachable region if the robot left it, else to
                    // where its last path started (the map is wrong here).
                    let back = match shared_map::reachable::reachable_in(
                        &pieces,
                        r.pose.position,
                        nbv.clearance_m(),
                        &[],
                    ) {
                        Some(reach) if !reach.robot_inside => reach.entry,
                        _ => r.path.first().copied().unwrap_or(r.pose.position),
                    };
                    r.path.clear();
                    plan_id += 1;
                    #[allow(clippy::cast_possible_truncation)]
                    let back_off = TargetAssignment {
                        robot: RobotId(u16::try_from(i).unwrap_or(u16::MAX)),
                        plan_id,
                        map_version: 0,
                        target: wire_pose(Pose2 {
                            position: back,
                            heading_rad: r.pose.heading_rad,
                        }),
                        path: vec![WirePoint { x_m: back.x as f32, y_m: back.y as f32 }],
                        expected_gain_m2: 0.0,
                    };
                    r.core.on_path(&back_off);
                }
            }
            let needs_plan =
                |r: &VirtualRobot| r.core.state() == protocol::RobotState::WaitingForPath;
            let idle: Vec<IdleRobot> = robots
                .iter()
                .enumerate()
                .filter(|(_, r)| needs_plan(r))
                .map(|(i, r)| IdleRobot {
                    id: u32::try_from(i).unwrap_or(u32::MAX),
                    position: r.pose.position,
                })
                .collect();
            let busy: Vec<BusyRobot> = robots
                .iter()
                .filter(|r| !needs_plan(r))
                .map(|r| {
                    // What is left of its route: from the waypoint it approaches on.
                    let ahead = r
                        .path
                        .iter()
                        .position(|p| p.distance(r.pose.position) < 0.05)
                        .map_or(0, |k| k);
                    let mut remaining = vec![r.pose.position];
                    remaining.extend(r.path.iter().skip(ahead).copied());
                    BusyRobot {
                        position: r.pose.position,
                        target: r.target.unwrap_or(r.pose.position),
                        remaining_path: remaining,
                    }
                })
                .collect();
            if !idle.is_empty() {
                let started = Instant::now();
                let Decided { assignments, done: decided, candidates, searched } =
                    explorer.decide(&idle, &busy, t, &nbv, &mut rng);
                let ms = started.elapsed().as_secs_f64() * 1e3;
                planning.push(ms);
                if view.is_enabled() {
                    view.set_sim_time(t);
                    view.planning_ms(ms);
                    view.candidates(&candidates);
                    view.candidate_paths(&searched);
                    if matches!(explorer, Explorer::Nbv { .. }) {
                        let rings: Vec<Vec<Point2>> =
                            shared_map::reachable::eroded(explorer.map(), nbv.clearance_m())
                                .into_iter()
                                .flat_map(|s| std::iter::once(s.outer).chain(s.holes))
                                .collect();
                        view.reachable(&rings);
                    }
                    for a in &assignments {
                        view.plan(
                            u16::try_from(a.robot).unwrap_or(u16::MAX),
                            &a.waypoints,
                            a.target,
                        );
                    }
                }
                for a in &assignments {
                    plan_id += 1;
                    let r = &mut robots[a.robot as usize];
                    #[allow(clippy::cast_possible_truncation)]
                    let path = a
                        .waypoints
                        .iter()
                        .map(|p| WirePoint { x_m: p.x as f32, y_m: p.y as f32 })
                        .collect();
                    let assignment = TargetAssignment {
                        robot: RobotId(u16::try_from(a.robot).unwrap_or(u16::MAX)),
                        plan_id,
                        map_version: 0,
                        target: wire_pose(Pose2 {
                            position: a.target,
                            heading_rad: r.pose.heading_rad,
                        }),
                        path,
                        #[allow(clippy::cast_possible_truncation)]
                        expected_gain_m2: a.gain_m2 as f32,
                    };
                    if r.core.on_path(&assignment) {
                        r.target = Some(a.target);
                        r.expected_gain_m2 = a.gain_m2;
                        r.path.clone_from(&a.waypoints);
                    }
                }
                done = decided;
            }
        }
        if draw_robots {
            view.markers(&markers);
        }
        t += cfg.dt_s;
    }
    let global = explorer.map().clone();
    let cov = coverage_from(&spec.world, reference, &global, DEFAULT_FALSE_FREE_TOLERANCE_M);
    planning.sort_by(f64::total_cmp);
    let (done_reason, free_edge_m) = match done {
        Some(DoneReason::Complete { free_edge_m, .. }) => ("complete", free_edge_m),
        Some(DoneReason::NothingReachable { free_edge_m }) => ("nothing_reachable", free_edge_m),
        None => ("time_limit", explorer.frontier_m()),
    };
    let report = Report {
        world: spec.name.clone(),
        agents: cfg.agents,
        seed: cfg.seed,
        strategy: cfg.strategy.name().to_string(),
        done_reason: done_reason.to_string(),
        free_edge_m,
        sim_time_s: t,
        coverage: cov.coverage,
        false_free_m2: cov.false_free_m2,
        free_area_m2: cov.free_area_m2,
        t90_s: t90,
        t99_s: t99,
        scans: robots.iter().map(|r| r.scans).sum(),
        path_length_m: robots.iter().map(|r| r.path_m).sum(),
        per_robot: robots
            .iter()
            .enumerate()
            .map(|(i, r)| RobotReport {
                id: u16::try_from(i).unwrap_or(u16::MAX),
                scans: r.scans,
                path_length_m: r.path_m,
            })
            .collect(),
        merge_failures: 0,
        collisions,
        planning_ms: PlanningMs {
            p50: percentile(&planning, 0.5),
            p95: percentile(&planning, 0.95),
            max: planning.last().copied().unwrap_or(0.0),
        },
        coverage_curve: curve,
        map_vertices: global.vertex_count(),
        unproductive_views: unproductive,
        stuck_targets,
    };
    view.set_sim_time(t);
    view.event(&format!(
        "done: {} after {:.0} s, coverage {:.2} %",
        report.done_reason,
        t,
        report.coverage * 100.0
    ));
    view.flush();
    Ok(Outcome { report, map: global })
}
