//! `GET /v1/robots`: the robots that can be commanded, with their joints and limits;
//! `GET /v1/urdf/{robot}`: one robot's URDF.

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use super::error::{ApiError, ErrorBody};
use super::AppState;
use crate::robot::registry::RobotInfo;

/// A robot hand as listed.
#[derive(Serialize, utoipa::ToSchema)]
pub struct HandInfo {
    pub name: String,
    pub modes: Vec<&'static str>,
    pub joints: Vec<crate::robot::hand::HandJoint>,
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct RobotsResponse {
    pub robots: Vec<RobotInfo>,
    /// Robot hands (`hand_robot` in `/v1/frames`).
    pub hands: Vec<HandInfo>,
}

/// The robots that can be commanded.
#[utoipa::path(get, path = "/v1/robots", responses((status = 200, body = RobotsResponse)), tag = "robots")]
pub async fn list_robots(State(state): State<AppState>) -> Json<RobotsResponse> {
    let robots = state
        .engine
        .robots()
        .robots
        .values()
        .map(|r| r.info())
        .collect();
    let hands = state
        .engine
        .robot_hands()
        .values()
        .map(|h| HandInfo {
            name: h.name.clone(),
            modes: vec!["vector", "direct"],
            joints: h.model.joints.clone(),
        })
        .collect();
    Json(RobotsResponse { robots, hands })
}

/// A robot's URDF, as the server loaded it: what the operator console draws the robot
/// from. The robots shipped carry no meshes (kinematics only), so the URDF is the whole
/// description; a robot whose URDF names meshes would need them served as well.
#[utoipa::path(
    get,
    path = "/v1/urdf/{robot}",
    params(("robot" = String, Path, description = "A robot's name, as `GET /v1/robots` lists it (what `?robot=` takes)")),
    responses(
        (status = 200, description = "The URDF", content_type = "application/xml", body = String),
        (status = 404, description = "No robot of that name", body = ErrorBody)
    ),
    tag = "robots"
)]
pub async fn robot_urdf(
    State(state): State<AppState>,
    Path(robot): Path<String>,
) -> Result<Response, ApiError> {
    let robot = state.engine.robot(&robot)?;
    Ok((
        [(header::CONTENT_TYPE, "application/xml; charset=utf-8")],
        robot.urdf.clone(),
    )
        .into_response())
}
