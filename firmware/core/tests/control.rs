//! firmware-core's control stack on simulated sensors and motors with known noise:
//! wheel PID and anti-windup, both Kalman filters, the IMU calibrations, low battery.
//!
//! The PID, both filters and the ellipse fit also run a deliberately wrong variant (no
//! anti-windup, no integrator, an overconfident filter, an uncorrected magnetometer) and
//! show that it fails the same check, so those thresholds are not ones anything passes.
#![allow(
    clippy::unwrap_used,
    clippy::float_cmp,
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation
)]

use firmware_core::battery::BatteryState;
use firmware_core::calibration::{CalibrationError, MagCalibration, RestCalibration};
use firmware_core::kalman::{
    Correction, HeadingFilter, HeadingNoise, PositionFilter, PositionNoise, REGATE_AFTER,
};
use firmware_core::kinematics::wheels_to_body;
use firmware_core::motor::{DriveController, InverseLut, PidGains};
use firmware_core::robot::{Inputs, Robot, RobotConfig};
use protocol::{
    FailureReason, Point2, Pose2, RangeSample, RobotId, RobotState, TargetAssignment, Timestamp,
};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

/// Normal samples (Box–Muller) from a seeded generator.
struct Noise(StdRng);

impl Noise {
    fn new(seed: u64) -> Self {
        Self(StdRng::seed_from_u64(seed))
    }

    fn gauss(&mut self, sigma: f64) -> f32 {
        let u1: f64 = self.0.random::<f64>().max(1e-300);
        let u2: f64 = self.0.random();
        (sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
    }
}

fn wrap(a: f32) -> f32 {
    let mut a = a % std::f32::consts::TAU;
    if a > std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    } else if a <= -std::f32::consts::PI {
        a += std::f32::consts::TAU;
    }
    a
}

// ---------------------------------------------------------------------------------------
// Wheel PID

/// One wheel as the seed identified it (Hammerstein–Wiener): the true duty → speed curve
/// (not quite the table the controller has: a sweep is never exact), a 60 ms first-order
/// lag, a load that takes speed away, encoder noise.
struct Motor {
    speed_rad_s: f32,
}

const TAU_S: f32 = 0.06;
const DT_S: f32 = 0.005;

fn true_speed_at(duty: f32) -> f32 {
    // 5 % weaker than the table in the middle, a slightly wider dead zone.
    let lut = InverseLut::ga12_n20();
    let d = duty.abs();
    let s = if d < 0.13 {
        0.0
    } else {
        lut.speed_at(d) * (1.0 - 0.05 * (1.0 - (2.0 * d - 1.0).powi(2)))
    };
    s.copysign(duty)
}

impl Motor {
    fn step(&mut self, duty: f32, load_rad_s: f32) {
        let drive = true_speed_at(duty) - load_rad_s.copysign(self.speed_rad_s);
        self.speed_rad_s += (drive - self.speed_rad_s) * DT_S / TAU_S;
    }
}

struct Response {
    /// Wheel speed per tick, wheels 1..3.
    speeds: Vec<[f32; 3]>,
}

impl Response {
    /// Largest overshoot of wheel `w` above `set` after tick `from`, relative to |set|.
    fn overshoot(&self, w: usize, set: f32, from: usize) -> f32 {
        let peak = self.speeds[from..].iter().map(|s| s[w] * set.signum()).fold(f32::MIN, f32::max);
        ((peak - set.abs()) / set.abs()).max(0.0)
    }

    /// The first tick after `from` from which wheel `w` stays within `band` (relative) of `set`.
    fn settled_at(&self, w: usize, set: f32, from: usize, band: f32) -> Option<usize> {
        let ok = |s: &[f32; 3]| (s[w] - set).abs() <= band * set.abs();
        let last_bad = self.speeds[from..].iter().rposition(|s| !ok(s));
        match last_bad {
            None => Some(from),
            Some(i) if from + i + 1 < self.speeds.len() => Some(from + i + 1),
            Some(_) => None,
        }
    }
}

