//! The robot state machine (seed §3):
//!
//! ```text
//! Init ──start──▶ Scanning ──all bearings sampled──▶ WaitingForPath ──path──▶ Following
//!                    ▲                                                          │
//!                    └───────────────────────── arrived ────────────────────────┘
//!
//! any state ──low battery, or fail()──▶ Failed (motors off, reported, until reboot)
//! ```
//!
//! *Scanning* turns on the spot (position control off while turning: only ω is
//! commanded) and samples every bearing, stop-and-sample as the seed did or in one
//! continuous turn ([`ScanMode`], see [`crate::scan`]); then it emits one [`Scan`]. *Following* runs
//! the [`PathFollower`]. Paths are idempotent per plan id (the MQTT link re-sends the latest
//! command until acknowledged), so a repeated path changes nothing. Pause holds still in
//! any state; resume continues where it stopped.
//!
//! [`Robot::step`] is a pure function of the state and the inputs of one control tick:
//! the time, the pose estimate, at most one new range sample and the battery reading
//! (fed to a [`BatteryMonitor`]; a low pack stops the robot for good and its status says
//! [`FailureReason::LowBattery`]).

use crate::battery::{BatteryConfig, BatteryMonitor, BatteryState};
use crate::follower::{FollowCommand, FollowerConfig, PathFollower};
use crate::kinematics::{OmniGeometry, WheelSpeeds, command};
pub use crate::scan::{ContinuousScan, ScanMode};
use crate::scan::{ScanInProgress, ScanStep};
use protocol::source::PlanGuard;
use protocol::{
    FailureReason, PathProgress, Pose2, RangeSample, RobotId, RobotState, RobotStatus, Scan,
    SensorParams, TargetAssignment, Timestamp,
};

/// Robot parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotConfig {
    /// Bearings per scan (evenly spaced).
    pub bearings: u16,
    /// Samples per bearing when stopped (the seed averages 5).
    pub samples_per_bearing: u8,
    /// Stop-and-sample or one continuous turn.
    pub scan_mode: ScanMode,
    /// The ranger's time per reading (its timing budget plus overhead), seconds: the
    /// continuous turn's rate starts from it and follows what is measured.
    pub ranger_period_s: f32,
    /// Turn rate per radian of heading error, 1/s.
    pub turn_gain_per_s: f32,
    /// Largest turn rate, rad/s.
    pub max_turn_rad_s: f32,
    /// Aligned with a bearing when closer than this, radians.
    pub heading_tolerance_rad: f32,
    /// Path following.
    pub follower: FollowerConfig,
    /// Wheels.
    pub geometry: OmniGeometry,
    /// The ranger's limits (copied into every scan).
    pub sensor: SensorParams,
    /// Battery monitoring.
    pub battery: BatteryConfig,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            bearings: 180,
            samples_per_bearing: 5,
            scan_mode: ScanMode::StopAndSample,
            ranger_period_s: 0.1,
            turn_gain_per_s: 3.0,
            max_turn_rad_s: 1.5,
            heading_tolerance_rad: 0.005,
            follower: FollowerConfig::default(),
            geometry: OmniGeometry::default(),
            sensor: SensorParams { range_min_m: 0.03, range_max_m: 2.0 },
            battery: BatteryConfig::default(),
        }
    }
}

impl RobotConfig {
    /// The same settings with the ones the robot cannot work with brought into range:
    /// 1–720 bearings, 1–20 readings per bearing, and positive, finite rates, gains,
    /// tolerances and ranger period (the defaults' values replace the others).
    pub fn sanitized(self) -> Self {
        let d = Self::default();
        let positive = |v: f32, default: f32| if crate::trig::positive(v) { v } else { default };
        Self {
            bearings: self.bearings.clamp(1, 720),
            samples_per_bearing: self.samples_per_bearing.clamp(1, 20),
            ranger_period_s: positive(self.ranger_period_s, d.ranger_period_s),
            turn_gain_per_s: positive(self.turn_gain_per_s, d.turn_gain_per_s),
            max_turn_rad_s: positive(self.max_turn_rad_s, d.max_turn_rad_s),
            heading_tolerance_rad: positive(self.heading_tolerance_rad, d.heading_tolerance_rad),
            ..self
        }
    }
}

