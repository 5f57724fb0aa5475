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
use camera_tracker::tracker::{Dropped, FrameOutcome, Origin, Tracker};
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
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    max_frames: Option<u64>,
    /// Wait this long after joining the network before the first pose, seconds (peers
    /// need a moment to link up; poses published before are lost).
    #[arg(long, value_name = "S", default_value_t = 1.0, value_parser = super::args::number(0.0, 60.0))]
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
    dropped: BTreeMap<&'static str, u64>,
}

/// What the vision thread counted.
#[derive(Debug, Default)]
struct ThreadTotals {
    /// Frames whose poses were dropped because the channel was full.
    behind: u64,
    /// Frames of another size than the calibration's.
    wrong_size: u64,
    first_wrong_size: Option<String>,
    /// Detections whose 3-D pose OpenCV could not solve.
    pose_failures: u64,
    plane_resets: u64,
}

/// `--out`: written next to the target and renamed into place at the end.
#[derive(Debug)]
struct PosesFile {
    path: PathBuf,
    partial: PathBuf,
    writer: std::io::BufWriter<std::fs::File>,
    renamed: bool,
}

impl PosesFile {
    /// Refuses a target that is one of the run's inputs or looks like a frame.
    fn create(path: &std::path::Path, inputs: &[&std::path::Path]) -> Result<Self> {
        let same = |a: &std::path::Path| {
            std::fs::canonicalize(a)
                .ok()
                .is_some_and(|a| std::fs::canonicalize(path).ok() == Some(a))
        };
        if inputs.iter().any(|i| same(i)) {
            bail!("--out {}: is one of the run's input files", path.display());
        }
        if path.is_dir() {
            bail!("--out {}: is a folder; give a file such as poses.jsonl", path.display());
        }
        if super::source::is_image_file(path) {
            bail!("--out {}: an image file name; give a file such as poses.jsonl", path.display());
        }
        let partial = super::tools::partial_path(path);
        let file =
            std::fs::File::create(&partial).with_context(|| format!("--out {}", path.display()))?;
        Ok(Self {
            path: path.to_path_buf(),
            partial,
            writer: std::io::BufWriter::new(file),
            renamed: false,
        })
    }

    fn line(&mut self, text: &str) -> Result<()> {
        writeln!(self.writer, "{text}").with_context(|| format!("--out {}", self.path.display()))
    }

    /// Flushes and renames into place (`keep`), or removes the partial file.
    fn finish(mut self, keep: bool) -> Result<()> {
        let flushed = self.writer.flush().and_then(|()| self.writer.get_ref().sync_all());
        if keep {
            flushed.with_context(|| format!("--out {}", self.path.display()))?;
            std::fs::rename(&self.partial, &self.path)
                .with_context(|| format!("--out {}", self.path.display()))?;
            self.renamed = true;
        }
        Ok(())
    }
}

impl Drop for PosesFile {
    /// A run that ended early (an error before the end) leaves no partial file behind.
    fn drop(&mut self) {
        if !self.renamed {
            let _ = std::fs::remove_file(&self.partial);
        }
    }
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
    check_markers(&cfg, args.origin_marker, &dictionary)?;