/// Runs the three motors under `gains` for `ticks`, set-points and wheel-1 load per tick.
fn run_drive(
    gains: PidGains,
    ticks: usize,
    set: impl Fn(usize) -> [f32; 3],
    load_on_wheel_1: impl Fn(usize) -> f32,
) -> Response {
    let mut drive = DriveController::new(gains, InverseLut::ga12_n20());
    let mut motors =
        [Motor { speed_rad_s: 0.0 }, Motor { speed_rad_s: 0.0 }, Motor { speed_rad_s: 0.0 }];
    let mut noise = Noise::new(7);
    let mut speeds = Vec::with_capacity(ticks);
    for t in 0..ticks {
        let measured = [0, 1, 2].map(|i| motors[i].speed_rad_s + noise.gauss(0.03));
        let duty = drive.step(set(t), measured, DT_S);
        for (i, m) in motors.iter_mut().enumerate() {
            m.step(duty[i], if i == 0 { load_on_wheel_1(t) } else { 0.0 });
        }
        speeds.push([0, 1, 2].map(|i| motors[i].speed_rad_s));
    }
    Response { speeds }
}

#[test]
fn wheel_pid_step_response_settles_without_overshoot() {
    let set = [5.0, -2.5, -2.5];
    let r = run_drive(PidGains::default(), 200, |_| set, |_| 0.0);
    for (w, &s) in set.iter().enumerate() {
        let over = r.overshoot(w, s, 0);
        assert!(over <= 0.05, "wheel {w}: overshoot {:.1} %", over * 100.0);
        let settled = r.settled_at(w, s, 0, 0.03).unwrap();
        assert!(
            settled as f32 * DT_S <= 0.3,
            "wheel {w}: settled after {} s",
            settled as f32 * DT_S
        );
    }
    // The table is 5 % off the true motor: only the integrator closes that gap.
    let without_i =
        run_drive(PidGains { ki_per_s: 0.0, ..PidGains::default() }, 200, |_| set, |_| 0.0);
    assert!(without_i.settled_at(0, set[0], 0, 0.01).is_none(), "P alone should leave an offset");
    assert!(r.settled_at(0, set[0], 100, 0.01).is_some(), "PI should close it");
}

/// Wheel 1 is held back (the robot pushes against something) for 1.5 s, so its
/// controller asks for more than the motor can give; then the load goes.
#[test]
fn saturated_wheels_do_not_wind_up_and_keep_their_direction() {
    let set = [6.0, -3.0, -3.0];
    let release = 300; // 1.5 s
    let load = move |t: usize| if t < release { 6.5 } else { 0.0 };
    let r = run_drive(PidGains::default(), 500, |_| set, load);
    let over = r.overshoot(0, set[0], release);
    assert!(over <= 0.10, "anti-windup: overshoot after release {:.1} %", over * 100.0);
    let settled = r.settled_at(0, set[0], release, 0.03).unwrap();
    let settle_s = (settled - release) as f32 * DT_S;
    assert!(settle_s <= 0.4, "anti-windup: settled {settle_s} s after release");
    // While wheel 1 saturates, the common scaling slows wheels 2 and 3 too: the robot
    // slows down along its direction instead of turning away from it.
    let during = r.speeds[release - 1];
    assert!(during[0] < 4.5, "wheel 1 should be held back: {during:?}");
    assert!(during[1].abs() < 2.9 && during[2].abs() < 2.9, "wheels 2, 3 not scaled: {during:?}");
    assert!((during[1] - during[2]).abs() < 0.05, "wheels 2 and 3 differ: {during:?}");

    // The same with anti-windup off: the integrator grows through the stall and the wheel
    // runs away when released.
    let wound = run_drive(PidGains { kt_per_s: 0.0, ..PidGains::default() }, 500, |_| set, load);
    let over_wound = wound.overshoot(0, set[0], release);
    assert!(
        over_wound > 0.3,
        "without anti-windup the overshoot was only {:.1} %",
        over_wound * 100.0
    );
}

