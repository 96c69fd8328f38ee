//! `posebridge bench --matrix`: every backend × precision tier on the same frames in one
//! run. Latency interleaves the combinations frame by frame on bare sessions (one model
//! pair per combination, detector then landmarks), so load on this shared machine falls on
//! all alike; throughput then runs the whole in-process pipeline of each combination for
//! the same window, one after the other. Ratios are against the first row (ONNX Runtime,
//! `exact`), which is today's default.

use std::time::{Duration, Instant};

use posebridge::config::Config;
use posebridge::engine::{runtime_options, POSE_DETECTOR, POSE_LANDMARKS};
use posebridge::pose::pipeline::{DETECTOR_OUTPUTS, LANDMARK_OUTPUTS};
use posebridge::runtime::backend::{BackendKind, ModelRole, Precision, Runtime, Session};
use posebridge::runtime::manifest::Manifest;
use posebridge::vision::image::decode;

use super::{ms, BenchArgs, Frame};

/// The combinations measured, the baseline first.
pub const COMBINATIONS: [(BackendKind, Precision); 4] = [
    (BackendKind::Onnxruntime, Precision::Exact),
    (BackendKind::Openvino, Precision::Exact),
    (BackendKind::Openvino, Precision::Fast),
    (BackendKind::Openvino, Precision::Fastest),
];

fn label(backend: BackendKind, precision: Precision) -> String {
    format!("{backend:?} {precision:?}").to_lowercase()
}

/// One combination's bare detector and landmark sessions.
fn load_pair(config: &Config) -> anyhow::Result<(Session, Session)> {
    let options = runtime_options(config);
    let runtime = Runtime::init(&options)?;
    let dir = config.models_dir();
    let manifest = Manifest::load(&dir)?;
    let det = runtime.load(
        &dir,
        &manifest,
        POSE_DETECTOR,
        DETECTOR_OUTPUTS,
        ModelRole::Detector,
        &options,
    )?;
    let lm = runtime.load(
        &dir,
        &manifest,
        POSE_LANDMARKS,
        LANDMARK_OUTPUTS,
        ModelRole::Landmarks,
        &options,
    )?;
    Ok((det, lm))
}

fn with(config: &Config, backend: BackendKind, precision: Precision) -> Config {
    let mut c = config.clone();
    c.runtime.backend = backend;
    c.runtime.precision = precision;
    c
}

/// Decode time per format, then the backend × tier latency and throughput tables.
pub async fn run(args: &BenchArgs, config: &Config, frames: &[Frame]) -> anyhow::Result<()> {
    decode_times(args, frames)?;

    let mut pairs = Vec::new();
    for (backend, precision) in COMBINATIONS {
        pairs.push(load_pair(&with(config, backend, precision))?);
    }
    let mut det = vec![Duration::ZERO; pairs.len()];
    let mut lm = vec![Duration::ZERO; pairs.len()];
    let mut n = 0usize;
    for _ in 0..args.rounds {
        for f in frames {
            for (i, (d, l)) in pairs.iter_mut().enumerate() {
                let t = Instant::now();
                d.run(&f.detector_input)?;
                det[i] += t.elapsed();
                let t = Instant::now();
                l.run(&f.landmark_input)?;
                lm[i] += t.elapsed();
            }
            n += 1;
        }
    }
    drop(pairs);
    let n = n as f64;
    let base = (ms(det[0]) + ms(lm[0])) / n;
    println!(
        "\nbackend × tier, bare sessions, {} intra-op thread(s), interleaved per frame (mean ms)",
        config.runtime.intra_threads
    );
    println!("| backend / tier | detector | landmarks | both | speed-up vs first row |");
    println!("|---|---|---|---|---|");
    for (i, (backend, precision)) in COMBINATIONS.iter().enumerate() {
        let both = (ms(det[i]) + ms(lm[i])) / n;
        println!(
            "| {} | {:.2} | {:.2} | {:.2} | {:.2}× |",
            label(*backend, *precision),
            ms(det[i]) / n,
            ms(lm[i]) / n,
            both,
            base / both
        );
    }

    if args.concurrency == 0 {
        return Ok(());
    }
    let c = args.concurrency;
    let mut fps = Vec::new();
    for (backend, precision) in COMBINATIONS {
        let mut cfg = with(config, backend, precision);
        cfg.runtime.workers = c;
        fps.push(super::pipeline_fps(&cfg, frames, c, args.seconds).await?);
    }
    println!(
        "\nbackend × tier, in-process pipeline, {c} callers, {c} workers per model, {:.0} s each",
        args.seconds
    );
    println!("| backend / tier | frames/s | vs first row |");
    println!("|---|---|---|");
    for (i, (backend, precision)) in COMBINATIONS.iter().enumerate() {
        println!(
            "| {} | {:.1} | {:.2}× |",
            label(*backend, *precision),
            fps[i],
            fps[i] / fps[0]
        );
    }
    Ok(())
}

/// Mean decode time of each frame (JPEG through libjpeg-turbo, PNG through `image`).
fn decode_times(args: &BenchArgs, frames: &[Frame]) -> anyhow::Result<()> {
    println!("\ndecode, mean ms per frame over {} rounds", args.rounds);
    println!("| frame | format | ms | megapixels/s |");
    println!("|---|---|---|---|");
    for f in frames {
        let started = Instant::now();
        let mut pixels = 0usize;
        for _ in 0..args.rounds {
            let image = decode(&f.bytes, f.format, u64::MAX)?;
            pixels += image.width as usize * image.height as usize;
        }
        let total = started.elapsed().as_secs_f64();
        println!(
            "| {} | {:?} | {:.3} | {:.0} |",
            f.name,
            f.format,
            total * 1e3 / args.rounds as f64,
            pixels as f64 / 1e6 / total
        );
    }
    Ok(())
}
