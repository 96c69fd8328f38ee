//! EXIF orientation: read from the TIFF structure of a JPEG APP1 `Exif` segment or a PNG
//! `eXIf` chunk, and applied to the decoded pixels the way browsers show the image
//! (CSS `image-orientation: from-image`, the default since 2020), so a phone photo tagged
//! "rotate 90° clockwise" is analysed upright and keypoints are in the displayed frame.

use super::image::RgbImage;

/// The eight EXIF orientations (tag 0x0112). The name says what must be done to the
/// stored pixels to display them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Orientation {
    /// 1: stored upright.
    #[default]
    Upright,
    /// 2: mirror left–right.
    MirrorHorizontal,
    /// 3: rotate 180°.
    Rotate180,
    /// 4: mirror top–bottom.
    MirrorVertical,
    /// 5: mirror along the main diagonal (transpose).
    Transpose,
    /// 6: rotate 90° clockwise.
    Rotate90,
    /// 7: mirror along the anti-diagonal (transverse).
    Transverse,
    /// 8: rotate 270° clockwise (90° counter-clockwise).
    Rotate270,
}

impl Orientation {
    /// The orientation for an EXIF tag value; values outside 1–8 read as upright, as
    /// browsers treat them.
    ///
    /// ```
    /// use posebridge::vision::orientation::Orientation;
    /// assert_eq!(Orientation::from_exif(6), Orientation::Rotate90);
    /// assert_eq!(Orientation::from_exif(1), Orientation::Upright);
    /// assert_eq!(Orientation::from_exif(0), Orientation::Upright);
    /// assert_eq!(Orientation::from_exif(9), Orientation::Upright);
    /// ```
    pub fn from_exif(value: u16) -> Self {
        match value {
            2 => Self::MirrorHorizontal,
            3 => Self::Rotate180,
            4 => Self::MirrorVertical,
            5 => Self::Transpose,
            6 => Self::Rotate90,
            7 => Self::Transverse,
            8 => Self::Rotate270,
            _ => Self::Upright,
        }
    }

    /// Whether displaying swaps width and height.
    pub fn swaps_axes(self) -> bool {
        matches!(
            self,
            Self::Transpose | Self::Rotate90 | Self::Transverse | Self::Rotate270
        )
    }
}

/// Reads the orientation tag from EXIF data: a TIFF header (`II*\0` or `MM\0*`), optionally
/// preceded by the `Exif\0\0` prefix of a JPEG APP1 segment. Anything malformed reads as
/// upright: orientation is a display hint, and a broken hint must not refuse a frame.
///
/// ```
/// use posebridge::vision::orientation::{parse_exif, Orientation};
/// // Little-endian TIFF, IFD0 at 8 with one entry: 0x0112 SHORT 1 = 6.
/// let exif = [b'I', b'I', 42, 0, 8, 0, 0, 0, 1, 0, 0x12, 0x01, 3, 0, 1, 0, 0, 0, 6, 0, 0, 0];
/// assert_eq!(parse_exif(&exif), Orientation::Rotate90);
/// assert_eq!(parse_exif(&exif[..15]), Orientation::Upright); // cut inside the entry
/// assert_eq!(parse_exif(b"garbage"), Orientation::Upright);
/// ```
pub fn parse_exif(data: &[u8]) -> Orientation {
    let tiff = data.strip_prefix(b"Exif\0\0").unwrap_or(data);
    read_orientation(tiff).map_or(Orientation::Upright, Orientation::from_exif)
}

