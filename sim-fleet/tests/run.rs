//! sim-fleet end to end: runs finish on their own with the map safe and complete, same seed
//! same run, and the command line answers bad input clearly.
#![allow(clippy::unwrap_used)]

use shared_map::{Point2, Pose2};
use sim_fleet::bench::{BenchSpec, run_bench, scan_mode_ratios, summary_csv, write_outputs};
use sim_fleet::fleet::{
    Report, RunConfig, RunError, ScanKind, Strategy, run, run_inspected, scan_input,
};
use sim_fleet::worlds;
use std::process::Command;

fn quick(world: &str, agents: usize, seed: u64) -> Report {
    let spec = worlds::by_name(world).unwrap();
    run(&spec, &RunConfig { agents, seed, ..RunConfig::default() }).unwrap().report
}

fn check_complete(r: &Report) {
    assert_eq!(r.done_reason, "complete", "{} x{}: {r:?}", r.world, r.agents);
    assert!(r.coverage >= 0.97, "{} x{}: coverage {}", r.world, r.agents, r.coverage);
    assert!(r.false_free_m2 <= 1e-3, "{} x{}: false free {}", r.world, r.agents, r.false_free_m2);
    // `furnished` has legs and partitions thinner than twice the 5 cm false-free tolerance:
    // a 2 cm screen's middle, entered from a face by noise within the tolerance, can be
    // inside the map (this figure counts an obstacle whose deepest point is; the per-merge
    // test above checks what the tolerance does not allow). Every other world's islands are
    // thick: none may be erased.
    if r.world == "furnished" {
        // A guard, not a goal: 0–1 of 9 measured over 40 runs (1, 2, 4, 8 robots × 5 seeds).
        assert!(
            r.obstacles_erased <= 2,
            "furnished x{}: {} obstacles erased",
            r.agents,
            r.obstacles_erased
        );
    } else {
        assert_eq!(r.obstacles_erased, 0, "{} x{}: obstacles erased", r.world, r.agents);
    }
    // No wall lost anywhere: no way through a partition, no pole erased at the end (what
    // neither the false-free area nor the count above can see).
    assert!(r.lost_wall_m < 1e-9, "{} x{}: {} m of wall lost", r.world, r.agents, r.lost_wall_m);
    // `furnished`'s 3 cm poles pass between two thin rays beyond ~0.86 m, so a robot can
    // touch one that no ray has hit yet, mid-run (the default ranger is a thin ray; with a
    // 2° beam the per-merge test above sees no contact). By the end every pole has been hit
    // and carved back (no wall lost, above). A guard there, zero everywhere else.
    let wall_contacts_allowed = if r.world == "furnished" { 1 } else { 0 };
    assert!(
        r.collisions.wall <= wall_contacts_allowed && r.collisions.robot == 0,
        "{} x{}: collisions {:?}",
        r.world,
        r.agents,
        r.collisions
    );
    assert_eq!(r.per_robot.len(), r.agents);
    assert_eq!(r.per_robot.iter().map(|p| p.scans).sum::<usize>(), r.scans);
    assert!(
        r.coverage_curve.windows(2).all(|w| w[1].t_s >= w[0].t_s
            && w[1].scans >= w[0].scans
            && w[1].path_m >= w[0].path_m),
        "curve ordered in time, scans and path"
    );
    assert!(
        r.coverage_curve
            .last()
            .is_some_and(|c| c.scans <= r.scans && c.path_m <= r.path_length_m + 1e-9)
    );
    assert!(
        if r.agents > 1 { r.overlap_ratio > 0.0 } else { r.overlap_ratio.abs() < 1e-12 },
        "{} robots, overlap {}",
        r.agents,
        r.overlap_ratio
    );
}

/// Points of one obstacle of `furnished` that the map must not erase: its body eroded by
/// 2 mm (each vertex and edge middle moved 2 mm towards the centre, the centre, and the
/// middle line of a thin rectangle every 5 mm).
fn probe_points(island: &[Point2]) -> Vec<Point2> {
    let n = island.len() as f64;
    let centre = island.iter().fold(Point2::new(0.0, 0.0), |s, p| s + *p) * (1.0 / n);
    let mut points = vec![centre];
    for (k, p) in island.iter().enumerate() {
        let q = island[(k + 1) % island.len()];
        for v in [*p, (*p + q) * 0.5] {
            points.push(v + (centre - v).normalized() * 0.002);
        }
    }
    if island.len() == 4 {
        // The rectangle's long middle line.
        let (a, b, d) = if island[0].distance(island[1]) > island[1].distance(island[2]) {
            (island[1], island[0], island[2])
        } else {
            (island[1], island[2], island[0])
        };
        let (start, along) = (a + (d - a) * 0.5, (b - a).normalized());
        let len = a.distance(b);
        points.extend(
            (0..)
                .map(|k| 0.002 + 0.005 * f64::from(k))
                .take_while(|&x| x <= len - 0.002)
                .map(|x| start + along * x),
        );
    }
    points
}

/// Segments across a thin rectangle, every 5 mm along it but 6 cm clear of its ends, from 6 cm before one face to
/// 6 cm past the other (further than the 5 cm false-free tolerance on both sides), sampled
/// every 5 mm: if one lies inside the map, the map has a way through the partition.
fn cross_sections(island: &[Point2]) -> Vec<Vec<Point2>> {
    if island.len() != 4 {
        return Vec::new();
    }
    let (a, b, d) = if island[0].distance(island[1]) > island[1].distance(island[2]) {
        (island[1], island[0], island[2])
    } else {
        (island[1], island[2], island[0])
    };
    let (along, across) = ((b - a).normalized(), (d - a).normalized());
    let (len, span) = (a.distance(b), a.distance(d) + 0.12);
    // Not within the tolerance of an end face, which noise may wrap around.
    (0..)
        .map(|k| 0.06 + 0.005 * f64::from(k))
        .take_while(|&x| x <= len - 0.06)
        .map(|x| {
            let start = a + along * x - across * 0.06;
            (0..)
                .map(|j| 0.005 * f64::from(j))
                .take_while(|&y| y <= span)
                .map(|y| start + across * y)
                .collect()
        })
        .collect()
}

/// `p` is inside `map` and further than the scan's false-free tolerance (5 cm) from its
/// boundary: the map has lost the obstacle there, not merely placed its wall within the
/// tolerance (by design a wall may lie up to 5 cm beyond the surface, so a 3 cm pole or a
/// 2 cm partition may be entered from a face by noise; see ARCHITECTURE.md, "Never erase
/// an obstacle").
fn erased_at(map: &shared_map::SafeRegion, p: Point2) -> bool {
    let tolerance = shared_map::metrics::DEFAULT_FALSE_FREE_TOLERANCE_M;
    map.contains(p)
        && map.edges().all(|e| shared_map::geom::point_segment_distance(p, e.a, e.b) > tolerance)
}

