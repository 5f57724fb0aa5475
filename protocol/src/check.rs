//! Plausibility checks a receiver runs after decoding: the codec guarantees a message
//! *parses*, these that its numbers mean something (finite, within physical bounds,
//! consistent lengths). A message failing them is dropped and counted as
//! [`RejectReason::Invalid`](crate::RejectReason::Invalid), never used.
//!
//! ```
//! use protocol::{check::Check, fixtures};
//! assert!(fixtures::scan(8, 2).check().is_ok());
//! let mut bad = fixtures::scan(8, 2);
//! bad.pose.x_m = f32::NAN;
//! assert!(bad.check().is_err());
//! ```

use crate::msg::*;

/// Coordinates beyond this are not an indoor map, metres.
pub const MAX_COORDINATE_M: f32 = 10_000.0;
/// Most bearings a scan may have.
pub const MAX_BEARINGS: usize = 4096;
/// Most vertices one map ring may have.
pub const MAX_RING_VERTICES: usize = 200_000;

/// Most rings (outer rings and holes) a global map may have: the largest built-in world
/// has a few hundred; this bounds what a map of tiny rings can make a receiver build.
pub const MAX_MAP_RINGS: usize = 100_000;

/// Most vertices a whole global map may have (about 24 MiB encoded: beyond one message,
/// so such a map travels in parts, see [`crate::codec::encode_parts`]).
pub const MAX_MAP_VERTICES: usize = 2_000_000;

/// Most vertices one local map may have: every bearing of the largest scan as a wall
/// point plus its shadow edges, and free curves sampled at the finest step a scan config
/// allows (a real 180-bearing scan makes a few hundred).
pub const MAX_LOCAL_MAP_VERTICES: usize = 4 * MAX_BEARINGS + 8192;

/// Robot-frame bearings of one turn; beyond two turns either way is not a scan.
pub const MAX_BEARING_RAD: f32 = 4.0 * core::f32::consts::PI;

/// Geometry no scan can produce (checked where the sensor's reach is known).
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum Beyond {
    /// A vertex beyond the sensor's reach from the pose the region was built at.
    #[error(
        "vertex at ({x_m}, {y_m}) lies beyond the sensor reach of {reach_m} m from the scan pose"
    )]
    TooFar {
        /// The vertex, map frame.
        x_m: f32,
        /// See `x_m`.
        y_m: f32,
        /// The reach it was checked against.
        reach_m: f32,
    },
    /// More vertices than one scan makes.
    #[error("{vertices} vertices, one scan makes at most {max}")]
    TooMany {
        /// Vertices in the message.
        vertices: usize,
        /// [`MAX_LOCAL_MAP_VERTICES`].
        max: usize,
    },
}

impl LocalMap {
    /// Checks that the region is one a scan from `self.pose` could have produced: at most
    /// [`MAX_LOCAL_MAP_VERTICES`] vertices, none farther than `reach_m` from the pose.
    /// Cost is linear in the message: run it before any geometry touches the region.
    ///
    /// ```
    /// use protocol::fixtures;
    /// let map = fixtures::local_map();
    /// assert!(map.within_reach(2.0).is_ok());
    /// assert!(map.within_reach(0.5).is_err());
    /// ```
    pub fn within_reach(&self, reach_m: f32) -> Result<(), Beyond> {
        let rings =
            || self.polygons.iter().flat_map(|p| core::iter::once(&p.outer).chain(&p.holes));
        let vertices: usize = rings().map(|r| r.vertices.len()).sum();
        if vertices > MAX_LOCAL_MAP_VERTICES {
            return Err(Beyond::TooMany { vertices, max: MAX_LOCAL_MAP_VERTICES });
        }
        let (cx, cy) = (self.pose.x_m, self.pose.y_m);
        let reach2 = reach_m * reach_m;
        for v in rings().flat_map(|r| &r.vertices) {
            let (dx, dy) = (v.x_m - cx, v.y_m - cy);
            let d2 = dx * dx + dy * dy;
            if d2.is_nan() || d2 > reach2 {
                return Err(Beyond::TooFar { x_m: v.x_m, y_m: v.y_m, reach_m });
            }
        }
        Ok(())
    }
}

