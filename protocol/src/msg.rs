//! Message types. Every type here is part of the wire format: changing a field, its type
//! or its order changes the bytes and must bump [`crate::PROTOCOL_VERSION`] (the golden-bytes
//! tests in `tests/golden.rs` fail until it is done deliberately).
//!
//! Floats are `f32` on the wire: millimetre precision over hundreds of metres is plenty, and
//! the ESP32 has a single-precision FPU.

use crate::ids::{CameraId, MarkerId, RobotId, RunName};
use alloc::format;
use alloc::string::String;
use alloc::vec::Vec;
use serde::{Deserialize, Serialize};

/// Microseconds on the publisher's clock: the simulator's clock in simulation, the robot's
/// or host's monotonic clock on hardware. Never compared across clocks without a sync.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct Timestamp {
    /// Microseconds since the clock's epoch.
    pub micros: u64,
}

impl Timestamp {
    /// From seconds (saturating at zero and `u64::MAX`).
    pub fn from_secs_f64(secs: f64) -> Self {
        // `as` saturates for floats, which is what we want for a clock value.
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "`as` saturates, which is what a clock value wants (see above)"
        )]
        let micros = (secs * 1e6) as u64;
        Self { micros }
    }

    /// As seconds.
    pub fn as_secs_f64(self) -> f64 {
        self.micros as f64 / 1e6
    }
}

/// A point in the map frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point2 {
    /// East, metres.
    pub x_m: f32,
    /// North, metres.
    pub y_m: f32,
}

/// A planar pose in the map frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// East, metres.
    pub x_m: f32,
    /// North, metres.
    pub y_m: f32,
    /// Heading from map X, counter-clockwise, radians.
    pub heading_rad: f32,
}

impl Pose2 {
    /// `true` when every component is finite (no NaN, no infinity).
    pub fn is_finite(&self) -> bool {
        self.x_m.is_finite() && self.y_m.is_finite() && self.heading_rad.is_finite()
    }
}

/// Pose covariance, the upper triangle of the symmetric 3×3 matrix over (x, y, heading), in
/// the order xx, xy, xθ, yy, yθ, θθ (m², m·rad, rad²).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseCovariance(pub [f32; 6]);

/// One raw sample of the range sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RangeSample {
    /// A valid reading, millimetres (the VL53L0X reports whole millimetres).
    Mm(u16),
    /// Nothing within the sensor's maximum range (explicit, never a magic number).
    OutOfRange,
    /// The sensor reported an error or a reading below its minimum range: no information.
    Fault,
}

/// All samples taken at one bearing of a scan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BearingSamples {
    /// Bearing in the robot frame at scan start (0 = robot X, counter-clockwise), radians.
    pub bearing_rad: f32,
    /// Every raw sample in the order taken (the seed takes 5 and averages them).
    pub samples: Vec<RangeSample>,
}

/// Range sensor parameters a scan was taken with.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorParams {
    /// Readings below this are faults, metres (VL53L0X: 0.03).
    pub range_min_m: f32,
    /// Readings beyond this are out of range, metres (VL53L0X: 2.0, trusted 0.8 on the arena).
    pub range_max_m: f32,
}

/// A 360° range scan: the robot turned on the spot and sampled every bearing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scan {
    /// Who scanned.
    pub robot: RobotId,
    /// Per-robot scan counter, starting at 0 at every boot.
    pub seq: u32,
    /// Boot epoch: a number the robot draws at power-up (hardware RNG on the ESP32, seeded
    /// in the simulator). A new epoch restarts `seq`; receivers compare sequence numbers
    /// only within one epoch (see [`crate::source`]).
    pub boot: u32,
    /// When the scan started.
    pub stamp: Timestamp,
    /// Robot pose at scan start; bearings are relative to it.
    pub pose: Pose2,
    /// Sensor limits in force.
    pub sensor: SensorParams,
    /// Bearings in counter-clockwise order.
    pub bearings: Vec<BearingSamples>,
}

/// Where a pose estimate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PoseSource {
    /// Ceiling camera only.
    Camera,
    /// Wheel odometry / IMU only.
    Odometry,
    /// Kalman fusion of camera and IMU.
    Fused,
    /// Ground truth from the simulator (never used for mapping decisions in benchmarks).
    SimulatorTruth,
}

