//! firmware-core on the host: kinematics, saturation, path following and the full
//! scan → wait → follow → scan cycle against an ideal body.
#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss
)]

use firmware_core::follower::{FollowCommand, FollowerConfig, PathFollower};
use firmware_core::kinematics::*;
use firmware_core::robot::{ContinuousScan, Inputs, Robot, RobotConfig, ScanMode};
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
        plan_epoch: 7,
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
    // Waiting again: a path older than plan 9 (delayed or reordered on the way) or plan 9
    // again is never driven; a later plan of the epoch is, and a new coordinator's first.
    assert_eq!(robot.state(), RobotState::WaitingForPath);
    assert!(!robot.on_path(&TargetAssignment { plan_id: 8, ..plan.clone() }), "stale path taken");
    assert!(!robot.on_path(&plan), "plan 9 taken twice");
    assert_eq!(robot.state(), RobotState::WaitingForPath);
    assert!(robot.on_path(&TargetAssignment { plan_id: 12, ..plan.clone() }));
    let reordered = TargetAssignment { plan_id: 11, ..plan.clone() };
    assert!(!robot.on_path(&reordered), "plan 11 arrived after 12 and was driven");
    assert_eq!(robot.status(Timestamp::default(), &pose, 11.7).plan_id, Some(12));
    assert!(robot.on_path(&TargetAssignment { plan_id: 1, plan_epoch: 8, ..plan.clone() }));
}

