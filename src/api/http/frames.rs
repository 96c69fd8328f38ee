//! `POST /v1/frames`: an image body (JPEG or PNG) or a multipart form with an `image` part.

use axum::body::Body;
use axum::extract::{FromRequest, Multipart, Request, State};
use axum::http::{header, HeaderMap, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::Json;
use bytes::Bytes;
use http_body_util::{BodyExt, LengthLimitError, Limited};

use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::engine::{FrameAnalysis, StageTimings};
use crate::request::CommandSpec;
use crate::robot::retarget::{PreviousCommand, RetargetMode};
use crate::vision::image::FrameFormat;
use serde::Deserialize;

fn content_type(headers: &HeaderMap) -> String {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string()
}

pub(super) async fn read_limited(body: Body, limit: usize) -> Result<Bytes, ApiError> {
    match Limited::new(body, limit).collect().await {
        Ok(collected) => Ok(collected.to_bytes()),
        Err(e) if e.downcast_ref::<LengthLimitError>().is_some() => {
            Err(ApiError::PayloadTooLarge { limit })
        }
        Err(e) => Err(ApiError::Body {
            message: e.to_string(),
        }),
    }
}

/// `POST /v1/frames` query parameters.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct FramesQuery {
    /// A robot to command (`GET /v1/robots`); the response then carries `command`.
    pub robot: Option<String>,
    /// `joint` (default) or `cartesian`.
    #[param(inline)]
    pub mode: Option<RetargetMode>,
    /// When the frame was captured, seconds (the clock of the `previous` part's timestamp).
    pub timestamp: Option<f64>,
    /// Also return `hands` (on by default with `hands.enabled`).
    pub hands: Option<bool>,
    /// A robot hand to command (`GET /v1/robots` lists `hands`); implies `hands`. Defaults
    /// to `hands.robot` from the configuration.
    pub hand_robot: Option<String>,
    /// `vector` (default: the optimiser) or `direct`.
    #[param(inline)]
    pub hand_mode: Option<crate::robot::hand::HandMode>,
    /// The person's hand that drives it: `right` (default) or `left`.
    #[param(inline)]
    pub hand_side: Option<crate::pose::topology::Side>,
}

/// Parses a query string, naming the parameter at fault.
pub(super) fn parse_query<T: serde::de::DeserializeOwned>(query: &str) -> Result<T, ApiError> {
    let de = serde_urlencoded::Deserializer::new(form_urlencoded::parse(query.as_bytes()));
    serde_path_to_error::deserialize(de).map_err(|e| ApiError::JsonShape {
        field: match e.path().to_string() {
            p if p == "." => "query".to_string(),
            p => p,
        },
        message: e.into_inner().to_string(),
    })
}

/// An encoded frame, as the OpenAPI document describes the body (never constructed).
#[derive(utoipa::ToSchema)]
#[schema(value_type = String, format = Binary)]
#[allow(dead_code)]
pub struct EncodedImage(Vec<u8>);

/// The multipart form, as the OpenAPI document describes it (never constructed: the
/// handler reads the parts as they stream in).
#[derive(Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)]
pub struct FrameForm {
    /// The frame, JPEG or PNG: the part's content type decides, else its filename's
    /// extension.
    #[schema(value_type = String, format = Binary)]
    image: Vec<u8>,
    /// JSON: the robot's previous command, as `previous` in `/v1/keypoints`.
    previous: Option<PreviousCommand>,
    /// JSON: the robot hand's previous command (positions, velocities, timestamp).
    hand_previous: Option<PreviousCommand>,
}

/// What a frames request carries: the image, and in multipart the optional `previous`.
struct FrameRequest {
    bytes: Bytes,
    format: FrameFormat,
    previous: Option<PreviousCommand>,
    /// The multipart `hand_previous` part: the robot hand's previous command.
    hand_previous: Option<crate::safety::governor::JointState>,
    previous_hand_time: Option<f64>,
}

