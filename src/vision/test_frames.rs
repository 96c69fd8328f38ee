//! Frames built for tests: textured RGB, JPEG (RGB, CMYK, YCCK, progressive, EXIF-tagged)
//! and PNG (any colour type and depth, `eXIf`-tagged), encoded by libjpeg and the png crate.

use mozjpeg::{ColorSpace, Compress, Marker};

use super::image::RgbImage;

/// A smooth gradient with a few edges, so JPEG has real content to code.
pub fn textured(width: u32, height: u32) -> RgbImage {
    let mut pixels = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            let edge = if (x / 8 + y / 8) % 2 == 0 { 40 } else { 0 };
            pixels.extend_from_slice(&[
                (x * 255 / width.max(1)) as u8,
                (y * 255 / height.max(1)) as u8,
                (128 + edge) as u8,
            ]);
        }
    }
    RgbImage {
        width,
        height,
        pixels,
    }
}

/// A TIFF (EXIF) block holding only the orientation tag, little-endian.
pub fn exif_orientation(value: u16) -> Vec<u8> {
    let mut t = vec![
        b'I', b'I', 42, 0, 8, 0, 0, 0, 1, 0, 0x12, 0x01, 3, 0, 1, 0, 0, 0,
    ];
    t.extend_from_slice(&value.to_le_bytes());
    t.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
    t
}

/// JPEG of `img`; `exif` adds an APP1 segment; `progressive` a progressive scan script.
pub fn jpeg(img: &RgbImage, exif: Option<u16>, progressive: bool) -> Vec<u8> {
    let mut c = Compress::new(ColorSpace::JCS_RGB);
    // mozjpeg's own defaults are progressive; the fastest profile is baseline.
    if progressive {
        c.set_progressive_mode();
    } else {
        c.set_fastest_defaults();
    }
    c.set_size(img.width as usize, img.height as usize);
    c.set_quality(92.0);
    let mut c = c.start_compress(Vec::new()).unwrap();
    if let Some(v) = exif {
        let mut app1 = b"Exif\0\0".to_vec();
        app1.extend(exif_orientation(v));
        c.write_marker(Marker::APP(1), &app1);
    }
    c.write_scanlines(&img.pixels).unwrap();
    c.finish().unwrap()
}

/// A four-component JPEG of `img` in Adobe's inverted CMYK (stored C = R, …, K = 255),
/// coded as CMYK or, with `ycck`, YCCK. libjpeg writes the Adobe segment itself.
pub fn cmyk_jpeg(img: &RgbImage, ycck: bool) -> Vec<u8> {
    let mut c = Compress::new(ColorSpace::JCS_CMYK);
    if ycck {
        c.set_color_space(ColorSpace::JCS_YCCK);
    }
    c.set_size(img.width as usize, img.height as usize);
    c.set_quality(95.0);
    let mut c = c.start_compress(Vec::new()).unwrap();
    let cmyk: Vec<u8> = img
        .pixels
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    c.write_scanlines(&cmyk).unwrap();
    c.finish().unwrap()
}

/// PNG of raw samples in any colour type and depth, with an optional `eXIf` chunk.
pub fn png_raw(
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    data: &[u8],
    exif: Option<u16>,
) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, width, height);
        e.set_color(color);
        e.set_depth(depth);
        let mut w = e.write_header().unwrap();
        if let Some(v) = exif {
            w.write_chunk(png::chunk::ChunkType(*b"eXIf"), &exif_orientation(v))
                .unwrap();
        }
        w.write_image_data(data).unwrap();
    }
    out
}

/// PNG of `img` (8-bit RGB).
pub fn png(img: &RgbImage, exif: Option<u16>) -> Vec<u8> {
    png_raw(
        img.width,
        img.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &img.pixels,
        exif,
    )
}

/// The mean absolute difference between two same-sized images, in grey levels.
pub fn mean_abs_diff(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!((a.width, a.height), (b.width, b.height));
    let sum: u64 = a
        .pixels
        .iter()
        .zip(&b.pixels)
        .map(|(x, y)| u64::from(x.abs_diff(*y)))
        .sum();
    sum as f64 / a.pixels.len() as f64
}
