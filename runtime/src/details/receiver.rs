//! The photo's face as a detail receiver (thesis ch. 8): its UV texture, extracted once
//! from the fitted photo, and for every target age the texture change the combined model
//! asks for — wrinkle growth or full detail transfer from a donor, new pigment spots, or
//! spot removal — as a UV-space gain (new / old texel colour) that `crate::ageing`
//! renders into the photo.

use faceage_formats::details::Donor;
use faceage_formats::image::{resized_scalar, LinearImage};
use faceage_formats::model::Model;
use rayon::prelude::*;

use super::fill::push_pull_fill;
use super::skin::{skin_likelihood, SkinOptions};
use super::spots::{add_spots, draw_count, remove_spots, spots_to_add, SpotRng, SpotSynthesis};
use super::transfer::{
    add_stronger_details, blend_details, choose_donor, feature_mask, luminance_change, take_weaker_details,
    transfer_amount, DETAIL_LEVELS, MAX_AGEING_BRIGHTENING, MAX_REJUVENATING_BRIGHTENING, MIN_DETAIL_GAIN,
    MIN_REJUVENATING_GAIN,
};
use super::wrinkle_growth::{blend_mask, GrowthOptions};
use crate::extract::extract_texture;
use crate::model_space::{instance, positions, project};
use crate::render::{rasterize_uv, Camera, ShLight};
use crate::AgeError;

/// Which skin detail the texture change carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetailMode {
    /// No texture detail.
    Off,
    /// The combined model: wrinkle growth when ageing (full transfer when the model has
    /// no wrinkle maps), full detail transfer from a young donor when rejuvenating.
    Auto,
    /// Full detail transfer (eq 5.1) in both directions.
    Transfer,
    /// Wrinkle growth (eq 6.7) when ageing, nothing when rejuvenating.
    Wrinkles,
}

/// How the receiver is extracted and the detail synthesised.
#[derive(Clone, Debug)]
pub struct DetailOptions {
    /// Side of the UV texture the detail is synthesised in (the donors are resampled to it).
    pub texture_size: u32,
    /// Seed of the spot synthesis: the same seed gives the same spots at every target age
    /// (a later age keeps the earlier age's spots and adds more).
    pub seed: u64,
    /// Donor id to use instead of the automatic choice.
    pub donor: Option<String>,
    /// Youngest and oldest target age of the series being rendered. The thesis picks one
    /// donor near the series' oldest age (§5.1), so every older frame carries the same
    /// person's detail, only more of it; likewise one young donor for rejuvenation.
    /// `None`: each target age picks its own donor.
    pub series: Option<(f32, f32)>,
    pub growth: GrowthOptions,
    /// Softness (texels) of the edge of the eyes/brows/lips exclusion mask.
    pub mask_softness: f32,
    /// Remove the photo's own spots when rejuvenating (thesis §7.4.4). Off by default: the
    /// combined model's rejuvenation is detail transfer from a young donor (ch. 8), and a
    /// detector trained on scans finds "spots" in the grain of old photos, whose filling
    /// made FG-NET faces look 2–3 years older in the evaluation.
    pub remove_spots: bool,
    /// Detail is only taken from and put where the donor's and the photo's texture show
    /// skin (not hair over the forehead, a beard or a hat), see [`super::skin`]. `None`
    /// trusts the model's skin region alone.
    pub skin: Option<SkinOptions>,
    /// Carry the donor's detail as a change of the receiver's luminance only, bounded (see
    /// [`luminance_change`]): wrinkles and pores are shading of the skin surface, while the
    /// donor's colour detail is its own — on photo donors a colour cast, lipstick, the grey
    /// of a moustache, which turned blue or orange on another face. Off: the thesis' RGB
    /// bands (eq 5.3). Pigment spots come from the spot model either way.
    pub luminance_only: bool,
    /// Detail moves one way: when ageing a donor's band value is only taken where it is
    /// stronger than the photo's own (see [`add_stronger_details`]; FG-NET's older donors
    /// are often blurred prints whose bands, swapped in by eq 5.3, smoothed the photo and
    /// made it look younger), when rejuvenating only where it is weaker (see
    /// [`take_weaker_details`]; a young donor photo's own shadows and highlights left dark
    /// patches and bright rims: on 80 FG-NET photos aged −20…−5 years the identity distance
    /// p50 falls from 0.345 to 0.279 at the same apparent rejuvenation). Off: the thesis'
    /// band replacement in both directions.
    pub one_way_detail: bool,
}

