//! Corner-mapped warp of a rotated ROI into a model input tensor.
//!
//! MediaPipe's `ImageToTensorCalculator` (OpenCV path) does not resize and paste: it maps
//! the four corners of the (padded, rotated) ROI onto the four corners of the tensor and
//! samples with `warpPerspective(INTER_LINEAR)` into an 8-bit image, which is then scaled
//! to the model's value range. This module reproduces that, including OpenCV's 1/32-pixel
//! coordinate quantisation and 15-bit fixed-point bilinear weights, because the landmark
//! model is sensitive to sub-pixel ROI shifts.

use super::image::RgbImage;
use super::rect::{NormRect, Padding, RotatedRect};

/// What samples outside the image read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Border {
    /// Black (0) in pixel space; the pose detector's letterbox.
    Zero,
    /// The nearest edge pixel; the landmark models' crops.
    Replicate,
}

/// The model's input value range: pixel `p` in [0, 255] becomes `lo + p·(hi−lo)/255`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValueRange {
    pub lo: f32,
    pub hi: f32,
}

const INTER_BITS: i32 = 5;
const INTER_TAB_SIZE: i32 = 1 << INTER_BITS;
const COEF_BITS: i32 = 15;
const COEF_SCALE: i32 = 1 << COEF_BITS;

/// OpenCV's 2×2 bilinear weights for one of the 32×32 sub-pixel cells, in 15-bit
/// fixed point, corrected so they sum to exactly `COEF_SCALE`.
fn bilinear_weights(ax: i32, ay: i32) -> [i32; 4] {
    let fx = ax as f32 / INTER_TAB_SIZE as f32;
    let fy = ay as f32 / INTER_TAB_SIZE as f32;
    let v = [
        (1.0 - fy) * (1.0 - fx),
        (1.0 - fy) * fx,
        fy * (1.0 - fx),
        fy * fx,
    ];
    let mut w = v.map(|x| (x * COEF_SCALE as f32).round_ties_even() as i32);
    let diff = w.iter().sum::<i32>() - COEF_SCALE;
    if diff != 0 {
        let (mut min_i, mut max_i) = (0, 0);
        for i in 1..4 {
            if w[i] < w[min_i] {
                min_i = i;
            } else if w[i] > w[max_i] {
                max_i = i;
            }
        }
        if diff < 0 {
            w[max_i] -= diff;
        } else {
            w[min_i] -= diff;
        }
    }
    w
}

/// Rounds to the nearest integer, ties to even, like OpenCV's `cvRound` (`lrint`), for
/// |x| < 2^51. Adding and removing 1.5·2^52 leaves the FPU's round-to-nearest-even
/// result without a libm call (baseline x86-64 has no SSE4.1 `roundsd`).
///
/// ```text
/// round_even(2.5) = 2, round_even(3.5) = 4, round_even(-0.5) = 0, round_even(-1.5) = -2
/// ```
#[inline]
fn round_even(x: f64) -> i32 {
    const MAGIC: f64 = 6_755_399_441_055_744.0;
    ((x + MAGIC) - MAGIC) as i32
}

/// The 32×32 table of weights, built once.
fn weight_table() -> &'static [[i32; 4]; 1024] {
    static TABLE: std::sync::OnceLock<[[i32; 4]; 1024]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = [[0; 4]; 1024];
        for (i, w) in t.iter_mut().enumerate() {
            *w = bilinear_weights((i % 32) as i32, (i / 32) as i32);
        }
        t
    })
}

/// Warps `roi` of `image` into `dst` (`out_w`×`out_h`×3, HWC, RGB), scaled to `range`.
///
/// `dst` must hold exactly `out_w * out_h * 3` values.
pub fn warp_into(
    image: &RgbImage,
    roi: &RotatedRect,
    out_w: usize,
    out_h: usize,
    border: Border,
    range: ValueRange,
    dst: &mut [f32],
) {
    assert_eq!(dst.len(), out_w * out_h * 3, "tensor buffer size");
    // Destination corners (0,h) (0,0) (w,0) (w,h) receive the ROI's boxPoints in order, so
    // the inverse map is affine: src = top_left + u·ex + v·ey.
    let [bl, tl, tr, _] = roi.corners();
    let ex = [
        (tr[0] - tl[0]) / out_w as f64,
        (tr[1] - tl[1]) / out_w as f64,
    ];
    let ey = [
        (bl[0] - tl[0]) / out_h as f64,
        (bl[1] - tl[1]) / out_h as f64,
    ];
    // Pixel value → model value, for every possible 8-bit result.
    let scale = (range.hi - range.lo) / 255.0;
    let lut: [f32; 256] = std::array::from_fn(|v| range.lo + v as f32 * scale);
    let table = weight_table();
    let (iw, ih) = (image.width as i32, image.height as i32);
    let stride = image.width as usize * 3;
    let px = &image.pixels[..];
    for v in 0..out_h {
        let row_x = tl[0] + v as f64 * ey[0];
        let row_y = tl[1] + v as f64 * ey[1];
        for (u, out) in dst[v * out_w * 3..(v + 1) * out_w * 3]
            .chunks_exact_mut(3)
            .enumerate()
        {
            let fx = round_even((row_x + u as f64 * ex[0]) * INTER_TAB_SIZE as f64);
            let fy = round_even((row_y + u as f64 * ex[1]) * INTER_TAB_SIZE as f64);
            let (x0, y0) = (fx >> INTER_BITS, fy >> INTER_BITS);
            let w = &table[((fy & (INTER_TAB_SIZE - 1)) * INTER_TAB_SIZE
                + (fx & (INTER_TAB_SIZE - 1))) as usize];
            let mut rgb = [0i32; 3];
            if x0 >= 0 && y0 >= 0 && x0 + 1 < iw && y0 + 1 < ih {
                // Interior: all four taps exist.
                let i = y0 as usize * stride + x0 as usize * 3;
                let (top, bottom) = (&px[i..i + 6], &px[i + stride..i + stride + 6]);
                for c in 0..3 {
                    rgb[c] = top[c] as i32 * w[0]
                        + top[c + 3] as i32 * w[1]
                        + bottom[c] as i32 * w[2]
                        + bottom[c + 3] as i32 * w[3];
                }
            } else if border == Border::Replicate
                || !(x0 >= iw || x0 + 1 < 0 || y0 >= ih || y0 + 1 < 0)
            {
                let taps = [(x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1)];
                for (&(x, y), &weight) in taps.iter().zip(w) {
                    let (x, y) = match border {
                        Border::Zero if x < 0 || y < 0 || x >= iw || y >= ih => continue,
                        Border::Zero => (x, y),
                        Border::Replicate => (x.clamp(0, iw - 1), y.clamp(0, ih - 1)),
                    };
                    let i = y as usize * stride + x as usize * 3;
                    for c in 0..3 {
                        rgb[c] += px[i + c] as i32 * weight;
                    }
                }
            }
            // else: entirely outside a zero border, black.
            for c in 0..3 {
                let value = ((rgb[c] + (1 << (COEF_BITS - 1))) >> COEF_BITS).clamp(0, 255);
                out[c] = lut[value as usize];
            }
        }
    }
}

