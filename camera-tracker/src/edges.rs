//! Marker corners refined from the marker's four straight edges.
//!
//! OpenCV's sub-pixel corner refinement works on the corner's small neighbourhood, and on
//! a blurred image it pulls a black square's corners inwards: the square looks smaller,
//! so every marker looks farther away, and the marker plane (and with it every position)
//! is scaled by up to 1 % (measured on synthetic frames with linear grey levels: +0.45 % at
//! 1.5 m with a 0.8 px blur, +0.97 % at 2 m with 1.5 px; with a webcam's gamma 2.2 it is
//! several percent). A straight edge blurred by a symmetric lens is still
//! found without bias where the light crosses halfway between the black border and
//! the white margin. So each edge is sampled along its normal at many points between its
//! corners, the halfway crossings are fitted by a line (total least squares), and the
//! corners become the intersections of neighbouring lines. "Halfway" is in light, not in
//! grey levels: a camera encodes light with an exponent (sRGB-like, 2.2, for most
//! webcams), and halfway in encoded grey lies inside the black square (0.35 px at a 0.8 px
//! blur), so the grey levels are read back through [`linear_levels`] first.
//!
//! ```
//! use camera_tracker::edges::{GreyImage, linear_levels, refine_corners};
//! // A 40 × 40 image, black square from (10, 10) to (30, 30), as pixel areas.
//! let (w, h) = (40usize, 40usize);
//! let data: Vec<u8> = (0..w * h)
//!     .map(|i| if (10..30).contains(&(i % w)) && (10..30).contains(&(i / w)) { 0 } else { 255 })
//!     .collect();
//! let levels = linear_levels(1.0);
//! let image = GreyImage { width: w, height: h, stride: w, data: &data, levels: &levels };
//! // Rough corners, one pixel off; the pixel-centre coordinates of the square's corners
//! // are (9.5, 9.5) ... (29.5, 29.5).
//! let rough = [[10.5, 9.0], [29.0, 10.5], [30.0, 29.0], [9.0, 30.0]];
//! let fine = refine_corners(&image, &rough, 3.0).unwrap();
//! for (f, want) in fine.iter().zip([[9.5, 9.5], [29.5, 9.5], [29.5, 29.5], [9.5, 29.5]]) {
//!     assert!((f[0] - want[0]).abs() < 0.05 && (f[1] - want[1]).abs() < 0.05, "{fine:?}");
//! }
//! ```

/// Light (linear) for each 8-bit grey level of a camera whose encoding exponent is
/// `gamma` (2.2 for sRGB-like webcams, 1.0 for linear output), on the same 0–255 scale.
pub fn linear_levels(gamma: f64) -> [f64; 256] {
    let mut out = [0.0; 256];
    for (v, l) in out.iter_mut().enumerate() {
        #[expect(clippy::cast_precision_loss, reason = "0..=255")]
        let g = v as f64 / 255.0;
        *l = 255.0 * g.powf(gamma);
    }
    out
}

/// A borrowed 8-bit grey image, read back as light.
#[derive(Debug, Clone, Copy)]
pub struct GreyImage<'a> {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Bytes from one row to the next.
    pub stride: usize,
    /// Pixels, row by row.
    pub data: &'a [u8],
    /// Light of each grey level ([`linear_levels`]): edges are found halfway in light.
    pub levels: &'a [f64; 256],
}

impl GreyImage<'_> {
    /// Bilinear grey level at pixel-centre coordinates `(x, y)`, or `None` outside.
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0) {
            return None;
        }
        #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "checked ≥ 0")]
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        if x0 + 1 >= self.width || y0 + 1 >= self.height {
            return None;
        }
        let at = |c: usize, r: usize| {
            self.data.get(r * self.stride + c).map(|&v| self.levels[usize::from(v)])
        };
        let (fx, fy) = (x - x.floor(), y - y.floor());
        let top = at(x0, y0)? * (1.0 - fx) + at(x0 + 1, y0)? * fx;
        let bottom = at(x0, y0 + 1)? * (1.0 - fx) + at(x0 + 1, y0 + 1)? * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// Samples per edge.
const SAMPLES_PER_EDGE: usize = 24;
/// Part of each edge near the corners left out (corners are where edges are not straight).
const END_MARGIN: f64 = 0.15;
/// Smallest grey step between border and margin that counts as an edge.
const MIN_CONTRAST: f64 = 20.0;