// ---------------------------------------------------------------------------------------
// Kalman filters

/// Per tick: the estimate's error and the filter's own σ.
type Errors = Vec<(f32, f32)>;

/// Share of ticks (after `warmup`) on which |error| ≤ 2σ of the filter's own estimate.
fn within_two_sigma(errors: &[(f32, f32)], warmup: usize) -> f32 {
    let tail = &errors[warmup..];
    tail.iter().filter(|(e, s)| e.abs() <= 2.0 * s).count() as f32 / tail.len() as f32
}

struct HeadingRun {
    errors: Vec<(f32, f32)>,
    final_bias_error: f32,
    final_bias_sigma: f32,
}

/// 120 s of a robot turning back and forth: gyro at 200 Hz (bias 0.03 rad/s, σ 0.005),
/// magnetometer heading at 20 Hz (σ 0.03 rad), camera heading at 5 Hz (σ 0.01 rad).
fn run_heading(told: HeadingNoise, mag_var: f32, cam_var: f32) -> HeadingRun {
    let (bias, gyro_sigma, mag_sigma, cam_sigma) = (0.03f32, 0.005, 0.03, 0.01);
    let mut noise = Noise::new(11);
    let mut f = HeadingFilter::new(told, 0.3, 0.5, 0.0, 0.05);
    let mut theta = 0.0f32;
    let mut errors = Vec::new();
    for t in 0..24_000 {
        let time = t as f32 * DT_S;
        let omega = 0.8 * (0.3 * time).sin();
        theta = wrap(theta + omega * DT_S);
        f.predict(omega + bias + noise.gauss(gyro_sigma), DT_S);
        if t % 10 == 0 {
            f.correct(wrap(theta + noise.gauss(mag_sigma)), mag_var);
        }
        if t % 40 == 0 {
            f.correct(wrap(theta + noise.gauss(cam_sigma)), cam_var);
        }
        errors.push((wrap(f.heading_rad() - theta), f.heading_sigma_rad()));
    }
    HeadingRun {
        errors,
        final_bias_error: f.bias_rad_s() - bias,
        final_bias_sigma: f.bias_sigma_rad_s(),
    }
}

#[test]
fn heading_filter_converges_and_its_sigma_is_honest() {
    let honest = run_heading(HeadingNoise::default(), 0.03 * 0.03, 0.01 * 0.01);
    let share = within_two_sigma(&honest.errors, 2000);
    assert!(share >= 0.9, "|error| ≤ 2σ on only {:.1} % of ticks", share * 100.0);
    let (last, sigma) = *honest.errors.last().unwrap();
    assert!(last.abs() < 0.02 && sigma < 0.01, "final error {last} rad, σ {sigma}");
    assert!(
        honest.final_bias_error.abs() <= 2.0 * honest.final_bias_sigma,
        "gyro bias off by {} rad/s (σ {})",
        honest.final_bias_error,
        honest.final_bias_sigma
    );
    // Told the sensors are ten times better than they are, the filter claims a σ its
    // errors do not keep.
    let cocky =
        HeadingNoise { gyro_rad_s: 0.0005, bias_walk_rad_s_sqrt_s: 0.0, ..HeadingNoise::default() };
    let over = run_heading(cocky, 0.003 * 0.003, 0.001 * 0.001);
    let share = within_two_sigma(&over.errors, 2000);
    assert!(share < 0.6, "the overconfident filter still looked honest: {:.1} %", share * 100.0);
}

