//! Building the pigment-spot model (thesis §7.2) from a scan folder's spot masks.

use super::blobs;
use super::density::DensityGrid;
use super::detect::{patch, segment, DetectedSpot};
use crate::error::BuildError;
use crate::pca::{fit, DataMatrix, PcaOptions};
use crate::phantom::fields::stream;
use crate::phantom::texels::TexelMap;
use faceage_formats::details::{SpotColourModel, SpotCountModel, SpotDetector, SpotExemplar, SpotModel, SpotSizeModel};
use faceage_formats::image::LinearImage;
use faceage_formats::scan::{load_mask, load_texture, ScanFolder, ScanRecord};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{DMatrix, Matrix3, Matrix4, Vector4};
use rand::Rng;
use rayon::prelude::*;

/// Random-stream purpose of the parallel-analysis null patterns.
const NULL_PATTERNS: u64 = 103;

/// Density raster texels per grid cell side.
pub const RASTER_PER_CELL: u32 = 2;

/// Options of the spot model.
#[derive(Clone, Debug, PartialEq)]
pub struct SpotOptions {
    /// Kernel fall-off of eq 7.1 (cm).
    pub sigma_cm: f32,
    /// Side of the UV density grid.
    pub grid_size: u32,
    /// Radius histogram bin edges (cm), ascending; the last bin is open.
    pub size_bins_cm: Vec<f32>,
    /// Side of the exemplar texture patches (texels).
    pub patch_size: u32,
    /// At most this many exemplars, chosen evenly over the training spots.
    pub max_exemplars: usize,
    /// Fraction of the density variance the PCA keeps.
    pub variance_fraction: f64,
    /// Rounds of parallel analysis that further keep only the components above the
    /// sampling-noise level (0: keep `variance_fraction`).
    pub parallel_analysis_rounds: usize,
}

impl Default for SpotOptions {
    fn default() -> Self {
        Self {
            sigma_cm: 0.7,
            grid_size: 64,
            size_bins_cm: (0..10).map(|k| 0.05 * k as f32).collect(),
            patch_size: 9,
            max_exemplars: 2000,
            variance_fraction: 0.99,
            parallel_analysis_rounds: 3,
        }
    }
}

/// The spots found in one scan.
#[derive(Clone, Debug)]
pub struct ScanSpots {
    pub id: String,
    pub age: f32,
    pub spots: Vec<DetectedSpot>,
    /// Texture patches around the spots (empty when not asked for).
    pub patches: Vec<Vec<[f32; 3]>>,
    /// Estimated spot count (the segment count until [`SpotCounter::apply`]).
    pub count: f64,
}

impl ScanSpots {
    /// Spot centres, each segment repeated by its multiplicity.
    pub fn positions(&self) -> Vec<[f32; 3]> {
        self.spots.iter().flat_map(|s| std::iter::repeat_n(s.position, s.multiplicity.max(1) as usize)).collect()
    }
}

/// Most spots one segment is taken to hold.
const MAX_MERGED: usize = 6;
/// A segment whose barycentre has no other segment's within this distance (cm) is
/// isolated: its area is taken as a single spot's.
pub const ISOLATION_CM: f32 = 1.0;
/// EM rounds refining the single-spot area distribution.
const REFINE_ROUNDS: usize = 10;

/// Counts the spots of merged segments from their texel area: a segment of k spots
/// has about the summed area of k single spots, so its area distribution is the k-fold
/// convolution f_k of the single-spot distribution f_1 (learned from isolated segments).
/// Per scan, the merge proportions π_k are fitted by EM; the scan's count is
/// Σ_segments E[k | area] and each segment's multiplicity its most probable k.
#[derive(Clone, Debug)]
pub struct SpotCounter {
    /// f_k(area) for k = 1..=MAX_MERGED (index = texels).
    pmfs: Vec<Vec<f64>>,
}

