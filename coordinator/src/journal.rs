//! The coordinator's state as a sequence of changes, so the run log can rebuild all of it:
//! the map, the robots' slots (assignments), the view memory, plan ids and counters.
//!
//! Every change to the core is a record of the run log, written right after it was made,
//! in the order it was made:
//!
//! * a merged local map is its own `Applied` record (the message as received), and so is
//!   a reset (`control`);
//! * everything else that is not a message is a [`JournalEvent`] (a `Journal` record, its
//!   body JSON): a robot's status as observed, an agent found or lost, a stall report, a
//!   planning round (with the seed its random choices came from), settings re-learned, the
//!   start of an exploration, a resume.
//!
//! Applied in the same order to a core built the same way, they give the same state:
//! [`Driver::apply`] is the one place that turns a change into calls on the core, used by
//! the live shell, by a resumed coordinator re-applying what its snapshot had not yet
//! recorded, and by `coordinator replay`. A `Checkpoint` event holds a digest of the state
//! at each snapshot, for the replay to compare with ([`Coordinator::state_digest`]).
//!
//! A *lineage* is the changes that made the current state, in order ([`Lineage`]): after a
//! resume, the snapshot's count of changes says where the resumed state stands in it.

use crate::core::{Coordinator, CoordinatorConfig, RobotObservation, Snapshot, Strategy};
use crate::driver::{Driver, Round};
use protocol::RobotId;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};
use shared_map::{Point2, SafeRegion};

/// A change to the coordinator's state that is not a message (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum JournalEvent {
    /// A new exploration starts: an empty core for this sensor and robot size, with this
    /// plan epoch.
    Begin {
        /// The plan epoch.
        plan_epoch: u32,
        /// Ranger maximum range, metres (as the core was configured: exact).
        range_max_m: f64,
        /// Robot radius, metres.
        robot_radius_m: f64,
    },
    /// A log that starts in the middle of an exploration (`Control::StartRun`): the whole
    /// state it starts from.
    Base {
        /// The state ([`Coordinator::snapshot`]).
        state: Box<Snapshot>,
        /// Ranger maximum range, metres.
        range_max_m: f64,
        /// Robot radius, metres.
        robot_radius_m: f64,
    },
    /// A robot's status, as the core observed it.
    Observe {
        /// Whose.
        robot: RobotId,
        /// What it said.
        obs: RobotObservation,
    },
    /// Its agent is back.
    Found {
        /// Whose.
        robot: RobotId,
    },
    /// Its agent is gone, at `t_s`.
    Lose {
        /// Whose.
        robot: RobotId,
        /// Fleet time, seconds.
        t_s: f64,
    },
    /// Its agent reports no progress on its path.
    Stalled {
        /// Whose.
        robot: RobotId,
    },
    /// A planning round ran at `t_s`, its random choices drawn from `seed`.
    Round {
        /// Fleet time, seconds.
        t_s: f64,
        /// Seed of the round's random number generator.
        seed: u64,
    },
    /// Sensor and robot size re-learned while the map was empty: a new core with them.
    Relearn {
        /// Ranger maximum range, metres.
        range_max_m: f64,
        /// Robot radius, metres.
        robot_radius_m: f64,
    },
    /// A coordinator resumed here ([`Coordinator::resume`]), from a state that held
    /// `changes_before` changes of the lineage (`None`: not known, the lineage is broken).
    Resume {
        /// Changes the resumed state included (re-applied ones counted).
        changes_before: Option<u64>,
    },
    /// A snapshot was written; not a change. The state after `changes` changes had digest
    /// `digest`.
    Checkpoint {
        /// Changes of the lineage the state includes.
        changes: u64,
        /// [`Coordinator::state_digest`] of it.
        digest: u64,
    },
}

impl JournalEvent {
    /// Whether it changes the state (everything but a checkpoint).
    pub fn is_change(&self) -> bool {
        !matches!(self, Self::Checkpoint { .. })
    }

    /// The record body.
    pub fn to_bytes(&self) -> Vec<u8> {
        serde_json::to_vec(self).unwrap_or_default()
    }

    /// From a record body (`None`: not an event of this build).
    pub fn from_bytes(bytes: &[u8]) -> Option<Self> {
        serde_json::from_slice(bytes).ok()
    }
}

