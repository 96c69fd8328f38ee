//! JPEG: a header walk of our own (size, progressive, EXIF orientation, Adobe transform)
//! that budgets memory before libjpeg allocates anything, and libjpeg-turbo's decoder
//! (the `mozjpeg` crate, islow IDCT, fancy upsampling: the pixels PIL and OpenCV produce)
//! with an error manager that turns libjpeg's *warnings* into refusals. libjpeg's default
//! is to warn and carry on: a file cut at 60 % decodes "successfully" with grey rows
//! below the cut, and a header claiming 4000×4000 over 512×512 data decodes as a mostly
//! grey 4000×4000 frame. Neither is a frame to steer a robot by.

use std::os::raw::c_int;

use mozjpeg::{ColorSpace, Decompress};
use mozjpeg_sys as ffi;

use super::image::{DecodeError, RgbImage};
use super::orientation::{parse_exif, Orientation};

/// What the JPEG header says, read without decoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JpegHeader {
    pub width: u32,
    pub height: u32,
    /// Colour components in the frame (1 grey, 3 YCbCr/RGB, 4 CMYK/YCCK).
    pub components: u8,
    /// Progressive (and lossless/hierarchical) JPEGs keep every coefficient until the
    /// last scan: 2 bytes per sample per component for the whole image.
    pub progressive: bool,
    pub orientation: Orientation,
    /// An Adobe APP14 segment: CMYK samples are stored inverted (Photoshop's convention).
    pub adobe: bool,
}

const FORMAT: &str = "JPEG";

fn truncated(message: impl Into<String>) -> DecodeError {
    DecodeError::Truncated {
        format: FORMAT,
        message: message.into(),
    }
}

fn undecodable(message: impl Into<String>) -> DecodeError {
    DecodeError::Undecodable {
        format: FORMAT,
        message: message.into(),
    }
}

/// Walks the markers from SOI to the first SOS.
///
/// ```
/// use posebridge::vision::jpeg::parse_header;
/// // SOI, SOF0 (8-bit, 2x3, 1 component), SOS.
/// let jpg = [0xFF, 0xD8, 0xFF, 0xC0, 0, 11, 8, 0, 2, 0, 3, 1, 1, 0x11, 0, 0xFF, 0xDA, 0, 2];
/// let h = parse_header(&jpg).unwrap();
/// assert_eq!((h.width, h.height, h.components, h.progressive), (3, 2, 1, false));
/// assert!(parse_header(&jpg[..9]).is_err()); // cut inside the frame header
/// ```
pub fn parse_header(bytes: &[u8]) -> Result<JpegHeader, DecodeError> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err(undecodable("no JPEG start-of-image marker"));
    }
    let mut pos = 2;
    let mut frame: Option<(u32, u32, u8, bool)> = None;
    let mut orientation = None;
    let mut adobe = false;
    loop {
        // Markers are 0xFF, optional 0xFF fill bytes, then the code.
        if bytes.get(pos) != Some(&0xFF) {
            return match bytes.get(pos) {
                None => Err(truncated("the data ends inside the header")),
                Some(b) => Err(DecodeError::Corrupt {
                    format: FORMAT,
                    message: format!("expected a marker at byte {pos}, found 0x{b:02X}"),
                }),
            };
        }
        while bytes.get(pos) == Some(&0xFF) {
            pos += 1;
        }
        let Some(&code) = bytes.get(pos) else {
            return Err(truncated("the data ends inside the header"));
        };
        pos += 1;
        match code {
            // Standalone markers carry no length.
            0x01 | 0xD0..=0xD7 => continue,
            0xD9 => return Err(undecodable("end of image before any scan")),
            _ => {}
        }
        let len = match bytes.get(pos..pos + 2) {
            Some(b) => usize::from(u16::from_be_bytes([b[0], b[1]])),
            None => return Err(truncated("the data ends inside the header")),
        };
        if len < 2 {
            return Err(DecodeError::Corrupt {
                format: FORMAT,
                message: format!("marker 0x{code:02X} has length {len}"),
            });
        }
        let Some(segment) = bytes.get(pos + 2..pos + len) else {
            return Err(truncated("the data ends inside the header"));
        };
        match code {
            // SOF0–SOF15 except DHT (C4), JPG (C8) and DAC (CC).
            0xC0..=0xCF if !matches!(code, 0xC4 | 0xC8 | 0xCC) => {
                if segment.len() < 6 {
                    return Err(truncated("frame header too short"));
                }
                let height = u32::from(u16::from_be_bytes([segment[1], segment[2]]));
                let width = u32::from(u16::from_be_bytes([segment[3], segment[4]]));
                // Only baseline/extended sequential Huffman frames are read one scan at a
                // time; everything else holds all coefficients.
                let progressive = !matches!(code, 0xC0 | 0xC1);
                frame.get_or_insert((width, height, segment[5], progressive));
            }
            0xE1 if orientation.is_none() && segment.starts_with(b"Exif\0\0") => {
                orientation = Some(parse_exif(segment));
            }
            0xEE if segment.starts_with(b"Adobe") => adobe = true,
            0xDA => {
                let Some((width, height, components, progressive)) = frame else {
                    return Err(undecodable("a scan before any frame header"));
                };
                return Ok(JpegHeader {
                    width,
                    height,
                    components,
                    progressive,
                    orientation: orientation.unwrap_or_default(),
                    adobe,
                });
            }
            _ => {}
        }
        pos += len;
    }
}

