//! MediaPipe Hands: the palm detector, the hand landmark model, the ROI from the body's
//! wrist, index and pinky (so the palm detector can be skipped), and the 21-point topology.
pub mod detector;
pub mod landmarks;
pub mod pipeline;
pub mod topology;
