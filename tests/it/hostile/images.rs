//! The image half of the corpus: JPEG and PNG cut, corrupted, lying about their size,
//! and valid but unusual (CMYK, YCCK, EXIF-oriented, progressive, grey).

use mozjpeg::{ColorSpace, Compress, Marker};

use super::Body;
use crate::common;

pub(super) fn frame(
    name: &'static str,
    ext: &'static str,
    content_type: &'static str,
    bytes: Vec<u8>,
    status: u16,
    kind: Option<&'static str>,
) -> Body {
    Body {
        name,
        method: "POST",
        ext,
        route: "/v1/frames",
        content_type,
        bytes,
        status,
        kind,
    }
}

pub(super) fn cut(bytes: &[u8], percent: usize) -> Vec<u8> {
    bytes[..bytes.len() * percent / 100].to_vec()
}

pub(super) fn rgb_of_jpeg(jpg: &[u8]) -> (usize, usize, Vec<u8>) {
    let d = mozjpeg::Decompress::new_mem(jpg).unwrap();
    let (w, h) = (d.width(), d.height());
    let mut s = d.rgb().unwrap();
    let px = s.read_scanlines::<u8>().unwrap();
    s.finish().unwrap();
    (w, h, px)
}

fn encode_jpeg(
    w: usize,
    h: usize,
    px: &[u8],
    space: ColorSpace,
    progressive: bool,
    app1: Option<&[u8]>,
) -> Vec<u8> {
    let mut c = Compress::new(space);
    if progressive {
        c.set_progressive_mode();
    } else {
        c.set_fastest_defaults();
    }
    c.set_size(w, h);
    c.set_quality(90.0);
    let mut c = c.start_compress(Vec::new()).unwrap();
    if let Some(data) = app1 {
        c.write_marker(Marker::APP(1), data);
    }
    c.write_scanlines(px).unwrap();
    c.finish().unwrap()
}

fn png_chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    out.extend_from_slice(kind);
    out.extend_from_slice(data);
    let mut crc_input = kind.to_vec();
    crc_input.extend_from_slice(data);
    out.extend_from_slice(&crc32fast::hash(&crc_input).to_be_bytes());
    out
}

/// A PNG header (and optionally an empty-ish IDAT) declaring any size and depth.
fn png_header_only(w: u32, h: u32, depth: u8, color: u8, idat: Option<&[u8]>) -> Vec<u8> {
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, color, 0, 0, 0]);
    out.extend(png_chunk(b"IHDR", &ihdr));
    if let Some(d) = idat {
        out.extend(png_chunk(b"IDAT", d));
    }
    out.extend(png_chunk(b"IEND", &[]));
    out
}

pub(super) fn exif(orientation: u16) -> Vec<u8> {
    let mut t = b"Exif\0\0II*\0\x08\0\0\0\x01\0\x12\x01\x03\0\x01\0\0\0".to_vec();
    t.extend_from_slice(&orientation.to_le_bytes());
    t.extend_from_slice(&[0; 6]);
    t
}

pub(super) fn rotate_ccw(w: usize, h: usize, px: &[u8]) -> Vec<u8> {
    // Stored so that "rotate 90° clockwise" (orientation 6) displays it upright.
    let mut out = vec![0u8; px.len()];
    for y in 0..w {
        for x in 0..h {
            let src = (x * w + (w - 1 - y)) * 3;
            let dst = (y * h + x) * 3;
            out[dst..dst + 3].copy_from_slice(&px[src..src + 3]);
        }
    }
    out
}

