//! From one frame's marker detections to robot poses in the planar frame: the tracker's
//! decisions, without OpenCV, a clock or I/O.
//!
//! Per frame, in order:
//! 1. a detection whose corners reproject worse than `max_reprojection_px` is dropped;
//! 2. a marker that is neither a robot's (the config's `[robots]`) nor the origin marker is
//!    dropped, and reported the first time it is seen;
//! 3. the marker plane is updated from the robots' markers (or is the configured one);
//! 4. the frame is the optical-axis frame, or the origin marker's (its recent sightings
//!    averaged; until it has been seen nothing is published);
//! 5. each robot marker's pose comes from its corner rays in the plane
//!    ([`PlanarFrame::marker_pose`]); one whose square in the plane is off by more than
//!    `max_side_error`, or whose own 3-D centre lies more than `max_plane_offset_m` from
//!    the plane, is dropped (it is not at the robots' height, or not a marker).
//!
//! The covariance is a pinhole estimate: a corner error of `σ_px` pixels (the detection's
//! reprojection error, at least [`MIN_CORNER_SIGMA_PX`]) at range `r`, on a plane seen at
//! incidence `i`, is `σ = σ_px · r / (f cos i)` metres in the plane. The centre is the mean
//! of four corners (`σ / 2` per axis); the heading is the difference of two edge midpoints
//! `L` apart (`σ / L`), voted by both axes (`σ / (L √2)`). It leaves out the plane's own
//! scale error, which all markers share (the test checks it is not overconfident against
//! the spread of repeated noisy frames).

use crate::config::{PlaneMode, TrackerConfig};
use crate::frame::{PlanarFrame, PlanarPose};
use crate::plane::{Plane, PlaneEstimator, PlaneSample};
use nalgebra::Vector3;
use std::collections::{BTreeMap, BTreeSet, VecDeque};

/// Corner noise assumed even when a detection reprojects perfectly, pixels.
pub const MIN_CORNER_SIGMA_PX: f64 = 0.25;
/// Sightings of the origin marker averaged into the frame.
pub const ORIGIN_SIGHTINGS: usize = 30;

/// One marker as the detector saw it (camera coordinates: x image right, y image down,
/// z along the optical axis).
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Marker id in its dictionary.
    pub marker: u16,
    /// Corners in pixels, OpenCV's order (top-left, top-right, bottom-right, bottom-left).
    pub corners_px: [[f64; 2]; 4],
    /// Undistorted camera rays through the corners (`(x, y, 1)`).
    pub corner_rays: [Vector3<f64>; 4],
    /// The marker's centre from its own 3-D pose, metres.
    pub center: Vector3<f64>,
    /// The marker's X axis from its own 3-D pose.
    pub x_axis: Vector3<f64>,
    /// The marker's normal (Z axis) from its own 3-D pose.
    pub normal: Vector3<f64>,
    /// RMS distance between the corners and their reprojection, pixels.
    pub reprojection_px: f64,
}

/// Where the frame's origin is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Origin {
    /// Where the optical axis meets the plane (the seed's frame).
    OpticalAxis,
    /// On this floor marker.
    Marker(u16),
}

/// Why a detection did not become a pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Dropped {
    /// Not one of the fleet's markers.
    UnknownMarker,
    /// Reprojection error over the limit.
    Reprojection,
    /// Its square in the plane has the wrong size.
    OffPlane,
    /// No plane or frame yet (the origin marker not seen, or rays missing the plane).
    NoFrame,
    /// Corners seen mirrored or missing the plane.
    Geometry,
}

impl Dropped {
    /// Name for logs and counters.
    pub fn name(self) -> &'static str {
        match self {
            Self::UnknownMarker => "unknown_marker",
            Self::Reprojection => "reprojection",
            Self::OffPlane => "off_plane",
            Self::NoFrame => "no_frame",
            Self::Geometry => "geometry",
        }
    }
}