/// A robot's pose estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseEstimate {
    /// Whose pose.
    pub robot: RobotId,
    /// When it was valid.
    pub stamp: Timestamp,
    /// The estimate.
    pub pose: Pose2,
    /// Its uncertainty.
    pub covariance: PoseCovariance,
    /// Its origin.
    pub source: PoseSource,
}

/// What is known about the space beyond one boundary edge of a safe region.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum EdgeLabel {
    /// A wall the sensor saw: how often and how confidently.
    Solid {
        /// Number of scans that observed this wall (saturating).
        observations: u16,
        /// Standard deviation of the wall's placement, millimetres (saturating).
        sigma_mm: u16,
    },
    /// Unexplored boundary: nothing seen, visibility conditions fail beyond it.
    Free,
}

/// A closed ring of a map polygon. Edge `i` runs from `vertices[i]` to
/// `vertices[(i + 1) % n]` and is labelled `labels[i]`; both vectors have the same length.
/// Outer rings are counter-clockwise, holes clockwise (free space on the left).
///
/// Decoding refuses a ring of fewer than 3 vertices or whose label count differs: no map
/// has one, and a message of empty rings (2 bytes each on the wire, 48 in memory) would
/// otherwise decode into far more memory than it has bytes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(try_from = "RingFields")]
pub struct MapRing {
    /// Vertices, map frame.
    pub vertices: Vec<Point2>,
    /// One label per edge.
    pub labels: Vec<EdgeLabel>,
}

/// [`MapRing`]'s fields as they come off the wire, before the shape is checked.
#[derive(Deserialize)]
struct RingFields {
    vertices: Vec<Point2>,
    labels: Vec<EdgeLabel>,
}

impl TryFrom<RingFields> for MapRing {
    type Error = &'static str;

    fn try_from(f: RingFields) -> Result<Self, Self::Error> {
        if f.vertices.len() < 3 {
            return Err("a ring of fewer than 3 vertices");
        }
        if f.vertices.len() != f.labels.len() {
            return Err("a ring whose label count differs from its vertex count");
        }
        Ok(MapRing { vertices: f.vertices, labels: f.labels })
    }
}

/// One connected piece of safe region: an outer ring and its holes (islands, obstacles).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct MapPolygon {
    /// Outer boundary, counter-clockwise.
    pub outer: MapRing,
    /// Holes, clockwise.
    pub holes: Vec<MapRing>,
}

/// An agent's local safe region from one scan, already placed in the map frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LocalMap {
    /// The robot whose scan this is.
    pub robot: RobotId,
    /// The scan's `seq`.
    pub scan_seq: u32,
    /// The scan's `boot` epoch.
    pub scan_boot: u32,
    /// The scan's stamp.
    pub stamp: Timestamp,
    /// The pose the region was registered at.
    pub pose: Pose2,
    /// The region (usually one polygon without holes).
    pub polygons: Vec<MapPolygon>,
}

/// The coordinator's merged map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GlobalMap {
    /// Increases by one with every merge; a reset does not restart it.
    pub version: u64,
    /// The publishing coordinator process (its `run_id`): a coordinator resumed from an
    /// older snapshot may number versions again, so a delta applies only to a base of the
    /// same origin.
    pub origin: u64,
    /// Time of the last merge (coordinator clock).
    pub stamp: Timestamp,
    /// The safe region.
    pub polygons: Vec<MapPolygon>,
    /// Total area of the safe region, m².
    pub area_m2: f32,
    /// Total length of free (unexplored) edges, metres.
    pub free_edge_m: f32,
}

/// A target and the path to it, for one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetAssignment {
    /// Who should go.
    pub robot: RobotId,
    /// Identifies this plan; commands are idempotent per plan id and acknowledged by it.
    /// Plan ids only increase within one `plan_epoch`.
    pub plan_id: u32,
    /// The coordinator's plan epoch: drawn when it starts a new exploration, kept when it
    /// resumes one. Receivers drive only plans newer than the newest of its epoch (see
    /// [`crate::source::PlanGuard`]), so a delayed or reordered path is never driven.
    pub plan_epoch: u32,
    /// The global map version it was planned on.
    pub map_version: u64,
    /// Where to scan next.
    pub target: Pose2,
    /// Waypoints from the robot's position to the target, target last.
    pub path: Vec<Point2>,
    /// Predicted new area A(q) at the target, m².
    pub expected_gain_m2: f32,
}

