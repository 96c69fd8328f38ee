//! One robot, one replica, cluster-wide (issue 19): two real replicas (`[cluster]
//! replicas = 2`, ordinals 0 and 1) on loopback behind a real nginx (Debian's, installed by
//! `make setup`) running the router's own routing (deploy/k8s/router/*.conf), started here
//! with its prefix, config, pid and logs in a temp dir. A robot's controller and operator
//! reach the same replica; a second controller is refused there; a controller that
//! bypasses the router to the other replica is refused naming the owner; robot ids spread
//! over both, exactly where the replicas' own owner function puts them.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use posebridge::api::grpc::pb;
use posebridge::teleop::shard::Shard;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Status};

use crate::common;
use crate::teleop_support::{config, keypoints, Stream};

/// The operator posts a frame to `POST /v1/robots/{robot_id}/frames` (feeding the
/// controller's session); `false` asks `GET /v1/robots/{robot_id}/replica` instead. Both
/// must land on the controller's replica.
const OPERATOR_ATTACH: bool = true;

/// The capture time the operator's frame carries, to find its command on the controller's
/// stream.
const OPERATOR_CAPTURE_US: u64 = 77;

/// The nginx binary: `POSEBRIDGE_NGINX`, else on PATH, else Debian's /usr/sbin/nginx.
pub(crate) fn nginx_binary() -> PathBuf {
    if let Some(p) = std::env::var_os("POSEBRIDGE_NGINX") {
        return PathBuf::from(p);
    }
    let on_path = std::env::var_os("PATH")
        .into_iter()
        .flat_map(|p| std::env::split_paths(&p).collect::<Vec<_>>())
        .map(|d| d.join("nginx"))
        .find(|p| p.is_file());
    let found = on_path.unwrap_or_else(|| PathBuf::from("/usr/sbin/nginx"));
    assert!(
        found.is_file(),
        "nginx is not installed: run `make setup` (tools/setup_nginx.sh, as root)"
    );
    found
}

pub(crate) fn free_port() -> SocketAddr {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap()
}

