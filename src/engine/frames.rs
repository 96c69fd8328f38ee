//! The frame path: decoding (in one place, off the async threads), the pose pipeline,
//! the fill, a robot command from the first person and, when asked, hands.

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use super::hands::{hand, Hand, HandSpec};
use super::keypoints::{world_keypoints, WorldKeypoint};
use super::{Admission, Engine, EngineError};
use crate::ik::fill::{Frame, Joint, Observed};
use crate::ik::sides::Repair;
use crate::ik::Point;
use crate::pose::landmarks::PoseLandmarks;
use crate::pose::topology::LANDMARK_NAMES;
use crate::request::{CommandSpec, InvalidInput};
use crate::robot::registry::Robot;
use crate::robot::retarget::{hold_all, resume, Command};
use crate::runtime::backend::Precision;
use crate::vision::budget::Reservation;
use crate::vision::image::{
    check_size, decode_probed_scaled, probe, DecodeError, FrameFormat, RgbImage,
};
use crate::vision::jpeg::DCT_MIN_LONG_SIDE;
use crate::vision::rect::NormRect;

/// An image keypoint: x, y in pixels; z on the scale of x (MediaPipe's z × image width),
/// negative towards the camera.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Keypoint {
    pub name: &'static str,
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub visibility: f32,
    pub presence: f32,
}

/// One person.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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

/// Milliseconds spent per stage of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
#[derive(Clone, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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

/// A frame request's robot part, checked once before any work.
struct Checked<'a> {
    command: Option<(&'a Robot, &'a CommandSpec<'a>)>,
    previous_joints: Option<Vec<Joint>>,
}

impl Engine {
    /// Decodes an encoded (JPEG/PNG, by signature) frame off the async threads, within the
    /// pixel limit and the memory budget (held for the decode only).
    pub async fn decode_frame(&self, bytes: bytes::Bytes) -> Result<RgbImage, EngineError> {
        let format = FrameFormat::sniff(&bytes).ok_or(DecodeError::Undecodable {
            format: "image",
            message: "neither a JPEG nor a PNG signature".to_string(),
        })?;
        let deadline = Instant::now() + self.config.request_timeout();
        // Streams get the full frame: their pixel outputs are in its coordinates.
        Ok(self.decode(bytes, format, deadline, None).await?.0)
    }

    /// The long side the faster tiers DCT-scale large JPEGs down to; the `exact` tier
    /// decodes every pixel (MediaPipe parity: PIL and OpenCV decode at full size).
    fn dct_min_long_side(&self) -> Option<u32> {
        match self.config.runtime.precision {
            Precision::Exact => None,
            Precision::Fast | Precision::Fastest => Some(DCT_MIN_LONG_SIDE),
        }
    }

