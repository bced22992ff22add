//! `faceage-build fit-eval`: reconstruction errors of the photo fit on synthetic renders
//! (thesis §4.3.3, Table 4.2).
//!
//! Random faces (shape and texture coefficients ~ N(0, 1) on the leading components) are
//! rendered with full ray-traced self-shadowing under a side light, their landmarks taken
//! from the projected landmark vertices plus Gaussian noise, and fitted twice: landmark fit
//! plus [`faceage::fit_photo::fit_photometric`] with the local (unshadowed) transfer and
//! with MoMo-PRT. The issue names this `faceage fit-eval`; it lives in the builder because
//! the ground-truth renders need the full ray-traced PRT bake, which only the builder has
//! (the runtime stays lean: no ray tracer).
//!
//! Error measures per face, averaged over faces:
//! - shape: RMS distance over all vertices between fitted and true shape, same model frame
//!   (nothing removed), in model units and in mm. The photometric stage does not refine the
//!   shape, so it is the landmark fit's and equal for both variants.
//! - texture: RMS albedo error (linear RGB) over the covered texels of the texture model.
//! - illumination: RMS difference of the shading the fitted and true lights give over the
//!   front hemisphere of normals (model frame, z ≥ 0, 512 Fibonacci directions). The raw
//!   SH coefficient RMS is `illumination_sh`; it is dominated by combinations a face cannot
//!   show (on one hemisphere Y₀₀, Y₁₀ and Y₂₀ are nearly collinear).
//! - image: RMS RGB error of the re-render (fitted shape, camera, light, albedo and
//!   transfer) against the photo over the pixels both renders cover.
//!
//! With `--photos DIR --landmarks DIR` (FG-NET `NNNAyy.JPG` images and `NNNayy.pts` manual
//! points) it also measures real photos of the FG-NET test subjects (odd ids): the automatic
//! landmarks against the manual ones (`landmarks.nme`, [`faceage_formats::landmarks::nme`])
//! and the photometric fit's image error with the manual and with the automatic landmarks
//! (`photos.image_rms_manual`, `photos.image_rms_auto`), see [`evaluate_photos`].

use crate::error::BuildError;
use crate::phantom::fields::stream;
use crate::prt::bake::{bake_transfer, BakeOptions};
use crate::prt::eval::{framing_camera, side_light};
use faceage::fit::{fit_landmarks, FitOptions, LandmarkFit};
use faceage::fit_photo::{fit_photometric, PhotoFit, PhotoFitOptions};
use faceage::fit_refine::{refine_shape, RefineOptions};
use faceage::landmarking::{auto_landmarks_gray, GrayImage, ShapePredictor, DEFAULT_MODEL_PATH};
use faceage::model_space::{fitted_positions, instance, positions};
use faceage::prt::{local_transfer, shade, transfer};
use faceage::render::{rasterize, vertex_normals, Camera, ShLight};
use faceage_formats::image::LinearImage;
use faceage_formats::landmarks::{nme, read_fgnet_pts};
use faceage_formats::model::Model;
use indicatif::{ProgressBar, ProgressStyle};
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Purpose tags of the evaluation's random numbers.
const PURPOSE_FACE: u64 = 0x4649_5445;
const PURPOSE_NOISE: u64 = 0x4649_4e4f;
const BACKGROUND: [f32; 3] = [0.1, 0.1, 0.1];

/// `faceage-build fit-eval`.
#[derive(clap::Args, Clone, Debug)]
pub struct FitEvalArgs {
    /// Model file (with a texture model; with PRT maps for the "prt" rows).
    #[arg(long)]
    pub model: PathBuf,
    /// JSON report to write.
    #[arg(long)]
    pub report: PathBuf,
    /// Random faces to render and fit (0 skips the synthetic part; needs `--photos`).
    #[arg(long, default_value_t = 20)]
    pub faces: usize,
    /// Rays per vertex of the ground-truth self-shadowing bake.
    #[arg(long, default_value_t = 256)]
    pub rays: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Side of the square renders, pixels.
    #[arg(long, default_value_t = 512)]
    pub image_size: u32,
    /// FG-NET photos folder (`NNNAyy.JPG`): adds the real-photo measures (test subjects).
    #[arg(long, requires = "landmarks")]
    pub photos: Option<PathBuf>,
    /// FG-NET manual landmarks folder (`NNNayy.pts`), for `--photos`.
    #[arg(long, requires = "photos")]
    pub landmarks: Option<PathBuf>,
    /// At most this many FG-NET test photos, taken round-robin over the subjects.
    #[arg(long)]
    pub photo_limit: Option<usize>,
    /// Only FG-NET photos at this age or older.
    #[arg(long, default_value_t = 0)]
    pub photo_min_age: u32,
    /// Shape refinement on the image error (`local`/`prt` then refined, the `*_unrefined`
    /// keys the landmark fit of the same run): by default only for models with a texture
    /// model (see `RefineOptions::enabled`); this flag forces it also without one.
    #[arg(long)]
    pub refine: bool,
    /// dlib's 68-point shape predictor for the automatic landmarks.
    #[arg(long, default_value = DEFAULT_MODEL_PATH)]
    pub predictor: PathBuf,
}

/// Options of [`evaluate_fits`].
#[derive(Clone, Debug)]
pub struct FitEvalOptions {
    pub faces: usize,
    pub rays: usize,
    pub seed: u64,
    pub image_size: u32,
    /// Shape components drawn at random and fitted.
    pub shape_components: usize,
    /// Texture components drawn at random and fitted.
    pub texture_components: usize,
    /// Yaw of the renders is uniform in ± this, degrees.
    pub max_yaw_degrees: f32,
    /// Standard deviation of the landmark noise, pixels.
    pub landmark_noise_px: f32,
    /// Shape refinement on the image error (`enabled: false` reports the landmark fit).
    pub refine: RefineOptions,
    pub progress: bool,
}

