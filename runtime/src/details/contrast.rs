//! The contrast of the face's fine detail, and how ageing raises it (photo models).
//!
//! Within FG-NET's subjects the face's fine luminance detail gains contrast with age while
//! the photo's surround (hair, background) does not, so it is the face and not the print:
//! the energy of bands at 1–9 % of the eye distance rises by 0.1–0.3 (ln) per decade.
//! The texture model's change is the population's mean, smooth where people differ, and a
//! donor's bands are taken only where stronger than the photo's own, so an aged face
//! gains less than that; bilinear warping even loses some of the finest band. The builder
//! measures the trend on its training photos ([`measure`], stored as
//! [`DetailContrast`]); ageing raises each band of the aged face, uniformly over the
//! face, to the input's energy plus the trend where the other stages left it lower
//! (`raise_to_trend`).
//!
//! Bands are differences of Gaussian low-passes of the luminance: band `l` is the image
//! low-passed at σ_{l−1} less at σ_l = σ_0 · 2^l (band 0: the image less its σ_0
//! low-pass), σ_0 = [`FINEST_SIGMA_SHARE`] × the distance between the eye centres, so a
//! band is the same part of the face at any resolution. Energy is measured on the upper
//! face's skin between the 68 landmarks (from the nose's base to the brows: cheeks, nose,
//! round the eyes, without the eyes and the brows; `UPPER_FACE`) as
//! `ln(mean band² / mean luminance²)`; the raise applies to all of the face's skin but the
//! lids round the eyes (`FaceGeometry::eye_fade`).

use faceage_formats::details::DetailContrast;
use faceage_formats::image::{luminance, LinearImage};
use rayon::prelude::*;

use crate::blur::{low_pass, low_pass_block, low_pass_of_ones, low_pass_reach};
use crate::distance::squared_distance_to;
use crate::fit::eye_centres;
use crate::pixel_window::{PixelWindow, PointBox};
use crate::polygon::polygon_mask;

/// Bands measured and raised, fine to coarse.
pub const CONTRAST_BANDS: usize = 4;

/// σ of the finest band's low-pass: 0.7 px at 60 px between the eye centres (about
/// FG-NET's scans), the finest band such a photo resolves.
pub const FINEST_SIGMA_SHARE: f32 = 0.7 / 60.0;

/// The measured skin keeps this share of the eye distance from its outline and the eyes
/// (their landmarks lie on their edges).
const EDGE_MARGIN_SHARE: f32 = 0.07;

/// The raise leaves the face's detail as it is within this share of the eye distance of
/// the eyes' outlines, and raises it fully from [`EYE_FADE_SHARE`] on.
const EYE_KEEP_SHARE: f32 = 0.1;
const EYE_FADE_SHARE: f32 = 0.3;

/// … and this share from the brows' landmarks, which mark the brows' upper edge.
const BROW_MARGIN_SHARE: f32 = 0.2;

/// The measured skin's outline below the brows (iBUG indices): the jaw's top three points
/// on each side and the nose's base between them. Below it stubble, a moustache or a
/// beard would count as the face's detail, and older photos show them more often.
const UPPER_FACE: [usize; 11] = [0, 1, 2, 31, 32, 33, 34, 35, 14, 15, 16];

/// Fewest pixels a measurement needs.
const MIN_PIXELS: usize = 50;

/// A band's amplitude is raised at most by this factor.
const MAX_BAND_GAIN: f32 = 2.0;

/// The surround of [`measure`]: the landmarks' box grown by this share of its size on
/// each side, less the box grown by [`SURROUND_INNER_SHARE`].
const SURROUND_OUTER_SHARE: f32 = 1.0;
const SURROUND_INNER_SHARE: f32 = 0.3;

/// Log band energies of one photo, fine to coarse (see the module).
#[derive(Clone, Debug, PartialEq)]
pub struct BandEnergies {
    /// On the face's skin.
    pub face: Vec<f32>,
    /// In the photo's surround (hair, background, clothes): how sharp the print is;
    /// `None` when the photo shows too little of it.
    pub surround: Option<Vec<f32>>,
}

/// The band energies of `photo`'s face (68 iBUG landmarks, pixels) and surround; `None`
/// without 68 landmarks or when the face's skin is too small to measure.
pub fn measure(photo: &LinearImage, landmarks: &[[f32; 2]]) -> Option<BandEnergies> {
    let geometry = FaceGeometry::new(landmarks)?;
    let (w, h) = (photo.width as usize, photo.height as usize);
    let grow = |share: f32| geometry.grown_box(share, w, h);
    let window = grow(SURROUND_OUTER_SHARE);
    let skin = geometry.skin_mask(window);
    // Within 3σ of the window's edge the low-passes see part of their kernel only.
    let pad = geometry.reach();
    let inner = grow(SURROUND_INNER_SHARE);
    let surround: Vec<bool> = (0..window.len())
        .map(|i| {
            let (x, y) = (i % window.w, i / window.w);
            let inside_pad = x >= pad && y >= pad && x + pad < window.w && y + pad < window.h;
            inside_pad && !inner.contains(window.x0 + x, window.y0 + y)
        })
        .collect();
    let [face, surround] = Bands::log_energies_of(photo, window, &geometry.sigmas(), [&skin, &surround]);
    Some(BandEnergies { face: face?, surround })
}

