//! The local safe region from one 360° scan (seed §4.3.1, NBV free curves of §2.1).
//!
//! Steps, for bearings in counter-clockwise order:
//!
//! 1. **Per-bearing reading.** Samples below the minimum range are faults (no
//!    information); beyond the range limit they are out of range. A bearing is *in range*
//!    when at least as many samples are valid as out of range, with the mean of the valid
//!    samples as its range; *out of range* when more samples are out; a *fault* when all
//!    samples are faults. Faults are kept as a point at the minimum range with free edges:
//!    they claim nothing but the sensor's own dead zone. An angular gap between consecutive
//!    bearings wider than `max_bearing_gap_rad` is treated the same way, so unobserved
//!    sectors are never claimed.
//! 2. **Conservative placement.** The map may lie inside a wall by at most the false-free
//!    tolerance (5 cm). A wall point is pulled back along its ray just enough that a
//!    reading beyond the tolerance is a `confidence_sigmas`-σ event (default 3σ, 0.13 %):
//!    `margin = max(0, k·σ − tolerance)`, σ = σ(r)/√n of the *averaged* reading (see
//!    [`RangeNoise`]). Close, precise readings are used as measured (every millimetre of
//!    margin is coverage lost along every wall); far, noisy ones are pulled in (8.5 cm at
//!    2 m). "Out of range" gets the same treatment: near the limit a wall returns a
//!    majority of out-of-range samples often enough (seen in the property tests: a wall
//!    1.88 m away, 2 m limit), so free curves stop at `r_max − margin(r_max)` (1.92 m for
//!    5 samples of the VL53L0X). Measured on 5 × 4.5 m worlds from a dense scan grid, a fixed 1σ margin gave
//!    99.2–99.3 % coverage and a fixed 0.5σ margin let sparse far sightings put 24 cm² of
//!    map deeper than 5 cm into walls; this rule avoids both.
//! 3. **Clusters and groups.** Clusters are maximal runs of in-range bearings; the walk
//!    starts at the first in-range bearing after an out-of-range one (with wrap-around; all
//!    in range → one closed cluster; none → no cluster). Inside a cluster, consecutive points
//!    further apart than `max_gap_m` (≈ robot width: it cannot pass anyway) split *groups*;
//!    the straight edge across such a split is free (unknown), edges inside a group solid.
//! 4. **Polyline reduction** of each group (optional, [`crate::polyline`]).
//! 5. **Free curves** between clusters: from the last point of a cluster (range `r_a` at
//!    angle `θ_a`) to the first point of the next (`r_b`, `θ_b`), the boundary is
//!
//!    `r(θ) = min(r_max, r_a·e^{λ(θ−θ_a)}, r_b·e^{λ(θ_b−θ)})`, with `λ = tan τ`:
//!
//!    two logarithmic spirals and, where they would exceed the range, an arc of radius
//!    `r_max` — at most three pieces, as González-Baños & Latombe prove. It is sampled every
//!    `free_curve_step_rad` plus its exact kinks; chords of these outward-convex curves lie
//!    inside them, so the polyline is conservative. All out of range → a disc of `r_max`.
//!
//! The ring is star-shaped around the sensor, simplified (label-aware Douglas–Peucker) and
//! normalised through the boolean engine, so the result is always a valid region.

use crate::geom::{Point2, Pose2, wrap_tau};
use crate::label::EdgeLabel;
use crate::overlay;
use crate::polyline::{self, PolylineConfig};
use crate::region::SafeRegion;
use crate::sensor::RangeNoise;
use crate::simplify::simplify_ring;
use serde::{Deserialize, Serialize};
use std::f64::consts::TAU;

/// One raw sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum RangeReading {
    /// A reading, metres.
    Range(f64),
    /// Nothing within range.
    OutOfRange,
    /// Sensor error: no information.
    Fault,
}

/// All samples of one bearing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BearingReadings {
    /// Bearing in the robot frame, radians counter-clockwise from robot X.
    pub bearing_rad: f64,
    /// The samples.
    pub samples: Vec<RangeReading>,
}

/// A scan as the geometry needs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScanInput {
    /// Robot pose at the scan (map frame).
    pub pose: Pose2,
    /// Readings below this are faults, metres.
    pub range_min_m: f64,
    /// Readings beyond this are out of range, metres.
    pub range_max_m: f64,
    /// The bearings (any order; they are sorted counter-clockwise).
    pub bearings: Vec<BearingReadings>,
}

