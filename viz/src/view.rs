//! [`Viewer`]: what fleet draws in Rerun, on the paths of [`crate::entities`].
//!
//! Logging never fails a run: a sink error is counted ([`Viewer::errors`]) and the first
//! one kept for the caller to report. A disabled viewer does nothing, so callers can log
//! unconditionally (and skip building expensive inputs when `!is_enabled()`).
//!
//! Maps are logged when they change (after a merge), robots at the caller's rate: the
//! recording stays small (see the issue note for sizes).

use crate::entities::{self as e, RobotPart};
use crate::sink::RerunSink;
use rerun::blueprint::{Blueprint, Horizontal, Spatial2DView, TimeSeriesView, Vertical};
use rerun::{
    Arrows2D, Color, LineStrips2D, Points2D, RecordingStream, RecordingStreamBuilder, Scalars,
    TextLog,
};
use shared_map::{Point2, Pose2, SafeRegion, World};
use std::sync::atomic::{AtomicUsize, Ordering};

/// The viewer could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// The Rerun SDK refused the sink (no viewer to spawn, bad URL, unwritable file).
    #[error("rerun {sink}: {source}")]
    Open {
        /// The sink asked for.
        sink: String,
        /// Why.
        #[source]
        source: rerun::RecordingStreamError,
    },
}

const GREY: (u8, u8, u8) = (150, 150, 150);
const SOLID: (u8, u8, u8) = (20, 40, 160);
const FREE: (u8, u8, u8) = (255, 140, 0);
const RAW: (u8, u8, u8) = (220, 30, 30);
const AVERAGED: (u8, u8, u8) = (30, 170, 60);
const LOCAL_SOLID: (u8, u8, u8) = (90, 110, 220);
const LOCAL_FREE: (u8, u8, u8) = (255, 200, 90);
const REACHABLE: (u8, u8, u8) = (120, 200, 200);

fn rgb((r, g, b): (u8, u8, u8)) -> Color {
    Color::from_rgb(r, g, b)
}

fn rgba((r, g, b): (u8, u8, u8), alpha: f32) -> Color {
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "an alpha clamped to [0, 1] as a byte"
    )]
    Color::from_unmultiplied_rgba(r, g, b, (alpha.clamp(0.0, 1.0) * 255.0) as u8)
}

/// One colour per robot id (cycled).
fn robot_rgb(id: u16) -> (u8, u8, u8) {
    const C: [(u8, u8, u8); 6] = [
        (31, 119, 180),
        (214, 39, 40),
        (44, 160, 44),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
    ];
    C[usize::from(id) % C.len()]
}

fn robot_colour(id: u16) -> Color {
    rgb(robot_rgb(id))
}

/// A polyline in map metres, as Rerun takes it.
type Strip = Vec<[f32; 2]>;

#[expect(clippy::cast_possible_truncation, reason = "Rerun takes f32 positions")]
fn xy(p: Point2) -> [f32; 2] {
    [p.x as f32, p.y as f32]
}

/// The layout the viewer opens with: the map large on the left, plots stacked beside it.
pub fn blueprint() -> Blueprint {
    Blueprint::new(
        Horizontal::new([
            Spatial2DView::new("map").with_origin(e::WORLD).into(),
            Vertical::new([
                TimeSeriesView::new("coverage %").with_origin(e::PLOT_COVERAGE).into(),
                TimeSeriesView::new("free edge m").with_origin(e::PLOT_FREE_EDGE).into(),
                TimeSeriesView::new("scans").with_origin(e::PLOT_SCANS).into(),
                TimeSeriesView::new("planning ms").with_origin(e::PLOT_PLANNING).into(),
            ])
            .into(),
        ])
        .with_column_shares([3.0, 1.0]),
    )
}

/// A Rerun recording of one run (or nothing, when off).
#[derive(Debug)]
pub struct Viewer {
    rec: Option<RecordingStream>,
    errors: AtomicUsize,
    first_error: std::sync::Mutex<Option<String>>,
}

impl Viewer {
    /// Opens `sink` for application `app_id` (one recording), sending the blueprint.
    pub fn open(app_id: &'static str, sink: &RerunSink) -> Result<Self, VizError> {
        let builder = RecordingStreamBuilder::new(app_id).with_default_blueprint(blueprint());
        let rec = match sink {
            RerunSink::Off => None,
            RerunSink::Spawn => Some(builder.spawn()),
            RerunSink::Connect(None) => Some(builder.connect_grpc()),
            RerunSink::Connect(Some(url)) => Some(builder.connect_grpc_opts(url.clone())),
            RerunSink::Save(path) => Some(builder.save(path)),
        }
        .transpose()
        .map_err(|source| VizError::Open { sink: sink.to_string(), source })?;
        Ok(Self { rec, errors: AtomicUsize::new(0), first_error: std::sync::Mutex::new(None) })
    }