/// [`measure`]'s face energies, to the bit, from the part of its window the skin's bands
/// read: that window grows the landmarks' box by its size on each side for the surround,
/// which the runtime does not need (most of a large photo's pixels and its time).
pub fn measure_face(photo: &LinearImage, landmarks: &[[f32; 2]]) -> Option<Vec<f32>> {
    let geometry = FaceGeometry::new(landmarks)?;
    let (w, h) = (photo.width as usize, photo.height as usize);
    let surround = geometry.grown_box(SURROUND_OUTER_SHARE, w, h);
    let skin = geometry.skin_box(surround);
    let sigmas = geometry.sigmas();
    let reach = sigmas.iter().map(|&s| low_pass_reach(s.max(MIN_SIGMA))).max().unwrap_or(0);
    // The window starts a common multiple of the bands' block sides after `surround`'s
    // start, unless it reaches that start.
    let block = sigmas.iter().map(|&s| low_pass_block(s.max(MIN_SIGMA))).fold(1, lcm);
    let start = |skin: usize, from: usize| from + (skin.saturating_sub(reach).max(from) - from) / block * block;
    let (x0, y0) = (start(skin.x0, surround.x0), start(skin.y0, surround.y0));
    let x1 = (skin.x0 + skin.w + reach).min(surround.x0 + surround.w);
    let y1 = (skin.y0 + skin.h + reach).min(surround.y0 + surround.h);
    let window = PixelWindow { x0, y0, w: x1.saturating_sub(x0), h: y1.saturating_sub(y0) };
    let [face] = Bands::log_energies_of(photo, window, &sigmas, [&geometry.skin_mask(window)]);
    face
}

fn lcm(a: usize, b: usize) -> usize {
    let gcd = |mut a: usize, mut b: usize| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a
    };
    a / gcd(a, b).max(1) * b
}

/// Raises each band of the aged face in `image` to `input` (the photo's [`measure`]d face
/// energies) plus `trend` × `years` where it is lower, applied where `weight` (per pixel of
/// `image`) > 0 and in proportion to it. `image` holds the window of the photo whose
/// top-left pixel is `origin` ((0, 0) for the whole photo); `landmarks` are the aged
/// face's, in the photo's pixels. Returns the amplitude gain of each
/// band (1 where nothing changed); `None` and no change when the face cannot be measured,
/// `years` is not positive, or the trend was measured on other bands than [`measure`]'s
/// (another number of them, or another finest σ).
pub(crate) fn raise_to_trend(
    image: &mut LinearImage,
    origin: (usize, usize),
    landmarks: &[[f32; 2]],
    weight: &[f32],
    input: &[f32],
    trend: &DetailContrast,
    years: f32,
) -> Option<Vec<f32>> {
    let (w, h) = (image.width as usize, image.height as usize);
    let same_bands = trend.log_energy_per_year.len() == CONTRAST_BANDS
        && input.len() == CONTRAST_BANDS
        && (trend.finest_sigma_share - FINEST_SIGMA_SHARE).abs() <= 1e-6 * FINEST_SIGMA_SHARE;
    if years <= 0.0 || !same_bands || weight.len() != w * h {
        return None;
    }
    let geometry = FaceGeometry::new(landmarks)?;
    let sigmas = geometry.sigmas();
    // Everything the weight reaches, with room for the widest blur.
    let pad = geometry.reach();
    let window = PixelWindow::around(weight.iter().map(|&v| v > 0.0), w, h, pad)?;
    // The skin is found in the photo's pixels, where the landmarks are.
    let mask = geometry.skin_mask(PixelWindow { x0: window.x0 + origin.0, y0: window.y0 + origin.1, ..window });
    let eye_fade = geometry.eye_fade(origin, w, h);
    let low_passes = LowPasses::new(window, &sigmas);
    let target: Vec<f32> = input.iter().zip(&trend.log_energy_per_year).map(|(e, t)| e + t * years).collect();
    // The bands overlap in frequency: scaling a band moves its own measured energy by less
    // than the scale says, and its neighbours' too. Rounds of measuring and raising close
    // in on the targets (within a few hundredths of a unit of ln energy). A later round may
    // take back what an earlier one added, never what the other stages left.
    let mut total = vec![1.0f32; input.len()];
    for _ in 0..RAISE_ROUNDS {
        let bands = Bands::of(image, window, &low_passes);
        let aged = bands.log_energies(&mask)?;
        let gains: Vec<f32> = (0..input.len())
            .map(|l| (0.5 * (target[l] - aged[l])).exp().clamp(1.0 / total[l], MAX_BAND_GAIN / total[l]))
            .collect();
        if gains.iter().all(|&g| (g - 1.0).abs() < CLOSE_ENOUGH) {
            break;
        }
        bands.amplify(image, weight, &eye_fade, &gains);
        total.iter_mut().zip(&gains).for_each(|(t, g)| *t *= g);
    }
    Some(total)
}

