//! The one seam between wire types (`protocol`: `f32`, whole millimetres, ids) and geometry
//! types (`shared-map`: `f64` metres). Every process converts here and only here: a node
//! converts what it receives once on the way in and what it sends once on the way out;
//! everything between works on geometry.
//!
//! | wire (`protocol`) | geometry | in | out |
//! |---|---|---|---|
//! | `Point2` | `shared_map::Point2` | [`point_from_wire`] | [`point_to_wire`] |
//! | `Pose2` | `shared_map::Pose2` | [`pose_from_wire`] | [`pose_to_wire`] |
//! | `[MapPolygon]` | `SafeRegion` | [`region_from_wire`] (validated) | [`region_to_wire`] ([`region_to_wire_valid`] refuses what would not read back valid) |
//! | `LocalMap` | `SafeRegion` + scan `Pose2` | [`local_map_from_wire`] | (the agent sends [`region_to_wire`] with the scan's wire pose) |
//! | `Scan` | `shared_map::scan::ScanInput` | [`scan_input`] | [`scan_to_wire`] (a scan simulated on geometry; robots build theirs on the wire side) |
//! | `TargetAssignment` | [`TargetPlan`] | [`TargetPlan::from_wire`] | [`TargetPlan::to_wire`] |
//!
//! `f32` keeps a point to within a millimetre out to 10 km (the checks bound coordinates
//! there), so a map survives the round trip; headings go out wrapped to one turn.
//!
//! ```
//! use map_wire::{pose_from_wire, pose_to_wire};
//! use shared_map::Pose2;
//! let wire = pose_to_wire(Pose2::new(1.5, -2.0, 7.0));
//! let back = pose_from_wire(wire);
//! assert!((back.position.x - 1.5).abs() < 1e-6);
//! assert!(back.heading_rad.abs() < std::f64::consts::PI); // 7 rad is one turn and 0.72
//! ```

use protocol::{
    BearingSamples, EdgeLabel as WireLabel, LocalMap, MapPolygon, MapRing, Point2 as WirePoint,
    Pose2 as WirePose, RangeSample, RobotId, Scan, SensorParams, TargetAssignment, Timestamp,
};
use shared_map::scan::{BearingReadings, RangeReading, ScanInput};
use shared_map::{EdgeLabel, Point2, Polygon, Pose2, RegionError, Ring, SafeRegion};

/// Map point to wire point (f32: sub-millimetre over kilometres).
#[expect(
    clippy::cast_possible_truncation,
    reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
)]
pub fn point_to_wire(p: Point2) -> WirePoint {
    WirePoint { x_m: p.x as f32, y_m: p.y as f32 }
}

/// Wire point to map point.
pub fn point_from_wire(p: WirePoint) -> Point2 {
    Point2::new(f64::from(p.x_m), f64::from(p.y_m))
}

/// Map pose to wire pose.
#[expect(
    clippy::cast_possible_truncation,
    reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
)]
///
/// The heading goes out wrapped to [−π, π): an `f32` holds a heading of many turns
/// (a robot that integrates its rotation, a careless `--start`) only to within radians,
/// and a scan's bearings are relative to it.
pub fn pose_to_wire(p: Pose2) -> WirePose {
    let turns = (p.heading_rad / std::f64::consts::TAU).round();
    let heading = if turns.is_finite() {
        p.heading_rad - turns * std::f64::consts::TAU
    } else {
        p.heading_rad
    };
    WirePose { x_m: p.position.x as f32, y_m: p.position.y as f32, heading_rad: heading as f32 }
}

/// Wire pose to map pose.
pub fn pose_from_wire(p: WirePose) -> Pose2 {
    Pose2::new(f64::from(p.x_m), f64::from(p.y_m), f64::from(p.heading_rad))
}

fn label_to_wire(l: EdgeLabel) -> WireLabel {
    match l {
        EdgeLabel::Solid { observations, sigma_mm } => WireLabel::Solid { observations, sigma_mm },
        EdgeLabel::Free => WireLabel::Free,
    }
}

