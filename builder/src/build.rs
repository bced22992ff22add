//! `faceage-build build`: scan folder → model file (thesis §3.1–3.2).
//!
//! Stages: load and validate the meshes, align them rigidly to the reference frame,
//! shape PCA, load the textures (resampled to the model's texture size, linear colour),
//! texture PCA, then the age directions for shape and texture by ridge regression
//! with λ chosen by leave-one-out mean absolute error (eq 3.3–3.6). When the folder
//! carries phantom ground truth, the report compares the recovered age directions with
//! the true ones.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::render::{rasterize_uv, NO_TRIANGLE};
use faceage_formats::container::save_model;
use faceage_formats::details::{DetailModel, SpotModel};
use faceage_formats::image::LinearImage;
use faceage_formats::model::{AgeDirection, AgeModel, LinearModel, Model, ModelMeta, TextureModel};
use faceage_formats::scan::{load_mesh, load_texture, open_scan_folder, ScanFolder, ScanRecord};
use faceage_formats::summary::ageing_cues;
use faceage_formats::truth::PhantomTruth;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;
use serde::Serialize;

use crate::align::{align_to_reference, remove_rigid_component, AlignOptions, AlignReport};
use crate::donors::{build_donors, spread_over_age, DonorOptions};
use crate::pca::{self, DataMatrix, PcaOptions};
use crate::prt::delight::{delight_by_vertex_shading, delight_scan, mesh_ambient_shading, texel_map};
use crate::prt::{DelightOptions, DEFAULT_DELIGHT_RAYS};
use crate::ridge::{self, RidgeOptions};
use crate::spots::{build_spot_model, SpotOptions};
use crate::wrinkles::{build_wrinkles, WrinkleOptions};
use crate::BuildError;

/// Options of `faceage-build build`.
#[derive(Debug, Clone, clap::Args)]
pub struct BuildArgs {
    /// The scan folder (see data-specs/scan-folder.md).
    pub scans: PathBuf,
    /// Where to write the model file.
    #[arg(long)]
    pub out: PathBuf,
    /// Where to write the JSON build report (per-stage seconds, LOO curves, truth check).
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Side of the model's square UV texture; scan textures are resampled to it.
    #[arg(long, default_value_t = 256)]
    pub texture_size: u32,
    /// Fraction of the shape variance the shape PCA keeps (1: every component the scans
    /// support, n − 1 at most, as the thesis' models do).
    #[arg(long, default_value_t = 1.0)]
    pub shape_variance: f64,
    /// Fraction of the texture variance the texture PCA keeps. Below 1 because skin
    /// detail (pores, spots, wrinkle lines) spreads over every component and would
    /// otherwise swamp the age regression.
    #[arg(long, default_value_t = 0.98)]
    pub texture_variance: f64,
    /// Upper bound on the number of PCA components.
    #[arg(long)]
    pub max_components: Option<usize>,
    /// Build the shape model only.
    #[arg(long)]
    pub no_texture: bool,
    /// Skip the pigment-spot model (built when every scan has a spot mask).
    #[arg(long)]
    pub no_spots: bool,
    /// Also train the wrinkle detector and the wrinkle propagation maps (every scan
    /// needs a wrinkle mask). Off by default: it runs at the scans' full texture
    /// resolution, minutes for 150 scans of 1024².
    #[arg(long)]
    pub wrinkles: bool,
    /// Scans kept as detail donors, spread over the age range (0: none).
    #[arg(long, default_value_t = 6)]
    pub donors: usize,
    /// Side of the donors' stored UV textures.
    #[arg(long, default_value_t = 512)]
    pub donor_size: u32,
    /// Rays per vertex of the delighting (eq 4.7): each scan's ambient self-occlusion
    /// is traced on its own mesh and divided out of its texture before the texture PCA
    /// (0: off, the textures keep their baked-in shading).
    #[arg(long, default_value_t = DEFAULT_DELIGHT_RAYS)]
    pub delight_rays: usize,
}

/// What a build does, independent of the command line.
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// `None`: shape only.
    pub texture_size: Option<u32>,
    pub shape_pca: PcaOptions,
    pub texture_pca: PcaOptions,
    pub ridge: RidgeOptions,
    pub align: AlignOptions,
    /// The pigment-spot model, when every scan has a spot mask; `None` skips it.
    pub spots: Option<SpotOptions>,
    /// The wrinkle model; `None` skips it. Every scan must have a wrinkle mask.
    pub wrinkles: Option<WrinkleOptions>,
    /// Detail donors (need a texture model); `None` keeps none.
    pub donors: Option<DonorOptions>,
    /// Delighting of the scan textures before the texture PCA; `None` keeps them as scanned.
    pub delight: Option<DelightOptions>,
    /// Show progress bars on stderr.
    pub progress: bool,
}

