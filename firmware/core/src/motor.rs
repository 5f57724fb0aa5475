//! Wheel speed control (seed §6): a discrete PID per wheel on a motor whose input
//! nonlinearity is cancelled by an inverse lookup table, with anti-windup that respects the
//! common wheel-speed saturation of [`kinematics`](crate::kinematics).
//!
//! The seed identified its GA12-N20 motors as Hammerstein–Wiener systems: a static input
//! nonlinearity (a dead zone, then a gain that falls off towards full duty) in front of
//! nearly linear dynamics. Measuring the steady wheel speed at a sweep of duties gives that
//! curve as a table; [`InverseLut`] reads it backwards, so the controller works in wheel
//! speed units (rad/s) against a plant that looks linear with unit gain:
//!
//! ```text
//!   set-point ─▶(+)─▶ PID ─▶ u (rad/s) ─▶ InverseLut ─▶ duty ─▶ motor ─▶ wheel speed
//!                ▲ −                                                      │
//!                └──────────────────────── encoder ◀─────────────────────┘
//! ```
//!
//! **Common saturation.** The three controller outputs are scaled by one factor when any
//! exceeds what the motor can do (the table's top speed), exactly as the kinematics scale
//! set-points: the robot slows down along its direction instead of drifting sideways.
//!
//! **Anti-windup by back-calculation.** While the outputs are scaled, each integrator is
//! pulled towards the value that would have produced the applied output:
//! `I ← I + dt·(ki·e + kt·(u_applied − u_wanted))`. Without it the integrators grow for as
//! long as the set-point is out of reach and the wheel overshoots when it comes back in
//! reach.
//!
//! ```
//! use firmware_core::motor::{DriveController, InverseLut, PidGains};
//! let lut = InverseLut::new(&[(0.0, 0.0), (0.1, 0.0), (1.0, 10.0)]).unwrap();
//! // Half of the linear part: halfway between the dead zone's edge and full duty.
//! assert!((lut.duty_for(5.0) - 0.55).abs() < 1e-6);
//! let mut drive = DriveController::new(PidGains::default(), lut);
//! let duty = drive.step([4.0, -2.0, -2.0], [0.0; 3], 0.005);
//! assert!(duty[0] > 0.0 && duty[1] < 0.0);
//! ```

/// The longest control step the controller integrates over, seconds (back-calculation is
/// stable while `kt·dt < 2`).
pub const MAX_DT_S: f32 = 0.05;

/// Points a lookup table holds at most.
pub const LUT_POINTS: usize = 16;

/// Why a lookup table was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LutError {
    /// Fewer than two points, or more than [`LUT_POINTS`].
    Size,
    /// A value is not finite, a duty is outside 0..=1, or a speed is negative.
    Range,
    /// Duties must rise strictly; speeds must not fall and must rise once above zero.
    NotMonotone,
    /// The table must start at standstill, `(0.0, 0.0)`.
    NoStandstill,
    /// The table never leaves zero speed.
    NoMotion,
}

/// The motor's steady speed against duty (duty ≥ 0; negative speeds mirror it), read
/// backwards: which duty gives a wanted speed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InverseLut {
    /// (duty, steady wheel speed rad/s), duty rising.
    points: [(f32, f32); LUT_POINTS],
    len: usize,
}

impl InverseLut {
    /// A table from a duty sweep: `(duty 0..=1, steady wheel speed rad/s)` pairs with duty
    /// rising. Points of zero speed at the start are the dead zone.
    pub fn new(points: &[(f32, f32)]) -> Result<Self, LutError> {
        if points.len() < 2 || points.len() > LUT_POINTS {
            return Err(LutError::Size);
        }
        let ok = |&(d, s): &(f32, f32)| {
            d.is_finite() && s.is_finite() && (0.0..=1.0).contains(&d) && s >= 0.0
        };
        if !points.iter().all(ok) {
            return Err(LutError::Range);
        }
        for w in points.windows(2) {
            let ((d0, s0), (d1, s1)) = (w[0], w[1]);
            if d1 <= d0 || s1 < s0 || (s0 > 0.0 && s1 <= s0) {
                return Err(LutError::NotMonotone);
            }
        }
        if points.last().is_none_or(|&(_, s)| s <= 0.0) {
            return Err(LutError::NoMotion);
        }
        if points[0] != (0.0, 0.0) {
            return Err(LutError::NoStandstill);
        }
        let mut table = [(0.0, 0.0); LUT_POINTS];
        table[..points.len()].copy_from_slice(points);
        Ok(Self { points: table, len: points.len() })
    }