/// Parameters of local-region building. Defaults fit the seed's VL53L0X robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScanConfig {
    /// Incidence limit τ: beyond this angle between ray and wall normal a wall may go
    /// unseen, radians. Sets the spiral rate λ = tan τ.
    pub incidence_limit_rad: f64,
    /// Largest distance between consecutive points of one wall group, metres (≈ robot
    /// width).
    pub max_gap_m: f64,
    /// Consecutive points whose edge meets the ray more steeply than this (angle between
    /// ray and edge normal) are a step in depth, not one wall, radians.
    pub max_wall_incidence_rad: f64,
    /// Trust readings only up to this range, metres (e.g. 0.8 on the real arena); `None`
    /// trusts the scan's own maximum.
    pub range_trust_m: Option<f64>,
    /// Angular step of free-curve sampling ("free-edge detail"), radians.
    pub free_curve_step_rad: f64,
    /// Wider gaps between consecutive bearings are treated as unobserved, radians.
    pub max_bearing_gap_rad: f64,
    /// How deep the map may lie inside a wall (the false-free tolerance), metres.
    pub false_free_tolerance_m: f64,
    /// Walls are pulled back so a reading beyond the tolerance is this many σ away.
    pub confidence_sigmas: f64,
    /// Range noise model.
    pub noise: RangeNoise,
    /// Polyline reduction of wall groups; `None` keeps every point.
    pub polyline: Option<PolylineConfig>,
    /// Douglas–Peucker tolerance for the final ring, metres (0 = off).
    pub simplify_tolerance_m: f64,
}

impl Default for ScanConfig {
    fn default() -> Self {
        Self {
            incidence_limit_rad: 60f64.to_radians(),
            max_gap_m: 0.15,
            max_wall_incidence_rad: 80f64.to_radians(),
            range_trust_m: None,
            free_curve_step_rad: 4f64.to_radians(),
            max_bearing_gap_rad: 10f64.to_radians(),
            false_free_tolerance_m: 0.05,
            confidence_sigmas: 3.0,
            noise: RangeNoise::default(),
            polyline: None,
            simplify_tolerance_m: 0.002,
        }
    }
}

/// Why a scan cannot be turned into a region.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScanError {
    /// No bearings at all.
    #[error("scan has no bearings")]
    NoBearings,
    /// Pose not finite.
    #[error("scan pose is not finite")]
    BadPose,
    /// Sensor limits nonsensical.
    #[error("sensor range limits {min_m}..{max_m} m are invalid")]
    BadLimits {
        /// Minimum.
        min_m: f64,
        /// Maximum.
        max_m: f64,
    },
    /// A bearing is NaN or infinite.
    #[error("bearing {0} is not finite")]
    BadBearing(usize),
    /// Two bearings coincide.
    #[error("bearings {0} and {1} coincide")]
    DuplicateBearing(usize, usize),
    /// A range sample is NaN or infinite.
    #[error("bearing {0} has a non-finite range sample")]
    BadSample(usize),
    /// Configuration out of range.
    #[error("invalid scan configuration: {0}")]
    BadConfig(&'static str),
}

/// What one bearing contributed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum BearingKind {
    /// A wall point.
    Hit,
    /// Nothing in range.
    OutOfRange,
    /// No information (faulty samples or an unobserved sector).
    Fault,
}

/// A per-bearing averaged measurement in the map frame (for display and diagnostics).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeasuredPoint {
    /// Bearing angle in the map frame, radians.
    pub angle_rad: f64,
    /// What the bearing gave.
    pub kind: BearingKind,
    /// The averaged measured point (before the conservative margin); the sensor position
    /// for out-of-range bearings.
    pub point: Point2,
    /// Number of valid samples averaged.
    pub samples: usize,
}

/// Counts of one scan.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ScanStats {
    /// Bearings in range.
    pub hits: usize,
    /// Bearings out of range.
    pub out_of_range: usize,
    /// Bearings without information.
    pub faults: usize,
    /// Clusters (runs of in-range bearings).
    pub clusters: usize,
    /// Wall groups.
    pub groups: usize,
}

/// The local region of one scan.
#[derive(Debug, Clone, PartialEq)]
pub struct LocalRegion {
    /// The safe region seen from the scan pose.
    pub region: SafeRegion,
    /// Per-bearing averaged points.
    pub points: Vec<MeasuredPoint>,
    /// Counts.
    pub stats: ScanStats,
}

struct Bearing {
    angle: f64,
    kind: BearingKind,
    /// Range of the boundary vertex (after the margin); `range_min` for faults.
    placed_range: f64,
    /// σ of the averaged reading, metres.
    sigma: f64,
}

