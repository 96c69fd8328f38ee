//! The unary `posebridge.v1.Inference` service: thin handlers over the same engine calls
//! as REST.

use std::sync::Arc;
use std::time::Instant;

use tonic::{Request, Response, Status};

use super::error::{invalid, status};
use super::{convert, observe, pb};
use crate::engine::Engine;
use crate::request::CommandSpec;
use crate::vision::image::FrameFormat;

pub struct InferenceService {
    pub engine: Arc<Engine>,
    /// The teleop sessions, for `StopAll`.
    pub teleop: Arc<crate::teleop::sessions::Sessions>,
}

#[tonic::async_trait]
impl pb::inference_server::Inference for InferenceService {
    async fn analyze_frame(
        &self,
        request: Request<pb::AnalyzeFrameRequest>,
    ) -> Result<Response<pb::AnalyzeFrameResponse>, Status> {
        observe(self.engine.metrics(), "AnalyzeFrame", async {
            let started = Instant::now();
            let admission = self.engine.admit().map_err(|e| status(&e))?;
            let r = request.into_inner();
            let parts = r.command.map(convert::command_request).transpose()?;
            let spec = parts.as_ref().map(|c| CommandSpec {
                robot: &c.robot,
                mode: c.mode,
                timestamp: c.timestamp,
                previous: c.previous.as_ref(),
            });
            let options = crate::engine::FrameOptions {
                command: spec.as_ref(),
                hands: r.hands,
                hand: r.hand.as_ref().map(convert::hand_request).transpose()?,
            };
            let image = r
                .image
                .and_then(|i| i.data)
                .ok_or_else(|| invalid("image", "send an encoded (JPEG/PNG) or raw RGB image"))?;
            let analysis = match image {
                pb::image::Data::Encoded(bytes) => {
                    let format = FrameFormat::sniff(&bytes).ok_or_else(|| {
                        invalid("image.encoded", "neither a JPEG nor a PNG signature")
                    })?;
                    self.engine
                        .analyze_frame(&admission, bytes.into(), format, &options)
                        .await
                }
                pb::image::Data::Raw(raw) => {
                    let image = self
                        .engine
                        .raw_frame(raw.width, raw.height, raw.rgb)
                        .map_err(|e| status(&e))?;
                    self.engine
                        .analyze_image(&admission, image, started, &options)
                        .await
                }
            }
            .map_err(|e| status(&e))?;
            Ok(Response::new(convert::frame_analysis(&analysis)))
        })
        .await
    }

    async fn fill_keypoints(
        &self,
        request: Request<pb::FillKeypointsRequest>,
    ) -> Result<Response<pb::FillKeypointsResponse>, Status> {
        observe(self.engine.metrics(), "FillKeypoints", async {
            let admission = self.engine.admit().map_err(|e| status(&e))?;
            let r = convert::keypoints_request(request.into_inner())?;
            let result = self
                .engine
                .fill_keypoints(&admission, &r)
                .await
                .map_err(|e| status(&e))?;
            Ok(Response::new(convert::keypoints_result(&result)))
        })
        .await
    }

    async fn list_robots(
        &self,
        _request: Request<pb::ListRobotsRequest>,
    ) -> Result<Response<pb::ListRobotsResponse>, Status> {
        observe(self.engine.metrics(), "ListRobots", async {
            let robots = self
                .engine
                .robots()
                .robots
                .values()
                .map(|r| {
                    let info = r.info();
                    pb::Robot {
                        name: info.name,
                        arm: info.arm.as_str().to_string(),
                        modes: info.modes.iter().map(|m| m.to_string()).collect(),
                        joints: info
                            .joints
                            .into_iter()
                            .map(|j| pb::RobotJoint {
                                name: j.name,
                                lower: j.lower,
                                upper: j.upper,
                                velocity: j.velocity,
                                acceleration: j.acceleration,
                                home: j.home,
                            })
                            .collect(),
                    }
                })
                .collect();
            Ok(Response::new(pb::ListRobotsResponse { robots }))
        })
        .await
    }

    async fn list_models(
        &self,
        request: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        // File names and checksums for `admin` keys only (as on REST).
        let details = request
            .extensions()
            .get::<crate::auth::Principal>()
            .is_none_or(|p| p.allows(&crate::auth::Scope::Admin));
        observe(self.engine.metrics(), "ListModels", async {
            let models = self
                .engine
                .models()
                .iter()
                .map(|m| convert::model(m, details))
                .collect();
            Ok(Response::new(pb::ListModelsResponse { models }))
        })
        .await
    }

    async fn stop_all(
        &self,
        request: Request<pb::StopAllRequest>,
    ) -> Result<Response<pb::StopAllResponse>, Status> {
        observe(self.engine.metrics(), "StopAll", async {
            let by = request
                .extensions()
                .get::<crate::auth::Principal>()
                .and_then(|p| p.key_id().map(str::to_string));
            let cluster = &self.engine.config().cluster;
            super::stop_all::stop_all(&self.teleop, cluster, request, by.as_deref()).await
        })
        .await
    }
}
