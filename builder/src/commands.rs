//! The builder's smaller subcommands: each loads a model or a scan folder, runs one
//! library stage, and writes the result atomically.

use std::path::{Path, PathBuf};

use faceage_formats::container::{load_model, save_model, write_atomically};
use faceage_formats::scan::open_scan_folder;

use crate::prt::{bake_momo_prt_with_expression, BakeOptions, MomoOptions, MomoOutcome};
use crate::spots::eval_spots;
use crate::BuildError;

/// Options of `faceage-build prt`.
#[derive(Debug, Clone, clap::Args)]
pub struct PrtArgs {
    /// The model to add self-shadowing to.
    #[arg(long)]
    pub model: PathBuf,
    /// Where to write the model with its PRT section.
    #[arg(long)]
    pub out: PathBuf,
    /// Leading shape components the MoMo-PRT maps take.
    #[arg(long, default_value_t = 10)]
    pub components: usize,
    /// Ray-traced training shapes (corners of the ±extent hypercube).
    #[arg(long, default_value_t = 600)]
    pub shapes: usize,
    /// Rays per vertex.
    #[arg(long, default_value_t = 256)]
    pub rays: usize,
    /// Half edge of the training hypercube in standard deviations; by default √(6 / k) for
    /// k map coefficients, so that the corners lie at Mahalanobis distance √6 ≈ 2.45
    /// whatever k is. The thesis used 2, but its corners lie at 2√k, where occlusion is far
    /// from linear: the maps' constant then carries the curvature and every face near the
    /// mean is off (ICT, k = 6: 1.8 % ambient error at 0–2σ against 0.68 % at ±1σ, linear
    /// maps). What counts is the corners' distance. With 32 axial replicates and 64 centres
    /// the ICT import (k = 6) measured 0.245 % ambient within 2σ at ±1σ (corners at 2.45)
    /// against 0.249 % at ±0.75σ, the phantom (k = 10) 0.229 % at ±0.75σ (corners at 2.37)
    /// against 0.292 % at ±1σ (3.16); with 2 replicates and 4 centres the phantom measured
    /// 0.320 % at ±1σ, 0.50 % at ±1.5σ and 0.78 % at ±2.5σ.
    #[arg(long)]
    pub extent: Option<f32>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder of per-shape checkpoints: an interrupted bake resumes from it.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Leading expression components the maps take after the shape ones (0: neutral).
    #[arg(long, default_value_t = 0)]
    pub expression_components: usize,
    /// Bake every training shape with the same seed (the old way; the Monte Carlo
    /// noise then lands unaveraged in the maps' constant).
    #[arg(long)]
    pub common_random_numbers: bool,
    /// Linear maps from corners only. The default is quadratic maps (θ_i² columns too)
    /// on a central composite design (corners, axial points, centre points): on the ICT
    /// import (k = 6, 256 rays, 1024-ray reference, eye overlays transparent) 0.29 / 0.20 %
    /// ambient / shadow error within 2σ with the default design (92 shapes).
    #[arg(long)]
    pub linear: bool,
    /// Distance of the axial points in standard deviations (quadratic maps). 1.5σ lies
    /// beyond the corners' |θ_i| (1 for k = 6) and below the 2σ the error summary reaches;
    /// ICT: 0.29 % ambient with 2 replicates and 4 centres, against 0.33 % with one
    /// replicate at 2σ and 2 centres (78 shapes; 2.5–3σ faces: 0.56 / 0.71 % against
    /// 0.52 / 0.66 %); phantom (k = 10, 2 replicates, 4 centres): 0.320 % at 1.5σ, 0.329 %
    /// at 1σ, 0.333 % at 2σ.
    #[arg(long, default_value_t = 1.5)]
    pub axial: f32,
    /// Axial points per side and coefficient (quadratic maps; replicates average the
    /// bake noise of the θ_i² columns, which only the axial and centre shapes tell apart).
    /// Phantom model, k = 10, 600 corners, ambient error within 2σ: 0.320 % with 2
    /// replicates and 4 centres, 0.308 % with 8 / 16, 0.301 % with 16 / 32, 0.292 % with
    /// 32 / 64; all 1024 corners with 8 / 16: 0.319 % (more corners do not help).
    #[arg(long, default_value_t = 32)]
    pub axial_replicates: usize,
    /// Training shapes at the mean face (quadratic maps).
    #[arg(long, default_value_t = 64)]
    pub centre_shapes: usize,
    /// Quadratic maps keep the square of a coefficient whose column's RMS is at least
    /// this share of the largest square column's (0 keeps every square). Each dropped
    /// square saves 9 bytes per vertex that every shading reads.
    #[arg(long, default_value_t = 0.1)]
    pub min_curvature: f32,
}

/// The default half edge of the training hypercube: √(6 / k), corners at Mahalanobis
/// distance √6 (see [`PrtArgs::extent`]).
fn default_extent(coefficients: usize) -> f32 {
    (6.0 / coefficients.max(1) as f32).sqrt()
}

