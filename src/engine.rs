//! The transport-neutral core: loads the models, runs a frame through the pipeline, and
//! reports errors as one enum that the HTTP (and gRPC) layers map to their status codes.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ort::environment::Environment;
use serde::Serialize;

use crate::batch::{BatchConfig, BatchError, Batcher};
use crate::config::Config;
use crate::ik::bones::ArmBones;
use crate::ik::fill::{arm_bones, fill, mlp_rows, Frame, Joint, JointSource, MlpInput, Observed};
use crate::ik::mlp::History;
use crate::ik::request::{InvalidInput, KeypointsRequest};
use crate::ik::Point;
use crate::metrics::Metrics;
use crate::pose::landmarks::PoseLandmarks;
use crate::pose::pipeline::{
    PoseError, PoseOptions, PosePipeline, DETECTOR_OUTPUTS, LANDMARK_OUTPUTS,
};
use crate::pose::topology::LANDMARK_NAMES;
use crate::robot::registry::{ArmSide, Robot, RobotRegistry};
use crate::robot::request::CommandSpec;
use crate::robot::retarget::{command as retarget, governor_for, Command, Inputs};
use crate::runtime::manifest::{Manifest, ModelEntry};
use crate::runtime::session::{Model, SessionOptions};
use crate::runtime::{library, RuntimeError};
use crate::vision::budget::{BudgetError, MemoryBudget, Reservation};
use crate::vision::image::{decode_probed, probe, DecodeError, FrameFormat, RgbImage};
use crate::vision::rect::NormRect;

/// The detector model's manifest name.
pub const POSE_DETECTOR: &str = "pose_detection";
/// The landmark model's manifest name (`model_complexity=1`).
pub const POSE_LANDMARKS: &str = "pose_landmark_full";
/// MediaPipe Hands' palm detector and landmark model (`model_complexity=1`).
pub const PALM_DETECTOR: &str = "palm_detection_full";
pub const HAND_LANDMARKS: &str = "hand_landmark_full";
/// The elbow MLP used for occlusion fill of single frames.
pub const IK_MLP: &str = "ik_mlp_posebridge";
/// The elbow MLP used in streams, with the arm's history.
pub const IK_MLP_SEQUENCE: &str = "ik_mlp_posebridge_seq";

/// An image keypoint: x, y in pixels; z on the scale of x (MediaPipe's z × image width),
/// negative towards the camera.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Keypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub visibility: f32,
    pub presence: f32,
}

/// A world keypoint in metres, origin between the hips, y down (BlazePose world axes).
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct WorldKeypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// A hand keypoint: x, y in pixels, z on the scale of x (relative to the wrist).
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct HandKeypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// Where a hand's region came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum HandSource {
    /// The body's wrist, index and pinky: the palm detector was skipped.
    Pose,
    PalmDetector,
}

/// One hand.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Hand {
    /// MediaPipe's label, which assumes a mirrored image: on a plain camera image `left`
    /// is the person's right hand.
    #[schema(value_type = String)]
    pub handedness: crate::hands::landmarks::Handedness,
    pub handedness_score: f32,
    /// The hand flag.
    pub score: f32,
    pub source: HandSource,
    pub roi: NormRect,
    pub keypoints: Vec<HandKeypoint>,
    /// Metres, origin near the hand's centre.
    pub world_keypoints: Vec<WorldKeypoint>,
    /// The governed command for the configured robot hand, when one was asked for.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<Command>,
}

/// One person.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct Person {
    /// The landmark model's pose flag.
    pub score: f32,
    /// The region the landmarks were computed in (normalised, rotation in radians).
    pub roi: NormRect,
    pub keypoints: Vec<Keypoint>,
    pub world_keypoints: Vec<WorldKeypoint>,
    /// The world keypoints with occluded arm joints filled (`source` says which).
    pub joints: Vec<Joint>,
}

/// The result of `POST /v1/keypoints`.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct KeypointsResult {
    pub joints: Vec<Joint>,
    /// The governed robot command, when the request named a robot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<Command>,
    /// Milliseconds: the fill itself, and the whole request.
    pub timings_ms: IkTimings,
}

