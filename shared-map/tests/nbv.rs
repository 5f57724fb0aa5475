//! NBV planning: the whole exploration loop without the simulator, λ trade-off, gaps
//! narrower than the robot, symmetric junctions, blacklisting, RRT vs exact paths.
#![allow(clippy::unwrap_used)]

mod common;

use common::*;
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::geom::point_segment_distance;
use shared_map::metrics::{DEFAULT_FALSE_FREE_TOLERANCE_M, coverage};
use shared_map::nbv::{Blacklist, DoneReason, NbvConfig, decide};
use shared_map::robots::IdleRobot;
use shared_map::scan::{ScanConfig, local_region};
use shared_map::{MergeConfig, Point2, Pose2, SafeRegion, SimSensor, World, merge};

/// Two rooms (8 × 6 m) joined by a 0.9 m door in a 10 cm wall, with an island.
fn two_rooms() -> World {
    let p = Point2::new;
    World::new(
        vec![
            p(0.0, 0.0),
            p(4.0, 0.0),
            p(4.0, 2.5),
            p(4.1, 2.5),
            p(4.1, 0.0),
            p(8.0, 0.0),
            p(8.0, 6.0),
            p(4.1, 6.0),
            p(4.1, 3.4),
            p(4.0, 3.4),
            p(4.0, 6.0),
            p(0.0, 6.0),
        ],
        vec![rect(5.8, 3.8, 6.5, 4.4)],
    )
    .unwrap()
}

struct Run {
    global: SafeRegion,
    done: Option<DoneReason>,
    scans: usize,
    path_m: f64,
}

/// Scan → merge → decide → jump to the target, until the decision says done.
fn explore(world: &World, start: Pose2, cfg: &NbvConfig, seed: u64, max_scans: usize) -> Run {
    let index = world.wall_index();
    let mut rng = StdRng::seed_from_u64(seed);
    let mut pose = start;
    let mut global = SafeRegion::empty();
    let mut run = Run { global: SafeRegion::empty(), done: None, scans: 0, path_m: 0.0 };
    for _ in 0..max_scans {
        let scan = world.simulate_scan(&index, pose, &SimSensor::default(), &mut rng);
        run.scans += 1;
        let local = local_region(&scan, &ScanConfig::default()).unwrap();
        global = merge(&global, &local.region, &MergeConfig::default()).region;
        let decision = decide(
            &global,
            &[IdleRobot { id: 0, position: pose.position }],
            &[],
            &Blacklist::default(),
            0.0,
            cfg,
            &mut rng,
        );
        if let Some(done) = decision.done {
            run.done = Some(done);
            break;
        }
        let a = &decision.assignments[0];
        // Every move keeps the robot's radius away from the *true* walls.
        for w in a.path.waypoints.windows(2) {
            for (p, q, _) in world.walls() {
                for s in [w[0], w[1], (w[0] + w[1]) * 0.5] {
                    assert!(
                        point_segment_distance(s, p, q) >= cfg.robot_radius_m,
                        "path point {s:?} hits a wall"
                    );
                }
            }
            assert!(world.is_free(w[0]) && world.is_free(w[1]));
        }
        run.path_m += a.path.length_m;
        pose = Pose2 { position: a.target, heading_rad: pose.heading_rad + 0.7 };
    }
    run.global = global;
    run
}

#[test]
fn exploring_rooms_with_an_island_reaches_full_coverage_before_complete() {
    let world = two_rooms();
    let run = explore(&world, Pose2::new(1.0, 1.0, 0.0), &NbvConfig::default(), 1, 120);
    let cov = coverage(&world, &run.global, DEFAULT_FALSE_FREE_TOLERANCE_M);
    eprintln!(
        "scans {} path {:.1} m done {:?} coverage {:?} vertices {}",
        run.scans,
        run.path_m,
        run.done,
        cov,
        run.global.vertex_count()
    );
    assert!(matches!(run.done, Some(DoneReason::Complete { .. })), "{:?}", run.done);
    assert!(cov.coverage >= 0.99, "{cov:?}");
    assert!(cov.false_free_m2 <= 1e-3, "{cov:?}");
}