impl Default for BuildOptions {
    fn default() -> Self {
        Self {
            texture_size: Some(256),
            shape_pca: PcaOptions { variance_fraction: 1.0, max_components: None },
            texture_pca: PcaOptions { variance_fraction: 0.98, max_components: None },
            ridge: RidgeOptions::default(),
            align: AlignOptions::default(),
            spots: Some(SpotOptions::default()),
            wrinkles: None,
            donors: Some(DonorOptions::default()),
            delight: Some(DelightOptions::default()),
            progress: false,
        }
    }
}

/// The JSON build report.
#[derive(Debug, Clone, Serialize)]
pub struct BuildReport {
    pub source: String,
    pub scan_count: usize,
    pub vertex_count: usize,
    pub stages: Vec<StageTime>,
    pub alignment: AlignReport,
    pub shape: PcaSummary,
    pub texture: Option<PcaSummary>,
    pub age: AgeReport,
    /// Present when the scan folder holds phantom ground truth.
    pub truth: Option<TruthCheck>,
    /// The pigment-spot model's count against age, or why it was not built.
    pub spots: SpotReport,
}

#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SpotReport {
    Built { count_slope: f32, count_intercept: f32, training_scans: u32, exemplars: usize },
    Skipped { reason: String },
}

#[derive(Debug, Clone, Serialize)]
pub struct StageTime {
    pub stage: &'static str,
    pub seconds: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PcaSummary {
    pub components: usize,
    pub explained_variance: f64,
    pub dim: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct AgeReport {
    /// What the λ searches leave out: `subject` (all scans of one person at a time) when
    /// some subject was scanned more than once, else `scan`.
    pub left_out: &'static str,
    pub shape: RegressionSummary,
    pub texture: Option<RegressionSummary>,
}

/// The group of each scan for the λ search, when some subject was scanned at several ages:
/// its subject, or the scan itself without one. `None` when every scan shows a person of
/// its own, where leaving out a scan is leaving out a person.
fn subject_groups(scans: &[ScanRecord]) -> Option<Vec<usize>> {
    // Subjects and scan ids are kept apart: a subject named like another scan's id.
    let mut index: HashMap<(bool, &str), usize> = HashMap::new();
    let groups: Vec<usize> = scans
        .iter()
        .map(|scan| {
            let key = (scan.subject.is_some(), scan.subject.as_deref().unwrap_or(&scan.id));
            let next = index.len();
            *index.entry(key).or_insert(next)
        })
        .collect();
    (index.len() < scans.len()).then_some(groups)
}

/// How the λ sweep of one age regression went.
#[derive(Debug, Clone, Serialize)]
pub struct RegressionSummary {
    pub lambda: f64,
    pub loo_mae_years: f64,
    /// False when the best λ is an end of the swept grid (the optimum may lie outside it).
    pub lambda_inside_range: bool,
    pub lambda_min: f64,
    pub lambda_max: f64,
    /// (λ, leave-one-out MAE in years) for every swept λ.
    pub loo_curve: Vec<(f64, f64)>,
}

/// Recovered versus true age directions, in vertex and texel space.
#[derive(Debug, Clone, Serialize)]
pub struct TruthCheck {
    pub age_shape_cosine: f64,
    pub age_texture_cosine: Option<f64>,
    /// RMS over vertices of the recovered minus the true displacement of +1 year (cm).
    pub shape_per_year_rms_error: f64,
    pub shape_per_year_rms_true: f64,
}

/// `faceage-build build`: reads the folder, builds, writes the model and the report.
pub fn run(args: &BuildArgs) -> Result<(), BuildError> {
    let started = Instant::now();
    let folder = open_scan_folder(&args.scans)?;
    let options = BuildOptions {
        texture_size: (!args.no_texture).then_some(args.texture_size),
        shape_pca: PcaOptions { variance_fraction: args.shape_variance, max_components: args.max_components },
        texture_pca: PcaOptions { variance_fraction: args.texture_variance, max_components: args.max_components },
        spots: (!args.no_spots).then(SpotOptions::default),
        wrinkles: args.wrinkles.then(WrinkleOptions::default),
        donors: (args.donors > 0).then(|| DonorOptions {
            count: args.donors,
            size: args.donor_size,
            ..Default::default()
        }),
        delight: (args.delight_rays > 0)
            .then(|| DelightOptions { rays_per_vertex: args.delight_rays, ..DelightOptions::default() }),
        progress: true,
        ..BuildOptions::default()
    };
    if options.texture_size == Some(0) {
        return Err(BuildError::Invalid("--texture-size must be at least 1".into()));
    }
    let (model, report) = build_model(&folder, &options)?;
    save_model(&model, &args.out)?;
    if let Some(path) = &args.report {
        write_report(&report, path)?;
    }
    eprintln!(
        "faceage-build: wrote {} ({} scans, {} shape / {} texture components, shape age LOO MAE {:.2} years) in {:.1} s",
        args.out.display(),
        report.scan_count,
        report.shape.components,
        report.texture.as_ref().map_or(0, |t| t.components),
        report.age.shape.loo_mae_years,
        started.elapsed().as_secs_f64()
    );
    eprintln!("faceage-build: the model ages with: {}", ageing_cues(&model).join(", "));
    if let Some(truth) = &report.truth {
        eprintln!(
            "faceage-build: truth check: age shape cosine {:.4}, texture cosine {}",
            truth.age_shape_cosine,
            truth.age_texture_cosine.map_or("-".to_string(), |c| format!("{c:.4}"))
        );
    }
    Ok(())
}

/// Writes the report as pretty JSON, atomically.
pub fn write_report(report: &BuildReport, path: &Path) -> Result<(), BuildError> {
    crate::commands::write_json(path, report)
}

/// Builds the model from an opened scan folder.
pub fn build_model(folder: &ScanFolder, options: &BuildOptions) -> Result<(Model, BuildReport), BuildError> {
    let mut stages = Vec::new();
    let reference = &folder.reference;
    let nv = reference.positions.len();
    let n = folder.scans.len();
    if n < 3 {
        return Err(BuildError::Invalid(format!(
            "{}: a model needs at least 3 scans, the manifest lists {n}",
            folder.root.display()
        )));
    }
    let ages: Vec<f64> = folder.scans.iter().map(|s| s.age as f64).collect();

    let clock = Instant::now();
    let bar = progress(options.progress, n, "loading meshes");
    let mut meshes = folder
        .scans
        .par_iter()
        .map(|scan| {
            let mesh = load_mesh(&folder.path_of(&scan.mesh), nv);
            bar.inc(1);
            mesh
        })
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish_and_clear();
    stages.push(StageTime { stage: "load meshes", seconds: clock.elapsed().as_secs_f64() });

    let clock = Instant::now();
    let skin = fit_region(folder);
    let (_, alignment) = align_to_reference(&mut meshes, &reference.positions, skin.as_deref(), &options.align)?;
    stages.push(StageTime { stage: "align", seconds: clock.elapsed().as_secs_f64() });

    let clock = Instant::now();
    let spinner = progress(options.progress, 0, "shape PCA");
    let shape_rows: Vec<f32> = meshes.iter().flatten().flatten().copied().collect();
    drop(meshes);
    let shape_pca = pca::fit(&DataMatrix::new(n, 3 * nv, shape_rows)?, &options.shape_pca, "shape PCA")?;
    spinner.finish_and_clear();
    stages.push(StageTime { stage: "shape PCA", seconds: clock.elapsed().as_secs_f64() });

    let texture = match options.texture_size {
        None => None,
        Some(size) => {
            let clock = Instant::now();
            let bar = match &options.delight {
                None => progress(options.progress, n, "loading textures"),
                Some(d) => ray_progress(options.progress, (n * nv * d.rays_per_vertex) as u64, "delighting"),
            };
            // The texel map of the scans' texture size, made once (every scan shares the layout).
            let map = std::sync::OnceLock::new();
            let textures = folder
                .scans
                .par_iter()
                .enumerate()
                .map(|(i, scan)| {
                    let mut image = load_texture(&folder.path_of(&scan.texture))?;
                    match &options.delight {
                        None => bar.inc(1),
                        Some(d) => {
                            let map = map.get_or_init(|| texel_map(folder, image.width, image.height).ok());
                            image = delight_scan(folder, i, &image, d, map.as_ref(), Some(&bar))?;
                        }
                    }
                    Ok::<_, BuildError>(image.resized(size, size))
                })
                .collect::<Result<Vec<_>, _>>()?;
            bar.finish_and_clear();
            let stage = if options.delight.is_some() { "load and delight textures" } else { "load textures" };
            stages.push(StageTime { stage, seconds: clock.elapsed().as_secs_f64() });

            let clock = Instant::now();
            let spinner = progress(options.progress, 0, "texture PCA");
            let rows: Vec<f32> = textures.iter().flat_map(|t| t.pixels.iter().flatten().copied()).collect();
            drop(textures);
            let pca =
                pca::fit(&DataMatrix::new(n, (size * size * 3) as usize, rows)?, &options.texture_pca, "texture PCA")?;
            spinner.finish_and_clear();
            stages.push(StageTime { stage: "texture PCA", seconds: clock.elapsed().as_secs_f64() });
            Some((size, pca))
        }
    };

    let clock = Instant::now();
    let subjects = subject_groups(&folder.scans);
    let regress = |w: &nalgebra::DMatrix<f64>| match &subjects {
        Some(groups) => ridge::fit_leaving_out(w, &ages, groups, &options.ridge),
        None => ridge::fit(w, &ages, &options.ridge),
    };
    let shape_fit = regress(&shape_pca.coefficients)?;
    let texture_fit = match &texture {
        Some((_, pca)) => Some(regress(&pca.coefficients)?),
        None => None,
    };
    stages.push(StageTime { stage: "age regression", seconds: clock.elapsed().as_secs_f64() });

    let truth = match &folder.truth {
        Some(truth) => Some(check_truth(
            folder,
            options.delight.as_ref().filter(|_| texture.is_some()),
            truth,
            &reference.positions,
            skin.as_deref(),
            &shape_pca.model,
            &shape_fit.direction,
            texture.as_ref().zip(texture_fit.as_ref()).map(|((size, pca), fit)| (*size, &pca.model, &fit.direction)),
            &folder.reference.mesh,
        )?),
        None => None,
    };

    let clock = Instant::now();
    let (spot_model, spot_report) = spot_model(folder, options.spots.as_ref())?;
    if spot_model.is_some() {
        stages.push(StageTime { stage: "spot model", seconds: clock.elapsed().as_secs_f64() });
    }
    let clock = Instant::now();
    let wrinkle_model = match &options.wrinkles {
        Some(wrinkle_options) => {
            let build = build_wrinkles(folder, wrinkle_options)?;
            stages.push(StageTime { stage: "wrinkle model", seconds: clock.elapsed().as_secs_f64() });
            let parts = ["wrinkle features and sampling", "wrinkle forest", "wrinkle calibration", "wrinkle detection"];
            for (stage, &seconds) in parts.into_iter().zip(&build.seconds) {
                stages.push(StageTime { stage, seconds });
            }
            Some(build.model)
        }
        None => None,
    };

    let clock = Instant::now();
    let donors = match (&options.donors, &texture) {
        (Some(donor_options), Some((_, texture_pca))) => {
            let ages: Vec<f32> = folder.scans.iter().map(|s| s.age).collect();
            let chosen = spread_over_age(&ages, donor_options.count);
            let detector = wrinkle_model.as_ref().map(|m| &m.detector);
            let donors = build_donors(
                folder,
                &chosen,
                &shape_pca.coefficients,
                Some(&texture_pca.coefficients),
                detector,
                options.delight.as_ref(),
                donor_options,
            )?;
            stages.push(StageTime { stage: "donors", seconds: clock.elapsed().as_secs_f64() });
            donors
        }
        _ => vec![],
    };

    let mesh = folder.reference.mesh.clone();
    let texture_model = texture.as_ref().map(|(size, pca)| TextureModel {
        width: *size,
        height: *size,
        linear: pca.model.clone(),
        coverage: uv_coverage(&mesh, *size),
    });
    let report = BuildReport {
        source: folder.root.display().to_string(),
        scan_count: n,
        vertex_count: nv,
        stages,
        alignment,
        shape: summary(&shape_pca),
        texture: texture.as_ref().map(|(_, p)| summary(p)),
        age: AgeReport {
            left_out: if subjects.is_some() { "subject" } else { "scan" },
            shape: regression_summary(&shape_fit),
            texture: texture_fit.as_ref().map(regression_summary),
        },
        truth,
        spots: spot_report,
    };
    let model = Model {
        meta: ModelMeta {
            producer: format!("faceage-build {}", env!("CARGO_PKG_VERSION")),
            source: format!("{} ({n} scans)", folder.root.display()),
            units: reference.units.clone(),
            scan_count: n as u32,
            seed: None,
        },
        mesh,
        shape: shape_pca.model,
        expression: None,
        texture: texture_model,
        age: Some(AgeModel { shape: shape_fit.direction, texture: texture_fit.map(|f| f.direction) }),
        prt: None,
        details: (spot_model.is_some() || wrinkle_model.is_some() || !donors.is_empty()).then_some(DetailModel {
            donors,
            spots: spot_model,
            wrinkles: wrinkle_model,
        }),
        // Measured on photos only (`photos`): a scan's texture has no print or camera.
        detail_contrast: None,
    };
    Ok((model, report))
}

/// Builds the spot model when asked and every scan has a spot mask.
fn spot_model(
    folder: &ScanFolder,
    options: Option<&SpotOptions>,
) -> Result<(Option<SpotModel>, SpotReport), BuildError> {
    let Some(options) = options else {
        return Ok((None, SpotReport::Skipped { reason: "--no-spots".into() }));
    };
    let unlabelled = folder.scans.iter().filter(|s| s.spot_mask.is_none()).count();
    if unlabelled > 0 {
        let reason = format!("{unlabelled} of {} scans have no spot mask", folder.scans.len());
        return Ok((None, SpotReport::Skipped { reason }));
    }
    let model = build_spot_model(folder, options)?;
    let report = SpotReport::Built {
        count_slope: model.count.slope,
        count_intercept: model.count.intercept,
        training_scans: model.training_scans,
        exemplars: model.exemplars.len(),
    };
    Ok((Some(model), report))
}

/// Alignment uses the skin vertices when the reference names them (hair, eyes and the
/// mouth interior of a scan are the least reliable parts).
fn fit_region(folder: &ScanFolder) -> Option<Vec<u32>> {
    folder.reference.mesh.regions.iter().find(|r| r.name == "skin" && r.vertices.len() >= 3).map(|r| r.vertices.clone())
}

fn progress(enabled: bool, len: usize, message: &'static str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = if len == 0 { ProgressBar::new_spinner() } else { ProgressBar::new(len as u64) };
    let style = if len == 0 {
        ProgressStyle::with_template("{spinner} {msg} {elapsed}")
    } else {
        ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} {elapsed} (eta {eta})")
    };
    if let Ok(style) = style {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message);
    if len == 0 {
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
    }
    bar
}

/// A progress bar counting rays, with the throughput.
fn ray_progress(enabled: bool, rays: u64, message: &'static str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(rays);
    if let Ok(style) = ProgressStyle::with_template(
        "{msg:>18} [{bar:40}] {human_pos}/{human_len} rays, {per_sec} {elapsed} (eta {eta})",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message(message);
    bar
}

fn summary(p: &pca::Pca) -> PcaSummary {
    PcaSummary {
        components: p.model.std_dev.len(),
        explained_variance: p.explained_variance,
        dim: p.model.dim as usize,
    }
}

fn regression_summary(fit: &ridge::RidgeFit) -> RegressionSummary {
    let curve = &fit.direction.loo_curve;
    RegressionSummary {
        lambda: fit.direction.lambda,
        loo_mae_years: fit.direction.loo_mae,
        lambda_inside_range: fit.lambda_inside_range,
        lambda_min: curve.first().map_or(0.0, |c| c.0),
        lambda_max: curve.last().map_or(0.0, |c| c.0),
        loo_curve: curve.clone(),
    }
}

/// The data-space change of one year along the age direction: the instance of the
/// minimal-norm coefficient step `ω / ‖ω‖²` (thesis eq 3.6) minus the mean.
pub fn age_direction_in_data_space(model: &LinearModel, direction: &AgeDirection) -> Vec<f64> {
    let norm2: f64 = direction.omega.iter().map(|&w| (w as f64).powi(2)).sum();
    let dim = model.dim as usize;
    let mut out = vec![0.0f64; dim];
    if norm2 <= 0.0 {
        return out;
    }
    for (i, (&w, &s)) in direction.omega.iter().zip(&model.std_dev).enumerate() {
        let weight = w as f64 / norm2 * s as f64;
        for (o, &u) in out.iter_mut().zip(&model.components[i * dim..(i + 1) * dim]) {
            *o += weight * u as f64;
        }
    }
    out
}

/// Which texels of a `size × size` texture the UV layout covers.
pub fn uv_coverage(mesh: &faceage_formats::model::ReferenceMesh, size: u32) -> Vec<u8> {
    rasterize_uv(&mesh.uvs, &mesh.uv_triangles, size, size)
        .triangle
        .iter()
        .map(|&t| u8::from(t != NO_TRIANGLE))
        .collect()
}

fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        0.0
    } else {
        dot / (na * nb)
    }
}

