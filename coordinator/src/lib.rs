//! The fleet coordinator: [`core`] is the decision logic (pure), [`driver`] what every
//! shell does around it (observations from status, timed planning rounds, released
//! targets), [`clock`] the fleet timeline built from per-source stamps (pure), [`journal`]
//! the core's state as a sequence of changes (pure), [`record`] the append-only run log
//! and its replay.

pub mod clock;
pub mod core;
pub mod driver;
pub mod journal;
pub mod record;

pub use crate::core::{Coordinator, CoordinatorConfig, Plan, RobotObservation, Strategy};
pub use crate::driver::{Driver, Round};
