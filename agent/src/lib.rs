//! The agent of one robot, as a plain state machine (no clock, no I/O): the `agent` binary
//! feeds it decoded messages and publishes what it returns; `sim-fleet` drives the same
//! code in process.
//!
//! What it does with each input:
//!
//! | input | checks | output |
//! |---|---|---|
//! | robot scan | robot id, finite, sensor limits, sequence, pose jump against the last pose estimate | [`LocalScan`]: the local safe region (`shared-map`), as geometry and as a wire `LocalMap` |
//! | robot pose estimate | robot id, finite, jump faster than the robot can drive | remembered for the scan check |
//! | coordinator target | robot id, finite | the path to send to the robot |
//! | robot status | robot id | the latest path again while the robot has not acknowledged its plan id (commands are idempotent per plan id, so re-sending is safe) |
//!
//! Every rejection names its [`RejectReason`]; the binary counts and logs them.

use protocol::check::Check;
use protocol::source::{Admit, OutOfOrder, PlanGuard, SeqGuard, StampGuard};
use protocol::{
    LocalMap, MarkerPose, PoseEstimate, RejectReason, RobotId, RobotState, RobotStatus, Scan,
    TargetAssignment, Timestamp,
};
use shared_map::scan::{LocalRegion, ScanConfig, local_region};
use shared_map::{Point2, SafeRegion};

pub use map_wire::scan_input;

/// Agent tuning (`[agent]` of the config file; `[scan]` is shared-map's table).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Scan → local region parameters.
    #[serde(skip)]
    pub scan: ScanConfig,
    /// Fastest the robot can drive, m/s (pose jumps beyond it are rejected).
    pub max_speed_m_s: f64,
    /// Slack on top of `max_speed × Δt` for camera noise and latency, metres.
    pub pose_jump_slack_m: f64,
    /// The robot's ranger reaches this far, metres: scans claiming a longer range are
    /// refused (an all-out-of-range scan would otherwise become a free disc that size).
    pub sensor_range_max_m: f64,
    /// Largest step of a pose or marker stamp accepted without a second stamp confirming
    /// it, seconds (a forged far-future stamp must not make every real pose stale).
    pub max_stamp_jump_s: f64,
    /// A scan's stamp may lie at most this far before the robot's latest pose estimate
    /// (a scan takes minutes) and at most `max_stamp_jump_s` after it, seconds.
    pub max_scan_age_s: f64,
    /// Refuse scans until a pose estimate of the robot has arrived (they cannot be
    /// checked against its clock before).
    pub require_pose_before_scan: bool,
    /// Counter publication period, seconds.
    pub stats_period_s: f64,
    /// A robot following a path whose remaining length has not shrunk by
    /// `stall_progress_m` for this long (robot clock) has stalled, seconds.
    pub stall_s: f64,
    /// See `stall_s`, metres.
    pub stall_progress_m: f64,
}

impl Default for AgentConfig {
    fn default() -> Self {
        Self {
            scan: ScanConfig::default(),
            max_speed_m_s: 0.5,
            pose_jump_slack_m: 0.3,
            sensor_range_max_m: 2.0,
            max_stamp_jump_s: 5.0,
            max_scan_age_s: 900.0,
            require_pose_before_scan: true,
            stats_period_s: 1.0,
            stall_s: 20.0,
            stall_progress_m: 0.05,
        }
    }
}

/// The agent's config file: `[agent]` and `[scan]`, both optional.
#[derive(Debug, Clone, Default, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentFile {
    /// `[agent]`.
    pub agent: AgentConfig,
    /// `[scan]`.
    pub scan: ScanConfig,
}

impl AgentFile {
    /// Parses a config file's text and range-checks every `[agent]` value.
    pub fn parse(text: &str) -> Result<AgentConfig, AgentConfigError> {
        let file: AgentFile = toml::from_str(text)?;
        let cfg = AgentConfig { scan: file.scan, ..file.agent };
        cfg.validate()?;
        cfg.scan.validate()?;
        Ok(cfg)
    }
}

