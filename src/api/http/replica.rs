//! Robot-keyed REST routes and the cluster: every `/v1/robots/{robot_id}/...` request is
//! checked against the shard map before its handler runs (another replica's robot: 421
//! naming the owner), its `x-posebridge-robot-id` header, when sent, must name the path's
//! robot (400), and every response says which replica answered (`x-posebridge-replica`).
//! Authentication runs between the two layers.
//! `GET /v1/robots/{robot_id}/replica` tells a client where a robot lives.

use axum::extract::{Path, Request, State};
use axum::http::HeaderValue;
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use super::error::ApiError;
use super::AppState;
use crate::api::{REPLICA_HEADER, ROBOT_ID_HEADER};
use crate::engine::EngineError;
use crate::teleop::shard::Shard;

/// The robot id a path is keyed by: the segment after `/v1/robots/`, when there is one.
///
/// ```
/// use posebridge::api::http::replica::path_robot_id;
/// assert_eq!(path_robot_id("/v1/robots/arm-1/frames"), Some("arm-1"));
/// assert_eq!(path_robot_id("/v1/robots/arm-1"), Some("arm-1"));
/// assert_eq!(path_robot_id("/v1/robots"), None);
/// assert_eq!(path_robot_id("/v1/robots/"), None);
/// assert_eq!(path_robot_id("/v1/frames"), None);
/// ```
pub fn path_robot_id(path: &str) -> Option<&str> {
    let rest = path.strip_prefix("/v1/robots/")?;
    let id = rest.split('/').next().unwrap_or(rest);
    (!id.is_empty()).then_some(id)
}

/// The checks of a request for `path` with routing header `header`, on replica `shard`.
/// Requests not keyed by a robot in their path pass (any replica serves them).
fn check_request(shard: &Shard, path: &str, header: Option<&HeaderValue>) -> Result<(), ApiError> {
    let Some(id) = path_robot_id(path) else {
        return Ok(());
    };
    if let Some(h) = header {
        if h.as_bytes() != id.as_bytes() {
            return Err(ApiError::RobotIdMismatch {
                header: String::from_utf8_lossy(h.as_bytes()).into_owned(),
                path: id.to_string(),
            });
        }
    }
    // Hashed as the router hashes it: the path segment as sent (valid ids need no
    // percent-encoding, so the router's decoded `$uri` has the same bytes).
    shard.check(id)?;
    Ok(())
}

/// The check (`middleware::from_fn_with_state(state, replica::check)`), inside
/// authentication: a robot-keyed request for another replica's robot, or whose header
/// names another robot, never reaches its handler.
pub async fn check(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let shard = state.engine.config().cluster.shard();
    match check_request(
        &shard,
        request.uri().path(),
        request.headers().get(ROBOT_ID_HEADER),
    ) {
        Ok(()) => next.run(request).await,
        Err(e) => e.into_response(),
    }
}

/// `x-posebridge-replica` on every response (`replica::stamp`, outside authentication, so
/// refusals say which replica gave them too).
pub async fn stamp(State(state): State<AppState>, request: Request, next: Next) -> Response {
    let mut response = next.run(request).await;
    response.headers_mut().insert(
        REPLICA_HEADER,
        HeaderValue::from(state.engine.config().cluster.ordinal),
    );
    response
}

/// A robot-keyed path.
#[derive(serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub struct RobotPath {
    /// The robot (its `robot_id`): 1 to 64 bytes of `[A-Za-z0-9_.-]`.
    #[param(pattern = r"^[A-Za-z0-9_.-]{1,64}$")]
    pub robot_id: String,
}

/// Where a robot lives.
#[derive(Serialize, utoipa::ToSchema)]
pub struct ReplicaResponse {
    pub robot_id: String,
    /// The replica that answered, which owns the robot.
    pub replica: u32,
    /// How many replicas share the robots.
    pub replicas: u32,
}

/// The replica that owns a robot (this one: another replica's robot is refused with 421
/// and `x-posebridge-owner` before this runs).
#[utoipa::path(
    get,
    path = "/v1/robots/{robot_id}/replica",
    params(RobotPath),
    responses(
        (status = 200, body = ReplicaResponse),
        (status = 400, body = super::error::ErrorBody, description = "the x-posebridge-robot-id header (the router's key, optional) names another robot than the path"),
        (status = 404, body = super::error::ErrorBody, description = "no route (a robot id of dots only is a dot segment clients normalise away)"),
        (status = 421, body = super::error::ErrorBody, description = "another replica owns the robot (x-posebridge-owner names it)"),
        (status = 422, body = super::error::ErrorBody, description = "robot_id is not a valid id")
    ),
    tag = "robots"
)]
pub async fn get_replica(
    State(state): State<AppState>,
    Path(RobotPath { robot_id }): Path<RobotPath>,
) -> Result<Json<ReplicaResponse>, ApiError> {
    crate::teleop::settings::check_robot_id("robot_id", &robot_id)
        .map_err(EngineError::InvalidInput)?;
    let shard = state.engine.config().cluster.shard();
    Ok(Json(ReplicaResponse {
        robot_id,
        replica: shard.ordinal,
        replicas: shard.replicas,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robot_keyed_paths_are_checked_and_others_pass() {
        // "ur5e" belongs to replica 1 of 2 (shard.rs).
        let zero = Shard {
            ordinal: 0,
            replicas: 2,
        };
        let one = Shard {
            ordinal: 1,
            replicas: 2,
        };
        let path = "/v1/robots/ur5e/replica";
        assert!(check_request(&one, path, None).is_ok());
        match check_request(&zero, path, None) {
            Err(ApiError::NotOwner(e)) => assert_eq!(e.owner, 1),
            other => panic!("{:?}", other.err()),
        }
        let other = HeaderValue::from_static("so101");
        let same = HeaderValue::from_static("ur5e");
        assert!(matches!(
            check_request(&one, path, Some(&other)),
            Err(ApiError::RobotIdMismatch { .. })
        ));
        assert!(check_request(&one, path, Some(&same)).is_ok());
        // Stateless routes are any replica's, whatever the header says.
        assert!(check_request(&zero, "/v1/frames", Some(&same)).is_ok());
        assert!(check_request(&zero, "/v1/robots", None).is_ok());
    }
}