    let stop = Arc::new(AtomicBool::new(false));
    let source = match (&args.camera, &args.video, &args.images) {
        (Some(n), _, _) => FrameSource::camera(*n, cfg.camera.clone(), stop.clone()),
        (_, Some(v), _) => FrameSource::video(v, cfg.camera.clone(), stop.clone())?,
        (_, _, Some(dir)) => FrameSource::images(dir, cfg.camera.clone(), stop.clone())?,
        _ => bail!("give one of --camera, --video or --images"),
    };
    let keys = args.bus.keys()?;
    if args.no_publish && args.out.is_none() && args.rerun == viz::RerunSink::Off {
        bail!("--no-publish without --out or --rerun: nothing would be done with the poses");
    }
    let inputs: Vec<&std::path::Path> =
        std::iter::once(args.calibration.as_path()).chain(args.config.as_deref()).collect();
    let out = match &args.out {
        Some(path) => Some(PosesFile::create(path, &inputs)?),
        None => None,
    };
    let view = viz::Viewer::open("fleet-camera-tracker", &args.rerun).context("--rerun")?;
    let camera = CameraId(args.camera_id);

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
    let detector = Detector::new(&dictionary, &intrinsics, cfg.markers.length_m, cfg.camera.gamma)?;
    let tracker = Tracker::new(cfg, origin, intrinsics.focal_px());
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Event>(16);
    let vision = Vision {
        source,
        detector,
        tracker,
        intrinsics,
        calibration_file: args.calibration.clone(),
        live: args.camera.is_some() || args.video.is_some(),
        max_frames: args.max_frames,
        stop: stop.clone(),
    };
    // OpenCV blocks: the frames are read and measured on their own thread.
    let vision_thread = std::thread::spawn(move || vision.run(&tx));
    let mut outputs = Outputs {
        session,
        keys,
        camera,
        out,
        view,
        counters: Counters::default(),
        totals: Totals::default(),
        latest: BTreeMap::new(),
        origin_marker: args.origin_marker,
    };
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
                outputs.totals.skipped += 1;
                tracing::warn!("skipping {why}");
            }
            Event::Frame { index, stamp_s, outcome } => {
                outputs.frame(index, stamp_s, &outcome).await?
            }
        }
    }
    let thread = match vision_thread.join() {
        Ok(r) => r,
        Err(_) => Err(anyhow::anyhow!("the vision thread panicked")),
    };
    let Outputs { session, out, view, counters, totals, .. } = outputs;
    view.flush();
    let fps = f64::from(u32::try_from(totals.frames).unwrap_or(u32::MAX))
        / started.elapsed().as_secs_f64().max(1e-9);
    let t = thread.as_ref().ok();
    tracing::info!(
        frames = totals.frames,
        skipped = totals.skipped,
        published = totals.published,
        lines = totals.lines,
        publish_failures = counters.publish_failures(),
        behind = t.map_or(0, |t| t.behind),
        pose_failures = t.map_or(0, |t| t.pose_failures),
        plane_resets = t.map_or(0, |t| t.plane_resets),
        dropped = ?totals.dropped,
        fps = format!("{fps:.1}"),
        "done"
    );
    if let Some(s) = session {
        let _ = s.close().await;
    }
    let verdict = verdict(&totals, thread, &counters, args.origin_marker);
    if let Some(file) = out {
        // What was tracked is kept even when the run failed; a run that tracked nothing
        // and failed leaves an earlier file as it was.
        file.finish(verdict.is_ok() || totals.lines > 0)?;
    }
    verdict
}

/// Where the poses go: Zenoh, `--out`, the Rerun view; and what was counted.
#[derive(Debug)]
struct Outputs {
    session: Option<zenoh::Session>,
    keys: protocol::keys::KeySpace,
    camera: CameraId,
    out: Option<PosesFile>,
    view: viz::Viewer,
    counters: Counters,
    totals: Totals,
    /// The latest pose per marker, for the view.
    latest: BTreeMap<u16, shared_map::Pose2>,
    origin_marker: Option<u16>,
}

impl Outputs {
    /// One frame's outcome: warnings, counts, and every pose published and written.
    async fn frame(&mut self, index: u64, stamp_s: f64, outcome: &FrameOutcome) -> Result<()> {
        let totals = &mut self.totals;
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
        if totals.frames == 30
            && totals.lines + totals.published == 0
            && let Some(o) = self.origin_marker
        {
            tracing::warn!(
                "the origin marker {o} has not been seen in 30 frames: nothing is published until it is"
            );
        }
        for m in &outcome.tracked {
            let msg = marker_pose(self.camera, stamp_s, m);
            if let Some(s) = &self.session {
                let key = self.keys.key(Topic::MarkerPose(self.camera, MarkerId(m.marker)));
                if bus::publish(s, &key, &msg, &self.counters, Delivery::Droppable).await {
                    totals.published += 1;
                }
            }
            if let Some(w) = &mut self.out {
                w.line(&PoseLine::new(index, stamp_s, m).to_json())?;
                totals.lines += 1;
            }
            self.latest.insert(m.marker, map_wire::pose_from_wire(msg.pose));
        }
        if self.view.is_enabled() {
            self.view.set_wall_time_now();
            self.view.markers(&self.latest.iter().map(|(k, p)| (*k, *p)).collect::<Vec<_>>());
        }
        Ok(())
    }
}