/// Builds the local safe region of `scan`.
///
/// In steps: bearings sorted counter-clockwise (`ccw_order`); each bearing's samples
/// averaged and placed (`read_bearings`); wide unobserved sectors closed with fault
/// points (`with_unobserved_gaps`); in-range bearings grouped into clusters
/// (`clusters`), each cluster a chain of walls and steps (`cluster_chain`) joined by free
/// curves (`boundary_ring`); the ring simplified (label-aware) and normalised through
/// the boolean engine.
pub fn local_region(scan: &ScanInput, cfg: &ScanConfig) -> Result<LocalRegion, ScanError> {
    validate(scan, cfg)?;
    let r_min = scan.range_min_m;
    let r_cap = cfg.range_trust_m.map_or(scan.range_max_m, |t| t.min(scan.range_max_m));
    // How far "out of range" may be trusted: a wall just inside the limit returns a
    // majority of out-of-range samples often enough, so free curves stop short of the
    // limit by the same margin a wall reading there would get — for the fewest samples
    // any bearing that saw out of range has (a scan may sample directions unevenly: a
    // continuous turn takes two readings of open space and five of a far wall).
    let saw_out = |b: &BearingReadings| {
        b.samples.iter().any(|s| match *s {
            RangeReading::OutOfRange => true,
            RangeReading::Range(r) => r > r_cap,
            RangeReading::Fault => false,
        })
    };
    let samples_for_free = scan
        .bearings
        .iter()
        .filter(|b| saw_out(b))
        .map(|b| b.samples.len())
        .min()
        .or_else(|| scan.bearings.iter().map(|b| b.samples.len()).max())
        .unwrap_or(1)
        .max(1);
    let ranges = Ranges {
        min_m: r_min,
        cap_m: r_cap,
        free_m: (r_cap - placement_margin_m(cfg, r_cap, samples_for_free)).max(r_min),
    };
    let order = ccw_order(scan)?;
    let mut stats = ScanStats::default();
    let (points, bearings) = read_bearings(scan, &order, cfg, &ranges, &mut stats);
    let bearings = with_unobserved_gaps(&bearings, cfg, r_min);
    let (ring, labels) = boundary_ring(&bearings, scan.pose.position, cfg, &ranges, &mut stats);
    let keep = simplify_ring(&ring, cfg.simplify_tolerance_m, |i, j| labels[i] == labels[j]);
    let ring_s: Vec<Point2> = keep.iter().map(|&i| ring[i]).collect();
    let labels_s: Vec<EdgeLabel> = keep.iter().map(|&i| labels[i]).collect();
    let region = overlay::normalize(&[(ring_s, labels_s)]);
    Ok(LocalRegion { region, points, stats })
}

/// The ranges one scan works with, metres: readings below `min_m` are faults, beyond
/// `cap_m` out of range; "out of range" is trusted out to `free_m`.
struct Ranges {
    min_m: f64,
    cap_m: f64,
    free_m: f64,
}

/// How far a reading at `r` metres averaged over `n` samples is pulled back along its ray:
/// `max(0, kσ/√n − tolerance)` (step 2 of the module docs). The wall lies somewhere between
/// `r − margin` and `r` (at `confidence_sigmas`); the region ends at the near end.
///
/// ```
/// use shared_map::scan::{ScanConfig, placement_margin_m};
/// let cfg = ScanConfig::default();
/// // Close, precise readings are used as measured; far, noisy ones are pulled in.
/// assert_eq!(placement_margin_m(&cfg, 1.0, 5), 0.0);
/// assert!((placement_margin_m(&cfg, 2.0, 5) - 0.0842).abs() < 1e-3);
/// ```
pub fn placement_margin_m(cfg: &ScanConfig, r: f64, n: usize) -> f64 {
    (cfg.confidence_sigmas * cfg.noise.sigma_m(r) / (n as f64).sqrt() - cfg.false_free_tolerance_m)
        .max(0.0)
}

/// Bearing indices sorted counter-clockwise from the first bearing; two bearings at the
/// same angle are an error.
fn ccw_order(scan: &ScanInput) -> Result<Vec<usize>, ScanError> {
    let b0 = scan.bearings[0].bearing_rad;
    let mut order: Vec<usize> = (0..scan.bearings.len()).collect();
    order.sort_by(|&i, &j| {
        wrap_tau(scan.bearings[i].bearing_rad - b0)
            .total_cmp(&wrap_tau(scan.bearings[j].bearing_rad - b0))
    });
    for w in order.windows(2) {
        let d = wrap_tau(scan.bearings[w[1]].bearing_rad - b0)
            - wrap_tau(scan.bearings[w[0]].bearing_rad - b0);
        if d < 1e-9 {
            return Err(ScanError::DuplicateBearing(w[0], w[1]));
        }
    }
    Ok(order)
}