/// Every breach of a `furnished` obstacle in any global map of runs with 1 and 4 robots,
/// seeds 1–3, under `cfg` (with `first_only`, up to the first run with one).
fn furnished_breaches(cfg: &RunConfig, first_only: bool) -> Vec<String> {
    let spec = worlds::by_name("furnished").unwrap();
    let probes: Vec<Vec<Point2>> = spec.world.islands.iter().map(|i| probe_points(i)).collect();
    let crossings: Vec<Vec<Vec<Point2>>> =
        spec.world.islands.iter().map(|i| cross_sections(i)).collect();
    let mut breaches = Vec::new();
    for agents in [1, 4] {
        for seed in 1..=3 {
            let run_cfg = RunConfig { agents, seed, ..cfg.clone() };
            let mut inspect = |t: f64, map: &shared_map::SafeRegion| {
                for (i, (points, sections)) in probes.iter().zip(&crossings).enumerate() {
                    let at = |p: &Point2| format!("({:.3}, {:.3})", p.x, p.y);
                    if let Some(p) = points.iter().find(|p| erased_at(map, **p)) {
                        breaches
                            .push(format!("x{agents} seed {seed} t {t:.0} s: {i} at {}", at(p)));
                    }
                    if let Some(s) = sections.iter().find(|s| s.iter().all(|p| map.contains(*p))) {
                        breaches.push(format!(
                            "x{agents} seed {seed} t {t:.0} s: way through {i} at {}",
                            at(&s[s.len() / 2])
                        ));
                    }
                }
            };
            let out = run_inspected(&spec, &run_cfg, &mut inspect).unwrap();
            let c = out.report.collisions;
            if c.wall + c.robot > 0 {
                breaches.push(format!("x{agents} seed {seed}: contacts {c:?}"));
            }
            if first_only && !breaches.is_empty() {
                return breaches;
            }
        }
    }
    breaches
}

/// After every merge, in `furnished` (3 cm table legs, 3 and 8 cm poles, 2, 3 and 5 cm
/// partitions), with 1 and 4 robots: no obstacle point (its centre, its vertices and edge
/// middles moved 2 mm inwards, a thin rectangle's middle line) lies in the map further
/// than the false-free tolerance from its boundary, no partition has a way
/// through it, and no robot touches anything — with a ranger whose 2° beam covers the gap
/// between two bearings (`--beam-width-deg 2`; not yet the default, see
/// `RunConfig::beam_width_rad`). Each of the two things that make it hold is switched off
/// in turn, and the check then fails: a thin-ray ranger (the default) passes poles no ray
/// hits, and without the thin-wall band the two faces of a partition, each placed within
/// the false-free tolerance, cross.
#[test]
fn no_merge_ever_puts_a_thin_obstacle_inside_the_map() {
    let beam = RunConfig { beam_width_rad: 2f64.to_radians(), ..RunConfig::default() };
    let breaches = furnished_breaches(&beam, false);
    assert!(breaches.is_empty(), "{breaches:?}");
    let thin_rays = furnished_breaches(&RunConfig { beam_width_rad: 0.0, ..beam.clone() }, true);
    // The poles are the 12-gons, obstacles 0–5.
    let pole = |b: &String| (0..6).any(|i| b.contains(&format!("s: {i} at")));
    assert!(thin_rays.iter().any(pole), "a thin-ray ranger erased no pole: {thin_rays:?}");
    let no_band = shared_map::MergeConfig { thin_wall_band_m: 0.0, ..Default::default() };
    let unbanded = furnished_breaches(&RunConfig { merge: Some(no_band), ..beam }, true);
    assert!(
        unbanded.iter().any(|b| b.contains("way through")),
        "partitions held without the thin-wall band: {unbanded:?}"
    );
}

/// The built-in worlds the all-worlds test holds to `complete` at ≥ 97 %: all but
/// `room-map`, which takes half a minute a run and may end either way today (issue 14);
/// it has its own test below.
fn complete_worlds() -> Vec<worlds::WorldSpec> {
    worlds::builtin().into_iter().filter(|w| w.name != "room-map").collect()
}

#[test]
fn every_built_in_world_is_explored_completely_and_safely_by_one_and_three_robots() {
    // The bench runner, so both cores share the grid (worlds × {1, 3} robots × both scan
    // modes, seed 1).
    let spec = BenchSpec {
        worlds: complete_worlds(),
        agents: vec![1, 3],
        seeds: vec![1],
        strategies: vec![Strategy::Nbv],
        scan_modes: vec![ScanKind::Stop, ScanKind::Continuous],
        jobs: 2,
        max_sim_time_s: 86_400.0,
        progress: false,
        frontier_file: None,
        beam_width_rad: 0.0,
    };
    let results = run_bench(&spec);
    assert!(results.meta.errors.is_empty(), "{:?}", results.meta.errors);
    assert_eq!(results.reports.len(), 2 * 2 * complete_worlds().len());
    for r in &results.reports {
        check_complete(r);
        let scan_s = r.scan_time_s.unwrap();
        // The seed's scan: 180 bearings × 5 readings at 100 ms (90 s), plus turning and
        // settling at every bearing. A continuous one needs the 90 s at most (far walls),
        // 36 s at least (every wall near).
        let (lo, hi) = if r.scan_mode == "stop" { (180.0, 300.0) } else { (36.0, 125.0) };
        assert!(
            (lo..=hi).contains(&scan_s),
            "{} x{} {}: {scan_s} s",
            r.world,
            r.agents,
            r.scan_mode
        );
    }
    // Both modes ran everywhere: the ratio table has a row per world × robot count, and a
    // continuous scan takes at most half the time on each.
    let ratios = scan_mode_ratios(&results.reports);
    let rows: Vec<&str> = ratios.lines().skip(1).collect();
    assert_eq!(rows.len(), 2 * complete_worlds().len(), "{ratios}");
    for row in rows {
        let scan_ratio: f64 = row.split(',').nth(3).unwrap().parse().unwrap();
        assert!(scan_ratio < 0.5, "{row}");
    }
}

#[test]
fn the_new_worlds_are_built_as_described() {
    let free = |spec: &worlds::WorldSpec, x: f64, y: f64| spec.world.is_free(Point2::new(x, y));
    // corridor: 0.4 m wide (y 3.3–3.7) all along, walls 10 cm, a 0.8 m door into a room on
    // each side every 4 m; narrower than two robots with clearance and separation.
    let corridor = worlds::by_name("corridor").unwrap();
    let door = |x: f64| (x % 4.0) > 2.4 && (x % 4.0) < 3.2;
    for i in 1..240 {
        let x = f64::from(i) * 0.05;
        if (x % 4.0 - 2.4).abs() < 0.06 || (x % 4.0 - 3.2).abs() < 0.06 {
            continue; // a door post
        }
        assert!(free(&corridor, x, 3.31) && free(&corridor, x, 3.69), "corridor at x = {x}");
        // Through the walls (y 3.2–3.3 and 3.7–3.8) only at a door.
        assert_eq!(free(&corridor, x, 3.25), door(x), "south wall at x = {x}");
        assert_eq!(free(&corridor, x, 3.75), door(x), "north wall at x = {x}");
    }
    assert!(!free(&corridor, 6.0, 3.29) && !free(&corridor, 6.0, 3.71));
    let cfg = shared_map::nbv::NbvConfig::default();
    let centre_band = 0.4 - 2.0 * cfg.clearance_m();
    assert!(centre_band < 2.0 * cfg.robot_radius_m + cfg.robot_margin_m, "{centre_band}");
    assert!(corridor.starts.iter().all(|s| free(&corridor, s.position.x, s.position.y)));
    assert!(corridor.starts.iter().all(|s| (s.position.y - 3.5).abs() < 1e-9));
    // room-map: 20 × 20 m drawn on 0.1 m pixels. Free-standing: the six crosses, the two
    // diagonal walls, and the two wall pieces between doors; the half wall and the wall
    // ends at the outer wall join it.
    let room = worlds::by_name("room-map").unwrap();
    assert_eq!(room.world.islands.len(), 10, "{:?}", room.world.islands.len());
    assert!((room.range_max_m - 3.5).abs() < 1e-12);
    let area = room.world.free_area();
    assert!((360.0..380.0).contains(&area), "{area} m²");
    // The diagonal walls: solid on their line, free 0.3 m to either side, all along.
    for (a, b) in [((13.5, 1.5), (18.5, 6.5)), ((1.5, 18.0), (5.5, 13.0))] {
        let (a, b) = (Point2::new(a.0, a.1), Point2::new(b.0, b.1));
        let side = (b - a).normalized().right_normal() * 0.3;
        for k in 1..20 {
            let p = a + (b - a) * (f64::from(k) / 20.0);
            assert!(!free(&room, p.x, p.y), "diagonal wall at {p:?}");
            assert!(
                free(&room, (p + side).x, (p + side).y) && free(&room, (p - side).x, (p - side).y)
            );
        }
    }
    // The crosses: solid at the centre and along both arms, free between the arms.
    for (x, y) in [(4.0, 5.0), (10.5, 4.0), (10.5, 7.5), (16.0, 14.0), (9.0, 16.0), (17.0, 17.5)] {
        for (dx, dy) in [(0.0, 0.0), (0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5)] {
            assert!(!free(&room, x + dx, y + dy), "cross at ({x}, {y})");
        }
        assert!(free(&room, x + 0.3, y + 0.3) && free(&room, x - 0.3, y - 0.3));
    }
}