impl SpotCounter {
    /// f_1 from the isolated segments of `scans`.
    pub fn from_scans(scans: &[ScanSpots]) -> Result<Self, BuildError> {
        let iso2 = ISOLATION_CM * ISOLATION_CM;
        let mut hist: Vec<f64> = Vec::new();
        let mut n = 0usize;
        for s in scans {
            for (i, a) in s.spots.iter().enumerate() {
                let isolated = s.spots.iter().enumerate().all(|(j, b)| {
                    j == i || {
                        let d2: f32 = (0..3).map(|k| (a.position[k] - b.position[k]).powi(2)).sum();
                        d2 > iso2
                    }
                });
                if isolated {
                    let t = a.texels as usize;
                    if hist.len() <= t {
                        hist.resize(t + 1, 0.0);
                    }
                    hist[t] += 1.0;
                    n += 1;
                }
            }
        }
        if n < 10 {
            return Err(BuildError::Invalid(format!(
                "spot model: only {n} isolated spots (none within {ISOLATION_CM} cm of another) to learn the single-spot area"
            )));
        }
        // Isolated segments still hold a few merges: refine f_1 by EM over every
        // segment, weighting each area by its responsibility of being one spot.
        let mut counter = Self::from_pmf(&hist.iter().map(|&h| (h / n as f64) as f32).collect::<Vec<_>>());
        for _ in 0..REFINE_ROUNDS {
            let mut single = vec![0.0f64; hist.len().max(1)];
            for s in scans {
                let areas: Vec<usize> = s.spots.iter().map(|p| p.texels as usize).collect();
                for (r, &t) in counter.responsibilities(&areas).iter().zip(&areas) {
                    if t >= single.len() {
                        single.resize(t + 1, 0.0);
                    }
                    single[t] += r[0];
                }
            }
            let total: f64 = single.iter().sum();
            if total <= 0.0 {
                break;
            }
            counter = Self::from_pmf(&single.iter().map(|&h| (h / total) as f32).collect::<Vec<_>>());
        }
        Ok(counter)
    }

    /// The counter of a stored single-spot area distribution.
    pub fn from_pmf(single: &[f32]) -> Self {
        let f1: Vec<f64> = single.iter().map(|&p| p.max(0.0) as f64).collect();
        let mut pmfs = vec![f1.clone()];
        for _ in 1..MAX_MERGED {
            let prev = &pmfs[pmfs.len() - 1];
            let mut next = vec![0.0f64; prev.len() + f1.len()];
            for (a, &p) in prev.iter().enumerate() {
                for (b, &q) in f1.iter().enumerate() {
                    next[a + b] += p * q;
                }
            }
            pmfs.push(next);
        }
        Self { pmfs }
    }

    pub fn single_pmf(&self) -> Vec<f32> {
        self.pmfs[0].iter().map(|&p| p as f32).collect()
    }

    /// f_k(t) with a small floor, so that unseen areas still get a (large-k) answer.
    fn likelihood(&self, k: usize, texels: usize) -> f64 {
        self.pmfs[k].get(texels).copied().unwrap_or(0.0) + 1e-9
    }

    /// Per segment area, P(k spots | area) for k = 1..=MAX_MERGED under the scan's own
    /// merge proportions (EM).
    fn responsibilities(&self, areas: &[usize]) -> Vec<Vec<f64>> {
        let mut pi = [1.0 / MAX_MERGED as f64; MAX_MERGED];
        let mut resp = vec![vec![0.0f64; MAX_MERGED]; areas.len()];
        if areas.is_empty() {
            return resp;
        }
        for _ in 0..50 {
            for (r, &t) in resp.iter_mut().zip(areas) {
                let mut sum = 0.0;
                for k in 0..MAX_MERGED {
                    r[k] = pi[k] * self.likelihood(k, t);
                    sum += r[k];
                }
                r.iter_mut().for_each(|x| *x /= sum.max(1e-300));
            }
            for k in 0..MAX_MERGED {
                pi[k] = resp.iter().map(|r| r[k]).sum::<f64>() / areas.len() as f64;
            }
        }
        resp
    }

    /// Sets the multiplicities and the count of `scan`.
    pub fn apply(&self, scan: &mut ScanSpots) {
        let areas: Vec<usize> = scan.spots.iter().map(|s| s.texels as usize).collect();
        let resp = self.responsibilities(&areas);
        let mut count = 0.0;
        for (spot, r) in scan.spots.iter_mut().zip(&resp) {
            count += r.iter().enumerate().map(|(k, &p)| (k + 1) as f64 * p).sum::<f64>();
            let best = (0..MAX_MERGED).max_by(|&a, &b| r[a].total_cmp(&r[b])).unwrap_or(0);
            spot.multiplicity = best as u32 + 1;
        }
        scan.count = count;
    }
}

