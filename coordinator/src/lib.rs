//! The fleet coordinator: [`core`] is the decision logic (pure), [`record`] the
//! append-only run log and its replay.

pub mod core;
pub mod record;

pub use crate::core::{Coordinator, CoordinatorConfig, Plan, RobotObservation, Strategy};
