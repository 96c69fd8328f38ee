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
}

/// The JSON error body.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct ErrorBody {
    /// What went wrong, for people.
    pub error: String,
    /// A stable name for the error, for programs.
    pub kind: &'static str,
    /// The request field at fault, when there is one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<&'static str>,
}

impl ApiError {
    /// The status, kind and field of each error.
    pub fn parts(&self) -> (StatusCode, &'static str, Option<&'static str>) {
        match self {
            ApiError::Engine(e) => {
                let status = match e {
                    EngineError::Decode(DecodeError::TooManyPixels { .. })
                    | EngineError::Decode(DecodeError::Empty { .. })
                    | EngineError::Decode(DecodeError::Undecodable { .. }) => {
                        StatusCode::UNPROCESSABLE_ENTITY
                    }
                    EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => {
                        StatusCode::TOO_MANY_REQUESTS
                    }
                    EngineError::DeadlineExceeded { .. } | EngineError::NotReady => {
                        StatusCode::SERVICE_UNAVAILABLE
                    }
                    EngineError::Internal { .. } => StatusCode::INTERNAL_SERVER_ERROR,
                };
                let field = matches!(e, EngineError::Decode(_)).then_some("image");
                (status, e.kind(), field)
            }
            ApiError::UnsupportedMediaType { .. } => (
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                Some("content-type"),
            ),
            ApiError::PayloadTooLarge { .. } => (
                StatusCode::PAYLOAD_TOO_LARGE,
                "payload_too_large",
                Some("body"),
            ),
            ApiError::EmptyBody => (StatusCode::UNPROCESSABLE_ENTITY, "empty_body", Some("body")),
            ApiError::Multipart { .. } => {
                (StatusCode::BAD_REQUEST, "malformed_multipart", Some("body"))
            }
            ApiError::MissingImagePart => {
                (StatusCode::BAD_REQUEST, "missing_image_part", Some("image"))
            }
            ApiError::Body { .. } => (StatusCode::BAD_REQUEST, "body_read_failed", Some("body")),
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
