//! `hostile` mode: the legitimate clients' success ratio and latency while hostile ones
//! hold what they can, against the same clients unloaded, in alternating rounds of one
//! run (so drift on a shared machine falls on both sides alike).
//!
//! The hostile side: slow uploaders, each a connection that declares a 1 MB frame and
//! sends one byte every `--trickle-ms`, reconnecting whenever it is cut; and idle teleop
//! sessions, each a configured stream that never sends input (it reads and discards the
//! replies), reopened whenever the server ends it.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use posebridge::api::grpc::pb;
use serde::Serialize;
use tokio::io::AsyncWriteExt;
use tokio::net::TcpStream;
use tokio::sync::watch;

/// The hostile side of a `hostile` run.
#[derive(clap::Args, Clone, Debug)]
pub struct AttackArgs {
    /// Slow uploaders (connections trickling a body).
    #[arg(long, default_value_t = 16)]
    pub slow_uploaders: usize,
    /// Milliseconds between a slow uploader's bytes.
    #[arg(long, default_value_t = 250)]
    pub trickle_ms: u64,
    /// Idle teleop sessions (configured, never sending input).
    #[arg(long, default_value_t = 8)]
    pub idle_sessions: usize,
    /// The teleop port's URL; must be loopback.
    #[arg(long, default_value = "http://127.0.0.1:50052")]
    pub teleop_url: String,
    /// The robot the idle sessions configure (each with its own robot_id).
    #[arg(long, default_value = "ur5e")]
    pub robot: String,
    /// Where the robot definitions are (for the measured state a session starts from).
    #[arg(long, default_value = "robots")]
    pub robots_dir: PathBuf,
    /// Rounds of (unloaded, loaded).
    #[arg(long, default_value_t = 3)]
    pub rounds: usize,
    /// Legitimate closed-loop clients.
    #[arg(long, default_value_t = 2)]
    pub clients: usize,
}

/// What the hostile side did in one loaded phase.
#[derive(Clone, Debug, Default, Serialize)]
pub struct AttackCounts {
    /// Slow-upload connections opened (each cut one means a reconnect).
    pub upload_connections: u64,
    /// Teleop sessions started, and refused (the server's session limit).
    pub sessions_started: u64,
    pub sessions_refused: u64,
}

#[derive(Default)]
struct Counters {
    upload_connections: AtomicU64,
    sessions_started: AtomicU64,
    sessions_refused: AtomicU64,
}

/// A running attack; [`Attack::stop`] ends it.
pub struct Attack {
    stop: watch::Sender<bool>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
    counters: Arc<Counters>,
}

impl Attack {
    /// Starts the slow uploaders against `http` and the idle sessions.
    pub fn start(args: &AttackArgs, http: SocketAddr) -> anyhow::Result<Self> {
        let robot = posebridge::robot::registry::Robot::load(&args.robots_dir, &args.robot)?;
        let state = pb::RobotState {
            velocities: vec![0.0; robot.config.home.len()],
            positions: robot.config.home.clone(),
            time_us: 0,
        };
        let (stop, stopped) = watch::channel(false);
        let counters = Arc::new(Counters::default());
        let mut tasks = Vec::new();
        for _ in 0..args.slow_uploaders {
            let (stopped, counters) = (stopped.clone(), counters.clone());
            let trickle = Duration::from_millis(args.trickle_ms);
            tasks.push(tokio::spawn(slow_uploader(
                http, trickle, stopped, counters,
            )));
        }
        for k in 0..args.idle_sessions {
            let config = pb::SessionConfig {
                robot: args.robot.clone(),
                robot_id: format!("idle-{k}"),
                client_id: format!("loadtest-idle-{k}"),
                robot_state: Some(state.clone()),
                ..Default::default()
            };
            let (stopped, counters) = (stopped.clone(), counters.clone());
            let url = args.teleop_url.clone();
            tasks.push(tokio::spawn(idle_session(url, config, stopped, counters)));
        }
        Ok(Self {
            stop,
            tasks,
            counters,
        })
    }

    /// Ends every hostile task; what they did.
    pub async fn stop(self) -> AttackCounts {
        let _ = self.stop.send(true);
        for t in self.tasks {
            let _ = t.await;
        }
        let c = &self.counters;
        AttackCounts {
            upload_connections: c.upload_connections.load(Ordering::Relaxed),
            sessions_started: c.sessions_started.load(Ordering::Relaxed),
            sessions_refused: c.sessions_refused.load(Ordering::Relaxed),
        }
    }
}

async fn slow_uploader(
    addr: SocketAddr,
    trickle: Duration,
    mut stopped: watch::Receiver<bool>,
    counters: Arc<Counters>,
) {
    let head = b"POST /v1/frames HTTP/1.1\r\nHost: loadtest\r\nContent-Type: image/jpeg\r\nContent-Length: 1000000\r\n\r\n";
    while !*stopped.borrow() {
        let Ok(mut s) = TcpStream::connect(addr).await else {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        };
        counters.upload_connections.fetch_add(1, Ordering::Relaxed);
        if s.write_all(head).await.is_err() {
            continue;
        }
        loop {
            tokio::select! {
                _ = stopped.changed() => return,
                _ = tokio::time::sleep(trickle) => {}
            }
            if s.write_all(b"x").await.is_err() {
                break;
            }
        }
    }
}

