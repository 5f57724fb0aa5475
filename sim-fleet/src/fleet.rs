//! One simulated exploration run, in simulated time.
//!
//! Each *virtual robot* is `firmware_core::Robot` (the code the ESP32 runs) on an ideal
//! omni body: wheel speeds are integrated every `dt`. Its ranger is a simulated VL53L0X
//! (ray cast on the true world, σ from the datasheet table, whole millimetres, dropout past
//! the incidence limit, out of range beyond the limit, one sample per timing budget, cast
//! at the heading halfway through the measurement: a turning robot measures mid-arc), its
//! pose comes from a simulated ceiling camera (true pose + Gaussian noise). Wall and
//! robot–robot contacts are counted and the move that caused them is undone: never
//! passed through silently.
//!
//! [`run`] drives the agent and coordinator logic in process (the same `agent::Agent` and
//! `coordinator::Coordinator` the Zenoh binaries run): each scan becomes a local region
//! merged into the global map, and whenever a robot waits for a path the decision assigns
//! targets. [`crate::bus_run`] runs the same robots against agent and coordinator
//! processes over Zenoh. The run ends when the decision says exploration is done (or at
//! the time limit), and the [`Report`] says why.

use agent::{Agent, AgentConfig};
use coordinator::{Coordinator, CoordinatorConfig, Driver};
use firmware_core::kinematics::{WheelSpeeds, body_to_global, wheels_to_body};
use firmware_core::robot::{ContinuousScan, Inputs, Robot, RobotConfig, ScanMode};
use map_wire::pose_to_wire;
use protocol::{FailureReason, RangeSample, RobotId, RobotStatus, Scan, SensorParams, Timestamp};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;
use shared_map::geom::point_segment_distance;
use shared_map::metrics::{DEFAULT_FALSE_FREE_TOLERANCE_M, coverage_from};
use shared_map::nbv::DoneReason;
use shared_map::raycast::SegmentIndex;
use shared_map::scan::{RangeReading, ScanConfig, ScanInput};
use shared_map::world::gaussian;
use shared_map::{Point2, Pose2, RangeNoise, SafeRegion};
use std::time::Instant;

pub use coordinator::Strategy;
pub use map_wire::scan_input;

use crate::worlds::WorldSpec;

/// A robot pressed against something this long reports `Blocked` (its bumper), seconds.
pub(crate) const BUMPER_S: f64 = 10.0;
/// The simulated battery, volts (a full 3S LiPo).
const BATTERY_V: f32 = 12.0;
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
    /// Width of the ranger's beam, radians: each sample returns the surface on its centre
    /// line, or a nearer object elsewhere in a cone this wide ([`SegmentIndex::cast_beam`]).
    /// 0 (the default) is a thin ray, which can pass a pole narrower than the gap between
    /// two bearings (3 cm beyond 0.86 m at 2°); the bearing spacing makes a scan's beams
    /// cover the whole turn, so no pole is passed (the VL53L0X's own field of view is far
    /// wider, 25°). Not yet the default: at 2° the corridor world's one-robot-wide corridor
    /// closes in the map (1 robot with the continuous scan ends `nothing_reachable`, 4
    /// robots a false `complete` at 33–66 %); the cause is not found yet (no beam-edge
    /// reading lands where it closes; see the 2026-12-22 note).
    pub beam_width_rad: f64,
    /// Print a progress line per scan.
    pub progress: bool,
    /// Print a heartbeat line to stderr every this many wall-clock seconds (0: never). It
    /// only prints: results do not depend on it.
    pub heartbeat_s: f64,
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
    /// How the robots scan.
    pub scan: ScanKind,
    /// A `[frontier]` table (TOML text) applied over the frontier baseline's values scaled
    /// to the sensor (`--frontier-config`; keys as in `frontier/config/default.toml`).
    pub frontier_file: Option<String>,
    /// Merge settings in place of the coordinator's (`shared-map/config/default.toml`);
    /// checked before the run.
    pub merge: Option<shared_map::MergeConfig>,
}

/// How the virtual robots take a scan (`firmware_core::scan`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ScanKind {
    /// Turn to each bearing, stop, sample (the seed's scan).
    #[default]
    Stop,
    /// Turn continuously with the ranger running; repeat bearings whose readings disagree.
    Continuous,
}