/// Steps 1–2, per bearing in `order`: the samples averaged (a hit when valid readings are
/// at least as many as out-of-range ones), the boundary placed (a hit pulled back by its
/// margin, out of range at the trusted free range, a fault at the minimum range).
fn read_bearings(
    scan: &ScanInput,
    order: &[usize],
    cfg: &ScanConfig,
    ranges: &Ranges,
    stats: &mut ScanStats,
) -> (Vec<MeasuredPoint>, Vec<Bearing>) {
    let origin = scan.pose.position;
    let mut points = Vec::with_capacity(order.len());
    let mut bearings: Vec<Bearing> = Vec::with_capacity(order.len() + 4);
    // Headings far outside one turn are wrapped first (adding a turn to 2^56 rad changes
    // nothing, and the free-curve step would never end); ordinary ones are used as given
    // so results do not move in the last bit.
    let heading = if scan.pose.heading_rad.abs() > 2.0 * TAU {
        scan.pose.heading_rad.rem_euclid(TAU)
    } else {
        scan.pose.heading_rad
    };
    for &i in order {
        let b = &scan.bearings[i];
        let angle = heading + b.bearing_rad;
        let (mut valid_sum, mut valid, mut out) = (0.0, 0usize, 0usize);
        for s in &b.samples {
            match *s {
                RangeReading::Range(r) if r < ranges.min_m => {}
                RangeReading::Range(r) if r > ranges.cap_m => out += 1,
                RangeReading::Range(r) => {
                    valid_sum += r;
                    valid += 1;
                }
                RangeReading::OutOfRange => out += 1,
                RangeReading::Fault => {}
            }
        }
        let (kind, range, placed, sigma) = if valid > 0 && valid >= out {
            let r = valid_sum / valid as f64;
            let sigma = cfg.noise.sigma_m(r) / (valid as f64).sqrt();
            stats.hits += 1;
            (BearingKind::Hit, r, (r - placement_margin_m(cfg, r, valid)).max(ranges.min_m), sigma)
        } else if out > 0 {
            stats.out_of_range += 1;
            (BearingKind::OutOfRange, 0.0, ranges.free_m, 0.0)
        } else {
            stats.faults += 1;
            (BearingKind::Fault, ranges.min_m, ranges.min_m, 0.0)
        };
        points.push(MeasuredPoint {
            angle_rad: angle,
            kind,
            point: origin + Point2::from_polar(range, angle),
            samples: valid,
        });
        bearings.push(Bearing { angle, kind, placed_range: placed, sigma });
    }
    (points, bearings)
}

/// Unobserved sectors: an angular gap wider than `max_bearing_gap_rad` gets fault points
/// at both ends, so nothing is claimed inside it.
fn with_unobserved_gaps(bearings: &[Bearing], cfg: &ScanConfig, r_min: f64) -> Vec<Bearing> {
    let mut with_gaps: Vec<Bearing> = Vec::with_capacity(bearings.len() + 4);
    let n = bearings.len();
    for k in 0..n {
        let cur = &bearings[k];
        with_gaps.push(Bearing {
            sigma: cur.sigma,
            angle: cur.angle,
            kind: cur.kind,
            placed_range: cur.placed_range,
        });
        let next_angle = if k + 1 < n { bearings[k + 1].angle } else { bearings[0].angle + TAU };
        let gap = next_angle - cur.angle;
        if gap > cfg.max_bearing_gap_rad {
            let eps = (gap * 0.01).min(1e-3);
            for a in [cur.angle + eps, next_angle - eps] {
                with_gaps.push(Bearing {
                    angle: a,
                    kind: BearingKind::Fault,
                    placed_range: r_min,
                    sigma: 0.0,
                });
            }
        }
    }
    with_gaps
}

