//! Order within one source: sequence numbers and stamps are compared only with earlier
//! ones *of the same source*, and one forged message must never silence the real sender.
//!
//! Every receiver that keeps "the latest seen" per sender uses these guards, so the rule
//! is written once:
//!
//! * [`SeqGuard`] for per-robot scan sequence numbers. A sequence belongs to a *boot
//!   epoch* (`Scan::boot`, a number the robot draws at power-up): a new epoch restarts the
//!   sequence, and each epoch keeps its own last sequence. Within an epoch a sequence must
//!   increase, by at most [`MAX_SEQ_STEP`] at a time (a few lost scans); a larger step is
//!   held as a *candidate* and accepted only when the next message continues from it. So
//!   `seq = u32::MAX` from a forger is rejected, a forged "new epoch" is one injected
//!   scan, and the real robot's next scan, in order within its own epoch, goes through.
//! * [`StampGuard`] for stamps of one clock (a robot's pose estimates, a camera's
//!   sightings): a small step back is a reordered message (stale); a jump of more than the
//!   guard's limit in either direction (a far-future forgery, or a reboot that restarted
//!   the clock) is held the same way until a second stamp confirms it.
//!
//! * [`PlanGuard`] for the plans a robot is sent (`TargetAssignment::plan_epoch` and
//!   `plan_id`): a coordinator's plan ids only increase within its *plan epoch* (drawn
//!   when it starts a new exploration, kept when it resumes one), so an id at or below the
//!   newest one of its epoch is a delayed, reordered or repeated path, never to be driven.
//!   A new epoch (a new coordinator) is followed at once; a plan of an epoch that was
//!   superseded is stale, unless a second, later plan of that epoch confirms that it is
//!   the live one again: a forged epoch costs the real coordinator a plan, not the robot
//!   (and in the secure lab only the coordinator may send plans at all).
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

impl OutOfOrder {
    /// The reason a receiver counts it under.
    pub fn reason(&self) -> crate::msg::RejectReason {
        match self {
            Self::Stale { .. } => crate::msg::RejectReason::Stale,
            Self::Jump { .. } => crate::msg::RejectReason::Jump,
        }
    }
}

/// Boot epochs remembered per robot (the real one survives a few forged ones).
const EPOCHS: usize = 4;

/// Scan sequence numbers of one robot (see the module docs).
///
/// Each boot epoch keeps its own last sequence, so a forged "reboot" cannot make the real
/// epoch's next scan look stale: it stays in order with what that epoch sent. A sequence
/// back at 0 or 1 within one epoch (a robot that restarted without drawing a new epoch) is
/// held like a jump and followed once the next scan confirms it.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SeqGuard {
    /// (boot epoch, last accepted sequence), most recently used last.
    epochs: alloc::vec::Vec<(u32, u32)>,
    /// A jump seen once, waiting for confirmation: (boot epoch, sequence).
    candidate: Option<(u32, u32)>,
}

impl SeqGuard {
    /// What [`admit`](Self::admit) would say, without changing anything: check a message
    /// with this first, run the rest of its checks, then admit it.
    pub fn check(&self, boot: u32, seq: u32) -> Result<Admit, OutOfOrder> {
        let Some(&(_, last)) = self.epochs.iter().find(|(b, _)| *b == boot) else {
            return Ok(Admit::Restarted);
        };
        if seq > last && seq - last <= MAX_SEQ_STEP {
            return Ok(Admit::Accepted);
        }
        if seq <= last && seq > 1 {
            return Err(OutOfOrder::Stale { last: u64::from(last), got: u64::from(seq) });
        }
        if let Some((b, c)) = self.candidate
            && b == boot
            && seq > c
            && seq - c <= MAX_SEQ_STEP
        {
            return Ok(Admit::Resynced);
        }
        Err(OutOfOrder::Jump { last: u64::from(last), got: u64::from(seq) })
    }

    /// Checks `(boot, seq)`; remembers it when accepted, or as the jump to confirm.
    pub fn admit(&mut self, boot: u32, seq: u32) -> Result<Admit, OutOfOrder> {
        let verdict = self.check(boot, seq);
        match verdict {
            Ok(_) => {
                self.epochs.retain(|(b, _)| *b != boot);
                self.epochs.push((boot, seq));
                if self.epochs.len() > EPOCHS {
                    self.epochs.remove(0);
                }
                self.candidate = None;
            }
            Err(OutOfOrder::Jump { .. }) => self.candidate = Some((boot, seq)),
            Err(OutOfOrder::Stale { .. }) => {}
        }
        verdict
    }

    /// The last accepted (boot epoch, sequence).
    pub fn last(&self) -> Option<(u32, u32)> {
        self.epochs.last().copied()
    }

