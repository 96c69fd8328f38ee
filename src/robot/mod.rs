//! Robots: URDF chains, kinematics, human arm angles, and retargeting human motion onto
//! a robot's joints.
pub mod bench;
pub mod cartesian;
pub mod command;
pub mod hand;
pub mod hand_eval;
pub mod human;
pub mod keep_out;
pub mod kinematics;
pub mod mapping;
pub mod model;
pub mod registry;
pub mod retarget;