use shared_map::EdgeLabel;
use shared_map::planner::{RrtConfig, VisibilityGraph, rrt};
use shared_map::reachable::{IndexedShape, reachable_region};
use shared_map::region::{Polygon, Ring};
use shared_map::robots::BusyRobot;

const SOLID: EdgeLabel = EdgeLabel::Solid { observations: 1, sigma_mm: 5 };
const FREE: EdgeLabel = EdgeLabel::Free;

/// A one-polygon map from `(vertex, label of the edge leaving it)`.
fn map(ring: &[((f64, f64), EdgeLabel)]) -> SafeRegion {
    let vertices = ring.iter().map(|&((x, y), _)| Point2::new(x, y)).collect();
    let labels = ring.iter().map(|r| r.1).collect();
    SafeRegion::new(vec![Polygon { outer: Ring::new(vertices, labels).unwrap(), holes: vec![] }])
        .unwrap()
}

/// Corridor along y ∈ [0, 1] turning north at x ∈ [5, 6]: a 0.3 m window in the south
/// wall next to the robot, a 1 m opening 5 m north behind the corner.
fn corridor() -> SafeRegion {
    map(&[
        ((0.0, 0.0), SOLID),
        ((1.4, 0.0), FREE),
        ((1.7, 0.0), SOLID),
        ((6.0, 0.0), SOLID),
        ((6.0, 5.0), FREE),
        ((5.0, 5.0), SOLID),
        ((5.0, 1.0), SOLID),
        ((0.0, 1.0), SOLID),
    ])
}

fn one_robot(position: Point2) -> [IdleRobot; 1] {
    [IdleRobot { id: 7, position }]
}

#[test]
fn lambda_trades_gain_against_path_length_around_a_corner() {
    let robot = one_robot(Point2::new(0.8, 0.5));
    let far = NbvConfig { lambda_per_m: 0.02, ..NbvConfig::default() };
    let near = NbvConfig { lambda_per_m: 1.5, ..NbvConfig::default() };
    let pick = |cfg: &NbvConfig| {
        let d = decide(
            &corridor(),
            &robot,
            &[],
            &Blacklist::default(),
            0.0,
            cfg,
            &mut StdRng::seed_from_u64(3),
        );
        d.assignments[0].clone()
    };
    let a = pick(&far);
    assert!(
        a.target.y > 1.5,
        "small λ: the big opening behind the corner wins, got {:?}",
        a.target
    );
    assert!(
        a.path.waypoints.len() >= 3,
        "the path bends around the corner: {:?}",
        a.path.waypoints
    );
    assert!(a.path.length_m > 4.0);
    let b = pick(&near);
    assert!(
        b.target.x < 2.5 && b.target.y < 1.0,
        "large λ: the window next to the robot wins, got {:?}",
        b.target
    );
    assert_eq!(b.robot, 7);
}

#[test]
fn free_edges_behind_a_gap_narrower_than_the_robot_are_nothing_reachable() {
    // Room 1 (robot) and room 2 (free edge at its far end) joined by a 15 cm gap.
    let region = map(&[
        ((0.0, 0.0), SOLID),
        ((3.0, 0.0), SOLID),
        ((3.0, 1.4), SOLID),
        ((3.1, 1.4), SOLID),
        ((3.1, 0.0), SOLID),
        ((5.5, 0.0), FREE),
        ((5.5, 3.0), SOLID),
        ((3.1, 3.0), SOLID),
        ((3.1, 1.55), SOLID),
        ((3.0, 1.55), SOLID),
        ((3.0, 3.0), SOLID),
        ((0.0, 3.0), SOLID),
    ]);
    let d = decide(
        &region,
        &one_robot(Point2::new(1.5, 1.5)),
        &[],
        &Blacklist::default(),
        0.0,
        &NbvConfig::default(),
        &mut StdRng::seed_from_u64(1),
    );
    assert!(d.assignments.is_empty());
    match d.done {
        Some(DoneReason::NothingReachable { free_edge_m }) => {
            assert!((free_edge_m - 3.0).abs() < 1e-9, "{free_edge_m}")
        }
        other => panic!("expected NothingReachable, got {other:?}"),
    }
}

