//! IMU calibration (seed §6).
//!
//! **At rest** ([`RestCalibration`]): the gyro's and accelerometer's biases are their means
//! while the robot stands still, and their standard deviations are the sensor noises the
//! [`kalman`](crate::kalman) filters take. Running means and variances use Welford's
//! update (no sums of squares that lose precision in `f32`). A robot that moved during the
//! rest window shows it as a large spread and is refused.
//!
//! **Magnetometer, hard and soft iron** ([`MagCalibration`]): turning a full circle in the
//! plane, an undistorted magnetometer traces a circle around the origin. Iron fixed to
//! the robot moves the centre (*hard iron*, an offset `c`) and stretches the circle into
//! an ellipse (*soft iron*, a symmetric matrix `S`): `m = S·h + c`. The fit finds the
//! conic
//!
//! ```text
//!   x² + B·xy + C·y² + D·x + E·y + F = 0
//! ```
//!
//! through the samples by linear least squares (in `f64`, on data centred and scaled to
//! unit spread, which keeps the 5 × 5 normal equations well conditioned). Its centre `c`
//! solves `[[2, B], [B, 2C]]·c = −(D, E)`; with `M = [[1, B/2], [B/2, C]]` and
//! `k = cᵀ·M·c − F`, the ellipse is `(m − c)ᵀ·(M/k)·(m − c) = 1`. The correction
//! `W = r·√(M/k)` (the symmetric square root, `r` the geometric mean of the semi-axes)
//! maps it back onto a circle (of the ellipse's mean radius, not the field's strength):
//! `h = W·(m − c)`, up to a rotation,
//! which the heading's offset absorbs (the camera fixes it).
//!
//! ```
//! use firmware_core::calibration::MagCalibration;
//! // An ellipse with semi-axes 30 and 20 around (5, −3).
//! let samples: Vec<(f32, f32)> = (0..72)
//!     .map(|i| (i as f32 * 5.0).to_radians())
//!     .map(|a| (5.0 + 30.0 * a.cos(), -3.0 + 20.0 * a.sin()))
//!     .collect();
//! let cal = MagCalibration::fit(&samples).unwrap();
//! let (cx, cy) = cal.hard_iron();
//! assert!((cx - 5.0).abs() < 1e-3 && (cy + 3.0).abs() < 1e-3);
//! // Corrected, every sample lies on one circle.
//! let r0 = cal.correct(samples[0].0, samples[0].1);
//! let r9 = cal.correct(samples[9].0, samples[9].1);
//! assert!(((r0.0 * r0.0 + r0.1 * r0.1).sqrt() - (r9.0 * r9.0 + r9.1 * r9.1).sqrt()).abs() < 1e-3);
//! ```

use crate::trig::{atan2, narrow, sqrt, sqrt_f64};

/// Mean and variance of a stream (Welford).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RunningStats {
    n: u32,
    mean: f64,
    m2: f64,
}

impl RunningStats {
    /// Adds one value (non-finite values are skipped and not counted).
    pub fn push(&mut self, x: f32) {
        if !x.is_finite() {
            return;
        }
        let x = f64::from(x);
        self.n = self.n.saturating_add(1);
        let d = x - self.mean;
        self.mean += d / f64::from(self.n);
        self.m2 += d * (x - self.mean);
    }

    /// Values added.
    pub fn count(&self) -> u32 {
        self.n
    }

    /// The mean (0 before any value).
    pub fn mean(&self) -> f32 {
        narrow(self.mean)
    }

    /// The sample variance (0 before two values).
    pub fn variance(&self) -> f32 {
        if self.n < 2 { 0.0 } else { narrow(self.m2 / f64::from(self.n - 1)) }
    }

    /// The sample standard deviation.
    pub fn std_dev(&self) -> f32 {
        sqrt(self.variance())
    }
}