/// A config file that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AgentConfigError {
    /// Not TOML, an unknown key, a wrong type.
    #[error(transparent)]
    Toml(#[from] toml::de::Error),
    /// A `[scan]` value outside its range.
    #[error("[scan]: {0}")]
    Scan(#[from] shared_map::scan::ScanError),
    /// A value outside its range.
    #[error("[agent] {key} = {value}: must be {expected}")]
    Range {
        /// The key.
        key: &'static str,
        /// Its value.
        value: f64,
        /// The range, in words.
        expected: &'static str,
    },
}

/// A key, its value, whether the value is in range, and the range in words.
type RangeCheck = (&'static str, f64, fn(f64) -> bool, &'static str);

impl AgentConfig {
    /// The pose-jump rule, for scans and pose estimates alike: moving `moved_m` in `dt_s`
    /// (either way in time) is more than the robot can drive, with slack for the camera.
    pub fn beyond_reach(&self, moved_m: f64, dt_s: f64) -> bool {
        moved_m > self.max_speed_m_s * dt_s.abs() + self.pose_jump_slack_m
    }

    /// Checks every value against its range (finite, and positive where zero or less
    /// cannot work).
    pub fn validate(&self) -> Result<(), AgentConfigError> {
        let checks: [RangeCheck; 8] = [
            (
                "max_scan_age_s",
                self.max_scan_age_s,
                |v| v > 0.0 && v <= 86_400.0,
                "in (0, 86400] s",
            ),
            ("max_speed_m_s", self.max_speed_m_s, |v| v > 0.0 && v <= 20.0, "in (0, 20] m/s"),
            (
                "pose_jump_slack_m",
                self.pose_jump_slack_m,
                |v| (0.0..=100.0).contains(&v),
                "in [0, 100] m",
            ),
            (
                "sensor_range_max_m",
                self.sensor_range_max_m,
                |v| v > 0.1 && v < 60.0,
                "in (0.1, 60) m",
            ),
            (
                "max_stamp_jump_s",
                self.max_stamp_jump_s,
                |v| v > 0.0 && v <= 3600.0,
                "in (0, 3600] s",
            ),
            (
                "stats_period_s",
                self.stats_period_s,
                |v| (0.05..=60.0).contains(&v),
                "in [0.05, 60] s",
            ),
            ("stall_s", self.stall_s, |v| v > 0.0 && v <= 3600.0, "in (0, 3600] s"),
            (
                "stall_progress_m",
                self.stall_progress_m,
                |v| (0.0..=10.0).contains(&v),
                "in [0, 10] m",
            ),
        ];
        for (key, value, ok, expected) in checks {
            if !(value.is_finite() && ok(value)) {
                return Err(AgentConfigError::Range { key, value, expected });
            }
        }
        Ok(())
    }
}

/// Why an input was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{reason:?}: {detail}")]
pub struct Rejection {
    /// The counted reason.
    pub reason: RejectReason,
    /// For the log line.
    pub detail: String,
}

impl Rejection {
    fn new(reason: RejectReason, detail: impl Into<String>) -> Self {
        Self { reason, detail: detail.into() }
    }
}

/// A scan turned into a local map.
#[derive(Debug, Clone)]
pub struct LocalScan {
    /// For the coordinator.
    pub wire: LocalMap,
    /// The same region in full precision, with the per-bearing points.
    pub local: LocalRegion,
}

impl LocalScan {
    /// The region.
    pub fn region(&self) -> &SafeRegion {
        &self.local.region
    }
}

/// One robot's agent.
#[derive(Debug, Clone)]
pub struct Agent {
    robot: RobotId,
    cfg: AgentConfig,
    last_pose: Option<(Timestamp, Point2)>,
    pose_clock: StampGuard,
    scan_order: SeqGuard,
    /// The latest plan from the coordinator, and whether the robot acknowledged it.
    plan: Option<TargetAssignment>,
    /// The newest plan per coordinator plan epoch (a delayed older target is refused).
    plans: PlanGuard,
    acked: bool,
    /// Per camera (each has its own clock, compared only with itself): its stamp guard and
    /// last sighting of the robot's marker. At most [`MAX_CAMERAS`], least recent dropped.
    markers: Vec<(protocol::CameraId, StampGuard, Option<Sighting>)>,
    /// Progress watch: (plan id, shortest remaining length seen, when it was seen).
    progress: Option<(u32, f32, Timestamp)>,
    /// Plan whose stall was already reported.
    stall_reported: Option<u32>,
}

/// What a robot status calls for.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StatusOutcome {
    /// The plan to send again (the robot waits without having acknowledged it).
    pub resend: Option<TargetAssignment>,
    /// The robot stalled on its path: this status, with `failure` set, asks the
    /// coordinator for a new plan (published once per plan on `agent/<robot>/status`).
    pub stalled: Option<RobotStatus>,
}