/// One change of a lineage.
#[derive(Debug, Clone, PartialEq)]
pub enum Change {
    /// A local map merged at `t_s`.
    Merge {
        /// Whose.
        robot: RobotId,
        /// The local region.
        region: SafeRegion,
        /// Where it was scanned.
        scan_position: Point2,
        /// Fleet time, seconds.
        t_s: f64,
    },
    /// The map was reset.
    Reset,
    /// Anything else.
    Event(JournalEvent),
}

/// The changes that made a state, in order, as read from a run log: each resume cuts the
/// lineage back to the changes the resumed state included (a crash after them left
/// changes no later state has), and a resume that does not say where it stood, or stood
/// beyond what the log holds, breaks it.
#[derive(Debug, Clone, Default)]
pub struct Lineage {
    /// The changes.
    pub changes: Vec<Change>,
    /// Where the lineage broke (a log write failed, a resume from an older build): the
    /// changes before that index cannot rebuild the state alone. `None`: complete.
    pub broken_at: Option<usize>,
}

impl Lineage {
    /// Adds a change as it is read from the log (a resume cuts back first).
    pub fn push(&mut self, change: Change) {
        if let Change::Event(JournalEvent::Resume { changes_before }) = &change {
            match changes_before.and_then(|n| usize::try_from(n).ok()) {
                Some(n) if n <= self.changes.len() => self.changes.truncate(n),
                _ => self.broken_at = Some(self.changes.len()),
            }
        }
        self.changes.push(change);
    }
}

impl Driver {
    /// Makes one change (the one rule for the live shell, a resume and the replay);
    /// returns the planning round a `Round` ran. `Begin`, `Base` and `Relearn` build the
    /// core's configuration from the sensor and robot size they carry.
    pub fn apply(&mut self, change: &Change) -> Option<Round> {
        match change {
            Change::Merge { robot, region, scan_position, t_s } => {
                self.core.integrate_region(*robot, region, *scan_position, *t_s);
            }
            Change::Reset => self.core.reset(),
            Change::Event(e) => match e {
                JournalEvent::Begin { plan_epoch, range_max_m, robot_radius_m } => {
                    if let Some(cfg) = sensor_config(*range_max_m, *robot_radius_m) {
                        self.core = Coordinator::new(cfg).with_plan_epoch(*plan_epoch);
                    }
                }
                JournalEvent::Base { state, range_max_m, robot_radius_m } => {
                    if let Some(core) = sensor_config(*range_max_m, *robot_radius_m)
                        .and_then(|cfg| Coordinator::restore(cfg, (**state).clone()).ok())
                    {
                        self.core = core;
                    }
                }
                JournalEvent::Observe { robot, obs } => self.core.observe(*robot, *obs),
                JournalEvent::Found { robot } => self.core.found(*robot),
                JournalEvent::Lose { robot, t_s } => {
                    self.lose(*robot, *t_s);
                }
                JournalEvent::Stalled { robot } => self.core.report_stalled(*robot),
                JournalEvent::Round { t_s, seed } => {
                    return self.round(*t_s, &mut StdRng::seed_from_u64(*seed));
                }
                JournalEvent::Relearn { range_max_m, robot_radius_m } => {
                    if let Some(cfg) = sensor_config(*range_max_m, *robot_radius_m) {
                        self.core = self.core.reconfigured(cfg);
                    }
                }
                JournalEvent::Resume { .. } => self.core.resume(),
                JournalEvent::Checkpoint { .. } => {}
            },
        }
        None
    }
}

