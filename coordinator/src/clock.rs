//! The fleet clock: one timeline built from many sources' stamps, compared only within a
//! source.
//!
//! The coordinator has no clock of its own that means anything to the fleet (in simulation
//! time runs hundreds of times faster than the wall clock), so it follows its inputs. Taking
//! the largest stamp over every publisher, as it once did, lets one skewed or forged clock
//! own the fleet: a stamp a year ahead stops every blacklist expiry for a year, and a robot
//! two hours ahead freezes the clock for two hours when it goes quiet.
//!
//! Instead every source (a robot) keeps an **offset** into the fleet timeline:
//!
//! * the clock starts (after start, or a resume from a snapshot) at the first source whose
//!   clock is seen *running*: two stamps of one source in a row, rising by at most
//!   [`FleetClock::ALIGN_US`]. That source is taken at face value (offset 0; after a
//!   resume the clock moves on to its stamp if that is later), so a simulator's clock and
//!   the coordinator's stay equal to the microsecond — the lock-step depends on it, also
//!   after a restart. A lone forged stamp, or the same forged message repeated, heard
//!   before any robot (a coordinator that came up during a flood), never starts it;
//! * a source whose stamp is within [`FleetClock::ALIGN_US`] of the fleet clock joins with
//!   offset 0; otherwise (a robot whose clock differs by hours) its offset maps its stamp
//!   onto the current fleet time;
//! * a mapped stamp more than `ALIGN_US` ahead of or behind the fleet clock (a forged stamp,
//!   a reboot that restarted the robot's clock, a clock jump) re-anchors that source only:
//!   to offset 0 if its raw stamp is close to the fleet clock, else onto the fleet time.
//!   The fleet clock itself moves by at most `ALIGN_US` per message.
//!
//! The fleet clock is the largest mapped stamp, so it only moves forward, at the pace of
//! its fastest honest source.
//!
//! ```
//! use coordinator::clock::FleetClock;
//! use protocol::{RobotId, Timestamp};
//! let s = |secs: u64| Timestamp { micros: secs * 1_000_000 };
//! let mut clock = FleetClock::default();
//! clock.observe(RobotId(0), s(99));
//! clock.observe(RobotId(0), s(100)); // robot 0's clock runs: the fleet clock starts on it
//! clock.observe(RobotId(1), s(100 + 7_200)); // two hours ahead: mapped onto t = 100 s
//! assert_eq!(clock.now(), s(100));
//! clock.observe(RobotId(1), s(100 + 7_260));
//! assert_eq!(clock.now(), s(160)); // robot 1 alone moves the clock on
//! clock.observe(RobotId(0), s(u64::MAX / 2_000_000)); // a forged stamp re-anchors robot 0 only
//! assert_eq!(clock.now(), s(160));
//! ```

use protocol::{RobotId, Timestamp};
use std::collections::BTreeMap;

/// One source's mapping into the fleet timeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Source {
    /// Fleet time minus source time, µs.
    offset_us: i128,
}

/// The fleet clock (see the module docs).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct FleetClock {
    now: Option<u64>,
    /// Not started yet since start or resume.
    fresh: bool,
    /// Until started: each source's last stamp, µs.
    candidates: BTreeMap<RobotId, u64>,
    sources: BTreeMap<RobotId, Source>,
    reanchors: u64,
}

impl FleetClock {
    /// Largest disagreement between a source and the fleet clock taken at face value, µs.
    pub const ALIGN_US: u64 = 60_000_000;

    /// A clock that starts at `now` (a resumed coordinator's snapshot time).
    pub fn starting_at(now: Timestamp) -> Self {
        Self { now: Some(now.micros), fresh: true, ..Self::default() }
    }

    /// Takes a stamp of `source` and returns it in fleet time.
    pub fn observe(&mut self, source: RobotId, stamp: Timestamp) -> Timestamp {
        let raw = i128::from(stamp.micros);
        let now = match self.now {
            Some(now) if !self.fresh => now,
            resumed => {
                let previous = self.candidates.insert(source, stamp.micros);
                let running = previous
                    .is_some_and(|p| stamp.micros > p && stamp.micros - p <= Self::ALIGN_US);
                if running {
                    self.fresh = false;
                    self.candidates.clear();
                    self.now = Some(resumed.unwrap_or(0).max(stamp.micros));
                    self.sources.insert(source, Source { offset_us: 0 });
                }
                return stamp;
            }
        };
        let now_i = i128::from(now);
        let align = i128::from(Self::ALIGN_US);
        let anchor = |raw: i128| if (raw - now_i).abs() <= align { 0 } else { now_i - raw };
        let entry = self.sources.entry(source).or_insert_with(|| Source { offset_us: anchor(raw) });
        let mut mapped = raw + entry.offset_us;
        if (mapped - now_i).abs() > align {
            entry.offset_us = anchor(raw);
            mapped = raw + entry.offset_us;
            self.reanchors += 1;
        }
        let mapped = u64::try_from(mapped.max(0)).unwrap_or(u64::MAX);
        self.now = Some(now.max(mapped));
        Timestamp { micros: mapped }
    }