    /// An illustrative GA12-N20 1:150 curve at 12 V (dead zone to 12 % duty, 10 rad/s at
    /// full duty). Measure your own motors: the firmware README says how.
    pub fn ga12_n20() -> Self {
        #[expect(clippy::unwrap_used, reason = "a constant table, checked by a unit test")]
        Self::new(&[
            (0.0, 0.0),
            (0.12, 0.0),
            (0.2, 1.6),
            (0.3, 3.3),
            (0.4, 4.8),
            (0.5, 6.0),
            (0.6, 7.1),
            (0.7, 8.0),
            (0.8, 8.8),
            (0.9, 9.5),
            (1.0, 10.0),
        ])
        .unwrap()
    }

    fn table(&self) -> &[(f32, f32)] {
        &self.points[..self.len]
    }

    /// The fastest steady speed, rad/s (at the table's last duty).
    pub fn max_speed_rad_s(&self) -> f32 {
        self.table().last().map_or(0.0, |p| p.1)
    }

    /// The duty (−1..=1) that holds `speed_rad_s` (sign kept): linear between the table's
    /// points, the dead zone's edge for the smallest speeds, the last duty beyond the table.
    pub fn duty_for(&self, speed_rad_s: f32) -> f32 {
        if !speed_rad_s.is_finite() || speed_rad_s == 0.0 {
            return 0.0;
        }
        let s = speed_rad_s.abs();
        let t = self.table();
        let mut duty = t[t.len() - 1].0;
        for w in t.windows(2) {
            let ((d0, s0), (d1, s1)) = (w[0], w[1]);
            if s <= s1 && s1 > s0 {
                duty = d0 + (d1 - d0) * (s - s0) / (s1 - s0);
                break;
            }
        }
        duty.copysign(speed_rad_s)
    }

    /// The steady speed at `duty` (the forward table, for simulation and checks).
    pub fn speed_at(&self, duty: f32) -> f32 {
        let d = duty.abs().min(1.0);
        let t = self.table();
        let mut speed = t[t.len() - 1].1;
        for w in t.windows(2) {
            let ((d0, s0), (d1, s1)) = (w[0], w[1]);
            if d <= d1 {
                speed = if d <= d0 { s0 } else { s0 + (s1 - s0) * (d - d0) / (d1 - d0) };
                break;
            }
        }
        speed.copysign(duty)
    }
}

/// PID gains in wheel-speed units (the output is a wheel speed, before the table).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidGains {
    /// Proportional, (rad/s) per (rad/s) of error.
    pub kp: f32,
    /// Integral, 1/s.
    pub ki_per_s: f32,
    /// Derivative on the measurement, s.
    pub kd_s: f32,
    /// Back-calculation (anti-windup) tracking gain, 1/s; 0 turns anti-windup off.
    pub kt_per_s: f32,
    /// Low-pass time constant of the derivative, s.
    pub derivative_filter_s: f32,
}

impl Default for PidGains {
    /// Tuned on a 60 ms first-order motor behind a table 5 % off the true curve, 200 Hz
    /// (`firmware/core/tests/control.rs`, which holds them to ≤ 5 % overshoot and 3 %
    /// within 0.3 s; measured: 1.2 % and 0.07 s, and 1.6 % after a 1.5 s stall).
    /// Derivative off: encoder speed is too noisy for it.
    fn default() -> Self {
        Self { kp: 2.0, ki_per_s: 8.0, kd_s: 0.0, kt_per_s: 15.0, derivative_filter_s: 0.02 }
    }
}

/// One wheel's controller state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct WheelPid {
    integral: f32,
    last_measured: Option<f32>,
    derivative: f32,
}

impl WheelPid {
    /// The wanted output (set-point feed-forward + PID), before saturation.
    fn wanted(&mut self, g: &PidGains, set: f32, measured: f32, dt_s: f32) -> f32 {
        let rate = self.last_measured.map_or(0.0, |m| (measured - m) / dt_s);
        self.last_measured = Some(measured);
        let alpha = dt_s / (g.derivative_filter_s + dt_s);
        self.derivative += alpha * (rate - self.derivative);
        set + g.kp * (set - measured) + self.integral - g.kd_s * self.derivative
    }

    fn integrate(&mut self, g: &PidGains, error: f32, wanted: f32, applied: f32, dt_s: f32) {
        self.integral += dt_s * (g.ki_per_s * error + g.kt_per_s * (applied - wanted));
    }
}

/// The three wheels' controllers and the motor table they share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveController {
    gains: PidGains,
    lut: InverseLut,
    wheels: [WheelPid; 3],
    saturated_ticks: u32,
}

impl DriveController {
    /// Controllers at rest.
    pub fn new(gains: PidGains, lut: InverseLut) -> Self {
        Self { gains, lut, wheels: [WheelPid::default(); 3], saturated_ticks: 0 }
    }