impl Default for FitEvalOptions {
    fn default() -> Self {
        Self {
            faces: 20,
            rays: 256,
            seed: 1,
            image_size: 512,
            shape_components: 20,
            texture_components: 40,
            max_yaw_degrees: 10.0,
            landmark_noise_px: 0.5,
            refine: RefineOptions::default(),
            progress: true,
        }
    }
}

/// The errors of one fit variant (one face, or the mean over faces).
#[derive(Clone, Debug, Default, Serialize)]
pub struct FitErrors {
    /// Model units.
    pub shape: f64,
    /// Millimetres (null when the model's unit is unknown).
    pub shape_mm: Option<f64>,
    /// Null when the model has no texture model.
    pub texture: Option<f64>,
    pub illumination: f64,
    pub illumination_sh: f64,
    pub image: f64,
    /// Landmark fit plus photometric fit.
    pub seconds_per_fit: f64,
}

/// One face.
#[derive(Clone, Debug, Serialize)]
pub struct FaceRow {
    pub index: usize,
    pub yaw_degrees: f32,
    pub landmark_rms_px: f32,
    pub samples: usize,
    pub local: FitErrors,
    pub prt: Option<FitErrors>,
    /// The same fits without the shape refinement, measured in the same run.
    pub local_unrefined: FitErrors,
    pub prt_unrefined: Option<FitErrors>,
}

/// The report of `faceage-build fit-eval`.
#[derive(Clone, Debug, Serialize)]
pub struct FitEvalReport {
    pub faces: usize,
    pub image_size: u32,
    pub rays_per_vertex: usize,
    pub seed: u64,
    pub units: String,
    pub vertices: usize,
    pub shape_components: usize,
    pub texture_components: usize,
    pub light: String,
    pub measures: String,
    pub local: FitErrors,
    pub prt: Option<FitErrors>,
    /// `local` and `prt` without the shape refinement (same faces, same run).
    pub local_unrefined: FitErrors,
    pub prt_unrefined: Option<FitErrors>,
    /// Whether `local` and `prt` include the shape refinement.
    pub refined: bool,
    /// Why the "prt" rows are missing.
    pub prt_skipped: Option<String>,
    pub rows: Vec<FaceRow>,
    pub threads: usize,
    pub total_seconds: f64,
}

/// The JSON report: the synthetic part's keys at the top level, plus the FG-NET parts.
#[derive(Serialize)]
struct Report<'a> {
    #[serde(flatten)]
    synthetic: Option<&'a FitEvalReport>,
    landmarks: Option<&'a LandmarkEval>,
    photos: Option<&'a PhotoEval>,
}

/// Runs `faceage-build fit-eval`.
pub fn run(args: &FitEvalArgs) -> Result<(), BuildError> {
    // Check the photo inputs before the long synthetic part.
    let fgnet = match (&args.photos, &args.landmarks) {
        (Some(photos), Some(landmarks)) => {
            let list = fgnet_test_photos(photos, landmarks, args.photo_min_age, args.photo_limit)?;
            Some((list, ShapePredictor::load(&args.predictor).map_err(|e| BuildError::Invalid(e.to_string()))?))
        }
        (None, None) => None,
        _ => return Err(BuildError::Invalid("fit-eval: --photos and --landmarks go together".into())),
    };
    if args.faces == 0 && fgnet.is_none() {
        return Err(BuildError::Invalid("fit-eval: --faces 0 leaves nothing to measure without --photos".into()));
    }
    let model = faceage_formats::container::load_model(&args.model)?;
    let (landmarks, photos) =
        match &fgnet {
            Some((list, predictor)) => {
                let refine = RefineOptions { without_texture: args.refine, ..RefineOptions::default() };
                let options = PhotoEvalOptions { progress: true, refine, ..PhotoEvalOptions::default() };
                let (mut l, p) = evaluate_photos(&model, list, predictor, &options)?;
                l.predictor = args.predictor.display().to_string();
                eprintln!(
                "FG-NET: {} test photos, face found in {}; NME {:.4} (inner 51 points {:.4}); image RMS manual {:.4} \
                 (unrefined {:.4}), auto {:.4}; landmark RMS manual {:.2} px (unrefined {:.2}); {:.3} s/fit, \
                 {:.3} s/auto landmarks",
                p.photos, l.photos, l.nme, l.nme_inner, p.image_rms_manual, p.image_rms_manual_unrefined,
                p.image_rms_auto, p.landmark_rms_px_manual, p.landmark_rms_px_manual_unrefined, p.seconds_per_fit,
                p.seconds_auto_landmarks
            );
                (Some(l), Some(p))
            }
            None => (None, None),
        };
    if args.faces == 0 {
        let report = Report { synthetic: None, landmarks: landmarks.as_ref(), photos: photos.as_ref() };
        return crate::commands::write_json(&args.report, &report);
    }
    let options = FitEvalOptions {
        faces: args.faces,
        rays: args.rays,
        seed: args.seed,
        image_size: args.image_size,
        refine: RefineOptions { without_texture: args.refine, ..RefineOptions::default() },
        ..FitEvalOptions::default()
    };
    let report = evaluate_fits(&model, &options)?;
    if let Some(reason) = &report.prt_skipped {
        eprintln!("fit-eval: no \"prt\" rows: {reason}");
    }
    let line = |name: &str, e: &FitErrors| {
        eprintln!(
            "{name:>5}: shape {:.4} {} ({:.2} mm), texture {}, illumination {:.4}, image {:.4}, {:.3} s/fit",
            e.shape,
            report.units,
            e.shape_mm.unwrap_or(f64::NAN),
            e.texture.map_or("-".into(), |t| format!("{t:.4}")),
            e.illumination,
            e.image,
            e.seconds_per_fit
        )
    };
    line("local", &report.local);
    if let Some(p) = &report.prt {
        line("prt", p);
    }
    if report.refined {
        eprintln!("without the shape refinement:");
        line("local", &report.local_unrefined);
        if let Some(p) = &report.prt_unrefined {
            line("prt", p);
        }
    }
    let report = Report { synthetic: Some(&report), landmarks: landmarks.as_ref(), photos: photos.as_ref() };
    crate::commands::write_json(&args.report, &report)
}

