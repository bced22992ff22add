//! `faceage-build photos`: texture and age models from age-labelled photos (thesis §3.3,
//! §4.2.4, future work "2D images as a source").
//!
//! Every photo is fitted with the base model's shape (landmark fit), its UV texture is
//! extracted (weighted by visibility and foreshortening, delit by an albedo-1 SH light,
//! which also removes exposure and colour cast), unseen texels are filled, then a texture
//! PCA and ridge regressions of age on texture and on fitted shape coefficients are built.
//!
//! Filling: texel t of photo i becomes `a·c_i(t) + (1 − a)·m(t)` with confidence
//! `a = min(1, w_i(t) / FULL_WEIGHT)` and `m` the weight-averaged texture of the training
//! photos (texels no training photo sees take the mean colour of all seen texels). Unseen
//! parts then equal the mean and add no variance, so the PCA models what photos show.
//!
//! Split by subject: subjects whose id satisfies the `--test-subjects` rule `K:R`
//! (`id % K == R`, default `4:0`; `none` for no split) are left out of every fit and only
//! used to measure the texture age prediction of unseen people.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use faceage::details::contrast::BandEnergies;
use faceage::details::fill::push_pull_fill;
use faceage::details::skin::{skin_likelihood, SkinOptions};
use faceage::details::transfer::feature_mask;
use faceage::extract::{estimate_photo_light, extract_texture};
use faceage::fit::{fit_landmarks, FitOptions};
use faceage::model_space::fitted_positions;
use faceage::read_photo;
use faceage::render::{rasterize_uv, NO_TRIANGLE};
use faceage_formats::container::{load_model, save_model};
use faceage_formats::details::{DetailContrast, DetailModel, Donor};
use faceage_formats::image::{colour_share, luminance, resized_scalar, LinearImage};
use faceage_formats::landmarks::{read_fgnet_pts, read_pts};
use faceage_formats::manifest::read_manifest_lines;
use faceage_formats::model::{AgeDirection, AgeModel, Model, TextureModel};
use faceage_formats::summary::ageing_cues;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::DMatrix;
use rayon::prelude::*;
use serde::Serialize;

use crate::build::uv_coverage;
use crate::contrast_trend::{self, ContrastSample};
use crate::donors::spread_over_age_by_quality;
use crate::facial_hair::{greyness, Zones, MIN_COLOUR_SHARE};
use crate::glasses::frame_measure;
use crate::pca::{self, DataMatrix, PcaOptions};
use crate::print_pattern::lattice_share;
use crate::ridge::{self, RidgeOptions};
use crate::texel_trend::{
    coefficient_trend, direction_from_trend, median_slopes, share_in_model, typical_weights, TexelSample,
};
use crate::BuildError;

/// Texel weight from which a photo's colour is trusted fully (cos 60° foreshortening).
pub const FULL_WEIGHT: f32 = 0.5;
/// Delit colours are relative to the albedo-1 light (about 1 on skin); above this they are
/// specular highlights or a light that fits the face badly, and would dominate the PCA.
pub const MAX_DELIT: f32 = 3.0;
/// Donors are chosen among the training photos within this many years of each target age,
/// the one showing the most skin winning (see [`spread_over_age_by_quality`]).
const DONOR_AGE_WINDOW: f32 = 4.0;

/// Options of `faceage-build photos`.
#[derive(Debug, Clone, clap::Args)]
pub struct PhotosArgs {
    /// The base model (shape; e.g. from `faceage-build import-ict`).
    #[arg(long)]
    pub base: PathBuf,
    /// Folder of photos.
    #[arg(long)]
    pub images: PathBuf,
    /// Folder of landmark files (.pts).
    #[arg(long)]
    pub landmarks: PathBuf,
    /// FG-NET layout: images `NNNAyy[x].JPG`, landmarks `NNNayy[x].pts` in FG-NET order,
    /// subject NNN, age yy.
    #[arg(long)]
    pub fgnet: bool,
    /// Otherwise a CSV `image,age,landmarks[,subject]` (paths relative to --images and
    /// --landmarks; subject defaults to the image name), iBUG-order landmarks.
    #[arg(long)]
    pub manifest: Option<PathBuf>,
    /// Photos younger than this are skipped.
    #[arg(long, default_value_t = 18.0)]
    pub min_age: f32,
    /// Test subjects `K:R` (subject id % K == R) or `none`.
    #[arg(long, default_value = "4:0")]
    pub test_subjects: String,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub report: PathBuf,
    #[arg(long, default_value_t = 256)]
    pub texture_size: u32,
    /// Fraction of the texture variance the texture PCA keeps.
    #[arg(long, default_value_t = 0.98)]
    pub texture_variance: f64,
    /// Keep the photo's shading in the texture.
    #[arg(long)]
    pub no_delight: bool,
    /// Keep texels of the skin region that show hair, a beard or a hand instead of skin
    /// (by default they count as unseen; see `faceage::details::skin`).
    #[arg(long)]
    pub no_skin_test: bool,
    /// Robust standard deviations from the photo's median skin colour within which a texel
    /// still counts fully as skin (the runtime's detail test uses 4).
    #[arg(long, default_value_t = 4.0)]
    pub skin_tolerance: f32,
    /// Training photos kept as detail donors, spread over the training ages (0: none; fewer
    /// when a print or glasses would be the only candidate next to a clean donor).
    /// Test subjects are never donors. Each donor costs 16 bytes per texel of --donor-size
    /// (colour and confidence: 4.2 MB at 512²); more donors let the runtime find a similar
    /// face (sex, build) near every target age.
    #[arg(long, default_value_t = 24)]
    pub donors: usize,
    /// Side of the donors' textures, extracted again from their photos at this size
    /// (0: the texture size). Detail lives at the photo's resolution: an FG-NET face is
    /// ~270 px wide, about 150 texels of a 256² texture, so a 256² donor keeps half of it.
    #[arg(long, default_value_t = 512)]
    pub donor_size: u32,
    /// Mesh region whose texture may vary (elsewhere the model keeps the mean texture, so
    /// hair, neck and clothing do not enter the PCA); falls back to "face", "skin", all.
    #[arg(long, default_value = "narrow_face")]
    pub region: String,
    /// Texture age direction: `subject-trend` (default) is the per-texel median regression
    /// of colour on age within subjects (how each person's photos change; see
    /// `texel_trend::median_slopes`); `trend` the same across photos (robust to a moustache
    /// or glasses that a minority of older photos show, but where most older photos show
    /// stubble or a moustache it darkens every aged upper lip); `ridge` the thesis' ridge
    /// direction (eq 3.4–3.6), which ages least. 30-photo FG-NET subset, full variant, −10…+30:
    /// MAE 11.36 (subject-trend), 11.89 (trend); earlier 12.3 (ridge) against 11.7 (trend).
    #[arg(long, value_enum, default_value_t = DirectionKind::SubjectTrend)]
    pub texture_direction: DirectionKind,
    /// Shape age direction: `ridge` (default) is the thesis' ridge direction; `trend` the
    /// median regression of each shape coefficient on age (see
    /// `texel_trend::coefficient_trend`). On FG-NET the trend aged faces less in the eyes of
    /// the evaluation's age model (30-photo subset, full variant: MAE 15.3 against 11.7
    /// years), although its step is as long (1.42 against 1.58 σ per decade); the trend within
    /// subjects even less (MAE 14.57 against 11.36). `base` keeps the base model's own shape
    /// age direction (one `faceage-build build` learnt from 3D scans with ages), for photos
    /// whose 68 landmarks hold little of the shape's ageing.
    #[arg(long, value_enum, default_value_t = DirectionKind::Ridge)]
    pub shape_direction: DirectionKind,
    /// What the ridge regressions' λ search leaves out: `subject` (default) every photo of
    /// one person at a time; `photo` one photo at a time (the thesis' leave-one-out, whose
    /// scans showed each person once). With a person's other photos kept, a weakly
    /// regularised fit recognises the person instead of reading the age, so leave-one-out
    /// picks too small a λ and the age step (eq 3.6) falls short (see `ridge`).
    #[arg(long, value_enum, default_value_t = LeftOut::Subject)]
    pub lambda_left_out: LeftOut,
    /// Robust standard deviations from the training photos' typical colour at a skin texel
    /// within which a photo's texel is used fully (at twice this, not at all): a moustache,
    /// a beard or glasses are left out of the texture model, the age direction and donors.
    #[arg(long, default_value_t = 1.5)]
    pub typical_tolerance: f32,
    /// Keep atypical skin texels (see --typical-tolerance).
    #[arg(long)]
    pub no_typical_test: bool,
    /// Keep black-and-white and faded photos' own (missing) colour in the texture model.
    /// By default their chroma counts as unseen: it is the colour photos' typical chroma
    /// under their own luminance, so that the colour age direction does not learn that
    /// older photos are more often in colour (FG-NET's young adults are often prints).
    #[arg(long)]
    pub keep_grey_chroma: bool,
    /// Photos whose print lattice (textured paper, halftone screen; see
    /// `print_pattern`) holds more than this share of the fine detail's power are not
    /// chosen as donors while a clean photo is near their age (1: no test).
    #[arg(long, default_value_t = crate::print_pattern::DEFAULT_LIMIT)]
    pub print_lattice_limit: f32,
    /// Photos whose glasses-frame measure (see `glasses`) exceeds this are not chosen as
    /// donors while a photo without glasses is near their age (a large value: no test).
    #[arg(long, default_value_t = crate::glasses::DEFAULT_LIMIT)]
    pub glasses_limit: f32,
    /// Photos whose beard zone (chin and upper lip) is greyer than their cheeks by more
    /// than this red share (stubble, a grey moustache; see `facial_hair`) count as not
    /// showing skin there: the texture model, the age direction and the donors' detail
    /// leave it out (a large value: no test).
    #[arg(long, default_value_t = crate::facial_hair::DEFAULT_LIMIT)]
    pub facial_hair_limit: f32,
}