/// Compares the recovered age directions with the generator's.
#[allow(clippy::too_many_arguments)]
fn check_truth(
    folder: &ScanFolder,
    delight: Option<&DelightOptions>,
    truth: &PhantomTruth,
    reference: &[[f32; 3]],
    fit: Option<&[u32]>,
    shape: &LinearModel,
    shape_direction: &AgeDirection,
    texture: Option<(u32, &LinearModel, &AgeDirection)>,
    mesh: &faceage_formats::model::ReferenceMesh,
) -> Result<TruthCheck, BuildError> {
    if truth.age_shape_per_year.len() != shape.dim as usize {
        return Err(BuildError::Invalid(format!(
            "truth file: age_shape_per_year has {} values, the model's shape has {}",
            truth.age_shape_per_year.len(),
            shape.dim
        )));
    }
    // Alignment absorbs the rigid part of any displacement; compare what is left.
    let true_shape: Vec<f64> =
        remove_rigid_component(&truth.age_shape_per_year, reference, fit, false)?.iter().map(|&v| v as f64).collect();
    let recovered = age_direction_in_data_space(shape, shape_direction);
    let nv = reference.len() as f64;
    let rms = |v: &mut dyn Iterator<Item = f64>| (v.map(|x| x * x).sum::<f64>() / nv).sqrt();
    let shape_per_year_rms_error = rms(&mut recovered.iter().zip(&true_shape).map(|(a, b)| a - b));
    let shape_per_year_rms_true = rms(&mut true_shape.iter().copied());

    let age_texture_cosine = match texture {
        None => None,
        Some((size, model, direction)) => {
            let expected = (truth.texture_width * truth.texture_height * 3) as usize;
            if truth.age_texture_per_year.len() != expected {
                return Err(BuildError::Invalid(format!(
                    "truth file: age_texture_per_year has {} values, expected {}×{}×3",
                    truth.age_texture_per_year.len(),
                    truth.texture_width,
                    truth.texture_height
                )));
            }
            let mut true_image =
                LinearImage::from_interleaved(truth.texture_width, truth.texture_height, &truth.age_texture_per_year);
            // The truth is the albedo change seen through the reference head's ambient
            // occlusion; a delit model holds albedo, so compare with the truth delit alike.
            if let Some(d) = delight {
                let shading = mesh_ambient_shading(reference, &mesh.triangles, d, u64::MAX, None)?;
                let map = texel_map(folder, true_image.width, true_image.height)?;
                true_image = delight_by_vertex_shading(&true_image, &map, &shading)?;
            }
            let true_image = true_image.resized(size, size);
            let coverage = uv_coverage(mesh, size);
            let recovered = age_direction_in_data_space(model, direction);
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for (t, &covered) in coverage.iter().enumerate() {
                if covered == 1 {
                    for k in 0..3 {
                        a.push(recovered[3 * t + k]);
                        b.push(true_image.pixels[t][k] as f64);
                    }
                }
            }
            Some(cosine(&a, &b))
        }
    };
    Ok(TruthCheck {
        age_shape_cosine: cosine(&recovered, &true_shape),
        age_texture_cosine,
        shape_per_year_rms_error,
        shape_per_year_rms_true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(id: &str, subject: Option<&str>) -> ScanRecord {
        ScanRecord {
            id: id.into(),
            age: 40.0,
            sex: None,
            mesh: PathBuf::new(),
            texture: PathBuf::new(),
            wrinkle_mask: None,
            spot_mask: None,
            subject: subject.map(str::to_string),
        }
    }

    #[test]
    fn scans_of_one_subject_are_left_out_together_and_others_alone() {
        let one_each = [scan("a", None), scan("b", Some("bob")), scan("c", None)];
        assert_eq!(subject_groups(&one_each), None);
        // "a" is also the name of a subject: a subject and a scan id are not one group.
        let twice = [scan("a", None), scan("b", Some("bob")), scan("c", Some("a")), scan("d", Some("bob"))];
        assert_eq!(subject_groups(&twice), Some(vec![0, 1, 2, 1]));
    }
}
