//! The bridge over real DDS on loopback, against an independent peer in another process
//! (Python's Eclipse Cyclone DDS, tests/peer.py, the ROS 2 types declared as IDL) and the
//! real posebridge server (real models) behind a TCP proxy the test can cut. No ROS
//! install. The venv comes from tools/requirements-ros2.txt (`make ros2-venv`; `make test`
//! makes it).

// Test code: a failed unwrap is a failed test.
#![allow(clippy::unwrap_used, clippy::expect_used)]

#[allow(dead_code)]
#[path = "../../tests/it/common/mod.rs"]
mod common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use posebridge::api::grpc::pb;
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::{TcpListener, TcpStream};
use tokio::process::{Child, ChildStdin, Command};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

const BRIDGE: &str = env!("CARGO_BIN_EXE_posebridge-ros2");
/// The controller's names for so101's joints (shoulder_pan, shoulder_lift, elbow_flex,
/// wrist_flex, wrist_roll, gripper): two renamed through --joint-map, the rest the same.
const THEIRS: [&str; 6] = [
    "arm_pan",
    "arm_lift",
    "elbow_flex",
    "wrist_flex",
    "wrist_roll",
    "gripper",
];
const JOINT_MAP: &str = "shoulder_pan=arm_pan,shoulder_lift=arm_lift";
/// Where the simulated robot starts: well away from home (all zeros), within limits.
const START: [f64; 6] = [0.3, -0.4, 0.5, 0.2, -0.3, 0.2];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn python() -> PathBuf {
    let p = root().join("tools/.venv-ros2/bin/python");
    assert!(
        p.exists(),
        "{} is missing: run `make ros2-venv` (make test does)",
        p.display()
    );
    p
}

/// A DDS domain of its own per test and run (valid ids keep ports below 65535: ≤ 232).
fn domain(test: u32) -> u16 {
    (10 + (std::process::id() % 100) * 2 + test) as u16
}

/// Cyclone on loopback only, unicast discovery: works in a sandbox whose `lo` has no
/// multicast. RustDDS probes the same-host SPDP ports on 127.0.0.1 by itself.
fn cyclone_uri(domain: u16) -> String {
    let path = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("cyclonedds-{domain}.xml"));
    std::fs::write(
        &path,
        "<CycloneDDS><Domain Id=\"any\"><General><Interfaces>\
         <NetworkInterface address=\"127.0.0.1\"/></Interfaces>\
         <AllowMulticast>false</AllowMulticast></General><Discovery>\
         <ParticipantIndex>auto</ParticipantIndex>\
         <MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>\
         <Peers><Peer Address=\"127.0.0.1\"/></Peers></Discovery></Domain></CycloneDDS>",
    )
    .unwrap();
    format!("file://{}", path.display())
}

fn join(v: &[impl ToString]) -> String {
    v.iter()
        .map(|x| x.to_string())
        .collect::<Vec<_>>()
        .join(",")
}

/// A process whose stdout JSON lines arrive on a channel.
struct Proc {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: mpsc::UnboundedReceiver<Value>,
}

fn spawn(mut cmd: Command) -> Proc {
    cmd.stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .kill_on_drop(true);
    let mut child = cmd.spawn().unwrap();
    let stdin = child.stdin.take();
    let stdout = child.stdout.take().unwrap();
    let (tx, lines) = mpsc::unbounded_channel();
    tokio::spawn(async move {
        let mut reader = BufReader::new(stdout).lines();
        while let Ok(Some(line)) = reader.next_line().await {
            if let Ok(v) = serde_json::from_str::<Value>(&line) {
                let _ = tx.send(v);
            }
        }
    });
    Proc {
        child,
        stdin,
        lines,
    }
}

fn peer(domain: u16, names: &[&str], extra: &[&str]) -> Proc {
    let mut cmd = Command::new(python());
    cmd.arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peer.py"))
        .args(["--domain", &domain.to_string()])
        .args(["--names", &join(names)])
        .args(["--start", &join(&START)])
        .args(extra)
        .env("CYCLONEDDS_URI", cyclone_uri(domain));
    spawn(cmd)
}

fn bridge(domain: u16, teleop: &str, grpc: &str, robot_id: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(BRIDGE);
    cmd.args(["--teleop", teleop, "--inference", grpc])
        .args(["--robot", "so101", "--robot-id", robot_id])
        .args(["--joint-map", JOINT_MAP, "--echo-commands"])
        .args(["--state-wait-s", "20"])
        .args(extra)
        .env("ROS_DOMAIN_ID", domain.to_string());
    spawn(cmd)
}

/// A TCP forwarder to the teleop port whose connections the test can cut at once: the
/// bridge sees its stream die as it would when the server or the network goes.
struct Proxy {
    addr: std::net::SocketAddr,
    tasks: Arc<Mutex<Vec<JoinHandle<()>>>>,
    accept: JoinHandle<()>,
}

