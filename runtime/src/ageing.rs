//! Ageing a photo (thesis §3.3): fit the model once, then for each target age move the
//! fitted face along the age direction, turn the 3D deformation into a 2D warp field,
//! extend it over the whole photo (Laplace, eq 3.7), warp the photo, and apply the
//! change of shading and of skin colour on the face.
//!
//! Image formation is `photo = albedo · shading` in linear colour, so the aged pixel is
//! `warped · (shading_new / shading_old) · (albedo_new / albedo_old)`, the albedo ratio
//! taken from the texture model: the photo keeps its own albedo and detail, only what
//! the model predicts to change is changed, relative to what is there. A brightening
//! stops where the pixel reaches what the new shading would show (the photo over the
//! model's mean albedo and old shading, smoothed): the ratio assumes the photo shows the
//! model's old shadow, and where it does not (a fitted lower lip's underside) it would glow.
//!
//! With a details section (thesis ch. 5–8, the combined model) the photo's skin also
//! changes in detail: its UV texture is extracted once, and per target age wrinkles grow
//! from a donor along the model's propagation maps (ageing) or the donor's fine detail is
//! transferred (rejuvenation), pigment spots are added or removed; the UV-space change
//! (a per-texel gain) is rendered into the photo through the fitted camera, unsmoothed,
//! and multiplies the pixel like the other ratios. When ageing with a photo model, the
//! face's fine-detail contrast is then raised to the photo's own plus the model's age trend
//! ([`crate::details::contrast`]).
//!
//! With a PRT section (thesis §8.1, ch. 4) the shading is self-shadowed: the light is
//! estimated shadow-aware from the MoMo-PRT transfer at the fitted coefficients, and the
//! shading ratio compares MoMo-PRT shading at the old and the aged coefficients, so a
//! concavity that deepens with age also darkens. Without one, local normals are used.

use std::time::Instant;

use faceage_formats::image::{colour_share as colour_share_of_pixels, luminance, LinearImage};
use faceage_formats::model::{Model, TextureModel, TRANSPARENT_REGION};
use rayon::prelude::*;

use crate::blur::{gaussian_blur, gaussian_taps, low_pass, separable_blur, DIRECT_SIGMA};
use crate::change_cells::ChangeCells;
use crate::details::contrast;
use crate::details::receiver::{DetailMode, DetailOptions, DetailReport, Receiver};
use crate::details::skin::median;
use crate::details::transfer::KEEP_REGIONS;
use crate::distance::{city_block_depth, squared_distance_to};
use crate::fit::{fit_landmarks, pixel_scale, FitOptions, LandmarkFit};
use crate::fit_photo::{fit_photometric, lattice_pixels, sampled_pixels, sampled_triangles, PhotoFitOptions};
use crate::fit_refine::{refine_shape, RefineOptions};
use crate::hair::{GreyingCurve, HairMask};
#[cfg(test)]
use crate::model_space::positions;
use crate::model_space::{age_step, fitted_positions, instance, predicted_age};
use crate::pixel_window::PixelWindow;
use crate::prt::{estimate_light_prt, local_transfer, shade as shade_prt, transfer_with_expression, Transfer};
#[cfg(test)]
use crate::render::rasterize;
use crate::render::{drawn_box, rasterize_drawn, rasterize_in, vertex_normals, Raster, ShLight, NO_TRIANGLE};
use crate::shading::estimate_light;
use crate::shadow_colour::ShadowColour;
use crate::warp::{
    band_weights, extend_warp_field, sample_field, warp_by, DisplacementField, LaplaceOptions, SolveStats, WarpError,
};
use crate::AgeError;

/// Ages outside this range are refused.
pub const AGE_RANGE: std::ops::RangeInclusive<f32> = 0.0..=120.0;

/// How to age.
#[derive(Clone, Debug)]
pub struct AgeOptions {
    pub fit: FitOptions,
    /// Shape refinement on the image error after the landmark fit (photometric fit, then
    /// [`refine_shape`]); by default only for models with a texture model.
    pub refine: RefineOptions,
    pub laplace: LaplaceOptions,
    /// Apply the change of shading caused by the change of shape.
    pub shading: bool,
    /// Apply the model's change of skin colour (needs a texture age direction).
    pub colour: bool,
    /// Width in pixels of the soft edge where the face's shading and colour change fade out.
    /// This and the two smoothing widths below are pixels of a face no larger than
    /// [`crate::fit::REFERENCE_SPREAD_PX`]; a larger face scales them by its
    /// [`crate::fit::pixel_scale`], so a 12-megapixel portrait changes like a smaller copy.
    pub feather_px: u32,
    /// σ (pixels) of the smoothing of the rendered warp field before it is extended.
    /// Where the surface turns steeply away from the camera (a crease, the nose wing) the
    /// projected motion changes faster than one pixel per pixel, the warp folds over
    /// itself and cannot be inverted; smoothing keeps it invertible.
    pub field_smoothing_px: f32,
    /// σ (pixels) of the smoothing of the shading and colour change.
    pub change_smoothing_px: f32,
    /// The warp field is kept in full within this fraction of the face's on-screen size
    /// around the face and fades to zero at `warp_band.1` of it: the photo's background
    /// beyond stays untouched (the Laplace extension alone reaches the border of its solve
    /// window, see `warp_solve_margin`).
    pub warp_band: (f32, f32),
    /// The warp's Laplace extension is solved on the face's box grown by this share of the
    /// face's on-screen size on each side (at least `warp_band.1`, clipped to the photo),
    /// with that box's border held at zero like the photo's. The field is zero beyond the
    /// band anyway. Solved on the whole photo, the field within the band would depend on
    /// how far the photo's border is, and a small face in a 24-megapixel photo would solve
    /// for every pixel. FG-NET's photos are cropped closer than one face size round the
    /// face, so their warp is solved on the whole photo either way.
    pub warp_solve_margin: f32,
    /// Use the model's self-shadowing (MoMo-PRT) for the shading when it has one.
    pub self_shadowing: bool,
    /// Skin detail: wrinkle growth / detail transfer from a donor (needs model donors).
    pub details: DetailMode,
    /// Add pigment spots when ageing (and, with `detail.remove_spots`, remove them when
    /// rejuvenating); needs a spot model.
    pub spots: bool,
    /// Detail texture size, seed, donor choice, wrinkle growth.
    pub detail: DetailOptions,
    /// When ageing with detail, raise the contrast of the face's fine detail to the
    /// photo's own plus the model's age trend ([`crate::details::contrast`]; needs a
    /// model with a `detail_contrast` section, which photo models have).
    pub detail_contrast: bool,
    /// How far the shape, the colour and the fine-detail contrast move per year asked for.
    pub cue_scales: CueScales,
    /// Grey the hair round the face by this curve's share when ageing, and give grey hair
    /// the brows' colour back when rejuvenating ([`crate::hair`]); `None` (the default)
    /// leaves the hair as it is. Off by default: the hair is found by
    /// colour, and a hat or a dark wall of the hair's colour can grey with it.
    pub grey_hair: Option<GreyingCurve>,
}

/// How far each cue of the combined model moves, as a multiple of the requested change of
/// age: 1 as the model learnt it, 0 not at all, 2 twice as far. For studies of which cue
/// carries apparent age, or to exaggerate one; detail from a donor and spots follow the
/// target age itself.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CueScales {
    /// The shape's age step: the warp, and the change of shading that follows the shape.
    pub shape: f32,
    /// The skin colour's age step (the texture age direction).
    pub colour: f32,
    /// The fine-detail contrast's age trend (ageing only).
    pub detail_contrast: f32,
}

/// The largest [`CueScales`] value: far beyond it the model's linear steps leave the
/// faces it learnt from.
pub const MAX_CUE_SCALE: f32 = 4.0;

impl Default for CueScales {
    fn default() -> Self {
        Self { shape: 1.0, colour: 1.0, detail_contrast: 1.0 }
    }
}

impl CueScales {
    /// The error [`Ager::new`] gives for a scale outside 0…[`MAX_CUE_SCALE`].
    pub fn check(&self) -> Result<(), AgeError> {
        for (name, value) in [("shape", self.shape), ("colour", self.colour), ("detail contrast", self.detail_contrast)]
        {
            if !(0.0..=MAX_CUE_SCALE).contains(&value) {
                return Err(AgeError::Invalid(format!(
                    "the {name} cue's scale {value} lies outside 0…{MAX_CUE_SCALE}"
                )));
            }
        }
        Ok(())
    }
}

/// The parts of the combined model one rendering uses (the `--stages` figure renders
/// the same fit with several of these).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Components {
    pub shading: bool,
    pub self_shadowing: bool,
    pub colour: bool,
    pub details: DetailMode,
    pub spots: bool,
    /// Raise the fine detail's contrast to the age trend (with `details` on, ageing only).
    pub detail_contrast: bool,
    /// Change the hair's greyness (with [`AgeOptions::grey_hair`] set).
    pub grey_hair: bool,
}

impl AgeOptions {
    /// These options with their pixel widths scaled by `scale` (see `feather_px`).
    fn with_pixel_scale(mut self, scale: f32) -> Self {
        self.feather_px = (self.feather_px as f32 * scale).round() as u32;
        self.field_smoothing_px *= scale;
        self.change_smoothing_px *= scale;
        self
    }

    /// The components these options switch on.
    pub fn components(&self) -> Components {
        Components {
            shading: self.shading,
            self_shadowing: self.self_shadowing,
            colour: self.colour,
            details: self.details,
            spots: self.spots,
            detail_contrast: self.detail_contrast,
            grey_hair: self.grey_hair.is_some(),
        }
    }
}

impl Default for AgeOptions {
    fn default() -> Self {
        Self {
            fit: FitOptions::default(),
            refine: RefineOptions::default(),
            laplace: LaplaceOptions::default(),
            shading: true,
            colour: true,
            feather_px: 6,
            field_smoothing_px: 3.0,
            change_smoothing_px: 2.0,
            warp_band: (0.15, 0.45),
            warp_solve_margin: 1.0,
            self_shadowing: true,
            details: DetailMode::Auto,
            spots: true,
            detail: DetailOptions::default(),
            detail_contrast: true,
            cue_scales: CueScales::default(),
            grey_hair: None,
        }
    }
}

/// One photo of the series.
#[derive(Clone, Debug)]
pub struct AgedPhoto {
    pub target_age: f32,
    pub image: LinearImage,
    pub stats: AgeStats,
}

/// What one age step did and how long it took.
#[derive(Clone, Debug)]
pub struct AgeStats {
    /// Largest displacement of the rendered warp field, pixels.
    pub max_displacement_px: f32,
    pub laplace: SolveStats,
    pub render_seconds: f64,
    pub warp_seconds: f64,
    pub shading_seconds: f64,
    /// Seconds of the UV-space detail synthesis (wrinkles, transfer, spots).
    pub detail_seconds: f64,
    /// The share of the hair's remaining colour turned grey, or (negative) of its grey
    /// given the brows' colour back when rejuvenating (0: none, or no hair found).
    pub hair_greying: f32,
    pub detail: DetailReport,
    /// The amplitude gain of each fine-detail band (fine to coarse) that raised the face's
    /// contrast to the age trend; empty when it was not raised.
    pub detail_contrast_gains: Vec<f32>,
}

/// A photo with the model fitted to it, ready to be aged to any number of target ages.
pub struct Ager<'m> {
    model: &'m Model,
    photo: LinearImage,
    fit: LandmarkFit,
    current_age: f32,
    coefficients: Vec<f32>,
    screen: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    /// The fitted face's raster at the points of the warp grid (see
    /// [`warp_grid_samples`]), all the per-target rendering of the motion reads.
    grid_raster: Raster,
    /// The model's mean albedo texture (None without a texture model: albedo 1), which the
    /// lights were estimated with.
    mean_albedo: Option<LinearImage>,
    /// The light, estimated shadow-aware when the model has PRT.
    light: ShLight,
    /// The light estimated with local shading (the same as `light` without PRT).
    local_light: ShLight,
    /// MoMo-PRT transfer at the fitted coefficients, when the model has PRT.
    transfer: Option<Vec<Transfer>>,
    /// The photo's skin in UV space, when the model has detail (donors or spots).
    receiver: Option<Receiver>,
    /// Per vertex 1 on the face, 0 elsewhere (see [`face_indicator`]).
    face: Vec<[f32; 1]>,
    /// Per vertex 1 in [`NOT_SKIN`] regions (where the change fades out) and in
    /// [`KEEP_REGIONS`] (which keep their own detail contrast); `None` without such regions.
    not_skin: Option<Vec<[f32; 1]>>,
    kept_regions: Option<Vec<[f32; 1]>>,
    /// Per vertex 1 in [`HAIR_REGIONS`], whose colour change is one of brightness only.
    hair: Option<Vec<[f32; 1]>>,
    /// The hair round the face, when the options grey it and the photo shows some.
    scalp_hair: Option<HairMask>,
    /// Vertices of [`THIN_MESHES`], hidden where the change is computed and applied.
    thin: Vec<u32>,
    /// How much of the change's colour the photo takes (see [`colour_share`]).
    colour_share: f32,
    /// The colour the photo's skin takes where the shading changes.
    shadow_colour: ShadowColour,
    /// The landmarks the fit started from (pixels).
    landmarks: Vec<[f32; 2]>,
    /// Pixels per side of the grid cell the warp field is computed on (1: every pixel; see
    /// [`warp_grid_step`]).
    warp_grid: usize,
    /// The photo's fine-detail band energies on the face, when the model has a
    /// contrast trend to raise them along.
    input_contrast: Option<Vec<f32>>,
    options: AgeOptions,
    /// Seconds the fit took.
    pub fit_seconds: f64,
    /// Computes the change on the whole photo instead of the face's window (tests compare).
    #[cfg(test)]
    change_on_whole_photo: bool,
}

