//! # fleet-viz: the Rerun view of a fleet
//!
//! One crate owns the view so every binary draws the same thing on the same entity paths
//! ([`entities`], a table of path, archetype and publisher), with the same layout
//! ([`view::blueprint`]: map large, plots beside) and the same `--rerun` option
//! ([`sink::RerunSink`]: `spawn | connect[=URL] | save=FILE.rrd | off`).
//!
//! The Rust `rerun` crate is pinned to the version of the Python `rerun-sdk` the tests
//! read recordings back with (`=0.36.3`).

pub mod entities;
pub mod sink;
pub mod view;

pub use sink::RerunSink;
pub use view::{Viewer, VizError};
