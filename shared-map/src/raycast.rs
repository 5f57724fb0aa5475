//! Ray casting against a set of segments, each carrying a payload (an edge label, a wall
//! id). Built on parry2d's BVH-accelerated [`Polyline`]: a cast costs O(log n).
//!
//! parry2d works in `f32`; positions are cast relative to the index's centre so precision
//! stays at micrometres over maps of hundreds of metres.

use crate::geom::Point2;
use parry2d::math::Vector;
use parry2d::query::{PointQuery, Ray, RayCast};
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

    /// Distance from `p` to the nearest segment (infinite without segments), BVH-accelerated:
    /// O(log n).
    ///
    /// ```
    /// use shared_map::Point2;
    /// use shared_map::raycast::SegmentIndex;
    /// let walls = SegmentIndex::new([(Point2::new(0.0, 0.0), Point2::new(4.0, 0.0), ())]);
    /// assert!((walls.distance(Point2::new(1.0, 0.25)) - 0.25).abs() < 1e-6);
    /// assert!((walls.distance(Point2::new(5.0, 0.0)) - 1.0).abs() < 1e-6);
    /// ```
    pub fn distance(&self, p: Point2) -> f64 {
        let Some(polyline) = self.polyline.as_ref() else { return f64::INFINITY };
        #[expect(
            clippy::cast_possible_truncation,
            reason = "parry2d works in f32, around a local centre so precision stays sub-millimetre"
        )]
        let local = Vector::new((p.x - self.centre.x) as f32, (p.y - self.centre.y) as f32);
        f64::from(polyline.distance_to_local_point(local, false))
    }

    /// What a ranger with a beam of full width `width_rad` centred on `heading_rad` reports
    /// from `origin`, out to `max_m`: the surface its centre line meets, unless something
    /// else within the beam is nearer.
    ///
    /// A real ranger does not sample a line. On an extended surface its return is centred
    /// on the beam, so the centre ray's range is kept (a wall met obliquely is not pulled
    /// in); but a narrow object inside the beam nearer than that surface (a table leg that
    /// a thin ray would pass) returns first, and is reported. The cone is swept by rays no
    /// further apart than `max_gap_m` at the centre ray's range (or `max_m`; at most 4096
    /// rays), so nothing wider than that falls between them; a ray's hit counts as
    /// "something else" when it is nearer than the centre ray's and off the centre
    /// surface's line by more than a millimetre (a straight wall built of many collinear
    /// segments is one surface; a curve or a pixel staircase is not, and reads nearer).
    /// The hit returned carries its own ray's incidence and distance, so a reading placed
    /// on the centre line is never past a surface the beam covered. Width 0 is a plain
    /// [`Self::cast`].
    ///
    /// ```
    /// use shared_map::Point2;
    /// use shared_map::raycast::SegmentIndex;
    /// let p = Point2::new;
    /// // A 3 cm pole at 1.5 m, 1° off the beam's centre line, a wall at 3 m.
    /// let pole = Point2::from_polar(1.5, 1f64.to_radians());
    /// let walls = SegmentIndex::new([
    ///     (pole + p(0.0, -0.015), pole + p(0.0, 0.015), 0),
    ///     (p(3.0, -1.0), p(3.0, 1.0), 1),
    /// ]);
    /// let o = p(0.0, 0.0);
    /// let beam = 2f64.to_radians();
    /// // A thin ray passes the pole; a 2° beam sees it.
    /// assert_eq!(walls.cast_beam(o, 0.0, 0.0, 4.0, 0.01).unwrap().data, 1);
    /// let hit = walls.cast_beam(o, 0.0, beam, 4.0, 0.01).unwrap();
    /// assert_eq!(hit.data, 0);
    /// assert!((hit.distance - 1.5).abs() < 0.01);
    /// // A wall met at 60° keeps the centre ray's range, though the beam's edge is nearer.
    /// let oblique = SegmentIndex::new([(p(1.0, -2.0), p(1.0, 2.0), 7)]);
    /// let heading = 60f64.to_radians();
    /// let hit = oblique.cast_beam(o, heading, beam, 4.0, 0.01).unwrap();
    /// assert!((hit.distance - 2.0).abs() < 1e-4);
    /// ```
    pub fn cast_beam(
        &self,
        origin: Point2,
        heading_rad: f64,
        width_rad: f64,
        max_m: f64,
        max_gap_m: f64,
    ) -> Option<RayHit<T>> {
        let centre = self.cast(origin, Point2::from_polar(1.0, heading_rad), max_m);
        let width_rad = if width_rad.is_finite() { width_rad.clamp(0.0, 1.0) } else { 0.0 };
        // Only hits nearer than the centre ray's count, so the rays need to be `max_gap_m`
        // apart only out to there.
        let reach_m = centre.map_or(max_m, |c| c.distance.min(max_m));
        let arc_m = width_rad * reach_m;
        if arc_m <= 0.0 || max_gap_m <= 0.0 || !arc_m.is_finite() {
            return centre;
        }
        // Rays every `max_gap_m` of arc at `reach_m`, both edges included (at most 4096:
        // past that, as at 1 rad and 40 m for 1 cm, the rays are further apart).
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a ray count of at most 4096 (clamped)"
        )]
        let gaps = ((arc_m / max_gap_m).ceil() as usize).clamp(1, 4096);
        let on_centre_surface = |hit: &RayHit<T>| {
            centre.is_some_and(|c| {
                let (a, b) = self.segments[c.segment];
                // Distance from the hit to the centre segment's line.
                (b - a).cross(hit.point - a).abs() < 1e-3 * (b - a).norm()
            })
        };
        let nearer = (0..=gaps)
            .filter(|&k| 2 * k != gaps) // the centre ray is cast already
            .filter_map(|k| {
                let offset = width_rad * (k as f64 / gaps as f64 - 0.5);
                self.cast(origin, Point2::from_polar(1.0, heading_rad + offset), reach_m)
            })
            .filter(|h| centre.is_none_or(|c| h.distance < c.distance) && !on_centre_surface(h))
            .min_by(|a, b| a.distance.total_cmp(&b.distance));
        nearer.or(centre)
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