/// How far beyond the weighted pixels `raise_to_trend` reads the photo (pixels; 0
/// when `landmarks` cannot be measured): 3σ of its widest low-pass.
pub(crate) fn raise_reach(landmarks: &[[f32; 2]]) -> usize {
    FaceGeometry::new(landmarks).map_or(0, |g| g.reach())
}

/// Rounds of `raise_to_trend`.
const RAISE_ROUNDS: usize = 5;

/// A band gain this close to 1 is not applied.
const CLOSE_ENOUGH: f32 = 0.01;

/// The luminance bands of a window of the photo.
struct Bands {
    window: PixelWindow,
    luminance: Vec<f32>,
    /// Fine to coarse, each `window.len()` long.
    bands: Vec<Vec<f32>>,
}

impl Bands {
    fn of(image: &LinearImage, window: PixelWindow, low_passes: &LowPasses) -> Self {
        let lum = window_luminance(image, window);
        let mut finer = lum.clone();
        let bands = (0..low_passes.inside.len())
            .map(|l| {
                let low = low_passes.apply(l, &lum);
                let band = finer.iter().zip(&low).map(|(f, l)| f - l).collect();
                finer = low;
                band
            })
            .collect();
        Self { window, luminance: lum, bands }
    }

    /// [`Bands::log_energies`] over each of the `masks`, of the bands at `sigmas`, to the
    /// bit; one band at a time, for the measure's window, which is most of a large photo.
    fn log_energies_of<const M: usize>(
        image: &LinearImage,
        window: PixelWindow,
        sigmas: &[f32],
        masks: [&[bool]; M],
    ) -> [Option<Vec<f32>>; M] {
        let lum = window_luminance(image, window);
        let stats = masks.map(|mask| masked_luminance(&lum, mask, window));
        let mut energies: [Vec<f32>; M] = std::array::from_fn(|_| Vec::with_capacity(sigmas.len()));
        let mut finer = lum.clone();
        for l in 0..sigmas.len() {
            let low = LowPasses::new(window, &sigmas[l..=l]).apply(0, &lum);
            let band: Vec<f32> = finer.iter().zip(&low).map(|(f, l)| f - l).collect();
            finer = low;
            for ((out, mask), stat) in energies.iter_mut().zip(masks).zip(&stats) {
                if let Some(stat) = stat {
                    out.push(log_energy(&band, mask, *stat));
                }
            }
        }
        std::array::from_fn(|m| stats[m].map(|_| std::mem::take(&mut energies[m])))
    }

    /// Scales each band of `image`'s luminance in the window by its gain, where `weight`
    /// (per pixel of `image`) times `fade` is positive and in proportion to it; the pixel
    /// keeps its colour. A band is scaled as a contrast: its value over the low-pass it
    /// rides on, the pixel multiplied by `exp` of the scaled contrasts' change. Scaling the
    /// band's luminance itself (`lum + Σ (g − 1) · band`) took a dark pixel's whole
    /// luminance away where the shading stage had deepened a shadow (the sides of an aged
    /// nose fell to a fifth of their brightness, black blotches).
    fn amplify(&self, image: &mut LinearImage, weight: &[f32], fade: &EyeFade, gains: &[f32]) {
        let w = image.width as usize;
        let PixelWindow { x0, y0, w: ww, h: wh } = self.window;
        image.pixels.par_chunks_mut(w).enumerate().skip(y0).take(wh).for_each(|(y, row)| {
            for x in x0..x0 + ww {
                let (wt, j) = (weight[y * w + x] * fade.at(x, y), (y - y0) * ww + (x - x0));
                let lum = self.luminance[j];
                if wt <= 0.0 || lum <= 1e-6 {
                    continue;
                }
                // Band l rides on the low-pass at σ_l: the luminance less the bands up to l.
                let mut low = lum;
                let mut contrast_change = 0.0f32;
                for (band, gain) in self.bands.iter().zip(gains) {
                    low -= band[j];
                    contrast_change += (gain - 1.0) * band[j] / low.max(1e-6);
                }
                let ratio = (wt * contrast_change).exp().clamp(0.5, 2.0);
                row[x] = row[x].map(|v| v * ratio);
            }
        });
    }

    /// `ln(mean band² / mean luminance²)` over the `mask`ed pixels, per band.
    fn log_energies(&self, mask: &[bool]) -> Option<Vec<f32>> {
        let stat = masked_luminance(&self.luminance, mask, self.window)?;
        Some(self.bands.iter().map(|band| log_energy(band, mask, stat)).collect())
    }
}