/// Why libjpeg stopped: its message code, the formatted message, and whether it was a
/// warning (which libjpeg would have carried on from).
struct Fault {
    code: c_int,
    message: String,
    warning: bool,
}

/// Warnings that say nothing about the pixels: an unusual JFIF version, a bad ICC chunk
/// (colour profiles are not applied), an unknown Adobe transform code (read as the default).
fn benign(code: c_int) -> bool {
    code == ffi::JWRN_JFIF_MAJOR as c_int
        || code == ffi::JWRN_BOGUS_ICC as c_int
        || code == ffi::JWRN_ADOBE_XFORM as c_int
}

fn message_of(cinfo: &mut ffi::jpeg_common_struct) -> String {
    // SAFETY: libjpeg calls our handlers with its own valid `cinfo`, whose `err` points to
    // the error manager installed below; `format_message` writes at most 80 bytes
    // (JMSG_LENGTH_MAX), NUL-terminated. Same pattern as the mozjpeg crate's own handler.
    unsafe {
        let Some(err) = cinfo.err.as_ref() else {
            return "libjpeg error".to_string();
        };
        let Some(format) = err.format_message else {
            return format!("libjpeg message {}", err.msg_code);
        };
        let buffer = [0u8; 80];
        format(cinfo, &buffer);
        let text = buffer.split(|&c| c == 0).next().unwrap_or_default();
        String::from_utf8_lossy(text).into_owned()
    }
}

extern "C-unwind" fn on_error(cinfo: &mut ffi::jpeg_common_struct) {
    // SAFETY: `err` is our manager (see `message_of`).
    let code = unsafe { cinfo.err.as_ref().map_or(0, |e| e.msg_code) };
    let message = message_of(cinfo);
    // resume_unwind skips the panic hook; mozjpeg-sys is built with `unwinding`, so the
    // unwind crosses the C frames and is caught in `decode`.
    std::panic::resume_unwind(Box::new(Fault {
        code,
        message,
        warning: false,
    }));
}

extern "C-unwind" fn on_message(cinfo: &mut ffi::jpeg_common_struct, level: c_int) {
    // Level -1 is a warning; 0 and up are trace messages.
    if level >= 0 {
        return;
    }
    // SAFETY: as in `on_error`.
    let code = unsafe { cinfo.err.as_ref().map_or(0, |e| e.msg_code) };
    if benign(code) {
        return;
    }
    let message = message_of(cinfo);
    std::panic::resume_unwind(Box::new(Fault {
        code,
        message,
        warning: true,
    }));
}

