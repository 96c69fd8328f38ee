//! posebridge-loadtest: drives `POST /v1/frames` on a posebridge server on this machine.
//!
//! - `closed`: a concurrency sweep; each of N callers sends its next request when the
//!   previous one answers.
//! - `open`: a fixed arrival rate; latency is measured from each request's scheduled send
//!   time, so a slow server cannot hide queueing (no coordinated omission).
//! - `hostile`: closed-loop clients in alternating rounds without and with slow
//!   uploaders and idle teleop sessions (`hostile.rs`), success ratio and p99 side by side.
//!
//! Every run is bounded by `--duration` and `--max-requests`, and only loopback targets
//! are accepted. Results: HDR percentiles (p50/p90/p99/p99.9) of successful requests, of
//! rejections (429) separately, and of the server's own queue and compute time read from
//! its `Server-Timing` header; errors counted by status; JSON to stdout or `--out`, and an
//! SVG of throughput against p99 latency for sweeps (`--svg`). `--endpoint keypoints`
//! drives `POST /v1/keypoints` instead, with bodies whose elbow the server must fill.

// A client tool, not the server: a broken invariant may end the tool with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::net::{IpAddr, ToSocketAddrs};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

mod hostile;
mod svg;

use anyhow::{bail, Context};
use clap::{Parser, Subcommand};
use hdrhistogram::Histogram;
use serde::Serialize;
use tokio::sync::Mutex;

#[derive(Parser)]
#[command(about = "Load generator for posebridge (loopback targets only).")]
struct Cli {
    /// Server base URL; must resolve to a loopback address.
    #[arg(long, default_value = "http://127.0.0.1:8080")]
    url: String,
    /// A folder of .jpg/.png frames, sent round-robin.
    #[arg(long, default_value = "tests/fixtures/pose")]
    frames: PathBuf,
    /// Seconds each run (each concurrency or rate) lasts.
    #[arg(long, default_value_t = 10.0)]
    duration: f64,
    /// Requests per run at most.
    #[arg(long, default_value_t = 100_000)]
    max_requests: u64,
    /// Seconds of unrecorded warm-up before each run.
    #[arg(long, default_value_t = 1.0)]
    warmup: f64,
    /// Write the JSON results here instead of stdout.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write an SVG of throughput against p99 latency here.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// A label stored with the results (e.g. the server configuration).
    #[arg(long, default_value = "")]
    label: String,
    /// What to drive: `frames` (images from --frames) or `keypoints` (3D keypoints with an
    /// occluded elbow, filled by the server).
    #[arg(long, value_enum, default_value_t = Endpoint::Frames)]
    endpoint: Endpoint,
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Endpoint {
    Frames,
    Keypoints,
}

impl Endpoint {
    fn path(self) -> &'static str {
        match self {
            Endpoint::Frames => "/v1/frames",
            Endpoint::Keypoints => "/v1/keypoints",
        }
    }
}

/// Keypoints bodies: a torso and a left arm whose elbow is occluded, at a few poses.
fn keypoint_bodies() -> Vec<Frame> {
    (0..8)
        .map(|i| {
            let t = i as f32 * 0.05;
            let body = serde_json::json!({"keypoints": [
                {"name": "left_shoulder", "x": 0.2, "y": -0.5, "z": 0.0},
                {"name": "right_shoulder", "x": -0.2, "y": -0.5, "z": 0.0},
                {"name": "left_hip", "x": 0.1, "y": 0.0, "z": 0.0},
                {"name": "right_hip", "x": -0.1, "y": 0.0, "z": 0.0},
                {"name": "left_elbow", "x": 0.22 + t, "y": -0.25, "z": -0.05, "visibility": 0.1},
                {"name": "left_wrist", "x": 0.3 + t, "y": -0.02, "z": -0.15 - t, "visibility": 0.95},
            ]});
            Frame { bytes: body.to_string().into_bytes(), media_type: "application/json" }
        })
        .collect()
}

#[derive(Subcommand, Clone)]
enum Mode {
    /// Closed loop: a sweep over concurrency levels.
    Closed {
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
        concurrency: Vec<usize>,
    },
    /// Open loop: fixed arrival rates (requests per second).
    Open {
        #[arg(long, value_delimiter = ',')]
        rate: Vec<f64>,
        /// Requests in flight at most; beyond it arrivals are counted as `client_dropped`.
        #[arg(long, default_value_t = 2048)]
        max_in_flight: usize,
    },
    /// Legitimate closed-loop clients with and without slow uploaders and idle teleop
    /// sessions, in alternating rounds (`hostile.rs`).
    Hostile(hostile::AttackArgs),
}