impl ScanKind {
    /// Name in reports and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Stop => "stop",
            Self::Continuous => "continuous",
        }
    }

    fn mode(self) -> ScanMode {
        match self {
            Self::Stop => ScanMode::StopAndSample,
            Self::Continuous => ScanMode::Continuous(ContinuousScan::default()),
        }
    }
}

impl std::str::FromStr for ScanKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "stop" => Ok(Self::Stop),
            "continuous" => Ok(Self::Continuous),
            other => Err(format!("unknown scan mode `{other}` (stop or continuous)")),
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
            beam_width_rad: 0.0,
            progress: false,
            heartbeat_s: 0.0,
            starts: None,
            robot_radius_m: None,
            range_max_m: None,
            wheel_noise_frac: 0.03,
            wheel_limit_rad_s: 12.0,
            strategy: Strategy::Nbv,
            scan: ScanKind::Stop,
            frontier_file: None,
            merge: None,
        }
    }
}

/// Per-robot figures.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RobotReport {
    /// Robot id (a plain number in the JSON).
    pub id: RobotId,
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

impl PlanningMs {
    /// The percentiles of `samples_ms` (all zero when there are none).
    pub(crate) fn of(mut samples_ms: Vec<f64>) -> Self {
        samples_ms.sort_by(f64::total_cmp);
        Self {
            p50: percentile(&samples_ms, 0.5),
            p95: percentile(&samples_ms, 0.95),
            max: samples_ms.last().copied().unwrap_or(0.0),
        }
    }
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
    /// How the robots scanned: `stop` or `continuous`.
    pub scan_mode: String,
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
    /// Free-standing obstacles whose core lies in the final map (what the false-free area
    /// cannot see: an obstacle thinner than 10 cm has no point 5 cm deep).
    pub obstacles_erased: usize,
    /// Metres of wall along which the final map has lost the obstacle behind it (an
    /// obstacle point inside the map further than the 5 cm tolerance from its boundary:
    /// a way through a thin wall, an erased pole; `shared_map::metrics::lost_wall_m`).
    pub lost_wall_m: f64,
    /// Ground-truth free area (the piece holding the starts), m².
    pub free_area_m2: f64,
    /// First simulated time with coverage ≥ 90 %, seconds.
    pub t90_s: Option<f64>,
    /// First simulated time with coverage ≥ 99 %, seconds.
    pub t99_s: Option<f64>,
    /// Scans taken by all robots.
    pub scans: usize,
    /// Simulated time one scan took (start of the turn to the scan sent), median over all
    /// scans, seconds (`None` before the first).
    pub scan_time_s: Option<f64>,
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
    /// Merge time: a local region into the global map, wall clock (in process; zero over a
    /// bus, where the coordinator process merges).
    pub merge_ms: PlanningMs,
    /// Coverage, scans and path length after every merge.
    pub coverage_curve: Vec<CurvePoint>,
    /// Explore-Bench's overlap ratio: the areas each robot saw, summed, over the area all
    /// of them saw together, minus 1 (0 = no cell seen by two robots; always 0 for one).
    pub overlap_ratio: f64,
    /// Final map vertex count.
    pub map_vertices: usize,
    /// Targets whose scan revealed less than a quarter of what they promised (then
    /// blacklisted for a while).
    pub unproductive_views: usize,
    /// Targets given up because the robot was stuck against something for 10 s.
    pub stuck_targets: usize,
}

/// One point of the coverage curve.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct CurvePoint {
    /// Simulated time, seconds.
    pub t_s: f64,
    /// Coverage then.
    pub coverage: f64,
    /// Scans taken by all robots until then.
    pub scans: usize,
    /// Distance driven by all robots until then, metres.
    pub path_m: f64,
}

/// One virtual robot's body and firmware.
pub(crate) struct VirtualRobot {
    pub(crate) core: Robot,
    pub(crate) pose: Pose2,
    /// The reading in flight: when it is due and the (true) heading it was asked at.
    pending: Option<(f64, f64)>,
    in_contact: bool,
    pub(crate) stuck_s: f64,
    pub(crate) scans: usize,
    pub(crate) path_m: f64,
}

