//! One JSON line per marker per frame (`track --out FILE.jsonl`).

use crate::tracker::TrackedMarker;
use serde::{Deserialize, Serialize};

/// One line of `track --out`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PoseLine {
    /// Frame number, from 0.
    pub frame: u64,
    /// Marker id.
    pub marker: u16,
    /// Robot wearing it.
    pub robot: u16,
    /// Frame time, seconds (camera host clock; image folders: frame / fps).
    pub stamp_s: f64,
    /// Planar X, metres.
    pub x_m: f64,
    /// Planar Y, metres.
    pub y_m: f64,
    /// Heading, radians.
    pub theta_rad: f64,
    /// Reprojection error, pixels.
    pub reproj_px: f64,
}

impl PoseLine {
    /// The line for one tracked marker.
    pub fn new(frame: u64, stamp_s: f64, m: &TrackedMarker) -> Self {
        Self {
            frame,
            marker: m.marker,
            robot: m.robot,
            stamp_s,
            x_m: m.pose.x_m,
            y_m: m.pose.y_m,
            theta_rad: m.pose.heading_rad,
            reproj_px: m.reprojection_px,
        }
    }

    /// The line as text, without the newline.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}
