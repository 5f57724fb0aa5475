//! Camera intrinsics as OpenCV's calibration writes them (`image_width`, `image_height`,
//! `camera_matrix`, `distortion_coefficients`), checked before use.
//!
//! The file itself is OpenCV FileStorage YAML, read and written at the OpenCV edge
//! ([`crate::vision::load_calibration`], [`crate::vision::save_calibration`]); this module
//! holds the values and the rules a usable calibration follows.

/// A camera's intrinsics.
#[derive(Debug, Clone, PartialEq)]
pub struct Intrinsics {
    /// Image width the calibration was made at, pixels.
    pub image_width: u32,
    /// Image height the calibration was made at, pixels.
    pub image_height: u32,
    /// Row-major 3×3 camera matrix `[fx 0 cx; 0 fy cy; 0 0 1]`, pixels.
    pub camera_matrix: [f64; 9],
    /// OpenCV's distortion coefficients (k1, k2, p1, p2[, k3, ...]); may be empty.
    pub distortion: Vec<f64>,
    /// RMS reprojection error of the calibration, pixels, when known.
    pub rms_px: Option<f64>,
}

/// Why a calibration cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CalibrationError {
    /// A value out of range.
    #[error("{0}")]
    Invalid(String),
    /// Frames of another size than the calibration's.
    #[error(
        "the calibration is for {cal_w}x{cal_h} images but the frames are {w}x{h}: calibrate \
         this camera at this resolution (camera-tracker calibrate)"
    )]
    Resolution {
        /// Calibration width.
        cal_w: u32,
        /// Calibration height.
        cal_h: u32,
        /// Frame width.
        w: u32,
        /// Frame height.
        h: u32,
    },
}

impl Intrinsics {
    /// A pinhole camera without distortion.
    pub fn pinhole(width: u32, height: u32, focal_px: f64) -> Self {
        Self {
            image_width: width,
            image_height: height,
            camera_matrix: [
                focal_px,
                0.0,
                f64::from(width) / 2.0,
                0.0,
                focal_px,
                f64::from(height) / 2.0,
                0.0,
                0.0,
                1.0,
            ],
            distortion: Vec::new(),
            rms_px: None,
        }
    }

    /// Mean focal length, pixels.
    pub fn focal_px(&self) -> f64 {
        (self.camera_matrix[0] + self.camera_matrix[4]) / 2.0
    }

    /// Checks that the values describe a real camera.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let k = &self.camera_matrix;
        let bad = |m: String| Err(CalibrationError::Invalid(m));
        if self.image_width == 0 || self.image_height == 0 {
            return bad("image_width and image_height must be positive".into());
        }
        if !k.iter().chain(&self.distortion).all(|v| v.is_finite()) {
            return bad("camera_matrix and distortion_coefficients must be finite".into());
        }
        if k[0] <= 0.0 || k[4] <= 0.0 {
            return bad(format!("the focal lengths fx = {}, fy = {} must be positive", k[0], k[4]));
        }
        let (w, h) = (f64::from(self.image_width), f64::from(self.image_height));
        if !(0.0..=w).contains(&k[2]) || !(0.0..=h).contains(&k[5]) {
            return bad(format!("the principal point ({}, {}) is outside the image", k[2], k[5]));
        }
        let zero = |v: f64| v.abs() <= 1e-9;
        if k[1].abs() > 1e-6 * k[0]
            || !zero(k[3])
            || !zero(k[6])
            || !zero(k[7])
            || !zero(k[8] - 1.0)
        {
            return bad("camera_matrix must be [fx 0 cx; 0 fy cy; 0 0 1]".into());
        }
        let size = w.max(h);
        if !(0.05 * size..=50.0 * size).contains(&k[0]) || !(0.5..=2.0).contains(&(k[4] / k[0])) {
            return bad(format!(
                "the focal lengths fx = {}, fy = {} are not a camera's for a {}x{} image \
                 (expected 0.05–50 × the image size, fy/fx within 0.5–2)",
                k[0], k[4], self.image_width, self.image_height
            ));
        }
        if let Some(d) = self.distortion.iter().find(|d| d.abs() > 1000.0) {
            return bad(format!("a distortion coefficient of {d} is not a lens's"));
        }
        if ![0, 4, 5, 8, 12, 14].contains(&self.distortion.len()) {
            return bad(format!(
                "distortion_coefficients has {} values; OpenCV uses 4, 5, 8, 12 or 14",
                self.distortion.len()
            ));
        }
        Ok(())
    }

    /// Refuses frames of another size than the calibration's.
    pub fn check_frame_size(&self, width: u32, height: u32) -> Result<(), CalibrationError> {
        if (width, height) == (self.image_width, self.image_height) {
            Ok(())
        } else {
            Err(CalibrationError::Resolution {
                cal_w: self.image_width,
                cal_h: self.image_height,
                w: width,
                h: height,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pinhole_camera_is_valid_and_checks_frame_sizes() {
        let k = Intrinsics::pinhole(1280, 720, 900.0);
        assert_eq!(k.validate(), Ok(()));
        assert_eq!(k.check_frame_size(1280, 720), Ok(()));
        let e = k.check_frame_size(640, 480).unwrap_err();
        assert!(e.to_string().contains("1280x720") && e.to_string().contains("640x480"), "{e}");
    }

    #[test]
    fn impossible_cameras_are_refused() {
        let good = Intrinsics::pinhole(640, 480, 500.0);
        let mut k = good.clone();
        k.camera_matrix[0] = -1.0;
        assert!(k.validate().is_err());
        let mut k = good.clone();
        k.camera_matrix[2] = 5000.0;
        assert!(k.validate().is_err());
        let mut k = good.clone();
        k.distortion = vec![0.0; 3];
        assert!(k.validate().is_err());
        let mut k = good.clone();
        k.camera_matrix[8] = f64::NAN;
        assert!(k.validate().is_err());
        let mut k = good.clone();
        k.image_width = 0;
        assert!(k.validate().is_err());
        for (fx, fy) in [(1e300, 1e300), (1e-300, 1e-300), (500.0, 5000.0)] {
            let mut k = good.clone();
            (k.camera_matrix[0], k.camera_matrix[4]) = (fx, fy);
            assert!(k.validate().is_err(), "{fx} {fy}");
        }
        let mut k = good;
        k.distortion = vec![1e30, 0.0, 0.0, 0.0, 0.0];
        assert!(k.validate().is_err());
    }
}
