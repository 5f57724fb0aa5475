//! Merging a local safe region into the global one, in one frame, without ever failing.
//!
//! The seed walked both boundaries and picked a way at every crossing; that failed often
//! and sometimes erased islands. Here the merge is two robust polygon booleans with edge
//! provenance (see [`crate::overlay`]), which cannot fail for valid inputs:
//!
//! 1. **Fuse walls.** Every solid edge `e` of the global map near the local region has a
//!    placement uncertainty σₑ. Local solid edges within the fuse depth
//!    `clamp(fuse_sigmas·σₑ, fuse_min_m, fuse_max_m)` and at most
//!    [`MergeConfig::fuse_max_angle_rad`] apart in direction are looked up:
//!    * same orientation (the same wall seen again): `e`'s observation count goes up. If
//!      the new sighting is clearly more precise (σ ≤ [`MergeConfig::refine_ratio`]·σₑ,
//!      searched up to [`MergeConfig::match_max_m`] behind `e`, since a far first
//!      sighting may be well short) the wall may move to it; otherwise a thin *band* of
//!      the fuse depth is laid behind `e`;
//!    * opposite orientation (the other face of a thin wall): no band, the other room must
//!      not be cut;
//!    * none: a band (nothing may be free just behind a known wall).
//!
//!    Where the local wall is the more precise one, the global map is also **retracted**
//!    to it: a band behind the local wall, as deep as the old wall lies beyond it plus
//!    2σ of the new sighting, is cut out of `G`, its inner edge labelled as the new wall.
//!    So a wall converges to its best observation from both sides, and an early noisy
//!    spike beyond a wall is removed as soon as the wall is seen from closer.
//! 2. **New area** `D = L − (G ∪ bands)`: what the scan adds. Cutting the local region
//!    back to the known wall is what stops noise from ratcheting walls outward: a rescan
//!    no more precise than the map adds nothing behind a known wall, so a wall only moves
//!    when better evidence arrives (a closer view), and then to that evidence's
//!    conservative placement (see [`crate::scan`]). Precision only improves, so the wall
//!    converges instead of drifting.
//! 3. **Drop slivers**: pieces of `D` smaller than [`MergeConfig::min_new_area_m2`] or
//!    thinner than [`MergeConfig::min_new_width_m`] are noise along known walls; dropping
//!    them only removes free area (safe) and keeps the vertex count proportional to the
//!    explored boundary, not to the number of scans.
//! 4. **Union** `G ∪ D`. Output edges keep their provenance: on a local or global wall →
//!    solid (the most observed and most precise wins where both coincide); on a band →
//!    solid too (beyond it lies the space just behind a wall); other cuts → free.
//!
//! 5. **Close cracks**: thin free-free wedges where two scans' shadow edges nearly meet
//!    are unzipped to [`MergeConfig::crack_width_m`] (they are not frontiers: no view can
//!    see into a crack a few millimetres wide), and detached crumbs smaller than
//!    [`MergeConfig::min_polygon_area_m2`] are dropped.
//!
//! 6. **Compact**: walls are simplified with their own σ as tolerance, so the vertex count
//!    follows the explored boundary, not the number of scans.
//! 7. **Wall gaps**: a free run between two walls whose ends are closer than
//!    [`MergeConfig::wall_gap_m`] is relabelled wall, the rule that makes one wall group of a
//!    scan (no robot passes, nothing to explore).
//!
//! Steps 1, 2 and 4 run their booleans inside a window around the scan (see
//! [`crate::window`]): the map is split by a box that holds every shape of the step, the
//! boolean runs on the part inside and the result is stitched back to the untouched rest,
//! so those steps cost what the scan touches, not what the map holds. Steps 5–6 still
//! edit and re-normalise every ring of the polygons near the scan: confined to a window,
//! walls away from scans kept the jaggedness they came with, and 32-robot decisions'
//! p95 grew threefold. [`merge_reference`] runs every boolean over the whole map.
//!
//! Two early exits: a scan lying inside the map, clear of its boundary, skips the
//! new-area boolean of step 2 (it would find nothing; the reference runs it), and a merge
//! in which nothing moved skips crack unzipping and compaction (`tidy_near`, steps 5–6).
//! That is a deferral, not a no-op: the wall-gap relabels of step 7 can let compaction
//! join runs, which then waits for the next merge that moves something. A rescan from
//! known ground is then left with a few linear passes over the map (a copy, the
//! containment test, the wall-gap walk): 0.26 ms at 11 600 vertices instead of 19 ms.
//!
//! The result contains `G` except thin retraction bands behind walls just seen more
//! precisely, contains `L` up to the bands and the dropped slivers, keeps every island of
//! `G` that `L` did not see into, and is valid by construction (it is the output of a
//! boolean).

use crate::cells::cells_along;
use crate::geom::{Point2, next_index, point_segment_distance, segment_distance};
use crate::label::EdgeLabel;
use crate::overlay::{
    self, Boolean, OverlayRule, ShapeType, Tag, TaggedPolygon, TaggedRing, tagged_area,
};
use crate::region::SafeRegion;
use crate::simplify::{remove_free_spikes, simplify_ring};
use crate::window::{self, Window};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Merge parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MergeConfig {
    /// Fuse depth behind a known wall, in multiples of the wall's placement σ.
    pub fuse_sigmas: f64,
    /// Smallest fuse depth, metres.
    pub fuse_min_m: f64,
    /// Largest fuse depth, metres; keep it below the thinnest wall with rooms on both
    /// sides.
    pub fuse_max_m: f64,
    /// Largest angle between two wall edges that are fused, radians.
    pub fuse_max_angle_rad: f64,
    /// A re-sighting with σ ≤ `refine_ratio`·σ(wall) may move the wall (no band).
    pub refine_ratio: f64,
    /// How far behind a known wall such a better re-sighting may lie, metres.
    pub match_max_m: f64,
    /// New-area pieces smaller than this are dropped as noise, m².
    pub min_new_area_m2: f64,
    /// Detached polygons of the result smaller than this are dropped, m².
    pub min_polygon_area_m2: f64,
    /// New-area pieces thinner than this on average (2·area / perimeter) are dropped, m.
    pub min_new_width_m: f64,
    /// Douglas–Peucker tolerance applied to new boundary, metres.
    pub simplify_tolerance_m: f64,
    /// Free-free cracks narrower than this are closed, metres (0 = off).
    pub crack_width_m: f64,
    /// Largest simplification tolerance for walls (their σ is used up to this), metres
    /// (0 = no compaction).
    pub solid_simplify_max_m: f64,
    /// Free runs between two walls whose ends are closer than this are wall, metres: the
    /// scan's `max_gap_m` (0 = off).
    pub wall_gap_m: f64,
    /// A local wall lying inside the global map's free space, further than this from its
    /// walls, is an obstacle the map missed (a pole between two earlier rays): a band
    /// behind it is cut out of the map, metres (0 = off).
    pub carve_clearance_m: f64,
    /// Where a scan sees the other face of a known wall (a partition thinner than the fuse
    /// depth) closer to it than this, or past it, a band this deep is kept behind the known
    /// face, metres: each face may be placed up to the scan's false-free tolerance beyond its
    /// surface, and without it the two could cross and the wall get a hole (0 = off; at
    /// most `fuse_max_m`).
    pub thin_wall_band_m: f64,
}

