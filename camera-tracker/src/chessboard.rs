//! Chessboard calibration at the OpenCV edge: corners per image, then
//! `calibrateCamera` over every usable image (the seed used MATLAB's tool; this is
//! OpenCV's own calibration sample in a function).

use crate::calibration::Intrinsics;
use crate::vision::VisionError;
use opencv::core::{self, Mat, Point2f, Point3f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc};

/// Fewest usable images a calibration is written from.
pub const MIN_IMAGES: usize = 8;

/// A board of `cols × rows` inner corners, `square_m` apart.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners along a row.
    pub cols: u32,
    /// Inner corners along a column.
    pub rows: u32,
    /// Side of one square, metres.
    pub square_m: f64,
}

impl Board {
    /// Parses `COLSxROWS` (inner corners, e.g. `9x6`).
    pub fn parse(spec: &str, square_m: f64) -> Result<Self, String> {
        let (c, r) = spec.split_once(['x', 'X']).ok_or_else(|| {
            format!("--board {spec:?}: expected COLSxROWS of inner corners, e.g. 9x6")
        })?;
        // OpenCV's corner finder needs more than two corners each way.
        let parse = |s: &str| s.trim().parse::<u32>().ok().filter(|v| (3..=100).contains(v));
        let (Some(cols), Some(rows)) = (parse(c), parse(r)) else {
            return Err(format!("--board {spec:?}: both counts must be whole numbers in 3..=100"));
        };
        if cols == rows {
            return Err(format!(
                "--board {spec:?}: a square board's orientation is ambiguous; use a board with \
                 different counts (e.g. 9x6)"
            ));
        }
        if !(square_m.is_finite() && square_m > 0.0 && square_m < 1.0) {
            return Err(format!("--square-m {square_m}: must be in (0, 1) metres"));
        }
        Ok(Self { cols, rows, square_m })
    }

    fn size(&self) -> Size {
        Size::new(i32::try_from(self.cols).unwrap_or(2), i32::try_from(self.rows).unwrap_or(2))
    }

    fn object_points(&self) -> Vector<Point3f> {
        #[expect(clippy::cast_possible_truncation, reason = "board squares are centimetres")]
        let s = self.square_m as f32;
        let mut v = Vector::new();
        for r in 0..self.rows {
            for c in 0..self.cols {
                #[expect(clippy::cast_precision_loss, reason = "at most 100")]
                v.push(Point3f::new(c as f32 * s, r as f32 * s, 0.0));
            }
        }
        v
    }
}

/// The board's inner corners in a grey image, refined to sub-pixel, or `None`.
pub fn find_corners(gray: &Mat, board: &Board) -> Result<Option<Vector<Point2f>>, VisionError> {
    let ctx = |source| VisionError::OpenCv { context: "chessboard corners", source };
    let mut corners: Vector<Point2f> = Vector::new();
    let flags = calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE;
    if !calib3d::find_chessboard_corners(gray, board.size(), &mut corners, flags).map_err(ctx)? {
        return Ok(None);
    }
    let criteria = TermCriteria {
        typ: core::TermCriteria_COUNT + core::TermCriteria_EPS,
        max_count: 50,
        epsilon: 1e-3,
    };
    imgproc::corner_sub_pix(gray, &mut corners, Size::new(5, 5), Size::new(-1, -1), criteria)
        .map_err(ctx)?;
    Ok(Some(corners))
}

/// Why a calibration was not made.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// Too few images showed the whole board.
    #[error(
        "the board was found in {found} of {total} images; at least {MIN_IMAGES} are needed \
         (show the whole board, tilted and in every part of the image)"
    )]
    TooFew {
        /// Images with the board.
        found: usize,
        /// Images read.
        total: usize,
    },
    /// OpenCV failed.
    #[error(transparent)]
    Vision(#[from] VisionError),
}

/// Calibrates from the corners found in images of `width × height`.
pub fn calibrate(
    views: &[Vector<Point2f>],
    total_images: usize,
    board: &Board,
    width: u32,
    height: u32,
) -> Result<Intrinsics, CalibrateError> {
    if views.len() < MIN_IMAGES {
        return Err(CalibrateError::TooFew { found: views.len(), total: total_images });
    }
    let ctx = |source| VisionError::OpenCv { context: "calibrate camera", source };
    let object: Vector<Vector<Point3f>> = views.iter().map(|_| board.object_points()).collect();
    let image: Vector<Vector<Point2f>> = views.iter().cloned().collect();
    let mut matrix = Mat::default();
    let mut distortion = Mat::default();
    let (mut rvecs, mut tvecs): (Vector<Mat>, Vector<Mat>) = (Vector::new(), Vector::new());
    let size = Size::new(i32::try_from(width).unwrap_or(0), i32::try_from(height).unwrap_or(0));
    let criteria = TermCriteria {
        typ: core::TermCriteria_COUNT + core::TermCriteria_EPS,
        max_count: 100,
        epsilon: 1e-9,
    };
    let rms = calib3d::calibrate_camera(
        &object,
        &image,
        size,
        &mut matrix,
        &mut distortion,
        &mut rvecs,
        &mut tvecs,
        0,
        criteria,
    )
    .map_err(ctx)?;
    let flat = |m: &Mat| -> Result<Vec<f64>, VisionError> {
        Ok(m.reshape(1, 1).map_err(ctx)?.data_typed::<f64>().map_err(ctx)?.to_vec())
    };
    let k = flat(&matrix)?;
    let camera_matrix: [f64; 9] = k.try_into().map_err(|_| {
        ctx(opencv::Error::new(core::StsBadSize, "camera matrix is not 3x3".to_owned()))
    })?;
    let intrinsics = Intrinsics {
        image_width: width,
        image_height: height,
        camera_matrix,
        distortion: flat(&distortion)?,
        rms_px: Some(rms),
    };
    Ok(intrinsics)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn board_specs_are_checked() {
        assert_eq!(
            Board::parse("9x6", 0.025).unwrap(),
            Board { cols: 9, rows: 6, square_m: 0.025 }
        );
        assert!(Board::parse("9", 0.025).unwrap_err().contains("COLSxROWS"));
        assert!(Board::parse("9x1", 0.025).is_err());
        assert!(Board::parse("7x7", 0.025).unwrap_err().contains("ambiguous"));
        assert!(Board::parse("9x6", 0.0).unwrap_err().contains("--square-m"));
        assert!(Board::parse("9x6", f64::NAN).is_err());
    }
}
