//! BlazePose's 33-landmark topology, with MediaPipe's lower-case names.

/// Landmark names in model output order (`mp.solutions.pose.PoseLandmark`, lower-cased).
pub const LANDMARK_NAMES: [&str; 33] = [
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
];

/// The landmark model's rows: 33 body landmarks and 6 auxiliary ones (the first two of
/// which seed the next frame's ROI).
pub const MODEL_LANDMARKS: usize = 39;
/// Body landmarks reported.
pub const BODY_LANDMARKS: usize = 33;

/// The index of a landmark by name.
///
/// ```
/// use posebridge::pose::topology::index_of;
/// assert_eq!(index_of("left_elbow"), Some(13));
/// assert_eq!(index_of("elbow"), None);
/// ```
pub fn index_of(name: &str) -> Option<usize> {
    LANDMARK_NAMES.iter().position(|n| *n == name)
}