/// Corners (OpenCV's order, clockwise in the image for a marker seen from its front)
/// refined from the edges; `reach_px` is how far from the rough edge the crossing is
/// searched (less than the black border's width). `None` when an edge is not found
/// well enough (the rough corners are then the best there is).
pub fn refine_corners(
    image: &GreyImage<'_>,
    rough: &[[f64; 2]; 4],
    reach_px: f64,
) -> Option<[[f64; 2]; 4]> {
    if !(0.75..=16.0).contains(&reach_px) || rough.iter().flatten().any(|v| !v.is_finite()) {
        return None;
    }
    let center = rough.iter().fold([0.0, 0.0], |c, p| [c[0] + p[0] / 4.0, c[1] + p[1] / 4.0]);
    let mut lines = [([0.0; 2], [0.0; 2]); 4];
    for (i, line) in lines.iter_mut().enumerate() {
        let (a, b) = (rough[i], rough[(i + 1) % 4]);
        *line = edge_line(image, a, b, center, reach_px)?;
    }
    let mut out = [[0.0; 2]; 4];
    for (i, corner) in out.iter_mut().enumerate() {
        // Corner i is where edge i−1 (into it) meets edge i (out of it).
        *corner = intersect(lines[(i + 3) % 4], lines[i])?;
        let moved = (corner[0] - rough[i][0]).hypot(corner[1] - rough[i][1]);
        if moved > 2.0 * reach_px {
            return None;
        }
    }
    Some(out)
}

/// The edge from `a` to `b` as a point and a unit direction.
fn edge_line(
    image: &GreyImage<'_>,
    a: [f64; 2],
    b: [f64; 2],
    center: [f64; 2],
    reach_px: f64,
) -> Option<([f64; 2], [f64; 2])> {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let len = dx.hypot(dy);
    if len < 4.0 {
        return None;
    }
    let dir = [dx / len, dy / len];
    let mut normal = [-dir[1], dir[0]];
    // Outwards: away from the marker's centre.
    if (a[0] - center[0]) * normal[0] + (a[1] - center[1]) * normal[1] < 0.0 {
        normal = [-normal[0], -normal[1]];
    }
    let mut points = Vec::with_capacity(SAMPLES_PER_EDGE);
    for k in 0..SAMPLES_PER_EDGE {
        #[expect(clippy::cast_precision_loss, reason = "a few dozen samples")]
        let t = END_MARGIN + (1.0 - 2.0 * END_MARGIN) * (k as f64 + 0.5) / SAMPLES_PER_EDGE as f64;
        let p = [a[0] + dx * t, a[1] + dy * t];
        if let Some(s) = crossing(image, p, normal, reach_px) {
            points.push([p[0] + normal[0] * s, p[1] + normal[1] * s]);
        }
    }
    if points.len() < SAMPLES_PER_EDGE / 2 {
        return None;
    }
    fit_line(&points)
}

/// Signed distance along `normal` from `p` where the profile crosses halfway from the
/// dark inside to the bright outside.
fn crossing(image: &GreyImage<'_>, p: [f64; 2], normal: [f64; 2], reach_px: f64) -> Option<f64> {
    const STEP: f64 = 0.25;
    #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "a few pixels")]
    let steps = (2.0 * reach_px / STEP).round() as usize;
    let mut profile = Vec::with_capacity(steps + 1);
    for i in 0..=steps {
        #[expect(clippy::cast_precision_loss, reason = "a few dozen steps")]
        let s = -reach_px + i as f64 * STEP;
        profile.push((s, image.sample(p[0] + normal[0] * s, p[1] + normal[1] * s)?));
    }
    let dark = profile[..3].iter().map(|v| v.1).sum::<f64>() / 3.0;
    let bright = profile[profile.len() - 3..].iter().map(|v| v.1).sum::<f64>() / 3.0;
    if bright - dark < MIN_CONTRAST {
        return None;
    }
    let half = (dark + bright) / 2.0;
    // The crossing nearest the rough edge: edges further in are the marker's own bits.
    profile
        .windows(2)
        .filter(|w| (w[0].1 - half) * (w[1].1 - half) <= 0.0 && (w[0].1 - w[1].1).abs() > 1e-12)
        .map(|w| w[0].0 + (half - w[0].1) / (w[1].1 - w[0].1) * (w[1].0 - w[0].0))
        .min_by(|x, y| x.abs().total_cmp(&y.abs()))
}