impl Default for MergeConfig {
    fn default() -> Self {
        Self {
            fuse_sigmas: 3.0,
            fuse_min_m: 0.02,
            fuse_max_m: 0.08,
            fuse_max_angle_rad: 35f64.to_radians(),
            refine_ratio: 0.7,
            match_max_m: 0.25,
            min_new_area_m2: 2e-4,
            min_polygon_area_m2: 0.01,
            min_new_width_m: 0.003,
            simplify_tolerance_m: 0.002,
            crack_width_m: 0.01,
            solid_simplify_max_m: 0.01,
            wall_gap_m: 0.15,
            carve_clearance_m: 0.1,
            thin_wall_band_m: 0.03,
        }
    }
}

/// A merge parameter out of its range (found when the config is loaded, never as a panic
/// deep inside a merge).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("[merge] {0}")]
pub struct MergeConfigError(pub &'static str);

impl MergeConfig {
    /// Checks every parameter: finite, non-negative, and `min ≤ max` pairs in order.
    ///
    /// ```
    /// use shared_map::MergeConfig;
    /// assert!(MergeConfig::default().validate().is_ok());
    /// let bad = MergeConfig { fuse_min_m: 0.2, fuse_max_m: 0.1, ..MergeConfig::default() };
    /// assert!(bad.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<(), MergeConfigError> {
        let all = [
            self.fuse_sigmas,
            self.fuse_min_m,
            self.fuse_max_m,
            self.fuse_max_angle_rad,
            self.refine_ratio,
            self.match_max_m,
            self.min_new_area_m2,
            self.min_polygon_area_m2,
            self.min_new_width_m,
            self.simplify_tolerance_m,
            self.crack_width_m,
            self.solid_simplify_max_m,
            self.wall_gap_m,
            self.carve_clearance_m,
            self.thin_wall_band_m,
        ];
        if all.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(MergeConfigError("every parameter must be finite and ≥ 0"));
        }
        if self.thin_wall_band_m > self.fuse_max_m {
            return Err(MergeConfigError("thin_wall_band_m must be ≤ fuse_max_m"));
        }
        if self.fuse_min_m > self.fuse_max_m {
            return Err(MergeConfigError("fuse_min_m must not exceed fuse_max_m"));
        }
        if self.solid_simplify_max_m > 0.0 && self.simplify_tolerance_m > self.solid_simplify_max_m
        {
            return Err(MergeConfigError(
                "simplify_tolerance_m must not exceed solid_simplify_max_m",
            ));
        }
        if self.fuse_max_angle_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(MergeConfigError("fuse_max_angle_rad must be below 90°"));
        }
        if self.fuse_max_m > 1.0 || self.match_max_m > 5.0 {
            return Err(MergeConfigError("fuse_max_m ≤ 1 m and match_max_m ≤ 5 m"));
        }
        Ok(())
    }

    fn fuse_depth(&self, sigma_m: f64) -> f64 {
        (self.fuse_sigmas * sigma_m).clamp(self.fuse_min_m, self.fuse_max_m)
    }
}

/// What a merge did (for logs, stats and tests).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MergeStats {
    /// Net area change of the global map, m² (negative when a retraction removed more
    /// than the scan added).
    pub added_area_m2: f64,
    /// Area of dropped slivers, m².
    pub dropped_area_m2: f64,
    /// Global wall edges that the local scan saw again.
    pub reinforced_edges: usize,
    /// Of those, the ones seen clearly more precisely, which the scan may move.
    pub refined_edges: usize,
    /// Local walls the global map was cut back to.
    pub retracted_edges: usize,
    /// Local walls seen inside the global map's free space, cut into it as obstacles.
    pub carved_edges: usize,
    /// Global free edges relabelled solid because a wall was seen just behind them.
    pub resolved_free_edges: usize,
    /// Thin free-free cracks and sliver holes closed.
    pub cracks_closed: usize,
    /// Free runs between walls narrower than the wall gap, relabelled as wall.
    pub wall_gaps_closed: usize,
    /// Bands laid behind global walls.
    pub bands: usize,
    /// Thin-wall bands laid (a scan saw the other face of a known wall close to it).
    pub thin_wall_bands: usize,
    /// New-area pieces added.
    pub pieces_added: usize,
    /// New-area pieces dropped as slivers.
    pub pieces_dropped: usize,
    /// Booleans run inside a window around the scan (see [`crate::window`]).
    pub windowed_booleans: usize,
    /// Booleans run over the whole map (the reference merge, or a window that could not
    /// represent the case).
    pub whole_booleans: usize,
    /// 1 when the scan lay wholly inside the map, clear of its boundary, and the new-area
    /// boolean was skipped (it adds nothing); the reference always runs it.
    pub inside_map: usize,
    /// 1 when nothing moved (no retraction, carving, new area, dropped crumb or closed
    /// crack, no free edge turned wall) and crack unzipping and compaction were skipped
    /// (deferred to the next merge that moves something).
    pub unchanged: usize,
}

/// The merged region and what happened.
#[derive(Debug, Clone, PartialEq)]
pub struct MergeOutcome {
    /// The new global region.
    pub region: SafeRegion,
    /// Statistics.
    pub stats: MergeStats,
}

#[derive(Debug, Clone, Copy)]
struct Bbox {
    min: Point2,
    max: Point2,
}

impl Bbox {
    fn of(points: impl Iterator<Item = Point2>) -> Option<Self> {
        points.fold(None, |b: Option<Bbox>, p| {
            Some(match b {
                None => Bbox { min: p, max: p },
                Some(b) => Bbox {
                    min: Point2::new(b.min.x.min(p.x), b.min.y.min(p.y)),
                    max: Point2::new(b.max.x.max(p.x), b.max.y.max(p.y)),
                },
            })
        })
    }

    fn grown(self, d: f64) -> Self {
        Bbox { min: self.min - Point2::new(d, d), max: self.max + Point2::new(d, d) }
    }

    fn contains(&self, p: Point2) -> bool {
        self.min.x <= p.x && p.x <= self.max.x && self.min.y <= p.y && p.y <= self.max.y
    }

    fn overlaps(&self, o: &Bbox) -> bool {
        self.min.x <= o.max.x
            && o.min.x <= self.max.x
            && self.min.y <= o.max.y
            && o.min.y <= self.max.y
    }
}

/// Solid edges of a region (the local one, or the global one near a scan) bucketed on a
/// grid for "which walls are near" queries.
struct WallIndex {
    cell: f64,
    walls: Vec<(Point2, Point2, f64)>,
    buckets: HashMap<(i64, i64), Vec<u32>>,
}

impl WallIndex {
    fn new(region: &SafeRegion, cell: f64) -> Self {
        Self::near(region, None, cell)
    }

    /// Every edge of `region`, free ones too (σ 0): for "does this cross the boundary".
    fn boundary(region: &SafeRegion, cell: f64) -> Self {
        let walls = region.edges().map(|e| (e.a, e.b, 0.0)).collect();
        Self::filed(walls, cell)
    }