    /// One control tick: wheel speed set-points and encoder speeds (rad/s) in, motor duties
    /// (−1..=1) out. A non-finite input, `dt_s ≤ 0` or a step longer than [`MAX_DT_S`] (the
    /// loop stalled) stops the motors and resets the state. A zero set-point stops its
    /// wheel (duty 0, integrator cleared): inside the dead zone the controller would
    /// otherwise hold a small duty against the encoder's noise.
    pub fn step(&mut self, set_rad_s: [f32; 3], measured_rad_s: [f32; 3], dt_s: f32) -> [f32; 3] {
        let finite = set_rad_s.iter().chain(&measured_rad_s).all(|v| v.is_finite());
        if !finite || !crate::trig::positive(dt_s) || dt_s > MAX_DT_S {
            self.reset();
            return [0.0; 3];
        }
        let g = self.gains;
        let mut wanted = [0.0; 3];
        for (i, w) in self.wheels.iter_mut().enumerate() {
            wanted[i] = w.wanted(&g, set_rad_s[i], measured_rad_s[i], dt_s);
        }
        let (applied, k) = crate::kinematics::saturate(
            crate::kinematics::WheelSpeeds(wanted),
            self.lut.max_speed_rad_s(),
        );
        if k < 1.0 {
            self.saturated_ticks = self.saturated_ticks.saturating_add(1);
        }
        for (i, w) in self.wheels.iter_mut().enumerate() {
            let error = set_rad_s[i] - measured_rad_s[i];
            w.integrate(&g, error, wanted[i], applied.0[i], dt_s);
            if set_rad_s[i] == 0.0 || !w.integral.is_finite() {
                *w = WheelPid::default();
            }
        }
        let mut duty = applied.0.map(|u| self.lut.duty_for(u));
        for (d, &set) in duty.iter_mut().zip(&set_rad_s) {
            if set == 0.0 {
                *d = 0.0;
            }
        }
        duty
    }

    /// Forgets integrators and derivative history (after a stop or a fault).
    pub fn reset(&mut self) {
        self.wheels = [WheelPid::default(); 3];
    }

    /// Ticks on which the outputs were scaled down (for telemetry).
    pub fn saturated_ticks(&self) -> u32 {
        self.saturated_ticks
    }

    /// The motor table.
    pub fn lut(&self) -> &InverseLut {
        &self.lut
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)]
mod tests {
    use super::*;

    #[test]
    fn tables_are_checked_and_read_both_ways() {
        let lut = InverseLut::ga12_n20();
        assert_eq!(lut.max_speed_rad_s(), 10.0);
        for s in [0.05f32, 1.0, 3.3, 5.5, 9.99, -4.0] {
            let d = lut.duty_for(s);
            assert!((lut.speed_at(d) - s).abs() < 1e-4, "{s} -> {d}");
        }
        assert!(lut.duty_for(0.01) > 0.12, "the smallest speeds start at the dead zone's edge");
        assert_eq!(lut.duty_for(20.0), 1.0);
        assert_eq!(lut.duty_for(f32::NAN), 0.0);
        assert_eq!(InverseLut::new(&[(0.0, 0.0)]), Err(LutError::Size));
        assert_eq!(InverseLut::new(&[(0.0, 0.0), (1.2, 3.0)]), Err(LutError::Range));
        assert_eq!(InverseLut::new(&[(0.0, 1.0), (0.5, 1.0)]), Err(LutError::NotMonotone));
        assert_eq!(InverseLut::new(&[(0.5, 0.0), (0.2, 3.0)]), Err(LutError::NotMonotone));
        assert_eq!(InverseLut::new(&[(0.0, 0.0), (1.0, 0.0)]), Err(LutError::NoMotion));
        assert_eq!(InverseLut::new(&[(0.0, 2.0), (1.0, 10.0)]), Err(LutError::NoStandstill));
    }

    #[test]
    fn bad_input_stops_the_motors() {
        let mut drive = DriveController::new(PidGains::default(), InverseLut::ga12_n20());
        assert_ne!(drive.step([5.0; 3], [0.0; 3], 0.005), [0.0; 3]);
        assert_eq!(drive.step([f32::NAN, 0.0, 0.0], [0.0; 3], 0.005), [0.0; 3]);
        assert_eq!(drive.step([5.0; 3], [0.0; 3], 0.0), [0.0; 3]);
        assert_eq!(drive.step([5.0; 3], [0.0; 3], 0.3), [0.0; 3], "a stalled loop");
    }

    #[test]
    fn a_zero_set_point_stops_the_wheel_whatever_the_encoder_says() {
        let mut drive = DriveController::new(PidGains::default(), InverseLut::ga12_n20());
        for _ in 0..100 {
            drive.step([4.0, 0.0, -4.0], [3.0, 0.0, -3.0], 0.005);
        }
        for noise in [0.01f32, -0.01, 0.02] {
            let duty = drive.step([0.0; 3], [noise, -noise, 0.3], 0.005);
            assert_eq!(duty, [0.0; 3]);
        }
        // No integrator survives the stop.
        let after = drive.step([1.0, 0.0, 0.0], [1.0, 0.0, 0.0], 0.005);
        assert!((after[0] - drive.lut().duty_for(1.0)).abs() < 1e-6, "{after:?}");
    }
}