/// One FG-NET photo with its manual landmark file.
#[derive(Clone, Debug, PartialEq)]
pub struct FgnetPhoto {
    pub name: String,
    pub subject: u32,
    pub age: u32,
    pub image: PathBuf,
    pub points: PathBuf,
}

/// The FG-NET test photos (odd subject ids) aged `min_age` or older that have a landmark
/// file, round-robin over the subjects (each subject's by age), so a `limit` spreads over
/// many people.
pub fn fgnet_test_photos(
    images: &Path,
    points: &Path,
    min_age: u32,
    limit: Option<usize>,
) -> Result<Vec<FgnetPhoto>, BuildError> {
    let mut by_subject: BTreeMap<u32, Vec<FgnetPhoto>> = BTreeMap::new();
    for entry in std::fs::read_dir(images).map_err(|e| BuildError::io(images, e))? {
        let path = entry.map_err(|e| BuildError::io(images, e))?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
        // NNNAyy[x].JPG
        let Some(stem) = name.strip_suffix(".JPG").or_else(|| name.strip_suffix(".jpg")) else { continue };
        let (Some(subject), Some(age)) =
            (stem.get(..3).and_then(|s| s.parse::<u32>().ok()), stem.get(4..6).and_then(|s| s.parse::<u32>().ok()))
        else {
            continue;
        };
        if subject % 2 == 0 || age < min_age || !stem[3..].starts_with(['A', 'a']) {
            continue;
        }
        let pts = points.join(format!("{}a{}.pts", &stem[..3], &stem[4..]));
        if !pts.exists() {
            continue;
        }
        by_subject.entry(subject).or_default().push(FgnetPhoto {
            name: stem.to_string(),
            subject,
            age,
            image: path.clone(),
            points: pts,
        });
    }
    for photos in by_subject.values_mut() {
        photos.sort_by(|a, b| (a.age, &a.name).cmp(&(b.age, &b.name)));
    }
    let mut order = Vec::new();
    for depth in 0.. {
        let layer: Vec<FgnetPhoto> = by_subject.values().filter_map(|v| v.get(depth).cloned()).collect();
        if layer.is_empty() {
            break;
        }
        order.extend(layer);
    }
    order.truncate(limit.unwrap_or(usize::MAX));
    if order.is_empty() {
        return Err(BuildError::Invalid(format!(
            "fit-eval: no FG-NET test photos (odd subject, age ≥ {min_age}, with a landmark file in {}) in {}",
            points.display(),
            images.display()
        )));
    }
    Ok(order)
}

/// Options of [`evaluate_photos`].
#[derive(Clone, Debug, Default)]
pub struct PhotoEvalOptions {
    pub fit: FitOptions,
    pub photo: PhotoFitOptions,
    /// Shape refinement after the photometric fit (then the photometric fit again).
    pub refine: RefineOptions,
    pub progress: bool,
}

/// Automatic against manual landmarks on the FG-NET test photos.
#[derive(Clone, Debug, Serialize)]
pub struct LandmarkEval {
    /// Mean over the photos with a face of the 68-point NME (outer eye corners).
    pub nme: f64,
    /// The same over the 51 inner points (17–67; FG-NET's jaw line is interpolated to iBUG's).
    pub nme_inner: f64,
    /// Photos with a detected face.
    pub photos: usize,
    /// Photos where no face was found.
    pub no_face: usize,
    pub predictor: String,
}

/// The photometric fit on the FG-NET test photos, at their own resolution.
#[derive(Clone, Debug, Serialize)]
pub struct PhotoEval {
    /// Photos fitted with the manual landmarks.
    pub photos: usize,
    /// Mean `fit_photometric` image RMS (linear RGB) with the manual landmarks, over the
    /// photos where a face was also found (so it pairs with `image_rms_auto`).
    pub image_rms_manual: f64,
    /// The same with the automatic landmarks.
    pub image_rms_auto: f64,
    /// `image_rms_manual` without the shape refinement (same run).
    pub image_rms_manual_unrefined: f64,
    /// Mean landmark RMS (px) with the manual landmarks, refined and unrefined.
    pub landmark_rms_px_manual: f64,
    pub landmark_rms_px_manual_unrefined: f64,
    /// Mean time of `fit_landmarks` + `fit_photometric` with the manual landmarks.
    pub seconds_per_fit: f64,
    /// Mean time of the automatic landmarks (grey conversion, detection, prediction).
    pub seconds_auto_landmarks: f64,
    pub rows: Vec<PhotoRow>,
}

/// One FG-NET photo.
#[derive(Clone, Debug, Serialize)]
pub struct PhotoRow {
    pub name: String,
    pub age: u32,
    pub width: u32,
    pub height: u32,
    /// Null when no face was found.
    pub nme: Option<f32>,
    pub nme_inner: Option<f32>,
    pub landmark_rms_px_manual: f32,
    pub image_rms_manual: f32,
    pub landmark_rms_px_manual_unrefined: f32,
    pub image_rms_manual_unrefined: f32,
    pub landmark_rms_px_auto: Option<f32>,
    pub image_rms_auto: Option<f32>,
    pub seconds_per_fit: f64,
    /// Why the automatic row is missing.
    pub auto_failed: Option<String>,
}

