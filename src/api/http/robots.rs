//! `GET /v1/robots`: the robots that can be commanded, with their joints and limits.

use axum::extract::State;
use axum::Json;
use serde::Serialize;

use super::AppState;
use crate::robot::registry::{ArmSide, JointMapping};

/// One joint as listed.
#[derive(Serialize, utoipa::ToSchema)]
pub struct JointInfo {
    pub name: String,
    pub lower: f64,
    pub upper: f64,
    pub velocity: f64,
    pub acceleration: f64,
    pub home: f64,
}

/// One robot as listed.
#[derive(Serialize, utoipa::ToSchema)]
pub struct RobotInfo {
    pub name: String,
    /// The human arm that drives it.
    pub arm: ArmSide,
    pub modes: Vec<&'static str>,
    pub joints: Vec<JointInfo>,
    pub mapping: Vec<JointMapping>,
}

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
        .map(|r| RobotInfo {
            name: r.name.clone(),
            arm: r.config.arm,
            modes: if r.config.cartesian.is_some() {
                vec!["joint", "cartesian"]
            } else {
                vec!["joint"]
            },
            joints: r
                .model
                .joints
                .iter()
                .zip(&r.config.acceleration)
                .zip(&r.config.home)
                .map(|((j, &acceleration), &home)| JointInfo {
                    name: j.name.clone(),
                    lower: j.lower,
                    upper: j.upper,
                    velocity: j.velocity,
                    acceleration,
                    home,
                })
                .collect(),
            mapping: r.config.mapping.clone(),
        })
        .collect();
    Json(RobotsResponse { robots })
}