    /// The walls of `region` whose bounding box meets `near` (all of them for `None`).
    fn near(region: &SafeRegion, near: Option<&Bbox>, cell: f64) -> Self {
        let walls: Vec<(Point2, Point2, f64)> = region
            .edges()
            .filter(|e| {
                near.is_none_or(|n| Bbox::of([e.a, e.b].into_iter()).is_some_and(|b| b.overlaps(n)))
            })
            .filter_map(|e| e.label.sigma_m().map(|s| (e.a, e.b, s)))
            .collect();
        Self::filed(walls, cell)
    }

    fn filed(walls: Vec<(Point2, Point2, f64)>, cell: f64) -> Self {
        let mut buckets: HashMap<(i64, i64), Vec<u32>> = HashMap::new();
        // Filed under the cells each wall passes (not its bounding box: see `cells`).
        for (i, &(a, b, _)) in walls.iter().enumerate() {
            for key in cells_along(a, b, 0.0, cell) {
                buckets.entry(key).or_default().push(u32::try_from(i).unwrap_or(u32::MAX));
            }
        }
        Self { cell, walls, buckets }
    }

    /// The label for free edge `a → b` if a local wall of the same orientation runs just
    /// behind it (on its right, within the fuse depth of that wall, along at least half
    /// of the edge).
    fn wall_behind(
        &self,
        a: Point2,
        b: Point2,
        cfg: &MergeConfig,
        cos_max: f64,
    ) -> Option<EdgeLabel> {
        let len = a.distance(b);
        if len < 1e-9 {
            return None;
        }
        let dir = (b - a) * (1.0 / len);
        let normal = dir.right_normal();
        let mut best: Option<f64> = None;
        let mut covered = 0.0;
        for (i, same) in self.alongside(a, b, cfg.fuse_max_m, cos_max) {
            let (p, q, sigma) = self.walls[i];
            if !same {
                continue;
            }
            let depth = cfg.fuse_depth(sigma);
            let offsets = [(p - a).dot(normal), (q - a).dot(normal)];
            if offsets.iter().any(|&o| o < -depth * 0.5 || o > depth) {
                continue;
            }
            let (t0, t1) = ((p - a).dot(dir), (q - a).dot(dir));
            covered += (t0.max(t1).min(len) - t0.min(t1).max(0.0)).max(0.0);
            best = Some(best.map_or(sigma, |s: f64| s.min(sigma)));
        }
        (covered >= 0.5 * len).then_some(()).and(best).map(|sigma| {
            let mut label = EdgeLabel::solid(sigma);
            if let EdgeLabel::Solid { sigma_mm, .. } = &mut label {
                *sigma_mm = sigma_mm.saturating_add(1);
            }
            label
        })
    }

    /// `true` when some wall comes within `dist` of the segment `a → b`.
    fn any_within(&self, a: Point2, b: Point2, dist: f64) -> bool {
        cells_along(a, b, dist, self.cell).into_iter().any(|key| {
            self.buckets.get(&key).is_some_and(|ids| {
                ids.iter().any(|&i| {
                    let (p, q, _) = self.walls[i as usize];
                    segment_distance(a, b, p, q) <= dist
                })
            })
        })
    }

    /// Local walls running along `(a, b)` within `dist` and `cos_max` of its direction:
    /// `(index, same orientation?)`.
    fn alongside(&self, a: Point2, b: Point2, dist: f64, cos_max: f64) -> Vec<(usize, bool)> {
        let dir = (b - a).normalized();
        let mut found: Vec<(usize, bool)> = Vec::new();
        // A wall whose midpoint lies within `dist` of (a, b) passes a cell within `dist`.
        for key in cells_along(a, b, dist, self.cell) {
            for &i in self.buckets.get(&key).map(Vec::as_slice).unwrap_or(&[]) {
                let i = i as usize;
                if found.iter().any(|&(j, _)| j == i) {
                    continue;
                }
                let (p, q, _) = self.walls[i];
                if point_segment_distance((p + q) * 0.5, a, b) > dist {
                    continue;
                }
                let c = dir.dot((q - p).normalized());
                if c >= cos_max || c <= -cos_max {
                    found.push((i, c > 0.0));
                }
            }
        }
        found
    }
}

/// The band behind the wall edge `a → b` (free space on its left): a rectangle of depth
/// `depth` on the right, lengthened by `extend` at both ends (so bands of neighbouring
/// edges overlap at convex corners). Counter-clockwise; its last edge runs along `b → a`.
fn band(a: Point2, b: Point2, depth: f64, extend: f64) -> [Point2; 4] {
    let u = (b - a).normalized();
    let n = u.right_normal();
    let (a, b) = (a - u * extend, b + u * extend);
    [a, a + n * depth, b + n * depth, b]
}

/// Polygons of `region` whose bounding box meets `bb`.
fn polygons_near(region: &SafeRegion, bb: &Bbox) -> Vec<usize> {
    (0..region.polygons().len())
        .filter(|&i| {
            Bbox::of(region.polygons()[i].outer.vertices().iter().copied())
                .is_some_and(|b| b.overlaps(bb))
        })
        .collect()
}

/// Merges `local` into `global`. Never fails; see the module docs for the guarantees.
///
/// Its booleans run inside windows around the scan, so the cost follows the scan, not the
/// map; [`merge_reference`] is the same merge over the whole map, and a differential
/// test holds the two together.
pub fn merge(global: &SafeRegion, local: &SafeRegion, cfg: &MergeConfig) -> MergeOutcome {
    merge_with(global, local, cfg, true)
}

/// [`merge`] as it was before windows: every boolean over the whole map. The reference
/// the windowed merge is tested against (and its baseline in the benchmark).
pub fn merge_reference(global: &SafeRegion, local: &SafeRegion, cfg: &MergeConfig) -> MergeOutcome {
    merge_with(global, local, cfg, false)
}

/// Clip shapes of a boolean: points and the tag of each edge.
type Shape = (Vec<Point2>, Vec<Tag>);

/// Slack between a window and the shapes it holds, metres (keeps them off its border);
/// where a window cannot represent the case (a needle spike crossing its border, an edge
/// nearly touching one that crosses it), the next, wider one is tried, then the whole map.
const WINDOW_MARGINS_M: [f64; 3] = [0.01, 0.08, 0.5];

/// `region` split by the first window around `bb` that can represent it.
fn split_near(region: &SafeRegion, bb: Bbox) -> Option<window::Split> {
    WINDOW_MARGINS_M.iter().find_map(|&m| {
        let bb = bb.grown(m);
        window::split(region, &Window::around(bb.min, bb.max, region)?)
    })
}