/// The robot state machine's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum RobotState {
    /// Booting, calibrating.
    Init,
    /// Turning on the spot and sampling.
    Scanning,
    /// Scan sent, no path yet.
    WaitingForPath,
    /// Following a path.
    Following,
    /// Paused by a `Control::Pause`.
    Paused,
    /// Stopped after a failure (see `RobotStatus::failure`).
    Failed,
}

/// Why a robot gave up on a plan or stopped.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum FailureReason {
    /// Could not make progress (obstacle, wheel slip).
    Blocked,
    /// Did not reach the target in time.
    Timeout,
    /// Bumped into something.
    Collision,
    /// Battery below the safe limit.
    LowBattery,
    /// Anything else, described.
    Other(String),
}

/// Progress along the current plan.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PathProgress {
    /// Index of the waypoint being approached.
    pub waypoint_index: u16,
    /// Path length still to go, metres.
    pub remaining_m: f32,
}

/// A robot's periodic status.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// Whose status.
    pub robot: RobotId,
    /// When.
    pub stamp: Timestamp,
    /// State machine state.
    pub state: RobotState,
    /// Battery voltage (3S LiPo: 9.0–12.6 V).
    pub battery_v: f32,
    /// The plan being followed or last acknowledged.
    pub plan_id: Option<u32>,
    /// Progress on that plan.
    pub progress: PathProgress,
    /// Set when the last plan failed.
    pub failure: Option<FailureReason>,
}

/// Low-rate diagnostics of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Telemetry {
    /// Whose telemetry.
    pub robot: RobotId,
    /// When.
    pub stamp: Timestamp,
    /// Measured wheel speeds, rad/s, wheels 1..3.
    pub wheel_speed_rad_s: [f32; 3],
    /// Commanded motor duty, −1..1, wheels 1..3.
    pub motor_duty: [f32; 3],
    /// Battery voltage.
    pub battery_v: f32,
    /// WiFi signal strength, dBm (0 when unknown).
    pub rssi_dbm: i8,
    /// Control-loop deadline misses since boot.
    pub loop_overruns: u32,
}

/// A marker pose seen by a ceiling camera, projected into the marker plane.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MarkerPose {
    /// Which camera.
    pub camera: CameraId,
    /// Which marker (tells robots apart).
    pub marker: MarkerId,
    /// Frame capture time, camera host clock.
    pub stamp: Timestamp,
    /// Marker pose in the map frame.
    pub pose: Pose2,
    /// Uncertainty of `pose`.
    pub covariance: PoseCovariance,
    /// Mean reprojection error of the marker corners, pixels.
    pub reprojection_error_px: f32,
}

/// Operator commands to the whole fleet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Control {
    /// Clear the global map without restarting anything.
    Reset,
    /// Stop assigning targets; robots finish their current move and hold.
    Pause,
    /// Resume after `Pause`.
    Resume,
    /// Start a named run: recordings go to `runs/<name>/`.
    StartRun {
        /// The run's name.
        name: RunName,
    },
}

/// Why a node dropped an input (counted in [`NodeStats::rejected`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum RejectReason {
    /// The payload is not a fleet message (bad magic, truncated, garbage body).
    Undecodable,
    /// Longer than the codec's limit.
    Oversized,
    /// Another protocol version.
    WrongVersion,
    /// A valid message of the wrong kind for its key.
    WrongKind,
    /// NaN or infinite numbers, or values outside their physical range.
    Invalid,
    /// From a robot the node does not serve or know (no live agent).
    UnknownRobot,
    /// The robot id inside the message differs from the one in its key.
    IdMismatch,
    /// A second agent for a robot that already has one.
    DuplicateRobot,
    /// A pose farther from the last one than the robot can travel.
    PoseJump,
    /// Older than what the node already holds (a reordered or replayed message).
    Stale,
    /// Geometry farther from its pose than the sensor reaches, or more of it than one scan
    /// can produce.
    BeyondRange,
    /// A sequence or stamp jump beyond what one source can make between two messages
    /// (held until a second message confirms it).
    Jump,
    /// The input queue of this source was full: its oldest input was dropped.
    Overflow,
    /// A sensor setting other than the one the node is configured for.
    SensorMismatch,
    /// A fleet member announced (on its `info` key) a world, sensor or robot size other
    /// than this node runs with.
    ConfigMismatch,
}

