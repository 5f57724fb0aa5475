//! Local safe regions from hand-made scans (issue: square room, doorway beyond range,
//! all out of range, all in range) and bad input.
#![allow(clippy::unwrap_used, clippy::float_cmp)]

mod common;

use common::rect;
use rand::SeedableRng;
use rand::rngs::StdRng;
use shared_map::scan::{
    BearingReadings, RangeReading, ScanConfig, ScanError, ScanInput, local_region,
};
use shared_map::{Point2, Pose2, RangeNoise, SimSensor, World};

fn noiseless() -> SimSensor {
    SimSensor { noise: RangeNoise { table: vec![(0.0, 0.0)] }, ..SimSensor::default() }
}

#[test]
fn square_room_from_its_centre_gives_four_solid_walls_within_noise() {
    let world = World::new(rect(-1.2, -1.2, 1.2, 1.2), vec![]).unwrap();
    let mut rng = StdRng::seed_from_u64(7);
    let scan = world.simulate_scan(
        &world.wall_index(),
        Pose2::new(0.0, 0.0, 0.4),
        &SimSensor::default(),
        &mut rng,
    );
    let local = local_region(&scan, &ScanConfig::default()).unwrap();
    let region = &local.region;
    region.validate().unwrap();
    assert_eq!(region.polygons().len(), 1);
    assert!(region.polygons()[0].holes.is_empty());
    assert_eq!(region.free_edge_length(), 0.0, "every bearing hits a wall within range");

    // Every vertex lies on the true wall within the noise of its own averaged reading
    // (σ of 5 averaged samples) plus the pull-back max(0, 3σ − 5 cm).
    let noise = RangeNoise::default();
    let mut mean_inside = 0.0;
    let vertices = region.polygons()[0].outer.vertices();
    for v in vertices {
        let sigma = noise.sigma_m(v.norm()) / 5f64.sqrt();
        let margin = (3.0 * sigma - 0.05f64).max(0.0);
        let inside = 1.2 - v.x.abs().max(v.y.abs());
        assert!(
            inside > margin - 4.5 * sigma - 2e-3 && inside < margin + 4.5 * sigma + 2e-3,
            "vertex {v:?} is {inside:.4} m inside the wall (σ {sigma:.4})"
        );
        mean_inside += inside / vertices.len() as f64;
    }
    assert!(mean_inside.abs() < 0.02, "walls placed without bias: {mean_inside}");
    // Four walls: each solid edge belongs to the wall nearest its midpoint; its extent
    // along that wall (projection) sums to nearly the wall's length.
    let mut per_wall = [0.0f64; 4];
    for e in region.edges().filter(|e| e.label.is_solid()) {
        let m = (e.a + e.b) * 0.5;
        let d = e.b - e.a;
        let (k, along) = if m.x.abs() > m.y.abs() {
            (usize::from(m.x < 0.0), d.y.abs())
        } else {
            (2 + usize::from(m.y < 0.0), d.x.abs())
        };
        per_wall[k] += along;
    }
    for (k, len) in per_wall.iter().enumerate() {
        assert!(*len > 2.1 && *len < 2.45, "wall {k}: solid extent {len}");
    }
    let area = region.area();
    assert!((area - 5.76).abs() < 0.05 * 5.76, "area {area}");
}

#[test]
fn doorway_beyond_range_gives_a_free_curve_of_spirals_and_an_arc() {
    // Room (−1,−1)..(1,1), east wall open from y = −0.6 to 0.6 into a hall beyond range.
    let outer = vec![
        Point2::new(-1.0, -1.0),
        Point2::new(1.0, -1.0),
        Point2::new(1.0, -0.6),
        Point2::new(1.1, -0.6),
        Point2::new(1.1, -4.0),
        Point2::new(8.0, -4.0),
        Point2::new(8.0, 4.0),
        Point2::new(1.1, 4.0),
        Point2::new(1.1, 0.6),
        Point2::new(1.0, 0.6),
        Point2::new(1.0, 1.0),
        Point2::new(-1.0, 1.0),
    ];
    let world = World::new(outer, vec![]).unwrap();
    let mut rng = StdRng::seed_from_u64(1);
    let scan =
        world.simulate_scan(&world.wall_index(), Pose2::new(0.0, 0.0, 0.0), &noiseless(), &mut rng);
    let cfg =
        ScanConfig { confidence_sigmas: 0.0, simplify_tolerance_m: 0.0, ..ScanConfig::default() };
    let local = local_region(&scan, &cfg).unwrap();
    let region = &local.region;
    region.validate().unwrap();

    // The last hits before and first after the doorway are on the jambs.
    let lambda = cfg.incidence_limit_rad.tan();
    let hits: Vec<_> =
        local.points.iter().filter(|p| p.kind == shared_map::scan::BearingKind::Hit).collect();
    let jamb_a = hits
        .iter()
        .filter(|p| p.point.x > 0.9 && p.point.y < 0.0)
        .max_by(|a, b| a.point.y.total_cmp(&b.point.y))
        .unwrap();
    let jamb_b = hits
        .iter()
        .filter(|p| p.point.x > 0.9 && p.point.y > 0.0)
        .min_by(|a, b| a.point.y.total_cmp(&b.point.y))
        .unwrap();
    let (ra, ta) = (jamb_a.point.norm(), jamb_a.point.angle());
    let (rb, tb) = (jamb_b.point.norm(), jamb_b.point.angle());
    let expected =
        |t: f64| 2.0f64.min(ra * (lambda * (t - ta)).exp()).min(rb * (lambda * (tb - t)).exp());

    let mut on_arc = 0;
    let mut on_spiral = 0;
    for e in region.edges().filter(|e| e.label.is_free()) {
        let v = e.b;
        let t = v.angle();
        if t <= ta + 1e-6 || t >= tb - 1e-6 {
            continue;
        }
        let r = v.norm();
        assert!(
            (r - expected(t)).abs() < 2e-3,
            "free vertex at θ={t:.3}: r={r:.4}, curve {:.4}",
            expected(t)
        );
        if (r - 2.0).abs() < 2e-3 { on_arc += 1 } else { on_spiral += 1 }
    }
    assert!(on_arc >= 2, "the r_max arc is present ({on_arc} vertices)");
    assert!(on_spiral >= 2, "both spirals are present ({on_spiral} vertices)");
    // Everything else is wall.
    let free = region.free_edge_length();
    assert!(free > 1.0 && free < 4.0, "free length {free}");
}

