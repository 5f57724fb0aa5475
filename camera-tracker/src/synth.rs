//! Synthetic camera frames with a known truth: markers (or a chessboard) drawn by OpenCV
//! and warped into the image of a pinhole camera at a known pose, then blurred and
//! noised. The tests, `camera-tracker synth` and `camera-tracker bench` use it.
//!
//! The world frame is the floor: X, Y on it, Z up. A ceiling camera's pose is a rotation
//! `R` (world → camera) and its centre `C`: a world point `P` is `R (P − C)` in camera
//! coordinates. Frames are rendered at twice the resolution and averaged down (anti-aliased
//! edges, as a real lens gives), blurred with a Gaussian of `blur_px`, and given Gaussian
//! noise of `noise_px` grey levels from a seeded generator (same seed, same frame).

use crate::calibration::Intrinsics;
use crate::plane::Plane;
use crate::vision::{MarkerDictionary, VisionError, marker_image};
use nalgebra::{Rotation3, Vector3};
use opencv::core::{self, Mat, Point2f, Scalar, Size, Vector};
use opencv::imgproc;
use opencv::prelude::*;
use rand::{Rng, SeedableRng, rngs::StdRng};

/// A camera's pose above the floor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// World → camera rotation.
    pub rotation: Rotation3<f64>,
    /// Camera centre in the world, metres.
    pub center: Vector3<f64>,
}

impl CameraPose {
    /// A camera at `(x, y, height_m)` looking down, image top towards world +Y, then
    /// tilted `tilt_x_deg` about its own x axis, `tilt_y_deg` about its own y axis and
    /// turned `yaw_deg` about its optical axis.
    pub fn ceiling(
        x: f64,
        y: f64,
        height_m: f64,
        tilt_x_deg: f64,
        tilt_y_deg: f64,
        yaw_deg: f64,
    ) -> Self {
        // Looking straight down: camera x = world X, camera y = −world Y, camera z = −world Z.
        let down = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ));
        let tilt = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::y_axis(), tilt_y_deg.to_radians())
            * Rotation3::from_axis_angle(&Vector3::x_axis(), tilt_x_deg.to_radians());
        Self { rotation: tilt * down, center: Vector3::new(x, y, height_m) }
    }

    /// A world point in camera coordinates.
    pub fn to_camera(&self, world: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (world - self.center)
    }

    /// The horizontal plane at height `z_m`, in camera coordinates.
    pub fn plane_in_camera(&self, z_m: f64) -> Option<Plane> {
        Plane::new(
            self.rotation * Vector3::z(),
            self.to_camera(&Vector3::new(self.center.x, self.center.y, z_m)),
        )
    }
}

/// Where a placed marker is in the optical-axis frame of its own (horizontal) plane: the
/// pose `track` should report for it, `(x_m, y_m, heading_rad)`; `None` when the camera
/// does not look at that plane.
pub fn planar_truth(camera: &CameraPose, m: &PlacedMarker) -> Option<(f64, f64, f64)> {
    let plane = camera.plane_in_camera(m.z_m)?;
    let frame = crate::frame::PlanarFrame::optical_axis(&plane)?;
    let (x, y) = frame.coordinates(&camera.to_camera(&Vector3::new(m.x_m, m.y_m, m.z_m)));
    let heading = camera.rotation * Vector3::new(m.heading_rad.cos(), m.heading_rad.sin(), 0.0);
    Some((x, y, frame.heading(&heading)))
}

/// A marker lying flat at a known pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedMarker {
    /// Marker id.
    pub id: u16,
    /// World X of its centre, metres.
    pub x_m: f64,
    /// World Y of its centre, metres.
    pub y_m: f64,
    /// Height of the marker above the floor, metres.
    pub z_m: f64,
    /// Heading of its X axis from world X, counter-clockwise, radians.
    pub heading_rad: f64,
}

/// What to draw.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Where it is.
    pub camera: CameraPose,
    /// Markers.
    pub markers: Vec<PlacedMarker>,
    /// Side of every marker's black square, metres.
    pub marker_length_m: f64,
    /// Floor grey level.
    pub floor_grey: f64,
    /// Gaussian blur, pixels (0 = none).
    pub blur_px: f64,
    /// Gaussian noise, grey levels (0 = none).
    pub noise_px: f64,
    /// The camera's encoding exponent: light is drawn and blurred linearly, then written
    /// as grey `255 (light / 255)^(1 / gamma)` (2.2: a webcam; 1.0: linear).
    pub gamma: f64,
    /// Grey rectangles drawn over the image, pixels (x, y, width, height): occlusions.
    pub occluders: Vec<[i32; 4]>,
}

