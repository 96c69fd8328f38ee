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

/// A side of the person, an arm or a hand (BlazePose's `left` is the person's left).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Deserialize, serde::Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

/// The hips, left then right.
pub const HIPS: [usize; 2] = [23, 24];

impl Side {
    /// Both sides, in the order of per-side arrays (`[left, right]`).
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    /// This side's place in a `[left, right]` array.
    pub const fn index(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 1,
        }
    }

    /// The wire name, `left` or `right`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// The other side.
    pub const fn other(self) -> Side {
        match self {
            Side::Left => Side::Right,
            Side::Right => Side::Left,
        }
    }

    /// Shoulder, elbow and wrist.
    ///
    /// ```
    /// use posebridge::pose::topology::{index_of, Side};
    /// assert_eq!(Side::Right.arm(), ["right_shoulder", "right_elbow", "right_wrist"].map(|n| index_of(n).unwrap()));
    /// ```
    pub const fn arm(self) -> [usize; 3] {
        match self {
            Side::Left => [11, 13, 15],
            Side::Right => [12, 14, 16],
        }
    }

    /// Wrist, pinky and index: what places a hand's region from the body.
    ///
    /// ```
    /// use posebridge::pose::topology::{index_of, Side};
    /// assert_eq!(Side::Left.hand(), ["left_wrist", "left_pinky", "left_index"].map(|n| index_of(n).unwrap()));
    /// ```
    pub const fn hand(self) -> [usize; 3] {
        match self {
            Side::Left => [15, 17, 19],
            Side::Right => [16, 18, 20],
        }
    }

    /// This side's hip.
    pub const fn hip(self) -> usize {
        HIPS[self.index()]
    }
}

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
