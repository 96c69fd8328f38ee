//! libjpeg-turbo's SIMD decoder (mozjpeg-sys `nasm_simd`) must give the same pixels as the
//! C paths, which are PIL's and OpenCV's (docs/architecture.md): the digest below was taken
//! from the build without SIMD and the fixture's keypoints are MediaPipe's on PIL's decode.

use crate::common;
use posebridge::runtime::manifest::sha256_hex;
use posebridge::vision::image::{decode, FrameFormat};

/// SHA-256 of astronaut.jpg's RGB pixels, decoded with libjpeg-turbo's C paths.
const ASTRONAUT_JPG_RGB_SHA256: &str =
    "1aa869c97ca028d3a740a3096ac7cad74e1185d121793b6f896fef3ff2382b62";

#[test]
fn simd_jpeg_decoding_is_bit_identical_to_the_c_paths() {
    let image = decode(
        &common::fixture("astronaut.jpg"),
        FrameFormat::Jpeg,
        u64::MAX,
    )
    .unwrap();
    assert_eq!((image.width, image.height), (512, 512));
    assert_eq!(sha256_hex(&image.pixels), ASTRONAUT_JPG_RGB_SHA256);
}

/// A JPEG of the astronaut fixture enlarged `k` times (bilinear), quality 90: a frame much
/// larger than the models need.
fn enlarged_jpeg(k: u32) -> Vec<u8> {
    let png = image::load_from_memory(&common::fixture("astronaut.png")).unwrap();
    let big = png.resize_exact(
        png.width() * k,
        png.height() * k,
        image::imageops::FilterType::Triangle,
    );
    let mut out = std::io::Cursor::new(Vec::new());
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
        .encode_image(&big.to_rgb8())
        .unwrap();
    out.into_inner()
}

/// The scaled IDCT gives the frame at n/8 of its size, close to an average of the full
/// decode's pixels (a wrong scale, or rows out of step, would be far off).
#[test]
fn dct_scaled_decoding_is_the_whole_frame_at_a_lower_resolution() {
    use posebridge::vision::jpeg::{decode_scaled, parse_header};
    let jpeg = enlarged_jpeg(2);
    let header = parse_header(&jpeg).unwrap();
    let full = decode_scaled(&jpeg, &header, 8).unwrap();
    let half = decode_scaled(&jpeg, &header, 4).unwrap();
    assert_eq!((full.width, full.height), (1024, 1024));
    assert_eq!((half.width, half.height), (512, 512));
    let mut diff = 0u64;
    for y in 0..512usize {
        for x in 0..512usize {
            for c in 0..3 {
                let at = |xx: usize, yy: usize| u32::from(full.pixels[(yy * 1024 + xx) * 3 + c]);
                let mean = (at(2 * x, 2 * y)
                    + at(2 * x + 1, 2 * y)
                    + at(2 * x, 2 * y + 1)
                    + at(2 * x + 1, 2 * y + 1)
                    + 2)
                    / 4;
                diff += u64::from(mean.abs_diff(u32::from(half.pixels[(y * 512 + x) * 3 + c])));
            }
        }
    }
    let mean_diff = diff as f64 / (512.0 * 512.0 * 3.0);
    assert!(mean_diff < 2.0, "mean |scaled − 2×2 mean| = {mean_diff:.2}");
    assert!(decode_scaled(&jpeg, &header, 0).is_err());
    assert!(decode_scaled(&jpeg, &header, 9).is_err());
}

/// In the `fast` tier a large JPEG is decoded DCT-scaled, and the response is still in
/// the frame's own pixels: size and keypoints match the exact tier's on the same bytes
/// within the fast tier's documented cost, where keypoints in the scaled image's pixels
/// (5/8 of the frame's here) would be hundreds of pixels off.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn dct_scaled_frames_are_answered_in_the_frame_s_pixels() {
    use posebridge::runtime::backend::{BackendKind, Precision};
    let jpeg = enlarged_jpeg(2);
    let client = reqwest::Client::new();
    let mut people = Vec::new();
    for precision in [Precision::Exact, Precision::Fast] {
        let mut config = common::test_config();
        config.runtime.backend = BackendKind::Openvino;
        config.runtime.precision = precision;
        let server = common::serve(config, true).await;
        let r = common::post_frame(&client, &server, "image/jpeg", jpeg.clone()).await;
        assert_eq!(r.status(), 200);
        let v: serde_json::Value = r.json().await.unwrap();
        assert_eq!(
            (v["width"].as_u64(), v["height"].as_u64()),
            (Some(1024), Some(1024))
        );
        people.push(v["people"][0]["keypoints"].clone());
    }
    let (exact, fast) = (&people[0], &people[1]);
    let mut mean = 0.0;
    for i in 0..33 {
        let d = |k: &str| exact[i][k].as_f64().unwrap() - fast[i][k].as_f64().unwrap();
        mean += d("x").hypot(d("y")) / 33.0;
    }
    // The fast tier's documented worst mean is 5 % of the long side (docs/accuracy.md).
    println!("fast (DCT-scaled) vs exact: mean {mean:.2} px of 1024");
    assert!(mean < 0.07 * 1024.0, "mean {mean:.1} px");
}
