//! The plane the markers move in, in camera coordinates.
//!
//! A ceiling camera is never exactly vertical, so "the floor" is not the image plane. Every
//! robot carries its marker at the same height, so the marker centres lie in one plane
//! (the *marker plane*). A plane is a unit normal `n` and a point `c` on it; the points
//! `X` of the plane satisfy `n · (X − c) = 0`. The normal always points **towards the
//! camera** (`n · (0 − c) > 0`): seen from the camera's side, counter-clockwise is
//! positive, which is what makes the planar frame right-handed with Z up.
//!
//! [`PlaneEstimator`] fits the plane from the markers' own 3-D poses: the least-squares
//! plane through the recent marker centres (the eigenvector of their scatter matrix with
//! the smallest eigenvalue) once the centres spread over an area, and the mean of the
//! markers' own normals through their centroid before that (one marker, or robots that
//! have not moved apart yet). A marker's normal from a single square is the least precise
//! part of its pose (IPPE's two solutions differ only in tilt), so samples whose normal
//! disagrees with the current plane by more than [`PlaneEstimator::MAX_NORMAL_DEVIATION_RAD`]
//! are left out. A marker at another height (a floor marker, one that came loose) must not
//! tilt the plane: centres more than [`PlaneEstimator::MAX_OFFSET_M`] from the fit are left
//! out of a second fit, and a fit that disagrees with the markers' mean normal by more than
//! [`PlaneEstimator::MAX_FIT_DISAGREEMENT_RAD`] (three markers, one of them raised, fit a
//! tilted plane exactly) gives way to the mean normal through the median distance.
//!
//! ```
//! use camera_tracker::plane::Plane;
//! use nalgebra::Vector3;
//! // Three points 1.5 m in front of the camera, on a plane facing it.
//! let points = [Vector3::new(0.0, 0.0, 1.5), Vector3::new(1.0, 0.0, 1.5), Vector3::new(0.0, 1.0, 1.5)];
//! let plane = Plane::fit(&points).unwrap();
//! assert!((plane.normal.z + 1.0).abs() < 1e-12); // towards the camera
//! assert!((plane.distance_m() - 1.5).abs() < 1e-12);
//! ```

use nalgebra::{Matrix3, Unit, Vector3};
use std::collections::VecDeque;

/// A plane in camera coordinates, its normal towards the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal, pointing towards the camera's centre.
    pub normal: Unit<Vector3<f64>>,
    /// A point of the plane, metres.
    pub point: Vector3<f64>,
}

impl Plane {
    /// The plane through `point` with normal `normal` (any length, any sign: it is
    /// normalised and turned towards the camera). `None` for a zero or non-finite normal,
    /// or a plane through the camera's centre (it would be seen edge-on).
    pub fn new(normal: Vector3<f64>, point: Vector3<f64>) -> Option<Self> {
        if !normal.iter().chain(point.iter()).all(|v| v.is_finite()) {
            return None;
        }
        let mut n = Unit::try_new(normal, 1e-12)?;
        let towards_camera = -n.dot(&point);
        if towards_camera.abs() < 1e-9 {
            return None;
        }
        if towards_camera < 0.0 {
            n = -n;
        }
        Some(Self { normal: n, point })
    }

    /// The least-squares plane through `points` (at least three, not all on one line).
    pub fn fit(points: &[Vector3<f64>]) -> Option<Self> {
        let (centroid, scatter) = scatter(points)?;
        let eigen = scatter.symmetric_eigen();
        let (smallest, middle) = sorted_two_smallest(&eigen.eigenvalues);
        // Collinear (or coincident) points leave the normal undetermined.
        if eigen.eigenvalues[middle] <= 1e-12 * eigen.eigenvalues.amax().max(1e-300) {
            return None;
        }
        Self::new(eigen.eigenvectors.column(smallest).into_owned(), centroid)
    }

