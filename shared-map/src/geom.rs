//! Plain 2-D geometry in metres (`f64`): points, poses and the few predicates the rest of
//! the crate needs. Map frame: X east, Y north, angles from X counter-clockwise.

use core::ops::{Add, Mul, Neg, Sub};
use serde::{Deserialize, Serialize};

/// A point (or vector) in the map frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point2 {
    /// East, metres.
    pub x: f64,
    /// North, metres.
    pub y: f64,
}

impl Point2 {
    /// The point `(x, y)`.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// The point at distance `r` from the origin in direction `angle_rad`.
    pub fn from_polar(r: f64, angle_rad: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self::new(r * c, r * s)
    }

    /// Dot product.
    pub fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y
    }

    /// z component of the cross product: > 0 when `o` is counter-clockwise from `self`.
    pub fn cross(self, o: Self) -> f64 {
        self.x * o.y - self.y * o.x
    }

    /// Euclidean length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }

    /// Distance to `o`.
    pub fn distance(self, o: Self) -> f64 {
        (self - o).norm()
    }

    /// Direction angle from X, radians in (−π, π].
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Unit vector in the same direction (zero stays zero).
    pub fn normalized(self) -> Self {
        let n = self.norm();
        if n > 0.0 { self * (1.0 / n) } else { self }
    }

    /// `self` rotated by −90° (the right-hand normal of a direction).
    pub fn right_normal(self) -> Self {
        Self::new(self.y, -self.x)
    }

    /// `true` when both coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
}

impl Add for Point2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for Point2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for Point2 {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        Self::new(self.x * k, self.y * k)
    }
}

impl Neg for Point2 {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y)
    }
}

/// A planar pose: position and heading.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    /// Position, map frame.
    pub position: Point2,
    /// Heading from map X, counter-clockwise, radians.
    pub heading_rad: f64,
}

impl Pose2 {
    /// The pose at `(x, y)` facing `heading_rad`.
    pub const fn new(x: f64, y: f64, heading_rad: f64) -> Self {
        Self { position: Point2::new(x, y), heading_rad }
    }
}

/// Distance from `p` to the segment `ab`.
pub fn point_segment_distance(p: Point2, a: Point2, b: Point2) -> f64 {
    let ab = b - a;
    let len2 = ab.dot(ab);
    let t = if len2 > 0.0 { ((p - a).dot(ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
    p.distance(a + ab * t)
}

/// Distance between the segments `ab` and `pq` (0 where they cross).
///
/// ```
/// use shared_map::Point2;
/// use shared_map::geom::segment_distance;
/// let p = Point2::new;
/// assert_eq!(segment_distance(p(0.0, 0.0), p(2.0, 0.0), p(1.0, -1.0), p(1.0, 1.0)), 0.0);
/// assert!((segment_distance(p(0.0, 0.0), p(2.0, 0.0), p(3.0, 1.0), p(3.0, 2.0)) - 2f64.sqrt()).abs() < 1e-12);
/// ```
pub fn segment_distance(a: Point2, b: Point2, p: Point2, q: Point2) -> f64 {
    if segment_intersection(a, b, p, q).is_some() {
        return 0.0;
    }
    point_segment_distance(a, p, q)
        .min(point_segment_distance(b, p, q))
        .min(point_segment_distance(p, a, b))
        .min(point_segment_distance(q, a, b))
}

/// The index after `i` in a ring of `n` (without a division: walks over every edge of a
/// map run this per step).
pub(crate) fn next_index(i: usize, n: usize) -> usize {
    if i + 1 == n { 0 } else { i + 1 }
}

/// Where segments `ab` and `cd` cross, as parameters `(t, u)` along each (`a + t·(b−a)`),
/// or `None` when they are parallel or do not meet within both segments.
pub fn segment_intersection(a: Point2, b: Point2, c: Point2, d: Point2) -> Option<(f64, f64)> {
    let r = b - a;
    let s = d - c;
    let denom = r.cross(s);
    if denom.abs() < 1e-18 {
        return None;
    }
    let t = (c - a).cross(s) / denom;
    let u = (c - a).cross(r) / denom;
    ((0.0..=1.0).contains(&t) && (0.0..=1.0).contains(&u)).then_some((t, u))
}

/// Signed area of a closed ring (shoelace): > 0 for counter-clockwise.
pub fn signed_area(ring: &[Point2]) -> f64 {
    let n = ring.len();
    (0..n).map(|i| ring[i].cross(ring[(i + 1) % n])).sum::<f64>() * 0.5
}

/// Perimeter of a closed ring.
pub fn perimeter(ring: &[Point2]) -> f64 {
    let n = ring.len();
    (0..n).map(|i| ring[i].distance(ring[(i + 1) % n])).sum()
}

/// Even-odd point-in-ring test (points exactly on the boundary may go either way).
pub fn point_in_ring(p: Point2, ring: &[Point2]) -> bool {
    let n = ring.len();
    let mut inside = false;
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (a, b) = (ring[i], ring[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Wraps an angle into [0, 2π).
pub fn wrap_tau(angle_rad: f64) -> f64 {
    angle_rad.rem_euclid(core::f64::consts::TAU)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_and_containment_of_a_square() {
        let sq = [
            Point2::new(0.0, 0.0),
            Point2::new(2.0, 0.0),
            Point2::new(2.0, 2.0),
            Point2::new(0.0, 2.0),
        ];
        assert!((signed_area(&sq) - 4.0).abs() < 1e-12);
        assert!((perimeter(&sq) - 8.0).abs() < 1e-12);
        assert!(point_in_ring(Point2::new(1.0, 1.0), &sq));
        assert!(!point_in_ring(Point2::new(3.0, 1.0), &sq));
    }

    #[test]
    fn crossing_segments() {
        let hit = segment_intersection(
            Point2::new(0.0, 0.0),
            Point2::new(2.0, 2.0),
            Point2::new(0.0, 2.0),
            Point2::new(2.0, 0.0),
        );
        assert_eq!(hit, Some((0.5, 0.5)));
        assert!(
            (point_segment_distance(
                Point2::new(1.0, 1.0),
                Point2::new(0.0, 0.0),
                Point2::new(2.0, 0.0)
            ) - 1.0)
                .abs()
                < 1e-12
        );
    }
}
