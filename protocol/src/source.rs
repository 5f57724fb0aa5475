//! Order within one source: sequence numbers and stamps are compared only with earlier
//! ones *of the same source*, and one forged message must never silence the real sender.
//!
//! Every receiver that keeps "the latest seen" per sender uses these guards, so the rule
//! is written once:
//!
//! * [`SeqGuard`] for per-robot scan sequence numbers. A sequence belongs to a *boot
//!   epoch* (`Scan::boot`, a number the robot draws at power-up): a new epoch restarts the
//!   sequence. Within an epoch a sequence must increase, by at most
//!   [`MAX_SEQ_STEP`] at a time (a few lost scans); a larger step is held as a *candidate*
//!   and accepted only when the next message continues from it. So `seq = u32::MAX` from a
//!   forger is rejected and the real robot's next scan, which continues from what was
//!   accepted, goes through.
//! * [`StampGuard`] for stamps of one clock (a robot's pose estimates, a camera's
//!   sightings): a small step back is a reordered message (stale); a jump of more than the
//!   guard's limit in either direction (a far-future forgery, or a reboot that restarted
//!   the clock) is held the same way until a second stamp confirms it.
//!
//! ```
//! use protocol::source::{SeqGuard, Admit};
//! let mut g = SeqGuard::default();
//! assert_eq!(g.admit(7, 0), Ok(Admit::Restarted)); // the first scan heard
//! assert_eq!(g.admit(7, 1), Ok(Admit::Accepted));
//! assert!(g.admit(7, u32::MAX).is_err()); // forged: held, not accepted
//! assert_eq!(g.admit(7, 2), Ok(Admit::Accepted)); // the real robot goes on
//! assert!(g.admit(7, 2).is_err()); // a replay is stale
//! assert_eq!(g.admit(8, 0), Ok(Admit::Restarted)); // a reboot starts a new epoch
//! ```

use crate::msg::Timestamp;

/// Largest forward step of a scan sequence accepted without confirmation.
pub const MAX_SEQ_STEP: u32 = 64;

/// How an accepted message relates to the ones before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    /// The next one in order.
    Accepted,
    /// The first message of a new boot epoch (or the first one at all).
    Restarted,
    /// A jump confirmed by a second message continuing from it.
    Resynced,
}

/// Why a message is out of order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum OutOfOrder {
    /// Not newer than what was accepted (a reordered or replayed message).
    #[error("stale: {got} is not after {last}")]
    Stale {
        /// The latest accepted value.
        last: u64,
        /// The value received.
        got: u64,
    },
    /// Too far from what was accepted; held until a second message confirms it.
    #[error("jump from {last} to {got}: held until confirmed")]
    Jump {
        /// The latest accepted value.
        last: u64,
        /// The value received.
        got: u64,
    },
}

/// Scan sequence numbers of one robot (see the module docs).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqGuard {
    /// Last accepted (boot epoch, sequence).
    last: Option<(u32, u32)>,
    /// A jump seen once, waiting for confirmation.
    candidate: Option<u32>,
}

impl SeqGuard {
    /// Checks `(boot, seq)` and, when it is accepted, remembers it.
    pub fn admit(&mut self, boot: u32, seq: u32) -> Result<Admit, OutOfOrder> {
        let Some((last_boot, last)) = self.last else {
            self.last = Some((boot, seq));
            return Ok(Admit::Restarted);
        };
        if boot != last_boot {
            // A reboot. A forger can claim one too, but only for its own message: the real
            // robot's next scan, in its own epoch, is a "reboot" again and goes through.
            self.last = Some((boot, seq));
            self.candidate = None;
            return Ok(Admit::Restarted);
        }
        if seq <= last {
            return Err(OutOfOrder::Stale { last: u64::from(last), got: u64::from(seq) });
        }
        if seq - last <= MAX_SEQ_STEP {
            self.last = Some((boot, seq));
            self.candidate = None;
            return Ok(Admit::Accepted);
        }
        if let Some(c) = self.candidate
            && seq > c
            && seq - c <= MAX_SEQ_STEP
        {
            self.last = Some((boot, seq));
            self.candidate = None;
            return Ok(Admit::Resynced);
        }
        self.candidate = Some(seq);
        Err(OutOfOrder::Jump { last: u64::from(last), got: u64::from(seq) })
    }

