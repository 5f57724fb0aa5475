//! The planar frame poses are published in, and a marker's planar pose from its corners.
//!
//! ```text
//!                camera (tilted a few degrees)
//!                   ●──────▶ x_cam (image right)
//!                    \
//!                     \ optical axis (z_cam)
//!          Y (image    \
//!          up) ▲        \
//!              │         \
//!   marker ────┼──────────●───────────── marker plane (robots' marker height)
//!   plane      │        origin O: where the optical axis meets the plane
//!              └──────▶ X = x_cam projected into the plane
//!          Z = the plane's normal, towards the camera (up); heading θ from X, CCW
//! ```
//!
//! **Optical-axis frame** (the seed's): the origin `O` is where the camera's optical axis
//! meets the marker plane, `X` is the camera's x axis (image right) projected into the
//! plane, `Z` is the plane's normal towards the camera and `Y = Z × X` (image up). Seen
//! from above this is the usual map frame: X east, Y north, θ counter-clockwise.
//!
//! **Marker frame** (`--origin-marker`): the origin is a floor marker's centre, moved
//! along the normal into the marker plane, and `X` is that marker's own X axis projected
//! into the plane. A floor marker pins the map to the room, so moving the camera does not
//! move the map.
//!
//! A robot's pose comes from where the rays through its marker's four corners meet the
//! plane (not from the marker's own depth, the least precise part of a single square's
//! pose): the centre is the mean of the four points and the heading is the marker's X axis
//! (from its left edge to its right edge as printed) in the plane. On the right plane the
//! four points form a square of the marker's side; [`PlanarPose::side_ratio`] says how far
//! from that they are (a marker at another height, or a wrong detection).
//!
//! ```
//! use camera_tracker::{frame::PlanarFrame, plane::Plane};
//! use nalgebra::Vector3;
//! // A camera looking straight down at a plane 2 m below.
//! let plane = Plane::new(Vector3::new(0.0, 0.0, -1.0), Vector3::new(0.0, 0.0, 2.0)).unwrap();
//! let frame = PlanarFrame::optical_axis(&plane).unwrap();
//! // A 10 cm marker, 0.2 m to the image's right, its top edge towards the image top.
//! let l = 0.05;
//! let corner = |dx: f64, dy: f64| Vector3::new((0.2 + dx) / 2.0, dy / 2.0, 1.0);
//! let rays = [corner(-l, -l), corner(l, -l), corner(l, l), corner(-l, l)];
//! let pose = frame.marker_pose(&plane, &rays, 0.1).unwrap();
//! assert!((pose.x_m - 0.2).abs() < 1e-12 && pose.y_m.abs() < 1e-12);
//! assert!(pose.heading_rad.abs() < 1e-12);
//! assert!((pose.side_ratio - 1.0).abs() < 1e-12);
//! ```

use crate::plane::Plane;
use nalgebra::{Unit, Vector3};

/// Axes of the planar frame, in camera coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarFrame {
    /// Origin, in the plane, metres.
    pub origin: Vector3<f64>,
    /// X axis, in the plane.
    pub x_axis: Unit<Vector3<f64>>,
    /// Y axis, in the plane (`normal × x_axis`).
    pub y_axis: Unit<Vector3<f64>>,
    /// Z axis: the plane's normal, towards the camera.
    pub normal: Unit<Vector3<f64>>,
}

/// A marker's pose in the planar frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanarPose {
    /// Metres along X.
    pub x_m: f64,
    /// Metres along Y.
    pub y_m: f64,
    /// Heading of the marker's X axis from the frame's X, counter-clockwise, in (−π, π].
    pub heading_rad: f64,
    /// Mean side of the corners' square in the plane over the marker's side (1 on the
    /// right plane).
    pub side_ratio: f64,
    /// Distance from the camera's centre to the marker's centre, metres.
    pub range_m: f64,
}

impl PlanarFrame {
    /// The frame at the origin `origin` with X along `x_direction`, both moved into
    /// `plane`; `None` when `x_direction` is (nearly) the normal.
    pub fn new(plane: &Plane, origin: Vector3<f64>, x_direction: Vector3<f64>) -> Option<Self> {
        let n = plane.normal;
        let x_in_plane = x_direction - n.into_inner() * n.dot(&x_direction);
        let x_axis = Unit::try_new(x_in_plane, 1e-9)?;
        let y_axis = Unit::new_normalize(n.cross(&x_axis));
        Some(Self { origin: plane.project(&origin), x_axis, y_axis, normal: n })
    }

