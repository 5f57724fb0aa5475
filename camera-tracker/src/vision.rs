//! The OpenCV edge: dictionaries, marker detection with each marker's 3-D pose and
//! reprojection error, undistorted corner rays, and calibration files.
//!
//! Everything that decides what a detection means lives in [`crate::tracker`]; this module
//! only turns pixels into [`Detection`]s. Names follow OpenCV 4.6 (Debian 12): the
//! `aruco` contrib module's free functions (`detect_markers`, `draw_marker`), and
//! `solve_pnp` with `SOLVEPNP_IPPE_SQUARE` for each marker's pose.

use crate::calibration::Intrinsics;
use crate::dictionary::{self, CustomDictionary};
use crate::edges::{self, GreyImage, linear_levels};
use crate::tracker::Detection;
use nalgebra::Vector3;
use opencv::core::{self, Mat, Point2f, Point3f, Ptr, Vector};
use opencv::prelude::*;
use opencv::{aruco, calib3d, imgproc};
use std::path::Path;

/// OpenCV's errors, with what was being done.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// An OpenCV call failed.
    #[error("OpenCV ({context}): {source}")]
    OpenCv {
        /// What was being done.
        context: &'static str,
        /// OpenCV's error.
        source: opencv::Error,
    },
    /// A dictionary that cannot be used.
    #[error("dictionary {spec:?}: {reason}")]
    Dictionary {
        /// What was asked for.
        spec: String,
        /// Why not.
        reason: String,
    },
    /// A calibration file that cannot be used.
    #[error("calibration {path}: {reason}")]
    Calibration {
        /// The file.
        path: String,
        /// Why not.
        reason: String,
    },
}

trait Context<T> {
    fn ctx(self, context: &'static str) -> Result<T, VisionError>;
}

impl<T> Context<T> for opencv::Result<T> {
    fn ctx(self, context: &'static str) -> Result<T, VisionError> {
        self.map_err(|source| VisionError::OpenCv { context, source })
    }
}

/// A dictionary ready for OpenCV, and how many markers it has.
#[derive(Debug)]
pub struct MarkerDictionary {
    /// OpenCV's dictionary.
    pub dictionary: Ptr<aruco::Dictionary>,
    /// Number of markers (ids are `0..count`).
    pub count: usize,
    /// The name or file it came from.
    pub name: String,
}

impl MarkerDictionary {
    /// A second handle (OpenCV's smart pointer is not `Clone`).
    pub fn try_clone(&self) -> Result<Self, VisionError> {
        let copy = aruco::Dictionary::copy(&self.dictionary).ctx("copy dictionary")?;
        Ok(Self { dictionary: Ptr::new(copy), count: self.count, name: self.name.clone() })
    }
}

/// A dictionary by OpenCV name, or a custom dictionary file (relative to `base_dir`).
pub fn load_dictionary(spec: &str, base_dir: &Path) -> Result<MarkerDictionary, VisionError> {
    let err = |reason: String| VisionError::Dictionary { spec: spec.to_owned(), reason };
    if let Some(id) = dictionary::predefined(spec) {
        let dictionary = aruco::get_predefined_dictionary_i32(id).ctx("predefined dictionary")?;
        let count = usize::try_from(dictionary.bytes_list().rows()).unwrap_or(0);
        return Ok(MarkerDictionary { dictionary, count, name: spec.to_owned() });
    }
    let path = base_dir.join(spec);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        err(format!(
            "not an OpenCV dictionary name (DICT_4X4_50, ..., DICT_APRILTAG_36h11) and not a \
             readable file ({}: {e})",
            path.display()
        ))
    })?;
    let custom = CustomDictionary::from_json(&text).map_err(|e| err(e.to_string()))?;
    Ok(MarkerDictionary {
        dictionary: custom_to_opencv(&custom)?,
        count: custom.markers.len(),
        name: path.display().to_string(),
    })
}

/// A custom dictionary as OpenCV's (its byte list built from the bits).
pub fn custom_to_opencv(custom: &CustomDictionary) -> Result<Ptr<aruco::Dictionary>, VisionError> {
    let size = i32::try_from(custom.marker_size).unwrap_or(i32::MAX);
    let bits = custom.bits().ok_or_else(|| VisionError::Dictionary {
        spec: "custom".into(),
        reason: "malformed marker bits".into(),
    })?;
    let mut rows: Vector<Mat> = Vector::new();
    for marker in bits {
        let values: Vec<u8> = marker.iter().map(|&w| u8::from(w)).collect();
        let flat = Mat::from_slice(&values).ctx("marker bits")?;
        let grid = flat.reshape(1, size).ctx("marker bits")?.try_clone().ctx("marker bits")?;
        rows.push(aruco::Dictionary::get_byte_list_from_bits(&grid).ctx("byte list")?);
    }
    let mut bytes_list = Mat::default();
    core::vconcat(&rows, &mut bytes_list).ctx("byte list")?;
    let correction = i32::try_from(custom.max_correction_bits).unwrap_or(0);
    let dict = aruco::Dictionary::new(&bytes_list, size, correction).ctx("custom dictionary")?;
    Ok(Ptr::new(dict))
}