struct Frame {
    bytes: Vec<u8>,
    media_type: &'static str,
}

/// Percentiles in milliseconds.
#[derive(Serialize, Default)]
struct Percentiles {
    count: u64,
    mean: f64,
    p50: f64,
    p90: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

impl From<&Histogram<u64>> for Percentiles {
    fn from(h: &Histogram<u64>) -> Self {
        let ms = |us: u64| us as f64 / 1e3;
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            mean: h.mean() / 1e3,
            p50: ms(h.value_at_quantile(0.5)),
            p90: ms(h.value_at_quantile(0.9)),
            p99: ms(h.value_at_quantile(0.99)),
            p999: ms(h.value_at_quantile(0.999)),
            max: ms(h.max()),
        }
    }
}

#[derive(Serialize)]
struct RunResult {
    mode: &'static str,
    concurrency: Option<usize>,
    rate: Option<f64>,
    seconds: f64,
    /// Successful responses per second.
    throughput: f64,
    statuses: BTreeMap<String, u64>,
    ok_latency_ms: Percentiles,
    rejected_latency_ms: Percentiles,
    server_queue_ms: Percentiles,
    server_compute_ms: Percentiles,
}

#[derive(Default)]
struct Recorder {
    ok: Option<Histogram<u64>>,
    rejected: Option<Histogram<u64>>,
    queue: Option<Histogram<u64>>,
    compute: Option<Histogram<u64>>,
    statuses: BTreeMap<String, u64>,
}

fn histogram() -> Histogram<u64> {
    // 1 µs to 100 s, 3 significant digits.
    Histogram::new_with_bounds(1, 100_000_000, 3).expect("valid bounds")
}

impl Recorder {
    fn new() -> Self {
        Self {
            ok: Some(histogram()),
            rejected: Some(histogram()),
            queue: Some(histogram()),
            compute: Some(histogram()),
            statuses: BTreeMap::new(),
        }
    }

    fn record(&mut self, outcome: &Outcome) {
        *self.statuses.entry(outcome.status.clone()).or_default() += 1;
        let us = outcome.latency.as_micros().clamp(1, 100_000_000) as u64;
        let hist = match outcome.status.as_str() {
            "200" => self.ok.as_mut(),
            "429" => self.rejected.as_mut(),
            _ => None,
        };
        if let Some(h) = hist {
            h.saturating_record(us);
        }
        if let Some((queue, total)) = outcome.server_timing {
            let q = (queue * 1e3).max(1.0) as u64;
            let c = ((total - queue) * 1e3).max(1.0) as u64;
            self.queue.as_mut().expect("histogram").saturating_record(q);
            self.compute
                .as_mut()
                .expect("histogram")
                .saturating_record(c);
        }
    }
}

struct Outcome {
    status: String,
    latency: Duration,
    /// (queue ms, total ms) from `Server-Timing`.
    server_timing: Option<(f64, f64)>,
}

/// Reads `queue;dur=…` and `total;dur=…` from a `Server-Timing` header.
fn parse_server_timing(value: &str) -> Option<(f64, f64)> {
    let mut queue = None;
    let mut total = None;
    for metric in value.split(',') {
        let mut parts = metric.trim().split(';');
        let name = parts.next()?.trim();
        let dur = parts.find_map(|p| {
            p.trim()
                .strip_prefix("dur=")
                .and_then(|d| d.parse::<f64>().ok())
        });
        match name {
            "queue" => queue = dur,
            "total" => total = dur,
            _ => {}
        }
    }
    Some((queue?, total?))
}

async fn send(client: &reqwest::Client, url: &str, frame: &Frame, scheduled: Instant) -> Outcome {
    let result = client
        .post(url)
        .header("content-type", frame.media_type)
        .body(frame.bytes.clone())
        .send()
        .await;
    match result {
        Ok(response) => {
            let status = response.status().as_u16().to_string();
            let timing = response
                .headers()
                .get("server-timing")
                .and_then(|v| v.to_str().ok())
                .and_then(parse_server_timing);
            // Read the body so the latency covers the whole response.
            let _ = response.bytes().await;
            Outcome {
                status,
                latency: scheduled.elapsed(),
                server_timing: timing,
            }
        }
        Err(e) => {
            let status = if e.is_timeout() {
                "timeout"
            } else if e.is_connect() {
                "connect_error"
            } else {
                "io_error"
            };
            Outcome {
                status: status.to_string(),
                latency: scheduled.elapsed(),
                server_timing: None,
            }
        }
    }
}

