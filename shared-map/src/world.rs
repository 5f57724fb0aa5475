//! Ground-truth worlds: an outer wall and islands, for metrics, tests and simulation.
//!
//! The free space is the inside of `outer` minus every island. [`World::simulate_scan`]
//! produces a seeded, noisy 360° scan by ray casting, so exploration can be tested
//! end to end without the simulator crate.

use crate::geom::{Point2, Pose2, point_in_ring, signed_area};
use crate::raycast::SegmentIndex;
use crate::scan::{BearingReadings, RangeReading, ScanInput};
use crate::sensor::RangeNoise;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// A ground-truth world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    /// Outer wall, counter-clockwise.
    pub outer: Vec<Point2>,
    /// Islands (free-standing obstacles), clockwise.
    pub islands: Vec<Vec<Point2>>,
}

/// Why a world is rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// A ring has fewer than 3 vertices or zero area.
    #[error("ring {0} is degenerate")]
    Degenerate(usize),
    /// A coordinate is not finite.
    #[error("ring {0} has a non-finite vertex")]
    NonFinite(usize),
    /// An island is not inside the outer wall.
    #[error("island {0} (counting from 0 in the order given) is not inside the outer wall")]
    IslandOutside(usize),
}

/// Simulated sensor for [`World::simulate_scan`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimSensor {
    /// Bearings per turn.
    pub bearings: usize,
    /// Samples per bearing.
    pub samples: usize,
    /// Minimum range, metres.
    pub range_min_m: f64,
    /// Maximum range, metres.
    pub range_max_m: f64,
    /// Noise model (σ per sample).
    pub noise: RangeNoise,
    /// Walls hit at an incidence angle above this give no return (out of range), radians.
    pub incidence_dropout_rad: f64,
}

impl Default for SimSensor {
    /// The seed's VL53L0X setup: 180 bearings × 5 samples, 0.03–2.0 m, dropout past 75°.
    fn default() -> Self {
        Self {
            bearings: 180,
            samples: 5,
            range_min_m: 0.03,
            range_max_m: 2.0,
            noise: RangeNoise::default(),
            incidence_dropout_rad: 75f64.to_radians(),
        }
    }
}

impl World {
    /// A world from an outer ring and islands, in any orientation (normalised here).
    pub fn new(mut outer: Vec<Point2>, mut islands: Vec<Vec<Point2>>) -> Result<Self, WorldError> {
        for (i, ring) in std::iter::once(&outer).chain(islands.iter()).enumerate() {
            if !ring.iter().all(|p| p.is_finite()) {
                return Err(WorldError::NonFinite(i));
            }
            if ring.len() < 3 || signed_area(ring).abs() < 1e-9 {
                return Err(WorldError::Degenerate(i));
            }
        }
        if signed_area(&outer) < 0.0 {
            outer.reverse();
        }
        for (i, island) in islands.iter_mut().enumerate() {
            if signed_area(island) > 0.0 {
                island.reverse();
            }
            if !island.iter().all(|p| point_in_ring(*p, &outer)) {
                return Err(WorldError::IslandOutside(i));
            }
        }
        Ok(Self { outer, islands })
    }

    /// A round island (a pole, a table leg): the regular `sides`-gon inscribed in the circle
    /// of `diameter_m` around `centre`, clockwise as islands run, first vertex due east.
    ///
    /// ```
    /// use shared_map::{Point2, World};
    /// let leg = World::round_island(Point2::new(1.0, 1.0), 0.03, 12);
    /// assert_eq!(leg.len(), 12);
    /// assert!((leg[0].x - 1.015).abs() < 1e-12 && shared_map::geom::signed_area(&leg) < 0.0);
    /// ```
    pub fn round_island(centre: Point2, diameter_m: f64, sides: usize) -> Vec<Point2> {
        (0..sides)
            .map(|k| {
                let a = -(k as f64) * std::f64::consts::TAU / sides as f64;
                centre + Point2::from_polar(0.5 * diameter_m, a)
            })
            .collect()
    }

    /// An axis-aligned rectangular room.
    pub fn rectangle(min: Point2, max: Point2) -> Self {
        Self {
            outer: vec![min, Point2::new(max.x, min.y), max, Point2::new(min.x, max.y)],
            islands: Vec::new(),
        }
    }

    /// Free area, m² (outer minus islands; islands assumed disjoint).
    pub fn free_area(&self) -> f64 {
        signed_area(&self.outer) + self.islands.iter().map(|i| signed_area(i)).sum::<f64>()
    }

    /// `true` when `p` is in free space.
    pub fn is_free(&self, p: Point2) -> bool {
        point_in_ring(p, &self.outer) && !self.islands.iter().any(|i| point_in_ring(p, i))
    }

    /// Every wall segment with its ring index (0 = outer).
    pub fn walls(&self) -> impl Iterator<Item = (Point2, Point2, usize)> + '_ {
        std::iter::once(&self.outer).chain(self.islands.iter()).enumerate().flat_map(|(k, ring)| {
            let n = ring.len();
            (0..n).map(move |i| (ring[i], ring[(i + 1) % n], k))
        })
    }

    /// Ray-cast index over the walls.
    pub fn wall_index(&self) -> SegmentIndex<usize> {
        SegmentIndex::new(self.walls())
    }

    /// A seeded noisy scan from `pose` (bearings evenly spaced, counter-clockwise from the
    /// robot's X axis). Each sample: true range + N(0, σ(r)), rounded to whole mm; beyond
    /// range or past the incidence dropout → out of range; below minimum → fault.
    pub fn simulate_scan(
        &self,
        index: &SegmentIndex<usize>,
        pose: Pose2,
        sensor: &SimSensor,
        rng: &mut impl Rng,
    ) -> ScanInput {
        let step = std::f64::consts::TAU / sensor.bearings as f64;
        let cos_dropout = sensor.incidence_dropout_rad.cos();
        let bearings = (0..sensor.bearings)
            .map(|k| {
                let bearing = k as f64 * step;
                let dir = Point2::from_polar(1.0, pose.heading_rad + bearing);
                let hit = index.cast(pose.position, dir, sensor.range_max_m * 1.5);
                let samples = (0..sensor.samples)
                    .map(|_| match hit {
                        Some(h) if h.cos_incidence >= cos_dropout => {
                            let r = h.distance + gaussian(rng) * sensor.noise.sigma_m(h.distance);
                            let r = (r * 1000.0).round() / 1000.0;
                            if r < sensor.range_min_m {
                                RangeReading::Fault
                            } else if r > sensor.range_max_m {
                                RangeReading::OutOfRange
                            } else {
                                RangeReading::Range(r)
                            }
                        }
                        _ => RangeReading::OutOfRange,
                    })
                    .collect();
                BearingReadings { bearing_rad: bearing, samples }
            })
            .collect();
        ScanInput {
            pose,
            range_min_m: sensor.range_min_m,
            range_max_m: sensor.range_max_m,
            bearings,
        }
    }
}

/// A standard normal sample (Box–Muller) from any seeded generator.
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