/// One control tick's inputs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Inputs {
    /// Time now (robot clock, or the simulator's).
    pub now: Timestamp,
    /// Pose estimate.
    pub pose: Pose2,
    /// A range sample that arrived since the last tick (answering `request_sample`).
    pub range: Option<RangeSample>,
    /// The battery divider's ADC reading, millivolts, when one was taken this tick (the
    /// simulator has no battery and passes `None`).
    pub battery_adc_mv: Option<u16>,
}

/// One control tick's outputs.
#[derive(Debug, Clone, PartialEq)]
pub struct Outputs {
    /// Wheel speed set-points (saturated).
    pub wheels: WheelSpeeds,
    /// Ask the ranger for a sample (the robot is aligned and still).
    pub request_sample: bool,
    /// A scan that just completed.
    pub scan: Option<Scan>,
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Init,
    Scanning(ScanInProgress),
    WaitingForPath,
    Following(PathFollower),
    Failed(FailureReason),
}

/// The robot.
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    id: RobotId,
    cfg: RobotConfig,
    phase: Phase,
    paused: bool,
    scan_seq: u32,
    boot: u32,
    plan_id: Option<u32>,
    /// The newest plan per coordinator plan epoch: older, repeated or reordered paths are
    /// never driven.
    plans: PlanGuard,
    /// The newest plan offered while the robot could not take one (scanning): a plan
    /// older than it, of its epoch, is stale even though the robot never drove it.
    newest_offered: Option<(u32, u32)>,
    battery: BatteryMonitor,
    last_battery_at: Option<Timestamp>,
}

impl Robot {
    /// A robot in `Init`.
    ///
    /// Settings the robot cannot work with are brought into range (see
    /// [`RobotConfig::sanitized`]).
    pub fn new(id: RobotId, cfg: RobotConfig) -> Self {
        let cfg = cfg.sanitized();
        Self {
            id,
            cfg,
            phase: Phase::Init,
            paused: false,
            scan_seq: 0,
            boot: 0,
            plan_id: None,
            plans: PlanGuard::default(),
            newest_offered: None,
            battery: BatteryMonitor::new(cfg.battery),
            last_battery_at: None,
        }
    }

    /// The same robot with boot epoch `boot` (drawn from the hardware RNG at power-up on
    /// the ESP32): scans carry it, and receivers compare sequence numbers only within one
    /// epoch, so a reboot's `seq = 0` is a restart, not a stale scan.
    pub fn with_boot(mut self, boot: u32) -> Self {
        self.boot = boot;
        self
    }

    /// Which robot this is.
    pub fn id(&self) -> RobotId {
        self.id
    }

    /// The state as the protocol names it.
    pub fn state(&self) -> RobotState {
        if matches!(self.phase, Phase::Failed(_)) {
            return RobotState::Failed;
        }
        if self.paused {
            return RobotState::Paused;
        }
        match self.phase {
            Phase::Init => RobotState::Init,
            Phase::Scanning(_) => RobotState::Scanning,
            Phase::WaitingForPath => RobotState::WaitingForPath,
            Phase::Following(_) => RobotState::Following,
            Phase::Failed(_) => RobotState::Failed,
        }
    }

    /// Leaves `Init` and starts the first scan (after calibration on hardware).
    pub fn start(&mut self) {
        if self.phase == Phase::Init {
            self.phase = Phase::Scanning(ScanInProgress::new(&self.cfg));
        }
    }

    /// Holds still until [`resume`](Self::resume).
    pub fn pause(&mut self) {
        self.paused = true;
    }

    /// Continues after [`pause`](Self::pause).
    pub fn resume(&mut self) {
        self.paused = false;
    }

    /// Stops for good (motors off, paths refused) and reports `reason` in every status
    /// from now on. The first failure is kept.
    pub fn fail(&mut self, reason: FailureReason) {
        if !matches!(self.phase, Phase::Failed(_)) {
            self.phase = Phase::Failed(reason);
        }
    }

    /// The battery monitor (voltage, state, implausible readings).
    pub fn battery(&self) -> &BatteryMonitor {
        &self.battery
    }

