//! Figures for the issue notes: local region from a 180 × 5 scan, merge into global maps of
//! ~100 / 1 000 / 10 000 vertices (windowed, and the whole-map reference at 10 000), a
//! rescan from a spot already scanned (its region lies inside the known map), A(q) and visible solid length for one candidate, and one
//! full NBV decision (candidates + scoring + paths) for 1 and 8 idle robots, and the same
//! right after a merge with the erosion kept up to date (`ErodedMap`) against eroding
//! the whole map; validation of a hostile comb with 4 000 islands.
#![allow(clippy::print_stdout, clippy::unwrap_used, missing_docs)]

#[path = "../tests/common/mod.rs"]
mod common;

use common::*;
use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::scan::{ScanConfig, local_region};
use shared_map::{
    MergeConfig, SafeRegion, SimSensor, VisibilityIndex, World, merge, merge_reference,
};
use std::hint::black_box;

/// A global map of at least `target` vertices: grid scans of a world sized to match (and
/// the poses they were taken from).
fn global_map(target: usize) -> (World, SafeRegion, Vec<shared_map::Pose2>) {
    let (w, h, islands, spacing) = match target {
        0..=200 => (2.0, 1.6, 0, 0.8),
        201..=2000 => (9.0, 7.0, 6, 0.8),
        _ => (55.0, 36.0, 120, 0.7),
    };
    let world = random_world(target as u64, w, h, islands);
    let poses = grid_poses(&world, spacing, 0.3);
    let cfg = MergeConfig::default();
    let mut global = SafeRegion::empty();
    for local in local_regions(&world, &poses, 1) {
        global = merge(&global, &local, &cfg).region;
    }
    (world, global, poses)
}

fn bench(c: &mut Criterion) {
    let world = World::new(rect(0.0, 0.0, 5.0, 4.0), vec![rect(2.0, 1.5, 2.6, 2.2)]).unwrap();
    let scan = world.simulate_scan(
        &world.wall_index(),
        shared_map::Pose2::new(1.0, 1.0, 0.0),
        &SimSensor::default(),
        &mut StdRng::seed_from_u64(1),
    );
    let cfg = ScanConfig::default();
    c.bench_function("local_region_180x5", |b| {
        b.iter(|| local_region(black_box(&scan), &cfg).unwrap())
    });

    let merge_cfg = MergeConfig::default();
    for target in [100usize, 1_000, 10_000] {
        let (world, global, poses) = global_map(target);
        let pose = random_poses(&world, 7, 1, 0.3)[0];
        let local = local_regions(&world, &[pose], 3).remove(0);
        println!(
            "merge_into_{target}: global map has {} vertices, {:.1} m², local {} vertices",
            global.vertex_count(),
            global.area(),
            local.vertex_count()
        );
        c.bench_function(&format!("merge_into_{target}"), |b| {
            b.iter_batched(
                || (),
                |()| merge(black_box(&global), black_box(&local), &merge_cfg),
                BatchSize::SmallInput,
            )
        });
        if target >= 1_000 {
            // A rescan: the middle pose of the map's own scans, fresh sensor noise.
            let spot = poses[poses.len() / 2];
            let rescan = local_regions(&world, &[spot], 99).remove(0);
            let out = merge(&global, &rescan, &merge_cfg);
            println!(
                "merge_rescan_{target}: local {} vertices, {:.4} m² added, booleans windowed {} whole {}",
                rescan.vertex_count(),
                out.stats.added_area_m2,
                out.stats.windowed_booleans,
                out.stats.whole_booleans
            );
            c.bench_function(&format!("merge_rescan_{target}"), |b| {
                b.iter(|| merge(black_box(&global), black_box(&rescan), &merge_cfg))
            });
        }
        if target == 10_000 {
            c.bench_function("merge_reference_into_10000", |b| {
                b.iter(|| merge_reference(black_box(&global), black_box(&local), &merge_cfg))
            });
        }
        if target == 1_000 {
            let index = VisibilityIndex::new(&global);
            c.bench_function("visibility_index_build_1000", |b| {
                b.iter(|| VisibilityIndex::new(black_box(&global)))
            });
            let q = pose.position;
            c.bench_function("potential_gain_A(q)_180_rays", |b| {
                b.iter(|| index.potential_gain(black_box(q), 2.0, 180))
            });
            c.bench_function("visible_solid_length_180_rays", |b| {
                b.iter(|| index.visible_solid_length(black_box(q), 2.0, 60f64.to_radians(), 180))
            });
        }
    }
}

