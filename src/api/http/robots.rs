//! `GET /v1/robots`: the robots that can be commanded, with their joints and limits.

use axum::extract::State;
use axum::Json;
use serde::Serialize;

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
