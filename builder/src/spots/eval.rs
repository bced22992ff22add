//! Model selection of §7.3 / Table 7.1: specificity and generalisation of the
//! mean-density baseline and of the proposed model on held-out scans, under the
//! point-pattern distance of §7.3.2.

use super::blobs;
use super::density::{correlation, DensityGrid};
use super::distance::PatternMetric;
use super::model::{extract_all, load_labelled, reference_cm, texture_map, SpotCounter, RASTER_PER_CELL};
use crate::error::BuildError;
use crate::pca::reconstruct;
use crate::phantom::fields::{standard_normal, stream};
use crate::phantom::texels::TexelMap;
use faceage_formats::details::{SpotModel, WrinkleModel};
use faceage_formats::scan::ScanFolder;
use faceage_formats::truth::PhantomTruth;
use rand::Rng;
use rand_distr::{Distribution, Poisson};
use rayon::prelude::*;
use serde::Serialize;

/// Random-stream purposes of the model samples.
const BASELINE_SAMPLES: u64 = 101;
const PROPOSED_SAMPLES: u64 = 102;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelScores {
    /// Mean over model samples of the distance to the nearest test pattern.
    pub specificity: f64,
    /// Mean over test patterns of the distance to the nearest model sample.
    pub generalization: f64,
    pub total: f64,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SpotTruthReport {
    pub count_slope: f32,
    pub count_intercept: f32,
    /// Pearson correlation of the model's mean density with the true density over
    /// the grid cells the head covers.
    pub density_correlation: f64,
    /// Pooled pixel F1 of the model's texture-only detector against the test masks.
    pub spot_detector_f1: f64,
    /// Pooled pixel F1 of the model's wrinkle detector against the test scans' wrinkle
    /// masks; `None` with the reason in `wrinkle_detector_gap` (no wrinkle model, or a
    /// test scan without a wrinkle mask).
    pub wrinkle_detector_f1: Option<f64>,
    pub wrinkle_detector_gap: Option<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SpotEvalReport {
    pub baseline: ModelScores,
    pub proposed: ModelScores,
    pub count_slope: f32,
    pub count_intercept: f32,
    pub samples: usize,
    pub test_scans: usize,
    /// Mean number of segmented spots per test scan.
    pub test_mean_count: f64,
    pub cutoff_cm: f32,
    pub epsilon_cm: f32,
    pub truth: Option<SpotTruthReport>,
}

/// [`eval_spots_with`] under the default distance parameters.
pub fn eval_spots(
    model: &SpotModel,
    test: &ScanFolder,
    samples: usize,
    seed: u64,
) -> Result<SpotEvalReport, BuildError> {
    eval_spots_with(model, test, samples, seed, &PatternMetric::default())
}

/// Specificity and generalisation (§7.3.1) of the baseline (a Poisson process with
/// the training mean density, whose integral is the mean count) and of the proposed
/// model (density shape from the PCA, count from the count model at an age drawn
/// uniformly over the training range) against the segmented spots of `test`.
pub fn eval_spots_with(
    model: &SpotModel,
    test: &ScanFolder,
    samples: usize,
    seed: u64,
    metric: &PatternMetric,
) -> Result<SpotEvalReport, BuildError> {
    if samples == 0 {
        return Err(BuildError::Invalid("eval-spots: needs at least one model sample".into()));
    }
    let grid = DensityGrid::new(
        &test.reference.mesh,
        &reference_cm(test)?,
        model.grid_size,
        model.grid_size * RASTER_PER_CELL,
    )?;
    if grid.cells() != model.density.dim as usize {
        return Err(BuildError::Invalid(format!(
            "eval-spots: the model's density has {} values, its {}² grid needs {}",
            model.density.dim,
            model.grid_size,
            grid.cells()
        )));
    }
    let map = texture_map(test)?;
    if model.count.single_area_pmf.iter().sum::<f32>() <= 0.0 {
        return Err(BuildError::Invalid("eval-spots: the model has no single-spot area distribution".into()));
    }
    let counter = SpotCounter::from_pmf(&model.count.single_area_pmf);
    let mut scans = extract_all(test, &map, 0)?;
    scans.par_iter_mut().for_each(|s| counter.apply(s));
    let tests: Vec<Vec<[f32; 3]>> = scans.iter().map(|s| s.positions()).collect();

    let baseline_density: Vec<f32> = model.density.mean.iter().map(|&d| d.max(0.0)).collect();
    let baseline = score(&tests, metric, samples, |j| {
        let mut rng = stream(seed, j as u64, BASELINE_SAMPLES);
        let count = poisson(baseline_density.iter().map(|&d| d as f64).sum(), &mut rng);
        grid.sample(&baseline_density, count, &mut rng)
    });
    let proposed = score(&tests, metric, samples, |j| {
        let mut rng = stream(seed, j as u64, PROPOSED_SAMPLES);
        let coefficients: Vec<f64> = model.density.std_dev.iter().map(|_| standard_normal(&mut rng) as f64).collect();
        let density: Vec<f32> = reconstruct(&model.density, &coefficients).iter().map(|&d| d.max(0.0)).collect();
        let c = &model.count;
        let age = if c.age_max > c.age_min { rng.random_range(c.age_min..=c.age_max) } else { c.age_min };
        let count = poisson((c.slope * age + c.intercept).max(0.0) as f64, &mut rng);
        grid.sample(&density, count, &mut rng)
    });
    let detector_f1 = detector_f1(model, test, &map)?;
    let truth = test.truth.as_ref().map(|t| truth_report(model, &grid, t, detector_f1));
    Ok(SpotEvalReport {
        baseline,
        proposed,
        count_slope: model.count.slope,
        count_intercept: model.count.intercept,
        samples,
        test_scans: tests.len(),
        test_mean_count: tests.iter().map(Vec::len).sum::<usize>() as f64 / tests.len().max(1) as f64,
        cutoff_cm: metric.cutoff_cm,
        epsilon_cm: metric.epsilon_cm,
        truth,
    })
}

fn poisson(lambda: f64, rng: &mut impl Rng) -> usize {
    match Poisson::new(lambda) {
        Ok(p) if lambda > 0.0 => p.sample(rng) as usize,
        _ => 0,
    }
}

/// Distances between `samples` patterns drawn by `draw` and every test pattern.
fn score(
    tests: &[Vec<[f32; 3]>],
    metric: &PatternMetric,
    samples: usize,
    draw: impl Fn(usize) -> Vec<[f32; 3]> + Sync,
) -> ModelScores {
    let rows: Vec<Vec<f64>> = (0..samples)
        .into_par_iter()
        .map(|j| {
            let s = draw(j);
            tests.iter().map(|t| metric.distance(&s, t)).collect()
        })
        .collect();
    let specificity =
        rows.iter().map(|r| r.iter().copied().fold(f64::INFINITY, f64::min)).sum::<f64>() / samples as f64;
    let generalization = if tests.is_empty() {
        f64::NAN
    } else {
        (0..tests.len()).map(|t| rows.iter().map(|r| r[t]).fold(f64::INFINITY, f64::min)).sum::<f64>()
            / tests.len() as f64
    };
    ModelScores { specificity, generalization, total: specificity + generalization }
}

/// The true density resampled to the model grid: each true cell goes to the model
/// cell holding its centre.
/// The texture-only detector's pooled pixel F1 over the test scans' masks.
fn detector_f1(model: &SpotModel, test: &ScanFolder, map: &TexelMap) -> Result<f64, BuildError> {
    let counts = test
        .scans
        .par_iter()
        .map(|r| {
            let (texture, mask) = load_labelled(test, r, map)?;
            Ok(blobs::confusion(map, &blobs::detect(map, &texture, &model.detector), &mask))
        })
        .collect::<Result<Vec<_>, BuildError>>()?;
    let total = counts.iter().fold([0u64; 3], |a, c| [a[0] + c[0], a[1] + c[1], a[2] + c[2]]);
    Ok(blobs::f1(total))
}

fn truth_report(model: &SpotModel, grid: &DensityGrid, truth: &PhantomTruth, detector_f1: f64) -> SpotTruthReport {
    let (s, ts) = (model.grid_size as usize, truth.spot_density_size as usize);
    let mut resampled = vec![0.0f32; s * s];
    if ts > 0 && truth.spot_density.len() == ts * ts {
        for ty in 0..ts {
            for tx in 0..ts {
                let (x, y) = ((2 * tx + 1) * s / (2 * ts), (2 * ty + 1) * s / (2 * ts));
                resampled[y * s + x] += truth.spot_density[ty * ts + tx];
            }
        }
    }
    let density_correlation =
        correlation(&model.density.mean, &resampled, |i| grid.cell_area[i] > 0.0 && (ts >= s || resampled[i] > 0.0));
    SpotTruthReport {
        count_slope: truth.spot_count_slope,
        count_intercept: truth.spot_count_intercept,
        density_correlation,
        spot_detector_f1: detector_f1,
        wrinkle_detector_f1: None,
        wrinkle_detector_gap: Some("not evaluated".into()),
    }
}

/// Fills the truth report's wrinkle-detector F1 from `wrinkles` on `test` (the issue
/// asks for both detectors' held-out pixel F1), or states why it is missing.
pub fn add_wrinkle_f1(
    report: &mut SpotEvalReport,
    wrinkles: Option<&WrinkleModel>,
    test: &ScanFolder,
) -> Result<(), BuildError> {
    let Some(truth) = report.truth.as_mut() else { return Ok(()) };
    let gap = match wrinkles {
        None => Some("the model has no wrinkle model (build with --wrinkles)".to_string()),
        Some(_) => test
            .scans
            .iter()
            .find(|r| r.wrinkle_mask.is_none())
            .map(|r| format!("test scan {} has no wrinkle mask", r.id)),
    };
    match (wrinkles, gap) {
        (Some(w), None) => {
            truth.wrinkle_detector_f1 = Some(crate::wrinkles::evaluate_detector(&w.detector, test)?.f1());
            truth.wrinkle_detector_gap = None;
        }
        (_, gap) => {
            truth.wrinkle_detector_f1 = None;
            truth.wrinkle_detector_gap = gap;
        }
    }
    Ok(())
}