fn label_from_wire(l: WireLabel) -> EdgeLabel {
    match l {
        WireLabel::Solid { observations, sigma_mm } => EdgeLabel::Solid { observations, sigma_mm },
        WireLabel::Free => EdgeLabel::Free,
    }
}

fn ring_to_wire(r: &Ring) -> MapRing {
    MapRing {
        vertices: r.vertices().iter().map(|&p| point_to_wire(p)).collect(),
        labels: r.labels().iter().map(|&l| label_to_wire(l)).collect(),
    }
}

fn ring_from_wire(r: &MapRing) -> Result<Ring, RegionError> {
    Ring::new(
        r.vertices.iter().map(|&p| point_from_wire(p)).collect(),
        r.labels.iter().map(|&l| label_from_wire(l)).collect(),
    )
}

/// A safe region as wire polygons, valid as the receiver will read it back: rounding to
/// `f32` can push a vertex across an edge it nearly touches, so the region goes out
/// [snapped](SafeRegion::snapped) to the wire's precision (unchanged when rounding breaks
/// nothing). A region that cannot be kept valid goes out rounded as it is, and the
/// receiver's check rejects and counts it.
///
/// ```
/// use map_wire::{region_from_wire, region_to_wire};
/// use shared_map::{EdgeLabel, Point2, SafeRegion};
/// use shared_map::region::{Polygon, Ring};
/// let solid = EdgeLabel::Solid { observations: 1, sigma_mm: 5 };
/// let square = |x0: f64, y0: f64, x1: f64, y1: f64| {
///     let v = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)];
///     let ring = Ring::new(v.iter().map(|&(x, y)| Point2::new(x, y)).collect(), vec![solid; 4]);
///     Polygon { outer: ring.unwrap(), holes: vec![] }
/// };
/// // Two rooms 0.1 nm apart: valid in f64; rounded to f32 their walls overlap.
/// let region =
///     SafeRegion::new(vec![square(0.0, 0.0, 1.0, 1.0), square(1.0 + 1e-10, 0.2, 2.0, 0.8)])
///         .unwrap();
/// let back = region_from_wire(&region_to_wire(&region)).unwrap();
/// assert!((back.area() - region.area()).abs() < 1e-6);
/// ```
pub fn region_to_wire(region: &SafeRegion) -> Vec<MapPolygon> {
    let snapped = region.snapped(|p| point_from_wire(point_to_wire(p)));
    polygons_to_wire(snapped.as_ref().unwrap_or(region))
}

/// [`region_to_wire`] for a sender that must not send what its receivers will refuse (the
/// coordinator's global map: a version every follower refuses would cost each of them a
/// keyframe): a region that cannot be kept valid at the wire's precision is an error.
///
/// ```
/// use map_wire::{region_from_wire, region_to_wire_valid};
/// use shared_map::{EdgeLabel, Point2, SafeRegion};
/// use shared_map::region::{Polygon, Ring};
/// let ring = Ring::new(
///     vec![Point2::new(0.0, 0.0), Point2::new(1.0, 0.0), Point2::new(0.0, 1.0)],
///     vec![EdgeLabel::Free; 3],
/// );
/// let region = SafeRegion::new(vec![Polygon { outer: ring.unwrap(), holes: vec![] }]).unwrap();
/// assert!(region_from_wire(&region_to_wire_valid(&region).unwrap()).is_ok());
/// ```
pub fn region_to_wire_valid(region: &SafeRegion) -> Result<Vec<MapPolygon>, RegionError> {
    let snapped = region.snapped(|p| point_from_wire(point_to_wire(p)))?;
    Ok(polygons_to_wire(&snapped))
}

fn polygons_to_wire(region: &SafeRegion) -> Vec<MapPolygon> {
    region
        .polygons()
        .iter()
        .map(|p| MapPolygon {
            outer: ring_to_wire(&p.outer),
            holes: p.holes.iter().map(ring_to_wire).collect(),
        })
        .collect()
}