#[test]
fn all_out_of_range_gives_a_free_disc_of_the_range() {
    let world = World::new(rect(-10.0, -10.0, 10.0, 10.0), vec![]).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    let scan = world.simulate_scan(
        &world.wall_index(),
        Pose2::new(1.0, 2.0, 0.0),
        &SimSensor::default(),
        &mut rng,
    );
    let local = local_region(&scan, &ScanConfig::default()).unwrap();
    let region = &local.region;
    region.validate().unwrap();
    assert_eq!(region.solid_edge_length(), 0.0);
    // "Out of range" is trusted up to 2 m minus the 3σ-beyond-tolerance margin of a
    // 5-sample reading there: 2 − (3·0.10/√5 − 0.05) ≈ 1.916 m.
    let radius = 2.0 - (3.0 * 0.10 / 5f64.sqrt() - 0.05);
    for v in region.polygons()[0].outer.vertices() {
        assert!((v.distance(Point2::new(1.0, 2.0)) - radius).abs() < 1e-3, "{v:?}");
    }
    let disc = std::f64::consts::PI * radius * radius;
    assert!(region.area() < disc && region.area() > 0.99 * disc, "area {}", region.area());
    assert_eq!(local.stats.clusters, 0);
}

#[test]
fn all_in_range_gives_no_free_edges() {
    // An irregular hexagonal room, everything within 2 m of the scan point.
    let hex: Vec<Point2> = (0..6)
        .map(|k| Point2::from_polar(1.2 + 0.2 * f64::from(k % 2), f64::from(k) * 1.047))
        .collect();
    let world = World::new(hex, vec![]).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let scan = world.simulate_scan(
        &world.wall_index(),
        Pose2::new(0.1, -0.1, 1.0),
        &SimSensor::default(),
        &mut rng,
    );
    let local = local_region(&scan, &ScanConfig::default()).unwrap();
    local.region.validate().unwrap();
    assert_eq!(local.region.free_edge_length(), 0.0);
    assert_eq!(local.stats.out_of_range, 0);
    assert_eq!(local.stats.clusters, 1);
}

#[test]
fn polyline_reduction_keeps_the_room_and_cuts_vertices() {
    let world = World::new(rect(-1.2, -1.2, 1.2, 1.2), vec![]).unwrap();
    let mut rng = StdRng::seed_from_u64(11);
    let scan = world.simulate_scan(
        &world.wall_index(),
        Pose2::new(0.2, 0.1, 0.0),
        &SimSensor::default(),
        &mut rng,
    );
    let plain = local_region(&scan, &ScanConfig::default()).unwrap();
    let cfg = ScanConfig { polyline: Some(Default::default()), ..ScanConfig::default() };
    let reduced = local_region(&scan, &cfg).unwrap();
    reduced.region.validate().unwrap();
    assert!(
        reduced.region.vertex_count() * 2 < plain.region.vertex_count(),
        "{} vs {}",
        reduced.region.vertex_count(),
        plain.region.vertex_count()
    );
    assert!((reduced.region.area() - plain.region.area()).abs() < 0.05 * plain.region.area());
}

fn scan_of(samples: Vec<Vec<RangeReading>>) -> ScanInput {
    let n = samples.len();
    ScanInput {
        pose: Pose2::new(0.0, 0.0, 0.0),
        range_min_m: 0.03,
        range_max_m: 2.0,
        bearings: samples
            .into_iter()
            .enumerate()
            .map(|(i, samples)| BearingReadings {
                bearing_rad: std::f64::consts::TAU * i as f64 / n as f64,
                samples,
            })
            .collect(),
    }
}

