//! Protobuf ↔ engine types. Shapes only: every rule is checked by the engine's own
//! validation, so REST and gRPC refuse the same inputs with the same field names.

use tonic::Status;

use super::error::invalid;
use super::pb;
use crate::engine::{FrameAnalysis, KeypointsResult, ModelInfo};
use crate::ik::fill::{Joint, JointSource};
use crate::request::{ArmBonesIn, BonesIn, KeypointIn, KeypointsRequest};
use crate::robot::retarget::{Command, PreviousCommand, PreviousKeypoint, RetargetMode};

/// The retargeting mode of a wire enum value (unspecified = joint mapping).
pub fn mode(value: i32, field: &str) -> Result<RetargetMode, Status> {
    match pb::RetargetMode::try_from(value) {
        Ok(pb::RetargetMode::Unspecified | pb::RetargetMode::Joint) => Ok(RetargetMode::Joint),
        Ok(pb::RetargetMode::Cartesian) => Ok(RetargetMode::Cartesian),
        Err(_) => Err(invalid(field, format!("unknown mode {value}"))),
    }
}

/// A served model as `ListModels` lists it: `GET /v1/models`'s fields, the file and
/// checksum for `admin` keys only (`details`).
pub fn model(m: &ModelInfo, details: bool) -> pb::Model {
    let detail = |s: &String| if details { s.clone() } else { String::new() };
    pb::Model {
        name: m.name.clone(),
        file: detail(&m.entry.file),
        sha256: detail(&m.entry.sha256),
        workers: m.workers as u32,
        backend: m.backend.as_str().to_string(),
        precision: m.precision.as_str().to_string(),
        requested_element: m.requested_element.as_str().to_string(),
        element: m.element.as_str().to_string(),
    }
}

pub fn keypoints_in(k: Vec<pb::Keypoint3>) -> Vec<KeypointIn> {
    k.into_iter()
        .map(|k| KeypointIn {
            name: k.name,
            x: k.x,
            y: k.y,
            z: k.z,
            visibility: k.visibility,
        })
        .collect()
}

fn previous(p: pb::PreviousCommand) -> PreviousCommand {
    PreviousCommand {
        positions: p.positions,
        velocities: (!p.velocities.is_empty()).then_some(p.velocities),
        timestamp: p.timestamp,
        keypoints: (!p.keypoints.is_empty()).then(|| {
            p.keypoints
                .into_iter()
                .map(|k| PreviousKeypoint {
                    name: k.name,
                    x: k.x,
                    y: k.y,
                    z: k.z,
                })
                .collect()
        }),
    }
}

/// The robot part of a request: name, mode, timestamp, previous command.
pub struct CommandParts {
    pub robot: String,
    pub mode: RetargetMode,
    pub timestamp: Option<f64>,
    pub previous: Option<PreviousCommand>,
}

pub fn command_request(c: pb::CommandRequest) -> Result<CommandParts, Status> {
    if c.robot.is_empty() {
        return Err(invalid("command.robot", "name a robot (ListRobots)"));
    }
    Ok(CommandParts {
        robot: c.robot,
        mode: mode(c.mode, "command.mode")?,
        timestamp: c.timestamp,
        previous: c.previous.map(previous),
    })
}

/// `FillKeypoints` → the REST request type, validated by the same code.
pub fn keypoints_request(r: pb::FillKeypointsRequest) -> Result<KeypointsRequest, Status> {
    let bones = |b: Option<pb::ArmBones>| {
        b.map(|b| ArmBonesIn {
            upper_arm: b.upper_arm,
            forearm: b.forearm,
        })
    };
    let command = r.command.map(command_request).transpose()?;
    let (robot, mode, timestamp, previous) = match command {
        Some(c) => (Some(c.robot), c.mode, c.timestamp, c.previous),
        None => (None, RetargetMode::Joint, None, None),
    };
    Ok(KeypointsRequest {
        keypoints: keypoints_in(r.keypoints),
        bones: Some(BonesIn {
            left: bones(r.left_bones),
            right: bones(r.right_bones),
        }),
        robot,
        mode,
        timestamp,
        previous,
    })
}

