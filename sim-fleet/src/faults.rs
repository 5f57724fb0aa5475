//! Seeded network faults on one hop of a run over Zenoh (`sim-fleet run --fault-*`): the
//! duplicates, reorderings and delays a lossy, multi-path network or a reconnecting
//! client produces, so tests can show what they cost (the drop hook is separate).
//!
//! Every message offered to a [`FaultLayer`] meets at most one fault, chosen by one draw
//! of the layer's own seeded RNG (so the fractions add up and a run is repeatable):
//!
//! * **duplicated**: it goes out now, and a copy goes out again right after the next
//!   message of its *stream* (one robot's messages on this hop): a replay, as of a client
//!   that reconnects and sends its queue again. The copy arrives after a newer message,
//!   the harder case (a copy that arrives next to the original is just a repeat);
//! * **reordered**: it is held until the next message of its stream has gone out, then
//!   follows it; at most `delay_s` if none comes;
//! * **delayed**: it is held for `delay_s` simulated seconds, while everything else goes on;
//! * otherwise it goes out at once.
//!
//! Held messages go out in the order their time comes. Time is the simulator's clock, so
//! a fault costs the same simulated time on any machine.
//!
//! ```
//! use sim_fleet::faults::{FaultConfig, FaultLayer};
//! let cfg = FaultConfig { reorder: 1.0, ..FaultConfig::default() };
//! let mut hop = FaultLayer::new(cfg, 7);
//! assert!(hop.offer(0.0, 1, "first").is_empty()); // held for the next one
//! let cfg = FaultConfig { reorder: 0.0, ..cfg };
//! let mut hop = FaultLayer::new(cfg, 7);
//! assert_eq!(hop.offer(0.0, 1, "first"), ["first"]);
//! ```

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

/// How often each fault happens on a hop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FaultConfig {
    /// Fraction of messages sent twice (the copy after the stream's next message).
    pub duplicate: f64,
    /// Fraction of messages held until the next one of their stream has gone out.
    pub reorder: f64,
    /// Fraction of messages held for `delay_s`.
    pub delay: f64,
    /// The delay, and the longest hold of a reordered message, simulated seconds.
    pub delay_s: f64,
}

impl Default for FaultConfig {
    fn default() -> Self {
        Self { duplicate: 0.0, reorder: 0.0, delay: 0.0, delay_s: 2.0 }
    }
}

impl FaultConfig {
    /// Whether any fault is switched on.
    pub fn is_active(&self) -> bool {
        self.duplicate + self.reorder + self.delay > 0.0
    }

    /// Fractions in [0, 1] adding up to at most 1, a delay in (0, 600] s.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("--fault-duplicate", self.duplicate),
            ("--fault-reorder", self.reorder),
            ("--fault-delay", self.delay),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must be a fraction in [0, 1], got {v}"));
            }
        }
        if self.duplicate + self.reorder + self.delay > 1.0 + 1e-9 {
            return Err(format!(
                "--fault-duplicate, --fault-reorder and --fault-delay add up to {} (each \
                 message meets at most one fault: at most 1)",
                self.duplicate + self.reorder + self.delay
            ));
        }
        if !(self.delay_s > 0.0 && self.delay_s <= 600.0) {
            return Err(format!("--fault-delay-s must be in (0, 600] s, got {}", self.delay_s));
        }
        Ok(())
    }
}

/// What a hop did to its messages.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct FaultCounts {
    /// Messages offered.
    pub offered: u64,
    /// Sent twice.
    pub duplicated: u64,
    /// Held behind the next message of their stream.
    pub reordered: u64,
    /// Held for the delay.
    pub delayed: u64,
}

#[derive(Debug, Clone)]
struct Held<T> {
    release_s: f64,
    /// Offer order: ties go out in it.
    order: u64,
    stream: u32,
    /// Goes out right after the next message of its stream (reordered; duplicate copies,
    /// whose `release_s` is infinite).
    behind_next: bool,
    msg: T,
}

/// One hop's faults (see the module docs).
#[derive(Debug, Clone)]
pub struct FaultLayer<T> {
    cfg: FaultConfig,
    rng: StdRng,
    held: Vec<Held<T>>,
    order: u64,
    counts: FaultCounts,
}

impl<T: Clone> FaultLayer<T> {
    /// A hop with `cfg`'s faults, drawn from `seed`.
    pub fn new(cfg: FaultConfig, seed: u64) -> Self {
        Self {
            cfg,
            rng: StdRng::seed_from_u64(seed),
            held: Vec::new(),
            order: 0,
            counts: FaultCounts::default(),
        }
    }

    /// What the hop did so far.
    pub fn counts(&self) -> FaultCounts {
        self.counts
    }

    /// Messages held now.
    pub fn held(&self) -> usize {
        self.held.len()
    }

    fn hold(&mut self, release_s: f64, stream: u32, behind_next: bool, msg: T) {
        self.order += 1;
        self.held.push(Held { release_s, order: self.order, stream, behind_next, msg });
    }