/// A robot's pose from one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackedMarker {
    /// The marker.
    pub marker: u16,
    /// The robot wearing it.
    pub robot: u16,
    /// Pose in the planar frame.
    pub pose: PlanarPose,
    /// Reprojection error of the detection, pixels.
    pub reprojection_px: f64,
    /// Upper triangle of the (x, y, θ) covariance: xx, xy, xθ, yy, yθ, θθ.
    pub covariance: [f64; 6],
}

/// What one frame gave.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FrameOutcome {
    /// Robot poses.
    pub tracked: Vec<TrackedMarker>,
    /// Detections that were dropped, and why.
    pub dropped: Vec<(u16, Dropped)>,
    /// Markers not of the fleet seen for the first time (report each once).
    pub new_unknown: Vec<u16>,
}

/// Where the plane comes from.
#[derive(Debug, Clone)]
enum PlaneSource {
    Fit(PlaneEstimator),
    Fixed(Plane),
}

/// The tracker's state across frames.
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackerConfig,
    origin: Origin,
    plane: PlaneSource,
    origin_sightings: VecDeque<(Vector3<f64>, Vector3<f64>)>,
    unknown_seen: BTreeSet<u16>,
    dropped: BTreeMap<Dropped, u64>,
    focal_px: f64,
}

impl Tracker {
    /// A tracker for a camera of mean focal length `focal_px`.
    pub fn new(cfg: TrackerConfig, origin: Origin, focal_px: f64) -> Self {
        let p = &cfg.plane;
        let plane = match p.mode {
            PlaneMode::Fit => PlaneSource::Fit(PlaneEstimator::new(p.window, p.min_spread_m)),
            PlaneMode::Fixed => {
                let n = Vector3::from(p.normal_camera).normalize();
                // The plane's point on its normal through the camera, `distance_m` away.
                let n_towards_floor = if n.z < 0.0 { -n } else { n };
                match Plane::new(n, n_towards_floor * p.distance_m) {
                    Some(plane) => PlaneSource::Fixed(plane),
                    None => PlaneSource::Fit(PlaneEstimator::new(p.window, p.min_spread_m)),
                }
            }
        };
        Self {
            cfg,
            origin,
            plane,
            origin_sightings: VecDeque::with_capacity(ORIGIN_SIGHTINGS),
            unknown_seen: BTreeSet::new(),
            dropped: BTreeMap::new(),
            focal_px,
        }
    }

    /// Drops so far, by reason.
    pub fn dropped(&self) -> &BTreeMap<Dropped, u64> {
        &self.dropped
    }

    /// The current marker plane.
    pub fn plane(&self) -> Option<Plane> {
        match &self.plane {
            PlaneSource::Fit(est) => est.plane(),
            PlaneSource::Fixed(p) => Some(*p),
        }
    }

    /// The current planar frame.
    pub fn frame(&self) -> Option<PlanarFrame> {
        let plane = self.plane()?;
        match self.origin {
            Origin::OpticalAxis => PlanarFrame::optical_axis(&plane),
            Origin::Marker(_) => {
                #[expect(clippy::cast_precision_loss, reason = "at most ORIGIN_SIGHTINGS")]
                let n = self.origin_sightings.len() as f64;
                if self.origin_sightings.is_empty() {
                    return None;
                }
                let (center, x) = self
                    .origin_sightings
                    .iter()
                    .fold((Vector3::zeros(), Vector3::zeros()), |(c, x), (ci, xi)| {
                        (c + ci, x + xi)
                    });
                PlanarFrame::new(&plane, center / n, x / n)
            }
        }
    }

