//! Frame decoding with limits checked before any pixel buffer is allocated: [`probe`]
//! reads the header (size, orientation, the decoder's peak memory) so the caller can
//! budget it, [`decode_probed`] decodes, refusing truncated and corrupt data, and applies
//! EXIF orientation.

use super::orientation::{self, Orientation};
use super::{jpeg, png};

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

    /// The format's name in messages.
    pub fn name(self) -> &'static str {
        match self {
            Self::Jpeg => "JPEG",
            Self::Png => "PNG",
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
    /// Not an image this service reads (wrong signature, unsupported encoding).
    #[error("could not decode the {format} image: {message}")]
    Undecodable {
        format: &'static str,
        message: String,
    },
    /// The file was cut: its data ends before the image does.
    #[error("the {format} image is truncated: {message}")]
    Truncated {
        format: &'static str,
        message: String,
    },
    /// The data is damaged, or disagrees with the header (e.g. fewer rows than declared).
    #[error("the {format} image is corrupt: {message}")]
    Corrupt {
        format: &'static str,
        message: String,
    },
}

impl DecodeError {
    /// The stable error kind clients see.
    pub fn kind(&self) -> &'static str {
        match self {
            DecodeError::TooManyPixels { .. } => "too_many_pixels",
            DecodeError::Empty { .. } => "empty_image",
            DecodeError::Undecodable { .. } => "undecodable",
            DecodeError::Truncated { .. } => "truncated_image",
            DecodeError::Corrupt { .. } => "corrupt_image",
        }
    }
}

/// What a frame's header promises, read without decoding: enough to budget memory
/// before the decoder allocates anything.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameHeader {
    pub format: FrameFormat,
    /// Stored (pre-orientation) size.
    pub width: u32,
    pub height: u32,
    /// The most bytes decoding this frame holds at once, RGB output included.
    pub peak_bytes: u64,
    pub orientation: Orientation,
}

impl FrameHeader {
    /// The frame's size once upright (EXIF orientation applied), at full resolution.
    pub fn upright_size(&self) -> (u32, u32) {
        if self.orientation.swaps_axes() {
            (self.height, self.width)
        } else {
            (self.width, self.height)
        }
    }
}

/// Reads a frame's header and checks its size, allocating nothing in proportion to it.
///
/// ```
/// use posebridge::vision::image::{probe, DecodeError, FrameFormat};
/// let jpg = [0xFF, 0xD8, 0xFF, 0xC0, 0, 11, 8, 0, 2, 0, 3, 1, 1, 0x11, 0, 0xFF, 0xDA, 0, 2];
/// let h = probe(&jpg, FrameFormat::Jpeg, 100).unwrap();
/// assert_eq!((h.width, h.height, h.peak_bytes), (3, 2, 18));
/// assert!(matches!(probe(&jpg, FrameFormat::Jpeg, 5), Err(DecodeError::TooManyPixels { .. })));
/// ```
pub fn probe(
    bytes: &[u8],
    format: FrameFormat,
    max_pixels: u64,
) -> Result<FrameHeader, DecodeError> {
    let header = match format {
        FrameFormat::Jpeg => {
            let h = jpeg::parse_header(bytes)?;
            let pixels = u64::from(h.width) * u64::from(h.height);
            // Progressive: 2-byte coefficients for every sample of every component.
            let coefficients = if h.progressive {
                pixels * 2 * u64::from(h.components)
            } else {
                0
            };
            FrameHeader {
                format,
                width: h.width,
                height: h.height,
                peak_bytes: pixels * 3 + coefficients,
                orientation: h.orientation,
            }
        }
        FrameFormat::Png => png::probe(bytes)?,
    };
    check_size(header.width, header.height, max_pixels)?;
    let rotated = if header.orientation == Orientation::Upright {
        0
    } else {
        u64::from(header.width) * u64::from(header.height) * 3
    };
    Ok(FrameHeader {
        peak_bytes: header.peak_bytes.saturating_add(rotated),
        ..header
    })
}

/// Decodes a JPEG or PNG frame to upright RGB, refusing images over `max_pixels` from
/// their header, and truncated or corrupt data.
///
/// ```
/// use posebridge::vision::image::{decode, DecodeError, FrameFormat};
/// // Garbage is refused with a message, never a panic; the pixel limit is read from the
/// // header before any pixel buffer exists.
/// assert!(matches!(decode(b"nope", FrameFormat::Jpeg, 10), Err(DecodeError::Undecodable { .. })));
/// ```
pub fn decode(bytes: &[u8], format: FrameFormat, max_pixels: u64) -> Result<RgbImage, DecodeError> {
    let header = probe(bytes, format, max_pixels)?;
    decode_probed(bytes, &header)
}

/// [`decode`] for a frame already [`probe`]d (and its memory reserved).
pub fn decode_probed(bytes: &[u8], header: &FrameHeader) -> Result<RgbImage, DecodeError> {
    decode_probed_scaled(bytes, header, None)
}

/// [`decode_probed`], a JPEG DCT-scaled down to no less than `min_long_side` on its long
/// side when that is given ([`jpeg::dct_scale`]; PNG has no such decode and comes at full
/// size). The image is the whole frame at a lower resolution: normalised coordinates in
/// it are those of the full frame.
pub fn decode_probed_scaled(
    bytes: &[u8],
    header: &FrameHeader,
    min_long_side: Option<u32>,
) -> Result<RgbImage, DecodeError> {
    let (stored, expected) = match header.format {
        FrameFormat::Jpeg => {
            let n =
                min_long_side.map_or(8, |min| jpeg::dct_scale(header.width, header.height, min));
            let image = jpeg::decode_scaled(bytes, &jpeg::parse_header(bytes)?, n)?;
            (image, jpeg::scaled_size(header.width, header.height, n))
        }
        FrameFormat::Png => (png::decode(bytes)?, (header.width, header.height)),
    };
    if (stored.width, stored.height) != expected {
        return Err(DecodeError::Corrupt {
            format: header.format.name(),
            message: "the decoded size differs from the header".to_string(),
        });
    }
    Ok(orientation::apply(stored, header.orientation))
}

/// Refuses an image over `max_pixels` or with a zero side.
///
/// ```
/// use posebridge::vision::image::check_size;
/// assert!(check_size(100, 100, 10_000).is_ok());
/// assert!(check_size(100, 101, 10_000).is_err());
/// assert!(check_size(0, 5, 10_000).is_err());
/// ```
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
