//! Ageing a photo (thesis §3.3): fit the model once, then for each target age move the
//! fitted face along the age direction, turn the 3D deformation into a 2D warp field,
//! extend it over the whole photo (Laplace, eq 3.7), warp the photo, and apply the
//! change of shading and of skin colour on the face.
//!
//! Image formation is `photo = albedo · shading` in linear colour, so the aged pixel is
//! `warped · (shading_new / shading_old) · (albedo_new / albedo_old)`, the albedo ratio
//! taken from the texture model: the photo keeps its own albedo and detail, only what
//! the model predicts to change is changed, relative to what is there. Both the shading's
//! and the albedo's change of brightness take the colour the photo's skin takes in shadow
//! (the albedo ratio keeps its own tint only where its brightness hardly changes). A
//! brightening stops where the pixel reaches what the new shading would show (the photo
//! over the model's mean albedo and old shading, smoothed): the ratio assumes the photo
//! shows the model's old shadow, and where it does not (a fitted lower lip's underside)
//! it would glow.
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
//!
//! This module runs the steps; the warp field is `photo_field`'s, the per-pixel ratios
//! are `change_ratios`', the light and the model's albedo and transfer are `lights`'.

mod change_ratios;
mod lights;
mod photo_field;

use std::time::Instant;

use faceage_formats::details::DetailContrast;
use faceage_formats::image::{colour_share as colour_share_of_pixels, luminance, LinearImage};
use faceage_formats::model::{Model, TRANSPARENT_REGION};
use rayon::prelude::*;

