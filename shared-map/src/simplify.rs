//! Label-aware polyline simplification (Douglas–Peucker).
//!
//! Scans produce a vertex every couple of degrees even along a straight wall. Dropping a
//! vertex that lies within `tolerance` of the chord of its neighbours moves the boundary by
//! at most `tolerance`, so the region stays safe to that tolerance. Runs are only simplified
//! between label changes, so a wall never swallows the free edge next to it, and edges
//! marked `keep` (shared with another region) are never touched.

use crate::geom::{Point2, point_segment_distance};

/// Which vertices of the open polyline `pts` to keep (ends always kept). A dropped vertex
/// may lie up to `tolerance` from its chord on the chord's right and up to `left` on its
/// left. A region's free side is on the left of its rings (outer rings run
/// counter-clockwise, holes clockwise), so a small `left` keeps simplification from moving
/// a wall into what lies behind it: dropping a vertex on the right only gives up free area.
fn douglas_peucker(pts: &[Point2], tolerance: f64, left: f64, keep: &mut [bool]) {
    if tolerance <= 0.0 {
        keep.fill(true);
        return;
    }
    let n = pts.len();
    if n < 3 {
        return;
    }
    let left = left.clamp(1e-12, tolerance);
    let mut stack = vec![(0usize, n - 1)];
    while let Some((s, e)) = stack.pop() {
        let (mut worst, mut worst_d) = (0, -1.0);
        for i in s + 1..e {
            let d = point_segment_distance(pts[i], pts[s], pts[e]);
            let on_left = (pts[e] - pts[s]).cross(pts[i] - pts[s]) > 0.0;
            // Measured in units of what that side allows.
            let d = if on_left { d / left } else { d / tolerance };
            if d > worst_d {
                (worst, worst_d) = (i, d);
            }
        }
        if worst_d > 1.0 {
            keep[worst] = true;
            stack.push((s, worst));
            stack.push((worst, e));
        }
    }
}

/// Simplifies a closed ring. `same(i, j)` tells whether the consecutive edges `i` and `j`
/// may merge. Returns the kept vertex indices in order (at least 3, or all when fewer would
/// remain); the edge leaving kept vertex `k` replaces original edges `k..next_kept`.
pub(crate) fn simplify_ring(
    points: &[Point2],
    tolerance: f64,
    same: impl Fn(usize, usize) -> bool,
) -> Vec<usize> {
    simplify_ring_with(points, same, |_| (tolerance, tolerance))
}

/// [`simplify_ring`] with tolerances per run, `tolerance(first edge of the run)` =
/// (towards the right of the ring, towards its left).
pub(crate) fn simplify_ring_with(
    points: &[Point2],
    same: impl Fn(usize, usize) -> bool,
    tolerance: impl Fn(usize) -> (f64, f64),
) -> Vec<usize> {
    let n = points.len();
    if n <= 3 {
        return (0..n).collect();
    }
    // A vertex is a run boundary when the edges on either side may not merge.
    let breaks: Vec<usize> = (0..n).filter(|&i| !same((i + n - 1) % n, i)).collect();
    let mut keep = vec![false; n];
    let anchors: Vec<usize> = if breaks.is_empty() {
        // One closed run: anchor at vertex 0 and the vertex farthest from it.
        let far = (1..n)
            .max_by(|&a, &b| {
                points[a].distance(points[0]).total_cmp(&points[b].distance(points[0]))
            })
            .unwrap_or(1);
        vec![0, far]
    } else {
        breaks
    };
    for &a in &anchors {
        keep[a] = true;
    }
    for (k, &start) in anchors.iter().enumerate() {
        let end = anchors[(k + 1) % anchors.len()];
        let len = (end + n - start) % n;
        let len = if len == 0 { n } else { len };
        let idx: Vec<usize> = (0..=len).map(|j| (start + j) % n).collect();
        let pts: Vec<Point2> = idx.iter().map(|&i| points[i]).collect();
        let mut local_keep = vec![false; pts.len()];
        let (right, left) = tolerance(start);
        douglas_peucker(&pts, right, left, &mut local_keep);
        for (j, &k) in local_keep.iter().enumerate() {
            if k {
                keep[idx[j]] = true;
            }
        }
    }
    let kept: Vec<usize> = (0..n).filter(|&i| keep[i]).collect();
    if kept.len() < 3 { (0..n).collect() } else { kept }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_wall_collapses_to_its_corners() {
        let mut pts: Vec<Point2> = (0..=10).map(|i| Point2::new(f64::from(i) * 0.1, 0.0)).collect();
        pts.push(Point2::new(1.0, 1.0));
        pts.push(Point2::new(0.0, 1.0));
        let kept = simplify_ring(&pts, 1e-3, |_, _| true);
        let kept_pts: Vec<Point2> = kept.iter().map(|&i| pts[i]).collect();
        assert_eq!(kept_pts.len(), 4, "{kept_pts:?}");
    }

    #[test]
    fn label_changes_are_kept() {
        let pts: Vec<Point2> = (0..=4)
            .map(|i| Point2::new(f64::from(i), 0.0))
            .chain([Point2::new(2.0, 2.0)])
            .collect();
        // edges 0,1 one kind; 2,3 another; 4,5 a third: vertex 2 must survive.
        let kind = [0, 0, 1, 1, 2, 2];
        let kept = simplify_ring(&pts, 1e-3, |i, j| kind[i] == kind[j]);
        assert!(kept.contains(&2));
        assert!(!kept.contains(&1) && !kept.contains(&3));
    }
}

