//! The teleop tests' client side: configs (with the robot's measured state), inputs, and
//! a stream that reads commands, events and rejections.

use crate::common;

use std::time::Duration;

use pb::teleop_client::TeleopClient;
use pb::teleop_reply::Msg as Reply;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Streaming;

pub fn right_arm(wrist_x: f32) -> Vec<pb::Keypoint3> {
    common::pb_right_arm(wrist_x)
}

/// `arm` (from [`right_arm`]) with the left arm added, hanging, elbow bent forward; with
/// `swap`, the elbows' and wrists' labels exchanged, as a detector does when it confuses
/// the arms.
pub fn with_left_arm(mut arm: Vec<pb::Keypoint3>, swap: bool) -> Vec<pb::Keypoint3> {
    let left = |name: &str, x, y, z| pb::Keypoint3 {
        name: name.to_string(),
        x,
        y,
        z,
        visibility: None,
    };
    arm.push(left("left_elbow", 0.21, -0.19, 0.0));
    arm.push(left("left_wrist", 0.21, -0.09, -0.23));
    if swap {
        for p in &mut arm {
            let other = match p.name.as_str() {
                "left_elbow" => "right_elbow",
                "right_elbow" => "left_elbow",
                "left_wrist" => "right_wrist",
                "right_wrist" => "left_wrist",
                n => n,
            };
            p.name = other.to_string();
        }
    }
    arm
}

/// The robot's definition, as the server loads it.
pub fn robot(name: &str) -> posebridge::robot::registry::Robot {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("robots");
    posebridge::robot::registry::Robot::load(&dir, name).unwrap()
}

/// A measured state: the robot at home, at rest.
pub fn at_home(name: &str) -> pb::RobotState {
    let r = robot(name);
    pb::RobotState {
        velocities: vec![0.0; r.config.home.len()],
        positions: r.config.home,
        time_us: 0,
    }
}

/// A session for `robot` whose controller reports the robot at home.
pub fn config(robot: &str) -> pb::TeleopRequest {
    config_as(robot, "test", at_home(robot))
}

pub fn config_as(robot: &str, client_id: &str, state: pb::RobotState) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::Config(pb::SessionConfig {
            robot: robot.to_string(),
            client_id: client_id.into(),
            robot_state: Some(state),
            ..Default::default()
        })),
    }
}

/// A session whose watchdog (1 s, the server's maximum) stays quiet while a slow (debug)
/// build processes frames, so every input's command follows the input.
pub fn patient(mut c: pb::TeleopRequest) -> pb::TeleopRequest {
    if let Some(Msg::Config(c)) = &mut c.msg {
        c.hold_timeout_ms = 1000;
    }
    c
}

pub fn keypoints(wrist_x: f32, capture_time_us: u64) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::Keypoints(pb::KeypointsInput {
            keypoints: right_arm(wrist_x),
            capture_time_us,
        })),
    }
}

pub fn frame(bytes: Vec<u8>, capture_time_us: u64) -> pb::TeleopRequest {
    pb::TeleopRequest {
        msg: Some(Msg::Frame(pb::FrameInput {
            image: Some(pb::Image {
                data: Some(pb::image::Data::Encoded(bytes)),
            }),
            capture_time_us,
        })),
    }
}

pub struct Stream {
    pub tx: mpsc::Sender<pb::TeleopRequest>,
    pub rx: Streaming<pb::TeleopReply>,
}

impl Stream {
    pub async fn send(&self, m: pb::TeleopRequest) {
        self.tx.send(m).await.unwrap();
    }

    pub async fn next(&mut self) -> Reply {
        tokio::time::timeout(Duration::from_secs(10), self.rx.message())
            .await
            .expect("a reply within 10 s")
            .unwrap()
            .expect("the stream is open")
            .msg
            .unwrap()
    }

    /// The detail of the next INPUT_REJECTED event.
    pub async fn rejection(&mut self) -> String {
        loop {
            if let Reply::Event(e) = self.next().await {
                if e.kind == pb::session_event::Kind::InputRejected as i32 {
                    return e.detail;
                }
            }
        }
    }

    /// The next command made from an input (commands between inputs skipped), with the
    /// events before it.
    pub async fn command(&mut self) -> (pb::JointCommand, Vec<pb::SessionEvent>) {
        let mut events = Vec::new();
        loop {
            let (c, e) = self.any_command().await;
            events.extend(e);
            if c.capture_time_us != 0 {
                return (c, events);
            }
        }
    }

