//! Path following (seed §3): a path is a polyline; each segment is a 1-D P-controlled move
//! towards its end point, at `gain · distance` capped at the top speed; the follower
//! switches to the next waypoint when closer than `switch_radius_m`, and has arrived when
//! closer than `arrive_radius_m` to the last one. Heading is held (the omni robot needs
//! no turning to move), so the ranger keeps its orientation.

use crate::trig::sqrt;
use alloc::vec::Vec;
use protocol::{Point2, Pose2};

/// Follower gains and radii. Keep `switch_radius_m` below the planner's wall margin
/// (`NbvConfig::wall_margin_m`, 4 cm): a robot that switches to the next waypoint early
/// leaves the planned polyline by up to that much at a corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerConfig {
    /// Speed per metre of remaining distance, 1/s.
    pub gain_per_s: f32,
    /// Top speed, m/s.
    pub max_speed_m_s: f32,
    /// Switch to the next waypoint when this close, metres.
    pub switch_radius_m: f32,
    /// Arrived when this close to the last waypoint, metres.
    pub arrive_radius_m: f32,
}

impl Default for FollowerConfig {
    fn default() -> Self {
        // Switching early cuts the corner by up to `switch_radius_m`; the planner keeps
        // 4 cm of clearance beyond the robot's radius, so the cut must stay well inside it
        // (at 5 cm robots touched the obstacles they were routed around).
        Self { gain_per_s: 1.5, max_speed_m_s: 0.15, switch_radius_m: 0.02, arrive_radius_m: 0.02 }
    }
}

/// What the follower wants this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FollowCommand {
    /// Move with this global velocity (m/s).
    Move {
        /// East, m/s.
        vx_m_s: f32,
        /// North, m/s.
        vy_m_s: f32,
    },
    /// The last waypoint is reached.
    Arrived,
}

/// Follows one path.
#[derive(Debug, Clone, PartialEq)]
pub struct PathFollower {
    waypoints: Vec<Point2>,
    index: usize,
}

fn dist(a: Point2, b: Point2) -> f32 {
    let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
    sqrt(dx * dx + dy * dy)
}

impl PathFollower {
    /// A follower for `waypoints` (an empty path counts as arrived).
    pub fn new(waypoints: Vec<Point2>) -> Self {
        Self { waypoints, index: 0 }
    }

    /// Index of the waypoint being approached.
    pub fn waypoint_index(&self) -> usize {
        self.index
    }

    /// Path length still to go from `pose`, metres.
    pub fn remaining_m(&self, pose: &Pose2) -> f32 {
        let here = Point2 { x_m: pose.x_m, y_m: pose.y_m };
        let Some(&next) = self.waypoints.get(self.index) else { return 0.0 };
        dist(here, next)
            + self.waypoints[self.index..].windows(2).map(|w| dist(w[0], w[1])).sum::<f32>()
    }

    /// The command for the current pose.
    pub fn step(&mut self, pose: &Pose2, cfg: &FollowerConfig) -> FollowCommand {
        let here = Point2 { x_m: pose.x_m, y_m: pose.y_m };
        while self.index + 1 < self.waypoints.len()
            && dist(here, self.waypoints[self.index]) < cfg.switch_radius_m
        {
            self.index += 1;
        }
        let Some(&target) = self.waypoints.get(self.index) else { return FollowCommand::Arrived };
        let d = dist(here, target);
        if self.index + 1 == self.waypoints.len() && d < cfg.arrive_radius_m {
            return FollowCommand::Arrived;
        }
        let speed = (cfg.gain_per_s * d).min(cfg.max_speed_m_s);
        let k = if d > 0.0 { speed / d } else { 0.0 };
        FollowCommand::Move {
            vx_m_s: k * (target.x_m - here.x_m),
            vy_m_s: k * (target.y_m - here.y_m),
        }
    }
}