    /// The seed's frame: origin where the optical axis meets `plane`, X the camera's x axis
    /// in the plane. `None` when the optical axis misses the plane.
    pub fn optical_axis(plane: &Plane) -> Option<Self> {
        let origin = plane.intersect_ray(&Vector3::z())?;
        Self::new(plane, origin, Vector3::x())
    }

    /// A point in camera coordinates, in this frame's X and Y (metres).
    pub fn coordinates(&self, p: &Vector3<f64>) -> (f64, f64) {
        let d = p - self.origin;
        (d.dot(&self.x_axis), d.dot(&self.y_axis))
    }

    /// The heading of a direction in camera coordinates, from X counter-clockwise.
    pub fn heading(&self, direction: &Vector3<f64>) -> f64 {
        direction.dot(&self.y_axis).atan2(direction.dot(&self.x_axis))
    }

    /// A marker's planar pose from the camera rays through its corners (OpenCV's order:
    /// top-left, top-right, bottom-right, bottom-left of the marker as printed), in
    /// `plane`, for a marker of side `side_m`. `None` when a ray misses the plane or the
    /// corners are seen mirrored (which no real marker is).
    pub fn marker_pose(
        &self,
        plane: &Plane,
        corner_rays: &[Vector3<f64>; 4],
        side_m: f64,
    ) -> Option<PlanarPose> {
        let mut corners = [Vector3::zeros(); 4];
        for (corner, ray) in corners.iter_mut().zip(corner_rays) {
            *corner = plane.intersect_ray(ray)?;
        }
        let [top_left, top_right, bottom_right, bottom_left] = corners;
        let center = corners.iter().sum::<Vector3<f64>>() / 4.0;
        let x_dir = (top_right + bottom_right) - (top_left + bottom_left);
        let y_dir = (top_left + top_right) - (bottom_left + bottom_right);
        // Printed markers are right-handed about the normal towards the camera.
        if x_dir.cross(&y_dir).dot(&self.normal) <= 0.0 {
            return None;
        }
        // Both axes vote for the heading (Y turned back by 90° about the normal).
        let x_from_y = y_dir.cross(&self.normal);
        let heading_rad = self.heading(&(x_dir.normalize() + x_from_y.normalize()));
        let sides = [
            (top_right - top_left).norm(),
            (bottom_right - top_right).norm(),
            (bottom_left - bottom_right).norm(),
            (top_left - bottom_left).norm(),
        ];
        let side_ratio = sides.iter().sum::<f64>() / 4.0 / side_m;
        let (x_m, y_m) = self.coordinates(&center);
        Some(PlanarPose { x_m, y_m, heading_rad, side_ratio, range_m: center.norm() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    /// A camera tilted `tilt_deg` about its x axis, `height_m` above the marker plane:
    /// the plane in camera coordinates.
    fn tilted_plane(tilt_deg: f64, height_m: f64) -> Plane {
        let r = Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_deg.to_radians());
        Plane::new(r * Vector3::new(0.0, 0.0, -1.0), r * Vector3::new(0.0, 0.0, height_m)).unwrap()
    }

    /// Rays through the corners of a square of side `side` centred at planar (x, y) with
    /// heading `heading`.
    fn corner_rays(
        frame: &PlanarFrame,
        x: f64,
        y: f64,
        heading: f64,
        side: f64,
    ) -> [Vector3<f64>; 4] {
        let (ex, ey) = (frame.x_axis.into_inner(), frame.y_axis.into_inner());
        let (c, s) = (heading.cos(), heading.sin());
        let mx = ex * c + ey * s;
        let my = ey * c - ex * s;
        let at = |u: f64, v: f64| frame.origin + ex * x + ey * y + (mx * u + my * v) * (side / 2.0);
        [at(-1.0, 1.0), at(1.0, 1.0), at(1.0, -1.0), at(-1.0, -1.0)]
    }

    #[test]
    fn the_optical_axis_frame_is_right_handed_with_z_towards_the_camera() {
        let plane = tilted_plane(8.0, 1.5);
        let f = PlanarFrame::optical_axis(&plane).unwrap();
        assert!(f.x_axis.cross(&f.y_axis).dot(&f.normal) > 0.999_999);
        assert!(f.normal.z < 0.0, "Z points back up to the camera");
        assert!(f.y_axis.y < 0.0, "Y is image up (camera y is image down)");
        assert!(plane.signed_distance_m(&f.origin).abs() < 1e-12);
        // The origin is on the optical axis.
        assert!(f.origin.x.abs() < 1e-12 && f.origin.y.abs() < 1e-12);
    }

    #[test]
    fn poses_come_back_exactly_on_a_tilted_plane() {
        let plane = tilted_plane(9.0, 1.8);
        let f = PlanarFrame::optical_axis(&plane).unwrap();
        for (x, y, h) in [(0.0, 0.0, 0.0), (0.7, -0.4, 2.5), (-1.1, 0.9, -1.2), (0.3, 0.2, 3.1)] {
            let pose = f.marker_pose(&plane, &corner_rays(&f, x, y, h, 0.12), 0.12).unwrap();
            assert!((pose.x_m - x).abs() < 1e-9 && (pose.y_m - y).abs() < 1e-9, "{pose:?}");
            let dh = (pose.heading_rad - h + std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(dh.abs() < 1e-9, "{pose:?} vs {h}");
            assert!((pose.side_ratio - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn a_marker_off_the_plane_shows_in_its_side_ratio() {
        let plane = tilted_plane(5.0, 1.5);
        let f = PlanarFrame::optical_axis(&plane).unwrap();
        // The same rays read on a plane 0.3 m nearer: the square shrinks by 1.2/1.5.
        let nearer = tilted_plane(5.0, 1.2);
        let pose = f.marker_pose(&nearer, &corner_rays(&f, 0.2, 0.1, 0.0, 0.1), 0.1).unwrap();
        assert!((pose.side_ratio - 0.8).abs() < 1e-6, "{pose:?}");
    }

    #[test]
    fn mirrored_corners_and_rays_that_miss_are_refused() {
        let plane = tilted_plane(5.0, 1.5);
        let f = PlanarFrame::optical_axis(&plane).unwrap();
        let mut rays = corner_rays(&f, 0.0, 0.0, 0.0, 0.1);
        rays.swap(0, 1);
        rays.swap(2, 3);
        assert!(f.marker_pose(&plane, &rays, 0.1).is_none());
        let mut behind = corner_rays(&f, 0.0, 0.0, 0.0, 0.1);
        behind[2] = -behind[2];
        assert!(f.marker_pose(&plane, &behind, 0.1).is_none());
    }

    #[test]
    fn a_marker_frame_puts_the_origin_and_x_axis_on_the_marker() {
        let plane = tilted_plane(7.0, 1.5);
        let optical = PlanarFrame::optical_axis(&plane).unwrap();
        // A floor marker at planar (0.5, 0.2) turned 30°, 0.1 m below the marker plane.
        let (x0, y0, h0) = (0.5, 0.2, 30f64.to_radians());
        let below =
            optical.origin + optical.x_axis.into_inner() * x0 + optical.y_axis.into_inner() * y0
                - plane.normal.into_inner() * 0.1;
        let x_dir = optical.x_axis.into_inner() * h0.cos() + optical.y_axis.into_inner() * h0.sin();
        let f = PlanarFrame::new(&plane, below, x_dir).unwrap();
        // A robot 1 m ahead of the floor marker along its X axis, facing the same way.
        let pose = optical.marker_pose(
            &plane,
            &corner_rays(&optical, x0 + h0.cos(), y0 + h0.sin(), h0, 0.1),
            0.1,
        );
        let pose_in_marker = f
            .marker_pose(&plane, &corner_rays(&optical, x0 + h0.cos(), y0 + h0.sin(), h0, 0.1), 0.1)
            .unwrap();
        assert!(pose.is_some());
        assert!((pose_in_marker.x_m - 1.0).abs() < 1e-9 && pose_in_marker.y_m.abs() < 1e-9);
        assert!(pose_in_marker.heading_rad.abs() < 1e-9);
        assert!(PlanarFrame::new(&plane, below, plane.normal.into_inner()).is_none());
    }
}