/// Step 3: runs of bearings that are not out of range (hits and faults), each starting
/// after an out-of-range bearing (one run all around when there is none).
fn clusters(bearings: &[Bearing]) -> Vec<Vec<usize>> {
    let is_in = |b: &Bearing| b.kind != BearingKind::OutOfRange;
    let n = bearings.len();
    let start = if bearings.iter().all(is_in) {
        0
    } else {
        (0..n).find(|&k| is_in(&bearings[k]) && !is_in(&bearings[(k + n - 1) % n])).unwrap_or(0)
    };
    let mut clusters: Vec<Vec<usize>> = Vec::new();
    let mut current: Vec<usize> = Vec::new();
    for j in 0..n {
        let k = (start + j) % n;
        if is_in(&bearings[k]) {
            current.push(k);
        } else if !current.is_empty() {
            clusters.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        clusters.push(current);
    }
    clusters
}

/// Steps 3–5: the boundary ring around `origin` with the label of each edge leaving a
/// vertex. Nothing seen anywhere: a disc of the trusted free range. One cluster all
/// around: its chain, closed by a wall or a step. Otherwise every cluster's chain, joined
/// to the next by a free curve.
fn boundary_ring(
    bearings: &[Bearing],
    origin: Point2,
    cfg: &ScanConfig,
    ranges: &Ranges,
    stats: &mut ScanStats,
) -> (Vec<Point2>, Vec<EdgeLabel>) {
    let mut ring: Vec<Point2> = Vec::new();
    let mut labels: Vec<EdgeLabel> = Vec::new();
    if bearings.iter().all(|b| b.kind == BearingKind::OutOfRange) {
        #[expect(
            clippy::cast_possible_truncation,
            clippy::cast_sign_loss,
            reason = "a step count: a positive, bounded length over a positive step, at least 1"
        )]
        let steps = (TAU / cfg.free_curve_step_rad).ceil().max(8.0) as usize;
        for k in 0..steps {
            ring.push(origin + Point2::from_polar(ranges.free_m, TAU * k as f64 / steps as f64));
            labels.push(EdgeLabel::Free);
        }
        return (ring, labels);
    }
    let clusters = clusters(bearings);
    stats.clusters = clusters.len();
    let closed = bearings.iter().all(|b| b.kind != BearingKind::OutOfRange);
    let walls = WallRules::new(cfg);
    let chains: Vec<Vec<PolarVertex>> = clusters
        .iter()
        .map(|cluster| cluster_chain(bearings, cluster, origin, &walls, cfg, stats))
        .collect();
    let push = |ring: &mut Vec<Point2>, labels: &mut Vec<EdgeLabel>, v: &PolarVertex| {
        ring.push(origin + Point2::from_polar(v.range, v.angle));
        labels.push(v.out);
    };
    if closed {
        // One cluster all around. The closing edge is a wall when the last and first
        // point form one group across the wrap; otherwise a step like any other.
        let chain = &chains[0];
        let (first, last) =
            (&bearings[clusters[0][0]], &bearings[clusters[0][clusters[0].len() - 1]]);
        let (fp, lp) = (
            origin + Point2::from_polar(first.placed_range, first.angle),
            origin + Point2::from_polar(last.placed_range, last.angle),
        );
        let joined = last.kind == BearingKind::Hit
            && first.kind == BearingKind::Hit
            && lp.distance(fp) <= cfg.max_gap_m
            && !walls.steep(origin, lp, fp);
        for v in chain {
            push(&mut ring, &mut labels, v);
        }
        if joined {
            if let Some(l) = labels.last_mut() {
                *l = EdgeLabel::solid(first.sigma.max(last.sigma));
            }
        } else if let (Some(a), Some(b)) = (chain.last(), chain.first()) {
            let mut b = *b;
            b.angle += TAU;
            if let Some(step) = depth_step(a, &b) {
                push(&mut ring, &mut labels, &step);
            }
        }
        return (ring, labels);
    }
    let lambda = cfg.incidence_limit_rad.tan();
    for (ci, chain) in chains.iter().enumerate() {
        for v in chain {
            push(&mut ring, &mut labels, v);
        }
        // 5. Free curve to the next cluster.
        let next = &chains[(ci + 1) % chains.len()];
        let (Some(a), Some(b)) = (chain.last(), next.first()) else { continue };
        let theta_a = a.angle;
        let mut theta_b = b.angle;
        while theta_b <= theta_a {
            theta_b += TAU;
        }
        for p in free_curve(
            origin,
            a.range,
            theta_a,
            b.range,
            theta_b,
            ranges.free_m,
            lambda,
            cfg.free_curve_step_rad,
        ) {
            ring.push(p);
            labels.push(EdgeLabel::Free);
        }
    }
    (ring, labels)
}

/// A ring vertex around the sensor, with the label of the edge that leaves it.
#[derive(Debug, Clone, Copy)]
struct PolarVertex {
    angle: f64,
    range: f64,
    out: EdgeLabel,
}

/// When two consecutive readings are one wall.
struct WallRules {
    /// cos of `max_wall_incidence_rad`: steeper is never a wall.
    cos_max_incidence: f64,
    /// cos of the incidence limit τ: steeper is a wall only along a longer run.
    cos_incidence_limit: f64,
    /// Runs narrower than this may be a thin object, metres.
    narrow_m: f64,
}