/// `rule` applied to `region` and `shapes`: inside a window around the shapes when
/// `windowed` and the window can represent the case, else over the whole region.
fn boolean_near(
    region: &SafeRegion,
    shapes: &[Shape],
    rule: OverlayRule,
    windowed: bool,
    stats: &mut MergeStats,
) -> SafeRegion {
    let shape_vertices: usize = shapes.iter().map(|s| s.0.len()).sum();
    let add_shapes = |b: &mut Boolean| {
        for (points, tags) in shapes {
            b.add_ring(points, |i| tags[i], ShapeType::Clip);
        }
    };
    if windowed
        && let Some(bb) = Bbox::of(shapes.iter().flat_map(|s| s.0.iter().copied()))
        && let Some(out) = WINDOW_MARGINS_M.iter().find_map(|&m| {
            let bb = bb.grown(m);
            let w = Window::around(bb.min, bb.max, region)?;
            let split = window::split(region, &w)?;
            let inside: usize = split.inside.iter().map(|r| r.points.len()).sum();
            let mut b = Boolean::new(inside + shape_vertices);
            for r in &split.inside {
                b.add_ring(&r.points, |i| r.tags[i], ShapeType::Subject);
            }
            add_shapes(&mut b);
            window::stitch(split, &b.run(rule))
        })
    {
        stats.windowed_booleans += 1;
        return out;
    }
    stats.whole_booleans += 1;
    let mut b = Boolean::new(region.vertex_count() + shape_vertices);
    b.add_region(region, ShapeType::Subject);
    add_shapes(&mut b);
    overlay::into_region(b.run(rule))
}

fn merge_with(
    global: &SafeRegion,
    local: &SafeRegion,
    cfg: &MergeConfig,
    windowed: bool,
) -> MergeOutcome {
    let mut stats = MergeStats::default();
    let Some(local_box) = Bbox::of(local.edges().map(|e| e.a)) else {
        return MergeOutcome { region: global.clone(), stats };
    };
    let near_box = local_box.grown(cfg.match_max_m + cfg.fuse_max_m);
    let index = WallIndex::new(local, cfg.match_max_m.max(0.1));
    let local_walls: Vec<EdgeLabel> =
        local.edges().filter(|e| e.label.is_solid()).map(|e| e.label).collect();
    let cos_max = cfg.fuse_max_angle_rad.cos();

    // 1. Fuse: reinforce re-seen walls, collect bands and retractions.
    let mut reinforced = global.clone();
    let mut bands: Vec<([Point2; 4], EdgeLabel)> = Vec::new();
    let mut retract_depth = vec![0.0f64; index.walls.len()];
    for &pi in &polygons_near(global, &near_box) {
        let poly = &mut reinforced.polygons_mut()[pi];
        for ring in std::iter::once(&mut poly.outer).chain(poly.holes.iter_mut()) {
            if !Bbox::of(ring.vertices().iter().copied()).is_some_and(|b| b.overlaps(&near_box)) {
                continue;
            }
            let n = ring.len();
            let verts = ring.vertices().to_vec();
            // Wall run lengths of the ring as it came (the loop relabels free edges it
            // resolves), computed for the rings where a band needs one.
            let labels = ring.labels().to_vec();
            let mut runs: Option<Vec<f64>> = None;
            for i in 0..n {
                let (a, b) = (verts[i], verts[next_index(i, n)]);
                let eb = Bbox::of([a, b].into_iter()).unwrap_or_else(|| unreachable!());
                if !eb.overlaps(&near_box) {
                    continue;
                }
                let EdgeLabel::Solid { observations, sigma_mm } = ring.labels()[i] else {
                    // A free edge with a freshly seen wall just behind it is resolved: what
                    // lies beyond is that wall (a sliver thinner than the fuse depth).
                    if let Some(label) = index.wall_behind(a, b, cfg, cos_max) {
                        ring.labels_mut()[i] = label;
                        stats.resolved_free_edges += 1;
                    }
                    continue;
                };
                let sigma_e = f64::from(sigma_mm) / 1000.0;
                let depth = cfg.fuse_depth(sigma_e);
                let normal = (b - a).normalized().right_normal();
                let found = index.alongside(a, b, cfg.match_max_m, cos_max);
                // Same-orientation local walls: `offset` = how far behind `e` they lie.
                let mut reinforce = false;
                let mut refine: Vec<(usize, f64)> = Vec::new();
                // The other face of a thin wall nearest to `e` (how far behind it; infinite
                // when no local wall faces `e` within the fuse depth).
                let mut other_face = f64::INFINITY;
                for &(f, same) in &found {
                    let (p, q, sigma_f) = index.walls[f];
                    let offset = ((p + q) * 0.5 - a).dot(normal);
                    if !same {
                        if offset.abs() <= depth {
                            other_face = other_face.min(offset);
                        }
                        continue;
                    }
                    if sigma_f <= cfg.refine_ratio * sigma_e && offset >= -depth {
                        // Clearly better evidence, up to `match_max_m` beyond the wall.
                        refine.push((f, offset));
                    } else if offset.abs() <= depth {
                        reinforce = true;
                    }
                }
                if reinforce || !refine.is_empty() {
                    ring.labels_mut()[i] =
                        EdgeLabel::Solid { observations: observations.saturating_add(1), sigma_mm };
                    stats.reinforced_edges += 1;
                }
                if refine.is_empty() {
                    if other_face.is_finite() {
                        // The other face of a thin wall: the room beyond must not be cut
                        // by a full band, but where the two faces' noisy placements come
                        // closer than the thin band (or cross), it keeps a wall between.
                        let depth = cfg.thin_wall_band_m;
                        if depth > 0.0 && other_face < depth {
                            stats.thin_wall_bands += 1;
                            bands.push((band(a, b, depth, depth * 0.5), ring.labels()[i]));
                        }
                    } else {
                        // A short piece of wall may be all there is of a thin object (a
                        // pole's cap): how deep it goes is unknown, so the deepest band.
                        let run = runs.get_or_insert_with(|| solid_run_lengths(&verts, &labels))[i];
                        let depth = if run < 2.0 * cfg.fuse_max_m { cfg.fuse_max_m } else { depth };
                        bands.push((band(a, b, depth, depth * 0.5), ring.labels()[i]));
                    }
                    continue;
                }
                stats.refined_edges += 1;
                for (f, _) in refine {
                    let (p, q, sigma_f) = index.walls[f];
                    let n_f = (q - p).normalized().right_normal();
                    let behind = (a - p).dot(n_f).max((b - p).dot(n_f)).max(0.0);
                    let d = (behind + 2.0 * sigma_f).min(cfg.fuse_max_m);
                    retract_depth[f] = retract_depth[f].max(d);
                }
            }
        }
    }
    stats.bands = bands.len();
    // Only bands that reach the scan can cut it: a band whose boundary comes nowhere near
    // an edge of `L` (two grid units: the boolean snaps) lies wholly outside `L` (dropped:
    // `L − band = L`), wholly inside `L`, or holds a whole polygon of `L` (both kept).
    // Most bands lie behind walls the scan did not see; leaving them out of the boolean
    // below changes nothing in its result and spares it their crossings with one another.
    let boundary = WallIndex::boundary(local, cfg.match_max_m.max(0.1));
    bands.retain(|(b, _)| {
        (0..4).any(|i| boundary.any_within(b[i], b[(i + 1) % 4], 2e-4))
            || local.contains(b[0])
            || local.polygons().iter().any(|p| {
                p.outer.vertices().first().is_some_and(|&v| crate::geom::point_in_ring(v, b))
            })
    });

    // Retraction: cut the global map back to precisely seen walls.
    let retractions: Vec<usize> =
        (0..retract_depth.len()).filter(|&f| retract_depth[f] > 0.0).collect();
    stats.retracted_edges = retractions.len();
    let base = if retractions.is_empty() {
        reinforced
    } else {
        let rects: Vec<Shape> = retractions
            .iter()
            .map(|&f| {
                let (p, q, _) = index.walls[f];
                // The last edge lies on the local wall: if it becomes boundary, it is
                // that wall.
                let label = Tag::Label(local_walls[f]);
                (
                    band(p, q, retract_depth[f], 0.0).to_vec(),
                    vec![Tag::Cut, Tag::Cut, Tag::Cut, label],
                )
            })
            .collect();
        boolean_near(&reinforced, &rects, OverlayRule::Difference, windowed, &mut stats)
    };

    let base =
        carve_missed_obstacles(base, &index, &local_walls, &near_box, cfg, windowed, &mut stats);

    // 2. New area D = L − (G ∪ bands), with G's and the bands' edges tagged as cuts.
    // A scan wholly inside the map, clear of its boundary, adds nothing (D ⊆ L − G = ∅): a
    // rescan from known ground skips the boolean. The reference runs it, so the
    // differential test holds the shortcut to it.
    let pieces = if windowed && lies_inside(local, &base, &local_box, &boundary) {
        stats.inside_map = 1;
        Vec::new()
    } else {
        // Only G's share of a window around L can meet L.
        let mut diff = Boolean::new(local.vertex_count() + bands.len() * 4 + 64);
        diff.add_region(local, ShapeType::Subject);
        let clipped = windowed.then(|| split_near(&base, local_box)).flatten();
        if let Some(split) = &clipped {
            stats.windowed_booleans += 1;
            for ring in &split.inside {
                diff.add_ring(&ring.points, |_| Tag::Cut, ShapeType::Clip);
            }
        } else {
            stats.whole_booleans += 1;
            for &pi in &polygons_near(&base, &near_box) {
                for ring in base.polygons()[pi].rings() {
                    diff.add_ring(ring.vertices(), |_| Tag::Cut, ShapeType::Clip);
                }
            }
        }
        for (b, label) in &bands {
            diff.add_ring(b, |_| Tag::Band(*label), ShapeType::Clip);
        }
        diff.run(OverlayRule::Difference)
    };

    // 3. Drop slivers and what lies behind known walls, simplify what is new. A piece
    // bounded by bands but never by the global map lies behind a wall (noise, or a view
    // through a gap too narrow to resolve) — unless the scan does not touch the map at all
    // (a robot somewhere new): then its largest piece is the scan's own body.
    let is_band = |t: &Tag| matches!(t, Tag::Band(_));
    let touches_map = |p: &TaggedPolygon| p.iter().any(|r| r.tags.contains(&Tag::Cut));
    let detached_scan = !pieces.iter().any(touches_map);
    let body = if detached_scan {
        (0..pieces.len())
            .max_by(|&a, &b| tagged_area(&pieces[a]).total_cmp(&tagged_area(&pieces[b])))
    } else {
        None
    };
    let mut kept: Vec<TaggedPolygon> = Vec::new();
    for (pi, piece) in pieces.into_iter().enumerate() {
        let area = tagged_area(&piece);
        let behind_wall = Some(pi) != body
            && !touches_map(&piece)
            && piece.iter().any(|r| r.tags.iter().any(is_band));
        if behind_wall || is_sliver(&piece, cfg) {
            stats.pieces_dropped += 1;
            stats.dropped_area_m2 += area;
        } else {
            stats.pieces_added += 1;
            kept.push(piece.iter().map(|r| simplify_tagged(r, cfg.simplify_tolerance_m)).collect());
        }
    }

    // 4. Union.
    let region = if kept.is_empty() {
        base
    } else {
        let shapes: Vec<Shape> = kept.into_iter().flatten().map(|r| (r.points, r.tags)).collect();
        boolean_near(&base, &shapes, OverlayRule::Union, windowed, &mut stats)
    };
    let (dropped, cracks) = (stats.pieces_dropped, stats.cracks_closed);
    let region = fill_slivers(drop_small_polygons(region, cfg, &mut stats), cfg, &mut stats);
    // Nothing moved and no free edge turned wall (reinforcement only counts sightings,
    // which compaction does not read): tidying is deferred to the next merge that moves
    // something (not a no-op: the last merge's wall-gap relabels may let runs join).
    let moved = stats.retracted_edges > 0
        || stats.carved_edges > 0
        || stats.pieces_added > 0
        || stats.pieces_dropped > dropped
        || stats.cracks_closed > cracks
        || stats.resolved_free_edges > 0;
    // Compaction stays over whole rings (a windowed one, tried in 4d2658b, left walls
    // away from scans as jagged as they came and made 32-robot decisions' p95 3× slower).
    let region = if moved {
        tidy_near(region, &near_box, cfg, &mut stats)
    } else {
        stats.unchanged = 1;
        region
    };
    let region = close_wall_gaps(region, &near_box, cfg, &mut stats);
    stats.added_area_m2 = if moved { region.area() - global.area() } else { 0.0 };
    MergeOutcome { region, stats }
}