/// A stem corridor from the south into a crossbar with unexplored ends east and west.
fn t_junction() -> SafeRegion {
    map(&[
        ((-0.5, -3.0), SOLID),
        ((0.5, -3.0), SOLID),
        ((0.5, 0.0), SOLID),
        ((3.0, 0.0), FREE),
        ((3.0, 1.0), SOLID),
        ((-3.0, 1.0), FREE),
        ((-3.0, 0.0), SOLID),
        ((-0.5, 0.0), SOLID),
    ])
}

#[test]
fn two_robots_at_a_symmetric_t_junction_take_different_branches() {
    let region = t_junction();
    let robots = [
        IdleRobot { id: 1, position: Point2::new(-0.2, -0.6) },
        IdleRobot { id: 2, position: Point2::new(0.2, -0.6) },
    ];
    for seed in 0..4 {
        let d = decide(
            &region,
            &robots,
            &[],
            &Blacklist::default(),
            0.0,
            &NbvConfig::default(),
            &mut StdRng::seed_from_u64(seed),
        );
        assert_eq!(d.assignments.len(), 2, "seed {seed}: {d:?}");
        let (a, b) = (&d.assignments[0], &d.assignments[1]);
        assert!(a.robot != b.robot);
        assert!(
            a.target.x * b.target.x < 0.0,
            "seed {seed}: both went the same way: {:?} {:?}",
            a.target,
            b.target
        );
        // Robots keep clear of each other's targets, also on the way.
        assert!(a.target.distance(b.target) > 0.2);
        for w in b.path.waypoints.windows(2) {
            assert!(
                point_segment_distance(a.target, w[0], w[1])
                    >= 2.0 * NbvConfig::default().robot_radius_m
            );
        }
    }
}

#[test]
fn a_busy_robots_target_discounts_the_same_view_for_idle_robots() {
    let region = t_junction();
    let busy = [BusyRobot {
        position: Point2::new(1.5, 0.5),
        target: Point2::new(2.5, 0.5),
        remaining_path: vec![Point2::new(1.5, 0.5), Point2::new(2.5, 0.5)],
        parked: false,
    }];
    let d = decide(
        &region,
        &one_robot(Point2::new(0.0, -1.0)),
        &busy,
        &Blacklist::default(),
        0.0,
        &NbvConfig::default(),
        &mut StdRng::seed_from_u64(2),
    );
    assert_eq!(d.assignments.len(), 1);
    assert!(
        d.assignments[0].target.x < 0.0,
        "the east branch is already being explored: {:?}",
        d.assignments[0].target
    );
    assert!(d.done.is_none());
}

#[test]
fn a_failed_target_is_not_chosen_again_while_blacklisted() {
    let cfg = NbvConfig::default();
    let robot = one_robot(Point2::new(0.8, 0.5));
    let region = corridor();
    let first = decide(
        &region,
        &robot,
        &[],
        &Blacklist::default(),
        0.0,
        &cfg,
        &mut StdRng::seed_from_u64(5),
    );
    let failed = first.assignments[0].target;
    let mut blacklist = Blacklist::default();
    blacklist.insert(failed, 10.0, &cfg);
    for (k, now) in [11.0, 50.0, 10.0 + cfg.blacklist_duration_s - 1.0].into_iter().enumerate() {
        let d = decide(
            &region,
            &robot,
            &[],
            &blacklist,
            now,
            &cfg,
            &mut StdRng::seed_from_u64(5 + k as u64),
        );
        for c in
            d.candidates.iter().map(|c| c.position).chain(d.assignments.iter().map(|a| a.target))
        {
            assert!(
                c.distance(failed) >= cfg.blacklist_radius_m,
                "t={now}: {c:?} is near blacklisted {failed:?}"
            );
        }
    }
    // After it expires the area may be chosen again.
    assert!(!blacklist.blocks(failed, 10.0 + cfg.blacklist_duration_s + 1.0, &cfg));
    blacklist.expire(10.0 + cfg.blacklist_duration_s + 1.0);
    assert!(blacklist.entries().is_empty());
}

