//! Deterministic example messages, one per kind. Used by the golden-bytes tests, the codec
//! benchmark and other crates' tests; they are data, not defaults.

use crate::ids::{CameraId, MarkerId, RobotId, RunName};
use crate::msg::*;
use alloc::string::String;
use alloc::vec;
use alloc::vec::Vec;

/// A scan of `bearings` evenly spaced bearings × `samples` samples each, of a wall pattern
/// with some out-of-range gaps and one fault, without any randomness.
pub fn scan(bearings: u16, samples: u8) -> Scan {
    let step = core::f32::consts::TAU / f32::from(bearings.max(1));
    let bearings = (0..bearings)
        .map(|i| BearingSamples {
            bearing_rad: f32::from(i) * step,
            samples: (0..samples)
                .map(|s| match (i % 45, s) {
                    (40..=44, _) => RangeSample::OutOfRange,
                    (7, 0) => RangeSample::Fault,
                    (k, s) => RangeSample::Mm(800 + 13 * k + 3 * u16::from(s)),
                })
                .collect(),
        })
        .collect();
    Scan {
        robot: RobotId(3),
        seq: 42,
        boot: 0x5eed,
        stamp: Timestamp { micros: 12_345_678 },
        pose: Pose2 { x_m: 1.25, y_m: -0.5, heading_rad: 0.75 },
        sensor: SensorParams { range_min_m: 0.03, range_max_m: 2.0 },
        bearings,
    }
}

fn square_ring() -> MapRing {
    MapRing {
        vertices: vec![
            Point2 { x_m: 0.0, y_m: 0.0 },
            Point2 { x_m: 2.0, y_m: 0.0 },
            Point2 { x_m: 2.0, y_m: 1.5 },
            Point2 { x_m: 0.0, y_m: 1.5 },
        ],
        labels: vec![
            EdgeLabel::Solid { observations: 3, sigma_mm: 15 },
            EdgeLabel::Free,
            EdgeLabel::Solid { observations: 1, sigma_mm: 5 },
            EdgeLabel::Free,
        ],
    }
}

fn hole_ring() -> MapRing {
    MapRing {
        vertices: vec![
            Point2 { x_m: 0.5, y_m: 0.5 },
            Point2 { x_m: 0.5, y_m: 1.0 },
            Point2 { x_m: 1.0, y_m: 0.5 },
        ],
        labels: vec![EdgeLabel::Solid { observations: 2, sigma_mm: 10 }; 3],
    }
}

/// A pose estimate.
pub fn pose_estimate() -> PoseEstimate {
    PoseEstimate {
        robot: RobotId(1),
        stamp: Timestamp { micros: 1_000 },
        pose: Pose2 { x_m: 0.5, y_m: 0.25, heading_rad: -1.0 },
        covariance: PoseCovariance([1e-4, 0.0, 0.0, 1e-4, 0.0, 1e-3]),
        source: PoseSource::Fused,
    }
}

/// A local map with one square polygon and a triangular hole.
pub fn local_map() -> LocalMap {
    LocalMap {
        robot: RobotId(2),
        scan_seq: 7,
        scan_boot: 0x5eed,
        stamp: Timestamp { micros: 2_000 },
        pose: Pose2 { x_m: 1.0, y_m: 0.75, heading_rad: 0.0 },
        polygons: vec![MapPolygon { outer: square_ring(), holes: vec![hole_ring()] }],
    }
}

/// A global map.
pub fn global_map() -> GlobalMap {
    GlobalMap {
        version: 9,
        origin: 0x0123_4567_89ab_cdef,
        stamp: Timestamp { micros: 3_000 },
        polygons: vec![MapPolygon { outer: square_ring(), holes: vec![hole_ring()] }],
        area_m2: 2.875,
        free_edge_m: 3.5,
    }
}

