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
use crate::vision::image::FrameFormat;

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

/// The image in a request, and its format.
async fn extract_image(request: Request, limit: usize) -> Result<(Bytes, FrameFormat), ApiError> {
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
        return Ok((bytes, format));
    }
    if !ct.to_ascii_lowercase().starts_with("multipart/form-data") {
        return Err(ApiError::UnsupportedMediaType { got: ct });
    }
    let (parts, body) = request.into_parts();
    // The multipart parser reads from a body that is already capped at the limit.
    let capped = Body::new(Limited::new(body, limit));
    let mut multipart = Multipart::from_request(Request::from_parts(parts, capped), &())
        .await
        .map_err(|e| ApiError::Multipart {
            message: e.body_text(),
        })?;
    loop {
        let field = match multipart.next_field().await {
            Ok(Some(field)) => field,
            Ok(None) => return Err(ApiError::MissingImagePart),
            Err(e) if e.status() == axum::http::StatusCode::PAYLOAD_TOO_LARGE => {
                return Err(ApiError::PayloadTooLarge { limit })
            }
            Err(e) => {
                return Err(ApiError::Multipart {
                    message: e.body_text(),
                })
            }
        };
        if field.name() != Some("image") {
            continue;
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
        let format = format.ok_or(ApiError::UnsupportedMediaType { got: part_type })?;
        if bytes.is_empty() {
            return Err(ApiError::EmptyBody);
        }
        return Ok((bytes, format));
    }
}

/// `Server-Timing` (milliseconds per stage), so clients and load generators can split
/// queueing from compute without parsing the body.
pub fn server_timing(t: &StageTimings) -> HeaderValue {
    let value = format!(
        "decode;dur={:.3}, detect;dur={:.3}, landmarks;dur={:.3}, ik;dur={:.3}, queue;dur={:.3}, total;dur={:.3}",
        t.decode, t.detect, t.landmarks, t.ik, t.queue, t.total
    );
    HeaderValue::from_str(&value).expect("ASCII header value")
}

/// Body keypoints of every person in a frame.
#[utoipa::path(
    post,
    path = "/v1/frames",
    request_body(
        description = "A JPEG or PNG image, or multipart/form-data with an `image` part.",
        content(
            (Vec<u8> = "image/jpeg"),
            (Vec<u8> = "image/png"),
            (Vec<u8> = "multipart/form-data")
        )
    ),
    responses(
        (status = 200, description = "Keypoints (an empty `people` list when nobody is found).", body = FrameAnalysis,
            headers(("server-timing" = String, description = "Milliseconds per stage"))),
        (status = 400, description = "Malformed multipart body or no `image` part.", body = ErrorBody),
        (status = 413, description = "Body over the size limit.", body = ErrorBody),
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
    // Refuse before reading the body: under overload a 429 costs next to nothing.
    let admission = state.engine.admit()?;
    let limit = state.engine.config().server.max_body_bytes;
    let (bytes, format) = extract_image(request, limit).await?;
    let analysis = state
        .engine
        .analyze_frame(&admission, bytes, format)
        .await?;
    let timing = server_timing(&analysis.timings_ms);
    let mut response = Json(analysis).into_response();
    response.headers_mut().insert("server-timing", timing);
    Ok(response)
}