/// How far a scan's boundary must keep from the map's for [`lies_inside`], metres: well
/// clear of the booleans' 0.1 mm snapping, so the boolean it stands for finds nothing.
const INSIDE_CLEARANCE_M: f64 = 1e-3;

/// `true` when every polygon of `inner` lies inside `outer`, its boundary at least
/// [`INSIDE_CLEARANCE_M`] from `outer`'s. With the two boundaries apart, each ring lies
/// wholly inside or wholly outside the other region: `inner` is covered when a vertex of
/// each of its polygons is inside `outer` and no ring of `outer` lies inside `inner` (a
/// hole or island of the map the scan would surround). `inner_boundary` holds every edge
/// of `inner` (`WallIndex::boundary`). Costs one pass over `outer`'s edges, a containment
/// test per polygon of `inner`, and a test against `inner` for each ring of `outer` near it.
fn lies_inside(
    inner: &SafeRegion,
    outer: &SafeRegion,
    inner_box: &Bbox,
    inner_boundary: &WallIndex,
) -> bool {
    let reach = inner_box.grown(INSIDE_CLEARANCE_M);
    let near =
        |a: Point2, b: Point2| Bbox::of([a, b].into_iter()).is_some_and(|e| e.overlaps(&reach));
    !inner.is_empty()
        && !outer
            .edges()
            .any(|e| near(e.a, e.b) && inner_boundary.any_within(e.a, e.b, INSIDE_CLEARANCE_M))
        && inner
            .polygons()
            .iter()
            .all(|p| p.outer.vertices().first().is_some_and(|&v| outer.contains(v)))
        && !outer.rings().any(|r| {
            r.vertices().first().is_some_and(|&v| inner_box.contains(v) && inner.contains(v))
        })
}

