//! firmware-core on the host: kinematics, saturation, path following and the full
//! scan → wait → follow → scan cycle against an ideal body.
#![allow(clippy::unwrap_used, clippy::float_cmp)]

use firmware_core::follower::{FollowCommand, FollowerConfig, PathFollower};
use firmware_core::kinematics::*;
use firmware_core::robot::{Inputs, Robot, RobotConfig};
use protocol::{Point2, Pose2, RangeSample, RobotId, RobotState, TargetAssignment, Timestamp};

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn wheel_speeds_and_body_velocity_round_trip() {
    let geo = OmniGeometry::default();
    for &(vx, vy, w) in &[(0.1, 0.0, 0.0), (0.0, -0.12, 0.0), (0.0, 0.0, 1.0), (0.05, 0.07, -0.4)] {
        let v = BodyVelocity { vx_m_s: vx, vy_m_s: vy, omega_rad_s: w };
        let back = wheels_to_body(&geo, body_to_wheels(&geo, v));
        assert!(
            close(back.vx_m_s, vx, 1e-6)
                && close(back.vy_m_s, vy, 1e-6)
                && close(back.omega_rad_s, w, 1e-5),
            "{v:?} -> {back:?}"
        );
    }
    // Pure rotation turns all wheels equally; pure forward motion leaves wheel 1 doing the most.
    let spin = body_to_wheels(&geo, BodyVelocity { omega_rad_s: 1.0, ..Default::default() });
    assert!(close(spin.0[0], spin.0[1], 1e-6) && close(spin.0[1], spin.0[2], 1e-6));
    // Global ↔ body frames.
    let b = global_to_body(0.0, 0.1, 0.0, core::f32::consts::FRAC_PI_2);
    assert!(
        close(b.vx_m_s, 0.1, 1e-6) && close(b.vy_m_s, 0.0, 1e-6),
        "north is forward when facing north: {b:?}"
    );
    let (gx, gy, _) = body_to_global(b, core::f32::consts::FRAC_PI_2);
    assert!(close(gx, 0.0, 1e-6) && close(gy, 0.1, 1e-6));
}

#[test]
fn saturation_scales_all_wheels_and_keeps_the_direction() {
    let geo = OmniGeometry::default();
    let v = BodyVelocity { vx_m_s: 0.6, vy_m_s: 0.3, omega_rad_s: 0.5 };
    let raw = body_to_wheels(&geo, v);
    let (sat, k) = saturate(raw, geo.max_wheel_speed_rad_s);
    assert!(k < 1.0);
    assert!(sat.0.iter().all(|u| u.abs() <= geo.max_wheel_speed_rad_s + 1e-5));
    assert!(sat.0.iter().any(|u| close(u.abs(), geo.max_wheel_speed_rad_s, 1e-4)));
    let slow = wheels_to_body(&geo, sat);
    // Same direction of travel and the same turn-to-travel ratio: only slower.
    assert!(close(slow.vx_m_s / slow.vy_m_s, v.vx_m_s / v.vy_m_s, 1e-4));
    assert!(close(slow.omega_rad_s / slow.vx_m_s, v.omega_rad_s / v.vx_m_s, 1e-4));
    let (same, one) =
        saturate(body_to_wheels(&geo, BodyVelocity { vx_m_s: 0.01, ..Default::default() }), 10.0);
    assert_eq!(one, 1.0);
    assert!(same.0[0] > 0.0);
}

/// Integrates an ideal omni body: wheel speeds → body velocity → pose.
fn integrate(pose: &mut Pose2, geo: &OmniGeometry, w: WheelSpeeds, dt: f32) {
    let (vx, vy, omega) = body_to_global(wheels_to_body(geo, w), pose.heading_rad);
    pose.x_m += vx * dt;
    pose.y_m += vy * dt;
    pose.heading_rad += omega * dt;
}

#[test]
fn the_follower_reaches_the_end_through_every_waypoint() {
    let cfg = FollowerConfig::default();
    let geo = OmniGeometry::default();
    let path = vec![
        Point2 { x_m: 0.5, y_m: 0.0 },
        Point2 { x_m: 0.5, y_m: 0.4 },
        Point2 { x_m: -0.2, y_m: 0.4 },
    ];
    let mut f = PathFollower::new(path.clone());
    let mut pose = Pose2 { x_m: 0.0, y_m: 0.0, heading_rad: 0.3 };
    let mut nearest = [f32::INFINITY; 3];
    let dt = 0.01;
    for _ in 0..20_000 {
        match f.step(&pose, &cfg) {
            FollowCommand::Arrived => break,
            FollowCommand::Move { vx_m_s, vy_m_s } => {
                assert!((vx_m_s * vx_m_s + vy_m_s * vy_m_s).sqrt() <= cfg.max_speed_m_s + 1e-5);
                let wheels = command(&geo, vx_m_s, vy_m_s, 0.0, pose.heading_rad);
                integrate(&mut pose, &geo, wheels, dt);
            }
        }
        for (n, w) in nearest.iter_mut().zip(&path) {
            *n = n.min(((pose.x_m - w.x_m).powi(2) + (pose.y_m - w.y_m).powi(2)).sqrt());
        }
    }
    assert_eq!(f.step(&pose, &cfg), FollowCommand::Arrived);
    assert!(nearest[0] < cfg.switch_radius_m && nearest[1] < cfg.switch_radius_m, "{nearest:?}");
    assert!(nearest[2] < cfg.arrive_radius_m);
    assert!(close(pose.heading_rad, 0.3, 1e-3), "heading is held while moving");
    assert!(f.remaining_m(&pose) < cfg.arrive_radius_m);
}

