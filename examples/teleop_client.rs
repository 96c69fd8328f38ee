//! A robot-controller client for the teleop stream: streams a folder of frames (or
//! generated ones: a fixture panned across the view) at a fixed rate on one or more
//! streams, and prints each command and its latency, then p50/p99 per stream. It plays
//! the robot's controller too: a simulated robot that starts at home (from ListRobots)
//! and executes every command at its `execute_at_us`, reporting that as its measured
//! state. Each stream drives its own robot (`robot_id` `<robot>-<k>`).
//!
//! ```sh
//! cargo run --release --example teleop_client -- --addr http://127.0.0.1:50052 --robot so101
//! cargo run --release --example teleop_client -- --frames my_frames/ --fps 30 --streams 4 --quiet
//! # over TLS with a key (docs/security.md):
//! cargo run --release --example teleop_client -- --addr https://localhost:50052 \
//!     --ca deploy/local/ca.crt --token "$TOKEN"
//! ```

// A client tool, not the server: a broken invariant may end the tool with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Parser;
use pb::teleop_client::TeleopClient;
use pb::teleop_reply::Msg as Reply;
use pb::teleop_request::Msg;
use posebridge::api::grpc::pb;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;

#[derive(Parser, Debug, Clone)]
struct Args {
    /// The teleop endpoint.
    #[arg(long, default_value = "http://127.0.0.1:50052")]
    addr: String,
    /// The unary endpoint (ListRobots: the robot's home, where the simulated robot starts).
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    inference: String,
    #[arg(long, default_value = "so101")]
    robot: String,
    /// A folder of JPEG/PNG frames, sent in name order (looped); generated frames if unset.
    #[arg(long)]
    frames: Option<PathBuf>,
    /// Frames per second per stream.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Seconds to stream.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Concurrent streams (one robot each).
    #[arg(long, default_value_t = 1)]
    streams: usize,
    /// Run the detectors on every frame instead of tracking.
    #[arg(long)]
    detect_every_frame: bool,
    /// Also command this robot hand (e.g. hand12) from the operator's right hand.
    #[arg(long, default_value = "")]
    hand_robot: String,
    /// Send generated frames as raw RGB instead of JPEG.
    #[arg(long)]
    raw: bool,
    /// Print only the summary.
    #[arg(long)]
    quiet: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Write the frames it would send (encoded, in order) into this folder and exit, so
    /// that another tool (`make bench-compare`: MediaPipe's tracking mode) runs the same
    /// sequence.
    #[arg(long)]
    save_frames: Option<PathBuf>,
    /// A PEM CA to verify the server with (TLS; use an https:// address).
    #[arg(long)]
    ca: Option<PathBuf>,
    /// An API key token with `teleop:ROBOT` (sent as `authorization: Bearer`).
    #[arg(long, env = "POSEBRIDGE_TOKEN")]
    token: Option<String>,
}

/// Generated frames: the fixture panned left and right across a wider view.
fn generated(raw: bool) -> anyhow::Result<Vec<pb::Image>> {
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/pose/astronaut.png"
    );
    let src = image::open(fixture)?.to_rgb8();
    let (w, h) = (src.width() + 128, src.height());
    let mut frames = Vec::new();
    for i in 0..64u32 {
        let phase = (i as f64 / 64.0 * std::f64::consts::TAU).sin();
        let dx = (64.0 + 60.0 * phase) as u32;
        let mut canvas = image::RgbImage::from_pixel(w, h, image::Rgb([96, 96, 96]));
        image::imageops::overlay(&mut canvas, &src, dx as i64, 0);
        // JPEG, as a camera would send; `--raw` sends the pixels instead.
        let data = if raw {
            pb::image::Data::Raw(pb::RawImage {
                width: w,
                height: h,
                rgb: canvas.into_raw(),
            })
        } else {
            let mut jpeg = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 90)
                .encode_image(&canvas)?;
            pb::image::Data::Encoded(jpeg)
        };
        frames.push(pb::Image { data: Some(data) });
    }
    Ok(frames)
}