    /// The one place frames are decoded. Reads the header, reserves the decode's peak
    /// bytes against the memory budget (waiting behind earlier frames until `deadline`),
    /// decodes on tokio's blocking pool, and checks the deadline again, so a frame that
    /// waited for memory is not run late. The caller holds the reservation while the
    /// image lives. `min_long_side`: DCT-scale a JPEG down towards it
    /// ([`decode_probed_scaled`]). Returns the image and the frame's full upright size,
    /// which pixel outputs are reported in.
    async fn decode(
        &self,
        bytes: bytes::Bytes,
        format: FrameFormat,
        deadline: Instant,
        min_long_side: Option<u32>,
    ) -> Result<(RgbImage, Reservation, (u32, u32)), EngineError> {
        let started = Instant::now();
        let header = probe(&bytes, format, self.config.pose.max_pixels)?;
        let late = |started: Instant| {
            self.metrics
                .rejections
                .with_label_values(&["deadline"])
                .inc();
            EngineError::DeadlineExceeded {
                model: "decode".to_string(),
                waited_ms: started.elapsed().as_secs_f64() * 1e3,
            }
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
        let size = header.upright_size();
        let image = tokio::task::spawn_blocking(move || {
            decode_probed_scaled(&bytes, &header, min_long_side)
        })
        .await
        .map_err(|e| EngineError::internal(format!("decode task failed: {e}")))??;
        if Instant::now() >= deadline {
            return Err(late(started));
        }
        Ok((image, held, size))
    }

    /// Checks a raw RGB frame against its declared size and the pixel limit.
    pub fn raw_frame(
        &self,
        width: u32,
        height: u32,
        rgb: Vec<u8>,
    ) -> Result<RgbImage, EngineError> {
        check_size(width, height, self.config.pose.max_pixels)?;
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

    /// Refuses a bad robot or robot-hand request before any decoding or inference.
    fn check<'a>(&'a self, options: &FrameOptions<'a>) -> Result<Checked<'a>, EngineError> {
        if let Some(h) = &options.hand {
            self.robot_hand(h.robot)?;
        }
        let Some(spec) = options.command else {
            return Ok(Checked {
                command: None,
                previous_joints: None,
            });
        };
        let robot = self.robot(spec.robot)?;
        let previous_joints = spec.validate()?;
        // The previous state is checked before any decoding, by the rule the governor
        // resumes with.
        resume(robot, spec.previous).map_err(|e| InvalidInput::new(e.field(), e.to_string()))?;
        Ok(Checked {
            command: Some((robot, spec)),
            previous_joints,
        })
    }

    /// Decodes an admitted frame and returns every person's keypoints (and, as `options`
    /// ask, hands and a robot command).
    pub async fn analyze_frame(
        &self,
        admission: &Admission,
        bytes: bytes::Bytes,
        format: FrameFormat,
        options: &FrameOptions<'_>,
    ) -> Result<FrameAnalysis, EngineError> {
        let started = Instant::now();
        let checked = self.check(options)?;
        let deadline = started + self.config.request_timeout();
        // The decoded bytes stay reserved until the analysis is done with the image.
        let (image, _held, size) = self
            .decode(bytes, format, deadline, self.dct_min_long_side())
            .await?;
        self.analyze(admission, image, size, started, options, checked)
            .await
    }

    /// [`Engine::analyze_frame`] for an already decoded image; `started` is when the
    /// request arrived (decoding counts from there).
    pub async fn analyze_image(
        &self,
        admission: &Admission,
        image: RgbImage,
        started: Instant,
        options: &FrameOptions<'_>,
    ) -> Result<FrameAnalysis, EngineError> {
        let checked = self.check(options)?;
        let size = (image.width, image.height);
        self.analyze(admission, image, size, started, options, checked)
            .await
    }

    /// `size`: the frame's full size, which pixel outputs are in (`image` may be a
    /// DCT-scaled decode of it; the models' normalised outputs are the same in both).
    // The request's parts, each used once; a struct would only be unpacked again.
    #[allow(clippy::too_many_arguments)]
    async fn analyze(
        &self,
        _admission: &Admission,
        image: RgbImage,
        (width, height): (u32, u32),
        started: Instant,
        options: &FrameOptions<'_>,
        checked: Checked<'_>,
    ) -> Result<FrameAnalysis, EngineError> {
        let deadline = started + self.config.request_timeout();
        let image = Arc::new(image);
        let decode_time = started.elapsed();
        let (mut people, t) = self.pose.estimate(image.clone(), deadline).await?;
        let ik_started = Instant::now();
        let mut out = Vec::with_capacity(people.len());
        let mut command = None;
        for (k, p) in people.iter_mut().enumerate() {
            let frame: Frame = std::array::from_fn(|i| {
                Some(Observed {
                    position: Point::from(p.world[i]),
                    visibility: p.landmarks[i].visibility,
                })
            });
            let (frame, joints, repair) =
                self.fill_repaired(&frame, [None, None], deadline).await?;
            if let (0, Some((r, s))) = (k, checked.command) {
                command = Some(self.command(
                    r,
                    s,
                    &joints,
                    &frame,
                    [None, None],
                    checked.previous_joints.as_deref(),
                )?);
            }
            relabel(p, repair);
            out.push(person(p, width, height, joints));
        }
        // Nobody in view: the robot holds, decelerating from its previous command.
        if let (None, Some((r, s))) = (&command, checked.command) {
            let mut governor =
                resume(r, s.previous).map_err(|e| InvalidInput::new(e.field(), e.to_string()))?;
            let held = hold_all(r, &mut governor, s.dt(), &[]);
            self.count_interventions(&held);
            command = Some(held);
        }
        let ik_time = ik_started.elapsed();
        let hands_started = Instant::now();
        let hands = if options.hands || options.hand.is_some() || self.config.hands.enabled {
            let (found, source) = self.locate_hands(&image, people.first(), deadline).await?;
            let mut hands: Vec<Hand> = found
                .iter()
                .map(|h| hand(h, source, width, height))
                .collect();
            if let Some(h) = &options.hand {
                self.command_hand(h, &found, &mut hands)?;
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
            width,
            height,
            people: out,
            hands,
            command,
            timings_ms: timings,
        })
    }

    /// One person in a stream frame: the landmark model on the tracked ROI, the detector
    /// only when there is none or the person was lost (see
    /// [`crate::pose::pipeline::PosePipeline::estimate_tracked`]), on the teleop lane
    /// while few streams are open ([`Engine::open_stream`]).
    pub async fn track_person(
        &self,
        image: Arc<RgbImage>,
        roi: Option<NormRect>,
        deadline: Instant,
    ) -> Result<(Option<PoseLandmarks>, crate::roi::RoiTimings, bool), EngineError> {
        Ok(self
            .stream_pose()
            .estimate_tracked(image, roi, deadline)
            .await?)
    }
}

/// Puts a person's landmarks under a left/right repair's labels, so that its image
/// keypoints, world keypoints and joints name each joint alike.
pub fn relabel(p: &mut PoseLandmarks, repair: Repair) {
    repair.relabel(&mut p.landmarks);
    repair.relabel(&mut p.world);
}

/// A person: the landmarks scaled from normalised coordinates to pixels, and named.
pub fn person(p: &PoseLandmarks, width: u32, height: u32, joints: Vec<Joint>) -> Person {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::landmarks::Landmark;
    use crate::vision::rect::NormRect;

    /// Landmark `i` at x = i in both the image and the world, so a name shows its index.
    fn numbered() -> PoseLandmarks {
        let landmark = |i: usize| Landmark {
            x: i as f32,
            y: 0.0,
            z: 0.0,
            visibility: 1.0,
            presence: 1.0,
        };
        PoseLandmarks {
            score: 1.0,
            roi: NormRect {
                x_center: 0.5,
                y_center: 0.5,
                width: 1.0,
                height: 1.0,
                rotation: 0.0,
            },
            landmarks: (0..33).map(landmark).collect(),
            auxiliary: Vec::new(),
            world: (0..33).map(|i| [i as f32, 0.0, 0.0]).collect(),
        }
    }

    fn x_of(p: &Person, name: &str) -> (f32, f32) {
        let image = p.keypoints.iter().find(|k| k.name == name).map(|k| k.x);
        let world = p
            .world_keypoints
            .iter()
            .find(|k| k.name == name)
            .map(|k| k.x);
        (image.unwrap_or(f32::NAN), world.unwrap_or(f32::NAN))
    }

    #[test]
    fn a_repaired_person_names_its_image_and_world_keypoints_as_its_joints() {
        let p = numbered();
        let arms = Repair {
            shoulders: false,
            arms: true,
            body: false,
        };
        let relabelled = |repair| {
            let mut q = p.clone();
            relabel(&mut q, repair);
            q
        };
        let shown = person(&relabelled(arms), 1, 1, Vec::new());
        // BlazePose: 13/14 the elbows, 21/22 the thumbs, 11/12 the shoulders.
        assert_eq!(x_of(&shown, "left_elbow"), (14.0, 14.0));
        assert_eq!(x_of(&shown, "right_thumb"), (21.0, 21.0));
        assert_eq!(x_of(&shown, "left_shoulder"), (11.0, 11.0));
        let both = person(&relabelled(Repair::ALL[3]), 1, 1, Vec::new());
        assert_eq!(x_of(&both, "left_shoulder"), (12.0, 12.0));
        assert_eq!(x_of(&both, "left_hip"), (23.0, 23.0));
        // No repair: as the model gave them.
        assert_eq!(relabelled(Repair::default()), p);
    }
}
