//! Occlusion fill for the arms: when BlazePose is unsure of an elbow or a wrist, estimate
//! it from the joints it is sure of instead of passing a wild coordinate on.
//!
//! - [`geometric`]: two-bone IK. The elbow lies on the circle of points at upper-arm
//!   length from the shoulder and forearm length from the wrist; the swivel on that circle
//!   comes from a hint (the last confident elbow, or the low-confidence detection).
//! - [`bones`]: the person's bone lengths, calibrated over confident frames or estimated
//!   from shoulder width.
//! - [`mlp`]: the inputs and outputs of the elbow networks: the thesis replica, the
//!   single-frame model and the sequence model; [`history`]: what a stream remembers of
//!   each arm for the sequence model.
//! - [`fill`]: one frame's fill (the top-level `request` module validates `/v1/keypoints`), [`eval`]: the
//!   hold-out evaluation behind docs/ik.md.
//! - [`sides`]: left/right swaps, detected from the keypoints alone and repaired before
//!   the fill; [`sides_eval`]: the detector on the hold-out sets.
//! - [`joint`]: a joint as the fill returns it and where it came from;
//!   [`expected_error`]: how far a filled joint is expected to be off, and the blend of a
//!   network's elbow toward the geometry.
//!
//! Coordinates are BlazePose world coordinates: metres, origin between the hips, x to the
//! image's right, y down, z away from the camera.

pub mod bones;
pub mod eval;
pub mod expected_error;
pub mod fill;
pub mod geometric;
pub mod history;
pub mod joint;
pub mod mlp;
pub mod sides;
pub mod sides_eval;

/// A point in BlazePose world coordinates (metres).
pub type Point = nalgebra::Vector3<f32>;