    /// The last accepted (boot epoch, sequence).
    pub fn last(&self) -> Option<(u32, u32)> {
        self.last
    }

    /// Whether `(boot, seq)` is at or before what was accepted in the same epoch.
    pub fn has_seen(&self, boot: u32, seq: u32) -> bool {
        self.last.is_some_and(|(b, s)| b == boot && seq <= s)
    }

    /// Forgets everything (a map reset).
    pub fn clear(&mut self) {
        *self = Self::default();
    }
}

/// Stamps of one clock (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StampGuard {
    max_jump_us: u64,
    last: Option<Timestamp>,
    candidate: Option<Timestamp>,
}

impl StampGuard {
    /// A guard accepting steps up to `max_jump_us` microseconds without confirmation.
    pub fn new(max_jump_us: u64) -> Self {
        Self { max_jump_us, last: None, candidate: None }
    }

    /// Checks `stamp` and remembers it when accepted.
    pub fn admit(&mut self, stamp: Timestamp) -> Result<Admit, OutOfOrder> {
        let Some(last) = self.last else {
            self.last = Some(stamp);
            return Ok(Admit::Restarted);
        };
        let (l, s) = (last.micros, stamp.micros);
        if s >= l && s - l <= self.max_jump_us {
            self.last = Some(stamp);
            self.candidate = None;
            return Ok(Admit::Accepted);
        }
        if s < l && l - s <= self.max_jump_us {
            return Err(OutOfOrder::Stale { last: l, got: s });
        }
        if let Some(c) = self.candidate
            && s >= c.micros
            && s - c.micros <= self.max_jump_us
        {
            self.last = Some(stamp);
            self.candidate = None;
            return Ok(Admit::Resynced);
        }
        self.candidate = Some(stamp);
        Err(OutOfOrder::Jump { last: l, got: s })
    }

    /// The last accepted stamp.
    pub fn last(&self) -> Option<Timestamp> {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(s: u64) -> Timestamp {
        Timestamp { micros: s * 1_000_000 }
    }

    #[test]
    fn a_forged_future_stamp_does_not_silence_the_clock() {
        let mut g = StampGuard::new(60_000_000);
        assert!(g.admit(t(10)).is_ok());
        assert!(g.admit(t(11)).is_ok());
        assert!(matches!(g.admit(t(1_000_000)), Err(OutOfOrder::Jump { .. })));
        assert_eq!(g.admit(t(12)), Ok(Admit::Accepted));
        assert!(matches!(g.admit(t(11)), Err(OutOfOrder::Stale { .. })));
    }

    #[test]
    fn a_reboot_of_the_clock_is_confirmed_then_followed() {
        let mut g = StampGuard::new(60_000_000);
        assert!(g.admit(t(5_000)).is_ok());
        assert!(g.admit(t(1)).is_err());
        assert_eq!(g.admit(t(2)), Ok(Admit::Resynced));
        assert_eq!(g.admit(t(3)), Ok(Admit::Accepted));
    }

    #[test]
    fn lost_scans_are_fine_and_a_real_long_gap_resyncs() {
        let mut g = SeqGuard::default();
        assert!(g.admit(1, 0).is_ok());
        assert_eq!(g.admit(1, 50), Ok(Admit::Accepted));
        assert!(g.admit(1, 500).is_err());
        assert_eq!(g.admit(1, 501), Ok(Admit::Resynced));
        assert!(g.has_seen(1, 400));
        assert!(!g.has_seen(2, 400));
    }
}