#[test]
fn heading_filter_gates_a_disturbed_compass_and_recovers_when_lost() {
    let mut f = HeadingFilter::new(HeadingNoise::default(), 0.0, 0.01, 0.0, 0.001);
    // A steel table leg next to the robot: the compass says 1 rad off.
    assert_eq!(f.correct(1.0, 0.03 * 0.03), Correction::Gated);
    assert!(f.heading_rad().abs() < 1e-6);
    assert_eq!(f.correct(f32::NAN, 0.01), Correction::Invalid);
    assert_eq!(f.correct(0.0, -1.0), Correction::Invalid);
    assert_eq!(f.refused(), 3);
    // Wrap-around: 179° measured, −179° estimated is a 2° innovation, not 358°.
    let mut g =
        HeadingFilter::new(HeadingNoise::default(), (-179f32).to_radians(), 0.05, 0.0, 0.001);
    assert_eq!(g.correct(179f32.to_radians(), 0.05 * 0.05), Correction::Applied);
    // Equal variances: the estimate lands halfway, on 180°.
    let off_180 = wrap(g.heading_rad() - std::f32::consts::PI).abs().to_degrees();
    assert!(off_180 < 0.5, "{}° from 180°", off_180);
    // A compass disturbed for good never takes over the heading: only a source as precise
    // as the camera restarts a lost filter.
    let mut magnet = HeadingFilter::new(HeadingNoise::default(), 0.0, 0.01, 0.0, 0.001);
    for _ in 0..100 {
        assert_eq!(magnet.correct(1.5, 0.03 * 0.03), Correction::Gated);
    }
    assert!(magnet.heading_rad().abs() < 1e-6);
    // A state that is no longer a number restarts from the next valid measurement.
    let mut broken = HeadingFilter::new(HeadingNoise::default(), f32::NAN, 0.01, 0.0, 0.001);
    assert_eq!(broken.correct(0.7, 0.01 * 0.01), Correction::Applied);
    assert!((broken.heading_rad() - 0.7).abs() < 1e-6);
    // Carried by hand: the camera keeps saying 2 rad; after REGATE_AFTER refusals the
    // filter takes it.
    let mut lost = HeadingFilter::new(HeadingNoise::default(), 0.0, 0.01, 0.0, 0.001);
    for _ in 0..REGATE_AFTER {
        assert_eq!(lost.correct(2.0, 0.01 * 0.01), Correction::Gated);
    }
    assert_eq!(lost.correct(2.0, 0.01 * 0.01), Correction::Applied);
    assert!((lost.heading_rad() - 2.0).abs() < 1e-6);
}

/// 60 s of a robot moving on a Lissajous curve: accelerometer at 200 Hz in the robot
/// frame (σ 0.05 m/s²), camera position at 10 Hz (σ 5 mm).
fn run_position(told: PositionNoise, cam_var: f32, seed: u64) -> (Errors, Errors, f32) {
    let mut noise = Noise::new(seed);
    let mut f = PositionFilter::new(told, 0.1, -0.05, 0.2);
    let (mut ex, mut ey) = (Vec::new(), Vec::new());
    let mut worst_late = 0.0f32;
    for t in 0..12_000 {
        let time = t as f32 * DT_S;
        let (x, y) = (0.5 * (0.4 * time).sin(), 0.3 * (0.25 * time).cos() - 0.3);
        let (ax, ay) = (-0.5 * 0.16 * (0.4 * time).sin(), -0.3 * 0.0625 * (0.25 * time).cos());
        let heading = 0.5 * (0.1 * time).sin();
        let (s, c) = heading.sin_cos();
        let forward = c * ax + s * ay + noise.gauss(0.05);
        let left = -s * ax + c * ay + noise.gauss(0.05);
        f.predict(forward, left, heading, DT_S);
        if t % 20 == 0 {
            f.correct(x + noise.gauss(0.005), y + noise.gauss(0.005), cam_var);
        }
        let (px, py) = f.position_m();
        let (sx, sy) = f.position_sigma_m();
        ex.push((px - x, sx));
        ey.push((py - y, sy));
        if t > 10_000 {
            worst_late = worst_late.max((px - x).abs()).max((py - y).abs());
        }
    }
    (ex, ey, worst_late)
}