impl Agent {
    /// The agent of `robot`.
    pub fn new(robot: RobotId, cfg: AgentConfig) -> Self {
        let jump = jump_us(&cfg);
        Self {
            robot,
            cfg,
            last_pose: None,
            pose_clock: StampGuard::new(jump),
            scan_order: SeqGuard::default(),
            plan: None,
            plans: PlanGuard::default(),
            acked: false,
            markers: Vec::new(),
            progress: None,
            stall_reported: None,
        }
    }

    /// Whose agent.
    pub fn robot(&self) -> RobotId {
        self.robot
    }

    fn own(&self, robot: RobotId) -> Result<(), Rejection> {
        if robot == self.robot {
            Ok(())
        } else {
            Err(Rejection::new(
                RejectReason::IdMismatch,
                format!("message for robot {robot} at the agent of robot {}", self.robot),
            ))
        }
    }

    fn check<M: Check>(msg: &M) -> Result<(), Rejection> {
        msg.check().map_err(|e| Rejection::new(RejectReason::Invalid, e.to_string()))
    }

    /// A scan: checked, then turned into a local safe region.
    pub fn on_scan(&mut self, scan: &Scan) -> Result<LocalScan, Rejection> {
        self.own(scan.robot)?;
        Self::check(scan)?;
        let limit = self.cfg.sensor_range_max_m;
        if f64::from(scan.sensor.range_max_m) > limit + 1e-3 {
            return Err(Rejection::new(
                RejectReason::SensorMismatch,
                format!(
                    "scan claims a {} m range, the robot's ranger reaches {limit} m",
                    scan.sensor.range_max_m
                ),
            ));
        }
        // Sequence numbers only within one boot epoch; a jump waits for confirmation. The
        // order is committed only once the scan passed every check (a scan rejected for
        // another reason must not move it), a jump is remembered to be confirmed.
        if let Err(e) = self.scan_order.check(scan.boot, scan.seq) {
            let _ = self.scan_order.admit(scan.boot, scan.seq);
            return Err(order_rejection(e, "scan"));
        }
        let input = scan_input(scan);
        if self.last_pose.is_none() && self.cfg.require_pose_before_scan {
            return Err(Rejection::new(
                RejectReason::Jump,
                "no pose estimate of the robot yet: its scan cannot be checked against its clock",
            ));
        }
        if let Some((stamp, at)) = self.last_pose {
            let dt = scan.stamp.as_secs_f64() - stamp.as_secs_f64();
            // Off the robot's own clock: a forged scan (a new "boot epoch" with a far
            // stamp) must not be merged, whatever its sequence number says.
            if dt > self.cfg.max_stamp_jump_s || dt < -self.cfg.max_scan_age_s {
                return Err(Rejection::new(
                    RejectReason::Jump,
                    format!("scan stamped {dt:.1} s from the robot's latest pose estimate"),
                ));
            }
            let moved = at.distance(input.pose.position);
            if dt.abs() < 5.0 && self.cfg.beyond_reach(moved, dt) {
                return Err(Rejection::new(
                    RejectReason::PoseJump,
                    format!("scan pose {moved:.2} m from the pose estimate {dt:.1} s earlier"),
                ));
            }
        }
        let local = local_region(&input, &self.cfg.scan)
            .map_err(|e| Rejection::new(RejectReason::Invalid, e.to_string()))?;
        self.scan_order.admit(scan.boot, scan.seq).map_err(|e| order_rejection(e, "scan"))?;
        let wire = LocalMap {
            robot: self.robot,
            scan_seq: scan.seq,
            scan_boot: scan.boot,
            stamp: scan.stamp,
            pose: scan.pose,
            polygons: map_wire::region_to_wire(&local.region),
        };
        Ok(LocalScan { wire, local })
    }

    /// A pose estimate of the robot.
    pub fn on_pose(&mut self, pose: &PoseEstimate) -> Result<(), Rejection> {
        self.own(pose.robot)?;
        Self::check(pose)?;
        let p = map_wire::pose_from_wire(pose.pose).position;
        admit_position(&self.cfg, &mut self.pose_clock, &mut self.last_pose, pose.stamp, p, "pose")
    }