impl RejectReason {
    /// Every reason, in wire order.
    pub const ALL: [RejectReason; 15] = [
        Self::Undecodable,
        Self::Oversized,
        Self::WrongVersion,
        Self::WrongKind,
        Self::Invalid,
        Self::UnknownRobot,
        Self::IdMismatch,
        Self::DuplicateRobot,
        Self::PoseJump,
        Self::Stale,
        Self::BeyondRange,
        Self::Jump,
        Self::Overflow,
        Self::SensorMismatch,
        Self::ConfigMismatch,
    ];
}

/// How many inputs were dropped for one reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct RejectCount {
    /// The reason.
    pub reason: RejectReason,
    /// Inputs dropped for it since the node started.
    pub count: u64,
}

/// Which node a [`NodeStats`] is from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NodeRole {
    /// The coordinator.
    Coordinator,
    /// The agent of a robot.
    Agent(RobotId),
    /// A robot (an ESP32, or one of the simulator's virtual robots).
    Robot(RobotId),
}

/// Where exploration stands, as the coordinator sees it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum ExplorationState {
    /// Targets are being assigned.
    Running,
    /// Paused by a `Control::Pause`.
    Paused,
    /// No free edge worth a view is left.
    Complete {
        /// Free edge left, metres.
        free_edge_m: f32,
    },
    /// Free edges are left but no robot can reach a view of them.
    NothingReachable {
        /// Free edge left, metres.
        free_edge_m: f32,
    },
}

/// A plan the coordinator sent in its last decision.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanRef {
    /// For whom.
    pub robot: RobotId,
    /// Its plan id.
    pub plan_id: u32,
}

/// A node's counters, published about once a second and after every decision. The
/// coordinator's also mark its progress, so a simulator can keep its clock in step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeStats {
    /// Who.
    pub node: NodeRole,
    /// Latest input stamp the node has seen (its clock follows its inputs).
    pub stamp: Timestamp,
    /// Every input stamped at or before this has been handled (merged, decided on).
    pub processed_until: Timestamp,
    /// Global map version (coordinator) or last one received (agent).
    pub map_version: u64,
    /// Messages accepted since start.
    pub accepted: u64,
    /// Payload bytes received since start.
    pub bytes_in: u64,
    /// Messages published since start.
    pub published: u64,
    /// Payload bytes published since start.
    pub bytes_out: u64,
    /// Rejections by reason (reasons never seen are left out).
    pub rejected: Vec<RejectCount>,
    /// Exploration state (agents repeat the last one they heard).
    pub exploration: ExplorationState,
    /// Plans sent by the last decision.
    pub last_plans: Vec<PlanRef>,
    /// Decision time, median and 95th percentile so far, milliseconds.
    pub decision_ms_p50: f32,
    /// See `decision_ms_p50`.
    pub decision_ms_p95: f32,
}

/// What a fleet member runs with, announced about once a second on its `info` key
/// (`robot/<robot>/info`, `agent/<robot>/info`, `coordinator/info`). A fleet put together
/// by hand is checked with it before it explores: a simulator refuses to start against a
/// coordinator with another sensor or a map from an earlier run, the coordinator and the
/// agents warn about (and count) members that disagree with them, and a node started
/// without sensor settings takes them from its robots' announcements.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeInfo {
    /// Who.
    pub node: NodeRole,
    /// Drawn when the node starts: a new value means the node restarted.
    pub run_id: u64,
    /// Name of the world (simulator) or of the map the coordinator holds; empty when
    /// unknown (a real robot, a fresh coordinator). At most [`NodeInfo::MAX_WORLD_LEN`]
    /// bytes of `A-Z a-z 0-9 _ . -`.
    pub world: String,
    /// Range sensor limits.
    pub sensor: SensorParams,
    /// Robot radius, metres (0: not known to this node).
    pub robot_radius_m: f32,
    /// Version of the global map the node holds (coordinator: non-zero after a resume or
    /// once exploring; others: 0).
    pub map_version: u64,
    /// Area of that map, m².
    pub map_area_m2: f32,
    /// Where exploration stands (coordinator; others repeat `Running`).
    pub exploration: ExplorationState,
}

