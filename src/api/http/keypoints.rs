//! `POST /v1/keypoints`: 3D keypoints in, joints with occluded arm joints filled out.

use axum::extract::{Request, State};
use axum::http::header;
use axum::Json;

use super::error::{ApiError, ErrorBody};
use super::frames::read_limited;
use super::AppState;
use crate::engine::KeypointsResult;
use crate::request::KeypointsRequest;

/// Parses one JSON object keeping the path of a shape error (e.g. `keypoints[2].x`) for
/// the reply; `prefix` names where the JSON sits (`""` for a body, `"previous."` for a
/// multipart part). Refused: anything after the object (400, where serde would read the
/// first value only), and a top level that is not an object (serde would read an array
/// positionally as the struct).
pub(super) fn parse<T: serde::de::DeserializeOwned>(
    bytes: &[u8],
    prefix: &str,
) -> Result<T, ApiError> {
    let start = bytes.iter().position(|b| !b.is_ascii_whitespace());
    if start.is_some_and(|i| bytes[i] != b'{') {
        return Err(ApiError::JsonShape {
            field: if prefix.is_empty() {
                "body".to_string()
            } else {
                prefix.trim_end_matches('.').to_string()
            },
            message: "must be a JSON object".to_string(),
        });
    }
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = parse_value(&mut de, prefix)?;
    de.end().map_err(|e| ApiError::MalformedJson {
        message: format!("data after the JSON object: {e}"),
    })?;
    Ok(value)
}

fn parse_value<T: serde::de::DeserializeOwned>(
    de: &mut serde_json::Deserializer<serde_json::de::SliceRead<'_>>,
    prefix: &str,
) -> Result<T, ApiError> {
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        // A number past f64's range is valid JSON that no field can hold: a bad value
        // (422, with its field), not bad syntax.
        let out_of_range = inner.to_string().starts_with("number out of range");
        if (inner.is_syntax() || inner.is_eof()) && !out_of_range {
            ApiError::MalformedJson {
                message: inner.to_string(),
            }
        } else {
            let field = match (field.as_str(), prefix) {
                (".", "") => "body".to_string(),
                (".", p) => p.trim_end_matches('.').to_string(),
                (f, p) => format!("{p}{f}"),
            };
            ApiError::JsonShape {
                field,
                message: inner.to_string(),
            }
        }
    })
}

/// Refuses (415) a body that is not `application/json`.
pub(super) fn require_json(headers: &axum::http::HeaderMap) -> Result<(), ApiError> {
    let content_type = headers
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
            expected: super::error::KEYPOINTS_TYPES,
        });
    }
    Ok(())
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
    require_json(request.headers())?;
    let bytes = read_limited(
        request.into_body(),
        state.engine.config().server.max_body_bytes,
    )
    .await?;
    let parsed: KeypointsRequest = parse(&bytes, "")?;
    // Admitted only once the body is in: a slow uploader holds no inference slot.
    let admission = state.engine.admit()?;
    Ok(Json(
        state.engine.fill_keypoints(&admission, &parsed).await?,
    ))
}
