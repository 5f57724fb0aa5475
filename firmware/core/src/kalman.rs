//! State estimation (seed §6): Kalman filters for heading and position.
//!
//! The omni robot is linear in its state, so both filters are plain (not extended) Kalman
//! filters with small fixed-size states, written out by hand: no allocation, no matrix
//! library.
//!
//! **Heading** ([`HeadingFilter`]), state `(θ, b)`: heading and gyro bias. The gyro drives
//! the prediction, `θ ← θ + (ω_gyro − b)·dt`, with the gyro's sample variance `σ_g²·dt²`
//! added per step and a slow random walk on the bias. Two sensors correct it: the
//! magnetometer's heading (after [`calibration`](crate::calibration)) and the ceiling
//! camera's marker heading, each with its own variance. Innovations are wrapped to (−π, π].
//!
//! **Position** ([`PositionFilter`]), state `(p, v)` per map axis; the axes are independent
//! because the accelerometer is rotated into the map frame with the heading estimate
//! first. The accelerometer drives the prediction (`p ← p + v·dt + ½a·dt²`,
//! `v ← v + a·dt`, process noise `G·Gᵀ·σ_a²` with `G = (½dt², dt)`); the camera's marker
//! position corrects it.
//!
//! The noise figures come from data at rest ([`calibration::RestCalibration`]
//! (crate::calibration::RestCalibration)): the seed's covariances were measured the same
//! way, with the sensors' noises taken as independent.
//!
//! **Gating.** A correction whose innovation is more than `gate_sigma` standard deviations
//! away (a magnet near the robot, a marker mismatched by the camera) is refused and
//! counted instead of dragging the estimate. After [`REGATE_AFTER`] refusals in a row the
//! filter takes the sensor's word instead (the robot was carried, or the filter is lost):
//! it restarts from the next valid measurement — for the heading only from a source as
//! precise as [`HeadingNoise::restart_max_sigma_rad`] (the camera, not a compass next to a
//! magnet). A state that is no longer a number restarts the same way, and a missing gyro
//! or accelerometer reading widens the covariance as a large one would.

use crate::trig::{cos, positive, sin, sqrt, wrap};

/// Gated corrections in a row after which the next valid one restarts the filter from it.
pub const REGATE_AFTER: u32 = 25;

/// A 2-state filter's covariance `[[p00, p01], [p01, p11]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Cov2 {
    p00: f32,
    p01: f32,
    p11: f32,
}

impl Cov2 {
    /// `F·P·Fᵀ` for `F = [[1, f01], [0, 1]]`.
    fn propagate(self, f01: f32) -> Self {
        Self {
            p00: self.p00 + 2.0 * f01 * self.p01 + f01 * f01 * self.p11,
            p01: self.p01 + f01 * self.p11,
            p11: self.p11,
        }
    }

    /// The gain and the corrected covariance for a measurement of state 0 with variance `r`.
    fn correct(self, r: f32) -> ((f32, f32), Self) {
        let s = self.p00 + r;
        let (k0, k1) = (self.p00 / s, self.p01 / s);
        // Joseph-free form is fine at this size; keep it symmetric and non-negative.
        let next = Self {
            p00: ((1.0 - k0) * self.p00).max(0.0),
            p01: (1.0 - k0) * self.p01,
            p11: (self.p11 - k1 * self.p01).max(0.0),
        };
        ((k0, k1), next)
    }
}

/// What a correction did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Correction {
    /// Applied.
    Applied,
    /// Refused: the innovation was beyond the gate (counted).
    Gated,
    /// Refused: not a finite value or not a positive variance (counted).
    Invalid,
}

/// Heading filter parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingNoise {
    /// Gyro sample noise, rad/s (standard deviation at rest).
    pub gyro_rad_s: f32,
    /// Gyro bias random walk, rad/s per √s.
    pub bias_walk_rad_s_sqrt_s: f32,
    /// Refuse corrections further out than this many standard deviations.
    pub gate_sigma: f32,
    /// Only a source at least this precise (the camera, not the compass) may restart a
    /// lost filter, rad: a magnet parked next to the robot must not become its heading.
    pub restart_max_sigma_rad: f32,
}

impl Default for HeadingNoise {
    /// MPU-9250-class figures at 200 Hz.
    fn default() -> Self {
        Self {
            gyro_rad_s: 0.005,
            bias_walk_rad_s_sqrt_s: 1e-4,
            gate_sigma: 4.0,
            restart_max_sigma_rad: 0.02,
        }
    }
}

/// Turn rate assumed for a missing gyro reading, rad/s: its step adds `(this · dt)²` to
/// the heading variance, so a gap makes the filter less sure, not more.
const MISSING_GYRO_RAD_S: f32 = 1.0;
/// Acceleration assumed for a missing accelerometer reading, m/s².
const MISSING_ACCEL_M_S2: f32 = 1.0;