impl NodeInfo {
    /// Longest world name, bytes.
    pub const MAX_WORLD_LEN: usize = 64;

    /// How far two announced lengths may differ and still be the same setting, metres
    /// (text round trips of a setting lose less).
    pub const TOLERANCE_M: f32 = 1e-3;

    /// What `self` and `other` disagree on — sensor range, robot radius, world name — each
    /// as `what: ours vs theirs`; empty when they agree. An empty world name or a zero
    /// radius is "not known" and agrees with anything.
    ///
    /// ```
    /// use protocol::fixtures::node_info;
    /// let a = node_info();
    /// let mut b = node_info();
    /// assert!(a.disagreements(&b).is_empty());
    /// b.sensor.range_max_m = 0.8;
    /// b.world.clear();
    /// assert_eq!(a.disagreements(&b), ["sensor range 2 m vs 0.8 m"]);
    /// let mut c = node_info();
    /// c.robot_radius_m = 0.2;
    /// c.world = "office".into();
    /// assert_eq!(a.disagreements(&c), ["robot radius 0.08 m vs 0.2 m", "world two-rooms vs office"]);
    /// // A radius of 0 and an empty world are "not known": they agree with anything.
    /// c.robot_radius_m = 0.0;
    /// c.world.clear();
    /// assert!(a.disagreements(&c).is_empty());
    /// ```
    pub fn disagreements(&self, other: &NodeInfo) -> Vec<String> {
        let mut out = Vec::new();
        let (a, b) = (self.sensor.range_max_m, other.sensor.range_max_m);
        if (a - b).abs() > Self::TOLERANCE_M {
            out.push(format!("sensor range {a} m vs {b} m"));
        }
        let (a, b) = (self.robot_radius_m, other.robot_radius_m);
        if a > 0.0 && b > 0.0 && (a - b).abs() > Self::TOLERANCE_M {
            out.push(format!("robot radius {a} m vs {b} m"));
        }
        if !self.world.is_empty() && !other.world.is_empty() && self.world != other.world {
            out.push(format!("world {} vs {}", self.world, other.world));
        }
        out
    }

    /// A length announced as `f32`, back in `f64` metres without the conversion's tail
    /// (0.8 f32 is 0.800000011920929 as f64; this gives 0.8): rounded to micrometres.
    ///
    /// ```
    /// assert_eq!(protocol::NodeInfo::metres(0.8), 0.8);
    /// ```
    pub fn metres(x: f32) -> f64 {
        let micro = f64::from(x) * 1e6;
        // (No `f64::round` without std.) Lengths here are bounded far below 2^63 µm; a
        // NaN or infinity passes through unchanged.
        if !micro.is_finite() || micro.abs() > 1e15 {
            return f64::from(x);
        }
        #[expect(
            clippy::cast_possible_truncation,
            reason = "rounding to whole micrometres of a value checked above to be within ±1e15 µm"
        )]
        let rounded = (if micro >= 0.0 { micro + 0.5 } else { micro - 0.5 }) as i64 as f64;
        rounded / 1e6
    }

    /// `name` cut to a world name the wire accepts: other characters become `_`, and it
    /// is cut to [`NodeInfo::MAX_WORLD_LEN`] bytes.
    ///
    /// ```
    /// assert_eq!(protocol::NodeInfo::world_name("my map (v2)"), "my_map__v2_");
    /// ```
    pub fn world_name(name: &str) -> String {
        name.chars()
            .map(|c| if c.is_ascii_alphanumeric() || "_.-".contains(c) { c } else { '_' })
            .take(Self::MAX_WORLD_LEN)
            .collect()
    }
}