/// The configuration a coordinator runs with for this sensor and robot size.
fn sensor_config(range_max_m: f64, robot_radius_m: f64) -> Option<CoordinatorConfig> {
    CoordinatorConfig::for_sensor(Strategy::Nbv, range_max_m, Some(robot_radius_m)).ok()
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_map::{Polygon, Ring};

    fn square(x: f64, side: f64) -> SafeRegion {
        let ring = Ring::new(
            vec![
                Point2::new(x, 0.0),
                Point2::new(x + side, 0.0),
                Point2::new(x + side, side),
                Point2::new(x, side),
            ],
            vec![shared_map::EdgeLabel::Free; 4],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }])
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn changes() -> Vec<Change> {
        let obs = |x| RobotObservation {
            pose: shared_map::Pose2::new(x, 0.5, 0.0),
            waiting: true,
            stuck: false,
        };
        vec![
            Change::Event(JournalEvent::Begin {
                plan_epoch: 9,
                range_max_m: 2.0,
                robot_radius_m: 0.08,
            }),
            Change::Event(JournalEvent::Observe { robot: RobotId(1), obs: obs(0.5) }),
            Change::Event(JournalEvent::Observe { robot: RobotId(2), obs: obs(1.5) }),
            Change::Merge {
                robot: RobotId(1),
                region: square(0.0, 2.0),
                scan_position: Point2::new(0.5, 0.5),
                t_s: 1.0,
            },
            Change::Event(JournalEvent::Round { t_s: 1.0, seed: 42 }),
            Change::Event(JournalEvent::Lose { robot: RobotId(2), t_s: 3.0 }),
            Change::Event(JournalEvent::Round { t_s: 3.0, seed: 43 }),
        ]
    }

    fn driver() -> Driver {
        let cfg = CoordinatorConfig::for_sensor(Strategy::Nbv, 2.0, None)
            .unwrap_or_else(|e| panic!("{e:?}"));
        Driver::new(Coordinator::new(cfg))
    }

    #[test]
    fn the_same_changes_give_the_same_state_and_a_resume_matches_a_restore() {
        let (mut a, mut b) = (driver(), driver());
        for c in changes() {
            a.apply(&c);
            b.apply(&c);
        }
        assert_eq!(a.core.state_digest(), b.core.state_digest());
        assert_eq!(a.core.plan_epoch(), 9);
        assert!(a.core.robots().values().any(|s| s.plan_id.is_some()), "a round assigned");
        // A state restored from its snapshot (through JSON, as on disk) is the same state.
        let snap = a.core.snapshot(3.0).unwrap_or_else(|| unreachable!("NBV"));
        let json = serde_json::to_vec(&snap).unwrap_or_else(|e| panic!("{e}"));
        let back = serde_json::from_slice(&json).unwrap_or_else(|e| panic!("{e}"));
        let cfg = a.core.config().clone();
        let restored = Coordinator::restore(cfg, back).unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(restored.state_digest(), a.core.state_digest());
        // And it goes on alike (a field the snapshot missed would show here, not in the
        // digest): a robot reports, a round plans.
        let mut r = Driver::new(restored);
        let more = [
            Change::Event(JournalEvent::Found { robot: RobotId(2) }),
            Change::Event(JournalEvent::Round { t_s: 40.0, seed: 5 }),
        ];
        let plans = |d: &mut Driver| -> Vec<_> {
            more.iter().filter_map(|c| d.apply(c)).map(|round| round.plan.assignments).collect()
        };
        assert_eq!(plans(&mut r), plans(&mut a));
        assert_eq!(r.core.state_digest(), a.core.state_digest());
        // Robot 1 lost instead of robot 2: another state (the digest sees the slots).
        let mut c = driver();
        let mut other = changes();
        other[5] = Change::Event(JournalEvent::Lose { robot: RobotId(1), t_s: 3.0 });
        for ch in &other {
            c.apply(ch);
        }
        assert_ne!(c.core.state_digest(), a.core.state_digest());
    }

    #[test]
    fn events_round_trip_and_a_resume_cuts_the_lineage_back() {
        for c in changes() {
            if let Change::Event(e) = c {
                assert_eq!(JournalEvent::from_bytes(&e.to_bytes()), Some(e));
            }
        }
        let mut l = Lineage::default();
        for c in changes() {
            l.push(c);
        }
        // Resumed from a state of 4 changes: the 3 after it are no one's any more.
        l.push(Change::Event(JournalEvent::Resume { changes_before: Some(4) }));
        assert_eq!((l.changes.len(), l.broken_at), (5, None));
        l.push(Change::Event(JournalEvent::Resume { changes_before: Some(99) }));
        assert_eq!(l.broken_at, Some(5), "a resume beyond the log breaks the lineage");
    }
}