/// The luminance of `window` of `image`.
fn window_luminance(image: &LinearImage, window: PixelWindow) -> Vec<f32> {
    let width = image.width as usize;
    (0..window.len()).into_par_iter().map(|j| luminance(image.pixels[window.photo_index(j, width)])).collect()
}

/// How many pixels of `window` the `mask` holds and their mean `luminance`; `None` when
/// too few or too dark to measure.
fn masked_luminance(luminance: &[f32], mask: &[bool], window: PixelWindow) -> Option<(usize, f64)> {
    let count = mask.iter().filter(|&&m| m).count();
    if count < MIN_PIXELS || mask.len() != window.len() {
        return None;
    }
    let lum = luminance.iter().zip(mask).filter(|(_, &m)| m).map(|(&l, _)| l as f64).sum::<f64>() / count as f64;
    (lum > 1e-9).then_some((count, lum))
}

/// `ln(mean band² / mean luminance²)` over the `mask`ed pixels, of which there are `count`
/// with mean luminance `lum`.
fn log_energy(band: &[f32], mask: &[bool], (count, lum): (usize, f64)) -> f32 {
    let energy =
        band.iter().zip(mask).filter(|(_, &m)| m).map(|(&b, _)| (b as f64).powi(2)).sum::<f64>() / count as f64;
    ((energy + 1e-12) / (lum * lum)).ln() as f32
}

/// The narrowest low-pass (pixels).
const MIN_SIGMA: f32 = 0.3;

/// The Gaussian low-passes of a window's bands, each normalised by how much of its kernel
/// lies inside the window: where a face reaches the photo's edge, the edge is no step to
/// zero, which the bands would take for detail and the raise would brighten.
struct LowPasses {
    w: usize,
    h: usize,
    sigmas: Vec<f32>,
    /// Per band, the low-pass of 1 inside the window, as its factors along x and y (held
    /// as a window of floats per band, they added 50 MB to a 24-MP portrait's peak).
    inside: Vec<(Vec<f32>, Vec<f32>)>,
}

impl LowPasses {
    fn new(window: PixelWindow, sigmas: &[f32]) -> Self {
        let (w, h) = (window.w, window.h);
        let sigmas: Vec<f32> = sigmas.iter().map(|s| s.max(MIN_SIGMA)).collect();
        let inside = sigmas.iter().map(|&s| low_pass_of_ones(w, h, s)).collect();
        Self { w, h, sigmas, inside }
    }

    fn apply(&self, band: usize, values: &[f32]) -> Vec<f32> {
        let mut low = low_pass(values, self.w, self.h, self.sigmas[band]);
        let (along_x, along_y) = &self.inside[band];
        low.par_chunks_mut(self.w.max(1)).zip(along_y).for_each(|(row, &fy)| {
            row.iter_mut().zip(along_x).for_each(|(v, &fx)| *v /= (fx * fy).max(1e-6));
        });
        low
    }
}

/// [`FaceGeometry::eye_fade`]: stored round the eyes (`near`, in the image's pixels), 1
/// everywhere else.
struct EyeFade {
    near: PixelWindow,
    values: Vec<f32>,
}

impl EyeFade {
    fn at(&self, x: usize, y: usize) -> f32 {
        if self.near.contains(x, y) {
            self.values[(y - self.near.y0) * self.near.w + (x - self.near.x0)]
        } else {
            1.0
        }
    }
}

/// The 68 landmarks and the scale they give.
struct FaceGeometry<'a> {
    landmarks: &'a [[f32; 2]],
    eye_distance: f32,
}

impl<'a> FaceGeometry<'a> {
    fn new(landmarks: &'a [[f32; 2]]) -> Option<Self> {
        if landmarks.len() != 68 || landmarks.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let (left, right) = eye_centres(landmarks)?;
        let eye_distance = (left[0] - right[0]).hypot(left[1] - right[1]);
        (eye_distance > 1.0).then_some(Self { landmarks, eye_distance })
    }

    /// The bands' low-pass widths in pixels (see the module).
    fn sigmas(&self) -> Vec<f32> {
        (0..CONTRAST_BANDS).map(|l| FINEST_SIGMA_SHARE * self.eye_distance * (1u32 << l) as f32).collect()
    }

    /// 3σ of the widest low-pass, in whole pixels.
    fn reach(&self) -> usize {
        (3.0 * self.sigmas().last().copied().unwrap_or(0.0)).ceil() as usize
    }

    /// The landmarks' box grown by `share` of its larger side on each side, clipped.
    fn grown_box(&self, share: f32, w: usize, h: usize) -> PixelWindow {
        PixelWindow::around_points(self.landmarks, share, w, h)
    }

