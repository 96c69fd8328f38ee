//! PNG: the header read by a chunk walk of our own (size, colour type, `eXIf`
//! orientation) so memory is budgeted first, then the `png` crate decoding straight to
//! 8 bits a sample (16-bit samples keep their high byte, as OpenCV and PIL read them) into
//! one buffer that is turned into RGB in place. A 4000×4000 16-bit RGBA file therefore
//! peaks at 64 MB (4 bytes a pixel) rather than the 176 MB of a 16-bit decode and a copy.

use std::io::Cursor;

use super::image::{DecodeError, FrameFormat, FrameHeader, RgbImage};
use super::orientation::{parse_exif, Orientation};

const FORMAT: &str = "PNG";
const SIGNATURE: &[u8; 8] = b"\x89PNG\r\n\x1a\n";

fn truncated(message: impl Into<String>) -> DecodeError {
    DecodeError::Truncated {
        format: FORMAT,
        message: message.into(),
    }
}

/// Reads IHDR and any `eXIf` before the image data.
///
/// ```
/// use posebridge::vision::png::probe;
/// let mut png = b"\x89PNG\r\n\x1a\n\0\0\0\x0dIHDR".to_vec();
/// png.extend_from_slice(&[0, 0, 0, 4, 0, 0, 0, 2, 16, 6, 0, 0, 0, 0, 0, 0, 0]);
/// png.extend_from_slice(b"\0\0\0\0IDAT"); // the image data starts: the header is read
/// let h = probe(&png).unwrap();
/// // 4x2 RGBA at 16 bits decodes to 8-bit RGBA: 4 bytes a pixel at the peak.
/// // Plus two raw rows for the filters: 4 pixels x 8 bytes + the filter byte.
/// assert_eq!((h.width, h.height, h.peak_bytes), (4, 2, 4 * 2 * 4 + 2 * 33));
/// assert!(probe(&png[..20]).is_err());
/// ```
pub fn probe(bytes: &[u8]) -> Result<FrameHeader, DecodeError> {
    let Some(mut rest) = bytes.strip_prefix(SIGNATURE) else {
        return Err(DecodeError::Undecodable {
            format: FORMAT,
            message: "no PNG signature".to_string(),
        });
    };
    let mut ihdr: Option<(u32, u32, u8, u8)> = None;
    let mut orientation = Orientation::Upright;
    loop {
        let (Some(len), Some(kind)) = (rest.get(..4), rest.get(4..8)) else {
            return Err(truncated("the data ends inside the header"));
        };
        let len = u32::from_be_bytes([len[0], len[1], len[2], len[3]]) as usize;
        if ihdr.is_some() && (kind == b"IDAT" || kind == b"IEND") {
            break;
        }
        let Some(data) = rest.get(8..8 + len) else {
            return Err(truncated("the data ends inside a header chunk"));
        };
        match (kind, ihdr) {
            (b"IHDR", None) if len == 13 => {
                let w = u32::from_be_bytes([data[0], data[1], data[2], data[3]]);
                let h = u32::from_be_bytes([data[4], data[5], data[6], data[7]]);
                ihdr = Some((w, h, data[8], data[9]));
            }
            (_, None) => {
                return Err(DecodeError::Corrupt {
                    format: FORMAT,
                    message: "the first chunk is not a 13-byte IHDR".to_string(),
                })
            }
            (b"eXIf", Some(_)) => orientation = parse_exif(data),
            _ => {}
        }
        // Length, type, data, CRC.
        rest = rest.get(12 + len..).unwrap_or_default();
        if rest.is_empty() {
            return Err(truncated("the data ends before the image data"));
        }
    }
    let Some((width, height, bit_depth, color_type)) = ihdr else {
        return Err(truncated("no IHDR"));
    };
    // Channels after expanding palettes and transparency to 8-bit samples: grey → grey +
    // alpha, RGB and palette → RGBA at most.
    let expanded: u64 = match color_type {
        0 | 4 => 2,
        _ => 4,
    };
    let samples: u64 = match color_type {
        0 | 3 => 1,
        4 => 2,
        2 => 3,
        _ => 4,
    };
    // Saturating: a header may claim 2^32-1 on each side (found by fuzzing); the pixel
    // limit refuses such a frame right after, but the estimate must not wrap first.
    let pixels = u64::from(width).saturating_mul(u64::from(height));
    // The decoder's two raw rows (current and previous, for the filters).
    let row = (u64::from(width) * samples * u64::from(bit_depth.max(1))).div_ceil(8) + 1;
    Ok(FrameHeader {
        format: FrameFormat::Png,
        width,
        height,
        peak_bytes: pixels
            .saturating_mul(expanded.max(3))
            .saturating_add(2 * row),
        orientation,
    })
}