fn error_manager() -> ffi::jpeg_error_mgr {
    // SAFETY: a zeroed error manager is what `jpeg_std_error` expects to fill in.
    let mut err: ffi::jpeg_error_mgr = unsafe { std::mem::zeroed() };
    // SAFETY: `err` is a valid error manager, borrowed exclusively for the call.
    unsafe {
        ffi::jpeg_std_error(&mut err);
    }
    err.error_exit = Some(on_error);
    err.emit_message = Some(on_message);
    err
}

/// The long side below which the faster tiers do not DCT-scale a frame: the landmark
/// model reads a 256-pixel crop of the person, who is rarely less than half the frame,
/// so a frame decoded at this size still gives it about as many pixels as it reads
/// (docs/performance.md measures what the scaling costs in keypoint error).
pub const DCT_MIN_LONG_SIDE: u32 = 640;

/// libjpeg-turbo's DCT scaling: the smallest `n` in 1..=8 for which a `width` × `height`
/// frame decoded at n/8 keeps its long side at `min_long_side` or more (8: no scaling).
/// The IDCT then computes only the coefficients it needs, so decoding costs roughly in
/// proportion to the output.
///
/// ```
/// use posebridge::vision::jpeg::{dct_scale, scaled_size};
/// assert_eq!(dct_scale(810, 1080, 640), 5); // 507×675
/// assert_eq!(scaled_size(810, 1080, 5), (507, 675));
/// assert_eq!(dct_scale(640, 480, 640), 8); // never below the minimum
/// assert_eq!(dct_scale(4000, 3000, 640), 2); // 1000×750
/// ```
pub fn dct_scale(width: u32, height: u32, min_long_side: u32) -> u8 {
    let long = width.max(height);
    (1..=8u8)
        .find(|&n| scaled_side(long, n) >= min_long_side)
        .unwrap_or(8)
}

/// The size libjpeg decodes a `width` × `height` frame to at scale `numerator`/8 (each side
/// rounded up, as `jpeg_calc_output_dimensions` does).
pub fn scaled_size(width: u32, height: u32, numerator: u8) -> (u32, u32) {
    (
        scaled_side(width, numerator),
        scaled_side(height, numerator),
    )
}

fn scaled_side(side: u32, numerator: u8) -> u32 {
    (u64::from(side) * u64::from(numerator)).div_ceil(8) as u32
}

/// Decodes to RGB (CMYK and YCCK converted), refusing any warning but the benign ones.
/// `header` is [`parse_header`]'s reading of the same bytes; orientation is left to the
/// caller.
pub fn decode(bytes: &[u8], header: &JpegHeader) -> Result<RgbImage, DecodeError> {
    decode_scaled(bytes, header, 8)
}

/// [`decode`] at `numerator`/8 of the size ([`dct_scale`]; 8 is the full size, and what
/// PIL and OpenCV decode bit for bit; anything else is libjpeg-turbo's scaled IDCT).
pub fn decode_scaled(
    bytes: &[u8],
    header: &JpegHeader,
    numerator: u8,
) -> Result<RgbImage, DecodeError> {
    if !(1..=8).contains(&numerator) {
        return Err(undecodable(format!(
            "DCT scale {numerator}/8 is not one of 1/8 to 8/8"
        )));
    }
    let outcome = std::panic::catch_unwind(|| decode_unchecked(bytes, header, numerator));
    match outcome {
        Ok(result) => result,
        Err(payload) => Err(match payload.downcast::<Fault>() {
            Ok(fault) => classify(bytes, header, &fault),
            Err(_) => DecodeError::Corrupt {
                format: FORMAT,
                message: "libjpeg stopped".to_string(),
            },
        }),
    }
}

