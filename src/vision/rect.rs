//! Regions of interest: MediaPipe's `NormalizedRect`, its pixel-space counterpart, and the
//! rect maths of `RectTransformationCalculator` and `ImageToTensorCalculator`'s `PadRoi`.

use serde::Serialize;
use std::f32::consts::PI;

/// A rectangle in normalised image coordinates (each axis in [0, 1] across the image),
/// rotated by `rotation` radians (clockwise in image space, y down) about its centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct NormRect {
    pub x_center: f32,
    pub y_center: f32,
    pub width: f32,
    pub height: f32,
    pub rotation: f32,
}

/// A rotated rectangle in pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RotatedRect {
    pub cx: f32,
    pub cy: f32,
    pub width: f32,
    pub height: f32,
    pub rotation: f32,
}

/// Letterbox padding as fractions of the padded region: what `PadRoi` added on each side.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Padding {
    pub left: f32,
    pub top: f32,
    pub right: f32,
    pub bottom: f32,
}

/// The options of MediaPipe's `RectTransformationCalculator` that the pipelines use.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RectTransform {
    pub scale_x: f32,
    pub scale_y: f32,
    pub shift_x: f32,
    pub shift_y: f32,
    pub square_long: bool,
}

/// Wraps an angle into [-π, π).
///
/// ```
/// use posebridge::vision::rect::normalize_radians;
/// use std::f32::consts::PI;
/// assert!((normalize_radians(3.0 * PI) + PI).abs() < 1e-5);
/// assert_eq!(normalize_radians(0.5), 0.5);
/// assert!((normalize_radians(-PI) + PI).abs() < 1e-6);
/// ```
pub fn normalize_radians(angle: f32) -> f32 {
    angle - 2.0 * PI * ((angle + PI) / (2.0 * PI)).floor()
}

impl NormRect {
    /// The whole image, unrotated: what `ImageToTensorCalculator` uses without a ROI.
    pub const FULL_IMAGE: NormRect = NormRect {
        x_center: 0.5,
        y_center: 0.5,
        width: 1.0,
        height: 1.0,
        rotation: 0.0,
    };

    /// This rect in pixels of a `width`×`height` image.
    pub fn to_pixels(&self, width: u32, height: u32) -> RotatedRect {
        let (w, h) = (width as f32, height as f32);
        RotatedRect {
            cx: self.x_center * w,
            cy: self.y_center * h,
            width: self.width * w,
            height: self.height * h,
            rotation: self.rotation,
        }
    }

    /// Applies shift, squaring and scale as `RectTransformationCalculator` does.
    ///
    /// ```
    /// use posebridge::vision::rect::{NormRect, RectTransform};
    /// let r = NormRect { x_center: 0.5, y_center: 0.5, width: 0.2, height: 0.1, rotation: 0.0 };
    /// let t = RectTransform { scale_x: 1.25, scale_y: 1.25, shift_x: 0.0, shift_y: 0.0, square_long: true };
    /// // On a 200×100 image the long side is 0.2·200 = 40 px: 0.2 wide and 0.4 high, then ×1.25.
    /// let out = r.transform(200, 100, &t);
    /// assert!((out.width - 0.25).abs() < 1e-6 && (out.height - 0.5).abs() < 1e-6);
    /// ```
    pub fn transform(&self, image_width: u32, image_height: u32, t: &RectTransform) -> NormRect {
        let (iw, ih) = (image_width as f32, image_height as f32);
        let mut out = *self;
        if self.rotation == 0.0 {
            out.x_center += self.width * t.shift_x;
            out.y_center += self.height * t.shift_y;
        } else {
            let (sin, cos) = self.rotation.sin_cos();
            let x_shift =
                (iw * self.width * t.shift_x * cos - ih * self.height * t.shift_y * sin) / iw;
            let y_shift =
                (iw * self.width * t.shift_x * sin + ih * self.height * t.shift_y * cos) / ih;
            out.x_center += x_shift;
            out.y_center += y_shift;
        }
        let (mut width, mut height) = (self.width, self.height);
        if t.square_long {
            let long_side = (width * iw).max(height * ih);
            width = long_side / iw;
            height = long_side / ih;
        }
        out.width = width * t.scale_x;
        out.height = height * t.scale_y;
        out
    }
}

impl NormRect {
    /// A point of a model's input tensor (normalised to [0, 1], z on the scale of x) mapped
    /// back into the image: letterbox removal, then the ROI's rotation and scale
    /// (MediaPipe's `LandmarkLetterboxRemoval` + `LandmarkProjection`).
    ///
    /// ```
    /// use posebridge::vision::rect::{NormRect, Padding};
    /// let roi = NormRect { x_center: 0.5, y_center: 0.5, width: 0.5, height: 0.5, rotation: 0.0 };
    /// let none = Padding::default();
    /// assert_eq!(roi.project([0.5, 0.5, 0.0], &none), [0.5, 0.5, 0.0]); // centre → centre
    /// assert_eq!(roi.project([1.0, 0.0, 0.2], &none), [0.75, 0.25, 0.1]); // corner, z scaled
    /// ```
    pub fn project(&self, p: [f32; 3], padding: &Padding) -> [f32; 3] {
        let (sx, sy) = (
            1.0 - padding.left - padding.right,
            1.0 - padding.top - padding.bottom,
        );
        let (sin, cos) = self.rotation.sin_cos();
        let x = (p[0] - padding.left) / sx - 0.5;
        let y = (p[1] - padding.top) / sy - 0.5;
        [
            (cos * x - sin * y) * self.width + self.x_center,
            (sin * x + cos * y) * self.height + self.y_center,
            p[2] / sx * self.width,
        ]
    }