/// Errors within 2σ come in runs (the camera corrects every 20 ticks), so one run's share
/// scatters (0.90–0.98 over seeds): the check pools eight seeds.
#[test]
fn position_filter_converges_and_its_sigma_is_honest() {
    let (mut inside, mut total) = (0.0, 0.0);
    for seed in 20..28 {
        let (ex, ey, worst) = run_position(PositionNoise::default(), 0.005 * 0.005, seed);
        for (axis, e) in [("x", &ex), ("y", &ey)] {
            let share = within_two_sigma(e, 1000);
            assert!(share >= 0.85, "seed {seed} {axis}: |error| ≤ 2σ on {:.1} %", share * 100.0);
            inside += share;
            total += 1.0;
        }
        assert!(worst < 0.01, "seed {seed}: late error {worst} m");
    }
    let pooled = inside / total;
    assert!(pooled >= 0.92, "|error| ≤ 2σ on {:.1} % of ticks", pooled * 100.0);
    let cocky = PositionNoise { accel_m_s2: 0.002, ..PositionNoise::default() };
    let (ex, _, _) = run_position(cocky, 0.0005 * 0.0005, 20);
    let share = within_two_sigma(&ex, 1000);
    assert!(share < 0.6, "the overconfident filter still looked honest: {:.1} %", share * 100.0);
}

#[test]
fn position_filter_gates_a_mismatched_marker_and_restarts_when_carried() {
    let mut f = PositionFilter::new(PositionNoise::default(), 1.0, 1.0, 0.01);
    assert_eq!(f.correct(1.6, 1.0, 0.005 * 0.005), Correction::Gated);
    assert_eq!(f.position_m(), (1.0, 1.0));
    assert_eq!(f.correct(f32::INFINITY, 1.0, 0.01), Correction::Invalid);
    for _ in 1..REGATE_AFTER {
        assert_eq!(f.correct(3.0, 2.0, 0.005 * 0.005), Correction::Gated);
    }
    assert_eq!(f.correct(3.0, 2.0, 0.005 * 0.005), Correction::Applied);
    assert_eq!(f.position_m(), (3.0, 2.0));
    assert_eq!(f.refused(), REGATE_AFTER + 1);
}

// ---------------------------------------------------------------------------------------
// Calibration

#[test]
fn rest_calibration_measures_bias_and_noise_and_refuses_motion() {
    let mut noise = Noise::new(3);
    let mut rest = RestCalibration::default();
    for _ in 0..600 {
        rest.push(0.021 + noise.gauss(0.004), -0.12 + noise.gauss(0.04), 0.05 + noise.gauss(0.03));
    }
    let cal = rest.finish().unwrap();
    assert!((cal.gyro_bias_rad_s - 0.021).abs() < 0.001, "{cal:?}");
    assert!((cal.gyro_noise_rad_s - 0.004).abs() < 0.0004, "{cal:?}");
    assert!(
        (cal.accel_bias_m_s2.0 + 0.12).abs() < 0.01 && (cal.accel_bias_m_s2.1 - 0.05).abs() < 0.01
    );
    assert!((cal.accel_noise_m_s2 - 0.04).abs() < 0.004, "{cal:?}");

    let mut short = RestCalibration::default();
    short.push(0.0, 0.0, 0.0);
    assert_eq!(short.finish(), Err(CalibrationError::TooFewSamples { got: 1, need: 400 }));
    let mut moved = RestCalibration::default();
    for i in 0..600 {
        moved.push(if i > 300 { 0.5 } else { 0.0 }, 0.0, 0.0); // it turned half-way through
    }
    let err = moved.finish().unwrap_err();
    assert!(matches!(err, CalibrationError::Moved { .. }), "{err:?}");
    assert!(err.to_string().contains("keep it still"), "{err}");
    // Turning steadily looks still to the spread, not to the mean.
    let mut turning = RestCalibration::default();
    for _ in 0..600 {
        turning.push(0.5 + noise.gauss(0.004), 0.0, 0.0);
    }
    let err = turning.finish().unwrap_err();
    assert!(matches!(err, CalibrationError::Implausible { .. }), "{err:?}");
    // Just below the limits is a bias.
    let mut biased = RestCalibration::default();
    for _ in 0..600 {
        biased.push(0.09 + noise.gauss(0.004), 0.9 + noise.gauss(0.04), 0.0);
    }
    assert!(biased.finish().is_ok());
}

