//! Building the pigment-spot model (thesis §7.2) from a scan folder's spot masks.

use super::density::DensityGrid;
use super::detect::{patch, segment, DetectedSpot};
use crate::error::BuildError;
use crate::pca::{fit, DataMatrix, PcaOptions};
use crate::phantom::texels::TexelMap;
use faceage_formats::details::{SpotColourModel, SpotCountModel, SpotExemplar, SpotModel, SpotSizeModel};
use faceage_formats::scan::{load_mask, load_texture, ScanFolder, ScanRecord};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{DMatrix, Matrix3, Matrix4, Vector4};
use rayon::prelude::*;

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
}

impl ScanSpots {
    pub fn positions(&self) -> Vec<[f32; 3]> {
        self.spots.iter().map(|s| s.position).collect()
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
    let spots = segment(map, &mask, Some(&texture));
    let patches = if patch_size > 0 {
        spots.iter().map(|s| patch(&texture, s.centre_texel, patch_size)).collect()
    } else {
        vec![]
    };
    Ok(ScanSpots { id: record.id.clone(), age: record.age, spots, patches })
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
    fit_spot_model(&grid, &scans, options)
}

/// The spot model of already segmented scans.
pub fn fit_spot_model(grid: &DensityGrid, scans: &[ScanSpots], options: &SpotOptions) -> Result<SpotModel, BuildError> {
    if scans.len() < 2 {
        return Err(BuildError::Invalid(format!("spot model: needs at least 2 scans, got {}", scans.len())));
    }
    if options.size_bins_cm.is_empty() || options.size_bins_cm.windows(2).any(|w| w[1] <= w[0]) {
        return Err(BuildError::Invalid("spot model: size bin edges must be ascending and non-empty".into()));
    }
    let densities: Vec<Vec<f32>> = scans.par_iter().map(|s| grid.density(&s.positions(), options.sigma_cm)).collect();
    let pca = fit(
        &DataMatrix::from_rows(&densities)?,
        &PcaOptions { variance_fraction: options.variance_fraction, max_components: None },
        "spot density",
    )?;
    Ok(SpotModel {
        sigma_cm: options.sigma_cm,
        grid_size: grid.size,
        cell_area_cm2: grid.cell_area.clone(),
        density: pca.model,
        size: size_model(scans, &options.size_bins_cm)?,
        colour: colour_model(scans)?,
        count: count_model(scans)?,
        exemplars: exemplars(scans, options),
        training_scans: scans.len() as u32,
    })
}

fn size_model(scans: &[ScanSpots], edges: &[f32]) -> Result<SpotSizeModel, BuildError> {
    let bins = edges.len();
    let hists: Vec<Vec<f64>> = scans
        .iter()
        .filter(|s| !s.spots.is_empty())
        .map(|s| {
            let mut h = vec![0.0f64; bins];
            for spot in &s.spots {
                let b = edges.partition_point(|&e| e <= spot.radius_cm).saturating_sub(1);
                h[b] += 1.0 / s.spots.len() as f64;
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
fn count_model(scans: &[ScanSpots]) -> Result<SpotCountModel, BuildError> {
    let n = scans.len() as f64;
    let ma = scans.iter().map(|s| s.age as f64).sum::<f64>() / n;
    let mc = scans.iter().map(|s| s.spots.len() as f64).sum::<f64>() / n;
    let saa: f64 = scans.iter().map(|s| (s.age as f64 - ma).powi(2)).sum();
    if saa <= 1e-9 {
        return Err(BuildError::Invalid("spot model: all training scans have the same age (count model)".into()));
    }
    let sac: f64 = scans.iter().map(|s| (s.age as f64 - ma) * (s.spots.len() as f64 - mc)).sum();
    let slope = sac / saa;
    let intercept = mc - slope * ma;
    let rss: f64 = scans.iter().map(|s| (s.spots.len() as f64 - slope * s.age as f64 - intercept).powi(2)).sum();
    let age_min = scans.iter().map(|s| s.age).fold(f32::INFINITY, f32::min);
    let age_max = scans.iter().map(|s| s.age).fold(f32::NEG_INFINITY, f32::max);
    Ok(SpotCountModel {
        slope: slope as f32,
        intercept: intercept as f32,
        residual_sd: (rss / (n - 2.0).max(1.0)).sqrt() as f32,
        age_min,
        age_max,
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