/// What is wrong with a decoded message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Invalid {
    /// A NaN, an infinity or an absurd magnitude in the named field.
    #[error("non-finite or out-of-range value in {0}")]
    NotFinite(&'static str),
    /// A ring whose label count differs from its vertex count, or with < 3 vertices.
    #[error("malformed ring: {0}")]
    Ring(&'static str),
    /// Sensor limits that cannot be (min ≥ max, negative).
    #[error("impossible sensor limits")]
    Sensor,
    /// More elements than any real message has.
    #[error("too many {0}")]
    TooMany(&'static str),
    /// Versions or parts that contradict each other.
    #[error("inconsistent {0}")]
    Inconsistent(&'static str),
}

/// A receiver-side plausibility check.
pub trait Check {
    /// `Ok` when the message can be used.
    fn check(&self) -> Result<(), Invalid>;
}

fn coordinate(v: f32, what: &'static str) -> Result<(), Invalid> {
    if v.is_finite() && v.abs() <= MAX_COORDINATE_M {
        Ok(())
    } else {
        Err(Invalid::NotFinite(what))
    }
}

/// Largest heading magnitude accepted, radians (a few hundred turns): beyond it an `f32`
/// heading is off by more than a milliradian, and a scan's bearings with it. Senders wrap
/// headings to one turn.
pub const MAX_HEADING_RAD: f32 = 2048.0;

fn pose(p: &Pose2, what: &'static str) -> Result<(), Invalid> {
    coordinate(p.x_m, what)?;
    coordinate(p.y_m, what)?;
    if p.heading_rad.is_finite() && p.heading_rad.abs() <= MAX_HEADING_RAD {
        Ok(())
    } else {
        Err(Invalid::NotFinite(what))
    }
}

fn point(p: &Point2, what: &'static str) -> Result<(), Invalid> {
    coordinate(p.x_m, what)?;
    coordinate(p.y_m, what)
}

fn ring(r: &MapRing) -> Result<(), Invalid> {
    if r.vertices.len() != r.labels.len() {
        return Err(Invalid::Ring("label count differs from vertex count"));
    }
    if r.vertices.len() < 3 {
        return Err(Invalid::Ring("fewer than 3 vertices"));
    }
    if r.vertices.len() > MAX_RING_VERTICES {
        return Err(Invalid::TooMany("ring vertices"));
    }
    r.vertices.iter().try_for_each(|p| point(p, "ring vertex"))
}

fn polygons(ps: &[MapPolygon]) -> Result<(), Invalid> {
    ps.iter().try_for_each(|p| {
        ring(&p.outer)?;
        p.holes.iter().try_for_each(ring)
    })
}

impl Check for Scan {
    fn check(&self) -> Result<(), Invalid> {
        pose(&self.pose, "scan pose")?;
        let s = self.sensor;
        if !(s.range_min_m.is_finite()
            && s.range_max_m.is_finite()
            && s.range_min_m >= 0.0
            && s.range_min_m < s.range_max_m
            && s.range_max_m <= 100.0)
        {
            return Err(Invalid::Sensor);
        }
        if self.bearings.len() > MAX_BEARINGS {
            return Err(Invalid::TooMany("bearings"));
        }
        if self
            .bearings
            .iter()
            .any(|b| !(b.bearing_rad.is_finite() && b.bearing_rad.abs() <= MAX_BEARING_RAD))
        {
            return Err(Invalid::NotFinite("bearing"));
        }
        Ok(())
    }
}

impl Check for PoseEstimate {
    fn check(&self) -> Result<(), Invalid> {
        pose(&self.pose, "pose")?;
        if self.covariance.0.iter().all(|c| c.is_finite()) {
            Ok(())
        } else {
            Err(Invalid::NotFinite("covariance"))
        }
    }
}

impl Check for LocalMap {
    fn check(&self) -> Result<(), Invalid> {
        pose(&self.pose, "local map pose")?;
        polygons(&self.polygons)
    }
}

impl Check for GlobalMap {
    fn check(&self) -> Result<(), Invalid> {
        let vertices: usize = self
            .polygons
            .iter()
            .flat_map(|p| core::iter::once(&p.outer).chain(&p.holes))
            .map(|r| r.vertices.len())
            .sum();
        if vertices > MAX_MAP_VERTICES {
            return Err(Invalid::TooMany("map vertices"));
        }
        if self.polygons.iter().map(|p| 1 + p.holes.len()).sum::<usize>() > MAX_MAP_RINGS {
            return Err(Invalid::TooMany("map rings"));
        }
        if !(self.area_m2.is_finite() && self.free_edge_m.is_finite()) {
            return Err(Invalid::NotFinite("map totals"));
        }
        polygons(&self.polygons)
    }
}

impl Check for crate::codec::MessagePart {
    fn check(&self) -> Result<(), Invalid> {
        if self.bytes.len() > crate::codec::PART_BYTES {
            return Err(Invalid::TooMany("part bytes"));
        }
        Ok(())
    }
}

impl Check for TargetAssignment {
    fn check(&self) -> Result<(), Invalid> {
        pose(&self.target, "target")?;
        if self.path.len() > MAX_RING_VERTICES {
            return Err(Invalid::TooMany("waypoints"));
        }
        self.path.iter().try_for_each(|p| point(p, "waypoint"))
    }
}

impl Check for RobotStatus {
    fn check(&self) -> Result<(), Invalid> {
        if self.progress.remaining_m.is_finite() && self.battery_v.is_finite() {
            Ok(())
        } else {
            Err(Invalid::NotFinite("status"))
        }
    }
}

impl Check for MarkerPose {
    fn check(&self) -> Result<(), Invalid> {
        pose(&self.pose, "marker pose")
    }
}

impl Check for NodeStats {
    fn check(&self) -> Result<(), Invalid> {
        Ok(())
    }
}

/// Largest robot radius a node accepts in an announcement, metres.
pub const MAX_ROBOT_RADIUS_M: f32 = 5.0;
/// Longest sensor range a node accepts in an announcement, metres.
pub const MAX_SENSOR_RANGE_M: f32 = 100.0;

impl Check for NodeInfo {
    fn check(&self) -> Result<(), Invalid> {
        let s = &self.sensor;
        let sensor_ok = s.range_min_m.is_finite()
            && s.range_max_m.is_finite()
            && s.range_min_m >= 0.0
            && s.range_max_m > s.range_min_m
            && s.range_max_m <= MAX_SENSOR_RANGE_M;
        let radius_ok = self.robot_radius_m.is_finite()
            && self.robot_radius_m >= 0.0
            && self.robot_radius_m <= MAX_ROBOT_RADIUS_M;
        let world_ok = self.world.len() <= NodeInfo::MAX_WORLD_LEN
            && self.world.chars().all(|c| c.is_ascii_alphanumeric() || "_.-".contains(c));
        let area_ok = self.map_area_m2.is_finite() && self.map_area_m2 >= 0.0;
        if !sensor_ok {
            return Err(Invalid::Sensor);
        }
        if !radius_ok {
            return Err(Invalid::NotFinite("robot_radius_m"));
        }
        if !area_ok {
            return Err(Invalid::NotFinite("map_area_m2"));
        }
        if !world_ok {
            return Err(Invalid::TooMany(
                "world name bytes, or characters outside A-Z a-z 0-9 _ . -",
            ));
        }
        Ok(())
    }
}

impl Check for Control {
    fn check(&self) -> Result<(), Invalid> {
        Ok(())
    }
}

impl Check for Telemetry {
    fn check(&self) -> Result<(), Invalid> {
        Ok(())
    }
}
