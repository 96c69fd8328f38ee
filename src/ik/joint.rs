//! A joint as the fill returns it, and where it came from (detected, filled, or held).

use serde::Serialize;

/// Where a returned joint came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum JointSource {
    Detected,
    IkGeometric,
    IkMlp,
    Held,
}

impl JointSource {
    /// The sources of a joint that was not detected (the fill metric's labels).
    pub const FILLED: [JointSource; 3] = [
        JointSource::IkGeometric,
        JointSource::IkMlp,
        JointSource::Held,
    ];

    /// The wire name (as serialised) and metric label.
    ///
    /// ```
    /// use posebridge::ik::fill::JointSource;
    /// for s in JointSource::FILLED {
    ///     assert_eq!(serde_json::to_value(s).unwrap(), s.as_str());
    /// }
    /// ```
    pub fn as_str(self) -> &'static str {
        match self {
            JointSource::Detected => "detected",
            JointSource::IkGeometric => "ik_geometric",
            JointSource::IkMlp => "ik_mlp",
            JointSource::Held => "held",
        }
    }
}

/// A joint as returned.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Joint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub visibility: f32,
    pub source: JointSource,
    /// For filled joints: a heuristic confidence in [0, 1] (not a calibrated probability).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub confidence: Option<f32>,
    /// For filled joints: the wrist was out of reach of the bones and was clamped.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub clamped: bool,
    /// For filled joints: the expected distance from the true position, in metres (its
    /// reliability on both generators' hold-outs is in docs/ik.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected_error_m: Option<f32>,
    /// The detector had this joint under the other side's label (a left/right swap, seen
    /// from the keypoints alone: `ik::sides`); it is returned under its repaired name.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub side_swapped: bool,
}
