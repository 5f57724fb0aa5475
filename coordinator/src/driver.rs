//! The one coordinator driver: what every shell does around the pure [`Coordinator`]
//! (the Zenoh runtime of the `coordinator` binary and `sim-fleet`'s in-process run).
//!
//! * robot observations come from robot status messages, by one rule
//!   ([`RobotObservation::from_status`]);
//! * a planning round runs when the core wants one, is timed (wall clock: a measurement
//!   for the figures, never an input to a decision) and hands back what to deliver, back-offs
//!   first, each plan id once;
//! * targets released by robots whose agent was lost are remembered with the time of the
//!   loss and reported when another robot takes them over.
//!
//! The caller keeps the I/O: it decides when a round may run (paused, waiting for a local
//! map), snapshots before delivering (so no plan id is reused after a crash), and delivers.

use crate::core::{Coordinator, Plan, RobotObservation};
use map_wire::TargetPlan;
use protocol::{RobotId, RobotStatus};
use rand::rngs::StdRng;
use shared_map::{Point2, Pose2};
use std::collections::BTreeMap;
use std::time::Instant;

/// A target given up by a lost robot and taken over in a round.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Adoption {
    /// The robot whose agent was lost.
    pub lost: RobotId,
    /// The robot that took its target.
    pub by: RobotId,
    /// When the agent was lost, fleet seconds.
    pub lost_at_s: f64,
}

/// One planning round.
#[derive(Debug, Clone)]
pub struct Round {
    /// The core's plan (targets, candidates for the view, `done`).
    pub plan: Plan,
    /// Wall time the plan took, ms.
    pub ms: f64,
    /// Released targets taken over in this round.
    pub adopted: Vec<Adoption>,
}

impl Round {
    /// Every plan to deliver, back-offs first.
    pub fn deliveries(&self) -> impl Iterator<Item = &TargetPlan> {
        self.plan.back_offs.iter().chain(&self.plan.assignments)
    }
}

/// The coordinator core with the bookkeeping every shell shares.
#[derive(Debug, Clone)]
pub struct Driver {
    /// The pure decision logic.
    pub core: Coordinator,
    /// Wall time of every decision that ran, ms.
    planning_ms: Vec<f64>,
    /// Lost robot → (when, its released target), until another robot takes it.
    released: BTreeMap<RobotId, (f64, Point2)>,
}

impl Driver {
    /// Drives `core`.
    pub fn new(core: Coordinator) -> Self {
        Self { core, planning_ms: Vec::new(), released: BTreeMap::new() }
    }

    /// A robot's status, heard with the robot at `pose`.
    pub fn observe(&mut self, robot: RobotId, pose: Pose2, status: &RobotStatus) {
        self.core.observe(robot, RobotObservation::from_status(pose, status));
    }

    /// Its agent is gone at `t_s`: its target is released (and returned).
    pub fn lose(&mut self, robot: RobotId, t_s: f64) -> Option<Point2> {
        let target = self.core.lose(robot)?;
        self.released.insert(robot, (t_s, target));
        Some(target)
    }

    /// A planning round at `t_s` if the core wants one.
    pub fn round(&mut self, t_s: f64, rng: &mut StdRng) -> Option<Round> {
        if !self.core.wants_plan(t_s) {
            return None;
        }
        let started = Instant::now();
        let plan = self.core.plan(t_s, rng);
        let ms = started.elapsed().as_secs_f64() * 1e3;
        if plan.decided {
            self.planning_ms.push(ms);
        }
        let mut adopted = Vec::new();
        for a in &plan.assignments {
            // A released target is handed over exactly (the core plans to the same point).
            let taken: Vec<RobotId> = self
                .released
                .iter()
                .filter(|(_, (_, p))| p.distance(a.target.position) < 1e-3)
                .map(|(&r, _)| r)
                .collect();
            for lost in taken {
                if let Some((lost_at_s, _)) = self.released.remove(&lost) {
                    adopted.push(Adoption { lost, by: a.robot, lost_at_s });
                }
            }
        }
        Some(Round { plan, ms, adopted })
    }

