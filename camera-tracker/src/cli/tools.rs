//! The tools around tracking: `calibrate`, `markers`, `dictionary`, `synth`, `bench`.

use super::source::{image_files, read_grey};
use anyhow::{Context, Result, bail};
use camera_tracker::calibration::Intrinsics;
use camera_tracker::chessboard::{self, Board};
use camera_tracker::config::TrackerConfig;
use camera_tracker::dictionary;
use camera_tracker::frame::PlanarFrame;
use camera_tracker::output::PoseLine;
use camera_tracker::synth::{self, CameraPose, PlacedMarker, Scene};
use camera_tracker::tracker::{Origin, Tracker};
use camera_tracker::vision::{self, Detector, MarkerDictionary};
use nalgebra::Vector3;
use opencv::core::{self, Mat, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use rand::{Rng, SeedableRng, rngs::StdRng};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// `calibrate` options.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// Folder of chessboard images (the whole board visible, tilted, in every part of the
    /// image; at least 8 usable).
    #[arg(long, value_name = "DIR")]
    images: PathBuf,
    /// Inner corners of the board, e.g. `9x6` for a board of 10 × 7 squares.
    #[arg(long, value_name = "COLSxROWS")]
    board: String,
    /// Side of one square, metres.
    #[arg(long, value_name = "S")]
    square_m: f64,
    /// Where to write the calibration (OpenCV FileStorage YAML).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

/// `markers` options.
#[derive(Debug, clap::Args)]
pub struct MarkersArgs {
    /// Dictionary: an OpenCV name or a custom dictionary file.
    #[arg(long, default_value = "DICT_4X4_50")]
    dictionary: String,
    /// Marker ids: `A..B` (both included), `A..=B`, or a list `0,3,5`.
    #[arg(long, default_value = "0..7")]
    ids: String,
    /// Pixels of the black square in each image (print it at the config's
    /// `markers.length_m`).
    #[arg(long, default_value_t = 600)]
    side_px: i32,
    /// Folder to write `marker-<id>.png` into.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// `dictionary` options.
#[derive(Debug, clap::Args)]
pub struct DictionaryArgs {
    /// Markers in the dictionary (one per robot, plus floor markers).
    #[arg(long, default_value_t = 8)]
    markers: usize,
    /// Bits per side (3–8; 4 is detected from farthest).
    #[arg(long, default_value_t = 4)]
    bits: usize,
    /// Seed of the search (same seed, same dictionary).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Random candidates tried per marker (more: larger distance, slower).
    #[arg(long, default_value_t = 2000)]
    candidates: usize,
    /// Where to write the dictionary (JSON).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
}

/// `synth` options.
#[derive(Debug, clap::Args)]
pub struct SynthArgs {
    /// Folder to write the frames, `calibration.yaml` and `truth.jsonl` into (created;
    /// must be empty).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
    /// Frames.
    #[arg(long, default_value_t = 60)]
    frames: u32,
    /// Robots (markers `first-marker..`), each driving a circle.
    #[arg(long, default_value_t = 2)]
    robots: u16,
    /// Id of the first robot's marker.
    #[arg(long, default_value_t = 0)]
    first_marker: u16,
    /// Camera height above the robots' markers, metres.
    #[arg(long, default_value_t = 1.5)]
    height_m: f64,
    /// Camera tilt from vertical, degrees.
    #[arg(long, default_value_t = 7.0)]
    tilt_deg: f64,
    /// Robot speed, m/s.
    #[arg(long, default_value_t = 0.2)]
    speed_m_s: f64,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Side of the markers' black square, metres.
    #[arg(long, default_value_t = 0.1)]
    marker_length_m: f64,
    /// Dictionary.
    #[arg(long, default_value = "DICT_4X4_50")]
    dictionary: String,
    /// Seed of the image noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// `bench` options.
#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Frames to time.
    #[arg(long, default_value_t = 120)]
    frames: u32,
    /// Markers per frame.
    #[arg(long, default_value_t = 8)]
    markers: u16,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 1280)]
    width: u32,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 720)]
    height: u32,
    /// OpenCV worker threads (1 = one core).
    #[arg(long, default_value_t = 1)]
    threads: i32,
    /// Seed of the scenes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn stdout_line(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{text}").context("writing to stdout")
}