/// Parses a multipart JSON part holding a previous command, naming fields under `part`.
fn previous_part(part: &str, text: &[u8]) -> Result<PreviousCommand, ApiError> {
    let p: PreviousCommand = super::keypoints::parse(text, &format!("{part}."))?;
    let spec = CommandSpec {
        robot: "",
        mode: RetargetMode::Joint,
        timestamp: None,
        previous: Some(&p),
    };
    spec.validate().map_err(|e| ApiError::JsonShape {
        field: e.field.replacen("previous", part, 1),
        message: e.message,
    })?;
    Ok(p)
}

/// The image in a request, its format, and the multipart `previous` part.
async fn extract_image(request: Request, limit: usize) -> Result<FrameRequest, ApiError> {
    let ct = content_type(request.headers());
    let declared = request
        .headers()
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok());
    if declared.is_some_and(|n| n > limit as u64) {
        return Err(ApiError::PayloadTooLarge { limit });
    }
    if let Some(format) = FrameFormat::from_media_type(&ct) {
        let bytes = read_limited(request.into_body(), limit).await?;
        if bytes.is_empty() {
            return Err(ApiError::EmptyBody);
        }
        return Ok(FrameRequest {
            bytes,
            format,
            previous: None,
            hand_previous: None,
            previous_hand_time: None,
        });
    }
    if !ct.to_ascii_lowercase().starts_with("multipart/form-data") {
        return Err(ApiError::UnsupportedMediaType {
            got: ct,
            expected: super::error::FRAMES_TYPES,
        });
    }
    let (parts, body) = request.into_parts();
    // The multipart parser reads from a body that is already capped at the limit.
    let capped = Body::new(Limited::new(body, limit));
    let mut multipart = Multipart::from_request(Request::from_parts(parts, capped), &())
        .await
        .map_err(|e| ApiError::Multipart {
            message: e.body_text(),
        })?;
    let mut image = None;
    let mut previous = None;
    let mut hand_previous: Option<PreviousCommand> = None;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(field)) => field,
            Ok(None) => {
                let (bytes, format) = image.ok_or(ApiError::MissingImagePart)?;
                return Ok(FrameRequest {
                    bytes,
                    format,
                    previous,
                    previous_hand_time: hand_previous.as_ref().map(|p| p.timestamp),
                    hand_previous: hand_previous.map(|p| crate::safety::governor::JointState {
                        velocities: p.velocities.unwrap_or_else(|| vec![0.0; p.positions.len()]),
                        positions: p.positions,
                    }),
                });
            }
            Err(e) if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE => {
                return Err(ApiError::PayloadTooLarge { limit })
            }
            Err(e) => {
                return Err(ApiError::Multipart {
                    message: e.body_text(),
                })
            }
        };
        let name = field.name().unwrap_or("").to_string();
        if name == "previous" || name == "hand_previous" {
            let text = field.bytes().await.map_err(|e| ApiError::Multipart {
                message: e.body_text(),
            })?;
            let p = previous_part(&name, &text)?;
            let (slot, name) = if name == "previous" {
                (&mut previous, "previous")
            } else {
                (&mut hand_previous, "hand_previous")
            };
            if slot.replace(p).is_some() {
                return Err(ApiError::DuplicatePart { name });
            }
            continue;
        }
        if name != "image" {
            continue;
        }
        // A second image would be silently ignored: which one did the client mean?
        if image.is_some() {
            return Err(ApiError::DuplicatePart { name: "image" });
        }
        let part_type = field.content_type().unwrap_or("").to_string();
        let filename = field.file_name().unwrap_or("").to_ascii_lowercase();
        let bytes = field.bytes().await.map_err(|e| {
            if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::PayloadTooLarge { limit }
            } else {
                ApiError::Multipart {
                    message: e.body_text(),
                }
            }
        })?;
        // The part's own type decides; a bare filename extension is the fallback.
        let format = FrameFormat::from_media_type(&part_type).or_else(|| {
            if filename.ends_with(".png") {
                Some(FrameFormat::Png)
            } else if filename.ends_with(".jpg") || filename.ends_with(".jpeg") {
                Some(FrameFormat::Jpeg)
            } else {
                None
            }
        });
        let format = format.ok_or(ApiError::UnsupportedMediaType {
            got: part_type,
            expected: super::error::IMAGE_PART_TYPES,
        })?;
        if bytes.is_empty() {
            return Err(ApiError::EmptyBody);
        }
        image = Some((bytes, format));
    }
}

