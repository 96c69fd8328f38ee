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

    fn image_format(self) -> ImageFormat {
        match self {
            Self::Jpeg => ImageFormat::Jpeg,
            Self::Png => ImageFormat::Png,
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
    let name = match format {
        FrameFormat::Jpeg => "JPEG",
        FrameFormat::Png => "PNG",
    };
    let undecodable = |e: image::ImageError| DecodeError::Undecodable {
        format: name,
        message: e.to_string(),
    };
    let reader = || {
        let mut r = ImageReader::with_format(Cursor::new(bytes), format.image_format());
        let mut limits = Limits::default();
        // RGBA at 16 bits is the largest layout a decoder may allocate: 8 bytes a pixel.
        limits.max_alloc = Some(max_pixels.saturating_mul(8).max(1 << 20));
        r.limits(limits);
        r
    };
    let (width, height) = reader().into_dimensions().map_err(undecodable)?;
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