    /// A message of `stream` offered at simulated time `t`: what goes out now, in order
    /// (it, then the held messages of its stream that were waiting for the next one; or
    /// nothing when it is held itself).
    pub fn offer(&mut self, t: f64, stream: u32, msg: T) -> Vec<T> {
        self.counts.offered += 1;
        let FaultConfig { duplicate, reorder, delay, delay_s } = self.cfg;
        // Off: nothing drawn, everything passes (what waits is still released).
        let draw: f64 = if self.cfg.is_active() { self.rng.random() } else { 1.0 };
        if draw < duplicate + reorder + delay && draw >= duplicate {
            let reordered = draw < duplicate + reorder;
            if reordered {
                self.counts.reordered += 1;
            } else {
                self.counts.delayed += 1;
            }
            self.hold(t + delay_s, stream, reordered, msg);
            return Vec::new();
        }
        let mut out = vec![msg];
        // It went out: what waited for the next message of its stream follows it.
        let (behind, rest): (Vec<_>, Vec<_>) = std::mem::take(&mut self.held)
            .into_iter()
            .partition(|h| h.behind_next && h.stream == stream);
        self.held = rest;
        out.extend(behind.into_iter().map(|h| h.msg));
        if draw < duplicate {
            self.counts.duplicated += 1;
            let copy = out[0].clone();
            self.hold(f64::INFINITY, stream, true, copy);
        }
        out
    }

    /// Held messages whose time has come at `t`, in the order of their times.
    pub fn due(&mut self, t: f64) -> Vec<T> {
        let (mut due, rest): (Vec<_>, Vec<_>) =
            std::mem::take(&mut self.held).into_iter().partition(|h| h.release_s <= t);
        self.held = rest;
        due.sort_by(|a, b| a.release_s.total_cmp(&b.release_s).then(a.order.cmp(&b.order)));
        due.into_iter().map(|h| h.msg).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layer(duplicate: f64, reorder: f64, delay: f64) -> FaultLayer<u32> {
        FaultLayer::new(FaultConfig { duplicate, reorder, delay, delay_s: 2.0 }, 11)
    }

    #[test]
    fn a_delayed_message_goes_out_after_the_delay_behind_later_ones() {
        let mut hop = layer(0.0, 0.0, 1.0);
        assert!(hop.offer(0.0, 1, 10).is_empty());
        assert!(hop.due(1.9).is_empty());
        assert_eq!(hop.due(2.0), [10]);
        assert_eq!(hop.held(), 0);
    }

    #[test]
    fn a_reordered_message_follows_the_next_one_of_its_stream_only() {
        let mut hop = layer(0.0, 1.0, 0.0);
        assert!(hop.offer(0.0, 1, 10).is_empty());
        // Everything is reordered here; switch faults off to let the next one through.
        hop.cfg = FaultConfig::default();
        assert_eq!(hop.offer(0.5, 2, 20), [20], "another stream does not release it");
        assert_eq!(hop.offer(0.6, 1, 11), [11, 10], "it follows the next of its stream");
        // Alone, it goes out after the delay.
        let mut hop = layer(0.0, 1.0, 0.0);
        assert!(hop.offer(0.0, 1, 10).is_empty());
        assert_eq!(hop.due(2.0), [10]);
    }

    #[test]
    fn a_duplicate_goes_out_now_and_again_after_the_next_one_of_its_stream() {
        let mut hop = layer(1.0, 0.0, 0.0);
        assert_eq!(hop.offer(0.0, 1, 10), [10]);
        assert_eq!(hop.held(), 1);
        assert!(hop.due(1e9).is_empty(), "a copy waits for the next message, not a time");
        hop.cfg = FaultConfig::default();
        assert_eq!(hop.offer(1.0, 2, 20), [20], "another stream does not release it");
        assert_eq!(hop.offer(2.0, 1, 11), [11, 10], "the copy arrives after the newer one");
        assert_eq!(hop.counts().duplicated, 1);
    }

    #[test]
    fn fractions_are_kept_and_the_same_seed_repeats_the_run() {
        let run = || {
            let mut hop = layer(0.2, 0.2, 0.2);
            let mut out = Vec::new();
            for i in 0..5000 {
                let t = f64::from(i) * 0.1;
                out.extend(hop.offer(t, i % 3, i));
                out.extend(hop.due(t));
            }
            out.extend(hop.due(f64::INFINITY));
            (out, hop.counts())
        };
        let (out, counts) = run();
        assert_eq!(run().0, out, "same seed, same deliveries");
        for n in [counts.duplicated, counts.reordered, counts.delayed] {
            assert!((850..1150).contains(&n), "{counts:?}");
        }
        // Nothing lost: every message at least once, duplicates twice.
        assert_eq!(out.len() as u64, 5000 + counts.duplicated);
        let mut sorted = out.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 5000);
        assert!(out.windows(2).any(|w| w[1] < w[0]), "something arrived out of order");
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let cfg = |duplicate, delay_s| FaultConfig { duplicate, delay_s, ..FaultConfig::default() };
        assert!(cfg(1.5, 2.0).validate().unwrap_err().contains("--fault-duplicate"));
        assert!(cfg(0.5, 0.0).validate().unwrap_err().contains("--fault-delay-s"));
        let sum = FaultConfig { duplicate: 0.5, reorder: 0.4, delay: 0.3, delay_s: 2.0 };
        assert!(sum.validate().unwrap_err().contains("add up"));
        assert!(cfg(0.2, 2.0).validate().is_ok());
        assert!(!FaultConfig::default().is_active());
    }
}