/// A known distortion: hard iron (12, −7) µT, soft iron S = R(30°)·diag(1.15, 0.85)·R(−30°),
/// a 40 µT horizontal field, one full turn of 120 samples with 0.2 µT noise.
fn distorted_turn(samples: usize, turn_deg: f32, noise_ut: f64) -> (Vec<(f32, f32)>, Vec<f32>) {
    let (c, s) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
    let (a, b) = (1.15f32, 0.85f32);
    // S = R·diag(a, b)·Rᵀ
    let s00 = a * c * c + b * s * s;
    let s01 = (a - b) * c * s;
    let s11 = a * s * s + b * c * c;
    let mut noise = Noise::new(5);
    let mut headings = Vec::new();
    let points = (0..samples)
        .map(|i| {
            let heading = (i as f32 / samples as f32 * turn_deg).to_radians();
            headings.push(heading);
            // The field in the robot frame turns against the robot.
            let (hx, hy) = (40.0 * (-heading).cos(), 40.0 * (-heading).sin());
            (
                12.0 + s00 * hx + s01 * hy + noise.gauss(noise_ut),
                -7.0 + s01 * hx + s11 * hy + noise.gauss(noise_ut),
            )
        })
        .collect();
    (points, headings)
}

#[test]
fn ellipse_fit_recovers_hard_and_soft_iron_within_two_percent() {
    let (points, headings) = distorted_turn(120, 360.0, 0.2);
    let cal = MagCalibration::fit(&points).unwrap();
    let (cx, cy) = cal.hard_iron();
    let center_error = ((cx - 12.0).powi(2) + (cy + 7.0).powi(2)).sqrt();
    assert!(center_error <= 0.02 * (12f32.hypot(7.0)), "hard iron ({cx}, {cy})");
    // W·S must be a multiple of the identity (W undoes S up to the field's scale).
    let (c, s) = (30f32.to_radians().cos(), 30f32.to_radians().sin());
    let (a, b) = (1.15f32, 0.85f32);
    let (s00, s01, s11) = (a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c);
    let (w00, w01, w11) = cal.soft_iron();
    let ws = [
        [w00 * s00 + w01 * s01, w00 * s01 + w01 * s11],
        [w01 * s00 + w11 * s01, w01 * s01 + w11 * s11],
    ];
    let alpha = 0.5 * (ws[0][0] + ws[1][1]);
    for (i, row) in ws.iter().enumerate() {
        for (j, v) in row.iter().enumerate() {
            let want = if i == j { 1.0 } else { 0.0 };
            assert!((v / alpha - want).abs() <= 0.02, "W·S/α = {ws:?} / {alpha}");
        }
    }
    assert!(cal.residual() < 0.02, "residual {}", cal.residual());
    // Headings from the corrected compass follow the true ones (after the constant offset
    // the camera calibrates) to the sensor noise: 0.2 µT on 40 µT is 0.3° RMS.
    let diffs: Vec<f32> =
        points.iter().zip(&headings).map(|(p, h)| wrap(cal.heading_rad(p.0, p.1) - h)).collect();
    let (ms, mc) = diffs.iter().fold((0.0, 0.0), |(s, c), d| (s + d.sin(), c + d.cos()));
    let offset = f32::atan2(ms, mc);
    let rms =
        (diffs.iter().map(|d| wrap(d - offset).powi(2)).sum::<f32>() / diffs.len() as f32).sqrt();
    assert!(rms.to_degrees() < 0.5, "corrected heading {}° RMS off", rms.to_degrees());
    // Uncorrected (hard iron removed only), the same compass is off by far more.
    let raw_worst = points
        .iter()
        .zip(&headings)
        .map(|(p, h)| wrap((-(p.1 + 7.0)).atan2(p.0 - 12.0) - h).abs().to_degrees())
        .fold(0.0f32, f32::max);
    assert!(raw_worst > 5.0, "the distortion was too weak to test anything: {raw_worst}°");
}