#[test]
fn faults_and_unobserved_sectors_claim_nothing() {
    // Out of range everywhere except one faulty bearing: the disc gets a notch to the
    // minimum range there.
    let mut samples = vec![vec![RangeReading::OutOfRange; 3]; 90];
    samples[0] = vec![RangeReading::Fault; 3];
    let region = local_region(&scan_of(samples), &ScanConfig::default()).unwrap().region;
    region.validate().unwrap();
    assert!(!region.contains(Point2::new(1.0, 0.0)), "nothing claimed along the faulty bearing");

    // Half the circle not scanned at all: nothing claimed behind the robot. The sector's
    // edges are unknown, so the free curve rises from the minimum range along spirals and
    // claims only ~0.46 m straight ahead (0.03·e^(tan 60°·π/2)).
    let mut scan = scan_of(vec![vec![RangeReading::OutOfRange; 3]; 90]);
    scan.bearings.retain(|b| b.bearing_rad < std::f64::consts::PI);
    let region = local_region(&scan, &ScanConfig::default()).unwrap().region;
    region.validate().unwrap();
    assert!(region.contains(Point2::new(0.0, 0.4)));
    assert!(!region.contains(Point2::new(0.0, 0.5)));
    assert!(!region.contains(Point2::new(0.0, -0.1)), "unscanned half must not be claimed");
}

#[test]
fn bad_scans_are_rejected_with_a_reason() {
    let ok = scan_of(vec![vec![RangeReading::Range(1.0)]; 8]);
    assert!(local_region(&ok, &ScanConfig::default()).is_ok());

    let mut s = ok.clone();
    s.bearings.clear();
    assert_eq!(local_region(&s, &ScanConfig::default()).unwrap_err(), ScanError::NoBearings);

    let mut s = ok.clone();
    s.pose.heading_rad = f64::NAN;
    assert_eq!(local_region(&s, &ScanConfig::default()).unwrap_err(), ScanError::BadPose);

    let mut s = ok.clone();
    s.bearings[2].samples[0] = RangeReading::Range(f64::INFINITY);
    assert_eq!(local_region(&s, &ScanConfig::default()).unwrap_err(), ScanError::BadSample(2));

    let mut s = ok.clone();
    s.bearings[3].bearing_rad = s.bearings[2].bearing_rad;
    assert!(matches!(
        local_region(&s, &ScanConfig::default()).unwrap_err(),
        ScanError::DuplicateBearing(..)
    ));

    let mut s = ok.clone();
    s.range_max_m = 0.01;
    assert!(matches!(
        local_region(&s, &ScanConfig::default()).unwrap_err(),
        ScanError::BadLimits { .. }
    ));

    let cfg = ScanConfig { incidence_limit_rad: 2.0, ..ScanConfig::default() };
    assert!(matches!(local_region(&ok, &cfg).unwrap_err(), ScanError::BadConfig(_)));
}

/// A continuous turn samples open space twice and far walls five times or more: "out of
/// range" is trusted only as far as two samples allow, not as far as the best-sampled
/// bearing of the scan would.
#[test]
fn out_of_range_is_trusted_as_far_as_its_own_samples_allow() {
    let far_wall = vec![RangeReading::Range(1.5); 6];
    let open = vec![RangeReading::OutOfRange; 2];
    let samples: Vec<Vec<RangeReading>> =
        (0..180).map(|i| if i < 90 { far_wall.clone() } else { open.clone() }).collect();
    let region = local_region(&scan_of(samples), &ScanConfig::default()).unwrap().region;
    region.validate().unwrap();
    // Two samples at 2 m: 2 − (3·0.10/√2 − 0.05) ≈ 1.838 m; six would give 1.928 m.
    let two = 2.0 - (3.0 * 0.10 / 2f64.sqrt() - 0.05);
    let reach = region.polygons()[0]
        .outer
        .vertices()
        .iter()
        .map(|v| v.distance(Point2::new(0.0, 0.0)))
        .fold(0.0, f64::max);
    assert!(reach <= two + 1e-3, "free space reaches {reach} m, two samples trust {two} m");
    assert!(reach > two - 0.01, "{reach}");
}

#[test]
fn a_wall_just_inside_the_range_limit_is_not_overrun_by_noisy_out_of_range_readings() {
    // Found by the merge property test: walls 1.88 m away with a 2 m limit. At that range
    // σ ≈ 9 cm per sample, so some bearings come back mostly out of range, and a free
    // curve reaching the full 2 m claimed space 12 cm behind the wall.
    let world = World::rectangle(Point2::new(0.0, 0.0), Point2::new(3.76, 3.76));
    let index = world.wall_index();
    for seed in 0..20u32 {
        let scan = world.simulate_scan(
            &index,
            Pose2::new(1.88, 1.88, 0.1 * f64::from(seed)),
            &SimSensor::default(),
            &mut StdRng::seed_from_u64(u64::from(seed)),
        );
        let region = local_region(&scan, &ScanConfig::default()).unwrap().region;
        let cov = shared_map::metrics::coverage(&world, &region, 0.05);
        assert!(cov.false_free_m2 < 1e-5, "seed {seed}: {cov:?}");
    }
}