/// Milliseconds spent on one keypoints request.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct IkTimings {
    pub ik: f64,
    pub total: f64,
}

/// Milliseconds spent per stage of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, utoipa::ToSchema)]
pub struct StageTimings {
    pub decode: f64,
    pub detect: f64,
    pub landmarks: f64,
    /// Occlusion fill of the world keypoints.
    pub ik: f64,
    /// The hand pipeline (when hands were asked for).
    pub hands: f64,
    /// Time spent queued for the models (not included in detect or landmarks).
    pub queue: f64,
    pub total: f64,
}

/// The result for one frame.
#[derive(Clone, Debug, PartialEq, Serialize, utoipa::ToSchema)]
pub struct FrameAnalysis {
    pub width: u32,
    pub height: u32,
    pub people: Vec<Person>,
    /// Hands, when asked for (`?hands=true` or `hands.enabled`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hands: Option<Vec<Hand>>,
    /// The governed robot command from the first person, when the request named a robot.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<Command>,
    pub timings_ms: StageTimings,
}

/// What a frame request asks for beyond the body keypoints.
#[derive(Clone, Copy, Debug, Default)]
pub struct FrameOptions<'a> {
    /// A robot command from the first person.
    pub command: Option<&'a CommandSpec<'a>>,
    /// Hands (also on when `hands.enabled`).
    pub hands: bool,
    /// A robot-hand command from one of the hands (implies `hands`).
    pub hand: Option<HandSpec<'a>>,
}

/// A robot-hand command request.
#[derive(Clone, Copy, Debug)]
pub struct HandSpec<'a> {
    pub robot: &'a str,
    pub mode: crate::robot::hand::HandMode,
    /// The person's hand that drives it: right (`true`) or left.
    pub right: bool,
    /// The previous hand command and the time since it, for the governor.
    pub previous: Option<&'a crate::safety::governor::JointState>,
    pub dt: Option<f64>,
}

/// A model as `GET /v1/models` lists it.
#[derive(Clone, Debug, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    pub name: String,
    #[schema(value_type = String)]
    pub path: PathBuf,
    pub workers: usize,
    #[serde(flatten)]
    pub entry: ModelEntry,
}

/// Why a request could not be served. Every transport maps each variant to a status.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error("overloaded: {model} queue is full ({capacity} waiting); retry later")]
    Overloaded { model: String, capacity: usize },
    #[error("overloaded: {limit} frames already in flight; retry later")]
    InFlightFull { limit: usize },
    #[error("deadline exceeded: {model} could not start within the request timeout (waited {waited_ms:.1} ms)")]
    DeadlineExceeded { model: String, waited_ms: f64 },
    #[error("invalid input: {0}")]
    InvalidInput(#[from] InvalidInput),
    #[error("unknown robot {name:?}; GET /v1/robots lists them")]
    UnknownRobot { name: String },
    #[error("not ready: models are still loading or warming up")]
    NotReady,
    #[error("internal error: {message}")]
    Internal { message: String },
    #[error(transparent)]
    Budget(#[from] BudgetError),
}

impl From<PoseError> for EngineError {
    fn from(e: PoseError) -> Self {
        match e {
            PoseError::Batch(b) => b.into(),
            PoseError::Output(message) => EngineError::Internal { message },
        }
    }
}

impl From<BatchError> for EngineError {
    fn from(e: BatchError) -> Self {
        match e {
            BatchError::Overloaded { model, capacity } => {
                EngineError::Overloaded { model, capacity }
            }
            BatchError::DeadlineExceeded { model, waited_ms } => {
                EngineError::DeadlineExceeded { model, waited_ms }
            }
            e @ (BatchError::Backend { .. }
            | BatchError::InputSize { .. }
            | BatchError::Stopped { .. }) => EngineError::Internal {
                message: e.to_string(),
            },
        }
    }
}

impl EngineError {
    /// A stable, machine-readable name for the error, sent as `kind`.
    pub fn kind(&self) -> &'static str {
        match self {
            EngineError::Decode(d) => d.kind(),
            EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => "overloaded",
            EngineError::DeadlineExceeded { .. } => "deadline",
            EngineError::InvalidInput(_) => "invalid_input",
            EngineError::UnknownRobot { .. } => "unknown_robot",
            EngineError::NotReady => "not_ready",
            EngineError::Internal { .. } => "internal",
            EngineError::Budget(BudgetError::Exhausted { .. }) => "memory_budget",
            EngineError::Budget(BudgetError::TooLarge { .. }) => "frame_too_large",
        }
    }
}