    /// One frame's detections.
    pub fn process(&mut self, detections: &[Detection]) -> FrameOutcome {
        let mut out = FrameOutcome::default();
        let origin_marker = match self.origin {
            Origin::Marker(id) => Some(id),
            Origin::OpticalAxis => None,
        };
        let mut robots = Vec::new();
        let mut origin_seen = Vec::new();
        for d in detections {
            let within = d.reprojection_px <= self.cfg.markers.max_reprojection_px;
            if !within {
                out.dropped.push((d.marker, Dropped::Reprojection));
            } else if Some(d.marker) == origin_marker {
                origin_seen.push(d);
            } else if let Some(robot) = self.cfg.robot_of(d.marker) {
                if let PlaneSource::Fit(est) = &mut self.plane {
                    est.add(PlaneSample { center: d.center, normal: d.normal });
                }
                robots.push((d, robot));
            } else {
                if self.unknown_seen.insert(d.marker) {
                    out.new_unknown.push(d.marker);
                }
                out.dropped.push((d.marker, Dropped::UnknownMarker));
            }
        }
        if let (Some(plane), Some(d)) = (self.plane(), origin_seen.first()) {
            self.add_origin_sighting(&plane, d);
        }
        let (plane, frame) = match (self.plane(), self.frame()) {
            (Some(p), Some(f)) => (p, f),
            _ => {
                out.dropped.extend(robots.iter().map(|(d, _)| (d.marker, Dropped::NoFrame)));
                self.count(&out.dropped);
                return out;
            }
        };
        let side_m = self.cfg.markers.length_m;
        for (d, robot) in robots {
            let Some(pose) = frame.marker_pose(&plane, &d.corner_rays, side_m) else {
                out.dropped.push((d.marker, Dropped::Geometry));
                continue;
            };
            let off_plane_m = plane.signed_distance_m(&d.center).abs();
            let near_plane = off_plane_m <= self.cfg.markers.max_plane_offset_m;
            if (pose.side_ratio - 1.0).abs() > self.cfg.markers.max_side_error || !near_plane {
                out.dropped.push((d.marker, Dropped::OffPlane));
                continue;
            }
            out.tracked.push(TrackedMarker {
                marker: d.marker,
                robot,
                pose,
                reprojection_px: d.reprojection_px,
                covariance: self.covariance(&plane, d, &pose),
            });
        }
        self.count(&out.dropped);
        out
    }

    /// The origin marker's centre and X axis in the marker plane, from its corner rays:
    /// they meet the marker plane in a square `side_ratio` times its printed side, so the
    /// floor marker itself lies on the parallel plane `1 / side_ratio` times as far from
    /// the camera; its centre there, moved along the normal into the marker plane, is
    /// the origin (no use of the marker's own depth estimate).
    fn add_origin_sighting(&mut self, plane: &Plane, d: &Detection) {
        let Some(frame) = PlanarFrame::optical_axis(plane) else { return };
        let Some(pose) = frame.marker_pose(plane, &d.corner_rays, self.cfg.markers.origin_side_m())
        else {
            return;
        };
        if !(pose.side_ratio.is_finite() && pose.side_ratio > 0.1) {
            return;
        }
        let on_plane = frame.origin
            + frame.x_axis.into_inner() * pose.x_m
            + frame.y_axis.into_inner() * pose.y_m;
        let center = plane.project(&(on_plane / pose.side_ratio));
        let x_axis = frame.x_axis.into_inner() * pose.heading_rad.cos()
            + frame.y_axis.into_inner() * pose.heading_rad.sin();
        if self.origin_sightings.len() == ORIGIN_SIGHTINGS {
            self.origin_sightings.pop_front();
        }
        self.origin_sightings.push_back((center, x_axis));
    }

    /// The pinhole covariance of one pose (see the module documentation).
    fn covariance(&self, plane: &Plane, d: &Detection, pose: &PlanarPose) -> [f64; 6] {
        let ray = d.center.normalize();
        // A plane seen obliquely stretches a pixel's footprint by 1 / cos(incidence).
        let cos_incidence = plane.normal.dot(&ray).abs().max(0.2);
        let corner_m = d.reprojection_px.max(MIN_CORNER_SIGMA_PX) * pose.range_m
            / self.focal_px
            / cos_incidence;
        let center_m = corner_m / 2.0;
        let heading_rad = corner_m / (self.cfg.markers.length_m * std::f64::consts::SQRT_2);
        let (xx, hh) = (center_m * center_m, heading_rad * heading_rad);
        [xx, 0.0, 0.0, xx, 0.0, hh]
    }

