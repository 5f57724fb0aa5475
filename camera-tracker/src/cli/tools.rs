//! The tools around tracking: `calibrate`, `markers`, `dictionary`, `synth`, `bench`.

use super::args::{above, number};
use super::source::{image_files, read_grey};
use anyhow::{Context, Result, bail};
use camera_tracker::calibration::Intrinsics;
use camera_tracker::chessboard::{self, Board};
use camera_tracker::config::TrackerConfig;
use camera_tracker::dictionary;
use camera_tracker::output::PoseLine;
use camera_tracker::synth::{self, CameraPose, PlacedMarker, Scene};
use camera_tracker::tracker::{Origin, Tracker};
use camera_tracker::vision::{self, Detector, MarkerDictionary};
use nalgebra::Vector3;
use opencv::core::{self, Mat, Vector};
use opencv::prelude::*;
use opencv::{imgcodecs, imgproc};
use rand::{Rng, SeedableRng, rngs::StdRng};
use std::collections::BTreeMap;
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
    #[arg(long, value_name = "S", value_parser = above(0.0, 0.5))]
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
    #[arg(long, default_value_t = 600, value_parser = clap::value_parser!(i32).range(100..=5000))]
    side_px: i32,
    /// Folder to write `marker-<id>.png` into.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// `dictionary` options.