    /// Where [`FaceGeometry::skin_mask`] looks for the skin within `window`: the landmarks'
    /// box and 2 px round it (the skin lies inside their outline).
    fn skin_box(&self, window: PixelWindow) -> PixelWindow {
        let full = self.grown_box(0.0, usize::MAX, usize::MAX);
        let (x0, y0) = (full.x0.saturating_sub(2).max(window.x0), full.y0.saturating_sub(2).max(window.y0));
        let x1 = (full.x0 + full.w + 2).min(window.x0 + window.w);
        let y1 = (full.y0 + full.h + 2).min(window.y0 + window.h);
        PixelWindow { x0, y0, w: x1.saturating_sub(x0), h: y1.saturating_sub(y0) }
    }

    /// The measured skin within `window` (see the module), found in the landmarks' box only
    /// (a 12-megapixel window is several times larger).
    fn skin_mask(&self, window: PixelWindow) -> Vec<bool> {
        let inner = self.skin_box(window);
        let mut mask = vec![false; window.len()];
        if inner.len() == 0 {
            return mask;
        }
        let (x0, y0) = (inner.x0, inner.y0);
        let found = self.skin_mask_in(inner);
        for (row, found_row) in found.chunks_exact(inner.w).enumerate() {
            let start = (y0 - window.y0 + row) * window.w + (x0 - window.x0);
            mask[start..start + inner.w].copy_from_slice(found_row);
        }
        mask
    }

    /// For an image of `w × h` pixels whose top-left pixel is the photo's `origin`: 0
    /// within [`EYE_KEEP_SHARE`] of the eye distance from either eye's outline (landmarks
    /// 36–41, 42–47) or inside it, rising smoothly to 1 at [`EYE_FADE_SHARE`]. The lash
    /// lines and lid creases are the strongest detail there; raised, every band's overshoot
    /// drew dark rings round the eyes like spectacle frames (FG-NET 025A18 at +30).
    fn eye_fade(&self, origin: (usize, usize), w: usize, h: usize) -> EyeFade {
        let (inner, outer) = (EYE_KEEP_SHARE * self.eye_distance, EYE_FADE_SHARE * self.eye_distance);
        // Only the eyes' box grown by the fade's reach is stored: a large photo's window is
        // many times larger.
        let eyes = PointBox::of(&self.landmarks[36..48]);
        let (reach, (ox, oy)) = (outer + 1.0, (origin.0 as f32, origin.1 as f32));
        let near = PixelWindow::clipped(
            eyes.lo[0] - ox - reach,
            eyes.lo[1] - oy - reach,
            eyes.hi[0] - ox + reach,
            eyes.hi[1] - oy + reach,
            w,
            h,
        );
        let in_photo = PixelWindow { x0: near.x0 + origin.0, y0: near.y0 + origin.1, ..near };
        let mut inside = vec![false; near.len()];
        for ids in [36..42, 42..48] {
            let outline = self.local(ids, in_photo);
            inside.iter_mut().zip(polygon_mask(&outline, near.w, near.h)).for_each(|(e, i)| *e |= i);
        }
        let values = squared_distance_to(&inside, near.w, near.h)
            .into_iter()
            .map(|d2| {
                let t = ((d2.sqrt() as f32 - inner) / (outer - inner)).clamp(0.0, 1.0);
                t * t * (3.0 - 2.0 * t)
            })
            .collect();
        EyeFade { near, values }
    }

    /// The landmarks `ids` in `window`'s pixels.
    fn local(&self, ids: impl Iterator<Item = usize>, window: PixelWindow) -> Vec<[f32; 2]> {
        ids.map(|i| [self.landmarks[i][0] - window.x0 as f32, self.landmarks[i][1] - window.y0 as f32]).collect()
    }

    fn skin_mask_in(&self, window: PixelWindow) -> Vec<bool> {
        let (w, h) = (window.w, window.h);
        let outline = polygon_mask(&self.local(UPPER_FACE.iter().copied().chain((17..27).rev()), window), w, h);
        let mut features = vec![false; w * h];
        for ids in [36..42, 42..48] {
            let inside = polygon_mask(&self.local(ids, window), w, h);
            features.iter_mut().zip(inside).for_each(|(f, i)| *f |= i);
        }
        // The brows as their landmark polylines, sampled every half pixel.
        let mut brows = vec![false; w * h];
        for ids in [17..22, 22..27] {
            let points = self.local(ids, window);
            for pair in points.windows(2) {
                let steps = (2.0 * (pair[1][0] - pair[0][0]).hypot(pair[1][1] - pair[0][1])).ceil().max(1.0) as usize;
                for s in 0..=steps {
                    let t = s as f32 / steps as f32;
                    let (x, y) =
                        (pair[0][0] + t * (pair[1][0] - pair[0][0]), pair[0][1] + t * (pair[1][1] - pair[0][1]));
                    if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                        brows[y as usize * w + x as usize] = true;
                    }
                }
            }
        }
        let outside: Vec<bool> = outline.iter().map(|&i| !i).collect();
        let margin = |share: f32| ((share * self.eye_distance) as f64).powi(2);
        let (edge, brow) = (margin(EDGE_MARGIN_SHARE), margin(BROW_MARGIN_SHARE));
        let to_outside = squared_distance_to(&outside, w, h);
        let to_features = squared_distance_to(&features, w, h);
        let to_brows = squared_distance_to(&brows, w, h);
        (0..w * h)
            .map(|i| outline[i] && to_outside[i] >= edge && to_features[i] >= edge && to_brows[i] >= brow)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::polygon::distance_to_segment;