/// Runs the robot against an ideal body and a ranger that answers every request.
fn tick(
    robot: &mut Robot,
    pose: &mut Pose2,
    now_us: &mut u64,
    pending: &mut Option<RangeSample>,
    geo: &OmniGeometry,
) -> Option<protocol::Scan> {
    let out = robot.step(&Inputs {
        now: Timestamp { micros: *now_us },
        pose: *pose,
        range: pending.take(),
        battery_adc_mv: None,
    });
    if out.request_sample {
        *pending = Some(RangeSample::Mm(1000 + (*now_us / 1000 % 7) as u16));
    }
    integrate(pose, geo, out.wheels, 0.01);
    *now_us += 10_000;
    out.scan
}

#[test]
fn the_robot_scans_waits_follows_and_scans_again() {
    let cfg = RobotConfig { bearings: 12, samples_per_bearing: 3, ..RobotConfig::default() };
    let geo = cfg.geometry;
    let mut robot = Robot::new(RobotId(4), cfg);
    let (mut pose, mut now, mut pending) =
        (Pose2 { x_m: 1.0, y_m: 1.0, heading_rad: 0.2 }, 0u64, None);
    assert_eq!(robot.state(), RobotState::Init);
    assert!(
        tick(&mut robot, &mut pose, &mut now, &mut pending, &geo).is_none(),
        "nothing happens before start"
    );
    robot.start();
    let start = pose;
    let mut scan = None;
    for _ in 0..100_000 {
        if let Some(s) = tick(&mut robot, &mut pose, &mut now, &mut pending, &geo) {
            scan = Some(s);
            break;
        }
        assert!(
            close(pose.x_m, start.x_m, 1e-4) && close(pose.y_m, start.y_m, 1e-4),
            "turns on the spot"
        );
    }
    let scan = scan.expect("a scan completes");
    assert_eq!((scan.robot, scan.seq), (RobotId(4), 0));
    assert_eq!(scan.bearings.len(), 12);
    assert!(scan.bearings.iter().all(|b| b.samples.len() == 3));
    assert!(
        scan.bearings.windows(2).all(|w| w[1].bearing_rad > w[0].bearing_rad),
        "bearings counter-clockwise"
    );
    assert!(close(scan.pose.heading_rad, 0.2, 1e-6));
    assert_eq!(robot.state(), RobotState::WaitingForPath);

    let plan = TargetAssignment {
        robot: RobotId(4),
        plan_id: 9,
        map_version: 1,
        target: Pose2 { x_m: 1.4, y_m: 1.2, heading_rad: 0.0 },
        path: vec![Point2 { x_m: 1.2, y_m: 1.0 }, Point2 { x_m: 1.4, y_m: 1.2 }],
        expected_gain_m2: 1.0,
    };
    let other = TargetAssignment { robot: RobotId(5), ..plan.clone() };
    assert!(!robot.on_path(&other), "a path for another robot is ignored");
    assert!(robot.on_path(&plan));
    assert_eq!(robot.state(), RobotState::Following);
    assert!(!robot.on_path(&plan), "the same plan id again changes nothing");
    let mut second = None;
    for _ in 0..200_000 {
        if let Some(s) = tick(&mut robot, &mut pose, &mut now, &mut pending, &geo) {
            second = Some(s);
            break;
        }
    }
    let second = second.expect("arrival starts the next scan");
    assert_eq!(second.seq, 1);
    assert!(
        close(second.pose.x_m, 1.4, 0.03) && close(second.pose.y_m, 1.2, 0.03),
        "{:?}",
        second.pose
    );
    assert_eq!(robot.status(Timestamp::default(), &pose, 11.7).plan_id, Some(9));
}

#[test]
fn pause_holds_still_and_resume_continues() {
    let cfg = RobotConfig { bearings: 8, samples_per_bearing: 2, ..RobotConfig::default() };
    let geo = cfg.geometry;
    let mut robot = Robot::new(RobotId(1), cfg);
    robot.start();
    let (mut pose, mut now, mut pending) = (Pose2::default(), 0u64, None);
    for _ in 0..50 {
        tick(&mut robot, &mut pose, &mut now, &mut pending, &geo);
    }
    robot.pause();
    assert_eq!(robot.state(), RobotState::Paused);
    let held = pose;
    for _ in 0..50 {
        tick(&mut robot, &mut pose, &mut now, &mut pending, &geo);
    }
    assert_eq!(pose, held);
    robot.resume();
    let mut done = false;
    for _ in 0..100_000 {
        if tick(&mut robot, &mut pose, &mut now, &mut pending, &geo).is_some() {
            done = true;
            break;
        }
    }
    assert!(done);
}
