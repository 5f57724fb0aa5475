//! The fleet coordinator: [`core`] is the decision logic (pure), [`clock`] the fleet
//! timeline built from per-source stamps (pure), [`record`] the append-only run log and its
//! replay.

pub mod clock;
pub mod core;
pub mod record;

pub use crate::core::{Coordinator, CoordinatorConfig, Plan, RobotObservation, Strategy};
