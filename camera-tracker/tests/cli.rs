//! `camera-tracker` as a user runs it: real OpenCV, real files, bad input of every kind.
#![allow(clippy::unwrap_used)]

use camera_tracker::calibration::Intrinsics;
use camera_tracker::synth;
use camera_tracker::vision::{self, Detector};
use nalgebra::{Rotation3, Vector3};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_camera-tracker"));
    c.env("RUST_BACKTRACE", "0").env("RUST_LOG", "info");
    c
}

fn scratch(name: &str) -> PathBuf {
    let dir =
        std::env::temp_dir().join(format!("camera-tracker-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(cmd: &mut Command) -> (Output, String) {
    let out = cmd.output().unwrap();
    let text =
        format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out, text)
}

fn ok(cmd: &mut Command) -> String {
    let (out, text) = run(cmd);
    assert!(out.status.success(), "{text}");
    assert!(!text.contains("panicked"), "{text}");
    text
}

/// Fails with exit code 1 or 2 (usage), says `needle`, and does not panic.
fn refused(cmd: &mut Command, needle: &str) -> String {
    let (out, text) = run(cmd);
    assert!(matches!(out.status.code(), Some(1 | 2)), "{:?}: {text}", out.status);
    assert!(text.contains(needle), "expected {needle:?} in:\n{text}");
    assert!(!text.contains("panicked"), "{text}");
    text
}

fn synth_frames(dir: &Path, extra: &[&str]) -> PathBuf {
    let frames = dir.join("frames");
    ok(bin()
        .args(["synth", "--frames", "6", "--robots", "2"])
        .args(extra)
        .arg("--out")
        .arg(&frames));
    frames
}

fn track(frames: &Path) -> Command {
    let mut c = bin();
    c.args(["track", "--no-publish", "--images"])
        .arg(frames)
        .arg("--calibration")
        .arg(frames.join("calibration.yaml"));
    c
}

/// `track --no-publish` of `frames` with another calibration, writing `out`.
fn track_with(frames: &Path, calibration: &Path, out: &Path) -> Command {
    let mut c = bin();
    c.args(["track", "--no-publish", "--images"]).arg(frames).arg("--calibration").arg(calibration);
    c.arg("--out").arg(out);
    c
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn help_names_every_command_and_track_names_its_sources() {
    let text = ok(bin().arg("--help"));
    for cmd in ["track", "calibrate", "markers", "dictionary", "synth", "bench"] {
        assert!(text.contains(cmd), "{cmd} missing in\n{text}");
    }
    let text = ok(bin().args(["track", "--help"]));
    for flag in [
        "--camera",
        "--video",
        "--images",
        "--calibration",
        "--marker-length-m",
        "--dictionary",
        "--camera-id",
        "--origin-marker",
        "--out",
        "--rerun",
        "--connect",
    ] {
        assert!(text.contains(flag), "{flag} missing in\n{text}");
    }
    refused(bin().args(["track", "--calibration", "x.yaml"]), "--camera");
    refused(
        bin().args(["track", "--camera", "0", "--images", "d", "--calibration", "x.yaml"]),
        "cannot be used with",
    );
}

#[test]
fn tracking_a_folder_writes_one_line_per_marker_per_frame_matching_the_truth() {
    let dir = scratch("track");
    let frames = synth_frames(&dir, &[]);
    let out = dir.join("poses.jsonl");
    ok(track(&frames).arg("--out").arg(&out));
    let got = lines(&out);
    let truth = lines(&frames.join("truth.jsonl"));
    assert_eq!(got.len(), 12);
    for g in &got {
        for key in ["frame", "marker", "x_m", "y_m", "theta_rad", "reproj_px"] {
            assert!(g.get(key).is_some(), "{key} missing in {g}");
        }
        let t =
            truth.iter().find(|t| t["frame"] == g["frame"] && t["marker"] == g["marker"]).unwrap();
        let d = (g["x_m"].as_f64().unwrap() - t["x_m"].as_f64().unwrap())
            .hypot(g["y_m"].as_f64().unwrap() - t["y_m"].as_f64().unwrap());
        assert!(d < 0.005, "{g} vs {t}");
        let dh = (g["theta_rad"].as_f64().unwrap() - t["theta_rad"].as_f64().unwrap()
            + std::f64::consts::PI)
            .rem_euclid(std::f64::consts::TAU)
            - std::f64::consts::PI;
        assert!(dh.abs() < 1f64.to_radians(), "{g} vs {t}");
    }
    // --max-frames stops early.
    ok(track(&frames).args(["--max-frames", "2"]).arg("--out").arg(&out));
    assert_eq!(lines(&out).len(), 4);
}

#[test]
fn a_video_file_is_tracked_like_a_folder() {
    use opencv::prelude::*;
    let dir = scratch("video");
    let frames = synth_frames(&dir, &[]);
    // The synthetic frames as an MJPG video (OpenCV's own encoder, always built in).
    let video = dir.join("run.avi");
    let fourcc = opencv::videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let size = opencv::core::Size::new(1280, 720);
    let mut writer =
        opencv::videoio::VideoWriter::new(video.to_str().unwrap(), fourcc, 30.0, size, true)
            .unwrap();
    assert!(writer.is_opened().unwrap(), "no MJPG writer");
    for f in 0..6 {
        let grey = opencv::imgcodecs::imread(
            frames.join(format!("frame-{f:05}.png")).to_str().unwrap(),
            0,
        )
        .unwrap();
        let mut bgr = Mat::default();
        opencv::imgproc::cvt_color(&grey, &mut bgr, opencv::imgproc::COLOR_GRAY2BGR, 0).unwrap();
        writer.write(&bgr).unwrap();
    }
    writer.release().unwrap();
    let out = dir.join("poses.jsonl");
    ok(bin()
        .args(["track", "--no-publish", "--video"])
        .arg(&video)
        .arg("--calibration")
        .arg(frames.join("calibration.yaml"))
        .arg("--out")
        .arg(&out));
    let got = lines(&out);
    let truth = lines(&frames.join("truth.jsonl"));
    assert_eq!(got.len(), 12, "{got:?}");
    for g in &got {
        let t =
            truth.iter().find(|t| t["frame"] == g["frame"] && t["marker"] == g["marker"]).unwrap();
        let d = (g["x_m"].as_f64().unwrap() - t["x_m"].as_f64().unwrap())
            .hypot(g["y_m"].as_f64().unwrap() - t["y_m"].as_f64().unwrap());
        // JPEG blocks cost some accuracy.
        assert!(d < 0.005, "{g} vs {t}");
    }
    // A file that is not a video.
    std::fs::write(dir.join("junk.avi"), b"not a video at all").unwrap();
    refused(
        bin()
            .args(["track", "--no-publish", "--video"])
            .arg(dir.join("junk.avi"))
            .arg("--calibration")
            .arg(frames.join("calibration.yaml"))
            .arg("--out")
            .arg(&out),
        "junk.avi",
    );
}

#[test]
fn corrupt_files_are_skipped_and_a_folder_of_nothing_is_an_error() {
    let dir = scratch("corrupt");
    let frames = synth_frames(&dir, &[]);
    std::fs::write(frames.join("frame-00002.png"), b"\x89PNG\r\n\x1a\n garbage").unwrap();
    std::fs::write(frames.join("frame-00003.png"), b"").unwrap();
    let out = dir.join("poses.jsonl");
    let text = ok(track(&frames).arg("--out").arg(&out));
    assert!(text.contains("skipping") && text.contains("frame-00002.png"), "{text}");
    assert!(text.contains("skipped=2"), "{text}");
    assert_eq!(lines(&out).len(), 8, "4 good frames × 2 markers");
    // Only corrupt files: a failed run, not a success with nothing in it.
    let bad = dir.join("bad");
    std::fs::create_dir_all(&bad).unwrap();
    std::fs::copy(frames.join("calibration.yaml"), bad.join("calibration.yaml")).unwrap();
    std::fs::write(bad.join("a.png"), b"not an image").unwrap();
    refused(track(&bad).arg("--out").arg(dir.join("out.jsonl")), "no frame could be read");
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    refused(
        bin()
            .arg("track")
            .arg("--out")
            .arg(dir.join("out.jsonl"))
            .args(["--no-publish", "--images"])
            .arg(&empty)
            .arg("--calibration")
            .arg(frames.join("calibration.yaml")),
        "no image files",
    );
}

#[test]
fn a_calibration_for_another_resolution_or_no_calibration_is_refused() {
    let dir = scratch("resolution");
    let frames = synth_frames(&dir, &[]);
    let other = dir.join("other.yaml");
    vision::save_calibration(&other, &Intrinsics::pinhole(640, 480, 500.0), 10).unwrap();
    let text = refused(&mut track_with(&frames, &other, &dir.join("out.jsonl")), "640x480");
    assert!(text.contains("1280x720"), "{text}");
    refused(
        bin()
            .arg("track")
            .arg("--out")
            .arg(dir.join("out.jsonl"))
            .args(["--no-publish", "--images"])
            .arg(&frames)
            .args(["--calibration", "/nonexistent.yaml"]),
        "no such file",
    );
    let garbage = dir.join("garbage.yaml");
    std::fs::write(&garbage, "%YAML:1.0\n---\nimage_width: 1280\nimage_height: 720\n").unwrap();
    refused(&mut track_with(&frames, &garbage, &dir.join("out.jsonl")), "camera_matrix");
}

#[test]
fn strangers_are_reported_once_and_bad_options_name_themselves() {
    let dir = scratch("strangers");
    let frames = synth_frames(&dir, &["--first-marker", "4"]);
    let cfg = dir.join("tracker.toml");
    std::fs::write(&cfg, "[robots]\n4 = 0\n").unwrap();
    let out = dir.join("poses.jsonl");
    let text = ok(track(&frames).arg("--config").arg(&cfg).arg("--out").arg(&out));
    assert_eq!(text.matches("marker 5 is not one of the fleet's").count(), 1, "{text}");
    assert!(lines(&out).iter().all(|l| l["marker"] == 4 && l["robot"] == 0));
    std::fs::write(&cfg, "[markers]\nlenght_m = 0.1\n").unwrap();
    refused(track(&frames).arg("--config").arg(&cfg), "lenght_m");
    refused(track(&frames).arg("--marker-length-m=-1"), "--marker-length-m");
    refused(track(&frames).args(["--dictionary", "DICT_9X9_7"]), "DICT_9X9_7");
    refused(track(&frames).args(["--origin-marker", "99"]), "--origin-marker 99");
    refused(
        bin()
            .args(["track", "--no-publish", "--video", "/nonexistent.avi"])
            .arg("--calibration")
            .arg(frames.join("calibration.yaml")),
        "no such file",
    );
    refused(track(&frames).args(["--camera-id", "x"]), "--camera-id");
    refused(track(&frames).args(["--root", "bad root*"]), "root");
}

#[test]
fn a_camera_that_is_not_there_is_retried_then_given_up_when_told_to() {
    let dir = scratch("camera");
    let frames = synth_frames(&dir, &[]);
    let cfg = dir.join("tracker.toml");
    std::fs::write(
        &cfg,
        "[camera]\nretry_initial_s = 0.1\nretry_max_s = 0.2\nretry_attempts = 3\n",
    )
    .unwrap();
    let text = refused(
        bin()
            .args(["track", "--no-publish", "--camera", "97"])
            .arg("--calibration")
            .arg(frames.join("calibration.yaml"))
            .arg("--config")
            .arg(&cfg)
            .arg("--out")
            .arg(dir.join("out.jsonl")),
        "cannot be opened (3 attempts in a row)",
    );
    assert_eq!(text.matches("retrying in").count(), 2, "{text}");
}

#[test]
fn outputs_never_clobber_inputs_and_a_failed_run_leaves_an_earlier_file() {
    let dir = scratch("clobber");
    let frames = synth_frames(&dir, &[]);
    refused(track(&frames).arg("--out").arg(frames.join("frame-00000.png")), "image file name");
    refused(track(&frames).arg("--out").arg(frames.join("calibration.yaml")), "input files");
    refused(track(&frames).arg("--out").arg(&frames), "is a folder");
    assert!(
        std::fs::read_to_string(frames.join("calibration.yaml")).unwrap().contains("camera_matrix")
    );
    // A run that fails before any pose leaves an earlier --out as it was.
    let out = dir.join("poses.jsonl");
    std::fs::write(&out, "earlier\n").unwrap();
    refused(track(&frames).args(["--origin-marker", "40"]).arg("--out").arg(&out), "never seen");
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "earlier\n");
    // Nothing to do with the poses is a usage mistake, not a silent success.
    refused(&mut track(&frames), "nothing would be done");
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn frames_of_another_size_are_skipped_wherever_they_sort_and_numbers_follow_the_files() {
    let dir = scratch("sizes");
    let frames = synth_frames(&dir, &[]);
    // A stray small image that sorts first.
    let small = opencv::core::Mat::new_rows_cols_with_default(
        480,
        640,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(90.0),
    )
    .unwrap();
    opencv::imgcodecs::imwrite(
        frames.join("a-stray.png").to_str().unwrap(),
        &small,
        &opencv::core::Vector::new(),
    )
    .unwrap();
    let out = dir.join("poses.jsonl");
    let text = ok(track(&frames).arg("--out").arg(&out));
    assert!(text.contains("a-stray.png") && text.contains("640x480"), "{text}");
    let got = lines(&out);
    assert_eq!(got.len(), 12);
    // frame-00000.png is the second file: its poses are frame 1, as in the folder.
    assert!(got.iter().all(|l| (1..=6).contains(&l["frame"].as_u64().unwrap())), "{got:?}");
}

#[test]
fn numbers_out_of_range_are_usage_errors_naming_the_option() {
    let dir = scratch("ranges");
    let frames = synth_frames(&dir, &[]);
    for (args, needle) in [
        (vec!["synth", "--marker-length-m", "0", "--out", "x"], "--marker-length-m"),
        (vec!["synth", "--frames", "4000000000", "--out", "x"], "--frames"),
        (vec!["bench", "--width", "0"], "--width"),
        (vec!["bench", "--markers", "40"], "--markers"),
        (vec!["dictionary", "--candidates", "0", "--out", "x.json"], "--candidates"),
        (vec!["markers", "--side-px", "49", "--out", "x"], "--side-px"),
    ] {
        let (out, text) = run(bin().args(&args));
        assert_eq!(out.status.code(), Some(2), "{args:?}: {text}");
        assert!(text.contains(needle), "{args:?}: {text}");
    }
    for (flag, value) in [("--settle-s", "nan"), ("--max-frames", "0")] {
        let (out, text) =
            run(track(&frames).arg(flag).arg(value).arg("--out").arg(dir.join("p.jsonl")));
        assert_eq!(out.status.code(), Some(2), "{flag} {value}: {text}");
    }
    // Huge id ranges are refused before any list is built.
    let start = std::time::Instant::now();
    refused(
        bin().args(["markers", "--ids", "0..4000000000"]).arg("--out").arg(dir.join("m")),
        "not in DICT_4X4_50",
    );
    assert!(start.elapsed() < std::time::Duration::from_secs(10));
    let text = ok(bin()
        .args(["markers", "--ids", "3,3,3", "--side-px", "100"])
        .arg("--out")
        .arg(dir.join("m")));
    assert!(text.contains("wrote 1 markers"), "{text}");
    // A config naming a marker the dictionary does not have, or an absurd camera.
    let cfg = dir.join("tracker.toml");
    std::fs::write(&cfg, "[robots]\n100 = 0\n").unwrap();
    refused(
        track(&frames).arg("--config").arg(&cfg).arg("--out").arg(dir.join("p.jsonl")),
        "marker 100 is not in",
    );
    let cal = dir.join("absurd.yaml");
    let text = std::fs::read_to_string(frames.join("calibration.yaml")).unwrap();
    assert!(text.contains("[ 900., 0., 640., 0., 900.,"), "{text}");
    let absurd = text.replace("[ 900., 0., 640., 0., 900.,", "[ 1.0e+300, 0., 640., 0., 1.0e+300,");
    std::fs::write(&cal, absurd).unwrap();
    let mut k = Intrinsics::pinhole(1280, 720, 900.0);
    (k.camera_matrix[0], k.camera_matrix[4]) = (1e300, 1e300);
    refused(&mut track_with(&frames, &cal, &dir.join("out.jsonl")), "focal lengths");
    assert!(k.validate().is_err());
}

#[test]
fn an_interrupted_track_stops_cleanly() {
    // A camera that never comes: `track` retries until SIGINT, then stops without a panic,
    // and a run that read no frame is not reported as a success.
    let dir = scratch("sigint");
    let frames = synth_frames(&dir, &[]);
    let cfg = dir.join("tracker.toml");
    std::fs::write(&cfg, "[camera]\nretry_initial_s = 0.1\nretry_max_s = 0.2\n").unwrap();
    let mut child = bin()
        .args(["track", "--no-publish", "--camera", "96", "--rerun", "off", "--out"])
        .arg(dir.join("poses.jsonl"))
        .arg("--calibration")
        .arg(frames.join("calibration.yaml"))
        .arg("--config")
        .arg(&cfg)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Signal only once it is running its retry loop (the handler is installed by then; a
    // signal during start-up would end it the default way, as any program).
    use std::io::BufRead;
    let mut stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    let mut text = String::new();
    while text.matches("retrying in").count() < 3 {
        let mut line = String::new();
        assert!(stderr.read_line(&mut line).unwrap() > 0, "ended early: {text}");
        text.push_str(&line);
    }
    let sent = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
    assert!(sent.success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stderr, &mut rest).unwrap();
    text.push_str(&rest);
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(1), "{text}");
    assert!(text.contains("interrupted") && text.contains("no frame could be read"), "{text}");
    assert!(!text.contains("panicked"), "{text}");
}

#[test]
fn printed_markers_and_custom_dictionaries_are_read_back() {
    let dir = scratch("markers");
    let out = dir.join("markers");
    ok(bin().args(["markers", "--ids", "0..3", "--side-px", "200"]).arg("--out").arg(&out));
    let dict = vision::load_dictionary("DICT_4X4_50", Path::new(".")).unwrap();
    let k = Intrinsics::pinhole(400, 400, 300.0);
    for id in 0..=3u16 {
        let image =
            opencv::imgcodecs::imread(out.join(format!("marker-{id}.png")).to_str().unwrap(), 0)
                .unwrap();
        // Put the printed page on a larger grey canvas, as a camera would see it.
        let mut canvas = opencv::core::Mat::default();
        opencv::core::copy_make_border(
            &image,
            &mut canvas,
            60,
            60,
            60,
            60,
            opencv::core::BORDER_CONSTANT,
            opencv::core::Scalar::all(128.0),
        )
        .unwrap();
        let mut det = Detector::new(&dict, &k, 0.1, 2.2).unwrap();
        let found: Vec<u16> = det.detect(&canvas).unwrap().iter().map(|d| d.marker).collect();
        assert_eq!(found, vec![id]);
    }
    refused(
        bin().args(["markers", "--ids", "0..60"]).arg("--out").arg(&out),
        "marker 60 is not in",
    );
    refused(bin().args(["markers", "--ids", "7..2"]).arg("--out").arg(&out), "--ids");
    // A custom dictionary: generated, drawn by synth, tracked.
    let dict_file = dir.join("fleet-dict.json");
    let text = ok(bin()
        .args(["dictionary", "--markers", "6", "--bits", "4", "--candidates", "500"])
        .arg("--out")
        .arg(&dict_file));
    assert!(text.contains("bits apart"), "{text}");
    let frames = dir.join("frames");
    ok(bin()
        .args(["synth", "--frames", "3", "--robots", "3", "--dictionary"])
        .arg(&dict_file)
        .arg("--out")
        .arg(&frames));
    let poses = dir.join("poses.jsonl");
    ok(track(&frames).arg("--dictionary").arg(&dict_file).arg("--out").arg(&poses));
    assert_eq!(lines(&poses).len(), 9);
    std::fs::write(&dict_file, "{\"format\": \"something\"}").unwrap();
    refused(track(&frames).arg("--dictionary").arg(&dict_file), "fleet-aruco-dictionary");
    refused(
        bin().args(["dictionary", "--markers", "6", "--bits", "2"]).arg("--out").arg(&dict_file),
        "--bits",
    );
    // synth refuses to write into a folder that holds files.
    refused(bin().args(["synth", "--frames", "1"]).arg("--out").arg(&frames), "not empty");
}

#[test]
fn calibrate_recovers_the_camera_from_chessboard_images_and_refuses_too_few() {
    let dir = scratch("calibrate");
    let images = dir.join("boards");
    std::fs::create_dir_all(&images).unwrap();
    let k = Intrinsics::pinhole(1280, 720, 950.0);
    let poses = [
        (0.3, -0.2, 0.1, 0.6),
        (-0.35, 0.25, -0.1, 0.7),
        (0.2, 0.35, 0.2, 0.55),
        (-0.25, -0.3, -0.2, 0.65),
        (0.4, 0.1, 0.0, 0.75),
        (-0.1, -0.4, 0.15, 0.6),
        (0.05, 0.45, -0.15, 0.7),
        (-0.45, 0.05, 0.05, 0.8),
        (0.3, 0.3, -0.25, 0.65),
        (-0.3, -0.1, 0.25, 0.55),
    ];
    for (i, (rx, ry, rz, z)) in poses.iter().enumerate() {
        let rotation = Rotation3::from_euler_angles(*rx, *ry, *rz);
        let translation =
            Vector3::new(0.0, 0.0, *z) - rotation * Vector3::new(4.0 * 0.03, 2.5 * 0.03, 0.0);
        let image =
            synth::render_chessboard(&k, 9, 6, 0.03, &rotation, &translation, i as u64).unwrap();
        opencv::imgcodecs::imwrite(
            images.join(format!("board-{i:02}.png")).to_str().unwrap(),
            &image,
            &opencv::core::Vector::new(),
        )
        .unwrap();
    }
    std::fs::write(images.join("zz-broken.png"), b"junk").unwrap();
    let out = dir.join("camera.yaml");
    let text = ok(bin()
        .args(["calibrate", "--board", "9x6", "--square-m", "0.03"])
        .arg("--images")
        .arg(&images)
        .arg("--out")
        .arg(&out));
    assert!(text.contains("RMS reprojection error"), "{text}");
    let cal = vision::load_calibration(&out).unwrap();
    assert!((cal.camera_matrix[0] - 950.0).abs() / 950.0 < 0.01, "{cal:?}");
    // Seven images: refused, nothing written.
    for f in ["board-07.png", "board-08.png", "board-09.png"] {
        std::fs::remove_file(images.join(f)).unwrap();
    }
    let out2 = dir.join("few.yaml");
    refused(
        bin()
            .args(["calibrate", "--board", "9x6", "--square-m", "0.03"])
            .arg("--images")
            .arg(&images)
            .arg("--out")
            .arg(&out2),
        "at least 8",
    );
    assert!(!out2.exists());
    refused(
        bin()
            .args(["calibrate", "--board", "9by6", "--square-m", "0.03"])
            .arg("--images")
            .arg(&images)
            .arg("--out")
            .arg(&out2),
        "COLSxROWS",
    );
}
