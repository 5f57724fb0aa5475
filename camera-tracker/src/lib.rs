//! fleet's camera tracker: a ceiling camera sees an ArUco marker on each robot; the
//! tracker publishes each robot's planar pose, keyed by marker id, on
//! `camera/<camera>/marker/<marker>` ([`protocol::MarkerPose`]).
//!
//! | module | what | OpenCV |
//! |---|---|---|
//! | [`plane`] | the plane the markers move in: fit from marker poses, ray intersection | no |
//! | [`frame`] | the planar frame (optical-axis or floor-marker origin), a marker's planar pose from its corners | no |
//! | [`tracker`] | one frame's detections → robot poses: filters, plane, frame, covariance | no |
//! | [`dictionary`] | predefined dictionary names, custom dictionaries with a large inter-marker distance | no |
//! | [`edges`] | marker corners refined from the marker's straight edges (unbiased under blur) | no |
//! | [`calibration`] | camera intrinsics and their checks | no |
//! | [`config`] | the config file (`config/default.toml`) | no |
//! | [`output`] | the JSON lines of `track --out` | no |
//! | [`vision`] | detection, each marker's 3-D pose, corner rays, calibration files | yes |
//! | [`chessboard`] | chessboard corners and `calibrateCamera` | yes |
//! | [`synth`] | synthetic frames with a known truth (tests, `synth`, `bench`) | yes |

pub mod calibration;
pub mod chessboard;
pub mod config;
pub mod dictionary;
pub mod edges;
pub mod frame;
pub mod output;
pub mod plane;
pub mod synth;
pub mod tracker;
pub mod vision;

#[cfg(test)]
mod vision_tests;