impl WallRules {
    fn new(cfg: &ScanConfig) -> Self {
        Self {
            cos_max_incidence: cfg.max_wall_incidence_rad.cos(),
            cos_incidence_limit: cfg.incidence_limit_rad.cos(),
            narrow_m: 2.0 * cfg.false_free_tolerance_m,
        }
    }

    /// cos of the angle between the ray through the middle of `p → q` and the edge's
    /// normal (1 = facing the sensor, 0 = along the ray).
    fn cos_incidence(origin: Point2, p: Point2, q: Point2) -> f64 {
        let d = q - p;
        let ray = (p + q) * 0.5 - origin;
        let (dl, rl) = (d.norm(), ray.norm());
        if dl < 1e-9 || rl < 1e-9 {
            return 1.0;
        }
        (d.right_normal().dot(ray) / (dl * rl)).abs()
    }

    /// `true` when the edge `p → q` meets the ray through its middle more steeply than a
    /// ranger sees a wall: a depth step (a pole in front of a wall), not a wall.
    fn steep(&self, origin: Point2, p: Point2, q: Point2) -> bool {
        Self::cos_incidence(origin, p, q) < self.cos_max_incidence
    }

    /// Splits the wall group `pts[s..=e]` around *protrusions*: a run narrower than
    /// `narrow_m` whose edges to both neighbours run steeper than τ away from the sensor,
    /// by more than the readings' noise
    /// (a pole 10 cm in front of a wall: close enough to join the wall's group, but the
    /// edge from pole to wall crosses the pole's own side). An oblique wall rises on one
    /// side only and a corner facing the sensor is not steep, so both stay whole.
    fn split_protrusions(
        &self,
        origin: Point2,
        pts: &[Point2],
        sigma: impl Fn(usize) -> f64,
        s: usize,
        e: usize,
    ) -> Vec<(usize, usize)> {
        let range = |k: usize| pts[k].distance(origin);
        // Steep, and a step in depth beyond 3σ of the two readings (noise on a wall seen
        // from afar makes steep edges too).
        let soft = |k: usize| {
            Self::cos_incidence(origin, pts[k], pts[k + 1]) < self.cos_incidence_limit
                && (range(k + 1) - range(k)).abs() > 3.0 * sigma(k).hypot(sigma(k + 1))
        };
        // Pieces between soft-steep edges.
        let mut pieces: Vec<(usize, usize)> = Vec::new();
        let mut ps = s;
        for k in s..e {
            if soft(k) {
                pieces.push((ps, k));
                ps = k + 1;
            }
        }
        pieces.push((ps, e));
        if pieces.len() == 1 {
            return pieces;
        }
        // Edge k (between pieces) is cut when the piece on its near side is a protrusion.
        let protrudes = |&(a, b): &(usize, usize)| {
            let rises_left = a == s || range(a - 1) > range(a);
            let rises_right = b == e || range(b + 1) > range(b);
            rises_left && rises_right && pts[a].distance(pts[b]) < self.narrow_m
        };
        let mut out: Vec<(usize, usize)> = vec![pieces[0]];
        for w in pieces.windows(2) {
            let (left, right) = (w[0], w[1]);
            let near = if range(left.1) < range(right.0) { left } else { right };
            if protrudes(&near) {
                out.push(right);
            } else if let Some(last) = out.last_mut() {
                last.1 = right.1;
            }
        }
        out
    }
}

/// The vertex that turns a jump between two readings into a step: the wedge between their
/// rays is claimed only out to the nearer one. An object hit by the nearer ray may reach
/// almost to the other ray (a pole narrower than the bearing spacing), so the straight
/// chord between the two points could cut through it. `None` when the ranges are equal.
fn depth_step(a: &PolarVertex, b: &PolarVertex) -> Option<PolarVertex> {
    if a.range < b.range {
        Some(PolarVertex { angle: b.angle, range: a.range, out: EdgeLabel::Free })
    } else if b.range < a.range {
        Some(PolarVertex { angle: a.angle, range: b.range, out: EdgeLabel::Free })
    } else {
        None
    }
}