    /// The fleet time: the latest mapped stamp (zero before any input).
    pub fn now(&self) -> Timestamp {
        Timestamp { micros: self.now.unwrap_or(0) }
    }

    /// How often a source was re-anchored (clock jumps, forged stamps).
    pub fn reanchors(&self) -> u64 {
        self.reanchors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(secs: u64) -> Timestamp {
        Timestamp { micros: secs * 1_000_000 }
    }

    #[test]
    fn one_shared_clock_is_followed_exactly() {
        let mut c = FleetClock::default();
        for t in 0..100u64 {
            let stamp = Timestamp { micros: t * 1_234_567 + 1 };
            assert_eq!(c.observe(RobotId(u16::try_from(t % 3).unwrap_or(0)), stamp), stamp);
            // It starts once one source has shown two rising stamps (t = 3: source 0 again).
            if t >= 3 {
                assert_eq!(c.now(), stamp);
            }
        }
        assert_eq!(c.reanchors(), 0);
    }

    #[test]
    fn a_robot_two_hours_ahead_keeps_the_clock_going_when_the_other_goes_quiet() {
        let mut c = FleetClock::default();
        c.observe(RobotId(0), s(999));
        c.observe(RobotId(0), s(1_000));
        c.observe(RobotId(1), s(1_000 + 7_200));
        for k in 1..=10 {
            c.observe(RobotId(0), s(1_000 + k));
            c.observe(RobotId(1), s(1_000 + 7_200 + k));
        }
        assert_eq!(c.now(), s(1_010));
        // Robot 0 stops; robot 1 alone still moves time on, at its own pace.
        for k in 11..=600 {
            c.observe(RobotId(1), s(1_000 + 7_200 + k));
        }
        assert_eq!(c.now(), s(1_600));
    }

    #[test]
    fn a_resumed_clock_follows_the_first_robot_then_guards_the_rest() {
        let mut c = FleetClock::starting_at(s(500));
        c.observe(RobotId(0), s(739));
        assert_eq!(
            c.observe(RobotId(0), s(740)),
            s(740),
            "time went on while the coordinator was down"
        );
        assert_eq!(c.now(), s(740));
        assert_eq!(c.observe(RobotId(1), s(741)), s(741));
        assert_eq!(c.observe(RobotId(2), s(9_000)), s(741), "an outlier joins on the fleet's time");
    }

    #[test]
    fn a_reboot_or_a_forgery_never_moves_the_clock_far() {
        let mut c = FleetClock::starting_at(s(500));
        c.observe(RobotId(0), s(499));
        c.observe(RobotId(0), s(500));
        assert_eq!(c.observe(RobotId(0), s(3)), s(500), "rebooted clock mapped onto fleet time");
        assert_eq!(c.observe(RobotId(0), s(4)), s(501));
        c.observe(RobotId(0), Timestamp { micros: u64::MAX });
        assert_eq!(c.now(), s(501));
        assert_eq!(c.observe(RobotId(0), s(5)), s(501), "back to the real stream");
        assert!(c.reanchors() >= 3);
    }

    #[test]
    fn a_forged_stamp_heard_before_any_robot_does_not_start_the_clock() {
        // A coordinator coming up during a flood: the same far-future forgery, again and
        // again, before the first real robot speaks.
        let mut c = FleetClock::default();
        let forged = Timestamp { micros: u64::MAX / 2 };
        for _ in 0..5 {
            c.observe(RobotId(0), forged);
        }
        assert_eq!(c.now(), s(0), "a repeated stamp is not a running clock");
        c.observe(RobotId(0), s(1));
        c.observe(RobotId(1), s(1));
        c.observe(RobotId(1), s(2));
        assert_eq!(c.now(), s(2), "the real robots start it");
        c.observe(RobotId(0), forged);
        assert_eq!(c.now(), s(2));
    }
}