/// Checks an output folder: created if missing, refused when it holds files.
fn empty_out_dir(dir: &Path, option: &str) -> Result<()> {
    if dir.exists() {
        if !dir.is_dir() {
            bail!("{option} {}: exists and is not a folder", dir.display());
        }
        if std::fs::read_dir(dir)?.next().is_some() {
            bail!("{option} {}: the folder is not empty (choose a new one)", dir.display());
        }
    }
    std::fs::create_dir_all(dir).with_context(|| format!("{option} {}", dir.display()))
}

fn write_png(path: &Path, image: &Mat) -> Result<()> {
    if !imgcodecs::imwrite(path, image, &Vector::new())
        .with_context(|| path.display().to_string())?
    {
        bail!("{}: OpenCV could not write it", path.display());
    }
    Ok(())
}

/// `camera-tracker calibrate`.
pub fn calibrate(args: &CalibrateArgs) -> Result<()> {
    let board = Board::parse(&args.board, args.square_m).map_err(anyhow::Error::msg)?;
    let files = image_files(&args.images)?;
    let mut size: Option<(u32, u32)> = None;
    let mut views = Vec::new();
    for path in &files {
        let image = match read_grey(path) {
            Ok(m) => m,
            Err(why) => {
                tracing::warn!("skipping {why}");
                continue;
            }
        };
        let this =
            (u32::try_from(image.cols()).unwrap_or(0), u32::try_from(image.rows()).unwrap_or(0));
        match size {
            None => size = Some(this),
            Some(s) if s != this => {
                tracing::warn!(
                    "skipping {}: {}x{} but the first image is {}x{} (one calibration per resolution)",
                    path.display(),
                    this.0,
                    this.1,
                    s.0,
                    s.1
                );
                continue;
            }
            Some(_) => {}
        }
        match chessboard::find_corners(&image, &board)? {
            Some(corners) => {
                tracing::info!("{}: board found", path.display());
                views.push(corners);
            }
            None => tracing::warn!(
                "{}: the {} board is not (wholly) in the image",
                path.display(),
                args.board
            ),
        }
    }
    let Some((w, h)) = size else { bail!("--images {}: no readable image", args.images.display()) };
    let k = chessboard::calibrate(&views, files.len(), &board, w, h)?;
    k.validate().map_err(|e| anyhow::anyhow!("the calibration came out unusable: {e}"))?;
    vision::save_calibration(&args.out, &k, views.len())?;
    let m = &k.camera_matrix;
    stdout_line(&format!(
        "calibrated {w}x{h} from {} of {} images: RMS reprojection error {:.3} px, fx {:.1} fy {:.1} cx {:.1} cy {:.1}; written to {}",
        views.len(),
        files.len(),
        k.rms_px.unwrap_or(f64::NAN),
        m[0],
        m[4],
        m[2],
        m[5],
        args.out.display()
    ))
}

/// Parses `A..B`, `A..=B` (both included) or `0,3,5`.
fn parse_ids(spec: &str) -> Result<Vec<usize>> {
    let bad =
        || anyhow::anyhow!("--ids {spec:?}: expected A..B (both included), A..=B or a list 0,3,5");
    let num = |s: &str| s.trim().parse::<usize>().map_err(|_| bad());
    if let Some((a, b)) = spec.split_once("..") {
        let b = b.strip_prefix('=').unwrap_or(b);
        let (a, b) = (num(a)?, num(b)?);
        if a > b {
            return Err(bad());
        }
        return Ok((a..=b).collect());
    }
    spec.split(',').map(num).collect()
}

/// `camera-tracker markers`.
pub fn markers(args: &MarkersArgs) -> Result<()> {
    let dict = vision::load_dictionary(&args.dictionary, Path::new("."))?;
    let ids = parse_ids(&args.ids)?;
    if let Some(bad) = ids.iter().find(|&&id| id >= dict.count) {
        bail!("--ids: marker {bad} is not in {} (it has 0..{})", dict.name, dict.count - 1);
    }
    if !(50..=5000).contains(&args.side_px) {
        bail!("--side-px {}: must be in 50..=5000", args.side_px);
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("--out {}", args.out.display()))?;
    for &id in &ids {
        let image = marker_image_with_label(&dict, id, args.side_px)?;
        write_png(&args.out.join(format!("marker-{id}.png")), &image)?;
    }
    stdout_line(&format!(
        "wrote {} markers of {} ({:?}) to {}: print the black square at the config's markers.length_m",
        ids.len(),
        dict.name,
        ids,
        args.out.display()
    ))
}

