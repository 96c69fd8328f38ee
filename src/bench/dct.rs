//! `posebridge bench --dct`: what DCT-scaled JPEG decoding (the `fast` and `fastest`
//! tiers) buys and costs. Each fixture frame is enlarged (bilinear, ×2 and ×3) and
//! encoded as a JPEG (quality 90), standing in for the large camera frames the scaling
//! is for (the fixtures themselves are at most 960 px, which the tiers leave alone).
//! Per frame: the full decode against the scaled one, timed alternately, and the same
//! models on both images: keypoint error of the scaled decode's result against the full
//! decode's, in pixels of the frame and in % of its long side, over all 33 keypoints and
//! over those the full decode sees (visibility ≥ 0.5; the rest are guesses that move
//! with any change of input). Beside it, the floor: the same frame encoded at quality 95
//! instead of 90, both decoded in full, which is how much the models move for a change
//! of input that no one would call a cost.

use std::time::Instant;

use anyhow::Context;
use posebridge::engine::Engine;
use posebridge::vision::image::{
    decode, decode_probed_scaled, probe, FrameFormat, FrameHeader, RgbImage,
};
use posebridge::vision::jpeg::{dct_scale, scaled_size};

use super::ms;

/// Enlargements of each fixture frame.
const FACTORS: [u32; 2] = [2, 3];

/// `image` enlarged `k` times, bilinear with pixel centres aligned.
fn enlarge(image: &RgbImage, k: u32) -> RgbImage {
    let (w, h) = (image.width as usize, image.height as usize);
    let (ow, oh) = (w * k as usize, h * k as usize);
    let mut pixels = vec![0u8; ow * oh * 3];
    let at = |x: usize, y: usize, c: usize| f32::from(image.pixels[(y * w + x) * 3 + c]);
    for oy in 0..oh {
        let fy = ((oy as f32 + 0.5) / k as f32 - 0.5).clamp(0.0, (h - 1) as f32);
        let (y0, ty) = (fy.floor() as usize, fy.fract());
        let y1 = (y0 + 1).min(h - 1);
        for ox in 0..ow {
            let fx = ((ox as f32 + 0.5) / k as f32 - 0.5).clamp(0.0, (w - 1) as f32);
            let (x0, tx) = (fx.floor() as usize, fx.fract());
            let x1 = (x0 + 1).min(w - 1);
            for c in 0..3 {
                let top = at(x0, y0, c) * (1.0 - tx) + at(x1, y0, c) * tx;
                let bottom = at(x0, y1, c) * (1.0 - tx) + at(x1, y1, c) * tx;
                pixels[(oy * ow + ox) * 3 + c] = (top * (1.0 - ty) + bottom * ty).round() as u8;
            }
        }
    }
    RgbImage {
        width: ow as u32,
        height: oh as u32,
        pixels,
    }
}

/// `image` as a baseline JPEG (4:2:0 as cameras write them).
fn encode(image: &RgbImage, quality: f32) -> anyhow::Result<Vec<u8>> {
    let mut c = mozjpeg::Compress::new(mozjpeg::ColorSpace::JCS_RGB);
    c.set_size(image.width as usize, image.height as usize);
    c.set_quality(quality);
    let mut started = c.start_compress(Vec::new())?;
    started.write_scanlines(&image.pixels)?;
    Ok(started.finish()?)
}

/// The first person's keypoints in pixels of a `width` × `height` frame (x, y,
/// visibility), found in `image` (which may be a scaled decode of it).
async fn keypoints(
    engine: &Engine,
    image: RgbImage,
    (width, height): (u32, u32),
) -> anyhow::Result<Option<Vec<[f32; 3]>>> {
    let (sx, sy) = (
        width as f32 / image.width as f32,
        height as f32 / image.height as f32,
    );
    let a = engine
        .analyze_image(&engine.admit()?, image, Instant::now(), &Default::default())
        .await?;
    Ok(a.people.first().map(|p| {
        p.keypoints
            .iter()
            .map(|k| [k.x * sx, k.y * sy, k.visibility])
            .collect()
    }))
}

/// Mean and max distance (px) of `b`'s keypoints from `a`'s, over all of them and over
/// those `a` sees (visibility ≥ 0.5; `None` when it sees none).
fn errors(a: &[[f32; 3]], b: &[[f32; 3]]) -> ((f32, f32), Option<f32>) {
    let d: Vec<(f32, bool)> = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            (
                ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt(),
                p[2] >= 0.5,
            )
        })
        .collect();
    let mean = d.iter().map(|e| e.0).sum::<f32>() / d.len().max(1) as f32;
    let max = d.iter().map(|e| e.0).fold(0.0, f32::max);
    let seen: Vec<f32> = d.iter().filter(|e| e.1).map(|e| e.0).collect();
    let seen = (!seen.is_empty()).then(|| seen.iter().sum::<f32>() / seen.len() as f32);
    ((mean, max), seen)
}