    /// Whether `(boot, seq)` is at or before what was accepted in that epoch.
    pub fn has_seen(&self, boot: u32, seq: u32) -> bool {
        self.epochs.iter().any(|&(b, s)| b == boot && seq <= s)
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

/// Plan epochs remembered per robot.
const PLAN_EPOCHS: usize = 4;

/// The plans one robot was sent (see the module docs): each epoch's newest plan id.
///
/// ```
/// use protocol::source::{Admit, PlanGuard};
/// let mut g = PlanGuard::default();
/// assert_eq!(g.admit(7, 3), Ok(Admit::Restarted)); // the first plan heard
/// assert_eq!(g.admit(7, 9), Ok(Admit::Accepted)); // ids grow by the other robots' plans
/// assert!(g.admit(7, 5).is_err()); // delayed behind plan 9: stale
/// assert!(g.admit(7, 9).is_err()); // a repeat
/// assert_eq!(g.admit(8, 1), Ok(Admit::Restarted)); // a new coordinator
/// assert!(g.admit(7, 10).is_err()); // a late plan of the old one: held
/// assert_eq!(g.admit(8, 2), Ok(Admit::Accepted));
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PlanGuard {
    /// (epoch, newest plan id), the current epoch first; no allocation (firmware).
    epochs: [Option<(u32, u32)>; PLAN_EPOCHS],
    /// A plan of a superseded epoch seen once: (epoch, plan id).
    candidate: Option<(u32, u32)>,
}

impl PlanGuard {
    /// What [`admit`](Self::admit) would say, without changing anything.
    pub fn check(&self, epoch: u32, plan_id: u32) -> Result<Admit, OutOfOrder> {
        let Some((current, newest)) = self.epochs[0] else { return Ok(Admit::Restarted) };
        let stale =
            |last: u32| OutOfOrder::Stale { last: u64::from(last), got: u64::from(plan_id) };
        if epoch == current {
            return if plan_id > newest { Ok(Admit::Accepted) } else { Err(stale(newest)) };
        }
        let Some((_, last)) = self.epochs.iter().flatten().find(|(e, _)| *e == epoch) else {
            return Ok(Admit::Restarted);
        };
        if plan_id <= *last {
            return Err(stale(*last));
        }
        match self.candidate {
            Some((e, c)) if e == epoch && plan_id > c => Ok(Admit::Resynced),
            _ => Err(OutOfOrder::Jump { last: u64::from(newest), got: u64::from(plan_id) }),
        }
    }

    /// Checks a plan; remembers it when accepted (its epoch becomes the current one), or
    /// as the candidate a later plan of its epoch may confirm.
    pub fn admit(&mut self, epoch: u32, plan_id: u32) -> Result<Admit, OutOfOrder> {
        let verdict = self.check(epoch, plan_id);
        match verdict {
            Ok(_) => {
                let mut kept = [None; PLAN_EPOCHS];
                kept[0] = Some((epoch, plan_id));
                let others = self.epochs.iter().flatten().filter(|(e, _)| *e != epoch);
                for (slot, &e) in kept[1..].iter_mut().zip(others) {
                    *slot = Some(e);
                }
                self.epochs = kept;
                self.candidate = None;
            }
            Err(OutOfOrder::Jump { .. }) => self.candidate = Some((epoch, plan_id)),
            Err(OutOfOrder::Stale { .. }) => {}
        }
        verdict
    }

    /// The newest accepted plan: (epoch, plan id).
    pub fn newest(&self) -> Option<(u32, u32)> {
        self.epochs[0]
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
    fn forged_epochs_and_jumps_cannot_poison_the_real_epoch() {
        let mut g = SeqGuard::default();
        assert!(g.admit(0, 5).is_ok());
        // A forged reboot, then a forged jump in the real epoch.
        assert_eq!(g.admit(1, 0), Ok(Admit::Restarted));
        assert!(g.admit(0, u32::MAX).is_err());
        assert!(g.admit(0, u32::MAX - 1).is_err());
        assert_eq!(g.admit(0, 6), Ok(Admit::Accepted), "the real robot goes on");
        // Four forged epochs push the real one out of memory: it comes back as a restart.
        for b in 10..14 {
            assert!(g.admit(b, 0).is_ok());
        }
        assert!(g.admit(0, 7).is_ok());
    }

    #[test]
    fn a_restart_without_a_new_epoch_is_followed_after_one_scan() {
        let mut g = SeqGuard::default();
        for seq in 0..=40 {
            assert!(g.admit(3, seq).is_ok());
        }
        assert!(g.admit(3, 0).is_err(), "held: it could be a replay");
        assert_eq!(g.admit(3, 1), Ok(Admit::Resynced));
        assert_eq!(g.admit(3, 2), Ok(Admit::Accepted));
        assert!(matches!(g.admit(3, 2), Err(OutOfOrder::Stale { .. })));
    }

    #[test]
    fn check_changes_nothing() {
        let mut g = SeqGuard::default();
        assert!(g.admit(1, 10).is_ok());
        assert_eq!(g.check(1, 11), Ok(Admit::Accepted));
        assert_eq!(g.check(1, 11), Ok(Admit::Accepted));
        assert_eq!(g.last(), Some((1, 10)));
    }

    #[test]
    fn plans_only_move_forward_within_an_epoch_and_a_forged_epoch_does_not_lock_out() {
        let mut g = PlanGuard::default();
        assert_eq!(g.admit(1, 4), Ok(Admit::Restarted));
        assert_eq!(g.admit(1, 70_000), Ok(Admit::Accepted), "a resume moves ids far ahead");
        assert!(matches!(g.admit(1, 69_999), Err(OutOfOrder::Stale { .. })));
        // A forged (or new) epoch is followed; the real one's next plan is held, the one
        // after it confirms the real epoch again.
        assert_eq!(g.admit(99, 1), Ok(Admit::Restarted));
        assert!(matches!(g.admit(1, 70_001), Err(OutOfOrder::Jump { .. })));
        assert_eq!(g.admit(1, 70_002), Ok(Admit::Resynced));
        assert_eq!(g.newest(), Some((1, 70_002)));
        // The forged epoch's later plans are now the superseded ones; its old ids stale.
        assert!(matches!(g.admit(99, 1), Err(OutOfOrder::Stale { .. })));
        assert!(g.check(99, 2).is_err());
        // Old epochs are forgotten beyond four: an unknown epoch is a new coordinator.
        for e in 200..204 {
            assert!(g.admit(e, 1).is_ok());
        }
        assert_eq!(g.check(1, 1), Ok(Admit::Restarted));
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