    /// Takes a path. Accepted when it is for this robot, newer than every plan of its
    /// coordinator's epoch taken so far (a delayed, reordered or repeated path is not; see
    /// [`PlanGuard`]), and the robot is waiting for a path (or following an older plan).
    /// Returns whether it was accepted.
    pub fn on_path(&mut self, t: &TargetAssignment) -> bool {
        if t.robot != self.id {
            return false;
        }
        let offered = (t.plan_epoch, t.plan_id);
        if self.newest_offered.is_some_and(|(e, id)| e == offered.0 && offered.1 < id) {
            return false;
        }
        if !matches!(self.phase, Phase::WaitingForPath | Phase::Following(_)) {
            if self.newest_offered.is_none_or(|(e, id)| e != offered.0 || offered.1 > id) {
                self.newest_offered = Some(offered);
            }
            return false;
        }
        let taken = self.plans.admit(t.plan_epoch, t.plan_id).is_ok();
        if taken {
            self.plan_id = Some(t.plan_id);
            self.phase = Phase::Following(PathFollower::new(t.path.clone()));
        }
        taken
    }

    /// A status message for `now`.
    /// `battery_v` is reported when the monitor has no reading yet (the simulator's robots).
    pub fn status(&self, now: Timestamp, pose: &Pose2, battery_v: f32) -> RobotStatus {
        let progress = match &self.phase {
            Phase::Following(f) => PathProgress {
                waypoint_index: u16::try_from(f.waypoint_index()).unwrap_or(u16::MAX),
                remaining_m: f.remaining_m(pose),
            },
            _ => PathProgress::default(),
        };
        RobotStatus {
            robot: self.id,
            stamp: now,
            state: self.state(),
            battery_v: if self.battery.voltage_v().is_finite() {
                self.battery.voltage_v()
            } else {
                battery_v
            },
            plan_id: self.plan_id,
            progress,
            failure: match &self.phase {
                Phase::Failed(reason) => Some(reason.clone()),
                _ => None,
            },
        }
    }

    fn still() -> Outputs {
        Outputs { wheels: WheelSpeeds::default(), request_sample: false, scan: None }
    }

    /// One control tick.
    pub fn step(&mut self, inp: &Inputs) -> Outputs {
        // The battery's time step runs from its own last reading, not from the last tick:
        // the ESP32 reads it every few ticks.
        if let Some(mv) = inp.battery_adc_mv {
            let dt_s = self
                .last_battery_at
                .map_or(0.0, |t| inp.now.micros.saturating_sub(t.micros) as f32 * 1e-6);
            self.last_battery_at = Some(inp.now);
            if self.battery.update_adc_mv(mv, dt_s) == BatteryState::Low {
                self.fail(FailureReason::LowBattery);
            }
        }
        if self.paused {
            return Self::still();
        }
        let cfg = self.cfg;
        match &mut self.phase {
            Phase::Init | Phase::WaitingForPath | Phase::Failed(_) => Self::still(),
            Phase::Following(follower) => match follower.step(&inp.pose, &cfg.follower) {
                FollowCommand::Move { vx_m_s, vy_m_s } => Outputs {
                    wheels: command(&cfg.geometry, vx_m_s, vy_m_s, 0.0, inp.pose.heading_rad),
                    request_sample: false,
                    scan: None,
                },
                FollowCommand::Arrived => {
                    self.phase = Phase::Scanning(ScanInProgress::new(&cfg));
                    Self::still()
                }
            },
            Phase::Scanning(scan) => match scan.step(&cfg, inp) {
                ScanStep::Drive { wheels, request_sample } => {
                    Outputs { wheels, request_sample, scan: None }
                }
                ScanStep::Failed(why) => {
                    self.fail(FailureReason::Other(why.into()));
                    Self::still()
                }
                ScanStep::Done { stamp, pose, bearings } => {
                    let scan = Scan {
                        robot: self.id,
                        seq: self.scan_seq,
                        boot: self.boot,
                        stamp,
                        pose,
                        sensor: cfg.sensor,
                        bearings,
                    };
                    self.scan_seq += 1;
                    self.phase = Phase::WaitingForPath;
                    Outputs {
                        wheels: WheelSpeeds::default(),
                        request_sample: false,
                        scan: Some(scan),
                    }
                }
            },
        }
    }
}