/// Measures the automatic landmarks and the fit on `photos` (one after another, so the
/// timings are those of one photo on the whole machine).
pub fn evaluate_photos(
    model: &Model,
    photos: &[FgnetPhoto],
    predictor: &ShapePredictor,
    options: &PhotoEvalOptions,
) -> Result<(LandmarkEval, PhotoEval), BuildError> {
    let bar = if options.progress { ProgressBar::new(photos.len() as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("fit-eval FG-NET {bar:30} {pos}/{len} photos, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let k_tex = model.texture.as_ref().map_or(0, |t| options.photo.texture_components.min(t.linear.std_dev.len()));
    let photo_options = PhotoFitOptions { texture_components: k_tex, ..options.photo.clone() };
    // (landmark fit, photometric fit, both before the refinement).
    type Fitted = (LandmarkFit, PhotoFit, LandmarkFit, PhotoFit);
    let fit = |image: &LinearImage, landmarks: &[[f32; 2]]| -> Result<Fitted, faceage::AgeError> {
        let lf = fit_landmarks(model, landmarks, image.width, image.height, &options.fit)?;
        let pf = fit_photometric(model, image, &lf, &photo_options)?;
        if !options.refine.applies_to(model) {
            return Ok((lf.clone(), pf.clone(), lf, pf));
        }
        let refined = refine_shape(model, image, landmarks, &lf, &pf, &options.fit, &options.refine)?;
        let pf2 = fit_photometric(model, image, &refined.fit, &photo_options)?;
        Ok((refined.fit, pf2, lf, pf))
    };
    let (mut rows, mut auto_seconds) = (Vec::with_capacity(photos.len()), 0.0f64);
    for photo in photos {
        let named = |e: &dyn std::fmt::Display| BuildError::Invalid(format!("{}: {e}", photo.image.display()));
        let image = faceage::read_photo(&photo.image).map_err(|e| named(&e))?;
        let manual = read_fgnet_pts(&photo.points, Some((image.width, image.height)))?;
        let start = Instant::now();
        let (lf, pf, lf0, pf0) = fit(&image, &manual).map_err(|e| named(&e))?;
        let seconds_per_fit = start.elapsed().as_secs_f64();

        let start = Instant::now();
        let auto = auto_landmarks_gray(&GrayImage::from_linear(&image), predictor);
        auto_seconds += start.elapsed().as_secs_f64();
        let mut row = PhotoRow {
            name: photo.name.clone(),
            age: photo.age,
            width: image.width,
            height: image.height,
            nme: None,
            nme_inner: None,
            landmark_rms_px_manual: lf.rms_px,
            image_rms_manual: pf.image_rms,
            landmark_rms_px_manual_unrefined: lf0.rms_px,
            image_rms_manual_unrefined: pf0.image_rms,
            landmark_rms_px_auto: None,
            image_rms_auto: None,
            seconds_per_fit,
            auto_failed: None,
        };
        match auto {
            Ok(auto) => {
                row.nme = Some(nme(&auto, &manual));
                // Inner points through the same measure: jaw points set to the truth add zero.
                let mut inner = auto.clone();
                inner[..17].copy_from_slice(&manual[..17]);
                row.nme_inner = Some(nme(&inner, &manual) * 68.0 / 51.0);
                match fit(&image, &auto) {
                    Ok((lf, pf, _, _)) => {
                        row.landmark_rms_px_auto = Some(lf.rms_px);
                        row.image_rms_auto = Some(pf.image_rms);
                    }
                    Err(e) => row.auto_failed = Some(format!("fit: {e}")),
                }
            }
            Err(e) => row.auto_failed = Some(e.to_string()),
        }
        rows.push(row);
        bar.inc(1);
    }
    bar.finish_and_clear();

    let mean = |v: &mut dyn Iterator<Item = f64>| {
        let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
        if n == 0 {
            f64::NAN
        } else {
            sum / n as f64
        }
    };
    let with_face: Vec<&PhotoRow> = rows.iter().filter(|r| r.nme.is_some()).collect();
    let paired: Vec<&PhotoRow> = rows.iter().filter(|r| r.image_rms_auto.is_some()).collect();
    let landmarks = LandmarkEval {
        nme: mean(&mut with_face.iter().filter_map(|r| r.nme).map(f64::from)),
        nme_inner: mean(&mut with_face.iter().filter_map(|r| r.nme_inner).map(f64::from)),
        photos: with_face.len(),
        no_face: rows.len() - with_face.len(),
        predictor: String::new(),
    };
    let photos_eval = PhotoEval {
        photos: rows.len(),
        image_rms_manual: mean(&mut paired.iter().map(|r| r.image_rms_manual as f64)),
        image_rms_auto: mean(&mut paired.iter().filter_map(|r| r.image_rms_auto).map(f64::from)),
        image_rms_manual_unrefined: mean(&mut paired.iter().map(|r| r.image_rms_manual_unrefined as f64)),
        landmark_rms_px_manual: mean(&mut rows.iter().map(|r| r.landmark_rms_px_manual as f64)),
        landmark_rms_px_manual_unrefined: mean(&mut rows.iter().map(|r| r.landmark_rms_px_manual_unrefined as f64)),
        seconds_per_fit: mean(&mut rows.iter().map(|r| r.seconds_per_fit)),
        seconds_auto_landmarks: auto_seconds / rows.len().max(1) as f64,
        rows,
    };
    Ok((landmarks, photos_eval))
}

/// Millimetres per model unit.
fn mm_per_unit(units: &str) -> Option<f64> {
    match units {
        "mm" => Some(1.0),
        "cm" => Some(10.0),
        "m" => Some(1000.0),
        _ => None,
    }
}

/// Renders and fits `options.faces` random faces.
pub fn evaluate_fits(model: &Model, options: &FitEvalOptions) -> Result<FitEvalReport, BuildError> {
    let clock = Instant::now();
    if options.faces == 0 || options.rays == 0 || options.image_size < 16 {
        return Err(BuildError::Invalid("fit-eval needs faces, rays and an image of at least 16 pixels".into()));
    }
    let mesh = &model.mesh;
    let nv = mesh.vertex_count as usize;
    if model.shape.dim as usize != 3 * nv || mesh.uv_triangles.len() != mesh.triangles.len() {
        return Err(BuildError::Invalid(format!(
            "fit-eval: the shape model (dimension {}) or UV layout does not fit the mesh ({nv} vertices)",
            model.shape.dim
        )));
    }
    let k_shape = options.shape_components.min(model.shape.std_dev.len());
    let k_tex = model.texture.as_ref().map_or(0, |t| options.texture_components.min(t.linear.std_dev.len()));
    let prt_skipped = match &model.prt {
        None => Some("the model has no PRT section (run `faceage-build prt` first)".to_string()),
        Some(p) if !p.is_consistent() || p.vertex_count as usize != nv => {
            Some(format!("the PRT section ({} vertices) does not fit the mesh ({nv})", p.vertex_count))
        }
        Some(_) => None,
    };
    let light = side_light();
    let mean = positions(&model.shape.mean);
    let size = options.image_size;
    let bake = BakeOptions { rays_per_vertex: options.rays, seed: options.seed };
    let fit_options = FitOptions { shape_components: k_shape, ..FitOptions::default() };
    let photo_options = PhotoFitOptions { texture_components: k_tex, ..PhotoFitOptions::default() };

    let bar = if options.progress { ProgressBar::new(options.faces as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("fit-eval {bar:30} {pos}/{len} faces, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    // Faces run one after another (each stage is parallel inside), so the fit timings are
    // those of one photo on the whole machine.
    let mut rows = Vec::with_capacity(options.faces);
    for index in 0..options.faces {
        let mut rng = stream(options.seed, index as u64, PURPOSE_FACE);
        let mut normal = || -> f32 { StandardNormal.sample(&mut rng) };
        let shape_c: Vec<f32> = (0..k_shape).map(|_| normal()).collect();
        let tex_c: Vec<f32> = (0..k_tex).map(|_| normal()).collect();
        let yaw_degrees = options.max_yaw_degrees * (2.0 * uniform(normal()) - 1.0);

        let truth = positions(&instance(&model.shape, &shape_c));
        let camera = framing_camera(&mean, size, yaw_degrees.to_radians());
        let full = bake_transfer(&truth, &mesh.triangles, &bake, None)?;
        let albedo = model.texture.as_ref().map(|t| instance(&t.linear, &tex_c));
        let photo = render(model, &camera, &truth, &shade(&full, &light), albedo.as_deref()).0;

        let mut noise = stream(options.seed, index as u64, PURPOSE_NOISE);
        let landmarks: Vec<[f32; 2]> = mesh
            .landmarks
            .iter()
            .map(|&v| {
                let p = camera.project(truth[v as usize]);
                let (dx, dy): (f32, f32) = (StandardNormal.sample(&mut noise), StandardNormal.sample(&mut noise));
                [p[0] + options.landmark_noise_px * dx, p[1] + options.landmark_noise_px * dy]
            })
            .collect();

        let truth_case = Truth { positions: &truth, albedo: albedo.as_deref(), light: &light, photo: &photo };
        // (refined or unrefined errors, unrefined errors, landmark fit, photometric fit).
        type Variant = (FitErrors, FitErrors, LandmarkFit, PhotoFit);
        let variant = |use_prt: bool| -> Result<Variant, BuildError> {
            let named = |e: faceage::AgeError| BuildError::Invalid(format!("fit-eval face {index}: {e}"));
            let start = Instant::now();
            let lf = fit_landmarks(model, &landmarks, size, size, &fit_options).map_err(named)?;
            let po = PhotoFitOptions { use_prt, ..photo_options.clone() };
            let pf = fit_photometric(model, &photo, &lf, &po).map_err(named)?;
            let seconds = start.elapsed().as_secs_f64();
            let unrefined = measure(model, &truth_case, &lf, &pf, use_prt, seconds)?;
            if !options.refine.applies_to(model) {
                return Ok((unrefined.clone(), unrefined, lf, pf));
            }
            let refined =
                refine_shape(model, &photo, &landmarks, &lf, &pf, &fit_options, &options.refine).map_err(named)?;
            let pf2 = fit_photometric(model, &photo, &refined.fit, &po).map_err(named)?;
            let seconds = start.elapsed().as_secs_f64();
            Ok((measure(model, &truth_case, &refined.fit, &pf2, use_prt, seconds)?, unrefined, refined.fit, pf2))
        };
        let (local, local_unrefined, lf, pf) = variant(false)?;
        let (prt, prt_unrefined) = if prt_skipped.is_none() {
            let v = variant(true)?;
            (Some(v.0), Some(v.1))
        } else {
            (None, None)
        };
        rows.push(FaceRow {
            index,
            yaw_degrees,
            landmark_rms_px: lf.rms_px,
            samples: pf.samples,
            local,
            prt,
            local_unrefined,
            prt_unrefined,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();

    let local = average(rows.iter().map(|r| &r.local));
    let prt = prt_skipped.is_none().then(|| average(rows.iter().filter_map(|r| r.prt.as_ref())));
    let local_unrefined = average(rows.iter().map(|r| &r.local_unrefined));
    let prt_unrefined = prt_skipped.is_none().then(|| average(rows.iter().filter_map(|r| r.prt_unrefined.as_ref())));
    Ok(FitEvalReport {
        faces: options.faces,
        image_size: size,
        rays_per_vertex: options.rays,
        seed: options.seed,
        units: model.meta.units.clone(),
        vertices: nv,
        shape_components: k_shape,
        texture_components: k_tex,
        light: "side light: unit-power directional from (0.85, 0.2, 0.5) in the model frame plus ambient 0.1, \
                fully ray-traced self-shadowing"
            .into(),
        measures: "shape: RMS vertex distance, same frame; texture: RMS albedo over covered texels; \
                   illumination: RMS shading difference over the front hemisphere of normals (illumination_sh: \
                   RMS SH coefficient difference); image: RMS RGB over pixels covered by photo and re-render"
            .into(),
        local,
        prt,
        local_unrefined,
        prt_unrefined,
        refined: options.refine.applies_to(model),
        prt_skipped,
        rows,
        threads: rayon::current_num_threads(),
        total_seconds: clock.elapsed().as_secs_f64(),
    })
}

/// The ground truth of one face.
struct Truth<'a> {
    positions: &'a [[f32; 3]],
    albedo: Option<&'a [f32]>,
    light: &'a ShLight,
    photo: &'a LinearImage,
}

fn measure(
    model: &Model,
    truth: &Truth,
    lf: &LandmarkFit,
    pf: &PhotoFit,
    use_prt: bool,
    seconds: f64,
) -> Result<FitErrors, BuildError> {
    let fitted = fitted_positions(model, &lf.shape_coefficients, &lf.expression_coefficients);
    let shape = (fitted
        .iter()
        .zip(truth.positions)
        .map(|(a, b)| (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>())
        .sum::<f64>()
        / fitted.len().max(1) as f64)
        .sqrt();
    let fitted_albedo = model.texture.as_ref().map(|t| instance(&t.linear, &pf.texture_coefficients));
    let texture = match (model.texture.as_ref(), &fitted_albedo, truth.albedo) {
        (Some(t), Some(a), Some(b)) => {
            let (mut sum, mut count) = (0.0f64, 0usize);
            for (texel, _) in t.coverage.iter().enumerate().filter(|(_, &c)| c != 0) {
                for k in 0..3 {
                    sum += ((a[3 * texel + k] - b[3 * texel + k]) as f64).powi(2);
                    count += 1;
                }
            }
            Some((sum / count.max(1) as f64).sqrt())
        }
        _ => None,
    };
    let (illumination, illumination_sh) = light_errors(&pf.light, truth.light);
    let vertex_transfer = match (use_prt, &model.prt) {
        (true, Some(prt)) => {
            transfer(prt, &lf.shape_coefficients).map_err(|e| BuildError::Invalid(format!("fit-eval: {e}")))?
        }
        _ => local_transfer(&vertex_normals(&fitted, &model.mesh.triangles)),
    };
    let (render_fit, covered) =
        render(model, &lf.camera, &fitted, &shade(&vertex_transfer, &pf.light), fitted_albedo.as_deref());
    let truth_covered = coverage(model, &lf.camera, truth.positions);
    let (mut sum, mut count) = (0.0f64, 0usize);
    for (i, (a, b)) in render_fit.pixels.iter().zip(&truth.photo.pixels).enumerate() {
        if covered[i] && truth_covered[i] {
            sum += (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>();
            count += 3;
        }
    }
    let image = (sum / count.max(1) as f64).sqrt();
    Ok(FitErrors {
        shape,
        shape_mm: mm_per_unit(&model.meta.units).map(|m| shape * m),
        texture,
        illumination,
        illumination_sh,
        image,
        seconds_per_fit: seconds,
    })
}

/// (RMS shading difference over the front hemisphere, RMS SH coefficient difference).
fn light_errors(fitted: &ShLight, truth: &ShLight) -> (f64, f64) {
    let count = 1024;
    let (mut sum, mut n) = (0.0f64, 0usize);
    for s in 0..count {
        // Fibonacci sphere; keep the front half.
        let z = 1.0 - (2.0 * s as f32 + 1.0) / count as f32;
        if z < 0.0 {
            continue;
        }
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = s as f32 * 2.399_963;
        let d = [r * phi.cos(), r * phi.sin(), z];
        let (a, b) = (fitted.shade(d), truth.shade(d));
        sum += (0..3).map(|k| ((a[k] - b[k]) as f64).powi(2)).sum::<f64>();
        n += 3;
    }
    let sh = fitted
        .coefficients
        .iter()
        .flatten()
        .zip(truth.coefficients.iter().flatten())
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        / 27.0;
    ((sum / n as f64).sqrt(), sh.sqrt())
}

/// Maps a standard normal draw to (0, 1) (its CDF), so one stream gives both kinds.
fn uniform(z: f32) -> f32 {
    0.5 * (1.0 + erf(z as f64 / std::f64::consts::SQRT_2)) as f32
}

/// Abramowitz–Stegun 7.1.26 (|error| < 1.5e-7): enough for a random yaw.
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x.abs());
    let poly =
        t * (0.254_829_592 + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    let y = 1.0 - poly * (-x * x).exp();
    if x >= 0.0 {
        y
    } else {
        -y
    }
}

/// Renders `albedo (nearest texel; 1 without a texture model) × per-vertex shading`
/// interpolated over the triangles; also returns which pixels the face covers.
fn render(
    model: &Model,
    camera: &Camera,
    positions: &[[f32; 3]],
    shading: &[[f32; 3]],
    albedo: Option<&[f32]>,
) -> (LinearImage, Vec<bool>) {
    let mesh = &model.mesh;
    let (w, h) = (camera.width, camera.height);
    let raster = rasterize(&camera.project_all(positions), &mesh.triangles, w, h, true);
    let mut image = LinearImage::filled(w, h, BACKGROUND);
    let mut covered = vec![false; image.pixels.len()];
    let texture = model.texture.as_ref();
    for (i, (pixel, cov)) in image.pixels.iter_mut().zip(covered.iter_mut()).enumerate() {
        let Some(s) = raster.interpolate(i, &mesh.triangles, shading) else { continue };
        let a = match (texture, albedo, raster.interpolate(i, &mesh.uv_triangles, &mesh.uvs)) {
            (Some(t), Some(albedo), Some(uv)) => {
                let col = ((uv[0] * t.width as f32) as usize).min(t.width as usize - 1);
                let row = ((uv[1].max(0.0) * t.height as f32) as usize).min(t.height as usize - 1);
                let o = 3 * (row * t.width as usize + col);
                [albedo[o], albedo[o + 1], albedo[o + 2]]
            }
            _ => [1.0; 3],
        };
        *pixel = [a[0] * s[0], a[1] * s[1], a[2] * s[2]];
        *cov = true;
    }
    (image, covered)
}

fn coverage(model: &Model, camera: &Camera, positions: &[[f32; 3]]) -> Vec<bool> {
    let raster = rasterize(&camera.project_all(positions), &model.mesh.triangles, camera.width, camera.height, true);
    (0..raster.triangle.len()).map(|i| raster.covered(i)).collect()
}

fn average<'a>(rows: impl Iterator<Item = &'a FitErrors>) -> FitErrors {
    let rows: Vec<&FitErrors> = rows.collect();
    let n = rows.len().max(1) as f64;
    let mean = |f: &dyn Fn(&FitErrors) -> f64| rows.iter().map(|r| f(r)).sum::<f64>() / n;
    let mean_opt = |f: &dyn Fn(&FitErrors) -> Option<f64>| -> Option<f64> {
        rows.iter().map(|r| f(r)).collect::<Option<Vec<f64>>>().map(|v| v.iter().sum::<f64>() / n)
    };
    FitErrors {
        shape: mean(&|r| r.shape),
        shape_mm: mean_opt(&|r| r.shape_mm),
        texture: mean_opt(&|r| r.texture),
        illumination: mean(&|r| r.illumination),
        illumination_sh: mean(&|r| r.illumination_sh),
        image: mean(&|r| r.image),
        seconds_per_fit: mean(&|r| r.seconds_per_fit),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prt::momo::{bake_momo_prt, MomoOptions, MomoOutcome};
    use faceage_formats::model::{LinearModel, TextureModel};

    /// The runtime's example face with two smooth zero-mean texture modes and MoMo-PRT
    /// maps baked over its two shape components.
    fn small_model() -> Model {
        let mut model = faceage::example_model();
        // A tall narrow nose ridge casts a clear shadow under the side light.
        for v in model.shape.mean.chunks_exact_mut(3) {
            v[2] += 6.0 * (-(v[0] * v[0]) / 1.5 - (v[1] + 1.0).powi(2) / 20.0).exp();
        }
        let size = 16u32;
        let texels = (size * size) as usize;
        let mut rows: Vec<Vec<f32>> = (0..2)
            .map(|m| {
                (0..texels)
                    .flat_map(|i| {
                        let (u, v) = ((i % 16) as f32 / 16.0 - 0.5, (i / 16) as f32 / 16.0 - 0.5);
                        if m == 0 {
                            [u, 0.5 * u, 0.2 * u]
                        } else {
                            [0.3 * v, v, 0.6 * v]
                        }
                    })
                    .collect()
            })
            .collect();
        for r in &mut rows {
            let n = r.iter().map(|a| a * a).sum::<f32>().sqrt();
            r.iter_mut().for_each(|a| *a /= n);
        }
        model.texture = Some(TextureModel {
            width: size,
            height: size,
            linear: LinearModel {
                dim: 3 * texels as u32,
                mean: (0..texels).flat_map(|_| [0.6f32, 0.45, 0.35]).collect(),
                components: rows.concat(),
                std_dev: vec![1.0, 0.8],
            },
            coverage: vec![1; texels],
        });
        let options = MomoOptions {
            components: 2,
            training_shapes: 4,
            bake: BakeOptions { rays_per_vertex: 128, seed: 2 },
            progress: false,
            ..MomoOptions::default()
        };
        let (out, _) = bake_momo_prt(&model.shape, &model.mesh.triangles, &options).unwrap();
        let MomoOutcome::Done(prt) = out else { panic!("bake did not finish") };
        model.prt = Some(prt);
        model
    }

    #[test]
    fn prt_fit_recovers_the_light_at_least_as_well_and_errors_are_sane() {
        let model = small_model();
        let refine = RefineOptions { enabled: false, ..RefineOptions::default() };
        let options = FitEvalOptions {
            faces: 2,
            rays: 128,
            image_size: 128,
            progress: false,
            refine,
            ..FitEvalOptions::default()
        };
        // With the refinement: the shadow-aware one lowers the shape error of the landmark fit.
        let on = RefineOptions { without_texture: true, ..RefineOptions::default() };
        let refined = evaluate_fits(&model, &FitEvalOptions { refine: on, ..options.clone() }).unwrap();
        let (before, after) = (refined.prt_unrefined.as_ref().unwrap(), refined.prt.as_ref().unwrap());
        eprintln!("prt unrefined {before:?}\nprt refined {after:?}");
        assert!(refined.refined && after.shape < before.shape, "refined {after:?} vs {before:?}");
        let report = evaluate_fits(&model, &options).unwrap();
        eprintln!("local {:?}\nprt {:?}", report.local, report.prt);
        assert_eq!(report.local.shape, refined.local_unrefined.shape);
        let prt = report.prt.as_ref().expect("the model has PRT maps");
        assert_eq!(report.rows.len(), 2);
        assert!(prt.illumination <= report.local.illumination, "prt {prt:?} local {:?}", report.local);
        for e in report.rows.iter().flat_map(|r| [Some(&r.local), r.prt.as_ref()]).flatten().chain([&report.local, prt])
        {
            let values = [e.shape, e.shape_mm.unwrap(), e.texture.unwrap(), e.illumination, e.illumination_sh, e.image];
            assert!(values.iter().all(|v| v.is_finite() && *v >= 0.0), "{e:?}");
            assert!((e.shape_mm.unwrap() - 10.0 * e.shape).abs() < 1e-9);
        }
        let json = serde_json::to_value(&report).unwrap();
        assert!(json["local"]["image"].is_number() && json["prt"]["texture"].is_number());

        // Without PRT maps the "prt" rows are skipped with a reason.
        let mut plain = model.clone();
        plain.prt = None;
        let report = evaluate_fits(&plain, &FitEvalOptions { faces: 1, ..options }).unwrap();
        assert!(report.prt.is_none() && report.prt_skipped.as_ref().unwrap().contains("no PRT"));
    }

    #[test]
    fn light_error_measures() {
        let a = side_light();
        assert_eq!(light_errors(&a, &a), (0.0, 0.0));
        let b = a.add(&ShLight::ambient([0.1; 3]));
        let (shading, _) = light_errors(&b, &a);
        assert!((shading - 0.1).abs() < 1e-5, "{shading}");
        assert!((uniform(0.0) - 0.5).abs() < 1e-6 && uniform(3.0) > 0.99 && uniform(-3.0) < 0.01);
    }

    fn fgnet() -> Option<PathBuf> {
        let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fgnet");
        data.is_dir().then_some(data)
    }

    #[test]
    fn fgnet_test_photos_are_odd_subjects_round_robin() {
        let Some(data) = fgnet() else {
            eprintln!("skipping: no FG-NET data");
            return;
        };
        let (images, points) = (data.join("images"), data.join("points"));
        let all = fgnet_test_photos(&images, &points, 18, None).unwrap();
        assert!(all.len() > 20 && all.iter().all(|p| p.subject % 2 == 1 && p.age >= 18 && p.points.exists()));
        let first = fgnet_test_photos(&images, &points, 18, Some(5)).unwrap();
        assert_eq!(first, all[..5].to_vec());
        let mut subjects: Vec<u32> = first.iter().map(|p| p.subject).collect();
        subjects.dedup();
        assert_eq!(subjects.len(), 5, "a short list spreads over subjects: {first:?}");
        assert!(first.windows(2).all(|w| w[0].subject < w[1].subject));
        match fgnet_test_photos(&images, &points, 200, None) {
            Err(BuildError::Invalid(m)) => assert!(m.contains("no FG-NET test photos"), "{m}"),
            other => panic!("expected an error, got {other:?}"),
        }
    }

    /// Automatic landmarks land near the manual ones and both fits give a finite image error.
    #[test]
    fn fgnet_photo_measures() {
        let model_path = Path::new(DEFAULT_MODEL_PATH);
        let Some(data) = fgnet().filter(|_| model_path.exists()) else {
            eprintln!("skipping: no FG-NET data or {DEFAULT_MODEL_PATH}");
            return;
        };
        let photos = fgnet_test_photos(&data.join("images"), &data.join("points"), 18, Some(3)).unwrap();
        let predictor = ShapePredictor::load(model_path).unwrap();
        let model = faceage::example_model();
        let (l, p) = evaluate_photos(&model, &photos, &predictor, &PhotoEvalOptions::default()).unwrap();
        eprintln!("{l:?}\n{p:?}");
        assert_eq!((l.photos + l.no_face, p.photos, p.rows.len()), (3, 3, 3));
        assert!(l.photos >= 2 && l.nme > 0.0 && l.nme < 0.15 && l.nme_inner > 0.0 && l.nme_inner < 0.15, "{l:?}");
        assert!(p.image_rms_manual > 0.0 && p.image_rms_manual < 0.5 && p.image_rms_auto > 0.0, "{p:?}");
        assert!(p.seconds_per_fit > 0.0 && p.seconds_auto_landmarks > 0.0);
        let json = serde_json::to_value(Report { synthetic: None, landmarks: Some(&l), photos: Some(&p) }).unwrap();
        assert!(json["landmarks"]["nme"].is_number() && json["photos"]["image_rms_auto"].is_number());
    }

    /// Measurement on a real model: `FIT_EVAL_MODEL=model.faceage FIT_EVAL_REPORT=out.json
    /// [FIT_EVAL_FACES=20 FIT_EVAL_RAYS=256 FIT_EVAL_SIZE=512] cargo test -p faceage-builder
    /// --lib fit_eval::tests::measure_model -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn measure_model() {
        let var = |name: &str| std::env::var(name).ok();
        let (Some(model), Some(report)) = (var("FIT_EVAL_MODEL"), var("FIT_EVAL_REPORT")) else {
            eprintln!("skipped: set FIT_EVAL_MODEL and FIT_EVAL_REPORT");
            return;
        };
        let number = |name: &str, default: usize| var(name).and_then(|v| v.parse().ok()).unwrap_or(default);
        run(&FitEvalArgs {
            model: model.into(),
            report: report.into(),
            faces: number("FIT_EVAL_FACES", 20),
            rays: number("FIT_EVAL_RAYS", 256),
            seed: 1,
            image_size: number("FIT_EVAL_SIZE", 512) as u32,
            photos: var("FIT_EVAL_PHOTOS").map(PathBuf::from),
            landmarks: var("FIT_EVAL_LANDMARKS").map(PathBuf::from),
            photo_limit: var("FIT_EVAL_PHOTO_LIMIT").and_then(|v| v.parse().ok()),
            photo_min_age: 0,
            refine: var("FIT_EVAL_REFINE").is_some(),
            predictor: DEFAULT_MODEL_PATH.into(),
        })
        .unwrap();
    }
}