    /// Times the plane fit started over (the camera was moved).
    pub fn plane_resets(&self) -> u64 {
        match &self.plane {
            PlaneSource::Fit(est) => est.resets(),
            PlaneSource::Fixed(_) => 0,
        }
    }

    fn count(&mut self, dropped: &[(u16, Dropped)]) {
        for (_, why) in dropped {
            *self.dropped.entry(*why).or_default() += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// Camera 1.5 m above the plane, tilted 6° about x.
    fn setup() -> (Plane, PlanarFrame, Rotation3<f64>) {
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), 6f64.to_radians());
        let plane =
            Plane::new(r * Vector3::new(0.0, 0.0, -1.0), r * Vector3::new(0.0, 0.0, 1.5)).unwrap();
        (plane, PlanarFrame::optical_axis(&plane).unwrap(), r)
    }

    /// A perfect detection of a marker of side `side` at planar (x, y, heading), `lift`
    /// metres above the plane.
    fn detection(marker: u16, x: f64, y: f64, h: f64, side: f64, lift: f64) -> Detection {
        let (plane, f, _) = setup();
        let (ex, ey, n) = (f.x_axis.into_inner(), f.y_axis.into_inner(), plane.normal.into_inner());
        let mx = ex * h.cos() + ey * h.sin();
        let my = ey * h.cos() - ex * h.sin();
        let center = f.origin + ex * x + ey * y + n * lift;
        let at = |u: f64, v: f64| center + (mx * u + my * v) * (side / 2.0);
        let corners = [at(-1.0, 1.0), at(1.0, 1.0), at(1.0, -1.0), at(-1.0, -1.0)];
        Detection {
            marker,
            corners_px: corners.map(|c| [c.x / c.z * 900.0, c.y / c.z * 900.0]),
            corner_rays: corners.map(|c| c / c.z),
            center,
            x_axis: mx,
            normal: n,
            reprojection_px: 0.3,
        }
    }

    fn spread(markers: &[u16]) -> Vec<Detection> {
        markers
            .iter()
            .enumerate()
            .map(|(i, &m)| {
                let i = f64::from(u32::try_from(i).unwrap());
                detection(m, (i * 0.9).sin() * 0.6, (i * 1.7).cos() * 0.4, i * 0.5, 0.1, 0.0)
            })
            .collect()
    }

    #[test]
    fn robot_markers_become_poses_with_a_pinhole_covariance() {
        let mut t = Tracker::new(TrackerConfig::default(), Origin::OpticalAxis, 900.0);
        let out = t.process(&spread(&[0, 1, 2, 3]));
        assert_eq!(out.tracked.len(), 4, "{out:?}");
        assert!(out.dropped.is_empty());
        let first = out.tracked[0];
        assert!(first.pose.x_m.abs() < 1e-9 && (first.pose.y_m - 0.4).abs() < 1e-9, "{first:?}");
        // Symmetric in x and y, no cross terms, and growing the way a pixel's footprint does:
        // with the corner error, and with the distance and obliquity of the view.
        let c = first.covariance;
        assert!(c[0] > 0.0 && (c[0] - c[3]).abs() < 1e-18 && c[1] == 0.0 && c[5] > 0.0);
        let mut worse = spread(&[0]);
        worse[0].reprojection_px = 0.6;
        let doubled = t.process(&worse).tracked[0].covariance;
        assert!((doubled[0] / c[0] - 4.0).abs() < 1e-9, "σ doubles with the corner error");
        let centre = t.process(&[detection(0, 0.0, 0.0, 0.0, 0.1, 0.0)]).tracked[0].covariance;
        let edge = t.process(&[detection(0, 0.9, 0.0, 0.0, 0.1, 0.0)]).tracked[0].covariance;
        assert!(edge[0] > 1.3 * centre[0], "{edge:?} vs {centre:?}");
        // Below the floor of corner noise a perfect detection is not trusted more.
        let mut perfect = spread(&[0]);
        perfect[0].reprojection_px = 0.0;
        assert!(
            (t.process(&perfect).tracked[0].covariance[0] - c[0] * (0.25f64 / 0.3).powi(2)).abs()
                < 1e-15
        );
    }