#[test]
fn decisions_are_deterministic_for_a_seed() {
    let cfg = NbvConfig::default();
    let robots = [IdleRobot { id: 1, position: Point2::new(0.8, 0.5) }];
    let run = || {
        decide(
            &corridor(),
            &robots,
            &[],
            &Blacklist::default(),
            0.0,
            &cfg,
            &mut StdRng::seed_from_u64(9),
        )
    };
    assert_eq!(run(), run());
}

#[test]
fn rrt_with_shortcuts_stays_close_to_the_exact_shortest_path() {
    // A typical explored map: the two rooms with the island, after full exploration.
    let world = two_rooms();
    let global = merge_all(&local_regions(&world, &grid_poses(&world, 0.8, 0.3), 4));
    let cfg = NbvConfig::default();
    let reach = reachable_region(&global, Point2::new(1.0, 1.0), cfg.clearance_m()).unwrap();
    let graph = VisibilityGraph::new(reach.shape.clone());
    let shape = IndexedShape::new(reach.shape.clone());
    let mut rng = StdRng::seed_from_u64(17);
    let mut ratios = Vec::new();
    let starts = random_poses(&world, 3, 40, 0.3);
    let goals = random_poses(&world, 4, 40, 0.3);
    for (s, g) in starts.iter().zip(&goals) {
        let (s, g) = (s.position, g.position);
        if !reach.shape.contains(s) || !reach.shape.contains(g) {
            continue;
        }
        let exact = graph.paths(s, &[g]).remove(0).expect("reachable");
        for w in exact.waypoints.windows(2) {
            assert!(shape.segment_inside(w[0], w[1]), "exact path leaves the region");
        }
        let path = rrt(&shape, s, g, &RrtConfig::default(), &mut rng).expect("rrt finds a path");
        for w in path.waypoints.windows(2) {
            assert!(shape.segment_inside(w[0], w[1]), "RRT path leaves the region");
        }
        // The graph is exact up to the 1 mm inward nudge of its corner nodes.
        assert!(path.length_m >= exact.length_m - 1e-3, "exact is shortest");
        ratios.push(path.length_m / exact.length_m.max(1e-9));
    }
    assert!(ratios.len() >= 25, "only {} pairs", ratios.len());
    ratios.sort_by(f64::total_cmp);
    let (median, worst) = (ratios[ratios.len() / 2], ratios[ratios.len() - 1]);
    let within = ratios.iter().filter(|&&r| r <= 1.15).count() as f64 / ratios.len() as f64;
    eprintln!(
        "RRT/exact over {} pairs: median {median:.3}, {:.0} % within 15 %, worst {worst:.3}",
        ratios.len(),
        within * 100.0
    );
    // Typical queries: within 15 % (measured: median 1.000, 98–100 % within 15 %). RRT can
    // miss narrow passages the exact planner threads and go the long way round (worst seen
    // 1.19), one reason the visibility graph is the default.
    assert!(median <= 1.05, "median RRT/exact {median:.3}");
    assert!(within >= 0.9, "only {:.0} % of RRT paths within 15 % of the shortest", within * 100.0);
}

#[test]
fn three_robots_explore_the_rooms_together() {
    // Rounds: every robot scans where it stands, the coordinator merges and assigns.
    let world = two_rooms();
    let index = world.wall_index();
    let cfg = NbvConfig::default();
    let mut rng = StdRng::seed_from_u64(8);
    let mut poses =
        vec![Pose2::new(1.0, 1.0, 0.0), Pose2::new(1.0, 1.6, 1.0), Pose2::new(1.6, 1.0, 2.0)];
    let mut global = SafeRegion::empty();
    let mut done = None;
    let mut rounds = 0;
    // Known waste (see the issue note): A(q) trusts a thin free edge tucked along a wall,
    // so robots revisit a few such views before the decision says Complete; ~40 rounds.
    while rounds < 60 {
        rounds += 1;
        for pose in &poses {
            let scan = world.simulate_scan(&index, *pose, &SimSensor::default(), &mut rng);
            let local = local_region(&scan, &ScanConfig::default()).unwrap();
            global = merge(&global, &local.region, &MergeConfig::default()).region;
        }
        let idle: Vec<IdleRobot> = poses
            .iter()
            .enumerate()
            .map(|(i, p)| IdleRobot { id: u16::try_from(i).unwrap(), position: p.position })
            .collect();
        let d = decide(&global, &idle, &[], &Blacklist::default(), 0.0, &cfg, &mut rng);
        if let Some(reason) = d.done {
            done = Some(reason);
            break;
        }
        let targets: Vec<Point2> = d.assignments.iter().map(|a| a.target).collect();
        for (i, t) in targets.iter().enumerate() {
            for u in &targets[i + 1..] {
                assert!(t.distance(*u) >= 2.0 * cfg.robot_radius_m, "two robots sent to one spot");
            }
        }
        for a in &d.assignments {
            poses[a.robot as usize].position = a.target;
        }
    }
    let cov = coverage(&world, &global, DEFAULT_FALSE_FREE_TOLERANCE_M);
    eprintln!("3 robots: {rounds} rounds, done {done:?}, {cov:?}");
    assert!(matches!(done, Some(DoneReason::Complete { .. })), "{done:?}");
    assert!(cov.coverage >= 0.99, "{cov:?}");
    assert!(cov.false_free_m2 <= 1e-3, "{cov:?}");
}