    /// A camera sighting of the robot's marker: checked for plausibility and for jumps
    /// against the previous sighting (camera stamps are another clock than the robot's).
    pub fn on_marker(&mut self, marker: &MarkerPose) -> Result<(), Rejection> {
        Self::check(marker)?;
        let p = map_wire::pose_from_wire(marker.pose).position;
        let i = match self.markers.iter().position(|(c, ..)| *c == marker.camera) {
            Some(i) => i,
            None => {
                if self.markers.len() >= MAX_CAMERAS {
                    self.markers.remove(0);
                }
                self.markers.push((marker.camera, StampGuard::new(jump_us(&self.cfg)), None));
                self.markers.len() - 1
            }
        };
        let (_, clock, last) = &mut self.markers[i];
        admit_position(&self.cfg, clock, last, marker.stamp, p, "marker pose")
    }

    /// A target from the coordinator: returns the path to send to the robot (`None` when it
    /// repeats the plan already being forwarded). A target older than the newest of its
    /// plan epoch (delayed or reordered on the way) is refused as stale.
    pub fn on_target(
        &mut self,
        target: TargetAssignment,
    ) -> Result<Option<TargetAssignment>, Rejection> {
        self.own(target.robot)?;
        Self::check(&target)?;
        if self
            .plan
            .as_ref()
            .is_some_and(|p| (p.plan_epoch, p.plan_id) == (target.plan_epoch, target.plan_id))
        {
            return Ok(None);
        }
        self.plans
            .admit(target.plan_epoch, target.plan_id)
            .map_err(|e| order_rejection(e, "target"))?;
        self.plan = Some(target.clone());
        self.acked = false;
        Ok(Some(target))
    }

    /// A robot status: the latest plan again while the robot waits without having
    /// acknowledged it (the path was lost on the way), and a stall report when the robot
    /// has made no progress on its path for `stall_s`.
    pub fn on_status(&mut self, status: &RobotStatus) -> Result<StatusOutcome, Rejection> {
        self.own(status.robot)?;
        Self::check(status)?;
        let mut out = StatusOutcome::default();
        if status.state == RobotState::Following
            && let Some(plan_id) = status.plan_id
        {
            let remaining = status.progress.remaining_m;
            match self.progress {
                Some((id, best, _))
                    if id == plan_id
                        && f64::from(remaining) > f64::from(best) - self.cfg.stall_progress_m =>
                {
                    let since = self.progress.map_or(status.stamp, |p| p.2);
                    let stuck_s = status.stamp.as_secs_f64() - since.as_secs_f64();
                    if stuck_s >= self.cfg.stall_s && self.stall_reported != Some(plan_id) {
                        self.stall_reported = Some(plan_id);
                        let mut report = status.clone();
                        report.failure = Some(protocol::FailureReason::Blocked);
                        out.stalled = Some(report);
                    }
                }
                _ => self.progress = Some((plan_id, remaining, status.stamp)),
            }
        } else {
            self.progress = None;
        }
        let Some(plan) = &self.plan else { return Ok(out) };
        if status.plan_id == Some(plan.plan_id) {
            self.acked = true;
        }
        if !self.acked && status.state == RobotState::WaitingForPath {
            out.resend = Some(plan.clone());
        }
        Ok(out)
    }

    /// The plan being forwarded, if any.
    pub fn plan(&self) -> Option<&TargetAssignment> {
        self.plan.as_ref()
    }
}

/// A position at a time (one clock).
type Sighting = (Timestamp, Point2);

/// Cameras an agent tracks marker sightings from.
const MAX_CAMERAS: usize = 16;

fn jump_us(cfg: &AgentConfig) -> u64 {
    Timestamp::from_secs_f64(cfg.max_stamp_jump_s.max(0.0)).micros
}

fn order_rejection(e: OutOfOrder, what: &str) -> Rejection {
    Rejection::new(e.reason(), format!("{what}: {e}"))
}