#[derive(Debug, clap::Args)]
pub struct DictionaryArgs {
    /// Markers in the dictionary (one per robot, plus floor markers; at most 1000).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u16).range(1..=1000))]
    markers: u16,
    /// Bits per side (3–8; 4 is detected from farthest).
    #[arg(long, default_value_t = 4, value_parser = clap::value_parser!(u8).range(3..=8))]
    bits: u8,
    /// Seed of the search (same seed, same dictionary).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Random candidates tried per marker (more: larger distance, slower).
    #[arg(long, default_value_t = 2000, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    candidates: u32,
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
    /// Frames (at most 100 000).
    #[arg(long, default_value_t = 60, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    frames: u32,
    /// Robots (markers `first-marker..`), each driving a circle.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u16).range(1..=16))]
    robots: u16,
    /// Id of the first robot's marker.
    #[arg(long, default_value_t = 0)]
    first_marker: u16,
    /// Camera height above the robots' markers, metres.
    #[arg(long, default_value_t = 1.5, value_parser = number(0.3, 10.0))]
    height_m: f64,
    /// Camera tilt from vertical, degrees.
    #[arg(long, default_value_t = 7.0, value_parser = number(0.0, 30.0))]
    tilt_deg: f64,
    /// Robot speed, m/s.
    #[arg(long, default_value_t = 0.2, value_parser = number(0.0, 2.0))]
    speed_m_s: f64,
    /// Frames per second.
    #[arg(long, default_value_t = 30.0, value_parser = above(0.0, 1000.0))]
    fps: f64,
    /// Side of the markers' black square, metres.
    #[arg(long, default_value_t = 0.1, value_parser = number(0.01, 1.0))]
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
    #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u32).range(1..=100_000))]
    frames: u32,
    /// Markers per frame (0.25 m apart: at most 16 fit in the bench camera's view).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u16).range(1..=16))]
    markers: u16,
    /// Frame width, pixels.
    #[arg(long, default_value_t = 1280, value_parser = clap::value_parser!(u32).range(320..=7680))]
    width: u32,
    /// Frame height, pixels.
    #[arg(long, default_value_t = 720, value_parser = clap::value_parser!(u32).range(240..=4320))]
    height: u32,
    /// OpenCV worker threads (1 = one core).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(i32).range(1..=64))]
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
    check_calibration_out(&args.out)?;
    let files = image_files(&args.images)?;
    // Corners per image size: the size most boards were found at is the camera's (a stray
    // image of another size does not decide, wherever it sorts).
    let mut by_size: BTreeMap<(u32, u32), Vec<BoardView>> = BTreeMap::new();
    let mut readable = 0;
    for path in &files {
        let image = match read_grey(path) {
            Ok(m) => m,
            Err(why) => {
                tracing::warn!("skipping {why}");
                continue;
            }
        };
        readable += 1;
        let size =
            (u32::try_from(image.cols()).unwrap_or(0), u32::try_from(image.rows()).unwrap_or(0));
        match chessboard::find_corners(&image, &board)? {
            Some(corners) => {
                tracing::info!("{}: board found", path.display());
                by_size.entry(size).or_default().push((path.clone(), corners));
            }
            None => tracing::warn!(
                "{}: the {} board is not (wholly) in the image",
                path.display(),
                args.board
            ),
        }
    }
    if readable == 0 {
        bail!("--images {}: no readable image", args.images.display());
    }
    let Some(((w, h), found)) = by_size.iter().max_by_key(|(_, v)| v.len()) else {
        return Err(chessboard::CalibrateError::TooFew { found: 0, total: files.len() }.into());
    };
    for (size, v) in &by_size {
        if *size != (*w, *h) {
            tracing::warn!(
                "{} image(s) of {}x{} left out: the calibration is for {w}x{h}, where most boards were found",
                v.len(),
                size.0,
                size.1
            );
        }
    }
    // The same view twice adds no information but would count towards the minimum.
    let mut views: Vec<Vector<core::Point2f>> = Vec::new();
    let mut kept: Vec<&Path> = Vec::new();
    for (path, corners) in found {
        if let Some(same) = views.iter().position(|v| mean_corner_distance(v, corners) < 2.0) {
            tracing::warn!(
                "{}: the same view as {} (the board has to move between images): left out",
                path.display(),
                kept[same].display()
            );
            continue;
        }
        views.push(corners.clone());
        kept.push(path);
    }
    let k = chessboard::calibrate(&views, files.len(), &board, *w, *h)?;
    k.validate().map_err(|e| anyhow::anyhow!("the calibration came out unusable: {e}"))?;
    // Written next to the target and renamed: a failed write never leaves half a file.
    let partial = partial_path(&args.out);
    vision::save_calibration(&partial, &k, views.len())?;
    std::fs::rename(&partial, &args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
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

/// An image's file and the board corners found in it.
type BoardView = (PathBuf, Vector<core::Point2f>);

/// Mean distance between the corresponding corners of two views, pixels.
fn mean_corner_distance(a: &Vector<core::Point2f>, b: &Vector<core::Point2f>) -> f64 {
    if a.len() != b.len() || a.is_empty() {
        return f64::INFINITY;
    }
    let total: f64 =
        a.iter().zip(b.iter()).map(|(p, q)| f64::from((p.x - q.x).hypot(p.y - q.y))).sum();
    #[expect(clippy::cast_precision_loss, reason = "corner counts")]
    let n = a.len() as f64;
    total / n
}

/// A calibration file OpenCV can write: `.yaml`, `.yml`, `.xml` or `.json` (optionally
/// `.gz`), in a folder that exists.
fn check_calibration_out(out: &Path) -> Result<()> {
    let name =
        out.file_name().map(|n| n.to_string_lossy().to_ascii_lowercase()).unwrap_or_default();
    let name = name.strip_suffix(".gz").unwrap_or(&name);
    if out.is_dir() {
        bail!("--out {}: is a folder; give a file name such as camera.yaml", out.display());
    }
    if ![".yaml", ".yml", ".xml", ".json"].iter().any(|e| name.ends_with(e)) {
        bail!(
            "--out {}: the file must end in .yaml, .yml, .xml or .json (OpenCV FileStorage)",
            out.display()
        );
    }
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !parent.is_dir() {
        bail!("--out {}: the folder {} does not exist", out.display(), parent.display());
    }
    Ok(())
}

/// `dir/.name.partial` for a file written then renamed into place (for FileStorage the
/// extension is kept: it chooses the format).
pub fn partial_path(out: &Path) -> PathBuf {
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    out.with_file_name(format!(".partial-{}-{name}", std::process::id()))
}

/// Parses `A..B`, `A..=B` (both included) or `0,3,5` into sorted, distinct ids below
/// `count` (checked before any list is built: `0..4000000000` is refused, not allocated).
fn parse_ids(spec: &str, count: usize, dict_name: &str) -> Result<Vec<usize>> {
    let bad =
        || anyhow::anyhow!("--ids {spec:?}: expected A..B (both included), A..=B or a list 0,3,5");
    let num = |s: &str| s.trim().parse::<usize>().map_err(|_| bad());
    let outside = |id: usize| {
        anyhow::anyhow!(
            "--ids: marker {id} is not in {dict_name} (it has 0..={})",
            count.saturating_sub(1)
        )
    };
    let mut ids = if let Some((a, b)) = spec.split_once("..") {
        let b = b.strip_prefix('=').unwrap_or(b);
        let (a, b) = (num(a)?, num(b)?);
        if a > b {
            return Err(bad());
        }
        if b >= count {
            return Err(outside(b));
        }
        (a..=b).collect::<Vec<_>>()
    } else {
        let ids = spec.split(',').map(num).collect::<Result<Vec<_>>>()?;
        if let Some(&id) = ids.iter().find(|&&id| id >= count) {
            return Err(outside(id));
        }
        ids
    };
    ids.sort_unstable();
    ids.dedup();
    Ok(ids)
}

/// `camera-tracker markers`.
pub fn markers(args: &MarkersArgs) -> Result<()> {
    let dict = vision::load_dictionary(&args.dictionary, Path::new("."))?;
    let ids = parse_ids(&args.ids, dict.count, &dict.name)?;
    if args.out.exists() && !args.out.is_dir() {
        bail!("--out {}: exists and is not a folder", args.out.display());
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
    let text = format!("{name}  id {id}");
    // As large as fits the image's width.
    let mut baseline = 0;
    let unit = imgproc::get_text_size(&text, imgproc::FONT_HERSHEY_SIMPLEX, 1.0, 1, &mut baseline)?;
    let fit = f64::from(marker.cols() - label_h) / f64::from(unit.width.max(1));
    imgproc::put_text(
        &mut out,
        &text,
        core::Point::new(label_h / 2, marker.rows() + label_h * 2 / 3),
        imgproc::FONT_HERSHEY_SIMPLEX,
        (f64::from(label_h) / 45.0).min(fit),
        core::Scalar::all(0.0),
        (label_h / 20).max(1),
        imgproc::LINE_AA,
        false,
    )?;
    Ok(out)
}

/// `camera-tracker dictionary`.
pub fn custom_dictionary(args: &DictionaryArgs) -> Result<()> {
    let dict = dictionary::generate(
        usize::from(args.markers),
        usize::from(args.bits),
        args.seed,
        usize::try_from(args.candidates).unwrap_or(usize::MAX),
    )?;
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

/// A marker's truth line (`synth::planar_truth`), NaN where the camera misses its plane.
fn truth_line(frame_no: u64, stamp_s: f64, pose: &CameraPose, m: &PlacedMarker) -> PoseLine {
    let (x, y, h) = synth::planar_truth(pose, m).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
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
    if spacing.is_finite() && spacing < 2.0 * args.marker_length_m + 0.1 {
        bail!(
            "{} robots with {} m markers do not fit apart in the view from {} m: use fewer \
             robots, smaller markers or a higher camera",
            args.robots,
            args.marker_length_m,
            args.height_m
        );
    }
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
    core::set_num_threads(args.threads)?;
    let dict = vision::load_dictionary("DICT_4X4_50", Path::new("."))?;
    let k = Intrinsics::pinhole(args.width, args.height, 0.7 * f64::from(args.width));
    let pose = CameraPose::ceiling(0.0, 0.0, ROBOT_MARKER_HEIGHT_M + 1.5, 7.0, -3.0, 10.0);
    let mut rng = StdRng::seed_from_u64(args.seed);
    // A handful of distinct scenes, replayed: rendering is not what is timed.
    let mut scenes = Vec::new();
    for s in 0..8u64 {
        let mut markers: Vec<PlacedMarker> = Vec::new();
        let mut tries = 0;
        while markers.len() < usize::from(args.markers) {
            tries += 1;
            if tries > 100_000 {
                bail!(
                    "{} markers 0.25 m apart do not fit in the bench camera's view",
                    args.markers
                );
            }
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