#[test]
fn a_blacklist_delays_exploration_but_never_ends_it() {
    // Every view of the corridor blacklisted: nothing to do now, but not done either.
    let cfg = NbvConfig { blacklist_radius_m: 10.0, ..NbvConfig::default() };
    let mut blacklist = Blacklist::default();
    blacklist.insert(Point2::new(3.0, 1.0), 0.0, &cfg);
    let robot = one_robot(Point2::new(0.8, 0.5));
    let d = decide(&corridor(), &robot, &[], &blacklist, 1.0, &cfg, &mut StdRng::seed_from_u64(4));
    assert!(d.assignments.is_empty());
    assert_eq!(d.done, None, "a blacklist must not end exploration");
    assert!(d.candidate_stats.waiting_for_blacklist);
    // Once it expires, exploration goes on.
    let later = decide(
        &corridor(),
        &robot,
        &[],
        &blacklist,
        cfg.blacklist_duration_s + 1.0,
        &cfg,
        &mut StdRng::seed_from_u64(4),
    );
    assert_eq!(later.assignments.len(), 1);
}

#[test]
fn a_view_that_disappoints_twice_is_exhausted_and_ends_the_wait() {
    let cfg = NbvConfig { blacklist_radius_m: 10.0, ..NbvConfig::default() };
    let robot = one_robot(Point2::new(0.8, 0.5));
    let mut blacklist = Blacklist::default();
    let view = Point2::new(3.0, 1.0);
    blacklist.disappointed(view, 0.0, 3600.0, &cfg);
    assert!(blacklist.exhausted().is_empty(), "the first disappointment only delays");
    blacklist.disappointed(view, 10.0, 3600.0, &cfg);
    assert_eq!(blacklist.exhausted(), &[view]);
    // Everything in view is exhausted now: the decision ends instead of waiting forever.
    let d =
        decide(&corridor(), &robot, &[], &blacklist, 4000.0, &cfg, &mut StdRng::seed_from_u64(4));
    assert!(d.done.is_some(), "{:?}", d.candidate_stats);
    assert!(!d.candidate_stats.waiting_for_blacklist);
}

#[test]
fn a_parked_robot_is_an_obstacle_but_does_not_keep_exploration_going() {
    // A closed room: nothing left to see.
    let room =
        map(&[((0.0, 0.0), SOLID), ((4.0, 0.0), SOLID), ((4.0, 3.0), SOLID), ((0.0, 3.0), SOLID)]);
    let other = |parked| {
        [BusyRobot {
            position: Point2::new(3.0, 2.0),
            target: Point2::new(3.0, 2.0),
            remaining_path: vec![Point2::new(3.0, 2.0)],
            parked,
        }]
    };
    let decide_with = |busy: &[BusyRobot]| {
        let mut rng = StdRng::seed_from_u64(1);
        decide(
            &room,
            &one_robot(Point2::new(1.0, 1.0)),
            busy,
            &Blacklist::default(),
            0.0,
            &NbvConfig::default(),
            &mut rng,
        )
    };
    assert!(decide_with(&other(false)).done.is_none(), "a moving robot may still reveal area");
    assert!(matches!(decide_with(&other(true)).done, Some(DoneReason::Complete { .. })));
}

