//! The coordinator core without any bus: robots come and go, a snapshot resumes.
#![allow(clippy::unwrap_used)]

use coordinator::core::{Coordinator, CoordinatorConfig, RobotObservation, Strategy};
use protocol::RobotId;
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::{EdgeLabel, Point2, Polygon, Pose2, Ring, SafeRegion};

/// A 6 m × 2 m corridor seen from its west end: walls north and south, free edge east.
fn corridor() -> SafeRegion {
    let ring = Ring::new(
        vec![
            Point2::new(0.0, 0.0),
            Point2::new(6.0, 0.0),
            Point2::new(6.0, 2.0),
            Point2::new(0.0, 2.0),
        ],
        vec![
            EdgeLabel::solid(0.01),
            EdgeLabel::Free,
            EdgeLabel::solid(0.01),
            EdgeLabel::solid(0.01),
        ],
    )
    .unwrap();
    SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }]).unwrap()
}

fn waiting_at(x: f64, y: f64) -> RobotObservation {
    RobotObservation { pose: Pose2::new(x, y, 0.0), waiting: true, stuck: false }
}

fn config() -> CoordinatorConfig {
    CoordinatorConfig::for_sensor(Strategy::Nbv, 2.0, None).unwrap()
}

#[test]
fn a_lost_robots_target_goes_to_another_robot_at_the_next_plan() {
    let mut core = Coordinator::new(config());
    let mut rng = StdRng::seed_from_u64(1);
    core.observe(RobotId(0), waiting_at(1.0, 1.0));
    core.integrate_region(RobotId(0), &corridor(), Point2::new(1.0, 1.0), 0.0);
    let plan = core.plan(0.0, &mut rng);
    assert_eq!(plan.assignments.len(), 1);
    let target = plan.assignments[0].target;
    // Robot 1 appears busy elsewhere; robot 0's agent dies.
    core.observe(
        RobotId(1),
        RobotObservation { pose: Pose2::new(0.5, 0.5, 0.0), waiting: false, stuck: false },
    );
    core.observe(
        RobotId(0),
        RobotObservation { pose: Pose2::new(1.5, 1.0, 0.0), waiting: false, stuck: false },
    );
    let released = core.lose(RobotId(0)).unwrap();
    assert!((released.x - target.position.x).abs() < 1e-4);
    assert!(core.wants_plan(1.0), "a loss plans at once");
    let plan = core.plan(1.0, &mut rng);
    let adopted =
        plan.assignments.iter().find(|a| a.robot == RobotId(1)).expect("robot 1 adopts the view");
    assert!((adopted.target.position.x - released.x).abs() < 1e-3);
    assert!(plan.assignments.iter().all(|a| a.robot != RobotId(0)), "lost robots get nothing");
    assert_eq!(core.counters().released_targets, 1);
}

#[test]
fn a_snapshot_resumes_map_plan_ids_and_robots() {
    let mut core = Coordinator::new(config());
    let mut rng = StdRng::seed_from_u64(1);
    core.observe(RobotId(0), waiting_at(1.0, 1.0));
    core.integrate_region(RobotId(0), &corridor(), Point2::new(1.0, 1.0), 5.0);
    let first = core.plan(5.0, &mut rng);
    let snap = core.snapshot(5.0).unwrap();
    let json = serde_json::to_string(&snap).unwrap();
    let back: coordinator::core::Snapshot = serde_json::from_str(&json).unwrap();
    let mut resumed = Coordinator::from_snapshot(config(), back).unwrap();
    assert!((resumed.map().area() - core.map().area()).abs() < 1e-12);
    assert_eq!(resumed.map_version(), core.map_version());
    // Until its agent is seen again the robot is lost: nothing is planned for it.
    resumed.observe(RobotId(0), waiting_at(3.0, 1.0));
    assert!(resumed.plan(6.0, &mut rng).assignments.is_empty());
    resumed.found(RobotId(0));
    let next = resumed.plan(7.0, &mut rng);
    assert_eq!(next.assignments.len(), 1);
    assert!(next.assignments[0].plan_id > first.assignments[0].plan_id, "plan ids never repeat");
}

#[test]
fn after_a_reset_waiting_robots_scan_again_instead_of_calling_it_complete() {
    let mut core = Coordinator::new(config());
    let mut rng = StdRng::seed_from_u64(1);
    core.observe(RobotId(0), waiting_at(1.0, 1.0));
    core.integrate_region(RobotId(0), &corridor(), Point2::new(1.0, 1.0), 0.0);
    let version = core.map_version();
    core.reset();
    assert!(core.map().is_empty());
    assert!(core.map_version() > version);
    core.observe(RobotId(0), waiting_at(1.0, 1.0));
    let plan = core.plan(1.0, &mut rng);
    assert!(plan.done.is_none(), "an empty map is not complete");
    assert_eq!(plan.assignments.len(), 1);
    assert_eq!(plan.assignments[0].path.len(), 1, "a rescan where it stands");
    assert!((plan.assignments[0].path[0].x - 1.0).abs() < 1e-6);
}

/// Robots whose clocks differ by two hours: a view blacklisted on the fast robot's stamp is
/// free again once the blacklist period has passed on the slow robot's clock alone (the
/// fast one went quiet). The old fleet clock, the largest stamp heard, stands still for
/// those two hours, and the view with it.
#[test]
fn robots_two_hours_apart_still_blacklist_and_release_a_view() {
    use coordinator::clock::FleetClock;
    use protocol::Timestamp;
    use shared_map::nbv::{Blacklist, NbvConfig};
    let s = |secs: u64| Timestamp { micros: secs * 1_000_000 };
    let cfg = NbvConfig::default();
    let view = Point2::new(5.0, 1.0);
    let (fast, slow) = (RobotId(0), RobotId(1));
    let mut clock = FleetClock::default();
    // The old rule, for comparison: the largest stamp heard from anyone.
    let mut largest = 0.0f64;
    let mut hear = |robot: RobotId, stamp: Timestamp| {
        largest = largest.max(stamp.as_secs_f64());
        (clock.observe(robot, stamp).as_secs_f64(), largest)
    };
    hear(slow, s(999));
    hear(slow, s(1_000));
    hear(fast, s(1_000 + 7_200));
    // The fast robot stalls on the view: blacklisted at its stamp, in fleet time.
    let (t_fail, old_fail) = hear(fast, s(1_000 + 7_210));
    let (mut blacklist, mut old) = (Blacklist::default(), Blacklist::default());
    blacklist.insert(view, t_fail, &cfg);
    old.insert(view, old_fail, &cfg);
    assert!(blacklist.blocks(view, t_fail + 1.0, &cfg), "just blacklisted");
    // From now on only the slow robot talks.
    let (mut t, mut t_old) = (t_fail, old_fail);
    for k in 11..=70 {
        (t, t_old) = hear(slow, s(1_000 + k));
    }
    assert!(blacklist.blocks(view, t, &cfg), "one minute later it is still blacklisted");
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a whole number of seconds of a positive configured duration"
    )]
    let end = 10 + cfg.blacklist_duration_s as u64 + 5;
    for k in 71..=end {
        (t, t_old) = hear(slow, s(1_000 + k));
    }
    assert!(!blacklist.blocks(view, t, &cfg), "released after the blacklist period");
    assert!(old.blocks(view, t_old, &cfg), "the largest-stamp clock would still block it");
}
