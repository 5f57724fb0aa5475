//! # fleet wire contract
//!
//! Everything that crosses a process boundary in fleet is defined here:
//!
//! * [`ids`]: robot, marker and camera ids and run names, each rendering as one key chunk;
//! * [`msg`]: the message types (scans, poses, maps, targets, status, telemetry, control);
//! * [`map_delta`]: the global map as deltas on an earlier version, and a follower that
//!   keeps a receiver's copy;
//! * [`keys`]: **the only place key expressions are written**, with the key table;
//! * [`codec`]: **the only place the wire encoding (postcard) is named**, with a versioned
//!   header, a size limit and typed decode errors;
//! * [`access`]: who may publish, subscribe, serve and query what (the secure
//!   deployment's access control is generated from it);
//! * [`check`]: plausibility checks after decoding; [`source`]: order of sequence numbers
//!   and stamps within one source (what a forged message may not break).
//!
//! The crate is `#![no_std]` + `alloc` so the ESP32 firmware shares it; the `std` feature
//! (default) only adds `std::error::Error` implementations.
//!
//! Units are SI (metres, radians, seconds) unless a field name says otherwise
//! (`_mm`, `_us`). Frames: map X east, Y north, heading from X counter-clockwise; robot
//! frame X forward (towards the ranger), Y left.
#![no_std]

extern crate alloc;

pub mod access;
pub mod check;
pub mod codec;
pub mod fixtures;
pub mod ids;
pub mod keys;
pub mod map_delta;
pub mod msg;
pub mod source;

pub use codec::{DecodeError, EncodeError, MessageKind, PROTOCOL_VERSION, WireMessage};
pub use ids::{CameraId, IdError, MarkerId, RobotId, RunName};
pub use msg::*;