/// Heading and gyro bias.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeadingFilter {
    noise: HeadingNoise,
    heading_rad: f32,
    bias_rad_s: f32,
    cov: Cov2,
    refused: u32,
    gated_in_a_row: u32,
}

impl HeadingFilter {
    /// Starts at `heading_rad` (standard deviation `heading_sigma_rad`) with the gyro bias
    /// from the rest calibration (standard deviation `bias_sigma_rad_s`).
    pub fn new(
        noise: HeadingNoise,
        heading_rad: f32,
        heading_sigma_rad: f32,
        bias_rad_s: f32,
        bias_sigma_rad_s: f32,
    ) -> Self {
        Self {
            noise,
            heading_rad: wrap(heading_rad),
            bias_rad_s,
            cov: Cov2 {
                p00: heading_sigma_rad * heading_sigma_rad,
                p01: 0.0,
                p11: bias_sigma_rad_s * bias_sigma_rad_s,
            },
            refused: 0,
            gated_in_a_row: 0,
        }
    }

    /// Integrates one gyro reading (rad/s, about the vertical, CCW positive) over `dt_s`.
    /// A non-finite reading or step is skipped (the covariance still grows by `dt_s`).
    pub fn predict(&mut self, gyro_rad_s: f32, dt_s: f32) {
        if !positive(dt_s) {
            return;
        }
        let sigma = if gyro_rad_s.is_finite() {
            self.heading_rad = wrap(self.heading_rad + (gyro_rad_s - self.bias_rad_s) * dt_s);
            self.noise.gyro_rad_s
        } else {
            self.refused = self.refused.saturating_add(1);
            MISSING_GYRO_RAD_S
        };
        let mut cov = self.cov.propagate(-dt_s);
        let g = sigma * dt_s;
        let walk = self.noise.bias_walk_rad_s_sqrt_s;
        cov.p00 += g * g;
        cov.p11 += walk * walk * dt_s;
        self.cov = cov;
    }

    /// Corrects with a measured heading (magnetometer or camera) of variance `var_rad2`.
    pub fn correct(&mut self, heading_rad: f32, var_rad2: f32) -> Correction {
        if !heading_rad.is_finite() || !positive(var_rad2) {
            self.refused = self.refused.saturating_add(1);
            return Correction::Invalid;
        }
        let innovation = wrap(heading_rad - self.heading_rad);
        let gate = self.noise.gate_sigma;
        let sane =
            innovation.is_finite() && self.bias_rad_s.is_finite() && self.cov.p11.is_finite();
        let precise =
            var_rad2 <= self.noise.restart_max_sigma_rad * self.noise.restart_max_sigma_rad;
        if !sane || innovation * innovation > gate * gate * (self.cov.p00 + var_rad2) {
            if sane && (self.gated_in_a_row < REGATE_AFTER || !precise) {
                self.gated_in_a_row += 1;
                self.refused = self.refused.saturating_add(1);
                return Correction::Gated;
            }
            // Lost (or no longer a number): restart the heading from this measurement,
            // keep the bias if it is still one.
            self.heading_rad = wrap(heading_rad);
            let (bias, p11) = if sane { (self.bias_rad_s, self.cov.p11) } else { (0.0, 0.01) };
            self.bias_rad_s = bias;
            self.cov = Cov2 { p00: var_rad2, p01: 0.0, p11 };
            self.gated_in_a_row = 0;
            return Correction::Applied;
        }
        self.gated_in_a_row = 0;
        let ((k0, k1), cov) = self.cov.correct(var_rad2);
        self.heading_rad = wrap(self.heading_rad + k0 * innovation);
        self.bias_rad_s += k1 * innovation;
        self.cov = cov;
        Correction::Applied
    }

    /// Heading estimate, rad in (−π, π].
    pub fn heading_rad(&self) -> f32 {
        self.heading_rad
    }

    /// Gyro bias estimate, rad/s.
    pub fn bias_rad_s(&self) -> f32 {
        self.bias_rad_s
    }

    /// Standard deviation of the heading, rad.
    pub fn heading_sigma_rad(&self) -> f32 {
        sqrt(self.cov.p00)
    }

    /// Standard deviation of the bias, rad/s.
    pub fn bias_sigma_rad_s(&self) -> f32 {
        sqrt(self.cov.p11)
    }

    /// Corrections and readings refused since the start.
    pub fn refused(&self) -> u32 {
        self.refused
    }
}

/// Position filter parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionNoise {
    /// Accelerometer sample noise, m/s² (standard deviation at rest, per axis).
    pub accel_m_s2: f32,
    /// Refuse corrections further out than this many standard deviations.
    pub gate_sigma: f32,
}

impl Default for PositionNoise {
    fn default() -> Self {
        Self { accel_m_s2: 0.05, gate_sigma: 4.0 }
    }
}

/// One axis: position and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Axis {
    p: f32,
    v: f32,
    cov: Cov2,
}