/// Removes thin free-free spikes ("cracks") from a closed ring: while a vertex has free
/// edges on both sides, its neighbours are closer than `max_width` and the apex angle is
/// below `max_angle_rad`, the vertex is dropped. A crack between two scans whose shadow
/// edges almost coincide unzips until it is `max_width` wide. Returns `true` if anything
/// changed.
pub(crate) fn remove_free_spikes(
    points: &mut Vec<Point2>,
    free: &mut Vec<bool>,
    max_width: f64,
    max_angle_rad: f64,
) -> bool {
    let mut changed = false;
    let mut i = 0;
    let mut since_change = 0;
    while points.len() > 3 && since_change < points.len() {
        let n = points.len();
        let (ip, iq) = (if i == 0 { n - 1 } else { i - 1 }, crate::geom::next_index(i, n));
        let (p, v, q) = (points[ip], points[i], points[iq]);
        // The apex angle last: most vertices fail the cheap tests, and this runs over every
        // ring near each merge.
        let apex = || {
            let (a, b) = ((p - v).normalized(), (q - v).normalized());
            a.cross(b).atan2(a.dot(b)).abs()
        };
        if free[ip] && free[i] && p.distance(q) < max_width && apex() < max_angle_rad {
            points.remove(i);
            free.remove(i);
            // The edge that replaces ip→v→q is free; step back to re-test the new tip.
            changed = true;
            since_change = 0;
            i = if i == 0 { points.len() - 1 } else { i - 1 };
        } else {
            i = iq;
            since_change += 1;
        }
    }
    changed
}

#[cfg(test)]
mod spike_tests {
    use super::*;

    #[test]
    fn a_thin_free_crack_unzips_and_a_wide_notch_stays() {
        // Square with a 2 cm-deep, 2 mm-wide crack in its top edge and a wide notch.
        let mut pts = vec![
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(0.501, 1.0),
            Point2::new(0.5, 0.98),
            Point2::new(0.499, 1.0),
            Point2::new(0.3, 1.0),
            Point2::new(0.2, 0.8),
            Point2::new(0.1, 1.0),
            Point2::new(0.0, 1.0),
        ];
        let mut free = vec![true; pts.len()];
        assert!(remove_free_spikes(&mut pts, &mut free, 0.01, 0.5));
        assert!(!pts.contains(&Point2::new(0.5, 0.98)), "crack tip removed");
        assert!(pts.contains(&Point2::new(0.2, 0.8)), "wide notch kept");
    }
}
