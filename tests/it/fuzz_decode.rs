//! Property-based fuzzing of the frame decoders on stable Rust (proptest): arbitrary
//! bytes and mutations (byte flips, cuts, spliced runs) of valid baseline, progressive
//! and CMYK JPEGs and PNGs. Properties: no panic; a frame that decodes has the size its
//! header promised (after orientation) and exactly 3 bytes a pixel; the header's memory
//! estimate (what the budget reserves) is never below what the output holds.
//!
//! Bounded in CI by proptest's default 256 cases a property; longer by hand, e.g.
//! `PROPTEST_CASES=200000 cargo test --release --test it fuzz_decode::` (docs/reliability.md).

use mozjpeg::{ColorSpace, Compress};
use posebridge::vision::image::{decode, probe, DecodeError, FrameFormat};
use posebridge::vision::orientation::parse_exif;
use posebridge::vision::png::probe as png_probe;
use proptest::prelude::*;

const MAX_PIXELS: u64 = 4_000_000;

fn pixels(w: usize, h: usize) -> Vec<u8> {
    (0..w * h)
        .flat_map(|i| {
            let (x, y) = (i % w, i / w);
            [(x * 7) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8]
        })
        .collect()
}

fn jpeg(space: ColorSpace, progressive: bool) -> Vec<u8> {
    let (w, h) = (40, 24);
    let rgb = pixels(w, h);
    let data: Vec<u8> = match space {
        ColorSpace::JCS_CMYK => rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 200])
            .collect(),
        ColorSpace::JCS_GRAYSCALE => rgb.chunks_exact(3).map(|p| p[0]).collect(),
        _ => rgb,
    };
    let mut c = Compress::new(space);
    if progressive {
        c.set_progressive_mode();
    } else {
        c.set_fastest_defaults();
    }
    c.set_size(w, h);
    c.set_quality(80.0);
    let mut c = c.start_compress(Vec::new()).unwrap();
    c.write_scanlines(&data).unwrap();
    c.finish().unwrap()
}

/// A 40×24 baseline RGB JPEG.
pub(crate) fn small_jpeg() -> Vec<u8> {
    jpeg(ColorSpace::JCS_RGB, false)
}

fn png(color: png::ColorType, depth: png::BitDepth) -> Vec<u8> {
    let (w, h) = (33u32, 17u32);
    let samples = match color {
        png::ColorType::Grayscale => 1,
        png::ColorType::GrayscaleAlpha => 2,
        png::ColorType::Rgb => 3,
        _ => 4,
    };
    let bytes_per_sample = if depth == png::BitDepth::Sixteen {
        2
    } else {
        1
    };
    let data: Vec<u8> = (0..(w * h) as usize * samples * bytes_per_sample)
        .map(|i| (i * 31 % 251) as u8)
        .collect();
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, w, h);
        e.set_color(color);
        e.set_depth(depth);
        let mut wr = e.write_header().unwrap();
        wr.write_image_data(&data).unwrap();
    }
    out
}

fn seeds() -> Vec<(FrameFormat, Vec<u8>)> {
    vec![
        (FrameFormat::Jpeg, jpeg(ColorSpace::JCS_RGB, false)),
        (FrameFormat::Jpeg, jpeg(ColorSpace::JCS_RGB, true)),
        (FrameFormat::Jpeg, jpeg(ColorSpace::JCS_CMYK, false)),
        (FrameFormat::Jpeg, jpeg(ColorSpace::JCS_GRAYSCALE, true)),
        (
            FrameFormat::Png,
            png(png::ColorType::Rgb, png::BitDepth::Eight),
        ),
        (
            FrameFormat::Png,
            png(png::ColorType::Rgba, png::BitDepth::Sixteen),
        ),
        (
            FrameFormat::Png,
            png(png::ColorType::Grayscale, png::BitDepth::Eight),
        ),
        (
            FrameFormat::Png,
            png(png::ColorType::GrayscaleAlpha, png::BitDepth::Sixteen),
        ),
    ]
}