    #[test]
    fn strangers_are_reported_once_and_bad_detections_are_counted() {
        let cfg = TrackerConfig::from_toml("[robots]\n0 = 0\n1 = 1\n2 = 2\n").unwrap();
        let mut t = Tracker::new(cfg, Origin::OpticalAxis, 900.0);
        let mut dets = spread(&[0, 1, 2, 9]);
        dets[1].reprojection_px = 12.0;
        dets.push(detection(2, 0.3, 0.3, 0.0, 0.1, 0.25)); // 25 cm above the robots' plane
        let out = t.process(&dets);
        assert_eq!(out.new_unknown, vec![9]);
        assert_eq!(out.tracked.iter().map(|m| m.marker).collect::<Vec<_>>(), vec![0, 2]);
        let why: Vec<_> = out.dropped.iter().map(|d| d.1).collect();
        assert_eq!(why, vec![Dropped::Reprojection, Dropped::UnknownMarker, Dropped::OffPlane]);
        let again = t.process(&spread(&[9]));
        assert!(again.new_unknown.is_empty(), "reported once");
        assert_eq!(t.dropped()[&Dropped::UnknownMarker], 2);
        // A NaN reprojection error is not "small".
        let mut nan = spread(&[0]);
        nan[0].reprojection_px = f64::NAN;
        assert_eq!(t.process(&nan).dropped, vec![(0, Dropped::Reprojection)]);
    }

    #[test]
    fn an_origin_marker_pins_the_frame_and_nothing_is_published_before_it() {
        let cfg = TrackerConfig::from_toml("[markers]\norigin_length_m = 0.15\n").unwrap();
        let mut t = Tracker::new(cfg, Origin::Marker(40), 900.0);
        let robots = spread(&[0, 1, 2]);
        let before = t.process(&robots);
        assert!(before.tracked.is_empty());
        assert_eq!(before.dropped.len(), 3);
        assert!(before.dropped.iter().all(|d| d.1 == Dropped::NoFrame));
        // A floor marker 0.1 m below the robots' plane, at planar (0.2, -0.1), turned 90°.
        let floor = detection(40, 0.2, -0.1, std::f64::consts::FRAC_PI_2, 0.15, -0.1);
        let mut dets = vec![floor];
        // A robot 0.5 m along the floor marker's X axis (planar +Y), facing planar +X.
        dets.push(detection(0, 0.2, 0.4, 0.0, 0.1, 0.0));
        let out = t.process(&dets);
        assert_eq!(out.tracked.len(), 1, "{out:?}");
        let p = out.tracked[0].pose;
        assert!((p.x_m - 0.5).abs() < 1e-9 && p.y_m.abs() < 1e-9, "{p:?}");
        assert!((p.heading_rad + std::f64::consts::FRAC_PI_2).abs() < 1e-9, "{p:?}");
    }

    #[test]
    fn a_fixed_plane_is_used_as_configured() {
        let cfg =
            TrackerConfig::from_toml("[plane]\nmode = \"fixed\"\ndistance_m = 2.0\n").unwrap();
        let t = Tracker::new(cfg, Origin::OpticalAxis, 900.0);
        let plane = t.plane().unwrap();
        assert!((plane.distance_m() - 2.0).abs() < 1e-12);
        assert!(plane.normal.z < 0.0);
    }
}
