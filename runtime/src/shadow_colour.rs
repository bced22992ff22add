//! The colour a photo's skin takes where the shading makes it darker or lighter.
//!
//! Skin is not grey: light that leaves a shaded part of the face has travelled further
//! through the skin and comes out redder, and a camera's colour balance and tone curve bend
//! the colours further. A shading change that scaled all three channels alike therefore
//! gave the new folds of an aged face a grey-blue cast, as of stubble, over the lip and
//! beside the nose (003A60 at +30), while the photo's own shadows were warm.
//!
//! The photo shows how its skin's colour follows its shading. Per channel k, the exponent
//! `γ_k` of `colour_k ∝ shading^γ_k` is read off the face's skin pixels as
//! `cov(ln colour_k, ln S) / cov(ln luminance, ln S)`, with `S` the fitted model's shading
//! at each pixel. Regressing on the model's shading rather than on the pixel's own
//! brightness keeps the skin's own colour variation out (red cheeks are darker and
//! redder, but not because they are shaded). A shading ratio `r` then changes the pixel by
//! `r^γ_k`, scaled so that the mean skin colour's luminance changes by exactly `r`.

use faceage_formats::image::luminance;

/// Fewest usable skin pixels for a fit; below it the shading change stays a brightness change.
const MIN_SAMPLES: usize = 200;
/// Darker pixels (linear, any channel) are left out: their logarithm is mostly noise.
const MIN_CHANNEL: f32 = 0.01;
/// Below this correlation between the pixels' log luminance and the model's log shading
/// the photo does not show how its colour follows the shading (flat light, a poor fit).
const MIN_CORRELATION: f64 = 0.3;
/// Bounds of the exponents: a fit outside them is not a skin's.
const EXPONENT_RANGE: std::ops::RangeInclusive<f32> = 0.5..=1.5;

/// How a photo's skin colour follows its shading (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadowColour {
    /// `γ` per channel (1, 1, 1: every channel scales like the brightness).
    pub exponents: [f32; 3],
    /// Mean colour of the skin pixels the exponents were fitted on (linear RGB).
    pub mean_skin: [f32; 3],
}

impl ShadowColour {
    /// Every channel scales like the brightness.
    pub const NEUTRAL: ShadowColour = ShadowColour { exponents: [1.0; 3], mean_skin: [1.0; 3] };

    /// Fits the exponents to `(pixel colour, model shading luminance)` samples of the
    /// face's skin. [`Self::NEUTRAL`] when too few samples are usable or their brightness
    /// does not follow the shading.
    pub fn fit(samples: impl Iterator<Item = ([f32; 3], f32)>) -> Self {
        // Sums for the covariances of (ln colour_k, ln luminance) with ln S.
        let mut n = 0usize;
        let mut sum_x = 0.0f64;
        let mut sum_xx = 0.0f64;
        let mut sum_y = [0.0f64; 4];
        let mut sum_xy = [0.0f64; 4];
        let mut sum_l2 = 0.0f64;
        let mut colour_sum = [0.0f64; 3];
        for (pixel, shading) in samples {
            if !(shading > 1e-3 && pixel.iter().all(|&c| c >= MIN_CHANNEL && c.is_finite())) {
                continue;
            }
            let x = (shading as f64).ln();
            let l = (luminance(pixel) as f64).ln();
            let y = [(pixel[0] as f64).ln(), (pixel[1] as f64).ln(), (pixel[2] as f64).ln(), l];
            n += 1;
            sum_x += x;
            sum_xx += x * x;
            sum_l2 += l * l;
            for k in 0..4 {
                sum_y[k] += y[k];
                sum_xy[k] += x * y[k];
            }
            for k in 0..3 {
                colour_sum[k] += pixel[k] as f64;
            }
        }
        if n < MIN_SAMPLES {
            return Self::NEUTRAL;
        }
        let count = n as f64;
        let cov = |k: usize| sum_xy[k] / count - (sum_x / count) * (sum_y[k] / count);
        let var_x = sum_xx / count - (sum_x / count).powi(2);
        let var_l = sum_l2 / count - (sum_y[3] / count).powi(2);
        let cov_l = cov(3);
        if var_x <= 0.0 || var_l <= 0.0 || cov_l / (var_x * var_l).sqrt() < MIN_CORRELATION {
            return Self::NEUTRAL;
        }
        let exponents =
            std::array::from_fn(|k| ((cov(k) / cov_l) as f32).clamp(*EXPONENT_RANGE.start(), *EXPONENT_RANGE.end()));
        Self { exponents, mean_skin: colour_sum.map(|c| (c / count) as f32) }
    }

