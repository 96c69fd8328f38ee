//! `GET /v1/robots`: the robots that can be commanded, with their joints and limits.

use axum::extract::State;
use axum::Json;
use serde::Serialize;

use super::AppState;
use crate::robot::registry::RobotInfo;

#[derive(Serialize, utoipa::ToSchema)]
pub struct RobotsResponse {
    pub robots: Vec<RobotInfo>,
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
    Json(RobotsResponse { robots })
}