/// Data that ends early in a file that still ends with EOI was cut short by its *header*
/// (it promises more rows than the data holds); otherwise the file itself was cut.
fn classify(bytes: &[u8], header: &JpegHeader, fault: &Fault) -> DecodeError {
    let ends_early = fault.code == ffi::JWRN_JPEG_EOF as c_int
        || fault.code == ffi::JWRN_HIT_MARKER as c_int
        || fault.code == ffi::JERR_INPUT_EOF as c_int;
    let has_eoi = bytes.ends_with(&[0xFF, 0xD9]);
    if ends_early && !has_eoi {
        truncated(format!(
            "the data ends before the image does ({})",
            fault.message
        ))
    } else if ends_early {
        DecodeError::Corrupt {
            format: FORMAT,
            message: format!(
                "the image data ends before the {}x{} the header declares ({})",
                header.width, header.height, fault.message
            ),
        }
    } else if fault.warning {
        DecodeError::Corrupt {
            format: FORMAT,
            message: fault.message.clone(),
        }
    } else {
        undecodable(fault.message.clone())
    }
}

fn decode_unchecked(
    bytes: &[u8],
    header: &JpegHeader,
    numerator: u8,
) -> Result<RgbImage, DecodeError> {
    let io = |e: std::io::Error| undecodable(e.to_string());
    let mut dec = Decompress::builder()
        .with_err(error_manager())
        .from_mem(bytes)
        .map_err(io)?;
    let (width, height) = (dec.width() as u32, dec.height() as u32);
    if (width, height) != (header.width, header.height) {
        return Err(DecodeError::Corrupt {
            format: FORMAT,
            message: format!(
                "two frame headers: {}x{} and {width}x{height}",
                header.width, header.height
            ),
        });
    }
    let cmyk = matches!(
        dec.color_space(),
        ColorSpace::JCS_CMYK | ColorSpace::JCS_YCCK
    );
    if numerator != 8 {
        dec.scale(numerator);
    }
    let (width, height) = scaled_size(width, height, numerator);
    let (w, h) = (width as usize, height as usize);
    let pixels = if cmyk {
        // libjpeg converts YCCK to CMYK but not CMYK to RGB: read a row at a time and
        // convert, so no whole-image CMYK buffer exists.
        let mut started = dec.to_colorspace(ColorSpace::JCS_CMYK).map_err(io)?;
        let mut out = vec![0u8; w * h * 3];
        let mut row = vec![0u8; w * 4];
        for line in out.chunks_exact_mut(w * 3) {
            started.read_scanlines_into::<u8>(&mut row).map_err(io)?;
            cmyk_to_rgb(&row, line, header.adobe);
        }
        started.finish().map_err(io)?;
        out
    } else {
        let mut started = dec.rgb().map_err(io)?;
        let pixels = started.read_scanlines::<u8>().map_err(io)?;
        started.finish().map_err(io)?;
        pixels
    };
    if pixels.len() != w * h * 3 {
        return Err(truncated(format!(
            "the decoder returned {} bytes for {width}x{height}",
            pixels.len()
        )));
    }
    Ok(RgbImage {
        width,
        height,
        pixels,
    })
}

/// CMYK to RGB as browsers and PIL do it, without a colour profile: with an Adobe
/// segment the samples are stored inverted (255 = no ink), so R = C·K/255; without one,
/// R = (255−C)(255−K)/255.
///
/// ```
/// use posebridge::vision::jpeg::cmyk_to_rgb;
/// let mut rgb = [0u8; 6];
/// // Adobe (inverted) no ink, then full black.
/// cmyk_to_rgb(&[255, 255, 255, 255, 255, 255, 255, 0], &mut rgb, true);
/// assert_eq!(rgb, [255, 255, 255, 0, 0, 0]);
/// // Plain: no ink is white.
/// cmyk_to_rgb(&[0, 0, 0, 0, 0, 255, 0, 0], &mut rgb, false);
/// assert_eq!(rgb, [255, 255, 255, 255, 0, 255]);
/// ```
pub fn cmyk_to_rgb(cmyk: &[u8], rgb: &mut [u8], adobe: bool) {
    for (src, dst) in cmyk.chunks_exact(4).zip(rgb.chunks_exact_mut(3)) {
        let ink = |v: u8| {
            if adobe {
                u32::from(v)
            } else {
                255 - u32::from(v)
            }
        };
        let k = ink(src[3]);
        for c in 0..3 {
            dst[c] = ((ink(src[c]) * k + 127) / 255) as u8;
        }
    }
}
