//! The transport-neutral core: loads the models, runs requests through the pipelines, and
//! reports errors as one enum that the HTTP and gRPC layers map to their status codes.
//!
//! One struct, its `impl` split by request path: `models` (the model table and loading),
//! `frames` (decode, pose, fill, command), `keypoints` (the fill and the stateless
//! robot command), `hands` (hands and robot-hand commands), `error`.

mod error;
mod frames;
mod hands;
mod keypoints;
mod lane;
mod models;

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use error::EngineError;
pub use frames::{person, relabel, FrameAnalysis, FrameOptions, Keypoint, Person, StageTimings};
pub use hands::{hand, Hand, HandKeypoint, HandSource, HandSpec};
pub use keypoints::{IkTimings, KeypointsResult, WorldKeypoint};
pub use lane::{StreamSlot, LANE_SUFFIX};
pub use models::{
    runtime_options, ModelInfo, ModelSpec, HAND_LANDMARKS, IK_MLP, IK_MLP_SEQUENCE, MODELS,
    MODEL_NAMES, PALM_DETECTOR, POSE_DETECTOR, POSE_LANDMARKS,
};

use crate::batch::Batcher;
use crate::config::Config;
use crate::hands::detector::palm_detector;
use crate::hands::pipeline::{HandPipeline, MEDIAPIPE_HAND};
use crate::metrics::Metrics;
use crate::pose::detector::pose_detector;
use crate::pose::pipeline::{PosePipeline, BLAZEPOSE};
use crate::robot::hand::{load_hands, RobotHand};
use crate::robot::registry::{Robot, RobotRegistry};
use crate::robot::retarget::Command;
use crate::roi::RoiOptions;
use crate::runtime::backend::Runtime;
use crate::runtime::manifest::Manifest;
use crate::vision::budget::MemoryBudget;
use crate::vision::image::RgbImage;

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
    /// The teleop lane's pose pipeline (`runtime.teleop_threads` > 0).
    lane: Option<PosePipeline>,
    /// Teleop streams open now (their [`StreamSlot`]s).
    streams: Arc<AtomicUsize>,
    hands: HandPipeline,
    ik: Batcher,
    ik_sequence: Batcher,
    robots: RobotRegistry,
    robot_hands: BTreeMap<String, RobotHand>,
    models: Vec<ModelInfo>,
    metrics: Arc<Metrics>,
    ready: AtomicBool,
}

impl Engine {
    /// Loads the configured runtime, the robots and the models of [`MODELS`] (checksums verified) and
    /// starts their batchers. The engine is not ready until [`Engine::warm_up`] has run.
    pub fn load(config: &Config, metrics: Arc<Metrics>) -> Result<Self, EngineError> {
        let runtime = Runtime::init(&runtime_options(config))?;
        tracing::info!(
            backend = ?config.runtime.backend,
            precision = ?config.runtime.precision,
            library = %runtime.library().display(),
            "inference runtime loaded"
        );
        let dir = config.models_dir();
        let manifest = Manifest::load(&dir)?;
        let robots = RobotRegistry::load(&config.robots_dir())?;
        let robot_hands = load_hands(&config.robots_dir().join("hands"))?;
        let (mut batchers, models) =
            models::Batchers::spawn(&runtime, config, &dir, &manifest, &metrics)?;
        let p = &config.pose;
        let options = |max_found| RoiOptions {
            min_detection_confidence: p.min_detection_confidence,
            min_presence_confidence: p.min_presence_confidence,
            max_found,
        };
        let pose = PosePipeline::new(
            &BLAZEPOSE,
            pose_detector(p.min_detection_confidence),
            batchers.take(POSE_DETECTOR)?,
            batchers.take(POSE_LANDMARKS)?,
            options(p.max_people),
        );
        let lane =
            lane::spawn(&runtime, config, &dir, &manifest, &metrics)?.map(|[detect, landmarks]| {
                PosePipeline::new(
                    &BLAZEPOSE,
                    pose_detector(p.min_detection_confidence),
                    detect,
                    landmarks,
                    options(p.max_people),
                )
            });
        // Two hands at most: a person's.
        let hands = HandPipeline::new(
            &MEDIAPIPE_HAND,
            palm_detector(p.min_detection_confidence),
            batchers.take(PALM_DETECTOR)?,
            batchers.take(HAND_LANDMARKS)?,
            options(2),
        );
        Ok(Self {
            admission: Arc::new(tokio::sync::Semaphore::new(config.server.max_in_flight)),
            budget: MemoryBudget::new(config.memory.decode_budget_bytes()),
            config: config.clone(),
            pose,
            lane,
            streams: Arc::new(AtomicUsize::new(0)),
            hands,
            ik: batchers.take(IK_MLP)?,
            ik_sequence: batchers.take(IK_MLP_SEQUENCE)?,
            robots,
            robot_hands,
            models,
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
        if let Some(lane) = &self.lane {
            lane.estimate(image.clone(), deadline).await?;
            let [_, landmarks] = lane.batchers();
            landmarks
                .infer(vec![0.0; landmarks.item_len()], deadline)
                .await?;
        }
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

    /// The fault hook of model `name`'s batcher (`None` for a name not in [`MODELS`]): for
    /// fault drills and tests in this process only, see [`crate::batch::FaultHook`].
    pub fn faults(&self, name: &str) -> Option<&crate::batch::FaultHook> {
        self.pose
            .batchers()
            .into_iter()
            .chain(self.hands.batchers())
            .chain([&self.ik, &self.ik_sequence])
            .find(|b| b.model() == name)
            .map(Batcher::faults)
    }

    /// Whether the models are loaded and warm.
    pub fn is_ready(&self) -> bool {
        self.ready.load(Ordering::Acquire)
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

    /// A teleop stream's place among the open streams, held for the stream's life: while
    /// at most `runtime.teleop_lane_streams` are held, streams run on the teleop lane.
    pub fn open_stream(&self) -> StreamSlot {
        StreamSlot::take(&self.streams)
    }

    /// Teleop streams open now.
    pub fn open_streams(&self) -> usize {
        self.streams.load(Ordering::Relaxed)
    }

    /// The pose pipeline a stream's frame runs on now: the lane while few streams are
    /// open, else the REST pool.
    fn stream_pose(&self) -> &PosePipeline {
        let open = self.open_streams();
        match &self.lane {
            Some(lane) if open <= self.config.runtime.teleop_lane_streams => lane,
            Some(_) | None => &self.pose,
        }
    }

    /// The robots that can be commanded.
    pub fn robots(&self) -> &RobotRegistry {
        &self.robots
    }

    /// A robot by name, or `UnknownRobot`.
    pub fn robot(&self, name: &str) -> Result<&Robot, EngineError> {
        self.robots
            .get(name)
            .ok_or_else(|| EngineError::UnknownRobot {
                name: name.to_string(),
            })
    }

    /// The robot hands that can be commanded.
    pub fn robot_hands(&self) -> &BTreeMap<String, RobotHand> {
        &self.robot_hands
    }

    /// The models served.
    pub fn models(&self) -> &[ModelInfo] {
        &self.models
    }

    /// The configuration the engine runs with.
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The process-wide budget of decoded bytes.
    pub fn budget(&self) -> &MemoryBudget {
        &self.budget
    }

    /// The service's metrics.
    pub fn metrics(&self) -> &Arc<Metrics> {
        &self.metrics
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
}
