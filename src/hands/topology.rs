//! The 21 hand landmarks (`mp.solutions.hands.HandLandmark`, lower-cased).

pub const HAND_LANDMARKS: usize = 21;

pub const NAMES: [&str; HAND_LANDMARKS] = [
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_finger_mcp",
    "index_finger_pip",
    "index_finger_dip",
    "index_finger_tip",
    "middle_finger_mcp",
    "middle_finger_pip",
    "middle_finger_dip",
    "middle_finger_tip",
    "ring_finger_mcp",
    "ring_finger_pip",
    "ring_finger_dip",
    "ring_finger_tip",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
];

/// Each finger's four landmarks from its base (CMC for the thumb, MCP for the others) to
/// its tip: thumb, index, middle, ring, pinky.
pub const FINGERS: [[usize; 4]; 5] = [
    [1, 2, 3, 4],
    [5, 6, 7, 8],
    [9, 10, 11, 12],
    [13, 14, 15, 16],
    [17, 18, 19, 20],
];

pub const WRIST: usize = 0;
pub const MIDDLE_MCP: usize = 9;