/// `faceage-build prt`: bakes MoMo-PRT for a model.
pub fn run_prt(args: &PrtArgs) -> Result<(), BuildError> {
    let mut model = load_model(&args.model)?;
    let options = MomoOptions {
        components: args.components,
        expression_components: args.expression_components,
        common_random_numbers: args.common_random_numbers,
        quadratic: !args.linear,
        axial_sigma: args.axial,
        axial_replicates: args.axial_replicates,
        centre_shapes: args.centre_shapes,
        min_curvature: args.min_curvature,
        training_shapes: args.shapes,
        extent_sigma: args.extent.unwrap_or_else(|| default_extent(args.components + args.expression_components)),
        bake: BakeOptions { rays_per_vertex: args.rays, seed: args.seed },
        checkpoint: args.checkpoint.clone(),
        transparent: model.mesh.transparent_vertices(),
        progress: true,
        ..MomoOptions::default()
    };
    let (outcome, stats) =
        bake_momo_prt_with_expression(&model.shape, model.expression.as_ref(), &model.mesh.triangles, &options)?;
    match outcome {
        MomoOutcome::Done(prt) => {
            let prt_bytes = prt.map_bytes();
            let squared: Vec<u32> = prt.squared.iter().map(|c| c + 1).collect();
            model.prt = Some(prt);
            save_model(&model, &args.out)?;
            eprintln!(
                "faceage-build: wrote {} ({} shapes baked, {} resumed, {:.1} M rays/s, {:.0} s; maps {:.2} MB, \
                 squares of coefficients {squared:?}, largest |W| {:.4}, max quantisation error {:.2e})",
                args.out.display(),
                stats.baked,
                stats.resumed,
                stats.rays as f64 / stats.seconds.max(1e-9) / 1e6,
                stats.seconds,
                prt_bytes as f64 / 1e6,
                stats.largest_map_value,
                stats.max_quantisation_error
            );
            Ok(())
        }
        MomoOutcome::Interrupted { finished, total } => Err(BuildError::Invalid(format!(
            "the bake stopped after {finished} of {total} shapes; run the same command again to resume"
        ))),
    }
}

/// Options of `faceage-build eval-spots`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalSpotsArgs {
    /// A model with a pigment-spot model (built from scans with spot masks).
    #[arg(long)]
    pub model: PathBuf,
    /// Held-out scan folder with spot masks.
    #[arg(long)]
    pub test: PathBuf,
    /// Where to write the JSON report.
    #[arg(long)]
    pub report: PathBuf,
    /// Spot patterns sampled from each model.
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// `faceage-build eval-spots`: specificity and generalisation of the spot model
/// against the mean-density baseline (thesis Table 7.1).
pub fn run_eval_spots(args: &EvalSpotsArgs) -> Result<(), BuildError> {
    let model = load_model(&args.model)?;
    let details = model.details;
    let spots = details.as_ref().and_then(|d| d.spots.as_ref()).ok_or_else(|| {
        BuildError::Invalid(format!(
            "{}: the model has no pigment-spot model (build it from scans with spot masks)",
            args.model.display()
        ))
    })?;
    let test = open_scan_folder(&args.test)?;
    let mut report = eval_spots(spots, &test, args.samples, args.seed)?;
    crate::spots::eval::add_wrinkle_f1(&mut report, details.as_ref().and_then(|d| d.wrinkles.as_ref()), &test)?;
    write_json(&args.report, &report)?;
    println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    Ok(())
}

/// Writes pretty JSON atomically.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), BuildError> {
    let bytes = serde_json::to_vec_pretty(value)
        .map_err(|e| BuildError::Invalid(format!("cannot encode {}: {e}", path.display())))?;
    write_atomically(path, |w| std::io::Write::write_all(w, &bytes))?;
    Ok(())
}

/// Options of `faceage-build eval-prt`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalPrtArgs {
    /// A model with a PRT section (from `faceage-build prt`).
    #[arg(long)]
    pub model: PathBuf,
    /// Where to write the JSON report.
    #[arg(long)]
    pub report: PathBuf,
    /// Rays per vertex of the full-PRT reference bakes.
    #[arg(long, default_value_t = 256)]
    pub rays: usize,
    /// Random faces per distance from the mean (0, 0.5, …, 3σ).
    #[arg(long, default_value_t = 10)]
    pub faces_per_distance: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rays per vertex of the error reference (default 4 × --rays, own seed).
    #[arg(long)]
    pub reference_rays: Option<usize>,
    /// Faces whose full bake is timed for the speed-ups.
    #[arg(long, default_value_t = 7)]
    pub timing_faces: usize,
    /// Keep the expression neutral in the random faces even if the maps take expressions.
    #[arg(long)]
    pub no_vary_expression: bool,
    /// Folder keeping the reference bakes, so that evaluating other models against the
    /// same faces (same seed, rays, mesh) does not bake them again.
    #[arg(long)]
    pub reference_cache: Option<PathBuf>,
}

/// `faceage-build eval-prt`: MoMo-PRT and local shading against full PRT (thesis Fig 4.3,
/// Table 4.1).
pub fn run_eval_prt(args: &EvalPrtArgs) -> Result<(), BuildError> {
    let model = load_model(&args.model)?;
    let options = crate::prt::EvalOptions {
        rays_per_vertex: args.rays,
        faces_per_distance: args.faces_per_distance,
        seed: args.seed,
        reference_rays: args.reference_rays,
        timing_faces: args.timing_faces,
        vary_expression: !args.no_vary_expression,
        reference_cache: args.reference_cache.clone(),
        ..crate::prt::EvalOptions::default()
    };
    let report = crate::prt::eval_prt(&model, &options)?;
    write_json(&args.report, &report)?;
    println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    Ok(())
}