/// The marker ids the run is told about exist in its dictionary.
fn check_markers(
    cfg: &TrackerConfig,
    origin: Option<u16>,
    dictionary: &vision::MarkerDictionary,
) -> Result<()> {
    let last_id = dictionary.count.saturating_sub(1);
    if let Some(o) = origin
        && usize::from(o) >= dictionary.count
    {
        bail!("--origin-marker {o}: {} has markers 0..={last_id} only", dictionary.name);
    }
    if let Some((&m, _)) = cfg.robots.iter().find(|(m, _)| usize::from(**m) >= dictionary.count) {
        bail!(
            "the config's [robots]: marker {m} is not in {} (it has 0..={last_id})",
            dictionary.name
        );
    }
    let mut robots_seen = std::collections::BTreeSet::new();
    for (m, r) in &cfg.robots {
        if !robots_seen.insert(*r) {
            tracing::warn!(
                "the config's [robots]: robot {r} wears more than one marker (marker {m} too)"
            );
        }
    }
    Ok(())
}

/// The vision thread's state: frames in, one [`Event`] per frame out.
struct Vision {
    source: FrameSource,
    detector: Detector,
    tracker: Tracker,
    intrinsics: camera_tracker::calibration::Intrinsics,
    calibration_file: PathBuf,
    /// A camera or video (a folder may hold a stray image of another size).
    live: bool,
    max_frames: Option<u64>,
    stop: Arc<AtomicBool>,
}

impl std::fmt::Debug for Vision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Vision").field("live", &self.live).finish_non_exhaustive()
    }
}

impl Vision {
    /// Reads, checks and measures frames until the source ends, the consumer is gone or
    /// a stop is asked for. A full channel drops the frame's poses (counted).
    fn run(mut self, tx: &tokio::sync::mpsc::Sender<Event>) -> Result<ThreadTotals> {
        let mut t = ThreadTotals::default();
        let mut matched = false;
        while self.max_frames.is_none_or(|m| self.source.frames_read() < m) {
            let event = match self.source.next()? {
                Next::End => break,
                Next::Skipped(why) => Event::Skipped(why),
                Next::Frame(frame) => {
                    let (w, h) = (frame.image.cols(), frame.image.rows());
                    let (w, h) = (u32::try_from(w).unwrap_or(0), u32::try_from(h).unwrap_or(0));
                    if let Err(e) = self.intrinsics.check_frame_size(w, h) {
                        t.wrong_size += 1;
                        let why =
                            format!("{e} (--calibration {})", self.calibration_file.display());
                        // A camera that delivers another size than calibrated never will.
                        if self.live && !matched && t.wrong_size >= 30 {
                            bail!("{why}");
                        }
                        t.first_wrong_size.get_or_insert(why.clone());
                        Event::Skipped(format!("{}: {why}", frame.name))
                    } else {
                        matched = true;
                        let detections = self.detector.detect(&frame.image)?;
                        Event::Frame {
                            index: frame.index,
                            stamp_s: frame.stamp_s,
                            outcome: self.tracker.process(&detections),
                        }
                    }
                }
            };
            match tx.try_send(event) {
                Ok(()) => {}
                Err(tokio::sync::mpsc::error::TrySendError::Full(_)) => t.behind += 1,
                Err(tokio::sync::mpsc::error::TrySendError::Closed(_)) => break,
            }
            if self.stop.load(Ordering::Relaxed) {
                break;
            }
        }
        t.pose_failures = self.detector.pose_failures();
        t.plane_resets = self.tracker.plane_resets();
        Ok(t)
    }
}

/// Whether a finished run worked: frames were read at the calibration's size, poses came
/// out when markers were there, and publishing worked.
fn verdict(
    totals: &Totals,
    thread: Result<ThreadTotals>,
    counters: &Counters,
    origin: Option<u16>,
) -> Result<()> {
    let thread = thread?;
    if totals.frames == 0 {
        if let Some(why) = thread.first_wrong_size {
            bail!("no frame had the calibration's size: {why}");
        }
        bail!("no frame could be read ({} skipped)", totals.skipped);
    }
    let no_frame = totals.dropped.get(Dropped::NoFrame.name()).copied().unwrap_or(0);
    if totals.lines == 0 && totals.published == 0 && no_frame > 0 {
        match origin {
            Some(o) => bail!(
                "the origin marker {o} was never seen: no pose could be given ({no_frame} detections dropped)"
            ),
            None => bail!(
                "no marker plane could be found: no pose could be given ({no_frame} detections dropped)"
            ),
        }
    }
    if session_failed(counters, totals.published) {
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