/// Centimetres per unit of the scan folder's length unit.
pub(crate) fn cm_per_unit(units: &str) -> Result<f32, BuildError> {
    match units.trim().to_ascii_lowercase().as_str() {
        "cm" => Ok(1.0),
        "mm" => Ok(0.1),
        "m" => Ok(100.0),
        other => Err(BuildError::Invalid(format!("spot model: unknown length unit {other:?} (cm, mm or m)"))),
    }
}

/// The reference head in cm.
pub(crate) fn reference_cm(folder: &ScanFolder) -> Result<Vec<[f32; 3]>, BuildError> {
    let s = cm_per_unit(&folder.reference.units)?;
    Ok(folder.reference.positions.iter().map(|p| p.map(|v| v * s)).collect())
}

/// The texel map of the folder's textures (the size of the first scan's texture).
pub fn texture_map(folder: &ScanFolder) -> Result<TexelMap, BuildError> {
    let first =
        folder.scans.first().ok_or_else(|| BuildError::Invalid("spot model: the scan folder is empty".into()))?;
    let tex = load_texture(&folder.path_of(&first.texture))?;
    TexelMap::new(&folder.reference.mesh, &reference_cm(folder)?, tex.width, tex.height)
}

/// Segments the spot mask of `record` and measures its spots on its texture.
/// `patch_size` 0 skips the exemplar patches.
pub fn extract_scan_spots(
    folder: &ScanFolder,
    record: &ScanRecord,
    map: &TexelMap,
    patch_size: u32,
) -> Result<ScanSpots, BuildError> {
    let (texture, mask) = load_labelled(folder, record, map)?;
    let spots = segment(map, &mask, Some(&texture));
    let patches = if patch_size > 0 {
        spots.iter().map(|s| patch(&texture, s.centre_texel, patch_size)).collect()
    } else {
        vec![]
    };
    let count = spots.len() as f64;
    Ok(ScanSpots { id: record.id.clone(), age: record.age, spots, patches, count })
}

/// [`extract_scan_spots`] for every scan of `folder`, in parallel with progress.
pub fn extract_all(folder: &ScanFolder, map: &TexelMap, patch_size: u32) -> Result<Vec<ScanSpots>, BuildError> {
    let bar = ProgressBar::new(folder.scans.len() as u64);
    if let Ok(style) = ProgressStyle::with_template("spots: segmenting [{bar:40}] {pos}/{len} {elapsed}") {
        bar.set_style(style.progress_chars("=> "));
    }
    let out = folder
        .scans
        .par_iter()
        .map(|r| {
            let s = extract_scan_spots(folder, r, map, patch_size);
            bar.inc(1);
            s
        })
        .collect::<Result<Vec<_>, _>>();
    bar.finish_and_clear();
    out
}

/// Builds the spot model from every scan of `folder` (each needs a spot mask).
pub fn build_spot_model(folder: &ScanFolder, options: &SpotOptions) -> Result<SpotModel, BuildError> {
    let map = texture_map(folder)?;
    let scans = extract_all(folder, &map, options.patch_size)?;
    let grid = DensityGrid::new(
        &folder.reference.mesh,
        &reference_cm(folder)?,
        options.grid_size,
        options.grid_size * RASTER_PER_CELL,
    )?;
    let mut model = fit_spot_model(&grid, &scans, options)?;
    model.detector = train_detector(folder, &map)?;
    Ok(model)
}

/// At most this many training scans choose the detector thresholds.
const DETECTOR_SCANS: usize = 12;

