//! The safety layer: the governor every command passes, and the plausibility checks that
//! refuse frames no person could produce.
pub mod envelope;
pub mod governor;
pub mod plausibility;