const SUPERSAMPLE: f64 = 2.0;

/// The camera matrix for the supersampled canvas (pixel centres stay pixel centres).
fn supersampled(k: &Intrinsics) -> [f64; 4] {
    let s = SUPERSAMPLE;
    let m = &k.camera_matrix;
    [m[0] * s, m[4] * s, m[2] * s + (s - 1.0) / 2.0, m[5] * s + (s - 1.0) / 2.0]
}

fn project(k: [f64; 4], p: &Vector3<f64>) -> Option<Point2f> {
    if p.z <= 1e-6 {
        return None;
    }
    #[expect(clippy::cast_possible_truncation, reason = "pixel coordinates")]
    Some(Point2f::new((k[0] * p.x / p.z + k[2]) as f32, (k[1] * p.y / p.z + k[3]) as f32))
}

/// Warps `source` (its pixel-area corners at the four camera-frame points) onto `canvas`.
fn paint(
    canvas: &mut Mat,
    source: &Mat,
    corners_camera: [Vector3<f64>; 4],
    k: [f64; 4],
) -> Result<(), VisionError> {
    let ctx = |source| VisionError::OpenCv { context: "render", source };
    let mut dst = Vector::<Point2f>::new();
    for c in &corners_camera {
        match project(k, c) {
            Some(p) => dst.push(p),
            None => return Ok(()),
        }
    }
    #[expect(clippy::cast_precision_loss, reason = "image sides")]
    let (w, h) = (source.cols() as f32, source.rows() as f32);
    let src = Vector::<Point2f>::from_iter([
        Point2f::new(-0.5, -0.5),
        Point2f::new(w - 0.5, -0.5),
        Point2f::new(w - 0.5, h - 0.5),
        Point2f::new(-0.5, h - 0.5),
    ]);
    let homography =
        imgproc::get_perspective_transform(&src, &dst, core::DECOMP_LU).map_err(ctx)?;
    let size = canvas.size().map_err(ctx)?;
    let mut target = canvas.try_clone().map_err(ctx)?;
    imgproc::warp_perspective(
        source,
        &mut target,
        &homography,
        size,
        imgproc::INTER_LINEAR,
        core::BORDER_TRANSPARENT,
        Scalar::default(),
    )
    .map_err(ctx)?;
    *canvas = target;
    Ok(())
}

/// Supersampled blank canvas → final frame: averaged down, blurred, noised.
/// How a rendered frame is finished.
#[derive(Debug, Clone, Copy)]
struct Finish {
    blur_px: f64,
    noise_px: f64,
    gamma: f64,
    seed: u64,
}

fn finish(
    canvas: &Mat,
    k: &Intrinsics,
    look: Finish,
    occluders: &[[i32; 4]],
) -> Result<Mat, VisionError> {
    let Finish { blur_px, noise_px, gamma, seed } = look;
    let ctx = |source| VisionError::OpenCv { context: "render", source };
    let size = Size::new(
        i32::try_from(k.image_width).unwrap_or(1),
        i32::try_from(k.image_height).unwrap_or(1),
    );
    let mut small = Mat::default();
    imgproc::resize(canvas, &mut small, size, 0.0, 0.0, imgproc::INTER_AREA).map_err(ctx)?;
    for r in occluders {
        imgproc::rectangle(
            &mut small,
            core::Rect::new(r[0], r[1], r[2], r[3]),
            Scalar::all(110.0),
            -1,
            imgproc::LINE_8,
            0,
        )
        .map_err(ctx)?;
    }
    let mut out = Mat::default();
    if blur_px > 0.0 {
        imgproc::gaussian_blur(
            &small,
            &mut out,
            Size::new(0, 0),
            blur_px,
            blur_px,
            core::BORDER_REPLICATE,
        )
        .map_err(ctx)?;
    } else {
        out = small;
    }
    if (gamma - 1.0).abs() > 1e-9 {
        let table: Vec<u8> = (0..=255u8)
            .map(|v| {
                #[expect(
                    clippy::cast_possible_truncation,
                    clippy::cast_sign_loss,
                    reason = "0..=255"
                )]
                let g = (255.0 * (f64::from(v) / 255.0).powf(1.0 / gamma)).round() as u8;
                g
            })
            .collect();
        for v in out.data_bytes_mut().map_err(ctx)? {
            *v = table[usize::from(*v)];
        }
    }
    if noise_px > 0.0 {
        let mut rng = StdRng::seed_from_u64(seed);
        for v in out.data_bytes_mut().map_err(ctx)? {
            // Box–Muller: one standard normal from two uniforms.
            let (u1, u2): (f64, f64) = (rng.random_range(f64::EPSILON..1.0), rng.random());
            let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            #[expect(
                clippy::cast_possible_truncation,
                clippy::cast_sign_loss,
                reason = "clamped to 0..=255"
            )]
            let grey = (f64::from(*v) + n * noise_px).round().clamp(0.0, 255.0) as u8;
            *v = grey;
        }
    }
    Ok(out)
}