    /// Wall time of every decision so far, ms.
    pub fn planning_ms(&self) -> &[f64] {
        &self.planning_ms
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::CoordinatorConfig;
    use protocol::{FailureReason, RobotState, fixtures};
    use rand::SeedableRng;
    use shared_map::Point2;

    fn status(robot: u16, state: RobotState, failure: Option<FailureReason>) -> RobotStatus {
        RobotStatus { robot: RobotId(robot), state, failure, ..fixtures::robot_status() }
    }

    #[test]
    fn status_makes_the_observation_by_one_rule() {
        let pose = Pose2::new(1.0, 2.0, 0.0);
        let waiting =
            RobotObservation::from_status(pose, &status(0, RobotState::WaitingForPath, None));
        assert!(waiting.waiting && !waiting.stuck);
        let blocked = RobotObservation::from_status(
            pose,
            &status(0, RobotState::Following, Some(FailureReason::Blocked)),
        );
        assert!(!blocked.waiting && blocked.stuck);
    }

    /// A driver of a fresh NBV core for a 2 m sensor.
    fn driver() -> Driver {
        let cfg = CoordinatorConfig::for_sensor(crate::Strategy::Nbv, 2.0, None)
            .unwrap_or_else(|e| panic!("{e:?}"));
        Driver::new(Coordinator::new(cfg))
    }

    #[test]
    fn a_round_runs_only_when_the_core_wants_one() {
        let mut driver = driver();
        let mut rng = StdRng::seed_from_u64(1);
        // Nobody known: nothing to plan.
        assert!(driver.round(0.0, &mut rng).is_none());
        driver.observe(
            RobotId(0),
            Pose2::new(0.0, 0.0, 0.0),
            &status(0, RobotState::WaitingForPath, None),
        );
        // Waiting on an empty map: it is sent to scan where it stands, after the replan period.
        let round = driver.round(60.0, &mut rng).expect("a waiting robot is planned for");
        let plans: Vec<&TargetPlan> = round.deliveries().collect();
        assert_eq!(plans.len(), 1);
        assert_eq!(plans[0].robot, RobotId(0));
        assert!(round.adopted.is_empty());
        assert!(driver.round(60.0, &mut rng).is_none(), "planned: not again at once");
    }

    /// A 4 × 3 m room, walls solid except the east side (free: more to see there).
    fn room() -> shared_map::SafeRegion {
        use shared_map::{EdgeLabel, Point2, Polygon, Ring, SafeRegion};
        let corners = [(0.0, 0.0), (4.0, 0.0), (4.0, 3.0), (0.0, 3.0)];
        let labels = vec![
            EdgeLabel::solid(0.01),
            EdgeLabel::Free,
            EdgeLabel::solid(0.01),
            EdgeLabel::solid(0.01),
        ];
        let ring = Ring::new(corners.iter().map(|&(x, y)| Point2::new(x, y)).collect(), labels)
            .unwrap_or_else(|e| panic!("{e}"));
        SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }])
            .unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn a_lost_robots_target_is_taken_over_and_reported_with_the_time_of_the_loss() {
        let mut driver = driver();
        let mut rng = StdRng::seed_from_u64(3);
        let (r0, r1) = (RobotId(0), RobotId(1));
        driver.observe(r0, Pose2::new(1.0, 1.5, 0.0), &status(0, RobotState::WaitingForPath, None));
        driver.core.integrate_region(r0, &room(), Point2::new(1.0, 1.5), 0.0);
        let first = driver.round(1.0, &mut rng).expect("a merge asks for a plan");
        let given = first.plan.assignments.first().expect("robot 0 gets a view").clone();
        assert_eq!(given.robot, r0);
        assert!(first.ms >= 0.0 && driver.planning_ms().len() == 1, "the decision was timed");
        driver.observe(r0, Pose2::new(1.2, 1.5, 0.0), &status(0, RobotState::Following, None));
        driver.observe(r1, Pose2::new(0.5, 0.5, 0.0), &status(1, RobotState::Following, None));
        // Robot 0's agent is gone: its target is released and a plan is due at once.
        assert_eq!(driver.lose(r0, 5.0), Some(given.target.position));
        driver.observe(r1, Pose2::new(0.5, 0.5, 0.0), &status(1, RobotState::WaitingForPath, None));
        let second = driver.round(5.5, &mut rng).expect("a loss asks for a plan");
        let taken =
            second.plan.assignments.iter().find(|a| a.robot == r1).expect("robot 1 takes over");
        assert!(taken.target.position.distance(given.target.position) < 1e-9);
        assert_eq!(second.adopted, [Adoption { lost: r0, by: r1, lost_at_s: 5.0 }]);
        // Reported once: a later round does not report it again.
        driver.observe(r1, Pose2::new(0.5, 0.5, 0.0), &status(1, RobotState::WaitingForPath, None));
        if let Some(third) = driver.round(100.0, &mut rng) {
            assert!(third.adopted.is_empty());
        }
    }
}