/// Total-least-squares line through `points`: centroid and unit direction.
fn fit_line(points: &[[f64; 2]]) -> Option<([f64; 2], [f64; 2])> {
    #[expect(clippy::cast_precision_loss, reason = "a few dozen points")]
    let n = points.len() as f64;
    let c = points.iter().fold([0.0, 0.0], |c, p| [c[0] + p[0] / n, c[1] + p[1] / n]);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let (x, y) = (p[0] - c[0], p[1] - c[1]);
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
    }
    // Direction of the larger eigenvalue of [[sxx, sxy], [sxy, syy]].
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let dir = [angle.cos(), angle.sin()];
    // The spread across the line: one stray crossing (a bit at the border) ruins a corner.
    let across = points
        .iter()
        .map(|p| ((p[0] - c[0]) * dir[1] - (p[1] - c[1]) * dir[0]).abs())
        .fold(0.0, f64::max);
    (across.is_finite() && across < 1.0).then_some((c, dir))
}

/// Intersection of two lines given as point + direction.
fn intersect(l1: ([f64; 2], [f64; 2]), l2: ([f64; 2], [f64; 2])) -> Option<[f64; 2]> {
    let ((p, d), (q, e)) = (l1, l2);
    let det = d[0] * e[1] - d[1] * e[0];
    if det.abs() < 1e-6 {
        return None;
    }
    let t = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / det;
    Some([p[0] + d[0] * t, p[1] + d[1] * t])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A blurred dark quadrilateral, drawn analytically by supersampling.
    fn blurred_square(w: usize, corners: [[f64; 2]; 4]) -> Vec<u8> {
        let inside = |x: f64, y: f64| {
            (0..4).all(|i| {
                let (a, b) = (corners[i], corners[(i + 1) % 4]);
                (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) >= 0.0
            })
        };
        let mut out = vec![0u8; w * w];
        for (i, v) in out.iter_mut().enumerate() {
            let (px, py) = ((i % w) as f64, (i / w) as f64);
            let mut dark = 0.0;
            for sy in 0..8 {
                for sx in 0..8 {
                    let (x, y) = (
                        px - 0.5 + (f64::from(sx) + 0.5) / 8.0,
                        py - 0.5 + (f64::from(sy) + 0.5) / 8.0,
                    );
                    if inside(x, y) {
                        dark += 1.0 / 64.0;
                    }
                }
            }
            #[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "0..=255")]
            let grey = (230.0 - 200.0 * dark) as u8;
            *v = grey;
        }
        out
    }

    #[test]
    fn a_rotated_square_is_found_to_a_small_fraction_of_a_pixel() {
        let truth = [[12.3, 8.7], [41.1, 14.2], [35.6, 43.0], [6.8, 37.5]];
        let data = blurred_square(56, truth);
        let image = GreyImage {
            width: 56,
            height: 56,
            stride: 56,
            data: &data,
            levels: &linear_levels(1.0),
        };
        let rough = truth.map(|c| [c[0] + 0.6, c[1] - 0.4]);
        let fine = refine_corners(&image, &rough, 3.0).unwrap();
        for (f, t) in fine.iter().zip(truth) {
            assert!((f[0] - t[0]).hypot(f[1] - t[1]) < 0.05, "{fine:?}");
        }
    }

    #[test]
    fn no_contrast_or_no_room_means_no_refinement() {
        let flat = vec![128u8; 40 * 40];
        let image = GreyImage {
            width: 40,
            height: 40,
            stride: 40,
            data: &flat,
            levels: &linear_levels(1.0),
        };
        let rough = [[10.0, 10.0], [30.0, 10.0], [30.0, 30.0], [10.0, 30.0]];
        assert!(refine_corners(&image, &rough, 3.0).is_none());
        // A marker running off the image.
        let data = blurred_square(40, [[-5.0, 5.0], [20.0, 5.0], [20.0, 30.0], [-5.0, 30.0]]);
        let image = GreyImage {
            width: 40,
            height: 40,
            stride: 40,
            data: &data,
            levels: &linear_levels(1.0),
        };
        let off = [[-5.0, 5.0], [20.0, 5.0], [20.0, 30.0], [-5.0, 30.0]];
        assert!(refine_corners(&image, &off, 3.0).is_none());
        assert!(image.sample(-0.1, 3.0).is_none() && image.sample(39.5, 3.0).is_none());
    }
}