fn bench_decision(c: &mut Criterion) {
    use shared_map::eroded_map::ErodedMap;
    use shared_map::nbv::{Blacklist, ErodedView, NbvConfig, decide, decide_with};
    use shared_map::reachable::eroded;
    use shared_map::robots::IdleRobot;
    // A partly explored 14 × 9 m world with islands: scans from its western half only.
    let world = random_world(5, 14.0, 9.0, 10);
    let poses: Vec<_> =
        grid_poses(&world, 0.9, 0.3).into_iter().filter(|p| p.position.x < 7.0).collect();
    let cfg = MergeConfig::default();
    let mut global = SafeRegion::empty();
    // The map one scan before the last: the erosion a coordinator would hold.
    let mut before = SafeRegion::empty();
    for local in local_regions(&world, &poses, 2) {
        before = global.clone();
        global = merge(&global, &local, &cfg).region;
    }
    let robots: Vec<IdleRobot> = grid_poses(&world, 1.0, 0.5)
        .into_iter()
        .filter(|p| p.position.x < 6.5 && global.contains(p.position))
        .take(8)
        .enumerate()
        .map(|(i, p)| IdleRobot { id: u16::try_from(i).unwrap_or(u16::MAX), position: p.position })
        .collect();
    println!(
        "decision map: {} vertices, {:.1} m², {:.1} m free edge; {} robots",
        global.vertex_count(),
        global.area(),
        global.free_edge_length(),
        robots.len()
    );
    let nbv = NbvConfig::default();
    let run = |n: usize| {
        decide(
            &global,
            &robots[..n],
            &[],
            &Blacklist::default(),
            0.0,
            &nbv,
            &mut StdRng::seed_from_u64(1),
        )
    };
    for n in [1usize, 8] {
        let d = run(n);
        println!(
            "decision_{n}_robots: {} assignments from {} candidates",
            d.assignments.len(),
            d.candidates.len()
        );
        c.bench_function(&format!("decision_{n}_robots"), |b| b.iter(|| run(black_box(n))));
    }

    // One scan merged since the last decision: the whole-map erosion against the update.
    let clearance = nbv.clearance_m();
    let mut held = ErodedMap::new(clearance);
    held.update(&before);
    c.bench_function("erosion_whole_map", |b| b.iter(|| eroded(black_box(&global), clearance)));
    c.bench_function("erosion_update_after_merge", |b| {
        b.iter_batched(
            || held.clone(),
            |mut e| {
                e.update(black_box(&global));
                e
            },
            BatchSize::SmallInput,
        )
    });
    let mut after = held.clone();
    after.update(&global);
    println!(
        "erosion after one merge: {:?} (seams force a whole-map erosion every few updates)",
        after.stats()
    );
    c.bench_function("decision_1_robot_after_merge", |b| {
        b.iter_batched(
            || held.clone(),
            |mut e| {
                e.update(black_box(&global));
                decide_with(
                    ErodedView { map: &global, eroded: &e },
                    &robots[..1],
                    &[],
                    &Blacklist::default(),
                    0.0,
                    &nbv,
                    &mut StdRng::seed_from_u64(1),
                )
            },
            BatchSize::SmallInput,
        )
    });
}

fn bench_validate(c: &mut Criterion) {
    // The nesting check on hostile input: one comb ring of 16 000 vertices with an island
    // in each of its 4 000 notches (the size of the largest local map accepted).
    let comb = comb_with_islands(4000);
    c.bench_function("validate_comb_4000_islands", |b| b.iter(|| black_box(&comb).validate()));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench, bench_decision, bench_validate
}
criterion_main!(benches);