/// How an age direction is found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DirectionKind {
    /// The population's typical change per year: median regression of each texel's colour
    /// (texture, projected into the texture PCA) or of each coefficient (shape) on age.
    Trend,
    /// The trend within subjects: how each person's photos change over the years (median
    /// regression of values relative to the subject's own; see `texel_trend::median_slopes`).
    /// Needs subjects photographed at several ages, as in FG-NET.
    SubjectTrend,
    /// Ridge regression of age on the coefficients (the thesis, eq 3.4–3.6).
    Ridge,
    /// Shape only: the base model's own shape age direction, e.g. one `faceage-build build`
    /// learnt from 3D scans with ages (the thesis' ch. 3), instead of one learnt from the
    /// photos' 68 landmarks.
    Base,
}

/// `requested`, or the median trend when it is the ridge direction and `fit` finds no age
/// signal: that direction would be noise, stepped ever farther (see
/// [`ridge::RidgeFit::no_age_signal`]). On FG-NET with automatic landmarks the shape's
/// ridge, its subjects left out, predicts no better than the mean age, and the trend ages
/// the faces as much as the leave-one-photo-out ridge did, with a third of its background
/// change.
fn usable_direction(requested: DirectionKind, fit: &ridge::RidgeFit, what: &str, say: bool) -> DirectionKind {
    if requested != DirectionKind::Ridge || !fit.no_age_signal {
        return requested;
    }
    if say {
        eprintln!(
            "faceage-build: warning: the {what} coefficients predict age no better than the mean age \
             (cross-validated error {:.2} years at the largest λ); the {what} age direction is their median trend instead",
            fit.direction.loo_mae
        );
    }
    DirectionKind::Trend
}

/// The error of predicting each training photo's age by the mean age of the others, left
/// out as the ridge regressions' λ search leaves them (`subjects[i]` is photo i's subject):
/// the scale their cross-validated errors are read against.
fn mean_age_left_out_mae(ages: &[f64], subjects: &[usize], left_out: LeftOut) -> f64 {
    let (n, total) = (ages.len(), ages.iter().sum::<f64>());
    let group_of = |i: usize| match left_out {
        LeftOut::Subject => subjects[i],
        // Each photo a group of its own, apart from every subject index.
        LeftOut::Photo => usize::MAX - i,
    };
    let mut sums: HashMap<usize, (f64, usize)> = HashMap::new();
    for (i, &a) in ages.iter().enumerate() {
        let entry = sums.entry(group_of(i)).or_default();
        *entry = (entry.0 + a, entry.1 + 1);
    }
    let residual = |i: usize| {
        let (sum, count) = sums[&group_of(i)];
        (ages[i] - (total - sum) / (n - count).max(1) as f64).abs()
    };
    (0..n).map(residual).sum::<f64>() / n.max(1) as f64
}

/// The pooled within-subject slope, per year, of the rows of `coefficients` projected onto
/// `direction`'s step, over that step's length: how far a person's photos move along the
/// direction per year against how far ageing moves a face (`None` when no subject's
/// photos differ in age).
fn rate_within_subjects(
    direction: &AgeDirection,
    coefficients: &DMatrix<f64>,
    ages: &[f64],
    subjects: &[usize],
) -> Option<f64> {
    let step: Vec<f64> = faceage::model_space::age_step(direction, 1.0).iter().map(|&v| v as f64).collect();
    let length = step.iter().map(|v| v * v).sum::<f64>().sqrt();
    if length <= 0.0 {
        return None;
    }
    let along: Vec<f64> = (0..coefficients.nrows())
        .map(|r| {
            step.iter()
                .enumerate()
                .filter(|(c, _)| *c < coefficients.ncols())
                .map(|(c, s)| coefficients[(r, c)] * s)
                .sum::<f64>()
                / length
        })
        .collect();
    let mut by_subject: HashMap<usize, (f64, f64, usize)> = HashMap::new();
    for ((&s, &a), &p) in subjects.iter().zip(ages).zip(&along) {
        let e = by_subject.entry(s).or_default();
        *e = (e.0 + a, e.1 + p, e.2 + 1);
    }
    let (mut covariance, mut variance) = (0.0, 0.0);
    for ((&s, &a), &p) in subjects.iter().zip(ages).zip(&along) {
        let (sum_a, sum_p, n) = by_subject[&s];
        let (da, dp) = (a - sum_a / n as f64, p - sum_p / n as f64);
        covariance += da * dp;
        variance += da * da;
    }
    (variance > 0.0).then(|| covariance / variance / length)
}

/// What the λ search of a ridge regression leaves out, to measure its error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum LeftOut {
    /// All photos of one subject at a time.
    Subject,
    /// One photo at a time.
    Photo,
}

/// One photo to use.
#[derive(Clone, Debug, PartialEq)]
pub struct PhotoEntry {
    pub image: PathBuf,
    pub landmarks: PathBuf,
    pub subject: String,
    /// Numeric subject id where the name is a number (FG-NET), for the split rule.
    pub subject_id: Option<u64>,
    pub age: f32,
}

/// Which subjects are held out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct SplitRule {
    pub modulus: u64,
    pub remainder: u64,
}

impl SplitRule {
    /// `K:R` or `none`.
    pub fn parse(text: &str) -> Result<Option<Self>, BuildError> {
        if text.eq_ignore_ascii_case("none") {
            return Ok(None);
        }
        let bad = || BuildError::Invalid(format!("--test-subjects {text:?}: expected K:R (id % K == R) or none"));
        let (k, r) = text.split_once(':').ok_or_else(bad)?;
        let modulus: u64 = k.trim().parse().map_err(|_| bad())?;
        let remainder: u64 = r.trim().parse().map_err(|_| bad())?;
        if modulus == 0 || remainder >= modulus {
            return Err(bad());
        }
        Ok(Some(Self { modulus, remainder }))
    }