#[test]
fn the_room_map_is_explored_safely_by_one_robot() {
    // A guard, not the goal: issue 14 asks ≥ 99 % in ≤ 60 scans. Measured (seed 1):
    // 98.64 % in 106 scans, `complete` with 21 m of free edge looked at and left (before the
    // free-edge memory took only edge older than the scan: 98.97 % in 115 scans,
    // `nothing_reachable` with 0.88 m no robot could get a view of).
    let r = quick("room-map", 1, 1);
    assert!(r.coverage >= 0.985, "coverage {}", r.coverage);
    assert!(r.false_free_m2 <= 1e-3, "false free {}", r.false_free_m2);
    assert_eq!(r.obstacles_erased, 0);
    assert_eq!((r.collisions.wall, r.collisions.robot), (0, 0));
    match r.done_reason.as_str() {
        "complete" => {}
        "nothing_reachable" => assert!(r.free_edge_m < 2.0, "{} m unreachable", r.free_edge_m),
        other => panic!("room-map ended {other}"),
    }
}

#[test]
fn the_frontier_baseline_explores_with_the_same_robots_and_reports_itself() {
    let spec = worlds::by_name("two-rooms").unwrap();
    let cfg =
        RunConfig { agents: 2, seed: 3, strategy: Strategy::Frontier, ..RunConfig::default() };
    let a = run(&spec, &cfg).unwrap().report;
    assert_eq!(a.strategy, "frontier");
    assert_eq!(a.done_reason, "complete", "it ends on its own: {a:?}");
    // A peer, not a straw man: as complete and as safe as the issue asks of it.
    assert!(a.coverage >= 0.97, "{}", a.coverage);
    assert!(a.false_free_m2 <= 0.05, "{}", a.false_free_m2);
    assert_eq!((a.collisions.wall, a.collisions.robot), (0, 0));
    assert!(a.per_robot.iter().all(|p| p.scans >= 2), "both robots explore: {:?}", a.per_robot);
    let b = run(&spec, &cfg).unwrap().report;
    let strip = |r: &Report| Report {
        planning_ms: Default::default(),
        merge_ms: Default::default(),
        ..r.clone()
    };
    assert_eq!(strip(&a), strip(&b), "deterministic too");
}

#[test]
fn after_the_same_first_scan_the_frontier_grid_covers_what_the_safe_region_covers() {
    // Same world, seed and start: the first scan is the same reading for both strategies.
    let spec = worlds::by_name("seed-single-view").unwrap();
    let first = |strategy| {
        let cfg = RunConfig { agents: 1, seed: 1, strategy, ..RunConfig::default() };
        let r = run(&spec, &cfg).unwrap().report;
        r.coverage_curve.iter().find(|c| c.scans == 1).unwrap().coverage
    };
    let (nbv, frontier) = (first(Strategy::Nbv), first(Strategy::Frontier));
    assert!(nbv > 0.97, "{nbv}");
    assert!((nbv - frontier).abs() <= 0.01, "NBV {nbv:.4}, frontier {frontier:.4}");
}

#[test]
fn time_limited_runs_are_listed_not_averaged_into_the_summary() {
    // A 15-minute limit: seed-single-view ends on its own (one 4-minute scan), two-rooms
    // cannot (it needs ~70 minutes), so its runs are cut off.
    let spec = BenchSpec {
        worlds: vec![
            worlds::by_name("seed-single-view").unwrap(),
            worlds::by_name("two-rooms").unwrap(),
        ],
        agents: vec![1],
        seeds: vec![1, 2],
        strategies: vec![Strategy::Nbv],
        scan_modes: vec![ScanKind::Stop],
        jobs: 2,
        max_sim_time_s: 900.0,
        progress: false,
        frontier_file: None,
        beam_width_rad: 0.0,
    };
    let results = run_bench(&spec);
    let csv = summary_csv(&results.reports);
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |row: &[&str], name: &str| {
        row[header.iter().position(|h| *h == name).unwrap_or_else(|| panic!("{name}"))].to_string()
    };
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    let (done, cut) = (&rows[0], &rows[1]);
    assert_eq!((col(done, "complete"), col(done, "time_limit")), ("2".into(), "0".into()));
    assert!(col(done, "coverage_median").parse::<f64>().unwrap() > 0.97);
    assert_eq!(col(done, "time_limited"), "");
    // The cut-off runs: counted apart, no median at all, each listed with its coverage.
    assert_eq!((col(cut, "runs"), col(cut, "time_limit")), ("2".into(), "2".into()));
    for name in ["coverage_median", "t95_s_median", "scans_median", "path_m_median"] {
        assert_eq!(col(cut, name), "", "{name} must not average time-limited runs");
    }
    assert_eq!(col(cut, "t95_reached"), "0");
    let listed = col(cut, "time_limited");
    let entries: Vec<&str> = listed.split(';').collect();
    assert_eq!(entries.len(), 2, "{listed}");
    for (seed, e) in [1, 2].iter().zip(&entries) {
        assert!(e.starts_with(&format!("{seed}:0.")) && e.ends_with("@900s"), "{e}");
    }
    // Safety columns still count every run.
    assert_eq!(col(cut, "collisions_wall"), "0");
}

