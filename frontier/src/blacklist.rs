//! Frontiers that failed, set aside for a while.
//!
//! `explore_lite` blacklists a goal when `move_base` aborts it or when the robot made no
//! progress towards it for `progress_timeout`, for good. Here a frontier is blacklisted
//! when it failed: its robot got stuck on the way, or the scan at its goal made almost
//! nothing known (`no_progress_m2`: the frontier cannot be resolved from the best spot
//! known to reach it). Each entry expires after `blacklist_expiry_s`, since another
//! robot's map may have opened a better way, and the same frontier failing again doubles
//! its time (up to 64×). A frontier is on the blacklist when its point lies within
//! `blacklist_tolerance_m` of an entry along x and along y, as in explore_lite.
//!
//! A blacklist delays; it does not end exploration. A frontier that failed
//! [`GIVE_UP_AFTER`] times is *given up*: only then may exploration end with it left, and
//! it counts as unreachable in the report.
//!
//! ```
//! use frontier::{FrontierBlacklist, FrontierConfig};
//! use shared_map::Point2;
//! let cfg = FrontierConfig::default();
//! let mut list = FrontierBlacklist::default();
//! list.insert(Point2::new(1.0, 1.0), 0.0, &cfg);
//! assert!(list.contains(Point2::new(1.1, 0.9), 10.0, &cfg));
//! assert!(!list.contains(Point2::new(1.5, 1.0), 10.0, &cfg));
//! // It expires…
//! assert!(!list.contains(Point2::new(1.0, 1.0), 600.0, &cfg));
//! // …and failing again sets it aside twice as long.
//! list.insert(Point2::new(1.0, 1.0), 600.0, &cfg);
//! assert!(list.contains(Point2::new(1.0, 1.0), 600.0 + 1199.0, &cfg));
//! // The third failure gives it up.
//! assert!(!list.given_up(Point2::new(1.0, 1.0), &cfg));
//! list.insert(Point2::new(1.0, 1.0), 1800.0, &cfg);
//! assert!(list.given_up(Point2::new(1.0, 1.0), &cfg));
//! ```

use crate::config::FrontierConfig;
use shared_map::Point2;

#[derive(Debug, Clone, PartialEq)]
struct Entry {
    point: Point2,
    until_s: f64,
    strikes: u32,
}

/// Failed frontiers with their expiry.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FrontierBlacklist {
    entries: Vec<Entry>,
}

/// The same frontier failing again doubles its time, up to 2^this.
const MAX_DOUBLINGS: u32 = 6;

/// Failures after which a frontier is given up (see the module docs).
pub const GIVE_UP_AFTER: u32 = 3;

impl FrontierBlacklist {
    fn near(a: Point2, b: Point2, cfg: &FrontierConfig) -> bool {
        (a.x - b.x).abs() < cfg.blacklist_tolerance_m
            && (a.y - b.y).abs() < cfg.blacklist_tolerance_m
    }

    /// Sets the frontier at `point` aside from `t_s` on.
    pub fn insert(&mut self, point: Point2, t_s: f64, cfg: &FrontierConfig) {
        if !point.is_finite() {
            return;
        }
        match self.entries.iter_mut().find(|e| Self::near(e.point, point, cfg)) {
            Some(e) => {
                e.strikes = (e.strikes + 1).min(MAX_DOUBLINGS);
                e.point = point;
                e.until_s = t_s + cfg.blacklist_expiry_s * f64::from(1u32 << e.strikes);
            }
            None => self.entries.push(Entry {
                point,
                until_s: t_s + cfg.blacklist_expiry_s,
                strikes: 0,
            }),
        }
    }

    /// Whether a frontier at `point` is set aside at `t_s`.
    pub fn contains(&self, point: Point2, t_s: f64, cfg: &FrontierConfig) -> bool {
        self.entries.iter().any(|e| t_s < e.until_s && Self::near(e.point, point, cfg))
    }

    /// Whether the frontier at `point` failed [`GIVE_UP_AFTER`] times or more.
    pub fn given_up(&self, point: Point2, cfg: &FrontierConfig) -> bool {
        self.entries
            .iter()
            .any(|e| e.strikes + 1 >= GIVE_UP_AFTER && Self::near(e.point, point, cfg))
    }

    /// Entries still in force at `t_s`.
    pub fn active(&self, t_s: f64) -> usize {
        self.entries.iter().filter(|e| t_s < e.until_s).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeated_failures_double_up_to_a_cap_without_overflow() {
        let cfg = FrontierConfig::default();
        let mut list = FrontierBlacklist::default();
        let p = Point2::new(2.0, -1.0);
        for k in 0..40 {
            list.insert(p, f64::from(k), &cfg);
        }
        let cap = f64::from(1u32 << MAX_DOUBLINGS) * cfg.blacklist_expiry_s;
        assert!(list.contains(p, 39.0 + cap - 1.0, &cfg));
        assert!(!list.contains(p, 39.0 + cap, &cfg));
        assert_eq!(list.active(40.0), 1);
        assert!(list.given_up(p, &cfg));
        // Non-finite points are never entered.
        list.insert(Point2::new(f64::NAN, 0.0), 0.0, &cfg);
        assert_eq!(list.active(40.0), 1);
    }
}
