//! The bridge's life: wait for a fresh joint state, open the session from it, then turn
//! every governed command into a one-point JointTrajectory (timed by the command's
//! execution time), feed measured states (and robot-side camera frames) up the stream,
//! serve e-stop and resume, and end with one hold at the measured positions when the
//! stream goes.

use std::future::Future;
use std::pin::pin;
use std::time::{Duration, Instant};

use futures::StreamExt;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use ros2_client::RmwRequestId;
use tokio::sync::mpsc;

use crate::clock::Clock;
use crate::error::BridgeError;
use crate::joints::{JointMap, Measured};
use crate::msgs::{self, Header, JointTrajectory, JointTrajectoryPoint, StringMsg, Time};
use crate::ros::Ros;
use crate::status::{Phase, Status};
use crate::teleop::{self, TeleopConfig};

/// What the bridge was told on its command line.
#[derive(Debug, Clone)]
pub struct Settings {
    /// posebridge's robot (its joints, limits, retargeting).
    pub robot: String,
    /// The physical robot the session holds.
    pub robot_id: String,
    /// Names the bridge in the server's logs and refusals.
    pub client_id: String,
    /// `ours=theirs` joint renames.
    pub joint_map: Vec<(String, String)>,
    /// Take a state without velocities as at rest.
    pub assume_zero_velocity: bool,
    /// How long to wait for the first joint state.
    pub state_wait: Duration,
    /// Joint states older than this latch an e-stop (the robot's driver is gone).
    pub state_timeout: Duration,
    /// The session's speed scale (0: the server's default).
    pub speed_scale: f32,
    /// Print every command and hold as a JSON line on stdout.
    pub echo: bool,
    /// The joint-state topic, for messages.
    pub joint_states_topic: String,
    /// The e-stop service, for messages.
    pub estop_service: String,
    /// The resume service, for messages.
    pub resume_service: String,
    /// posebridge's endpoints.
    pub teleop: TeleopConfig,
}

/// How a run went (printed at exit).
#[derive(Debug, Clone, serde::Serialize)]
pub struct Summary {
    /// Commands received.
    pub commands: u64,
    /// Trajectories published.
    pub published: u64,
    /// Command received → trajectory published, microseconds: p50, p99, max.
    pub bridge_us_p50: u64,
    /// See `bridge_us_p50`.
    pub bridge_us_p99: u64,
    /// See `bridge_us_p50`.
    pub bridge_us_max: u64,
}

/// A service request waiting for the server's confirmation.
struct Pending {
    id: RmwRequestId,
    since: Instant,
}

/// Flag changes are published at most this often (a latch change at once).
const STATUS_MIN_INTERVAL: Duration = Duration::from_millis(100);

/// A confirmation not seen this long is answered `success: false`.
const CONFIRM_TIMEOUT: Duration = Duration::from_secs(1);

