//! The OpenCV edge against synthetic frames of a known truth (real OpenCV, no mocks).

use crate::calibration::Intrinsics;
use crate::chessboard::{self, Board};
use crate::config::TrackerConfig;
use crate::dictionary;
use crate::synth::{self, CameraPose, PlacedMarker, Scene};
use crate::tracker::{Origin, Tracker};
use crate::vision::{self, Detector, MarkerDictionary};
use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};
use std::path::Path;

const MARKER_M: f64 = 0.1;
const ROBOT_HEIGHT_M: f64 = 0.12;

fn dict() -> MarkerDictionary {
    vision::load_dictionary("DICT_4X4_50", Path::new(".")).unwrap()
}

fn camera() -> Intrinsics {
    Intrinsics::pinhole(1280, 720, 900.0)
}

fn angle_diff(a: f64, b: f64) -> f64 {
    (a - b + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// `count` markers at random poses on the robots' plane, each seen in the middle `reach`
/// of the image (drawn in image space, then cast onto the plane).
fn random_markers(
    rng: &mut StdRng,
    pose: &CameraPose,
    k: &Intrinsics,
    count: u16,
    reach: f64,
) -> Vec<PlacedMarker> {
    let plane_z = ROBOT_HEIGHT_M;
    let (w, h) = (f64::from(k.image_width), f64::from(k.image_height));
    let m = &k.camera_matrix;
    let mut placed: Vec<PlacedMarker> = Vec::new();
    let mut id = 0;
    while placed.len() < usize::from(count) {
        let u = w / 2.0 + rng.random_range(-0.5..0.5) * w * reach;
        let v = h / 2.0 + rng.random_range(-0.5..0.5) * h * reach;
        let ray = pose.rotation.inverse() * Vector3::new((u - m[2]) / m[0], (v - m[5]) / m[4], 1.0);
        let on_plane = pose.center + ray * ((plane_z - pose.center.z) / ray.z);
        let (x, y) = (on_plane.x, on_plane.y);
        // Keep markers apart (robots do not overlap).
        if placed.iter().all(|m| (m.x_m - x).hypot(m.y_m - y) > 2.5 * MARKER_M) {
            let heading_rad = rng.random_range(-3.1..3.1);
            placed.push(PlacedMarker { id, x_m: x, y_m: y, z_m: plane_z, heading_rad });
            id += 1;
        }
    }
    placed
}

/// The truth of a placed marker in the optical-axis frame of its plane.
fn truth(pose: &CameraPose, m: &PlacedMarker) -> (f64, f64, f64) {
    synth::planar_truth(pose, m).unwrap()
}

fn scene(pose: CameraPose, markers: Vec<PlacedMarker>) -> Scene {
    Scene {
        intrinsics: camera(),
        camera: pose,
        markers,
        marker_length_m: MARKER_M,
        floor_grey: 150.0,
        blur_px: 0.8,
        noise_px: 3.0,
        occluders: Vec::new(),
        gamma: 2.2,
    }
}

/// Worst position error (m), worst heading error (degrees) and markers found of 48, over
/// 8 frames of 6 random markers seen from `height_m` by a camera tilted as given.
fn accuracy(
    height_m: f64,
    tilt_x: f64,
    tilt_y: f64,
    yaw: f64,
    refine_edges: bool,
    detector_gamma: f64,
) -> (f64, f64, usize) {
    let d = dict();
    let k = camera();
    let pose = CameraPose::ceiling(0.3, -0.2, ROBOT_HEIGHT_M + height_m, tilt_x, tilt_y, yaw);
    let mut detector = Detector::new(&d, &k, MARKER_M, detector_gamma).unwrap();
    detector.refine_edges = refine_edges;
    let mut tracker = Tracker::new(TrackerConfig::default(), Origin::OpticalAxis, k.focal_px());
    let mut rng = StdRng::seed_from_u64(7);
    let (mut worst_m, mut worst_deg, mut seen) = (0.0f64, 0.0f64, 0);
    for frame in 0..8u64 {
        let markers = random_markers(&mut rng, &pose, &k, 6, 0.8);
        let image = synth::render(&scene(pose, markers.clone()), &d, frame).unwrap();
        let out = tracker.process(&detector.detect(&image).unwrap());
        assert!(out.dropped.is_empty(), "{height_m} m: {:?}", out.dropped);
        for t in &out.tracked {
            let m = markers.iter().find(|m| m.id == t.marker).unwrap();
            let (x, y, h) = truth(&pose, m);
            worst_m = worst_m.max((t.pose.x_m - x).hypot(t.pose.y_m - y));
            worst_deg = worst_deg.max(angle_diff(t.pose.heading_rad, h).abs().to_degrees());
            assert!(t.reprojection_px < 1.0, "{}", t.reprojection_px);
            seen += 1;
        }
    }
    (worst_m, worst_deg, seen)
}

#[test]
fn poses_from_a_tilted_camera_are_within_5_mm_and_1_degree() {
    // The bound is 5 mm and 1°; each height also has a bound of about twice what
    // was measured (README), so a regression shows long before the bound.
    for (height, tilt_x, tilt_y, yaw, measured_bound_m) in [
        (1.0, 7.0, -4.0, 15.0, 0.0008),
        (1.5, -5.0, 8.0, -30.0, 0.0012),
        (2.0, 10.0, 3.0, 100.0, 0.0025),
    ] {
        let (err_m, err_deg, seen) = accuracy(height, tilt_x, tilt_y, yaw, true, 2.2);
        eprintln!(
            "{height} m below: worst {:.2} mm, {err_deg:.3}°, {seen} of 48 found",
            err_m * 1000.0
        );
        assert!(err_m <= 0.005 && err_m <= measured_bound_m, "{height} m: {err_m} m");
        assert!(err_deg <= 0.3, "{height} m: {err_deg}°");
        assert!(seen >= 44, "{height} m: only {seen} of 48 markers found");
    }
}

#[test]
fn without_edge_refinement_or_with_the_wrong_gamma_markers_shrink_and_scale_the_map() {
    // OpenCV's corner refinement alone pulls blurred corners inwards, and so does locating
    // edges halfway in encoded grey instead of in light: the plane comes out too far and
    // every position too large.
    let (plain, _, _) = accuracy(1.5, -5.0, 8.0, -30.0, false, 2.2);
    let (wrong_gamma, _, _) = accuracy(1.5, -5.0, 8.0, -30.0, true, 1.0);
    let (refined, _, _) = accuracy(1.5, -5.0, 8.0, -30.0, true, 2.2);
    eprintln!(
        "1.5 m: worst {:.2} mm without edge refinement, {:.2} mm reading grey as light, {:.2} mm with both",
        plain * 1000.0,
        wrong_gamma * 1000.0,
        refined * 1000.0
    );
    assert!(plain > 0.003 && refined < plain / 3.0, "{plain} vs {refined}");
    assert!(wrong_gamma > 2.0 * refined, "{wrong_gamma} vs {refined}");
}

#[test]
fn the_covariance_is_not_overconfident_against_repeated_noisy_frames() {
    let d = dict();
    let k = camera();
    let pose = CameraPose::ceiling(0.1, 0.0, ROBOT_HEIGHT_M + 1.5, 6.0, 3.0, 20.0);
    let mut rng = StdRng::seed_from_u64(9);
    let markers = random_markers(&mut rng, &pose, &k, 6, 0.8);
    let mut detector = Detector::new(&d, &k, MARKER_M, 2.2).unwrap();
    // A fixed plane: the spread measured is the markers', not the fit's.
    let plane = pose.plane_in_camera(ROBOT_HEIGHT_M).unwrap();
    let cfg = TrackerConfig::from_toml(&format!(
        "[plane]\nmode = \"fixed\"\nnormal_camera = [{}, {}, {}]\ndistance_m = {}\n",
        plane.normal.x,
        plane.normal.y,
        plane.normal.z,
        plane.distance_m()
    ))
    .unwrap();
    let mut tracker = Tracker::new(cfg, Origin::OpticalAxis, k.focal_px());
    let mut samples: std::collections::BTreeMap<u16, Vec<(f64, f64, f64)>> = Default::default();
    let mut reported: std::collections::BTreeMap<u16, [f64; 6]> = Default::default();
    for seed in 0..16u64 {
        let mut s = scene(pose, markers.clone());
        s.noise_px = 6.0;
        s.blur_px = 1.2;
        let out =
            tracker.process(&detector.detect(&synth::render(&s, &d, 100 + seed).unwrap()).unwrap());
        for t in &out.tracked {
            samples.entry(t.marker).or_default().push((t.pose.x_m, t.pose.y_m, t.pose.heading_rad));
            reported.insert(t.marker, t.covariance);
        }
    }
    assert_eq!(samples.len(), 6);
    for (m, v) in &samples {
        #[expect(clippy::cast_precision_loss, reason = "16 samples")]
        let n = v.len() as f64;
        let std = |f: &dyn Fn(&(f64, f64, f64)) -> f64| {
            let mean = v.iter().map(f).sum::<f64>() / n;
            (v.iter().map(|s| (f(s) - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
        };
        let (sx, sy, sh) = (std(&|s| s.0), std(&|s| s.1), std(&|s| s.2));
        let c = reported[m];
        eprintln!(
            "marker {m}: spread x {:.3} mm y {:.3} mm θ {:.4}°, reported σ {:.3} mm θ {:.4}°",
            sx * 1e3,
            sy * 1e3,
            sh.to_degrees(),
            c[0].sqrt() * 1e3,
            c[5].sqrt().to_degrees()
        );
        // Reported at least the spread seen (16 samples: allow 30 % for the estimate).
        assert!(c[0].sqrt() >= 0.7 * sx && c[3].sqrt() >= 0.7 * sy, "marker {m}");
        assert!(c[5].sqrt() >= 0.7 * sh, "marker {m}");
    }
}

#[test]
fn an_untilted_camera_reads_world_coordinates_from_below_it() {
    // Looking straight down from above the world origin, the planar frame is the world's.
    let d = dict();
    let k = camera();
    let pose = CameraPose::ceiling(0.0, 0.0, ROBOT_HEIGHT_M + 1.5, 0.0, 0.0, 0.0);
    let markers = vec![
        PlacedMarker { id: 3, x_m: 0.4, y_m: 0.2, z_m: ROBOT_HEIGHT_M, heading_rad: 0.5 },
        PlacedMarker { id: 4, x_m: -0.5, y_m: -0.3, z_m: ROBOT_HEIGHT_M, heading_rad: -2.0 },
        PlacedMarker { id: 5, x_m: 0.1, y_m: -0.35, z_m: ROBOT_HEIGHT_M, heading_rad: 2.8 },
    ];
    let image = synth::render(&scene(pose, markers.clone()), &d, 1).unwrap();
    let mut detector = Detector::new(&d, &k, MARKER_M, 2.2).unwrap();
    let mut tracker = Tracker::new(TrackerConfig::default(), Origin::OpticalAxis, k.focal_px());
    let out = tracker.process(&detector.detect(&image).unwrap());
    assert_eq!(out.tracked.len(), 3, "{out:?}");
    for t in &out.tracked {
        let m = markers.iter().find(|m| m.id == t.marker).unwrap();
        assert!(
            (t.pose.x_m - m.x_m).abs() < 0.005 && (t.pose.y_m - m.y_m).abs() < 0.005,
            "{t:?} vs {m:?}"
        );
        assert!(angle_diff(t.pose.heading_rad, m.heading_rad).abs() < 1f64.to_radians());
    }
}

#[test]
fn a_floor_marker_gives_the_frame_of_the_room() {
    let d = dict();
    let k = camera();
    let pose = CameraPose::ceiling(0.2, 0.1, ROBOT_HEIGHT_M + 1.4, 6.0, -5.0, 25.0);
    let mut rng = StdRng::seed_from_u64(3);
    let mut markers = random_markers(&mut rng, &pose, &k, 5, 0.8);
    // Marker 20 on the floor, 12 cm below the robots' markers, at world (0.2, 0.1), 0 rad;
    // moved away from any robot marker it would overlap.
    markers.retain(|m| (m.x_m - 0.2).hypot(m.y_m - 0.1) > 0.3);
    markers.push(PlacedMarker { id: 20, x_m: 0.2, y_m: 0.1, z_m: 0.0, heading_rad: 0.0 });
    let image = synth::render(&scene(pose, markers.clone()), &d, 2).unwrap();
    let mut detector = Detector::new(&d, &k, MARKER_M, 2.2).unwrap();
    let mut tracker = Tracker::new(TrackerConfig::default(), Origin::Marker(20), k.focal_px());
    let detections = detector.detect(&image).unwrap();
    // Twice: the first frame fits the plane from the same markers it measures.
    tracker.process(&detections);
    let out = tracker.process(&detections);
    assert_eq!(out.tracked.len(), markers.len() - 1, "{out:?}");
    for t in &out.tracked {
        let m = markers.iter().find(|m| m.id == t.marker).unwrap();
        // The floor marker's frame is the world frame shifted to (0.2, 0.1).
        let (x, y) = (m.x_m - 0.2, m.y_m - 0.1);
        // Its centre comes from its own 3-D pose (depth noise), so allow 1 cm here.
        assert!((t.pose.x_m - x).hypot(t.pose.y_m - y) < 0.01, "{t:?} vs {m:?}");
        assert!(angle_diff(t.pose.heading_rad, m.heading_rad).abs() < 1.5f64.to_radians(), "{t:?}");
    }
}

#[test]
fn empty_frames_occlusions_and_custom_dictionaries() {
    let d = dict();
    let k = camera();
    let pose = CameraPose::ceiling(0.0, 0.0, ROBOT_HEIGHT_M + 1.2, 5.0, 0.0, 0.0);
    let mut detector = Detector::new(&d, &k, MARKER_M, 2.2).unwrap();
    // No markers: nothing, no error.
    let empty = synth::render(&scene(pose, Vec::new()), &d, 0).unwrap();
    assert!(detector.detect(&empty).unwrap().is_empty());
    // Two markers, one a third covered: the other is still found, the covered one is not
    // invented.
    let markers = vec![
        PlacedMarker { id: 1, x_m: -0.3, y_m: 0.0, z_m: ROBOT_HEIGHT_M, heading_rad: 0.0 },
        PlacedMarker { id: 2, x_m: 0.3, y_m: 0.1, z_m: ROBOT_HEIGHT_M, heading_rad: 0.0 },
    ];
    let mut covered = scene(pose, markers);
    let m2 = pose.to_camera(&Vector3::new(0.3, 0.1, ROBOT_HEIGHT_M));
    #[expect(clippy::cast_possible_truncation, reason = "pixels")]
    let (u, v) = ((900.0 * m2.x / m2.z + 640.0) as i32, (900.0 * m2.y / m2.z + 360.0) as i32);
    covered.occluders.push([u - 60, v - 60, 60, 120]);
    let image = synth::render(&covered, &d, 0).unwrap();
    let ids: Vec<u16> = detector.detect(&image).unwrap().iter().map(|x| x.marker).collect();
    assert_eq!(ids, vec![1]);
    // A custom dictionary, drawn and read back by id.
    let custom = dictionary::generate(6, 4, 11, 300).unwrap();
    let custom_dict = MarkerDictionary {
        dictionary: vision::custom_to_opencv(&custom).unwrap(),
        count: 6,
        name: "custom".into(),
    };
    let placed: Vec<PlacedMarker> = (0..6u16)
        .map(|i| PlacedMarker {
            id: i,
            x_m: f64::from(i % 3) * 0.35 - 0.35,
            y_m: f64::from(i / 3) * 0.35 - 0.17,
            z_m: ROBOT_HEIGHT_M,
            heading_rad: f64::from(i),
        })
        .collect();
    let image = synth::render(&scene(pose, placed), &custom_dict, 4).unwrap();
    let mut custom_detector = Detector::new(&custom_dict, &k, MARKER_M, 2.2).unwrap();
    let mut ids: Vec<u16> =
        custom_detector.detect(&image).unwrap().iter().map(|x| x.marker).collect();
    ids.sort_unstable();
    assert_eq!(ids, vec![0, 1, 2, 3, 4, 5]);
    // The predefined detector does not read the custom markers as its own ids 0..5 by
    // accident in the same places (it may see nothing or other ids, never all six).
    let mut cross: Vec<u16> = detector.detect(&image).unwrap().iter().map(|x| x.marker).collect();
    cross.sort_unstable();
    assert_ne!(cross, vec![0, 1, 2, 3, 4, 5], "custom markers read as the predefined ids");
}

#[test]
fn a_synthetic_chessboard_set_recovers_the_focal_length_within_1_percent() {
    let k = Intrinsics::pinhole(1280, 720, 900.0);
    let board = Board { cols: 9, rows: 6, square_m: 0.03 };
    let mut rng = StdRng::seed_from_u64(5);
    let mut views = Vec::new();
    for i in 0..12u64 {
        let rotation = Rotation3::from_euler_angles(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.3..0.3),
        );
        // Board centre somewhere in the view, 0.5–0.8 m away.
        let z = rng.random_range(0.5..0.8);
        let centre =
            Vector3::new(rng.random_range(-0.15..0.15) * z, rng.random_range(-0.08..0.08) * z, z);
        let translation = centre - rotation * Vector3::new(4.0 * 0.03, 2.5 * 0.03, 0.0);
        let image = synth::render_chessboard(&k, 9, 6, 0.03, &rotation, &translation, i).unwrap();
        if let Some(corners) = chessboard::find_corners(&image, &board).unwrap() {
            views.push(corners);
        }
    }
    assert!(views.len() >= 10, "the board was found in only {} of 12 views", views.len());
    let cal = chessboard::calibrate(&views, 12, &board, 1280, 720).unwrap();
    let fx = cal.camera_matrix[0];
    let fy = cal.camera_matrix[4];
    assert!((fx - 900.0).abs() / 900.0 < 0.01 && (fy - 900.0).abs() / 900.0 < 0.01, "{cal:?}");
    assert!(cal.rms_px.unwrap() < 0.5, "{cal:?}");
    // Too few views: refused with the counts.
    let e = chessboard::calibrate(&views[..5], 12, &board, 1280, 720).unwrap_err();
    assert!(e.to_string().contains("5 of 12"), "{e}");
}

#[test]
fn calibration_files_round_trip_and_bad_ones_are_refused() {
    let dir = std::env::temp_dir().join(format!("camera-tracker-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut k = Intrinsics::pinhole(1280, 720, 912.5);
    k.distortion = vec![0.01, -0.02, 0.0, 0.0, 0.001];
    k.rms_px = Some(0.21);
    let path = dir.join("cam.yaml");
    vision::save_calibration(&path, &k, 14).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    for key in
        ["image_width", "image_height", "camera_matrix", "distortion_coefficients", "opencv-matrix"]
    {
        assert!(text.contains(key), "{key} missing in\n{text}");
    }
    assert_eq!(vision::load_calibration(&path).unwrap(), k);
    let bad = dir.join("bad.yaml");
    std::fs::write(&bad, "%YAML:1.0\n---\nimage_width: 640\n").unwrap();
    let e = vision::load_calibration(&bad).unwrap_err().to_string();
    assert!(e.contains("is missing"), "{e}");
    std::fs::write(&bad, [0xffu8, 0x00, 0x13, 0x37]).unwrap();
    assert!(vision::load_calibration(&bad).is_err());
    assert!(
        vision::load_calibration(&dir.join("missing.yaml"))
            .unwrap_err()
            .to_string()
            .contains("no such file")
    );
    let _ = std::fs::remove_dir_all(&dir);
}
