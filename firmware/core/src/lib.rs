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
//! | [`motor`] | wheel PID on an inverse lookup table, anti-windup under common saturation |
//! | [`kalman`] | Kalman filters: heading (gyro + magnetometer + camera), position (accelerometer + camera) |
//! | [`calibration`] | gyro/accelerometer bias and noise at rest, magnetometer hard/soft iron (ellipse fit) |
//! | [`battery`] | the divider's reading filtered, a latched low-battery state |
//! | [`follower`] | P path follower with waypoint switching |
//! | [`scan`] | one 360° scan: stop-and-sample, or a continuous turn that repeats what disagrees |
//! | [`robot`] | the state machine: init → scan → wait for path → follow → scan, failed |
//!
//! On the ESP32 one control tick reads the sensors, runs the filters for the pose, steps
//! the [`robot::Robot`] for wheel set-points, and the [`motor::DriveController`] turns
//! them into duties; the simulator steps the same `Robot` against an ideal body.
#![no_std]

extern crate alloc;

pub mod battery;
pub mod calibration;
pub mod follower;
pub mod kalman;
pub mod kinematics;
pub mod motor;
pub mod robot;
pub mod scan;
mod trig;
