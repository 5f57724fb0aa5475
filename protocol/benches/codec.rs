//! Encoded size and encode/decode time of a 180-bearing × 5-sample scan, postcard (our
//! codec) next to JSON (what the seed had to send over MQTT); and the global map as a
//! delta: its size next to the keyframe's, and the cost of making and applying it on a
//! 50 000-vertex map.
#![allow(clippy::print_stdout, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use protocol::map_delta::{MapDelta, MapSender};
use protocol::{
    EdgeLabel, GlobalMap, MapPolygon, MapRing, Point2, Scan, Timestamp, codec, fixtures,
};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let scan = fixtures::scan(180, 5);
    let wire = codec::encode(&scan).unwrap();
    let json = serde_json::to_vec(&scan).unwrap();
    println!(
        "scan 180 bearings x 5 samples: fleet codec {} bytes, JSON {} bytes ({:.1}x smaller)",
        wire.len(),
        json.len(),
        json.len() as f64 / wire.len() as f64
    );

    let mut g = c.benchmark_group("scan_180x5");
    g.bench_function("encode_postcard", |b| b.iter(|| codec::encode(black_box(&scan)).unwrap()));
    g.bench_function("decode_postcard", |b| {
        b.iter(|| codec::decode::<Scan>(black_box(&wire)).unwrap())
    });
    g.bench_function("encode_json", |b| b.iter(|| serde_json::to_vec(black_box(&scan)).unwrap()));
    g.bench_function("decode_json", |b| {
        b.iter(|| serde_json::from_slice::<Scan>(black_box(&json)).unwrap())
    });
    g.finish();
}

/// A ring of `n` vertices on a circle (labels alternate solid runs and free edges).
fn circle(cx: f32, cy: f32, r: f32, n: usize) -> MapRing {
    let vertices = (0..n)
        .map(|i| {
            let a = i as f32 / n as f32 * std::f32::consts::TAU;
            Point2 { x_m: cx + r * a.cos(), y_m: cy + r * a.sin() }
        })
        .collect();
    let labels = (0..n)
        .map(|i| {
            if i % 7 == 0 {
                EdgeLabel::Free
            } else {
                EdgeLabel::Solid { observations: 2, sigma_mm: 12 }
            }
        })
        .collect();
    MapRing { vertices, labels }
}

/// 50 000 vertices: one 20 000-vertex outer ring and 300 holes of 100.
fn big_map(version: u64) -> GlobalMap {
    let holes = (0..300).map(|k| circle((k % 20) as f32 * 2.0, (k / 20) as f32 * 2.0, 0.3, 100));
    GlobalMap {
        version,
        origin: 1,
        stamp: Timestamp { micros: version },
        polygons: vec![MapPolygon {
            outer: circle(20.0, 15.0, 40.0, 20_000),
            holes: holes.collect(),
        }],
        area_m2: 5000.0,
        free_edge_m: 100.0,
    }
}

/// The same map after one merge: 40 vertices of the outer ring replaced by 60 new ones.
fn after_merge(base: &GlobalMap) -> GlobalMap {
    let mut next = base.clone();
    next.version += 1;
    let outer = &mut next.polygons[0].outer;
    let fresh = circle(20.0, 15.0, 40.2, 60);
    outer.vertices.splice(5_000..5_040, fresh.vertices);
    outer.labels.splice(5_000..5_040, fresh.labels);
    next
}

fn bench_map_delta(c: &mut Criterion) {
    let base = big_map(1);
    let next = after_merge(&base);
    let keyframe = codec::encode(&next).unwrap();
    let delta = MapDelta::between(1, &base.polygons, &next);
    let delta_bytes = codec::encode(&delta).unwrap();
    println!(
        "map of 50 000 vertices, one merge: keyframe {} bytes, delta {} bytes ({:.0}x smaller)",
        keyframe.len(),
        delta_bytes.len(),
        keyframe.len() as f64 / delta_bytes.len() as f64
    );
    let mut g = c.benchmark_group("map_50000");
    g.sample_size(20);
    g.bench_function("encode_keyframe", |b| b.iter(|| codec::encode(black_box(&next)).unwrap()));
    g.bench_function("diff", |b| {
        b.iter(|| MapDelta::between(1, black_box(&base.polygons), black_box(&next)))
    });
    g.bench_function("apply", |b| b.iter(|| delta.apply_to(black_box(&base.polygons)).unwrap()));
    // What the coordinator does per version: the keyframe for the queryable and the delta.
    g.bench_function("sender_next", |b| {
        b.iter_batched(
            || {
                let mut sender = MapSender::default();
                sender.next(&base).unwrap();
                sender
            },
            |mut sender| sender.next(black_box(&next)).unwrap(),
            criterion::BatchSize::LargeInput,
        )
    });
    g.finish();
}

criterion_group!(benches, bench, bench_map_delta);
criterion_main!(benches);
