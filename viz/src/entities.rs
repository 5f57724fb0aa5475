//! Every Rerun entity path fleet logs, in one place, with its archetype.
//!
//! | path | archetype | what | logged by |
//! |---|---|---|---|
//! | `world/truth` | `LineStrips2D` (static) | ground-truth walls and islands, grey | sim-fleet |
//! | `world/map/solid` | `LineStrips2D` | global map: walls seen, dark blue, thick | coordinator, sim-fleet |
//! | `world/map/free` | `LineStrips2D` | global map: free (unexplored) boundary, orange, thin | coordinator, sim-fleet |
//! | `world/robots/<id>/pose` | `Points2D` | robot disc (radius) with its id as label | coordinator, sim-fleet |
//! | `world/robots/<id>/heading` | `Arrows2D` | heading | coordinator, sim-fleet |
//! | `world/robots/<id>/trail` | `LineStrips2D` | where it drove | coordinator, sim-fleet |
//! | `world/robots/<id>/path` | `LineStrips2D` | its current path | coordinator, sim-fleet |
//! | `world/robots/<id>/target` | `Points2D` | its current target | coordinator, sim-fleet |
//! | `world/robots/<id>/true_pose` | `Points2D` | simulated true pose (sim only) | sim-fleet |
//! | `world/scan/raw` | `Points2D` | latest scan: every sample, red | coordinator, sim-fleet |
//! | `world/scan/averaged` | `Points2D` | latest scan: per-bearing averages, green | coordinator, sim-fleet |
//! | `world/local_map/solid` | `LineStrips2D` | latest local region: walls | coordinator, sim-fleet |
//! | `world/local_map/free` | `LineStrips2D` | latest local region: free boundary | coordinator, sim-fleet |
//! | `world/nbv/candidates` | `Points2D` | candidates of the last decision, gain as label and colour | coordinator, sim-fleet |
//! | `world/nbv/reachable` | `LineStrips2D` | reachable region (eroded map) of the last decision | coordinator, sim-fleet |
//! | `world/nbv/paths` | `LineStrips2D` | paths planned to every candidate in the last decision (the planner's search) | coordinator, sim-fleet |
//! | `world/nbv/rrt` | `LineStrips2D` | RRT tree of the last decision (RRT planner only; not produced yet) | coordinator, sim-fleet |
//! | `world/camera/markers` | `Points2D` | camera marker poses (what the camera reports) | camera-tracker, sim-fleet |
//! | `plots/coverage` | `Scalars` | coverage, % (sim: of ground truth; real: explored m²) | sim-fleet, coordinator |
//! | `plots/free_edge_m` | `Scalars` | free-edge length left, m | coordinator, sim-fleet |
//! | `plots/scans` | `Scalars` | scans merged | coordinator, sim-fleet |
//! | `plots/planning_ms` | `Scalars` | decision time, ms | coordinator, sim-fleet |
//! | `events` | `TextLog` | run events (start, done, watchdog) | everyone |
//!
//! Timelines: [`SIM_TIME`] (simulated seconds, sim runs), [`WALL_TIME`] (real runs) and
//! [`SCAN`] (scans merged so far).

/// Timeline of simulated time (a duration in seconds).
pub const SIM_TIME: &str = "sim_time";
/// Timeline of wall-clock time (real runs).
pub const WALL_TIME: &str = "wall_time";
/// Timeline counting merged scans.
pub const SCAN: &str = "scan";

/// Root of every spatial entity (the map view's origin).
pub const WORLD: &str = "world";
/// Ground truth.
pub const TRUTH: &str = "world/truth";
/// Global map, solid edges.
pub const MAP_SOLID: &str = "world/map/solid";
/// Global map, free edges.
pub const MAP_FREE: &str = "world/map/free";
/// Latest raw samples.
pub const SCAN_RAW: &str = "world/scan/raw";
/// Latest per-bearing averages.
pub const SCAN_AVERAGED: &str = "world/scan/averaged";
/// Latest local map, solid edges.
pub const LOCAL_SOLID: &str = "world/local_map/solid";
/// Latest local map, free edges.
pub const LOCAL_FREE: &str = "world/local_map/free";
/// Candidates of the last decision.
pub const CANDIDATES: &str = "world/nbv/candidates";
/// Reachable region of the last decision.
pub const REACHABLE: &str = "world/nbv/reachable";
/// Paths to every candidate of the last decision.
pub const CANDIDATE_PATHS: &str = "world/nbv/paths";
/// RRT tree of the last decision.
pub const RRT: &str = "world/nbv/rrt";
/// Camera marker poses.
pub const MARKERS: &str = "world/camera/markers";
/// Root of the scalar plots.
pub const PLOTS: &str = "plots";
/// Coverage plot.
pub const PLOT_COVERAGE: &str = "plots/coverage";
/// Free-edge plot.
pub const PLOT_FREE_EDGE: &str = "plots/free_edge_m";
/// Scans plot.
pub const PLOT_SCANS: &str = "plots/scans";
/// Planning-time plot.
pub const PLOT_PLANNING: &str = "plots/planning_ms";
/// Event log.
pub const EVENTS: &str = "events";

/// What is drawn for one robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RobotPart {
    /// Disc at its pose.
    Pose,
    /// Heading arrow.
    Heading,
    /// Where it drove.
    Trail,
    /// Current path.
    Path,
    /// Current target.
    Target,
    /// True pose (simulation).
    TruePose,
}

/// `world/robots/<id>/<part>`.
pub fn robot(id: u16, part: RobotPart) -> String {
    let part = match part {
        RobotPart::Pose => "pose",
        RobotPart::Heading => "heading",
        RobotPart::Trail => "trail",
        RobotPart::Path => "path",
        RobotPart::Target => "target",
        RobotPart::TruePose => "true_pose",
    };
    format!("world/robots/{id}/{part}")
}
