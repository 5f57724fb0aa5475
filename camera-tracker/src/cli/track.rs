//! `camera-tracker track`: frames → markers → robot poses, published on
//! `camera/<camera>/marker/<marker>` and written as JSON lines.
//!
//! Frames are read and measured on their own thread (OpenCV blocks); the poses go through
//! a bounded channel to the async side, which publishes them. A full channel drops the
//! newest frame's poses (counted): a late pose is worth less than the next one.

use super::source::{FrameSource, Next};
use anyhow::{Context, Result, bail};
use bus::{BusArgs, Counters, Delivery};
use camera_tracker::config::TrackerConfig;
use camera_tracker::output::PoseLine;
use camera_tracker::tracker::{FrameOutcome, Origin, Tracker};
use camera_tracker::vision::{self, Detector};
use opencv::prelude::*;
use protocol::keys::Topic;
use protocol::{CameraId, MarkerId, MarkerPose, PoseCovariance, Timestamp};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// `track` options.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["camera", "video", "images"])))]
pub struct TrackArgs {
    /// A live camera by device number (`/dev/video<N>`).
    #[arg(long, value_name = "N")]
    camera: Option<i32>,
    /// A video file.
    #[arg(long, value_name = "FILE")]
    video: Option<PathBuf>,
    /// A folder of images, read in name order.
    #[arg(long, value_name = "DIR")]
    images: Option<PathBuf>,
    /// The camera's calibration (OpenCV FileStorage YAML, as `camera-tracker calibrate`
    /// writes it); frames of another size are refused.
    #[arg(long, value_name = "FILE")]
    calibration: PathBuf,
    /// Side of the printed black square, metres (default: the config's `markers.length_m`).
    #[arg(long, value_name = "L")]
    marker_length_m: Option<f64>,
    /// Marker dictionary: an OpenCV name (DICT_4X4_50, ...) or a custom dictionary file
    /// (default: the config's `markers.dictionary`).
    #[arg(long, value_name = "NAME")]
    dictionary: Option<String>,
    /// This camera's id in the key space (`camera/<ID>/marker/<marker>`).
    #[arg(long, value_name = "ID", default_value_t = 0)]
    camera_id: u16,
    /// Put the origin and X axis on this marker, fixed to the floor (default: where the
    /// optical axis meets the marker plane).
    #[arg(long, value_name = "ID")]
    origin_marker: Option<u16>,
    /// Also write one JSON line per marker per frame here.
    #[arg(long, value_name = "FILE.jsonl")]
    out: Option<PathBuf>,
    /// Config file (documented in camera-tracker/config/default.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Do not publish over Zenoh (only `--out`).
    #[arg(long)]
    no_publish: bool,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    max_frames: Option<u64>,
    /// Wait this long after joining the network before the first pose, seconds (peers
    /// need a moment to link up; poses published before are lost).
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    settle_s: f64,
    /// Rerun view of the camera's poses: spawn | connect[=URL] | save=FILE.rrd | off.
    #[arg(long, default_value = "off")]
    rerun: viz::RerunSink,
    #[command(flatten)]
    bus: BusArgs,
}

/// What the vision thread sends.
#[derive(Debug)]
enum Event {
    Frame { index: u64, stamp_s: f64, outcome: FrameOutcome },
    Skipped(String),
}

/// Totals of a run.
#[derive(Debug, Default)]
struct Totals {
    frames: u64,
    skipped: u64,
    published: u64,
    lines: u64,
    behind: u64,
    dropped: BTreeMap<&'static str, u64>,
}

fn load_config(args: &TrackArgs) -> Result<(TrackerConfig, PathBuf)> {
    let (mut cfg, base) = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("--config {}", path.display()))?;
            let cfg = TrackerConfig::from_toml(&text)
                .with_context(|| format!("--config {}", path.display()))?;
            (cfg, path.parent().map(PathBuf::from).unwrap_or_default())
        }
        None => (TrackerConfig::default(), PathBuf::from(".")),
    };
    if let Some(l) = args.marker_length_m {
        cfg.markers.length_m = l;
    }
    if let Some(d) = &args.dictionary {
        cfg.markers.dictionary.clone_from(d);
    }
    cfg.validate().map_err(|e| {
        anyhow::anyhow!("{e}").context(if args.marker_length_m.is_some() {
            "--marker-length-m"
        } else {
            "the config"
        })
    })?;
    if !(args.settle_s.is_finite() && (0.0..=60.0).contains(&args.settle_s)) {
        bail!("--settle-s {}: must be in 0..=60 seconds", args.settle_s);
    }
    Ok((cfg, base))
}

