//! Robot hands: a URDF tree (a palm with a chain per finger, mimic joints allowed), its
//! forward kinematics, and the two retargeting modes from 21 hand landmarks:
//! direct angles from the landmark geometry, and a vector optimiser in the manner of
//! dex-retargeting (palm → fingertip and palm → middle-joint vectors, scaled, Huber loss,
//! a ‖q − q_prev‖² regulariser, joint-limit bounds, warm start).
//!
//! The robot's palm frame and the human's are matched by construction: origin at the
//! wrist, y along the middle finger's metacarpal, x towards the index finger, z = x × y
//! out of the palm, flexion curling towards +z. That is a right hand; a left hand is
//! mirrored in x first. (MediaPipe labels assume a mirrored image: on a plain camera
//! image its `Left` is the person's right hand.)
//!
//! Split by seam: `model` (URDF tree, forward kinematics), `optimiser` (landmarks → joint
//! angles), `command` (configuration, governor, governed commands).

mod command;
mod model;
mod optimiser;

pub use command::*;
pub use model::*;
pub use optimiser::*;