fn read_orientation(tiff: &[u8]) -> Option<u16> {
    let little = match tiff.get(..4)? {
        [b'I', b'I', 42, 0] => true,
        [b'M', b'M', 0, 42] => false,
        _ => return None,
    };
    let u16_at = |at: usize| -> Option<u16> {
        let b = tiff.get(at..at.checked_add(2)?)?;
        Some(if little {
            u16::from_le_bytes([b[0], b[1]])
        } else {
            u16::from_be_bytes([b[0], b[1]])
        })
    };
    let u32_at = |at: usize| -> Option<u32> {
        let b = tiff.get(at..at.checked_add(4)?)?;
        let b = [b[0], b[1], b[2], b[3]];
        Some(if little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    };
    let ifd = usize::try_from(u32_at(4)?).ok()?;
    let entries = u16_at(ifd)?;
    for i in 0..usize::from(entries) {
        let entry = ifd.checked_add(2)?.checked_add(i.checked_mul(12)?)?;
        // Tag 0x0112, type SHORT (3), count 1: the value sits in the entry itself.
        if u16_at(entry)? == 0x0112 && u16_at(entry + 2)? == 3 && u32_at(entry + 4)? == 1 {
            return u16_at(entry + 8);
        }
    }
    None
}

/// Rotates or mirrors the stored pixels into the displayed frame.
///
/// ```
/// use posebridge::vision::image::RgbImage;
/// use posebridge::vision::orientation::{apply, Orientation};
/// // 2x1: red, green. Rotated 90° clockwise it is 1x2: red on top.
/// let img = RgbImage { width: 2, height: 1, pixels: vec![255, 0, 0, 0, 255, 0] };
/// let r = apply(img.clone(), Orientation::Rotate90);
/// assert_eq!((r.width, r.height), (1, 2));
/// assert_eq!(r.pixels, vec![255, 0, 0, 0, 255, 0]);
/// let r = apply(img, Orientation::Rotate270);
/// assert_eq!(r.pixels, vec![0, 255, 0, 255, 0, 0]);
/// ```
pub fn apply(image: RgbImage, orientation: Orientation) -> RgbImage {
    if orientation == Orientation::Upright {
        return image;
    }
    let (w, h) = (image.width as usize, image.height as usize);
    let (out_w, out_h) = if orientation.swaps_axes() {
        (h, w)
    } else {
        (w, h)
    };
    let mut out = vec![0u8; image.pixels.len()];
    for oy in 0..out_h {
        for ox in 0..out_w {
            // The stored pixel shown at (ox, oy).
            let (x, y) = match orientation {
                Orientation::Upright => (ox, oy),
                Orientation::MirrorHorizontal => (w - 1 - ox, oy),
                Orientation::Rotate180 => (w - 1 - ox, h - 1 - oy),
                Orientation::MirrorVertical => (ox, h - 1 - oy),
                Orientation::Transpose => (oy, ox),
                Orientation::Rotate90 => (oy, h - 1 - ox),
                Orientation::Transverse => (w - 1 - oy, h - 1 - ox),
                Orientation::Rotate270 => (w - 1 - oy, ox),
            };
            let src = (y * w + x) * 3;
            let dst = (oy * out_w + ox) * 3;
            out[dst..dst + 3].copy_from_slice(&image.pixels[src..src + 3]);
        }
    }
    RgbImage {
        width: out_w as u32,
        height: out_h as u32,
        pixels: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn numbered(w: u32, h: u32) -> RgbImage {
        let pixels = (0..w * h)
            .flat_map(|i| [i as u8, (i >> 8) as u8, 7])
            .collect();
        RgbImage {
            width: w,
            height: h,
            pixels,
        }
    }

    /// The inverse of each orientation, as a storage step: storing `inverse(o)` of an
    /// upright image and tagging it `o` must display the upright image.
    fn store(upright: &RgbImage, o: Orientation) -> RgbImage {
        use Orientation::*;
        let inverse = match o {
            Rotate90 => Rotate270,
            Rotate270 => Rotate90,
            other => other,
        };
        apply(upright.clone(), inverse)
    }

    #[test]
    fn every_orientation_round_trips() {
        let upright = numbered(5, 3);
        for v in 1..=8 {
            let o = Orientation::from_exif(v);
            let stored = store(&upright, o);
            assert_eq!(apply(stored, o), upright, "orientation {v}");
        }
    }

    #[test]
    fn big_endian_and_prefixed() {
        let mm = [
            b'E', b'x', b'i', b'f', 0, 0, b'M', b'M', 0, 42, 0, 0, 0, 8, 0, 2, 0x01, 0x0F, 0, 2, 0,
            0, 0, 4, 0, 0, 0, 0, 0x01, 0x12, 0, 3, 0, 0, 0, 1, 0, 8, 0, 0,
        ];
        assert_eq!(parse_exif(&mm), Orientation::Rotate270);
        // An offset past the end, a huge entry count: upright, no panic.
        let bad = [b'I', b'I', 42, 0, 0xFF, 0xFF, 0xFF, 0xFF];
        assert_eq!(parse_exif(&bad), Orientation::Upright);
        let many = [b'I', b'I', 42, 0, 8, 0, 0, 0, 0xFF, 0xFF];
        assert_eq!(parse_exif(&many), Orientation::Upright);
    }
}