impl Default for DetailOptions {
    fn default() -> Self {
        Self {
            texture_size: 512,
            seed: 1,
            donor: None,
            series: None,
            growth: GrowthOptions::default(),
            mask_softness: 2.0,
            remove_spots: false,
            skin: Some(SkinOptions::default()),
            luminance_only: true,
            one_way_detail: true,
        }
    }
}

/// What the texture change of one target age did.
#[derive(Clone, Debug, Default)]
pub struct DetailReport {
    pub donor: Option<String>,
    pub donor_age: Option<f32>,
    /// "wrinkles", "transfer" or "none".
    pub method: &'static str,
    /// Mean blending weight over the receiving skin.
    pub mean_weight: f32,
    pub spots_added: usize,
    pub spots_removed_texels: usize,
}

/// The photo's face in UV space, ready to receive detail.
pub struct Receiver {
    age: f32,
    /// Extracted albedo (in the fitted light's units), holes filled by push-pull.
    texture: LinearImage,
    /// How well the photo sees each texel (0–1).
    seen: Vec<f32>,
    /// m(x) of eq 5.1: the model's skin outside eyes, brows and lips.
    mask: Vec<f32>,
    /// `mask` times `seen` times the photo's skin likelihood: where detail may be changed.
    receiving: Vec<f32>,
    /// Mean-shape position of each texel (NaN off the layout), for the spot model.
    reference_positions: Vec<[f32; 3]>,
    shape_coefficients: Vec<f32>,
    texture_coefficients: Option<Vec<f32>>,
    options: DetailOptions,
}