/// The ring vertices of one cluster (runs of in-range bearings), in angle order: its wall
/// groups joined by depth steps. The last vertex's edge is free (it leads to the next
/// cluster's free curve).
///
/// * Groups split where consecutive points are further apart than `max_gap_m`, where one
///   of them is not a hit, or where the edge between them is steeper than
///   `max_wall_incidence_rad` (no ranger sees a wall that way: it is a step in depth).
/// * A group of one precise hit keeps a wall: a short solid cap across its ray, half-way
///   to the neighbouring bearings, so no merge can turn a thin pole into an all-free hole.
fn cluster_chain(
    bearings: &[Bearing],
    cluster: &[usize],
    origin: Point2,
    walls: &WallRules,
    cfg: &ScanConfig,
    stats: &mut ScanStats,
) -> Vec<PolarVertex> {
    let n = bearings.len();
    let at = |b: &Bearing| origin + Point2::from_polar(b.placed_range, b.angle);
    let pts: Vec<Point2> = cluster.iter().map(|&k| at(&bearings[k])).collect();
    let hit = |k: usize| bearings[cluster[k]].kind == BearingKind::Hit;
    let mut groups: Vec<(usize, usize)> = Vec::new();
    let mut gs = 0;
    for k in 0..pts.len() {
        let ends_group = k + 1 == pts.len()
            || !(hit(k)
                && hit(k + 1)
                && pts[k].distance(pts[k + 1]) <= cfg.max_gap_m
                && !walls.steep(origin, pts[k], pts[k + 1]));
        if ends_group {
            groups.extend(walls.split_protrusions(
                origin,
                &pts,
                |k| bearings[cluster[k]].sigma,
                gs,
                k,
            ));
            gs = k + 1;
        }
    }
    stats.groups += groups.iter().filter(|&&(s, e)| e > s).count();
    let sigma = |k: usize| bearings[cluster[k]].sigma;
    let mut chain: Vec<PolarVertex> = Vec::new();
    for &(s, e) in &groups {
        let range = |k: usize| bearings[cluster[k]].placed_range;
        let mut group: Vec<PolarVertex> = Vec::new();
        match &cfg.polyline {
            Some(p) if e > s + 1 => {
                // A fitted line is as uncertain as the group's worst reading.
                let worst = (s..=e).map(sigma).fold(0.0, f64::max);
                for q in polyline::reduce(&pts[s..=e], origin, p) {
                    let d = q - origin;
                    group.push(PolarVertex {
                        angle: unwrap_near(d.angle(), bearings[cluster[s]].angle),
                        range: d.norm(),
                        out: EdgeLabel::solid(worst),
                    });
                }
            }
            // One precise hit (used as measured: 3σ within the tolerance): a cap half-way
            // to the neighbouring bearings. A noisy far hit is placed well in front of
            // what it saw; as a wall there it would be an obstacle in free space (a
            // pocket no view resolves), so it keeps free edges and its depth steps.
            _ if s == e
                && hit(s)
                && cfg.confidence_sigmas * bearings[cluster[s]].sigma
                    <= cfg.false_free_tolerance_m =>
            {
                let k = cluster[s];
                let b = &bearings[k];
                let prev = bearings[(k + n - 1) % n].angle;
                let next = bearings[(k + 1) % n].angle;
                let gap = |a: f64, c: f64| wrap_tau(c - a);
                let half = 0.5 * gap(prev, b.angle).min(gap(b.angle, next)).min(2f64.to_radians());
                let r = range(s);
                let wall = EdgeLabel::solid(b.sigma);
                for angle in [b.angle - half, b.angle, b.angle + half] {
                    group.push(PolarVertex { angle, range: r, out: wall });
                }
            }
            _ => {
                for k in s..=e {
                    let out = if k < e {
                        EdgeLabel::solid(sigma(k).max(sigma(k + 1)))
                    } else {
                        EdgeLabel::Free
                    };
                    group.push(PolarVertex {
                        angle: bearings[cluster[k]].angle,
                        range: range(k),
                        out,
                    });
                }
            }
        }
        if let Some(last) = group.last_mut() {
            last.out = EdgeLabel::Free;
        }
        if let (Some(a), Some(b)) = (chain.last(), group.first()) {
            let mut b = *b;
            while b.angle < a.angle {
                b.angle += TAU;
            }
            if let Some(step) = depth_step(a, &b) {
                chain.push(step);
            }
        }
        chain.extend(group);
    }
    chain
}

/// `angle` shifted by whole turns to lie within half a turn of `near`.
fn unwrap_near(angle: f64, near: f64) -> f64 {
    near + (angle - near + std::f64::consts::PI).rem_euclid(TAU) - std::f64::consts::PI
}