fn folder(dir: &PathBuf) -> anyhow::Result<Vec<pb::Image>> {
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            matches!(
                p.extension()
                    .and_then(|e| e.to_str())
                    .map(str::to_ascii_lowercase)
                    .as_deref(),
                Some("jpg" | "jpeg" | "png")
            )
        })
        .collect();
    paths.sort();
    anyhow::ensure!(
        !paths.is_empty(),
        "no JPEG or PNG files in {}",
        dir.display()
    );
    paths
        .iter()
        .map(|p| {
            Ok(pb::Image {
                data: Some(pb::image::Data::Encoded(std::fs::read(p)?)),
            })
        })
        .collect()
}

/// Per-stream results.
#[derive(Debug, serde::Serialize)]
struct StreamSummary {
    stream: usize,
    sent: usize,
    commands: usize,
    dropped: u64,
    tracked: usize,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    /// The server's own receipt → send time.
    server_p50_ms: f64,
    server_p99_ms: f64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[k]
}

async fn run_stream(k: usize, args: Args, frames: Vec<pb::Image>) -> anyhow::Result<StreamSummary> {
    let mut endpoint = tonic::transport::Endpoint::from_shared(args.addr.clone())?;
    if let Some(ca) = &args.ca {
        let ca = tonic::transport::Certificate::from_pem(std::fs::read(ca)?);
        endpoint =
            endpoint.tls_config(tonic::transport::ClientTlsConfig::new().ca_certificate(ca))?;
    }
    let mut client = TeleopClient::new(endpoint.connect().await?)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let mut unary = pb::inference_client::InferenceClient::connect(args.inference.clone()).await?;
    let robots = unary
        .list_robots(pb::ListRobotsRequest {})
        .await?
        .into_inner();
    let robot = robots
        .robots
        .iter()
        .find(|r| r.name == args.robot)
        .ok_or_else(|| anyhow::anyhow!("no robot {} on the server", args.robot))?;
    let home = pb::RobotState {
        positions: robot.joints.iter().map(|j| j.home).collect(),
        velocities: vec![0.0; robot.joints.len()],
        time_us: 0,
    };
    let robot_id = format!("{}-{k}", args.robot);
    let (tx, rx) = mpsc::channel(8);
    tx.send(pb::TeleopRequest {
        msg: Some(Msg::Config(pb::SessionConfig {
            robot: args.robot.clone(),
            robot_id: robot_id.clone(),
            robot_state: Some(home),
            client_id: format!("teleop_client/{k}"),
            detect_every_frame: args.detect_every_frame,
            hand_robot: args.hand_robot.clone(),
            ..Default::default()
        })),
    })
    .await?;
    let mut request = tonic::Request::new(ReceiverStream::new(rx));
    // The router in front of several replicas hashes on it (docs/scaling.md); the server
    // checks it names the SessionConfig's robot_id.
    request
        .metadata_mut()
        .insert(posebridge::api::ROBOT_ID_HEADER, robot_id.parse()?);
    if let Some(token) = &args.token {
        request
            .metadata_mut()
            .insert("authorization", format!("Bearer {token}").parse()?);
    }
    let mut replies = client.stream(request).await?.into_inner();
    let epoch = Instant::now();
    let n = (args.seconds * args.fps).round() as usize;
    let period = Duration::from_secs_f64(1.0 / args.fps);
    let controller = tx.clone();
    let sender = tokio::spawn(async move {
        let mut ticks = tokio::time::interval(period);
        for i in 0..n {
            ticks.tick().await;
            let capture = epoch.elapsed().as_micros() as u64 + 1;
            let image = frames[i % frames.len()].clone();
            let m = pb::TeleopRequest {
                msg: Some(Msg::Frame(pb::FrameInput {
                    image: Some(image),
                    capture_time_us: capture,
                })),
            };
            if tx.send(m).await.is_err() {
                break;
            }
        }
        // Let the last commands come back before closing our side.
        tokio::time::sleep(Duration::from_millis(500)).await;
        drop(tx);
    });
    let mut latencies = Vec::new();
    let mut server = Vec::new();
    let (mut tracked, mut dropped) = (0, 0);
    while let Some(reply) = replies.message().await? {
        // The simulated robot executes every command exactly, at its execution time, and
        // reports that state (best effort: a full channel skips a report).
        if let Some(Reply::Command(c)) = &reply.msg {
            let _ = controller.try_send(pb::TeleopRequest {
                msg: Some(Msg::State(pb::RobotState {
                    positions: c.positions.clone(),
                    velocities: c.velocities.clone(),
                    time_us: c.execute_at_us,
                })),
            });
        }
        match reply.msg {
            Some(Reply::Command(c)) if c.capture_time_us > 0 => {
                let now = epoch.elapsed().as_micros() as u64;
                let ms = (now - c.capture_time_us) as f64 / 1e3;
                latencies.push(ms);
                server.push(c.latency.map_or(f64::NAN, |l| l.total));
                tracked += (c.tracked || c.hand_tracked) as usize;
                dropped = c.dropped_inputs;
                if !args.quiet {
                    let l = c.latency.unwrap_or_default();
                    println!(
                        "stream {k} seq {:>4} {:>7.2} ms (server {:>6.2}: detect {:>5.2}, landmarks {:>5.2}, ik {:>4.2}) tracked={} status={:?} q={:?}",
                        c.seq,
                        ms,
                        l.total,
                        l.detect,
                        l.landmarks,
                        l.ik,
                        c.tracked,
                        c.status,
                        c.positions.iter().map(|q| (q * 1000.0).round() / 1000.0).collect::<Vec<_>>()
                    );
                }
            }
            Some(Reply::Event(e)) if !args.quiet => {
                println!("stream {k} event {:?} {}", e.kind(), e.detail)
            }
            _ => {}
        }
        if sender.is_finished() {
            break;
        }
    }
    let commands = latencies.len();
    latencies.sort_by(f64::total_cmp);
    server.sort_by(f64::total_cmp);
    Ok(StreamSummary {
        stream: k,
        sent: n,
        commands,
        dropped,
        tracked,
        p50_ms: percentile(&latencies, 0.5),
        p99_ms: percentile(&latencies, 0.99),
        max_ms: latencies.last().copied().unwrap_or(f64::NAN),
        server_p50_ms: percentile(&server, 0.5),
        server_p99_ms: percentile(&server, 0.99),
    })
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let frames = match &args.frames {
        Some(dir) => folder(dir)?,
        None => generated(args.raw)?,
    };
    if let Some(dir) = &args.save_frames {
        std::fs::create_dir_all(dir)?;
        for (i, f) in frames.iter().enumerate() {
            let Some(pb::image::Data::Encoded(bytes)) = &f.data else {
                anyhow::bail!("--save-frames writes encoded frames; drop --raw");
            };
            std::fs::write(dir.join(format!("frame_{i:03}.jpg")), bytes)?;
        }
        return Ok(());
    }
    let runs = (0..args.streams).map(|k| tokio::spawn(run_stream(k, args.clone(), frames.clone())));
    let mut summaries = Vec::new();
    for r in futures::future::join_all(runs).await {
        summaries.push(r??);
    }
    if args.json {
        println!("{}", serde_json::to_string(&summaries)?);
    } else {
        println!("| stream | sent | commands | dropped | tracked | p50 ms | p99 ms | max ms | server p50 / p99 ms |");
        println!("|---|---|---|---|---|---|---|---|---|");
        for s in &summaries {
            println!(
                "| {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} |",
                s.stream,
                s.sent,
                s.commands,
                s.dropped,
                s.tracked,
                s.p50_ms,
                s.p99_ms,
                s.max_ms,
                s.server_p50_ms,
                s.server_p99_ms
            );
        }
    }
    Ok(())
}