    /// A frontal face's 68 iBUG landmarks, eye centres `eyes` px apart about `centre`:
    /// the jaw a half ellipse, brows and eyes arcs and hexagons, the mouth two ellipses.
    fn landmarks(eyes: f32, centre: [f32; 2]) -> Vec<[f32; 2]> {
        let at = |x: f32, y: f32| [centre[0] + eyes * x, centre[1] + eyes * y];
        let arc = |n: usize, cx: f32, cy: f32, rx: f32, ry: f32, from: f32, to: f32| -> Vec<[f32; 2]> {
            (0..n)
                .map(|i| {
                    let t = from + (to - from) * i as f32 / (n - 1).max(1) as f32;
                    at(cx + rx * t.cos(), cy + ry * t.sin())
                })
                .collect()
        };
        let pi = std::f32::consts::PI;
        let mut points = arc(17, 0.0, 0.0, 0.95, 1.2, pi, 0.0)
            .into_iter()
            .map(|p| [p[0], 2.0 * centre[1] - p[1]])
            .collect::<Vec<_>>();
        points.extend(arc(5, -0.5, -0.35, 0.3, 0.12, pi, 2.0 * pi));
        points.extend(arc(5, 0.5, -0.35, 0.3, 0.12, pi, 2.0 * pi));
        points.extend((0..4).map(|i| at(0.0, -0.15 + 0.13 * i as f32)));
        points.extend((0..5).map(|i| at(-0.2 + 0.1 * i as f32, 0.45)));
        for cx in [-0.5, 0.5] {
            points.extend((0..6).map(|i| {
                let t = pi + 2.0 * pi * i as f32 / 6.0;
                at(cx + 0.18 * t.cos(), -0.1 + 0.07 * t.sin())
            }));
        }
        points.extend(arc(12, 0.0, 0.8, 0.4, 0.15, pi, 3.0 * pi - 2.0 * pi / 12.0));
        points.extend(arc(8, 0.0, 0.8, 0.3, 0.05, pi, 3.0 * pi - 2.0 * pi / 8.0));
        points
    }

    /// Grey skin with per-pixel noise of amplitude `amplitude` (a fixed pseudo-random pattern).
    fn noisy(width: u32, height: u32, amplitude: f32) -> LinearImage {
        let mut state = 12345u64;
        let pixels = (0..width * height)
            .map(|_| {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                let v = 0.3 + amplitude * (((state >> 33) as f32 / (1u64 << 31) as f32) - 0.5);
                [v, 0.8 * v, 0.6 * v]
            })
            .collect();
        LinearImage { width, height, pixels }
    }

    /// A trend of `log_energy_per_year` in the four bands.
    fn trend(log_energy_per_year: Vec<f32>) -> DetailContrast {
        DetailContrast {
            finest_sigma_share: FINEST_SIGMA_SHARE,
            log_energy_per_year,
            standard_error_per_year: vec![0.0; 4],
            surround_per_year: vec![0.0; 4],
            photos: 0,
            subjects: 0,
        }
    }

    #[test]
    fn band_energy_follows_the_contrast_and_not_the_resolution() {
        let lm = landmarks(60.0, [120.0, 130.0]);
        let photo = noisy(240, 260, 0.05);
        let e = measure(&photo, &lm).expect("a measurable face");
        // Twice the noise amplitude: four times the energy in every band.
        let e2 = measure(&noisy(240, 260, 0.1), &lm).expect("a measurable face");
        for (a, b) in e.face.iter().zip(&e2.face) {
            assert!((b - a - 4f32.ln()).abs() < 0.05, "{a} → {b}");
        }
        // White noise: the finest band holds the most energy.
        assert!(e.face[0] > e.face[3] + 2.0, "{:?}", e.face);
        assert!(e.surround.is_some());
        // Too few landmarks: no measurement.
        assert!(measure(&photo, &lm[..60]).is_none());
    }

