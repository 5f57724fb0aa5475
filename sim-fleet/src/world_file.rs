//! World files: the documented TOML format of `worlds/example.toml`, and export of the
//! built-in worlds in that format (`sim-fleet export-world NAME`).

use crate::worlds::WorldSpec;
use serde::{Deserialize, Serialize};
use shared_map::geom::point_segment_distance;
use shared_map::{Point2, Pose2, World};

/// A world file as written on disk.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldFile {
    /// Name shown in reports.
    #[serde(default)]
    pub name: Option<String>,
    /// One line about the world.
    #[serde(default)]
    pub description: Option<String>,
    /// Outer wall, closed polygon.
    pub outer: Vec<[f64; 2]>,
    /// Islands, closed polygons.
    #[serde(default)]
    pub islands: Vec<Vec<[f64; 2]>>,
    /// Start poses `[x, y, heading]`.
    #[serde(default)]
    pub starts: Vec<[f64; 3]>,
    /// Robot overrides.
    #[serde(default)]
    pub robot: Option<RobotOverrides>,
    /// Sensor overrides.
    #[serde(default)]
    pub sensor: Option<SensorOverrides>,
}

/// `[robot]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotOverrides {
    /// Robot radius, metres.
    pub radius_m: Option<f64>,
}

/// `[sensor]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorOverrides {
    /// Ranger maximum range, metres.
    pub range_max_m: Option<f64>,
}

/// Why a world file was rejected.
#[derive(Debug, thiserror::Error)]
pub enum WorldFileError {
    /// Not TOML of this format.
    #[error("not a world file: {0}")]
    Parse(#[from] toml::de::Error),
    /// Bad geometry.
    #[error("bad world geometry: {0}")]
    Geometry(#[from] shared_map::world::WorldError),
    /// A start is not usable.
    #[error("start {0} is not in free space")]
    Start(usize),
    /// Not an indoor area the fleet can carry on its wire.
    #[error("{0}")]
    Extent(String),
}

/// The lower-left and upper-right corners of a world's walls.
pub fn bounds(world: &World) -> (Point2, Point2) {
    let (mut lo, mut hi) = (Point2::new(f64::MAX, f64::MAX), Point2::new(f64::MIN, f64::MIN));
    for (a, _, _) in world.walls() {
        lo = Point2::new(lo.x.min(a.x), lo.y.min(a.y));
        hi = Point2::new(hi.x.max(a.x), hi.y.max(a.y));
    }
    (lo, hi)
}

/// Refuses worlds no indoor fleet explores, before any slow step: larger than 1 km (a
/// size typed in millimetres as metres), or farther from the origin than the wire's
/// coordinates reach (±10 km, less a margin for the sensor).
pub fn check_extent(world: &World) -> Result<(), String> {
    let (lo, hi) = bounds(world);
    let (w, h) = (hi.x - lo.x, hi.y - lo.y);
    if !(w.is_finite() && h.is_finite()) || w > 1000.0 || h > 1000.0 {
        return Err(format!(
            "the world is {w:.0} × {h:.0} m: larger than 1 km, not an indoor area (are its \
             coordinates in millimetres? they are metres)"
        ));
    }
    let far = lo.x.abs().max(lo.y.abs()).max(hi.x.abs()).max(hi.y.abs());
    let reach = f64::from(protocol::check::MAX_COORDINATE_M) - 100.0;
    if far > reach {
        return Err(format!(
            "the world lies up to {far:.0} m from the origin: map coordinates on the wire reach \
             ±{reach:.0} m; shift it (for a ROS map, its `origin`)"
        ));
    }
    Ok(())
}

/// A loaded world and its overrides.
#[derive(Debug, Clone)]
pub struct LoadedWorld {
    /// The world.
    pub spec: WorldSpec,
    /// `[robot] radius_m`.
    pub robot_radius_m: Option<f64>,
}

/// Parses a world file; `fallback_name` names it when the file does not.
pub fn parse(text: &str, fallback_name: &str) -> Result<LoadedWorld, WorldFileError> {
    let file: WorldFile = toml::from_str(text)?;
    let pts = |r: &[[f64; 2]]| r.iter().map(|p| Point2::new(p[0], p[1])).collect::<Vec<_>>();
    let world = World::new(pts(&file.outer), file.islands.iter().map(|i| pts(i)).collect())?;
    check_extent(&world).map_err(WorldFileError::Extent)?;
    let mut starts: Vec<Pose2> = file.starts.iter().map(|s| Pose2::new(s[0], s[1], s[2])).collect();
    if let Some(i) = starts.iter().position(|s| !world.is_free(s.position)) {
        return Err(WorldFileError::Start(i));
    }
    if starts.is_empty() {
        starts = clearest_points(&world, 4);
    }
    let name = file.name.unwrap_or_else(|| fallback_name.to_string());
    let description = file.description.unwrap_or_default();
    let range_max_m = file.sensor.and_then(|s| s.range_max_m).unwrap_or(2.0);
    Ok(LoadedWorld {
        spec: WorldSpec { name, description, world, starts, range_max_m },
        robot_radius_m: file.robot.and_then(|r| r.radius_m),
    })
}

/// `count` free points of largest clearance to the walls, at least 0.5 m apart, found on a
/// 5 cm grid (deterministic: ties go to the lower-left point).
pub fn clearest_points(world: &World, count: usize) -> Vec<Pose2> {
    let (mut lo, mut hi) = (
        Point2::new(f64::INFINITY, f64::INFINITY),
        Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY),
    );
    for p in &world.outer {
        lo = Point2::new(lo.x.min(p.x), lo.y.min(p.y));
        hi = Point2::new(hi.x.max(p.x), hi.y.max(p.y));
    }
    let mut cells = Vec::new();
    let step = 0.05;
    let mut y = lo.y + step / 2.0;
    while y < hi.y {
        let mut x = lo.x + step / 2.0;
        while x < hi.x {
            let p = Point2::new(x, y);
            if world.is_free(p) {
                let c = world
                    .walls()
                    .map(|(a, b, _)| point_segment_distance(p, a, b))
                    .fold(f64::INFINITY, f64::min);
                cells.push((c, p));
            }
            x += step;
        }
        y += step;
    }
    cells.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out: Vec<Pose2> = Vec::new();
    for (_, p) in cells {
        if out.len() == count {
            break;
        }
        if out.iter().all(|q| q.position.distance(p) >= 0.5) {
            out.push(Pose2 { position: p, heading_rad: 0.0 });
        }
    }
    out
}

/// A built-in world in the file format.
pub fn export(spec: &WorldSpec) -> String {
    let file = WorldFile {
        name: Some(spec.name.clone()),
        description: Some(spec.description.clone()),
        outer: spec.world.outer.iter().map(|p| [p.x, p.y]).collect(),
        islands: spec
            .world
            .islands
            .iter()
            .map(|i| i.iter().map(|p| [p.x, p.y]).collect())
            .collect(),
        starts: spec.starts.iter().map(|s| [s.position.x, s.position.y, s.heading_rad]).collect(),
        robot: None,
        sensor: Some(SensorOverrides { range_max_m: Some(spec.range_max_m) }),
    };
    toml::to_string(&file).unwrap_or_else(|e| unreachable!("plain data serialises: {e}"))
}
