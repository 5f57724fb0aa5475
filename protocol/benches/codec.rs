//! Encoded size and encode/decode time of a 180-bearing × 5-sample scan, postcard (our
//! codec) next to JSON (what the seed had to send over MQTT).
#![allow(clippy::print_stdout, clippy::unwrap_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use protocol::{Scan, codec, fixtures};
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

criterion_group!(benches, bench);
criterion_main!(benches);