/// An image of marker `id`: `side_px` pixels for the black square, with a white margin of
/// one module on each side (what a printer needs around it to be detected).
pub fn marker_image(dict: &MarkerDictionary, id: usize, side_px: i32) -> Result<Mat, VisionError> {
    let id = i32::try_from(id).unwrap_or(i32::MAX);
    let mut square = Mat::default();
    aruco::draw_marker(&dict.dictionary, id, side_px, &mut square, 1).ctx("draw marker")?;
    let modules = dict.dictionary.marker_size() + 2;
    let margin = (side_px / modules).max(1);
    let mut out = Mat::default();
    core::copy_make_border(
        &square,
        &mut out,
        margin,
        margin,
        margin,
        margin,
        core::BORDER_CONSTANT,
        core::Scalar::all(255.0),
    )
    .ctx("marker margin")?;
    Ok(out)
}

/// Intrinsics as OpenCV matrices.
#[derive(Debug)]
struct CameraMats {
    matrix: Mat,
    distortion: Mat,
}

fn camera_mats(k: &Intrinsics) -> Result<CameraMats, VisionError> {
    let matrix = Mat::from_slice(&k.camera_matrix)
        .ctx("camera matrix")?
        .reshape(1, 3)
        .ctx("camera matrix")?
        .try_clone()
        .ctx("camera matrix")?;
    let distortion = if k.distortion.is_empty() {
        Mat::zeros(1, 5, core::CV_64F).ctx("distortion")?.to_mat().ctx("distortion")?
    } else {
        Mat::from_slice(&k.distortion).ctx("distortion")?.try_clone().ctx("distortion")?
    };
    Ok(CameraMats { matrix, distortion })
}

/// Finds markers and measures each one.
#[derive(Debug)]
pub struct Detector {
    dictionary: Ptr<aruco::Dictionary>,
    count: usize,
    params: Ptr<aruco::DetectorParameters>,
    camera: CameraMats,
    object_points: Vector<Point3f>,
    gray: Mat,
    /// Refine corners from the marker's edges (on by default; off only to measure it).
    pub refine_edges: bool,
    levels: Box<[f64; 256]>,
    pose_failures: u64,
}

/// Replaces `quad`'s corners by the edge-refined ones when the edges are found.
fn refine_quad(image: &GreyImage<'_>, quad: &mut Vector<Point2f>, modules: f64) {
    let mut rough = [[0.0; 2]; 4];
    for (r, p) in rough.iter_mut().zip(quad.iter()) {
        *r = [f64::from(p.x), f64::from(p.y)];
    }
    let side_px = (0..4)
        .map(|i| (rough[i][0] - rough[(i + 1) % 4][0]).hypot(rough[i][1] - rough[(i + 1) % 4][1]))
        .sum::<f64>()
        / 4.0;
    // Within the black border (one module wide), and a few pixels at most.
    let reach_px = (0.6 * side_px / modules).clamp(1.0, 4.0);
    if let Some(fine) = edges::refine_corners(image, &rough, reach_px) {
        #[expect(clippy::cast_possible_truncation, reason = "pixel coordinates")]
        let refined =
            Vector::from_iter(fine.iter().map(|c| Point2f::new(c[0] as f32, c[1] as f32)));
        *quad = refined;
    }
}

impl Detector {
    /// A detector for markers of side `marker_length_m` seen by a camera `intrinsics`
    /// whose grey levels encode light with exponent `gamma` (`[camera] gamma`).
    pub fn new(
        dict: &MarkerDictionary,
        intrinsics: &Intrinsics,
        marker_length_m: f64,
        gamma: f64,
    ) -> Result<Self, VisionError> {
        let mut params = aruco::DetectorParameters::create().ctx("detector parameters")?;
        // Sub-pixel corners: the planar pose is only as good as the corners.
        // Sub-pixel corners first; then the edges refine them (see `crate::edges`).
        params.set_corner_refinement_method(aruco::CORNER_REFINE_SUBPIX);
        #[expect(clippy::cast_possible_truncation, reason = "marker sides are centimetres")]
        let h = (marker_length_m / 2.0) as f32;
        // OpenCV's marker corner order: top-left, top-right, bottom-right, bottom-left.
        let object_points = Vector::from_iter([
            Point3f::new(-h, h, 0.0),
            Point3f::new(h, h, 0.0),
            Point3f::new(h, -h, 0.0),
            Point3f::new(-h, -h, 0.0),
        ]);
        Ok(Self {
            count: dict.count,
            dictionary: dict.try_clone()?.dictionary,
            params,
            camera: camera_mats(intrinsics)?,
            object_points,
            gray: Mat::default(),
            refine_edges: true,
            levels: Box::new(linear_levels(gamma)),
            pose_failures: 0,
        })
    }

