//! Robots: URDF chains, kinematics, human arm angles, and retargeting human motion onto
//! a robot's joints.
pub mod hand;
pub mod hand_eval;
pub mod human;
pub mod kinematics;
pub mod model;
pub mod registry;
pub mod retarget;
