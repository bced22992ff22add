//! The per-pixel ratios an ageing multiplies the photo by: the shading's (new over old,
//! bounded where the photo does not show the old shading's shadow), the texture model's
//! albedo change (its tint smoothed), a photo's share of the change's colour, and the
//! detail change's gain, whose added light takes the surrounding skin's colour.

use faceage_formats::image::{luminance, LinearImage};
use faceage_formats::model::TextureModel;

use crate::blur::{gaussian_blur, MaskedBlur};
use crate::model_space::instance;
use crate::pixel_window::PixelWindow;
use crate::shadow_colour::ShadowColour;

/// `gain` (per channel, for `pixel`) with its colour reduced to `share`: the brightness
/// change (luminance of the changed pixel over the pixel's) stays, the channels' deviation
/// from it is raised to the power `share` (0: every channel takes the brightness change, so a
/// grey pixel stays grey; 1: `gain` unchanged).
pub(super) fn with_colour_share(pixel: [f32; 3], gain: [f32; 3], share: f32) -> [f32; 3] {
    if share >= 1.0 {
        return gain;
    }
    let before = luminance(pixel);
    let brightness =
        if before > 1e-6 { luminance(std::array::from_fn(|k| pixel[k] * gain[k])) / before } else { luminance(gain) };
    if brightness <= 1e-6 {
        return gain;
    }
    gain.map(|g| brightness * (g.max(1e-6) / brightness).powf(share))
}

/// Gaussian width of [`SurroundingColour`] as a share of the face's size (the square
/// root of its pixel count): about 13 px on a 270-px-wide FG-NET face, wider than a nose's
/// cast shadow.
const SURROUNDING_COLOUR_SIGMA: f32 = 0.05;

/// The chromaticity (colour over its luminance) of the face around each pixel: the
/// photo's colour low-passed over the pixels the change reaches (weighted by `weight`).
/// Blurred on a grid of cells a third of σ wide (the result is smooth at σ, and the full
/// resolution blur cost 0.1 s per target age), then read bilinearly per pixel
/// ([`SurroundingColour::at`], not stored: a large photo's memory).
pub(super) struct SurroundingColour {
    /// G*(w·colour) and G*w on the cells, divided after the bilinear read so that cells
    /// outside the face do not darken its edge.
    smoothed: LinearImage,
    norm: LinearImage,
    cell: usize,
    window: PixelWindow,
}

impl SurroundingColour {
    /// `image` and `weight` hold `window` of a photo of `photo_size`; the cells are the
    /// photo's, so the result does not depend on the window.
    pub(super) fn new(image: &LinearImage, weight: &[f32], window: PixelWindow, photo_size: (usize, usize)) -> Self {
        let face_px = weight.iter().filter(|&&w| w > 0.0).count() as f32;
        let sigma = (SURROUNDING_COLOUR_SIGMA * face_px.sqrt()).max(1.0);
        let cell = ((sigma / 3.0) as usize).max(1);
        let (cells_x, cells_y) = (photo_size.0.div_ceil(cell), photo_size.1.div_ceil(cell));
        let mut cell_weight = vec![0.0f32; cells_x * cells_y];
        let mut cell_colour = vec![vec![0.0f32; cells_x * cells_y]; 3];
        for (i, (p, &w)) in image.pixels.iter().zip(weight).enumerate() {
            if w > 0.0 {
                let (x, y) = window.pixel(i);
                let c = (y / cell) * cells_x + x / cell;
                cell_weight[c] += w;
                for k in 0..3 {
                    cell_colour[k][c] += w * p[k];
                }
            }
        }
        let blur = MaskedBlur::new(&cell_weight, cells_x, cells_y, sigma / cell as f32);
        let channels: Vec<Vec<f32>> = cell_colour.iter().map(|c| blur.convolve_full(c)).collect();
        let (width, height) = (cells_x as u32, cells_y as u32);
        let pixels = (0..cells_x * cells_y).map(|c| [channels[0][c], channels[1][c], channels[2][c]]).collect();
        let smoothed = LinearImage { width, height, pixels };
        let norm = LinearImage { width, height, pixels: blur.norm_full().iter().map(|&n| [n; 3]).collect() };
        Self { smoothed, norm, cell, window }
    }

