//! Decoding refuses what it cannot trust, applies orientation, converts CMYK.

use super::image::{decode, probe, DecodeError, FrameFormat};
use super::orientation::{apply, Orientation};
use super::test_frames::*;

fn jpeg_of(bytes: &[u8]) -> Result<super::image::RgbImage, DecodeError> {
    decode(bytes, FrameFormat::Jpeg, 100_000_000)
}

fn png_of(bytes: &[u8]) -> Result<super::image::RgbImage, DecodeError> {
    decode(bytes, FrameFormat::Png, 100_000_000)
}

#[test]
fn pixel_limit_is_checked_from_the_header() {
    let png = png(&textured(100, 100), None);
    assert_eq!(
        decode(&png, FrameFormat::Png, 10_000).unwrap().pixels.len(),
        30_000
    );
    assert_eq!(
        decode(&png, FrameFormat::Png, 9_999),
        Err(DecodeError::TooManyPixels {
            width: 100,
            height: 100,
            pixels: 10_000,
            limit: 9_999
        })
    );
    let jpg = jpeg(&textured(40, 30), None, false);
    assert!(matches!(
        decode(&jpg, FrameFormat::Jpeg, 1199),
        Err(DecodeError::TooManyPixels { .. })
    ));
}

#[test]
fn jpeg_cut_anywhere_is_refused_as_truncated() {
    for progressive in [false, true] {
        let jpg = jpeg(&textured(96, 64), None, progressive);
        let whole = jpeg_of(&jpg).unwrap();
        assert_eq!((whole.width, whole.height), (96, 64));
        // Every cut from inside the header to the last byte: never Ok, never a panic.
        for cut in (4..jpg.len())
            .step_by(7)
            .chain([jpg.len() - 1, jpg.len() - 2])
        {
            let r = jpeg_of(&jpg[..cut]);
            assert!(
                matches!(
                    r,
                    Err(DecodeError::Truncated { .. }) | Err(DecodeError::Corrupt { .. })
                ),
                "progressive {progressive}, cut at {cut} of {}: {r:?}",
                jpg.len()
            );
        }
        // Cut inside the scan data: specifically truncated.
        let r = jpeg_of(&jpg[..jpg.len() * 3 / 4]);
        assert!(matches!(r, Err(DecodeError::Truncated { .. })), "{r:?}");
    }
}

#[test]
fn jpeg_header_larger_than_its_data_is_corrupt() {
    let mut jpg = jpeg(&textured(64, 64), None, false);
    // Patch SOF0's height and width to 4000x4000.
    let sof = jpg.windows(2).position(|w| w == [0xFF, 0xC0]).unwrap();
    jpg[sof + 5..sof + 9].copy_from_slice(&[0x0F, 0xA0, 0x0F, 0xA0]);
    let r = jpeg_of(&jpg);
    assert!(matches!(r, Err(DecodeError::Corrupt { .. })), "{r:?}");
}

#[test]
fn jpeg_bit_flips_in_the_scan_are_refused_or_decode() {
    let jpg = jpeg(&textured(64, 64), None, false);
    let sos = jpg.windows(2).rposition(|w| w == [0xFF, 0xDA]).unwrap();
    let mut refused = 0;
    for i in (sos + 20..jpg.len() - 2).step_by(13) {
        let mut bad = jpg.clone();
        bad[i] ^= 0x5A;
        match jpeg_of(&bad) {
            Ok(img) => assert_eq!((img.width, img.height), (64, 64)),
            Err(DecodeError::Corrupt { .. }) | Err(DecodeError::Truncated { .. }) => refused += 1,
            Err(e) => panic!("byte {i}: {e:?}"),
        }
    }
    // Most flips break the Huffman stream; libjpeg's warnings now refuse them.
    assert!(refused > 0);
}

#[test]
fn png_cut_or_lying_is_refused() {
    let img = textured(80, 60);
    let png = png(&img, None);
    assert_eq!(png_of(&png).unwrap(), img);
    for cut in (9..png.len() - 12).step_by(11) {
        let r = png_of(&png[..cut]);
        assert!(
            matches!(r, Err(DecodeError::Truncated { .. })),
            "cut {cut}: {r:?}"
        );
    }
    // IHDR says 80x600 (CRC fixed so only the data disagrees).
    let mut lying = png.clone();
    lying[16..24].copy_from_slice(&[0, 0, 0, 80, 0, 0, 2, 0x58]);
    let crc = crc32fast::hash(&lying[12..29]);
    lying[29..33].copy_from_slice(&crc.to_be_bytes());
    let r = png_of(&lying);
    assert!(matches!(r, Err(DecodeError::Corrupt { .. })), "{r:?}");
    // A flipped byte in IDAT: the CRC catches it.
    let mut flipped = png.clone();
    let idat = flipped.windows(4).position(|w| w == b"IDAT").unwrap();
    flipped[idat + 10] ^= 0xFF;
    let r = png_of(&flipped);
    assert!(matches!(r, Err(DecodeError::Corrupt { .. })), "{r:?}");
}