impl VirtualRobot {
    /// The robot id.
    pub(crate) fn id(&self) -> RobotId {
        self.core.id()
    }
}

/// Every valid sample of a scan as a map point (for the view).
pub(crate) fn raw_points(scan: &ScanInput) -> Vec<Point2> {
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

/// Rays of a simulated beam are at most this far apart at the end of the cast, metres.
const BEAM_RAY_GAP_M: f64 = 0.01;

/// One simulated VL53L0X sample from `pose` along its heading: the surface the beam
/// reports ([`RunConfig::beam_width_rad`]) + N(0, σ(r)) with σ from the datasheet table, whole
/// millimetres; out of range beyond `range_max_m` or when that surface is seen past the
/// incidence dropout, a fault below 3 cm.
pub fn range_sample(
    walls: &SegmentIndex<usize>,
    pose: Pose2,
    range_max_m: f64,
    cfg: &RunConfig,
    rng: &mut StdRng,
) -> RangeSample {
    let noise = RangeNoise::default();
    let hit = walls.cast_beam(
        pose.position,
        pose.heading_rad,
        cfg.beam_width_rad,
        range_max_m * 1.5,
        BEAM_RAY_GAP_M,
    );
    match hit {
        Some(hit) if hit.cos_incidence >= cfg.incidence_dropout_rad.cos() => {
            let r = hit.distance + gaussian(rng) * noise.sigma_m(hit.distance);
            if r < 0.03 {
                RangeSample::Fault
            } else if r > range_max_m {
                RangeSample::OutOfRange
            } else {
                #[expect(
                    clippy::cast_possible_truncation,
                    clippy::cast_sign_loss,
                    reason = "whole millimetres of a reading within the sensor's range (≤ 65 m)"
                )]
                RangeSample::Mm((r * 1000.0).round() as u16)
            }
        }
        _ => RangeSample::OutOfRange,
    }
}

pub(crate) fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a percentile index within 0..len"
    )]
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
    /// The `--frontier-config` file cannot be applied.
    #[error("--frontier-config: {0}")]
    FrontierFile(String),
    /// `starts` does not give one pose per robot.
    #[error("{given} start poses for {agents} robot(s): give one --start per robot")]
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
    /// The world has no room for a start it picks itself (no `--start` given).
    #[error(
        "the world has no free spot for robot {index} at least one robot radius ({radius_m} m) from every wall \
         (start picked at ({x:.2}, {y:.2})): give --start x,y,theta, a smaller --robot-radius-m, \
         or, for a ROS map, check its `negate` and thresholds (the free space found is {free_m2:.2} m²)"
    )]
    NoRoomForStart {
        /// Which robot.
        index: usize,
        /// The spot picked.
        x: f64,
        /// See `x`.
        y: f64,
        /// Robot radius.
        radius_m: f64,
        /// Free area of the world.
        free_m2: f64,
    },
    /// The world offers no start at all (a map whose free space is too small or thin).
    #[error(
        "the world offers no start pose (its free space is {free_m2:.2} m²): give --start x,y,theta, \
         or, for a ROS map, check its resolution, `negate` and thresholds"
    )]
    NoStart {
        /// Free area of the world.
        free_m2: f64,
    },
    /// Two starts overlap.
    #[error("starts {0} and {1} are closer than two robot radii")]
    StartsOverlap(usize, usize),
    /// The world has room for fewer robots than asked at the starts it picks itself.
    #[error(
        "the world has room for {fits} robots at the starts it picks (robots {0} and {1} would overlap): \
         use fewer --agents or give one --start per robot",
        .first, .second
    )]
    TooManyRobots {
        /// Robots that fit.
        fits: usize,
        /// One of the overlapping two.
        first: usize,
        /// The other.
        second: usize,
    },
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
                        starts.push(Pose2 { position: p, heading_rad: 0.5 * starts.len() as f64 });
                        continue 'robots;
                    }
                }
            }
        }
        // No room: repeat a start; `run` reports the overlap clearly (a world without
        // starts gets none: `run` reports that too).
        if spec.starts.is_empty() {
            break;
        }
        starts.push(spec.starts[starts.len() % spec.starts.len()]);
    }
    starts
}

