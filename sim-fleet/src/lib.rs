//! # sim-fleet: simulated robots exploring built-in worlds
//!
//! Stands in for the robots and the ceiling camera only: every virtual robot runs
//! `firmware-core` (the ESP32's logic) on a simulated body with a simulated VL53L0X, and
//! the exploration logic is `shared-map`'s. See [`fleet::run`].

pub mod bench;
pub mod bus_run;
mod contact;
pub mod faults;
pub mod fleet;
pub mod geojson;
pub mod mqtt_robots;
mod overlap;
pub mod raster;
pub mod ros_map;
pub mod world_file;
pub mod worlds;
