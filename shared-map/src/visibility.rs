//! Visibility queries on a safe region (NBV §2.1, seed §4.6).
//!
//! A boundary point `p` is **visible** from `q` when (1) the segment `qp` crosses no
//! boundary, (2) `|qp| ≤ r_max`, and (3) the angle between `qp` and the boundary normal at
//! `p` is below the incidence limit τ.
//!
//! The two scores of a candidate view `q` are computed by casting `rays` evenly spaced
//! rays from `q`:
//!
//! * **visible solid length** — the registration-overlap test: a ray hitting a solid edge
//!   at distance `d` within range and incidence sees about `d·Δθ / cos(incidence)` metres of
//!   wall (the arc length the ray's angular slice subtends on the wall);
//! * **A(q)**, potential new area — a ray that first leaves the region through a *free*
//!   edge at distance `d` may reveal the annular slice from `d` to where it re-enters known
//!   space (or `r_max`): `Δθ·(d₂² − d²)/2`. Solid edges stop the ray. This is the optimistic
//!   estimate of the NBV paper: unknown space is assumed free until seen.

use crate::geom::Point2;
use crate::label::EdgeLabel;
use crate::raycast::SegmentIndex;
use crate::region::SafeRegion;
use std::f64::consts::TAU;

/// Ray-cast index over a region's labelled boundary.
#[derive(Debug, Clone)]
pub struct VisibilityIndex {
    index: SegmentIndex<EdgeLabel>,
}

impl VisibilityIndex {
    /// Indexes every edge of `region`.
    pub fn new(region: &SafeRegion) -> Self {
        Self {
            index: SegmentIndex::new(
                region.edges().map(|e| (e.a, e.b, e.label)).collect::<Vec<_>>(),
            ),
        }
    }

    /// The underlying ray-cast index.
    pub fn index(&self) -> &SegmentIndex<EdgeLabel> {
        &self.index
    }

    /// Whether boundary point `p` is visible from `q` (the three NBV conditions).
    pub fn is_visible(&self, q: Point2, p: Point2, r_max: f64, incidence_limit_rad: f64) -> bool {
        let d = q.distance(p);
        if d > r_max || d < 1e-9 {
            return false;
        }
        let dir = (p - q) * (1.0 / d);
        match self.index.cast(q, dir, d + 1e-3) {
            Some(hit) => hit.distance >= d - 2e-3 && hit.cos_incidence >= incidence_limit_rad.cos(),
            None => false,
        }
    }

    /// Length of solid boundary visible from `q`, metres (see module docs).
    pub fn visible_solid_length(
        &self,
        q: Point2,
        r_max: f64,
        incidence_limit_rad: f64,
        rays: usize,
    ) -> f64 {
        let dtheta = TAU / rays as f64;
        let cos_tau = incidence_limit_rad.cos();
        (0..rays)
            .filter_map(|k| self.index.cast(q, Point2::from_polar(1.0, k as f64 * dtheta), r_max))
            .filter(|hit| hit.data.is_solid() && hit.cos_incidence >= cos_tau)
            .map(|hit| hit.distance * dtheta / hit.cos_incidence.max(cos_tau))
            .sum()
    }

    /// A(q): potential new area visible from `q`, m² (see module docs).
    pub fn potential_gain(&self, q: Point2, r_max: f64, rays: usize) -> f64 {
        let dtheta = TAU / rays as f64;
        (0..rays)
            .map(|k| {
                let dir = Point2::from_polar(1.0, k as f64 * dtheta);
                let Some(exit) = self.index.cast(q, dir, r_max) else { return 0.0 };
                if exit.data.is_solid() {
                    return 0.0;
                }
                // Continue just past the free edge until known space (any edge) again.
                let start = exit.distance + 1e-4;
                let reenter = self
                    .index
                    .cast(q + dir * start, dir, (r_max - start).max(0.0))
                    .map_or(r_max, |h| start + h.distance);
                0.5 * dtheta * (reenter * reenter - exit.distance * exit.distance)
            })
            .sum()
    }
}