impl<'m> Ager<'m> {
    /// Fits `model` to `photo` from its 68 landmarks (pixels, iBUG order); `current_age`
    /// is the person's age in the photo.
    pub fn new(
        model: &'m Model,
        photo: LinearImage,
        landmarks: &[[f32; 2]],
        current_age: f32,
        options: AgeOptions,
    ) -> Result<Self, AgeError> {
        check_age(current_age)?;
        options.cue_scales.check()?;
        if let Some(curve) = &options.grey_hair {
            curve.check()?;
        }
        if model.age.is_none() {
            return Err(AgeError::ModelLacks { what: "age direction" });
        }
        let options = options.with_pixel_scale(pixel_scale(landmarks));
        let clock = Instant::now();
        let mut fit = fit_landmarks(model, landmarks, photo.width, photo.height, &options.fit)?;
        if options.refine.applies_to(model) {
            // Everything below (camera, shape, expression) uses the refined fit.
            let photo_options = PhotoFitOptions { use_prt: options.self_shadowing, ..PhotoFitOptions::default() };
            let photo_fit = fit_photometric(model, &photo, &fit, &photo_options)?;
            fit = refine_shape(model, &photo, landmarks, &fit, &photo_fit, &options.fit, &options.refine)?.fit;
        }
        let mut coefficients = fit.shape_coefficients.clone();
        coefficients.resize(model.shape.std_dev.len(), 0.0);
        // The fitted expression stays on the face at every age (the age step moves the shape
        // coefficients only).
        let shape = fitted_positions(model, &coefficients, &fit.expression_coefficients);
        let screen = fit.camera.project_all(&shape);
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        // The face's box of the photo only: every consumer maps its pixels to the photo's.
        let raster = rasterize_drawn(&screen, &model.mesh.triangles, photo.width, photo.height, true);
        let transfer = if options.self_shadowing {
            prt_transfer_at(model, &coefficients, &fit.expression_coefficients, &normals)?
        } else {
            None
        };
        let wants_detail = options.details != DetailMode::Off || options.spots;
        let mean_albedo =
            model.texture.as_ref().map(|t| LinearImage::from_interleaved(t.width, t.height, &t.linear.mean));
        let (local_light, light) = if options.shading || wants_detail {
            fit_lights(model, &photo, &raster, &normals, transfer.as_deref(), mean_albedo.as_ref())?
        } else {
            (ShLight::ambient([1.0; 3]), ShLight::ambient([1.0; 3]))
        };
        let face = face_indicator(model);
        let colour_share = colour_share(&photo, &raster, &model.mesh.triangles, &face);
        let shadow_colour = if options.shading {
            skin_shadow_colour(model, &photo, &raster, &normals, &face, &local_light)
        } else {
            ShadowColour::NEUTRAL
        };
        let warp_grid = warp_grid_step(pixel_scale(landmarks));
        let on_face = face_triangles(&model.mesh.triangles, &face);
        let grid_raster = warp_grid_samples(&raster, (photo.width, photo.height), warp_grid, &screen, on_face);
        drop(raster);
        // The raster is gone before the detail receiver and the contrast measure make their
        // own buffers (a large photo's peak memory).
        let has_detail = model.details.as_ref().is_some_and(|d| !d.donors.is_empty() || d.spots.is_some());
        let receiver = if wants_detail && has_detail {
            let camera = &fit.camera;
            Some(Receiver::new(
                model,
                &photo,
                camera,
                &shape,
                &coefficients,
                &local_light,
                current_age,
                options.detail.clone(),
            )?)
        } else {
            None
        };
        let input_contrast = match &model.detail_contrast {
            Some(_) if options.detail_contrast && options.details != DetailMode::Off => {
                contrast::measure_face(&photo, landmarks)
            }
            _ => None,
        };
        let scalp_hair = options.grey_hair.and_then(|_| HairMask::find(&photo, landmarks));
        let fit_seconds = clock.elapsed().as_secs_f64();
        Ok(Self {
            model,
            photo,
            fit,
            current_age,
            coefficients,
            screen,
            normals,
            grid_raster,
            mean_albedo,
            light,
            local_light,
            transfer,
            receiver,
            face,
            not_skin: region_indicator(model, &NOT_SKIN),
            kept_regions: region_indicator(model, &KEEP_REGIONS),
            hair: region_indicator(model, &HAIR_REGIONS),
            scalp_hair,
            thin: model.mesh.vertices_of(&THIN_MESHES),
            colour_share,
            shadow_colour,
            landmarks: landmarks.to_vec(),
            warp_grid,
            input_contrast,
            options,
            fit_seconds,
            #[cfg(test)]
            change_on_whole_photo: false,
        })
    }

    /// Whether a change of age changes the hair round the face's greyness: the options ask
    /// for it and the photo shows hair that can be told from skin and background
    /// ([`crate::hair`]).
    pub fn changes_hair(&self) -> bool {
        self.scalp_hair.is_some()
    }

    /// The landmark fit (camera, shape coefficients, residual).
    pub fn fit(&self) -> &LandmarkFit {
        &self.fit
    }

    /// The photo as given to [`Ager::new`] (each target age is made from it unchanged),
    /// e.g. for a contact sheet, without a copy of a large photo.
    pub fn photo(&self) -> &LinearImage {
        &self.photo
    }

    /// The age the shape model predicts for the fitted face (not used for ageing:
    /// the given age is; this is a plausibility check).
    pub fn predicted_age(&self) -> Option<f32> {
        self.model.age.as_ref().map(|a| predicted_age(&a.shape, &self.coefficients))
    }

    /// The estimated light (linear RGB SH coefficients, model frame).
    pub fn light(&self) -> &ShLight {
        &self.light
    }

    /// How much of the change's colour, as against its brightness, the photo takes: 0 for
    /// a black-and-white photo, which stays black and white, up to 1 for a colour photo.
    pub fn colour_share(&self) -> f32 {
        self.colour_share
    }

    /// True if shading uses the model's self-shadowing (MoMo-PRT).
    pub fn self_shadowing(&self) -> bool {
        self.transfer.is_some()
    }

    /// The detail receiver (the photo's UV texture), when the model has detail.
    pub fn receiver(&self) -> Option<&Receiver> {
        self.receiver.as_ref()
    }

    /// Renders the photo at `target_age` with the components of the options.
    pub fn age_to(&self, target_age: f32) -> Result<AgedPhoto, AgeError> {
        self.age_to_with(target_age, &self.options.components())
    }

    /// Renders the photo at `target_age` with the given components (each limited to what
    /// the options prepared: self-shadowing and detail need them switched on at [`Ager::new`]).
    pub fn age_to_with(&self, target_age: f32, parts: &Components) -> Result<AgedPhoto, AgeError> {
        check_age(target_age)?;
        let years = target_age - self.current_age;
        let age = self.model.age.as_ref().ok_or(AgeError::ModelLacks { what: "age direction" })?;
        let (w, h) = (self.photo.width, self.photo.height);
        let triangles = &self.model.mesh.triangles;

        let clock = Instant::now();
        let scales = self.options.cue_scales;
        let step = age_step(&age.shape, years * scales.shape);
        let aged_coefficients: Vec<f32> = self.coefficients.iter().zip(&step).map(|(c, s)| c + s).collect();
        let aged_shape = fitted_positions(self.model, &aged_coefficients, &self.fit.expression_coefficients);
        let aged_screen = self.fit.camera.project_all(&aged_shape);
        let aged_normals = vertex_normals(&aged_shape, triangles);
        let grid = self.warp_grid;
        let ((gw, sx), (gh, sy)) = (grid_points(w, grid), grid_points(h, grid));
        let screens = (&self.screen[..], &aged_screen[..]);
        let (mut field, mut known) = rendered_displacement(&self.grid_raster, (gw, gh), triangles, screens, &self.face);
        let spacing = (sx, sy);
        release_folds(&field, &mut known, spacing);
        smooth_known(&mut field, &known, self.options.field_smoothing_px / grid as f32);
        let max_displacement_px = field.dx.iter().zip(&field.dy).map(|(x, y)| x.hypot(*y)).fold(0.0f32, f32::max);
        let render_seconds = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let (extended, laplace) = banded_extension(field, known, &self.options)?;
        let photo_field = PhotoField::new(&extended, grid, w, h)?;
        let mut image = photo_field.warp(&self.photo);
        let mut hair_greying = 0.0;
        if let (Some(hair), Some(curve)) =
            (self.scalp_hair.as_ref().filter(|_| parts.grey_hair), self.options.grey_hair.as_ref())
        {
            if let Some((colour, share)) = hair.change(curve, self.current_age, target_age) {
                hair.recolour(&mut image, colour, share, |x, y| photo_field.at(x, y));
                hair_greying = if target_age > self.current_age { share } else { -share };
            }
        }
        // All the rest needs of the field.
        let aged_landmarks = self.aged_landmarks(&photo_field);
        drop(extended);
        let warp_seconds = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let (detail_change, detail) = match &self.receiver {
            Some(receiver) if parts.details != DetailMode::Off || parts.spots => {
                let details = parts.details;
                receiver.texture_change(self.model, target_age, details, parts.spots)?
            }
            _ => (None, DetailReport::default()),
        };
        let detail_seconds = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let (light, transfer) = match &self.transfer {
            Some(t) if parts.self_shadowing => (&self.light, Some(t)),
            _ => (&self.local_light, None),
        };
        let colour_change = match (&self.model.texture, &age.texture) {
            (Some(texture), Some(direction)) if parts.colour => {
                let step = age_step(direction, years * scales.colour);
                Some(albedo_ratio(texture, &step))
            }
            _ => None,
        };
        let raise_contrast = match (&self.model.detail_contrast, &self.input_contrast) {
            (Some(trend), Some(input))
                if parts.detail_contrast
                    && parts.details != DetailMode::Off
                    && years * scales.detail_contrast > 0.0 =>
            {
                Some((trend, input.as_slice()))
            }
            _ => None,
        };
        let changes = parts.shading || colour_change.is_some() || detail_change.is_some();
        // The change is computed on the aged face's window of the photo only, and every
        // per-pixel buffer below is the window's.
        let visible = without(&aged_screen, &self.thin);
        let window = self.change_window(&visible, &aged_landmarks);
        #[cfg(test)]
        let window = if self.change_on_whole_photo { PixelWindow::whole(w as usize, h as usize) } else { window };
        let aged_raster =
            (changes || raise_contrast.is_some()).then(|| rasterize_in(&visible, triangles, window, true));
        let weight = aged_raster.as_ref().map(|r| self.change_weight(r)).unwrap_or_default();
        let mut face_pixels = aged_raster.as_ref().map(|_| window.crop(&image));
        if let (Some(aged_raster), Some(face)) = (aged_raster.as_ref().filter(|_| changes), face_pixels.as_mut()) {
            // Self-shadowed per-vertex shading, old and aged (interpolated per pixel).
            let prt_shading = match transfer {
                Some(old) => {
                    let aged = prt_transfer_at(
                        self.model,
                        &aged_coefficients,
                        &self.fit.expression_coefficients,
                        &aged_normals,
                    )?
                    .unwrap_or_default();
                    Some((shade_prt(old, light), shade_prt(&aged, light)))
                }
                None => None,
            };
            let dim_shading =
                DIM_SHADING_SHARE * self.median_face_shading(prt_shading.as_ref().map(|(old, _)| old), light);
            // Per pixel: photo ← photo · ratio (shading ratio × relative albedo change),
            // computed on the face and then low-passed: the model predicts smooth changes,
            // and a mesh that fits a real face only approximately would otherwise print its
            // own creases and edges into the photo. Relative, not additive: on what the
            // model mistakes for skin (hair at the hairline, a beard) a darkening of the
            // model's skin must not paint skin colour over the photo.
            // The model's shading at pixel `i`, of the aged shape or of the old one.
            let model_shading = |i: usize, aged_shape: bool| -> [f32; 3] {
                match (&prt_shading, aged_shape) {
                    (Some((_, aged)), true) => aged_raster.interpolate(i, triangles, aged).unwrap_or([0.0; 3]),
                    (Some((old, _)), false) => aged_raster.interpolate(i, triangles, old).unwrap_or([0.0; 3]),
                    (None, _) => {
                        let normals = if aged_shape { &aged_normals } else { &self.normals };
                        let n = aged_raster.interpolate(i, triangles, normals).unwrap_or([0.0, 0.0, 1.0]);
                        light.shade(unit_or_facing(n))
                    }
                }
            };
            // `excess`: how much brighter the photo is than the model's old shading predicts.
            let smooth_ratio = |i: usize, excess: f32| -> [f32; 3] {
                let mut ratio = [1.0f32; 3];
                if parts.shading {
                    let (s_new, s_old) = (model_shading(i, true), model_shading(i, false));
                    // A change of brightness, in the colour the photo's skin takes when
                    // shaded: the light's colour per direction, estimated from one photo,
                    // is too uncertain to divide by channel — where one channel's old
                    // shading was small its ratio ran away and tinted newly shaded cheeks
                    // green.
                    let old = luminance(s_old);
                    let shading = shading_ratio(luminance(s_new), old, dim_shading, excess * old);
                    ratio = self.shadow_colour.gain(shading);
                }
                if let Some(change) = &colour_change {
                    if let Some(uv) = uv_at(self.model, aged_raster, i) {
                        let mut r = change.sample_bilinear(uv[0] * change.width as f32, uv[1] * change.height as f32);
                        let hair = self.hair.as_ref().and_then(|h| aged_raster.interpolate(i, triangles, h));
                        if let Some([hair]) = hair.filter(|&[h]| h > 0.0) {
                            let grey = luminance(r);
                            r = r.map(|v| v + hair * (grey - v));
                        }
                        for k in 0..3 {
                            ratio[k] *= r[k];
                        }
                    }
                }
                ratio
            };
            // On a large photo the smooth change is sampled on cells of one tuned pixel,
            // the warp grid's.
            let cells = ChangeCells::new(window, self.warp_grid, &weight);
            let excess = if parts.shading {
                self.shading_excess(face, aged_raster, &cells, |i| model_shading(i, false))
            } else {
                Vec::new()
            };
            let mut ratio: [Vec<f32>; 3] = std::array::from_fn(|_| vec![1.0f32; cells.len()]);
            let [red, green, blue] = &mut ratio;
            red.par_iter_mut().zip(green.par_iter_mut()).zip(blue.par_iter_mut()).enumerate().for_each(
                |(j, ((r, g), b))| {
                    if cells.weight[j] > 0.0 {
                        [*r, *g, *b] = smooth_ratio(cells.centre[j], excess.get(j).copied().unwrap_or(0.0));
                    }
                },
            );
            // The detail change is sharp: applied after the smoothing, per pixel (read where
            // applied, not stored).
            let detail_gain = |change: &LinearImage, i: usize| match uv_at(self.model, aged_raster, i) {
                Some(uv) => change.sample_bilinear(uv[0] * change.width as f32, uv[1] * change.height as f32),
                None => [1.0; 3],
            };
            let sigma = self.options.change_smoothing_px / cells.cell as f32;
            let blur = MaskedBlur::new(&cells.weight, cells.w, cells.h, sigma);
            for channel in ratio.iter_mut() {
                blur.apply(channel);
            }
            let share = self.colour_share;
            // The smooth change (shading, colour) scales the pixel; the detail change then
            // lifts or darkens it, a lift adding light of the surrounding skin's colour.
            let photo_size = (w as usize, h as usize);
            let skin_colour = detail_change
                .as_ref()
                .map(|change| (change, SurroundingColour::new(face, &weight, window, photo_size)));
            face.pixels.par_iter_mut().enumerate().for_each(|(i, pixel)| {
                let wt = weight[i];
                if wt > 0.0 {
                    let ratio = cells.at(&ratio, i);
                    let gain = std::array::from_fn(|k| 1.0 + wt * (ratio[k] - 1.0));
                    let gain = with_colour_share(*pixel, gain, share);
                    let smooth: [f32; 3] = std::array::from_fn(|k| (pixel[k] * gain[k]).max(0.0));
                    *pixel = match &skin_colour {
                        Some((change, colour)) => {
                            let detail = detail_gain(change, i).map(|d| 1.0 + wt * (d - 1.0));
                            with_detail_gain(smooth, with_colour_share(smooth, detail, share), colour.at(i), share)
                        }
                        None => smooth,
                    };
                }
            });
        }
        // The raster and the change's weight are freed before the contrast raise makes
        // its bands.
        let skin_weight = match (raise_contrast, aged_raster) {
            (Some(_), Some(aged_raster)) => Some(self.skin_weight(&aged_raster, weight)),
            _ => None,
        };
        let detail_contrast_gains = match (raise_contrast, skin_weight, face_pixels.as_mut()) {
            (Some((trend, input)), Some(skin_weight), Some(face)) => {
                let origin = (window.x0, window.y0);
                contrast::raise_to_trend(
                    face,
                    origin,
                    &aged_landmarks,
                    &skin_weight,
                    input,
                    trend,
                    years * scales.detail_contrast,
                )
                .unwrap_or_default()
            }
            _ => Vec::new(),
        };
        if let Some(face) = &face_pixels {
            window.paste(face, &mut image);
        }
        let shading_seconds = clock.elapsed().as_secs_f64();
        Ok(AgedPhoto {
            target_age,
            image,
            stats: AgeStats {
                max_displacement_px,
                laplace,
                render_seconds,
                warp_seconds,
                shading_seconds,
                detail_seconds,
                hair_greying,
                detail,
                detail_contrast_gains,
            },
        })
    }
}