/// Inner vertices of the free curve between two cluster ends (exclusive of both ends).
#[allow(clippy::too_many_arguments)]
fn free_curve(
    origin: Point2,
    r_a: f64,
    theta_a: f64,
    r_b: f64,
    theta_b: f64,
    r_max: f64,
    lambda: f64,
    step: f64,
) -> Vec<Point2> {
    let r_at = |t: f64| {
        let sa = r_a * (lambda * (t - theta_a)).exp();
        let sb = r_b * (lambda * (theta_b - t)).exp();
        r_max.min(sa).min(sb)
    };
    let span = theta_b - theta_a;
    #[expect(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        reason = "a step count: a positive, bounded length over a positive step, at least 1"
    )]
    let steps = (span / step).ceil().max(1.0) as usize;
    let mut angles: Vec<f64> =
        (1..steps).map(|k| theta_a + span * k as f64 / steps as f64).collect();
    // Exact kinks: where the spirals meet, and where each reaches r_max.
    if lambda > 0.0 {
        let cross = ((r_b / r_a).ln() + lambda * (theta_a + theta_b)) / (2.0 * lambda);
        let reach_a = theta_a + (r_max / r_a).ln() / lambda;
        let reach_b = theta_b - (r_max / r_b).ln() / lambda;
        for t in [cross, reach_a, reach_b] {
            if t > theta_a + 1e-6 && t < theta_b - 1e-6 {
                angles.push(t);
            }
        }
    }
    angles.sort_by(f64::total_cmp);
    angles.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
    angles.into_iter().map(|t| origin + Point2::from_polar(r_at(t), t)).collect()
}

fn validate(scan: &ScanInput, cfg: &ScanConfig) -> Result<(), ScanError> {
    if scan.bearings.is_empty() {
        return Err(ScanError::NoBearings);
    }
    if !(scan.pose.position.is_finite() && scan.pose.heading_rad.is_finite()) {
        return Err(ScanError::BadPose);
    }
    let (min_m, max_m) = (scan.range_min_m, scan.range_max_m);
    if !(min_m.is_finite() && max_m.is_finite() && min_m >= 0.0 && max_m > min_m && max_m < 1e3) {
        return Err(ScanError::BadLimits { min_m, max_m });
    }
    for (i, b) in scan.bearings.iter().enumerate() {
        // Bearings are robot-frame angles of one turn; beyond two turns is not a scan.
        if !(b.bearing_rad.is_finite() && b.bearing_rad.abs() <= 2.0 * TAU) {
            return Err(ScanError::BadBearing(i));
        }
        if b.samples.iter().any(|s| matches!(s, RangeReading::Range(r) if !r.is_finite())) {
            return Err(ScanError::BadSample(i));
        }
    }
    cfg.validate()?;
    if cfg.range_trust_m.is_some_and(|t| !(t.is_finite() && t > min_m)) {
        return Err(ScanError::BadConfig("range_trust_m must exceed the minimum range"));
    }
    Ok(())
}

impl ScanConfig {
    /// Checks every value against its range (what a config file can get wrong), so a bad
    /// file is refused when it is loaded, not at the first scan.
    ///
    /// ```
    /// use shared_map::scan::ScanConfig;
    /// assert!(ScanConfig::default().validate().is_ok());
    /// assert!(ScanConfig { free_curve_step_rad: 0.0, ..ScanConfig::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<(), ScanError> {
        let cfg = self;
        let tau = cfg.incidence_limit_rad;
        if !(tau > 0.0 && tau < 89f64.to_radians()) {
            return Err(ScanError::BadConfig("incidence_limit_rad must be in (0°, 89°)"));
        }
        if !(cfg.free_curve_step_rad > 1e-3 && cfg.free_curve_step_rad <= 0.5) {
            return Err(ScanError::BadConfig("free_curve_step_rad must be in (0.001, 0.5]"));
        }
        if !(cfg.max_wall_incidence_rad > 0.0 && cfg.max_wall_incidence_rad <= 90f64.to_radians()) {
            return Err(ScanError::BadConfig("max_wall_incidence_rad must be in (0°, 90°]"));
        }
        if !(cfg.max_gap_m > 0.0 && cfg.max_bearing_gap_rad > 0.0) {
            return Err(ScanError::BadConfig("max_gap_m and max_bearing_gap_rad must be > 0"));
        }
        if !(cfg.confidence_sigmas >= 0.0 && cfg.false_free_tolerance_m >= 0.0) {
            return Err(ScanError::BadConfig(
                "confidence_sigmas and false_free_tolerance_m must be ≥ 0",
            ));
        }
        if cfg.range_trust_m.is_some_and(|t| !(t.is_finite() && t > 0.0)) {
            return Err(ScanError::BadConfig("range_trust_m must be a positive number of metres"));
        }
        Ok(())
    }
}