/// Takes one request from the run's budget; false once it is spent (never wraps).
fn take_one(budget: &std::sync::atomic::AtomicU64) -> bool {
    use std::sync::atomic::Ordering::Relaxed;
    budget
        .fetch_update(Relaxed, Relaxed, |b| b.checked_sub(1))
        .is_ok()
}

fn check_loopback(url: &str) -> anyhow::Result<()> {
    let rest = url
        .strip_prefix("http://")
        .context("only http:// URLs are supported")?;
    let authority = rest.split('/').next().unwrap_or("");
    let with_port = if authority
        .rsplit_once(':')
        .is_some_and(|(_, p)| p.parse::<u16>().is_ok())
    {
        authority.to_string()
    } else {
        format!("{authority}:80")
    };
    let addrs: Vec<_> = with_port
        .to_socket_addrs()
        .with_context(|| format!("resolving {authority}"))?
        .collect();
    if addrs.is_empty() || !addrs.iter().all(|a| is_loopback(a.ip())) {
        bail!(
            "{authority} is not a loopback address; this load generator only targets this machine"
        );
    }
    Ok(())
}

fn is_loopback(ip: IpAddr) -> bool {
    ip.is_loopback()
}

fn load_frames(dir: &PathBuf) -> anyhow::Result<Vec<Frame>> {
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    paths.sort();
    let mut frames = Vec::new();
    for path in paths {
        let media_type = match path.extension().and_then(|e| e.to_str()) {
            Some("png") => "image/png",
            Some("jpg" | "jpeg") => "image/jpeg",
            _ => continue,
        };
        frames.push(Frame {
            bytes: std::fs::read(&path)?,
            media_type,
        });
    }
    if frames.is_empty() {
        bail!("no .jpg or .png frames in {}", dir.display());
    }
    Ok(frames)
}

async fn closed(
    cli: &Cli,
    client: &reqwest::Client,
    frames: &Arc<Vec<Frame>>,
    concurrency: usize,
) -> RunResult {
    let url = format!("{}{}", cli.url, cli.endpoint.path());
    let recorder = Arc::new(Mutex::new(Recorder::new()));
    let warm_until = Instant::now() + Duration::from_secs_f64(cli.warmup);
    let start = warm_until;
    let end = start + Duration::from_secs_f64(cli.duration);
    let budget = Arc::new(std::sync::atomic::AtomicU64::new(cli.max_requests));
    let tasks: Vec<_> = (0..concurrency)
        .map(|i| {
            let (client, frames, url, recorder, budget) = (
                client.clone(),
                frames.clone(),
                url.clone(),
                recorder.clone(),
                budget.clone(),
            );
            tokio::spawn(async move {
                let mut n = i;
                loop {
                    let now = Instant::now();
                    if now >= end {
                        break;
                    }
                    let recording = now >= start;
                    if recording && !take_one(&budget) {
                        break;
                    }
                    let outcome = send(&client, &url, &frames[n % frames.len()], now).await;
                    n += concurrency;
                    if recording {
                        recorder.lock().await.record(&outcome);
                    }
                }
            })
        })
        .collect();
    for t in tasks {
        let _ = t.await;
    }
    let seconds = Instant::now()
        .saturating_duration_since(start)
        .as_secs_f64()
        .min(cli.duration)
        .max(1e-9);
    let r = Arc::try_unwrap(recorder)
        .ok()
        .expect("tasks done")
        .into_inner();
    result("closed", Some(concurrency), None, seconds, r)
}

async fn open(
    cli: &Cli,
    client: &reqwest::Client,
    frames: &Arc<Vec<Frame>>,
    rate: f64,
    max_in_flight: usize,
) -> anyhow::Result<RunResult> {
    if !(rate > 0.0 && rate <= 100_000.0) {
        bail!("--rate must be in (0, 100000]");
    }
    let url = format!("{}{}", cli.url, cli.endpoint.path());
    let recorder = Arc::new(Mutex::new(Recorder::new()));
    let interval = Duration::from_secs_f64(1.0 / rate);
    let start = Instant::now();
    let total = ((cli.duration * rate) as u64).min(cli.max_requests);
    let in_flight = Arc::new(tokio::sync::Semaphore::new(max_in_flight));
    let mut handles = Vec::new();
    for i in 0..total {
        let scheduled = start + interval.mul_f64(i as f64);
        tokio::time::sleep_until(scheduled.into()).await;
        let Ok(permit) = in_flight.clone().try_acquire_owned() else {
            *recorder
                .lock()
                .await
                .statuses
                .entry("client_dropped".into())
                .or_default() += 1;
            continue;
        };
        let (client, frames, url, recorder) = (
            client.clone(),
            frames.clone(),
            url.clone(),
            recorder.clone(),
        );
        handles.push(tokio::spawn(async move {
            let outcome = send(&client, &url, &frames[i as usize % frames.len()], scheduled).await;
            recorder.lock().await.record(&outcome);
            drop(permit);
        }));
    }
    for h in handles {
        let _ = h.await;
    }
    let seconds = start.elapsed().as_secs_f64();
    let r = Arc::try_unwrap(recorder)
        .ok()
        .expect("tasks done")
        .into_inner();
    Ok(result("open", None, Some(rate), seconds, r))
}