/// The simulated world and robots, stepped in simulated time; knows nothing about how
/// scans become maps or who plans.
pub(crate) struct Sim<'a> {
    pub(crate) spec: &'a WorldSpec,
    pub(crate) cfg: &'a RunConfig,
    walls: SegmentIndex<usize>,
    /// The walls bucketed for the per-tick contact test.
    contact: crate::contact::ContactGrid,
    pub(crate) range_max_m: f64,
    pub(crate) radius_m: f64,
    robot_cfg: RobotConfig,
    pub(crate) robots: Vec<VirtualRobot>,
    pub(crate) rng: StdRng,
    pub(crate) collisions: Collisions,
    pub(crate) t: f64,
    pub(crate) trails: Vec<Vec<Point2>>,
    reference: Point2,
    curve: Vec<CurvePoint>,
    seen: crate::overlap::SeenRaster,
    t90: Option<f64>,
    t99: Option<f64>,
    /// Simulated seconds each scan took.
    scan_times_s: Vec<f64>,
}

/// What one robot did in one tick.
pub(crate) struct Tick {
    /// The camera's pose estimate.
    pub(crate) seen: Pose2,
    /// A finished scan.
    pub(crate) scan: Option<Scan>,
}

impl<'a> Sim<'a> {
    /// Checks the parameters and places the robots; returns the coordinator settings for
    /// this world's sensor and robots.
    pub(crate) fn new(
        spec: &'a WorldSpec,
        cfg: &'a RunConfig,
    ) -> Result<(Self, CoordinatorConfig), RunError> {
        let range_max_m = cfg.range_max_m.unwrap_or(spec.range_max_m);
        let mut coord =
            CoordinatorConfig::for_sensor(cfg.strategy, range_max_m, cfg.robot_radius_m)
                .map_err(|e| RunError::Invalid(e.0))?;
        if let Some(text) = &cfg.frontier_file {
            coord.frontier = coord
                .frontier
                .with_file(text)
                .map_err(|e| RunError::FrontierFile(e.to_string()))?;
        }
        if !(cfg.beam_width_rad.is_finite() && (0.0..=0.6).contains(&cfg.beam_width_rad)) {
            return Err(RunError::Invalid("beam_width_rad must be in [0, 0.6] rad (0–34°)"));
        }
        if let Some(merge) = &cfg.merge {
            merge.validate().map_err(|e| RunError::Invalid(e.0))?;
            coord.merge = merge.clone();
        }
        let radius = coord.nbv.robot_radius_m;
        let starts: Vec<Pose2> = match &cfg.starts {
            Some(s) if s.len() != cfg.agents => {
                return Err(RunError::StartCount { given: s.len(), agents: cfg.agents });
            }
            Some(s) => s.clone(),
            None => extra_starts(spec, cfg.agents, radius),
        };
        if starts.len() < cfg.agents {
            return Err(RunError::NoStart { free_m2: spec.world.free_area() });
        }
        for (i, s) in starts.iter().enumerate() {
            let clear = spec
                .world
                .walls()
                .all(|(a, b, _)| point_segment_distance(s.position, a, b) >= radius);
            if !(s.position.is_finite() && spec.world.is_free(s.position) && clear) {
                if cfg.starts.is_none() {
                    return Err(RunError::NoRoomForStart {
                        index: i,
                        x: s.position.x,
                        y: s.position.y,
                        radius_m: radius,
                        free_m2: spec.world.free_area(),
                    });
                }
                return Err(RunError::StartBlocked { index: i, x: s.position.x, y: s.position.y });
            }
            if let Some(j) =
                (0..i).find(|&j| starts[j].position.distance(s.position) < 2.0 * radius)
            {
                if cfg.starts.is_none() {
                    return Err(RunError::TooManyRobots { fits: i, first: j, second: i });
                }
                return Err(RunError::StartsOverlap(j, i));
            }
        }
        #[expect(
            clippy::cast_possible_truncation,
            reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
        )]
        let sensor = SensorParams { range_min_m: 0.03, range_max_m: range_max_m as f32 };
        let robot_cfg = RobotConfig {
            bearings: cfg.bearings,
            samples_per_bearing: cfg.samples_per_bearing,
            scan_mode: cfg.scan.mode(),
            #[expect(clippy::cast_possible_truncation, reason = "a timing budget in seconds")]
            ranger_period_s: cfg.timing_budget_s as f32,
            sensor,
            ..RobotConfig::default()
        };
        let robots: Vec<VirtualRobot> = (0..cfg.agents)
            .map(|i| {
                let mut core = Robot::new(RobotId(u16::try_from(i).unwrap_or(u16::MAX)), robot_cfg);
                core.start();
                VirtualRobot {
                    core,
                    pose: starts[i],
                    pending: None,
                    in_contact: false,
                    stuck_s: 0.0,
                    scans: 0,
                    path_m: 0.0,
                }
            })
            .collect();
        let trails = robots.iter().map(|r| vec![r.pose.position]).collect();
        let sim = Self {
            spec,
            cfg,
            walls: spec.world.wall_index(),
            contact: crate::contact::ContactGrid::new(&spec.world, radius),
            range_max_m,
            radius_m: radius,
            robot_cfg,
            robots,
            rng: StdRng::seed_from_u64(cfg.seed),
            collisions: Collisions::default(),
            t: 0.0,
            trails,
            reference: starts[0].position,
            curve: Vec::new(),
            seen: crate::overlap::SeenRaster::new(&spec.world, cfg.agents),
            t90: None,
            t99: None,
            scan_times_s: Vec::new(),
        };
        Ok((sim, coord))
    }

    /// The clock as a wire stamp.
    /// The simulated ranger's limits.
    pub(crate) fn sensor(&self) -> SensorParams {
        self.robot_cfg.sensor
    }

    pub(crate) fn now(&self) -> Timestamp {
        Timestamp::from_secs_f64(self.t)
    }

    /// Robot `i`'s status as its firmware reports it, seen by the camera at `seen`: a robot
    /// pressed against something for [`BUMPER_S`] reports `Blocked` (the bumper).
    pub(crate) fn status(&self, i: usize, seen: Pose2) -> RobotStatus {
        let r = &self.robots[i];
        let mut status = r.core.status(self.now(), &pose_to_wire(seen), BATTERY_V);
        if r.stuck_s >= BUMPER_S {
            status.failure = Some(FailureReason::Blocked);
        }
        status
    }

    /// Steps robot `i` by one tick: camera estimate, ranger, firmware, motors; undoes and
    /// counts any move into a wall or another robot. `trail` extends its drawn trail.
    pub(crate) fn step_robot(&mut self, i: usize, trail: bool) -> Tick {
        let cfg = self.cfg;
        let now = self.now();
        let rng = &mut self.rng;
        let r = &mut self.robots[i];
        // Camera pose estimate.
        let seen = Pose2 {
            position: r.pose.position
                + Point2::new(gaussian(rng), gaussian(rng)) * cfg.camera_sigma_m,
            heading_rad: r.pose.heading_rad + gaussian(rng) * cfg.camera_heading_sigma_rad,
        };
        if trail && self.trails[i].last().is_none_or(|p| p.distance(r.pose.position) > 0.05) {
            self.trails[i].push(r.pose.position);
        }
        let range = match r.pending {
            // The tick's own rounding must not make a 100 ms reading take 120 ms.
            Some((due, asked_heading_rad)) if due <= self.t + 1e-9 => {
                r.pending = None;
                let mid =
                    Pose2 { heading_rad: 0.5 * (asked_heading_rad + r.pose.heading_rad), ..r.pose };
                Some(range_sample(&self.walls, mid, self.range_max_m, cfg, rng))
            }
            _ => None,
        };
        let out =
            r.core.step(&Inputs { now, pose: pose_to_wire(seen), range, battery_adc_mv: None });
        if out.request_sample && r.pending.is_none() {
            r.pending = Some((self.t + cfg.timing_budget_s, r.pose.heading_rad));
        }
        #[expect(
            clippy::cast_possible_truncation,
            reason = "the firmware works in f32, as the ESP32 does"
        )]
        let wheels = WheelSpeeds(out.wheels.0.map(|w| {
            let noisy = f64::from(w) * (1.0 + gaussian(rng) * cfg.wheel_noise_frac);
            noisy.clamp(-cfg.wheel_limit_rad_s, cfg.wheel_limit_rad_s) as f32
        }));
        #[expect(
            clippy::cast_possible_truncation,
            reason = "the firmware works in f32, as the ESP32 does"
        )]
        let (vx, vy, w) = body_to_global(
            wheels_to_body(&self.robot_cfg.geometry, wheels),
            r.pose.heading_rad as f32,
        );
        let next = Pose2 {
            position: r.pose.position + Point2::new(f64::from(vx), f64::from(vy)) * cfg.dt_s,
            heading_rad: r.pose.heading_rad + f64::from(w) * cfg.dt_s,
        };
        let moved = next.position.distance(r.pose.position);
        let radius = self.radius_m;
        let wall = self.contact.touches(next.position);
        let other = (0..self.robots.len())
            .filter(|&j| j != i)
            .any(|j| self.robots[j].pose.position.distance(next.position) < 2.0 * radius);
        let r = &mut self.robots[i];
        if moved > 1e-9 && (wall || other) {
            // One contact per event, not per blocked tick.
            if !r.in_contact {
                if wall {
                    self.collisions.wall += 1;
                } else {
                    self.collisions.robot += 1;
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
        if let Some(scan) = &out.scan {
            r.scans += 1;
            self.scan_times_s.push(self.t - scan.stamp.as_secs_f64());
            // What this robot saw, for the overlap ratio: the scan's own local region.
            if let Ok(local) = shared_map::local_region(&scan_input(scan), &ScanConfig::default()) {
                self.seen.mark(i, &local.region);
            }
        }
        Tick { seen, scan: out.scan }
    }

    /// Scores `map` against the ground truth at the current time (coverage curve, t90,
    /// t99); returns the coverage.
    pub(crate) fn score(&mut self, map: &SafeRegion) -> f64 {
        let cov =
            coverage_from(&self.spec.world, self.reference, map, DEFAULT_FALSE_FREE_TOLERANCE_M)
                .coverage;
        self.curve.push(CurvePoint {
            t_s: self.t,
            coverage: cov,
            scans: self.robots.iter().map(|r| r.scans).sum(),
            path_m: self.robots.iter().map(|r| r.path_m).sum(),
        });
        if cov >= 0.9 && self.t90.is_none() {
            self.t90 = Some(self.t);
        }
        if cov >= 0.99 && self.t99.is_none() {
            self.t99 = Some(self.t);
        }
        cov
    }

    /// The report of a finished run.
    pub(crate) fn report(
        &self,
        map: &SafeRegion,
        done: Option<DoneReason>,
        frontier_m: f64,
        planning: Vec<f64>,
        counters: coordinator::core::CoreCounters,
        merge_failures: usize,
    ) -> Report {
        let cov =
            coverage_from(&self.spec.world, self.reference, map, DEFAULT_FALSE_FREE_TOLERANCE_M);
        let (done_reason, free_edge_m) = match done {
            Some(DoneReason::Complete { free_edge_m, .. }) => ("complete", free_edge_m),
            Some(DoneReason::NothingReachable { free_edge_m }) => {
                ("nothing_reachable", free_edge_m)
            }
            None => ("time_limit", frontier_m),
        };
        #[expect(
            clippy::cast_possible_truncation,
            reason = "u64 counters as usize counts (64-bit hosts; never near 2^32 on others)"
        )]
        Report {
            world: self.spec.name.clone(),
            agents: self.cfg.agents,
            seed: self.cfg.seed,
            strategy: self.cfg.strategy.name().to_string(),
            scan_mode: self.cfg.scan.name().to_string(),
            done_reason: done_reason.to_string(),
            free_edge_m,
            sim_time_s: self.t,
            coverage: cov.coverage,
            false_free_m2: cov.false_free_m2,
            obstacles_erased: shared_map::metrics::erased_obstacles(&self.spec.world, map).len(),
            lost_wall_m: shared_map::metrics::lost_wall_m(
                &self.spec.world,
                map,
                DEFAULT_FALSE_FREE_TOLERANCE_M,
            ),
            free_area_m2: cov.free_area_m2,
            t90_s: self.t90,
            t99_s: self.t99,
            scans: self.robots.iter().map(|r| r.scans).sum(),
            scan_time_s: crate::bench::spread(&mut self.scan_times_s.clone()).map(|s| s.0),
            path_length_m: self.robots.iter().map(|r| r.path_m).sum(),
            per_robot: self
                .robots
                .iter()
                .map(|r| RobotReport { id: r.id(), scans: r.scans, path_length_m: r.path_m })
                .collect(),
            merge_failures,
            collisions: self.collisions,
            planning_ms: PlanningMs::of(planning),
            merge_ms: PlanningMs::default(),
            coverage_curve: self.curve.clone(),
            overlap_ratio: self.seen.ratio(),
            map_vertices: map.vertex_count(),
            unproductive_views: counters.unproductive_views as usize,
            stuck_targets: counters.stuck_targets as usize,
        }
    }
}