/// For each edge of the ring `verts` labelled `labels`, the length of the run of
/// consecutive solid edges it belongs to (0 for free edges).
fn solid_run_lengths(verts: &[Point2], labels: &[EdgeLabel]) -> Vec<f64> {
    let n = labels.len();
    let lengths: Vec<f64> = (0..n).map(|i| verts[i].distance(verts[next_index(i, n)])).collect();
    let mut out = vec![0.0; n];
    if labels.iter().all(|l| l.is_solid()) {
        let total = lengths.iter().sum();
        out.fill(total);
        return out;
    }
    // Start just after a free edge so no run is cut by the wrap.
    let start = (0..n).find(|&i| labels[i].is_free()).map_or(0, |i| (i + 1) % n);
    let mut run: Vec<usize> = Vec::new();
    for k in 0..=n {
        let i = (start + k) % n;
        if k < n && labels[i].is_solid() {
            run.push(i);
            continue;
        }
        let total: f64 = run.iter().map(|&j| lengths[j]).sum();
        for &j in &run {
            out[j] = total;
        }
        run.clear();
    }
    out
}

/// Cuts obstacles the map missed back into it. A ray sensor can pass a pole narrower than
/// its bearing spacing, so an earlier scan may have claimed the pole's place as free; when
/// a later scan hits it, its wall lies deep inside known free space, where fusing never
/// looks (nothing there to fuse with). Such a wall — every point of it further than
/// `carve_clearance_m + fuse_sigmas·σ` from the map's walls (a far, noisy sighting of a
/// known wall lies up to k·σ in front of it; a free edge nearby is no reason to wait), and
/// inside the map — gets a band of the
/// largest fuse depth cut out behind it. The band's front is that wall; its sides and back are
/// unknown (free) until someone looks. Walls near the boundary are left to fusing and
/// retraction, which weigh precision.
fn carve_missed_obstacles(
    base: SafeRegion,
    index: &WallIndex,
    local_walls: &[EdgeLabel],
    near_box: &Bbox,
    cfg: &MergeConfig,
    windowed: bool,
    stats: &mut MergeStats,
) -> SafeRegion {
    if cfg.carve_clearance_m <= 0.0 || index.walls.is_empty() || base.is_empty() {
        return base;
    }
    let widest = index.walls.iter().map(|w| w.2).fold(0.0, f64::max);
    let reach = near_box.grown(cfg.carve_clearance_m + cfg.fuse_sigmas * widest);
    let boundary = WallIndex::near(&base, Some(&reach), cfg.carve_clearance_m.max(0.05));
    let carve: Vec<usize> = (0..index.walls.len())
        .filter(|&f| {
            let (p, q, sigma) = index.walls[f];
            // A far, noisy sighting of a known wall lies up to k·σ in front of it.
            let clearance = cfg.carve_clearance_m + cfg.fuse_sigmas * sigma;
            !boundary.any_within(p, q, clearance) && base.contains((p + q) * 0.5)
        })
        .collect();
    if carve.is_empty() {
        return base;
    }
    stats.carved_edges = carve.len();
    let rects: Vec<Shape> = carve
        .iter()
        .map(|&f| {
            let (p, q, _) = index.walls[f];
            // How deep the obstacle goes is unknown: the deepest band (a pole thinner
            // than that is cut out whole).
            let label = Tag::Label(local_walls[f]);
            (band(p, q, cfg.fuse_max_m, 0.0).to_vec(), vec![Tag::Cut, Tag::Cut, Tag::Cut, label])
        })
        .collect();
    boolean_near(&base, &rects, OverlayRule::Difference, windowed, stats)
}

/// Removes detached polygons smaller than `min_polygon_area_m2` (never the last one):
/// crumbs left where booleans cut thin spikes. Removing free area is always safe, and
/// such a crumb can neither be navigated nor explored.
fn drop_small_polygons(
    mut region: SafeRegion,
    cfg: &MergeConfig,
    stats: &mut MergeStats,
) -> SafeRegion {
    if region.polygons().len() < 2 {
        return region;
    }
    let before = region.polygons().len();
    let largest = region.polygons().iter().map(|p| p.area()).fold(0.0, f64::max);
    let (keep, drop): (Vec<_>, Vec<_>) = std::mem::take(region.polygons_vec_mut())
        .into_iter()
        .partition(|p| p.area() >= cfg.min_polygon_area_m2 || p.area() >= largest);
    stats.dropped_area_m2 += drop.iter().map(|p| p.area()).sum::<f64>();
    stats.pieces_dropped += before - keep.len();
    *region.polygons_vec_mut() = keep;
    region
}

type LabelledRing = (Vec<Point2>, Vec<EdgeLabel>);

/// Applies `edit` to every ring of the polygons near the merge. If any ring changed, all
/// of those polygons are re-normalised *together* (one boolean), so a ring that moved
/// across another polygon or hole is resolved as a union and the result stays valid.
/// Polygons away from the merge are untouched. Returns the number of rings changed.
fn edit_near(
    region: SafeRegion,
    near: &Bbox,
    mut edit: impl FnMut(&crate::region::Ring) -> Option<LabelledRing>,
) -> (SafeRegion, usize) {
    let (mut far, mut rings, mut changed) = (Vec::new(), Vec::new(), 0);
    for poly in region.polygons() {
        if !Bbox::of(poly.outer.vertices().iter().copied()).is_some_and(|b| b.overlaps(near)) {
            far.push(poly.clone());
            continue;
        }
        for ring in poly.rings() {
            match edit(ring) {
                Some(r) => {
                    changed += 1;
                    rings.push(r);
                }
                None => rings.push((ring.vertices().to_vec(), ring.labels().to_vec())),
            }
        }
    }
    if changed == 0 {
        return (region, 0);
    }
    far.extend(overlay::normalize(&rings).polygons().iter().cloned());
    (SafeRegion::from_polygons_unchecked(far), changed)
}

/// Labels of the kept vertices `keep` of a ring with `labels`: the edge leaving a kept
/// vertex replaces the original edges up to the next kept one; merged walls take the most
/// observations and the largest σ (a merged edge is as uncertain as its least certain part).
fn merged_labels(labels: &[EdgeLabel], keep: &[usize]) -> Vec<EdgeLabel> {
    let n = labels.len();
    keep.iter()
        .enumerate()
        .map(|(k, &i)| {
            let next = keep[(k + 1) % keep.len()];
            let mut l = labels[i];
            let mut j = (i + 1) % n;
            while j != next {
                l = match (l, labels[j]) {
                    (
                        EdgeLabel::Solid { observations: a, sigma_mm: sa },
                        EdgeLabel::Solid { observations: b, sigma_mm: sb },
                    ) => EdgeLabel::Solid { observations: a.max(b), sigma_mm: sa.max(sb) },
                    // Runs never mix kinds; if they did, "unknown" is the safe answer.
                    _ => EdgeLabel::Free,
                };
                j = (j + 1) % n;
            }
            l
        })
        .collect()
}