    /// Per-channel gain for a shading (brightness) ratio `ratio`: `ratio^γ_k`, scaled so
    /// that the mean skin colour's luminance changes by `ratio`.
    pub fn gain(&self, ratio: f32) -> [f32; 3] {
        if self.exponents == [1.0; 3] || ratio <= 0.0 {
            return [ratio; 3];
        }
        let raw: [f32; 3] = self.exponents.map(|g| ratio.powf(g));
        let before = luminance(self.mean_skin);
        let after = luminance(std::array::from_fn(|k| self.mean_skin[k] * raw[k]));
        if before <= 0.0 || after <= 0.0 {
            return [ratio; 3];
        }
        raw.map(|g| g * ratio * before / after)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Skin pixels of two albedos (a paler and a redder, darker one, uncorrelated with the
    /// shading) under shadings 0.3…1.0, with `colour_k = albedo_k · S^γ_k`.
    fn skin_samples(gamma: [f32; 3]) -> Vec<([f32; 3], f32)> {
        let albedos = [[0.6f32, 0.4, 0.33], [0.55, 0.3, 0.25]];
        (0..2000)
            .map(|i| {
                let s = 0.3 + 0.7 * ((i * 7919) % 1000) as f32 / 1000.0;
                let a = albedos[i % 2];
                (std::array::from_fn(|k| a[k] * s.powf(gamma[k])), s)
            })
            .collect()
    }

    #[test]
    fn the_exponents_of_a_warm_shadow_are_recovered() {
        let truth = [0.85f32, 1.05, 1.2];
        let fitted = ShadowColour::fit(skin_samples(truth).into_iter());
        // The regression's denominator is ln luminance, whose slope on ln S is the
        // luminance-weighted mix of the exponents, not 1: recovered relative to it.
        let mix = {
            let [r, g, b] = truth;
            let l = |s: f32| luminance([0.6 * s.powf(r), 0.4 * s.powf(g), 0.33 * s.powf(b)]).ln();
            (l(1.0) - l(0.5)) / (1.0f32.ln() - 0.5f32.ln())
        };
        for k in 0..3 {
            assert!(
                (fitted.exponents[k] - truth[k] / mix).abs() < 0.03,
                "{:?} against {truth:?} / {mix}",
                fitted.exponents
            );
        }
        assert!(fitted.exponents[0] < 0.9 && fitted.exponents[2] > 1.1, "{:?}", fitted.exponents);
    }

    #[test]
    fn grey_scaling_skin_gives_neutral_exponents_and_flat_light_gives_none() {
        let fitted = ShadowColour::fit(skin_samples([1.0; 3]).into_iter());
        for g in fitted.exponents {
            assert!((g - 1.0).abs() < 1e-3, "{:?}", fitted.exponents);
        }
        // The pixels' brightness does not follow the shading: nothing to learn from.
        let unrelated: Vec<([f32; 3], f32)> = (0..2000)
            .map(|i| ([0.5, 0.3, 0.2].map(|c: f32| c * (1.0 + (i % 3) as f32 * 0.2)), 0.5 + (i % 7) as f32 * 0.05))
            .collect();
        assert_eq!(ShadowColour::fit(unrelated.into_iter()), ShadowColour::NEUTRAL);
        assert_eq!(ShadowColour::fit(skin_samples([0.8, 1.0, 1.2]).into_iter().take(50)), ShadowColour::NEUTRAL);
    }

    #[test]
    fn the_gain_changes_the_mean_skins_luminance_by_the_ratio_and_reddens_a_darkening() {
        let colour = ShadowColour { exponents: [0.8, 1.0, 1.3], mean_skin: [0.6, 0.4, 0.3] };
        for ratio in [0.6f32, 0.9, 1.3] {
            let g = colour.gain(ratio);
            let after = luminance(std::array::from_fn(|k| colour.mean_skin[k] * g[k]));
            assert!((after / luminance(colour.mean_skin) - ratio).abs() < 1e-5);
        }
        let dark = colour.gain(0.7);
        assert!(dark[0] > dark[1] && dark[1] > dark[2], "{dark:?}");
        assert_eq!(ShadowColour::NEUTRAL.gain(0.7), [0.7; 3]);
    }
}