/// Runs one exploration of `spec` with `cfg`.
pub fn run(spec: &WorldSpec, cfg: &RunConfig) -> Result<Outcome, RunError> {
    run_with_view(spec, cfg, &viz::Viewer::off())
}

/// [`run`], handing every global map to `inspect` as it is merged (with the simulated time
/// as its argument): a check that must hold after *every* merge, not only at the
/// end, sees each one.
pub fn run_inspected(
    spec: &WorldSpec,
    cfg: &RunConfig,
    inspect: &mut dyn FnMut(f64, &SafeRegion),
) -> Result<Outcome, RunError> {
    run_observed(spec, cfg, &viz::Viewer::off(), inspect)
}

/// Draws a plan's targets and searched paths.
pub(crate) fn view_plan(
    view: &viz::Viewer,
    plan: &coordinator::Plan,
    coord: &Coordinator,
    ms: f64,
) {
    if !view.is_enabled() {
        return;
    }
    view.planning_ms(ms);
    view.candidates(&plan.candidates);
    view.candidate_paths(&plan.candidate_paths);
    if coord.config().strategy == Strategy::Nbv {
        let rings: Vec<Vec<Point2>> =
            shared_map::reachable::eroded(coord.map(), coord.config().nbv.clearance_m())
                .into_iter()
                .flat_map(|s| std::iter::once(s.outer).chain(s.holes))
                .collect();
        view.reachable(&rings);
    }
    for a in &plan.assignments {
        view.plan(a.robot.0, &a.path, a.target.position);
    }
}

