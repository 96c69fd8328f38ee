//! The one map from engine errors to gRPC status codes (the REST map's twin in
//! `api/http/error.rs`). The status carries the error's `kind` and, for invalid input,
//! the field at fault, as `posebridge-kind` / `posebridge-field` metadata.

use tonic::{Code, Status};

use crate::engine::EngineError;
use crate::vision::budget::BudgetError;
use crate::vision::image::DecodeError;

/// The code and field of each error.
pub fn code(e: &EngineError) -> (Code, Option<String>) {
    match e {
        EngineError::Decode(DecodeError::TooManyPixels { .. })
        | EngineError::Decode(DecodeError::Empty { .. })
        | EngineError::Decode(DecodeError::Undecodable { .. })
        | EngineError::Decode(DecodeError::Truncated { .. })
        | EngineError::Decode(DecodeError::Corrupt { .. }) => {
            (Code::InvalidArgument, Some("image".to_string()))
        }
        EngineError::InvalidInput(i) => (Code::InvalidArgument, Some(i.field.clone())),
        EngineError::UnknownRobot { .. } => (Code::NotFound, Some("robot".to_string())),
        EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => {
            (Code::ResourceExhausted, None)
        }
        EngineError::DeadlineExceeded { .. } => (Code::DeadlineExceeded, None),
        // The runtime failed on this batch: retryable, not the client's fault.
        EngineError::NotReady | EngineError::InferenceFailed { .. } => (Code::Unavailable, None),
        EngineError::Internal { .. } | EngineError::Runtime(_) | EngineError::Robots(_) => {
            (Code::Internal, None)
        }
        EngineError::Budget(BudgetError::Exhausted { .. }) => (Code::ResourceExhausted, None),
        EngineError::Budget(BudgetError::TooLarge { .. }) => {
            (Code::InvalidArgument, Some("image".to_string()))
        }
    }
}

/// The status for an engine error.
pub fn status(e: &EngineError) -> Status {
    let (code, field) = code(e);
    let mut status = Status::new(code, e.to_string());
    let metadata = status.metadata_mut();
    if let Ok(kind) = e.kind().parse() {
        metadata.insert("posebridge-kind", kind);
    }
    if let Some(f) = field.and_then(|f| f.parse().ok()) {
        metadata.insert("posebridge-field", f);
    }
    status
}

/// An invalid request field (a shape the engine never sees: a missing message, an
/// unknown enum value).
pub fn invalid(field: &str, message: impl Into<String>) -> Status {
    status(&EngineError::InvalidInput(
        crate::request::InvalidInput::new(field, message),
    ))
}

/// The metrics label of a code.
pub fn code_label(code: Code) -> &'static str {
    match code {
        Code::Ok => "ok",
        Code::Cancelled => "cancelled",
        Code::Unknown => "unknown",
        Code::InvalidArgument => "invalid_argument",
        Code::DeadlineExceeded => "deadline_exceeded",
        Code::NotFound => "not_found",
        Code::AlreadyExists => "already_exists",
        Code::PermissionDenied => "permission_denied",
        Code::ResourceExhausted => "resource_exhausted",
        Code::FailedPrecondition => "failed_precondition",
        Code::Aborted => "aborted",
        Code::OutOfRange => "out_of_range",
        Code::Unimplemented => "unimplemented",
        Code::Internal => "internal",
        Code::Unavailable => "unavailable",
        Code::DataLoss => "data_loss",
        Code::Unauthenticated => "unauthenticated",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_issue_s_codes() {
        let cases = [
            (
                EngineError::Overloaded {
                    model: "m".into(),
                    capacity: 1,
                },
                Code::ResourceExhausted,
            ),
            (
                EngineError::InFlightFull { limit: 1 },
                Code::ResourceExhausted,
            ),
            (
                EngineError::DeadlineExceeded {
                    model: "m".into(),
                    waited_ms: 1.0,
                },
                Code::DeadlineExceeded,
            ),
            (EngineError::NotReady, Code::Unavailable),
            (
                EngineError::UnknownRobot { name: "x".into() },
                Code::NotFound,
            ),
        ];
        for (e, c) in cases {
            assert_eq!(status(&e).code(), c, "{e}");
        }
        let s = invalid("keypoints[2].x", "must be finite");
        assert_eq!(s.code(), Code::InvalidArgument);
        assert_eq!(
            s.metadata().get("posebridge-field").unwrap(),
            "keypoints[2].x"
        );
        assert_eq!(
            s.metadata().get("posebridge-kind").unwrap(),
            "invalid_input"
        );
    }
}
