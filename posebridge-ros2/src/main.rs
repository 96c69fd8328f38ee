//! posebridge-ros2: a ROS 2 bridge in pure Rust (RustDDS, no rcl, no ROS install). It is
//! the robot's controller on posebridge's teleop stream and speaks ros2_control on the
//! robot's side: measured `sensor_msgs/JointState` up, governed commands down as
//! `trajectory_msgs/JointTrajectory`, a status topic, e-stop and resume services.
//! docs/ros2.md has the topics, QoS and a launch example.
//!
//! ```sh
//! ROS_DOMAIN_ID=7 posebridge-ros2 --teleop http://server:50052 --inference http://server:50051 \
//!     --robot so101 --robot-id so101-lab --joint-map shoulder_pan=Rotation,elbow=Elbow
//! ```

mod bridge;
mod clock;
mod error;
mod joints;
mod msgs;
mod ros;
mod status;
mod teleop;

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, ValueEnum};
use ros2_client::ServiceMapping;

use crate::bridge::Settings;
use crate::error::BridgeError;
use crate::ros::{Ros, RosConfig};
use crate::teleop::TeleopConfig;

/// The RMW's request/reply mapping, for the e-stop and resume services.
#[derive(Debug, Clone, Copy, ValueEnum)]
enum Mapping {
    /// rmw_fastrtps (ROS 2's default) and rmw_connextdds: the request id in inline QoS.
    Enhanced,
    /// rmw_cyclonedds: the request id in a payload header.
    Cyclone,
}

#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// posebridge's teleop endpoint (http:// or https://).
    #[arg(long, default_value = "http://127.0.0.1:50052")]
    teleop: String,
    /// posebridge's unary endpoint (ListRobots: the robot's joints).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    inference: String,
    /// posebridge's robot (GET /v1/robots lists them).
    #[arg(long)]
    robot: String,
    /// The physical robot this bridge drives (default: the robot's name).
    #[arg(long)]
    robot_id: Option<String>,
    /// Names this bridge in the server's logs and refusals.
    #[arg(long, default_value = "posebridge-ros2")]
    client_id: String,
    /// Where trajectories go: the JointTrajectoryController's ~/joint_trajectory.
    #[arg(long, default_value = "/joint_trajectory_controller/joint_trajectory")]
    trajectory_topic: String,
    /// Where measured joint states come from (joint_state_broadcaster).
    #[arg(long, default_value = "/joint_states")]
    joint_states_topic: String,
    /// The status topic (std_msgs/String, JSON).
    #[arg(long, default_value = "/posebridge_ros2/status")]
    status_topic: String,
    /// The e-stop service (std_srvs/Trigger).
    #[arg(long, default_value = "/posebridge_ros2/estop")]
    estop_service: String,
    /// The resume service (std_srvs/Trigger).
    #[arg(long, default_value = "/posebridge_ros2/resume")]
    resume_service: String,
    /// A robot-side camera (sensor_msgs/CompressedImage, JPEG or PNG) fed as the
    /// session's frames. Without it the inputs come from an operator attached to the
    /// session.
    #[arg(long)]
    image_topic: Option<String>,
    /// Joint renames, posebridge's name = the controller's: `shoulder_pan=joint_1,...`.
    #[arg(long, default_value = "")]
    joint_map: String,
    /// The DDS domain.
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    domain_id: u16,
    /// The ROS 2 node's name (namespace /).
    #[arg(long, default_value = "posebridge_ros2")]
    node_name: String,
    /// The robot's RMW, for the services' request/reply mapping.
    #[arg(long, value_enum, default_value = "enhanced")]
    service_mapping: Mapping,
    /// A PEM CA to verify the server with (https:// endpoints).
    #[arg(long)]
    ca: Option<PathBuf>,
    /// An API key token with teleop:ROBOT (sent as `authorization: Bearer`).
    #[arg(long, env = "POSEBRIDGE_TOKEN")]
    token: Option<String>,
    /// Take joint states without velocities as at rest. Only for robots that report no
    /// velocity and are at rest when the bridge starts.
    #[arg(long)]
    assume_zero_velocity: bool,
    /// Seconds to wait for the first joint state before giving up.
    #[arg(long, default_value = "30", value_parser = positive_seconds)]
    state_wait_s: Duration,
    /// No joint state for this long latches an e-stop (the driver is gone).
    #[arg(long, default_value_t = 500)]
    state_timeout_ms: u64,
    /// The session's speed scale, (0, 1] (0: the server's default).
    #[arg(long, default_value_t = 0.0)]
    speed_scale: f32,
    /// Print every command, the final hold and a latency summary as JSON lines.
    #[arg(long)]
    echo_commands: bool,
}

/// RustDDS logs every locator change at info and its shutdown at error; RUST_LOG
/// (e.g. `info,rustdds=info`) brings them back.
const DEFAULT_LOG: &str = "info,rustdds=off,ros2_client=warn,ros2_client::service::wrappers=error";

#[tokio::main]
async fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(DEFAULT_LOG)),
        )
        .init();
    let args = Args::parse();
    match run(args).await {
        Ok(summary) => {
            tracing::info!(?summary, "stopped");
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("posebridge-ros2: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

async fn run(args: Args) -> Result<bridge::Summary, BridgeError> {
    let ros_config = RosConfig {
        domain_id: args.domain_id,
        node_namespace: "/".into(),
        node_name: args.node_name.clone(),
        trajectory_topic: args.trajectory_topic.clone(),
        joint_states_topic: args.joint_states_topic.clone(),
        status_topic: args.status_topic.clone(),
        estop_service: args.estop_service.clone(),
        resume_service: args.resume_service.clone(),
        image_topic: args.image_topic.clone(),
        service_mapping: match args.service_mapping {
            Mapping::Enhanced => ServiceMapping::Enhanced,
            Mapping::Cyclone => ServiceMapping::Cyclone,
        },
    };
    let mut ros = Ros::new(&ros_config)?;
    let spinner = ros
        .node
        .spinner()
        .map_err(|e| BridgeError::ros("the node's spinner", e))?;
    tokio::spawn(async move {
        if let Err(e) = spinner.spin().await {
            tracing::warn!("ROS 2 spinner ended: {e:?}");
        }
    });
    let settings = Settings {
        robot: args.robot.clone(),
        robot_id: args.robot_id.clone().unwrap_or_else(|| args.robot.clone()),
        client_id: args.client_id,
        joint_map: joints::parse_map(&args.joint_map)?,
        assume_zero_velocity: args.assume_zero_velocity,
        state_wait: args.state_wait_s,
        state_timeout: Duration::from_millis(args.state_timeout_ms),
        speed_scale: args.speed_scale,
        echo: args.echo_commands,
        joint_states_topic: args.joint_states_topic,
        estop_service: args.estop_service,
        resume_service: args.resume_service,
        teleop: TeleopConfig {
            teleop: args.teleop,
            inference: args.inference,
            ca: args.ca,
            token: args.token,
        },
    };
    tracing::info!(
        domain = args.domain_id,
        robot = %settings.robot,
        robot_id = %settings.robot_id,
        "waiting for a joint state on {}",
        settings.joint_states_topic
    );
    bridge::run(&settings, &ros, shutdown()).await
}

/// A positive, finite number of seconds.
fn positive_seconds(s: &str) -> Result<Duration, String> {
    let x: f64 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if x.is_finite() && x > 0.0 {
        Duration::try_from_secs_f64(x).map_err(|e| format!("{s:?}: {e}"))
    } else {
        Err(format!("{s:?} is not a positive number of seconds"))
    }
}

/// SIGINT or SIGTERM.
async fn shutdown() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}