fn result(
    mode: &'static str,
    concurrency: Option<usize>,
    rate: Option<f64>,
    seconds: f64,
    r: Recorder,
) -> RunResult {
    let ok = r.ok.expect("histogram");
    RunResult {
        mode,
        concurrency,
        rate,
        seconds,
        throughput: ok.len() as f64 / seconds,
        statuses: r.statuses,
        ok_latency_ms: (&ok).into(),
        rejected_latency_ms: r.rejected.as_ref().expect("histogram").into(),
        server_queue_ms: r.queue.as_ref().expect("histogram").into(),
        server_compute_ms: r.compute.as_ref().expect("histogram").into(),
    }
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    check_loopback(&cli.url)?;
    if !(cli.duration > 0.0 && cli.duration <= 600.0) {
        bail!("--duration must be in (0, 600] seconds");
    }
    let frames = Arc::new(match cli.endpoint {
        Endpoint::Frames => load_frames(&cli.frames)?,
        Endpoint::Keypoints => keypoint_bodies(),
    });
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(30))
        .pool_max_idle_per_host(4096)
        .build()?;
    let mut runs = Vec::new();
    match cli.mode.clone() {
        Mode::Hostile(attack) => {
            let report = hostile::run(&cli, &client, &frames, &attack).await?;
            return write_json(&cli, &report);
        }
        Mode::Closed { concurrency } => {
            for c in concurrency {
                if c == 0 || c > 4096 {
                    bail!("concurrency must be 1..=4096");
                }
                let r = closed(&cli, &client, &frames, c).await;
                eprintln!(
                    "closed c={c}: {:.1} ok/s, p50 {:.1} ms, p99 {:.1} ms, statuses {:?}",
                    r.throughput, r.ok_latency_ms.p50, r.ok_latency_ms.p99, r.statuses
                );
                runs.push(r);
            }
        }
        Mode::Open {
            rate,
            max_in_flight,
        } => {
            for q in rate {
                let r = open(&cli, &client, &frames, q, max_in_flight).await?;
                eprintln!(
                    "open {q}/s: {:.1} ok/s, ok p99 {:.1} ms, 429 p99 {:.2} ms, statuses {:?}",
                    r.throughput, r.ok_latency_ms.p99, r.rejected_latency_ms.p99, r.statuses
                );
                runs.push(r);
            }
        }
    }
    write_json(
        &cli,
        &serde_json::json!({ "label": cli.label, "url": cli.url, "runs": runs }),
    )?;
    if let Some(path) = &cli.svg {
        std::fs::write(path, svg::svg(&runs, &cli.label))?;
    }
    Ok(())
}

/// The results as JSON, to `--out` or stdout.
fn write_json(cli: &Cli, value: &serde_json::Value) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    match &cli.out {
        Some(path) => std::fs::write(path, json + "\n")?,
        None => println!("{json}"),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_timing_is_parsed() {
        let v =
            "decode;dur=2.5, detect;dur=7.0, landmarks;dur=13.1, queue;dur=0.25, total;dur=23.0";
        assert_eq!(parse_server_timing(v), Some((0.25, 23.0)));
        assert_eq!(parse_server_timing("total;dur=1"), None);
    }

    #[test]
    fn the_request_budget_stops_at_zero() {
        let budget = std::sync::atomic::AtomicU64::new(2);
        assert!(take_one(&budget) && take_one(&budget));
        assert!(
            !take_one(&budget) && !take_one(&budget),
            "no wrap-around past zero"
        );
    }

    #[test]
    fn only_loopback_targets() {
        assert!(check_loopback("http://127.0.0.1:8080").is_ok());
        assert!(check_loopback("http://localhost:8080/x").is_ok());
        assert!(check_loopback("http://[::1]:8080").is_ok());
        assert!(check_loopback("http://10.0.0.1:8080").is_err());
        assert!(check_loopback("https://127.0.0.1").is_err());
    }
}