    /// The surrounding chromaticity at pixel `i` of the window (a pixel of positive weight).
    pub(super) fn at(&self, i: usize) -> [f32; 3] {
        let (x, y) = self.window.pixel(i);
        let (x, y) = ((x as f32 + 0.5) / self.cell as f32, (y as f32 + 0.5) / self.cell as f32);
        let n = self.norm.sample_bilinear(x, y)[0];
        let colour = self.smoothed.sample_bilinear(x, y).map(|c| c / n.max(1e-12));
        let l = luminance(colour);
        if n > 1e-12 && l > 1e-6 {
            colour.map(|c| c / l)
        } else {
            [1.0; 3]
        }
    }
}

/// `pixel` times the detail change `gain`, where a brightening adds light of the
/// surrounding skin's chromaticity `surrounding` (scaled to `share` of its colour) instead
/// of the pixel's own: lifting a shadow must not scale up the shadow's saturated colour
/// (skin in shadow is redder; a lifted nose shadow turned into an orange streak).
/// A darkening stays a plain gain.
pub(super) fn with_detail_gain(pixel: [f32; 3], gain: [f32; 3], surrounding: [f32; 3], share: f32) -> [f32; 3] {
    let before = luminance(pixel);
    let gained: [f32; 3] = std::array::from_fn(|k| pixel[k] * gain[k]);
    let added = luminance(gained) - before;
    if added <= 0.0 || before <= 1e-6 {
        return gained.map(|c| c.max(0.0));
    }
    // The added light's colour moves from the pixel's own to the surrounding skin's; the
    // gain's own colour (its deviation from a brightness change) stays.
    let brightness = 1.0 + added / before;
    std::array::from_fn(|k| {
        let tint = 1.0 + share * (surrounding[k] - 1.0);
        (gained[k] + added * gain[k] / brightness * (tint - pixel[k] / before)).max(0.0)
    })
}

/// The texture model's albedo `ratio` at a pixel of skin with its change of brightness in
/// the photo's shadow colour: the brightness change (the ratio's luminance `l`) takes the
/// colour the photo's skin takes when it darkens or lightens (`shadow`, as the shading
/// change does), and the ratio's own tint fades out as `|ln l|` grows to
/// [`BRIGHTNESS_TINT_FADE`]. The texture direction's darkening is mostly the folds that
/// deepen with age, which the delit training textures kept; its tint there was the training
/// prints' shadow colour, and tinted aged skin grey-green beside the nose (033A18, 013A25
/// at +20). Lightening is treated alike, so that rejuvenating and ageing back undo each
/// other. Where the brightness hardly changes, the model's tint stays.
pub(super) fn brightness_in_shadow_colour(ratio: [f32; 3], shadow: &ShadowColour) -> [f32; 3] {
    let l = luminance(ratio);
    if !(l > 0.0 && l.is_finite()) || l == 1.0 {
        return ratio;
    }
    let keep = (1.0 - l.ln().abs() / BRIGHTNESS_TINT_FADE).clamp(0.0, 1.0);
    let gain = shadow.gain(l);
    std::array::from_fn(|k| gain[k] * (ratio[k] / l).powf(keep))
}

/// `|ln l|` of the albedo ratio's luminance at which its tint has given way entirely to the
/// photo's shadow colour (5 % darker; see [`brightness_in_shadow_colour`]); below it the
/// two blend, so the ratio stays continuous where the change turns from lightening to
/// darkening.
const BRIGHTNESS_TINT_FADE: f32 = 0.0513;

/// Albedo below this is too dark to divide by (the change is then taken relative to it).
const MIN_ALBEDO: f32 = 0.02;