    /// Distance from the camera's centre to the plane, metres.
    pub fn distance_m(&self) -> f64 {
        -self.normal.dot(&self.point)
    }

    /// Signed distance of `p` from the plane, positive on the camera's side.
    pub fn signed_distance_m(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(&(p - self.point))
    }

    /// `p` moved along the normal into the plane.
    pub fn project(&self, p: &Vector3<f64>) -> Vector3<f64> {
        p - self.normal.into_inner() * self.signed_distance_m(p)
    }

    /// Where the ray from the camera's centre along `direction` meets the plane, or `None`
    /// when it runs parallel to it or meets it behind the camera.
    pub fn intersect_ray(&self, direction: &Vector3<f64>) -> Option<Vector3<f64>> {
        let along = self.normal.dot(direction);
        if along.abs() < 1e-12 {
            return None;
        }
        let t = self.normal.dot(&self.point) / along;
        (t.is_finite() && t > 0.0).then(|| direction * t)
    }

    /// Angle between the two planes' normals, radians.
    pub fn angle_to(&self, other: &Plane) -> f64 {
        self.normal.dot(&other.normal).clamp(-1.0, 1.0).acos()
    }
}

/// Centroid and scatter matrix Σ (p − c)(p − c)ᵀ; `None` with fewer than three points.
fn scatter(points: &[Vector3<f64>]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    if points.len() < 3 {
        return None;
    }
    #[expect(clippy::cast_precision_loss, reason = "a window of at most thousands of points")]
    let count = points.len() as f64;
    let centroid = points.iter().sum::<Vector3<f64>>() / count;
    let scatter = points.iter().fold(Matrix3::zeros(), |m, p| {
        let d = p - centroid;
        m + d * d.transpose()
    });
    Some((centroid, scatter))
}

/// Indices of the smallest and the middle eigenvalue.
fn sorted_two_smallest(values: &Vector3<f64>) -> (usize, usize) {
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    (order[0], order[1])
}

/// One marker's 3-D pose, as far as the plane is concerned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneSample {
    /// Marker centre in camera coordinates, metres.
    pub center: Vector3<f64>,
    /// The marker's own normal (its Z axis) in camera coordinates.
    pub normal: Vector3<f64>,
}

/// The marker plane fitted from recent marker poses (see the module documentation).
#[derive(Debug, Clone)]
pub struct PlaneEstimator {
    window: VecDeque<PlaneSample>,
    capacity: usize,
    min_spread_m: f64,
    current: Option<Plane>,
    refused: u64,
    refused_in_a_row: u32,
    resets: u64,
}

impl PlaneEstimator {
    /// A sample whose normal is further than this from the current plane's is left out.
    pub const MAX_NORMAL_DEVIATION_RAD: f64 = 0.5;
    /// Samples needed before new ones are checked against the plane (one bad first
    /// sample must not decide which later ones count).
    pub const GATE_AFTER: usize = 8;
    /// Refusals in a row after which the estimate starts over (the camera was moved).
    pub const RESET_AFTER: u32 = 30;
    /// Marker centres further than this from the fit are left out of a second fit, metres.
    pub const MAX_OFFSET_M: f64 = 0.03;
    /// A fit by points further than this from the markers' mean normal is not trusted.
    pub const MAX_FIT_DISAGREEMENT_RAD: f64 = 0.14;

    /// An estimator over the last `capacity` samples (at least 3) that fits by points once
    /// their spread (standard deviation along the plane's weaker in-plane direction)
    /// reaches `min_spread_m`.
    pub fn new(capacity: usize, min_spread_m: f64) -> Self {
        Self {
            window: VecDeque::with_capacity(capacity.max(3)),
            capacity: capacity.max(3),
            min_spread_m,
            current: None,
            refused: 0,
            refused_in_a_row: 0,
            resets: 0,
        }
    }