#[test]
fn a_plan_superseded_while_the_robot_scanned_is_not_driven_later() {
    let cfg = RobotConfig { bearings: 8, samples_per_bearing: 2, ..RobotConfig::default() };
    let geo = cfg.geometry;
    let mut robot = Robot::new(RobotId(4), cfg);
    robot.start();
    let (mut pose, mut now, mut pending) = (Pose2::default(), 0u64, None);
    tick(&mut robot, &mut pose, &mut now, &mut pending, &geo);
    assert_eq!(robot.state(), RobotState::Scanning);
    let plan = |plan_id| TargetAssignment {
        robot: RobotId(4),
        plan_id,
        plan_epoch: 2,
        map_version: 1,
        target: Pose2 { x_m: 0.4, y_m: 0.0, heading_rad: 0.0 },
        path: vec![Point2 { x_m: 0.4, y_m: 0.0 }],
        expected_gain_m2: 1.0,
    };
    // Plan 6 arrives while the robot scans (it cannot take it); plan 5, delayed, after.
    assert!(!robot.on_path(&plan(6)));
    while robot.state() == RobotState::Scanning {
        tick(&mut robot, &mut pose, &mut now, &mut pending, &geo);
    }
    assert!(!robot.on_path(&plan(5)), "a plan older than one already offered was taken");
    assert!(robot.on_path(&plan(6)), "the newest one, sent again, is taken");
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

/// The range to the walls of a 3 × 2 m room centred on the origin, from (0.3, −0.2), with
/// a 0.5 m deep alcove in the east wall between bearings 10° and 20°, all scaled by
/// `scale`, in millimetres.
fn room_mm(bearing_rad: f32, scale: f32) -> u16 {
    let (c, s) = (bearing_rad.cos(), bearing_rad.sin());
    let (ox, oy) = (0.3 * scale, -0.2 * scale);
    let (hw, hh) = (1.5 * scale, 1.0 * scale);
    // Distance along one axis to the wall at ±half, from o, moving at rate d.
    let to_wall = |d: f32, half: f32, o: f32| {
        if d == 0.0 { f32::MAX } else { (half.copysign(d) - o) / d }
    };
    let (tx, ty) = (to_wall(c, hw, ox), to_wall(s, hh, oy));
    let mut t = tx.min(ty);
    let deg = bearing_rad.to_degrees().rem_euclid(360.0);
    if (10.0..20.0).contains(&deg) && tx <= ty {
        t = (hw + 0.5 * scale - ox) / c;
    }
    (t * 1000.0).round() as u16
}

/// A robot in the room (scaled by `scale`) with a ranger that answers 100 ms after each
/// request, measuring at the middle of that time; returns the scan and the simulated
/// seconds it took.
fn scan_in_room(cfg: RobotConfig, scale: f32) -> (protocol::Scan, f32) {
    let geo = cfg.geometry;
    let mut robot = Robot::new(RobotId(0), cfg);
    robot.start();
    // 24°: the alcove's edges (10°, 20°) fall on bin centres (346°, 356° from the start).
    let mut pose = Pose2 { x_m: 0.3 * scale, y_m: -0.2 * scale, heading_rad: 24f32.to_radians() };
    let (dt_us, budget_us) = (10_000u64, 100_000u64);
    let mut pending: Option<(u64, f32)> = None;
    for tick in 0..100_000u64 {
        let now = tick * dt_us;
        let range = match pending {
            Some((due, asked_heading)) if due <= now => {
                pending = None;
                Some(RangeSample::Mm(room_mm(0.5 * (asked_heading + pose.heading_rad), scale)))
            }
            _ => None,
        };
        let out = robot.step(&Inputs {
            now: Timestamp { micros: now },
            pose,
            range,
            battery_adc_mv: None,
        });
        if out.request_sample && pending.is_none() {
            pending = Some((now + budget_us, pose.heading_rad));
        }
        integrate(&mut pose, &geo, out.wheels, 0.01);
        if let Some(scan) = out.scan {
            return (scan, now as f32 * 1e-6);
        }
    }
    panic!("no scan in 1000 s");
}

/// The readings a bearing at `range_m` needs (the continuous scan's default table).
fn needed(range_m: f32) -> usize {
    match range_m {
        r if r <= 0.8 => 2,
        r if r <= 0.97 => 3,
        r if r <= 1.1 => 4,
        _ => 5,
    }
}

#[test]
fn a_continuous_scan_dwells_where_the_range_needs_it_and_places_every_reading_where_it_was_taken() {
    let stop = RobotConfig::default();
    let continuous =
        RobotConfig { scan_mode: ScanMode::Continuous(ContinuousScan::default()), ..stop };
    // A small room (walls within 0.8 m): two readings per bearing are as safe as five.
    let (_, small_stop_s) = scan_in_room(stop, 0.45);
    let (small, small_s) = scan_in_room(continuous, 0.45);
    assert!(small_s <= 60.0, "continuous scan of a small room took {small_s} s");
    assert!(small_stop_s >= 4.0 * small_s, "stop {small_stop_s} s, continuous {small_s} s");
    // A 3 × 2 m room: far walls need all five readings, so the turn dwells there.
    let (slow, slow_s) = scan_in_room(stop, 1.0);
    let (fast, fast_s) = scan_in_room(continuous, 1.0);
    assert!(slow_s >= 2.0 * fast_s, "stop-and-sample {slow_s} s vs continuous {fast_s} s");
    assert_eq!(slow.bearings.len(), 180);
    for (name, scan, scale) in
        [("stop", &slow, 1.0), ("continuous", &fast, 1.0), ("continuous small", &small, 0.45)]
    {
        // Every 2° bin has readings; a bin whose readings disagreed has several bearings.
        let mut per_bin = [0usize; 180];
        for b in &scan.bearings {
            let deg = b.bearing_rad.to_degrees();
            let bin = (deg / 2.0).round();
            assert!(
                (deg - 2.0 * bin).abs() <= 1.0 + 1e-3,
                "{name}: bearing {deg}° strays from its bin"
            );
            per_bin[(bin as usize) % 180] += b.samples.len();
            // Each reading agrees with the room at the bearing it is reported at, to what
            // the room changes within 1.2° of it (a bin is 2° wide and its bearing the
            // mean of its readings': on an oblique wall that is centimetres, at an edge more).
            let at =
                |deg: f32| room_mm(scan.pose.heading_rad + b.bearing_rad + deg.to_radians(), scale);
            let want = at(0.0);
            let tol = (-12..=12).map(|d| at(d as f32 * 0.1).abs_diff(want)).max().unwrap() + 5;
            for s in &b.samples {
                let RangeSample::Mm(mm) = *s else { panic!("{name}: {s:?}") };
                assert!(
                    mm.abs_diff(want) <= tol,
                    "{name}: {mm} mm at {deg}°, room says {want} ± {tol}",
                );
            }
        }
        for (bin, &n) in per_bin.iter().enumerate() {
            let want = room_mm(scan.pose.heading_rad + (2.0 * bin as f32).to_radians(), scale);
            // One fewer where the bin's mean range is just below a step of the table.
            assert!(
                n + 1 >= needed(f32::from(want) / 1000.0),
                "{name}: bin {bin} has {n} readings at {want} mm"
            );
        }
    }
    assert_eq!(slow.bearings.len(), 180);
    // Tagged mid-measurement: in the small room the turn covers ~0.8° per reading, so a
    // reading tagged when it was asked for (or when it arrived) would sit 0.4° off. A bin's
    // mean range must match the room at its reported bearing to 0.15° of the wall's slope.
    let mut checked = 0;
    for b in small.bearings.iter().filter(|b| b.samples.len() >= 2) {
        let at = |deg: f32| {
            f32::from(room_mm(small.pose.heading_rad + b.bearing_rad + deg.to_radians(), 0.45))
        };
        let near_edge = (-12..=12).any(|d| (at(d as f32 * 0.1) - at(0.0)).abs() > 60.0);
        let slope_mm_per_deg = (at(0.1) - at(-0.1)).abs() / 0.2;
        // Not at a corner either, where the range bends and a mean is not a midpoint.
        let bent = (at(-1.2) + at(1.2) - 2.0 * at(0.0)).abs() > 4.0;
        if near_edge || bent || slope_mm_per_deg < 5.0 {
            continue;
        }
        let mean = b
            .samples
            .iter()
            .map(|s| match *s {
                RangeSample::Mm(mm) => f32::from(mm),
                _ => f32::NAN,
            })
            .sum::<f32>()
            / b.samples.len() as f32;
        let tol = slope_mm_per_deg * 0.15 + 3.0;
        assert!(
            (mean - at(0.0)).abs() <= tol,
            "bearing {}°: mean {mean} mm, room {} ± {tol}",
            b.bearing_rad.to_degrees(),
            at(0.0)
        );
        checked += 1;
    }
    assert!(checked > 40, "only {checked} bearings on sloped walls");
    // The alcove's edges (on the centres of bins 173 and 178) straddle readings taken on
    // the turn: those bins were stopped at, five readings of one surface at the nominal
    // bearing, and the turn's readings keep their own bearings (none averaged across the
    // edge, none thrown away).
    for bin in [173usize, 178] {
        let nominal = (2.0 * bin as f32).to_radians();
        let in_bin: Vec<_> = fast
            .bearings
            .iter()
            .filter(|b| (b.bearing_rad - nominal).abs() < 1.01f32.to_radians())
            .collect();
        let stopped = in_bin
            .iter()
            .find(|b| b.samples.len() == 5 && (b.bearing_rad - nominal).abs() < 0.005)
            .unwrap();
        let mm: Vec<u16> = stopped
            .samples
            .iter()
            .map(|s| match *s {
                RangeSample::Mm(mm) => mm,
                _ => 0,
            })
            .collect();
        let spread = mm.iter().max().unwrap() - mm.iter().min().unwrap();
        assert!(mm.len() == 5 && spread <= 5, "bin {bin}: {mm:?}");
        assert!(in_bin.len() >= 3, "bin {bin}: the turn's readings were dropped: {in_bin:?}");
        assert!(in_bin.iter().filter(|b| b.samples.len() == 1).count() >= 2, "{in_bin:?}");
    }
}

/// The planner keeps 4 cm of clearance beyond the robot's radius at a corner; the follower
/// must not cut corners by more than that (it switches waypoints early, so it cuts some).
#[test]
fn the_follower_cuts_corners_by_less_than_the_planners_wall_margin() {
    let cfg = FollowerConfig::default();
    let geo = OmniGeometry::default();
    let path = vec![
        Point2 { x_m: 0.6, y_m: 0.0 },
        Point2 { x_m: 0.6, y_m: 0.5 }, // 90°
        Point2 { x_m: 0.1, y_m: 0.1 }, // 141°
        Point2 { x_m: 0.5, y_m: 0.12 },
    ];
    let segment_distance = |p: (f32, f32), a: Point2, b: Point2| {
        let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
        let t = (((p.0 - a.x_m) * dx + (p.1 - a.y_m) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
        ((p.0 - a.x_m - t * dx).powi(2) + (p.1 - a.y_m - t * dy).powi(2)).sqrt()
    };
    let mut polyline = vec![Point2 { x_m: 0.0, y_m: 0.0 }];
    polyline.extend(path.iter().copied());
    let mut f = PathFollower::new(path);
    let mut pose = Pose2::default();
    let mut worst = 0.0f32;
    for _ in 0..50_000 {
        match f.step(&pose, &cfg) {
            FollowCommand::Arrived => break,
            FollowCommand::Move { vx_m_s, vy_m_s } => {
                let wheels = command(&geo, vx_m_s, vy_m_s, 0.0, pose.heading_rad);
                integrate(&mut pose, &geo, wheels, 0.01);
            }
        }
        let off = polyline
            .windows(2)
            .map(|w| segment_distance((pose.x_m, pose.y_m), w[0], w[1]))
            .fold(f32::INFINITY, f32::min);
        worst = worst.max(off);
    }
    assert_eq!(f.step(&pose, &cfg), FollowCommand::Arrived);
    assert!(worst <= 0.025, "left the path by {worst} m at a corner");
}
