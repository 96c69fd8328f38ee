//! The HTTP error body `{error, kind, field?}` and the exhaustive map from errors to status.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use crate::engine::EngineError;
use crate::vision::budget::BudgetError;
use crate::vision::image::DecodeError;

/// Every error an HTTP handler returns.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// `expected` is the route's own rule (`FRAMES_TYPES`, `KEYPOINTS_TYPES`, `IMAGE_PART_TYPES`).
    #[error("unsupported content type {got:?}: send {expected}")]
    UnsupportedMediaType { got: String, expected: &'static str },
    #[error("body too large: the limit is {limit} bytes")]
    PayloadTooLarge { limit: usize },
    #[error("empty body: send the image bytes")]
    EmptyBody,
    #[error("malformed multipart body: {message}")]
    Multipart { message: String },
    #[error("multipart body has no `image` part")]
    MissingImagePart,
    #[error("multipart body has more than one `{name}` part")]
    DuplicatePart { name: &'static str },
    #[error("no route for {path}; see /docs")]
    NotFound { path: String },
    #[error("{method} is not allowed here")]
    MethodNotAllowed { method: String },
    #[error("could not read the request body: {message}")]
    Body { message: String },
    #[error("malformed JSON: {message}")]
    MalformedJson { message: String },
    #[error("{field}: {message}")]
    JsonShape { field: String, message: String },
    #[error(transparent)]
    Teleop(#[from] crate::teleop::error::TeleopError),
    /// An operator route for a robot no controller holds.
    #[error("no controller holds robot {robot_id}: start its Teleop stream first; the input drove nothing")]
    NoController { robot_id: String },
    /// The operator was detached (taken over) while its request waited.
    #[error("robot {robot_id}: this operator was detached (another took over); the input may not have driven it")]
    Detached { robot_id: String },
    /// The session refused the operator's input.
    #[error("{field}: {message}")]
    InputRejected { field: String, message: String },
    /// No command was built from the input within the request timeout.
    #[error(
        "no command from this input within {waited_ms} ms; the robot's watchdog holds it meanwhile"
    )]
    NoResult { waited_ms: u64 },
    /// The routing header names another robot than the path.
    #[error("x-posebridge-robot-id: {header:?} differs from the path's robot_id {path:?}; send the same id (the router hashes the header)")]
    RobotIdMismatch { header: String, path: String },
    /// Another replica owns the robot; the response's `x-posebridge-owner` names it.
    #[error(transparent)]
    NotOwner(#[from] crate::teleop::shard::NotOwner),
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
                let (status, field) = engine_parts(e);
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
            ApiError::DuplicatePart { name } => {
                (StatusCode::BAD_REQUEST, "duplicate_part", field(name))
            }
            ApiError::NotFound { .. } => (StatusCode::NOT_FOUND, "not_found", None),
            ApiError::MethodNotAllowed { .. } => {
                (StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", None)
            }
            ApiError::Body { .. } => (StatusCode::BAD_REQUEST, "body_read_failed", field("body")),
            ApiError::MalformedJson { .. } => {
                (StatusCode::BAD_REQUEST, "malformed_json", field("body"))
            }
            ApiError::JsonShape { field, .. } => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "invalid_input",
                Some(field.clone()),
            ),
            ApiError::RobotIdMismatch { .. } => (
                StatusCode::BAD_REQUEST,
                "robot_id_mismatch",
                field(crate::api::ROBOT_ID_HEADER),
            ),
            ApiError::NotOwner(_) => (
                StatusCode::MISDIRECTED_REQUEST,
                "wrong_replica",
                field("robot_id"),
            ),
            ApiError::Teleop(e) => {
                use crate::teleop::error::TeleopError;
                let status = match e {
                    TeleopError::Engine(inner) => {
                        let (status, field) = engine_parts(inner);
                        return (status, e.kind(), field);
                    }
                    TeleopError::Held { .. }
                    | TeleopError::OperatorHeld { .. }
                    | TeleopError::NoController { .. } => StatusCode::CONFLICT,
                    TeleopError::TooManySessions { .. } | TeleopError::TooManyRobots { .. } => {
                        StatusCode::TOO_MANY_REQUESTS
                    }
                    TeleopError::Busy { .. } => StatusCode::SERVICE_UNAVAILABLE,
                    TeleopError::NotOwner(_) => {
                        return (StatusCode::MISDIRECTED_REQUEST, e.kind(), field("robot_id"));
                    }
                };
                (status, e.kind(), None)
            }
            ApiError::NoController { .. } => (StatusCode::CONFLICT, "no_controller", None),
            ApiError::Detached { .. } => (StatusCode::CONFLICT, "already_attached", None),
            ApiError::InputRejected { field, .. } => (
                StatusCode::UNPROCESSABLE_ENTITY,
                "input_rejected",
                Some(field.clone()),
            ),
            ApiError::NoResult { .. } => {
                (StatusCode::SERVICE_UNAVAILABLE, "deadline_exceeded", None)
            }
        }
    }
}