/// The texture model's relative change of albedo for an age coefficient step,
/// `(mean + Δ) / mean` per texel and channel, bounded to [0.5, 2], as a UV image, its
/// tint (each channel's log ratio less the luminance's) smoothed over
/// [`TINT_SMOOTHING_SHARE`] of the texture's side.
pub(super) fn albedo_ratio(texture: &TextureModel, step: &[f32]) -> LinearImage {
    let aged = instance(&texture.linear, step);
    let ratios: Vec<[f32; 3]> = aged
        .chunks_exact(3)
        .zip(texture.linear.mean.chunks_exact(3))
        .map(|(a, m)| {
            std::array::from_fn(|k| {
                let base = m[k].max(MIN_ALBEDO);
                ((a[k] - m[k] + base) / base).clamp(0.5, 2.0)
            })
        })
        .collect();
    let (w, h) = (texture.width as usize, texture.height as usize);
    let sigma = TINT_SMOOTHING_SHARE * w.max(h) as f32;
    let covered: Vec<f32> = texture.coverage.iter().map(|&c| if c > 0 { 1.0 } else { 0.0 }).collect();
    let pixels = if ratios.len() != w * h || covered.len() != w * h || sigma < 0.5 {
        ratios
    } else {
        // The per-texel trends' tint is mostly noise (a mottle of orange and blue on an
        // aged face); its brightness, the folds' darkening, stays sharp. Normalised by
        // the covered texels so that the tint does not fade towards a chart's edge.
        let norm = gaussian_blur(&covered, w, h, sigma);
        let tints: [Vec<f32>; 3] = std::array::from_fn(|k| {
            let tint: Vec<f32> =
                ratios.iter().zip(&covered).map(|(r, c)| c * (r[k].ln() - luminance(*r).ln())).collect();
            gaussian_blur(&tint, w, h, sigma)
        });
        ratios
            .iter()
            .enumerate()
            .map(|(i, r)| {
                if covered[i] == 0.0 || norm[i] <= 1e-6 {
                    return *r;
                }
                let l = luminance(*r);
                let raw: [f32; 3] = std::array::from_fn(|k| l * (tints[k][i] / norm[i]).exp());
                // The tint changed the luminance slightly: scale it back to the texel's.
                let scale = l / luminance(raw).max(1e-6);
                raw.map(|v| (v * scale).clamp(0.5, 2.0))
            })
            .collect()
    };
    LinearImage { width: texture.width, height: texture.height, pixels }
}

/// Width (Gaussian σ) over which the texture age direction's tint is smoothed, as a share of
/// the texture's side (2.5 texels at 256²).
const TINT_SMOOTHING_SHARE: f32 = 0.01;

