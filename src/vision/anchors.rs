//! SSD anchors, generated as MediaPipe's `SsdAnchorsCalculator` does.

/// One anchor: centre and size in normalised tensor coordinates.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Anchor {
    pub x_center: f32,
    pub y_center: f32,
    pub width: f32,
    pub height: f32,
}

/// The `SsdAnchorsCalculatorOptions` the BlazePose and palm detectors use.
#[derive(Clone, Debug, PartialEq)]
pub struct AnchorOptions {
    pub input_width: u32,
    pub input_height: u32,
    pub min_scale: f32,
    pub max_scale: f32,
    pub anchor_offset_x: f32,
    pub anchor_offset_y: f32,
    pub strides: Vec<u32>,
    pub aspect_ratios: Vec<f32>,
    pub interpolated_scale_aspect_ratio: f32,
    pub fixed_anchor_size: bool,
}

fn scale_at(min_scale: f32, max_scale: f32, index: usize, count: usize) -> f32 {
    if count == 1 {
        (min_scale + max_scale) * 0.5
    } else {
        min_scale + (max_scale - min_scale) * index as f32 / (count - 1) as f32
    }
}

/// Generates the anchors, layer by layer; layers sharing a stride share a feature map.
///
/// ```
/// use posebridge::vision::anchors::{generate, AnchorOptions};
/// let pose = AnchorOptions {
///     input_width: 224, input_height: 224, min_scale: 0.1484375, max_scale: 0.75,
///     anchor_offset_x: 0.5, anchor_offset_y: 0.5, strides: vec![8, 16, 32, 32, 32],
///     aspect_ratios: vec![1.0], interpolated_scale_aspect_ratio: 1.0, fixed_anchor_size: true,
/// };
/// assert_eq!(generate(&pose).len(), 2254);
/// ```
pub fn generate(options: &AnchorOptions) -> Vec<Anchor> {
    let strides = &options.strides;
    let mut anchors = Vec::new();
    let mut layer = 0;
    while layer < strides.len() {
        let mut sizes = Vec::new();
        let mut last = layer;
        while last < strides.len() && strides[last] == strides[layer] {
            let scale = scale_at(options.min_scale, options.max_scale, last, strides.len());
            for &ratio in &options.aspect_ratios {
                sizes.push((scale, ratio));
            }
            if options.interpolated_scale_aspect_ratio > 0.0 {
                let next = if last == strides.len() - 1 {
                    1.0
                } else {
                    scale_at(
                        options.min_scale,
                        options.max_scale,
                        last + 1,
                        strides.len(),
                    )
                };
                sizes.push((
                    (scale * next).sqrt(),
                    options.interpolated_scale_aspect_ratio,
                ));
            }
            last += 1;
        }
        let stride = strides[layer];
        let rows = options.input_height.div_ceil(stride);
        let cols = options.input_width.div_ceil(stride);
        for y in 0..rows {
            for x in 0..cols {
                for &(scale, ratio) in &sizes {
                    let (width, height) = if options.fixed_anchor_size {
                        (1.0, 1.0)
                    } else {
                        (scale * ratio.sqrt(), scale / ratio.sqrt())
                    };
                    anchors.push(Anchor {
                        x_center: (x as f32 + options.anchor_offset_x) / cols as f32,
                        y_center: (y as f32 + options.anchor_offset_y) / rows as f32,
                        width,
                        height,
                    });
                }
            }
        }
        layer = last;
    }
    anchors
}
