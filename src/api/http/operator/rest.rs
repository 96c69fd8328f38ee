//! `POST /v1/robots/{robot_id}/frames` and `/keypoints`: an operator's input into the
//! session the robot's controller holds, answered with the command built from it.

use axum::extract::{Path, Request, State};
use axum::http::header;
use axum::Json;
use serde::Deserialize;

use super::wire::{result, OperatorResponse};
use super::{client_id, refusal, result_of};
use crate::api::http::error::{ApiError, ErrorBody};
use crate::api::http::frames::read_limited;
use crate::api::http::AppState;
use crate::request::{KeypointIn, KeypointsRequest};
use crate::teleop::types::SessionInput;
use crate::vision::image::FrameFormat;

/// `POST /v1/robots/{robot_id}/frames` query parameters.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct OperatorFrameQuery {
    /// When the frame was captured (µs, the operator's clock); echoed in the command.
    pub capture_us: Option<u64>,
    /// Also return the operator's hand (when the session drives a robot hand).
    pub hands: Option<bool>,
}

/// `POST /v1/robots/{robot_id}/keypoints` body: world keypoints from the operator's own
/// tracker.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct OperatorKeypoints {
    /// BlazePose-named world keypoints, metres, hip-centred, as in `/v1/keypoints`.
    #[schema(min_items = 1, max_items = 33)]
    pub keypoints: Vec<KeypointIn>,
    /// When they were captured (µs, the operator's clock); echoed in the command.
    #[serde(default)]
    pub capture_us: Option<u64>,
}

/// Feeds one frame to the robot's session; answers with the command built from it.
#[utoipa::path(
    post,
    path = "/v1/robots/{robot_id}/frames",
    params(("robot_id" = String, Path, description = "The robot, as its controller's Teleop stream names it."), OperatorFrameQuery),
    request_body(
        description = "A JPEG or PNG image.",
        content(
            (crate::api::http::frames::EncodedImage = "image/jpeg"),
            (crate::api::http::frames::EncodedImage = "image/png"),
        )
    ),
    responses(
        (status = 200, description = "The keypoints seen and the command the controller was sent.", body = OperatorResponse),
        (status = 404, description = "No such route (an empty robot id).", body = ErrorBody),
        (status = 409, description = "Another operator is attached (`already_attached`), or no controller holds the robot (`no_controller`).", body = ErrorBody),
        (status = 413, description = "Body over the size limit.", body = ErrorBody),
        (status = 415, description = "Not JPEG or PNG.", body = ErrorBody),
        (status = 422, description = "Undecodable image, a bad query value or robot id; `field` names it.", body = ErrorBody),
        (status = 429, description = "Too many robots or sessions.", body = ErrorBody),
        (status = 503, description = "No command within the request timeout, or not ready.", body = ErrorBody),
    ),
    tag = "operator"
)]
pub async fn post_robot_frames(
    State(state): State<AppState>,
    Path(robot_id): Path<String>,
    principal: Option<axum::Extension<crate::auth::Principal>>,
    request: Request,
) -> Result<Json<OperatorResponse>, ApiError> {
    let query: OperatorFrameQuery =
        crate::api::http::frames::parse_query(request.uri().query().unwrap_or(""))?;
    let ct = request
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_string();
    if FrameFormat::from_media_type(&ct).is_none() {
        return Err(ApiError::UnsupportedMediaType {
            got: ct,
            expected: "image/jpeg or image/png",
        });
    }
    // Before the body is read: a wrong robot id or a robot without a controller costs the
    // client no upload.
    state.operators.sessions.controlled_desk(&robot_id)?;
    let limit = state.engine.config().server.max_body_bytes;
    let bytes = read_limited(request.into_body(), limit).await?;
    if bytes.is_empty() {
        return Err(ApiError::EmptyBody);
    }
    let input = SessionInput::Encoded {
        bytes,
        capture_us: query.capture_us.unwrap_or(0),
    };
    let p = principal.as_deref();
    feed(
        &state,
        &robot_id,
        p,
        input,
        "image",
        query.hands.unwrap_or(false),
    )
    .await
}