/// Fills holes that are only free edges and thinner than the crack width *everywhere*:
/// unexplored slivers between scans, not obstacles (anything seen there would have left a
/// solid edge), and no disc wider than `crack_width_m` fits in them, so filling one cannot
/// put free space further than half a crack width from known free space. Leaving them
/// would make the reachable region grow each into a barrier as wide as the robot. A small
/// but round unexplored hole (where a pole may stand between two rays) stays.
fn fill_slivers(mut region: SafeRegion, cfg: &MergeConfig, stats: &mut MergeStats) -> SafeRegion {
    if cfg.crack_width_m <= 0.0 {
        return region;
    }
    for poly in region.polygons_vec_mut() {
        let before = poly.holes.len();
        poly.holes.retain(|h| {
            if !h.labels().iter().all(|l| l.is_free()) {
                return true;
            }
            let area = -h.signed_area();
            let width = 2.0 * area / h.perimeter().max(1e-12);
            // 2·area/perimeter is a mean width; only candidates get the exact test.
            !(width < 2.0 * cfg.crack_width_m && thin_everywhere(h, cfg.crack_width_m))
        });
        stats.cracks_closed += before - poly.holes.len();
    }
    region
}

/// `true` when every point inside `ring` lies within `width / 2` of its boundary: the ring
/// minus, around each edge, the rectangle of half-width `width / 2` and, at each vertex, a
/// regular octagon inscribed in the disc of radius `width / 2` is empty. (Both lie within
/// `width / 2` of the boundary, so what they cover is at most what the rule allows.)
fn thin_everywhere(ring: &crate::region::Ring, width: f64) -> bool {
    let h = 0.5 * width;
    let pts = ring.vertices();
    let n = pts.len();
    let mut b = Boolean::new(n * 13);
    // Counter-clockwise for the positive fill rule (a hole ring runs clockwise).
    let mut inside = pts.to_vec();
    if crate::geom::signed_area(&inside) < 0.0 {
        inside.reverse();
    }
    b.add_ring(&inside, |_| Tag::Cut, ShapeType::Subject);
    for i in 0..n {
        let (a, c) = (pts[i], pts[(i + 1) % n]);
        let v = (c - a).normalized().right_normal();
        // a + v·h is on the right of a → c: this order runs counter-clockwise.
        b.add_ring(&[a + v * h, c + v * h, c - v * h, a - v * h], |_| Tag::Cut, ShapeType::Clip);
        let octagon: Vec<Point2> = (0..8)
            .map(|k| a + Point2::from_polar(h, f64::from(k) * std::f64::consts::FRAC_PI_4))
            .collect();
        b.add_ring(&octagon, |_| Tag::Cut, ShapeType::Clip);
    }
    b.run(OverlayRule::Difference).iter().map(tagged_area).sum::<f64>().abs() < 1e-8
}

/// Unzips thin free-free cracks in one ring (see [`remove_free_spikes`]); `None` when
/// nothing changed.
fn unzip_cracks(
    vertices: &[Point2],
    labels: &[EdgeLabel],
    cfg: &MergeConfig,
) -> Option<LabelledRing> {
    if cfg.crack_width_m <= 0.0 {
        return None;
    }
    let mut pts = vertices.to_vec();
    let mut free: Vec<bool> = labels.iter().map(|l| l.is_free()).collect();
    if !remove_free_spikes(&mut pts, &mut free, cfg.crack_width_m, 0.6) {
        return None;
    }
    // Kept vertices keep their outgoing label unless it now spans a removed tip.
    let mut new_labels = Vec::with_capacity(pts.len());
    let mut j = 0;
    for (k, p) in pts.iter().enumerate() {
        while vertices[j] != *p {
            j += 1;
        }
        new_labels.push(if free[k] { EdgeLabel::Free } else { labels[j] });
    }
    Some((pts, new_labels))
}

/// Simplifies one ring: solid runs with a tolerance of their own placement σ (a wiggle
/// smaller than the wall's uncertainty is noise, not shape), clamped to
/// `simplify_tolerance_m..=solid_simplify_max_m` (around a `thin_obstacle`, into what lies
/// behind them by at most `simplify_tolerance_m`); free runs with `simplify_tolerance_m`.
/// This is what keeps the vertex count proportional to the explored boundary. `None` when
/// nothing changed.
fn compact_ring(
    pts: &[Point2],
    labels: &[EdgeLabel],
    thin_obstacle: bool,
    cfg: &MergeConfig,
) -> Option<LabelledRing> {
    if cfg.solid_simplify_max_m <= 0.0 {
        return None;
    }
    let sigma = |i: usize| labels[i].sigma_m().unwrap_or(0.0);
    let solid = |i: usize| labels[i].is_solid();
    // Runs: same kind; solid runs also split where σ differs by more than 2×.
    let keep = crate::simplify::simplify_ring_with(
        pts,
        |i, j| {
            solid(i) == solid(j)
                && (!solid(i) || sigma(i).max(sigma(j)) <= 2.0 * sigma(i).min(sigma(j)))
        },
        |i| {
            if solid(i) {
                let tol = sigma(i).clamp(cfg.simplify_tolerance_m, cfg.solid_simplify_max_m);
                // Around a thin obstacle, a wall moves into what lies behind it by at most
                // the fine tolerance (dropping a vertex on the free side): a centimetre
                // there can be half a table leg. (Everywhere else it may move either way,
                // or compaction would shave σ/2 off every wall.)
                (tol, if thin_obstacle { cfg.simplify_tolerance_m } else { tol })
            } else {
                (cfg.simplify_tolerance_m, cfg.simplify_tolerance_m)
            }
        },
    );
    (keep.len() < pts.len())
        .then(|| (keep.iter().map(|&i| pts[i]).collect(), merged_labels(labels, &keep)))
}

/// Crack unzipping, then compaction, of every ring near the merge, re-normalised once.
fn tidy_near(
    region: SafeRegion,
    near: &Bbox,
    cfg: &MergeConfig,
    stats: &mut MergeStats,
) -> SafeRegion {
    let mut cracked = 0;
    let (region, _) = edit_near(region, near, |ring| {
        let unzipped = unzip_cracks(ring.vertices(), ring.labels(), cfg);
        cracked += usize::from(unzipped.is_some());
        let (pts, labels) = match &unzipped {
            Some((p, l)) => (p.as_slice(), l.as_slice()),
            None => (ring.vertices(), ring.labels()),
        };
        // A hole narrower than twice the deepest band, or smaller than 5 dm²: a pole, a
        // partition, a table leg.
        let area = -ring.signed_area();
        let thin = area > 0.0
            && (area < 0.05 || 2.0 * area / ring.perimeter().max(1e-12) < 2.0 * cfg.fuse_max_m);
        compact_ring(pts, labels, thin, cfg).or(unzipped)
    });
    stats.cracks_closed += cracked;
    region
}