impl Ager<'_> {
    /// Computes the warp field on a grid of `grid` pixels from now on (tests compare grids).
    #[cfg(test)]
    fn set_warp_grid(&mut self, grid: usize) {
        let (w, h) = (self.photo.width, self.photo.height);
        let triangles = &self.model.mesh.triangles;
        let raster = rasterize(&self.screen, triangles, w, h, true);
        let on_face = face_triangles(triangles, &self.face);
        self.grid_raster = warp_grid_samples(&raster, (w, h), grid, &self.screen, on_face);
        self.warp_grid = grid;
    }

    /// Median luminance of the old shading over the face's vertices (per-vertex `prt`
    /// shading, else the local light on the fitted normals); 0 without face vertices.
    fn median_face_shading(&self, prt: Option<&Vec<[f32; 3]>>, light: &ShLight) -> f32 {
        let mut values: Vec<f32> = (0..self.normals.len())
            .filter(|&v| self.face.get(v).is_some_and(|[f]| *f > 0.5))
            .map(|v| match prt {
                Some(old) => old.get(v).map_or(0.0, |&s| luminance(s)),
                None => luminance(light.shade(unit_or_facing(self.normals[v]))),
            })
            .collect();
        if values.is_empty() {
            0.0
        } else {
            median(&mut values)
        }
    }

    /// Per cell of `cells`, how much brighter the photo (`face`) is than the model predicts
    /// from its mean albedo and old shading (`old_shading(i)`, the shading at pixel `i`): `pixel / (albedo · shading)` per channel, their luminance-
    /// weighted mean, smoothed over [`OBSERVED_SMOOTHING`] times the change's smoothing so
    /// that pores and grain do not bound a brightening (see [`shading_ratio`]). Per
    /// channel, so that a light estimated in the photo's colour cancels: on a warm copy of
    /// a photo the bound, and so the shading's tint, is the same.
    fn shading_excess(
        &self,
        face: &LinearImage,
        raster: &Raster,
        cells: &ChangeCells,
        old_shading: impl Fn(usize) -> [f32; 3] + Sync,
    ) -> Vec<f32> {
        let mut excess: Vec<f32> = (0..cells.len())
            .into_par_iter()
            .map(|j| {
                if cells.weight[j] <= 0.0 {
                    return 0.0;
                }
                let i = cells.centre[j];
                let albedo = albedo_at(self.model, self.mean_albedo.as_ref(), raster, i);
                let old = old_shading(i);
                luminance(std::array::from_fn(|k| face.pixels[i][k] / (albedo[k] * old[k]).max(1e-4)))
            })
            .collect();
        let sigma = OBSERVED_SMOOTHING * self.options.change_smoothing_px / cells.cell as f32;
        MaskedBlur::new(&cells.weight, cells.w, cells.h, sigma).apply(&mut excess);
        excess
    }

    /// The photo's landmarks moved by the warp `field` (pixels of the photo).
    fn aged_landmarks(&self, field: &PhotoField) -> Vec<[f32; 2]> {
        let (w, h) = (self.photo.width, self.photo.height);
        self.landmarks
            .iter()
            .map(|p| {
                let (x, y) = (p[0].round().clamp(0.0, (w - 1) as f32), p[1].round().clamp(0.0, (h - 1) as f32));
                let d = field.at(x, y);
                [p[0] + d[0], p[1] + d[1]]
            })
            .collect()
    }

    /// The window of the photo that the change of the face rendered at `visible` (screen
    /// positions) touches or reads: the box of the face's triangles (the change weight is
    /// 0 on the others, see [`change_weight`]), grown by the change smoothing's and the
    /// contrast raise's reach (whose landmarks are `aged_landmarks`), so that the change
    /// comes out as it would on the whole photo. The whole photo when no face triangle is
    /// on it.
    fn change_window(&self, visible: &[[f32; 3]], aged_landmarks: &[[f32; 2]]) -> PixelWindow {
        let (w, h) = (self.photo.width as usize, self.photo.height as usize);
        let on_face = face_triangles(&self.model.mesh.triangles, &self.face);
        let Some([x0, y0, x1, y1]) = drawn_box(visible, on_face, w, h) else {
            return PixelWindow::whole(w, h);
        };
        // The widest blur on the window is the observed shading's.
        let blur_reach = MaskedBlur::radius(OBSERVED_SMOOTHING * self.options.change_smoothing_px);
        let reach = blur_reach.max(contrast::raise_reach(aged_landmarks)) as f32 + 1.0;
        PixelWindow::clipped(x0 - reach, y0 - reach, x1 + reach, y1 + reach, w, h)
    }

    /// Where the fine-detail contrast is raised ([`contrast::raise_to_trend`]): the change's
    /// `weight` (per pixel of the aged face's raster) on the face's skin only, as brows, lips
    /// and eyes keep their own contrast.
    fn skin_weight(&self, aged_raster: &Raster, mut weight: Vec<f32>) -> Vec<f32> {
        let triangles = &self.model.mesh.triangles;
        if let Some(kept) = &self.kept_regions {
            weight.par_iter_mut().enumerate().filter(|(_, wt)| **wt > 0.0).for_each(|(i, wt)| {
                *wt *= 1.0 - aged_raster.interpolate(i, triangles, kept).map_or(0.0, |[v]| v);
            });
        }
        weight
    }

    /// Where shading and colour may change (see [`change_weight`]).
    fn change_weight(&self, raster: &Raster) -> Vec<f32> {
        change_weight(raster, &self.model.mesh.triangles, self.not_skin.as_deref(), &self.face, self.options.feather_px)
    }
}

/// Where shading and colour may change: the rendered face (`face`, per vertex) outside
/// the `not_skin` indicator, fading out over `feather_px` at its silhouette, where it
/// passes in front of what is not face (the jaw over the neck), and towards the eyes and
/// the mouth's inside.
fn change_weight(
    raster: &Raster,
    triangles: &[[u32; 3]],
    not_skin: Option<&[[f32; 1]]>,
    face: &[[f32; 1]],
    feather_px: u32,
) -> Vec<f32> {
    let pixels = raster.width as usize * raster.height as usize;
    // What is not skin counts as outside the face, so the change fades out towards it.
    let on_skin = |i: usize| not_skin.is_none_or(|r| raster.interpolate(i, triangles, r).is_none_or(|[r]| r <= 0.5));
    // The face indicator falls smoothly across the mesh, but jumps where the face
    // occludes the neck: without this the aged jaw's change stopped in a hard line.
    let on_face = |i: usize| raster.interpolate(i, triangles, face).is_none_or(|[f]| f > FACE_EDGE);
    let changeable: Vec<bool> = (0..pixels).map(|i| raster.covered(i) && on_skin(i) && on_face(i)).collect();
    let mut weight = feather(&changeable, raster.width as usize, feather_px);
    for (i, wt) in weight.iter_mut().enumerate() {
        if let Some([f]) = raster.interpolate(i, triangles, face) {
            *wt *= f;
        }
    }
    weight
}

/// Share of the face's median shading up to which a shading counts as dim (see
/// [`shading_ratio`]): a brightening from shading `s` is damped to `(s' + d) / (s + d)`.
const DIM_SHADING_SHARE: f32 = 0.25;

/// How much brighter the photo is than the model's old shading, which bounds a
/// brightening (see [`Ager::shading_excess`]), is smoothed over this many times the
/// change's smoothing. Read per pixel, the photo's grain
/// bounded brightenings where the photo does show the model's shadow; smoothed 4 or 8
/// times, the glowing lower lips of 013A19 and 041A21 at +25 came back.
const OBSERVED_SMOOTHING: f32 = 2.0;

/// Face indicator below which a pixel counts as off the face for the change's feather
/// (see [`Ager::change_weight`]): where the indicator falls smoothly it is nearly zero
/// there already, so only a jump in it (an occlusion) gets the feather.
const FACE_EDGE: f32 = 0.05;

/// Mesh regions of the mouth's inside (the ICT import's teeth, gums, tongue and mouth
/// socket). Where the fitted lips part differently from the photo's, the lips' colour
/// and shading change would reach into the gaps between the model's teeth and tint the
/// photo's teeth in their outline; the change fades out over `feather_px` around them.
const MOUTH_INTERIOR: [&str; 3] = ["teeth", "gums_tongue", "mouth_socket"];

/// Mesh regions of hair, whose colour change is one of brightness only: hair greys, it does
/// not take the skin's tint (the texture direction's tint, taken from the skin round them,
/// turned aged brows blue-grey).
const HAIR_REGIONS: [&str; 1] = ["brows"];

/// Mesh regions whose change is not skin's: the eyes (a photo's eyeballs do not age like
/// skin) and the mouth's inside.
const NOT_SKIN: [&str; 4] = ["eyes", MOUTH_INTERIOR[0], MOUTH_INTERIOR[1], MOUTH_INTERIOR[2]];

/// Meshes that are see-through or thin in a photo: the ICT import's eye overlays (tear
/// film, eye blend, occlusion shadow; [`TRANSPARENT_REGION`]) and its eyelashes (in
/// "eye_extras"). Rasterized as surfaces, the lower lashes hid up to 11 px of skin under
/// each eye from the change, which stopped at their edge and left a sharp, unchanged
/// crescent there.
const THIN_MESHES: [&str; 2] = [TRANSPARENT_REGION, "eye_extras"];

/// `screen` with the `hidden` vertices moved off screen.
fn without(screen: &[[f32; 3]], hidden: &[u32]) -> Vec<[f32; 3]> {
    let mut screen = screen.to_vec();
    for &v in hidden {
        if let Some(p) = screen.get_mut(v as usize) {
            *p = [-1e6, -1e6, 1.0];
        }
    }
    screen
}

/// Per vertex 1 in any of the named regions, else 0; `None` when they hold no vertex.
fn region_indicator(model: &Model, names: &[&str]) -> Option<Vec<[f32; 1]>> {
    let vertices = model.mesh.vertices_of(names);
    if vertices.is_empty() {
        return None;
    }
    let mut per_vertex = vec![[0.0f32]; model.mesh.vertex_count as usize];
    for &v in &vertices {
        if let Some(x) = per_vertex.get_mut(v as usize) {
            *x = [1.0];
        }
    }
    Some(per_vertex)
}

/// How much of the change's colour the photo takes: [`colour_share_of_pixels`] of the
/// photo's face pixels (`face` > ½ where `raster` covers). A black-and-white photo (24 of
/// FG-NET's 171 test photos) takes none: the texture model's colour change and a coloured
/// light's shading ratio would tint it; a faded print takes part.
fn colour_share(photo: &LinearImage, raster: &Raster, triangles: &[[u32; 3]], face: &[[f32; 1]]) -> f32 {
    colour_share_of_pixels(
        (0..raster.triangle.len())
            .filter(|&i| raster.interpolate(i, triangles, face).is_some_and(|[f]| f > 0.5))
            .map(|i| photo.pixels[raster.image_index(i, photo.width)]),
    )
}

/// Mesh regions left out of [`skin_shadow_colour`]'s fit besides [`NOT_SKIN`]: brows and
/// lips are darker than the skin and of their own colour, whatever their shading.
const NOT_BARE_SKIN: [&str; 2] = ["brows", "lips"];