/// Feeds one set of world keypoints to the robot's session; answers with the command.
#[utoipa::path(
    post,
    path = "/v1/robots/{robot_id}/keypoints",
    params(("robot_id" = String, Path, description = "The robot, as its controller's Teleop stream names it.")),
    request_body = OperatorKeypoints,
    responses(
        (status = 200, description = "The filled joints and the command the controller was sent.", body = OperatorResponse),
        (status = 400, description = "Malformed JSON.", body = ErrorBody),
        (status = 404, description = "No such route (an empty robot id).", body = ErrorBody),
        (status = 409, description = "Another operator is attached (`already_attached`), or no controller holds the robot (`no_controller`).", body = ErrorBody),
        (status = 413, description = "Body over the size limit.", body = ErrorBody),
        (status = 415, description = "Not application/json.", body = ErrorBody),
        (status = 422, description = "A field breaks a rule; `field` names it.", body = ErrorBody),
        (status = 429, description = "Too many robots or sessions.", body = ErrorBody),
        (status = 503, description = "No command within the request timeout, or not ready.", body = ErrorBody),
    ),
    tag = "operator"
)]
pub async fn post_robot_keypoints(
    State(state): State<AppState>,
    Path(robot_id): Path<String>,
    principal: Option<axum::Extension<crate::auth::Principal>>,
    request: Request,
) -> Result<Json<OperatorResponse>, ApiError> {
    crate::api::http::keypoints::require_json(request.headers())?;
    state.operators.sessions.controlled_desk(&robot_id)?;
    let bytes = read_limited(
        request.into_body(),
        state.engine.config().server.max_body_bytes,
    )
    .await?;
    let body: OperatorKeypoints = crate::api::http::keypoints::parse(&bytes, "")?;
    let keypoints = checked_keypoints(body.keypoints)?;
    let input = SessionInput::Keypoints {
        keypoints,
        capture_us: body.capture_us.unwrap_or(0),
    };
    feed(
        &state,
        &robot_id,
        principal.as_deref(),
        input,
        "keypoints",
        false,
    )
    .await
}

/// `keypoints` checked by the rules of `/v1/keypoints` before they reach the session, so a
/// bad one is a 422 naming its field and drives nothing.
pub fn checked_keypoints(keypoints: Vec<KeypointIn>) -> Result<Vec<KeypointIn>, ApiError> {
    let request = KeypointsRequest {
        keypoints,
        bones: None,
        robot: None,
        mode: Default::default(),
        timestamp: None,
        previous: None,
    };
    request
        .validate()
        .map_err(|e| ApiError::Engine(crate::engine::EngineError::InvalidInput(e)))?;
    Ok(request.keypoints)
}

/// One input into the robot's session through this client's lease, and its result.
async fn feed(
    state: &AppState,
    robot_id: &str,
    principal: Option<&crate::auth::Principal>,
    input: SessionInput,
    field: &str,
    hands: bool,
) -> Result<Json<OperatorResponse>, ApiError> {
    let operators = &state.operators;
    let (lease, mut rx, fresh) = operators.lease(robot_id, &client_id(principal, "rest"))?;
    let tag = match lease.port.submit(input) {
        Ok(tag) => tag,
        Err(r) => {
            // The controller left since the attach: the lease this request made ends now.
            if fresh {
                lease.ended.cancel();
            }
            return Err(refusal(r));
        }
    };
    lease.touch();
    let timeout = state.engine.config().request_timeout();
    let step = result_of(&lease, &mut rx, tag, field, timeout).await?;
    Ok(Json(OperatorResponse {
        robot_id: robot_id.to_string(),
        operator_id: lease.operator_id.clone(),
        result: result(&step, hands),
        controller: lease.port.controller(),
    }))
}