fn source(s: JointSource) -> pb::JointSource {
    match s {
        JointSource::Detected => pb::JointSource::Detected,
        JointSource::IkGeometric => pb::JointSource::IkGeometric,
        JointSource::IkMlp => pb::JointSource::IkMlp,
        JointSource::Held => pb::JointSource::Held,
    }
}

pub fn joints(j: &[Joint]) -> Vec<pb::Joint> {
    j.iter()
        .map(|j| pb::Joint {
            name: j.name.to_string(),
            x: j.x,
            y: j.y,
            z: j.z,
            visibility: j.visibility,
            source: source(j.source) as i32,
            confidence: j.confidence,
            clamped: j.clamped,
            expected_error_m: j.expected_error_m,
            side_swapped: j.side_swapped,
        })
        .collect()
}

pub fn command(c: &Command) -> pb::Command {
    pb::Command {
        robot: c.robot.clone(),
        joint_names: c.joint_names.clone(),
        positions: c.positions.clone(),
        velocities: c.velocities.clone(),
        status: c.status.clone(),
    }
}

pub fn keypoints_result(r: &KeypointsResult) -> pb::FillKeypointsResponse {
    pb::FillKeypointsResponse {
        joints: joints(&r.joints),
        command: r.command.as_ref().map(command),
        ik_ms: r.timings_ms.ik,
    }
}

pub fn frame_analysis(a: &FrameAnalysis) -> pb::AnalyzeFrameResponse {
    let t = &a.timings_ms;
    pb::AnalyzeFrameResponse {
        width: a.width,
        height: a.height,
        people: a
            .people
            .iter()
            .map(|p| pb::Person {
                score: p.score,
                keypoints: p
                    .keypoints
                    .iter()
                    .map(|k| pb::ImageKeypoint {
                        name: k.name.to_string(),
                        x: k.x,
                        y: k.y,
                        z: k.z,
                        visibility: k.visibility,
                        presence: k.presence,
                    })
                    .collect(),
                world_keypoints: p
                    .world_keypoints
                    .iter()
                    .map(|k| pb::Keypoint3 {
                        name: k.name.to_string(),
                        x: k.x,
                        y: k.y,
                        z: k.z,
                        visibility: None,
                    })
                    .collect(),
                joints: joints(&p.joints),
            })
            .collect(),
        command: a.command.as_ref().map(command),
        hands: a
            .hands
            .iter()
            .flatten()
            .map(|h| {
                let k = |name: &str, x, y, z| pb::HandKeypoint {
                    name: name.to_string(),
                    x,
                    y,
                    z,
                };
                pb::Hand {
                    handedness: format!("{:?}", h.handedness),
                    handedness_score: h.handedness_score,
                    score: h.score,
                    source: match h.source {
                        crate::engine::HandSource::Pose => "pose",
                        crate::engine::HandSource::PalmDetector => "palm_detector",
                        crate::engine::HandSource::Tracked => "tracked",
                    }
                    .to_string(),
                    keypoints: h
                        .keypoints
                        .iter()
                        .map(|p| k(p.name, p.x, p.y, p.z))
                        .collect(),
                    world_keypoints: h
                        .world_keypoints
                        .iter()
                        .map(|p| k(p.name, p.x, p.y, p.z))
                        .collect(),
                    command: h.command.as_ref().map(command),
                }
            })
            .collect(),
        timings_ms: Some(pb::StageTimings {
            decode: t.decode,
            detect: t.detect,
            landmarks: t.landmarks,
            ik: t.ik,
            queue: t.queue,
            total: t.total,
            hands: t.hands,
        }),
    }
}

/// A hand-command request → the engine's; unknown modes and sides are refused by field.
pub fn hand_request(h: &pb::HandCommandRequest) -> Result<crate::engine::HandSpec<'_>, Status> {
    let mode = crate::robot::hand::HandMode::parse(&h.mode)
        .ok_or_else(|| invalid("hand.mode", format!("{:?}: use vector or direct", h.mode)))?;
    let side = crate::robot::hand::parse_side(&h.side)
        .ok_or_else(|| invalid("hand.side", format!("{:?}: use right or left", h.side)))?;
    if h.robot.is_empty() {
        return Err(invalid("hand.robot", "name a robot hand"));
    }
    Ok(crate::engine::HandSpec {
        robot: &h.robot,
        mode,
        side,
        previous: None,
        dt: None,
    })
}