/// A position sample `p` at `stamp` of one clock: in order (see [`StampGuard`]) and at a
/// speed the robot can drive; after a long silence or a confirmed clock jump anything goes
/// (the robot may have been carried).
fn admit_position(
    cfg: &AgentConfig,
    clock: &mut StampGuard,
    last: &mut Option<(Timestamp, Point2)>,
    stamp: Timestamp,
    p: Point2,
    what: &str,
) -> Result<(), Rejection> {
    let admitted = clock.admit(stamp).map_err(|e| order_rejection(e, what))?;
    if let (Admit::Accepted, Some((last_stamp, at))) = (admitted, *last) {
        // An accepted step is at most `max_stamp_jump_s` long: always speed-checked.
        let dt = stamp.as_secs_f64() - last_stamp.as_secs_f64();
        let moved = at.distance(p);
        if cfg.beyond_reach(moved, dt) {
            return Err(Rejection::new(
                RejectReason::PoseJump,
                format!("{what} moved {moved:.2} m in {dt:.2} s"),
            ));
        }
    }
    *last = Some((stamp, p));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{PathProgress, fixtures};

    fn status(plan_id: Option<u32>, state: RobotState) -> RobotStatus {
        RobotStatus {
            robot: RobotId(2),
            stamp: Timestamp { micros: 1 },
            state,
            battery_v: 12.0,
            plan_id,
            progress: PathProgress::default(),
            failure: None,
        }
    }

    /// Scans without a pose stream first (as in process); the default refuses them.
    fn scan_first() -> AgentConfig {
        AgentConfig { require_pose_before_scan: false, ..AgentConfig::default() }
    }

    #[test]
    fn a_scan_before_any_pose_of_its_robot_is_refused_by_default() {
        let mut agent = Agent::new(RobotId(3), AgentConfig::default());
        let scan = fixtures::scan(16, 1);
        assert_eq!(agent.on_scan(&scan).map(|_| ()).unwrap_err().reason, RejectReason::Jump);
        let pose = PoseEstimate {
            robot: RobotId(3),
            stamp: scan.stamp,
            pose: scan.pose,
            ..fixtures::pose_estimate()
        };
        assert!(agent.on_pose(&pose).is_ok());
        assert!(agent.on_scan(&scan).is_ok(), "with a pose on the robot's clock it is taken");
    }

    #[test]
    fn a_scan_becomes_a_local_map() {
        let mut agent = Agent::new(RobotId(3), scan_first());
        let local = agent.on_scan(&fixtures::scan(180, 3)).unwrap_or_else(|e| panic!("{e}"));
        assert!(local.region().area() > 0.5);
        assert_eq!(local.wire.scan_seq, 42);
        let back =
            map_wire::region_from_wire(&local.wire.polygons).unwrap_or_else(|e| panic!("{e}"));
        assert!((back.area() - local.region().area()).abs() < 1e-4);
    }

    #[test]
    fn bad_scans_are_rejected_with_a_reason() {
        let mut agent = Agent::new(RobotId(3), scan_first());
        let mut nan = fixtures::scan(16, 1);
        nan.pose.y_m = f32::INFINITY;
        assert_eq!(agent.on_scan(&nan).map(|_| ()).unwrap_err().reason, RejectReason::Invalid);
        let mut other = fixtures::scan(16, 1);
        other.robot = RobotId(4);
        assert_eq!(agent.on_scan(&other).map(|_| ()).unwrap_err().reason, RejectReason::IdMismatch);
        assert!(agent.on_scan(&fixtures::scan(16, 1)).is_ok());
        assert_eq!(
            agent.on_scan(&fixtures::scan(16, 1)).map(|_| ()).unwrap_err().reason,
            RejectReason::Stale
        );
    }

    #[test]
    fn one_forged_message_never_silences_the_real_robot() {
        let mut agent = Agent::new(RobotId(3), scan_first());
        let scan = |seq: u32| Scan { seq, ..fixtures::scan(16, 1) };
        assert!(agent.on_scan(&scan(1)).is_ok());
        let forged = agent.on_scan(&scan(u32::MAX)).map(|_| ()).unwrap_err();
        assert_eq!(forged.reason, RejectReason::Jump);
        assert!(agent.on_scan(&scan(2)).is_ok(), "the real robot's next scan goes through");
        // A far-future pose stamp is held; the real stream goes on.
        let mut pose = fixtures::pose_estimate();
        pose.robot = RobotId(3);
        assert!(agent.on_pose(&pose).is_ok());
        let mut future = pose;
        future.stamp.micros += 3_600_000_000_000;
        assert_eq!(agent.on_pose(&future).unwrap_err().reason, RejectReason::Jump);
        pose.stamp.micros += 100_000;
        assert!(agent.on_pose(&pose).is_ok(), "a real pose after the forged one");
        // A "reboot" (new epoch) stamped off the robot's clock is not its scan: a forger
        // can claim any epoch and sequence, not the robot's time.
        let far = Scan { boot: 98, stamp: future.stamp, pose: pose.pose, ..scan(0) };
        assert_eq!(agent.on_scan(&far).map(|_| ()).unwrap_err().reason, RejectReason::Jump);
        // A real reboot is a new epoch on the robot's clock: its sequence restarts.
        assert!(
            agent
                .on_scan(&Scan { boot: 99, stamp: pose.stamp, pose: pose.pose, ..scan(0) })
                .is_ok()
        );
    }

    #[test]
    fn a_scan_claiming_a_longer_range_is_refused() {
        let mut agent = Agent::new(RobotId(3), scan_first());
        let mut scan = fixtures::scan(16, 1);
        scan.sensor.range_max_m = 100.0;
        for b in &mut scan.bearings {
            b.samples = vec![protocol::RangeSample::OutOfRange];
        }
        assert_eq!(
            agent.on_scan(&scan).map(|_| ()).unwrap_err().reason,
            RejectReason::SensorMismatch
        );
    }

    #[test]
    fn a_huge_heading_is_refused_not_a_hang_and_a_few_turns_are_fine() {
        // An f32 heading of 2^56 rad is off by whole turns: the scan is refused (before,
        // it was built, and had to be built without hanging).
        let mut agent = Agent::new(RobotId(3), scan_first());
        let mut scan = fixtures::scan(90, 1);
        scan.pose.heading_rad = 2f32.powi(56);
        assert_eq!(agent.on_scan(&scan).map(|_| ()).unwrap_err().reason, RejectReason::Invalid);
        // A robot that integrates its heading over a few hundred turns is still served.
        let mut agent = Agent::new(RobotId(3), scan_first());
        scan.pose.heading_rad = 2000.0;
        let local = agent.on_scan(&scan).unwrap_or_else(|e| panic!("{e}"));
        assert!(local.region().area() > 0.5);
    }

    #[test]
    fn pose_jumps_are_rejected() {
        let mut agent = Agent::new(RobotId(1), AgentConfig::default());
        let mut pose = fixtures::pose_estimate();
        assert!(agent.on_pose(&pose).is_ok());
        pose.stamp.micros += 100_000;
        pose.pose.x_m += 3.0;
        assert_eq!(agent.on_pose(&pose).unwrap_err().reason, RejectReason::PoseJump);
    }

    #[test]
    fn paths_are_resent_until_acknowledged() {
        let mut agent = Agent::new(RobotId(2), AgentConfig::default());
        let plan = fixtures::target_assignment();
        assert_eq!(agent.on_target(plan.clone()), Ok(Some(plan.clone())));
        assert_eq!(agent.on_target(plan.clone()), Ok(None), "same plan id: not forwarded twice");
        let older = TargetAssignment { plan_id: plan.plan_id - 1, ..plan.clone() };
        assert_eq!(
            agent.on_target(older).map_err(|r| r.reason),
            Err(RejectReason::Stale),
            "a delayed older target is not forwarded"
        );
        let waiting = status(None, RobotState::WaitingForPath);
        assert_eq!(agent.on_status(&waiting).map(|o| o.resend), Ok(Some(plan.clone())));
        assert_eq!(
            agent.on_status(&status(Some(5), RobotState::Following)).map(|o| o.resend),
            Ok(None)
        );
        assert_eq!(
            agent.on_status(&waiting).map(|o| o.resend),
            Ok(None),
            "acknowledged: never re-sent"
        );
    }

    #[test]
    fn a_robot_without_progress_is_reported_stalled_once() {
        let mut agent = Agent::new(RobotId(2), AgentConfig::default());
        let at = |t_s: u64, remaining_m: f32| RobotStatus {
            stamp: Timestamp { micros: t_s * 1_000_000 },
            progress: PathProgress { waypoint_index: 0, remaining_m },
            ..status(Some(5), RobotState::Following)
        };
        // Moving: no report.
        for t in 0..30 {
            let out = agent.on_status(&at(t, 10.0 - 0.2 * t as f32)).unwrap_or_default();
            assert!(out.stalled.is_none());
        }
        // Stuck at 4 m left from t = 30 s.
        let mut reports = 0;
        for t in 30..80 {
            let out = agent.on_status(&at(t, 4.0)).unwrap_or_default();
            if let Some(r) = out.stalled {
                assert!(t >= 49, "reported after {t} s");
                assert_eq!(r.failure, Some(protocol::FailureReason::Blocked));
                reports += 1;
            }
        }
        assert_eq!(reports, 1);
    }
}
