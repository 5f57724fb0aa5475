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
    }
}
