//! The keypoints request and its validation, in one place: every rule names the field it
//! rejects, and nothing is filled from a request that fails any of them.

use serde::Deserialize;

use super::{check_coordinates, landmark_index, CommandSpec, InvalidInput};
use crate::ik::bones::ArmBones;
use crate::ik::fill::{Frame, Observed};
use crate::ik::Point;
use crate::pose::topology::{index_of, BODY_LANDMARKS};

/// Joints every request must carry: the torso frame the fill works in.
pub const REQUIRED: [&str; 4] = ["left_shoulder", "right_shoulder", "left_hip", "right_hip"];

/// `POST /v1/keypoints`.
#[derive(Clone, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct KeypointsRequest {
    /// BlazePose-named world keypoints, metres, hip-centred; any subset that includes the
    /// shoulders and hips.
    #[cfg_attr(feature = "openapi", schema(min_items = 1, max_items = 33))]
    pub keypoints: Vec<KeypointIn>,
    /// The person's bone lengths, when known (else estimated from shoulder width).
    #[serde(default)]
    pub bones: Option<BonesIn>,
    /// A robot to command (`GET /v1/robots`); the response then carries `command`.
    #[serde(default)]
    pub robot: Option<String>,
    /// How the human arm drives the robot (one of the robot's `modes`).
    #[serde(default)]
    pub mode: crate::robot::retarget::RetargetMode,
    /// When these keypoints were captured, seconds (the clock of `previous.timestamp`).
    #[serde(default)]
    pub timestamp: Option<f64>,
    /// The robot's previous command; without it the robot is taken to be at home, at rest,
    /// and nothing moves until a timestamped follow-up arrives.
    #[serde(default)]
    pub previous: Option<crate::robot::retarget::PreviousCommand>,
}

/// One keypoint in.
#[derive(Clone, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct KeypointIn {
    /// A BlazePose landmark name, each at most once.
    #[cfg_attr(feature = "openapi", schema(schema_with = landmark_name))]
    pub name: String,
    /// Metres from the hips, within [`super::MAX_COORDINATE_M`].
    #[cfg_attr(feature = "openapi", schema(minimum = -10.0, maximum = 10.0))]
    pub x: f32,
    #[cfg_attr(feature = "openapi", schema(minimum = -10.0, maximum = 10.0))]
    pub y: f32,
    #[cfg_attr(feature = "openapi", schema(minimum = -10.0, maximum = 10.0))]
    pub z: f32,
    /// In [0, 1]; 1 when absent.
    #[serde(default)]
    #[cfg_attr(feature = "openapi", schema(minimum = 0.0, maximum = 1.0))]
    pub visibility: Option<f32>,
}

/// The OpenAPI schema of a landmark name: one of BlazePose's 33.
#[cfg(feature = "openapi")]
fn landmark_name() -> utoipa::openapi::Object {
    utoipa::openapi::ObjectBuilder::new()
        .schema_type(utoipa::openapi::schema::Type::String)
        .enum_values(Some(crate::pose::topology::LANDMARK_NAMES))
        .build()
}

/// Bone lengths per arm, metres.
#[derive(Clone, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct BonesIn {
    #[serde(default)]
    pub left: Option<ArmBonesIn>,
    #[serde(default)]
    pub right: Option<ArmBonesIn>,
}

#[derive(Clone, Copy, Debug, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct ArmBonesIn {
    /// Metres, within [`ArmBones::is_plausible`]'s 0.05–0.6.
    #[cfg_attr(feature = "openapi", schema(minimum = 0.05, maximum = 0.6))]
    pub upper_arm: f32,
    #[cfg_attr(feature = "openapi", schema(minimum = 0.05, maximum = 0.6))]
    pub forearm: f32,
}

/// A validated request.
#[derive(Clone, Debug)]
pub struct Validated {
    pub frame: Frame,
    pub bones: [Option<ArmBones>; 2],
    /// `previous.keypoints`, for the robot's speed check.
    pub previous_joints: Option<Vec<crate::ik::fill::Joint>>,
}

impl KeypointsRequest {
    /// The robot part of the request.
    pub fn command_spec<'a>(&'a self, robot: &'a str) -> CommandSpec<'a> {
        CommandSpec {
            robot,
            mode: self.mode,
            timestamp: self.timestamp,
            previous: self.previous.as_ref(),
        }
    }

