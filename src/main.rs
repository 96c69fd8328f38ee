//! The `posebridge` binary. Subcommands: `serve` (REST, unary gRPC, the teleop stream),
//! `check-config`, `probe` (a container health check), `pose <image>`, `bench`,
//! `bench-robot`, `ik-eval` and `hand-eval` (the measurements behind docs/).

mod bench;
mod ik_eval;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use posebridge::config::{Config, LogFormat, ThreadPool};
use posebridge::engine::{Engine, MODEL_NAMES};
use posebridge::metrics::Metrics;
use posebridge::runtime::backend::{BackendKind, Precision};
use posebridge::runtime::session::ExecutionProvider;
use posebridge::vision::image::FrameFormat;

#[derive(Parser)]
#[command(
    name = "posebridge",
    version,
    about = "Camera frames in; body keypoints and robot commands out."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve REST, unary gRPC and the teleop stream.
    Serve(ServeArgs),
    /// Score hand retargeting on synthetic hands with known angles (docs/hands.md).
    HandEval {
        /// Hands per set.
        #[arg(long, default_value_t = 2000)]
        hands: usize,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Validate the configuration (file, flags, env) and print it as JSON, secrets redacted.
    CheckConfig {
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Exit 0 if `url` answers HTTP 200 within the timeout (a container HEALTHCHECK that
    /// needs no curl in the image).
    Probe {
        #[arg(long, default_value = "http://127.0.0.1:8080/readyz")]
        url: String,
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
    },
    /// Manage API keys (`keys create`).
    #[command(subcommand)]
    Keys(posebridge::auth::cli::KeysCommand),
    /// Print the keypoints of one image as JSON.
    Pose {
        image: PathBuf,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Time the pipeline against the bare ONNX sessions on the same frames.
    Bench(bench::BenchArgs),
    /// Time retargeting + governor per frame, in process, for each robot and mode.
    BenchRobot {
        /// Frames timed per robot and mode.
        #[arg(long, default_value_t = 20_000)]
        frames: usize,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Score the occlusion-fill methods on the IK hold-out sets (docs/ik.md).
    IkEval {
        /// Directories of hold-out sets, one per generator (every `*.json` in each): one
        /// table per directory.
        #[arg(default_values = ["tests/fixtures/ik", "tests/fixtures/ik2"])]
        sets: Vec<PathBuf>,
        /// Visibility below which a joint counts as occluded.
        #[arg(long, default_value_t = 0.5)]
        threshold: f32,
        /// Fit the served expected-error map on this set (`make ik-data` writes
        /// `.local/ik_calibration.json`) and print its knots, instead of the tables.
        #[arg(long)]
        calibrate: Option<PathBuf>,
        /// Only the left/right swap detector's confusion on each set (no networks): for
        /// choosing its margin on tuning data.
        #[arg(long)]
        sides_only: bool,
        /// Choose the expected error's out-of-distribution margin on tuning sets (the
        /// directories: the calibration slice and the second generator's tuning seed) and
        /// print the worst decile per fill (docs/ik.md).
        #[arg(long)]
        tune_margin: bool,
        #[command(flatten)]
        common: CommonArgs,
    },
}

/// Declares a flag struct whose every field overrides one config value, each written once:
/// the field, its type, where it goes in [`Config`], and its clap attributes.
macro_rules! overrides {
    (
        $(#[$smeta:meta])*
        struct $name:ident { $($extra:tt)* }
        $( $(#[$fmeta:meta])* $field:ident: $ty:ty => $($path:ident).+, )*
    ) => {
        $(#[$smeta])*
        pub struct $name {
            $($extra)*
            $( $(#[$fmeta])* $field: Option<$ty>, )*
        }

        impl $name {
            /// Writes every given flag into `c`.
            fn apply(&self, c: &mut Config) {
                $( if let Some(v) = &self.$field {
                    c.$($path).+ = v.clone().into();
                } )*
            }
        }
    };
}

overrides! {
    /// Settings every command shares. Each flag overrides the config file.
    #[derive(Args, Clone, Debug, Default)]
    struct CommonArgs {
        /// A TOML config file; defaults apply without one.
        #[arg(long, env = "POSEBRIDGE_CONFIG")]
        config: Option<PathBuf>,
    }
    /// Directory holding the ONNX models and manifest.json.
    #[arg(long, env = "POSEBRIDGE_MODELS_DIR")]
    models_dir: PathBuf => runtime.models_dir,
    /// Path of libonnxruntime.so.
    #[arg(long, env = "POSEBRIDGE_ORT_LIB")]
    ort_lib: PathBuf => runtime.ort_library,
    /// Inference runtime.
    #[arg(long, env = "POSEBRIDGE_BACKEND", value_enum)]
    backend: BackendKind => runtime.backend,
    /// Precision tier (the bf16 tiers need the openvino backend).
    #[arg(long, env = "POSEBRIDGE_PRECISION", value_enum)]
    precision: Precision => runtime.precision,
    /// Path of libopenvino_c.so.
    #[arg(long, env = "POSEBRIDGE_OPENVINO_LIB")]
    openvino_lib: PathBuf => runtime.openvino_library,
    /// OpenVINO's compiled-model cache directory.
    #[arg(long, env = "POSEBRIDGE_OPENVINO_CACHE_DIR")]
    openvino_cache_dir: PathBuf => runtime.openvino_cache_dir,
    /// Sessions (worker threads) per model.
    #[arg(long, env = "POSEBRIDGE_WORKERS")]
    workers: usize => runtime.workers,
    /// Intra-op threads (of the global pool, or per session).
    #[arg(long, env = "POSEBRIDGE_INTRA_THREADS")]
    intra_threads: usize => runtime.intra_threads,
    /// One intra-op pool for the process, or one per session.
    #[arg(long, env = "POSEBRIDGE_THREAD_POOL", value_enum)]
    thread_pool: ThreadPool => runtime.thread_pool,
    /// Whether idle intra-op threads spin.
    #[arg(long, env = "POSEBRIDGE_SPINNING")]
    spinning: bool => runtime.spinning,
    /// Niceness added to inference threads (0..=19).
    #[arg(long, env = "POSEBRIDGE_WORKER_NICE")]
    worker_nice: i32 => runtime.worker_nice,
    /// Intra-op threads of the teleop lane (0: streams share the REST pool).
    #[arg(long, env = "POSEBRIDGE_TELEOP_THREADS")]
    teleop_threads: usize => runtime.teleop_threads,
    /// Streams use the teleop lane while at most this many are open.
    #[arg(long, env = "POSEBRIDGE_TELEOP_LANE_STREAMS")]
    teleop_lane_streams: usize => runtime.teleop_lane_streams,
    /// Execution provider.
    #[arg(long, env = "POSEBRIDGE_EXECUTION_PROVIDER", value_enum)]
    execution_provider: ExecutionProvider => runtime.execution_provider,
    /// Largest batch one model run takes.
    #[arg(long, env = "POSEBRIDGE_MAX_BATCH")]
    max_batch: usize => batching.max_batch,
    /// How long the oldest queued item may wait for a batch to fill (0 = greedy).
    #[arg(long, env = "POSEBRIDGE_MAX_QUEUE_DELAY_MS")]
    max_queue_delay_ms: u64 => batching.max_queue_delay_ms,
    /// Items a model's queue holds before requests are refused.
    #[arg(long, env = "POSEBRIDGE_QUEUE_CAPACITY")]
    queue_capacity: usize => batching.queue_capacity,
    /// Log format.
    #[arg(long, env = "POSEBRIDGE_LOG_FORMAT", value_enum)]
    log_format: LogFormat => logging.format,
    /// Teleop replicas sharing the robots (the router's peer count; `check-config` reads it too).
    #[arg(long, env = "POSEBRIDGE_CLUSTER_REPLICAS")]
    cluster_replicas: u32 => cluster.replicas,
    /// This replica's ordinal, 0..replicas (the StatefulSet pod index).
    #[arg(long, env = "POSEBRIDGE_CLUSTER_ORDINAL")]
    cluster_ordinal: u32 => cluster.ordinal,
}

overrides! {
    #[derive(Args)]
    struct ServeArgs {
        #[command(flatten)]
        common: CommonArgs,
    }
    /// REST listen address.
    #[arg(long, env = "POSEBRIDGE_HTTP_ADDR")]
    http_addr: SocketAddr => server.http_addr,
    /// Unary gRPC listen address (default 127.0.0.1:50051).
    #[arg(long, env = "POSEBRIDGE_GRPC_ADDR")]
    grpc_addr: SocketAddr => server.grpc_addr,
    /// Teleop stream listen address (default 127.0.0.1:50052).
    #[arg(long, env = "POSEBRIDGE_TELEOP_ADDR")]
    teleop_addr: SocketAddr => server.teleop_addr,
}

impl CommonArgs {
    /// The file (or defaults), with every given flag applied, validated.
    pub fn config(&self) -> anyhow::Result<Config> {
        let mut c = match &self.config {
            Some(path) => Config::from_file(path)?,
            None => Config::default(),
        };
        self.apply(&mut c);
        c.validate()?;
        Ok(c)
    }
}

fn hand_eval(n: usize, common: &CommonArgs) -> anyhow::Result<()> {
    use posebridge::robot::hand::load_hands;
    use posebridge::robot::hand_eval::{evaluate, stream_time};
    let config = common.config()?;
    let hands = load_hands(&config.robots_dir().join("hands"))?;
    for hand in hands.values() {
        println!(
            "## {} ({} joints), {n} synthetic hands per set\n",
            hand.name,
            hand.model.dof()
        );
        println!("| landmark noise | method | joint angle error mean / p95 (°) | fingertip error mean / p95 (mm) | silhouette IoU | µs per frame |");
        println!("|---|---|---|---|---|---|");
        for noise in [0.0, 0.003] {
            for s in evaluate(&hand.model, n, 11, noise) {
                println!(
                    "| {:.0} mm | {} | {:.2} / {:.2} | {:.1} / {:.1} | {:.3} | {:.1} |",
                    noise * 1e3,
                    s.method,
                    s.angle_mean_deg,
                    s.angle_p95_deg,
                    s.tip_mean_mm,
                    s.tip_p95_mm,
                    s.silhouette_iou,
                    s.us_per_frame
                );
            }
        }
        println!(
            "\nThe optimiser on a stream (warm-started from the last frame): {:.1} µs per frame\n",
            stream_time(&hand.model, 5000)
        );
    }
    Ok(())
}

/// A plain HTTP/1.0 GET of `url` (http://host:port/path); Ok when the status is 200.
fn probe(url: &str, timeout: std::time::Duration) -> anyhow::Result<()> {
    use std::io::{Read, Write};
    let rest = url
        .strip_prefix("http://")
        .context("probe: only http:// URLs")?;
    let (host, path) = rest.split_once('/').unwrap_or((rest, ""));
    let addr = std::net::ToSocketAddrs::to_socket_addrs(host)?
        .next()
        .context("probe: no address")?;
    let mut stream = std::net::TcpStream::connect_timeout(&addr, timeout)?;
    stream.set_read_timeout(Some(timeout))?;
    stream.set_write_timeout(Some(timeout))?;
    write!(stream, "GET /{path} HTTP/1.0\r\nHost: {host}\r\n\r\n")?;
    let mut head = [0u8; 12];
    stream.read_exact(&mut head)?;
    let line = String::from_utf8_lossy(&head);
    anyhow::ensure!(line.ends_with(" 200"), "probe: {url} answered {line:?}");
    Ok(())
}

fn init_logging(config: &Config) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(&config.logging.filter));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match config.logging.format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

pub fn load_engine(config: &Config) -> anyhow::Result<(Arc<Engine>, Arc<Metrics>)> {
    let metrics = Arc::new(Metrics::new(&MODEL_NAMES));
    let engine = Engine::load(config, metrics.clone())?;
    Ok((Arc::new(engine), metrics))
}

async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
    tracing::info!("shutdown signal received; draining");
}

async fn serve(args: ServeArgs) -> anyhow::Result<()> {
    let mut config = args.common.config()?;
    args.apply(&mut config);
    // Again with the flags applied: e.g. a non-loopback address without keys is refused
    // here, before the models load.
    config.validate()?;
    init_logging(&config);
    tracing::info!(config = %serde_json::to_string(&config.redacted())?, "starting posebridge {}", env!("CARGO_PKG_VERSION"));
    let (engine, metrics) = load_engine(&config)?;
    let listeners = posebridge::server::Listeners::bind(&config)
        .await
        .context("binding the listeners (server.http_addr, grpc_addr, teleop_addr)")?;
    let (http, grpc, teleop) = listeners.addrs()?;
    tracing::info!(%http, %grpc, %teleop, "listening (REST, gRPC, teleop)");
    let warm = engine.clone();
    tokio::spawn(async move {
        let started = std::time::Instant::now();
        match warm.warm_up().await {
            Ok(()) => tracing::info!(
                ms = started.elapsed().as_millis() as u64,
                "models warm; ready"
            ),
            Err(e) => tracing::error!(error = %e, "warm-up failed; staying not ready"),
        }
    });
    let shutdown = tokio_util::sync::CancellationToken::new();
    let signal = shutdown.clone();
    tokio::spawn(async move {
        shutdown_signal().await;
        signal.cancel();
    });
    posebridge::server::serve(engine, metrics, listeners, shutdown).await?;
    tracing::info!("stopped");
    Ok(())
}

async fn pose(image: PathBuf, common: CommonArgs) -> anyhow::Result<()> {
    let config = common.config()?;
    init_logging(&config);
    let bytes = std::fs::read(&image).with_context(|| format!("reading {}", image.display()))?;
    let format = match image
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => FrameFormat::Png,
        Some("jpg" | "jpeg") => FrameFormat::Jpeg,
        _ => anyhow::bail!("{}: expected a .jpg, .jpeg or .png file", image.display()),
    };
    let (engine, _) = load_engine(&config)?;
    engine.warm_up().await?;
    let analysis = engine
        .analyze_frame(&engine.admit()?, bytes.into(), format, &Default::default())
        .await?;
    println!("{}", serde_json::to_string_pretty(&analysis)?);
    Ok(())
}

fn bench_robot(frames: usize, common: &CommonArgs) -> anyhow::Result<()> {
    let config = common.config()?;
    let registry = posebridge::robot::registry::RobotRegistry::load(&config.robots_dir())?;
    print!("{}", posebridge::robot::bench::report(&registry, frames));
    Ok(())
}

fn main() {
    posebridge::vision::budget::tune_c_allocator();
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("posebridge: cannot start the async runtime: {e}");
            std::process::exit(1);
        }
    };
    let result = runtime.block_on(async move {
        match cli.command {
            Command::Serve(args) => serve(args).await,
            Command::Pose { image, common } => pose(image, common).await,
            Command::Bench(args) => bench::run(args).await,
            Command::IkEval {
                sets,
                threshold,
                calibrate,
                sides_only,
                tune_margin,
                common,
            } => common.config().and_then(|config| {
                let task = match (sides_only, tune_margin, calibrate.is_some()) {
                    (true, _, _) => ik_eval::Task::SidesOnly,
                    (false, true, _) => ik_eval::Task::TuneMargin,
                    (false, false, true) => ik_eval::Task::Calibrate,
                    (false, false, false) => ik_eval::Task::Tables,
                };
                ik_eval::run(&sets, threshold, calibrate.as_deref(), task, &config)
            }),
            Command::BenchRobot { frames, common } => bench_robot(frames, &common),
            Command::HandEval { hands, common } => hand_eval(hands, &common),
            Command::CheckConfig { common } => common.config().and_then(|c| {
                println!("{}", serde_json::to_string_pretty(&c.redacted())?);
                Ok(())
            }),
            Command::Keys(keys) => keys.run().map_err(anyhow::Error::from),
            Command::Probe { url, timeout_ms } => {
                probe(&url, std::time::Duration::from_millis(timeout_ms))
            }
        }
    });
    if let Err(e) = result {
        // One clear line, never a panic, e.g. when ONNX Runtime or a model is missing.
        eprintln!("posebridge: {e:#}");
        std::process::exit(1);
    }
}
