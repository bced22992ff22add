//! The ageing settings `faceage age` and `faceage batch` share, and the landmarks of a photo.

use std::path::{Path, PathBuf};

use faceage::details::receiver::{DetailMode, DetailOptions};
use faceage::details::skin::SkinOptions;
use faceage::fit::Framing;
use faceage::hair::GreyingCurve;
use faceage::{AgeError, AgeOptions, CueScales, LinearImage};
use faceage_formats::landmarks::{check_inside, read_fgnet_pts, read_ibug_pts};

/// Where Debian's libdlib-data puts dlib's 68-point shape predictor.
pub const DEFAULT_PREDICTOR: &str = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat";

#[derive(clap::Args)]
pub struct Settings {
    /// Point order of a .pts landmark file.
    #[arg(long, value_enum, default_value_t = LandmarkFormat::Ibug)]
    pub landmark_format: LandmarkFormat,
    /// dlib's 68-point shape predictor, for automatic landmarks.
    #[arg(long, default_value = DEFAULT_PREDICTOR)]
    pub predictor: PathBuf,
    /// Also write the landmarks used (given or automatic) as iBUG .pts into the output folder.
    #[arg(long)]
    pub save_landmarks: bool,
    /// Do not change the shading.
    #[arg(long)]
    pub no_shading: bool,
    /// Do not change the skin colour.
    #[arg(long)]
    pub no_colour: bool,
    /// Shade with local normals even when the model has self-shadowing (MoMo-PRT).
    #[arg(long)]
    pub no_self_shadowing: bool,
    /// Skip the shape refinement on the image error after the landmark fit (by default
    /// done when the model has a texture model).
    #[arg(long)]
    pub no_refine: bool,
    /// The photo is a camera's whole, uncropped frame: the fit's optical axis goes through
    /// its centre. By default a photo is taken for a crop and the fit's camera follows the
    /// face, so cropping or padding a photo does not change its fit.
    #[arg(long)]
    pub whole_frame: bool,
    /// Skin detail from a donor: auto = wrinkle growth when ageing, full detail transfer
    /// when rejuvenating (the combined model); off; transfer; wrinkles.
    #[arg(long, value_enum, default_value_t = Detail::Auto)]
    pub details: Detail,
    /// Do not add pigment spots when ageing.
    #[arg(long)]
    pub no_spots: bool,
    /// When rejuvenating, also remove the photo's detected pigment spots by push-pull
    /// filling (thesis §7.4.4; needs a spot model).
    #[arg(long)]
    pub remove_spots: bool,
    /// Change detail on the model's whole skin region, also where the photo or the donor
    /// shows hair, a beard or a hat instead of skin.
    #[arg(long)]
    pub no_skin_test: bool,
    /// Detail transfer as the thesis' eq 5.3: the donor's RGB bands replace the photo's,
    /// also where they are weaker (ageing) or stronger (rejuvenating). By default the
    /// donor's detail is a bounded luminance change, taken when ageing only where stronger
    /// than the photo's own and when rejuvenating only where weaker.
    #[arg(long)]
    pub thesis_detail: bool,
    /// When ageing, do not raise the contrast of the face's fine detail to the photo's own
    /// plus the model's age trend (photo models learn it; see `details::contrast`).
    #[arg(long)]
    pub no_detail_contrast: bool,
    /// How far the shape moves per year asked for, as a multiple of the model's step (0:
    /// not at all, 2: twice as far; up to 4). The warp and the change of shading follow it.
    #[arg(long, default_value_t = 1.0)]
    pub shape_scale: f32,
    /// How far the skin colour moves per year asked for, as a multiple of the model's step.
    #[arg(long, default_value_t = 1.0)]
    pub colour_scale: f32,
    /// How far the fine-detail contrast rises per year asked for, as a multiple of the
    /// model's trend.
    #[arg(long, default_value_t = 1.0)]
    pub detail_contrast_scale: f32,
    /// Change the hair beside and above the face along the greying curve of
    /// `--half-grey-age` and `--grey-spread`: ageing greys it, rejuvenation gives grey hair
    /// the brows' colour back (found by colour: check the result, a hat or a wall of the
    /// hair's colour can change with it).
    #[arg(long)]
    pub grey_hair: bool,
    /// The age at which half the person's hair is grey (the greying curve's middle).
    #[arg(long, default_value_t = GreyingCurve::default().half_grey_age)]
    pub half_grey_age: f32,
    /// Years over which the grey share rises from 27 % to 73 %.
    #[arg(long, default_value_t = GreyingCurve::default().spread_years)]
    pub grey_spread: f32,
    /// The donor (its id in the model, e.g. `006A69`; an unknown id lists them) instead of
    /// the nearest face of suitable age.
    #[arg(long)]
    pub donor: Option<String>,
    /// Seed of the spot synthesis (same seed, same bytes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Side of the UV texture the detail is synthesised in.
    #[arg(long, default_value_t = 512)]
    pub detail_size: u32,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Detail {
    Auto,
    Off,
    Transfer,
    Wrinkles,
}

impl From<Detail> for DetailMode {
    fn from(d: Detail) -> Self {
        match d {
            Detail::Auto => DetailMode::Auto,
            Detail::Off => DetailMode::Off,
            Detail::Transfer => DetailMode::Transfer,
            Detail::Wrinkles => DetailMode::Wrinkles,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum LandmarkFormat {
    Ibug,
    Fgnet,
}

impl Settings {
    /// The cue scales of `--shape-scale`, `--colour-scale` and `--detail-contrast-scale`.
    pub fn cue_scales(&self) -> CueScales {
        CueScales { shape: self.shape_scale, colour: self.colour_scale, detail_contrast: self.detail_contrast_scale }
    }

    /// The runtime's options for a series over the target ages `to`.
    pub fn age_options(&self, to: &[f32]) -> AgeOptions {
        AgeOptions {
            fit: faceage::fit::FitOptions {
                framing: if self.whole_frame { Framing::WholeFrame } else { Framing::Crop },
                ..faceage::fit::FitOptions::default()
            },
            refine: faceage::fit_refine::RefineOptions {
                enabled: !self.no_refine,
                ..faceage::fit_refine::RefineOptions::default()
            },
            shading: !self.no_shading,
            colour: !self.no_colour,
            self_shadowing: !self.no_self_shadowing,
            details: self.details.into(),
            spots: !self.no_spots,
            detail_contrast: !self.no_detail_contrast,
            cue_scales: self.cue_scales(),
            grey_hair: self
                .grey_hair
                .then_some(GreyingCurve { half_grey_age: self.half_grey_age, spread_years: self.grey_spread }),
            detail: DetailOptions {
                texture_size: self.detail_size,
                seed: self.seed,
                donor: self.donor.clone(),
                remove_spots: self.remove_spots,
                skin: (!self.no_skin_test).then(SkinOptions::default),
                luminance_only: !self.thesis_detail,
                one_way_detail: !self.thesis_detail,
                // One donor for the whole series, chosen for its age range.
                series: Some((
                    to.iter().copied().fold(f32::INFINITY, f32::min),
                    to.iter().copied().fold(f32::NEG_INFINITY, f32::max),
                )),
                ..DetailOptions::default()
            },
            ..AgeOptions::default()
        }
    }
}

/// Finds a photo's 68 iBUG landmarks: read from its landmark file, or found automatically
/// with dlib's shape predictor, which is loaded once, at its first use, for all photos
/// (and all threads: `faceage landmarks` landmarks photos in parallel).
pub struct Landmarker {
    format: LandmarkFormat,
    #[cfg_attr(not(feature = "auto-landmarks"), allow(dead_code))]
    predictor_path: PathBuf,
    #[cfg(feature = "auto-landmarks")]
    predictor: std::sync::OnceLock<faceage::landmarking::ShapePredictor>,
}

impl Landmarker {
    /// Reads `.pts` files in `format`; finds landmarks with the predictor at `predictor_path`.
    pub fn new(format: LandmarkFormat, predictor_path: &Path) -> Self {
        Self {
            format,
            predictor_path: predictor_path.to_path_buf(),
            #[cfg(feature = "auto-landmarks")]
            predictor: std::sync::OnceLock::new(),
        }
    }

    /// The landmarks of `photo` (read from `image`): from `file` in any supported format,
    /// else found automatically, of the face at the pixel `face_at` if given.
    pub fn landmarks(
        &self,
        image: &Path,
        photo: &LinearImage,
        file: Option<&Path>,
        face_at: Option<[f32; 2]>,
    ) -> Result<Vec<[f32; 2]>, AgeError> {
        let Some(path) = file else {
            return self.automatic(image, photo, face_at);
        };
        if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("tlms")) {
            return Err(AgeError::Invalid(format!(
                "{}: Basel .tlms files name only some of the 68 iBUG points; convert them to a 68-point .pts first",
                path.display()
            )));
        }
        let size = Some((photo.width, photo.height));
        let points = match self.format {
            LandmarkFormat::Ibug => read_ibug_pts(path, size)?,
            LandmarkFormat::Fgnet => read_fgnet_pts(path, size)?,
        };
        check_inside(&points, photo.width, photo.height, path)?;
        Ok(points)
    }

    /// The automatic landmarks of the largest face of `photo`, or of the face at the pixel
    /// `face_at`; an error naming `image` when this faceage was built without them.
    pub fn automatic(
        &self,
        image: &Path,
        photo: &LinearImage,
        face_at: Option<[f32; 2]>,
    ) -> Result<Vec<[f32; 2]>, AgeError> {
        if let Some([x, y]) = face_at {
            if !(x >= 0.0 && y >= 0.0 && x < photo.width as f32 && y < photo.height as f32) {
                return Err(AgeError::Invalid(format!(
                    "{}: the face's pixel ({x}, {y}) lies outside the {}×{} photo",
                    image.display(),
                    photo.width,
                    photo.height
                )));
            }
        }
        #[cfg(feature = "auto-landmarks")]
        {
            use faceage::landmarking::{auto_landmarks_of, FaceChoice, GrayImage};
            let choice = face_at.map_or(FaceChoice::Largest, FaceChoice::At);
            auto_landmarks_of(&GrayImage::from_linear(photo), self.predictor()?, choice)
        }
        #[cfg(not(feature = "auto-landmarks"))]
        Err(AgeError::Invalid(format!(
            "{}: no landmarks given and this faceage was built without the auto-landmarks feature",
            image.display()
        )))
    }

    /// Loads the shape predictor now, if not yet loaded: a missing predictor file is then
    /// reported before any photo is read. Does nothing for a faceage without the
    /// auto-landmarks feature (its [`Landmarker::automatic`] says so per photo).
    pub fn load_predictor(&self) -> Result<(), AgeError> {
        #[cfg(feature = "auto-landmarks")]
        self.predictor()?;
        Ok(())
    }

    #[cfg(feature = "auto-landmarks")]
    fn predictor(&self) -> Result<&faceage::landmarking::ShapePredictor, AgeError> {
        if let Some(p) = self.predictor.get() {
            return Ok(p);
        }
        // Threads that get here together each load it; one copy is kept.
        let loaded = faceage::landmarking::ShapePredictor::load(&self.predictor_path)?;
        Ok(self.predictor.get_or_init(|| loaded))
    }
}
