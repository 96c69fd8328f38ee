//! Frame decoding with limits checked before any pixel buffer is allocated.

use std::io::Cursor;

use image::{ImageFormat, ImageReader, Limits};

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

/// The encodings a frame may arrive in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameFormat {
    Jpeg,
    Png,
}

impl FrameFormat {
    /// The format from the file signature (JPEG `FF D8 FF`, PNG `89 50 4E 47 …`).
    ///
    /// ```
    /// use posebridge::vision::image::FrameFormat;
    /// assert_eq!(FrameFormat::sniff(&[0xFF, 0xD8, 0xFF, 0xE0]), Some(FrameFormat::Jpeg));
    /// assert_eq!(FrameFormat::sniff(b"\x89PNG\r\n\x1a\n...."), Some(FrameFormat::Png));
    /// assert_eq!(FrameFormat::sniff(b"GIF89a"), None);
    /// ```
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(&[0xFF, 0xD8, 0xFF]) {
            Some(Self::Jpeg)
        } else if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
            Some(Self::Png)
        } else {
            None
        }
    }

    /// Parses a media type (parameters ignored); `None` for anything but JPEG and PNG.
    ///
    /// ```
    /// use posebridge::vision::image::FrameFormat;
    /// assert_eq!(FrameFormat::from_media_type("image/jpeg"), Some(FrameFormat::Jpeg));
    /// assert_eq!(FrameFormat::from_media_type("Image/PNG; q=1"), Some(FrameFormat::Png));
    /// assert_eq!(FrameFormat::from_media_type("image/gif"), None);
    /// ```
    pub fn from_media_type(media_type: &str) -> Option<Self> {
        let essence = media_type.split(';').next()?.trim().to_ascii_lowercase();
        match essence.as_str() {
            "image/jpeg" | "image/jpg" | "image/pjpeg" => Some(Self::Jpeg),
            "image/png" => Some(Self::Png),
            _ => None,
        }
    }
}

/// Why a frame could not be decoded.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum DecodeError {
    #[error("image is {width}x{height} = {pixels} pixels, over the limit of {limit}")]
    TooManyPixels {
        width: u32,
        height: u32,
        pixels: u64,
        limit: u64,
    },
    #[error("image has a zero dimension ({width}x{height})")]
    Empty { width: u32, height: u32 },
    #[error("could not decode the {format} image: {message}")]
    Undecodable {
        format: &'static str,
        message: String,
    },
}

/// Decodes a JPEG or PNG frame to RGB, refusing images over `max_pixels` from their header.
///
/// ```
/// use posebridge::vision::image::{decode, DecodeError, FrameFormat};
/// // Garbage is refused with a message, never a panic; the pixel limit is read from the
/// // header before any pixel buffer exists.
/// assert!(matches!(decode(b"nope", FrameFormat::Jpeg, 10), Err(DecodeError::Undecodable { .. })));
/// ```
pub fn decode(bytes: &[u8], format: FrameFormat, max_pixels: u64) -> Result<RgbImage, DecodeError> {
    match format {
        FrameFormat::Jpeg => decode_jpeg(bytes, max_pixels),
        FrameFormat::Png => decode_png(bytes, max_pixels),
    }
}

/// Refuses an image over `max_pixels` or with a zero side.
pub fn check_size(width: u32, height: u32, max_pixels: u64) -> Result<(), DecodeError> {
    let pixels = width as u64 * height as u64;
    if pixels > max_pixels {
        return Err(DecodeError::TooManyPixels {
            width,
            height,
            pixels,
            limit: max_pixels,
        });
    }
    if pixels == 0 {
        return Err(DecodeError::Empty { width, height });
    }
    Ok(())
}