fn blank(k: &Intrinsics, grey: f64) -> Result<Mat, VisionError> {
    let ctx = |source| VisionError::OpenCv { context: "render", source };
    #[expect(clippy::cast_possible_truncation, reason = "supersample factor 2")]
    let s = SUPERSAMPLE as i32;
    let (w, h) = (
        i32::try_from(k.image_width).unwrap_or(1) * s,
        i32::try_from(k.image_height).unwrap_or(1) * s,
    );
    Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, Scalar::all(grey)).map_err(ctx)
}

/// Renders a scene (grey, 8 bit) with noise drawn from `seed`.
pub fn render(scene: &Scene, dict: &MarkerDictionary, seed: u64) -> Result<Mat, VisionError> {
    let k = supersampled(&scene.intrinsics);
    let mut canvas = blank(&scene.intrinsics, scene.floor_grey)?;
    let bits = dict.dictionary.marker_size() + 2;
    let side_px = bits * 24;
    for m in &scene.markers {
        let image = marker_image(dict, usize::from(m.id), side_px)?;
        // The image is the black square plus its white margin.
        let total_m = scene.marker_length_m * f64::from(image.cols()) / f64::from(side_px);
        let (c, s) = (m.heading_rad.cos(), m.heading_rad.sin());
        let (mx, my) = (Vector3::new(c, s, 0.0), Vector3::new(-s, c, 0.0));
        let center = Vector3::new(m.x_m, m.y_m, m.z_m);
        let at = |u: f64, v: f64| {
            scene.camera.to_camera(&(center + (mx * u + my * v) * (total_m / 2.0)))
        };
        paint(
            &mut canvas,
            &image,
            [at(-1.0, 1.0), at(1.0, 1.0), at(1.0, -1.0), at(-1.0, -1.0)],
            k,
        )?;
    }
    let look =
        Finish { blur_px: scene.blur_px, noise_px: scene.noise_px, gamma: scene.gamma, seed };
    finish(&canvas, &scene.intrinsics, look, &scene.occluders)
}

/// A chessboard of `cols × rows` inner corners and `square_m` squares, its corner (0, 0) at
/// `translation` and its plane turned by `rotation` in camera coordinates, on a grey
/// background.
pub fn render_chessboard(
    k: &Intrinsics,
    cols: u32,
    rows: u32,
    square_m: f64,
    rotation: &Rotation3<f64>,
    translation: &Vector3<f64>,
    seed: u64,
) -> Result<Mat, VisionError> {
    let ctx = |source| VisionError::OpenCv { context: "render", source };
    let px = 40;
    let (sx, sy) = (i32::try_from(cols).unwrap_or(2) + 1, i32::try_from(rows).unwrap_or(2) + 1);
    // One square of white margin around the board.
    let mut board = Mat::new_rows_cols_with_default(
        (sy + 2) * px,
        (sx + 2) * px,
        core::CV_8UC1,
        Scalar::all(255.0),
    )
    .map_err(ctx)?;
    for r in 0..sy {
        for c in 0..sx {
            if (r + c) % 2 == 0 {
                imgproc::rectangle(
                    &mut board,
                    core::Rect::new((c + 1) * px, (r + 1) * px, px, px),
                    Scalar::all(0.0),
                    -1,
                    imgproc::LINE_8,
                    0,
                )
                .map_err(ctx)?;
            }
        }
    }
    // Board coordinates: inner corner (0, 0) is two squares in from the image's corner.
    let at = |u: f64, v: f64| {
        rotation * Vector3::new((u - 2.0) * square_m, (v - 2.0) * square_m, 0.0) + translation
    };
    let (w, h) = (f64::from(sx + 2), f64::from(sy + 2));
    let mut canvas = blank(k, 128.0)?;
    paint(&mut canvas, &board, [at(0.0, 0.0), at(w, 0.0), at(w, h), at(0.0, h)], supersampled(k))?;
    finish(&canvas, k, Finish { blur_px: 0.7, noise_px: 2.0, gamma: 2.2, seed }, &[])
}