/// [`ShadowColour::fit`] on the photo's face pixels (`face` > ½) of bare skin, against the
/// fitted model's shading under the local light.
fn skin_shadow_colour(
    model: &Model,
    photo: &LinearImage,
    raster: &Raster,
    normals: &[[f32; 3]],
    face: &[[f32; 1]],
    light: &ShLight,
) -> ShadowColour {
    let triangles = &model.mesh.triangles;
    let names: Vec<&str> = NOT_SKIN.iter().chain(&NOT_BARE_SKIN).copied().collect();
    let not_skin = region_indicator(model, &names);
    let on_bare_skin = |i: usize| {
        raster.interpolate(i, triangles, face).is_some_and(|[f]| f > 0.5)
            && not_skin.as_ref().is_none_or(|r| raster.interpolate(i, triangles, r).is_some_and(|[r]| r <= 0.5))
    };
    ShadowColour::fit((0..raster.triangle.len()).filter(|&i| on_bare_skin(i)).filter_map(|i| {
        let normal = unit_or_facing(raster.interpolate(i, triangles, normals)?);
        Some((photo.pixels[raster.image_index(i, photo.width)], luminance(light.shade(normal))))
    }))
}

/// `gain` (per channel, for `pixel`) with its colour reduced to `share`: the brightness
/// change (luminance of the changed pixel over the pixel's) stays, the channels' deviation
/// from it is raised to the power `share` (0: every channel takes the brightness change, so a
/// grey pixel stays grey; 1: `gain` unchanged).
fn with_colour_share(pixel: [f32; 3], gain: [f32; 3], share: f32) -> [f32; 3] {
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

/// Gaussian width of [`surrounding_colour`] as a share of the face's size (the square
/// root of its pixel count): about 13 px on a 270-px-wide FG-NET face, wider than a nose's
/// cast shadow.
const SURROUNDING_COLOUR_SIGMA: f32 = 0.05;

/// The chromaticity (colour over its luminance) of the face around each pixel: the
/// photo's colour low-passed over the pixels the change reaches (weighted by `weight`).
/// Blurred on a grid of cells a third of σ wide (the result is smooth at σ, and the full
/// resolution blur cost 0.1 s per target age), then read bilinearly per pixel
/// ([`SurroundingColour::at`], not stored: a large photo's memory).
struct SurroundingColour {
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
    fn new(image: &LinearImage, weight: &[f32], window: PixelWindow, photo_size: (usize, usize)) -> Self {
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
    fn at(&self, i: usize) -> [f32; 3] {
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
fn with_detail_gain(pixel: [f32; 3], gain: [f32; 3], surrounding: [f32; 3], share: f32) -> [f32; 3] {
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

/// Mesh-neighbour averaging passes that soften the face region's edge (each pass
/// widens the fade by about one ring of vertices).
const FACE_EDGE_RINGS: usize = 12;

/// Per vertex about 1 inside the region the model changes ("ageing", else "face") and 0
/// outside, fading over [`FACE_EDGE_RINGS`] rings of vertices so that no seam shows where
/// the change stops; all ones when the model names neither. The thesis renders and
/// changes the face: a head model's scalp, ears and neck are not predicted well enough to
/// move hair and collars with them.
fn face_indicator(model: &Model) -> Vec<[f32; 1]> {
    let n = model.mesh.vertex_count as usize;
    let Some(face) = model.mesh.first_region(&["ageing", "face"]) else {
        return vec![[1.0f32]; n];
    };
    let mut weight = vec![0.0f32; n];
    for &v in &face.vertices {
        if let Some(x) = weight.get_mut(v as usize) {
            *x = 1.0;
        }
    }
    let mut neighbours: Vec<Vec<u32>> = vec![Vec::new(); n];
    for t in &model.mesh.triangles {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            if (a as usize) < n && (b as usize) < n {
                neighbours[a as usize].push(b);
                neighbours[b as usize].push(a);
            }
        }
    }
    for _ in 0..FACE_EDGE_RINGS {
        weight = (0..n)
            .into_par_iter()
            .map(|v| {
                let sum: f32 = neighbours[v].iter().map(|&u| weight[u as usize]).sum();
                (weight[v] + sum) / (1 + neighbours[v].len()) as f32
            })
            .collect();
    }
    weight.into_iter().map(|w| [w]).collect()
}

fn check_age(age: f32) -> Result<(), AgeError> {
    if age.is_finite() && AGE_RANGE.contains(&age) {
        Ok(())
    } else {
        Err(AgeError::AgeOutOfRange { age })
    }
}

/// Width of the fade of the rendered motion towards the image border, as a fraction of
/// the photo's larger side.
const BORDER_FADE: f32 = 0.05;

/// The fitted `raster` of the photo at the points of the warp grid with cells of about
/// `grid` pixels (see [`grid_points`]) round the `face` triangles at `screen` (see
/// [`face_triangles`]), as a raster whose pixels are those grid points (its origin counts
/// grid points): all [`rendered_displacement`] reads, which renders the face only. A
/// large photo keeps a twenty-fifth of its raster, one with a small face its face's box.
fn warp_grid_samples<'t>(
    raster: &Raster,
    (photo_w, photo_h): (u32, u32),
    grid: usize,
    screen: &[[f32; 3]],
    face: impl Iterator<Item = &'t [u32; 3]>,
) -> Raster {
    let ((gw, sx), (gh, sy)) = (grid_points(photo_w, grid), grid_points(photo_h, grid));
    let Some([x0, y0, x1, y1]) = drawn_box(screen, face, photo_w as usize, photo_h as usize) else {
        return Raster::empty();
    };
    // The grid points whose pixels can lie in the box (a point's pixel is its position
    // rounded).
    let first = |p: f32, s: f32| ((p / s).floor() as usize).saturating_sub(1);
    let end = |p: f32, s: f32, n: u32| ((p / s).ceil() as usize + 2).min(n as usize);
    let (gx0, gy0) = (first(x0, sx), first(y0, sy));
    let (gx1, gy1) = (end(x1, sx, gw), end(y1, sy, gh));
    let (cols, rows) = (gx1.saturating_sub(gx0), gy1.saturating_sub(gy0));
    // The raster's index of a point's pixel; none beyond the raster's window, where the
    // photo is empty.
    let pixel = |j: usize| {
        let (gx, gy) = ((gx0 + j % cols.max(1)) as f32, (gy0 + j / cols.max(1)) as f32);
        raster.pixel_index((gx * sx).round() as u32, (gy * sy).round() as u32)
    };
    let points = 0..cols * rows;
    Raster {
        x0: gx0 as u32,
        y0: gy0 as u32,
        width: cols as u32,
        height: rows as u32,
        depth: points.clone().map(|j| pixel(j).map_or(f32::INFINITY, |i| raster.depth[i])).collect(),
        triangle: points.clone().map(|j| pixel(j).map_or(NO_TRIANGLE, |i| raster.triangle[i])).collect(),
        bary: points.map(|j| pixel(j).map_or([0.0; 3], |i| raster.bary[i])).collect(),
    }
}

/// The triangles with a corner on the face (`face` per vertex above [`FACE_EDGE`]): the
/// only ones whose pixels the change and the rendered motion take.
fn face_triangles<'a>(triangles: &'a [[u32; 3]], face: &'a [[f32; 1]]) -> impl Iterator<Item = &'a [u32; 3]> {
    triangles.iter().filter(|t| t.iter().any(|&v| face.get(v as usize).is_some_and(|[f]| *f > FACE_EDGE)))
}

/// The rendered 2D displacement (photo pixels) at every point of the warp grid (see
/// [`grid_points`]) the fitted face covers, from the fitted raster there (`grid_raster`,
/// see [`warp_grid_samples`]): where the surface point seen there lands after ageing (same
/// camera), minus where it is now. Only pixels of the face (`face` per vertex, see
/// [`face_indicator`]) are rendered; the rest of a head model (scalp, ears, neck) moves
/// with the Laplace extension.
fn rendered_displacement(
    grid_raster: &Raster,
    (gw, gh): (u32, u32),
    triangles: &[[u32; 3]],
    (screen, aged_screen): (&[[f32; 3]], &[[f32; 3]]),
    face: &[[f32; 1]],
) -> (DisplacementField, Vec<bool>) {
    let motion: Vec<[f32; 2]> = screen.iter().zip(aged_screen).map(|(a, b)| [b[0] - a[0], b[1] - a[1]]).collect();
    let mut field = DisplacementField::zeros(gw, gh);
    let mut known = vec![false; field.len()];
    let (w, h) = (gw as usize, gh as usize);
    // Only the grid raster's points can be the face's; the rest stays zero and unknown.
    let points = grid_raster.window().within(w, h);
    let rendered: Vec<Option<[f32; 2]>> = (0..points.len())
        .into_par_iter()
        .map(|j| {
            let (gx, gy) = points.pixel(j);
            let i = grid_raster.pixel_index(gx as u32, gy as u32)?;
            if grid_raster.interpolate(i, triangles, face).is_none_or(|[f]| f < 0.5) {
                return None;
            }
            grid_raster.interpolate(i, triangles, &motion)
        })
        .collect();
    // The image border is the Laplace boundary (zero). A face (or neck) reaching it would
    // jump from its motion to zero within one pixel and tear the photo there, so the
    // rendered motion fades out over a margin along the border.
    let margin = (BORDER_FADE * w.max(h) as f32).max(1.0);
    for (j, motion) in rendered.iter().enumerate() {
        let Some([dx, dy]) = motion else { continue };
        let (x, y) = points.pixel(j);
        let i = y * w + x;
        let to_border = x.min(y).min(w - 1 - x).min(h - 1 - y) as f32;
        let fade = (to_border / margin).min(1.0);
        (field.dx[i], field.dy[i], known[i]) = (dx * fade, dy * fade, to_border > 0.0);
    }
    (field, known)
}

/// Rendered motion may change by at most this many pixels from one pixel to the next.
const MAX_MOTION_STEP_PX: f32 = 0.5;
/// Pixels this close to a larger step (and at least [`MIN_FOLD_RADIUS_PX`]) are released.
const FOLD_RADIUS_FRACTION: f32 = 0.03;
const MIN_FOLD_RADIUS_PX: f32 = 2.0;

/// Releases the rendered motion where it jumps: at a silhouette inside the face region
/// the front surface changes (the chin in front of the neck) and so does its motion; kept,
/// such a jump folds the photo into a visible seam along the jaw. Released points are
/// filled by the Laplace extension, which turns the jump into a smooth stretch. The grid's
/// points are `spacing` (x, y) pixels apart (see [`grid_points`]), so a step between two
/// points may be that many times larger. Returns how many points were released.
fn release_folds(field: &DisplacementField, known: &mut [bool], spacing: (f32, f32)) -> usize {
    let max_step = (MAX_MOTION_STEP_PX * spacing.0, MAX_MOTION_STEP_PX * spacing.1);
    let (w, h) = (field.width as usize, field.height as usize);
    let mut jump = vec![false; w * h];
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !known[i] {
                continue;
            }
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            let neighbours = [(x + 1 < w).then_some((i + 1, max_step.0)), (y + 1 < h).then_some((i + w, max_step.1))];
            for (j, max_step) in neighbours.into_iter().flatten() {
                let step = (field.dx[i] - field.dx[j]).hypot(field.dy[i] - field.dy[j]);
                if known[j] && step > max_step {
                    jump[i] = true;
                    jump[j] = true;
                }
            }
        }
    }
    if x0 > x1 {
        return 0;
    }
    let size = (x1 - x0).max(y1 - y0) as f32;
    let radius = (FOLD_RADIUS_FRACTION * size).max(MIN_FOLD_RADIUS_PX);
    // Every known pixel within `radius` of a jump (exact Euclidean distance), measured in
    // the known pixels' box, where every jump lies.
    let limit = (radius * radius) as f64;
    let known_box = PixelWindow { x0, y0, w: x1 + 1 - x0, h: y1 + 1 - y0 };
    let distance = squared_distance_to(&known_box.crop_values(&jump, w), known_box.w, known_box.h);
    let mut released = 0;
    for (j, &d) in distance.iter().enumerate() {
        let i = known_box.photo_index(j, w);
        if known[i] && d <= limit {
            known[i] = false;
            released += 1;
        }
    }
    released
}

/// A face `scale` times the tuned size (see [`pixel_scale`]) gets its warp field on a grid
/// of every `⌊scale / WARP_GRID_SCALE⌋`-th pixel: the field moves the photo by what the
/// face's shape does, smooth over many tuned pixels (and smoothed over 3 of them by
/// `field_smoothing_px`), so a grid cell of one tuned pixel loses little to bilinear
/// enlargement, while the render, the Laplace solve and the band of a 12-megapixel
/// portrait (041A21 enlarged 8×: scale 5.2, cells of 5 px) cost a 25th. Tested on a face 2.7 times the tuned size, sagging 70 px:
/// the photo moves as with the per-pixel field within 0.22 px for 99 % of the pixels,
/// and within a cell (2.2 px) where the rendered face ends and the Laplace fill begins.
const WARP_GRID_SCALE: f32 = 1.0;

/// Side (pixels) of the warp grid's cell for a face of `pixel_scale`; 1 below twice the
/// tuned size (all of FG-NET), where the field is computed at every pixel.
fn warp_grid_step(pixel_scale: f32) -> usize {
    (pixel_scale / WARP_GRID_SCALE).floor().max(1.0) as usize
}

/// Points and their spacing (pixels) along a side of `n` pixels of the warp grid with
/// cells of about `grid` pixels: the first point on the first pixel, the last on the last,
/// so that the field meets the photo's border (the Laplace boundary) where it is.
fn grid_points(n: u32, grid: usize) -> (u32, f32) {
    if grid <= 1 || n <= 1 {
        return (n, 1.0);
    }
    let points = (n - 1).div_ceil(grid as u32) + 1;
    (points, (n - 1) as f32 / (points - 1) as f32)
}

/// A warp field that covers a window of its grid only and is zero beyond it (its
/// outermost values are zero too, or lie on the photo's border).
#[derive(Clone)]
struct WindowedField {
    window: PixelWindow,
    /// The window's values.
    field: DisplacementField,
}

#[cfg(test)]
impl WindowedField {
    /// The field at point `(x, y)` of the whole grid.
    fn get(&self, x: usize, y: usize) -> [f32; 2] {
        let PixelWindow { x0, y0, .. } = self.window;
        let inside = self.window.contains(x, y);
        inside.then(|| self.field.get((x - x0) as u32, (y - y0) as u32)).flatten().unwrap_or([0.0; 2])
    }
}

/// A field on the warp grid of a `w × h` photo with cells of about `grid` pixels (see
/// [`grid_points`]), read bilinearly at any point of the photo. At a pixel it gives the
/// same bits as the field pasted into the whole grid and enlarged (its border values are
/// zero, so every pixel beyond reads zeros, and one inside reads the same values at the
/// same fractions); the warp reads it at the fixed-point iteration's points directly, so
/// no field of every pixel is held (about 100 MB on a 24-megapixel portrait).
struct PhotoField<'a> {
    field: &'a WindowedField,
    /// Pixels per grid step along x and y.
    spacing: (f32, f32),
    /// The photo's pixels the field can move (beyond them it is zero).
    pixels: PixelWindow,
}