/// A model input from a ROI, as `ImageToTensorCalculator` with `keep_aspect_ratio`: the
/// ROI is padded to the tensor's (square) aspect, then warped into a new `size`×`size`×3
/// tensor. Returns the tensor and the padding added, for letterbox removal.
pub fn roi_to_tensor(
    image: &RgbImage,
    roi: &NormRect,
    size: usize,
    border: Border,
    range: ValueRange,
) -> (Vec<f32>, Padding) {
    let mut rect = roi.to_pixels(image.width, image.height);
    let padding = rect.pad_to_aspect(size as u32, size as u32);
    let mut tensor = vec![0.0; size * size * 3];
    warp_into(image, &rect, size, size, border, range, &mut tensor);
    (tensor, padding)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> RgbImage {
        let mut pixels = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                pixels.extend_from_slice(&[(x * 10) as u8, (y * 10) as u8, 7]);
            }
        }
        RgbImage {
            width: w,
            height: h,
            pixels,
        }
    }

    /// Warps a `w`×`h` tensor at 8-bit scale from an axis-aligned or rotated rect.
    fn warp_u8(
        img: &RgbImage,
        (cx, cy, w, h, rotation): (f32, f32, usize, usize, f32),
        border: Border,
    ) -> Vec<f32> {
        let roi = RotatedRect {
            cx,
            cy,
            width: w as f32,
            height: h as f32,
            rotation,
        };
        let mut dst = vec![0.0; w * h * 3];
        warp_into(
            img,
            &roi,
            w,
            h,
            border,
            ValueRange { lo: 0.0, hi: 255.0 },
            &mut dst,
        );
        dst
    }

    #[test]
    fn round_even_matches_ties_to_even() {
        for x in [2.5, 3.5, -0.5, -1.5, 0.49999, 1e6 + 0.5, -123.75, 7.0] {
            assert_eq!(round_even(x), f64::round_ties_even(x) as i32, "{x}");
        }
    }

    #[test]
    fn weights_sum_to_one_everywhere() {
        for ax in 0..32 {
            for ay in 0..32 {
                assert_eq!(bilinear_weights(ax, ay).iter().sum::<i32>(), COEF_SCALE);
            }
        }
    }

    #[test]
    fn identity_roi_copies_pixels() {
        let img = gradient(8, 6);
        let dst = warp_u8(&img, (4.0, 3.0, 8, 6, 0.0), Border::Replicate);
        let back: Vec<u8> = dst.iter().map(|v| v.round() as u8).collect();
        assert_eq!(back, img.pixels);
    }

    #[test]
    fn zero_border_outside_and_range_scaling() {
        let img = gradient(4, 4);
        // A ROI twice the image: the right and bottom halves fall outside.
        let roi = RotatedRect {
            cx: 4.0,
            cy: 4.0,
            width: 8.0,
            height: 8.0,
            rotation: 0.0,
        };
        let mut dst = vec![0.0; 8 * 8 * 3];
        warp_into(
            &img,
            &roi,
            8,
            8,
            Border::Zero,
            ValueRange { lo: -1.0, hi: 1.0 },
            &mut dst,
        );
        assert_eq!(
            dst[(7 * 8 + 7) * 3],
            -1.0,
            "outside reads black, -1 after scaling"
        );
        assert!((dst[(8 + 1) * 3] - (-1.0 + 10.0 * 2.0 / 255.0)).abs() < 1e-6);
    }

    #[test]
    fn half_turn_flips_the_image() {
        let img = gradient(4, 4);
        let dst = warp_u8(
            &img,
            (2.0, 2.0, 4, 4, std::f32::consts::PI),
            Border::Replicate,
        );
        // Corner-mapped: tensor (0,0) samples the ROI's rotated top-left corner (4,4),
        // which replicates to pixel (3,3).
        assert_eq!(dst[0].round(), 30.0);
        assert_eq!(dst[1].round(), 30.0);
    }
}
