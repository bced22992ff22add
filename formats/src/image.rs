//! A plain linear-RGB float image, the one texture/photo type shared by all crates.

use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// Row-major linear RGB image, values nominally in [0, 1].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f32; 3]>,
}

impl LinearImage {
    /// A `width × height` image filled with `value`.
    pub fn filled(width: u32, height: u32, value: [f32; 3]) -> Self {
        Self { width, height, pixels: vec![value; width as usize * height as usize] }
    }

    /// A `width × height` image from interleaved RGB values (`r, g, b, r, …`, row-major),
    /// as the texture model and the samples store their textures.
    pub fn from_interleaved(width: u32, height: u32, values: &[f32]) -> Self {
        Self { width, height, pixels: values.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect() }
    }

    /// The largest absolute difference of any channel of any pixel from `other`'s;
    /// infinite when the two differ in size.
    pub fn largest_difference(&self, other: &LinearImage) -> f32 {
        if (self.width, self.height, self.pixels.len()) != (other.width, other.height, other.pixels.len()) {
            return f32::INFINITY;
        }
        self.pixels
            .iter()
            .zip(&other.pixels)
            .flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs()))
            .fold(0.0, f32::max)
    }

    #[inline]
    pub fn get(&self, x: u32, y: u32) -> [f32; 3] {
        self.pixels[y as usize * self.width as usize + x as usize]
    }

    #[inline]
    pub fn set(&mut self, x: u32, y: u32, value: [f32; 3]) {
        let w = self.width as usize;
        self.pixels[y as usize * w + x as usize] = value;
    }

    /// Bilinear sample at continuous pixel coordinates (pixel centres at +0.5), clamped at the edges.
    pub fn sample_bilinear(&self, x: f32, y: f32) -> [f32; 3] {
        let t = BilinearTaps::new(self.width, self.height, x, y);
        t.blend(self.get(t.x0, t.y0), self.get(t.x1, t.y0), self.get(t.x0, t.y1), self.get(t.x1, t.y1))
    }
}

/// The four pixels [`LinearImage::sample_bilinear`] reads at `(x, y)` (continuous
/// coordinates, pixel `i` centred at `i + 0.5`, clamped to the image) and their fractions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BilinearTaps {
    pub x0: u32,
    pub x1: u32,
    pub y0: u32,
    pub y1: u32,
    pub tx: f32,
    pub ty: f32,
}

impl BilinearTaps {
    /// The taps of a `width × height` image (both at least 1).
    #[inline]
    pub fn new(width: u32, height: u32, x: f32, y: f32) -> Self {
        let fx = (x - 0.5).clamp(0.0, (width - 1) as f32);
        let fy = (y - 0.5).clamp(0.0, (height - 1) as f32);
        let (x0, y0) = (fx.floor() as u32, fy.floor() as u32);
        let (x1, y1) = ((x0 + 1).min(width - 1), (y0 + 1).min(height - 1));
        Self { x0, x1, y0, y1, tx: fx - x0 as f32, ty: fy - y0 as f32 }
    }

    /// The bilinear mix of the values at the taps (`x0, y0`), (`x1, y0`), (`x0, y1`) and
    /// (`x1, y1`).
    #[inline]
    pub fn blend(
        &self,
        top_left: [f32; 3],
        top_right: [f32; 3],
        bottom_left: [f32; 3],
        bottom_right: [f32; 3],
    ) -> [f32; 3] {
        std::array::from_fn(|k| {
            let top = top_left[k] + (top_right[k] - top_left[k]) * self.tx;
            let bottom = bottom_left[k] + (bottom_right[k] - bottom_left[k]) * self.tx;
            top + (bottom - top) * self.ty
        })
    }
}

/// A per-pixel scalar map (a mask, a weight) resampled like [`LinearImage::resized`].
pub fn resized_scalar(values: &[f32], width: u32, height: u32, new_width: u32, new_height: u32) -> Vec<f32> {
    if (width, height) == (new_width, new_height) {
        return values.to_vec();
    }
    let image = LinearImage { width, height, pixels: values.iter().map(|&v| [v; 3]).collect() };
    image.resized(new_width, new_height).pixels.iter().map(|p| p[0]).collect()
}

impl LinearImage {
    /// Resamples to `width × height`: an area average when shrinking (each output pixel
    /// is the mean of the source pixels whose centres fall in its footprint, so no
    /// detail aliases into the texture model), bilinear when enlarging.
    pub fn resized(&self, width: u32, height: u32) -> LinearImage {
        if width == self.width && height == self.height {
            return self.clone();
        }
        let sx = self.width as f32 / width as f32;
        let sy = self.height as f32 / height as f32;
        let mut pixels = Vec::with_capacity(width as usize * height as usize);
        for y in 0..height {
            for x in 0..width {
                if sx <= 1.0 || sy <= 1.0 {
                    pixels.push(self.sample_bilinear((x as f32 + 0.5) * sx, (y as f32 + 0.5) * sy));
                    continue;
                }
                let x0 = ((x as f32 * sx).round() as u32).min(self.width - 1);
                let x1 = (((x + 1) as f32 * sx).round() as u32).clamp(x0 + 1, self.width);
                let y0 = ((y as f32 * sy).round() as u32).min(self.height - 1);
                let y1 = (((y + 1) as f32 * sy).round() as u32).clamp(y0 + 1, self.height);
                let mut sum = [0.0f64; 3];
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        let p = self.get(xx, yy);
                        for k in 0..3 {
                            sum[k] += p[k] as f64;
                        }
                    }
                }
                let n = ((x1 - x0) * (y1 - y0)) as f64;
                pixels.push(sum.map(|v| (v / n) as f32));
            }
        }
        LinearImage { width, height, pixels }
    }
}