/// Relabels as wall every run of free edges that lies between two walls, whose ends are
/// closer than `wall_gap_m` and that stays within a third of that of its chord: the rule
/// that makes one wall group of a scan (a robot cannot pass a narrower gap, and it is not
/// a frontier). A deep pocket behind a narrow mouth stays free. Labels only.
fn close_wall_gaps(
    mut region: SafeRegion,
    near: &Bbox,
    cfg: &MergeConfig,
    stats: &mut MergeStats,
) -> SafeRegion {
    if cfg.wall_gap_m <= 0.0 {
        return region;
    }
    for poly in region.polygons_mut() {
        if !Bbox::of(poly.outer.vertices().iter().copied()).is_some_and(|b| b.overlaps(near)) {
            continue;
        }
        for ring in std::iter::once(&mut poly.outer).chain(poly.holes.iter_mut()) {
            let n = ring.len();
            let Some(anchor) = (0..n).find(|&i| ring.labels()[i].is_solid()) else { continue };
            // (No `%` per step: a division per edge was most of this walk's time.)
            let mut i = next_index(anchor, n);
            let mut walked = 0;
            while walked < n {
                if !ring.labels()[i].is_free() {
                    i = next_index(i, n);
                    walked += 1;
                    continue;
                }
                // A free run from vertex `i` to vertex `j`, with walls on both sides.
                let start = i;
                let mut len = 0;
                while ring.labels()[i].is_free() && len < n {
                    i = next_index(i, n);
                    len += 1;
                }
                walked += len;
                let (a, b) = (ring.vertices()[start], ring.vertices()[i]);
                let before = ring.labels()[(start + n - 1) % n];
                let after = ring.labels()[i];
                // Shallow only: a deep pocket behind a narrow mouth is unexplored space.
                let shallow = || {
                    (0..=len).all(|k| {
                        point_segment_distance(ring.vertices()[(start + k) % n], a, b)
                            <= cfg.wall_gap_m / 3.0
                    })
                };
                if a.distance(b) < cfg.wall_gap_m
                    && shallow()
                    && let (Some(sa), Some(sb)) = (before.sigma_m(), after.sigma_m())
                {
                    let label = EdgeLabel::solid(sa.max(sb));
                    for k in 0..len {
                        ring.labels_mut()[(start + k) % n] = label;
                    }
                    stats.wall_gaps_closed += 1;
                }
            }
        }
    }
    region
}

/// Too small or too thin (2·area / perimeter) to be anything but noise.
fn is_sliver(piece: &TaggedPolygon, cfg: &MergeConfig) -> bool {
    let area = tagged_area(piece);
    let perimeter = crate::geom::perimeter(&piece[0].points);
    let width = if perimeter > 0.0 { 2.0 * area / perimeter } else { 0.0 };
    area < cfg.min_new_area_m2 || width < cfg.min_new_width_m
}

/// Simplifies the local-scan parts of a new-area ring; edges shared with the global map or
/// a band (tagged `Cut`) stay exactly where they are so the union closes without gaps.
fn simplify_tagged(ring: &TaggedRing, tolerance: f64) -> TaggedRing {
    let kind = |t: Tag| match t {
        Tag::Label(EdgeLabel::Solid { .. }) => Some(0u8),
        Tag::Label(EdgeLabel::Free) => Some(1),
        Tag::Cut | Tag::Band(_) => None,
    };
    let tags = &ring.tags;
    let keep = simplify_ring(&ring.points, tolerance, |i, j| {
        kind(tags[i]).is_some() && kind(tags[i]) == kind(tags[j])
    });
    // Only runs of one label kind merge, so label-only runs go through `merged_labels`.
    let labels: Vec<EdgeLabel> = tags.iter().map(|t| t.label()).collect();
    let merged = merged_labels(&labels, &keep);
    let new_tags = keep
        .iter()
        .zip(merged)
        .map(|(&i, l)| if matches!(tags[i], Tag::Label(_)) { Tag::Label(l) } else { tags[i] })
        .collect();
    TaggedRing { points: keep.iter().map(|&i| ring.points[i]).collect(), tags: new_tags }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::region::{Polygon, Ring};

    fn square(x0: f64, y0: f64, x1: f64, y1: f64, holes: &[[f64; 4]]) -> SafeRegion {
        let ring = |x0: f64, y0: f64, x1: f64, y1: f64, ccw: bool| {
            let mut v = vec![
                Point2::new(x0, y0),
                Point2::new(x1, y0),
                Point2::new(x1, y1),
                Point2::new(x0, y1),
            ];
            if !ccw {
                v.reverse();
            }
            Ring::uniform(v, EdgeLabel::Free).unwrap_or_else(|e| panic!("{e}"))
        };
        let holes = holes.iter().map(|h| ring(h[0], h[1], h[2], h[3], false)).collect();
        SafeRegion::new(vec![Polygon { outer: ring(x0, y0, x1, y1, true), holes }])
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn inside(inner: &SafeRegion, outer: &SafeRegion) -> bool {
        let bb = Bbox::of(inner.edges().map(|e| e.a)).unwrap_or_else(|| unreachable!());
        lies_inside(inner, outer, &bb, &WallIndex::boundary(inner, 0.25))
    }

    #[test]
    fn a_scan_is_inside_the_map_only_when_clear_of_its_boundary_and_holes() {
        let map = square(0.0, 0.0, 4.0, 4.0, &[[3.0, 3.0, 3.5, 3.5]]);
        assert!(inside(&square(1.0, 1.0, 2.5, 2.5, &[]), &map));
        // Within the clearance of the map's wall, beyond it, around its hole, in its hole,
        // and away from it.
        assert!(!inside(&square(1.0, 1.0, 3.9995, 2.5, &[]), &map));
        assert!(!inside(&square(1.0, 1.0, 4.2, 2.5, &[]), &map));
        assert!(!inside(&square(2.5, 2.5, 3.8, 3.8, &[]), &map));
        assert!(!inside(&square(3.1, 3.1, 3.4, 3.4, &[]), &map));
        assert!(!inside(&square(5.0, 5.0, 6.0, 6.0, &[]), &map));
        // A scan with a hole around the map's hole lies inside.
        assert!(inside(&square(2.5, 2.5, 3.8, 3.8, &[[2.9, 2.9, 3.6, 3.6]]), &map));
        assert!(!inside(&square(2.5, 2.5, 3.8, 3.8, &[[2.9, 2.9, 3.45, 3.45]]), &map));
        // Only the boundaries cross (the map's hole corner (3.0, 3.5) lies in the scan's
        // hole, so no ring of the map lies inside the scan).
        assert!(!inside(&square(2.5, 2.5, 3.8, 3.8, &[[2.9, 3.2, 3.6, 3.6]]), &map));
        // A scan of two polygons, one of them outside.
        let two = |far: bool| {
            let (a, b) = (square(0.5, 0.5, 1.5, 1.5, &[]), square(2.0, 0.5, 2.5, 1.0, &[]));
            let b = if far { square(5.0, 5.0, 6.0, 6.0, &[]) } else { b };
            SafeRegion::new([a.polygons(), b.polygons()].concat()).unwrap_or_else(|e| panic!("{e}"))
        };
        assert!(inside(&two(false), &map));
        assert!(!inside(&two(true), &map));
        // A map of two polygons (an island inside the hole): a scan on the island.
        let island = square(3.1, 3.1, 3.4, 3.4, &[]);
        let map2 = SafeRegion::new([map.polygons(), island.polygons()].concat())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(inside(&square(3.2, 3.2, 3.3, 3.3, &[]), &map2));
        assert!(!inside(&square(3.2, 3.2, 3.45, 3.3, &[]), &map2));
    }
}