    /// The next command of any kind, with the events before it.
    pub async fn any_command(&mut self) -> (pb::JointCommand, Vec<pb::SessionEvent>) {
        let mut events = Vec::new();
        loop {
            match self.next().await {
                Reply::Command(c) => return (c, events),
                Reply::Event(e) => events.push(e),
                Reply::Started(_) | Reply::Heartbeat(_) => {}
            }
        }
    }

    /// Commands until one has `status`, with every event on the way.
    pub async fn until(&mut self, status: &str) -> (pb::JointCommand, Vec<pb::SessionEvent>) {
        let mut events = Vec::new();
        loop {
            let (c, e) = self.any_command().await;
            events.extend(e);
            if has(&c, status) {
                return (c, events);
            }
        }
    }

    /// Events until one of `kind`, which is returned.
    pub async fn event(&mut self, kind: pb::session_event::Kind) -> pb::SessionEvent {
        loop {
            if let Reply::Event(e) = self.next().await {
                if e.kind == kind as i32 {
                    return e;
                }
            }
        }
    }
}

pub async fn open(
    server: &common::FullServer,
    first: pb::TeleopRequest,
) -> Result<Stream, tonic::Status> {
    let mut client = TeleopClient::connect(server.teleop_url()).await.unwrap();
    let (tx, rx) = mpsc::channel(256);
    tx.send(first).await.unwrap();
    let rx = client.stream(ReceiverStream::new(rx)).await?.into_inner();
    Ok(Stream { tx, rx })
}

pub async fn started(server: &common::FullServer, robot: &str) -> Stream {
    let mut s = open(server, config(robot)).await.unwrap();
    let Reply::Started(st) = s.next().await else {
        panic!("the first reply is SessionStarted")
    };
    assert_eq!(st.robot, robot);
    assert_eq!(st.config.unwrap().hold_timeout_ms, 100, "the default");
    s
}

pub async fn started_patient(server: &common::FullServer, robot: &str) -> Stream {
    let mut s = open(server, patient(config(robot))).await.unwrap();
    let Reply::Started(st) = s.next().await else {
        panic!("the first reply is SessionStarted")
    };
    assert_eq!(st.config.unwrap().hold_timeout_ms, 1000);
    s
}

pub fn has(c: &pb::JointCommand, status: &str) -> bool {
    c.status.iter().any(|s| s == status)
}

/// Positions, velocities, accelerations and jerks from the sent stream (positions and
/// their execution times), against the robot's limits: worst ratios (position: 1 if any
/// is outside). Once the robot has been stopped (watchdog, e-stop) the acceleration bound
/// is the larger of the acceleration and the stop deceleration, as the governor's own
/// property test has it: a stop brakes harder, and what follows ramps back down by jerk.
pub fn check_limits(name: &str, commands: &[pb::JointCommand]) -> (f64, f64, f64, f64) {
    let r = robot(name);
    let (mut worst_v, mut worst_a, mut worst_p, mut worst_j) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    let mut previous_v: Option<Vec<f64>> = None;
    let mut previous_a: Option<Vec<f64>> = None;
    let mut stopped = false;
    for w in commands.windows(2) {
        let dt = (w[1].execute_at_us as f64 - w[0].execute_at_us as f64) * 1e-6;
        assert!(dt > 0.0, "execution times strictly increase");
        assert_eq!(
            (w[1].execute_at_us - w[0].execute_at_us) % 10_000,
            0,
            "whole control periods apart"
        );
        let v: Vec<f64> = w[0]
            .positions
            .iter()
            .zip(&w[1].positions)
            .map(|(a, b)| (b - a) / dt)
            .collect();
        for (i, j) in r.model.joints.iter().enumerate() {
            let q = w[1].positions[i];
            assert!(q.is_finite());
            worst_p = worst_p.max(if q < j.lower || q > j.upper { 1.0 } else { 0.0 });
            worst_v = worst_v.max(v[i].abs() / j.velocity);
        }
        stopped |= has(&w[1], "watchdog") || has(&w[1], "estop");
        if let Some(pv) = &previous_v {
            let a: Vec<f64> = v.iter().zip(pv).map(|(v, pv)| (v - pv) / dt).collect();
            for i in 0..a.len() {
                let amax = if stopped {
                    r.config.acceleration[i].max(r.stop_deceleration[i])
                } else {
                    r.config.acceleration[i]
                };
                worst_a = worst_a.max(a[i].abs() / amax);
                if let Some(pa) = &previous_a {
                    worst_j = worst_j.max(((a[i] - pa[i]) / dt).abs() / r.jerk[i]);
                }
            }
            previous_a = Some(a);
        }
        previous_v = Some(v);
    }
    (worst_p, worst_v, worst_a, worst_j)
}
