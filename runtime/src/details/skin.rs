//! Where a UV texture shows skin. Hair falling over the forehead, a beard, a hat or a
//! hand leave texels the model calls skin covered by something else; detail taken from
//! there paints hair strands onto another face, and detail put there paints wrinkles
//! onto hair. The test is robust statistics of the texture itself: the face's own skin
//! colour is the median over the skin region, and a texel is skin while its smoothed
//! colour stays within a few robust standard deviations of it — one-sided in luminance,
//! since highlights are skin and what covers skin (hair, shadowed beard) is darker.

use faceage_formats::image::LinearImage;

use crate::blur::gaussian_blur;

/// Tuning of [`skin_likelihood`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkinOptions {
    /// Smoothing before the test, as a fraction of the texture side: wrinkles and spots
    /// (thin or small) fade under it, a lock of hair does not. Default 1/170 (3 texels at 512²).
    pub blur_fraction: f32,
    /// Robust standard deviations within which a texel is fully skin; at twice this it is
    /// not skin at all. Default 4: with the spread floors below, skin up to ~27 % darker
    /// than the median is fully skin (strong pigment spots are detail to keep), and dark
    /// hair (a third of the skin's albedo or less) is excluded.
    pub tolerance: f32,
}

impl Default for SkinOptions {
    fn default() -> Self {
        Self { blur_fraction: 1.0 / 170.0, tolerance: 4.0 }
    }
}

/// Smallest robust spread of log-luminance and of the log-chroma ratios: a very even
/// texture must not turn its faint wrinkles into "not skin".
const MIN_SPREAD: [f32; 3] = [0.08, 0.05, 0.05];

/// Per texel, how surely it shows skin (0–1). `reference` (per texel, 0–1) marks where the
/// skin statistics are gathered (e.g. the model's skin region times visibility); texels
/// with `reference` 0 still get a likelihood. Without any reference texel, all are skin.
pub fn skin_likelihood(texture: &LinearImage, reference: &[f32], options: &SkinOptions) -> Vec<f32> {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let n = w * h;
    if reference.len() != n || n == 0 {
        return vec![1.0; n];
    }
    let sigma = (options.blur_fraction * w.max(h) as f32).max(0.5);
    // Normalised blur: only texels with reference weight contribute, so the layout's
    // empty background does not darken the border.
    let weight: Vec<f32> = reference.iter().map(|r| r.clamp(0.0, 1.0)).collect();
    let blurred_weight = gaussian_blur(&weight, w, h, sigma);
    let channel = |k: usize| {
        let weighted: Vec<f32> = texture.pixels.iter().zip(&weight).map(|(p, r)| p[k] * r).collect();
        gaussian_blur(&weighted, w, h, sigma)
    };
    let (red, green, blue) = (channel(0), channel(1), channel(2));
    let features: Vec<[f32; 3]> = (0..n)
        .map(|i| {
            let bw = blurred_weight[i];
            let (r, g, b) = if bw > 1e-3 {
                (red[i] / bw, green[i] / bw, blue[i] / bw)
            } else {
                let p = texture.pixels[i];
                (p[0], p[1], p[2])
            };
            colour_features([r, g, b])
        })
        .collect();
    let inside: Vec<[f32; 3]> = (0..n).filter(|&i| weight[i] >= 0.5).map(|i| features[i]).collect();
    if inside.len() < 16 {
        return vec![1.0; n];
    }
    let (centre, spread) = robust_centre_spread(&inside, MIN_SPREAD);
    let t = options.tolerance.max(1e-3);
    features
        .iter()
        .map(|f| {
            let darker = ((centre[0] - f[0]) / spread[0]).max(0.0);
            let red_green = (f[1] - centre[1]) / spread[1];
            let blue_green = (f[2] - centre[2]) / spread[2];
            let d = (darker * darker + red_green * red_green + blue_green * blue_green).sqrt();
            (2.0 - d / t).clamp(0.0, 1.0)
        })
        .collect()
}

/// The colour features the skin tests compare: log luminance and the log chroma ratios
/// `(ln L, ln R/G, ln B/G)` of a linear RGB colour (channels floored at 1e-4), so that
/// brightness and colour cast separate and a change is relative.
pub fn colour_features(rgb: [f32; 3]) -> [f32; 3] {
    let [r, g, b] = rgb.map(|c| c.max(1e-4));
    let luminance = 0.2126 * r + 0.7152 * g + 0.0722 * b;
    [luminance.ln(), (r / g).ln(), (b / g).ln()]
}

/// Per feature, the median and the robust standard deviation (1.4826 · median absolute
/// deviation, at least `min_spread`) of `features`; zeros and `min_spread` when empty.
pub fn robust_centre_spread(features: &[[f32; 3]], min_spread: [f32; 3]) -> ([f32; 3], [f32; 3]) {
    let mut centre = [0.0f32; 3];
    let mut spread = min_spread;
    if features.is_empty() {
        return (centre, spread);
    }
    for k in 0..3 {
        let mut values: Vec<f32> = features.iter().map(|f| f[k]).collect();
        centre[k] = median(&mut values);
        let mut deviations: Vec<f32> = values.iter().map(|v| (v - centre[k]).abs()).collect();
        spread[k] = (1.4826 * median(&mut deviations)).max(min_spread[k]);
    }
    (centre, spread)
}

/// Median of `values` (reordered; the upper one of an even count; NaN sorts last). Panics
/// on an empty slice: callers check.
pub(crate) fn median(values: &mut [f32]) -> f32 {
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Skin with texel noise, a dark lock of hair, a thin wrinkle line and a pigment spot.
    fn face() -> (LinearImage, Vec<f32>) {
        let size = 128u32;
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut noise = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        let skin = [0.55f32, 0.38, 0.30];
        let hair = [0.12f32, 0.09, 0.07];
        let pixels = (0..size * size)
            .map(|i| {
                let (x, y) = (i % size, i / size);
                let n = 1.0 + 0.1 * noise();
                let base = if (20..50).contains(&x) && (10..60).contains(&y) {
                    hair
                } else if y == 90 && (20..110).contains(&x) {
                    skin.map(|c| c * 0.8)
                } else if (x as i32 - 90).pow(2) + (y as i32 - 30).pow(2) <= 16 {
                    [0.45, 0.28, 0.21]
                } else {
                    skin
                };
                base.map(|c| c * n)
            })
            .collect();
        (LinearImage { width: size, height: size, pixels }, vec![1.0; (size * size) as usize])
    }

    #[test]
    fn hair_is_not_skin_but_wrinkles_and_skin_are() {
        let (texture, reference) = face();
        let skin = skin_likelihood(&texture, &reference, &SkinOptions::default());
        let at = |x: u32, y: u32| skin[(y * texture.width + x) as usize];
        for (x, y) in [(30, 30), (40, 50), (25, 15)] {
            assert!(at(x, y) < 0.05, "hair at ({x},{y}) has skin likelihood {}", at(x, y));
        }
        for (x, y) in [(60, 90), (100, 90), (80, 30), (10, 120), (90, 30)] {
            assert!(at(x, y) > 0.95, "skin at ({x},{y}) has skin likelihood {}", at(x, y));
        }
    }

    #[test]
    fn without_reference_everything_is_skin() {
        let (texture, _) = face();
        let none = vec![0.0; texture.pixels.len()];
        assert!(skin_likelihood(&texture, &none, &SkinOptions::default()).iter().all(|&s| s == 1.0));
    }
}