    /// Detections whose 3-D pose could not be solved (or came out non-finite) so far.
    pub fn pose_failures(&self) -> u64 {
        self.pose_failures
    }

    /// Markers in `image` (grey or BGR).
    pub fn detect(&mut self, image: &Mat) -> Result<Vec<Detection>, VisionError> {
        let gray = if image.channels() == 1 {
            image
        } else {
            imgproc::cvt_color(image, &mut self.gray, imgproc::COLOR_BGR2GRAY, 0)
                .ctx("grey conversion")?;
            &self.gray
        };
        let mut corners: Vector<Vector<Point2f>> = Vector::new();
        let mut ids: Vector<i32> = Vector::new();
        let mut rejected: Vector<Vector<Point2f>> = Vector::new();
        aruco::detect_markers(
            gray,
            &self.dictionary,
            &mut corners,
            &mut ids,
            &self.params,
            &mut rejected,
        )
        .ctx("detect markers")?;
        let stride = gray.step1(0).ctx("image layout")?;
        let image = GreyImage {
            width: usize::try_from(gray.cols()).unwrap_or(0),
            height: usize::try_from(gray.rows()).unwrap_or(0),
            stride,
            data: gray.data_bytes().ctx("image data")?,
            levels: &self.levels,
        };
        let modules = f64::from(self.dictionary.marker_size() + 2);
        let mut out = Vec::with_capacity(ids.len());
        for (id, mut quad) in ids.iter().zip(corners.iter()) {
            let Some(marker) = u16::try_from(id).ok().filter(|&m| usize::from(m) < self.count)
            else {
                continue;
            };
            if self.refine_edges {
                refine_quad(&image, &mut quad, modules);
            }
            match self.measure(marker, &quad)? {
                Some(d) => out.push(d),
                None => self.pose_failures += 1,
            }
        }
        Ok(out)
    }

    fn measure(
        &self,
        marker: u16,
        quad: &Vector<Point2f>,
    ) -> Result<Option<Detection>, VisionError> {
        if quad.len() != 4 {
            return Ok(None);
        }
        let (mut rvec, mut tvec) = (Mat::default(), Mat::default());
        let found = calib3d::solve_pnp(
            &self.object_points,
            quad,
            &self.camera.matrix,
            &self.camera.distortion,
            &mut rvec,
            &mut tvec,
            false,
            calib3d::SOLVEPNP_IPPE_SQUARE,
        )
        .ctx("marker pose")?;
        if !found {
            return Ok(None);
        }
        let mut projected: Vector<Point2f> = Vector::new();
        calib3d::project_points(
            &self.object_points,
            &rvec,
            &tvec,
            &self.camera.matrix,
            &self.camera.distortion,
            &mut projected,
            &mut core::no_array(),
            0.0,
        )
        .ctx("reprojection")?;
        let sq: f64 = quad
            .iter()
            .zip(projected.iter())
            .map(|(a, b)| f64::from((a.x - b.x).powi(2) + (a.y - b.y).powi(2)))
            .sum();
        let reprojection_px = (sq / 4.0).sqrt();
        let mut rotation = Mat::default();
        calib3d::rodrigues(&rvec, &mut rotation, &mut core::no_array()).ctx("rotation")?;
        let r = |row: i32, col: i32| rotation.at_2d::<f64>(row, col).copied().unwrap_or(f64::NAN);
        let t = |i: i32| tvec.at::<f64>(i).copied().unwrap_or(f64::NAN);
        let mut undistorted: Vector<Point2f> = Vector::new();
        calib3d::undistort_points(
            quad,
            &mut undistorted,
            &self.camera.matrix,
            &self.camera.distortion,
            &core::no_array(),
            &core::no_array(),
        )
        .ctx("undistort corners")?;
        let mut corners_px = [[0.0; 2]; 4];
        let mut corner_rays = [Vector3::zeros(); 4];
        for (i, (p, u)) in quad.iter().zip(undistorted.iter()).enumerate().take(4) {
            corners_px[i] = [f64::from(p.x), f64::from(p.y)];
            corner_rays[i] = Vector3::new(f64::from(u.x), f64::from(u.y), 1.0);
        }
        let center = Vector3::new(t(0), t(1), t(2));
        let finite = center.iter().all(|v| v.is_finite())
            && reprojection_px.is_finite()
            && corner_rays.iter().flat_map(|r| r.iter()).all(|v| v.is_finite());
        if !finite {
            return Ok(None);
        }
        Ok(Some(Detection {
            marker,
            corners_px,
            corner_rays,
            center,
            x_axis: Vector3::new(r(0, 0), r(1, 0), r(2, 0)),
            normal: Vector3::new(r(0, 2), r(1, 2), r(2, 2)),
            reprojection_px,
        }))
    }
}