impl<'a> PhotoField<'a> {
    /// The field of the warp grid `field` of a `w × h` photo; an error names the photo's
    /// pixel of a grid point whose value is not finite.
    fn new(field: &'a WindowedField, grid: usize, w: u32, h: u32) -> Result<Self, WarpError> {
        let ((_, sx), (_, sy)) = (grid_points(w, grid), grid_points(h, grid));
        let g = field.window;
        field.field.check_finite((g.x0, g.y0)).map_err(|e| match e {
            WarpError::NonFiniteValue { x, y, value } => WarpError::NonFiniteValue {
                x: (x as f32 * sx).round() as u32,
                y: (y as f32 * sy).round() as u32,
                value,
            },
            e => e,
        })?;
        let pixels = if grid <= 1 {
            g
        } else {
            let (last_x, last_y) = ((g.x0 + g.w).saturating_sub(1) as f32, (g.y0 + g.h).saturating_sub(1) as f32);
            let (gx0, gy0) = (g.x0 as f32, g.y0 as f32);
            PixelWindow::clipped(
                gx0 * sx - 1.0,
                gy0 * sy - 1.0,
                last_x * sx + 2.0,
                last_y * sy + 2.0,
                w as usize,
                h as usize,
            )
        };
        Ok(Self { field, spacing: (sx, sy), pixels })
    }

    /// The displacement at the photo's point `(x, y)` (pixel coordinates).
    fn at(&self, x: f32, y: f32) -> [f32; 2] {
        if self.field.field.is_empty() {
            return [0.0; 2];
        }
        let (gx0, gy0) = (self.field.window.x0 as f32, self.field.window.y0 as f32);
        // With one pixel per step the division is exact: the warp of the whole field.
        sample_field(&self.field.field, x / self.spacing.0 - gx0, y / self.spacing.1 - gy0)
    }

    /// The photo warped by the field.
    fn warp(&self, photo: &LinearImage) -> LinearImage {
        warp_by(photo, self.pixels, |x, y| self.at(x, y))
    }
}

/// The rendered `field` on the warp grid (`known` where rendered) extended by the
/// Laplace solve and faded to zero by the warp band ([`AgeOptions::warp_band`]).
///
/// The solve runs on the face's box grown by [`AgeOptions::warp_solve_margin`], whose
/// border is held at zero as the photo's is. The band is zero beyond that box, so a
/// small face in a large photo solves a small problem, and the photo beyond the box does
/// not change the field.
fn banded_extension(
    field: DisplacementField,
    known: Vec<bool>,
    options: &AgeOptions,
) -> Result<(WindowedField, SolveStats), AgeError> {
    let (w, h) = (field.width as usize, field.height as usize);
    let Some(face) = PixelWindow::around(known.iter().copied(), w, h, 0) else {
        return Err(WarpError::NoKnownPixels.into());
    };
    let size = (face.w - 1).max(face.h - 1) as f32;
    let (inner, outer) = options.warp_band;
    // Beyond `outer × size` of the face's box the band is zero (a chamfer distance is
    // at least the distance along each axis).
    let margin = options.warp_solve_margin.max(outer) * size;
    let window = if margin.is_finite() {
        let (x1, y1) = ((face.x0 + face.w) as f32, (face.y0 + face.h) as f32);
        PixelWindow::clipped(face.x0 as f32 - margin, face.y0 as f32 - margin, x1 + margin, y1 + margin, w, h)
    } else {
        PixelWindow::whole(w, h)
    };
    let part = DisplacementField {
        width: window.w as u32,
        height: window.h as u32,
        dx: window.crop_values(&field.dx, w),
        dy: window.crop_values(&field.dy, w),
    };
    let part_known = window.crop_values(&known, w);
    // Freed before the solve (a large photo's memory).
    drop((field, known));
    let (mut extended, stats) = extend_warp_field(&part, &part_known, &options.laplace)?;
    let band = band_weights(&part_known, part.width, part.height, inner * size, outer * size);
    for (i, &b) in band.iter().enumerate() {
        extended.dx[i] *= b;
        extended.dy[i] *= b;
    }
    Ok((WindowedField { window, field: extended }, stats))
}

/// Normalised Gaussian smoothing of the field over the known pixels only (unknown
/// pixels neither contribute nor change).
fn smooth_known(field: &mut DisplacementField, known: &[bool], sigma: f32) {
    let weight: Vec<f32> = known.iter().map(|&k| if k { 1.0 } else { 0.0 }).collect();
    let blur = MaskedBlur::new(&weight, field.width as usize, field.height as usize, sigma);
    blur.apply(&mut field.dx);
    blur.apply(&mut field.dy);
}

/// Separable Gaussian smoothing weighted by a mask: `G*(w·v) / G*w` where `w > 0`,
/// values elsewhere untouched. The normaliser is computed once for all channels.
struct MaskedBlur<'a> {
    weight: &'a [f32],
    /// `G*w` on `bounds`.
    norm: Vec<f32>,
    sigma: f32,
    /// The unnormalised kernel of the direct blur (its sum cancels in `G*(w·v) / G*w`);
    /// empty when the low-pass blurs instead.
    kernel: Vec<f32>,
    width: usize,
    /// The rectangle (`x0, y0, x1, y1`, exclusive ends) of the pixels with weight > 0,
    /// grown by the kernel's radius: the blur is zero outside it, so it is computed only
    /// there (the face is a small part of a large photo).
    bounds: (usize, usize, usize, usize),
}

impl<'a> MaskedBlur<'a> {
    /// How far (pixels) the blur reaches: the `bounds` grow by this much.
    fn radius(sigma: f32) -> usize {
        if sigma > 0.0 {
            (3.0 * sigma).ceil() as usize
        } else {
            0
        }
    }

