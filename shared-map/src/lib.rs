//! # shared-map: the geometry of Next-Best-View exploration
//!
//! Pure functions and plain data: no I/O, no clock, no global random state. Modules, one
//! concept each:
//!
//! | module | concept |
//! |---|---|
//! | [`geom`] | points, poses, segment predicates (metres, map frame) |
//! | [`cells`] | grid cells along a segment: spatial hashing whose cost follows length |
//! | [`label`] | solid / free edge labels |
//! | [`region`] | [`SafeRegion`]: labelled polygons with holes, and their invariants |
//! | [`sensor`] | range noise model (VL53L0X table) |
//! | [`scan`] | local safe region from one scan: clusters, groups, spirals and arcs |
//! | [`polyline`] | optional polyline reduction of wall groups |
//! | [`merge`] | merging a local region into the global map, which cannot fail |
//! | [`reachable`] | inward offset by the robot's clearance, the piece holding the robot |
//! | [`eroded_map`] | the eroded map kept up to date: re-erode only where the map changed |
//! | [`raycast`] | BVH ray casts over labelled segments (parry2d) |
//! | [`visibility`] | NBV visibility, visible solid length, potential gain A(q) |
//! | [`world`] | ground-truth worlds and a seeded scan simulator for tests |
//! | [`metrics`] | coverage and false-free area against a world |
//! | [`robots`] | idle and busy robots, as every planner takes them |
//!
//! Booleans run on a fixed 0.1 mm integer grid with edge provenance (`overlay`), so
//! labels survive every union and repeated merges are exact and deterministic.
//!
//! Every parameter has a documented default in `config/default.toml` (`[scan]` =
//! [`ScanConfig`], `[merge]` = [`MergeConfig`]); a test keeps file and code equal.
//!
//! The crate does not depend on `protocol`: applications convert wire messages
//! (`protocol::Scan`, `protocol::MapPolygon`) to these types at their I/O edge.
//!
//! ```
//! use shared_map::{scan::*, geom::Pose2, merge::{merge, MergeConfig}, SafeRegion};
//! // A scan that sees nothing within range: a disc of free edges.
//! let scan = ScanInput {
//!     pose: Pose2::new(0.0, 0.0, 0.0),
//!     range_min_m: 0.03,
//!     range_max_m: 2.0,
//!     bearings: (0..90)
//!         .map(|i| BearingReadings {
//!             bearing_rad: f64::from(i) * 4f64.to_radians(),
//!             samples: vec![RangeReading::OutOfRange; 3],
//!         })
//!         .collect(),
//! };
//! let local = local_region(&scan, &ScanConfig::default()).unwrap();
//! assert!(local.region.solid_edge_length() == 0.0);
//! let global = merge(&SafeRegion::empty(), &local.region, &MergeConfig::default()).region;
//! // "Out of range" is trusted to 2 m minus the noise margin of a 3-sample reading there.
//! let r = 2.0 - (3.0 * 0.10 / 3f64.sqrt() - 0.05);
//! assert!((global.area() - std::f64::consts::PI * r * r).abs() < 0.05);
//! ```

pub mod cells;
pub mod eroded_map;
pub mod geom;
pub mod label;
pub mod merge;
pub mod metrics;
pub mod nbv;
mod overlay;
pub mod planner;
pub mod polyline;
pub mod raycast;
pub mod reachable;
pub mod region;
pub mod robots;
pub mod scan;
pub mod sensor;
mod simplify;
pub mod visibility;
mod window;
pub mod world;

pub use geom::{Point2, Pose2};
pub use label::EdgeLabel;
pub use merge::{MergeConfig, MergeOutcome, MergeStats, merge, merge_reference};
pub use region::{Edge, Polygon, RegionError, Ring, SafeRegion};
pub use scan::{LocalRegion, ScanConfig, ScanError, ScanInput, local_region};
pub use sensor::RangeNoise;
pub use visibility::VisibilityIndex;
pub use world::{SimSensor, World};