/// Every case. Statuses are the contract, decided here, not read back from the server.
pub(super) fn cases() -> Vec<Body> {
    let jpg = common::fixture("astronaut.jpg");
    let png = common::fixture("astronaut_small_offcentre.png");
    let (w, h, px) = rgb_of_jpeg(&jpg);
    let progressive = encode_jpeg(w, h, &px, ColorSpace::JCS_RGB, true, None);
    let truncated = Some("truncated_image");
    let corrupt = Some("corrupt_image");
    let undecodable = Some("undecodable");
    let mut v = Vec::new();
    for (name, p) in [
        ("jpeg_cut_10", 10),
        ("jpeg_cut_25", 25),
        ("jpeg_cut_50", 50),
        ("jpeg_cut_60", 60),
        ("jpeg_cut_75", 75),
        ("jpeg_cut_90", 90),
        ("jpeg_cut_95", 95),
        ("jpeg_cut_99", 99),
    ] {
        v.push(frame(
            name,
            "jpg",
            "image/jpeg",
            cut(&jpg, p),
            422,
            truncated,
        ));
    }
    v.push(frame(
        "jpeg_cut_last_byte",
        "jpg",
        "image/jpeg",
        jpg[..jpg.len() - 1].to_vec(),
        422,
        truncated,
    ));
    for (name, p) in [
        ("jpeg_progressive_cut_30", 30),
        ("jpeg_progressive_cut_70", 70),
        ("jpeg_progressive_cut_97", 97),
    ] {
        v.push(frame(
            name,
            "jpg",
            "image/jpeg",
            cut(&progressive, p),
            422,
            truncated,
        ));
    }
    // The header claims 4000x4000 over the 512x512 data.
    let mut lying = encode_jpeg(w, h, &px, ColorSpace::JCS_RGB, false, None);
    let sof = lying.windows(2).position(|x| x == [0xFF, 0xC0]).unwrap();
    lying[sof + 5..sof + 9].copy_from_slice(&[0x0F, 0xA0, 0x0F, 0xA0]);
    v.push(frame(
        "jpeg_header_4000_over_512",
        "jpg",
        "image/jpeg",
        lying,
        422,
        corrupt,
    ));
    // The header claims 65535x65535: over max_pixels before anything is decoded.
    let mut huge = jpg.clone();
    let sof = huge
        .windows(2)
        .position(|x| x[0] == 0xFF && (x[1] == 0xC0 || x[1] == 0xC2))
        .unwrap();
    huge[sof + 5..sof + 9].copy_from_slice(&[0xFF, 0xFF, 0xFF, 0xFF]);
    v.push(frame(
        "jpeg_header_65535",
        "jpg",
        "image/jpeg",
        huge,
        422,
        Some("too_many_pixels"),
    ));
    let mut zero = jpg.clone();
    zero[sof + 5..sof + 7].copy_from_slice(&[0, 0]);
    v.push(frame(
        "jpeg_height_zero",
        "jpg",
        "image/jpeg",
        zero,
        422,
        Some("empty_image"),
    ));
    // Scan-data damage libjpeg would have papered over with a warning.
    let baseline = encode_jpeg(w, h, &px, ColorSpace::JCS_RGB, false, None);
    let sos = baseline
        .windows(2)
        .rposition(|x| x == [0xFF, 0xDA])
        .unwrap();
    for (name, at) in [
        ("jpeg_scan_marker_injected", 1usize),
        ("jpeg_scan_marker_injected_late", 3),
    ] {
        let mut bad = baseline.clone();
        let i = sos + (baseline.len() - sos) * at / 4;
        // An RST marker in the middle of the entropy-coded data without restart intervals.
        bad[i] = 0xFF;
        bad[i + 1] = 0xD3;
        v.push(frame(name, "jpg", "image/jpeg", bad, 422, corrupt));
    }
    v.push(frame(
        "jpeg_soi_only",
        "jpg",
        "image/jpeg",
        vec![0xFF, 0xD8],
        422,
        truncated,
    ));
    v.push(frame(
        "jpeg_soi_eoi",
        "jpg",
        "image/jpeg",
        vec![0xFF, 0xD8, 0xFF, 0xD9],
        422,
        undecodable,
    ));
    v.push(frame(
        "jpeg_header_only",
        "jpg",
        "image/jpeg",
        cut(&baseline, 1),
        422,
        truncated,
    ));
    // Valid but unusual JPEGs decode.
    let cmyk: Vec<u8> = px
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    v.push(frame(
        "jpeg_cmyk_adobe",
        "jpg",
        "image/jpeg",
        encode_jpeg(w, h, &cmyk, ColorSpace::JCS_CMYK, false, None),
        200,
        None,
    ));
    let mut ycck = Compress::new(ColorSpace::JCS_CMYK);
    ycck.set_fastest_defaults();
    ycck.set_color_space(ColorSpace::JCS_YCCK);
    ycck.set_size(w, h);
    ycck.set_quality(90.0);
    let mut ycck = ycck.start_compress(Vec::new()).unwrap();
    ycck.write_scanlines(&cmyk).unwrap();
    v.push(frame(
        "jpeg_ycck_adobe",
        "jpg",
        "image/jpeg",
        ycck.finish().unwrap(),
        200,
        None,
    ));
    v.push(frame(
        "jpeg_exif_orientation_6",
        "jpg",
        "image/jpeg",
        encode_jpeg(
            h,
            w,
            &rotate_ccw(w, h, &px),
            ColorSpace::JCS_RGB,
            false,
            Some(&exif(6)),
        ),
        200,
        None,
    ));
    v.push(frame(
        "jpeg_exif_garbage",
        "jpg",
        "image/jpeg",
        encode_jpeg(
            w,
            h,
            &px,
            ColorSpace::JCS_RGB,
            false,
            Some(b"Exif\0\0MM\0*\xFF\xFF\xFF\xFF"),
        ),
        200,
        None,
    ));
    v.push(frame(
        "jpeg_progressive_whole",
        "jpg",
        "image/jpeg",
        progressive.clone(),
        200,
        None,
    ));
    let grey: Vec<u8> = px.chunks_exact(3).map(|p| p[1]).collect();
    v.push(frame(
        "jpeg_greyscale",
        "jpg",
        "image/jpeg",
        encode_jpeg(w, h, &grey, ColorSpace::JCS_GRAYSCALE, false, None),
        200,
        None,
    ));
    // PNG.
    for (name, p) in [
        ("png_cut_5", 5),
        ("png_cut_50", 50),
        ("png_cut_90", 90),
        ("png_cut_99", 99),
    ] {
        v.push(frame(
            name,
            "png",
            "image/png",
            cut(&png, p),
            422,
            truncated,
        ));
    }
    let mut lying = png.clone();
    let hgt = u32::from_be_bytes([lying[20], lying[21], lying[22], lying[23]]);
    lying[20..24].copy_from_slice(&(hgt * 4).to_be_bytes());
    let crc = crc32fast::hash(&lying[12..29]);
    lying[29..33].copy_from_slice(&crc.to_be_bytes());
    v.push(frame(
        "png_header_4x_rows",
        "png",
        "image/png",
        lying,
        422,
        corrupt,
    ));
    let mut flipped = png.clone();
    let idat = flipped.windows(4).position(|x| x == b"IDAT").unwrap();
    flipped[idat + 100] ^= 0xFF;
    v.push(frame(
        "png_idat_crc_mismatch",
        "png",
        "image/png",
        flipped,
        422,
        corrupt,
    ));
    v.push(frame(
        "png_width_zero",
        "png",
        "image/png",
        png_header_only(0, 10, 8, 2, None),
        422,
        Some("empty_image"),
    ));
    v.push(frame(
        "png_bomb_20000_square",
        "png",
        "image/png",
        png_header_only(
            20_000,
            20_000,
            16,
            6,
            Some(&[0x78, 0x9C, 0x03, 0, 0, 0, 0, 1]),
        ),
        422,
        Some("too_many_pixels"),
    ));
    v.push(frame(
        "png_no_idat",
        "png",
        "image/png",
        png_header_only(64, 64, 8, 2, None),
        422,
        corrupt,
    ));
    v.push(frame(
        "png_signature_only",
        "png",
        "image/png",
        b"\x89PNG\r\n\x1a\n".to_vec(),
        422,
        truncated,
    ));
    v.push(frame(
        "png_first_chunk_not_ihdr",
        "png",
        "image/png",
        [&b"\x89PNG\r\n\x1a\n"[..], &png_chunk(b"tEXt", b"a\0b")].concat(),
        422,
        corrupt,
    ));
    v.push(frame(
        "png_whole",
        "png",
        "image/png",
        png.clone(),
        200,
        None,
    ));
    // Not an image at all, or not what the type says.
    v.push(frame(
        "gif_as_jpeg",
        "bin",
        "image/jpeg",
        b"GIF89a\x01\0\x01\0\0\0\0;".to_vec(),
        422,
        undecodable,
    ));
    v.push(frame(
        "text_as_png",
        "bin",
        "image/png",
        b"hello, world".to_vec(),
        422,
        undecodable,
    ));
    v.push(frame(
        "zeros_as_jpeg",
        "bin",
        "image/jpeg",
        vec![0; 4096],
        422,
        undecodable,
    ));
    v.push(frame(
        "png_as_jpeg_type",
        "png",
        "image/jpeg",
        png.clone(),
        422,
        undecodable,
    ));
    v.push(frame(
        "gif_type",
        "bin",
        "image/gif",
        b"GIF89a".to_vec(),
        415,
        Some("unsupported_media_type"),
    ));
    v.push(frame(
        "no_type_given",
        "bin",
        "",
        jpg.clone(),
        415,
        Some("unsupported_media_type"),
    ));
    v
}