#[test]
fn png_depths_and_colour_types_decode_to_the_same_rgb() {
    let img = textured(20, 10);
    // 16-bit RGBA with the 8-bit values in the high byte: the high byte is kept.
    let rgba16: Vec<u8> = img
        .pixels
        .chunks_exact(3)
        .flat_map(|p| [p[0], 77, p[1], 77, p[2], 77, 255, 255])
        .collect();
    let png16 = png_raw(
        20,
        10,
        png::ColorType::Rgba,
        png::BitDepth::Sixteen,
        &rgba16,
        None,
    );
    let h = probe(&png16, FrameFormat::Png, 1000).unwrap();
    assert_eq!(h.peak_bytes, 20 * 10 * 4 + 2 * (20 * 8 + 1));
    assert_eq!(png_of(&png16).unwrap(), img);
    let grey: Vec<u8> = (0..200).map(|i| i as u8).collect();
    let g = png_of(&png_raw(
        20,
        10,
        png::ColorType::Grayscale,
        png::BitDepth::Eight,
        &grey,
        None,
    ))
    .unwrap();
    assert_eq!(&g.pixels[..6], &[0, 0, 0, 1, 1, 1]);
}

#[test]
fn exif_orientation_is_applied_like_a_browser() {
    let upright = textured(48, 32);
    for v in 1..=8u16 {
        let o = Orientation::from_exif(v);
        // Store what a camera would: the pixels that display upright under tag `v`.
        let inverse = match o {
            Orientation::Rotate90 => Orientation::Rotate270,
            Orientation::Rotate270 => Orientation::Rotate90,
            other => other,
        };
        let stored = apply(upright.clone(), inverse);
        // PNG is lossless: exact.
        assert_eq!(png_of(&png(&stored, Some(v))).unwrap(), upright, "PNG {v}");
        let shown = jpeg_of(&jpeg(&stored, Some(v), false)).unwrap();
        assert_eq!((shown.width, shown.height), (48, 32), "JPEG {v}");
        assert!(mean_abs_diff(&shown, &upright) < 3.0, "JPEG {v}");
        let h = probe(&jpeg(&stored, Some(v), false), FrameFormat::Jpeg, 10_000).unwrap();
        assert_eq!(h.orientation, o);
    }
}

#[test]
fn cmyk_and_ycck_jpegs_are_converted() {
    let img = textured(64, 48);
    for ycck in [false, true] {
        let jpg = cmyk_jpeg(&img, ycck);
        let rgb = jpeg_of(&jpg).unwrap();
        let d = mean_abs_diff(&rgb, &img);
        assert!(d < 3.0, "ycck {ycck}: {d}");
    }
}

#[test]
fn garbage_and_wrong_formats_are_undecodable() {
    let png = png(&textured(10, 10), None);
    for (bytes, format) in [
        (&png[..], FrameFormat::Jpeg),
        (&[][..], FrameFormat::Png),
        (&b"nope"[..], FrameFormat::Png),
        (&[0xFF, 0xD8, 0xFF, 0xD9][..], FrameFormat::Jpeg),
    ] {
        let r = decode(bytes, format, 1000);
        assert!(matches!(r, Err(DecodeError::Undecodable { .. })), "{r:?}");
    }
}

#[test]
fn a_png_header_of_4g_by_4g_is_refused_not_overflowed() {
    // Found by tests/it/fuzz_decode.rs: the peak estimate multiplied past u64.
    let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
    png.extend_from_slice(&[0xFF; 8]);
    png.extend_from_slice(&[16, 6, 0, 0, 0, 0, 0, 0, 0]);
    png.extend_from_slice(b"\0\0\0\0IDAT");
    assert!(matches!(
        probe(&png, FrameFormat::Png, u64::MAX),
        Ok(h) if h.peak_bytes == u64::MAX
    ));
    assert!(matches!(
        probe(&png, FrameFormat::Png, 16_000_000),
        Err(DecodeError::TooManyPixels { .. })
    ));
}