/// Runs `track` to the end of its input (or a shutdown signal).
pub async fn run(args: TrackArgs) -> Result<()> {
    let (cfg, base) = load_config(&args)?;
    let intrinsics = vision::load_calibration(&args.calibration)?;
    let dictionary = if args.dictionary.is_some() {
        vision::load_dictionary(&cfg.markers.dictionary, std::path::Path::new("."))?
    } else {
        vision::load_dictionary(&cfg.markers.dictionary, &base)?
    };
    if let Some(o) = args.origin_marker
        && usize::from(o) >= dictionary.count
    {
        bail!("--origin-marker {o}: {} has markers 0..{} only", dictionary.name, dictionary.count);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let mut source = match (&args.camera, &args.video, &args.images) {
        (Some(n), _, _) => FrameSource::camera(*n, cfg.camera.clone(), stop.clone()),
        (_, Some(v), _) => FrameSource::video(v, cfg.camera.clone(), stop.clone())?,
        (_, _, Some(dir)) => FrameSource::images(dir, cfg.camera.clone(), stop.clone())?,
        _ => bail!("give one of --camera, --video or --images"),
    };
    let mut out = match &args.out {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("--out {}", path.display()))?,
        )),
        None => None,
    };
    let view = viz::Viewer::open("fleet-camera-tracker", &args.rerun).context("--rerun")?;
    let camera = CameraId(args.camera_id);
    let keys = args.bus.keys()?;
    let session = if args.no_publish {
        None
    } else {
        args.bus.check_identity(&protocol::access::Role::Camera(camera).username())?;
        let s = args.bus.open().await.context("opening the Zenoh session")?;
        tokio::time::sleep(Duration::from_secs_f64(args.settle_s)).await;
        Some(s)
    };
    tracing::info!(
        dictionary = %dictionary.name,
        marker_length_m = cfg.markers.length_m,
        width = intrinsics.image_width,
        height = intrinsics.image_height,
        images = ?source.len_hint(),
        publish = session.is_some(),
        "tracking"
    );
    let origin = args.origin_marker.map_or(Origin::OpticalAxis, Origin::Marker);
    let mut detector =
        Detector::new(&dictionary, &intrinsics, cfg.markers.length_m, cfg.camera.gamma)?;
    let mut tracker = Tracker::new(cfg, origin, intrinsics.focal_px());
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Event>(16);
    let max_frames = args.max_frames;
    let thread_stop = stop.clone();
    // OpenCV blocks: the frames are read and measured on their own thread.
    let vision_thread = std::thread::spawn(move || -> Result<u64> {
        let mut behind = 0;
        let mut first = true;
        while max_frames.is_none_or(|m| source.frames_read() < m) {
            let event = match source.next()? {
                Next::End => break,
                Next::Skipped(why) => Event::Skipped(why),
                Next::Frame(frame) => {
                    let (w, h) = (frame.image.cols(), frame.image.rows());
                    let (w, h) = (u32::try_from(w).unwrap_or(0), u32::try_from(h).unwrap_or(0));
                    if let Err(e) = intrinsics.check_frame_size(w, h) {
                        if first {
                            bail!("{e} (--calibration {})", args.calibration.display());
                        }
                        Event::Skipped(format!("{}: {e}", frame.name))
                    } else {
                        first = false;
                        let detections = detector.detect(&frame.image)?;
                        Event::Frame {
                            index: frame.index,
                            stamp_s: frame.stamp_s,
                            outcome: tracker.process(&detections),
                        }
                    }
                }
            };
            match tx.try_send(event) {
                Ok(()) => {}
                Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => behind += 1,
                Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => break,
            }
            if thread_stop.load(Ordering::Relaxed) {
                break;
            }
        }
        Ok(behind)
    });
    let counters = Counters::default();
    let mut totals = Totals::default();
    let mut latest: BTreeMap<u16, shared_map::Pose2> = BTreeMap::new();
    let mut shutdown = std::pin::pin!(bus::shutdown_signal(false));
    let mut stopping = false;
    let started = Instant::now();
    loop {
        // After a signal the vision thread is told to stop and what it already sent is
        // still published; the finished signal future is not polled again.
        let event = tokio::select! {
            e = rx.recv() => match e { Some(e) => e, None => break },
            why = &mut shutdown, if !stopping => {
                tracing::info!("{why}: stopping");
                stop.store(true, Ordering::Relaxed);
                stopping = true;
                continue;
            }
        };
        match event {
            Event::Skipped(why) => {
                totals.skipped += 1;
                tracing::warn!("skipping {why}");
            }
            Event::Frame { index, stamp_s, outcome } => {
                totals.frames += 1;
                for id in &outcome.new_unknown {
                    tracing::warn!(
                        marker = id,
                        "marker {id} is not one of the fleet's (config [robots]): ignored"
                    );
                }
                for (_, why) in &outcome.dropped {
                    *totals.dropped.entry(why.name()).or_default() += 1;
                }
                for m in &outcome.tracked {
                    let msg = marker_pose(camera, stamp_s, m);
                    if let Some(s) = &session {
                        let key = keys.key(Topic::MarkerPose(camera, MarkerId(m.marker)));
                        if bus::publish(s, &key, &msg, &counters, Delivery::Droppable).await {
                            totals.published += 1;
                        }
                    }
                    if let Some(w) = &mut out {
                        writeln!(w, "{}", PoseLine::new(index, stamp_s, m).to_json())
                            .context("--out")?;
                        totals.lines += 1;
                    }
                    latest.insert(m.marker, map_wire::pose_from_wire(msg.pose));
                }
                if view.is_enabled() {
                    view.set_wall_time_now();
                    view.markers(&latest.iter().map(|(k, p)| (*k, *p)).collect::<Vec<_>>());
                }
            }
        }
    }
    if let Some(w) = &mut out {
        w.flush().context("--out")?;
    }
    totals.behind = match vision_thread.join() {
        Ok(r) => r?,
        Err(_) => bail!("the vision thread panicked"),
    };
    view.flush();
    let fps = f64::from(u32::try_from(totals.frames).unwrap_or(u32::MAX))
        / started.elapsed().as_secs_f64().max(1e-9);
    tracing::info!(
        frames = totals.frames,
        skipped = totals.skipped,
        published = totals.published,
        lines = totals.lines,
        publish_failures = counters.publish_failures(),
        behind = totals.behind,
        dropped = ?totals.dropped,
        fps = format!("{fps:.1}"),
        "done"
    );
    if let Some(s) = session {
        let _ = s.close().await;
    }
    if totals.frames == 0 {
        bail!("no frame could be read ({} skipped)", totals.skipped);
    }
    if session_failed(&counters, totals.published) {
        bail!("every publication failed ({} failures)", counters.publish_failures());
    }
    Ok(())
}

fn session_failed(counters: &Counters, published: u64) -> bool {
    published == 0 && counters.publish_failures() > 0
}

/// The wire message for one tracked marker (the pose through the one seam, `map-wire`).
fn marker_pose(
    camera: CameraId,
    stamp_s: f64,
    m: &camera_tracker::tracker::TrackedMarker,
) -> MarkerPose {
    #[expect(
        clippy::cast_possible_truncation,
        reason = "wire floats are f32: variances and pixels"
    )]
    let f = |v: f64| v as f32;
    MarkerPose {
        camera,
        marker: MarkerId(m.marker),
        stamp: Timestamp::from_secs_f64(stamp_s),
        pose: map_wire::pose_to_wire(shared_map::Pose2::new(
            m.pose.x_m,
            m.pose.y_m,
            m.pose.heading_rad,
        )),
        covariance: PoseCovariance(m.covariance.map(f)),
        reprojection_error_px: f(m.reprojection_px),
    }
}