impl Receiver {
    /// Extracts the receiver texture of the fitted face (vertex positions `face`, expression
    /// included; its shape coefficients `shape_coefficients` in σ choose the donor) seen by
    /// `camera` from `photo`, delit by `light`; `age` is the person's age in the photo.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        model: &Model,
        photo: &LinearImage,
        camera: &Camera,
        face: &[[f32; 3]],
        shape_coefficients: &[f32],
        light: &ShLight,
        age: f32,
        options: DetailOptions,
    ) -> Result<Self, AgeError> {
        let size = options.texture_size;
        if size < 16 {
            return Err(AgeError::Invalid(format!("detail texture size {size} is below 16 texels")));
        }
        let extracted = extract_texture(model, photo, camera, face, size, Some(light));
        let texture = push_pull_fill(&extracted.image, &extracted.weight)?;
        let mask = feature_mask(model, size, size, options.mask_softness);
        let mut receiving: Vec<f32> = mask.iter().zip(&extracted.weight).map(|(m, s)| m * s).collect();
        if let Some(skin) = &options.skin {
            let likelihood = skin_likelihood(&texture, &receiving, skin);
            receiving.iter_mut().zip(&likelihood).for_each(|(r, l)| *r *= l);
        }
        let mean_shape = positions(&instance(&model.shape, &[]));
        let reference_positions = texel_positions(model, &mean_shape, size);
        let texture_coefficients = model.texture.as_ref().map(|t| {
            let at_model_size = texture.resized(t.width, t.height);
            let flat: Vec<f32> = at_model_size.pixels.iter().flatten().copied().collect();
            project(&t.linear, &flat)
        });
        Ok(Self {
            age,
            texture,
            seen: extracted.weight,
            mask,
            receiving,
            reference_positions,
            shape_coefficients: shape_coefficients.to_vec(),
            texture_coefficients,
            options,
        })
    }

    /// Side of the UV texture.
    pub fn size(&self) -> u32 {
        self.texture.width
    }

    /// The donor the combined model would use at `target_age`.
    pub fn donor<'m>(&self, model: &'m Model, target_age: f32) -> Result<Option<&'m Donor>, AgeError> {
        let donors = model.details.as_ref().map(|d| d.donors.as_slice()).unwrap_or_default();
        if let Some(id) = &self.options.donor {
            return donors.iter().find(|d| &d.id == id).map(Some).ok_or_else(|| {
                let known: Vec<&str> = donors.iter().map(|d| d.id.as_str()).collect();
                AgeError::Invalid(format!("the model has no donor {id:?}; its donors are {known:?}"))
            });
        }
        let choice_age = match self.options.series {
            Some((_, oldest)) if target_age > self.age && oldest > target_age => oldest,
            Some((youngest, _)) if target_age < self.age && youngest < target_age => youngest,
            _ => target_age,
        };
        Ok(choose_donor(donors, &self.shape_coefficients, self.texture_coefficients.as_deref(), choice_age, self.age))
    }

    /// The UV texture change at `target_age` as a per-texel, per-channel gain (new / old
    /// colour; 1 where nothing changes or the photo does not see the texel), `None` when
    /// nothing changes. A gain, not a difference: the photo's pixel is not exactly the
    /// extracted texel (resampling, delighting, fill), and a difference computed on a
    /// greyer texel added to a red pixel turned lifted shadows orange and darkened skin
    /// green; a gain changes the pixel's brightness in its own colour.
    pub fn texture_change(
        &self,
        model: &Model,
        target_age: f32,
        detail: DetailMode,
        spots: bool,
    ) -> Result<(Option<LinearImage>, DetailReport), AgeError> {
        let ageing = target_age > self.age;
        let mut report = DetailReport { method: "none", ..Default::default() };
        let mut texture = self.texture.clone();
        let wrinkle_maps = model.details.as_ref().and_then(|d| d.wrinkles.as_ref()).map(|w| &w.propagation);
        let method = match detail {
            DetailMode::Off => None,
            DetailMode::Transfer => Some("transfer"),
            DetailMode::Wrinkles => ageing.then_some("wrinkles"),
            DetailMode::Auto if ageing && wrinkle_maps.is_some() => Some("wrinkles"),
            DetailMode::Auto => Some("transfer"),
        };
        if let Some(method) = method.filter(|_| target_age != self.age) {
            if let Some(donor) = self.donor(model, target_age)? {
                let size = self.size();
                // Only the donor's own skin carries detail; its filled texels would
                // smooth the receiver, so they give nothing (eq 5.1's mask, per donor).
                let confidence = self.donor_confidence(donor)?;
                let donor_texture = self.matched_donor_texture(&donor.texture, &confidence);
                let weight: Vec<f32> = match (method, wrinkle_maps) {
                    ("wrinkles", Some(maps)) if !donor.wrinkles.is_empty() => {
                        let (dw, dh) = (donor.texture.width, donor.texture.height);
                        let detection = resample_scalar(&donor.wrinkles, dw, dh, size);
                        // Growth is specified in texels of a 256² texture.
                        let scale = size as f32 / 256.0;
                        let growth = GrowthOptions {
                            px_per_decade: self.options.growth.px_per_decade * scale,
                            falloff_px: self.options.growth.falloff_px * scale,
                            ..self.options.growth
                        };
                        let b = blend_mask(maps, &detection, size, size, target_age, donor.age, &growth)?;
                        b.iter().zip(&self.receiving).map(|(b, r)| b * r).collect()
                    }
                    ("wrinkles", _) => {
                        return Err(AgeError::ModelLacks { what: "wrinkle maps or a donor wrinkle detection" })
                    }
                    _ => {
                        let q = transfer_amount(self.age, donor.age, target_age);
                        self.receiving.iter().map(|r| q * r).collect()
                    }
                };
                let weight: Vec<f32> = weight.iter().zip(&confidence).map(|(w, c)| w * c).collect();
                let weight = match &self.options.skin {
                    // The donor's own hair, beard or glasses are not detail to pass on.
                    Some(skin) => {
                        let donor_skin_shown: Vec<f32> =
                            self.mask.iter().zip(&confidence).map(|(m, c)| m * c).collect();
                        let donor_skin = skin_likelihood(&donor_texture, &donor_skin_shown, skin);
                        weight.iter().zip(&donor_skin).map(|(w, s)| w * s).collect()
                    }
                    None => weight,
                };
                let blended = match (self.options.one_way_detail, ageing) {
                    (true, true) => add_stronger_details(&texture, &donor_texture, &weight, DETAIL_LEVELS)?,
                    (true, false) => take_weaker_details(&texture, &donor_texture, &weight, DETAIL_LEVELS)?,
                    (false, _) => blend_details(&texture, &donor_texture, &weight, DETAIL_LEVELS)?,
                };
                texture = if self.options.luminance_only {
                    // Ageing adds detail: the receiver may lose some of its own, but a
                    // donor's highlight or a bright gap in its texture is no age sign.
                    let (darkest, brightest) = if ageing {
                        (MIN_DETAIL_GAIN, MAX_AGEING_BRIGHTENING)
                    } else {
                        (MIN_REJUVENATING_GAIN, MAX_REJUVENATING_BRIGHTENING)
                    };
                    luminance_change(&texture, &blended, darkest, brightest)
                } else {
                    blended
                };
                report.method = method;
                report.donor = Some(donor.id.clone());
                report.donor_age = Some(donor.age);
                report.mean_weight = mean_where(&weight, &self.receiving);
            }
        }
        if let Some(spot_model) = model.details.as_ref().and_then(|d| d.spots.as_ref()).filter(|_| spots) {
            if ageing {
                // Common random numbers: the count is monotone in the age change and the
                // spots of a younger target are the first ones of an older target's.
                let mut rng = SpotRng::new(self.options.seed);
                let count = draw_count(spots_to_add(spot_model, self.age, target_age), &mut rng);
                let synthesis = SpotSynthesis { seed: self.options.seed ^ 0x5107, ..SpotSynthesis::default() };
                let before = texture.pixels.clone();
                let placed =
                    add_spots(&mut texture, &self.receiving, spot_model, &self.reference_positions, count, &synthesis)?;
                // A pigment spot only darkens: the gradient-domain clone can overshoot
                // where the receiver texture has strong edges of its own.
                for (t, b) in texture.pixels.iter_mut().zip(&before) {
                    for k in 0..3 {
                        t[k] = t[k].min(b[k]);
                    }
                }
                report.spots_added = placed.len();
            } else if target_age < self.age && self.options.remove_spots {
                // The detector's thresholds hold at the texture size it was trained at.
                let side = (spot_model.detector.support.len() as f64).sqrt().round() as u32;
                let size = self.size();
                let at_detector = texture.resized(side, side);
                let receiving = resample_scalar(&self.receiving, size, size, side);
                let (removed, mask) = remove_spots(&at_detector, &receiving, &spot_model.detector)?;
                let change: Vec<f32> = mask.iter().map(|&m| m as f32).collect();
                let change = resample_scalar(&change, side, side, size);
                let removed = removed.resized(size, size);
                // Rejuvenation removes the spots in proportion to how far it goes back.
                let amount = ((self.age - target_age) / 20.0).clamp(0.0, 1.0);
                for ((t, r), &m) in texture.pixels.iter_mut().zip(&removed.pixels).zip(&change) {
                    for k in 0..3 {
                        t[k] += amount * m * (r[k] - t[k]);
                    }
                }
                report.spots_removed_texels = mask.iter().filter(|&&m| m != 0).count();
            }
        }
        if report.method == "none" && report.spots_added == 0 && report.spots_removed_texels == 0 {
            return Ok((None, report));
        }
        let pixels = texture
            .pixels
            .par_iter()
            .zip(&self.texture.pixels)
            .zip(&self.seen)
            .map(|((new, old), &s)| std::array::from_fn(|k| 1.0 + s * (texel_gain(new[k], old[k]) - 1.0)))
            .collect();
        Ok((Some(LinearImage { width: texture.width, height: texture.height, pixels }), report))
    }

    /// The donor's [`Donor::confidence`] at the receiver's texture size, 1 where the
    /// donor has none (a scan).
    fn donor_confidence(&self, donor: &Donor) -> Result<Vec<f32>, AgeError> {
        let size = self.size();
        if donor.confidence.is_empty() {
            return Ok(vec![1.0; size as usize * size as usize]);
        }
        let (w, h) = (donor.texture.width, donor.texture.height);
        if donor.confidence.len() != w as usize * h as usize {
            return Err(AgeError::Invalid(format!(
                "donor {:?}: {} confidence values for its {w}×{h} texture",
                donor.id,
                donor.confidence.len()
            )));
        }
        Ok(resample_scalar(&donor.confidence, w, h, size).into_iter().map(|c| c.clamp(0.0, 1.0)).collect())
    }

    /// The donor's texture at the receiver's size, scaled per channel to the receiver's
    /// mean skin colour where both show their own skin: the donor gives detail, not its
    /// own skin tone or light units.
    fn matched_donor_texture(&self, donor: &LinearImage, confidence: &[f32]) -> LinearImage {
        let size = self.size();
        let mut donor = donor.resized(size, size);
        let (mut sum_r, mut sum_d, mut total) = ([0.0f64; 3], [0.0f64; 3], 0.0f64);
        let both_shown = self.receiving.iter().zip(confidence).map(|(r, c)| r * c);
        for ((r, d), w) in self.texture.pixels.iter().zip(&donor.pixels).zip(both_shown) {
            for k in 0..3 {
                sum_r[k] += (w * r[k]) as f64;
                sum_d[k] += (w * d[k]) as f64;
            }
            total += w as f64;
        }
        if total > 0.0 {
            let gain: Vec<f32> =
                (0..3).map(|k| if sum_d[k] > 0.0 { (sum_r[k] / sum_d[k]) as f32 } else { 1.0 }).collect();
            for p in &mut donor.pixels {
                for k in 0..3 {
                    p[k] *= gain[k];
                }
            }
        }
        donor
    }
}

