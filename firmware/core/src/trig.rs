//! sin/cos/sqrt without libm (`core` has no transcendental functions on
//! `no_std`). Accurate to ~1e-6, plenty for control.

use core::f32::consts::{FRAC_PI_2, PI, TAU};

/// Wraps an angle to (−π, π].
pub(crate) fn wrap(a: f32) -> f32 {
    let mut a = a % TAU;
    if a > PI {
        a -= TAU;
    } else if a <= -PI {
        a += TAU;
    }
    a
}

/// sin(x) by range reduction to [−π/2, π/2] and a 9th-order Taylor polynomial.
pub(crate) fn sin(x: f32) -> f32 {
    let mut x = wrap(x);
    if x > FRAC_PI_2 {
        x = PI - x;
    } else if x < -FRAC_PI_2 {
        x = -PI - x;
    }
    let x2 = x * x;
    x * (1.0 - x2 / 6.0 * (1.0 - x2 / 20.0 * (1.0 - x2 / 42.0 * (1.0 - x2 / 72.0))))
}

/// cos(x) = sin(x + π/2).
pub(crate) fn cos(x: f32) -> f32 {
    sin(x + FRAC_PI_2)
}

/// Square root by Newton iterations from the bit-level estimate.
pub(crate) fn sqrt(x: f32) -> f32 {
    if x <= 0.0 {
        return 0.0;
    }
    let mut y = f32::from_bits((x.to_bits() >> 1) + 0x1fc0_0000);
    for _ in 0..4 {
        y = 0.5 * (y + x / y);
    }
    y
}

/// atan2(y, x) in (−π, π], accurate to ~1e-6 rad; `atan2(0, 0)` is 0.
pub(crate) fn atan2(y: f32, x: f32) -> f32 {
    if x == 0.0 && y == 0.0 {
        return 0.0;
    }
    // Reduce to the first octant: |z| ≤ 1 with z = min/max of |x|, |y|.
    let (ax, ay) = (x.abs(), y.abs());
    let swap = ay > ax;
    let z = if swap { ax / ay } else { ay / ax };
    let mut a = atan_unit(z);
    if swap {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 { -a } else { a }
}

/// atan(z) for 0 ≤ z ≤ 1: shift by π/6 when z > tan 15° (atan z = π/6 + atan((√3·z − 1)
/// / (√3 + z))), then the Taylor series, whose 13th-order remainder is below 1e-8 there.
fn atan_unit(z: f32) -> f32 {
    const TAN_15: f32 = 0.267_949_2;
    const SQRT_3: f32 = 1.732_050_8;
    let (z, offset) = if z > TAN_15 {
        ((SQRT_3 * z - 1.0) / (SQRT_3 + z), core::f32::consts::FRAC_PI_6)
    } else {
        (z, 0.0)
    };
    let z2 = z * z;
    let series = z
        * (1.0
            - z2 * (1.0 / 3.0
                - z2 * (1.0 / 5.0 - z2 * (1.0 / 7.0 - z2 * (1.0 / 9.0 - z2 / 11.0)))));
    offset + series
}

/// A finite value above zero (time steps, variances).
pub(crate) fn positive(x: f32) -> bool {
    x.is_finite() && x > 0.0
}

/// f64 → f32, rounding to the nearest (the calibration fits run in f64, the firmware in f32).
#[expect(clippy::cast_possible_truncation, reason = "narrowing to f32 is the point")]
pub(crate) fn narrow(x: f64) -> f32 {
    x as f32
}

/// Square root in f64 by Newton iterations (calibration fits run in f64).
pub(crate) fn sqrt_f64(x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    // Scale into f32's comfortable range by powers of four (√ scales by two), start from
    // the f32 root (within 1e-7) and let three Newton steps reach f64 precision.
    let (mut m, mut scale) = (x, 1.0f64);
    while m > 1e30 {
        m /= 1e32;
        scale *= 1e16;
    }
    while m < 1e-30 {
        m *= 1e32;
        scale /= 1e16;
    }
    let mut y = f64::from(sqrt(narrow(m)));
    for _ in 0..3 {
        y = 0.5 * (y + m / y);
    }
    y * scale
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    #[test]
    fn matches_std() {
        for i in -700..700 {
            let x = i as f32 * 0.01;
            assert!((sin(x) - x.sin()).abs() < 2e-5, "sin {x}");
            assert!((cos(x) - x.cos()).abs() < 2e-5, "cos {x}");
        }
        for v in [1e-4f32, 0.25, 1.0, 2.0, 123.0] {
            assert!((sqrt(v) - v.sqrt()).abs() < 1e-5 * v.max(1.0));
        }
        for v in [1e-6f64, 0.3, 2.0, 1.5e4] {
            assert!((sqrt_f64(v) - v.sqrt()).abs() < 1e-12 * v.max(1.0), "sqrt {v}");
        }
        for v in [1e-50f64, 3e-41, 5e38, 1e120] {
            assert!((sqrt_f64(v) / v.sqrt() - 1.0).abs() < 1e-12, "sqrt {v}: {}", sqrt_f64(v));
        }
        for i in 0..720 {
            let a = (i as f32).to_radians() * 0.5 - PI + 1e-3;
            for r in [1e-3f32, 1.0, 40.0] {
                let (y, x) = (r * a.sin(), r * a.cos());
                let d = wrap(atan2(y, x) - y.atan2(x));
                assert!(d.abs() < 2e-6, "atan2({y}, {x}): {d}");
            }
        }
        assert!(atan2(0.0, 0.0).abs() < f32::MIN_POSITIVE);
        assert!((atan2(0.0, -1.0) - PI).abs() < 1e-6);
    }
}