/// Medians of `rounds` alternating full and scaled decodes of `jpeg`, in ms.
fn decode_times(
    jpeg: &[u8],
    header: &FrameHeader,
    min_long_side: u32,
    rounds: usize,
) -> anyhow::Result<(f64, f64)> {
    let (mut full, mut scaled) = (Vec::new(), Vec::new());
    for _ in 0..rounds {
        let t = Instant::now();
        decode_probed_scaled(jpeg, header, None)?;
        full.push(ms(t.elapsed()));
        let t = Instant::now();
        decode_probed_scaled(jpeg, header, Some(min_long_side))?;
        scaled.push(ms(t.elapsed()));
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Ok((median(&mut full), median(&mut scaled)))
}

/// Prints one table row per enlarged frame, then the means.
pub(crate) async fn run(
    engine: &Engine,
    frames: &[(String, bytes::Bytes, FrameFormat)],
    min_long_side: u32,
    rounds: usize,
) -> anyhow::Result<()> {
    println!(
        "\nDCT-scaled JPEG decoding: long side down to no less than {min_long_side} px \
         (medians of {rounds} alternating decodes; error of the first person's 33 keypoints \
         against the full decode's, same models; 'seen' = keypoints the full decode gives \
         visibility >= 0.5; floor = quality 95 against quality 90, both decoded in full)"
    );
    println!("| frame | size | scale | decoded | full ms | scaled ms | speed-up | mean px | max px | mean % long side | seen: mean % long side | floor: mean % | floor: seen % |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    let pct = |px: f32, w: u32, h: u32| 100.0 * px / w.max(h) as f32;
    let mut rows: Vec<[f32; 5]> = Vec::new();
    for (name, bytes, format) in frames {
        let base = decode(bytes, *format, u64::MAX).with_context(|| name.clone())?;
        for k in FACTORS {
            let big = enlarge(&base, k);
            let jpeg = encode(&big, 90.0)?;
            let finer = encode(&big, 95.0)?;
            let header = probe(&jpeg, FrameFormat::Jpeg, u64::MAX)?;
            let (w, h) = (header.width, header.height);
            let scale = dct_scale(w, h, min_long_side);
            let (dw, dh) = scaled_size(w, h, scale);
            let (full_ms, scaled_ms) = decode_times(&jpeg, &header, min_long_side, rounds)?;
            let full = decode_probed_scaled(&jpeg, &header, None)?;
            let scaled = decode_probed_scaled(&jpeg, &header, Some(min_long_side))?;
            let fine = decode(&finer, FrameFormat::Jpeg, u64::MAX)?;
            let (Some(a), Some(b), Some(c)) = (
                keypoints(engine, full, (w, h)).await?,
                keypoints(engine, scaled, (w, h)).await?,
                keypoints(engine, fine, (w, h)).await?,
            ) else {
                println!("| {name} ×{k} | {w}×{h} | {scale}/8 | {dw}×{dh} | {full_ms:.2} | {scaled_ms:.2} | {:.2} | nobody found in one of the three | | | | | |", full_ms / scaled_ms);
                continue;
            };
            let ((mean, max), seen) = errors(&a, &b);
            let ((floor, _), floor_seen) = errors(&a, &c);
            let opt =
                |v: Option<f32>| v.map_or("–".to_string(), |v| format!("{:.3}", pct(v, w, h)));
            println!(
                "| {name} ×{k} | {w}×{h} | {scale}/8 | {dw}×{dh} | {full_ms:.2} | {scaled_ms:.2} | {:.2} | {mean:.2} | {max:.2} | {:.3} | {} | {:.3} | {} |",
                full_ms / scaled_ms,
                pct(mean, w, h),
                opt(seen),
                pct(floor, w, h),
                opt(floor_seen),
            );
            rows.push([
                (full_ms / scaled_ms) as f32,
                pct(mean, w, h),
                seen.map_or(f32::NAN, |v| pct(v, w, h)),
                pct(floor, w, h),
                floor_seen.map_or(f32::NAN, |v| pct(v, w, h)),
            ]);
        }
    }
    if !rows.is_empty() {
        let mean = |i: usize| {
            let v: Vec<f32> = rows
                .iter()
                .map(|r| r[i])
                .filter(|x| x.is_finite())
                .collect();
            v.iter().sum::<f32>() / v.len().max(1) as f32
        };
        println!(
            "mean over {} frames: decode speed-up {:.2}×; keypoint error {:.3} % of the long side ({:.3} % over seen keypoints); floor {:.3} % ({:.3} % seen)",
            rows.len(),
            mean(0),
            mean(1),
            mean(2),
            mean(3),
            mean(4)
        );
    }
    Ok(())
}