/// A frame's place in the pipeline, held until its result is ready.
pub struct Admission {
    _permit: tokio::sync::OwnedSemaphorePermit,
}

/// The loaded service core.
pub struct Engine {
    admission: Arc<tokio::sync::Semaphore>,
    /// Decoded bytes, process-wide (`memory` config).
    budget: MemoryBudget,
    config: Config,
    pose: PosePipeline,
    hands: crate::hands::pipeline::HandPipeline,
    ik: Batcher,
    ik_sequence: Batcher,
    robots: RobotRegistry,
    robot_hands: std::collections::BTreeMap<String, crate::robot::hand::RobotHand>,
    models: Vec<ModelInfo>,
    metrics: Arc<Metrics>,
    ready: AtomicBool,
}

fn spawn_batcher(
    env: &Environment,
    config: &Config,
    dir: &std::path::Path,
    manifest: &Manifest,
    name: &str,
    roles: &[&str],
    metrics: &Arc<Metrics>,
) -> Result<(Batcher, ModelInfo), RuntimeError> {
    let r = &config.runtime;
    let options = SessionOptions {
        intra_threads: r.intra_threads,
        spinning: r.spinning,
        provider: r.execution_provider,
    };
    let sessions = (0..r.workers)
        .map(|_| Model::load(env, dir, manifest, name, roles, &options))
        .collect::<Result<Vec<_>, _>>()?;
    let b = &config.batching;
    let batch = BatchConfig {
        max_batch: b.max_batch,
        max_queue_delay: Duration::from_millis(b.max_queue_delay_ms),
        queue_capacity: b.queue_capacity,
        worker_nice: r.worker_nice,
    };
    let info = ModelInfo {
        name: name.to_string(),
        path: dir.join(&manifest.entry(name)?.file),
        workers: r.workers,
        entry: manifest.entry(name)?.clone(),
    };
    metrics
        .queue_capacity
        .with_label_values(&[name])
        .set(b.queue_capacity as i64);
    Ok((Batcher::spawn(name, sessions, batch, metrics.clone()), info))
}