#[test]
fn ellipse_fit_refuses_a_half_turn_a_line_and_too_few_samples() {
    let (half, _) = distorted_turn(120, 180.0, 0.2);
    let err = MagCalibration::fit(&half).unwrap_err();
    assert!(
        matches!(err, CalibrationError::PartialTurn { .. } | CalibrationError::NotAnEllipse),
        "{err:?}"
    );
    // The 45° gap limit itself: 300° of a turn leaves 60°, 340° leaves 20°.
    let (most, _) = distorted_turn(120, 300.0, 0.2);
    let err = MagCalibration::fit(&most).unwrap_err();
    assert!(
        matches!(err, CalibrationError::PartialTurn { largest_gap_deg } if largest_gap_deg > 55.0),
        "{err:?}"
    );
    assert!(err.to_string().contains("full circle"), "{err}");
    let (nearly, _) = distorted_turn(120, 340.0, 0.2);
    assert!(MagCalibration::fit(&nearly).is_ok());
    let line: Vec<(f32, f32)> = (0..100).map(|i| (i as f32, 2.0 * i as f32)).collect();
    assert_eq!(MagCalibration::fit(&line), Err(CalibrationError::NotAnEllipse));
    let (few, _) = distorted_turn(20, 360.0, 0.2);
    assert_eq!(
        MagCalibration::fit(&few),
        Err(CalibrationError::TooFewSamples { got: 20, need: 36 })
    );
    let mut with_nan = distorted_turn(120, 360.0, 0.2).0;
    with_nan[3] = (f32::NAN, 1.0);
    assert!(MagCalibration::fit(&with_nan).is_ok(), "one bad sample is skipped");
}

// ---------------------------------------------------------------------------------------
// Battery

#[test]
fn low_battery_stops_the_motors_and_is_reported() {
    let geo = RobotConfig::default().geometry;
    let mut robot = Robot::new(RobotId(2), RobotConfig::default());
    robot.start();
    let pose = Pose2::default();
    let mut heading = 0.0f32;
    let mut pending = None;
    // An ideal body that turns as the wheels say, and a ranger that always answers.
    let mut tick = |robot: &mut Robot, t: u64, mv: u16| {
        let out = robot.step(&Inputs {
            now: Timestamp { micros: t * 10_000 },
            pose: Pose2 { heading_rad: heading, ..pose },
            range: pending.take(),
            battery_adc_mv: Some(mv),
        });
        if out.request_sample {
            pending = Some(RangeSample::Mm(800));
        }
        heading += wheels_to_body(&geo, out.wheels).omega_rad_s * 0.01;
        out
    };
    // 12 V: the scan turns the robot from bearing to bearing.
    let turning = (0..300)
        .filter(|&t| tick(&mut robot, t, 2000).wheels.0.iter().any(|w| w.abs() > 0.1))
        .count();
    assert!(turning > 30, "the scan turned on only {turning} of 300 ticks");
    assert_eq!(robot.state(), RobotState::Scanning);
    assert_eq!(robot.battery().state(), BatteryState::Ok);
    // The pack drops to 9.6 V under load: within a few seconds the robot stops for good.
    let mut stopped_at = None;
    for t in 300..1200 {
        let out = tick(&mut robot, t, 1600);
        if robot.state() == RobotState::Failed {
            assert_eq!(out.wheels.0, [0.0; 3], "failed but the motors still run");
            stopped_at.get_or_insert(t);
        }
    }
    let stopped_at = stopped_at.expect("never stopped on a 9.6 V pack");
    let after_s = (stopped_at - 300) as f32 * 0.01;
    assert!((2.0..=4.0).contains(&after_s), "stopped {after_s} s after the drop");
    let status = robot.status(Timestamp { micros: 12_000_000 }, &pose, 12.0);
    assert_eq!(status.state, RobotState::Failed);
    assert_eq!(status.failure, Some(FailureReason::LowBattery));
    assert!((status.battery_v - 9.6).abs() < 0.05, "{}", status.battery_v);
    // The voltage recovers at rest: still stopped, and paths are refused.
    for t in 1200..1300 {
        assert_eq!(tick(&mut robot, t, 1750).wheels.0, [0.0; 3]);
    }
    let path = TargetAssignment {
        robot: RobotId(2),
        plan_id: 9,
        plan_epoch: 1,
        map_version: 1,
        target: Pose2::default(),
        path: vec![Point2 { x_m: 1.0, y_m: 0.0 }],
        expected_gain_m2: 1.0,
    };
    assert!(!robot.on_path(&path), "a failed robot took a path");
    robot.resume();
    assert_eq!(robot.state(), RobotState::Failed);
}