/// Reads an OpenCV FileStorage calibration (YAML or XML, as OpenCV's calibration sample
/// writes it) and checks it.
pub fn load_calibration(path: &Path) -> Result<Intrinsics, VisionError> {
    let err =
        |reason: String| VisionError::Calibration { path: path.display().to_string(), reason };
    if !path.is_file() {
        return Err(err("no such file".into()));
    }
    if std::fs::metadata(path).map(|m| m.len()).unwrap_or(0) == 0 {
        return Err(err("the file is empty".into()));
    }
    let fs = core::FileStorage::new(path, core::FileStorage_READ, "")
        .map_err(|e| err(format!("not an OpenCV FileStorage file: {}", e.message)))?;
    if !fs.is_opened().unwrap_or(false) {
        return Err(err("OpenCV cannot open it".into()));
    }
    let int = |name: &str| -> Result<u32, VisionError> {
        let node = fs.get(name).ctx("calibration")?;
        if !node.is_int().unwrap_or(false) {
            return Err(err(format!("{name} is missing or not an integer")));
        }
        u32::try_from(node.to_i32().ctx("calibration")?)
            .map_err(|_| err(format!("{name} is negative")))
    };
    let mat = |name: &str| -> Result<Vec<f64>, VisionError> {
        let node = fs.get(name).ctx("calibration")?;
        if node.is_none().unwrap_or(true) {
            return Err(err(format!("{name} is missing")));
        }
        let m = node.mat().map_err(|e| err(format!("{name} is not a matrix: {}", e.message)))?;
        let mut m64 = Mat::default();
        m.convert_to(&mut m64, core::CV_64F, 1.0, 0.0).ctx("calibration")?;
        let flat = m64.reshape(1, 1).ctx("calibration")?;
        Ok(flat.data_typed::<f64>().ctx("calibration")?.to_vec())
    };
    let k = mat("camera_matrix")?;
    let camera_matrix: [f64; 9] = k
        .try_into()
        .map_err(|v: Vec<f64>| err(format!("camera_matrix has {} values, not 9", v.len())))?;
    let intrinsics = Intrinsics {
        image_width: int("image_width")?,
        image_height: int("image_height")?,
        camera_matrix,
        distortion: mat("distortion_coefficients")?,
        rms_px: fs
            .get("avg_reprojection_error")
            .ok()
            .and_then(|n| n.real().ok())
            .filter(|v| *v > 0.0),
    };
    intrinsics.validate().map_err(|e| err(e.to_string()))?;
    Ok(intrinsics)
}

/// Writes a calibration as OpenCV FileStorage (YAML for `.yaml`/`.yml`, XML for `.xml`).
pub fn save_calibration(
    path: &Path,
    k: &Intrinsics,
    frames_used: usize,
) -> Result<(), VisionError> {
    let mats = camera_mats(k)?;
    let mut fs =
        core::FileStorage::new(path, core::FileStorage_WRITE, "").ctx("open calibration file")?;
    let w = |fs: &mut core::FileStorage, name: &str, v: u32| {
        fs.write_i32(name, i32::try_from(v).unwrap_or(i32::MAX))
    };
    w(&mut fs, "image_width", k.image_width).ctx("write calibration")?;
    w(&mut fs, "image_height", k.image_height).ctx("write calibration")?;
    fs.write_mat("camera_matrix", &mats.matrix).ctx("write calibration")?;
    fs.write_mat("distortion_coefficients", &mats.distortion).ctx("write calibration")?;
    if let Some(rms) = k.rms_px {
        fs.write_f64("avg_reprojection_error", rms).ctx("write calibration")?;
    }
    fs.write_i32("nr_of_frames", i32::try_from(frames_used).unwrap_or(i32::MAX))
        .ctx("write calibration")?;
    fs.release().ctx("write calibration")?;
    Ok(())
}
