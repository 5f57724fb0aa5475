//! # frontier: the baseline NBV has to beat
//!
//! Frontier exploration (Yamauchi 1997) as ROS users run it with `explore_lite`, fed the
//! *same* scans and driving the *same* robots as the NBV planner, so that a comparison
//! measures the method and nothing else. Pure functions and plain data: no I/O, no clock
//! (time is passed in), no randomness.
//!
//! | module | concept |
//! |---|---|
//! | [`config`] | [`FrontierConfig`]: explore_lite's parameters and the grid's (`config/default.toml`) |
//! | [`fill`] | which cells a polygon covers (scanline fill by cell centres) |
//! | [`grid`] | [`OccupancyGrid`]: log-odds cells, cleared only where the sensor could see |
//! | [`search`] | [`Frontier`]s: breadth-first search outward from a robot through free cells |
//! | [`blacklist`] | [`FrontierBlacklist`]: frontiers that failed, with an expiry |
//! | [`decide`] | [`decide_frontier`]: explore_lite's cost, one goal per idle robot |
//!
//! What makes it a fair peer (and not a straw man):
//! - the grid clears exactly what the safe region claims from a scan (incidence limit,
//!   spiral bound, unobserved sectors, noise margin), and marks walls as thin lines at the
//!   measured points, on 2.5 cm cells whose borders are offset from round coordinates;
//! - frontiers and their cost are explore_lite's, with the values of its `explore.launch`;
//!   the distance is the robot's path, not the straight line;
//! - only frontiers that failed are blacklisted (stuck, or nothing new from the scan at the
//!   goal), and not for good;
//! - several robots split the frontiers (the cheapest pair first, routes kept clear), which
//!   explore_lite alone does not do;
//! - a blacklist delays the end of exploration, it does not cause it: only a frontier that
//!   failed three times is given up (and reported as left).
//!
//! Where it differs from explore_lite, and what that does to a comparison:
//! - the cost keeps explore_lite's formula, distance × `resolution`, so on 2.5 cm cells
//!   the distance weighs half what it does on the 5 cm maps `explore.launch` was tuned
//!   on (the robots favour large frontiers further away a little more);
//! - a robot keeps its goal until it has scanned there (the robots scan only when
//!   stopped); explore_lite re-plans every 3 s and may switch to a better frontier;
//! - "no progress" is judged on the whole scan (less than `no_progress_m2` newly known),
//!   not on the pursued frontier alone;
//! - the map it reports keeps, inside each wall cell, the part the scan saw free (the
//!   cell clipped by the scan's local safe region): coverage then measures exploration,
//!   not the half cell a grid loses along every wall. A plain grid's coverage would be
//!   lower by about that much (3 % in a 2 × 1.5 m room, under 1 % in the office).
//!
//! ```
//! use frontier::{FrontierBlacklist, FrontierConfig, OccupancyGrid, decide_frontier};
//! use shared_map::robots::IdleRobot;
//! use shared_map::scan::{BearingReadings, RangeReading, ScanInput};
//! use shared_map::{Point2, Pose2};
//! // One scan in a 1 m wide corridor, open beyond the sensor's range at both ends.
//! let scan = ScanInput {
//!     pose: Pose2::new(0.0, 0.0, 0.0),
//!     range_min_m: 0.03,
//!     range_max_m: 2.0,
//!     bearings: (0..180)
//!         .map(|i| {
//!             let a = f64::from(i) * 2f64.to_radians();
//!             let s = a.sin().abs();
//!             let reading =
//!                 if s > 0.25 { RangeReading::Range(0.5 / s) } else { RangeReading::OutOfRange };
//!             BearingReadings { bearing_rad: a, samples: vec![reading; 5] }
//!         })
//!         .collect(),
//! };
//! let cfg = FrontierConfig { min_frontier_size: 0.3, ..FrontierConfig::default() };
//! let mut grid = OccupancyGrid::new(&cfg);
//! grid.integrate(&scan, &cfg).unwrap();
//! let robot = IdleRobot { id: 0, position: Point2::new(0.2, 0.0) };
//! let d = decide_frontier(&grid, &[robot], &[], &[], &FrontierBlacklist::default(), 0.0, &cfg);
//! // The nearer end, short of the unknown by the robot's clearance.
//! let goal = d.assignments[0].target;
//! assert!(goal.x > 1.5 && goal.x < 1.92 - cfg.clearance_m() + 0.03, "{goal:?}");
//! ```

pub mod blacklist;
pub mod config;
pub mod decide;
pub mod fill;
pub mod grid;
pub mod search;

pub use blacklist::FrontierBlacklist;
pub use config::{ConfigError, FileError, FrontierConfig};
pub use decide::{FrontierAssignment, FrontierDecision, decide_frontier};
pub use grid::{CellState, OccupancyGrid, ScanUpdate};
pub use search::Frontier;

/// Hand-made scans the unit tests share.
#[cfg(test)]
pub(crate) mod testing {
    use shared_map::Pose2;
    use shared_map::scan::{BearingReadings, RangeReading, ScanInput};

    /// A noise-free 180-bearing scan (5 samples each, 2 m range) from `(x, y)` heading
    /// east; `range(angle)` is the reading, `None` out of range.
    pub(crate) fn scan_at(x: f64, y: f64, range: impl Fn(f64) -> Option<f64>) -> ScanInput {
        ScanInput {
            pose: Pose2::new(x, y, 0.0),
            range_min_m: 0.03,
            range_max_m: 2.0,
            bearings: (0..180)
                .map(|i| {
                    let a = f64::from(i) * 2f64.to_radians();
                    BearingReadings {
                        bearing_rad: a,
                        samples: vec![
                            range(a).map_or(RangeReading::OutOfRange, RangeReading::Range);
                            5
                        ],
                    }
                })
                .collect(),
        }
    }

    /// A 1 m wide corridor along x, open beyond the range at both ends (seen from its
    /// axis).
    pub(crate) fn corridor(a: f64) -> Option<f64> {
        let s = a.sin();
        (s.abs() > 0.25).then(|| 0.5 / s.abs())
    }
}