    /// Adds one marker's pose; returns `false` (and counts it) when it was left out.
    /// [`Self::RESET_AFTER`] refusals in a row mean the plane itself changed (the camera
    /// was moved): the window starts over from this sample.
    pub fn add(&mut self, sample: PlaneSample) -> bool {
        let finite = sample.center.iter().chain(sample.normal.iter()).all(|v| v.is_finite());
        let Some(own) =
            Plane::new(sample.normal, sample.center).filter(|_| finite && sample.center.z > 0.0)
        else {
            self.refused += 1;
            return false;
        };
        let gated = self.window.len() >= Self::GATE_AFTER;
        let agrees =
            self.current.is_none_or(|plane| own.angle_to(&plane) <= Self::MAX_NORMAL_DEVIATION_RAD);
        if gated && !agrees {
            self.refused += 1;
            self.refused_in_a_row += 1;
            if self.refused_in_a_row < Self::RESET_AFTER {
                return false;
            }
            self.window.clear();
            self.resets += 1;
        }
        self.refused_in_a_row = 0;
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back(sample);
        self.current = self.estimate();
        true
    }

    /// Times the estimate started over.
    pub fn resets(&self) -> u64 {
        self.resets
    }

    /// The current estimate (`None` until a marker has been seen).
    pub fn plane(&self) -> Option<Plane> {
        self.current
    }

    /// Samples left out so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Samples in the window.
    pub fn len(&self) -> usize {
        self.window.len()
    }

    /// `true` before the first sample.
    pub fn is_empty(&self) -> bool {
        self.window.is_empty()
    }

    fn estimate(&self) -> Option<Plane> {
        let by_normals = self.normal_plane()?;
        let centers: Vec<Vector3<f64>> = self.window.iter().map(|s| s.center).collect();
        if let Some((centroid, scatter)) = scatter(&centers) {
            let eigen = scatter.symmetric_eigen();
            let (smallest, middle) = sorted_two_smallest(&eigen.eigenvalues);
            #[expect(clippy::cast_precision_loss, reason = "a window of at most thousands")]
            let spread_m = (eigen.eigenvalues[middle] / centers.len() as f64).max(0.0).sqrt();
            if spread_m >= self.min_spread_m
                && let Some(fit) =
                    Plane::new(eigen.eigenvectors.column(smallest).into_owned(), centroid)
            {
                // A marker at another height (a floor marker, one that came loose) pulls the
                // fit: leave out what lies far from it and fit again.
                let kept: Vec<Vector3<f64>> = centers
                    .iter()
                    .copied()
                    .filter(|c| fit.signed_distance_m(c).abs() <= Self::MAX_OFFSET_M)
                    .collect();
                let fit = if kept.len() >= 3 && kept.len() < centers.len() {
                    Plane::fit(&kept).unwrap_or(fit)
                } else {
                    fit
                };
                // A few points can fit a tilted plane exactly (three markers, one of them
                // off the plane); the markers' own normals say which way is up.
                if fit.angle_to(&by_normals) <= Self::MAX_FIT_DISAGREEMENT_RAD {
                    return Some(fit);
                }
            }
        }
        Some(by_normals)
    }

