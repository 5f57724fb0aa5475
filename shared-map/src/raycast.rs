//! Ray casting against a set of segments, each carrying a payload (an edge label, a wall
//! id). Built on parry2d's BVH-accelerated [`Polyline`]: a cast costs O(log n).
//!
//! parry2d works in `f32`; positions are cast relative to the index's centre so precision
//! stays at micrometres over maps of hundreds of metres.

use crate::geom::Point2;
use parry2d::math::Vector;
use parry2d::query::{Ray, RayCast};
use parry2d::shape::Polyline;

/// Segments with payloads, indexed for ray casts.
#[derive(Debug, Clone)]
pub struct SegmentIndex<T> {
    polyline: Option<Polyline>,
    segments: Vec<(Point2, Point2)>,
    data: Vec<T>,
    centre: Point2,
}

/// The first segment a ray meets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit<T> {
    /// Distance from the ray origin, metres.
    pub distance: f64,
    /// The hit point.
    pub point: Point2,
    /// Index of the segment hit.
    pub segment: usize,
    /// Its payload.
    pub data: T,
    /// Cosine of the incidence angle (between the ray and the segment's normal), in [0, 1].
    pub cos_incidence: f64,
}

impl<T: Copy> SegmentIndex<T> {
    /// Indexes the segments `(a, b, payload)`; zero-length segments are skipped.
    pub fn new(segments: impl IntoIterator<Item = (Point2, Point2, T)>) -> Self {
        let (mut segs, mut data) = (Vec::new(), Vec::new());
        for (a, b, d) in segments {
            if a.distance(b) > 1e-9 {
                segs.push((a, b));
                data.push(d);
            }
        }
        let n = segs.len().max(1) as f64;
        let centre = segs.iter().fold(Point2::default(), |s, (a, _)| s + *a) * (1.0 / n);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "parry2d works in f32, around a local centre so precision stays sub-millimetre"
        )]
        let v = |p: Point2| Vector::new((p.x - centre.x) as f32, (p.y - centre.y) as f32);
        #[expect(
            clippy::cast_possible_truncation,
            reason = "parry indexes segments by u32; a map has far fewer"
        )]
        let polyline = (!segs.is_empty()).then(|| {
            let vertices = segs.iter().flat_map(|&(a, b)| [v(a), v(b)]).collect();
            let indices = (0..segs.len() as u32).map(|i| [2 * i, 2 * i + 1]).collect();
            Polyline::new(vertices, Some(indices))
        });
        Self { polyline, segments: segs, data, centre }
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.segments.len()
    }

    /// `true` without segments.
    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    /// Segment `i` and its payload.
    pub fn segment(&self, i: usize) -> ((Point2, Point2), T) {
        (self.segments[i], self.data[i])
    }

    /// The first segment hit by the ray from `origin` along unit `dir`, within `max_m`.
    pub fn cast(&self, origin: Point2, dir: Point2, max_m: f64) -> Option<RayHit<T>> {
        let polyline = self.polyline.as_ref()?;
        #[expect(
            clippy::cast_possible_truncation,
            reason = "parry2d works in f32, around a local centre so precision stays sub-millimetre"
        )]
        let ray = Ray::new(
            Vector::new((origin.x - self.centre.x) as f32, (origin.y - self.centre.y) as f32),
            Vector::new(dir.x as f32, dir.y as f32),
        );
        #[expect(
            clippy::cast_possible_truncation,
            reason = "parry2d works in f32, around a local centre so precision stays sub-millimetre"
        )]
        let hit = polyline.cast_local_ray_and_get_normal(&ray, max_m as f32, true)?;
        // parry reports the polyline segment as the hit's sub-shape.
        let segment = (hit.subshape as usize).min(self.segments.len() - 1);
        let distance = f64::from(hit.time_of_impact);
        let (a, b) = self.segments[segment];
        let normal = (b - a).normalized().right_normal();
        Some(RayHit {
            distance,
            point: origin + dir * distance,
            segment,
            data: self.data[segment],
            cos_incidence: normal.dot(dir).abs().min(1.0),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hits_the_nearer_of_two_walls() {
        let idx = SegmentIndex::new([
            (Point2::new(2.0, -1.0), Point2::new(2.0, 1.0), 'a'),
            (Point2::new(1.0, -1.0), Point2::new(1.0, 1.0), 'b'),
        ]);
        let hit = idx.cast(Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), 10.0).unwrap();
        assert_eq!(hit.data, 'b');
        assert_eq!(hit.segment, 1);
        let up = idx.cast(Point2::new(1.5, 0.0), Point2::new(1.0, 0.0), 10.0).unwrap();
        assert_eq!((up.segment, up.data), (0, 'a'));
        assert!((hit.distance - 1.0).abs() < 1e-5);
        assert!((hit.cos_incidence - 1.0).abs() < 1e-9);
        assert!(idx.cast(Point2::new(0.0, 0.0), Point2::new(-1.0, 0.0), 10.0).is_none());
        assert!(idx.cast(Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), 0.5).is_none());
    }
}