impl Proxy {
    async fn start(to: std::net::SocketAddr) -> Proxy {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let tasks: Arc<Mutex<Vec<JoinHandle<()>>>> = Arc::default();
        let t = tasks.clone();
        let accept = tokio::spawn(async move {
            while let Ok((mut inbound, _)) = listener.accept().await {
                let task = tokio::spawn(async move {
                    if let Ok(mut outbound) = TcpStream::connect(to).await {
                        let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                    }
                });
                t.lock().unwrap().push(task);
            }
        });
        Proxy {
            addr,
            tasks,
            accept,
        }
    }

    fn cut(&self) {
        self.accept.abort();
        for t in self.tasks.lock().unwrap().drain(..) {
            t.abort();
        }
    }
}

/// Waits for a line satisfying `f`, keeping every line seen in `seen`.
async fn until(
    p: &mut Proc,
    seen: &mut Vec<Value>,
    secs: u64,
    what: &str,
    f: impl Fn(&Value) -> bool,
) -> Value {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(secs);
    loop {
        match tokio::time::timeout_at(deadline, p.lines.recv()).await {
            Ok(Some(v)) => {
                seen.push(v.clone());
                if f(&v) {
                    return v;
                }
            }
            Ok(None) => panic!("process ended waiting for {what}"),
            Err(_) => panic!(
                "timed out waiting for {what}; last lines: {:?}",
                &seen[seen.len().saturating_sub(5)..]
            ),
        }
    }
}

/// Every line that arrives within `secs`.
async fn drain(p: &mut Proc, seen: &mut Vec<Value>, secs: f64) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs_f64(secs);
    while let Ok(Some(v)) = tokio::time::timeout_at(deadline, p.lines.recv()).await {
        seen.push(v);
    }
}

fn kind<'a>(lines: &'a [Value], t: &str) -> Vec<&'a Value> {
    lines.iter().filter(|v| v["t"] == t).collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Calls the peer's `verb` service (estop, resume) and waits for a successful reply.
async fn call(p: &mut Proc, seen: &mut Vec<Value>, verb: &'static str) {
    say(p, verb).await;
    // Earlier replies were read already: the next line of this kind is this call's.
    let reply = until(p, seen, 10, verb, |v| v["t"] == verb).await;
    assert_eq!(reply["success"], true, "{verb}: {reply}");
}

async fn say(p: &mut Proc, line: &str) {
    let stdin = p.stdin.as_mut().unwrap();
    stdin
        .write_all(format!("{line}\n").as_bytes())
        .await
        .unwrap();
    stdin.flush().await.unwrap();
}

