//! The HTTP error body `{error, kind, field?}` and the exhaustive map from errors to status.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use crate::engine::EngineError;
use crate::vision::image::DecodeError;

/// Every error an HTTP handler returns.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("unsupported content type {got:?}: send image/jpeg, image/png or multipart/form-data with an `image` part")]
    UnsupportedMediaType { got: String },
    #[error("body too large: the limit is {limit} bytes")]
    PayloadTooLarge { limit: usize },
    #[error("empty body: send the image bytes")]
    EmptyBody,
    #[error("malformed multipart body: {message}")]
    Multipart { message: String },
    #[error("multipart body has no `image` part")]
    MissingImagePart,
    #[error("could not read the request body: {message}")]
    Body { message: String },
    #[error("malformed JSON: {message}")]
    MalformedJson { message: String },
    #[error("{field}: {message}")]
    JsonShape { field: String, message: String },
}

/// The JSON error body.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What went wrong, for people.
    pub error: String,
    /// A stable name for the error, for programs.
    pub kind: &'static str,
    /// The request field at fault, when there is one (e.g. `keypoints[3].x`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

impl ApiError {
    /// The status, kind and field of each error.
    pub fn parts(&self) -> (StatusCode, &'static str, Option<String>) {
        let field = |f: &str| Some(f.to_string());
        match self {
            ApiError::Engine(e) => {
                let (status, field) = match e {
                    EngineError::Decode(DecodeError::TooManyPixels { .. })
                    | EngineError::Decode(DecodeError::Empty { .. })
                    | EngineError::Decode(DecodeError::Undecodable { .. }) => {
                        (StatusCode::UNPROCESSABLE_ENTITY, field("image"))
                    }
                    EngineError::InvalidInput(i) => {
                        (StatusCode::UNPROCESSABLE_ENTITY, Some(i.field.clone()))
                    }
                    EngineError::UnknownRobot { .. } => (StatusCode::NOT_FOUND, field("robot")),
                    EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => {
                        (StatusCode::TOO_MANY_REQUESTS, None)
                    }
                    EngineError::DeadlineExceeded { .. } | EngineError::NotReady => {
                        (StatusCode::SERVICE_UNAVAILABLE, None)
                    }
                    EngineError::Internal { .. }
                    | EngineError::Runtime(_)
                    | EngineError::Robots(_) => (StatusCode::INTERNAL_SERVER_ERROR, None),
                };
                (status, e.kind(), field)
            }
            ApiError::UnsupportedMediaType { .. } => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                field("content-type"),
            ),
            ApiError::PayloadTooLarge { .. } => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                field("body"),
            ),
            ApiError::EmptyBody => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "empty_body",
                field("body"),
            ),
            ApiError::Multipart { .. } => (
                StatusCode::BAD_REQUEST,
                "malformed_multipart",
                field("body"),
            ),
            ApiError::MissingImagePart => (
                StatusCode::BAD_REQUEST,
                "missing_image_part",
                field("image"),
            ),
            ApiError::Body { .. } => (StatusCode::BAD_REQUEST, "body_read_failed", field("body")),
            ApiError::MalformedJson { .. } => {
                (StatusCode::BAD_REQUEST, "malformed_json", field("body"))
            }
            ApiError::JsonShape { field, .. } => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_input",
                Some(field.clone()),
            ),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, kind, field) = self.parts();
        let body = ErrorBody {
            error: self.to_string(),
            kind,
            field,
        };
        let mut response = (status, Json(body)).into_response();
        if status == StatusCode::TOO_MANY_REQUESTS
            || matches!(self, ApiError::Engine(EngineError::NotReady))
        {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        response
    }
}