impl Engine {
    /// Loads ONNX Runtime and the models (checksums verified) and starts the batchers.
    /// The engine is not ready until [`Engine::warm_up`] has run.
    pub fn load(config: &Config, metrics: Arc<Metrics>) -> Result<Self, RuntimeError> {
        let (lib, env) =
            library::init(config.runtime.ort_library.as_deref(), config.global_pool())?;
        tracing::info!(library = %lib.display(), "ONNX Runtime loaded");
        let dir = config.models_dir();
        let manifest = Manifest::load(&dir)?;
        let (detect, det_info) = spawn_batcher(
            &env,
            config,
            &dir,
            &manifest,
            POSE_DETECTOR,
            DETECTOR_OUTPUTS,
            &metrics,
        )?;
        let (landmarks, lm_info) = spawn_batcher(
            &env,
            config,
            &dir,
            &manifest,
            POSE_LANDMARKS,
            LANDMARK_OUTPUTS,
            &metrics,
        )?;
        let (palm, palm_info) = spawn_batcher(
            &env,
            config,
            &dir,
            &manifest,
            PALM_DETECTOR,
            crate::hands::pipeline::PALM_OUTPUTS,
            &metrics,
        )?;
        let (hand, hand_info) = spawn_batcher(
            &env,
            config,
            &dir,
            &manifest,
            HAND_LANDMARKS,
            crate::hands::pipeline::HAND_OUTPUTS,
            &metrics,
        )?;
        let robots =
            RobotRegistry::load(&config.robots_dir()).map_err(|e| RuntimeError::Session {
                model: "robots".into(),
                message: e.to_string(),
            })?;
        let robot_hands = crate::robot::hand::load_hands(&config.robots_dir().join("hands"))
            .map_err(|e| RuntimeError::Session {
                model: "robot hands".into(),
                message: e.to_string(),
            })?;
        let (ik, ik_info) =
            spawn_batcher(&env, config, &dir, &manifest, IK_MLP, &["elbow"], &metrics)?;
        let (ik_sequence, ik_sequence_info) = spawn_batcher(
            &env,
            config,
            &dir,
            &manifest,
            IK_MLP_SEQUENCE,
            &["elbow"],
            &metrics,
        )?;
        let p = &config.pose;
        let options = PoseOptions {
            min_detection_confidence: p.min_detection_confidence,
            min_presence_confidence: p.min_presence_confidence,
            max_people: p.max_people,
        };
        Ok(Self {
            admission: Arc::new(tokio::sync::Semaphore::new(config.server.max_in_flight)),
            budget: MemoryBudget::new(config.memory.decode_budget_bytes()),
            config: config.clone(),
            pose: PosePipeline::new(detect, landmarks, options),
            hands: crate::hands::pipeline::HandPipeline::new(
                palm,
                hand,
                crate::hands::pipeline::HandOptions {
                    min_detection_confidence: p.min_detection_confidence,
                    min_presence_confidence: p.min_presence_confidence,
                    max_hands: 2,
                },
            ),
            ik,
            ik_sequence,
            robots,
            robot_hands,
            models: vec![
                det_info,
                lm_info,
                palm_info,
                hand_info,
                ik_info,
                ik_sequence_info,
            ],
            metrics,
            ready: AtomicBool::new(false),
        })
    }

    /// Runs one frame through every model on every worker so that the first real
    /// request does not pay for lazy initialisation, then marks the engine ready.
    pub async fn warm_up(&self) -> Result<(), EngineError> {
        // A mid-grey frame: the detector finds nobody, so the landmark model is warmed
        // directly through its batcher.
        let image = Arc::new(RgbImage {
            width: 256,
            height: 256,
            pixels: vec![128; 256 * 256 * 3],
        });
        let deadline = Instant::now() + Duration::from_secs(60);
        for _ in 0..self.config.runtime.workers {
            self.pose.estimate(image.clone(), deadline).await?;
            for b in self
                .pose
                .batchers()
                .into_iter()
                .chain(self.hands.batchers())
                .chain([&self.ik, &self.ik_sequence])
            {
                b.infer(vec![0.0; b.item_len()], deadline).await?;
            }
        }
        self.ready.store(true, Ordering::Release);
        self.metrics.ready.set(1);
        Ok(())
    }

