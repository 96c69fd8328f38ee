//! The safety layer: the governor every command passes, the joint limits and states it
//! keeps, and the plausibility checks that refuse frames no person could produce.
pub mod envelope;
pub mod governor;
pub mod limits;
pub mod plausibility;