/// Whether the last chunk is IEND: if not, the file was cut.
fn ends_with_iend(bytes: &[u8]) -> bool {
    bytes.len() >= 12 && &bytes[bytes.len() - 8..bytes.len() - 4] == b"IEND"
}

fn classify(bytes: &[u8], e: png::DecodingError) -> DecodeError {
    match e {
        png::DecodingError::IoError(ref io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
            truncated(e.to_string())
        }
        png::DecodingError::IoError(_) | png::DecodingError::Format(_)
            if !ends_with_iend(bytes) =>
        {
            truncated(e.to_string())
        }
        png::DecodingError::IoError(_) | png::DecodingError::Format(_) => DecodeError::Corrupt {
            format: FORMAT,
            message: e.to_string(),
        },
        png::DecodingError::Parameter(_) | png::DecodingError::LimitsExceeded => {
            DecodeError::Undecodable {
                format: FORMAT,
                message: e.to_string(),
            }
        }
    }
}

/// Decodes the first frame to RGB (alpha dropped, as OpenCV's `imread` does).
pub fn decode(bytes: &[u8]) -> Result<RgbImage, DecodeError> {
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder.read_info().map_err(|e| classify(bytes, e))?;
    let size = reader
        .output_buffer_size()
        .ok_or(DecodeError::Undecodable {
            format: FORMAT,
            message: "image too large to address".to_string(),
        })?;
    let mut buffer = vec![0u8; size];
    let info = reader
        .next_frame(&mut buffer)
        .map_err(|e| classify(bytes, e))?;
    let (width, height) = (info.width, info.height);
    let pixels = width as usize * height as usize;
    let channels = info.color_type.samples();
    buffer.truncate(pixels * channels);
    Ok(RgbImage {
        width,
        height,
        pixels: to_rgb_in_place(buffer, channels, pixels),
    })
}

/// Turns packed 8-bit grey, grey+alpha, RGB or RGBA into RGB in the same allocation
/// (growing it for grey), dropping alpha.
///
/// ```
/// use posebridge::vision::png::to_rgb_in_place;
/// assert_eq!(to_rgb_in_place(vec![1, 2, 3, 9, 4, 5, 6, 9], 4, 2), vec![1, 2, 3, 4, 5, 6]);
/// assert_eq!(to_rgb_in_place(vec![7, 9, 8, 9], 2, 2), vec![7, 7, 7, 8, 8, 8]);
/// assert_eq!(to_rgb_in_place(vec![7, 8], 1, 2), vec![7, 7, 7, 8, 8, 8]);
/// ```
pub fn to_rgb_in_place(mut buf: Vec<u8>, channels: usize, pixels: usize) -> Vec<u8> {
    match channels {
        3 => {}
        4 => {
            // Front to back: the write index never passes the read index.
            for i in 0..pixels {
                buf.copy_within(i * 4..i * 4 + 3, i * 3);
            }
        }
        _ => {
            // Grey (+ alpha): grow, then back to front so no sample is overwritten unread.
            buf.resize(pixels * 3, 0);
            for i in (0..pixels).rev() {
                let g = buf[i * channels];
                buf[i * 3..i * 3 + 3].fill(g);
            }
        }
    }
    buf.truncate(pixels * 3);
    buf
}