    /// A viewer that logs nothing.
    pub fn off() -> Self {
        Self { rec: None, errors: AtomicUsize::new(0), first_error: std::sync::Mutex::new(None) }
    }

    /// Whether anything is recorded.
    pub fn is_enabled(&self) -> bool {
        self.rec.is_some()
    }

    /// Log calls that failed.
    pub fn errors(&self) -> usize {
        self.errors.load(Ordering::Relaxed)
    }

    /// The first failure, if any.
    pub fn first_error(&self) -> Option<String> {
        self.first_error.lock().ok().and_then(|e| e.clone())
    }

    fn log(&self, path: &str, what: &impl rerun::AsComponents) {
        if let Some(rec) = &self.rec
            && let Err(err) = rec.log(path, what)
        {
            self.failed(format!("{path}: {err}"));
        }
    }

    fn log_static(&self, path: &str, what: &impl rerun::AsComponents) {
        if let Some(rec) = &self.rec
            && let Err(err) = rec.log_static(path, what)
        {
            self.failed(format!("{path}: {err}"));
        }
    }

    fn failed(&self, msg: String) {
        self.errors.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut first) = self.first_error.lock() {
            first.get_or_insert(msg);
        }
    }

    /// Sets the simulated-time timeline, seconds.
    pub fn set_sim_time(&self, t_s: f64) {
        if let Some(rec) = &self.rec {
            rec.set_duration_secs(e::SIM_TIME, t_s);
        }
    }

    /// Sets the wall-time timeline to now (real runs).
    pub fn set_wall_time_now(&self) {
        if let Some(rec) = &self.rec {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64());
            rec.set_timestamp_secs_since_epoch(e::WALL_TIME, now);
        }
    }

    /// Sets the scan-sequence timeline.
    pub fn set_scan(&self, n: u64) {
        if let Some(rec) = &self.rec {
            rec.set_time_sequence(e::SCAN, i64::try_from(n).unwrap_or(i64::MAX));
        }
    }

    /// The ground truth, once (static: it holds at every time).
    pub fn ground_truth(&self, world: &World) {
        let mut strips: Vec<Vec<[f32; 2]>> = Vec::new();
        for ring in std::iter::once(&world.outer).chain(&world.islands) {
            let mut s: Vec<[f32; 2]> = ring.iter().copied().map(xy).collect();
            if let Some(&first) = s.first() {
                s.push(first);
            }
            strips.push(s);
        }
        self.log_static(
            e::TRUTH,
            &LineStrips2D::new(strips)
                .with_colors([rgb(GREY)])
                .with_radii([rerun::Radius::new_ui_points(2.5)])
                .with_draw_order(0.0),
        );
    }

    /// Solid and free boundary runs of a region as polylines.
    fn runs(region: &SafeRegion) -> (Vec<Strip>, Vec<Strip>) {
        let (mut solid, mut free) = (Vec::new(), Vec::new());
        for poly in region.polygons() {
            for ring in poly.rings() {
                let (v, labels) = (ring.vertices(), ring.labels());
                let n = v.len();
                if n < 2 {
                    continue;
                }
                // Start at a label change so runs do not split at vertex 0.
                let start = (0..n).find(|&i| labels[i] != labels[(i + n - 1) % n]).unwrap_or(0);
                let mut current: Vec<[f32; 2]> = vec![xy(v[start])];
                for k in 0..n {
                    let i = (start + k) % n;
                    current.push(xy(v[(i + 1) % n]));
                    let next_differs = labels[(i + 1) % n] != labels[i] || k + 1 == n;
                    if next_differs {
                        let run = std::mem::replace(&mut current, vec![xy(v[(i + 1) % n])]);
                        if labels[i].is_solid() { solid.push(run) } else { free.push(run) }
                    }
                }
            }
        }
        (solid, free)
    }

    /// The global map: solid edges dark blue and thick, free edges orange and thin.
    pub fn global_map(&self, map: &SafeRegion) {
        if !self.is_enabled() {
            return;
        }
        let (solid, free) = Self::runs(map);
        self.log(
            e::MAP_SOLID,
            &LineStrips2D::new(solid)
                .with_colors([rgb(SOLID)])
                .with_radii([rerun::Radius::new_ui_points(2.0)])
                .with_draw_order(2.0),
        );
        self.log(
            e::MAP_FREE,
            &LineStrips2D::new(free)
                .with_colors([rgb(FREE)])
                .with_radii([rerun::Radius::new_ui_points(1.0)])
                .with_draw_order(2.0),
        );
    }

    /// The latest local map and its scan: raw samples (red), per-bearing averages (green).
    pub fn scan(&self, local: &SafeRegion, raw: &[Point2], averaged: &[Point2]) {
        if !self.is_enabled() {
            return;
        }
        let (solid, free) = Self::runs(local);
        self.log(
            e::LOCAL_SOLID,
            &LineStrips2D::new(solid)
                .with_colors([rgb(LOCAL_SOLID)])
                .with_radii([rerun::Radius::new_ui_points(1.0)])
                .with_draw_order(1.0),
        );
        self.log(
            e::LOCAL_FREE,
            &LineStrips2D::new(free)
                .with_colors([rgb(LOCAL_FREE)])
                .with_radii([rerun::Radius::new_ui_points(0.7)])
                .with_draw_order(1.0),
        );
        self.log(
            e::SCAN_RAW,
            &Points2D::new(raw.iter().copied().map(xy))
                .with_colors([rgb(RAW)])
                .with_radii([rerun::Radius::new_ui_points(1.0)])
                .with_draw_order(3.0),
        );
        self.log(
            e::SCAN_AVERAGED,
            &Points2D::new(averaged.iter().copied().map(xy))
                .with_colors([rgb(AVERAGED)])
                .with_radii([rerun::Radius::new_ui_points(1.5)])
                .with_draw_order(3.5),
        );
    }

    /// A robot's pose (disc of its radius, id as label) and heading; `true_pose` in sims.
    pub fn robot(&self, id: u16, pose: Pose2, radius_m: f64, true_pose: Option<Pose2>) {
        if !self.is_enabled() {
            return;
        }
        let colour = robot_colour(id);
        #[expect(clippy::cast_possible_truncation, reason = "Rerun takes f32 radii")]
        let radius = radius_m as f32;
        self.log(
            &e::robot(id, RobotPart::Pose),
            &Points2D::new([xy(pose.position)])
                .with_radii([radius])
                .with_colors([colour])
                .with_labels([format!("robot {id}")])
                .with_draw_order(5.0),
        );
        let dir = Point2::from_polar(radius_m * 1.6, pose.heading_rad);
        self.log(
            &e::robot(id, RobotPart::Heading),
            &Arrows2D::from_vectors([xy(dir)])
                .with_origins([xy(pose.position)])
                .with_colors([colour])
                .with_draw_order(5.5),
        );
        if let Some(t) = true_pose {
            self.log(
                &e::robot(id, RobotPart::TruePose),
                &Points2D::new([xy(t.position)])
                    .with_radii([rerun::Radius::new_ui_points(2.0)])
                    .with_colors([Color::from_rgb(0, 0, 0)])
                    .with_draw_order(6.0),
            );
        }
    }

    /// Where a robot drove.
    pub fn trail(&self, id: u16, trail: &[Point2]) {
        if !self.is_enabled() || trail.len() < 2 {
            return;
        }
        self.log(
            &e::robot(id, RobotPart::Trail),
            &LineStrips2D::new([trail.iter().copied().map(xy).collect::<Vec<_>>()])
                .with_colors([rgba(robot_rgb(id), 0.5)])
                .with_radii([rerun::Radius::new_ui_points(1.0)])
                .with_draw_order(4.0),
        );
    }

    /// A robot's current path and target.
    pub fn plan(&self, id: u16, path: &[Point2], target: Point2) {
        if !self.is_enabled() {
            return;
        }
        self.log(
            &e::robot(id, RobotPart::Path),
            &LineStrips2D::new([path.iter().copied().map(xy).collect::<Vec<_>>()])
                .with_colors([robot_colour(id)])
                .with_radii([rerun::Radius::new_ui_points(1.5)])
                .with_draw_order(4.5),
        );
        self.log(
            &e::robot(id, RobotPart::Target),
            &Points2D::new([xy(target)])
                .with_colors([robot_colour(id)])
                .with_radii([rerun::Radius::new_ui_points(5.0)])
                .with_labels([format!("target {id}")])
                .with_draw_order(4.6),
        );
    }

    /// The candidates of the last decision: gain (m²) as label, brighter = more.
    pub fn candidates(&self, candidates: &[(Point2, f64)]) {
        if !self.is_enabled() {
            return;
        }
        let best = candidates.iter().map(|c| c.1).fold(1e-9, f64::max);
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "colour channels of a gain clamped to [0, 1], scaled within [0, 255]"
        )]
        let colours = candidates.iter().map(|c| {
            let k = (c.1 / best).clamp(0.0, 1.0);
            Color::from_rgb(
                (60.0 + 195.0 * k) as u8,
                (60.0 + 100.0 * k) as u8,
                200 - (150.0 * k) as u8,
            )
        });
        self.log(
            e::CANDIDATES,
            &Points2D::new(candidates.iter().map(|c| xy(c.0)))
                .with_colors(colours)
                .with_radii([rerun::Radius::new_ui_points(3.0)])
                .with_labels(candidates.iter().map(|c| format!("{:.2} m²", c.1)))
                .with_show_labels(false)
                .with_draw_order(3.8),
        );
    }

    /// The reachable region of the last decision (its rings).
    pub fn reachable(&self, rings: &[Vec<Point2>]) {
        if !self.is_enabled() {
            return;
        }
        let strips: Vec<Vec<[f32; 2]>> = rings
            .iter()
            .map(|r| {
                let mut s: Vec<[f32; 2]> = r.iter().copied().map(xy).collect();
                if let Some(&f) = s.first() {
                    s.push(f);
                }
                s
            })
            .collect();
        self.log(
            e::REACHABLE,
            &LineStrips2D::new(strips)
                .with_colors([rgb(REACHABLE)])
                .with_radii([rerun::Radius::new_ui_points(0.8)])
                .with_draw_order(1.5),
        );
    }

    /// Paths planned to every candidate of the last decision (thin, robot colours).
    pub fn candidate_paths(&self, paths: &[(u16, Vec<Point2>)]) {
        if !self.is_enabled() {
            return;
        }
        let colours = paths.iter().map(|(r, _)| rgba(robot_rgb(*r), 0.35));
        self.log(
            e::CANDIDATE_PATHS,
            &LineStrips2D::new(
                paths.iter().map(|(_, p)| p.iter().copied().map(xy).collect::<Vec<_>>()),
            )
            .with_colors(colours)
            .with_radii([rerun::Radius::new_ui_points(0.5)])
            .with_draw_order(1.3),
        );
    }

    /// The RRT tree of the last decision, as edges.
    pub fn rrt_tree(&self, edges: &[(Point2, Point2)]) {
        if !self.is_enabled() {
            return;
        }
        self.log(
            e::RRT,
            &LineStrips2D::new(edges.iter().map(|(a, b)| vec![xy(*a), xy(*b)]))
                .with_colors([Color::from_rgb(170, 170, 170)])
                .with_radii([rerun::Radius::new_ui_points(0.5)])
                .with_draw_order(1.2),
        );
    }

    /// Marker poses as the camera reports them (one point per marker id).
    pub fn markers(&self, poses: &[(u16, Pose2)]) {
        if !self.is_enabled() {
            return;
        }
        self.log(
            e::MARKERS,
            &Points2D::new(poses.iter().map(|(_, p)| xy(p.position)))
                .with_colors([Color::from_rgb(250, 220, 0)])
                .with_radii([rerun::Radius::new_ui_points(2.0)])
                .with_labels(poses.iter().map(|(id, _)| format!("marker {id}")))
                .with_show_labels(false)
                .with_draw_order(6.5),
        );
    }

    /// The scalar plots (any may be skipped).
    pub fn plots(&self, coverage_pct: Option<f64>, free_edge_m: f64, scans: usize) {
        if !self.is_enabled() {
            return;
        }
        if let Some(c) = coverage_pct {
            self.log(e::PLOT_COVERAGE, &Scalars::single(c));
        }
        self.log(e::PLOT_FREE_EDGE, &Scalars::single(free_edge_m));
        self.log(e::PLOT_SCANS, &Scalars::single(scans as f64));
    }

    /// Decision time, ms.
    pub fn planning_ms(&self, ms: f64) {
        self.log(e::PLOT_PLANNING, &Scalars::single(ms));
    }

    /// A run event.
    pub fn event(&self, text: &str) {
        self.log(e::EVENTS, &TextLog::new(text));
    }

    /// Writes everything buffered (call before exit; a saved file is complete after it).
    pub fn flush(&self) {
        if let Some(rec) = &self.rec
            && let Err(err) = rec.flush_blocking()
        {
            self.failed(format!("flush: {err}"));
        }
    }
}

impl Drop for Viewer {
    fn drop(&mut self) {
        self.flush();
    }
}
