//! `posebridge bench`: the in-process pipeline against the bare ONNX sessions on the same
//! frames, in one run. Each round times, per frame, the bare detector, the bare landmark
//! model and then the whole pipeline (decode → detect → landmarks → JSON-ready result), so
//! that noise on this shared machine falls on both sides alike. Then the same is done
//! for throughput: `--concurrency` callers on the pipeline against as many threads
//! driving their own bare sessions. With `--matrix`, every backend × precision tier
//! follows on the same frames ([`matrix`]).

mod dct;
mod matrix;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::Args;
use posebridge::engine::{runtime_options, POSE_DETECTOR, POSE_LANDMARKS};
use posebridge::pose::detector::pose_detector;
use posebridge::pose::landmarks;
use posebridge::pose::pipeline::{DETECTOR_OUTPUTS, LANDMARK_OUTPUTS};
use posebridge::runtime::backend::{ModelRole, Runtime, Session};
use posebridge::runtime::manifest::Manifest;
use posebridge::vision::image::{decode, FrameFormat};

use crate::CommonArgs;

/// Loads one model with the bench's runtime and session options.
type LoadModel<'a> =
    &'a dyn Fn(&str, &[&str], ModelRole) -> Result<Session, posebridge::runtime::RuntimeError>;

#[derive(Args)]
pub struct BenchArgs {
    /// A folder of .png/.jpg frames (frames where nobody is found are skipped).
    #[arg(long, default_value = "tests/fixtures/pose")]
    frames: PathBuf,
    /// Passes over all frames for the latency comparison.
    #[arg(long, default_value_t = 20)]
    rounds: usize,
    /// Concurrent callers for the throughput comparison (0 skips it).
    #[arg(long, default_value_t = 2)]
    concurrency: usize,
    /// Seconds each throughput side runs.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
    /// Then every backend × precision tier side by side (needs OpenVINO: make setup).
    #[arg(long)]
    matrix: bool,
    /// Only measure DCT-scaled JPEG decoding against the full decode on enlarged copies
    /// of the frames, scaling the long side down to no less than this (the faster tiers
    /// use 640) ([`dct`]).
    #[arg(long)]
    dct: Option<u32>,
    #[command(flatten)]
    common: CommonArgs,
}

/// One bench frame: its bytes and the two models' inputs for it.
pub(crate) struct Frame {
    name: String,
    bytes: bytes::Bytes,
    format: FrameFormat,
    detector_input: Vec<f32>,
    landmark_input: Vec<f32>,
}

#[derive(Default)]
struct Sums {
    bare_detect: Duration,
    bare_landmarks: Duration,
    decode: f64,
    detect: f64,
    landmarks: f64,
    queue: f64,
    total: f64,
    n: usize,
}

pub(crate) fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub async fn run(args: BenchArgs) -> anyhow::Result<()> {
    let mut config = args.common.config()?;
    // Latency is compared one frame at a time: one session per model on each side.
    config.runtime.workers = 1;
    let (engine, _) = crate::load_engine(&config)?;
    engine.warm_up().await?;
    let options = runtime_options(&config);
    let runtime = Runtime::init(&options)?;
    let dir = config.models_dir();
    let manifest = Manifest::load(&dir)?;
    let r = &config.runtime;
    let load = |name: &str, roles: &[&str], role: ModelRole| {
        runtime.load(&dir, &manifest, name, roles, role, &options)
    };
    let mut bare_det = load(POSE_DETECTOR, DETECTOR_OUTPUTS, ModelRole::Detector)?;
    let mut bare_lm = load(POSE_LANDMARKS, LANDMARK_OUTPUTS, ModelRole::Landmarks)?;

    let detector = pose_detector(config.pose.min_detection_confidence);
    let read = read_frames(&args.frames)?;
    if let Some(min_long_side) = args.dct {
        return dct::run(&engine, &read, min_long_side, args.rounds).await;
    }
    let mut frames = Vec::new();
    for (name, bytes, format) in read {
        let analysis = engine
            .analyze_frame(&engine.admit()?, bytes.clone(), format, &Default::default())
            .await?;
        let Some(person) = analysis.people.first() else {
            continue;
        };
        let image = decode(&bytes, format, u64::MAX)?;
        let (detector_input, _) = detector.preprocess(&image);
        let (landmark_input, _) = landmarks::preprocess(&image, &person.roi);
        frames.push(Frame {
            name,
            bytes,
            format,
            detector_input,
            landmark_input,
        });
    }
    anyhow::ensure!(
        !frames.is_empty(),
        "no frame with a person in {}",
        args.frames.display()
    );

    let mut s = Sums::default();
    for _ in 0..args.rounds {
        for f in &frames {
            let t = Instant::now();
            bare_det.run(&f.detector_input)?;
            s.bare_detect += t.elapsed();
            let t = Instant::now();
            bare_lm.run(&f.landmark_input)?;
            s.bare_landmarks += t.elapsed();
            let a = engine
                .analyze_frame(
                    &engine.admit()?,
                    f.bytes.clone(),
                    f.format,
                    &Default::default(),
                )
                .await?;
            let t = a.timings_ms;
            (s.decode, s.detect, s.landmarks, s.queue, s.total) = (
                s.decode + t.decode,
                s.detect + t.detect,
                s.landmarks + t.landmarks,
                s.queue + t.queue,
                s.total + t.total,
            );
            s.n += 1;
        }
    }
    let n = s.n as f64;
    let bare = (ms(s.bare_detect) + ms(s.bare_landmarks)) / n;
    println!(
        "frames: {} ({}), rounds: {}, backend: {:?}, precision: {:?}, thread pool: {:?}, \
         intra-op threads: {}, spinning: {}",
        frames.len(),
        frames
            .iter()
            .map(|f| f.name.as_str())
            .collect::<Vec<_>>()
            .join(", "),
        args.rounds,
        r.backend,
        r.precision,
        r.thread_pool,
        r.intra_threads,
        r.spinning
    );
    println!("\nlatency, one frame at a time (mean ms per frame)");
    println!("| side | decode | detect | landmarks | queue | total | frames/s |");
    println!("|---|---|---|---|---|---|---|");
    println!(
        "| bare sessions | – | {:.2} | {:.2} | – | {:.2} | {:.1} |",
        ms(s.bare_detect) / n,
        ms(s.bare_landmarks) / n,
        bare,
        1e3 / bare
    );
    println!(
        "| in-process pipeline | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} |",
        s.decode / n,
        s.detect / n,
        s.landmarks / n,
        s.queue / n,
        s.total / n,
        1e3 / (s.total / n)
    );
    println!("pipeline / bare = {:.3}", s.total / n / bare);

    let frames = Arc::new(frames);
    if args.concurrency > 0 {
        throughput(&args, &config, frames.clone(), &load).await?;
    }
    if args.matrix {
        matrix::run(&args, &config, &frames).await?;
    }
    Ok(())
}