/// The ESP32 reads the battery every 20 ticks (10 Hz at 200 Hz): the monitor's time runs
/// between readings, so the 2 s trip is 2 s, not 40.
#[test]
fn low_battery_trips_on_time_when_read_every_twentieth_tick() {
    let mut robot = Robot::new(RobotId(1), RobotConfig::default());
    robot.start();
    let mut stopped_at = None;
    for t in 0..4000u64 {
        let mv = if t < 200 { 2000 } else { 1600 };
        robot.step(&Inputs {
            now: Timestamp { micros: t * 5_000 },
            pose: Pose2::default(),
            range: None,
            battery_adc_mv: t.is_multiple_of(20).then_some(mv),
        });
        if robot.state() == RobotState::Failed {
            stopped_at.get_or_insert(t);
        }
    }
    let after_s = (stopped_at.expect("never tripped") - 200) as f32 * 0.005;
    assert!((2.0..=4.0).contains(&after_s), "tripped {after_s} s after the drop");
}

/// Drives a robot in continuous-scan mode with a body that turns as commanded (or not at
/// all) and a ranger that answers (or not); returns the robot after `seconds`.
fn scan_with(turns: bool, answers: bool, seconds: u64) -> Robot {
    use firmware_core::robot::{ContinuousScan, ScanMode};
    let cfg = RobotConfig {
        scan_mode: ScanMode::Continuous(ContinuousScan::default()),
        ..RobotConfig::default()
    };
    let geo = cfg.geometry;
    let mut robot = Robot::new(RobotId(3), cfg);
    robot.start();
    let mut heading = 0.0f32;
    let mut pending: Option<u64> = None;
    for t in 0..seconds * 100 {
        let now = t * 10_000;
        let range = match pending {
            Some(due) if due <= now && answers => {
                pending = None;
                Some(RangeSample::Mm(900))
            }
            _ => None,
        };
        // One tick's heading estimate is not a number: the scan must shrug it off.
        let seen = if t == 50 { f32::NAN } else { heading };
        let out = robot.step(&Inputs {
            now: Timestamp { micros: now },
            pose: Pose2 { heading_rad: seen, ..Pose2::default() },
            range,
            battery_adc_mv: None,
        });
        if out.request_sample && pending.is_none() {
            pending = Some(now + 100_000);
        }
        if turns {
            heading += wheels_to_body(&geo, out.wheels).omega_rad_s * 0.01;
        }
        if out.scan.is_some() {
            return robot;
        }
    }
    robot
}

#[test]
fn a_scan_that_cannot_finish_fails_instead_of_turning_forever() {
    // The healthy case first: a scan completes (the NaN tick notwithstanding).
    let ok = scan_with(true, true, 120);
    assert_eq!(ok.state(), RobotState::WaitingForPath);
    // A ranger that never answers: the robot stops and says why.
    let silent = scan_with(true, false, 600);
    assert_eq!(silent.state(), RobotState::Failed);
    let status = silent.status(Timestamp::default(), &Pose2::default(), 12.0);
    let Some(FailureReason::Other(why)) = status.failure else { panic!("{status:?}") };
    assert!(why.contains("stalled"), "{why}");
    // Wheels that do not turn the robot: the turn ends on its budget, then the first
    // bearing it cannot turn to fails the scan.
    let stuck = scan_with(false, true, 3600);
    assert_eq!(stuck.state(), RobotState::Failed);
}