/// JPEG through libjpeg-turbo's decoder (islow IDCT, fancy upsampling): the pixels PIL and
/// OpenCV produce, which is what MediaPipe's own users feed it. A pure-Rust decoder
/// differs by up to 4 grey levels, which moved MediaPipe's own landmarks by 2 % of the
/// image on a bust.
fn decode_jpeg(bytes: &[u8], max_pixels: u64) -> Result<RgbImage, DecodeError> {
    let undecodable = |message: String| DecodeError::Undecodable {
        format: "JPEG",
        message,
    };
    // libjpeg reports fatal errors by unwinding through the wrapper; catch them here.
    let outcome = std::panic::catch_unwind(|| -> Result<RgbImage, DecodeError> {
        let header = mozjpeg::Decompress::new_mem(bytes).map_err(|e| undecodable(e.to_string()))?;
        let (width, height) = (header.width() as u32, header.height() as u32);
        check_size(width, height, max_pixels)?;
        let mut started = header.rgb().map_err(|e| undecodable(e.to_string()))?;
        let pixels = started
            .read_scanlines::<u8>()
            .map_err(|e| undecodable(e.to_string()))?;
        started.finish().map_err(|e| undecodable(e.to_string()))?;
        if pixels.len() != width as usize * height as usize * 3 {
            return Err(undecodable(format!(
                "decoder returned {} bytes for {width}x{height}",
                pixels.len()
            )));
        }
        Ok(RgbImage {
            width,
            height,
            pixels,
        })
    });
    outcome.unwrap_or_else(|payload| {
        let message = payload
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_else(|| "libjpeg error".to_string());
        Err(undecodable(message))
    })
}

fn decode_png(bytes: &[u8], max_pixels: u64) -> Result<RgbImage, DecodeError> {
    let undecodable = |e: image::ImageError| DecodeError::Undecodable {
        format: "PNG",
        message: e.to_string(),
    };
    let reader = || {
        let mut r = ImageReader::with_format(Cursor::new(bytes), ImageFormat::Png);
        let mut limits = Limits::default();
        // RGBA at 16 bits is the largest layout the decoder may allocate: 8 bytes a pixel.
        limits.max_alloc = Some(max_pixels.saturating_mul(8).max(1 << 20));
        r.limits(limits);
        r
    };
    let (width, height) = reader().into_dimensions().map_err(undecodable)?;
    check_size(width, height, max_pixels)?;
    let decoded = reader().decode().map_err(undecodable)?.into_rgb8();
    Ok(RgbImage {
        width,
        height,
        pixels: decoded.into_raw(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn encode_png(w: u32, h: u32) -> Vec<u8> {
        let img = image::RgbImage::from_pixel(w, h, image::Rgb([1, 2, 3]));
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, ImageFormat::Png).unwrap();
        out.into_inner()
    }

    #[test]
    fn pixel_limit_is_checked_from_the_header() {
        let png = encode_png(100, 100);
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
    }

    #[test]
    fn jpeg_limits_and_garbage() {
        let img = image::RgbImage::from_pixel(40, 30, image::Rgb([200, 100, 50]));
        let mut jpg = Cursor::new(Vec::new());
        img.write_to(&mut jpg, ImageFormat::Jpeg).unwrap();
        let jpg = jpg.into_inner();
        let ok = decode(&jpg, FrameFormat::Jpeg, 1200).unwrap();
        assert_eq!((ok.width, ok.height, ok.pixels.len()), (40, 30, 3600));
        assert!(matches!(
            decode(&jpg, FrameFormat::Jpeg, 1199),
            Err(DecodeError::TooManyPixels { .. })
        ));
        assert!(matches!(
            decode(&jpg[..20], FrameFormat::Jpeg, 1200),
            Err(DecodeError::Undecodable { .. })
        ));
        assert!(matches!(
            decode(&encode_png(4, 4), FrameFormat::Jpeg, 1200),
            Err(DecodeError::Undecodable { .. })
        ));
    }

    #[test]
    fn wrong_format_and_truncation_are_errors() {
        let png = encode_png(10, 10);
        assert!(matches!(
            decode(&png, FrameFormat::Jpeg, 1000),
            Err(DecodeError::Undecodable { .. })
        ));
        assert!(matches!(
            decode(&png[..png.len() / 2], FrameFormat::Png, 1000),
            Err(DecodeError::Undecodable { .. })
        ));
        assert!(matches!(
            decode(&[], FrameFormat::Png, 1000),
            Err(DecodeError::Undecodable { .. })
        ));
    }
}
