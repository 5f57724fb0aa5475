//! Three-wheel omni drive (seed §3).
//!
//! The robot carries three omni wheels at 120°, `wheel_base_m` from its centre. Its state
//! is (x, y, θ); the input a global velocity (vx, vy, ω). That velocity is rotated into
//! the robot frame (X forward towards the ranger, Y left), then
//!
//! ```text
//!   u = (1 / r_wheel) · [[   1,      0,     −R ],
//!                        [ −1/2, −sin 60°,  −R ],
//!                        [ −1/2,  sin 60°,  −R ]] · (vx_r, vy_r, ω)
//! ```
//!
//! gives the wheel speeds. **Saturation** scales all three by one common factor when any
//! exceeds its limit: the robot slows down but keeps its direction (clipping one wheel
//! would make it drift sideways).

use crate::trig::{cos, sin};

const SIN_60: f32 = 0.866_025_4;

/// Wheel layout and limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OmniGeometry {
    /// Wheel radius, metres.
    pub wheel_radius_m: f32,
    /// Distance from the robot centre to each wheel, metres.
    pub wheel_base_m: f32,
    /// Largest wheel speed, rad/s.
    pub max_wheel_speed_rad_s: f32,
}

impl Default for OmniGeometry {
    /// The seed's robot: 38 mm omni wheels, 7 cm from the centre, GA12-N20 1:150 motors
    /// (~100 rpm at 12 V, so ~10 rad/s).
    fn default() -> Self {
        Self { wheel_radius_m: 0.019, wheel_base_m: 0.07, max_wheel_speed_rad_s: 10.0 }
    }
}

/// A velocity in the robot frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BodyVelocity {
    /// Forward, m/s.
    pub vx_m_s: f32,
    /// Left, m/s.
    pub vy_m_s: f32,
    /// Counter-clockwise, rad/s.
    pub omega_rad_s: f32,
}

/// Wheel speeds, rad/s, wheels 1..3.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds(pub [f32; 3]);

/// A global-frame velocity (map X east, Y north) expressed in the robot frame at
/// `heading_rad`.
pub fn global_to_body(
    vx_m_s: f32,
    vy_m_s: f32,
    omega_rad_s: f32,
    heading_rad: f32,
) -> BodyVelocity {
    let (s, c) = (sin(heading_rad), cos(heading_rad));
    BodyVelocity { vx_m_s: c * vx_m_s + s * vy_m_s, vy_m_s: -s * vx_m_s + c * vy_m_s, omega_rad_s }
}

/// A robot-frame velocity in the global frame: `(vx, vy, ω)`.
pub fn body_to_global(v: BodyVelocity, heading_rad: f32) -> (f32, f32, f32) {
    let (s, c) = (sin(heading_rad), cos(heading_rad));
    (c * v.vx_m_s - s * v.vy_m_s, s * v.vx_m_s + c * v.vy_m_s, v.omega_rad_s)
}

/// Wheel speeds for a body velocity (no saturation).
pub fn body_to_wheels(geo: &OmniGeometry, v: BodyVelocity) -> WheelSpeeds {
    let r = geo.wheel_base_m * v.omega_rad_s;
    let k = 1.0 / geo.wheel_radius_m;
    WheelSpeeds([
        k * (v.vx_m_s - r),
        k * (-0.5 * v.vx_m_s - SIN_60 * v.vy_m_s - r),
        k * (-0.5 * v.vx_m_s + SIN_60 * v.vy_m_s - r),
    ])
}

/// The body velocity that wheel speeds produce (the inverse of [`body_to_wheels`]).
pub fn wheels_to_body(geo: &OmniGeometry, w: WheelSpeeds) -> BodyVelocity {
    let [a, b, c] = w.0.map(|u| u * geo.wheel_radius_m);
    BodyVelocity {
        vx_m_s: (2.0 * a - b - c) / 3.0,
        vy_m_s: (c - b) / (2.0 * SIN_60),
        omega_rad_s: -(a + b + c) / (3.0 * geo.wheel_base_m),
    }
}

/// Scales all wheels by one factor so none exceeds `max`; returns the speeds and the
/// factor applied (1 when nothing saturated).
pub fn saturate(w: WheelSpeeds, max_rad_s: f32) -> (WheelSpeeds, f32) {
    let peak = w.0.iter().fold(0.0f32, |m, u| m.max(u.abs()));
    if peak <= max_rad_s || peak == 0.0 {
        return (w, 1.0);
    }
    let k = max_rad_s / peak;
    (WheelSpeeds(w.0.map(|u| u * k)), k)
}

/// Global velocity → saturated wheel speeds, in one step.
pub fn command(
    geo: &OmniGeometry,
    vx_m_s: f32,
    vy_m_s: f32,
    omega_rad_s: f32,
    heading_rad: f32,
) -> WheelSpeeds {
    saturate(
        body_to_wheels(geo, global_to_body(vx_m_s, vy_m_s, omega_rad_s, heading_rad)),
        geo.max_wheel_speed_rad_s,
    )
    .0
}