#[test]
fn free_edge_a_scan_just_made_is_not_marked_looked_at_until_a_scan_leaves_it_in_place() {
    // A 0.4 m corridor known to x = 1.0; the scan from (0.9, 0.2) claims it to x = 1.7 (its
    // walls beyond turn too oblique to see). Its new free edge faces the scan head-on.
    let corridor = |end: f64| {
        map(&[((0.0, 0.0), SOLID), ((end, 0.0), FREE), ((end, 0.4), SOLID), ((0.0, 0.4), SOLID)])
    };
    let (before, after) = (corridor(1.0), corridor(1.7));
    let cfg = NbvConfig::default();
    let from = Point2::new(0.9, 0.2);
    let mut memory = Blacklist::default();
    memory.looked_at(&after, &before, from, 1.0, &cfg);
    assert!(memory.unresolved().is_empty(), "new free edge marked: {:?}", memory.unresolved());
    // A second look from a little further on leaves it where it is: now it is marked.
    memory.looked_at(&after, &after, Point2::new(1.0, 0.2), 1.0, &cfg);
    assert!(!memory.unresolved().is_empty());
    assert!(
        memory.unresolved().iter().all(|p| (p.x - 1.7).abs() < 1e-9),
        "{:?}",
        memory.unresolved()
    );
}