/// The status and field of an engine error (for its own route and inside a teleop one).
fn engine_parts(e: &EngineError) -> (StatusCode, Option<String>) {
    let field = |f: &str| Some(f.to_string());
    match e {
        EngineError::Decode(DecodeError::TooManyPixels { .. })
        | EngineError::Decode(DecodeError::Empty { .. })
        | EngineError::Decode(DecodeError::Undecodable { .. })
        | EngineError::Decode(DecodeError::Truncated { .. })
        | EngineError::Decode(DecodeError::Corrupt { .. }) => {
            (StatusCode::UNPROCESSABLE_ENTITY, field("image"))
        }
        EngineError::InvalidInput(i) => (StatusCode::UNPROCESSABLE_ENTITY, Some(i.field.clone())),
        EngineError::UnknownRobot { .. } => (StatusCode::NOT_FOUND, field("robot")),
        EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => {
            (StatusCode::TOO_MANY_REQUESTS, None)
        }
        EngineError::DeadlineExceeded { .. }
        | EngineError::NotReady
        | EngineError::InferenceFailed { .. } => (StatusCode::SERVICE_UNAVAILABLE, None),
        EngineError::Internal { .. } | EngineError::Runtime(_) | EngineError::Robots(_) => {
            (StatusCode::INTERNAL_SERVER_ERROR, None)
        }
        EngineError::Budget(BudgetError::Exhausted { .. }) => {
            (StatusCode::SERVICE_UNAVAILABLE, None)
        }
        EngineError::Budget(BudgetError::TooLarge { .. }) => {
            (StatusCode::UNPROCESSABLE_ENTITY, field("image"))
        }
    }
}

/// Error messages echo client input (a name, a path, serde's "unknown variant"); past
/// these lengths it is cut, so a 1 MB name does not come back as a 1 MB error.
pub const MAX_MESSAGE_CHARS: usize = 512;
pub const MAX_FIELD_CHARS: usize = 128;

/// The route's accepted types, named in its 415.
pub const FRAMES_TYPES: &str = "image/jpeg, image/png or multipart/form-data with an `image` part";
pub const KEYPOINTS_TYPES: &str = "application/json";
pub const IMAGE_PART_TYPES: &str =
    "image/jpeg or image/png as the `image` part's type (or a .jpg/.jpeg/.png filename)";

/// `text` cut to at most `max` characters, marked with `…` when cut.
///
/// ```
/// use posebridge::api::http::error::truncate;
/// assert_eq!(truncate("abc".into(), 3), "abc");
/// assert_eq!(truncate("abcd".into(), 3), "abc…");
/// assert_eq!(truncate("ééé".into(), 2), "éé…"); // characters, not bytes
/// ```
pub fn truncate(text: String, max: usize) -> String {
    match text.char_indices().nth(max) {
        None => text,
        Some((cut, _)) => format!("{}…", &text[..cut]),
    }
}

/// JSON 404 for any path no route matches.
pub async fn not_found(uri: axum::http::Uri) -> ApiError {
    ApiError::NotFound {
        path: uri.path().to_string(),
    }
}

/// JSON 405 for a known path with the wrong method.
pub async fn method_not_allowed(method: axum::http::Method) -> ApiError {
    ApiError::MethodNotAllowed {
        method: method.to_string(),
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, kind, field) = self.parts();
        let body = ErrorBody {
            error: truncate(self.to_string(), MAX_MESSAGE_CHARS),
            kind,
            field: field.map(|f| truncate(f, MAX_FIELD_CHARS)),
        };
        let mut response = (status, Json(body)).into_response();
        if let ApiError::NotOwner(e) = &self {
            response
                .headers_mut()
                .insert(crate::api::OWNER_HEADER, HeaderValue::from(e.owner));
        }
        if status == StatusCode::TOO_MANY_REQUESTS
            || matches!(
                self,
                ApiError::Engine(
                    EngineError::NotReady
                        | EngineError::InferenceFailed { .. }
                        | EngineError::Budget(BudgetError::Exhausted { .. })
                )
            )
        {
            response
                .headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        response
    }
}