/// `new / old` shading, bounded so that a grazing normal cannot blow a pixel up.
/// `observed` is the photo's own shading there, in the units of `new` and `old` (see
/// [`Ager::shading_excess`](super::Ager::shading_excess)): a brightening takes the pixel no further than the new
/// shading would show it.
pub(super) fn shading_ratio(new: f32, old: f32, dim: f32, observed: f32) -> f32 {
    if old <= 1e-4 {
        return 1.0;
    }
    let new = new.max(0.0);
    // A brightening is damped where the old shading was dim: on a grazing, self-shadowed
    // surface (the jaw's underside) a small shading change over a small shading lifted the
    // photo's shadow by up to the bound, a glowing rim along the aged jaw line. Darkening
    // is not damped: a deepening fold is the shading's ageing.
    let mut ratio = if new > old { (new + dim) / (old + dim) } else { new / old };
    // Where the photo is brighter than the model's old shading predicts, it does not show
    // the shadow the change would lift: the fitted lower lip's underside, whose thinning
    // with age turns it to the light, lifted photos that showed little shadow there into a
    // pale, glowing band.
    if ratio > 1.0 && observed > 1e-4 {
        ratio = ratio.min((new / observed).max(1.0));
    }
    ratio.clamp(0.6, 1.6)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::model::LinearModel;

    #[test]
    fn a_brightening_of_a_dim_shading_is_damped_and_a_darkening_is_not() {
        let dim = 0.25;
        // The photo shows the model's old shading (observed = old) in all but the last case.
        // A grazing surface lit 1.6 times as much: damped to (0.16 + d) / (0.1 + d).
        assert!((shading_ratio(0.16, 0.1, dim, 0.1) - 0.41 / 0.35).abs() < 1e-6);
        // A lit surface keeps most of its brightening.
        let lit = shading_ratio(1.2, 1.0, dim, 1.0);
        assert!(lit > 1.15 && lit < 1.2, "{lit}");
        // A deepening fold darkens in full, within the bounds, whatever the photo shows.
        assert!((shading_ratio(0.21, 0.3, dim, 0.3) - 0.7).abs() < 1e-6);
        assert!((shading_ratio(0.21, 0.3, dim, 0.6) - 0.7).abs() < 1e-6);
        assert_eq!(shading_ratio(0.01, 0.3, dim, 0.3), 0.6);
        assert_eq!(shading_ratio(0.5, 0.0, dim, 0.5), 1.0, "no old shading: no change");
    }

    #[test]
    fn a_brightening_stops_at_the_new_shading_the_photo_would_show() {
        let dim = 0.25;
        // The model lifts a shadow from 0.5 to 0.8; the photo shows it only at 0.7.
        assert!((shading_ratio(0.8, 0.5, dim, 0.7) - 0.8 / 0.7).abs() < 1e-6);
        // A photo as bright as the new shading, or brighter, is not lifted at all.
        assert_eq!(shading_ratio(0.8, 0.5, dim, 0.8), 1.0);
        assert_eq!(shading_ratio(0.8, 0.5, dim, 1.1), 1.0);
        // A photo as dark as the model says takes the (damped) lift in full.
        assert!((shading_ratio(0.8, 0.5, dim, 0.5) - 1.05 / 0.75).abs() < 1e-6);
    }

    #[test]
    fn the_colour_changes_tint_is_smoothed_and_its_brightness_kept() {
        // 128 × 128 texels, the left 96 columns covered: skin darkening towards the right,
        // with a texel-to-texel tint noise and a constant reddening.
        let (w, h) = (128usize, 128usize);
        let covered = |t: usize| t % w < 96;
        let mean: Vec<f32> = (0..w * h).flat_map(|t| if covered(t) { [0.5, 0.35, 0.3] } else { [0.0; 3] }).collect();
        let delta: Vec<f32> = (0..w * h)
            .flat_map(|t| {
                if !covered(t) {
                    return [0.0; 3];
                }
                let dark = -0.001 * (t % w) as f32;
                let noise = if (t * 7919) % 3 == 0 { 0.04 } else { -0.02 };
                [dark + 0.02 + noise, dark - noise, dark + noise]
            })
            .collect();
        let texture = TextureModel {
            width: w as u32,
            height: h as u32,
            linear: LinearModel {
                dim: (3 * w * h) as u32,
                mean: mean.clone(),
                components: delta.clone(),
                std_dev: vec![1.0],
            },
            coverage: (0..w * h).map(|t| covered(t) as u8).collect(),
        };
        let smoothed = albedo_ratio(&texture, &[1.0]);
        let raw: Vec<[f32; 3]> = (0..w * h)
            .map(|t| std::array::from_fn(|k| (mean[3 * t + k] + delta[3 * t + k]) / mean[3 * t + k].max(MIN_ALBEDO)))
            .collect();
        let tint = |r: [f32; 3]| r.map(|v| v.ln() - luminance(r).ln());
        let (mut spread_raw, mut spread_smoothed, mut mean_red_raw, mut mean_red_smoothed, mut n) =
            (0.0, 0.0, 0.0, 0.0, 0.0);
        for y in 8..h - 8 {
            for x in 8..80 {
                let t = y * w + x;
                let (r, s) = (raw[t], smoothed.pixels[t]);
                assert!(
                    (luminance(s) - luminance(r)).abs() < 1e-4,
                    "texel {t}: brightness {} against {}",
                    luminance(s),
                    luminance(r)
                );
                spread_raw += tint(r)[2].powi(2);
                spread_smoothed += tint(s)[2].powi(2);
                mean_red_raw += tint(r)[0];
                mean_red_smoothed += tint(s)[0];
                n += 1.0;
            }
        }
        assert!(spread_smoothed < 0.25 * spread_raw, "tint spread {spread_smoothed} against {spread_raw}");
        assert!((mean_red_smoothed / n - mean_red_raw / n).abs() < 0.01, "the reddening stays");
        assert!(mean_red_raw / n > 0.02);
        assert_eq!(smoothed.pixels[w - 1], [1.0; 3], "an uncovered texel: no change");
    }

    #[test]
    fn the_albedos_change_of_brightness_takes_the_photos_shadow_colour() {
        // A warm photo: red darkens least. The model darkens by 20 % with a green tint.
        let shadow = ShadowColour { exponents: [0.8, 1.05, 1.2], mean_skin: [0.6, 0.4, 0.33] };
        let green = [0.76f32, 0.83, 0.78];
        let l = luminance(green);
        assert!(-l.ln() > BRIGHTNESS_TINT_FADE);
        let taken = brightness_in_shadow_colour(green, &shadow);
        assert_eq!(taken, shadow.gain(l), "beyond the fade the darkening is the photo's shadow colour");
        assert!(taken[0] > taken[1], "the darkened skin stays warm: {taken:?}");
        // Its brightness on the mean skin is the model's darkening.
        let skin = shadow.mean_skin;
        let darkened = luminance(std::array::from_fn(|k| skin[k] * taken[k])) / luminance(skin);
        assert!((darkened - l).abs() < 1e-5, "{darkened} against {l}");
        // The inverse lightening undoes it (rejuvenating, then ageing back).
        let lifted = brightness_in_shadow_colour(green.map(|v| 1.0 / v), &shadow);
        for k in 0..3 {
            assert!((lifted[k] * taken[k] - 1.0).abs() < 0.01, "channel {k}: {} after both", lifted[k] * taken[k]);
        }
        assert_eq!(brightness_in_shadow_colour([1.0; 3], &shadow), [1.0; 3]);
        // Continuous where the change turns: near brightness 1 the model's tint is nearly whole.
        let slight = [0.9995f32, 0.9985, 1.004];
        let near = brightness_in_shadow_colour(slight, &shadow);
        assert!(near.iter().zip(&slight).all(|(a, b)| (a - b).abs() < 2e-3), "{near:?} against {slight:?}");
        // Half way through the fade, half the model's tint (in log) remains.
        let half = green.map(|v| v * (-0.5 * BRIGHTNESS_TINT_FADE).exp() / l);
        let lh = luminance(half);
        let got = brightness_in_shadow_colour(half, &shadow);
        let gain = shadow.gain(lh);
        for k in 0..3 {
            let kept = (got[k] / gain[k]).ln() / (half[k] / lh).ln();
            assert!((kept - 0.5).abs() < 0.02, "channel {k}: {kept} of the tint kept");
        }
    }

    #[test]
    fn colour_share_keeps_the_brightness_change_and_scales_the_tint() {
        let (pixel, gain) = ([0.6, 0.4, 0.3], [0.8, 1.1, 1.3]);
        assert_eq!(with_colour_share(pixel, gain, 1.0), gain);
        let brightness = |g: [f32; 3]| luminance(std::array::from_fn(|k| pixel[k] * g[k])) / luminance(pixel);
        let grey = with_colour_share(pixel, gain, 0.0);
        assert!(grey.iter().all(|&g| (g - grey[0]).abs() < 1e-6), "share 0 left a tint: {grey:?}");
        assert!((brightness(grey) - brightness(gain)).abs() < 1e-5);
        // Half the share: each channel's deviation from the brightness change is halved in log.
        let half = with_colour_share(pixel, gain, 0.5);
        for k in 0..3 {
            let (b, g, h) = (brightness(gain).ln(), gain[k].ln(), half[k].ln());
            assert!((h - b - 0.5 * (g - b)).abs() < 1e-5, "channel {k}: {half:?}");
        }
    }

    #[test]
    fn the_surrounding_colour_is_the_faces_and_does_not_take_the_background() {
        // 280 × 220 face pixels: σ ≈ 12 px, blurred on cells of 4 px.
        let (w, h) = (400usize, 300usize);
        let face = |x: usize, y: usize| (60..340).contains(&x) && (40..260).contains(&y);
        // Skin on the face, a saturated blue background next to it.
        let skin = [0.5f32, 0.3, 0.2];
        let pixels: Vec<[f32; 3]> =
            (0..w * h).map(|i| if face(i % w, i / w) { skin } else { [0.05, 0.1, 0.9] }).collect();
        let weight: Vec<f32> = (0..w * h).map(|i| if face(i % w, i / w) { 1.0 } else { 0.0 }).collect();
        let image = LinearImage { width: w as u32, height: h as u32, pixels };
        let colour = SurroundingColour::new(&image, &weight, PixelWindow::whole(w, h), (w, h));
        let expected = skin.map(|c| c / luminance(skin));
        for (i, &wt) in weight.iter().enumerate() {
            if wt > 0.0 {
                let c = colour.at(i);
                for k in 0..3 {
                    assert!((c[k] - expected[k]).abs() < 1e-4, "pixel {i}: {c:?} against {expected:?}");
                }
            }
        }
        // A face half skin, half a paler skin: the left edge takes the left half's colour.
        let pale = [0.6f32, 0.5, 0.45];
        let half: Vec<[f32; 3]> = (0..w * h).map(|i| if i % w < 200 { skin } else { pale }).collect();
        let half = LinearImage { width: w as u32, height: h as u32, pixels: half };
        let colour = SurroundingColour::new(&half, &weight, PixelWindow::whole(w, h), (w, h));
        let left = colour.at(150 * w + 61);
        // Read on a window of the photo, the same colour to the bit.
        let window = PixelWindow { x0: 50, y0: 30, w: 300, h: 240 };
        let part_weight: Vec<f32> = (0..window.len()).map(|j| weight[(30 + j / 300) * w + 50 + j % 300]).collect();
        let on_window = SurroundingColour::new(&window.crop(&half), &part_weight, window, (w, h));
        assert_eq!(on_window.at((150 - 30) * 300 + 61 - 50).map(f32::to_bits), left.map(f32::to_bits));
        assert!((left[0] - expected[0]).abs() < 0.05 * expected[0], "{left:?} against {expected:?}");
    }

    #[test]
    fn a_lifted_shadow_takes_the_surrounding_skin_colour_and_a_darkening_keeps_its_own() {
        // A reddish shadow pixel on paler skin (chromaticity of luminance 1).
        let shadow = [0.20f32, 0.09, 0.06];
        let skin: [f32; 3] = {
            let lit = [0.60f32, 0.42, 0.35];
            lit.map(|c| c / luminance(lit))
        };
        let saturation = |p: [f32; 3]| (p[0] - p[2]) / p[0];
        let lifted = with_detail_gain(shadow, [1.4; 3], skin, 1.0);
        assert!((luminance(lifted) - 1.4 * luminance(shadow)).abs() < 1e-6, "the brightening is kept");
        let plain = shadow.map(|c| c * 1.4);
        assert!(saturation(lifted) < saturation(plain) - 0.05, "{lifted:?} is as red as {plain:?}");
        // Exactly the shadow plus 0.4 of its luminance in the skin's colour.
        for k in 0..3 {
            assert!((lifted[k] - (shadow[k] + 0.4 * luminance(shadow) * skin[k])).abs() < 1e-6);
        }
        // A black-and-white photo: the added light is grey.
        let grey = with_detail_gain([0.1; 3], [1.4; 3], skin, 0.0);
        assert!(grey.iter().all(|&c| (c - 0.14).abs() < 1e-6), "{grey:?}");
        assert_eq!(with_detail_gain(shadow, [0.7; 3], skin, 1.0), shadow.map(|c| c * 0.7));
    }
}