/// Wire polygons as a safe region, validated (orientation, simple rings, disjoint pieces):
/// a region that fails is rejected, never merged.
pub fn region_from_wire(polygons: &[MapPolygon]) -> Result<SafeRegion, RegionError> {
    let polygons = polygons
        .iter()
        .map(|p| {
            Ok(Polygon {
                outer: ring_from_wire(&p.outer)?,
                holes: p.holes.iter().map(ring_from_wire).collect::<Result<_, _>>()?,
            })
        })
        .collect::<Result<Vec<_>, RegionError>>()?;
    SafeRegion::new(polygons)
}

/// A local map as the coordinator merges it: the region (validated) and the pose it was
/// scanned from, in one conversion.
pub fn local_map_from_wire(local: &LocalMap) -> Result<(SafeRegion, Pose2), RegionError> {
    Ok((region_from_wire(&local.polygons)?, pose_from_wire(local.pose)))
}

/// `protocol::Scan` → the geometry's scan.
pub fn scan_input(scan: &Scan) -> ScanInput {
    ScanInput {
        pose: pose_from_wire(scan.pose),
        range_min_m: f64::from(scan.sensor.range_min_m),
        range_max_m: f64::from(scan.sensor.range_max_m),
        bearings: scan
            .bearings
            .iter()
            .map(|b| BearingReadings {
                bearing_rad: f64::from(b.bearing_rad),
                samples: b
                    .samples
                    .iter()
                    .map(|s| match *s {
                        RangeSample::Mm(mm) => RangeReading::Range(f64::from(mm) / 1000.0),
                        RangeSample::OutOfRange => RangeReading::OutOfRange,
                        RangeSample::Fault => RangeReading::Fault,
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// A scan simulated on geometry (`shared_map::world::World::simulate_scan`) as a robot
/// would send it: ranges in whole millimetres (saturating at 65.535 m), `seq` within boot
/// epoch `boot`.
#[expect(
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "ranges as whole millimetres (`as` saturates: below 0 is 0, beyond 65.535 m is 65 535), angles and sensor limits as the wire's f32"
)]
pub fn scan_to_wire(
    robot: RobotId,
    boot: u32,
    seq: u32,
    stamp: Timestamp,
    scan: &ScanInput,
) -> Scan {
    Scan {
        robot,
        seq,
        boot,
        stamp,
        pose: pose_to_wire(scan.pose),
        sensor: SensorParams {
            range_min_m: scan.range_min_m as f32,
            range_max_m: scan.range_max_m as f32,
        },
        bearings: scan
            .bearings
            .iter()
            .map(|b| BearingSamples {
                bearing_rad: b.bearing_rad as f32,
                samples: b
                    .samples
                    .iter()
                    .map(|s| match *s {
                        // `as` saturates: a negative range is 0 mm, a huge one 65 535 mm.
                        RangeReading::Range(m) => RangeSample::Mm((m * 1000.0).round() as u16),
                        RangeReading::OutOfRange => RangeSample::OutOfRange,
                        RangeReading::Fault => RangeSample::Fault,
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// A target with its path, as the coordinator plans it: the geometry twin of
/// `protocol::TargetAssignment`.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetPlan {
    /// The robot it is for.
    pub robot: RobotId,
    /// Increases with every plan the coordinator makes (a robot takes each once).
    pub plan_id: u32,
    /// The coordinator's plan epoch (plan ids increase within it).
    pub plan_epoch: u32,
    /// Global map version it was planned on.
    pub map_version: u64,
    /// Where to scan next; the heading is the robot's own (omnidirectional, it need not turn).
    pub target: Pose2,
    /// Waypoints from the robot to the target, target last.
    pub path: Vec<Point2>,
    /// Area the view there is expected to add, m².
    pub expected_gain_m2: f64,
}

impl TargetPlan {
    /// The plan as sent on `agent/<n>/target` and `robot/<n>/path`.
    #[expect(
        clippy::cast_possible_truncation,
        reason = "wire floats are f32: coordinates to a millimetre within the checked ±10 km, areas and lengths to 1e-7 relative"
    )]
    pub fn to_wire(&self) -> TargetAssignment {
        TargetAssignment {
            robot: self.robot,
            plan_id: self.plan_id,
            plan_epoch: self.plan_epoch,
            map_version: self.map_version,
            target: pose_to_wire(self.target),
            path: self.path.iter().map(|&p| point_to_wire(p)).collect(),
            expected_gain_m2: self.expected_gain_m2 as f32,
        }
    }

    /// A plan received from the wire.
    pub fn from_wire(a: &TargetAssignment) -> Self {
        TargetPlan {
            robot: a.robot,
            plan_id: a.plan_id,
            plan_epoch: a.plan_epoch,
            map_version: a.map_version,
            target: pose_from_wire(a.target),
            path: a.path.iter().map(|&p| point_from_wire(p)).collect(),
            expected_gain_m2: f64::from(a.expected_gain_m2),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_round_trips_through_the_wire() {
        let ring = Ring::new(
            vec![
                Point2::new(0.0, 0.0),
                Point2::new(2.0, 0.0),
                Point2::new(2.0, 1.5),
                Point2::new(0.0, 1.5),
            ],
            vec![EdgeLabel::solid(0.01), EdgeLabel::Free, EdgeLabel::solid(0.02), EdgeLabel::Free],
        )
        .unwrap_or_else(|e| panic!("{e}"));
        let region = SafeRegion::new(vec![Polygon { outer: ring, holes: vec![] }])
            .unwrap_or_else(|e| panic!("{e}"));
        let back = region_from_wire(&region_to_wire(&region)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, region);
    }

    #[test]
    fn a_plan_round_trips_through_the_wire() {
        let plan = TargetPlan {
            robot: RobotId(3),
            plan_id: 70_000,
            plan_epoch: 0xdead_beef,
            map_version: 12,
            target: Pose2::new(2.25, -1.5, 0.5),
            path: vec![Point2::new(0.5, 0.25), Point2::new(2.25, -1.5)],
            expected_gain_m2: 1.75,
        };
        let wire = plan.to_wire();
        assert_eq!(wire.path.len(), 2);
        assert_eq!(TargetPlan::from_wire(&wire), plan, "values exact in f32 come back exact");
    }

    #[test]
    fn a_scan_goes_out_in_millimetres_and_comes_back_in_metres() {
        let scan = ScanInput {
            pose: Pose2::new(1.0, 2.0, 0.5),
            range_min_m: 0.03,
            range_max_m: 2.0,
            bearings: vec![BearingReadings {
                bearing_rad: 0.25,
                samples: vec![
                    RangeReading::Range(1.2344),
                    RangeReading::OutOfRange,
                    RangeReading::Fault,
                    RangeReading::Range(70.0),
                ],
            }],
        };
        let wire = scan_to_wire(RobotId(2), 9, 4, Timestamp { micros: 5 }, &scan);
        assert_eq!(
            wire.bearings[0].samples,
            [
                RangeSample::Mm(1234),
                RangeSample::OutOfRange,
                RangeSample::Fault,
                RangeSample::Mm(65_535)
            ]
        );
        let back = scan_input(&wire);
        assert_eq!(back.bearings[0].samples[0], RangeReading::Range(1.234));
        assert_eq!((wire.robot, wire.boot, wire.seq), (RobotId(2), 9, 4));
        assert!((back.range_max_m - 2.0).abs() < 1e-6);
    }

    #[test]
    fn a_malformed_wire_region_is_an_error() {
        let bad = MapPolygon {
            outer: MapRing {
                vertices: vec![WirePoint::default(); 3],
                labels: vec![WireLabel::Free; 3],
            },
            holes: vec![],
        };
        assert!(region_from_wire(&[bad]).is_err());
    }

    #[test]
    fn headings_go_out_within_one_turn_in_the_same_direction() {
        for h in [0.0, 3.0, -3.0, 7.0, -100.0, 2000.0, 1e9] {
            let w = pose_to_wire(Pose2::new(1.0, 2.0, h));
            let pi = std::f32::consts::PI + 1e-6;
            assert!((-pi..=pi).contains(&w.heading_rad), "{h} -> {}", w.heading_rad);
            let (s, c) = (f64::from(w.heading_rad).sin(), f64::from(w.heading_rad).cos());
            assert!((s - h.sin()).abs() < 1e-4 && (c - h.cos()).abs() < 1e-4, "{h}");
        }
    }
}