/// `Server-Timing` (milliseconds per stage), so clients and load generators can split
/// queueing from compute without parsing the body.
pub fn server_timing(t: &StageTimings) -> HeaderValue {
    let value = format!(
        "decode;dur={:.3}, detect;dur={:.3}, landmarks;dur={:.3}, ik;dur={:.3}, hands;dur={:.3}, queue;dur={:.3}, total;dur={:.3}",
        t.decode, t.detect, t.landmarks, t.ik, t.hands, t.queue, t.total
    );
    // Digits, letters and punctuation only; should that ever change, no header beats a panic.
    HeaderValue::from_str(&value).unwrap_or_else(|_| HeaderValue::from_static(""))
}

/// Body keypoints of every person in a frame.
#[utoipa::path(
    post,
    path = "/v1/frames",
    params(FramesQuery),
    request_body(
        description = "A JPEG or PNG image, or multipart/form-data with an `image` part and, for a robot command, an optional `previous` part (JSON: the previous command, as in `/v1/keypoints`).",
        content(
            (EncodedImage = "image/jpeg"),
            (EncodedImage = "image/png"),
            (FrameForm = "multipart/form-data", encoding(("image" = (content_type = "image/jpeg, image/png"))))
        )
    ),
    responses(
        (status = 200, description = "Keypoints (an empty `people` list when nobody is found).", body = FrameAnalysis,
            headers(("server-timing" = String, description = "Milliseconds per stage"))),
        (status = 400, description = "Malformed multipart body or no `image` part.", body = ErrorBody),
        (status = 413, description = "Body over the size limit.", body = ErrorBody),
        (status = 404, description = "Unknown robot.", body = ErrorBody),
        (status = 415, description = "Not JPEG, PNG or multipart.", body = ErrorBody),
        (status = 422, description = "Undecodable image, or too many pixels.", body = ErrorBody),
        (status = 429, description = "Overloaded; retry after the Retry-After header.", body = ErrorBody),
        (status = 503, description = "Not ready, or the request deadline passed in the queue.", body = ErrorBody),
    ),
    tag = "pose"
)]
pub async fn post_frames(
    State(state): State<AppState>,
    request: Request,
) -> Result<Response, ApiError> {
    // Refuse before reading the body when already full (a 429 then costs next to
    // nothing), but admit only once the body is in: a slow uploader holds no slot.
    state.engine.admit()?;
    let query: FramesQuery = parse_query(request.uri().query().unwrap_or(""))?;
    let limit = state.engine.config().server.max_body_bytes;
    let frame = extract_image(request, limit).await?;
    let admission = state.engine.admit()?;
    let spec = query.robot.as_deref().map(|robot| CommandSpec {
        robot,
        mode: query.mode.unwrap_or_default(),
        timestamp: query.timestamp,
        previous: frame.previous.as_ref(),
    });
    let analysis = state
        .engine
        .analyze_frame(
            &admission,
            frame.bytes,
            frame.format,
            &crate::engine::FrameOptions {
                command: spec.as_ref(),
                hands: query.hands.unwrap_or(false),
                hand: query
                    .hand_robot
                    .as_deref()
                    .or(state.engine.config().hands.robot.as_deref())
                    .map(|robot| crate::engine::HandSpec {
                        robot,
                        mode: query.hand_mode.unwrap_or_default(),
                        side: query
                            .hand_side
                            .unwrap_or(crate::pose::topology::Side::Right),
                        previous: frame.hand_previous.as_ref(),
                        dt: match (query.timestamp, &frame.previous_hand_time) {
                            (Some(now), Some(then)) => Some(now - then),
                            _ => None,
                        },
                    }),
            },
        )
        .await?;
    let timing = server_timing(&analysis.timings_ms);
    let mut response = Json(analysis).into_response();
    response.headers_mut().insert("server-timing", timing);
    Ok(response)
}
