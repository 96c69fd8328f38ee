//! The engine's one error enum. Every transport maps each variant to its status
//! (`api/http/error.rs`, `api/grpc/error.rs`), exhaustively.

use crate::batch::BatchError;
use crate::request::InvalidInput;
use crate::robot::model::RobotError;
use crate::roi::PipelineError;
use crate::runtime::RuntimeError;
use crate::vision::budget::BudgetError;
use crate::vision::image::DecodeError;

/// Why a request could not be served, or the engine could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    #[error(transparent)]
    Decode(#[from] DecodeError),
    #[error("overloaded: {model} queue is full ({capacity} waiting); retry later")]
    Overloaded { model: String, capacity: usize },
    #[error("overloaded: {limit} frames already in flight; retry later")]
    InFlightFull { limit: usize },
    #[error("deadline exceeded: {model} could not start within the request timeout (waited {waited_ms:.1} ms)")]
    DeadlineExceeded { model: String, waited_ms: f64 },
    #[error("invalid input: {0}")]
    InvalidInput(#[from] InvalidInput),
    #[error("unknown robot {name:?}; GET /v1/robots lists them")]
    UnknownRobot { name: String },
    #[error("not ready: models are still loading or warming up")]
    NotReady,
    #[error("internal error: {message}")]
    Internal { message: String },
    /// The inference runtime failed on the batch this request was in; the request can
    /// be retried (the batcher goes on serving).
    // The runtime's message names the model already.
    #[error("inference failed: {message}; retry")]
    InferenceFailed { model: String, message: String },
    /// Loading ONNX Runtime or a model failed (start-up only).
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    /// A robot or robot-hand description in `robots/` is invalid (start-up only).
    #[error("robots: {0}")]
    Robots(#[from] RobotError),
    /// The frame's decoded bytes did not fit the memory budget in time.
    #[error(transparent)]
    Budget(#[from] BudgetError),
}

// The pose and hand pipelines share one error type (`crate::roi`).
impl From<PipelineError> for EngineError {
    fn from(e: PipelineError) -> Self {
        match e {
            PipelineError::Batch(b) => b.into(),
            PipelineError::Output(message) => EngineError::Internal { message },
        }
    }
}

impl From<BatchError> for EngineError {
    fn from(e: BatchError) -> Self {
        match e {
            BatchError::Overloaded { model, capacity } => {
                EngineError::Overloaded { model, capacity }
            }
            BatchError::DeadlineExceeded { model, waited_ms } => {
                EngineError::DeadlineExceeded { model, waited_ms }
            }
            BatchError::Backend { model, message } => {
                EngineError::InferenceFailed { model, message }
            }
            e @ (BatchError::InputSize { .. } | BatchError::Stopped { .. }) => {
                EngineError::Internal {
                    message: e.to_string(),
                }
            }
        }
    }
}

impl EngineError {
    /// A stable, machine-readable name for the error, sent as `kind`.
    pub fn kind(&self) -> &'static str {
        match self {
            EngineError::Decode(d) => d.kind(),
            EngineError::Budget(BudgetError::Exhausted { .. }) => "memory_budget",
            EngineError::Budget(BudgetError::TooLarge { .. }) => "frame_too_large",
            EngineError::Overloaded { .. } | EngineError::InFlightFull { .. } => "overloaded",
            EngineError::DeadlineExceeded { .. } => "deadline",
            EngineError::InvalidInput(_) => "invalid_input",
            EngineError::UnknownRobot { .. } => "unknown_robot",
            EngineError::NotReady => "not_ready",
            EngineError::InferenceFailed { .. } => "inference_failed",
            EngineError::Internal { .. } | EngineError::Runtime(_) | EngineError::Robots(_) => {
                "internal"
            }
        }
    }

    /// An internal error with a message.
    pub fn internal(message: impl Into<String>) -> Self {
        EngineError::Internal {
            message: message.into(),
        }
    }
}
