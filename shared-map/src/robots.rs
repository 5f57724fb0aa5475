//! The robots a planner plans for: idle ones waiting for a target, busy ones driving or
//! scanning. Both exploration strategies (NBV here, the frontier baseline in its own crate)
//! take these, so they live apart from either.

use crate::geom::Point2;

/// A robot waiting for a target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdleRobot {
    /// The robot's number in the fleet (`protocol::RobotId`'s; returned in the assignment).
    pub id: u16,
    /// Where it is.
    pub position: Point2,
}

/// A robot on its way to a target (or scanning).
#[derive(Debug, Clone, PartialEq)]
pub struct BusyRobot {
    /// Where it is.
    pub position: Point2,
    /// Where it is going (its view is already expected).
    pub target: Point2,
    /// The part of its path still to drive (empty while scanning): other robots' paths
    /// keep clear of it, since both move at once.
    pub remaining_path: Vec<Point2>,
    /// Stopped for good (its agent is gone): still an obstacle, but it will reveal nothing,
    /// so it does not keep exploration from being done.
    pub parked: bool,
}