#[test]
fn the_bench_writes_results_summary_and_plots() {
    let dir = std::env::temp_dir().join(format!("fleet-bench-{}", std::process::id()));
    let spec = BenchSpec {
        worlds: vec![
            worlds::by_name("seed-single-view").unwrap(),
            worlds::by_name("arena").unwrap(),
        ],
        agents: vec![1, 2],
        seeds: vec![1, 2],
        strategies: vec![Strategy::Nbv, Strategy::Frontier],
        scan_modes: vec![ScanKind::Stop],
        jobs: 2,
        max_sim_time_s: 86_400.0,
        progress: false,
        frontier_file: None,
        beam_width_rad: 0.0,
    };
    let results = run_bench(&spec);
    assert_eq!(results.reports.len(), 16);
    assert!(results.meta.sim_speed_per_core > 1.0 && results.meta.sim_s > 0.0);
    let warnings = write_outputs(&results, &dir).unwrap();
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["reports"].as_array().unwrap().len(), 16);
    assert!(json["meta"]["peak_rss_mib"].as_f64().unwrap() > 0.0);
    let csv = std::fs::read_to_string(dir.join("summary.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 1 + 2 * 2 * 2, "{csv}");
    let header: Vec<&str> = rows[0].split(',').collect();
    for col in [
        "coverage_median",
        "t99_s_median",
        "scans_median",
        "scan_time_s_median",
        "path_m_median",
        "planning_p95_ms_median",
    ] {
        assert!(header.contains(&col), "{col}");
    }
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
    assert!(rows.iter().any(|r| r.starts_with("arena,2,frontier,2,")));
    // End reasons in their own columns, and the NBV / frontier ratios per world × agents.
    for col in ["complete", "nothing_reachable", "time_limit", "t95_reached", "time_limited"] {
        assert!(header.contains(&col), "{col}");
    }
    let ratios = std::fs::read_to_string(dir.join("strategies.csv")).unwrap();
    assert_eq!(ratios.lines().count(), 1 + 2 * 2, "{ratios}");
    assert!(ratios.starts_with("world,agents,t95_ratio,"), "{ratios}");
    // Plots need a TrueType font (fonts-dejavu-core, installed by the test command).
    assert!(warnings.is_empty(), "{warnings:?}");
    for png in ["coverage_arena.png", "coverage_seed-single-view.png", "speedup.png"] {
        let bytes = std::fs::read(dir.join(png)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG") && bytes.len() > 5_000, "{png}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_same_seed_gives_the_same_run() {
    let (a, b) = (quick("seed-multi-step", 2, 7), quick("seed-multi-step", 2, 7));
    // Planning times are wall-clock measurements of this machine; everything else is the
    // simulated outcome and must match exactly.
    let strip = |r: &Report| Report {
        planning_ms: Default::default(),
        merge_ms: Default::default(),
        ..r.clone()
    };
    assert_eq!(strip(&a), strip(&b));
    let c = quick("seed-multi-step", 2, 8);
    assert_ne!(strip(&a).coverage_curve, strip(&c).coverage_curve, "another seed, another run");
}

#[test]
fn scans_convert_sample_by_sample() {
    let scan = protocol::fixtures::scan(8, 3);
    let input = scan_input(&scan);
    assert_eq!(input.bearings.len(), 8);
    assert!((input.range_max_m - 2.0).abs() < 1e-9);
    for (b, w) in input.bearings.iter().zip(&scan.bearings) {
        for (s, t) in b.samples.iter().zip(&w.samples) {
            match (s, t) {
                (shared_map::scan::RangeReading::Range(m), protocol::RangeSample::Mm(mm)) => {
                    assert!((m * 1000.0 - f64::from(*mm)).abs() < 1e-6)
                }
                (shared_map::scan::RangeReading::OutOfRange, protocol::RangeSample::OutOfRange)
                | (shared_map::scan::RangeReading::Fault, protocol::RangeSample::Fault) => {}
                other => panic!("{other:?}"),
            }
        }
    }
}

#[test]
fn the_command_line_lists_worlds_and_rejects_bad_input() {
    let exe = env!("CARGO_BIN_EXE_sim-fleet");
    let out = Command::new(exe).arg("worlds").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for w in worlds::builtin() {
        assert!(text.contains(&w.name), "{text}");
    }
    let out = Command::new(exe).args(["run", "--world", "atlantis"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("unknown world") && err.contains("two-rooms"), "{err}");
    // Negative numbers are values, not unknown options: a start west of the origin (ROS
    // maps with negative origins need them) and a negative radius get checked, not
    // "unexpected argument '-1'".
    let out = Command::new(exe)
        .args(["run", "--world", "two-rooms", "--agents", "1", "--start", "-1,2,0"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("start 0 at (-1.00, 2.00)"), "{err}");
    let out = Command::new(exe)
        .args(["run", "--agents", "1", "--robot-radius-m", "-0.1"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("--robot-radius-m must be in"), "{err}");
    // A ROS map's image given where its `.yaml` belongs: a hint, not "invalid UTF-8".
    let dir = std::env::temp_dir().join(format!("fleet-cli-pgm-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("lab.pgm"), b"P5\n2 2\n255\n\xfe\xfe\xfe\xfe").unwrap();
    std::fs::write(dir.join("lab.yaml"), "image: lab.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
        .unwrap();
    let out = Command::new(exe)
        .args(["run", "--world-file"])
        .arg(dir.join("lab.pgm"))
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        !out.status.success() && err.contains("lab.yaml") && err.contains("map image"),
        "{err}"
    );
    // A frontier config file: a typo names the key and the file; a good one is used.
    std::fs::write(dir.join("typo.toml"), "[frontier]\npotential_scal = 1.0\n").unwrap();
    // No frontier is 50 m long: the run ends after its first scan (4 with the defaults).
    std::fs::write(dir.join("lite.toml"), "[frontier]\nmin_frontier_size = 50.0\n").unwrap();
    let frontier = |file: &str, strategy: &str| {
        Command::new(exe)
            .args(["run", "--world", "seed-multi-step", "--agents", "1", "--strategy", strategy])
            .arg("--frontier-config")
            .arg(dir.join(file))
            .env("RUST_BACKTRACE", "0")
            .output()
            .unwrap()
    };
    let out = frontier("typo.toml", "frontier");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        !out.status.success() && err.contains("potential_scal") && err.contains("typo.toml"),
        "{err}"
    );
    let out = frontier("lite.toml", "nbv");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("--strategy frontier"), "{err}");
    let out = frontier("lite.toml", "frontier");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("scans 1 ("), "the file is applied: {text}");
    let out = frontier("missing.toml", "frontier");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("missing.toml"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
    let out = Command::new(exe).args(["run", "--agents", "0"]).output().unwrap();
    assert!(!out.status.success());
    let out = Command::new(exe).args(["run", "--strategy", "random"]).output().unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("nbv or frontier"), "{err}");
    let out = Command::new(exe).args(["bench", "--worlds", "arena,atlantis"]).output().unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("unknown world \"atlantis\""), "{err}");
    let out = Command::new(exe).args(["bench", "--agents", "1,0"]).output().unwrap();
    assert!(!out.status.success());
    let out = Command::new(exe)
        .args([
            "run",
            "--world",
            "seed-single-view",
            "--agents",
            "1",
            "--report",
            "/tmp/sim-fleet-test-report.json",
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string("/tmp/sim-fleet-test-report.json").unwrap())
            .unwrap();
    for key in [
        "world",
        "agents",
        "seed",
        "strategy",
        "done_reason",
        "sim_time_s",
        "coverage",
        "false_free_m2",
        "free_area_m2",
        "t90_s",
        "t99_s",
        "scans",
        "path_length_m",
        "per_robot",
        "merge_failures",
        "collisions",
        "planning_ms",
        "coverage_curve",
        "overlap_ratio",
    ] {
        assert!(json.get(key).is_some(), "report lacks {key}");
    }
}

#[test]
fn starts_and_overrides_are_checked_and_used() {
    let spec = worlds::by_name("seed-multi-step").unwrap();
    let bad = |starts: Vec<Pose2>| {
        run(
            &spec,
            &RunConfig {
                agents: starts.len().max(1),
                starts: Some(starts),
                ..RunConfig::default()
            },
        )
        .unwrap_err()
    };
    assert!(
        matches!(bad(vec![Pose2::new(3.0, 3.0, 0.0)]), RunError::StartBlocked { index: 0, .. }),
        "inside the missing corner of the L"
    );
    assert!(
        matches!(bad(vec![Pose2::new(0.02, 0.7, 0.0)]), RunError::StartBlocked { .. }),
        "too close to a wall"
    );
    assert!(matches!(
        bad(vec![Pose2::new(0.7, 0.7, 0.0), Pose2::new(0.75, 0.7, 0.0)]),
        RunError::StartsOverlap(0, 1)
    ));
    let count = run(
        &spec,
        &RunConfig {
            agents: 2,
            starts: Some(vec![Pose2::new(0.7, 0.7, 0.0)]),
            ..RunConfig::default()
        },
    )
    .unwrap_err();
    assert_eq!(count, RunError::StartCount { given: 1, agents: 2 });
    let out = run(
        &spec,
        &RunConfig {
            agents: 1,
            starts: Some(vec![Pose2::new(4.2, 0.7, 3.1)]),
            range_max_m: Some(1.5),
            ..RunConfig::default()
        },
    )
    .unwrap();
    assert_eq!(out.report.done_reason, "complete");
    assert!(out.report.coverage >= 0.97, "{}", out.report.coverage);
}

#[test]
fn the_map_exports_as_geojson_with_solid_and_free_edges() {
    let spec = worlds::by_name("seed-single-view").unwrap();
    let out = run(&spec, &RunConfig { agents: 1, ..RunConfig::default() }).unwrap();
    let gj = sim_fleet::geojson::map_geojson(&out.map);
    let features = gj["features"].as_array().unwrap();
    let polygons: Vec<_> =
        features.iter().filter(|f| f["properties"]["kind"] == "safe_region").collect();
    assert_eq!(polygons.len(), out.map.polygons().len());
    let ring = polygons[0]["geometry"]["coordinates"][0].as_array().unwrap();
    assert_eq!(ring.first(), ring.last(), "rings are closed");
    // The solid and free lines together are exactly the boundary.
    let length: f64 = features
        .iter()
        .filter(|f| f["geometry"]["type"] == "LineString")
        .map(|f| {
            let c = f["geometry"]["coordinates"].as_array().unwrap();
            c.windows(2)
                .map(|w| {
                    (w[0][0].as_f64().unwrap() - w[1][0].as_f64().unwrap())
                        .hypot(w[0][1].as_f64().unwrap() - w[1][1].as_f64().unwrap())
                })
                .sum::<f64>()
        })
        .sum();
    let boundary = out.map.solid_edge_length() + out.map.free_edge_length();
    assert!((length - boundary).abs() < 1e-6, "{length} vs {boundary}");
    assert!(features.iter().any(|f| f["properties"]["kind"] == "solid"));
}

#[test]
fn the_ranger_noise_matches_the_datasheet_table() {
    use rand::SeedableRng;
    // A wall straight ahead at several distances: sample mean and σ of 4 000 readings.
    let noise = shared_map::RangeNoise::default();
    let cfg = RunConfig::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    for d in [0.5, 1.2, 1.6, 1.9] {
        let world = shared_map::World::rectangle(Point2::new(-1.0, -1.0), Point2::new(d, 1.0));
        let walls = world.wall_index();
        let n = 4000;
        let samples: Vec<f64> = (0..n)
            .filter_map(|_| {
                match sim_fleet::fleet::range_sample(
                    &walls,
                    Pose2::new(0.0, 0.0, 0.0),
                    3.0,
                    &cfg,
                    &mut rng,
                ) {
                    protocol::RangeSample::Mm(mm) => Some(f64::from(mm) / 1000.0),
                    _ => None,
                }
            })
            .collect();
        assert_eq!(samples.len(), n, "all in range at {d} m");
        let mean = samples.iter().sum::<f64>() / n as f64;
        let sd =
            (samples.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0)).sqrt();
        let sigma = noise.sigma_m(d);
        // Sampling error of σ̂ is σ/√(2n) ≈ 1.1 % here; allow 5 % plus the 1 mm rounding.
        assert!((mean - d).abs() < 4.0 * sigma / (n as f64).sqrt() + 5e-4, "mean {mean} at {d} m");
        assert!((sd - sigma).abs() < 0.05 * sigma + 5e-4, "σ {sd} vs table {sigma} at {d} m");
    }
}

#[test]
fn the_documented_world_file_loads_and_explores() {
    let text = include_str!("../worlds/example.toml");
    let loaded = sim_fleet::world_file::parse(text, "example").unwrap();
    assert_eq!(loaded.spec.name, "example-l-room");
    assert_eq!(loaded.spec.world.islands.len(), 1);
    assert_eq!(loaded.spec.starts.len(), 2);
    assert_eq!(loaded.robot_radius_m, Some(0.08));
    let out = run(
        &loaded.spec,
        &RunConfig { agents: 2, robot_radius_m: loaded.robot_radius_m, ..RunConfig::default() },
    )
    .unwrap();
    assert_eq!(out.report.done_reason, "complete");
    assert!(out.report.coverage >= 0.97 && out.report.false_free_m2 <= 1e-3, "{:?}", out.report);
    // Unknown keys and bad geometry are errors that say what is wrong.
    let err = sim_fleet::world_file::parse(&text.replace("name =", "nmae ="), "x").unwrap_err();
    assert!(err.to_string().contains("nmae"), "{err}");
    let err = sim_fleet::world_file::parse("outer = [[0.0, 0.0], [1.0, 0.0]]", "x").unwrap_err();
    assert!(err.to_string().contains("degenerate"), "{err}");
    let err = sim_fleet::world_file::parse(
        "outer = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]\nstarts = [[5.0, 5.0, 0.0]]",
        "x",
    )
    .unwrap_err();
    assert!(err.to_string().contains("start 0"), "{err}");
}

#[test]
fn built_in_worlds_round_trip_through_the_file_format() {
    for spec in worlds::builtin() {
        let loaded =
            sim_fleet::world_file::parse(&sim_fleet::world_file::export(&spec), "x").unwrap();
        assert_eq!(loaded.spec.name, spec.name);
        assert_eq!(loaded.spec.world, spec.world);
        assert_eq!(loaded.spec.starts, spec.starts);
        assert!((loaded.spec.range_max_m - spec.range_max_m).abs() < 1e-12);
    }
}

#[test]
fn a_world_without_starts_places_robots_at_the_clearest_points() {
    let loaded = sim_fleet::world_file::parse(
        "outer = [[0.0, 0.0], [4.0, 0.0], [4.0, 2.0], [0.0, 2.0]]",
        "box",
    )
    .unwrap();
    assert_eq!(loaded.spec.name, "box");
    let first = loaded.spec.starts[0].position;
    assert!((first.y - 1.0).abs() < 0.05, "the widest clearance is on the mid line: {first:?}");
    assert!(loaded.spec.starts.windows(2).all(|w| w[0].position.distance(w[1].position) >= 0.5));
}

#[test]
fn a_ros_map_loads_with_the_right_scale_and_origin() {
    // 40 × 30 px at 5 cm: a 2-px wall around, a 4 × 4 px pillar; origin (−1, 2).
    let (w, h, res) = (40usize, 30usize, 0.05);
    let mut px = vec![254u8; w * h];
    for r in 0..h {
        for c in 0..w {
            let wall = r < 2 || c < 2 || r >= h - 2 || c >= w - 2;
            let pillar = (12..16).contains(&r) && (20..24).contains(&c);
            if wall || pillar {
                px[r * w + c] = 0;
            }
        }
    }
    let dir = std::env::temp_dir().join(format!("fleet-rosmap-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut pgm = format!("P5\n# made by a test\n{w} {h}\n255\n").into_bytes();
    pgm.extend(&px);
    std::fs::write(dir.join("room.pgm"), pgm).unwrap();
    std::fs::write(dir.join("room.yaml"), "image: room.pgm\nresolution: 0.05\norigin: [-1.0, 2.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196  # map_server default\n").unwrap();
    let spec = sim_fleet::ros_map::load(&dir.join("room.yaml")).unwrap();
    let free_px = (w - 4) * (h - 4) - 16;
    // Polygon booleans snap to a fine grid: micrometre tolerances.
    assert!(
        (spec.world.free_area() - free_px as f64 * res * res).abs() < 1e-6,
        "{}",
        spec.world.free_area()
    );
    let xs: Vec<f64> = spec.world.outer.iter().map(|p| p.x).collect();
    let ys: Vec<f64> = spec.world.outer.iter().map(|p| p.y).collect();
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    let max = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert!(
        (min(&xs) - (-1.0 + 2.0 * res)).abs() < 1e-6
            && (max(&xs) - (-1.0 + 38.0 * res)).abs() < 1e-6
    );
    assert!(
        (min(&ys) - (2.0 + 2.0 * res)).abs() < 1e-6 && (max(&ys) - (2.0 + 28.0 * res)).abs() < 1e-6
    );
    assert_eq!(spec.world.islands.len(), 1, "the pillar is an island");
    // Image row 0 is north: the pillar (rows 12..16) lies at y = 2 + (30 − 16..12) · 0.05.
    let pillar_y: Vec<f64> = spec.world.islands[0].iter().map(|p| p.y).collect();
    assert!(
        (min(&pillar_y) - (2.0 + 14.0 * res)).abs() < 1e-6
            && (max(&pillar_y) - (2.0 + 18.0 * res)).abs() < 1e-6
    );
    let out = run(&spec, &RunConfig { agents: 1, ..RunConfig::default() }).unwrap();
    assert_eq!(out.report.done_reason, "complete");
    assert!(out.report.coverage >= 0.97 && out.report.false_free_m2 <= 1e-3, "{:?}", out.report);
    // Bad input says what is wrong.
    std::fs::write(dir.join("bad.yaml"), "image: room.pgm\nresolution: -1\norigin: [0, 0, 0]\n")
        .unwrap();
    let err = sim_fleet::ros_map::load(&dir.join("bad.yaml")).unwrap_err();
    assert!(err.to_string().contains("resolution"), "{err}");
    assert!(sim_fleet::ros_map::parse_pgm(b"P6\n1 1\n255\n\0\0\0").is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The Python with `rerun-sdk` (pinned like the Rust crate) the test command installs.
fn rerun_python() -> std::path::PathBuf {
    std::env::var_os("FLEET_PYTHON").map(Into::into).unwrap_or_else(|| {
        std::path::PathBuf::from(std::env::var("HOME").unwrap())
            .join(".cache/fleet/venv/bin/python")
    })
}

#[test]
fn a_run_saves_a_recording_that_reads_back_with_every_entity() {
    let dir = std::env::temp_dir().join(format!("fleet-rrd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let report = dir.join("run.json");
    let exe = env!("CARGO_BIN_EXE_sim-fleet");
    let out = Command::new(exe)
        .args(["run", "--world", "seed-multi-step", "--agents", "2", "--seed", "1", "--report"])
        .arg(&report)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    // A report alone writes no recording (it is big and slows the run).
    let rrd = dir.join("run.rrd");
    assert!(!rrd.exists(), "a recording was written unasked");
    let out = Command::new(exe)
        .args(["run", "--world", "seed-multi-step", "--agents", "2", "--seed", "1", "--report"])
        .arg(&report)
        .arg(format!("--rerun=save={}", rrd.display()))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(stdout.contains("recording:") && rrd.exists(), "saved where asked: {stdout}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let scans = json["scans"].as_u64().unwrap();
    assert!(scans >= 3);

    let python = rerun_python();
    assert!(
        python.exists(),
        "{} missing: run ./scripts/test.sh (it installs rerun-sdk into a venv) or set FLEET_PYTHON",
        python.display()
    );
    // The CLI shipped with the same rerun-sdk.
    let rerun = python.with_file_name("rerun");
    let verify = Command::new(&rerun).args(["rrd", "verify"]).arg(&rrd).output().unwrap();
    assert!(
        verify.status.success(),
        "rerun rrd verify: {}{}",
        String::from_utf8_lossy(&verify.stdout),
        String::from_utf8_lossy(&verify.stderr)
    );
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../viz/scripts/check_rrd.py");
    let check = Command::new(&python)
        .arg(script)
        .arg(&rrd)
        .args(["--scans", &scans.to_string(), "--agents", "2"])
        .output()
        .unwrap();
    assert!(check.status.success(), "check_rrd.py: {}", String::from_utf8_lossy(&check.stderr));
    let summary: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(summary["entities"][viz::entities::SCAN_RAW]["rows"].as_u64(), Some(scans));

    // `--rerun off` writes nothing; a bad sink is refused clearly.
    std::fs::remove_file(&rrd).unwrap();
    let out = Command::new(exe)
        .args(["run", "--world", "seed-single-view", "--agents", "1", "--rerun", "off", "--report"])
        .arg(&report)
        .output()
        .unwrap();
    assert!(out.status.success() && !rrd.exists());
    let out = Command::new(exe).args(["run", "--rerun", "record"]).output().unwrap();
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(!out.status.success() && err.contains("save=FILE.rrd"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `sim-fleet` with `args`, no backtraces; (success, stdout, stderr).
fn sim(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sim-fleet"))
        .args(args)
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Asserts a failure before any work: non-zero, no summary printed, every `needle` in
/// the message.
fn fails_up_front(args: &[&str], needles: &[&str]) {
    let (ok, out, err) = sim(args);
    assert!(!ok, "{args:?} succeeded:\n{out}");
    assert!(!out.contains("done:"), "{args:?} ran before failing:\n{out}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: no `{n}` in:\n{err}");
    }
    // One error line (no backtrace, no "Caused by" repeat; clap adds a `--help` hint).
    assert_eq!(err.lines().filter(|l| l.starts_with("error")).count(), 1, "{args:?}:\n{err}");
    assert!(!err.contains("Caused by") && !err.contains("backtrace"), "{args:?}:\n{err}");
}

#[test]
fn options_that_cannot_work_fail_before_the_run_naming_the_fix() {
    let dir = std::env::temp_dir().join(format!("fleet-cli-early-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let d = dir.to_string_lossy().into_owned();
    // Options of another mode are refused, not ignored.
    fails_up_front(&["run", "--kill-agent", "1@10"], &["--kill-agent", "--processes"]);
    fails_up_front(&["run", "--drop-fraction", "0.2"], &["--drop-fraction", "--bus zenoh"]);
    fails_up_front(&["run", "--fault-reorder", "0.2"], &["--fault-reorder", "--bus zenoh"]);
    let zenoh = ["run", "--bus", "zenoh", "--fault-duplicate"];
    fails_up_front(&[&zenoh[..], &["1.5"]].concat(), &["--fault-duplicate", "[0, 1]"]);
    fails_up_front(&[&zenoh[..], &["0.6", "--fault-delay", "0.6"]].concat(), &["add up to 1.2"]);
    fails_up_front(&[&zenoh[..], &["0.1", "--fault-delay-s", "0"]].concat(), &["--fault-delay-s"]);
    fails_up_front(&["run", "--state-dir", &d], &["--state-dir", "--processes"]);
    fails_up_front(&["run", "--connect", "tcp/127.0.0.1:7447"], &["--connect", "--bus zenoh"]);
    fails_up_front(&["run", "--bus", "zenoh", "--strategy", "frontier"], &["NBV strategy only"]);
    // Network options are checked before anything opens.
    fails_up_front(
        &["run", "--bus", "zenoh", "--zenoh-config", &format!("{d}/missing.json5")],
        &["--zenoh-config", "missing.json5", "no such file"],
    );
    fails_up_front(
        &["run", "--bus", "zenoh", "--connect", "tcp/127.0.0.1"],
        &["--connect tcp/127.0.0.1", "no port"],
    );
    fails_up_front(&["run", "--bus", "zenoh", "--listen", "127.0.0.1:7447"], &["PROTOCOL/ADDRESS"]);
    // Output paths that cannot be written are found before a long run, not after it.
    fails_up_front(
        &["run", "--report", &format!("{d}/no/such/folder/r.json")],
        &["--report", "does not exist"],
    );
    fails_up_front(&["run", "--map-out", &d], &["--map-out", "is a folder"]);
    std::fs::write(dir.join("a-file"), b"x").unwrap();
    fails_up_front(
        &["run", "--bus", "zenoh", "--processes", "--state-dir", &format!("{d}/a-file/state")],
        &["--state-dir", "cannot create"],
    );
    fails_up_front(&["bench", "--out", &format!("{d}/a-file")], &["--out", "cannot create"]);
    fails_up_front(&["run", "--heartbeat-s", "-1"], &["--heartbeat-s must be 0 (off)"]);
    // Values that would make a run meaningless.
    fails_up_front(&["run", "--start", "1.1,0.8,1e9", "--agents", "1"], &["not a heading"]);
    fails_up_front(
        &["run", "--world", "seed-single-view", "--range-max-m", "0.15"],
        &["twice the robot's clearance"],
    );
    fails_up_front(
        &["run", "--world", "seed-single-view", "--agents", "32"],
        &["has room for", "fewer --agents"],
    );
    fails_up_front(
        &["run", "--report", &format!("{d}/x.json"), "--map-out", &format!("{d}/./x.json")],
        &["name the same file"],
    );
    fails_up_front(
        &["run", "--bus", "zenoh", "--processes", "--kill-agent", "5@10"],
        &["there is no robot 5"],
    );
    fails_up_front(
        &["run", "--bus", "zenoh", "--processes", "--kill-agent", "0@NaN"],
        &["--kill-agent"],
    );
    fails_up_front(&["run", "--sync-timeout-ms", "5"], &["--sync-timeout-ms", "--bus zenoh"]);
    fails_up_front(&["run", "--bus", "zenoh", "--processes", "--fresh"], &["--state-dir"]);
    // A world in millimetres typed as metres.
    let huge = dir.join("huge.toml");
    std::fs::write(
        &huge,
        "name = \"huge\"\nouter = [[0.0, 0.0], [3000.0, 0.0], [3000.0, 2000.0], [0.0, 2000.0]]\nstarts = [[10.0, 10.0, 0.0]]\n",
    )
    .unwrap();
    fails_up_front(&["run", "--world-file", &huge.to_string_lossy()], &["larger than 1 km"]);
    // The same without starts (the start search was the slow part) and far from the origin.
    std::fs::write(&huge, "outer = [[0.0, 0.0], [3000.0, 0.0], [3000.0, 2000.0], [0.0, 2000.0]]\n")
        .unwrap();
    fails_up_front(&["run", "--world-file", &huge.to_string_lossy()], &["larger than 1 km"]);
    std::fs::write(
        &huge,
        "outer = [[10000.0, 0.0], [10004.0, 0.0], [10004.0, 3.0], [10000.0, 3.0]]\n",
    )
    .unwrap();
    fails_up_front(
        &["run", "--world-file", &huge.to_string_lossy()],
        &["from the origin", "shift it"],
    );
    // A coordinator nobody runs: a bounded wait, then an error saying what was tried.
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let dead = format!("tcp/127.0.0.1:{port}");
    let (ok, out, err) = sim(&[
        "run",
        "--bus",
        "zenoh",
        "--connect",
        &dead,
        "--no-multicast",
        "--startup-wait-s",
        "2",
    ]);
    assert!(!ok && !out.contains("done:"), "{out}");
    assert!(
        err.contains("no coordinator on root `fleet` after 2 s")
            && err.contains("no Zenoh peer or router reached")
            && err.contains(&dead),
        "{err}"
    );
    // A missing world file: the cause once.
    let (ok, _, err) = sim(&["run", "--world-file", &format!("{d}/nowhere.toml")]);
    assert!(!ok);
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A ROS map (PGM + YAML) in `dir` from rows of `#` (wall) and `.` (free), 0.1 m/px.
fn ros_map(dir: &std::path::Path, name: &str, rows: &[String], negate: bool) -> String {
    let (w, h) = (rows[0].len(), rows.len());
    let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
    for r in rows {
        pgm.extend(r.bytes().map(|c| if c == b'#' { 0u8 } else { 254u8 }));
    }
    std::fs::write(dir.join(format!("{name}.pgm")), pgm).unwrap();
    let yaml = format!(
        "image: {name}.pgm\nresolution: 0.1\norigin: [-2.0, -1.5, 0.0]\nnegate: {}\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
        u8::from(negate)
    );
    let path = dir.join(format!("{name}.yaml"));
    std::fs::write(&path, yaml).unwrap();
    path.to_string_lossy().into_owned()
}

#[test]
fn ros_maps_report_dropped_rooms_negate_and_loading() {
    let dir = std::env::temp_dir().join(format!("fleet-cli-ros-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    // Two rooms without a door: 3 × 3 m and 2.9 × 3 m (the smaller one is dropped).
    let row = |inner: &str| format!("#{inner}#");
    let mut rows = vec!["#".repeat(62)];
    for _ in 0..30 {
        rows.push(row(&format!("{}#{}", ".".repeat(30), ".".repeat(29))));
    }
    rows.push("#".repeat(62));
    let two = ros_map(&dir, "two", &rows, false);
    let (ok, out, err) =
        sim(&["run", "--world-file", &two, "--agents", "1", "--max-sim-time", "50"]);
    assert!(ok, "{err}");
    assert!(
        err.contains("1 free region not connected to the largest") && err.contains("8.7 m²"),
        "{err}"
    );
    assert!(out.contains("time limit"), "{out}");
    // The same image read with `negate: 1`: the walls (one pixel thick) become the free
    // space, too thin for a robot; the error says so and names `negate` (not "start 0 is
    // not in free space" for a start nobody gave).
    let negated = ros_map(&dir, "negated", &rows, true);
    let (ok, _, err) = sim(&["run", "--world-file", &negated, "--agents", "1"]);
    assert!(!ok);
    assert!(err.contains("no free spot") && err.contains("negate"), "{err}");
    // YAML that map_server would read otherwise, or that cannot be meant.
    for (extra, needle) in [
        ("mode: raw\n", "mode \"raw\" is not supported"),
        ("resolution: 0.2\n", "appears twice"),
        ("free_thresh: 0.9\noccupied_thresh: 0.1\n", "free_thresh not above occupied_thresh"),
    ] {
        let text = std::fs::read_to_string(&two).unwrap();
        let text: String = text
            .lines()
            .filter(|l| {
                !extra.lines().any(|e| {
                    e.split(':').next() == l.split(':').next() && !e.starts_with("resolution")
                })
            })
            .map(|l| format!("{l}\n"))
            .collect::<String>()
            + extra;
        let path = dir.join("odd.yaml");
        std::fs::write(&path, text).unwrap();
        let (ok, _, err) = sim(&["run", "--world-file", &path.to_string_lossy(), "--agents", "1"]);
        assert!(!ok && err.contains(needle), "{extra:?}: {err}");
    }
    let nan = std::fs::read_to_string(&two).unwrap().replace("origin: [-2.0", "origin: [nan");
    std::fs::write(dir.join("nan.yaml"), nan).unwrap();
    let (ok, _, err) =
        sim(&["run", "--world-file", &dir.join("nan.yaml").to_string_lossy(), "--agents", "1"]);
    assert!(!ok && err.contains("origin") && !err.contains("panicked"), "{err}");
    let tiny =
        std::fs::read_to_string(&two).unwrap().replace("resolution: 0.1", "resolution: 0.0001");
    std::fs::write(dir.join("tiny.yaml"), tiny).unwrap();
    let (ok, _, err) =
        sim(&["run", "--world-file", &dir.join("tiny.yaml").to_string_lossy(), "--agents", "1"]);
    assert!(!ok && err.contains("0.001–1 m/px") && !err.contains("panicked"), "{err}");
    // A big image says it is loading before the (slow) conversion.
    let mut big = vec!["#".repeat(520)];
    for _ in 0..500 {
        big.push(row(&".".repeat(518)));
    }
    big.push("#".repeat(520));
    let big = ros_map(&dir, "big", &big, false);
    let (ok, _, err) = sim(&["run", "--world-file", &big, "--agents", "1", "--max-sim-time", "1"]);
    assert!(ok, "{err}");
    assert!(err.contains("loading ROS map") && err.contains("520×502 px"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_summary_reads_plainly() {
    let (ok, out, err) = sim(&["run", "--world", "seed-single-view", "--agents", "1"]);
    assert!(ok, "{err}");
    let lines: Vec<&str> = out.lines().collect();
    // The header comes first, robots counted in words that agree with the number.
    assert!(lines[0].starts_with("world seed-single-view · 1 robot ·"), "{out}");
    assert!(lines[1].starts_with("done: "), "{out}");
    assert!(
        !out.contains("1 robots") && !out.contains("1 scans") && !out.contains("-0.0"),
        "{out}"
    );
    assert!(!out.contains('\u{1b}') && !err.contains('\u{1b}'), "colour codes off a terminal");
    // A long run says it is alive (here every few milliseconds of wall time).
    let (ok, _, err) = sim(&[
        "run",
        "--world",
        "office",
        "--agents",
        "1",
        "--heartbeat-s",
        "0.01",
        "--max-sim-time",
        "600",
    ]);
    assert!(ok, "{err}");
    assert!(err.contains("s simulated") && err.contains("% covered"), "no heartbeat: {err}");
    // Output into a pipe closed early (`| head -1`): the shell's SIGPIPE status, no panic.
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim-fleet"))
        .args(["run", "--world", "seed-single-view", "--agents", "1"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    // The terms are explained where a user looks.
    let (_, help, _) = sim(&["run", "--help"]);
    for term in ["free edge", "false-free", "t90", "overlap", "Exit status"] {
        assert!(help.contains(term), "--help does not explain {term}");
    }
}

/// A readable fingerprint of an in-process run: its outcome in figures, then an FNV-1a
/// digest of the whole report without the wall-clock planning and merge times.
fn fingerprint(world: &str, agents: usize, seed: u64, strategy: Strategy) -> String {
    let spec = worlds::by_name(world).unwrap();
    let cfg = RunConfig { agents, seed, strategy, ..RunConfig::default() };
    let r = run(&spec, &cfg).unwrap().report;
    let stripped =
        Report { planning_ms: Default::default(), merge_ms: Default::default(), ..r.clone() };
    let json = serde_json::to_string(&stripped).unwrap();
    let digest = json
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325_u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01b3));
    format!(
        "{world} x{agents} seed {seed} {}: {} scans {} path {:.6} coverage {:.9} t {:.2} \
         vertices {} digest {digest:016x}",
        strategy.name(),
        r.done_reason,
        r.scans,
        r.path_length_m,
        r.coverage,
        r.sim_time_s,
        r.map_vertices
    )
}

/// Reference runs pinned field by field (through the digest): a refactor that claims to
/// change no behaviour must leave these exactly as they are. A change that means to alter
/// exploration updates them and says so in its commit (last: the merge runs its booleans
/// in a window around the scan; crossing points rounded onto the window's border move
/// maps by fractions of a millimetre, which moved four of the five NBV runs: scans
/// 31/18/6/26/51 → 28/18/6/24/57, path 54.5/31.0/0.5/48.4/119.4 →
/// 44.8/31.0/0.5/45.0/158.9 m, coverage −0.01/±0/±0/+0.23/+0.12 points; one seed each,
/// so this is chaos, not a trend; frontier unchanged).
#[test]
fn reference_runs_are_pinned() {
    let runs = [
        ("two-rooms", 3, 1, Strategy::Nbv),
        ("furnished", 2, 3, Strategy::Nbv),
        ("arena", 4, 2, Strategy::Nbv),
        ("seed-multi-step", 2, 7, Strategy::Frontier),
        // Pinned after the refactor (not compared with the code before it): fleets whose
        // greedy assignment hands out several targets per decision.
        ("seed-islands", 4, 2, Strategy::Nbv),
        ("maze", 3, 1, Strategy::Nbv),
    ];
    let got: Vec<String> =
        runs.iter().map(|&(w, n, s, strategy)| fingerprint(w, n, s, strategy)).collect();
    let want = [
        "two-rooms x3 seed 1 nbv: complete scans 28 path 44.768033 coverage 0.992583606 \
         t 2472.64 vertices 627 digest d15b3d0d402a2cd6",
        "furnished x2 seed 3 nbv: complete scans 18 path 30.962040 coverage 0.989027421 \
         t 2315.22 vertices 576 digest 88b850ca2e9a91cc",
        "arena x4 seed 2 nbv: complete scans 6 path 0.467193 coverage 0.982404299 \
         t 534.26 vertices 128 digest ef75e3cd562e8e3e",
        "seed-multi-step x2 seed 7 frontier: complete scans 5 path 5.333681 coverage 0.988262161 \
         t 732.80 vertices 1445 digest 6eae92fcda210933",
        "seed-islands x4 seed 2 nbv: complete scans 24 path 45.021796 coverage 0.993862917 \
         t 1563.06 vertices 481 digest 3c6aad4ad5cc72dd",
        "maze x3 seed 1 nbv: complete scans 57 path 158.923069 coverage 0.991732471 \
         t 5099.90 vertices 1363 digest b3bf2d700c45a7c9",
    ];
    assert_eq!(got, want);
}