    /// Whether the models are loaded and warm.
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::Acquire)
    }

    /// The robots that can be commanded.
    pub fn robots(&self) -> &RobotRegistry {
        &self.robots
    }

    /// The models served.
    pub fn models(&self) -> &[ModelInfo] {
        &self.models
    }

    /// The configuration the engine runs with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// Admits one frame, or refuses at once: not ready, or `max_in_flight` frames already
    /// admitted. Transports call this before reading the request body.
    pub fn admit(&self) -> Result<Admission, EngineError> {
        if !self.is_ready() {
            self.metrics
                .rejections
                .with_label_values(&["not_ready"])
                .inc();
            return Err(EngineError::NotReady);
        }
        match self.admission.clone().try_acquire_owned() {
            Ok(permit) => Ok(Admission { _permit: permit }),
            Err(_) => {
                self.metrics
                    .rejections
                    .with_label_values(&["in_flight_full"])
                    .inc();
                Err(EngineError::InFlightFull {
                    limit: self.config.server.max_in_flight,
                })
            }
        }
    }

    /// The process-wide budget of decoded bytes.
    pub fn budget(&self) -> &MemoryBudget {
        &self.budget
    }

    /// The service's metrics.
    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
    }

    /// Decodes an encoded (JPEG/PNG, by signature) frame off the async threads, within the
    /// pixel limit and the memory budget (held for the decode only).
    pub async fn decode_frame(&self, bytes: bytes::Bytes) -> Result<RgbImage, EngineError> {
        let format = FrameFormat::sniff(&bytes).ok_or(DecodeError::Undecodable {
            format: "image",
            message: "neither a JPEG nor a PNG signature".to_string(),
        })?;
        let deadline = Instant::now() + self.config.request_timeout();
        Ok(self.decode_budgeted(bytes, format, deadline).await?.0)
    }

    /// Reads the frame's header, reserves its decode peak against the memory budget
    /// (waiting behind earlier frames until `deadline`), decodes off the async threads,
    /// and checks the deadline again, so a frame that waited for memory is not run late.
    /// The reservation is the caller's to hold while the image lives.
    pub async fn decode_budgeted(
        &self,
        bytes: bytes::Bytes,
        format: FrameFormat,
        deadline: Instant,
    ) -> Result<(RgbImage, Reservation), EngineError> {
        let started = Instant::now();
        let header = probe(&bytes, format, self.config.pose.max_pixels)?;
        let late = |started: Instant| EngineError::DeadlineExceeded {
            model: "decode".to_string(),
            waited_ms: started.elapsed().as_secs_f64() * 1e3,
        };
        if Instant::now() >= deadline {
            return Err(late(started));
        }
        let held = self
            .budget
            .reserve(header.peak_bytes, deadline)
            .await
            .inspect_err(|_| {
                self.metrics
                    .rejections
                    .with_label_values(&["memory_budget"])
                    .inc();
            })?;
        let image = tokio::task::spawn_blocking(move || decode_probed(&bytes, &header))
            .await
            .map_err(|e| EngineError::Internal {
                message: format!("decode task failed: {e}"),
            })??;
        if Instant::now() >= deadline {
            return Err(late(started));
        }
        Ok((image, held))
    }

    /// Checks a raw RGB frame against its declared size and the pixel limit.
    pub fn raw_frame(
        &self,
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    ) -> Result<RgbImage, EngineError> {
        crate::vision::image::check_size(width, height, self.config.pose.max_pixels)?;
        let pixels = width as u64 * height as u64;
        if rgb.len() as u64 != pixels * 3 {
            return Err(DecodeError::Undecodable {
                format: "raw RGB",
                message: format!(
                    "{width}x{height} needs {} bytes, got {}",
                    pixels * 3,
                    rgb.len()
                ),
            }
            .into());
        }
        Ok(RgbImage {
            width,
            height,
            pixels: rgb,
        })
    }

    /// One person in a stream frame: the landmark model on the tracked ROI, the detector
    /// only when there is none or the person was lost (see [`PosePipeline::estimate_tracked`]).
    pub async fn track_person(
        &self,
        image: Arc<RgbImage>,
        roi: Option<NormRect>,
        deadline: Instant,
    ) -> Result<
        (
            Option<PoseLandmarks>,
            crate::pose::pipeline::PoseTimings,
            bool,
        ),
        EngineError,
    > {
        Ok(self.pose.estimate_tracked(image, roi, deadline).await?)
    }

    /// Fills the occluded arm joints of one frame of world keypoints, the networks' rows
    /// going through their batchers. `history` (streams) selects the sequence model for
    /// an arm.
    pub async fn fill_frame(
        &self,
        frame: &Frame,
        given: [Option<ArmBones>; 2],
        history: &[Option<History>; 2],
        deadline: Instant,
    ) -> Result<Vec<Joint>, EngineError> {
        let ik = &self.config.ik;
        let rows = mlp_rows(frame, ik.threshold, ik.method, history);
        let runs = rows.into_iter().map(|row| async move {
            let batcher = match row.input {
                MlpInput::Frame(_) => &self.ik,
                MlpInput::Sequence(_) => &self.ik_sequence,
            };
            let item = batcher.infer(row.input.values().to_vec(), deadline).await?;
            let elbow = item
                .outputs
                .first()
                .and_then(|o| row.elbow(o))
                .ok_or_else(|| EngineError::Internal {
                    message: "elbow model returned a malformed output".to_string(),
                })?;
            Ok::<_, EngineError>((row.arm.side, elbow))
        });
        let predicted = futures::future::join_all(runs)
            .await
            .into_iter()
            .collect::<Result<Vec<_>, _>>()?;
        let bones = [
            arm_bones(frame, ik.threshold, given[0]),
            arm_bones(frame, ik.threshold, given[1]),
        ];
        let joints = fill(frame, ik.threshold, ik.method, bones, &predicted);
        for j in &joints {
            let label = match j.source {
                JointSource::Detected => continue,
                JointSource::IkGeometric => "ik_geometric",
                JointSource::IkMlp => "ik_mlp",
                JointSource::Held => "held",
            };
            self.metrics.ik_fills.with_label_values(&[label]).inc();
        }
        Ok(joints)
    }

    /// The robot hands that can be commanded.
    pub fn robot_hands(
        &self,
    ) -> &std::collections::BTreeMap<String, crate::robot::hand::RobotHand> {
        &self.robot_hands
    }

    /// A robot hand by name, or `UnknownRobot`.
    pub fn robot_hand(&self, name: &str) -> Result<&crate::robot::hand::RobotHand, EngineError> {
        self.robot_hands
            .get(name)
            .ok_or_else(|| EngineError::UnknownRobot {
                name: name.to_string(),
            })
    }

    /// A robot by name, or `UnknownRobot`.
    pub fn robot(&self, name: &str) -> Result<&Robot, EngineError> {
        self.robots
            .get(name)
            .ok_or_else(|| EngineError::UnknownRobot {
                name: name.to_string(),
            })
    }

    /// Counts a command's interventions and flags.
    pub fn count_interventions(&self, command: &Command) {
        for kind in command.status.iter().filter(|s| *s != "ok") {
            self.metrics
                .safety_interventions
                .with_label_values(&[kind])
                .inc();
        }
    }

    /// The stateless command for one frame's joints: governed from `spec.previous` (or from
    /// home at rest), checked for plausibility against the frame's bones.
    fn command(
        &self,
        robot: &Robot,
        spec: &CommandSpec,
        joints: &[Joint],
        frame: &Frame,
        bones: [Option<ArmBones>; 2],
        previous_joints: Option<&[Joint]>,
    ) -> Result<Command, EngineError> {
        let side = match robot.config.arm {
            ArmSide::Left => 0,
            ArmSide::Right => 1,
        };
        let reference = arm_bones(frame, self.config.ik.threshold, bones[side]);
        let mut governor = governor_for(robot, spec.previous);
        let inputs = Inputs {
            joints,
            previous_joints,
            dt: spec.dt(),
            reference: &reference,
        };
        let command = retarget(robot, spec.mode, &mut governor, &inputs).ok_or_else(|| {
            EngineError::InvalidInput(InvalidInput {
                field: "mode".to_string(),
                message: format!("robot {} has no {:?} mode", robot.name, spec.mode),
            })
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
        let joints = self
            .fill_frame(
                &valid.frame,
                valid.bones,
                &[None, None],
                started + self.config.request_timeout(),
            )
            .await?;
        let command = match robot {
            Some(r) => Some(self.command(
                r,
                &request.command_spec(&r.name),
                &joints,
                &valid.frame,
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

    /// Decodes an admitted frame and returns every person's keypoints (and, as `options`
    /// ask, hands and a robot command).
    pub async fn analyze_frame(
        &self,
        _admission: &Admission,
        bytes: bytes::Bytes,
        format: FrameFormat,
        options: &FrameOptions<'_>,
    ) -> Result<FrameAnalysis, EngineError> {
        let started = Instant::now();
        let spec = options.command;
        // Refuse a bad robot request before paying for decoding and inference.
        if let Some(s) = spec {
            self.robot(s.robot)?;
            s.validate()?;
        }
        if let Some(h) = &options.hand {
            self.robot_hand(h.robot)?;
        }
        let deadline = started + self.config.request_timeout();
        // The decoded bytes stay reserved until the analysis is done with the image.
        let (image, _held) = self.decode_budgeted(bytes, format, deadline).await?;
        self.analyze_image(_admission, image, started, options)
            .await
    }

    /// [`Engine::analyze_frame`] for an already decoded image; `started` is when the
    /// request arrived (decoding counts from there).
    pub async fn analyze_image(
        &self,
        _admission: &Admission,
        image: RgbImage,
        started: Instant,
        options: &FrameOptions<'_>,
    ) -> Result<FrameAnalysis, EngineError> {
        let spec = options.command;
        let robot = spec.map(|s| self.robot(s.robot)).transpose()?;
        let previous_joints = spec.map(|s| s.validate()).transpose()?.flatten();
        let deadline = started + self.config.request_timeout();
        let image = Arc::new(image);
        let decode_time = started.elapsed();
        let (people, t) = self.pose.estimate(image.clone(), deadline).await?;
        let ik_started = Instant::now();
        let mut out = Vec::with_capacity(people.len());
        let mut command = None;
        for (k, p) in people.iter().enumerate() {
            let frame: Frame = std::array::from_fn(|i| {
                Some(Observed {
                    position: Point::from(p.world[i]),
                    visibility: p.landmarks[i].visibility,
                })
            });
            let joints = self
                .fill_frame(&frame, [None, None], &[None, None], deadline)
                .await?;
            if let (0, Some(r), Some(s)) = (k, robot, spec) {
                command = Some(self.command(
                    r,
                    s,
                    &joints,
                    &frame,
                    [None, None],
                    previous_joints.as_deref(),
                )?);
            }
            out.push(person(p, image.width, image.height, joints));
        }
        // Nobody in view: the robot holds, decelerating from its previous command.
        if let (None, Some(r), Some(s)) = (&command, robot, spec) {
            let mut governor = governor_for(r, s.previous);
            let held = crate::robot::retarget::hold_all(r, &mut governor, s.dt(), &[]);
            self.count_interventions(&held);
            command = Some(held);
        }
        let ik_time = ik_started.elapsed();
        let hands_started = Instant::now();
        let hands = if options.hands || options.hand.is_some() || self.config.hands.enabled {
            let mut hands = self.find_hands(&image, people.first(), deadline).await?;
            if let Some(h) = &options.hand {
                self.command_hand(h, &mut hands)?;
            }
            Some(hands)
        } else {
            None
        };
        let hands_time = hands_started.elapsed();
        let total = started.elapsed();
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        let timings = StageTimings {
            decode: ms(decode_time),
            detect: ms(t.detect),
            landmarks: ms(t.landmarks),
            ik: ms(ik_time),
            hands: ms(hands_time),
            queue: ms(t.queue),
            total: ms(total),
        };
        for (stage, d) in [
            ("decode", decode_time),
            ("detect", t.detect),
            ("landmarks", t.landmarks),
            ("ik", ik_time),
            ("hands", hands_time),
            ("total", total),
        ] {
            self.metrics
                .stage_duration
                .with_label_values(&[stage])
                .observe(d.as_secs_f64());
        }
        Ok(FrameAnalysis {
            width: image.width,
            height: image.height,
            people: out,
            hands,
            command,
            timings_ms: timings,
        })
    }
}

impl Engine {
    /// Commands the robot hand from the person's chosen hand (MediaPipe labels assume a
    /// mirrored image, so the person's right hand is labelled `Left`); with no such hand
    /// the robot hand holds, reported on no hand.
    fn command_hand(&self, spec: &HandSpec, hands: &mut [Hand]) -> Result<(), EngineError> {
        use crate::hands::landmarks::Handedness;
        let robot = self.robot_hand(spec.robot)?;
        let label = if spec.right {
            Handedness::Left
        } else {
            Handedness::Right
        };
        let mut governor = robot.governor(spec.previous);
        if let Some(hand) = hands.iter_mut().find(|h| h.handedness == label) {
            let world: Vec<[f32; 3]> = hand
                .world_keypoints
                .iter()
                .map(|k| [k.x, k.y, k.z])
                .collect();
            let command = crate::robot::hand::hand_command(
                robot,
                spec.mode,
                &world,
                hand.score,
                !spec.right,
                &mut governor,
                spec.dt,
            );
            self.count_interventions(&command);
            hand.command = Some(command);
        }
        Ok(())
    }

    /// Hands in given ROIs (the palm detector skipped): from a body's wrists, or tracked.
    pub async fn hands_in(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
    ) -> Result<Vec<crate::hands::landmarks::HandLandmarks>, EngineError> {
        let mut t = crate::hands::pipeline::HandTimings::default();
        Ok(self.hands.in_rois(image, rois, deadline, &mut t).await?)
    }

    /// Hands in ROIs placed from a body: one landmark run in each, then a second in the
    /// ROI its landmarks give (`landmarks_to_roi`), which re-centres and re-sizes the crop
    /// on the hand as MediaPipe's tracking does (Holistic uses a recrop model for this
    /// step, which the 0.10.14 wheel's hand models do not include).
    pub async fn hands_from_body(
        &self,
        image: Arc<RgbImage>,
        rois: Vec<NormRect>,
        deadline: Instant,
    ) -> Result<Vec<crate::hands::landmarks::HandLandmarks>, EngineError> {
        use crate::hands::detector::landmarks_to_roi;
        let first = self.hands_in(image.clone(), rois, deadline).await?;
        let refined: Vec<NormRect> = first
            .iter()
            .filter_map(|h| landmarks_to_roi(&h.landmarks, image.width, image.height))
            .collect();
        if refined.len() != first.len() {
            return Ok(first);
        }
        self.hands_in(image, refined, deadline).await
    }

    /// Hands in a frame: from the first person's wrists when there is one (the palm
    /// detector skipped), else (or when that finds none) from the palm detector.
    pub async fn find_hands(
        &self,
        image: &Arc<RgbImage>,
        person: Option<&PoseLandmarks>,
        deadline: Instant,
    ) -> Result<Vec<Hand>, EngineError> {
        use crate::hands::detector::pose_to_roi;
        // Wrist, pinky, index per side; MediaPipe Holistic needs the wrist's visibility > 0.1.
        let rois: Vec<NormRect> = person
            .map(|p| {
                [(15, 17, 19), (16, 18, 20)]
                    .into_iter()
                    .filter(|&(w, _, _)| p.landmarks[w].visibility > 0.1)
                    .map(|(w, pk, ix)| {
                        let xy = |i: usize| [p.landmarks[i].x, p.landmarks[i].y];
                        pose_to_roi(xy(w), xy(pk), xy(ix), image.width, image.height)
                    })
                    .collect()
            })
            .unwrap_or_default();
        let mut found = Vec::new();
        if !rois.is_empty() {
            found = self.hands_from_body(image.clone(), rois, deadline).await?;
        }
        let source = if found.is_empty() {
            found = self.hands.estimate(image.clone(), deadline).await?.0;
            HandSource::PalmDetector
        } else {
            HandSource::Pose
        };
        let (w, h) = (image.width as f32, image.height as f32);
        Ok(found
            .into_iter()
            .map(|hand| Hand {
                handedness: hand.handedness,
                handedness_score: hand.handedness_score,
                score: hand.score,
                source,
                roi: hand.roi,
                keypoints: hand
                    .landmarks
                    .iter()
                    .zip(crate::hands::topology::NAMES)
                    .map(|(p, name)| HandKeypoint {
                        name,
                        x: p[0] * w,
                        y: p[1] * h,
                        z: p[2] * w,
                    })
                    .collect(),
                world_keypoints: world_keypoints(&hand.world, &crate::hands::topology::NAMES),
                command: None,
            })
            .collect())
    }
}

fn person(p: &PoseLandmarks, width: u32, height: u32, joints: Vec<Joint>) -> Person {
    let (w, h) = (width as f32, height as f32);
    Person {
        score: p.score,
        roi: p.roi,
        keypoints: p
            .landmarks
            .iter()
            .zip(LANDMARK_NAMES)
            .map(|(l, name)| Keypoint {
                name,
                x: l.x * w,
                y: l.y * h,
                z: l.z * w,
                visibility: l.visibility,
                presence: l.presence,
            })
            .collect(),
        world_keypoints: world_keypoints(&p.world, &LANDMARK_NAMES),
        joints,
    }
}

/// Named world keypoints (metres).
fn world_keypoints(points: &[[f32; 3]], names: &[&'static str]) -> Vec<WorldKeypoint> {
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