/// Why a calibration was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CalibrationError {
    /// Fewer samples than the calibration needs.
    TooFewSamples {
        /// Samples given.
        got: u32,
        /// Samples needed.
        need: u32,
    },
    /// The rest readings are no sensor's at rest: a gyro bias or an accelerometer offset
    /// beyond any datasheet (the robot was turning steadily, or tilted).
    Implausible {
        /// Gyro mean seen, rad/s.
        gyro_bias_rad_s: f32,
        /// Accelerometer mean seen (the larger axis), m/s².
        accel_bias_m_s2: f32,
    },
    /// The robot moved during the rest window (a spread above the limit).
    Moved {
        /// Gyro standard deviation seen, rad/s.
        gyro_std_rad_s: f32,
        /// Accelerometer standard deviation seen, m/s².
        accel_std_m_s2: f32,
    },
    /// The magnetometer samples do not lie on an ellipse (collinear, a cluster, noise).
    NotAnEllipse,
    /// The samples cover too little of the circle: turn a full circle.
    PartialTurn {
        /// The largest gap between neighbouring sample directions, degrees.
        largest_gap_deg: f32,
    },
}

impl core::fmt::Display for CalibrationError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::TooFewSamples { got, need } => write!(f, "{got} samples, {need} needed"),
            Self::Moved { gyro_std_rad_s, accel_std_m_s2 } => write!(
                f,
                "the robot moved during the rest window (gyro σ {gyro_std_rad_s} rad/s, \
                 accelerometer σ {accel_std_m_s2} m/s²): keep it still and try again"
            ),
            Self::Implausible { gyro_bias_rad_s, accel_bias_m_s2 } => write!(
                f,
                "no sensor at rest reads this (gyro mean {gyro_bias_rad_s} rad/s, accelerometer \
                 mean {accel_bias_m_s2} m/s²): the robot was turning or is not level"
            ),
            Self::NotAnEllipse => write!(f, "the magnetometer samples do not form an ellipse"),
            Self::PartialTurn { largest_gap_deg } => write!(
                f,
                "the turn left a {largest_gap_deg:.0}° gap: turn one full circle on the spot"
            ),
        }
    }
}

/// Sensor biases and noises measured at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuRest {
    /// Gyro bias about the vertical, rad/s.
    pub gyro_bias_rad_s: f32,
    /// Gyro noise (standard deviation), rad/s.
    pub gyro_noise_rad_s: f32,
    /// Accelerometer bias, forward and left, m/s².
    pub accel_bias_m_s2: (f32, f32),
    /// Accelerometer noise (standard deviation, the larger axis), m/s².
    pub accel_noise_m_s2: f32,
}

/// Collects gyro and accelerometer samples while the robot stands still.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RestCalibration {
    gyro_z: RunningStats,
    accel_x: RunningStats,
    accel_y: RunningStats,
}

impl RestCalibration {
    /// Samples needed (2 s at 200 Hz).
    pub const MIN_SAMPLES: u32 = 400;
    /// A gyro spread above this means the robot moved, rad/s.
    pub const MAX_GYRO_STD_RAD_S: f32 = 0.05;
    /// An accelerometer spread above this means the robot moved, m/s².
    pub const MAX_ACCEL_STD_M_S2: f32 = 0.3;
    /// A gyro mean above this is no bias (the MPU-9250's zero-rate offset is ±5 °/s),
    /// rad/s.
    pub const MAX_GYRO_BIAS_RAD_S: f32 = 0.1;
    /// A level accelerometer's in-plane offset stays below this, m/s² (0.1 g: ~6° tilt).
    pub const MAX_ACCEL_BIAS_M_S2: f32 = 1.0;

    /// Adds one reading: gyro about the vertical (rad/s), accelerometer forward and left
    /// (m/s², the plane's components only).
    pub fn push(&mut self, gyro_z_rad_s: f32, accel_forward_m_s2: f32, accel_left_m_s2: f32) {
        self.gyro_z.push(gyro_z_rad_s);
        self.accel_x.push(accel_forward_m_s2);
        self.accel_y.push(accel_left_m_s2);
    }