/// The texture-only detector's thresholds from up to `DETECTOR_SCANS` training scans.
pub fn train_detector(folder: &ScanFolder, map: &TexelMap) -> Result<SpotDetector, BuildError> {
    let n = folder.scans.len();
    let m = n.clamp(1, DETECTOR_SCANS);
    let pick: Vec<&ScanRecord> = (0..m.min(n)).map(|k| &folder.scans[k * n / m]).collect();
    let training = pick.par_iter().map(|r| load_labelled(folder, r, map)).collect::<Result<Vec<_>, _>>()?;
    let masks = folder
        .scans
        .par_iter()
        .map(|r| {
            let path = r.spot_mask.as_ref().ok_or_else(|| {
                BuildError::Invalid(format!(
                    "scan {}: no spot mask in scans.csv; the spot model needs spot labels",
                    r.id
                ))
            })?;
            Ok(load_mask(&folder.path_of(path), map.width, map.height)?)
        })
        .collect::<Result<Vec<_>, BuildError>>()?;
    let scales = blobs::Scales::new(map.median_cm_per_texel());
    let support = blobs::support(map.width as usize, map.height as usize, &masks, scales.support as usize);
    Ok(blobs::train(map, &training, &scales, support))
}

/// A scan's texture and spot mask, checked against `map`.
pub fn load_labelled(
    folder: &ScanFolder,
    record: &ScanRecord,
    map: &TexelMap,
) -> Result<(LinearImage, Vec<u8>), BuildError> {
    let mask_path = record.spot_mask.as_ref().ok_or_else(|| {
        BuildError::Invalid(format!("scan {}: no spot mask in scans.csv; the spot model needs spot labels", record.id))
    })?;
    let texture_path = folder.path_of(&record.texture);
    let texture = load_texture(&texture_path)?;
    if (texture.width, texture.height) != (map.width, map.height) {
        return Err(BuildError::Invalid(format!(
            "{}: texture is {}×{}, the other scans' are {}×{}",
            texture_path.display(),
            texture.width,
            texture.height,
            map.width,
            map.height
        )));
    }
    let mask = load_mask(&folder.path_of(mask_path), map.width, map.height)?;
    Ok((texture, mask))
}

/// Eq 7.1 on the grid, scaled to sum to `mean_count`: the PCA models where spots are,
/// the count model how many (otherwise the first component is mostly the count).
fn scaled_density(grid: &DensityGrid, centres: &[[f32; 3]], sigma_cm: f32, mean_count: f64) -> Vec<f32> {
    let d = grid.density(centres, sigma_cm);
    let total: f64 = d.iter().map(|&v| v as f64).sum();
    let scale = if total > 0.0 { mean_count / total } else { 0.0 };
    d.iter().map(|&v| (v as f64 * scale) as f32).collect()
}

/// Horn's parallel analysis: the number of leading density components whose variance
/// exceeds that of the same component of null data. A null scan has as many segments
/// as the real one, drawn at random from all training scans' segments: the same
/// sampling and merge noise, but no per-subject pattern.
fn parallel_analysis(
    grid: &DensityGrid,
    scans: &[ScanSpots],
    eigenvalues: &[f64],
    options: &SpotOptions,
    mean_count: f64,
) -> Result<usize, BuildError> {
    let pool: Vec<&DetectedSpot> = scans.iter().flat_map(|s| &s.spots).collect();
    if pool.is_empty() {
        return Ok(0);
    }
    let mut null = vec![0.0f64; eigenvalues.len()];
    for round in 0..options.parallel_analysis_rounds {
        let densities: Vec<Vec<f32>> = scans
            .par_iter()
            .enumerate()
            .map(|(i, s)| {
                let mut rng = stream(round as u64, i as u64, NULL_PATTERNS);
                let centres: Vec<[f32; 3]> = (0..s.spots.len())
                    .flat_map(|_| {
                        let p = pool[rng.random_range(0..pool.len())];
                        std::iter::repeat_n(p.position, p.multiplicity.max(1) as usize)
                    })
                    .collect();
                scaled_density(grid, &centres, options.sigma_cm, mean_count)
            })
            .collect();
        let opts = PcaOptions { variance_fraction: 1.0, max_components: Some(1) };
        let pca = fit(&DataMatrix::from_rows(&densities)?, &opts, "spot density (parallel analysis)")?;
        for (n, e) in null.iter_mut().zip(&pca.eigenvalues) {
            *n += e / options.parallel_analysis_rounds as f64;
        }
    }
    Ok(eigenvalues.iter().zip(&null).take_while(|(e, n)| e > n).count())
}

