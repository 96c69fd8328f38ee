//! Robot arms: URDF models and their kinematics (issue 5; retargeting and the safety
//! governor build on this).

pub mod human;
pub mod kinematics;
pub mod model;
pub mod registry;
pub mod retarget;