use crate::blur::MaskedBlur;
use crate::change_cells::ChangeCells;
use crate::details::contrast;
use crate::details::receiver::{DetailMode, DetailOptions, DetailReport, Receiver};
use crate::details::skin::median;
use crate::details::transfer::KEEP_REGIONS;
use crate::distance::city_block_depth;
use crate::fit::{fit_landmarks, pixel_scale, FitOptions, LandmarkFit};
use crate::fit_photo::{fit_photometric, PhotoFitOptions};
use crate::fit_refine::{refine_shape, RefineOptions};
use crate::hair::{GreyingCurve, HairMask};
#[cfg(test)]
use crate::model_space::positions;
use crate::model_space::{age_step, fitted_positions, predicted_age};
use crate::pixel_window::PixelWindow;
use crate::prt::{shade as shade_prt, Transfer};
#[cfg(test)]
use crate::render::rasterize;
use crate::render::{drawn_box, rasterize_drawn, rasterize_in, vertex_normals, Raster, ShLight};
use crate::shadow_colour::ShadowColour;
use crate::warp::{LaplaceOptions, SolveStats};
use crate::AgeError;
use change_ratios::{
    albedo_ratio, brightness_in_shadow_colour, shading_ratio, with_colour_share, with_detail_gain, SurroundingColour,
};
use lights::{albedo_at, fit_lights, prt_transfer_at, unit_or_facing, uv_at};
use photo_field::{
    banded_extension, grid_points, release_folds, rendered_displacement, smooth_known, warp_grid_samples,
    warp_grid_step, PhotoField,
};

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
    /// The photo's alpha channel moved with the warp, when it has one (see
    /// [`Ager::with_alpha`]).
    pub alpha: Option<Vec<f32>>,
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
    /// The photo's alpha channel (0–1 per pixel), when it has one.
    alpha: Option<Vec<f32>>,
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
            alpha: None,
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

    /// Gives the photo an alpha channel (`alpha`, 0–1 per pixel in the photo's order; a
    /// cut-out portrait): every target age moves it with the warp, so that a face
    /// whose outline widens stays visible, and the colour at the outline is resampled
    /// weighted by alpha (the colour hidden under transparent pixels does not bleed in).
    /// [`AgedPhoto::alpha`] holds it. An error names a length that is not the photo's.
    pub fn with_alpha(mut self, alpha: Vec<f32>) -> Result<Self, AgeError> {
        let pixels = self.photo.pixels.len();
        if alpha.len() != pixels {
            return Err(AgeError::Invalid(format!(
                "the alpha channel has {} values, the {}×{} photo {pixels} pixels",
                alpha.len(),
                self.photo.width,
                self.photo.height
            )));
        }
        if let Some(bad) = alpha.iter().find(|a| !(0.0..=1.0).contains(*a)) {
            return Err(AgeError::Invalid(format!("an alpha value ({bad}) lies outside 0–1")));
        }
        self.alpha = Some(alpha);
        Ok(self)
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

    /// The photo's alpha channel as given to [`Ager::with_alpha`], if any.
    pub fn alpha(&self) -> Option<&[f32]> {
        self.alpha.as_deref()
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
        let scales = self.options.cue_scales;

        let clock = Instant::now();
        let shape = self.aged_shape(&age_step(&age.shape, years * scales.shape));
        let warped = self.warp_to(&shape, target_age, parts, clock)?;

        let clock = Instant::now();
        let (detail_change, detail) = match &self.receiver {
            Some(receiver) if parts.details != DetailMode::Off || parts.spots => {
                receiver.texture_change(self.model, target_age, parts.details, parts.spots)?
            }
            _ => (None, DetailReport::default()),
        };
        let detail_seconds = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let colour_change = match (&self.model.texture, &age.texture) {
            (Some(texture), Some(direction)) if parts.colour => {
                Some(albedo_ratio(texture, &age_step(direction, years * scales.colour)))
            }
            _ => None,
        };
        let contrast_years = years * scales.detail_contrast;
        let raise_contrast = match (&self.model.detail_contrast, &self.input_contrast) {
            (Some(trend), Some(input))
                if parts.detail_contrast && parts.details != DetailMode::Off && contrast_years > 0.0 =>
            {
                Some(ContrastRaise { trend, input, years: contrast_years })
            }
            _ => None,
        };
        let change = FaceChange { colour: colour_change, detail: detail_change, raise_contrast };
        let Warped {
            mut image,
            alpha,
            landmarks,
            max_displacement_px,
            laplace,
            render_seconds,
            warp_seconds,
            hair_greying,
        } = warped;
        let detail_contrast_gains = self.change_face(&mut image, &shape, &landmarks, parts, change)?;
        let shading_seconds = clock.elapsed().as_secs_f64();
        Ok(AgedPhoto {
            target_age,
            image,
            alpha,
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

    /// The fitted face moved by the shape coefficients' `step`.
    fn aged_shape(&self, step: &[f32]) -> AgedShape {
        let coefficients: Vec<f32> = self.coefficients.iter().zip(step).map(|(c, s)| c + s).collect();
        let positions = fitted_positions(self.model, &coefficients, &self.fit.expression_coefficients);
        let screen = self.fit.camera.project_all(&positions);
        let normals = vertex_normals(&positions, &self.model.mesh.triangles);
        AgedShape { coefficients, screen, normals }
    }

    /// The photo warped to the aged `shape` (thesis eq 3.7), its hair greyed or given its
    /// colour back when `parts` ask for it; `clock` started with the shape's step.
    fn warp_to(
        &self,
        shape: &AgedShape,
        target_age: f32,
        parts: &Components,
        clock: Instant,
    ) -> Result<Warped, AgeError> {
        let (w, h) = (self.photo.width, self.photo.height);
        let grid = self.warp_grid;
        let ((gw, sx), (gh, sy)) = (grid_points(w, grid), grid_points(h, grid));
        let screens = (&self.screen[..], &shape.screen[..]);
        let triangles = &self.model.mesh.triangles;
        let (mut field, mut known) = rendered_displacement(&self.grid_raster, (gw, gh), triangles, screens, &self.face);
        release_folds(&field, &mut known, (sx, sy));
        smooth_known(&mut field, &known, self.options.field_smoothing_px / grid as f32);
        let max_displacement_px = field.dx.iter().zip(&field.dy).map(|(x, y)| x.hypot(*y)).fold(0.0f32, f32::max);
        let render_seconds = clock.elapsed().as_secs_f64();

        let clock = Instant::now();
        let (extended, laplace) = banded_extension(field, known, &self.options)?;
        let photo_field = PhotoField::new(&extended, grid, w, h)?;
        let (mut image, alpha) = match &self.alpha {
            Some(alpha) => {
                let (image, alpha) = photo_field.warp_with_alpha(&self.photo, alpha);
                (image, Some(alpha))
            }
            None => (photo_field.warp(&self.photo), None),
        };
        let mut hair_greying = 0.0;
        if let (Some(hair), Some(curve)) =
            (self.scalp_hair.as_ref().filter(|_| parts.grey_hair), self.options.grey_hair.as_ref())
        {
            if let Some((colour, share)) = hair.change(curve, self.current_age, target_age) {
                hair.recolour(&mut image, colour, share, |x, y| photo_field.at(x, y));
                hair_greying = if target_age > self.current_age { share } else { -share };
            }
        }
        let landmarks = self.aged_landmarks(&photo_field);
        let warp_seconds = clock.elapsed().as_secs_f64();
        Ok(Warped { image, alpha, landmarks, max_displacement_px, laplace, render_seconds, warp_seconds, hair_greying })
    }

    /// Changes the face of the warped `image` to the aged `shape` (whose landmarks are
    /// `landmarks`): shading and colour as smooth ratios, the detail change per pixel, then
    /// the fine-detail contrast raise. All of it on the aged face's window of the photo,
    /// and every per-pixel buffer is the window's. Returns the raise's band gains.
    fn change_face(
        &self,
        image: &mut LinearImage,
        shape: &AgedShape,
        landmarks: &[[f32; 2]],
        parts: &Components,
        change: FaceChange,
    ) -> Result<Vec<f32>, AgeError> {
        let triangles = &self.model.mesh.triangles;
        let changes = parts.shading || change.colour.is_some() || change.detail.is_some();
        if !changes && change.raise_contrast.is_none() {
            return Ok(Vec::new());
        }
        let visible = without(&shape.screen, &self.thin);
        let window = self.change_window(&visible, landmarks);
        #[cfg(test)]
        let window = if self.change_on_whole_photo {
            PixelWindow::whole(image.width as usize, image.height as usize)
        } else {
            window
        };
        let aged_raster = rasterize_in(&visible, triangles, window, true);
        let weight = self.change_weight(&aged_raster);
        let mut face = window.crop(image);
        if changes {
            let area = ChangeArea { raster: &aged_raster, window, weight: &weight };
            self.apply_ratios(&mut face, area, shape, parts, &change)?;
        }
        // The raster and the change's weight are freed before the contrast raise makes
        // its bands.
        let gains = match change.raise_contrast {
            Some(raise) => {
                let skin_weight = self.skin_weight(&aged_raster, weight);
                drop(aged_raster);
                let origin = (window.x0, window.y0);
                contrast::raise_to_trend(
                    &mut face,
                    origin,
                    landmarks,
                    &skin_weight,
                    raise.input,
                    raise.trend,
                    raise.years,
                )
                .unwrap_or_default()
            }
            None => Vec::new(),
        };
        window.paste(&face, image);
        Ok(gains)
    }

    /// Multiplies the `face` pixels (the `area`'s window of the photo) by the smooth change
    /// (shading ratio × relative albedo change), then by the sharp detail change.
    ///
    /// The smooth change is computed on the face and then low-passed: the model predicts
    /// smooth changes, and a mesh that fits a real face only approximately would otherwise
    /// print its own creases and edges into the photo. Relative, not additive: on what the
    /// model mistakes for skin (hair at the hairline, a beard) a darkening of the model's
    /// skin must not paint skin colour over the photo.
    fn apply_ratios(
        &self,
        face: &mut LinearImage,
        area: ChangeArea,
        shape: &AgedShape,
        parts: &Components,
        change: &FaceChange,
    ) -> Result<(), AgeError> {
        let ChangeArea { raster: aged_raster, window, weight } = area;
        let triangles = &self.model.mesh.triangles;
        let (light, transfer) = match &self.transfer {
            Some(t) if parts.self_shadowing => (&self.light, Some(t)),
            _ => (&self.local_light, None),
        };
        // Self-shadowed per-vertex shading, old and aged (interpolated per pixel).
        let prt_shading = match transfer {
            Some(old) => {
                let aged = prt_transfer_at(
                    self.model,
                    &shape.coefficients,
                    &self.fit.expression_coefficients,
                    &shape.normals,
                )?
                .unwrap_or_default();
                Some((shade_prt(old, light), shade_prt(&aged, light)))
            }
            None => None,
        };
        let dim_shading = DIM_SHADING_SHARE * self.median_face_shading(prt_shading.as_ref().map(|(old, _)| old), light);
        // The model's shading at pixel `i`, of the aged shape or of the old one.
        let model_shading = |i: usize, aged_shape: bool| -> [f32; 3] {
            match (&prt_shading, aged_shape) {
                (Some((_, aged)), true) => aged_raster.interpolate(i, triangles, aged).unwrap_or([0.0; 3]),
                (Some((old, _)), false) => aged_raster.interpolate(i, triangles, old).unwrap_or([0.0; 3]),
                (None, _) => {
                    let normals = if aged_shape { &shape.normals } else { &self.normals };
                    let n = aged_raster.interpolate(i, triangles, normals).unwrap_or([0.0, 0.0, 1.0]);
                    light.shade(unit_or_facing(n))
                }
            }
        };
        // At pixel `i`: `s_old` is the model's old shading there, `excess` how much
        // brighter the photo is than that shading predicts.
        let smooth_ratio = |i: usize, s_old: [f32; 3], excess: f32| -> [f32; 3] {
            let mut ratio = [1.0f32; 3];
            if parts.shading {
                let s_new = model_shading(i, true);
                // A change of brightness, in the colour the photo's skin takes when
                // shaded: the light's colour per direction, estimated from one photo,
                // is too uncertain to divide by channel — where one channel's old
                // shading was small its ratio ran away and tinted newly shaded cheeks
                // green.
                let old = luminance(s_old);
                let shading = shading_ratio(luminance(s_new), old, dim_shading, excess * old);
                ratio = self.shadow_colour.gain(shading);
            }
            if let Some(colour) = &change.colour {
                if let Some(uv) = uv_at(self.model, aged_raster, i) {
                    let r = colour.sample_bilinear(uv[0] * colour.width as f32, uv[1] * colour.height as f32);
                    let mut r = brightness_in_shadow_colour(r, &self.shadow_colour);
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
        let cells = ChangeCells::new(window, self.warp_grid, weight);
        // The old shading per cell, read once for the excess and the ratio.
        let (old_shading, excess) = if parts.shading {
            let old_shading: Vec<[f32; 3]> = (0..cells.len())
                .into_par_iter()
                .map(|j| if cells.weight[j] > 0.0 { model_shading(cells.centre[j], false) } else { [0.0; 3] })
                .collect();
            let excess = self.shading_excess(face, aged_raster, &cells, &old_shading);
            (old_shading, excess)
        } else {
            (Vec::new(), Vec::new())
        };
        let mut ratio: [Vec<f32>; 3] = std::array::from_fn(|_| vec![1.0f32; cells.len()]);
        let [red, green, blue] = &mut ratio;
        red.par_iter_mut().zip(green.par_iter_mut()).zip(blue.par_iter_mut()).enumerate().for_each(
            |(j, ((r, g), b))| {
                if cells.weight[j] > 0.0 {
                    let s_old = old_shading.get(j).copied().unwrap_or([0.0; 3]);
                    [*r, *g, *b] = smooth_ratio(cells.centre[j], s_old, excess.get(j).copied().unwrap_or(0.0));
                }
            },
        );
        // The detail change is sharp: applied after the smoothing, per pixel (read where
        // applied, not stored).
        let detail_gain = |detail: &LinearImage, i: usize| match uv_at(self.model, aged_raster, i) {
            Some(uv) => detail.sample_bilinear(uv[0] * detail.width as f32, uv[1] * detail.height as f32),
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
        let photo_size = (self.photo.width as usize, self.photo.height as usize);
        let skin_colour =
            change.detail.as_ref().map(|detail| (detail, SurroundingColour::new(face, weight, window, photo_size)));
        face.pixels.par_iter_mut().enumerate().for_each(|(i, pixel)| {
            let wt = weight[i];
            if wt > 0.0 {
                let ratio = cells.at(&ratio, i);
                let gain = std::array::from_fn(|k| 1.0 + wt * (ratio[k] - 1.0));
                let gain = with_colour_share(*pixel, gain, share);
                let smooth: [f32; 3] = std::array::from_fn(|k| (pixel[k] * gain[k]).max(0.0));
                *pixel = match &skin_colour {
                    Some((detail, colour)) => {
                        let detail = detail_gain(detail, i).map(|d| 1.0 + wt * (d - 1.0));
                        with_detail_gain(smooth, with_colour_share(smooth, detail, share), colour.at(i), share)
                    }
                    None => smooth,
                };
            }
        });
        Ok(())
    }
}

/// Where on the photo the face's change applies: the aged shape's raster of the change's
/// `window`, and per pixel of it the change's weight (see [`Ager::change_weight`]).
#[derive(Clone, Copy)]
struct ChangeArea<'a> {
    raster: &'a Raster,
    window: PixelWindow,
    weight: &'a [f32],
}

/// The fitted face moved along the age direction: its shape coefficients, screen
/// positions and vertex normals (the expression stays the fitted one).
struct AgedShape {
    coefficients: Vec<f32>,
    screen: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
}

/// The photo warped to an aged shape, and what the warp did.
struct Warped {
    image: LinearImage,
    /// The photo's alpha channel, warped (when it has one).
    alpha: Option<Vec<f32>>,
    /// The photo's landmarks moved by the warp (pixels).
    landmarks: Vec<[f32; 2]>,
    max_displacement_px: f32,
    laplace: SolveStats,
    render_seconds: f64,
    warp_seconds: f64,
    hair_greying: f32,
}

/// What changes on the warped face besides the shading: the relative albedo change
/// (UV), the detail change (a per-texel gain, UV) and the fine-detail contrast raise.
struct FaceChange<'a> {
    colour: Option<LinearImage>,
    detail: Option<LinearImage>,
    raise_contrast: Option<ContrastRaise<'a>>,
}

/// The model's fine-detail contrast trend, the photo's own band energies, and the years
/// the raise adds (see [`contrast::raise_to_trend`]).
#[derive(Clone, Copy)]
struct ContrastRaise<'a> {
    trend: &'a DetailContrast,
    input: &'a [f32],
    years: f32,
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
    /// from its mean albedo and old shading (`old_shading[j]`, the shading at cell `j`'s
    /// centre): `pixel / (albedo · shading)` per channel, their luminance-weighted mean,
    /// smoothed over [`OBSERVED_SMOOTHING`] times the change's smoothing so that pores and
    /// grain do not bound a brightening (see [`shading_ratio`]). Per channel, so that a
    /// light estimated in the photo's colour cancels: on a warm copy of a photo the bound,
    /// and so the shading's tint, is the same.
    fn shading_excess(
        &self,
        face: &LinearImage,
        raster: &Raster,
        cells: &ChangeCells,
        old_shading: &[[f32; 3]],
    ) -> Vec<f32> {
        let mut excess: Vec<f32> = (0..cells.len())
            .into_par_iter()
            .map(|j| {
                if cells.weight[j] <= 0.0 {
                    return 0.0;
                }
                let i = cells.centre[j];
                let albedo = albedo_at(self.model, self.mean_albedo.as_ref(), raster, i);
                let old = old_shading[j];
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

/// The triangles with a corner on the face (`face` per vertex above [`FACE_EDGE`]): the
/// only ones whose pixels the change and the rendered motion take.
fn face_triangles<'a>(triangles: &'a [[u32; 3]], face: &'a [[f32; 1]]) -> impl Iterator<Item = &'a [u32; 3]> {
    triangles.iter().filter(|t| t.iter().any(|&v| face.get(v as usize).is_some_and(|[f]| *f > FACE_EDGE)))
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blur::DIRECT_SIGMA;
    use crate::example_model::{example_landmarks, example_model};
    use crate::model_space::instance;
    use crate::prt::local_transfer;
    use crate::render::{sh_basis, Camera};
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
    fn a_cut_out_photos_alpha_moves_with_the_face() {
        // The alpha channel is a pattern; a grey photo made of that pattern, warped alone
        // (no other change, the same landmark fit), shows where the warp takes it.
        let model = example_model();
        let (photo, landmarks) = patterned_example_photo(&model, 320, 320);
        let alpha: Vec<f32> = (0..320 * 320)
            .map(|i| 0.5 + 0.5 * ((i % 320) as f32 * 0.13).sin() * ((i / 320) as f32 * 0.07).cos())
            .collect();
        let options = AgeOptions {
            shading: false,
            colour: false,
            details: DetailMode::Off,
            spots: false,
            refine: RefineOptions { enabled: false, ..RefineOptions::default() },
            ..AgeOptions::default()
        };
        let cut_out = Ager::new(&model, photo.clone(), &landmarks, 40.0, options.clone())
            .unwrap()
            .with_alpha(alpha.clone())
            .unwrap()
            .age_to(75.0)
            .unwrap();
        let grey = LinearImage { width: 320, height: 320, pixels: alpha.iter().map(|&a| [a; 3]).collect() };
        let grey_aged = Ager::new(&model, grey, &landmarks, 40.0, options.clone()).unwrap().age_to(75.0).unwrap();
        let moved = cut_out.alpha.expect("the aged photo has no alpha");
        let largest_error =
            moved.iter().zip(&grey_aged.image.pixels).map(|(a, g)| (a - g[0]).abs()).fold(0.0, f32::max);
        let largest_change = moved.iter().zip(&alpha).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(largest_error < 1e-5, "the alpha moved {largest_error} away from where the warp takes the photo");
        assert!(largest_change > 0.1, "the warp changed the alpha by {largest_change} at most");
        // Without alpha, no alpha comes out; a wrong length or value is refused.
        let plain = Ager::new(&model, photo.clone(), &landmarks, 40.0, options).unwrap();
        assert!(plain.age_to(75.0).unwrap().alpha.is_none());
        let ager = |alpha: Vec<f32>| {
            Ager::new(&model, photo.clone(), &landmarks, 40.0, AgeOptions::default()).unwrap().with_alpha(alpha)
        };
        let err = ager(vec![1.0; 10]).err().expect("a short alpha channel was taken").to_string();
        assert!(err.contains("10 values"), "{err}");
        assert!(ager(vec![1.5; 320 * 320]).is_err(), "alpha 1.5 was taken");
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