/// The spot model of already segmented scans.
pub fn fit_spot_model(grid: &DensityGrid, scans: &[ScanSpots], options: &SpotOptions) -> Result<SpotModel, BuildError> {
    if scans.len() < 2 {
        return Err(BuildError::Invalid(format!("spot model: needs at least 2 scans, got {}", scans.len())));
    }
    if options.size_bins_cm.is_empty() || options.size_bins_cm.windows(2).any(|w| w[1] <= w[0]) {
        return Err(BuildError::Invalid("spot model: size bin edges must be ascending and non-empty".into()));
    }
    let counter = SpotCounter::from_scans(scans)?;
    let mut scans = scans.to_vec();
    scans.par_iter_mut().for_each(|s| counter.apply(s));
    let scans = &scans[..];
    let mean_count = scans.iter().map(|s| s.count).sum::<f64>() / scans.len() as f64;
    let densities: Vec<Vec<f32>> =
        scans.par_iter().map(|s| scaled_density(grid, &s.positions(), options.sigma_cm, mean_count)).collect();
    let data = DataMatrix::from_rows(&densities)?;
    let pca_options = PcaOptions { variance_fraction: options.variance_fraction, max_components: None };
    let mut pca = fit(&data, &pca_options, "spot density")?;
    if options.parallel_analysis_rounds > 0 {
        let keep = parallel_analysis(grid, scans, &pca.eigenvalues, options, mean_count)?;
        let keep = keep.clamp(1, pca.model.std_dev.len().max(1));
        pca = fit(&data, &PcaOptions { max_components: Some(keep), ..pca_options }, "spot density")?;
    }
    Ok(SpotModel {
        sigma_cm: options.sigma_cm,
        grid_size: grid.size,
        cell_area_cm2: grid.cell_area.clone(),
        density: pca.model,
        size: size_model(scans, &options.size_bins_cm)?,
        colour: colour_model(scans)?,
        count: count_model(scans, &counter)?,
        exemplars: exemplars(scans, options),
        training_scans: scans.len() as u32,
        // Set by build_spot_model, which has the textures.
        detector: SpotDetector {
            sigma_texels: 0.0,
            median_half: 0,
            peak_half: 0,
            darkness: 0.0,
            blob: 0.0,
            relative: 0.0,
            chroma: 0.0,
            training_f1: f32::NAN,
            support: vec![],
        },
    })
}

fn size_model(scans: &[ScanSpots], edges: &[f32]) -> Result<SpotSizeModel, BuildError> {
    let bins = edges.len();
    let hists: Vec<Vec<f64>> = scans
        .iter()
        .filter(|s| s.spots.iter().any(|p| p.multiplicity <= 1))
        .map(|s| {
            // Merged segments would read as large spots: sizes come from single ones.
            let singles: Vec<&DetectedSpot> = s.spots.iter().filter(|p| p.multiplicity <= 1).collect();
            let mut h = vec![0.0f64; bins];
            for spot in &singles {
                let b = edges.partition_point(|&e| e <= spot.radius_cm).saturating_sub(1);
                h[b] += 1.0 / singles.len() as f64;
            }
            h
        })
        .collect();
    if hists.len() < 2 {
        return Err(BuildError::Invalid("spot model: fewer than 2 scans have spots (size model)".into()));
    }
    let n = hists.len() as f64;
    let mean: Vec<f64> = (0..bins).map(|b| hists.iter().map(|h| h[b]).sum::<f64>() / n).collect();
    let mut cov = vec![0.0f32; bins * bins];
    for a in 0..bins {
        for b in 0..bins {
            let c: f64 = hists.iter().map(|h| (h[a] - mean[a]) * (h[b] - mean[b])).sum::<f64>() / (n - 1.0);
            cov[a * bins + b] = c as f32;
        }
    }
    Ok(SpotSizeModel { bin_edges_cm: edges.to_vec(), mean: mean.iter().map(|&m| m as f32).collect(), covariance: cov })
}