fn percentile(v: &mut [u64], p: f64) -> u64 {
    v.sort_unstable();
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Opens a session on the server directly for `robot_id` (as another controller would).
async fn direct_session(
    teleop: String,
    robot_id: &str,
) -> Result<pb::SessionStarted, tonic::Status> {
    use pb::teleop_reply::Msg as Reply;
    let mut client = pb::teleop_client::TeleopClient::connect(teleop)
        .await
        .unwrap();
    let (tx, rx) = mpsc::channel(4);
    tx.send(pb::TeleopRequest {
        msg: Some(pb::teleop_request::Msg::Config(pb::SessionConfig {
            robot: "so101".into(),
            robot_id: robot_id.into(),
            client_id: "dds-test".into(),
            robot_state: Some(pb::RobotState {
                positions: START.to_vec(),
                velocities: vec![0.0; 6],
                time_us: 0,
            }),
            ..Default::default()
        })),
    })
    .await
    .unwrap();
    let mut replies = client
        .stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await?
        .into_inner();
    loop {
        match replies.message().await? {
            Some(pb::TeleopReply {
                msg: Some(Reply::Started(s)),
            }) => return Ok(s),
            Some(_) => continue,
            None => panic!("stream ended before SessionStarted"),
        }
    }
}

fn commands(lines: &[Value]) -> Vec<&Value> {
    lines.iter().filter_map(|v| v.get("command")).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn trajectories_states_estop_and_stream_loss_over_dds() {
    let d = domain(0);
    let t0 = posebridge_now_us();
    // Commands execute 200 ms after their period (20 ms by default): slack for a loaded
    // 2-core test machine, where a command reaching the bridge after its execution time
    // is (rightly) not published.
    let mut config = common::test_config();
    config.teleop.execute_delay_ms = 200;
    let server = common::serve_all(config, true).await;
    let proxy = Proxy::start(server.teleop).await;
    let robot_id = format!("ros2-it-{}", std::process::id());
    let image = root().join("tests/fixtures/pose/astronaut.jpg");
    // 5 frames/s: enough to show frames reaching the session, little load on a shared
    // machine (the server in this process is an unoptimised build).
    let mut robot = peer(
        d,
        &THEIRS,
        &["--image", image.to_str().unwrap(), "--image-hz", "5"],
    );
    let mut pl = Vec::new();
    until(&mut robot, &mut pl, 20, "the peer's start", |v| {
        v["t"] == "ready"
    })
    .await;
    let mut b = bridge(
        d,
        &format!("http://{}", proxy.addr),
        &server.grpc_url(),
        &robot_id,
        &["--image-topic", "/camera/image_raw/compressed"],
    );
    let mut bl = Vec::new();

    // 1. Commands flow; some are made from the camera frames the peer publishes.
    let framed = until(
        &mut b,
        &mut bl,
        120,
        "a command made from a camera frame",
        |v| v["command"]["capture_time_us"].as_u64().unwrap_or(0) > 0,
    )
    .await;
    let capture = framed["command"]["capture_time_us"].as_u64().unwrap();
    assert!(
        capture > t0 && capture < posebridge_now_us(),
        "capture {capture}"
    );
    tokio::join!(drain(&mut robot, &mut pl, 2.0), drain(&mut b, &mut bl, 2.0));

    let cmds = commands(&bl);
    let first = cmds
        .iter()
        .min_by_key(|c| c["seq"].as_u64().unwrap())
        .unwrap();
    let home = [0.0; 6];
    assert!(START.iter().zip(home).any(|(s, h)| (s - h).abs() > 0.2));
    // The first command starts from the JointState the peer published (not from home).
    for (q, s) in f64s(&first["positions"]).iter().zip(START) {
        assert!(
            (q - s).abs() < 0.01,
            "first command {:?} vs measured {START:?}",
            first["positions"]
        );
    }
    let by_time: HashMap<(u64, u64), &Value> = cmds
        .iter()
        .filter(|c| c["published"] == true)
        .map(|c| {
            (
                (
                    c["stamp_us"].as_u64().unwrap(),
                    c["time_from_start_us"].as_u64().unwrap(),
                ),
                *c,
            )
        })
        .collect();
    let trajs = kind(&pl, "traj");
    let statuses = kind(&pl, "status");
    assert!(
        trajs.len() >= 50,
        "only {} trajectories arrived; {} commands, {} published; last status {:?}",
        trajs.len(),
        cmds.len(),
        cmds.iter().filter(|c| c["published"] == true).count(),
        statuses.last()
    );
    let mut end_to_end = Vec::new();
    let mut last_exec = 0;
    for t in &trajs {
        assert_eq!(t["names"], serde_json::json!(THEIRS));
        assert_eq!(t["points"], 1);
        let (stamp, tfs) = (
            t["stamp_us"].as_u64().unwrap(),
            t["tfs_us"].as_u64().unwrap(),
        );
        let c = by_time
            .get(&(stamp, tfs))
            .unwrap_or_else(|| panic!("trajectory {t} matches no command the stream sent"));
        // Positions and velocities exactly as the stream sent them.
        assert_eq!(f64s(&t["positions"]), f64s(&c["positions"]));
        assert_eq!(f64s(&t["velocities"]), f64s(&c["velocities"]));
        // stamp + time_from_start is the command's execution time, on this clock: the
        // server's less the offset the heartbeats measured (same host: near zero).
        let exec = c["execute_at_us"].as_u64().unwrap() as i64;
        let offset = c["clock_offset_us"].as_i64().unwrap();
        assert_eq!(
            (stamp + tfs) as i64,
            exec - offset,
            "stamp {stamp} + {tfs} vs {exec} - {offset}"
        );
        assert!(
            offset.abs() < 50_000,
            "one host, one clock: offset {offset} µs"
        );
        assert!(tfs > 0 && tfs < 300_000, "time_from_start {tfs} µs");
        assert!(stamp + tfs > last_exec, "execution times increase");
        last_exec = stamp + tfs;
        end_to_end.push(t["recv_us"].as_u64().unwrap() - c["sent_time_us"].as_u64().unwrap());
    }
    let mut bridge_us: Vec<u64> = cmds
        .iter()
        .filter(|c| c["published"] == true)
        .map(|c| c["bridge_us"].as_u64().unwrap())
        .collect();
    println!(
        "latency over {} commands: bridge (received → published) p50 {} µs, p99 {} µs, max {} µs; \
         server send → peer receipt p50 {} µs, p99 {} µs",
        bridge_us.len(),
        percentile(&mut bridge_us, 0.5),
        percentile(&mut bridge_us, 0.99),
        percentile(&mut bridge_us, 1.0),
        percentile(&mut end_to_end, 0.5),
        percentile(&mut end_to_end, 0.99),
    );

    // 2. The e-stop service latches the robot: the server's commands say so.
    call(&mut robot, &mut pl, "estop").await;
    let n = bl.len();
    tokio::join!(drain(&mut robot, &mut pl, 1.0), drain(&mut b, &mut bl, 1.0));
    // Commands are in order on the stream: from the first that carries the latch on,
    // every one does, and the robot comes to rest.
    let has_estop = |c: &&Value| c["status"].as_array().unwrap().iter().any(|f| f == "estop");
    let after = commands(&bl[n..]);
    let latched = after
        .iter()
        .position(has_estop)
        .expect("a command carries the latch");
    assert!(after[latched..].iter().all(has_estop), "the latch holds");
    assert!(f64s(&after.last().unwrap()["velocities"])
        .iter()
        .all(|v| *v == 0.0));
    assert!(kind(&pl, "status")
        .iter()
        .any(|s| s["status"]["estopped"] == true));

    // 3. Resume releases it; 4. a second e-stop latches it again.
    call(&mut robot, &mut pl, "resume").await;
    let n = bl.len();
    tokio::join!(drain(&mut robot, &mut pl, 0.5), drain(&mut b, &mut bl, 0.5));
    let after = commands(&bl[n..]);
    assert!(
        !has_estop(after.last().unwrap()),
        "resumed: {}",
        after.last().unwrap()
    );
    call(&mut robot, &mut pl, "estop").await;
    tokio::join!(drain(&mut robot, &mut pl, 0.5), drain(&mut b, &mut bl, 0.5));

    // 5. Stream loss: one final hold at the measured positions, then no motion.
    proxy.cut();
    let hold = until(&mut b, &mut bl, 10, "the final hold", |v| {
        v.get("hold").is_some()
    })
    .await;
    let code = tokio::time::timeout(Duration::from_secs(10), b.child.wait())
        .await
        .expect("the bridge exits after a lost stream")
        .unwrap();
    assert_eq!(code.code(), Some(3), "exit code after a lost stream");
    drain(&mut robot, &mut pl, 2.0).await;
    let trajs = kind(&pl, "traj");
    let last = trajs.last().unwrap();
    assert_eq!(f64s(&last["positions"]), f64s(&hold["hold"]["positions"]));
    assert!(f64s(&last["velocities"]).iter().all(|v| *v == 0.0));
    assert_eq!(
        last["tfs_us"], 10_000,
        "the hold is one control period ahead"
    );
    // The hold is where the robot is: the peer's last measured state is the last
    // command it executed.
    let before = &trajs[trajs.len() - 2];
    assert_eq!(f64s(&last["positions"]), f64s(&before["positions"]));
    let hold_stamp = last["stamp_us"].as_u64().unwrap();
    assert!(
        trajs
            .iter()
            .all(|t| t["stamp_us"].as_u64().unwrap() <= hold_stamp),
        "no motion after the hold"
    );
    assert!(kind(&pl, "status")
        .iter()
        .any(|s| s["status"]["phase"] == "stream_lost"));

    // 6. The latch belongs to the robot and outlives the stream.
    let started = direct_session(server.teleop_url(), &robot_id)
        .await
        .unwrap();
    assert!(started.estopped, "the e-stop survives the lost stream");
    say(&mut robot, "quit").await;
}

fn posebridge_now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_joint_name_mismatch_refuses_to_start() {
    let d = domain(1);
    let server = common::serve_all(common::test_config(), true).await;
    let robot_id = format!("ros2-mismatch-{}", std::process::id());
    // The controller calls the gripper "jaw": no mapping says so.
    let mut names = THEIRS;
    names[5] = "jaw";
    let mut robot = peer(d, &names, &[]);
    let mut pl = Vec::new();
    until(&mut robot, &mut pl, 20, "the peer's start", |v| {
        v["t"] == "ready"
    })
    .await;
    let out = tokio::time::timeout(
        Duration::from_secs(40),
        Command::new(BRIDGE)
            .args([
                "--teleop",
                &server.teleop_url(),
                "--inference",
                &server.grpc_url(),
            ])
            .args(["--robot", "so101", "--robot-id", &robot_id])
            .args(["--joint-map", JOINT_MAP, "--state-wait-s", "20"])
            .env("ROS_DOMAIN_ID", d.to_string())
            .output(),
    )
    .await
    .expect("the bridge refuses promptly")
    .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("lacks [\"gripper\"]") && stderr.contains("\"jaw\""),
        "the refusal names both sides: {stderr}"
    );
    drain(&mut robot, &mut pl, 0.5).await;
    assert!(kind(&pl, "traj").is_empty(), "nothing moved");
    // No session was opened: the robot is free.
    direct_session(server.teleop_url(), &robot_id)
        .await
        .unwrap();
    say(&mut robot, "quit").await;
}
