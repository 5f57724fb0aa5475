//! Battery monitoring (seed §2): a 3S LiPo through a 100 kΩ / 20 kΩ divider into the ADC.
//!
//! The ADC sees `V_bat · 20 / (100 + 20)`, so `V_bat = 6 · V_adc`; a full pack (12.6 V)
//! reads 2.1 V, inside the ESP32-C3's 0–2.5 V range at 11 dB attenuation. Motor current
//! makes the reading sag and jump, so it is low-pass filtered (time constant
//! `filter_s`), and the pack counts as low only after the filtered voltage stayed below
//! `low_v` for `trip_after_s`. Low is latched: a resting LiPo recovers a few hundred
//! millivolts when the load stops, which must not restart the motors. The robot then stops
//! and reports [`FailureReason::LowBattery`](protocol::FailureReason::LowBattery).
//!
//! A reading far below any voltage the robot could run on (`min_plausible_v`: the 5 V
//! regulator drops out first) is a loose wire, not an empty pack: it is ignored and counted.
//!
//! ```
//! use firmware_core::battery::{BatteryConfig, BatteryMonitor, BatteryState};
//! let mut battery = BatteryMonitor::new(BatteryConfig::default());
//! assert_eq!(battery.update_adc_mv(2000, 0.1), BatteryState::Ok); // 12.0 V
//! for _ in 0..100 {
//!     battery.update_adc_mv(1600, 0.1); // 9.6 V for 10 s
//! }
//! assert_eq!(battery.state(), BatteryState::Low);
//! assert_eq!(battery.update_adc_mv(1800, 0.1), BatteryState::Low); // latched
//! ```

/// The longest time one reading stands for, seconds.
const MAX_READING_S: f32 = 0.5;

/// Monitor settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryConfig {
    /// `V_bat / V_adc` of the divider: (100 kΩ + 20 kΩ) / 20 kΩ.
    pub divider_ratio: f32,
    /// Low below this pack voltage (3S: 3.3 V per cell).
    pub low_v: f32,
    /// Low only after this long below `low_v`, seconds.
    pub trip_after_s: f32,
    /// Low-pass time constant of the reading, seconds.
    pub filter_s: f32,
    /// Readings below this pack voltage are wiring faults, ignored and counted.
    pub min_plausible_v: f32,
}

impl Default for BatteryConfig {
    fn default() -> Self {
        Self {
            divider_ratio: 6.0,
            low_v: 9.9,
            trip_after_s: 2.0,
            filter_s: 0.5,
            min_plausible_v: 6.0,
        }
    }
}

/// The pack's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BatteryState {
    /// No reading yet.
    Unknown,
    /// Above the limit.
    Ok,
    /// Below the limit long enough: stop (latched until reboot).
    Low,
}

/// Filters the divider's readings and decides when the pack is low.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatteryMonitor {
    cfg: BatteryConfig,
    filtered_v: Option<f32>,
    below_s: f32,
    state: BatteryState,
    implausible: u32,
}

impl BatteryMonitor {
    /// A monitor with no reading yet.
    pub fn new(cfg: BatteryConfig) -> Self {
        Self { cfg, filtered_v: None, below_s: 0.0, state: BatteryState::Unknown, implausible: 0 }
    }

    /// One ADC reading in millivolts (calibrated by the HAL), `dt_s` after the last one.
    pub fn update_adc_mv(&mut self, adc_mv: u16, dt_s: f32) -> BatteryState {
        self.update_pack_v(f32::from(adc_mv) / 1000.0 * self.cfg.divider_ratio, dt_s)
    }

    /// One pack-voltage reading, `dt_s` after the last one.
    pub fn update_pack_v(&mut self, pack_v: f32, dt_s: f32) -> BatteryState {
        if !pack_v.is_finite() || pack_v < self.cfg.min_plausible_v {
            self.implausible = self.implausible.saturating_add(1);
            return self.state;
        }
        // One reading stands for at most half a second: after a gap in the readings, a
        // single sag must not latch the pack as low.
        let dt = if dt_s.is_finite() { dt_s.clamp(0.0, MAX_READING_S) } else { 0.0 };
        let v = match self.filtered_v {
            None => pack_v,
            Some(f) => f + (pack_v - f) * dt / (self.cfg.filter_s + dt),
        };
        self.filtered_v = Some(v);
        if self.state == BatteryState::Low {
            return self.state;
        }
        if v < self.cfg.low_v {
            self.below_s += dt;
        } else {
            self.below_s = 0.0;
        }
        self.state = if self.below_s >= self.cfg.trip_after_s {
            BatteryState::Low
        } else {
            BatteryState::Ok
        };
        self.state
    }

    /// The state after the last reading.
    pub fn state(&self) -> BatteryState {
        self.state
    }

    /// The filtered pack voltage (NaN before the first plausible reading).
    pub fn voltage_v(&self) -> f32 {
        self.filtered_v.unwrap_or(f32::NAN)
    }

    /// Readings ignored as wiring faults.
    pub fn implausible_readings(&self) -> u32 {
        self.implausible
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_short_sag_or_a_loose_wire_is_not_low() {
        let mut b = BatteryMonitor::new(BatteryConfig::default());
        assert_eq!(b.state(), BatteryState::Unknown);
        assert!(b.voltage_v().is_nan());
        b.update_pack_v(11.5, 0.1);
        // A 1 s sag to 9.0 V under a motor start.
        for _ in 0..10 {
            b.update_pack_v(9.0, 0.1);
        }
        for _ in 0..5 {
            b.update_pack_v(11.4, 0.1);
        }
        assert_eq!(b.state(), BatteryState::Ok);
        // A loose wire reads 0 V: ignored, counted, the filter untouched.
        let before = b.voltage_v();
        for _ in 0..50 {
            assert_eq!(b.update_adc_mv(0, 0.1), BatteryState::Ok);
        }
        assert_eq!(b.implausible_readings(), 50);
        assert_eq!(b.voltage_v().to_bits(), before.to_bits());
        assert_eq!(b.update_pack_v(f32::NAN, 0.1), BatteryState::Ok);
    }

    #[test]
    fn one_sag_after_a_gap_does_not_latch() {
        let mut b = BatteryMonitor::new(BatteryConfig::default());
        b.update_pack_v(11.5, 0.0);
        assert_eq!(b.update_pack_v(9.0, 2.5), BatteryState::Ok, "one reading after 2.5 s");
        for _ in 0..3 {
            assert_eq!(b.update_pack_v(9.0, 2.5), BatteryState::Ok);
        }
        assert_eq!(b.update_pack_v(9.0, 2.5), BatteryState::Low, "2 s below, in half seconds");
    }
}