/// The windowed erosion against a whole-map one after every merge of a random
/// exploration: it keeps the clearance from every wall, and the two answers differ only
/// within 2 cm of a boundary (the simplifications and the window seams), never by a
/// missing or extra stretch of free space.
#[test]
fn the_windowed_erosion_answers_as_eroding_the_whole_map_does() {
    use shared_map::eroded_map::ErodedMap;
    use shared_map::reachable::{FreeShape, eroded, reachable_in};
    let inside = |pieces: &[FreeShape], p: Point2| pieces.iter().any(|s| s.contains(p));
    let boundary = |pieces: &[FreeShape], p: Point2| {
        pieces.iter().map(|s| s.boundary_distance(p)).fold(f64::INFINITY, f64::min)
    };
    // Two rooms joined by a 4 m corridor 0.45 m wide, walked through scan by scan: the
    // eroded corridor is a strip about 15 cm wide that crosses window seams (a hairline
    // gap along a seam once split it in two).
    let p = Point2::new;
    let corridor = World::new(
        vec![
            p(0.0, 0.0),
            p(3.0, 0.0),
            p(3.0, 1.3),
            p(7.0, 1.3),
            p(7.0, 0.0),
            p(10.0, 0.0),
            p(10.0, 3.0),
            p(7.0, 3.0),
            p(7.0, 1.75),
            p(3.0, 1.75),
            p(3.0, 3.0),
            p(0.0, 3.0),
        ],
        vec![],
    )
    .unwrap();
    let walk: Vec<Pose2> = (0..14)
        .map(|i| {
            Pose2::new(
                1.2 + 0.55 * f64::from(i),
                if (2..12).contains(&i) { 1.52 } else { 1.4 },
                0.3,
            )
        })
        .collect();
    let mut windowed = 0;
    for seed in 1..=4u64 {
        let (world, poses) = if seed == 4 {
            (corridor.clone(), walk.clone())
        } else {
            let world = random_world(seed, 10.0, 7.0, 5);
            let poses = random_poses(&world, seed, 14, 0.3);
            (world, poses)
        };
        let clearance = if seed == 4 { 0.13 } else { 0.12 + 0.04 * seed as f64 };
        let cfg = MergeConfig::default();
        let mut global = SafeRegion::empty();
        let mut cached = ErodedMap::new(clearance);
        for (k, local) in local_regions(&world, &poses, seed).iter().enumerate() {
            global = merge(&global, local, &cfg).region;
            let pieces = cached.update(&global).to_vec();
            let full = eroded(&global, clearance);
            // Solid edges: the walls the clearance is for.
            let walls: Vec<_> = global.edges().filter(|e| e.label.is_solid()).collect();
            let wall_distance = |p: Point2| {
                walls
                    .iter()
                    .map(|e| point_segment_distance(p, e.a, e.b))
                    .fold(f64::INFINITY, f64::min)
            };
            // The clearance holds wherever the whole-map erosion keeps it: its seam weld
            // closes slivers under 5 mm (noise zigzags that run back along a wall), and
            // near those both may come closer to the sliver than the clearance. So where
            // the windowed region comes closer, the whole-map one must come as close
            // (within 2 mm) within 5 cm of there: its boundary sampled every 5 mm.
            let full_closest_near = |v: Point2| {
                full.iter()
                    .flat_map(FreeShape::segments)
                    .filter(|&(a, b)| point_segment_distance(v, a, b) < 0.05)
                    .flat_map(|(a, b)| {
                        #[expect(
                            clippy::cast_possible_truncation,
                            clippy::cast_sign_loss,
                            reason = "a sample count: a short edge over 5 mm, at least 1"
                        )]
                        let n = (a.distance(b) / 0.005).ceil().max(1.0) as usize;
                        (0..=n).map(move |i| a + (b - a) * (i as f64 / n as f64))
                    })
                    .map(wall_distance)
                    .fold(f64::INFINITY, f64::min)
            };
            for v in pieces.iter().flat_map(|s| s.rings().flatten().copied().collect::<Vec<_>>()) {
                assert!(global.contains(v), "seed {seed} merge {k}: {v:?} outside the map");
                let d = wall_distance(v);
                assert!(
                    d >= clearance - 1e-4 || full_closest_near(v) <= d + 2e-3,
                    "seed {seed} merge {k}: {v:?} {d:.4} m from a wall, the whole-map \
                     erosion {:.4} m",
                    full_closest_near(v)
                );
            }
            for w in walls.iter().flat_map(|e| [e.a, e.b]) {
                let (d, d_full) = (boundary(&pieces, w), boundary(&full, w));
                assert!(
                    !inside(&pieces, w) && (d >= clearance - 1e-4 || d_full <= d + 2e-3),
                    "seed {seed} merge {k}: wall vertex {w:?} {d:.4} m from the region, \
                     {d_full:.4} m from the whole-map one"
                );
            }
            // Membership on a 10 cm grid: any disagreement lies on a boundary wiggle.
            let mut differ = 0;
            for i in 0..100 {
                for j in 0..70 {
                    let p = Point2::new(0.05 + 0.1 * f64::from(i), 0.05 + 0.1 * f64::from(j));
                    if inside(&pieces, p) != inside(&full, p) {
                        differ += 1;
                        let d = boundary(&pieces, p).min(boundary(&full, p));
                        assert!(d <= 0.02, "seed {seed} merge {k}: {p:?} differs, {d:.3} m in");
                    }
                }
            }
            let area = |s: &[FreeShape]| s.iter().map(FreeShape::area).sum::<f64>();
            let (a, b) = (area(&pieces), area(&full));
            assert!(
                (a - b).abs() <= 0.002 * b + 0.01,
                "seed {seed} merge {k}: {a:.3} vs {b:.3} m²"
            );
            let big = |s: &[FreeShape]| s.iter().filter(|p| p.area() > 0.05).count();
            assert_eq!(big(&pieces), big(&full), "seed {seed} merge {k}: pieces");
            // Connectivity: from every scan pose so far, the same region is reachable (a
            // hairline gap along a seam would split it without changing any area).
            for pose in &poses[..=k] {
                let reach = |s: &[FreeShape]| {
                    reachable_in(s, pose.position, clearance, &[]).map_or(0.0, |r| r.shape.area())
                };
                let (a, b) = (reach(&pieces), reach(&full));
                assert!(
                    (a - b).abs() <= 0.005 * b + 0.02,
                    "seed {seed} merge {k}: reachable from {:?}: {a:.3} vs {b:.3} m²",
                    pose.position
                );
            }
            assert!(differ < 100, "seed {seed} merge {k}: {differ} grid points differ");
        }
        let stats = cached.stats();
        windowed += stats.windowed;
        assert!(stats.full >= 1 && stats.windowed >= 4, "seed {seed}: {stats:?}");
    }
    assert!(windowed >= 25, "most updates are windowed: {windowed} of 56");
}