    /// Checks every rule; the first violation is returned.
    ///
    /// ```
    /// use posebridge::request::KeypointsRequest;
    /// let req: KeypointsRequest = serde_json::from_str(r#"{"keypoints": [
    ///     {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0},
    ///     {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0},
    ///     {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0},
    ///     {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 10.0, "visibility": 1.0}]}"#).unwrap();
    /// assert!(req.validate().is_ok()); // 10 m and visibility 1 are the inclusive bounds
    /// ```
    pub fn validate(&self) -> Result<Validated, InvalidInput> {
        if self.keypoints.is_empty() {
            return Err(InvalidInput::new("keypoints", "must not be empty"));
        }
        if self.keypoints.len() > BODY_LANDMARKS {
            return Err(InvalidInput::new(
                "keypoints",
                format!("at most {BODY_LANDMARKS} keypoints"),
            ));
        }
        let mut frame: Frame = [None; BODY_LANDMARKS];
        for (i, k) in self.keypoints.iter().enumerate() {
            let at = |f: &str| format!("keypoints[{i}].{f}");
            let index = landmark_index(&at, &k.name)?;
            if frame[index].is_some() {
                return Err(InvalidInput::new(
                    at("name"),
                    format!("{} given twice", k.name),
                ));
            }
            check_coordinates(&at, [k.x, k.y, k.z])?;
            let visibility = k.visibility.unwrap_or(1.0);
            if !(0.0..=1.0).contains(&visibility) {
                return Err(InvalidInput::new(at("visibility"), "must be in [0, 1]"));
            }
            frame[index] = Some(Observed {
                position: Point::new(k.x, k.y, k.z),
                visibility,
            });
        }
        for name in REQUIRED {
            if index_of(name).and_then(|i| frame[i]).is_none() {
                return Err(InvalidInput::new(
                    "keypoints",
                    format!("{name} is required"),
                ));
            }
        }
        let mut bones = [None, None];
        if let Some(b) = &self.bones {
            for (k, (side, arm)) in [("left", b.left), ("right", b.right)]
                .into_iter()
                .enumerate()
            {
                if let Some(a) = arm {
                    let bone = ArmBones {
                        upper_arm: a.upper_arm,
                        forearm: a.forearm,
                    };
                    if !bone.is_plausible() {
                        return Err(InvalidInput::new(
                            format!("bones.{side}"),
                            "each bone must be 0.05–0.6 m",
                        ));
                    }
                    bones[k] = Some(bone);
                }
            }
        }
        let previous_joints = match &self.robot {
            Some(robot) => self.command_spec(robot).validate()?,
            None => None,
        };
        Ok(Validated {
            frame,
            bones,
            previous_joints,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(extra: &str) -> Result<Validated, InvalidInput> {
        let json = format!(
            r#"{{"keypoints": [
            {{"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0}},
            {{"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0}},
            {{"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0}},
            {{"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0}}{extra}]}}"#
        );
        serde_json::from_str::<KeypointsRequest>(&json)
            .unwrap()
            .validate()
    }

    #[test]
    fn every_rule_names_its_field() {
        assert!(request("").is_ok());
        let field = |extra: &str| request(extra).unwrap_err().field;
        assert_eq!(
            field(r#", {"name": "elbow", "x": 0, "y": 0, "z": 0}"#),
            "keypoints[4].name"
        );
        assert_eq!(
            field(r#", {"name": "left_hip", "x": 0, "y": 0, "z": 0}"#),
            "keypoints[4].name"
        );
        assert_eq!(
            field(r#", {"name": "left_elbow", "x": 0, "y": 10.5, "z": 0}"#),
            "keypoints[4].y"
        );
        assert_eq!(
            field(r#", {"name": "left_elbow", "x": 0, "y": 0, "z": 0, "visibility": 1.01}"#),
            "keypoints[4].visibility"
        );
        assert_eq!(
            field(r#", {"name": "left_elbow", "x": 0, "y": 0, "z": 0, "visibility": -0.0001}"#),
            "keypoints[4].visibility"
        );
        let json = r#"{"keypoints": [{"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0}]}"#;
        let err = serde_json::from_str::<KeypointsRequest>(json)
            .unwrap()
            .validate()
            .unwrap_err();
        assert_eq!(
            (err.field.as_str(), err.message.as_str()),
            ("keypoints", "right_shoulder is required")
        );
    }
}