/// A private (0700) temp dir, removed when dropped.
pub(crate) struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        use std::os::unix::fs::DirBuilderExt;
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos();
        let dir =
            std::env::temp_dir().join(format!("posebridge-{tag}-{}-{nanos}", std::process::id()));
        std::fs::DirBuilder::new().mode(0o700).create(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// nginx in the foreground (`daemon off`), routing to `replicas` in ordinal order.
pub(crate) struct Nginx {
    child: Child,
    dir: TempDir,
    pub(crate) rest: SocketAddr,
    pub(crate) grpc: SocketAddr,
}

impl Nginx {
    pub(crate) fn start(replicas: &[&common::FullServer]) -> Self {
        let dir = TempDir::new("nginx");
        let router = Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/k8s/router");
        let (rest, grpc) = (free_port(), free_port());
        let peers = |port: fn(&common::FullServer) -> SocketAddr| {
            replicas
                .iter()
                .map(|r| format!("        server {} max_fails=0;\n", port(r)))
                .collect::<String>()
        };
        let d = dir.0.display();
        let r = router.display();
        // As root the workers would drop to `nobody`, which cannot enter a 0700 temp dir
        // (or a clone under one): they stay root, as the master is. Otherwise the
        // directive is ignored.
        // SAFETY: geteuid has no preconditions and cannot fail.
        let user = if unsafe { libc::geteuid() } == 0 {
            "user root;"
        } else {
            ""
        };
        let conf = format!(
            "{user}
daemon off;
master_process on;
worker_processes 1;
pid {d}/nginx.pid;
error_log {d}/error.log info;
events {{ worker_connections 256; }}
http {{
    access_log {d}/access.log;
    client_body_temp_path {d}/client_body;
    proxy_temp_path {d}/proxy;
    fastcgi_temp_path {d}/fastcgi;
    uwsgi_temp_path {d}/uwsgi;
    scgi_temp_path {d}/scgi;
    include {r}/routing.conf;
    upstream posebridge_teleop_grpc {{
        hash $posebridge_robot;
{grpc_peers}    }}
    upstream posebridge_teleop_rest {{
        hash $posebridge_robot;
{rest_peers}    }}
    upstream posebridge_teleop_unary {{
{unary_peers}    }}
    server {{
        listen {grpc} http2;
        location / {{
            include {r}/grpc.conf;
            grpc_pass grpc://posebridge_teleop_grpc;
        }}
        location = /posebridge.v1.Inference/StopAll {{
            include {r}/stop_all.conf;
            grpc_pass grpc://posebridge_teleop_unary;
        }}
    }}
    server {{
        listen {rest};
        location / {{
            include {r}/rest.conf;
            proxy_pass http://posebridge_teleop_rest;
        }}
    }}
}}
",
            grpc_peers = peers(|s| s.teleop),
            rest_peers = peers(|s| s.http),
            // As the router's: failover (default max_fails), any replica fans out.
            unary_peers = replicas
                .iter()
                .map(|r| format!("        server {};\n", r.grpc))
                .collect::<String>(),
        );
        let conf_path = dir.0.join("nginx.conf");
        std::fs::write(&conf_path, conf).unwrap();
        let child = Command::new(nginx_binary())
            .arg("-p")
            .arg(&dir.0)
            .arg("-c")
            .arg(&conf_path)
            .arg("-e")
            .arg(dir.0.join("error.log"))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("nginx starts");
        let mut nginx = Self {
            child,
            dir,
            rest,
            grpc,
        };
        nginx.wait_listening();
        nginx
    }

    pub(crate) fn log(&self) -> String {
        std::fs::read_to_string(self.dir.0.join("error.log")).unwrap_or_default()
    }

    fn wait_listening(&mut self) {
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                panic!("nginx exited ({status}):\n{}", self.log());
            }
            let up = [self.rest, self.grpc]
                .iter()
                .all(|a| std::net::TcpStream::connect(a).is_ok());
            if up {
                return;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "nginx not listening within 10 s:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.rest)
    }
}

impl Drop for Nginx {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Two replicas (ordinals 0 and 1), every listener on loopback, each knowing the other's
/// unary gRPC address (`cluster.peers`, for StopAll); `edit` adjusts replica N's config.
pub(crate) async fn pair(
    edit: impl Fn(u32, &mut posebridge::config::Config),
) -> [common::FullServer; 2] {
    let listeners = [common::bind_loopback().await, common::bind_loopback().await];
    let peers: Vec<String> = listeners
        .iter()
        .map(|l| format!("http://{}", l.addrs().unwrap().1))
        .collect();
    let mut servers = Vec::new();
    for (ordinal, l) in (0u32..).zip(listeners) {
        let mut c = common::test_config();
        c.cluster.replicas = 2;
        c.cluster.ordinal = ordinal;
        c.cluster.peers = peers.clone();
        edit(ordinal, &mut c);
        servers.push(common::serve_on(c, l, true).await);
    }
    let [a, b]: [common::FullServer; 2] = servers.try_into().ok().unwrap();
    [a, b]
}

/// The first `arm-N` robot id replica `owner` of two owns.
pub(crate) fn robot_of(owner: u32) -> String {
    let shard = Shard {
        ordinal: owner,
        replicas: 2,
    };
    (0..)
        .map(|i| format!("arm-{i}"))
        .find(|id| shard.owner(id) == owner)
        .unwrap()
}

/// A ur5e session for `robot_id`, at home.
pub(crate) fn config_for(robot_id: &str) -> pb::TeleopRequest {
    let mut c = config("ur5e");
    if let Some(pb::teleop_request::Msg::Config(c)) = &mut c.msg {
        c.robot_id = robot_id.to_string();
    }
    c
}

/// Opens a stream at `url` with routing metadata `header`; the response's metadata and the
/// stream.
async fn open(
    url: String,
    header: Option<&str>,
    first: pb::TeleopRequest,
) -> Result<(tonic::metadata::MetadataMap, Stream), Status> {
    let mut client = pb::teleop_client::TeleopClient::connect(url).await.unwrap();
    let (tx, rx) = mpsc::channel(64);
    tx.send(first).await.unwrap();
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    if let Some(h) = header {
        request
            .metadata_mut()
            .insert(posebridge::api::ROBOT_ID_HEADER, h.parse().unwrap());
    }
    let response = client.stream(request).await?;
    let metadata = response.metadata().clone();
    Ok((
        metadata,
        Stream {
            tx,
            rx: response.into_inner(),
        },
    ))
}

/// A stream's first reply, or the status it ended with (a refusal may come as the
/// response or as the stream's first item, depending on the proxy).
async fn first_reply(
    url: String,
    header: Option<&str>,
    first: pb::TeleopRequest,
) -> Result<(tonic::metadata::MetadataMap, Stream, pb::SessionStarted), Status> {
    let (metadata, mut s) = open(url, header, first).await?;
    let reply = tokio::time::timeout(Duration::from_secs(10), s.rx.message())
        .await
        .expect("a reply within 10 s")?;
    match reply.and_then(|r| r.msg) {
        Some(pb::teleop_reply::Msg::Started(st)) => Ok((metadata, s, st)),
        other => panic!("expected SessionStarted, got {other:?}"),
    }
}

pub(crate) fn meta(m: &tonic::metadata::MetadataMap, key: &str) -> Option<String> {
    m.get(key).and_then(|v| v.to_str().ok()).map(str::to_string)
}

pub(crate) fn header(r: &reqwest::Response, key: &str) -> Option<String> {
    r.headers()
        .get(key)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
}

/// The operator's request for `robot_id` through the router: the replica that answered.
async fn operator(http: &reqwest::Client, nginx: &Nginx, robot_id: &str) -> String {
    let request = if OPERATOR_ATTACH {
        http.post(nginx.url(&format!(
            "/v1/robots/{robot_id}/frames?capture_us={OPERATOR_CAPTURE_US}"
        )))
        .header("content-type", "image/jpeg")
        .body(common::fixture("astronaut.jpg"))
    } else {
        http.get(nginx.url(&format!("/v1/robots/{robot_id}/replica")))
    };
    let r = request
        .header(posebridge::api::ROBOT_ID_HEADER, robot_id)
        .send()
        .await
        .unwrap();
    assert!(
        r.status().is_success(),
        "{} {:?}",
        r.status(),
        r.text().await
    );
    header(&r, posebridge::api::REPLICA_HEADER).expect("x-posebridge-replica")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_s_controller_and_operator_meet_on_its_replica_and_no_other_replica_takes_it() {
    let replicas = pair(|_, _| {}).await;
    let nginx = Nginx::start(&[&replicas[0], &replicas[1]]);
    let router = format!("http://{}", nginx.grpc);
    let http = reqwest::Client::new();

    for owner in [0u32, 1] {
        let other = 1 - owner;
        let id = robot_of(owner);
        // The controller, through the router: started on the owner, and driving.
        let (metadata, c, started) = first_reply(router.clone(), Some(&id), config_for(&id))
            .await
            .unwrap_or_else(|s| panic!("{id}: {s:?}\n{}", nginx.log()));
        assert_eq!(
            meta(&metadata, posebridge::api::REPLICA_HEADER).as_deref(),
            Some(owner.to_string().as_str()),
            "{id}'s controller landed on its owner"
        );
        assert_eq!(started.config.unwrap().robot_id, id);
        let mut c = c;
        c.send(keypoints(-0.1, 1)).await;
        let (command, _) = c.command().await;
        assert_eq!(
            command.capture_time_us, 1,
            "commands come back through nginx"
        );
        // From here on the controller's replies are read by a task, as a robot would read
        // them: a session whose client stops reading is ended (OUTPUT_CAPACITY).
        let (seen_tx, mut seen) = tokio::sync::mpsc::unbounded_channel();
        let drain = tokio::spawn(async move {
            while let Ok(Some(reply)) = c.rx.message().await {
                if let Some(pb::teleop_reply::Msg::Command(command)) = reply.msg {
                    if seen_tx.send(command.capture_time_us).is_err() {
                        break;
                    }
                }
            }
        });

        // The operator, through the router: the same replica.
        assert_eq!(operator(&http, &nginx, &id).await, owner.to_string());

        // A second controller, through the router: the owner refuses it (held).
        let second = first_reply(router.clone(), Some(&id), config_for(&id))
            .await
            .err()
            .expect("a second controller is refused");
        assert_eq!(second.code(), Code::AlreadyExists, "{second:?}");
        assert!(second.message().contains("is held by"), "{second:?}");

        // A controller bypassing the router to the other replica: refused, naming the owner.
        let direct = first_reply(replicas[other as usize].teleop_url(), None, config_for(&id))
            .await
            .err()
            .expect("the other replica refuses the robot");
        assert_eq!(direct.code(), Code::FailedPrecondition, "{direct:?}");
        assert!(
            direct.message().contains(&format!("replica {owner} of 2")),
            "{direct:?}"
        );
        assert_eq!(
            meta(direct.metadata(), posebridge::api::OWNER_HEADER),
            Some(owner.to_string())
        );
        assert_eq!(
            meta(direct.metadata(), "posebridge-field").as_deref(),
            Some("config.robot_id")
        );
        assert_eq!(
            meta(direct.metadata(), posebridge::api::REPLICA_HEADER),
            Some(other.to_string())
        );
        // And REST bypassing it: 421, the JSON naming the field, the header the owner.
        let r = http
            .get(format!(
                "http://{}/v1/robots/{id}/replica",
                replicas[other as usize].http
            ))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), reqwest::StatusCode::MISDIRECTED_REQUEST);
        assert_eq!(
            header(&r, posebridge::api::OWNER_HEADER),
            Some(owner.to_string())
        );
        let body: serde_json::Value = r.json().await.unwrap();
        assert_eq!(body["field"], "robot_id", "{body}");
        assert_eq!(body["kind"], "wrong_replica", "{body}");
        // The first controller's stream carries the command the operator's frame drove,
        // and keeps receiving commands after every refusal above.
        if OPERATOR_ATTACH {
            let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
            let mut found = false;
            while let Ok(Some(capture)) = tokio::time::timeout_at(deadline, seen.recv()).await {
                if capture == OPERATOR_CAPTURE_US {
                    found = true;
                    break;
                }
            }
            assert!(
                found,
                "{id}: the operator's frame drove the controller's robot"
            );
        }
        let more = tokio::time::timeout(Duration::from_secs(10), seen.recv()).await;
        assert!(
            matches!(more, Ok(Some(_))),
            "{id}: the controller still receives commands"
        );
        drain.abort();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nginx_puts_robot_ids_where_the_replicas_own_them_and_the_header_must_match() {
    let replicas = pair(|_, _| {}).await;
    let nginx = Nginx::start(&[&replicas[0], &replicas[1]]);
    let http = reqwest::Client::new();
    let shard = Shard {
        ordinal: 0,
        replicas: 2,
    };
    let mut per_replica = [0; 2];
    // By path (no header: the path segment is the key) and by header: nginx's choice is
    // the owner function's, for every id (a refusal would be a 421).
    for i in 0..48 {
        let id = format!("robot-{i}");
        let by_path = http
            .get(nginx.url(&format!("/v1/robots/{id}/replica")))
            .send()
            .await
            .unwrap();
        assert_eq!(by_path.status(), 200, "{id}: {:?}", by_path.text().await);
        let landed = header(&by_path, posebridge::api::REPLICA_HEADER).unwrap();
        assert_eq!(landed, shard.owner(&id).to_string(), "{id}");
        let body: serde_json::Value = by_path.json().await.unwrap();
        assert_eq!(body["replica"].as_u64(), Some(u64::from(shard.owner(&id))));
        per_replica[shard.owner(&id) as usize] += 1;
    }
    assert!(
        per_replica.iter().all(|&n| n >= 10),
        "48 ids spread over both replicas: {per_replica:?}"
    );

    // The header names another robot than the path or the SessionConfig: refused, naming
    // the header, whichever replica it reached.
    let (a, b) = (robot_of(0), robot_of(1));
    let r = http
        .get(nginx.url(&format!("/v1/robots/{a}/replica")))
        .header(posebridge::api::ROBOT_ID_HEADER, &b)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 400);
    let body: serde_json::Value = r.json().await.unwrap();
    assert_eq!(body["field"], posebridge::api::ROBOT_ID_HEADER, "{body}");
    let e = first_reply(format!("http://{}", nginx.grpc), Some(&b), config_for(&a))
        .await
        .err()
        .expect("a stream whose metadata names another robot is refused");
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(
        meta(e.metadata(), "posebridge-field").as_deref(),
        Some(posebridge::api::ROBOT_ID_HEADER)
    );
}
