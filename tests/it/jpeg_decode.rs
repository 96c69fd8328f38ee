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
