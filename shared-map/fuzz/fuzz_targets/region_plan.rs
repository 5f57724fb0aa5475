//! Arbitrary safe regions and configs into merge and planning, with a time bound: every
//! region that validates must merge into a valid region and give a decision, every config
//! that validates must be usable, and none of it may take long (a region's cost is linear
//! in its size: no bounding-box grids, no clamp panics on a config that passed `validate`).
//!
//! Bytes: a config header (6 bytes), then rings: a scale byte (cm · 2^k, so coordinates
//! reach ±10 km), a vertex count, per vertex 2 × i16 and a label byte.
#![no_main]

use libfuzzer_sys::fuzz_target;
use rand::SeedableRng;
use shared_map::nbv::{Blacklist, NbvConfig, decide};
use shared_map::robots::IdleRobot;
use shared_map::{EdgeLabel, MergeConfig, Point2, Polygon, Ring, SafeRegion, merge};
use std::time::{Duration, Instant};

/// One input may take at most this long (libFuzzer's own `-timeout` is the backstop).
const BOUND: Duration = Duration::from_secs(5);

fn configs(h: &[u8]) -> (MergeConfig, NbvConfig) {
    let f = |b: u8, scale: f64| f64::from(b) * scale;
    let merge = MergeConfig {
        fuse_min_m: f(h[0], 0.001),
        fuse_max_m: f(h[1], 0.001),
        crack_width_m: f(h[2], 0.0005),
        ..MergeConfig::default()
    };
    let nbv = NbvConfig {
        range_max_m: f(h[3], 0.05),
        robot_radius_m: f(h[4], 0.002),
        candidates: usize::from(h[5] % 64),
        ..NbvConfig::default()
    };
    (merge, nbv)
}

fn rings(mut data: &[u8]) -> Vec<Ring> {
    let mut out = Vec::new();
    while data.len() >= 2 && out.len() < 8 {
        let scale = 0.01 * f64::from(1u32 << (data[0] % 18));
        let n = usize::from(data[1]) + 3;
        data = &data[2..];
        let mut vertices = Vec::with_capacity(n);
        let mut labels = Vec::with_capacity(n);
        for _ in 0..n {
            let [x0, x1, y0, y1, l, rest @ ..] = data else { break };
            let c = |a: u8, b: u8| f64::from(i16::from_le_bytes([a, b])) * scale;
            vertices.push(Point2::new(c(*x0, *x1), c(*y0, *y1)));
            labels.push(if l % 2 == 0 {
                EdgeLabel::Free
            } else {
                EdgeLabel::Solid { observations: 1, sigma_mm: u16::from(*l) }
            });
            data = rest;
        }
        if let Ok(r) = Ring::new(vertices, labels) {
            out.push(r);
        }
    }
    out
}

fuzz_target!(|data: &[u8]| {
    let Some((head, body)) = data.split_first_chunk::<6>() else { return };
    let (merge_cfg, nbv_cfg) = configs(head);
    if merge_cfg.validate().is_err() || nbv_cfg.validate().is_err() {
        return;
    }
    let start = Instant::now();
    let mut rings = rings(body).into_iter();
    let (Some(a), Some(b)) = (rings.next(), rings.next()) else { return };
    let (Ok(global), Ok(local)) = (
        SafeRegion::new(vec![Polygon { outer: a, holes: vec![] }]),
        SafeRegion::new(vec![Polygon { outer: b, holes: rings.collect() }]),
    ) else {
        return;
    };
    let merged = merge(&global, &local, &merge_cfg).region;
    merged.validate().expect("a merge of valid regions is valid");
    let at = merged.polygons().first().map_or(Point2::new(0.0, 0.0), |p| p.outer.vertices()[0]);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let idle = [IdleRobot { id: 0, position: at }];
    let _decision = decide(&merged, &idle, &[], &Blacklist::default(), 0.0, &nbv_cfg, &mut rng);
    assert!(start.elapsed() < BOUND, "took {:?}", start.elapsed());
});