    /// Biases and noises, or why not.
    pub fn finish(&self) -> Result<ImuRest, CalibrationError> {
        let got = self.gyro_z.count().min(self.accel_x.count()).min(self.accel_y.count());
        if got < Self::MIN_SAMPLES {
            return Err(CalibrationError::TooFewSamples { got, need: Self::MIN_SAMPLES });
        }
        let gyro = self.gyro_z.std_dev();
        let accel = self.accel_x.std_dev().max(self.accel_y.std_dev());
        if gyro > Self::MAX_GYRO_STD_RAD_S || accel > Self::MAX_ACCEL_STD_M_S2 {
            return Err(CalibrationError::Moved { gyro_std_rad_s: gyro, accel_std_m_s2: accel });
        }
        let gyro_bias = self.gyro_z.mean();
        let accel_bias = self.accel_x.mean().abs().max(self.accel_y.mean().abs());
        if gyro_bias.abs() > Self::MAX_GYRO_BIAS_RAD_S || accel_bias > Self::MAX_ACCEL_BIAS_M_S2 {
            return Err(CalibrationError::Implausible {
                gyro_bias_rad_s: gyro_bias,
                accel_bias_m_s2: accel_bias,
            });
        }
        Ok(ImuRest {
            gyro_bias_rad_s: self.gyro_z.mean(),
            gyro_noise_rad_s: gyro,
            accel_bias_m_s2: (self.accel_x.mean(), self.accel_y.mean()),
            accel_noise_m_s2: accel,
        })
    }
}

/// Hard- and soft-iron correction of a planar magnetometer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagCalibration {
    /// Hard-iron offset, sensor units.
    center: (f32, f32),
    /// Soft-iron correction, row-major symmetric `[[w00, w01], [w01, w11]]`.
    w: (f32, f32, f32),
    /// Residual: RMS distance of the corrected samples from their circle, relative.
    residual: f32,
}

impl MagCalibration {
    /// Samples a fit needs (a full turn at ≥ 10° steps).
    pub const MIN_SAMPLES: u32 = 36;
    /// The largest gap in sample directions a fit accepts, degrees.
    pub const MAX_GAP_DEG: f32 = 45.0;