/// Bounds of a texel's detail gain: a texel near black has no colour to scale.
const MIN_TEXEL: f32 = 1e-4;
const MAX_TEXEL_GAIN: f32 = 4.0;

/// `new / old`, 1 for a texel without light, at most [`MAX_TEXEL_GAIN`].
fn texel_gain(new: f32, old: f32) -> f32 {
    if old <= MIN_TEXEL {
        1.0
    } else {
        (new.max(0.0) / old).min(MAX_TEXEL_GAIN)
    }
}

/// Mean of `values` weighted by `weights` (0 when the weights vanish).
fn mean_where(values: &[f32], weights: &[f32]) -> f32 {
    let (sum, total) =
        values.iter().zip(weights).fold((0.0f64, 0.0f64), |(s, t), (v, w)| (s + (v * w) as f64, t + *w as f64));
    if total > 0.0 {
        (sum / total) as f32
    } else {
        0.0
    }
}

/// The position on `shape` of every texel of a `size²` UV layout (NaN off the layout).
fn texel_positions(model: &Model, shape: &[[f32; 3]], size: u32) -> Vec<[f32; 3]> {
    let mesh = &model.mesh;
    let raster = rasterize_uv(&mesh.uvs, &mesh.uv_triangles, size, size);
    (0..size as usize * size as usize)
        .map(|i| {
            let t = raster.triangle[i];
            match mesh.triangles.get(t as usize) {
                Some(corners) if corners.iter().all(|&c| (c as usize) < shape.len()) => {
                    let b = raster.bary[i];
                    let mut p = [0.0f32; 3];
                    for (c, w) in corners.iter().zip(b) {
                        for k in 0..3 {
                            p[k] += w * shape[*c as usize][k];
                        }
                    }
                    p
                }
                _ => [f32::NAN; 3],
            }
        })
        .collect()
}