    /// A world point (metres) from the ROI's orientation back to the image's
    /// (`WorldLandmarkProjectionCalculator`: rotation only).
    pub fn unrotate_world(&self, v: [f32; 3]) -> [f32; 3] {
        let (sin, cos) = self.rotation.sin_cos();
        [cos * v[0] - sin * v[1], sin * v[0] + cos * v[1], v[2]]
    }
}

impl RotatedRect {
    /// Grows the rect on one axis so it has the aspect ratio of an `out_w`×`out_h` tensor,
    /// returning the padding added (`ImageToTensorCalculator` with `keep_aspect_ratio`).
    ///
    /// ```
    /// use posebridge::vision::rect::RotatedRect;
    /// let mut r = RotatedRect { cx: 50.0, cy: 25.0, width: 100.0, height: 50.0, rotation: 0.0 };
    /// let pad = r.pad_to_aspect(224, 224);
    /// assert_eq!((r.width, r.height), (100.0, 100.0));
    /// assert_eq!((pad.top, pad.bottom, pad.left), (0.25, 0.25, 0.0));
    /// ```
    pub fn pad_to_aspect(&mut self, out_w: u32, out_h: u32) -> Padding {
        let tensor_aspect = out_h as f32 / out_w as f32;
        let roi_aspect = self.height / self.width;
        if tensor_aspect > roi_aspect {
            let new_height = self.width * tensor_aspect;
            let vertical = (new_height - self.height) / (2.0 * new_height);
            self.height = new_height;
            Padding {
                left: 0.0,
                top: vertical,
                right: 0.0,
                bottom: vertical,
            }
        } else {
            let new_width = self.height / tensor_aspect;
            let horizontal = (new_width - self.width) / (2.0 * new_width);
            self.width = new_width;
            Padding {
                left: horizontal,
                top: 0.0,
                right: horizontal,
                bottom: 0.0,
            }
        }
    }

    /// The four corners in OpenCV `boxPoints` order: bottom-left, top-left, top-right,
    /// bottom-right (for an unrotated rect in y-down image space).
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (sin, cos) = (self.rotation as f64).sin_cos();
        let (b, a) = (cos * 0.5, sin * 0.5);
        let (cx, cy) = (self.cx as f64, self.cy as f64);
        let (w, h) = (self.width as f64, self.height as f64);
        let p0 = [cx - a * h - b * w, cy + b * h - a * w];
        let p1 = [cx + a * h - b * w, cy - b * h - a * w];
        [
            p0,
            p1,
            [2.0 * cx - p0[0], 2.0 * cy - p0[1]],
            [2.0 * cx - p1[0], 2.0 * cy - p1[1]],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_of_an_unrotated_rect() {
        let r = RotatedRect {
            cx: 10.0,
            cy: 20.0,
            width: 4.0,
            height: 2.0,
            rotation: 0.0,
        };
        assert_eq!(
            r.corners(),
            [[8.0, 21.0], [8.0, 19.0], [12.0, 19.0], [12.0, 21.0]]
        );
    }

    #[test]
    fn corners_rotate_clockwise_in_image_space() {
        // A quarter turn: the "top-left" corner moves to the right-hand side.
        let r = RotatedRect {
            cx: 0.0,
            cy: 0.0,
            width: 2.0,
            height: 2.0,
            rotation: PI / 2.0,
        };
        let [_, tl, _, _] = r.corners();
        assert!(
            (tl[0] - 1.0).abs() < 1e-6 && (tl[1] + 1.0).abs() < 1e-6,
            "{tl:?}"
        );
    }

    #[test]
    fn shift_follows_rotation() {
        let r = NormRect {
            x_center: 0.5,
            y_center: 0.5,
            width: 0.2,
            height: 0.2,
            rotation: PI / 2.0,
        };
        let t = RectTransform {
            scale_x: 1.0,
            scale_y: 1.0,
            shift_x: 0.0,
            shift_y: -0.5,
            square_long: false,
        };
        let out = r.transform(100, 100, &t);
        // Shifting "up" in a rect turned a quarter clockwise moves right in the image.
        assert!(
            (out.x_center - 0.6).abs() < 1e-6 && (out.y_center - 0.5).abs() < 1e-6,
            "{out:?}"
        );
    }

    #[test]
    fn pad_wide_tensor() {
        let mut r = RotatedRect {
            cx: 0.0,
            cy: 0.0,
            width: 10.0,
            height: 10.0,
            rotation: 0.0,
        };
        let pad = r.pad_to_aspect(20, 10);
        assert_eq!(r.width, 20.0);
        assert_eq!(pad.left, 0.25);
    }
}