    /// Fits the ellipse through the samples of one full turn (x, y in sensor units).
    pub fn fit(samples: &[(f32, f32)]) -> Result<Self, CalibrationError> {
        let finite = samples.iter().filter(|(x, y)| x.is_finite() && y.is_finite()).count();
        let got = u32::try_from(finite).unwrap_or(u32::MAX);
        if got < Self::MIN_SAMPLES {
            return Err(CalibrationError::TooFewSamples { got, need: Self::MIN_SAMPLES });
        }
        let points = || {
            samples
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| (f64::from(x), f64::from(y)))
        };
        // Centre and scale for conditioning.
        let n = f64::from(got);
        let (mx, my) = points().fold((0.0, 0.0), |(a, b), (x, y)| (a + x / n, b + y / n));
        let spread = sqrt_f64(
            points().map(|(x, y)| (x - mx) * (x - mx) + (y - my) * (y - my)).sum::<f64>() / n,
        );
        if spread.is_nan() || spread <= 0.0 {
            return Err(CalibrationError::NotAnEllipse);
        }
        // Normal equations of x² + B·xy + C·y² + D·x + E·y + F = 0 in (B, C, D, E, F).
        let mut a = [[0.0f64; 6]; 5];
        for (x, y) in points() {
            let (u, v) = ((x - mx) / spread, (y - my) / spread);
            let row = [u * v, v * v, u, v, 1.0];
            let rhs = -u * u;
            for i in 0..5 {
                for j in 0..5 {
                    a[i][j] += row[i] * row[j];
                }
                a[i][5] += row[i] * rhs;
            }
        }
        let [b, c, d, e, f] = solve5(a).ok_or(CalibrationError::NotAnEllipse)?;
        if b * b - 4.0 * c >= 0.0 {
            return Err(CalibrationError::NotAnEllipse);
        }
        let det = 4.0 * c - b * b;
        let cx = (-2.0 * c * d + b * e) / det;
        let cy = (b * d - 2.0 * e) / det;
        let k = cx * cx + b * cx * cy + c * cy * cy - f;
        if k.is_nan() || k <= 0.0 {
            return Err(CalibrationError::NotAnEllipse);
        }
        // √(M/k) for the symmetric positive-definite M/k = [[p, q], [q, s]]:
        // √A = (A + √det·I) / √(tr + 2√det).
        let (p, q, s) = (1.0 / k, b / (2.0 * k), c / k);
        let root_det = sqrt_f64(p * s - q * q);
        let t = sqrt_f64(p + s + 2.0 * root_det);
        let (w00, w01, w11) = ((p + root_det) / t, q / t, (s + root_det) / t);
        // Geometric mean of the semi-axes: 1/√√det(M/k), in the scaled units.
        let radius = 1.0 / sqrt_f64(root_det);
        let (w00, w01, w11) = (w00 * radius, w01 * radius, w11 * radius);
        let center = (mx + spread * cx, my + spread * cy);
        // Residual and coverage on the corrected samples.
        let mut angles = [false; 360];
        let mut rms = 0.0;
        for (x, y) in points() {
            let (u, v) = ((x - mx) / spread - cx, (y - my) / spread - cy);
            let (hx, hy) = (w00 * u + w01 * v, w01 * u + w11 * v);
            let r = sqrt_f64(hx * hx + hy * hy);
            rms += (r / radius - 1.0) * (r / radius - 1.0) / n;
            angles[degree_bin(atan2(narrow(hy), narrow(hx)).to_degrees())] = true;
        }
        let largest_gap_deg = largest_gap(&angles);
        if largest_gap_deg > Self::MAX_GAP_DEG {
            return Err(CalibrationError::PartialTurn { largest_gap_deg });
        }
        Ok(Self {
            center: (narrow(center.0), narrow(center.1)),
            w: (narrow(w00), narrow(w01), narrow(w11)),
            residual: narrow(sqrt_f64(rms)),
        })
    }

    /// The hard-iron offset, sensor units.
    pub fn hard_iron(&self) -> (f32, f32) {
        self.center
    }

    /// The soft-iron correction `W` as `(w00, w01, w11)` (symmetric).
    pub fn soft_iron(&self) -> (f32, f32, f32) {
        self.w
    }

    /// RMS relative distance of the corrected samples from their circle (0.01 = 1 %).
    pub fn residual(&self) -> f32 {
        self.residual
    }

    /// A raw reading corrected: `W·(m − c)`.
    pub fn correct(&self, x: f32, y: f32) -> (f32, f32) {
        let (u, v) = (x - self.center.0, y - self.center.1);
        let (w00, w01, w11) = self.w;
        (w00 * u + w01 * v, w01 * u + w11 * v)
    }

    /// The heading a corrected reading gives, rad: the direction of the robot's X axis
    /// relative to magnetic north, up to the fixed offset the camera calibrates
    /// (`atan2(−h_y, h_x)`: the field turns clockwise in the robot frame as the robot
    /// turns counter-clockwise).
    pub fn heading_rad(&self, x: f32, y: f32) -> f32 {
        let (hx, hy) = self.correct(x, y);
        atan2(-hy, hx)
    }
}

/// The 1° bin (0..360) of a direction in degrees (−180..=180).
#[expect(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "clamped to 0..=359 first"
)]
fn degree_bin(deg: f32) -> usize {
    (deg + 180.0).clamp(0.0, 359.0) as usize
}

/// The largest run of empty 1° bins, around the circle, degrees.
fn largest_gap(bins: &[bool; 360]) -> f32 {
    let Some(start) = bins.iter().position(|&b| b) else {
        return 360.0;
    };
    let (mut best, mut run) = (0u32, 0u32);
    for i in 1..=360 {
        if bins[(start + i) % 360] {
            best = best.max(run);
            run = 0;
        } else {
            run += 1;
        }
    }
    // A gap of `best` empty bins spans `best + 1` degrees between the samples around it.
    (best + 1) as f32
}

/// Solves a 5 × 5 system given as an augmented matrix, by Gaussian elimination with
/// partial pivoting; `None` when it is (numerically) singular.
fn solve5(mut a: [[f64; 6]; 5]) -> Option<[f64; 5]> {
    for col in 0..5 {
        let pivot = (col..5).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        let pivot_row = a[col];
        for row in a.iter_mut().skip(col + 1) {
            let factor = row[col] / pivot_row[col];
            for (x, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= factor * p;
            }
        }
    }
    let mut x = [0.0; 5];
    for row in (0..5).rev() {
        let tail: f64 = (row + 1..5).map(|k| a[row][k] * x[k]).sum();
        x[row] = (a[row][5] - tail) / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}
