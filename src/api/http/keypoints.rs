//! `POST /v1/keypoints`: 3D keypoints in, joints with occluded arm joints filled out.

use axum::extract::{Request, State};
use axum::http::header;
use axum::Json;

use super::error::{ApiError, ErrorBody};
use super::frames::read_limited;
use super::AppState;
use crate::engine::KeypointsResult;
use crate::request::KeypointsRequest;

/// Parses JSON keeping the path of a shape error (e.g. `keypoints[2].x`) for the reply.
fn parse(bytes: &[u8]) -> Result<KeypointsRequest, ApiError> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        if inner.is_syntax() || inner.is_eof() {
            ApiError::MalformedJson {
                message: inner.to_string(),
            }
        } else {
            let field = if field == "." {
                "body".to_string()
            } else {
                field
            };
            ApiError::JsonShape {
                field,
                message: inner.to_string(),
            }
        }
    })
}

/// Fill occluded arm joints from 3D keypoints.
#[utoipa::path(
    post,
    path = "/v1/keypoints",
    request_body = KeypointsRequest,
    responses(
        (status = 200, description = "Joints; filled ones carry `source` and `confidence`.", body = KeypointsResult),
        (status = 400, description = "Malformed JSON.", body = ErrorBody),
        (status = 404, description = "Unknown robot.", body = ErrorBody),
        (status = 413, description = "Body over the size limit.", body = ErrorBody),
        (status = 415, description = "Not application/json.", body = ErrorBody),
        (status = 422, description = "A field breaks a rule; `field` names it.", body = ErrorBody),
        (status = 429, description = "Overloaded.", body = ErrorBody),
        (status = 503, description = "Not ready.", body = ErrorBody),
    ),
    tag = "ik"
)]
pub async fn post_keypoints(
    State(state): State<AppState>,
    request: Request,
) -> Result<Json<KeypointsResult>, ApiError> {
    let content_type = request
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("");
    if !content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .eq_ignore_ascii_case("application/json")
    {
        return Err(ApiError::UnsupportedMediaType {
            got: content_type.to_string(),
        });
    }
    let bytes = read_limited(
        request.into_body(),
        state.engine.config().server.max_body_bytes,
    )
    .await?;
    let parsed = parse(&bytes)?;
    // Admitted only once the body is in: a slow uploader holds no inference slot.
    let admission = state.engine.admit()?;
    Ok(Json(
        state.engine.fill_keypoints(&admission, &parsed).await?,
    ))
}