/// Runs until the stream ends (`Err(StreamLost)`, after the final hold) or `shutdown`
/// resolves (`Ok`, after the final hold).
pub async fn run(
    s: &Settings,
    ros: &Ros,
    shutdown: impl Future<Output = ()>,
) -> Result<Summary, BridgeError> {
    let mut status = Status::new(&s.robot, &s.robot_id);
    publish_status(ros, &status);
    let robot = teleop::robot(&s.teleop, &s.robot).await?;
    let map = JointMap::new(&s.robot, robot.joints, &s.joint_map)?;

    let mut states = pin!(ros.joint_states.async_stream());
    let first = tokio::time::timeout(s.state_wait, async {
        while let Some(next) = states.next().await {
            match next {
                Ok((state, _)) => return Some(state),
                Err(e) => tracing::warn!("joint state not read: {e:?}"),
            }
        }
        None
    })
    .await
    .ok()
    .flatten()
    .ok_or_else(|| BridgeError::NoJointState {
        topic: s.joint_states_topic.clone(),
        seconds: s.state_wait.as_secs_f64(),
    })?;
    // A mismatch refuses the start: nothing is opened, nothing moves.
    let mut measured = map.measured(&first, s.assume_zero_velocity)?;
    status.phase = Phase::Starting;
    publish_status(ros, &status);

    let config = pb::SessionConfig {
        robot: s.robot.clone(),
        robot_id: s.robot_id.clone(),
        client_id: s.client_id.clone(),
        robot_state: Some(robot_state(&measured)),
        speed_scale: s.speed_scale,
        ..Default::default()
    };
    let teleop::Stream {
        tx,
        mut replies,
        started,
    } = teleop::open(&s.teleop, config).await?;
    if started.joint_names != map.ours() {
        return Err(BridgeError::JointOrder {
            session: started.joint_names,
            listed: map.ours().to_vec(),
        });
    }
    status.session_id = started.session_id.clone();
    status.estopped = started.estopped;
    status.phase = Phase::Streaming;
    publish_status(ros, &status);
    tracing::info!(
        session = %started.session_id,
        joints = ?map.theirs(),
        "session started from the measured state"
    );
    let period_us = started.period_us.max(1);

    let mut clock = Clock::default();
    // A burst at the start, so the first commands find the clock placed by the fastest
    // of several round trips; then one a second (on the 100 ms tick).
    heartbeat(&tx);
    let mut burst = 5u32;
    let mut images = ros.image.as_ref().map(|i| Box::pin(i.async_stream()));
    let mut estops = pin!(ros.estop.receive_request_stream());
    let mut resumes = pin!(ros.resume.receive_request_stream());
    let mut pending_estop: Vec<Pending> = Vec::new();
    let mut pending_resume: Vec<Pending> = Vec::new();
    let mut last_state = Instant::now();
    let mut stale_latched = false;
    let mut latencies: Vec<u64> = Vec::new();
    let mut commands = 0u64;
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut ticks = 0u64;
    let mut last_status = Instant::now();
    let mut shutdown = pin!(shutdown);

    let ended = loop {
        // Unbiased: under load the replies are always ready, and a fixed order would
        // starve whatever came after them (an e-stop request, the joint states).
        tokio::select! {
            () = &mut shutdown => break None,
            reply = replies.next() => {
                let received = Instant::now();
                let msg = match reply {
                    Some(Ok(pb::TeleopReply { msg: Some(msg) })) => msg,
                    Some(Ok(pb::TeleopReply { msg: None })) => continue,
                    Some(Err(e)) => break Some(format!("{}: {}", e.code(), e.message())),
                    None => break Some("the server closed the stream".into()),
                };
                match msg {
                    pb::teleop_reply::Msg::Command(c) => {
                        commands += 1;
                        let published = command(ros, &map, &clock, &c, &mut status);
                        let bridge_us = received.elapsed().as_micros() as u64;
                        if published.is_some() {
                            latencies.push(bridge_us);
                        }
                        if s.echo {
                            echo_command(&c, published, bridge_us, clock.offset_us());
                        }
                        let estopped = c.status.iter().any(|f| f == "estop");
                        // A latch change goes out at once; other flag changes at most
                        // every 100 ms (they can change every period).
                        let changed = status.estopped != estopped
                            || (status.flags != c.status && last_status.elapsed() >= STATUS_MIN_INTERVAL);
                        status.seq = c.seq;
                        status.flags = c.status;
                        status.estopped = estopped;
                        if estopped {
                            answer(&ros.estop, &mut pending_estop, true, "e-stop latched").await;
                        }
                        if changed {
                            publish_status(ros, &status);
                            last_status = Instant::now();
                        }
                    }
                    pb::teleop_reply::Msg::Event(e) => {
                        let kind = e.kind();
                        status.last_event = Some((kind.as_str_name().to_string(), e.detail.clone()));
                        publish_status(ros, &status);
                        match kind {
                            pb::session_event::Kind::Resumed => {
                                answer(&ros.resume, &mut pending_resume, true, "resumed").await;
                            }
                            pb::session_event::Kind::InputRejected if !pending_resume.is_empty() => {
                                answer(&ros.resume, &mut pending_resume, false, &e.detail).await;
                            }
                            _ => {}
                        }
                    }
                    pb::teleop_reply::Msg::Heartbeat(ack) => {
                        clock.observe(ack.client_time_us, ack.server_time_us, msgs::now_us());
                        status.clock_offset_us = clock.offset_us();
                        status.clock_rtt_us = clock.rtt_us();
                    }
                    pb::teleop_reply::Msg::Started(_) => {}
                }
            }
            next = states.next() => match next {
                Some(Ok((state, _))) => match map.measured(&state, s.assume_zero_velocity) {
                    Ok(m) => {
                        // Newest wins: a full channel drops this state, the next one follows.
                        let _ = tx.try_send(request(Msg::State(robot_state(&m))));
                        measured = m;
                        last_state = Instant::now();
                    }
                    Err(e) => {
                        status.rejected_states += 1;
                        if status.rejected_states % 100 == 1 {
                            tracing::warn!("joint state not sent: {e}");
                        }
                    }
                },
                Some(Err(e)) => tracing::warn!("joint state not read: {e:?}"),
                None => break Some("the joint state subscription ended".into()),
            },
            Some(next) = async { match images.as_mut() { Some(i) => i.next().await, None => None } } => {
                if let Ok((image, _)) = next {
                    let capture_time_us = image.header.stamp.to_micros().unwrap_or_else(msgs::now_us);
                    let frame = pb::FrameInput {
                        image: Some(pb::Image { data: Some(pb::image::Data::Encoded(image.data)) }),
                        capture_time_us,
                    };
                    let _ = tx.try_send(request(Msg::Frame(frame)));
                }
            }
            Some(next) = estops.next() => if let Ok((id, _)) = next {
                tracing::warn!("e-stop requested on {}", s.estop_service);
                let reason = "ROS 2 e-stop service".to_string();
                // An e-stop must go up even if the channel is momentarily full.
                if tx.send(request(Msg::Estop(pb::EStop { reason }))).await.is_err() {
                    break Some("the request channel closed".into());
                }
                pending_estop.push(Pending { id, since: Instant::now() });
            },
            Some(next) = resumes.next() => if let Ok((id, _)) = next {
                tracing::info!("resume requested on {}", s.resume_service);
                if tx.send(request(Msg::Resume(pb::Resume {}))).await.is_err() {
                    break Some("the request channel closed".into());
                }
                pending_resume.push(Pending { id, since: Instant::now() });
            },
            _ = tick.tick() => {
                ticks += 1;
                if burst > 0 {
                    burst -= 1;
                    heartbeat(&tx);
                }
                if ticks.is_multiple_of(10) {
                    heartbeat(&tx);
                    publish_status(ros, &status);
                }
                expire(&ros.estop, &mut pending_estop, "no confirmation of the e-stop from the server").await;
                expire(&ros.resume, &mut pending_resume, "no confirmation of the resume from the server").await;
                if !stale_latched && last_state.elapsed() > s.state_timeout {
                    stale_latched = true;
                    let reason = format!("joint states on {} stale for {} ms", s.joint_states_topic, last_state.elapsed().as_millis());
                    tracing::warn!("{reason}: latching an e-stop");
                    let _ = tx.send(request(Msg::Estop(pb::EStop { reason }))).await;
                } else if last_state.elapsed() <= s.state_timeout {
                    stale_latched = false;
                }
            }
        }
    };

    // The stream is gone or we are stopping: one hold where the robot is, then nothing.
    final_hold(s, ros, &map, &measured, period_us);
    answer(&ros.estop, &mut pending_estop, false, "the stream ended").await;
    answer(&ros.resume, &mut pending_resume, false, "the stream ended").await;
    status.phase = if ended.is_some() {
        Phase::StreamLost
    } else {
        Phase::Stopped
    };
    publish_status(ros, &status);
    // Reliable delivery of the hold and the status happens after publish returns: give
    // the writer time to be acknowledged before the participant goes away.
    tokio::time::sleep(Duration::from_millis(300)).await;
    latencies.sort_unstable();
    let q = |p: f64| {
        latencies
            .get(((latencies.len().saturating_sub(1)) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(0)
    };
    let summary = Summary {
        commands,
        published: status.published,
        bridge_us_p50: q(0.5),
        bridge_us_p99: q(0.99),
        bridge_us_max: latencies.last().copied().unwrap_or(0),
    };
    if s.echo {
        println!("{}", serde_json::json!({ "summary": summary }));
    }
    match ended {
        Some(detail) => Err(BridgeError::StreamLost { detail }),
        None => Ok(summary),
    }
}

fn request(msg: Msg) -> pb::TeleopRequest {
    pb::TeleopRequest { msg: Some(msg) }
}

/// The measured state as the stream takes it. `time_us` 0: "measured as it arrives",
/// which the bridge's sub-millisecond forwarding makes true without trusting the
/// robot's stamps to be on any particular clock.
fn robot_state(m: &Measured) -> pb::RobotState {
    pb::RobotState {
        positions: m.positions.clone(),
        velocities: m.velocities.clone(),
        time_us: 0,
    }
}

fn heartbeat(tx: &mpsc::Sender<pb::TeleopRequest>) {
    let _ = tx.try_send(request(Msg::Heartbeat(pb::Heartbeat {
        client_time_us: msgs::now_us(),
    })));
}

/// Publishes `c` as a trajectory if it can be timed (clock known, execution time still
/// ahead); returns `(stamp_us, time_from_start_us)`.
fn command(
    ros: &Ros,
    map: &JointMap,
    clock: &Clock,
    c: &pb::JointCommand,
    status: &mut Status,
) -> Option<(u64, u64)> {
    if c.positions.len() != map.theirs().len() || c.velocities.len() != map.theirs().len() {
        tracing::error!(seq = c.seq, "command of the wrong length not published");
        return None;
    }
    let Some(offset) = clock.offset_us() else {
        // Without the server's clock the execution time cannot be placed: not published.
        status.unsynced += 1;
        return None;
    };
    let execute_at = c.execute_at_us as i64 - offset;
    let now = msgs::now_us();
    let ahead = execute_at - now as i64;
    if ahead <= 0 {
        // Already due: publishing it would make the controller jump to catch up.
        status.late += 1;
        if status.late % 100 == 1 {
            tracing::warn!(seq = c.seq, late_us = -ahead, "late command not published");
        }
        return None;
    }
    let tfs = ahead as u64;
    let trajectory = one_point(map, now, c.positions.clone(), c.velocities.clone(), tfs);
    match ros.trajectory.publish(trajectory) {
        Ok(()) => {
            status.published += 1;
            Some((now, tfs))
        }
        Err(e) => {
            tracing::error!(seq = c.seq, "trajectory not published: {e:?}");
            None
        }
    }
}

fn echo_command(
    c: &pb::JointCommand,
    published: Option<(u64, u64)>,
    bridge_us: u64,
    clock_offset_us: Option<i64>,
) {
    let line = serde_json::json!({
        "command": {
            "seq": c.seq,
            "execute_at_us": c.execute_at_us,
            "capture_time_us": c.capture_time_us,
            "sent_time_us": c.sent_time_us,
            "positions": c.positions,
            "velocities": c.velocities,
            "status": c.status,
            "published": published.is_some(),
            "stamp_us": published.map(|p| p.0),
            "time_from_start_us": published.map(|p| p.1),
            "bridge_us": bridge_us,
            "clock_offset_us": clock_offset_us,
        }
    });
    println!("{line}");
}

/// A trajectory of one point, `tfs_us` after `now_us`, in the controller's names.
fn one_point(
    map: &JointMap,
    now_us: u64,
    positions: Vec<f64>,
    velocities: Vec<f64>,
    tfs_us: u64,
) -> JointTrajectory {
    JointTrajectory {
        header: Header {
            stamp: Time::from_micros(now_us),
            frame_id: String::new(),
        },
        joint_names: map.theirs().to_vec(),
        points: vec![JointTrajectoryPoint {
            positions,
            velocities,
            accelerations: Vec::new(),
            effort: Vec::new(),
            time_from_start: msgs::Duration::from_micros(tfs_us),
        }],
    }
}

/// One hold at the measured positions, at rest, one control period ahead.
fn final_hold(s: &Settings, ros: &Ros, map: &JointMap, m: &Measured, period_us: u64) {
    let now = msgs::now_us();
    let hold = one_point(
        map,
        now,
        m.positions.clone(),
        vec![0.0; m.positions.len()],
        period_us,
    );
    if let Err(e) = ros.trajectory.publish(hold) {
        tracing::error!("final hold not published: {e:?}");
    }
    tracing::warn!(positions = ?m.positions, "final hold published; no further motion");
    if s.echo {
        println!(
            "{}",
            serde_json::json!({ "hold": { "positions": m.positions, "stamp_us": now } })
        );
    }
}

fn publish_status(ros: &Ros, status: &Status) {
    if let Err(e) = ros.status.publish(StringMsg {
        data: status.json(),
    }) {
        tracing::warn!("status not published: {e:?}");
    }
}

async fn answer(
    server: &ros2_client::Server<msgs::TriggerRequest, msgs::TriggerResponse>,
    pending: &mut Vec<Pending>,
    success: bool,
    message: &str,
) {
    for p in pending.drain(..) {
        let response = msgs::TriggerResponse {
            success,
            message: message.to_string(),
        };
        if let Err(e) = server.async_send_response(p.id, response).await {
            tracing::warn!("service response not sent: {e:?}");
        }
    }
}

async fn expire(
    server: &ros2_client::Server<msgs::TriggerRequest, msgs::TriggerResponse>,
    pending: &mut Vec<Pending>,
    message: &str,
) {
    if pending.iter().any(|p| p.since.elapsed() > CONFIRM_TIMEOUT) {
        answer(server, pending, false, message).await;
    }
}