/// Least squares of spot colour on [tone, 1] over all spots, and the residual covariance.
fn colour_model(scans: &[ScanSpots]) -> Result<SpotColourModel, BuildError> {
    let spots: Vec<&DetectedSpot> = scans.iter().flat_map(|s| &s.spots).collect();
    if spots.len() < 8 {
        return Err(BuildError::Invalid(format!("spot model: {} spots are too few for the colour model", spots.len())));
    }
    let mut xtx = Matrix4::<f64>::zeros();
    let mut xty = DMatrix::<f64>::zeros(4, 3);
    for s in &spots {
        let x = Vector4::new(s.tone[0] as f64, s.tone[1] as f64, s.tone[2] as f64, 1.0);
        xtx += x * x.transpose();
        for k in 0..3 {
            for r in 0..4 {
                xty[(r, k)] += x[r] * s.colour[k] as f64;
            }
        }
    }
    // A tiny ridge keeps a population of one skin tone solvable.
    let ridge = 1e-9 * xtx.trace().max(1e-12);
    let inv = (xtx + Matrix4::identity() * ridge)
        .try_inverse()
        .ok_or_else(|| BuildError::Numerical { stage: "spot colour", message: "singular tone matrix".into() })?;
    let xtx_inv = DMatrix::from_iterator(4, 4, inv.iter().copied());
    let beta = xtx_inv * xty; // 4 × 3
    let mut a = [[0.0f32; 3]; 3];
    let mut b = [0.0f32; 3];
    for k in 0..3 {
        for r in 0..3 {
            a[k][r] = beta[(r, k)] as f32;
        }
        b[k] = beta[(3, k)] as f32;
    }
    let mut cov = Matrix3::<f64>::zeros();
    for s in &spots {
        let e: Vec<f64> = (0..3)
            .map(|k| s.colour[k] as f64 - b[k] as f64 - (0..3).map(|r| a[k][r] as f64 * s.tone[r] as f64).sum::<f64>())
            .collect();
        for i in 0..3 {
            for j in 0..3 {
                cov[(i, j)] += e[i] * e[j];
            }
        }
    }
    cov /= (spots.len() as f64 - 4.0).max(1.0);
    let residual_covariance = [0, 1, 2].map(|i| [0, 1, 2].map(|j| cov[(i, j)] as f32));
    Ok(SpotColourModel { a, b, residual_covariance })
}

/// Least-squares line of the spot count against age.
fn count_model(scans: &[ScanSpots], counter: &SpotCounter) -> Result<SpotCountModel, BuildError> {
    let n = scans.len() as f64;
    let ma = scans.iter().map(|s| s.age as f64).sum::<f64>() / n;
    let mc = scans.iter().map(|s| s.count).sum::<f64>() / n;
    let saa: f64 = scans.iter().map(|s| (s.age as f64 - ma).powi(2)).sum();
    if saa <= 1e-9 {
        return Err(BuildError::Invalid("spot model: all training scans have the same age (count model)".into()));
    }
    let sac: f64 = scans.iter().map(|s| (s.age as f64 - ma) * (s.count - mc)).sum();
    let slope = sac / saa;
    let intercept = mc - slope * ma;
    let rss: f64 = scans.iter().map(|s| (s.count - slope * s.age as f64 - intercept).powi(2)).sum();
    let age_min = scans.iter().map(|s| s.age).fold(f32::INFINITY, f32::min);
    let age_max = scans.iter().map(|s| s.age).fold(f32::NEG_INFINITY, f32::max);
    Ok(SpotCountModel {
        slope: slope as f32,
        intercept: intercept as f32,
        residual_sd: (rss / (n - 2.0).max(1.0)).sqrt() as f32,
        age_min,
        age_max,
        single_area_pmf: counter.single_pmf(),
    })
}

fn exemplars(scans: &[ScanSpots], options: &SpotOptions) -> Vec<SpotExemplar> {
    let all: Vec<(&DetectedSpot, Option<&Vec<[f32; 3]>>)> =
        scans.iter().flat_map(|s| s.spots.iter().enumerate().map(move |(i, spot)| (spot, s.patches.get(i)))).collect();
    let keep = all.len().min(options.max_exemplars);
    (0..keep)
        .map(|k| {
            let (s, p) = all[k * all.len() / keep];
            SpotExemplar {
                uv: s.uv,
                position: s.position,
                radius_cm: s.radius_cm,
                colour: s.colour,
                tone: s.tone,
                patch_size: if p.is_some() { options.patch_size } else { 0 },
                patch: p.cloned().unwrap_or_default(),
            }
        })
        .collect()
}
