//! The keypoints path (`POST /v1/keypoints`, gRPC `FillKeypoints`) and what it shares with
//! frames and streams: the occlusion fill through the elbow networks' batchers, and the
//! stateless robot command.

use std::time::Instant;

use serde::Serialize;

use super::{Admission, Engine, EngineError};
use crate::ik::bones::ArmBones;
use crate::ik::fill::{arm_bones, fill, mlp_rows, FillBones, Frame, Joint, JointSource, MlpInput};
use crate::ik::mlp::History;
use crate::ik::sides::{detect, mark, Decision, Repair};
use crate::request::{CommandSpec, InvalidInput, KeypointsRequest};
use crate::robot::registry::Robot;
use crate::robot::retarget::{command as retarget, resume, Command, Inputs};

/// A world keypoint in metres, origin between the hips, y down (BlazePose world axes).
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct WorldKeypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// The result of `POST /v1/keypoints`.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct KeypointsResult {
    pub joints: Vec<Joint>,
    /// The governed robot command, when the request named a robot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<Command>,
    /// Milliseconds: the fill itself, and the whole request.
    pub timings_ms: IkTimings,
}

/// Milliseconds spent on one keypoints request.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct IkTimings {
    pub ik: f64,
    pub total: f64,
}

impl Engine {
    /// Fills the occluded arm joints of one frame of world keypoints, the networks' rows
    /// going through their batchers. `given` are the client's bones (streams: the
    /// calibrated ones), inputs of the networks and the circle of the fill; `history`
    /// (streams) selects the sequence model for an arm.
    pub async fn fill_frame(
        &self,
        frame: &Frame,
        given: [Option<ArmBones>; 2],
        history: &[Option<History>; 2],
        deadline: Instant,
    ) -> Result<Vec<Joint>, EngineError> {
        let ik = &self.config.ik;
        let rows = mlp_rows(frame, ik.threshold, ik.method, history, given);
        let runs = rows.into_iter().map(|row| async move {
            let batcher = match row.input {
                MlpInput::Frame(_) => &self.ik,
                MlpInput::Sequence(_) => &self.ik_sequence,
            };
            let item = batcher.infer(row.input.values().to_vec(), deadline).await?;
            let prediction = item
                .outputs
                .first()
                .and_then(|o| row.prediction(o))
                .ok_or_else(|| EngineError::internal("elbow model returned a malformed output"))?;
            Ok::<_, EngineError>((row.arm.side, prediction))
        });
        let predicted = futures::future::join_all(runs)
            .await
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        let bones = [
            FillBones::of(frame, ik.threshold, given[0]),
            FillBones::of(frame, ik.threshold, given[1]),
        ];
        let joints = fill(frame, ik.threshold, ik.method, bones, &predicted);
        for j in joints.iter().filter(|j| j.source != JointSource::Detected) {
            self.metrics
                .ik_fills
                .with_label_values(&[j.source.as_str()])
                .inc();
        }
        Ok(joints)
    }

    /// One frame on its own (`/v1/keypoints`, `/v1/frames`): a left/right swap the
    /// keypoints show clearly is repaired (the joints it moved flagged `side_swapped`),
    /// then the frame is filled. Returns the repaired frame, its joints and the repair
    /// (for the caller's other per-landmark outputs, [`Repair::relabel`]).
    pub async fn fill_repaired(
        &self,
        frame: &Frame,
        given: [Option<ArmBones>; 2],
        deadline: Instant,
    ) -> Result<(Frame, Vec<Joint>, Repair), EngineError> {
        let sides = detect(frame, self.config.ik.threshold, given);
        self.count_sides(&sides);
        let frame = sides.repair.apply(frame);
        let mut joints = self
            .fill_frame(&frame, given, &[None, None], deadline)
            .await?;
        mark(&mut joints, sides.repair);
        Ok((frame, joints, sides.repair))
    }

    /// Counts a left/right verdict that was not plain (`posebridge_ik_sides_total`): a
    /// repair by what it exchanged, or a frame left alone as ambiguous.
    pub fn count_sides(&self, sides: &Decision) {
        let verdict = match sides.repair.as_str() {
            Some(exchange) => exchange,
            None if sides.ambiguous => "ambiguous",
            None => return,
        };
        self.metrics.ik_sides.with_label_values(&[verdict]).inc();
    }

    /// The stateless command for one frame's joints: governed from `spec.previous` (or from
    /// home at rest), checked for plausibility against the frame's bones. `spec` has been
    /// validated (its previous keypoints are `previous_joints`).
    pub(super) fn command(
        &self,
        robot: &Robot,
        spec: &CommandSpec,
        joints: &[Joint],
        frame: &Frame,
        bones: [Option<ArmBones>; 2],
        previous_joints: Option<&[Joint]>,
    ) -> Result<Command, EngineError> {
        let reference = arm_bones(
            frame,
            self.config.ik.threshold,
            bones[robot.config.arm.index()],
        );
        let mut governor = resume(robot, spec.previous)
            .map_err(|e| InvalidInput::new(e.field(), e.to_string()))?;
        let inputs = Inputs {
            joints,
            previous_joints,
            dt: spec.dt(),
            reference: &reference,
            max_expected_error_m: self.config.ik.max_expected_error_m,
        };
        let command = retarget(robot, spec.mode, &mut governor, &inputs).ok_or_else(|| {
            InvalidInput::new(
                "mode",
                format!("robot {} has no {:?} mode", robot.name, spec.mode),
            )
        })?;
        self.count_interventions(&command);
        Ok(command)
    }

    /// Validates 3D keypoints and fills their occluded arm joints.
    pub async fn fill_keypoints(
        &self,
        _admission: &Admission,
        request: &KeypointsRequest,
    ) -> Result<KeypointsResult, EngineError> {
        let started = Instant::now();
        let valid = request.validate()?;
        let robot = request
            .robot
            .as_deref()
            .map(|name| self.robot(name))
            .transpose()?;
        if let Some(r) = robot {
            // Refused before the fill, by the rule the governor resumes with.
            resume(r, request.previous.as_ref())
                .map_err(|e| InvalidInput::new(e.field(), e.to_string()))?;
        }
        let (frame, joints, _) = self
            .fill_repaired(
                &valid.frame,
                valid.bones,
                started + self.config.request_timeout(),
            )
            .await?;
        let command = match robot {
            Some(r) => Some(self.command(
                r,
                &request.command_spec(&r.name),
                &joints,
                &frame,
                valid.bones,
                valid.previous_joints.as_deref(),
            )?),
            None => None,
        };
        let total = started.elapsed();
        self.metrics
            .stage_duration
            .with_label_values(&["ik"])
            .observe(total.as_secs_f64());
        let ms = total.as_secs_f64() * 1e3;
        Ok(KeypointsResult {
            joints,
            command,
            timings_ms: IkTimings { ik: ms, total: ms },
        })
    }
}

/// Named world keypoints (metres).
pub(super) fn world_keypoints(points: &[[f32; 3]], names: &[&'static str]) -> Vec<WorldKeypoint> {
    points
        .iter()
        .zip(names)
        .map(|(v, &name)| WorldKeypoint {
            name,
            x: v[0],
            y: v[1],
            z: v[2],
        })
        .collect()
}
