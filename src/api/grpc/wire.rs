//! Statuses for messages tonic refuses before a handler runs. tonic answers a protobuf
//! that does not parse with INTERNAL (the message is the client's fault, not ours) and
//! one over `max_decoding_message_size` with OUT_OF_RANGE, and neither reaches the
//! handlers that count calls. This layer sits around a service, recognises those two
//! answers by the [`tonic::Status`] tonic attaches to them, re-codes them
//! INVALID_ARGUMENT and RESOURCE_EXHAUSTED, and counts them in
//! `posebridge_grpc_requests_total`; a message cut off for arriving too slowly
//! (`track::too_slow`, DEADLINE_EXCEEDED) is counted as it is.

use std::sync::Arc;
use std::task::{Context, Poll};

use futures::future::BoxFuture;
use tonic::codegen::http;
use tonic::server::NamedService;
use tonic::{Code, Status};

use crate::metrics::Metrics;

/// The layer's service.
#[derive(Clone)]
pub struct WireErrors<S> {
    inner: S,
    metrics: Arc<Metrics>,
}

impl<S> WireErrors<S> {
    pub fn new(inner: S, metrics: Arc<Metrics>) -> Self {
        Self { inner, metrics }
    }
}

impl<S: NamedService> NamedService for WireErrors<S> {
    const NAME: &'static str = S::NAME;
}

/// The status a pre-handler refusal should have had, if `status` is one.
///
/// ```
/// use posebridge::api::grpc::wire::recode;
/// use tonic::{Code, Status};
/// let garbage = Status::internal("failed to decode Protobuf message: invalid wire type");
/// assert_eq!(recode(&garbage).unwrap().code(), Code::InvalidArgument);
/// let big = Status::out_of_range("Error, decoded message length too large: found 17825792 bytes, the limit is: 16777216 bytes");
/// assert_eq!(recode(&big).unwrap().code(), Code::ResourceExhausted);
/// assert!(recode(&Status::internal("decode task failed")).is_none()); // ours: left alone
/// ```
pub fn recode(status: &Status) -> Option<Status> {
    match status.code() {
        Code::Internal
            if status
                .message()
                .starts_with("failed to decode Protobuf message") =>
        {
            Some(Status::invalid_argument(format!(
                "the request is not a valid protobuf message of this method's type: {}",
                status.message()
            )))
        }
        Code::OutOfRange
            if status
                .message()
                .starts_with("Error, decoded message length too large") =>
        {
            Some(Status::resource_exhausted(format!(
                "the request message is over the server's limit (server.max_body_bytes): {}",
                status.message()
            )))
        }
        Code::DeadlineExceeded if status.message().starts_with(super::track::TOO_SLOW) => {
            Some(status.clone())
        }
        _ => None,
    }
}

impl<S, B> tower::Service<http::Request<B>> for WireErrors<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<tonic::body::Body>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<tonic::body::Body>;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        let method = request
            .uri()
            .path()
            .rsplit('/')
            .next()
            .unwrap_or("")
            .to_string();
        let metrics = self.metrics.clone();
        let call = self.inner.call(request);
        Box::pin(async move {
            let response = call.await?;
            let Some(status) = response.extensions().get::<Status>().and_then(recode) else {
                return Ok(response);
            };
            // Only the service's own methods are labels (a bounded set).
            if !method.is_empty() {
                metrics
                    .grpc_requests
                    .with_label_values(&[&method, super::error::code_label(status.code())])
                    .inc();
            }
            Ok(status.into_http())
        })
    }
}