impl Axis {
    fn finite(&self) -> bool {
        self.p.is_finite()
            && self.v.is_finite()
            && self.cov.p00.is_finite()
            && self.cov.p11.is_finite()
    }

    fn predict(&mut self, a: f32, dt: f32, accel_var: f32) {
        self.p += self.v * dt + 0.5 * a * dt * dt;
        self.v += a * dt;
        let mut cov = self.cov.propagate(dt);
        let (g0, g1) = (0.5 * dt * dt, dt);
        cov.p00 += g0 * g0 * accel_var;
        cov.p01 += g0 * g1 * accel_var;
        cov.p11 += g1 * g1 * accel_var;
        self.cov = cov;
    }

    fn innovation_ok(&self, z: f32, var: f32, gate: f32) -> bool {
        let y = z - self.p;
        y * y <= gate * gate * (self.cov.p00 + var)
    }

    fn correct(&mut self, z: f32, var: f32) {
        let y = z - self.p;
        let ((k0, k1), cov) = self.cov.correct(var);
        self.p += k0 * y;
        self.v += k1 * y;
        self.cov = cov;
    }
}

/// Map-frame position and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionFilter {
    noise: PositionNoise,
    x: Axis,
    y: Axis,
    refused: u32,
    gated_in_a_row: u32,
}

impl PositionFilter {
    /// Starts at rest at `(x_m, y_m)` with standard deviation `sigma_m` on each axis.
    pub fn new(noise: PositionNoise, x_m: f32, y_m: f32, sigma_m: f32) -> Self {
        let cov = Cov2 { p00: sigma_m * sigma_m, p01: 0.0, p11: 0.01 };
        Self {
            noise,
            x: Axis { p: x_m, v: 0.0, cov },
            y: Axis { p: y_m, v: 0.0, cov },
            refused: 0,
            gated_in_a_row: 0,
        }
    }

    /// Integrates one accelerometer reading in the robot frame (forward, left; m/s², bias
    /// removed) at heading `heading_rad` over `dt_s`. A non-finite reading counts as zero
    /// acceleration (the covariance still grows).
    pub fn predict(&mut self, forward_m_s2: f32, left_m_s2: f32, heading_rad: f32, dt_s: f32) {
        if !positive(dt_s) {
            return;
        }
        let (mut ax, mut ay) = (0.0, 0.0);
        let mut sigma = self.noise.accel_m_s2;
        if forward_m_s2.is_finite() && left_m_s2.is_finite() && heading_rad.is_finite() {
            let (s, c) = (sin(heading_rad), cos(heading_rad));
            ax = c * forward_m_s2 - s * left_m_s2;
            ay = s * forward_m_s2 + c * left_m_s2;
        } else {
            self.refused = self.refused.saturating_add(1);
            sigma = MISSING_ACCEL_M_S2;
        }
        let var = sigma * sigma;
        self.x.predict(ax, dt_s, var);
        self.y.predict(ay, dt_s, var);
    }

    /// Corrects with a camera position of variance `var_m2` per axis.
    pub fn correct(&mut self, x_m: f32, y_m: f32, var_m2: f32) -> Correction {
        if !(x_m.is_finite() && y_m.is_finite() && positive(var_m2)) {
            self.refused = self.refused.saturating_add(1);
            return Correction::Invalid;
        }
        let gate = self.noise.gate_sigma;
        let sane = self.x.finite() && self.y.finite();
        let inside =
            self.x.innovation_ok(x_m, var_m2, gate) && self.y.innovation_ok(y_m, var_m2, gate);
        if !(sane && inside) {
            if sane && self.gated_in_a_row < REGATE_AFTER {
                self.gated_in_a_row += 1;
                self.refused = self.refused.saturating_add(1);
                return Correction::Gated;
            }
            // Lost (the robot was carried): restart at this position, at rest.
            let refused = self.refused;
            *self = Self::new(self.noise, x_m, y_m, sqrt(var_m2));
            self.refused = refused;
            return Correction::Applied;
        }
        self.gated_in_a_row = 0;
        self.x.correct(x_m, var_m2);
        self.y.correct(y_m, var_m2);
        Correction::Applied
    }

    /// Position estimate, metres.
    pub fn position_m(&self) -> (f32, f32) {
        (self.x.p, self.y.p)
    }

    /// Velocity estimate, m/s.
    pub fn velocity_m_s(&self) -> (f32, f32) {
        (self.x.v, self.y.v)
    }

    /// Standard deviations of the position, metres per axis.
    pub fn position_sigma_m(&self) -> (f32, f32) {
        (sqrt(self.x.cov.p00), sqrt(self.y.cov.p00))
    }

    /// Standard deviations of the velocity, m/s per axis.
    pub fn velocity_sigma_m_s(&self) -> (f32, f32) {
        (sqrt(self.x.cov.p11), sqrt(self.y.cov.p11))
    }

    /// Corrections and readings refused since the start.
    pub fn refused(&self) -> u32 {
        self.refused
    }
}
