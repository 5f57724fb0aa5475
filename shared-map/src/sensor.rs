//! Range sensor model: how noisy a reading is at a given range.
//!
//! The VL53L0X datasheet (and the seed's Webots lookup table) give the standard deviation
//! as a fraction of the range: 3 % up to 1.2 m, rising linearly to 5 % at 2 m. Between table
//! points the fraction is interpolated linearly; beyond the ends it is held constant.

use serde::{Deserialize, Serialize};

/// Range noise as a piecewise-linear table of (range m, σ as a fraction of range).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeNoise {
    /// Table points, sorted by range.
    pub table: Vec<(f64, f64)>,
}

impl Default for RangeNoise {
    /// VL53L0X: 3 % at ≤ 1.2 m, 5 % at 2 m.
    fn default() -> Self {
        Self { table: vec![(0.0, 0.03), (1.2, 0.03), (2.0, 0.05)] }
    }
}

impl RangeNoise {
    /// Standard deviation of one reading at `range_m`, metres.
    ///
    /// ```
    /// let noise = shared_map::RangeNoise::default();
    /// assert!((noise.sigma_m(1.0) - 0.03).abs() < 1e-12);
    /// assert!((noise.sigma_m(1.6) - 1.6 * 0.04).abs() < 1e-12);
    /// assert!((noise.sigma_m(2.0) - 0.10).abs() < 1e-12);
    /// ```
    pub fn sigma_m(&self, range_m: f64) -> f64 {
        self.fraction(range_m) * range_m.max(0.0)
    }

    fn fraction(&self, r: f64) -> f64 {
        let t = &self.table;
        match t.len() {
            0 => 0.0,
            1 => t[0].1,
            _ => {
                if r <= t[0].0 {
                    return t[0].1;
                }
                for w in t.windows(2) {
                    let ((r0, f0), (r1, f1)) = (w[0], w[1]);
                    if r <= r1 {
                        let k = if r1 > r0 { (r - r0) / (r1 - r0) } else { 1.0 };
                        return f0 + k * (f1 - f0);
                    }
                }
                t[t.len() - 1].1
            }
        }
    }
}