    fn new(weight: &'a [f32], width: usize, height: usize, sigma: f32) -> Self {
        let radius = Self::radius(sigma);
        // The direct blur's taps; from DIRECT_SIGMA on the low-pass makes its own.
        let kernel = if sigma > 0.0 && sigma < DIRECT_SIGMA { gaussian_taps(sigma) } else { Vec::new() };
        let (mut x0, mut y0, mut x1, mut y1) = (width, height, 0, 0);
        for (i, _) in weight.iter().enumerate().filter(|(_, &w)| w > 0.0) {
            let (x, y) = (i % width.max(1), i / width.max(1));
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
        let bounds = if x0 < x1 {
            (x0.saturating_sub(radius), y0.saturating_sub(radius), (x1 + radius).min(width), (y1 + radius).min(height))
        } else {
            (0, 0, 0, 0)
        };
        let mut blur = Self { weight, norm: Vec::new(), sigma, kernel, width, bounds };
        if sigma > 0.0 {
            blur.norm = blur.convolve(|i| weight[i]);
        }
        blur
    }

    fn apply(&self, values: &mut [f32]) {
        if self.norm.is_empty() {
            return;
        }
        let smoothed = self.convolve(|i| values[i] * self.weight[i]);
        let (x0, y0, x1, _) = self.bounds;
        for (j, (s, n)) in smoothed.iter().zip(&self.norm).enumerate() {
            let i = (y0 + j / (x1 - x0)) * self.width + x0 + j % (x1 - x0);
            if self.weight[i] > 0.0 && *n > 0.0 {
                values[i] = s / n;
            }
        }
    }

    /// The blur of `values` on the whole image (zero outside `bounds`).
    fn convolve_full(&self, values: &[f32]) -> Vec<f32> {
        self.on_whole_image(&self.convolve(|i| values[i]), values.len())
    }

    /// `G*w` on the whole image.
    fn norm_full(&self) -> Vec<f32> {
        self.on_whole_image(&self.norm, self.weight.len())
    }

    /// Values on `bounds` placed into an image of `len` pixels, zero elsewhere.
    fn on_whole_image(&self, on_bounds: &[f32], len: usize) -> Vec<f32> {
        let mut full = vec![0.0f32; len];
        let (x0, y0, x1, _) = self.bounds;
        for (j, &v) in on_bounds.iter().enumerate() {
            full[(y0 + j / (x1 - x0)) * self.width + x0 + j % (x1 - x0)] = v;
        }
        full
    }

    /// The blur of `value(i)` (pixel index of the full image) on `bounds`: the direct
    /// separable blur for small σ (every FG-NET face), the reduced low-pass from
    /// [`DIRECT_SIGMA`] on (large photos, where the direct blur of the change ratios took
    /// seconds per target age). Both are linear with non-negative weights, so `G*(w·v) /
    /// G*w` stays a weighted mean of `v`.
    fn convolve(&self, value: impl Fn(usize) -> f32 + Sync) -> Vec<f32> {
        let (x0, y0, x1, y1) = self.bounds;
        let (w, h) = (x1 - x0, y1 - y0);
        let values: Vec<f32> = (0..w * h).map(|j| value((y0 + j / w) * self.width + x0 + j % w)).collect();
        if self.sigma >= DIRECT_SIGMA {
            low_pass(&values, w, h, self.sigma)
        } else {
            separable_blur(&values, w, h, &self.kernel)
        }
    }
}

/// Albedo below this is too dark to divide by (the change is then taken relative to it).
const MIN_ALBEDO: f32 = 0.02;

/// The texture model's relative change of albedo for an age coefficient step,
/// `(mean + Δ) / mean` per texel and channel, bounded to [0.5, 2], as a UV image, its
/// tint (each channel's log ratio less the luminance's) smoothed over
/// [`TINT_SMOOTHING_SHARE`] of the texture's side.
fn albedo_ratio(texture: &TextureModel, step: &[f32]) -> LinearImage {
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

/// The mean albedo at raster pixel `i` (1 without a texture model or off its UV map).
fn albedo_at(model: &Model, mean_albedo: Option<&LinearImage>, raster: &Raster, i: usize) -> [f32; 3] {
    match (mean_albedo, uv_at(model, raster, i)) {
        (Some(t), Some(uv)) => t.sample_bilinear(uv[0] * t.width as f32, uv[1] * t.height as f32),
        _ => [1.0; 3],
    }
}

/// Texture coordinates of the surface seen at pixel `i`.
fn uv_at(model: &Model, raster: &Raster, i: usize) -> Option<[f32; 2]> {
    let t = raster.triangle[i];
    if t == NO_TRIANGLE {
        return None;
    }
    let corners = model.mesh.uv_triangles.get(t as usize)?;
    let w = raster.bary[i];
    let mut uv = [0.0f32; 2];
    for (c, wc) in corners.iter().zip(w) {
        let p = model.mesh.uvs.get(*c as usize)?;
        uv[0] += wc * p[0];
        uv[1] += wc * p[1];
    }
    Some(uv)
}

/// Estimates the light from the face pixels, with the model's mean albedo when it has
/// a texture model (otherwise albedo 1: the light then carries the skin colour, which
/// is all the shading ratio needs): the local light, and with `transfer` (MoMo-PRT at the
/// fitted shape) the shadow-aware one (eq 4.8–4.9; else the local one again). Both take
/// the same pixels.
fn fit_lights(
    model: &Model,
    photo: &LinearImage,
    raster: &Raster,
    normals: &[[f32; 3]],
    transfer: Option<&[Transfer]>,
    mean_albedo: Option<&LinearImage>,
) -> Result<(ShLight, ShLight), AgeError> {
    let triangles = &model.mesh.triangles;
    // The pixels of the region the model ages, as the fits sample them (not the neck, the
    // ears or the back of the head, which hair or a collar cover and a crop cuts); about
    // 20k are plenty for 27 unknowns.
    let picked = lattice_pixels(raster, &sampled_pixels(raster, &sampled_triangles(model)), 20_000);
    let albedo_at = |i: usize| albedo_at(model, mean_albedo, raster, i);
    let observed = |i: usize| photo.pixels[raster.image_index(i, photo.width)];
    let enough = |count: usize| {
        (count >= 27).then_some(()).ok_or_else(|| {
            AgeError::Fit(format!(
                "the fitted face covers only {count} pixels of the photo; too few to estimate the light"
            ))
        })
    };
    let mut samples = Vec::with_capacity(picked.len());
    for &i in &picked {
        let Some(n) = raster.interpolate(i, triangles, normals) else { continue };
        samples.push((unit_or_facing(n), albedo_at(i), observed(i)));
    }
    enough(samples.len())?;
    let local = estimate_light(&samples, 1e-3)?;
    let Some(transfer) = transfer else { return Ok((local, local)) };
    let samples: Vec<(Transfer, [f32; 3], [f32; 3])> = picked
        .iter()
        .filter_map(|&i| Some((raster.interpolate(i, triangles, transfer)?, albedo_at(i), observed(i))))
        .collect();
    enough(samples.len())?;
    Ok((local, estimate_light_prt(&samples, 1e-3)?))
}

/// The transfer at shape coefficients θ and expression β (None without PRT): MoMo-PRT for
/// the coefficients its maps take, plus the unshadowed (local) transfer change of the rest,
/// `W_i [1, θ_≤k, β_≤m] + T_local(θ, β) − T_local(θ_≤k, β_≤m)`. The maps are fitted on the
/// leading components only (the bake's hypercube), while the fit and the age direction move
/// all of them: without the local part their change of the surface would not shade at all
/// (on FG-NET, PRT shading then aged faces less than local shading did). Dark vertices keep
/// zero transfer. `normals` are the vertex normals of the whole shape (θ, β), which the
/// caller has already. A section that does not match the mesh is an error.
fn prt_transfer_at(
    model: &Model,
    coefficients: &[f32],
    expression: &[f32],
    normals: &[[f32; 3]],
) -> Result<Option<Vec<Transfer>>, AgeError> {
    let Some(prt) = &model.prt else { return Ok(None) };
    if prt.vertex_count != model.mesh.vertex_count {
        return Err(AgeError::Invalid(format!(
            "the PRT section has {} vertices, the mesh {}",
            prt.vertex_count, model.mesh.vertex_count
        )));
    }
    let mut transfer = transfer_with_expression(prt, coefficients, expression)?;
    let (ks, ke) = (prt.shape_components as usize, prt.expression_components as usize);
    if coefficients.len() > ks || expression.len() > ke {
        if normals.len() != transfer.len() {
            return Err(AgeError::Invalid(format!(
                "PRT transfer: {} vertex normals for {} vertices",
                normals.len(),
                transfer.len()
            )));
        }
        let all = local_transfer(normals);
        let mapped_shape = &coefficients[..ks.min(coefficients.len())];
        let mapped_expression = &expression[..ke.min(expression.len())];
        let mapped = local_transfer(&vertex_normals(
            &fitted_positions(model, mapped_shape, mapped_expression),
            &model.mesh.triangles,
        ));
        let mut dark = prt.dark.iter().peekable();
        for (v, ((t, a), m)) in transfer.iter_mut().zip(&all).zip(&mapped).enumerate() {
            if dark.next_if(|&&d| d as usize == v).is_some() {
                continue;
            }
            for j in 0..t.len() {
                t[j] += a[j] - m[j];
            }
        }
    }
    Ok(Some(transfer))
}

/// `new / old` shading, bounded so that a grazing normal cannot blow a pixel up.
/// `observed` is the photo's own shading there, in the units of `new` and `old` (see
/// [`Ager::shading_excess`]): a brightening takes the pixel no further than the new
/// shading would show it.
fn shading_ratio(new: f32, old: f32, dim: f32, observed: f32) -> f32 {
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

/// Per pixel of the row-major mask `inside` (`w` wide), 1 deep inside it, falling to 0 at
/// its edge over `width` pixels (city-block distance, as repeated erosion with the
/// 4-neighbour cross would give); 0 outside.
fn feather(inside: &[bool], w: usize, width: u32) -> Vec<f32> {
    let h = inside.len() / w.max(1);
    let depth = city_block_depth(inside, w, h);
    inside
        .iter()
        .zip(&depth)
        .map(|(&c, &d)| if c { (d.saturating_sub(1).min(width) as f32 + 1.0) / (width as f32 + 1.0) } else { 0.0 })
        .collect()
}

fn unit_or_facing(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > 0.0 {
        [v[0] / n, v[1] / n, v[2] / n]
    } else {
        [0.0, 0.0, 1.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example_model::{example_landmarks, example_model};
    use crate::render::{sh_basis, Camera};
    use faceage_formats::model::LinearModel;
    use faceage_formats::prt::PrtModel;

    /// Side of the example model's vertex grid and its extent (cm).
    const GRID: usize = 41;
    const WIDTH: f32 = 16.0;
    const HEIGHT: f32 = 20.0;

    /// A naso-labial-like groove along y at x = 3.6 cm: profile in [0, 1].
    fn groove(x: f32, y: f32) -> f32 {
        (-(x - 3.6).powi(2) / 2.0).exp() * (-((y + 2.0) / 3.5).powi(4)).exp()
    }

    /// The example model with a groove in the mean that deepens with age (component 1:
    /// +1σ = +20 years = 0.8 cm deeper).
    fn groove_model() -> Model {
        let mut model = example_model();
        let dim = model.shape.dim as usize;
        let mut mode = vec![0.0f32; dim];
        for v in 0..dim / 3 {
            let (x, y) = (model.shape.mean[3 * v], model.shape.mean[3 * v + 1]);
            model.shape.mean[3 * v + 2] -= 1.0 * groove(x, y);
            mode[3 * v + 2] = -groove(x, y);
        }
        let norm = mode.iter().map(|a| a * a).sum::<f32>().sqrt();
        model.shape.components[dim..2 * dim].iter_mut().zip(&mode).for_each(|(c, m)| *c = m / norm);
        model.shape.std_dev[1] = 0.8 * norm;
        model
    }

    /// Ray-marched visibility of a height field given as the model's vertex grid:
    /// per vertex, the Lambertian SH transfer with self-shadowing (same estimator as the
    /// builder's bake: open transfer minus the blocked cosine-weighted rays).
    fn heightfield_transfer(p: &[[f32; 3]], normals: &[[f32; 3]]) -> Vec<Transfer> {
        let height = |x: f32, y: f32| -> Option<f32> {
            let c = (x / WIDTH + 0.5) * (GRID - 1) as f32;
            let r = (0.5 - y / HEIGHT) * (GRID - 1) as f32;
            if !(0.0..(GRID - 1) as f32).contains(&c) || !(0.0..(GRID - 1) as f32).contains(&r) {
                return None;
            }
            let (c0, r0) = (c.floor() as usize, r.floor() as usize);
            let (fc, fr) = (c - c0 as f32, r - r0 as f32);
            let z = |rr: usize, cc: usize| p[rr * GRID + cc][2];
            Some(
                (1.0 - fr) * ((1.0 - fc) * z(r0, c0) + fc * z(r0, c0 + 1))
                    + fr * ((1.0 - fc) * z(r0 + 1, c0) + fc * z(r0 + 1, c0 + 1)),
            )
        };
        let z_max = p.iter().map(|q| q[2]).fold(f32::MIN, f32::max);
        let side = 12;
        let open = local_transfer(normals);
        p.iter()
            .zip(normals)
            .zip(open)
            .map(|((&o, &n), mut t)| {
                let helper = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
                let ta = normalize3(cross3(helper, n));
                let tb = cross3(n, ta);
                for a in 0..side {
                    for b in 0..side {
                        let u1 = (a as f32 + 0.5) / side as f32;
                        let phi = std::f32::consts::TAU * (b as f32 + 0.5) / side as f32;
                        let (r, z) = (u1.sqrt(), (1.0 - u1).sqrt());
                        let l = [r * phi.cos(), r * phi.sin(), z];
                        let d: [f32; 3] = std::array::from_fn(|k| l[0] * ta[k] + l[1] * tb[k] + l[2] * n[k]);
                        let mut s = 0.1f32;
                        let blocked = loop {
                            let q: [f32; 3] = std::array::from_fn(|k| o[k] + s * d[k]);
                            if q[2] > z_max {
                                break false;
                            }
                            match height(q[0], q[1]) {
                                None => break false,
                                Some(h) if q[2] < h - 1e-3 => break true,
                                _ => {}
                            }
                            s += 0.1;
                        };
                        if blocked {
                            let y = sh_basis(d);
                            for j in 0..9 {
                                t[j] -= y[j] / (side * side) as f32;
                            }
                        }
                    }
                }
                t
            })
            .collect()
    }

    fn cross3(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    }
    fn normalize3(a: [f32; 3]) -> [f32; 3] {
        unit_or_facing(a)
    }

    /// MoMo-PRT maps from the four corners of the ±2σ square (an orthogonal design, so
    /// the least-squares maps are means and first moments).
    fn prt_section(model: &Model) -> PrtModel {
        let nv = model.mesh.vertex_count as usize;
        let mut maps = vec![0.0f32; nv * 27];
        for theta in [[-2.0f32, -2.0], [-2.0, 2.0], [2.0, -2.0], [2.0, 2.0]] {
            let p = positions(&instance(&model.shape, &theta));
            let t = heightfield_transfer(&p, &vertex_normals(&p, &model.mesh.triangles));
            for v in 0..nv {
                for j in 0..9 {
                    let w = &mut maps[v * 27 + j * 3..v * 27 + j * 3 + 3];
                    w[0] += t[v][j] / 4.0;
                    w[1] += t[v][j] * theta[0] / 16.0;
                    w[2] += t[v][j] * theta[1] / 16.0;
                }
            }
        }
        let quantised = faceage_formats::prt::quantise_maps(&maps, 3).unwrap();
        PrtModel {
            bands: 3,
            vertex_count: nv as u32,
            shape_components: 2,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 144,
            training_shapes: 4,
            extent_sigma: 2.0,
            seed: 0,
            dark: Vec::new(),
            maps: quantised,
        }
    }

    #[test]
    fn components_the_prt_maps_do_not_take_still_shade_through_their_normals() {
        // Maps that take no coefficient: the constant is the mean face's local transfer.
        let mut model = example_model();
        let nv = model.mesh.vertex_count as usize;
        let mean_transfer = local_transfer(&vertex_normals(&positions(&model.shape.mean), &model.mesh.triangles));
        let constants: Vec<f32> = mean_transfer[1..].iter().flatten().copied().collect();
        let maps = faceage_formats::prt::quantise_maps(&constants, 1).unwrap();
        model.prt = Some(PrtModel {
            bands: 3,
            vertex_count: nv as u32,
            shape_components: 0,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 1,
            training_shapes: 1,
            extent_sigma: 2.0,
            seed: 0,
            dark: vec![0],
            maps,
        });
        // The age component (the second) sags the lower face: the transfer follows the
        // sagged normals exactly as the local model does.
        let sagged = [0.0, 1.5];
        let sagged_normals = vertex_normals(&fitted_positions(&model, &sagged, &[]), &model.mesh.triangles);
        let transfer = prt_transfer_at(&model, &sagged, &[], &sagged_normals).unwrap().unwrap();
        let expected = local_transfer(&sagged_normals);
        // Normals that do not cover the mesh cannot carry the unmapped components' change.
        assert!(prt_transfer_at(&model, &sagged, &[], &sagged_normals[1..]).is_err());
        let mut moved = 0.0f32;
        for v in 1..nv {
            for j in 0..9 {
                assert!((transfer[v][j] - expected[v][j]).abs() < 1e-4, "vertex {v} coefficient {j}");
                moved = moved.max((expected[v][j] - mean_transfer[v][j]).abs());
            }
        }
        assert!(moved > 1e-3, "the sag changes the shading (10 × the tolerance): {moved}");
        assert_eq!(transfer[0], [0.0; 9], "a dark vertex stays dark");
    }

    /// Mean `after / before` brightness (green) along the groove's bottom (x = 3.6, y in
    /// [−4, 0]) of the mean shape `mean` seen by `camera` (`raster` its raster).
    fn groove_bottom_gain(
        mean: &[[f32; 3]],
        camera: &Camera,
        raster: &Raster,
        before: &LinearImage,
        after: &LinearImage,
    ) -> f32 {
        let (mut sum, mut count) = (0.0, 0);
        for &q in mean {
            if (q[0] - 3.6).abs() < 0.1 && (-4.0..=0.0).contains(&q[1]) {
                let s = camera.project(q);
                let i = raster.index(s[0] as u32, s[1] as u32);
                sum += after.pixels[i][1] / before.pixels[i][1];
                count += 1;
            }
        }
        assert!(count >= 5, "{count} groove pixels");
        sum / count as f32
    }

    #[test]
    fn with_prt_a_deepening_groove_darkens_more_than_with_local_shading() {
        let local_model = groove_model();
        let mut prt_model = local_model.clone();
        prt_model.prt = Some(prt_section(&local_model));
        let size = 256;
        // The photo: albedo 0.5 under ambient light, self-shadowed (the PRT at the mean).
        let camera = Camera::frontal(60.0, 2.0 * size as f32, size, size);
        let mean = positions(&local_model.shape.mean);
        let raster = rasterize(&camera.project_all(&mean), &local_model.mesh.triangles, size, size, true);
        let t0 = prt_transfer_at(&prt_model, &[], &[], &[]).unwrap().unwrap();
        let s0 = shade_prt(&t0, &ShLight::ambient([1.0; 3]));
        let pixels = (0..raster.triangle.len())
            .map(|i| raster.interpolate(i, &local_model.mesh.triangles, &s0).map_or([0.2; 3], |s| s.map(|v| 0.5 * v)))
            .collect();
        let photo = LinearImage { width: size, height: size, pixels };
        let landmarks = example_landmarks(&local_model, size);
        let options = AgeOptions { colour: false, ..AgeOptions::default() };

        let darkening = |model: &Model| -> f32 {
            let ager = Ager::new(model, photo.clone(), &landmarks, 40.0, options.clone()).unwrap();
            assert_eq!(ager.self_shadowing(), model.prt.is_some());
            let aged = ager.age_to(80.0).unwrap();
            groove_bottom_gain(&mean, &camera, &raster, &photo, &aged.image)
        };
        let with_prt = darkening(&prt_model);
        let local = darkening(&local_model);
        eprintln!("groove bottom brightness ×{with_prt:.3} with PRT, ×{local:.3} local");
        // Under ambient light the local model sees the bottom's normal unchanged.
        assert!((local - 1.0).abs() < 0.03, "local {local}");
        assert!(with_prt < local - 0.05, "PRT {with_prt} vs local {local}");
    }

    #[test]
    fn a_shallower_groove_brightens_only_a_photo_that_shows_its_shadow() {
        let mut model = groove_model();
        model.prt = Some(prt_section(&model));
        let size = 256;
        let camera = Camera::frontal(60.0, 2.0 * size as f32, size, size);
        let mean = positions(&model.shape.mean);
        let raster = rasterize(&camera.project_all(&mean), &model.mesh.triangles, size, size, true);
        let t0 = prt_transfer_at(&model, &[], &[], &[]).unwrap().unwrap();
        let s0 = shade_prt(&t0, &ShLight::ambient([1.0; 3]));
        // Albedo 0.5 under ambient light: self-shadowed like the model's mean, or as if the
        // groove cast no shadow (every pixel at the shading of the open face round it).
        let open = s0.iter().map(|s| s[1]).fold(0.0f32, f32::max);
        let photo = |shadowed: bool| {
            let pixels = (0..raster.triangle.len())
                .map(|i| match raster.interpolate(i, &model.mesh.triangles, &s0) {
                    Some(s) if shadowed => s.map(|v| 0.5 * v),
                    Some(_) => [0.5 * open; 3],
                    None => [0.2; 3],
                })
                .collect();
            LinearImage { width: size, height: size, pixels }
        };
        let landmarks = example_landmarks(&model, size);
        let options = AgeOptions { colour: false, ..AgeOptions::default() };
        let brightening = |photo: LinearImage| -> f32 {
            let ager = Ager::new(&model, photo.clone(), &landmarks, 60.0, options.clone()).unwrap();
            let younger = ager.age_to(20.0).unwrap();
            groove_bottom_gain(&mean, &camera, &raster, &photo, &younger.image)
        };
        let shadowed = brightening(photo(true));
        let unshadowed = brightening(photo(false));
        eprintln!("groove bottom brightness ×{shadowed:.3} (shadow shown), ×{unshadowed:.3} (none shown)");
        assert!(shadowed > 1.05, "the shallower groove's shadow lifts: ×{shadowed}");
        assert!(unshadowed < 1.0 + 0.25 * (shadowed - 1.0), "no shadow shown, yet lifted ×{unshadowed}");
    }

    #[test]
    fn an_affine_field_is_enlarged_exactly() {
        // 33 × 25 pixels on cells of 4: 9 × 7 points, 4 pixels apart.
        let (gw, gh, grid) = (9u32, 7u32, 4usize);
        assert_eq!((grid_points(33, grid), grid_points(25, grid)), ((gw, 4.0), (gh, 4.0)));
        assert_eq!(grid_points(34, grid), (10, 33.0 / 9.0));
        let mut field = DisplacementField::zeros(gw, gh);
        for y in 0..gh as usize {
            for x in 0..gw as usize {
                field.dx[y * gw as usize + x] = 0.5 * x as f32 - 0.25 * y as f32;
                field.dy[y * gw as usize + x] = 2.0 + 0.1 * y as f32;
            }
        }
        let (w, h) = (33u32, 25u32);
        let field = WindowedField { window: PixelWindow::whole(gw as usize, gh as usize), field };
        let out = PhotoField::new(&field, grid, w, h).unwrap();
        assert_eq!(out.pixels, PixelWindow::whole(w as usize, h as usize));
        // At every pixel and between pixels.
        for y in 0..2 * h as usize - 1 {
            for x in 0..2 * w as usize - 1 {
                let (x, y) = (0.5 * x as f32, 0.5 * y as f32);
                let (gx, gy) = (x / 4.0, y / 4.0);
                let d = out.at(x, y);
                assert!(
                    (d[0] - (0.5 * gx - 0.25 * gy)).abs() < 1e-5 && (d[1] - (2.0 + 0.1 * gy)).abs() < 1e-5,
                    "({x}, {y})"
                );
            }
        }
        assert_eq!((warp_grid_step(0.5), warp_grid_step(1.9), warp_grid_step(2.0), warp_grid_step(8.3)), (1, 1, 2, 8));
    }

    #[test]
    fn a_large_photos_warp_on_the_grid_matches_the_warp_at_every_pixel() {
        // A photo whose red and green are its pixel coordinates: after a warp alone, each
        // pixel's red and green say where in the photo it was taken from.
        let model = example_model();
        // The example face photographed with a long lens, its landmarks spread 2–3 times
        // the tuned size.
        let size = 2000u32;
        let camera = Camera::frontal(60.0, 2.5 * size as f32, size, size);
        let mean = positions(&model.shape.mean);
        let landmarks: Vec<[f32; 2]> = model
            .mesh
            .landmarks
            .iter()
            .map(|&v| {
                let p = camera.project(mean[v as usize]);
                [p[0], p[1]]
            })
            .collect();
        let grid = warp_grid_step(pixel_scale(&landmarks));
        assert!(grid >= 2, "grid {grid}");
        let scale = size as f32;
        let pixels = (0..size * size).map(|i| [(i % size) as f32 / scale, (i / size) as f32 / scale, 0.5]).collect();
        let photo = LinearImage { width: size, height: size, pixels };
        let options = AgeOptions {
            shading: false,
            colour: false,
            details: DetailMode::Off,
            spots: false,
            ..AgeOptions::default()
        };
        let mut ager = Ager::new(&model, photo.clone(), &landmarks, 40.0, options).unwrap();
        assert_eq!(ager.warp_grid, grid);
        let on_grid = ager.age_to(75.0).unwrap();
        ager.set_warp_grid(1);
        let every_pixel = ager.age_to(75.0).unwrap();
        let mut largest_move = 0.0f32;
        let mut differences: Vec<f32> = Vec::with_capacity(photo.pixels.len());
        for (i, (a, b)) in on_grid.image.pixels.iter().zip(&every_pixel.image.pixels).enumerate() {
            let source = photo.pixels[i];
            largest_move = largest_move.max((b[0] - source[0]).abs().max((b[1] - source[1]).abs()) * scale);
            differences.push((a[0] - b[0]).abs().max((a[1] - b[1]).abs()) * scale);
        }
        differences.sort_by(f32::total_cmp);
        let (p99, largest) = (differences[differences.len() * 99 / 100], differences[differences.len() - 1]);
        eprintln!(
            "grid {grid}: largest move {largest_move:.2} px; difference p99 {p99:.3} px, largest {largest:.3} px"
        );
        assert!(largest_move > 20.0, "the face moved {largest_move} px");
        // Where the rendered face ends, the Laplace fill starts up to half a cell elsewhere:
        // there (below the sagging chin) the two differ by up to a cell, elsewhere by little.
        assert!(p99 < 0.3, "p99 {p99} px");
        assert!(largest < 1.5 * grid as f32, "{largest} px");
        assert!(on_grid.stats.laplace.seconds < every_pixel.stats.laplace.seconds);
    }

    /// A rendered sag (a disc of 20 px radius moving down 3 px, more at its bottom) at
    /// `centre` of a `w × h` photo.
    fn sagging_disc(w: u32, h: u32, centre: (f32, f32)) -> (DisplacementField, Vec<bool>) {
        let mut field = DisplacementField::zeros(w, h);
        let mut known = vec![false; (w * h) as usize];
        for (i, known) in known.iter_mut().enumerate() {
            let (x, y) = ((i % w as usize) as f32 - centre.0, (i / w as usize) as f32 - centre.1);
            if x.hypot(y) <= 20.0 {
                (field.dx[i], field.dy[i], *known) = (0.02 * x, 3.0 + 0.05 * y, true);
            }
        }
        (field, known)
    }

    #[test]
    fn the_warp_field_does_not_depend_on_the_photo_beyond_the_solve_window() {
        let options = AgeOptions::default();
        // The disc's box is 41 px, so the solve window reaches 40 px beyond it: within both
        // photos, the second showing 30 px more on the left and 20 px more above.
        let (small, (dx, dy)) = ((240u32, 200u32), (30usize, 20usize));
        let large = (400u32, 300u32);
        let (field_s, known_s) = sagging_disc(small.0, small.1, (100.0, 80.0));
        let (field_l, known_l) = sagging_disc(large.0, large.1, (100.0 + dx as f32, 80.0 + dy as f32));
        let (warp_s, _) = banded_extension(field_s.clone(), known_s.clone(), &options).unwrap();
        let (warp_l, _) = banded_extension(field_l.clone(), known_l.clone(), &options).unwrap();
        assert_eq!(
            warp_l.window,
            PixelWindow { x0: warp_s.window.x0 + dx, y0: warp_s.window.y0 + dy, ..warp_s.window }
        );
        let bits = |f: &WindowedField| (f.field.dx.iter().chain(&f.field.dy)).map(|v| v.to_bits()).collect::<Vec<_>>();
        assert!(bits(&warp_s) == bits(&warp_l), "the solve windows' fields differ");
        let moved = warp_s.field.dy.iter().filter(|&&v| v != 0.0).count();
        assert!(moved > 4000, "{moved} moved");
        // Solved on each whole photo, the band's field differs: the nearer border holds it
        // nearer zero.
        let whole = AgeOptions { warp_solve_margin: f32::INFINITY, ..AgeOptions::default() };
        let (whole_s, _) = banded_extension(field_s.clone(), known_s.clone(), &whole).unwrap();
        let (whole_l, _) = banded_extension(field_l, known_l, &whole).unwrap();
        let mut largest = 0.0f32;
        for y in 0..small.1 as usize {
            for x in 0..small.0 as usize {
                largest = largest.max((whole_s.get(x, y)[1] - whole_l.get(x + dx, y + dy)[1]).abs());
            }
        }
        assert!(largest > 0.05, "the whole photos' solves differ by {largest} px only");
        // The rendered pixels keep their motion, the band ends inside the window.
        let centre = 80 * small.0 as usize + 100;
        assert_eq!(warp_s.get(100, 80)[1], field_s.dy[centre]);
        assert_eq!(warp_s.get(100 + 20 + 20, 80), [0.0; 2], "beyond the band (0.45 × 40 px)");
    }

    /// `field` pasted into a zero field of the whole `w × h` grid.
    fn pasted(field: &WindowedField, w: u32, h: u32) -> WindowedField {
        let mut whole = DisplacementField::zeros(w, h);
        field.window.paste_values(&field.field.dx, &mut whole.dx, w as usize);
        field.window.paste_values(&field.field.dy, &mut whole.dy, w as usize);
        WindowedField { window: PixelWindow::whole(w as usize, h as usize), field: whole }
    }

    #[test]
    fn an_empty_field_moves_nothing() {
        let field =
            WindowedField { window: PixelWindow { x0: 4, y0: 2, w: 0, h: 0 }, field: DisplacementField::zeros(0, 0) };
        for grid in [1, 3] {
            let photo_field = PhotoField::new(&field, grid, 30, 20).unwrap();
            assert_eq!(photo_field.at(5.0, 3.0), [0.0; 2]);
            let photo = LinearImage::filled(30, 20, [0.25, 0.5, 0.75]);
            assert_eq!(photo_field.warp(&photo), photo);
        }
    }

    #[test]
    fn the_warp_of_the_solve_window_is_the_warp_of_the_whole_field() {
        let (gw, gh) = (240u32, 200u32);
        let (field, known) = sagging_disc(gw, gh, (100.0, 80.0));
        let (windowed, _) = banded_extension(field, known, &AgeOptions::default()).unwrap();
        assert!(windowed.window.len() < (gw * gh) as usize / 2, "{:?}", windowed.window);
        let whole = pasted(&windowed, gw, gh);
        // As the grid of a photo 3 times larger, and at every pixel.
        for (grid, (w, h)) in [(3usize, (3 * gw - 2, 3 * gh - 2)), (1, (gw, gh))] {
            let (part, all) =
                (PhotoField::new(&windowed, grid, w, h).unwrap(), PhotoField::new(&whole, grid, w, h).unwrap());
            let photo = LinearImage {
                width: w,
                height: h,
                pixels: (0..w * h)
                    .map(|i| [(i % w) as f32 / w as f32, (i / w) as f32 / h as f32, (i % 7) as f32 / 7.0])
                    .collect(),
            };
            let warped = part.warp(&photo);
            let bits = |image: &LinearImage| image.pixels.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(bits(&warped) == bits(&all.warp(&photo)), "grid {grid}: the windowed warp differs");
            let changed = warped.pixels.iter().zip(&photo.pixels).filter(|(a, b)| a != b).count();
            assert!(changed > 3000 * grid * grid, "grid {grid}: {changed} pixels moved");
            for (x, y) in [(0.0, 0.0), (w as f32 / 3.0 + 0.3, h as f32 / 2.0 - 0.6), ((w - 1) as f32, (h - 1) as f32)] {
                assert_eq!(part.at(x, y), all.at(x, y), "grid {grid}: ({x}, {y})");
            }
            // The field enlarged to every pixel and the whole photo warped by it: the same
            // bits on a grid of one pixel; on a coarser grid the fixed-point steps read the
            // grid's field between pixels where the enlarged field is bilinear between its
            // pixels' values, which differs by rounding only.
            let mut enlarged = DisplacementField::zeros(w, h);
            for (i, (dx, dy)) in enlarged.dx.iter_mut().zip(enlarged.dy.iter_mut()).enumerate() {
                [*dx, *dy] = all.at((i % w as usize) as f32, (i / w as usize) as f32);
            }
            let reference = crate::warp::warp_image(&photo, &enlarged).unwrap();
            let largest =
                warped.pixels.iter().flatten().zip(reference.pixels.iter().flatten()).map(|(a, b)| (a - b).abs());
            let largest = largest.fold(0.0f32, f32::max);
            if grid == 1 {
                assert!(bits(&warped) == bits(&reference), "grid 1: differs from the warp of the pasted field");
            } else {
                assert!(largest < 2e-3, "grid {grid}: {largest} from the warp of the enlarged field");
            }
        }
    }

    #[test]
    fn a_jump_in_the_rendered_motion_is_released_and_a_smooth_stretch_is_not() {
        // 100 × 100 known pixels; the lower half moves down 4 px (a chin in front of a neck
        // that stays), the upper half by a smooth 0…1 px ramp.
        let (w, h) = (100u32, 100u32);
        let mut field = DisplacementField::zeros(w, h);
        for y in 0..h as usize {
            for x in 0..w as usize {
                field.dy[y * w as usize + x] = if y >= 50 { 4.0 } else { y as f32 / 50.0 };
            }
        }
        let mut known = vec![true; (w * h) as usize];
        let released = release_folds(&field, &mut known, (1.0, 1.0));
        // Radius 3 % of 99 px → 3 px either side of the jump, all across.
        let at = |x: usize, y: usize| known[y * w as usize + x];
        assert!(released >= 6 * w as usize, "released {released}");
        for x in [0, 50, 99] {
            assert!(!at(x, 49) && !at(x, 50) && !at(x, 47) && !at(x, 52), "column {x}: the jump is kept");
            assert!(at(x, 40) && at(x, 60) && at(x, 10), "column {x}: smooth motion was released");
        }
        let mut smooth = DisplacementField::zeros(w, h);
        smooth.dy.iter_mut().enumerate().for_each(|(i, d)| *d = (i / w as usize) as f32 * 0.3);
        let mut all = vec![true; (w * h) as usize];
        assert_eq!(release_folds(&smooth, &mut all, (1.0, 1.0)), 0);
        // On a grid whose rows lie 4.2 px apart and columns 3 px, the 0.3 px steps per row
        // are 1.26 px per grid row: below 0.5 px per pixel of spacing, kept; with a row
        // spacing of 2 px (1 px allowed) they jump.
        let mut coarse = DisplacementField::zeros(w, h);
        coarse.dy.iter_mut().enumerate().for_each(|(i, d)| *d = (i / w as usize) as f32 * 1.26);
        let mut all = vec![true; (w * h) as usize];
        assert_eq!(release_folds(&coarse, &mut all, (3.0, 4.2)), 0);
        let mut all = vec![true; (w * h) as usize];
        assert!(release_folds(&coarse, &mut all, (4.2, 2.0)) > 0, "the row spacing sets the rows' threshold");
    }

    #[test]
    fn hidden_thin_meshes_leave_the_skin_behind_them_to_the_change() {
        // A skin quad at depth 10 and, in front of it, a small lash card (vertices 4–6).
        let screen = vec![
            [0.0, 0.0, 10.0],
            [40.0, 0.0, 10.0],
            [40.0, 40.0, 10.0],
            [0.0, 40.0, 10.0],
            [10.0, 10.0, 5.0],
            [30.0, 10.0, 5.0],
            [20.0, 30.0, 5.0],
        ];
        let triangles = vec![[0, 2, 1], [0, 3, 2], [4, 6, 5]];
        let at_centre = |screen: &[[f32; 3]]| {
            let raster = rasterize(screen, &triangles, 40, 40, false);
            raster.triangle[18 * 40 + 20]
        };
        assert_eq!(at_centre(&screen), 2, "the card covers the skin");
        let shown = at_centre(&without(&screen, &[4, 5, 6]));
        assert!(shown == 0 || shown == 1, "the skin behind the hidden card: triangle {shown}");
    }

    /// The example face, frontal, on a patterned `w` × `h` photo, and its landmarks.
    fn patterned_example_photo(model: &Model, w: u32, h: u32) -> (LinearImage, Vec<[f32; 2]>) {
        let camera = Camera::frontal(60.0, 400.0, w, h);
        let mean = positions(&model.shape.mean);
        let landmarks: Vec<[f32; 2]> =
            model.mesh.landmarks.iter().map(|&v| camera.project(mean[v as usize])).map(|p| [p[0], p[1]]).collect();
        let pixels = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                [0.3 + 0.02 * ((7 * x + 3 * y) % 11) as f32, 0.2 + 0.01 * ((x * y) % 13) as f32, 0.15]
            })
            .collect();
        (LinearImage { width: w, height: h, pixels }, landmarks)
    }

    #[test]
    fn each_cue_moves_as_far_as_its_scale_says() {
        let model = example_model();
        let (photo, landmarks) = patterned_example_photo(&model, 320, 320);
        let aged = |scales: CueScales, colour: bool| {
            let options = AgeOptions { cue_scales: scales, colour, ..AgeOptions::default() };
            Ager::new(&model, photo.clone(), &landmarks, 40.0, options).unwrap().age_to(70.0).unwrap()
        };
        let scaled = |shape: f32, colour: f32| CueScales { shape, colour, ..CueScales::default() };
        let one = aged(CueScales::default(), true);
        let twice = aged(scaled(2.0, 1.0), true);
        let ratio = twice.stats.max_displacement_px / one.stats.max_displacement_px;
        assert!(one.stats.max_displacement_px > 1.0 && (ratio - 2.0).abs() < 0.1, "the warp grew {ratio} times");
        // No shape step: no warp, and no shading change, which only the shape moves.
        let no_shape = aged(scaled(0.0, 1.0), false);
        assert_eq!(no_shape.stats.max_displacement_px, 0.0);
        let largest_change = no_shape.image.largest_difference(&photo);
        assert!(largest_change < 1e-5, "a change of {largest_change} without the shape's and the colour's");
        // (The example model has no texture model; the colour's scale is tested end to end.)
        for bad in [-0.5, f32::NAN, MAX_CUE_SCALE + 1.0] {
            let options = AgeOptions { cue_scales: scaled(1.0, bad), ..AgeOptions::default() };
            let refused = Ager::new(&model, photo.clone(), &landmarks, 40.0, options);
            assert!(matches!(refused, Err(AgeError::Invalid(m)) if m.contains("colour cue's scale")));
        }
    }

    #[test]
    fn the_change_on_the_faces_window_is_the_change_on_the_whole_photo() {
        // The example face small in a wide photo with a pattern, so that every stage's
        // change differs from pixel to pixel.
        let model = example_model();
        let (photo, landmarks) = patterned_example_photo(&model, 1000, 700);
        // A wide change smoothing takes the reduced low-pass, whose blocks start at the
        // edge of what it blurs: the window must hold all of that (and the observed
        // shading's blur reaches twice as far).
        let options = AgeOptions { change_smoothing_px: 20.0, ..AgeOptions::default() };
        let mut ager = Ager::new(&model, photo.clone(), &landmarks, 40.0, options).unwrap();
        assert!(ager.options.change_smoothing_px >= DIRECT_SIGMA, "{}", ager.options.change_smoothing_px);
        let window = ager.change_window(&ager.screen, &landmarks);
        assert!(window.len() * 4 < photo.pixels.len(), "the face's window {window:?} is most of the photo");
        for age in [15.0, 80.0] {
            let on_window = ager.age_to(age).unwrap();
            ager.change_on_whole_photo = true;
            let on_photo = ager.age_to(age).unwrap();
            ager.change_on_whole_photo = false;
            let bits = |image: &LinearImage| image.pixels.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert!(bits(&on_window.image) == bits(&on_photo.image), "age {age}: the window changed the result");
            let changed = on_window.image.pixels.iter().zip(&photo.pixels).filter(|(a, b)| a != b).count();
            assert!(changed > 5000, "age {age}: {changed} pixels changed");
        }
    }

    #[test]
    fn the_warp_grids_samples_hold_every_face_point_of_the_raster() {
        let model = example_model();
        let (w, h) = (700u32, 500u32);
        let screen = Camera::frontal(60.0, 400.0, w, h).project_all(&positions(&model.shape.mean));
        let triangles = &model.mesh.triangles;
        let face = face_indicator(&model);
        let raster = rasterize(&screen, triangles, w, h, true);
        let drawn = rasterize_drawn(&screen, triangles, w, h, true);
        assert!(drawn.triangle.len() * 2 < raster.triangle.len(), "the drawn box is most of the photo");
        for grid in [1usize, 3] {
            let samples = warp_grid_samples(&raster, (w, h), grid, &screen, face_triangles(triangles, &face));
            // From the raster of the drawn box only, the same points.
            let from_drawn = warp_grid_samples(&drawn, (w, h), grid, &screen, face_triangles(triangles, &face));
            assert_eq!((from_drawn.x0, from_drawn.y0, from_drawn.width), (samples.x0, samples.y0, samples.width));
            assert!(from_drawn.triangle == samples.triangle && from_drawn.depth == samples.depth, "grid {grid}");
            let ((gw, sx), (gh, sy)) = (grid_points(w, grid), grid_points(h, grid));
            assert!(samples.triangle.len() * 4 < (gw * gh) as usize, "grid {grid}: the samples are most of the grid");
            let mut on_face = 0;
            for (gx, gy) in (0..gh).flat_map(|gy| (0..gw).map(move |gx| (gx, gy))) {
                let i = raster.index((gx as f32 * sx).round() as u32, (gy as f32 * sy).round() as u32);
                let face_pixel = raster.interpolate(i, triangles, &face).is_some_and(|[f]| f >= 0.5);
                match samples.pixel_index(gx, gy) {
                    Some(j) => {
                        assert_eq!(samples.triangle[j], raster.triangle[i], "grid {grid}: ({gx}, {gy})");
                        assert_eq!(samples.bary[j].map(f32::to_bits), raster.bary[i].map(f32::to_bits));
                        on_face += face_pixel as usize;
                    }
                    None => assert!(!face_pixel, "grid {grid}: the face point ({gx}, {gy}) was left out"),
                }
            }
            assert!(on_face > 500 / grid, "grid {grid}: {on_face} face points");
        }
    }

    #[test]
    fn the_change_fades_where_the_face_passes_in_front_of_the_neck() {
        // The face quad (face indicator 1, vertices 0–3, y 0…20) in front of a neck quad
        // (indicator 0, vertices 4–7, y 10…40): the face's lower edge at y = 20 lies on
        // covered pixels, where the indicator jumps.
        let screen = vec![
            [0.0, 0.0, 5.0],
            [40.0, 0.0, 5.0],
            [40.0, 20.0, 5.0],
            [0.0, 20.0, 5.0],
            [0.0, 10.0, 10.0],
            [40.0, 10.0, 10.0],
            [40.0, 40.0, 10.0],
            [0.0, 40.0, 10.0],
        ];
        let triangles = vec![[0, 2, 1], [0, 3, 2], [4, 6, 5], [4, 7, 6]];
        let face = [[1.0f32]; 4].into_iter().chain([[0.0]; 4]).collect::<Vec<_>>();
        let raster = rasterize(&screen, &triangles, 40, 40, false);
        assert!(raster.covered(21 * 40 + 20), "the neck is rendered below the face");
        let weight = change_weight(&raster, &triangles, None, &face, 6);
        let at = |x: usize, y: usize| weight[y * 40 + x];
        assert!(at(20, 19) < 0.3, "the face's last row before the neck: {}", at(20, 19));
        assert!(at(20, 16) > at(20, 19) && at(20, 16) < 1.0, "{} then {}", at(20, 16), at(20, 19));
        assert!(at(20, 8) > 0.999, "deep inside the face: {}", at(20, 8));
        assert_eq!(at(20, 30), 0.0, "on the neck");
    }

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

    #[test]
    fn masked_blur_on_the_face_rectangle_equals_the_whole_image_blur() {
        // A weight patch away from the borders, and values everywhere: the blur computed
        // on the patch's rectangle must equal G*(w·v) / G*w computed over the whole image.
        let (w, h, sigma) = (60usize, 40usize, 2.5f32);
        let weight: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if (20..35).contains(&x) && (12..30).contains(&y) {
                    0.5 + 0.5 * ((x * 7 + y * 3) % 5) as f32 / 4.0
                } else {
                    0.0
                }
            })
            .collect();
        let values: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32 / 10.0).collect();
        let mut blurred = values.clone();
        let blur = MaskedBlur::new(&weight, w, h, sigma);
        blur.apply(&mut blurred);
        let radius = (3.0 * sigma).ceil() as i64;
        let g = |d: i64| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp();
        let norm = blur.norm_full();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let (mut num, mut den) = (0.0f32, 0.0f32);
                for dy in -radius..=radius {
                    for dx in -radius..=radius {
                        let (xx, yy) = (x + dx, y + dy);
                        if xx >= 0 && yy >= 0 && xx < w as i64 && yy < h as i64 {
                            let j = yy as usize * w + xx as usize;
                            num += g(dx) * g(dy) * weight[j] * values[j];
                            den += g(dx) * g(dy) * weight[j];
                        }
                    }
                }
                let i = y as usize * w + x as usize;
                assert!((norm[i] - den).abs() < 1e-4, "norm at ({x}, {y}): {} vs {den}", norm[i]);
                let expected = if weight[i] > 0.0 { num / den } else { values[i] };
                assert!((blurred[i] - expected).abs() < 1e-4, "at ({x}, {y}): {} vs {expected}", blurred[i]);
            }
        }
    }

    #[test]
    fn a_wide_masked_blur_on_the_reduced_copy_follows_the_direct_one() {
        // σ of a 12-megapixel face's change smoothing: the reduced low-pass, which must
        // stay a weighted mean of the values and near the direct G*(w·v) / G*w.
        let (w, h, sigma) = (220usize, 170usize, 9.0f32);
        assert!(sigma >= DIRECT_SIGMA);
        let inside = |x: usize, y: usize| (60..160).contains(&x) && (40..130).contains(&y);
        let weight: Vec<f32> = (0..w * h)
            .map(|i| if inside(i % w, i / w) { 0.4 + 0.6 * ((i / w) as f32 / h as f32) } else { 0.0 })
            .collect();
        let values: Vec<f32> = (0..w * h)
            .map(|i| 1.0 + 0.3 * ((i % w) as f32 / 17.0).sin() + 0.1 * ((i * 37) % 11) as f32 / 10.0)
            .collect();
        let mut blurred = values.clone();
        MaskedBlur::new(&weight, w, h, sigma).apply(&mut blurred);
        let weighted: Vec<f32> = values.iter().zip(&weight).map(|(v, g)| v * g).collect();
        let (num, den) = (gaussian_blur(&weighted, w, h, sigma), gaussian_blur(&weight, w, h, sigma));
        let (lo, hi) = values.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let mut worst = 0.0f32;
        for i in (0..w * h).filter(|&i| weight[i] > 0.0) {
            assert!(blurred[i] >= lo - 1e-4 && blurred[i] <= hi + 1e-4, "outside the values' range at {i}");
            worst = worst.max((blurred[i] - num[i] / den[i]).abs());
        }
        assert!(worst < 0.01, "largest departure from the direct blur {worst}");
        // Outside the weight the values are left alone.
        assert_eq!(blurred[0], values[0]);
    }

    #[test]
    fn feather_is_zero_in_a_hole_and_rises_to_one_away_from_every_edge() {
        let (w, h, r) = (100usize, 80usize, 6u32);
        // The face: x 10..90, y 10..70, with a mouth hole at x 40..60, y 50..56.
        let hole = |x: usize, y: usize| (40..60).contains(&x) && (50..56).contains(&y);
        let face = |x: usize, y: usize| (10..90).contains(&x) && (10..70).contains(&y);
        let mask: Vec<bool> = (0..w * h).map(|i| face(i % w, i / w) && !hole(i % w, i / w)).collect();
        let weight = feather(&mask, w, r);
        let at = |x: usize, y: usize| weight[y * w + x];
        assert_eq!(at(50, 52), 0.0, "in the hole");
        assert_eq!(at(5, 5), 0.0, "outside the face");
        assert_eq!(at(50, 30), 1.0, "far from every edge");
        // Upwards from the hole's edge: rising, 1 from `r` pixels away on.
        let column: Vec<f32> = (40..50).rev().map(|y| at(50, y)).collect();
        assert!(column.windows(2).all(|p| p[1] >= p[0]), "{column:?}");
        assert!(column[0] > 0.0 && column[0] < 0.5 && column[r as usize] == 1.0, "{column:?}");
        assert_eq!(feather(&vec![true; w * h], w, 0), vec![1.0; w * h]);
    }
}
