//! # firmware-core: the robot's own logic, `no_std`
//!
//! Runs unchanged on the ESP32-C3 and inside sim-fleet's virtual robots, so every
//! simulated run exercises the code that drives the real fleet. No allocation in the
//! control path beyond the scan being assembled, no clock (time comes in as `dt`), no
//! floating-point libm beyond what `core` offers (sin/cos via a small polynomial).
//!
//! | module | concept |
//! |---|---|
//! | [`kinematics`] | 3-wheel omni drive: body velocity ⇄ wheel speeds, saturation |
//! | [`follower`] | P path follower with waypoint switching |
//! | [`robot`] | the state machine: init → scan → wait for path → follow → scan |
#![no_std]

extern crate alloc;

pub mod follower;
pub mod kinematics;
pub mod robot;
mod trig;