async fn idle_session(
    url: String,
    config: pb::SessionConfig,
    mut stopped: watch::Receiver<bool>,
    counters: Arc<Counters>,
) {
    while !*stopped.borrow() {
        let Ok(mut client) = pb::teleop_client::TeleopClient::connect(url.clone()).await else {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        };
        let first = pb::TeleopRequest {
            msg: Some(pb::teleop_request::Msg::Config(config.clone())),
        };
        // The request stream stays open and silent until the session ends.
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let _ = tx.send(first).await;
        let replies = client
            .stream(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await;
        let mut replies = match replies {
            Ok(r) => r.into_inner(),
            Err(_) => {
                counters.sessions_refused.fetch_add(1, Ordering::Relaxed);
                tokio::select! {
                    _ = stopped.changed() => return,
                    _ = tokio::time::sleep(Duration::from_millis(200)) => continue,
                }
            }
        };
        counters.sessions_started.fetch_add(1, Ordering::Relaxed);
        loop {
            tokio::select! {
                _ = stopped.changed() => return,
                m = replies.message() => match m {
                    Ok(Some(_)) => {}
                    // Ended (the server's idle timeout) or failed: open another.
                    Ok(None) | Err(_) => break,
                },
            }
        }
        drop(tx);
    }
}

/// Successes over all recorded requests of a run.
fn ok_and_total(r: &crate::RunResult) -> (u64, u64) {
    let ok = r.statuses.get("200").copied().unwrap_or(0);
    (ok, r.statuses.values().sum())
}

/// Rounds of (unloaded, loaded) closed-loop runs of `args.clients` clients; the JSON
/// report (each round, and the totals: success ratio per side, p99 ratio per round).
pub async fn run(
    cli: &crate::Cli,
    client: &reqwest::Client,
    frames: &Arc<Vec<crate::Frame>>,
    args: &AttackArgs,
) -> anyhow::Result<serde_json::Value> {
    crate::check_loopback(&args.teleop_url)?;
    if args.rounds == 0 || args.clients == 0 {
        anyhow::bail!("--rounds and --clients must be at least 1");
    }
    let http = reqwest::Url::parse(&cli.url)?
        .socket_addrs(|| None)?
        .into_iter()
        .next()
        .ok_or_else(|| anyhow::anyhow!("--url resolves to no address"))?;
    let mut rounds = Vec::new();
    let (mut unloaded_sum, mut loaded_sum) = ((0, 0), (0, 0));
    let mut ratios = Vec::new();
    for round in 1..=args.rounds {
        let unloaded = crate::closed(cli, client, frames, args.clients).await;
        let attack = Attack::start(args, http)?;
        // Let the uploaders take their connections and the sessions their slots.
        tokio::time::sleep(Duration::from_secs(1)).await;
        let loaded = crate::closed(cli, client, frames, args.clients).await;
        let counts = attack.stop().await;
        let (u, l) = (ok_and_total(&unloaded), ok_and_total(&loaded));
        unloaded_sum = (unloaded_sum.0 + u.0, unloaded_sum.1 + u.1);
        loaded_sum = (loaded_sum.0 + l.0, loaded_sum.1 + l.1);
        let ratio = loaded.ok_latency_ms.p99 / unloaded.ok_latency_ms.p99.max(1e-9);
        ratios.push(ratio);
        eprintln!(
            "round {round}: unloaded {}/{} ok, p99 {:.1} ms | loaded {}/{} ok, p99 {:.1} ms (×{ratio:.2}) | {counts:?}",
            u.0, u.1, unloaded.ok_latency_ms.p99, l.0, l.1, loaded.ok_latency_ms.p99
        );
        rounds.push(serde_json::json!({
            "round": round, "unloaded": unloaded, "loaded": loaded, "attack": counts,
            "p99_ratio": ratio,
        }));
    }
    ratios.sort_by(f64::total_cmp);
    let share = |(ok, total): (u64, u64)| ok as f64 / total.max(1) as f64;
    let summary = serde_json::json!({
        "unloaded_success": share(unloaded_sum),
        "loaded_success": share(loaded_sum),
        "unloaded_requests": unloaded_sum.1,
        "loaded_requests": loaded_sum.1,
        "p99_ratio_median": ratios[ratios.len() / 2],
        "p99_ratio_worst": ratios[ratios.len() - 1],
    });
    eprintln!("summary: {summary}");
    Ok(serde_json::json!({
        "label": cli.label, "url": cli.url, "mode": "hostile",
        "slow_uploaders": args.slow_uploaders, "trickle_ms": args.trickle_ms,
        "idle_sessions": args.idle_sessions, "clients": args.clients,
        "rounds": rounds, "summary": summary,
    }))
}