/// A per-texel scalar map resampled to `size²`.
fn resample_scalar(values: &[f32], width: u32, height: u32, size: u32) -> Vec<f32> {
    resized_scalar(values, width, height, size, size)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::details::pyramid::tests::noise;
    use crate::example_model;
    use faceage_formats::details::DetailModel;

    const SIZE: u32 = 256;

    /// Mid-grey with per-texel noise of amplitude `fine` (0: smooth).
    fn grain(fine: f32, seed: u64) -> LinearImage {
        let n = noise(seed, (SIZE * SIZE) as usize);
        let pixels = n.iter().map(|v| [0.5 + fine * (v - 0.5); 3]).collect();
        LinearImage { width: SIZE, height: SIZE, pixels }
    }

    /// A receiver that sees and receives every texel.
    fn receiver(texture: LinearImage, age: f32) -> Receiver {
        let n = (SIZE * SIZE) as usize;
        Receiver {
            age,
            texture,
            seen: vec![1.0; n],
            mask: vec![1.0; n],
            receiving: vec![1.0; n],
            reference_positions: vec![[f32::NAN; 3]; n],
            shape_coefficients: vec![],
            texture_coefficients: None,
            // Eq 5.3's band replacement, which the confidence must protect on its own.
            options: DetailOptions {
                texture_size: SIZE,
                skin: None,
                luminance_only: false,
                one_way_detail: false,
                ..Default::default()
            },
        }
    }

    /// Mean |change of colour| over the texel columns `columns`, from the gain applied to
    /// the receiver texture `before`.
    fn mean_change(gain: &LinearImage, before: &LinearImage, columns: std::ops::Range<usize>) -> f32 {
        let mut sum = 0.0;
        let mut count = 0;
        for (i, (g, b)) in gain.pixels.iter().zip(&before.pixels).enumerate() {
            if columns.contains(&(i % SIZE as usize)) {
                sum += (0..3).map(|k| (b[k] * (g[k] - 1.0)).abs()).sum::<f32>();
                count += 3;
            }
        }
        sum / count as f32
    }

    #[test]
    fn a_luminance_transfer_is_one_gain_for_all_channels_and_bounded() {
        // A red receiver (a reddish photo) rejuvenated from a grey, grainy donor: every
        // texel's change must be one gain for R, G and B, so the pixel keeps its colour,
        // within the detail bounds.
        let n = (SIZE * SIZE) as usize;
        let red = LinearImage { width: SIZE, height: SIZE, pixels: vec![[0.6, 0.1, 0.07]; n] };
        let mut r = receiver(red, 50.0);
        r.options.luminance_only = true;
        let donor = Donor {
            id: "grey".into(),
            age: 20.0,
            shape_coefficients: vec![],
            texture_coefficients: vec![],
            texture: grain(0.8, 5),
            confidence: vec![],
            wrinkles: vec![],
            wrinkle_source: "none".into(),
        };
        let mut model = example_model();
        model.details = Some(DetailModel { donors: vec![donor], spots: None, wrinkles: None });
        let (gain, _) = r.texture_change(&model, 20.0, DetailMode::Transfer, false).unwrap();
        let gain = gain.expect("the donor's grain changes the receiver");
        let mut changed = 0;
        for g in &gain.pixels {
            assert!((g[0] - g[1]).abs() < 1e-4 && (g[0] - g[2]).abs() < 1e-4, "one gain per texel: {g:?}");
            // Rejuvenation darkens at most to MIN_REJUVENATING_GAIN (a flattened light is no youth).
            let bounds = MIN_REJUVENATING_GAIN - 1e-4..=MAX_REJUVENATING_BRIGHTENING + 1e-4;
            assert!(bounds.contains(&g[0]), "bounded: {g:?}");
            changed += usize::from((g[0] - 1.0).abs() > 0.05);
        }
        assert!(changed > n / 10, "only {changed} of {n} texels changed");
        let darkest = gain.pixels.iter().map(|g| g[0]).fold(f32::INFINITY, f32::min);
        assert!(darkest < MIN_REJUVENATING_GAIN + 0.02, "the grain reaches the darkening bound: {darkest}");
    }

    #[test]
    fn donor_texels_it_does_not_show_leave_the_receivers_detail_alone() {
        // A photo donor that shows only the right half of its face: the left half is a
        // smooth fill, which the transfer must not take for "no wrinkles".
        let shows_right = |i: usize| if i % SIZE as usize >= SIZE as usize / 2 { 1.0 } else { 0.0 };
        let grainy = grain(0.2, 7);
        let texture = LinearImage {
            width: SIZE,
            height: SIZE,
            pixels: (0..(SIZE * SIZE) as usize)
                .map(|i| if shows_right(i) > 0.0 { grainy.pixels[i] } else { [0.5; 3] })
                .collect(),
        };
        let donor = |confidence: Vec<f32>| Donor {
            id: "half".into(),
            age: 70.0,
            shape_coefficients: vec![],
            texture_coefficients: vec![],
            texture: texture.clone(),
            confidence,
            wrinkles: vec![],
            wrinkle_source: "none".into(),
        };
        let change_with = |confidence: Vec<f32>| {
            let mut model = example_model();
            model.details = Some(DetailModel { donors: vec![donor(confidence)], spots: None, wrinkles: None });
            let r = receiver(grain(0.1, 3), 30.0);
            let (change, report) = r.texture_change(&model, 70.0, DetailMode::Transfer, false).unwrap();
            assert_eq!(report.donor.as_deref(), Some("half"));
            change.unwrap()
        };
        let far_left = 0..(SIZE as usize / 2 - 48);
        let far_right = (SIZE as usize / 2 + 48)..SIZE as usize;

        let trusted = change_with((0..(SIZE * SIZE) as usize).map(shows_right).collect());
        let before = grain(0.1, 3);
        let right = mean_change(&trusted, &before, far_right.clone());
        let left = mean_change(&trusted, &before, far_left.clone());
        assert!(right > 0.02, "the shown half receives the donor's grain: {right}");
        assert!(left < 0.02 * right, "the unshown half keeps the receiver's grain: {left} vs {right}");

        // Without the confidence the smooth fill wipes out the receiver's own grain.
        let untrusted = change_with(vec![]);
        let wiped = mean_change(&untrusted, &before, far_left);
        let own_grain = grain(0.1, 3).pixels.iter().map(|p| (p[0] - 0.5).abs()).sum::<f32>() / (SIZE * SIZE) as f32;
        assert!(wiped > 0.8 * own_grain, "a donor without confidence smooths the receiver: {wiped} vs {own_grain}");
        assert!((mean_change(&untrusted, &before, far_right) - right).abs() < 0.01 * right);

        // A confidence that does not cover the donor's texture is an error naming the donor.
        let mut model = example_model();
        model.details = Some(DetailModel { donors: vec![donor(vec![1.0; 10])], spots: None, wrinkles: None });
        let error = receiver(grain(0.1, 3), 30.0).texture_change(&model, 70.0, DetailMode::Transfer, false).err();
        let message = error.map(|e| e.to_string()).unwrap_or_default();
        assert!(message.contains("\"half\"") && message.contains("10 confidence values"), "{message}");
    }
}
