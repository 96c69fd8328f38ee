//! The ROS 2 side: one node on a DDS participant (RustDDS; no rcl), its topics and its
//! services, with the QoS ros2_control expects.

use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Context, ContextOptions, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher,
    QosProfile, Server, ServiceMapping, ServiceTypeName, Subscription,
};

use crate::error::BridgeError;
use crate::msgs::{
    CompressedImage, JointState, JointTrajectory, StringMsg, TriggerRequest, TriggerResponse,
};

/// Where the bridge speaks on the ROS 2 side.
#[derive(Debug, Clone)]
pub struct RosConfig {
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u16,
    /// The node's namespace and name (`/posebridge_ros2`).
    pub node_namespace: String,
    /// The node's name.
    pub node_name: String,
    /// Where trajectories go (the JointTrajectoryController's `~/joint_trajectory`).
    pub trajectory_topic: String,
    /// Where measured states come from (joint_state_broadcaster's `/joint_states`).
    pub joint_states_topic: String,
    /// The status JSON topic.
    pub status_topic: String,
    /// The e-stop service (std_srvs/Trigger).
    pub estop_service: String,
    /// The resume service (std_srvs/Trigger).
    pub resume_service: String,
    /// A robot-side camera (sensor_msgs/CompressedImage), if any.
    pub image_topic: Option<String>,
    /// The robot's RMW's request/reply mapping.
    pub service_mapping: ServiceMapping,
}

/// The node and its endpoints. The node must outlive them (it is kept here).
pub struct Ros {
    /// The node (its spinner runs as a task).
    pub node: Node,
    /// trajectory_msgs/JointTrajectory out.
    pub trajectory: Publisher<JointTrajectory>,
    /// std_msgs/String status out.
    pub status: Publisher<StringMsg>,
    /// sensor_msgs/JointState in.
    pub joint_states: Subscription<JointState>,
    /// sensor_msgs/CompressedImage in.
    pub image: Option<Subscription<CompressedImage>>,
    /// std_srvs/Trigger e-stop.
    pub estop: Server<TriggerRequest, TriggerResponse>,
    /// std_srvs/Trigger resume.
    pub resume: Server<TriggerRequest, TriggerResponse>,
}

/// JointTrajectoryController subscribes with `rclcpp::SystemDefaultsQoS()` (reliable,
/// volatile, keep-last with the RMW's depth): a reliable volatile writer matches it. Depth
/// 1: a newer command supersedes an unsent older one (each carries its absolute time).
pub const TRAJECTORY_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 1 });

/// Measured states and camera frames: best effort matches both reliable
/// (joint_state_broadcaster's default) and best-effort (SensorDataQoS) publishers; the
/// newest sample is the only one that matters.
pub const SENSOR_QOS: QosProfile = QosProfile::subscription_default()
    .reliability_best_effort()
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 1 });

/// Status and services: ROS 2's service default (reliable, volatile, keep last 10).
pub const RELIABLE_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::DEFAULT)
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 10 });

fn name(field: &'static str, s: &str) -> Result<Name, BridgeError> {
    Name::parse(s).map_err(|e| BridgeError::Name {
        field,
        name: s.to_string(),
        detail: format!("{e:?}"),
    })
}

/// A publisher on `topic` (named by option `field` in errors).
fn publisher<M: serde::Serialize>(
    node: &mut Node,
    field: &'static str,
    topic: &str,
    ty: MessageTypeName,
    qos: QosProfile,
) -> Result<Publisher<M>, BridgeError> {
    let t = node
        .create_topic(&name(field, topic)?, ty, &qos)
        .map_err(|e| BridgeError::ros(format!("topic {topic}"), e))?;
    node.create_publisher(&t, Some(qos))
        .map_err(|e| BridgeError::ros(format!("the publisher on {topic}"), e))
}

/// A sensor-side subscription (SENSOR_QOS).
fn subscription<M: 'static>(
    node: &mut Node,
    field: &'static str,
    topic: &str,
    ty: MessageTypeName,
) -> Result<Subscription<M>, BridgeError> {
    let t = node
        .create_topic(&name(field, topic)?, ty, &SENSOR_QOS)
        .map_err(|e| BridgeError::ros(format!("topic {topic}"), e))?;
    node.create_subscription(&t, Some(SENSOR_QOS))
        .map_err(|e| BridgeError::ros(format!("the subscription to {topic}"), e))
}

impl Ros {
    /// Joins the DDS domain and creates every endpoint.
    pub fn new(c: &RosConfig) -> Result<Self, BridgeError> {
        let context = Context::with_options(ContextOptions::new().domain_id(c.domain_id))
            .map_err(|e| BridgeError::ros("the DDS participant", e))?;
        let node_name =
            NodeName::new(&c.node_namespace, &c.node_name).map_err(|e| BridgeError::Name {
                field: "--node-name",
                name: c.node_name.clone(),
                detail: format!("{e:?}"),
            })?;
        let mut node = context
            .new_node(node_name, NodeOptions::new().enable_rosout(false))
            .map_err(|e| BridgeError::ros("the node", e))?;

        let trajectory = publisher(
            &mut node,
            "--trajectory-topic",
            &c.trajectory_topic,
            MessageTypeName::new("trajectory_msgs", "JointTrajectory"),
            TRAJECTORY_QOS,
        )?;
        let status = publisher(
            &mut node,
            "--status-topic",
            &c.status_topic,
            MessageTypeName::new("std_msgs", "String"),
            RELIABLE_QOS,
        )?;
        let joint_states = subscription(
            &mut node,
            "--joint-states-topic",
            &c.joint_states_topic,
            MessageTypeName::new("sensor_msgs", "JointState"),
        )?;
        let image = match &c.image_topic {
            Some(s) => Some(subscription(
                &mut node,
                "--image-topic",
                s,
                MessageTypeName::new("sensor_msgs", "CompressedImage"),
            )?),
            None => None,
        };
        let trigger = ServiceTypeName::new("std_srvs", "Trigger");
        let server = |node: &mut Node, field, s: &str| {
            node.create_server(
                c.service_mapping,
                &name(field, s)?,
                &trigger,
                RELIABLE_QOS,
                RELIABLE_QOS,
            )
            .map_err(|e| BridgeError::ros(format!("service {s}"), e))
        };
        let estop = server(&mut node, "--estop-service", &c.estop_service)?;
        let resume = server(&mut node, "--resume-service", &c.resume_service)?;
        Ok(Ros {
            node,
            trajectory,
            status,
            joint_states,
            image,
            estop,
            resume,
        })
    }
}
