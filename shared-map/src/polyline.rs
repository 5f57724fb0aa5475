//! Optional polyline reduction of one wall group (seed §4.3, step 3).
//!
//! 1. Grow runs from a start point while the **median** distance of the inner points to the
//!    chord start→end stays below `max_median_error_m` (the median ignores single outliers).
//! 2. Fit each run with a total-least-squares line (principal axis of its points).
//! 3. New vertices are the intersections of consecutive lines; the first and last vertex
//!    are where the first/last line meets the sensor ray through the original end point
//!    (the "original end direction"), so the group keeps its angular extent.
//!
//! Fitting averages the noise along a wall instead of keeping every noisy point. The seed
//! turned it off in merge-heavy runs because its merge struggled with the jagged result;
//! the boolean merge here does not care, but it stays optional (off by default).

use crate::geom::{Point2, point_segment_distance};
use serde::{Deserialize, Serialize};

/// Parameters of the reduction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolylineConfig {
    /// Largest median distance of a run's inner points to its chord, metres.
    pub max_median_error_m: f64,
}

impl Default for PolylineConfig {
    fn default() -> Self {
        Self { max_median_error_m: 0.03 }
    }
}

/// A line through `point` along unit `dir`.
#[derive(Debug, Clone, Copy)]
struct Line {
    point: Point2,
    dir: Point2,
}

fn fit(points: &[Point2]) -> Line {
    let n = points.len() as f64;
    let c = points.iter().fold(Point2::default(), |s, p| s + *p) * (1.0 / n);
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let d = *p - c;
        sxx += d.x * d.x;
        sxy += d.x * d.y;
        syy += d.y * d.y;
    }
    // Principal axis of the 2×2 scatter matrix.
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    Line { point: c, dir: Point2::from_polar(1.0, angle) }
}

fn intersect(l: Line, m: Line) -> Option<Point2> {
    let denom = l.dir.cross(m.dir);
    if denom.abs() < 1e-9 {
        return None;
    }
    let t = (m.point - l.point).cross(m.dir) / denom;
    Some(l.point + l.dir * t)
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Reduces the points of one wall group seen from `origin`. Returns the new vertices;
/// groups of fewer than 3 points come back unchanged.
pub fn reduce(points: &[Point2], origin: Point2, cfg: &PolylineConfig) -> Vec<Point2> {
    let n = points.len();
    if n < 3 {
        return points.to_vec();
    }
    // 1. Runs [s, e] sharing their boundary points.
    let mut runs = Vec::new();
    let mut s = 0;
    while s < n - 1 {
        let mut e = s + 1;
        while e + 1 < n {
            let inner: Vec<f64> = (s + 1..=e)
                .map(|i| point_segment_distance(points[i], points[s], points[e + 1]))
                .collect();
            if median(inner) > cfg.max_median_error_m {
                break;
            }
            e += 1;
        }
        runs.push((s, e));
        s = e;
    }
    // 2. Lines.
    let lines: Vec<Line> = runs.iter().map(|&(s, e)| fit(&points[s..=e])).collect();
    // 3. Vertices. Fall back to the original point when an intersection is degenerate or
    //    lands far from it (nearly parallel lines).
    let guard = (cfg.max_median_error_m * 10.0).max(0.02);
    let on_ray = |line: Line, p: Point2| {
        let ray = Line { point: origin, dir: (p - origin).normalized() };
        intersect(line, ray).filter(|q| q.distance(p) < guard).unwrap_or(p)
    };
    let mut out = Vec::with_capacity(lines.len() + 1);
    out.push(on_ray(lines[0], points[0]));
    for k in 1..lines.len() {
        let shared = points[runs[k].0];
        let v = intersect(lines[k - 1], lines[k])
            .filter(|q| q.distance(shared) < guard)
            .unwrap_or(shared);
        out.push(v);
    }
    out.push(on_ray(lines[lines.len() - 1], points[n - 1]));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noisy_l_shape_becomes_three_vertices_near_the_corner() {
        // Wall along y = 1 from x = −1 to 1, then along x = 1 down to y = −1, with ±4 mm wiggle.
        let mut pts = Vec::new();
        for i in 0..=20 {
            let w = if i % 2 == 0 { 0.004 } else { -0.004 };
            pts.push(Point2::new(-1.0 + 0.1 * f64::from(i), 1.0 + w));
        }
        for i in 1..=20 {
            let w = if i % 2 == 0 { 0.004 } else { -0.004 };
            pts.push(Point2::new(1.0 + w, 1.0 - 0.1 * f64::from(i)));
        }
        let out = reduce(&pts, Point2::new(0.0, 0.0), &PolylineConfig::default());
        assert_eq!(out.len(), 3, "{out:?}");
        assert!(out[1].distance(Point2::new(1.0, 1.0)) < 0.01, "corner {:?}", out[1]);
    }
}