/// A marker image with its dictionary and id written under it.
fn marker_image_with_label(dict: &MarkerDictionary, id: usize, side_px: i32) -> Result<Mat> {
    let marker = vision::marker_image(dict, id, side_px)?;
    let label_h = (side_px / 8).max(24);
    let mut out = Mat::default();
    core::copy_make_border(
        &marker,
        &mut out,
        0,
        label_h,
        0,
        0,
        core::BORDER_CONSTANT,
        core::Scalar::all(255.0),
    )?;
    let name = Path::new(&dict.name)
        .file_name()
        .map_or(dict.name.clone(), |n| n.to_string_lossy().into_owned());
    imgproc::put_text(
        &mut out,
        &format!("{name}  id {id}"),
        core::Point::new(label_h / 2, marker.rows() + label_h * 2 / 3),
        imgproc::FONT_HERSHEY_SIMPLEX,
        f64::from(label_h) / 45.0,
        core::Scalar::all(0.0),
        (label_h / 20).max(1),
        imgproc::LINE_AA,
        false,
    )?;
    Ok(out)
}

/// `camera-tracker dictionary`.
pub fn custom_dictionary(args: &DictionaryArgs) -> Result<()> {
    let dict = dictionary::generate(args.markers, args.bits, args.seed, args.candidates)?;
    // Proves OpenCV takes it before the file is written.
    vision::custom_to_opencv(&dict)?;
    std::fs::write(&args.out, dict.to_json())
        .with_context(|| format!("--out {}", args.out.display()))?;
    stdout_line(&format!(
        "{} markers of {}x{} bits, at least {} bits apart (corrects {} bits): {}",
        dict.markers.len(),
        dict.marker_size,
        dict.marker_size,
        dict.min_distance,
        dict.max_correction_bits,
        args.out.display()
    ))
}

/// Height of the synthetic robots' markers above the floor, metres.
const ROBOT_MARKER_HEIGHT_M: f64 = 0.12;

/// Where a ray through pixel (u, v) meets the plane `z = z_m` (world coordinates).
fn cast(pose: &CameraPose, k: &Intrinsics, u: f64, v: f64, z_m: f64) -> Vector3<f64> {
    let m = &k.camera_matrix;
    let ray = pose.rotation.inverse() * Vector3::new((u - m[2]) / m[0], (v - m[5]) / m[4], 1.0);
    pose.center + ray * ((z_m - pose.center.z) / ray.z)
}

/// A marker's truth in the optical-axis frame of its plane.
fn truth_line(frame_no: u64, stamp_s: f64, pose: &CameraPose, m: &PlacedMarker) -> PoseLine {
    let plane = pose.plane_in_camera(m.z_m);
    let frame = plane.as_ref().and_then(PlanarFrame::optical_axis);
    let (x, y, h) = match frame {
        Some(f) => {
            let (x, y) = f.coordinates(&pose.to_camera(&Vector3::new(m.x_m, m.y_m, m.z_m)));
            (
                x,
                y,
                f.heading(
                    &(pose.rotation * Vector3::new(m.heading_rad.cos(), m.heading_rad.sin(), 0.0)),
                ),
            )
        }
        None => (f64::NAN, f64::NAN, f64::NAN),
    };
    PoseLine {
        frame: frame_no,
        marker: m.id,
        robot: m.id,
        stamp_s,
        x_m: x,
        y_m: y,
        theta_rad: h,
        reproj_px: 0.0,
    }
}