/// [`run`], drawing it in Rerun: ground truth once, the maps after every merge, robots and
/// camera markers once a simulated second, decisions when they are made.
pub fn run_with_view(
    spec: &WorldSpec,
    cfg: &RunConfig,
    view: &viz::Viewer,
) -> Result<Outcome, RunError> {
    run_observed(spec, cfg, view, &mut |_, _| {})
}

fn run_observed(
    spec: &WorldSpec,
    cfg: &RunConfig,
    view: &viz::Viewer,
    inspect: &mut dyn FnMut(f64, &SafeRegion),
) -> Result<Outcome, RunError> {
    let (mut sim, coord_cfg) = Sim::new(spec, cfg)?;
    let mut driver = Driver::new(Coordinator::new(coord_cfg));
    // In process there is no pose stream: the agent takes scans without one.
    let agent_cfg = AgentConfig {
        sensor_range_max_m: sim.range_max_m,
        require_pose_before_scan: false,
        ..AgentConfig::default()
    };
    let mut agents: Vec<Agent> =
        sim.robots.iter().map(|r| Agent::new(r.id(), agent_cfg.clone())).collect();
    let radius = sim.radius_m;
    let mut done: Option<DoneReason> = None;
    let mut merge_failures = 0usize;
    let mut merge_ms: Vec<f64> = Vec::new();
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
    let mut heartbeat = Heartbeat::new(cfg.heartbeat_s);
    let mut coverage_now = 0.0;
    while sim.t < cfg.max_sim_time_s && done.is_none() {
        let t = sim.t;
        heartbeat.beat(t, coverage_now, scans_total);
        let draw_robots = view.is_enabled() && t >= next_view_s;
        if draw_robots {
            next_view_s = t + 1.0;
            view.set_sim_time(t);
        }
        let mut markers: Vec<(u16, Pose2)> = Vec::new();
        for (i, agent) in agents.iter_mut().enumerate() {
            let tick = sim.step_robot(i, draw_robots);
            let r = &sim.robots[i];
            let id = r.id();
            if draw_robots {
                view.robot(id.0, tick.seen, radius, Some(r.pose));
                markers.push((id.0, tick.seen));
            }
            let pose = r.pose;
            let status = sim.status(i, tick.seen);
            driver.observe(id, pose, &status);
            let Some(scan) = tick.scan else { continue };
            match cfg.strategy {
                Strategy::Nbv => match agent.on_scan(&scan) {
                    Ok(local) => {
                        let started = Instant::now();
                        driver.core.integrate_region(id, local.region(), pose.position, t);
                        merge_ms.push(started.elapsed().as_secs_f64() * 1e3);
                        if view.is_enabled() {
                            let averaged: Vec<Point2> = local
                                .local
                                .points
                                .iter()
                                .filter(|p| p.samples > 0)
                                .map(|p| p.point)
                                .collect();
                            view.set_sim_time(t);
                            view.scan(local.region(), &raw_points(&scan_input(&scan)), &averaged);
                        }
                    }
                    Err(_) => merge_failures += 1,
                },
                Strategy::Frontier => driver.core.integrate_scan(id, &scan_input(&scan), t),
            }
            scans_total += 1;
            inspect(t, driver.core.map());
            let cov = sim.score(driver.core.map());
            coverage_now = cov;
            if view.is_enabled() {
                view.set_sim_time(t);
                view.set_scan(scans_total as u64);
                view.global_map(driver.core.map());
                view.plots(Some(cov * 100.0), driver.core.frontier_m(), scans_total);
                view.trail(id.0, &sim.trails[i]);
            }
            if cfg.progress {
                eprintln!(
                    "t={t:7.1} s  scans={scans_total:3}  coverage={:5.1} %  free edge={:5.2} m",
                    cov * 100.0,
                    driver.core.frontier_m()
                );
            }
        }
        if let Some(round) = driver.round(t, &mut sim.rng) {
            for b in &round.plan.back_offs {
                let r = &mut sim.robots[usize::from(b.robot.0)];
                r.stuck_s = 0.0;
                r.core.on_path(&b.to_wire());
            }
            if round.plan.decided {
                view.set_sim_time(t);
                view_plan(view, &round.plan, &driver.core, round.ms);
                done = round.plan.done;
            }
            for a in &round.plan.assignments {
                sim.robots[usize::from(a.robot.0)].core.on_path(&a.to_wire());
            }
        }
        if draw_robots {
            view.markers(&markers);
        }
        sim.t += cfg.dt_s;
    }
    let map = driver.core.map().clone();
    let mut report = sim.report(
        &map,
        done,
        driver.core.frontier_m(),
        driver.planning_ms().to_vec(),
        driver.core.counters(),
        merge_failures,
    );
    report.merge_ms = PlanningMs::of(merge_ms);
    view.set_sim_time(sim.t);
    view.event(&format!(
        "done: {} after {:.0} s, coverage {:.2} %",
        report.done_reason,
        sim.t,
        report.coverage * 100.0
    ));
    view.flush();
    Ok(Outcome { report, map })
}

/// A line on stderr every few wall-clock seconds of a long run, so a user sees it is alive.
pub(crate) struct Heartbeat {
    every_s: f64,
    started: Instant,
    next_s: f64,
    /// Ticks between two looks at the wall clock.
    countdown: u32,
}

impl Heartbeat {
    pub(crate) fn new(every_s: f64) -> Self {
        Self { every_s, started: Instant::now(), next_s: every_s, countdown: 0 }
    }

    /// Prints if one is due.
    pub(crate) fn beat(&mut self, t_s: f64, coverage: f64, scans: usize) {
        if self.every_s <= 0.0 {
            return;
        }
        if self.countdown > 0 {
            self.countdown -= 1;
            return;
        }
        self.countdown = 16;
        let wall = self.started.elapsed().as_secs_f64();
        if wall >= self.next_s {
            self.next_s = wall + self.every_s;
            eprintln!(
                "… {wall:.0} s: {t_s:.0} s simulated, {:.1} % covered, {scans} scan{}",
                coverage * 100.0,
                if scans == 1 { "" } else { "s" }
            );
        }
    }
}