    /// Subjects without a numeric id are split by a stable hash of their name.
    pub fn is_test(&self, entry: &PhotoEntry) -> bool {
        let id = entry.subject_id.unwrap_or_else(|| fnv1a(entry.subject.as_bytes()));
        id % self.modulus == self.remainder
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Splits entries into (training, test) by subject.
pub fn split_by_subject(entries: &[PhotoEntry], rule: Option<SplitRule>) -> (Vec<usize>, Vec<usize>) {
    (0..entries.len()).partition(|&i| !rule.is_some_and(|r| r.is_test(&entries[i])))
}

/// Subject id and age of an FG-NET file name `NNNAyy[x].ext` (`A` either case, trailing
/// letters ignored).
pub fn parse_fgnet_name(name: &str) -> Option<(u64, f32)> {
    let stem = name.rsplit_once('.').map_or(name, |(s, _)| s);
    let (subject, rest) = stem.split_once(['A', 'a'])?;
    if subject.is_empty() || !subject.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let digits: String = rest.chars().take_while(|c| c.is_ascii_digit()).collect();
    let tail = &rest[digits.len()..];
    if digits.is_empty() || !tail.chars().all(|c| c.is_ascii_alphabetic()) {
        return None;
    }
    Some((subject.parse().ok()?, digits.parse().ok()?))
}

/// A file not used, and why.
pub type Skipped = (String, String);

/// Lists an FG-NET folder: entries, and (file, reason) for files not used.
pub fn list_fgnet(images: &Path, landmarks: &Path) -> Result<(Vec<PhotoEntry>, Vec<Skipped>), BuildError> {
    let mut names: Vec<String> = std::fs::read_dir(images)
        .map_err(|e| BuildError::io(images, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut entries = Vec::new();
    let mut skipped = Vec::new();
    for name in names {
        let Some((id, age)) = parse_fgnet_name(&name) else {
            skipped.push((name, "not an FG-NET name NNNAyy".into()));
            continue;
        };
        let stem = name.rsplit_once('.').map_or(name.as_str(), |(s, _)| s);
        let pts = [format!("{}.pts", stem.to_lowercase()), format!("{stem}.pts")]
            .into_iter()
            .map(|n| landmarks.join(n))
            .find(|p| p.is_file());
        let Some(pts) = pts else {
            skipped.push((name, "landmark file missing".into()));
            continue;
        };
        let subject = stem.split_once(['A', 'a']).map_or(stem, |(s, _)| s).to_string();
        entries.push(PhotoEntry { image: images.join(&name), landmarks: pts, subject, subject_id: Some(id), age });
    }
    Ok((entries, skipped))
}

/// Reads a manifest CSV `image,age,landmarks[,subject]` (`data-specs/photo-manifest.md`;
/// a first line whose first field is `image` is the header).
pub fn read_manifest(path: &Path, images: &Path, landmarks: &Path) -> Result<Vec<PhotoEntry>, BuildError> {
    let mut out = Vec::new();
    for line in read_manifest_lines(path, "image")? {
        let (Some(image), Some(age), Some(pts)) = (line.field(0), line.field(1), line.field(2)) else {
            return Err(line.error(path, "expected image,age,landmarks[,subject]").into());
        };
        let age: f32 = age.parse().map_err(|_| line.error(path, format!("age {age:?} is not a number")))?;
        let subject = line.field(3).unwrap_or(image).to_string();
        out.push(PhotoEntry {
            image: images.join(image),
            landmarks: landmarks.join(pts),
            subject_id: subject.parse().ok(),
            subject,
            age,
        });
    }
    Ok(out)
}

/// A fitted photo.
struct Sample {
    rms_px: f32,
    shape: Vec<f32>,
    /// Flattened texture, `size² × 3`.
    texture: Vec<f32>,
    weight: Vec<f32>,
    /// Share of the model's skin (outside eyes, brows and lips) the photo shows as skin,
    /// fully weighted: how much detail it can give as a donor.
    skin_shown: f32,
    /// Share of the face patch's fine detail in a print lattice ([`crate::print_pattern`]).
    print_lattice: Option<f32>,
    /// How much the eyes' surround shows glasses frames ([`crate::glasses`]).
    glasses: Option<f32>,
    /// How much colour the photo's face has (0 black and white, 1 colour; see
    /// [`colour_share`]).
    colour_share: f32,
    /// The fine-detail band energies of its face and surround
    /// (`faceage::details::contrast`).
    band_energies: Option<BandEnergies>,
}

impl Sample {
    /// Per texel, how much of it is the photo's own colour ([`trust`] of its weight).
    fn confidence(&self) -> Vec<f32> {
        self.weight.iter().map(|&w| trust(w)).collect()
    }
}

/// How much a texel of extraction weight `weight` is the photo's own colour rather than
/// fill: `min(1, weight / FULL_WEIGHT)`.
fn trust(weight: f32) -> f32 {
    (weight / FULL_WEIGHT).min(1.0)
}

/// Per photo in the report.
#[derive(Debug, Clone, Serialize)]
pub struct PhotoRecord {
    pub image: String,
    pub subject: String,
    pub age: f32,
    pub test: bool,
    pub rms_px: f32,
    /// Fraction of the UV layout's texels seen (weight > 0).
    pub seen_fraction: f32,
    /// Share of the face patch's fine detail in a print lattice (see `print_pattern`;
    /// `None`: photo smaller than the patch).
    pub print_lattice: Option<f32>,
    /// Glasses-frame measure (see `glasses`; `None`: no 68 landmarks or a tiny face).
    pub glasses: Option<f32>,
    /// How much colour the face has: 0 black and white, 1 colour (median saturation / 0.25).
    pub colour_share: f32,
    /// How much greyer the beard zone is than the cheeks (see `facial_hair`; `None`: a
    /// black-and-white photo or too little of either zone seen).
    pub grey_facial_hair: Option<f32>,
    /// The beard zone counts as unseen (stubble or a grey moustache; `--facial-hair-limit`).
    pub beard_zone_dropped: bool,
    /// Test photos: the age predicted from texture coefficients, and from shape coefficients.
    pub predicted_age_texture: Option<f32>,
    pub predicted_age_shape: Option<f32>,
}

/// Per detail donor in the report.
#[derive(Debug, Clone, Serialize)]
pub struct DonorRecord {
    pub id: String,
    pub age: f32,
    /// How much greyer the beard zone is than the cheeks (see `facial_hair`; `None`: a
    /// black-and-white photo or too little of either zone seen).
    pub grey_facial_hair: Option<f32>,
    /// The donor gives no detail in its beard zone.
    pub beard_zone_dropped: bool,
}

/// The JSON report.
#[derive(Debug, Clone, Serialize)]
pub struct PhotosReport {
    pub base: String,
    pub texture_size: u32,
    pub min_age: f32,
    pub split_rule: Option<SplitRule>,
    pub test_subjects: Vec<String>,
    pub training_photos: usize,
    pub test_photos: usize,
    /// Photos (training and test) with less than full colour whose missing chroma was
    /// completed from the colour photos' (see `--keep-grey-chroma`).
    pub chroma_completed_photos: usize,
    /// Photos (training and test) whose beard zone counts as unseen (see `--facial-hair-limit`).
    pub facial_hair_dropped_photos: usize,
    pub skipped: Vec<(String, String)>,
    pub median_rms_px: f32,
    pub delit: bool,
    /// The region whose texture varies in the model.
    pub region: String,
    pub fill: String,
    pub texture_components: usize,
    pub texture_explained_variance: f64,
    pub shape_components: usize,
    pub shape_loo_mae_years: f64,
    pub shape_lambda: f64,
    /// What the λ searches left out (the `*_loo_mae_years` are that error).
    pub lambda_left_out: LeftOut,
    pub texture_loo_mae_years: f64,
    pub texture_lambda: f64,
    /// MAE of predicting each training photo's age by the mean age of the others, left out
    /// as `lambda_left_out` says, for scale.
    pub mean_age_loo_mae_years: f64,
    pub test_mae_texture_years: Option<f64>,
    /// The texture age direction the model stores (the ridge one above, or the median trend).
    pub texture_direction: DirectionKind,
    /// Test MAE of the stored direction read as a predictor, `ω·c + intercept` (for the
    /// trend: the position along the ageing path, not built to predict age).
    pub test_mae_stored_texture_direction_years: Option<f64>,
    /// Trend direction: the share of the per-texel trend's length the texture PCA keeps
    /// (the rest the runtime's colour change cannot carry; on FG-NET it is per-texel noise:
    /// 162 components instead of 143 keep 0.809 instead of 0.805).
    pub texture_trend_in_model: Option<f64>,
    pub test_mae_shape_years: Option<f64>,
    /// The shape age direction the model stores.
    pub shape_direction: DirectionKind,
    /// The ridge regressions (`texture`, `shape`) that predict age no better than the mean
    /// age (their λ search ends at the largest λ); a ridge direction asked for there is
    /// replaced by the median trend, and `texture_direction` / `shape_direction` say so.
    pub ridge_without_age_signal: Vec<String>,
    /// Length (shape σ) of ten years' step along the ridge and the trend direction.
    pub shape_step_per_decade_ridge: f64,
    pub shape_step_per_decade_trend: Option<f64>,
    /// How fast the training photos of one subject move along the stored shape and texture
    /// directions per year, as a share of the step per year the runtime takes along them
    /// (1: as far as people's photos move; `None` without subjects seen at two ages).
    pub shape_rate_within_subjects: Option<f64>,
    pub texture_rate_within_subjects: Option<f64>,
    /// MAE on test photos of predicting the training mean age.
    pub test_mae_mean_age_years: Option<f64>,
    pub donors: Vec<DonorRecord>,
    /// The fine-detail contrast's age trend (`None`: too few subjects seen twice), and
    /// the training photos it was measured on (no print lattice or glasses).
    pub detail_contrast: Option<DetailContrast>,
    pub photos: Vec<PhotoRecord>,
}

/// `faceage-build photos`.
pub fn run(args: &PhotosArgs) -> Result<(), BuildError> {
    let base = load_model(&args.base)?;
    let (entries, skipped) = if let Some(manifest) = &args.manifest {
        (read_manifest(manifest, &args.images, &args.landmarks)?, Vec::new())
    } else if args.fgnet {
        list_fgnet(&args.images, &args.landmarks)?
    } else {
        return Err(BuildError::Invalid("give --fgnet or --manifest CSV".into()));
    };
    let options = PhotosOptions {
        min_age: args.min_age,
        split: SplitRule::parse(&args.test_subjects)?,
        texture_size: args.texture_size,
        texture_variance: args.texture_variance,
        delight: !args.no_delight,
        skin_test: (!args.no_skin_test)
            .then_some(SkinOptions { tolerance: args.skin_tolerance, ..SkinOptions::default() }),
        fgnet_landmarks: args.fgnet && args.manifest.is_none(),
        region: Some(args.region.clone()),
        donors: args.donors,
        donor_size: args.donor_size,
        texture_direction: args.texture_direction,
        shape_direction: args.shape_direction,
        lambda_left_out: args.lambda_left_out,
        typical_tolerance: (!args.no_typical_test).then_some(args.typical_tolerance),
        grey_chroma_unseen: !args.keep_grey_chroma,
        print_lattice_limit: args.print_lattice_limit,
        glasses_limit: args.glasses_limit,
        facial_hair_limit: args.facial_hair_limit,
        progress: true,
    };
    let (model, mut report) = build_from_photos(&base, &entries, &options)?;
    report.base = args.base.display().to_string();
    report.skipped.splice(0..0, skipped);
    save_model(&model, &args.out)?;
    crate::commands::write_json(&args.report, &report)?;
    eprintln!(
        "faceage-build: wrote {} ({} training / {} test photos, {} texture components; cross-validated MAE ({} left out) shape {:.2}, texture {:.2}, mean age {:.2} years; test MAE texture {})",
        args.out.display(),
        report.training_photos,
        report.test_photos,
        report.texture_components,
        match report.lambda_left_out {
            LeftOut::Subject => "subjects",
            LeftOut::Photo => "photos",
        },
        report.shape_loo_mae_years,
        report.texture_loo_mae_years,
        report.mean_age_loo_mae_years,
        report.test_mae_texture_years.map_or("-".into(), |m| format!("{m:.2}")),
    );
    eprintln!("faceage-build: the model ages with: {}", ageing_cues(&model).join(", "));
    if let Some(c) = &report.detail_contrast {
        let per_decade = |v: &[f32]| v.iter().map(|x| format!("{:+.3}", 10.0 * x)).collect::<Vec<_>>().join(" ");
        eprintln!(
            "faceage-build: fine-detail contrast per decade (ln energy, fine to coarse, {} photos of {} subjects): {} (± {}; surround {})",
            c.photos,
            c.subjects,
            per_decade(&c.log_energy_per_year),
            per_decade(&c.standard_error_per_year),
            per_decade(&c.surround_per_year),
        );
    }
    Ok(())
}

/// What [`build_from_photos`] does.
#[derive(Clone, Debug)]
pub struct PhotosOptions {
    pub min_age: f32,
    pub split: Option<SplitRule>,
    pub texture_size: u32,
    pub texture_variance: f64,
    pub delight: bool,
    /// Skin test of the extracted textures (see `process`).
    pub skin_test: Option<SkinOptions>,
    /// Landmark files are in FG-NET order (else iBUG .pts).
    pub fgnet_landmarks: bool,
    /// The region whose texture varies (see [`PhotosArgs::region`]); `None`: everywhere.
    pub region: Option<String>,
    /// Number of training photos kept as detail donors.
    pub donors: usize,
    /// Side of the donor textures (0: `texture_size`).
    pub donor_size: u32,
    pub texture_direction: DirectionKind,
    pub shape_direction: DirectionKind,
    /// What the ridge regressions' λ search leaves out.
    pub lambda_left_out: LeftOut,
    /// Robust distance from the population's colour beyond which a training photo's skin
    /// texel starts to count as unseen (see [`typical_weights`]); `None`: no such test.
    pub typical_tolerance: Option<f32>,
    /// A photo's missing colour (black and white, faded) counts as unseen chroma (see
    /// `complete_missing_chroma`).
    pub grey_chroma_unseen: bool,
    /// Donor candidates with a larger print-lattice share lose to clean ones (see
    /// [`crate::print_pattern`]).
    pub print_lattice_limit: f32,
    /// Donor candidates with a larger glasses-frame measure lose to ones without glasses
    /// (see [`crate::glasses`]).
    pub glasses_limit: f32,
    /// Photos whose beard zone is greyer than their cheeks by more than this count as
    /// unseen there (see `drop_facial_hair`).
    pub facial_hair_limit: f32,
    pub progress: bool,
}

/// Fits, extracts and builds; the returned model is `base` with a texture and age model.
pub fn build_from_photos(
    base: &Model,
    entries: &[PhotoEntry],
    options: &PhotosOptions,
) -> Result<(Model, PhotosReport), BuildError> {
    check_options(base, options)?;
    let size = options.texture_size;
    let fit_options = FitOptions { shape_components: base.shape.std_dev.len(), ..FitOptions::default() };
    // Where the skin test applies: eyes, brows and lips are not skin but are kept.
    let skin_region = feature_mask(base, size, size, 1.0);
    let FittedPhotos { mut kept, skipped } = fit_and_extract(base, entries, &fit_options, &skin_region, options);
    let kept_entries: Vec<PhotoEntry> = kept.iter().map(|(e, _)| e.clone()).collect();
    let (train, test) = split_by_subject(&kept_entries, options.split);
    if train.len() < 3 {
        return Err(BuildError::Invalid(format!("only {} usable training photos; at least 3 needed", train.len())));
    }
    let n_tex = size as usize * size as usize;
    let chroma_completed =
        if options.grey_chroma_unseen { complete_missing_chroma(&mut kept, &train, n_tex) } else { 0 };
    let beard_zones = crate::facial_hair::zones(base, size);
    let facial_hair = drop_facial_hair(&mut kept, beard_zones.as_ref(), size, &skin_region, options.facial_hair_limit);
    if let Some(tolerance) = options.typical_tolerance {
        drop_atypical_texels(&mut kept, &train, &skin_region, n_tex, tolerance)?;
    }

    let coverage = uv_coverage(&base.mesh, size);
    let fill = mean_fill(&kept, &train, &coverage, n_tex);
    let (region_name, mask) = region_mask(base, size, options.region.as_deref());
    let filled = |s: &Sample| -> Vec<f32> {
        (0..3 * n_tex)
            .map(|j| {
                let a = trust(s.weight[j / 3]) * mask[j / 3];
                a * s.texture[j] + (1.0 - a) * fill[j]
            })
            .collect()
    };

    let ages: Vec<f64> = train.iter().map(|&i| kept[i].0.age as f64).collect();
    let rows: Vec<f32> = train.iter().flat_map(|&i| filled(&kept[i].1)).collect();
    let pca = pca::fit(
        &DataMatrix::new(train.len(), 3 * n_tex, rows)?,
        &PcaOptions { variance_fraction: options.texture_variance, max_components: None },
        "texture PCA",
    )?;
    // Subject index of each training photo, for trends within subjects and the λ search.
    let train_subjects: Vec<usize> = {
        let names: BTreeSet<&str> = train.iter().map(|&i| kept[i].0.subject.as_str()).collect();
        let index = |name: &str| names.iter().position(|&n| n == name).unwrap_or(0);
        train.iter().map(|&i| index(&kept[i].0.subject)).collect()
    };
    let ridge_options = RidgeOptions::default();
    let regress = |w: &DMatrix<f64>| match options.lambda_left_out {
        LeftOut::Subject => ridge::fit_leaving_out(w, &ages, &train_subjects, &ridge_options),
        LeftOut::Photo => ridge::fit(w, &ages, &ridge_options),
    };
    let texture_fit = regress(&pca.coefficients)?;
    let k_shape = kept[train[0]].1.shape.len();
    let shape_w = DMatrix::from_fn(train.len(), k_shape, |r, c| kept[train[r]].1.shape[c] as f64);
    let shape_fit = regress(&shape_w)?;
    let mean_age = ages.iter().sum::<f64>() / ages.len() as f64;
    let texture_kind = usable_direction(options.texture_direction, &texture_fit, "texture", options.progress);
    let shape_kind = usable_direction(options.shape_direction, &shape_fit, "shape", options.progress);
    let mut texture_trend_in_model = None;
    let texture_direction = match texture_kind {
        // (`Base` was refused for the texture above.)
        DirectionKind::Ridge | DirectionKind::Base => texture_fit.direction.clone(),
        DirectionKind::Trend | DirectionKind::SubjectTrend => {
            let confidences: Vec<Vec<f32>> = train
                .iter()
                .map(|&i| kept[i].1.weight.iter().zip(&mask).map(|(&w, m)| trust(w) * m).collect())
                .collect();
            let samples: Vec<TexelSample> = train
                .iter()
                .zip(&confidences)
                .map(|(&i, c)| TexelSample { texture: &kept[i].1.texture, confidence: c, age: kept[i].0.age as f64 })
                .collect();
            let within = (texture_kind == DirectionKind::SubjectTrend).then_some(&train_subjects[..]);
            let per_year = median_slopes(&samples, n_tex, within)?;
            let mean_coefficients: Vec<f64> = pca.coefficients.column_iter().map(|c| c.mean()).collect();
            texture_trend_in_model = Some(share_in_model(&pca.model, &per_year));
            direction_from_trend(&pca.model, &per_year, &mean_coefficients, mean_age)?
        }
    };
    let mean_loo = mean_age_left_out_mae(&ages, &train_subjects, options.lambda_left_out);

    let predict = |d: &AgeDirection, c: &[f64]| -> f32 {
        (d.omega.iter().zip(c).map(|(&w, &x)| w as f64 * x).sum::<f64>() + d.intercept as f64) as f32
    };
    let seen_texels = coverage.iter().filter(|&&c| c > 0).count();
    let mut photos: Vec<PhotoRecord> = kept
        .iter()
        .zip(&facial_hair)
        .map(|((e, s), &grey_facial_hair)| PhotoRecord::of(e, s, grey_facial_hair, seen_texels, options))
        .collect();
    let mut err_tex = Vec::new();
    let mut err_shape = Vec::new();
    let mut err_mean = Vec::new();
    let mut err_trend = Vec::new();
    for &i in &test {
        let s = &kept[i].1;
        let c = pca::project(&pca.model, &filled(s));
        let pt = predict(&texture_fit.direction, &c);
        err_trend.push((predict(&texture_direction, &c) - kept[i].0.age).abs() as f64);
        let cs: Vec<f64> = s.shape.iter().map(|&v| v as f64).collect();
        let ps = predict(&shape_fit.direction, &cs);
        let age = kept[i].0.age;
        err_tex.push((pt - age).abs() as f64);
        err_shape.push((ps - age).abs() as f64);
        err_mean.push((mean_age - age as f64).abs());
        photos[i].test = true;
        photos[i].predicted_age_texture = Some(pt);
        photos[i].predicted_age_shape = Some(ps);
    }
    let mean = |v: &[f64]| (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64);
    let mut rms: Vec<f32> = kept.iter().map(|(_, s)| s.rms_px).collect();
    rms.sort_by(f32::total_cmp);
    let test_subjects: BTreeSet<String> = test.iter().map(|&i| kept[i].0.subject.clone()).collect();

    let shape_rows: Vec<Vec<f64>> =
        train.iter().map(|&i| kept[i].1.shape.iter().map(|&v| v as f64).collect()).collect();
    let shape_trend = coefficient_trend(&shape_rows, &ages, None);
    let mut shape_direction = match shape_kind {
        DirectionKind::Ridge => Some(shape_fit.direction.clone()),
        DirectionKind::Trend => shape_trend.clone(),
        DirectionKind::SubjectTrend => coefficient_trend(&shape_rows, &ages, Some(&train_subjects)),
        DirectionKind::Base => base.age.as_ref().map(|age| age.shape.clone()),
    }
    .ok_or_else(|| BuildError::Invalid("the training photos' shapes show no age trend".into()))?;
    // The length of the step the runtime takes for ten years.
    let per_decade = |d: &AgeDirection| {
        faceage::model_space::age_step(d, 10.0).iter().map(|&s| (s as f64).powi(2)).sum::<f64>().sqrt()
    };
    let shape_rate_within_subjects = rate_within_subjects(&shape_direction, &shape_w, &ages, &train_subjects);
    let texture_rate_within_subjects =
        rate_within_subjects(&texture_direction, &pca.coefficients, &ages, &train_subjects);
    shape_direction.omega.resize(base.shape.std_dev.len(), 0.0);
    let mut model = base.clone();
    model.meta.source = format!("{} + texture/age from {} photos", base.meta.source, train.len());
    model.meta.scan_count = train.len() as u32;
    model.meta.producer =
        format!("faceage-build {} photos, on a base by {}", env!("CARGO_PKG_VERSION"), base.meta.producer);
    model.texture = Some(TextureModel { width: size, height: size, linear: pca.model.clone(), coverage });
    model.age = Some(AgeModel { shape: shape_direction, texture: Some(texture_direction) });
    // Donors: real skin detail of training photos (see `DonorExtraction::donor`).
    let train_ages: Vec<f32> = train.iter().map(|&i| kept[i].0.age).collect();
    // A printed lattice or glasses frames would be transferred as skin detail: such photos
    // lose to any clean one near their age and are left out next to a clean donor.
    let is_flawed = |s: &Sample| {
        s.print_lattice.is_some_and(|l| l > options.print_lattice_limit)
            || s.glasses.is_some_and(|g| g > options.glasses_limit)
    };
    // The fine-detail contrast's age trend. A print lattice or glasses frames would count
    // as the face's detail (its measure leaves out the beard zone).
    let contrast_samples: Vec<ContrastSample> = train
        .iter()
        .zip(&train_subjects)
        .filter(|&(&i, _)| !is_flawed(&kept[i].1))
        .filter_map(|(&i, &subject)| {
            let energies = kept[i].1.band_energies.as_ref()?;
            Some(ContrastSample { subject, age: kept[i].0.age as f64, energies })
        })
        .collect();
    model.detail_contrast = contrast_trend::fit(&contrast_samples);
    let donor_quality: Vec<f32> = train.iter().map(|&i| kept[i].1.skin_shown).collect();
    let donor_flawed: Vec<bool> = train.iter().map(|&i| is_flawed(&kept[i].1)).collect();
    let donor_size = if options.donor_size == 0 { size } else { options.donor_size };
    let chosen =
        spread_over_age_by_quality(&train_ages, &donor_quality, &donor_flawed, options.donors, DONOR_AGE_WINDOW);
    let extraction = DonorExtraction {
        base,
        fit_options: &fit_options,
        options,
        size,
        donor_size,
        skin_region: if donor_size == size {
            skin_region.clone()
        } else {
            feature_mask(base, donor_size, donor_size, 1.0)
        },
        hair_zones: crate::facial_hair::zones(base, donor_size),
    };
    let bar = progress(options.progress && donor_size != size, chosen.len(), "donors");
    let donors: Vec<(Donor, DonorRecord)> = chosen
        .into_par_iter()
        .map(|r| {
            let (entry, sample) = &kept[train[r]];
            let texture_coefficients = pca.coefficients.row(r).iter().map(|&c| c as f32).collect();
            let donor = extraction.donor(entry, sample, facial_hair[train[r]], texture_coefficients);
            bar.inc(1);
            donor
        })
        .collect::<Result<_, BuildError>>()?;
    bar.finish_and_clear();
    let (donors, donor_records): (Vec<Donor>, Vec<DonorRecord>) = donors.into_iter().unzip();
    if !donors.is_empty() {
        let base_details = model.details.take();
        let (spots, wrinkles) = base_details.map_or((None, None), |d| (d.spots, d.wrinkles));
        model.details = Some(DetailModel { donors, spots, wrinkles });
    }

    let report = PhotosReport {
        base: String::new(),
        texture_size: size,
        min_age: options.min_age,
        split_rule: options.split,
        test_subjects: test_subjects.into_iter().collect(),
        training_photos: train.len(),
        test_photos: test.len(),
        chroma_completed_photos: chroma_completed,
        facial_hair_dropped_photos: photos.iter().filter(|p| p.beard_zone_dropped).count(),
        skipped,
        median_rms_px: rms.get(rms.len() / 2).copied().unwrap_or(f32::NAN),
        delit: options.delight,
        region: region_name,
        fill: format!(
            "texel = a·photo + (1−a)·weighted training mean, a = min(1, weight/{FULL_WEIGHT}) × region membership; never-seen texels: mean colour of all seen texels"
        ),
        texture_components: pca.model.std_dev.len(),
        texture_explained_variance: pca.explained_variance,
        shape_components: k_shape,
        shape_loo_mae_years: shape_fit.direction.loo_mae,
        shape_lambda: shape_fit.direction.lambda,
        lambda_left_out: options.lambda_left_out,
        texture_loo_mae_years: texture_fit.direction.loo_mae,
        texture_lambda: texture_fit.direction.lambda,
        mean_age_loo_mae_years: mean_loo,
        test_mae_texture_years: mean(&err_tex),
        texture_direction: texture_kind,
        shape_direction: shape_kind,
        ridge_without_age_signal: [("texture", &texture_fit), ("shape", &shape_fit)]
            .iter()
            .filter(|(_, fit)| fit.no_age_signal)
            .map(|(name, _)| name.to_string())
            .collect(),
        shape_step_per_decade_ridge: per_decade(&shape_fit.direction),
        shape_step_per_decade_trend: shape_trend.as_ref().map(per_decade),
        shape_rate_within_subjects,
        texture_rate_within_subjects,
        test_mae_stored_texture_direction_years: mean(&err_trend),
        texture_trend_in_model,
        test_mae_shape_years: mean(&err_shape),
        test_mae_mean_age_years: mean(&err_mean),
        donors: donor_records,
        detail_contrast: model.detail_contrast.clone(),
        photos,
    };
    Ok((model, report))
}

/// Refuses options the photos step cannot build with.
fn check_options(base: &Model, options: &PhotosOptions) -> Result<(), BuildError> {
    if options.texture_size == 0 {
        return Err(BuildError::Invalid("--texture-size must be at least 1".into()));
    }
    if options.texture_direction == DirectionKind::Base {
        return Err(BuildError::Invalid(
            "--texture-direction base: the photo model's texture model is its own, not the base's".into(),
        ));
    }
    if options.shape_direction == DirectionKind::Base && base.age.is_none() {
        return Err(BuildError::Invalid(format!(
            "--shape-direction base: the base model ({}) has no age direction; build it from scans with ages",
            base.meta.source
        )));
    }
    Ok(())
}

/// The photos [`fit_and_extract`] could use, and those it could not.
struct FittedPhotos {
    /// Each usable photo with its fit and texture, in the order of the entries.
    kept: Vec<(PhotoEntry, Sample)>,
    /// Each photo left out (its file name) and the reason.
    skipped: Vec<(String, String)>,
}

/// Fits the base model to each photo of `entries` at or above the minimum age and
/// extracts its texture (in parallel).
fn fit_and_extract(
    base: &Model,
    entries: &[PhotoEntry],
    fit_options: &FitOptions,
    skin_region: &[f32],
    options: &PhotosOptions,
) -> FittedPhotos {
    let (mut kept, mut skipped) = (Vec::new(), Vec::new());
    let mut used: Vec<&PhotoEntry> = Vec::new();
    for e in entries {
        if e.age < options.min_age {
            skipped.push((e.image.display().to_string(), format!("age {} below --min-age", e.age)));
        } else {
            used.push(e);
        }
    }
    let bar = progress(options.progress, used.len(), "fit + extract");
    let results: Vec<Result<Sample, String>> = used
        .par_iter()
        .map(|e| {
            let r = process(base, e, fit_options, options.texture_size, skin_region, options);
            bar.inc(1);
            r
        })
        .collect();
    bar.finish_and_clear();
    for (e, r) in used.into_iter().zip(results) {
        match r {
            Ok(s) => kept.push((e.clone(), s)),
            Err(reason) => skipped.push((e.image.display().to_string(), reason)),
        }
    }
    FittedPhotos { kept, skipped }
}

/// The weighted mean texture of the `train` photos (`3 × n_tex` values), the fill of
/// texels a photo does not show; texels no training photo shows take the mean colour of
/// all seen texels, those off the UV chart (`coverage` 0) zero.
fn mean_fill(kept: &[(PhotoEntry, Sample)], train: &[usize], coverage: &[u8], n_tex: usize) -> Vec<f32> {
    let (sum, norm) = train.iter().fold((vec![0.0f64; 3 * n_tex], vec![0.0f64; n_tex]), |(mut s, mut n), &i| {
        let sample = &kept[i].1;
        for t in 0..n_tex {
            let w = sample.weight[t] as f64;
            n[t] += w;
            for k in 0..3 {
                s[3 * t + k] += w * sample.texture[3 * t + k] as f64;
            }
        }
        (s, n)
    });
    let total: f64 = norm.iter().sum();
    let global: Vec<f64> = (0..3).map(|k| (0..n_tex).map(|t| sum[3 * t + k]).sum::<f64>() / total.max(1e-12)).collect();
    (0..3 * n_tex)
        .map(|j| {
            let t = j / 3;
            if coverage[t] == 0 {
                0.0
            } else if norm[t] > 0.0 {
                (sum[j] / norm[t]) as f32
            } else {
                global[j % 3] as f32
            }
        })
        .collect()
}

impl PhotoRecord {
    /// The report's record of a kept photo (`seen_texels`: the texels on the UV chart);
    /// the test flag and the predicted ages are set later, for test photos.
    fn of(
        e: &PhotoEntry,
        s: &Sample,
        grey_facial_hair: Option<f32>,
        seen_texels: usize,
        options: &PhotosOptions,
    ) -> Self {
        PhotoRecord {
            image: e.image.display().to_string(),
            subject: e.subject.clone(),
            age: e.age,
            test: false,
            rms_px: s.rms_px,
            seen_fraction: s.weight.iter().filter(|&&w| w > 0.0).count() as f32 / seen_texels.max(1) as f32,
            print_lattice: s.print_lattice,
            glasses: s.glasses,
            colour_share: s.colour_share,
            grey_facial_hair,
            beard_zone_dropped: grey_facial_hair.is_some_and(|g| g > options.facial_hair_limit),
            predicted_age_texture: None,
            predicted_age_shape: None,
        }
    }
}

/// What extracting a detail donor needs: the base model and its fit, the texture model's
/// size and the donors' (extracted again when larger), the skin region and the beard
/// zones at the donors' size.
struct DonorExtraction<'a> {
    base: &'a Model,
    fit_options: &'a FitOptions,
    options: &'a PhotosOptions,
    size: u32,
    donor_size: u32,
    skin_region: Vec<f32>,
    hair_zones: Option<Zones>,
}

impl DonorExtraction<'_> {
    /// The donor of a training photo: real skin detail. The texels the photo does not show
    /// are filled smoothly from its own colours (no step at the edge of what it shows) and
    /// marked by its confidence, so the runtime transfers nothing from them.
    /// `grey_facial_hair` is the texture size's measure of the photo's stubble.
    fn donor(
        &self,
        entry: &PhotoEntry,
        sample: &Sample,
        grey_facial_hair: Option<f32>,
        texture_coefficients: Vec<f32>,
    ) -> Result<(Donor, DonorRecord), BuildError> {
        let (options, size, donor_size) = (self.options, self.size, self.donor_size);
        let id = entry.image.file_stem().map_or_else(|| entry.subject.clone(), |s| s.to_string_lossy().into());
        let failed = |e: String| BuildError::Invalid(format!("donor {id} ({}): {e}", entry.image.display()));
        let (texture, mut confidence) = if donor_size == size {
            (sample.texture.clone(), sample.confidence())
        } else {
            // The same fit, extracted finer. Detail only where both sizes see skin:
            // the model-size confidence also holds the typical-colour test.
            let fine =
                process(self.base, entry, self.fit_options, donor_size, &self.skin_region, options).map_err(failed)?;
            let coarse = resized_scalar(&sample.confidence(), size, size, donor_size, donor_size);
            let confidence = fine.confidence().iter().zip(&coarse).map(|(a, b)| a.min(*b)).collect();
            (fine.texture, confidence)
        };
        let photo = LinearImage::from_interleaved(donor_size, donor_size, &texture);
        let texture = push_pull_fill(&photo, &confidence).map_err(|e| failed(e.to_string()))?;
        // Stubble or a grey moustache is no skin detail: nothing from the beard zone.
        // Measured again at the donor's size where the texture size's test did not
        // find it; either way the zone is cleared at the donor's size, since the
        // texture size's zone, resampled, leaves its edge texels.
        let photo_grey = grey_facial_hair.filter(|&g| g > options.facial_hair_limit);
        let grey_facial_hair = photo_grey.or_else(|| {
            self.hair_zones.as_ref().filter(|_| sample.colour_share >= MIN_COLOUR_SHARE).and_then(|z| {
                let shown: Vec<f32> = confidence.iter().zip(&self.skin_region).map(|(c, m)| c * m).collect();
                greyness(&photo, &shown, z)
            })
        });
        let beard_zone_dropped = grey_facial_hair.is_some_and(|g| g > options.facial_hair_limit);
        if let Some(z) = self.hair_zones.as_ref().filter(|_| beard_zone_dropped) {
            confidence.iter_mut().zip(&z.beard_soft).for_each(|(c, b)| *c *= 1.0 - b);
        }
        let record = DonorRecord { id: id.clone(), age: entry.age, grey_facial_hair, beard_zone_dropped };
        let donor = Donor {
            id,
            age: entry.age,
            shape_coefficients: sample.shape.clone(),
            texture_coefficients,
            texture,
            confidence,
            wrinkles: vec![],
            wrinkle_source: "none".into(),
        };
        Ok((donor, record))
    }
}

/// Share of the skin region a photo shows as skin, from its texel weights.
fn skin_shown(weight: &[f32], skin_region: &[f32]) -> f32 {
    let region_total: f32 = skin_region.iter().sum();
    if region_total <= 0.0 {
        return 0.0;
    }
    let shown: f32 = skin_region.iter().zip(weight).map(|(m, &w)| m * trust(w)).sum();
    shown / region_total
}

/// Skin texels of the training photos that show what most photos do not show there (see
/// [`typical_weights`]) lose their weight like unseen ones, so a moustache or glasses
/// enter neither the texture model, the age direction nor a donor. On FG-NET the texture
/// age direction drew a moustache and glasses frames at +20 years with tolerance 3 and
/// still faintly with 2; at 1.5 they are gone up to +40 (`figures`, `texture_age.png`).
fn drop_atypical_texels(
    kept: &mut [(PhotoEntry, Sample)],
    train: &[usize],
    skin_region: &[f32],
    n_tex: usize,
    tolerance: f32,
) -> Result<(), BuildError> {
    let confidences: Vec<Vec<f32>> = train.iter().map(|&i| kept[i].1.confidence()).collect();
    let reference: Vec<Vec<f32>> =
        confidences.iter().map(|c| c.iter().zip(skin_region).map(|(c, m)| c * m).collect()).collect();
    let samples: Vec<TexelSample> = train
        .iter()
        .zip(&confidences)
        .map(|(&i, c)| TexelSample { texture: &kept[i].1.texture, confidence: c, age: kept[i].0.age as f64 })
        .collect();
    let typical = typical_weights(&samples, &reference, n_tex, tolerance)?;
    for (&i, w) in train.iter().zip(&typical) {
        let sample = &mut kept[i].1;
        for ((weight, t), m) in sample.weight.iter_mut().zip(w).zip(skin_region) {
            *weight *= 1.0 - m + m * t;
        }
        // Donors are chosen by this: a moustache or glasses now count as not shown.
        sample.skin_shown = skin_shown(&sample.weight, skin_region);
    }
    Ok(())
}

/// Colour photos whose beard zone is greyer than their cheeks by more than `limit`
/// (stubble, a grey moustache; see [`crate::facial_hair`]) lose their weight there like
/// unseen texels. Facial hair is no skin, and FG-NET's men grow it between their first
/// and their later adult photos: the texture age direction within subjects had drawn a
/// grey-green stubble band round every aged mouth, women's included (003A35 at +30).
/// Returns each photo's greyness (`None`: not tested).
fn drop_facial_hair(
    kept: &mut [(PhotoEntry, Sample)],
    zones: Option<&Zones>,
    size: u32,
    skin_region: &[f32],
    limit: f32,
) -> Vec<Option<f32>> {
    let Some(zones) = zones else {
        return vec![None; kept.len()];
    };
    kept.par_iter_mut()
        .map(|(_, sample)| {
            if sample.colour_share < MIN_COLOUR_SHARE {
                return None;
            }
            let texture = LinearImage::from_interleaved(size, size, &sample.texture);
            let shown: Vec<f32> = sample.confidence().iter().zip(skin_region).map(|(c, m)| c * m).collect();
            let grey = greyness(&texture, &shown, zones);
            if grey.is_some_and(|g| g > limit) {
                sample.weight.iter_mut().zip(&zones.beard_soft).for_each(|(w, b)| *w *= 1.0 - b);
                sample.skin_shown = skin_shown(&sample.weight, skin_region);
            }
            grey
        })
        .collect()
}

/// Fit + extract of one photo; `Err` is the reason it is skipped. Texels of the skin
/// region that show something else (hair over the forehead, a beard, a hand; see
/// [`skin_likelihood`]) lose their weight: they are filled like unseen ones, so neither
/// the texture PCA nor a donor carries them.
fn process(
    base: &Model,
    e: &PhotoEntry,
    fit_options: &FitOptions,
    size: u32,
    skin_region: &[f32],
    options: &PhotosOptions,
) -> Result<Sample, String> {
    let photo = read_photo(&e.image).map_err(|err| format!("cannot read photo: {err}"))?;
    let dims = Some((photo.width, photo.height));
    let landmarks = if options.fgnet_landmarks { read_fgnet_pts(&e.landmarks, dims) } else { read_pts(&e.landmarks) }
        .map_err(|err| format!("landmarks: {err}"))?;
    let fit = fit_landmarks(base, &landmarks, photo.width, photo.height, fit_options)
        .map_err(|err| format!("landmark fit: {err}"))?;
    let face = fitted_positions(base, &fit.shape_coefficients, &fit.expression_coefficients);
    let light = if options.delight {
        Some(estimate_photo_light(base, &photo, &fit.camera, &face).map_err(|err| format!("light: {err}"))?)
    } else {
        None
    };
    let tex = extract_texture(base, &photo, &fit.camera, &face, size, light.as_ref());
    if !tex.weight.iter().any(|&w| w > 0.0) {
        return Err("no texel of the fitted face is visible".into());
    }
    let cap = if options.delight { MAX_DELIT } else { f32::INFINITY };
    let texture: Vec<f32> = tex.image.pixels.iter().flatten().map(|v| v.clamp(0.0, cap)).collect();
    if texture.iter().any(|v| !v.is_finite()) {
        return Err("extracted texture is not finite".into());
    }
    let mut weight = tex.weight;
    if let Some(skin_options) = &options.skin_test {
        let reference: Vec<f32> = skin_region.iter().zip(&weight).map(|(m, &w)| m * trust(w)).collect();
        let skin = skin_likelihood(&tex.image, &reference, skin_options);
        for ((w, m), s) in weight.iter_mut().zip(skin_region).zip(&skin) {
            *w *= 1.0 - m + m * s;
        }
    }
    let skin_shown = skin_shown(&weight, skin_region);
    // Flaws a donor would pass on, measured on the photo itself.
    let luma: Vec<f32> = photo.pixels.iter().map(|&p| luminance(p)).collect();
    let (width, height) = (photo.width as usize, photo.height as usize);
    let n = landmarks.len().max(1) as f32;
    let centre = landmarks.iter().fold((0.0, 0.0), |(x, y), p| (x + p[0] / n, y + p[1] / n));
    let print_lattice = lattice_share(&luma, width, height, centre);
    let glasses = frame_measure(&luma, width, height, &landmarks);
    let colour_share = colour_share(inner_face_pixels(&photo, &landmarks));
    let band_energies = faceage::details::contrast::measure(&photo, &landmarks);
    Ok(Sample {
        rms_px: fit.rms_px,
        shape: fit.shape_coefficients,
        texture,
        weight,
        skin_shown,
        print_lattice,
        glasses,
        colour_share,
        band_energies,
    })
}

/// The photo's pixels in the bounding box of the landmarks from the eyes down (iBUG 36–67:
/// eyes, nose, mouth, the cheeks between them), or of all landmarks when there are fewer:
/// mostly skin, without hair or background.
fn inner_face_pixels<'a>(photo: &'a LinearImage, landmarks: &[[f32; 2]]) -> impl Iterator<Item = [f32; 3]> + 'a {
    let inner = if landmarks.len() == 68 { &landmarks[36..] } else { landmarks };
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for p in inner {
        (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
    }
    let width = photo.width as usize;
    let clamp = |v: f32, len: u32| (v.max(0.0) as usize).min(len as usize);
    let (xs, ys) =
        (clamp(x0, photo.width)..clamp(x1 + 1.0, photo.width), clamp(y0, photo.height)..clamp(y1 + 1.0, photo.height));
    ys.flat_map(move |y| xs.clone().map(move |x| photo.pixels[y * width + x]))
}

/// Completes the colour that black-and-white and faded photos do not show. Chroma (colour
/// over luminance) is unseen in a photo of colour share `s` < 1 the way a hidden texel is:
/// each texel becomes `s·own + (1 − s)·luminance·typical chroma`, the typical chroma being
/// the training colour photos' (weighted by trust × colour share). Without it the
/// per-texel age trend learns that older photos are more often in colour (more chroma
/// contrast: redder lips and cheeks, greener elsewhere) and paints that onto every aged
/// face. Returns how many photos changed; none when no training photo has colour.
fn complete_missing_chroma(kept: &mut [(PhotoEntry, Sample)], train: &[usize], n_tex: usize) -> usize {
    let mut colour = vec![0.0f64; 3 * n_tex];
    let mut brightness = vec![0.0f64; n_tex];
    for &i in train {
        let s = &kept[i].1;
        for t in 0..n_tex {
            let w = (trust(s.weight[t]) * s.colour_share) as f64;
            let p = &s.texture[3 * t..3 * t + 3];
            brightness[t] += w * luminance([p[0], p[1], p[2]]) as f64;
            for k in 0..3 {
                colour[3 * t + k] += w * p[k] as f64;
            }
        }
    }
    let total: f64 = brightness.iter().sum();
    if total <= 0.0 {
        return 0;
    }
    let global: Vec<f64> = (0..3).map(|k| (0..n_tex).map(|t| colour[3 * t + k]).sum::<f64>() / total).collect();
    // Per texel, the typical colour per unit luminance (the global one where no colour photo looks).
    let chroma: Vec<f32> = (0..3 * n_tex)
        .map(|j| if brightness[j / 3] > 1e-9 { colour[j] / brightness[j / 3] } else { global[j % 3] } as f32)
        .collect();
    let mut completed = 0;
    for (_, s) in kept.iter_mut().filter(|(_, s)| s.colour_share < 1.0) {
        let share = s.colour_share;
        for (t, p) in s.texture.chunks_exact_mut(3).enumerate() {
            let l = luminance([p[0], p[1], p[2]]);
            for k in 0..3 {
                p[k] = share * p[k] + (1.0 - share) * l * chroma[3 * t + k];
            }
        }
        completed += 1;
    }
    completed
}

/// Per texel, how much it belongs to the region (interpolated vertex membership), and the
/// region's name; all ones when no region of the wanted name (or a fallback) has vertices.
fn region_mask(model: &Model, size: u32, wanted: Option<&str>) -> (String, Vec<f32>) {
    let n = size as usize * size as usize;
    let Some(wanted) = wanted else { return ("all".into(), vec![1.0; n]) };
    let Some(region) = model.mesh.first_region(&[wanted, "face", "skin"]) else {
        return ("all".into(), vec![1.0; n]);
    };
    let mut member = vec![[0.0f32]; model.mesh.vertex_count as usize];
    for &v in &region.vertices {
        if let Some(m) = member.get_mut(v as usize) {
            *m = [1.0];
        }
    }
    let raster = rasterize_uv(&model.mesh.uvs, &model.mesh.uv_triangles, size, size);
    let mask = (0..n)
        .map(|i| match raster.triangle[i] {
            NO_TRIANGLE => 0.0,
            t => model.mesh.triangles.get(t as usize).map_or(0.0, |tri| {
                tri.iter().zip(raster.bary[i]).map(|(&v, b)| b * member.get(v as usize).map_or(0.0, |m| m[0])).sum()
            }),
        })
        .collect();
    (region.name.clone(), mask)
}

fn progress(enabled: bool, len: usize, message: &'static str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} {elapsed} (eta {eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message);
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn photos_moving_half_the_step_per_year_have_rate_one_half() {
        // Each subject's own offset plus 1 × v per year; the direction steps 2 × v per year.
        let v = [0.3, -0.4, 0.0];
        let norm2: f64 = v.iter().map(|x| x * x).sum();
        let direction = AgeDirection {
            omega: v.iter().map(|x| (x / (2.0 * norm2)) as f32).collect(),
            intercept: 0.0,
            lambda: 1.0,
            loo_mae: 0.0,
            loo_curve: Vec::new(),
        };
        let (ages, subjects) = ([20.0, 30.0, 45.0, 25.0, 60.0], [0, 0, 0, 1, 1]);
        let offsets = [[5.0, 1.0, -2.0], [-3.0, 7.0, 4.0]];
        let w = DMatrix::from_fn(5, 3, |r, c| offsets[subjects[r]][c] + ages[r] * v[c]);
        let rate = rate_within_subjects(&direction, &w, &ages, &subjects).unwrap();
        assert!((rate - 0.5).abs() < 1e-5, "rate {rate}");
        assert_eq!(rate_within_subjects(&direction, &w, &[30.0; 5], &subjects), None);
    }

    #[test]
    fn the_mean_age_is_left_out_as_the_lambda_search_leaves_photos_out() {
        let ages = [20.0, 30.0, 40.0, 50.0, 70.0];
        let subjects = [0, 0, 1, 1, 2];
        let n = ages.len() as f64;
        let mean = ages.iter().sum::<f64>() / n;
        let by_photo = ages.iter().map(|a| (a - mean).abs() * n / (n - 1.0)).sum::<f64>() / n;
        assert!((mean_age_left_out_mae(&ages, &subjects, LeftOut::Photo) - by_photo).abs() < 1e-12);
        // Subject 0 is predicted by the mean of 40, 50, 70; subject 1 by 20, 30, 70; 2 by 20…50.
        let others = [160.0 / 3.0, 120.0 / 3.0, 35.0];
        let by_subject = [(20.0, 0), (30.0, 0), (40.0, 1), (50.0, 1), (70.0, 2)]
            .iter()
            .map(|&(a, s): &(f64, usize)| (a - others[s]).abs())
            .sum::<f64>()
            / n;
        assert!((mean_age_left_out_mae(&ages, &subjects, LeftOut::Subject) - by_subject).abs() < 1e-12);
    }

    fn sample(texture: Vec<f32>, colour_share: f32) -> (PhotoEntry, Sample) {
        let texels = texture.len() / 3;
        let entry = PhotoEntry {
            image: "x.png".into(),
            landmarks: "x.pts".into(),
            subject: "s".into(),
            subject_id: None,
            age: 30.0,
        };
        let sample = Sample {
            rms_px: 1.0,
            shape: vec![],
            texture,
            weight: vec![FULL_WEIGHT; texels],
            skin_shown: 1.0,
            print_lattice: None,
            glasses: None,
            colour_share,
            band_energies: None,
        };
        (entry, sample)
    }

    #[test]
    fn a_stubbled_beard_zone_counts_as_unseen_and_a_clean_or_grey_photos_does_not() {
        // 16 × 16 texels: the left half cheeks, the right half the beard zone.
        let size = 16usize;
        let beard: Vec<bool> = (0..size * size).map(|i| i % size >= size / 2).collect();
        let zones = Zones {
            beard_soft: beard.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(),
            cheeks: beard.iter().map(|&b| !b).collect(),
            beard,
        };
        let cheek = [0.6f32, 0.4, 0.3];
        let texture = |beard_colour: [f32; 3]| -> Vec<f32> {
            zones.beard.iter().flat_map(|&b| if b { beard_colour } else { cheek }).collect()
        };
        let mut kept = vec![
            sample(texture([0.45, 0.4, 0.35]), 1.0), // stubble: greyer than the cheeks
            sample(texture([0.62, 0.38, 0.3]), 1.0), // clean skin, a little redder
            sample(vec![0.5; 3 * size * size], 0.0), // black and white: cannot be told
        ];
        let skin_region = vec![1.0f32; size * size];
        let grey = drop_facial_hair(&mut kept, Some(&zones), size as u32, &skin_region, 0.005);
        assert!(grey[0].is_some_and(|g| g > 0.05), "{grey:?}");
        assert!(grey[1].is_some_and(|g| g < 0.0), "{grey:?}");
        assert_eq!(grey[2], None);
        for (t, &b) in zones.beard.iter().enumerate() {
            assert_eq!(kept[0].1.weight[t], if b { 0.0 } else { FULL_WEIGHT }, "texel {t}");
            assert_eq!(kept[1].1.weight[t], FULL_WEIGHT);
            assert_eq!(kept[2].1.weight[t], FULL_WEIGHT);
        }
        assert!((kept[0].1.skin_shown - 0.5).abs() < 1e-6, "{}", kept[0].1.skin_shown);
        // No zones (a model without 68 landmarks): nothing tested.
        assert_eq!(drop_facial_hair(&mut kept, None, size as u32, &skin_region, 0.005), vec![None; 3]);
    }

    #[test]
    fn missing_chroma_takes_the_colour_photos_chroma_under_its_own_luminance() {
        // Two texels; colour photos: lips-red texel 0, skin texel 1. A black-and-white photo
        // and a half-faded one, both with their own brightness.
        let red = [0.9f32, 0.3, 0.3];
        let skin = [0.8f32, 0.6, 0.5];
        let colour = |scale: f32| red.iter().chain(&skin).map(|v| v * scale).collect::<Vec<f32>>();
        let grey: Vec<f32> = vec![0.4, 0.4, 0.4, 0.7, 0.7, 0.7];
        let faded: Vec<f32> = vec![0.6, 0.4, 0.4, 0.7, 0.65, 0.6];
        let mut kept = vec![
            sample(colour(1.0), 1.0),
            sample(colour(0.5), 1.0),
            sample(grey.clone(), 0.0),
            sample(faded.clone(), 0.5),
        ];
        // The faded photo is a test photo: completed, but not part of the typical chroma.
        let completed = complete_missing_chroma(&mut kept, &[0, 1, 2], 2);
        assert_eq!(completed, 2);
        assert_eq!(kept[0].1.texture, colour(1.0), "colour photos keep their colour");
        let chroma = |p: &[f32]| -> Vec<f32> { p.iter().map(|v| v / luminance([p[0], p[1], p[2]])).collect() };
        for (t, typical) in [red, skin].iter().enumerate() {
            let done = &kept[2].1.texture[3 * t..3 * t + 3];
            let l = luminance([done[0], done[1], done[2]]);
            assert!((l - grey[3 * t]).abs() < 1e-5, "texel {t}: luminance {l} changed");
            for (a, b) in chroma(done).iter().zip(chroma(typical)) {
                assert!(
                    (a - b).abs() < 1e-4,
                    "texel {t}: chroma {:?} against the colour photos' {:?}",
                    chroma(done),
                    chroma(typical)
                );
            }
            // Half faded: half its own colour, half the typical chroma at its luminance.
            let own = &faded[3 * t..3 * t + 3];
            let l = luminance([own[0], own[1], own[2]]);
            let typical_chroma = chroma(typical);
            for ((done, own), typical) in kept[3].1.texture[3 * t..3 * t + 3].iter().zip(own).zip(typical_chroma) {
                assert!((done - (0.5 * own + 0.5 * l * typical)).abs() < 1e-5);
            }
        }
        // No colour photo among the training photos: nothing to complete from.
        let mut grey_only = vec![sample(grey.clone(), 0.0), sample(grey, 0.0)];
        assert_eq!(complete_missing_chroma(&mut grey_only, &[0, 1], 2), 0);
        assert_eq!(grey_only[0].1.texture[0], 0.4);
    }
}