    /// The markers' mean normal, through the median of their distances along it (a
    /// minority at another height does not move it).
    fn normal_plane(&self) -> Option<Plane> {
        let normal = self
            .window
            .iter()
            .map(|s| if s.normal.dot(&s.center) > 0.0 { -s.normal } else { s.normal })
            .sum::<Vector3<f64>>();
        let n = Unit::try_new(normal, 1e-12)?;
        let mut along: Vec<f64> = self.window.iter().map(|s| n.dot(&s.center)).collect();
        along.sort_by(f64::total_cmp);
        let median = *along.get(along.len() / 2)?;
        Plane::new(n.into_inner(), n.into_inner() * median)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tilted(deg: f64) -> Plane {
        let a = deg.to_radians();
        Plane::new(Vector3::new(0.0, a.sin(), -a.cos()), Vector3::new(0.0, 0.0, 1.5))
            .expect("plane")
    }

    #[test]
    fn the_normal_always_faces_the_camera() {
        let p = Plane::new(Vector3::new(0.0, 0.0, 5.0), Vector3::new(0.1, 0.2, 2.0)).unwrap();
        assert!(p.normal.z < 0.0);
        assert!((p.distance_m() - 2.0).abs() < 1e-12);
        assert!(Plane::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0)).is_none());
        assert!(Plane::new(Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 0.0, 1.0)).is_none());
        assert!(
            Plane::new(Vector3::new(f64::NAN, 0.0, 1.0), Vector3::new(0.0, 0.0, 1.0)).is_none()
        );
    }

    #[test]
    fn a_ray_meets_the_plane_in_front_of_the_camera_only() {
        let p = tilted(8.0);
        let hit = p.intersect_ray(&Vector3::new(0.2, -0.1, 1.0)).unwrap();
        assert!(p.signed_distance_m(&hit).abs() < 1e-12);
        assert!(p.intersect_ray(&Vector3::new(0.0, 0.0, -1.0)).is_none());
        // Parallel to a plane facing straight back at the camera.
        let flat = tilted(0.0);
        assert!(flat.intersect_ray(&Vector3::new(1.0, 0.0, 0.0)).is_none());
    }

    #[test]
    fn fitting_recovers_a_tilted_plane_and_refuses_a_line() {
        let truth = tilted(7.0);
        let e1 = Vector3::new(1.0, 0.0, 0.0);
        let e2 = truth.normal.cross(&e1);
        let points: Vec<_> = (0..20)
            .map(|i| {
                let (a, b) = (f64::from(i % 5) * 0.3 - 0.6, f64::from(i / 5) * 0.25 - 0.4);
                truth.point + e1 * a + e2 * b
            })
            .collect();
        let fit = Plane::fit(&points).unwrap();
        assert!(fit.angle_to(&truth) < 1e-9);
        assert!((fit.distance_m() - truth.distance_m()).abs() < 1e-9);
        let line: Vec<_> = (0..5).map(|i| Vector3::new(f64::from(i), 0.0, 2.0)).collect();
        assert!(Plane::fit(&line).is_none());
        assert!(Plane::fit(&points[..2]).is_none());
    }

    #[test]
    fn the_estimator_uses_marker_normals_until_the_centres_spread_out() {
        let truth = tilted(6.0);
        let mut est = PlaneEstimator::new(64, 0.05);
        assert!(est.plane().is_none());
        // One marker, its normal 2° off: the estimate follows the normal.
        let off = tilted(8.0).normal.into_inner();
        assert!(est.add(PlaneSample { center: truth.point, normal: -off }));
        let one = est.plane().unwrap();
        assert!((one.angle_to(&truth) - 2f64.to_radians()).abs() < 1e-9);
        // Spread the centres over the true plane: the fit by points takes over, exactly.
        let e1 = Vector3::new(1.0, 0.0, 0.0);
        let e2 = truth.normal.cross(&e1);
        for i in 0..16 {
            let c = truth.point + e1 * (f64::from(i % 4) * 0.2) + e2 * (f64::from(i / 4) * 0.2);
            assert!(est.add(PlaneSample { center: c, normal: off }));
        }
        // The first sample is still in the window but lies on the plane too.
        assert!(est.plane().unwrap().angle_to(&truth) < 1e-9);
        // A flipped-tilt sample (IPPE's other solution, 40° off) is left out and counted.
        let flipped = tilted(-34.0).normal.into_inner();
        assert!(!est.add(PlaneSample { center: truth.point, normal: flipped }));
        assert_eq!(est.refused(), 1);
        assert!(!est.add(PlaneSample { center: Vector3::new(0.0, 0.0, -1.0), normal: off }));
        assert_eq!(est.refused(), 2);
    }

    #[test]
    fn a_bad_first_sample_does_not_decide_and_a_moved_camera_starts_over() {
        let truth = tilted(5.0);
        let n = -truth.normal.into_inner();
        let e1 = Vector3::new(1.0, 0.0, 0.0);
        let e2 = truth.normal.cross(&e1);
        let at = |i: i32| {
            truth.point + e1 * (f64::from(i % 4) * 0.2) + e2 * (f64::from(i / 4 % 4) * 0.2)
        };
        // The first sample is a wrong solution, 40° off; the true ones after it are taken
        // and outvote it.
        let mut est = PlaneEstimator::new(16, 0.05);
        assert!(
            est.add(PlaneSample { center: truth.point, normal: -tilted(45.0).normal.into_inner() })
        );
        for i in 0..16 {
            assert!(est.add(PlaneSample { center: at(i), normal: n }), "sample {i}");
        }
        assert!(est.plane().unwrap().angle_to(&truth) < 1e-9);
        // The camera is re-aimed by 35°: refused until RESET_AFTER in a row, then followed.
        let moved = tilted(40.0);
        let m = -moved.normal.into_inner();
        let (f1, f2) =
            (Vector3::new(1.0, 0.0, 0.0), moved.normal.cross(&Vector3::new(1.0, 0.0, 0.0)));
        let on_moved = |i: u32| {
            moved.point + f1 * (f64::from(i % 4) * 0.2) + f2 * (f64::from(i / 4 % 4) * 0.2)
        };
        for i in 0..PlaneEstimator::RESET_AFTER - 1 {
            assert!(!est.add(PlaneSample { center: on_moved(i), normal: m }));
        }
        assert!(est.add(PlaneSample { center: on_moved(0), normal: m }));
        assert_eq!(est.resets(), 1);
        for i in 1..16 {
            assert!(est.add(PlaneSample { center: on_moved(i), normal: m }));
        }
        assert!(est.plane().unwrap().angle_to(&moved) < 1e-9);
    }

    #[test]
    fn a_marker_at_another_height_does_not_tilt_the_plane() {
        let truth = tilted(6.0);
        let e1 = Vector3::new(1.0, 0.0, 0.0);
        let e2 = truth.normal.cross(&e1);
        let n = -truth.normal.into_inner();
        // Three markers: two on the plane, one 25 cm above it; all normals true.
        let mut est = PlaneEstimator::new(64, 0.05);
        est.add(PlaneSample { center: truth.point, normal: n });
        est.add(PlaneSample { center: truth.point + e1 * 0.5, normal: n });
        est.add(PlaneSample {
            center: truth.point + e2 * 0.4 + truth.normal.into_inner() * 0.25,
            normal: n,
        });
        let plane = est.plane().unwrap();
        assert!(plane.angle_to(&truth) < 1e-9, "{plane:?}");
        assert!((plane.distance_m() - truth.distance_m()).abs() < 1e-9);
        // Many markers and one raised: the second fit leaves it out.
        for i in 0..12 {
            let c = truth.point + e1 * (f64::from(i % 4) * 0.2) + e2 * (f64::from(i / 4) * 0.2);
            est.add(PlaneSample { center: c, normal: n });
        }
        let plane = est.plane().unwrap();
        assert!(
            plane.angle_to(&truth) < 1e-9 && (plane.distance_m() - truth.distance_m()).abs() < 1e-9
        );
    }

    #[test]
    fn the_window_forgets_old_samples() {
        let mut est = PlaneEstimator::new(3, 10.0);
        for z in [1.0, 1.0, 1.0, 2.0, 2.0, 2.0] {
            est.add(PlaneSample { center: Vector3::new(0.0, 0.0, z), normal: Vector3::z() });
        }
        assert_eq!(est.len(), 3);
        assert!((est.plane().unwrap().distance_m() - 2.0).abs() < 1e-12);
    }
}