/// The .png/.jpg frames in `dir`, by name.
fn read_frames(dir: &std::path::Path) -> anyhow::Result<Vec<(String, bytes::Bytes, FrameFormat)>> {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    entries.sort();
    let mut frames = Vec::new();
    for path in entries {
        let format = match path.extension().and_then(|e| e.to_str()) {
            Some("png") => FrameFormat::Png,
            Some("jpg" | "jpeg") => FrameFormat::Jpeg,
            _ => continue,
        };
        let name = path
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        frames.push((name, bytes::Bytes::from(std::fs::read(&path)?), format));
    }
    Ok(frames)
}

/// Frames per second with `concurrency` callers: the pipeline (with as many workers per
/// model) against as many threads each driving its own pair of bare sessions.
async fn throughput(
    args: &BenchArgs,
    config: &posebridge::config::Config,
    frames: Arc<Vec<Frame>>,
    load: LoadModel<'_>,
) -> anyhow::Result<()> {
    let c = args.concurrency;
    let window = Duration::from_secs_f64(args.seconds);

    let mut pairs = Vec::new();
    for _ in 0..c {
        pairs.push((
            load(POSE_DETECTOR, DETECTOR_OUTPUTS, ModelRole::Detector)?,
            load(POSE_LANDMARKS, LANDMARK_OUTPUTS, ModelRole::Landmarks)?,
        ));
    }
    let started = Instant::now();
    let handles: Vec<_> = pairs
        .into_iter()
        .enumerate()
        .map(|(i, (mut det, mut lm))| {
            let frames = frames.clone();
            std::thread::spawn(move || -> anyhow::Result<usize> {
                let mut done = 0;
                while started.elapsed() < window {
                    let f = &frames[(i + done) % frames.len()];
                    det.run(&f.detector_input)?;
                    lm.run(&f.landmark_input)?;
                    done += 1;
                }
                Ok(done)
            })
        })
        .collect();
    let mut bare_frames = 0;
    for h in handles {
        bare_frames += h
            .join()
            .map_err(|_| anyhow::anyhow!("bench thread panicked"))??;
    }
    let bare_fps = bare_frames as f64 / started.elapsed().as_secs_f64();

    let mut config = config.clone();
    config.runtime.workers = c;
    let pipeline_fps = pipeline_fps(&config, &frames, c, args.seconds).await?;
    println!(
        "\nthroughput, {c} concurrent callers, {c} sessions per model, {:.0} s each side",
        args.seconds
    );
    println!("| side | frames/s |");
    println!("|---|---|");
    println!("| bare sessions ({c} threads) | {bare_fps:.1} |");
    println!("| in-process pipeline ({c} callers) | {pipeline_fps:.1} |");
    println!("pipeline / bare = {:.3}", pipeline_fps / bare_fps);
    Ok(())
}

/// Frames per second of the whole in-process pipeline of `config` with `callers`
/// concurrent callers over `seconds`.
async fn pipeline_fps(
    config: &posebridge::config::Config,
    frames: &[Frame],
    callers: usize,
    seconds: f64,
) -> anyhow::Result<f64> {
    let window = Duration::from_secs_f64(seconds);
    let frames = Arc::new(
        frames
            .iter()
            .map(|f| (f.bytes.clone(), f.format))
            .collect::<Vec<_>>(),
    );
    let (engine, _) = crate::load_engine(config)?;
    engine.warm_up().await?;
    let started = Instant::now();
    let tasks: Vec<_> = (0..callers)
        .map(|i| {
            let (engine, frames) = (engine.clone(), frames.clone());
            tokio::spawn(async move {
                let mut done = 0usize;
                while started.elapsed() < window {
                    let (bytes, format) = &frames[(i + done) % frames.len()];
                    engine
                        .analyze_frame(
                            &engine.admit()?,
                            bytes.clone(),
                            *format,
                            &Default::default(),
                        )
                        .await?;
                    done += 1;
                }
                Ok::<_, anyhow::Error>(done)
            })
        })
        .collect();
    let mut total = 0;
    for t in tasks {
        total += t.await??;
    }
    Ok(total as f64 / started.elapsed().as_secs_f64())
}