/// `camera-tracker synth`.
pub fn synth(args: &SynthArgs) -> Result<()> {
    if args.robots == 0 || args.robots > 16 {
        bail!("--robots {}: must be in 1..=16", args.robots);
    }
    if !(0.3..=10.0).contains(&args.height_m) || !(0.0..=30.0).contains(&args.tilt_deg) {
        bail!("--height-m must be in 0.3..=10 and --tilt-deg in 0..=30");
    }
    if !(args.fps > 0.0 && args.fps <= 1000.0 && (0.0..=2.0).contains(&args.speed_m_s)) {
        bail!("--fps must be in (0, 1000] and --speed-m-s in 0..=2");
    }
    let dict = vision::load_dictionary(&args.dictionary, Path::new("."))?;
    let last = usize::from(args.first_marker) + usize::from(args.robots);
    if last > dict.count {
        bail!(
            "--first-marker {} + --robots {}: {} has markers 0..{} only",
            args.first_marker,
            args.robots,
            dict.name,
            dict.count - 1
        );
    }
    empty_out_dir(&args.out, "--out")?;
    let k = Intrinsics::pinhole(1280, 720, 900.0);
    let pose = CameraPose::ceiling(
        0.0,
        0.0,
        ROBOT_MARKER_HEIGHT_M + args.height_m,
        args.tilt_deg,
        0.0,
        0.0,
    );
    // Circle centres on a grid in the image's middle; radius so neighbours never meet.
    let cols = (f64::from(args.robots).sqrt() * 1.4).ceil().max(1.0);
    let rows = (f64::from(args.robots) / cols).ceil().max(1.0);
    let centres: Vec<Vector3<f64>> = (0..args.robots)
        .map(|i| {
            let (c, r) = (f64::from(i) % cols, (f64::from(i) / cols).floor());
            let u = 1280.0 * (0.2 + 0.6 * (c + 0.5) / cols);
            let v = 720.0 * (0.2 + 0.6 * (r + 0.5) / rows);
            cast(&pose, &k, u, v, ROBOT_MARKER_HEIGHT_M)
        })
        .collect();
    let spacing = centres
        .iter()
        .enumerate()
        .flat_map(|(i, a)| centres[i + 1..].iter().map(move |b| (a - b).xy().norm()))
        .fold(f64::INFINITY, f64::min);
    let radius = if spacing.is_finite() {
        ((spacing - 2.0 * args.marker_length_m) / 2.0).clamp(0.02, 0.3)
    } else {
        0.2
    };
    vision::save_calibration(&args.out.join("calibration.yaml"), &k, 0)?;
    let mut truth = std::io::BufWriter::new(std::fs::File::create(args.out.join("truth.jsonl"))?);
    let mut rng = StdRng::seed_from_u64(args.seed);
    let phases: Vec<f64> =
        (0..args.robots).map(|_| rng.random_range(0.0..std::f64::consts::TAU)).collect();
    for f in 0..args.frames {
        let t = f64::from(f) / args.fps;
        let markers: Vec<PlacedMarker> = (0..args.robots)
            .map(|i| {
                let a = phases[usize::from(i)] + args.speed_m_s / radius * t;
                let c = centres[usize::from(i)];
                PlacedMarker {
                    id: args.first_marker + i,
                    x_m: c.x + radius * a.cos(),
                    y_m: c.y + radius * a.sin(),
                    z_m: ROBOT_MARKER_HEIGHT_M,
                    heading_rad: a + std::f64::consts::FRAC_PI_2,
                }
            })
            .collect();
        let scene = Scene {
            intrinsics: k.clone(),
            camera: pose,
            markers: markers.clone(),
            marker_length_m: args.marker_length_m,
            floor_grey: 150.0,
            blur_px: 0.8,
            noise_px: 3.0,
            occluders: Vec::new(),
            gamma: 2.2,
        };
        let image = synth::render(
            &scene,
            &dict,
            args.seed.wrapping_mul(1_000_003).wrapping_add(u64::from(f)),
        )?;
        write_png(&args.out.join(format!("frame-{f:05}.png")), &image)?;
        for m in &markers {
            writeln!(truth, "{}", truth_line(u64::from(f), t, &pose, m).to_json())?;
        }
    }
    truth.flush()?;
    stdout_line(&format!(
        "wrote {} frames of {} robots (markers {}..{}) seen from {:.2} m, tilted {:.1}°, to {} (calibration.yaml, truth.jsonl)",
        args.frames,
        args.robots,
        args.first_marker,
        last - 1,
        args.height_m,
        args.tilt_deg,
        args.out.display()
    ))
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_precision_loss,
        reason = "an index"
    )]
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// `camera-tracker bench`.
pub fn bench(args: &BenchArgs) -> Result<()> {
    // 0.25 m apart, at most about 16 markers fit in the view of the bench's camera.
    if args.frames == 0 || args.markers == 0 || args.markers > 16 || args.threads < 1 {
        bail!("--frames and --threads must be positive and --markers in 1..=16");
    }
    core::set_num_threads(args.threads)?;
    let dict = vision::load_dictionary("DICT_4X4_50", Path::new("."))?;
    let k = Intrinsics::pinhole(args.width, args.height, 0.7 * f64::from(args.width));
    let pose = CameraPose::ceiling(0.0, 0.0, ROBOT_MARKER_HEIGHT_M + 1.5, 7.0, -3.0, 10.0);
    let mut rng = StdRng::seed_from_u64(args.seed);
    // A handful of distinct scenes, replayed: rendering is not what is timed.
    let mut scenes = Vec::new();
    for s in 0..8u64 {
        let mut markers: Vec<PlacedMarker> = Vec::new();
        while markers.len() < usize::from(args.markers) {
            let (u, v) = (
                rng.random_range(0.1..0.9) * f64::from(args.width),
                rng.random_range(0.1..0.9) * f64::from(args.height),
            );
            let p = cast(&pose, &k, u, v, ROBOT_MARKER_HEIGHT_M);
            if markers.iter().all(|m| (m.x_m - p.x).hypot(m.y_m - p.y) > 0.25) {
                let id = u16::try_from(markers.len()).unwrap_or(0);
                markers.push(PlacedMarker {
                    id,
                    x_m: p.x,
                    y_m: p.y,
                    z_m: ROBOT_MARKER_HEIGHT_M,
                    heading_rad: rng.random_range(-3.1..3.1),
                });
            }
        }
        let scene = Scene {
            intrinsics: k.clone(),
            camera: pose,
            markers,
            marker_length_m: 0.1,
            floor_grey: 150.0,
            blur_px: 0.8,
            noise_px: 3.0,
            occluders: Vec::new(),
            gamma: 2.2,
        };
        scenes.push(synth::render(&scene, &dict, s)?);
    }
    stdout_line(&format!(
        "camera-tracker bench: {}x{} frames, {} markers each (DICT_4X4_50, 0.1 m at 1.5 m), {} OpenCV thread(s), {} frames",
        args.width, args.height, args.markers, args.threads, args.frames
    ))?;
    for refine in [true, false] {
        let mut detector = Detector::new(&dict, &k, 0.1, 2.2)?;
        detector.refine_edges = refine;
        let mut tracker = Tracker::new(TrackerConfig::default(), Origin::OpticalAxis, k.focal_px());
        let mut times_ms = Vec::new();
        let mut found = 0usize;
        let started = Instant::now();
        for f in 0..args.frames {
            let image = &scenes[usize::try_from(f).unwrap_or(0) % scenes.len()];
            let t0 = Instant::now();
            let out = tracker.process(&detector.detect(image)?);
            times_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
            found += out.tracked.len();
        }
        let total_s = started.elapsed().as_secs_f64();
        times_ms.sort_by(f64::total_cmp);
        let expected = usize::try_from(args.frames).unwrap_or(0) * usize::from(args.markers);
        #[expect(clippy::cast_precision_loss, reason = "counts")]
        let found_pct = 100.0 * found as f64 / expected.max(1) as f64;
        stdout_line(&format!(
            "  edge refinement {}: {:.1} fps, per frame p50 {:.2} ms p95 {:.2} ms max {:.2} ms, markers tracked {found_pct:.1} %",
            if refine { "on " } else { "off" },
            f64::from(args.frames) / total_s,
            percentile(&times_ms, 0.5),
            percentile(&times_ms, 0.95),
            times_ms.last().copied().unwrap_or(f64::NAN),
        ))?;
    }
    Ok(())
}