    #[test]
    fn energies_band_by_band_are_those_of_the_stored_bands_to_the_bit() {
        // Eyes 120 px apart: the coarser bands take the reduced low-pass.
        let lm = landmarks(120.0, [250.0, 260.0]);
        let photo = noisy(500, 520, 0.05);
        let geometry = FaceGeometry::new(&lm).unwrap();
        let sigmas = geometry.sigmas();
        assert!(sigmas[3] >= crate::blur::DIRECT_SIGMA, "{sigmas:?}");
        let window = geometry.grown_box(0.5, 500, 520);
        let skin = geometry.skin_mask(window);
        let left_half: Vec<bool> = (0..window.len()).map(|i| i % window.w < window.w / 2).collect();
        let stored = Bands::of(&photo, window, &LowPasses::new(window, &sigmas));
        let [a, b] = Bands::log_energies_of(&photo, window, &sigmas, [&skin, &left_half]);
        let bits = |e: Option<Vec<f32>>| e.map(|e| e.iter().map(|v| v.to_bits()).collect::<Vec<_>>());
        assert_eq!(bits(a), bits(stored.log_energies(&skin)));
        assert_eq!(bits(b), bits(stored.log_energies(&left_half)));
        assert!(stored.log_energies(&skin).is_some());
    }

    #[test]
    fn the_face_alone_measures_what_the_whole_measure_does_to_the_bit() {
        // Eyes 60 px apart (direct low-passes) and 150 px (reduced ones), the face in the
        // middle of a large photo, at its left edge, and at its bottom right.
        for (eyes, centre, size) in [
            (60.0, [400.0, 330.0], (800, 700)),
            (150.0, [700.0, 620.0], (1500, 1300)),
            (150.0, [170.0, 600.0], (1500, 1300)),
            (150.0, [1380.0, 1200.0], (1500, 1300)),
        ] {
            let lm = landmarks(eyes, centre);
            let photo = noisy(size.0, size.1, 0.05);
            let whole = measure(&photo, &lm).unwrap().face;
            let face = measure_face(&photo, &lm).unwrap();
            let bits = |e: &[f32]| e.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&face), bits(&whole), "eyes {eyes} at {centre:?}");
        }
        assert!(measure_face(&noisy(240, 260, 0.05), &landmarks(60.0, [120.0, 130.0])[..60]).is_none());
    }

    #[test]
    fn raising_a_window_of_the_photo_raises_it_as_on_the_whole_photo() {
        let lm = landmarks(80.0, [260.0, 240.0]);
        let photo = noisy(520, 480, 0.05);
        let before = measure(&photo, &lm).unwrap().face;
        let trend = trend(vec![0.03; 4]);
        let on_face = |x: usize, y: usize| (180..340).contains(&x) && (150..340).contains(&y);
        let weight: Vec<f32> = (0..520 * 480).map(|i| if on_face(i % 520, i / 520) { 0.8 } else { 0.0 }).collect();
        let mut whole = photo.clone();
        let gains = raise_to_trend(&mut whole, (0, 0), &lm, &weight, &before, &trend, 20.0).unwrap();
        assert!(gains.iter().any(|&g| g > 1.05), "{gains:?}");
        // The weighted pixels and the raise's reach around them.
        let reach = raise_reach(&lm);
        let window =
            PixelWindow { x0: 180 - reach - 3, y0: 150 - reach - 1, w: 160 + 2 * reach + 5, h: 190 + 2 * reach + 2 };
        let mut part = window.crop(&photo);
        let part_weight: Vec<f32> =
            (0..window.len()).map(|j| weight[(window.y0 + j / window.w) * 520 + window.x0 + j % window.w]).collect();
        let part_gains = raise_to_trend(&mut part, (window.x0, window.y0), &lm, &part_weight, &before, &trend, 20.0);
        assert_eq!(part_gains, Some(gains));
        let bits = |image: &LinearImage| image.pixels.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&part) == bits(&window.crop(&whole)), "the window's raise differs");
    }

    #[test]
    fn a_face_at_the_photos_edge_gets_no_bright_rim() {
        // Noise-free skin: no detail anywhere, also where the window meets the photo's edge.
        let lm = landmarks(60.0, [70.0, 130.0]);
        let photo = LinearImage::filled(240, 260, [0.3, 0.24, 0.18]);
        let mut textured = noisy(240, 260, 0.05);
        let before = measure(&textured, &lm).unwrap().face;
        let trend = trend(vec![0.03; 4]);
        // The weight reaches the photo's left edge.
        let weight: Vec<f32> = (0..240 * 260).map(|i| if i % 240 < 150 { 1.0 } else { 0.0 }).collect();
        let mut aged = photo.clone();
        raise_to_trend(&mut aged, (0, 0), &lm, &weight, &before, &trend, 20.0);
        let worst = aged.pixels.iter().zip(&photo.pixels).map(|(a, b)| (a[0] - b[0]).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "a flat photo changed by {worst}");
        // A textured photo is raised.
        let gains = raise_to_trend(&mut textured, (0, 0), &lm, &weight, &before, &trend, 20.0).unwrap();
        assert!(gains[0] > 1.2, "{gains:?}");
    }

    #[test]
    fn raising_to_the_trend_reaches_the_target_energy() {
        let lm = landmarks(60.0, [120.0, 130.0]);
        let photo = noisy(240, 260, 0.05);
        let before = measure(&photo, &lm).unwrap().face;
        let trend = trend(vec![0.02, 0.03, 0.0, -0.01]);
        let weight = vec![1.0f32; 240 * 260];
        let mut aged = photo.clone();
        let gains = raise_to_trend(&mut aged, (0, 0), &lm, &weight, &before, &trend, 10.0).expect("raised");
        // Bands 0 and 1 are raised by about 0.2 and 0.3 (ln energy), the others not at all.
        assert!(gains[0] > 1.05 && gains[1] > 1.1, "{gains:?}");
        assert_eq!(&gains[2..], &[1.0, 1.0]);
        let after = measure(&aged, &lm).unwrap().face;
        for (l, want) in [0.2f32, 0.3].iter().enumerate() {
            let got = after[l] - before[l];
            assert!((got - want).abs() < 0.04, "band {l}: {got} against {want}");
        }
        // Rejuvenation and no weight change nothing.
        let mut same = photo.clone();
        assert!(raise_to_trend(&mut same, (0, 0), &lm, &weight, &before, &trend, -10.0).is_none());
        assert_eq!(same, photo);
        let mut same = photo.clone();
        assert!(raise_to_trend(&mut same, (0, 0), &lm, &vec![0.0; 240 * 260], &before, &trend, 10.0).is_none());
        assert_eq!(same, photo);
    }

    #[test]
    fn the_raise_leaves_the_lids_round_the_eyes_as_they_are() {
        let (eyes, centre) = (60.0, [120.0f32, 130.0]);
        let lm = landmarks(eyes, centre);
        let photo = noisy(240, 260, 0.05);
        let before = measure(&photo, &lm).unwrap().face;
        let mut aged = photo.clone();
        raise_to_trend(&mut aged, (0, 0), &lm, &vec![1.0; 240 * 260], &before, &trend(vec![0.03; 4]), 20.0)
            .expect("raised");
        // Largest change of the pixels within `from..to` eye distances of the left eye's
        // outline (a hexagon 0.36 × 0.14 eye distances about (−0.5, −0.1)).
        let eye: Vec<[f32; 2]> = lm[36..42].to_vec();
        let change_between = |from: f32, to: f32| {
            let mut worst = 0.0f32;
            for y in 0..260usize {
                for x in 0..240usize {
                    let p = [x as f32 + 0.5, y as f32 + 0.5];
                    let d =
                        (0..6).map(|i| distance_to_segment(p, eye[i], eye[(i + 1) % 6])).fold(f32::INFINITY, f32::min)
                            / eyes;
                    if d >= from && d < to {
                        worst = worst.max((aged.pixels[y * 240 + x][0] - photo.pixels[y * 240 + x][0]).abs());
                    }
                }
            }
            worst
        };
        // The lids within 0.08 eye distances (the fade keeps 0.1), the cheek from 0.32 (it
        // raises fully from 0.3).
        let (lids, cheek) = (change_between(0.0, 0.08), change_between(0.32, 0.45));
        assert!(lids < 1e-6, "the lids changed by {lids}");
        assert!(cheek > 1e-3, "the skin beyond the fade changed by only {cheek}");
    }

    #[test]
    fn the_raise_deepens_a_dark_crease_without_crushing_it() {
        let (eyes, centre) = (60.0, [120.0f32, 130.0]);
        let lm = landmarks(eyes, centre);
        let mut photo = noisy(240, 260, 0.05);
        // A crease at a third of the skin's brightness, 3 px wide, across the left cheek
        // (what the shading stage leaves beside an aged nose).
        let crease_y = (centre[1] + 0.3 * eyes) as usize;
        let crease_x = (centre[0] - 0.6 * eyes) as usize..(centre[0] - 0.2 * eyes) as usize;
        for y in crease_y - 1..=crease_y + 1 {
            for x in crease_x.clone() {
                photo.pixels[y * 240 + x] = photo.pixels[y * 240 + x].map(|v| v / 3.0);
            }
        }
        let before = measure(&photo, &lm).unwrap().face;
        let mut aged = photo.clone();
        let gains = raise_to_trend(&mut aged, (0, 0), &lm, &vec![1.0; 240 * 260], &before, &trend(vec![0.03; 4]), 20.0)
            .expect("raised");
        assert!(gains.iter().all(|&g| g > 1.2), "{gains:?}");
        let darkest = crease_x
            .map(|x| aged.pixels[crease_y * 240 + x][0] / photo.pixels[crease_y * 240 + x][0])
            .fold(f32::INFINITY, f32::min);
        // Raised as a contrast, the crease keeps 0.56 of its brightness here; with its
        // luminance scaled as a band it kept 0.31.
        assert!(darkest < 0.95, "the crease was not deepened: {darkest}");
        assert!(darkest > 0.5, "the crease was crushed to {darkest} of its brightness");
    }
}