/// The delta from [`global_map`] (version 9) to version 10, whose square has one corner
/// moved (so its ring is two copied runs around one new vertex).
pub fn map_delta() -> crate::map_delta::MapDelta {
    let base = global_map();
    let mut next = base.clone();
    next.version = 10;
    next.stamp = Timestamp { micros: 4_000 };
    next.polygons[0].outer.vertices[2] = Point2 { x_m: 2.5, y_m: 1.5 };
    next.area_m2 = 3.25;
    crate::map_delta::MapDelta::between(base.version, &base.polygons, &next)
}

/// One part of a message sent in parts.
pub fn message_part() -> crate::codec::MessagePart {
    crate::codec::MessagePart {
        id: 9,
        total_len: 3_000_000,
        offset: 1_048_576,
        bytes: vec![1, 2, 3],
    }
}

/// A target assignment with a two-waypoint path.
pub fn target_assignment() -> TargetAssignment {
    TargetAssignment {
        robot: RobotId(2),
        plan_id: 5,
        plan_epoch: 3,
        map_version: 9,
        target: Pose2 { x_m: 1.5, y_m: 1.0, heading_rad: 0.0 },
        path: vec![Point2 { x_m: 1.0, y_m: 0.75 }, Point2 { x_m: 1.5, y_m: 1.0 }],
        expected_gain_m2: 1.25,
    }
}

/// A status after a failed plan.
pub fn robot_status() -> RobotStatus {
    RobotStatus {
        robot: RobotId(2),
        stamp: Timestamp { micros: 4_000 },
        state: RobotState::Failed,
        battery_v: 11.5,
        plan_id: Some(5),
        progress: PathProgress { waypoint_index: 1, remaining_m: 0.5 },
        failure: Some(FailureReason::Other(String::from("wheel 2 stalled"))),
    }
}

/// Telemetry.
pub fn telemetry() -> Telemetry {
    Telemetry {
        robot: RobotId(2),
        stamp: Timestamp { micros: 5_000 },
        wheel_speed_rad_s: [1.0, -0.5, 0.25],
        motor_duty: [0.5, -0.25, 0.125],
        battery_v: 11.75,
        rssi_dbm: -61,
        loop_overruns: 0,
    }
}

/// A marker pose.
pub fn marker_pose() -> MarkerPose {
    MarkerPose {
        camera: CameraId(0),
        marker: MarkerId(17),
        stamp: Timestamp { micros: 6_000 },
        pose: Pose2 { x_m: 0.75, y_m: 0.5, heading_rad: 1.5 },
        covariance: PoseCovariance([4e-6, 0.0, 0.0, 4e-6, 0.0, 1e-4]),
        reprojection_error_px: 0.375,
    }
}

/// Every `Control` variant.
pub fn controls() -> Vec<Control> {
    let name = RunName::new("lab-run_1").unwrap_or_else(|_| unreachable!("valid literal"));
    vec![Control::Reset, Control::Pause, Control::Resume, Control::StartRun { name }]
}

/// Coordinator counters with two rejection reasons and one plan.
pub fn node_stats() -> NodeStats {
    NodeStats {
        node: NodeRole::Coordinator,
        stamp: Timestamp { micros: 7_000 },
        processed_until: Timestamp { micros: 6_500 },
        map_version: 9,
        accepted: 120,
        bytes_in: 48_000,
        published: 30,
        bytes_out: 9_000,
        rejected: vec![
            RejectCount { reason: RejectReason::Undecodable, count: 2 },
            RejectCount { reason: RejectReason::PoseJump, count: 1 },
        ],
        exploration: ExplorationState::Running,
        last_plans: vec![PlanRef { robot: RobotId(2), plan_id: 5 }],
        decision_ms_p50: 4.5,
        decision_ms_p95: 12.25,
    }
}

/// A simulated robot's announcement.
pub fn node_info() -> NodeInfo {
    NodeInfo {
        node: NodeRole::Robot(RobotId(2)),
        run_id: 0x0123_4567_89ab_cdef,
        world: String::from("two-rooms"),
        sensor: SensorParams { range_min_m: 0.03, range_max_m: 2.0 },
        robot_radius_m: 0.08,
        map_version: 0,
        map_area_m2: 0.0,
        exploration: ExplorationState::Running,
    }
}