/// The properties every input must satisfy, decodable or not.
fn check(bytes: &[u8], format: FrameFormat) -> Result<(), TestCaseError> {
    let header = probe(bytes, format, MAX_PIXELS);
    match decode(bytes, format, MAX_PIXELS) {
        Ok(img) => {
            let header =
                header.map_err(|e| TestCaseError::fail(format!("decoded but probe said {e}")))?;
            let (w, h) = if header.orientation.swaps_axes() {
                (header.height, header.width)
            } else {
                (header.width, header.height)
            };
            prop_assert_eq!((img.width, img.height), (w, h));
            prop_assert_eq!(img.pixels.len(), w as usize * h as usize * 3);
            prop_assert!(header.peak_bytes >= img.pixels.len() as u64);
        }
        Err(DecodeError::TooManyPixels { pixels, limit, .. }) => prop_assert!(pixels > limit),
        Err(DecodeError::Empty { width, height }) => prop_assert!(width == 0 || height == 0),
        Err(_) => {}
    }
    Ok(())
}

/// A byte-level mutation (also `fuzz_requests`'s).
#[derive(Clone, Debug)]
pub(crate) enum Mutation {
    Flip { at: usize, xor: u8 },
    Cut { at: usize },
    Splice { at: usize, run: Vec<u8> },
    Copy { from: usize, to: usize, len: usize },
}

pub(crate) fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 1..=255u8).prop_map(|(at, xor)| Mutation::Flip { at, xor }),
        any::<usize>().prop_map(|at| Mutation::Cut { at }),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..16))
            .prop_map(|(at, run)| Mutation::Splice { at, run }),
        (any::<usize>(), any::<usize>(), 1..64usize).prop_map(|(from, to, len)| Mutation::Copy {
            from,
            to,
            len
        }),
    ]
}

pub(crate) fn apply(mut bytes: Vec<u8>, m: &Mutation) -> Vec<u8> {
    if bytes.is_empty() {
        return bytes;
    }
    let n = bytes.len();
    match m {
        Mutation::Flip { at, xor } => bytes[at % n] ^= xor,
        Mutation::Cut { at } => bytes.truncate(at % n),
        Mutation::Splice { at, run } => {
            let at = at % n;
            bytes.splice(at..at, run.iter().copied());
        }
        Mutation::Copy { from, to, len } => {
            let (from, to) = (from % n, to % n);
            let len = (*len).min(n - from).min(n - to);
            bytes.copy_within(from..from + len, to);
        }
    }
    bytes
}

proptest! {
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..512), png in any::<bool>()) {
        let format = if png { FrameFormat::Png } else { FrameFormat::Jpeg };
        check(&bytes, format)?;
        // With a valid signature in front, the decoders go further into the data.
        let mut signed = if png { b"\x89PNG\r\n\x1a\n".to_vec() } else { vec![0xFF, 0xD8, 0xFF] };
        signed.extend_from_slice(&bytes);
        check(&signed, format)?;
    }

    #[test]
    fn mutated_frames_never_panic_and_never_lie(
        seed in 0..8usize,
        mutations in prop::collection::vec(mutation(), 1..4),
    ) {
        let (format, mut bytes) = seeds().swap_remove(seed);
        for m in &mutations {
            bytes = apply(bytes, m);
        }
        check(&bytes, format)?;
    }

    #[test]
    fn exif_and_png_headers_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..128)) {
        let _ = parse_exif(&bytes);
        let mut tiff = b"II*\0".to_vec();
        tiff.extend_from_slice(&bytes);
        let _ = parse_exif(&tiff);
        let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
        png.extend_from_slice(&bytes);
        let _ = png_probe(&png);
    }
}

#[test]
fn every_seed_decodes() {
    for (format, bytes) in seeds() {
        let img = decode(&bytes, format, MAX_PIXELS).unwrap();
        assert!(img.width > 0 && img.height > 0);
    }
}