/// Rec. 709 luminance of linear RGB.
#[inline]
pub fn luminance(p: [f32; 3]) -> f32 {
    0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]
}

/// Median HSV saturation (linear RGB) at which a photo counts as fully in colour: FG-NET's
/// colour photos have 0.3–0.8 on the face, its black-and-white ones 0.
pub const FULL_COLOUR_SATURATION: f32 = 0.25;

/// How much colour a photo has, from the median HSV saturation of `pixels` (its face):
/// saturation / [`FULL_COLOUR_SATURATION`], in [0, 1]. 0 is a black-and-white photo, 1 a
/// colour photo, between a faded print. 1 when no pixel is brighter than black.
pub fn colour_share(pixels: impl Iterator<Item = [f32; 3]>) -> f32 {
    let mut saturation: Vec<f32> = pixels
        .filter_map(|p| {
            let max = p[0].max(p[1]).max(p[2]);
            (max > 1e-3).then(|| (max - p[0].min(p[1]).min(p[2])) / max)
        })
        .collect();
    if saturation.is_empty() {
        return 1.0;
    }
    let middle = saturation.len() / 2;
    let (_, median, _) = saturation.select_nth_unstable_by(middle, f32::total_cmp);
    (*median / FULL_COLOUR_SATURATION).clamp(0.0, 1.0)
}

/// sRGB transfer function, decoding: encoded value in [0, 1] → linear.
#[inline]
pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// [`srgb_to_linear`] of an 8-bit sample (`v / 255`), from a table: decoding a
/// 12-megapixel photo sample by sample took seconds.
pub fn srgb8_to_linear(v: u8) -> f32 {
    static TABLE: OnceLock<[f32; 256]> = OnceLock::new();
    TABLE.get_or_init(|| std::array::from_fn(|i| srgb_to_linear(i as f32 / 255.0)))[v as usize]
}

/// [`srgb_to_linear`] of a 16-bit sample (`v / 65535`), from a table.
pub fn srgb16_to_linear(v: u16) -> f32 {
    static TABLE: OnceLock<Vec<f32>> = OnceLock::new();
    TABLE.get_or_init(|| (0..65536).map(|i| srgb_to_linear(i as f32 / 65535.0)).collect())[v as usize]
}

/// The linear RGB of an image whose samples are sRGB-encoded: 8- and 16-bit samples
/// through the tables, float samples as stored; grey is spread to RGB and alpha dropped.
#[cfg(feature = "decode")]
pub fn decoded_srgb_to_linear(decoded: ::image::DynamicImage) -> LinearImage {
    use ::image::DynamicImage::*;
    let (width, height) = (decoded.width(), decoded.height());
    let pixels = match decoded {
        ImageLuma8(_) | ImageLumaA8(_) | ImageRgb8(_) | ImageRgba8(_) => {
            decoded.into_rgb8().pixels().map(|p| p.0.map(srgb8_to_linear)).collect()
        }
        ImageLuma16(_) | ImageLumaA16(_) | ImageRgb16(_) | ImageRgba16(_) => {
            decoded.into_rgb16().pixels().map(|p| p.0.map(srgb16_to_linear)).collect()
        }
        _ => decoded.into_rgb32f().pixels().map(|p| p.0.map(srgb_to_linear)).collect(),
    };
    LinearImage { width, height, pixels }
}

/// sRGB transfer function, encoding: linear → encoded value in [0, 1] (input is clamped).
#[inline]
pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_share_is_the_median_saturation_over_the_full_colour_level() {
        let grey = [[0.4f32, 0.4, 0.4]; 9];
        assert_eq!(colour_share(grey.into_iter()), 0.0);
        // Saturation (max − min) / max = 0.125 on most pixels: half of full colour.
        let faded: Vec<[f32; 3]> = (0..9).map(|i| if i < 7 { [0.8, 0.75, 0.7] } else { [0.9, 0.1, 0.1] }).collect();
        assert!((colour_share(faded.into_iter()) - 0.5).abs() < 1e-5);
        assert_eq!(colour_share([[0.8f32, 0.4, 0.3]; 5].into_iter()), 1.0);
        // Black pixels carry no colour information.
        assert_eq!(colour_share([[0.0f32; 3]; 4].into_iter()), 1.0);
    }
}
