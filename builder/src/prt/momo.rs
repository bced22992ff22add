//! MoMo-PRT (eq 4.3–4.6): full bakes of training shapes on the corners of a hypercube of
//! the first shape and expression components, then per vertex a least-squares map from
//! `[1, α, β]` to the transfer vector.
//!
//! The hypercube is ±1σ by default, not the thesis' ±2σ: with corners the design is
//! orthogonal, so the maps' constant is the training mean of the transfer, i.e. the mean
//! face's plus half the transfer's curvature times the corners' Σθ² (4k at ±2σ, k at
//! ±1σ, which is what faces drawn from the prior have on average).
//!
//! Quadratic maps (`quadratic`) add a θ_i² column per coefficient, so the constant is the
//! mean face's transfer and the curvature has its own columns. On corners every θ_i² is
//! the same, so the design adds ±`axial_sigma` points along each coefficient and
//! `centre_shapes` mean faces (a central composite design), after the corners. The maps
//! keep only the squares that bend the transfer (`min_curvature`), refitted without the
//! others: on the phantom (k = 10) four squares carry most of the curvature, and dropping
//! the other six shrinks the maps from 5.08 to 3.70 MB (ambient error within 2σ 0.232 →
//! 0.234 %, shading ~15 % faster). The bakes are accumulated as `Xᵀ T`, so any subset of
//! columns is solved after the bake without reading the shapes again.
//!
//! Every training shape is baked with its own seed (derived from the bake seed and the
//! shape index), so the regression averages the Monte Carlo noise over the shapes. With
//! one common seed the noise is nearly the same in every shape and lands, unaveraged, in
//! the maps' constant column: on the ICT import (k = 6, 64 corners, 256 rays) that left
//! 0.71 % ambient error against a 1024-ray reference, flat over 0–2.5σ, of which a
//! single 256-ray bake's noise is 0.44 %. `common_random_numbers` keeps the old way.
//!
//! Meshes that are drawn but are not surfaces (the model's [`TRANSPARENT_REGION`], on the
//! ICT import the alpha-blended eye overlays) block no light, and each of their vertices
//! takes the transfer of the nearest opaque vertex of the mean face, the surface it is
//! drawn over ([`LightMesh`]). Baked as occluders, the overlays (shells a fraction of a mm
//! off the eyeball and lid margin) shut and open whole hemispheres as the identity moves
//! them through the surfaces they cover: the transfer of those vertices jumps between ~0
//! and open, which no smooth map fits (ICT, k = 6: 0.76 % of the frontal pixels carried
//! 63 % of the squared ambient error).
//!
//! The fitted maps are quantised ([`quantise_maps`]: the constant column as i16, the
//! coefficient columns as i8 with a shift per block of 8 vertices). On the phantom model
//! (k = 10, quadratic, 1304 shapes) the largest |W| is 0.326 and the largest quantisation
//! error 5.1e-4 (5.0e-6 with format 7's i16 everywhere), and eval-prt's errors moved by
//! at most 1.5e-6 of white (ambient 0.23240 → 0.23245 %, shadow 0.22839 → 0.22854 %), while the
//! maps shrank from 9.58 to 5.08 MB.

use super::bake::{bake_transfer, BakeOptions, Transfer};
use super::checkpoint;
use crate::error::BuildError;
use crate::phantom::fields::{key, purpose, stream};
use faceage_formats::model::LinearModel;
use faceage_formats::prt::{quantise_maps, PrtModel, TRANSFER_LEN};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::DMatrix;
use rand::Rng;
use rayon::prelude::*;
use std::collections::HashSet;
use std::path::PathBuf;
use std::time::Instant;

/// Options of the MoMo-PRT bake.
#[derive(Clone, Debug)]
pub struct MomoOptions {
    /// Leading shape components the maps take (k).
    pub components: usize,
    /// Leading expression components the maps take after the shape ones (0: neutral
    /// face only; needs an expression model).
    pub expression_components: usize,
    /// Requested training shapes; at most 2^k corners exist.
    pub training_shapes: usize,
    /// Half edge of the hypercube in standard deviations.
    pub extent_sigma: f32,
    pub bake: BakeOptions,
    /// Folder of per-shape checkpoints (created if missing).
    pub checkpoint: Option<PathBuf>,
    /// Stop after baking this many new shapes (an interruption, for tests and for
    /// baking in installments).
    pub stop_after: Option<usize>,
    /// Bake every shape with the same seed instead of one per shape.
    pub common_random_numbers: bool,
    /// Maps with the coefficients' squares too; the design then adds axial and centre
    /// points to the corners (a central composite design), since θ_i² is the same on
    /// every corner and corners alone cannot tell curvature from the constant.
    pub quadratic: bool,
    /// Distance of the axial points (±a along each coefficient) in standard deviations.
    pub axial_sigma: f32,
    /// Axial points per side and coefficient (replicates with their own seeds).
    pub axial_replicates: usize,
    /// Training shapes at the mean face (replicates with their own seeds).
    pub centre_shapes: usize,
    /// Quadratic maps keep the square of a coefficient whose column's RMS is at least
    /// this share of the largest square column's (0, the default here: every square;
    /// `faceage-build prt` uses 0.1).
    pub min_curvature: f32,
    /// Vertices of meshes that are drawn but let light through (see [`LightMesh`]).
    pub transparent: Vec<u32>,
    /// Show a progress bar.
    pub progress: bool,
}

impl Default for MomoOptions {
    fn default() -> Self {
        Self {
            components: 10,
            expression_components: 0,
            training_shapes: 600,
            extent_sigma: 1.0,
            bake: BakeOptions::default(),
            checkpoint: None,
            stop_after: None,
            common_random_numbers: false,
            quadratic: false,
            axial_sigma: 2.0,
            axial_replicates: 1,
            centre_shapes: 2,
            min_curvature: 0.0,
            transparent: Vec::new(),
            progress: true,
        }
    }
}

/// Result of a bake: the model, or how far an interrupted bake got.
#[derive(Clone, Debug, PartialEq)]
pub enum MomoOutcome {
    Done(PrtModel),
    Interrupted { finished: usize, total: usize },
}

/// Statistics of a finished or interrupted bake.
#[derive(Clone, Debug, Default)]
pub struct MomoStats {
    pub baked: usize,
    pub resumed: usize,
    pub rays: u64,
    pub seconds: f64,
    /// Largest |W_ijm| of the fitted maps, and the largest difference between a map value
    /// and its i16 quantisation (a finished bake's; 0 otherwise).
    pub largest_map_value: f32,
    pub max_quantisation_error: f32,
}

/// The training coefficients: all `2^k` corners of the ±extent hypercube if there are
/// no more than `count`, otherwise `count` distinct corners drawn with the seed.
pub fn training_coefficients(
    components: usize,
    count: usize,
    extent: f32,
    seed: u64,
) -> Result<Vec<Vec<f32>>, BuildError> {
    if components == 0 || components > 63 {
        return Err(BuildError::Invalid(format!("MoMo-PRT: {components} components (need 1..=63)")));
    }
    if count < components + 1 {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: {count} training shapes cannot determine maps of {} columns",
            components + 1
        )));
    }
    let corners = 1u64 << components;
    let masks: Vec<u64> = if corners <= count as u64 {
        (0..corners).collect()
    } else {
        let mut rng = stream(seed, 0, purpose::SHAPE_NOISE ^ 0x5052_5400);
        let mut seen = HashSet::new();
        let mut m = Vec::with_capacity(count);
        while m.len() < count {
            let c = rng.random::<u64>() & (corners - 1);
            if seen.insert(c) {
                m.push(c);
            }
        }
        m
    };
    Ok(masks
        .into_iter()
        .map(|m| (0..components).map(|i| if m >> i & 1 == 1 { extent } else { -extent }).collect())
        .collect())
}

/// The axial points (±axial_sigma along each of the `k` coefficients, `axial_replicates`
/// times) and the centre points of a central composite design.
pub fn axial_and_centre_points(k: usize, options: &MomoOptions) -> Result<Vec<Vec<f32>>, BuildError> {
    let a = options.axial_sigma;
    if !(a.is_finite() && a > 0.0) {
        return Err(BuildError::Invalid(format!("MoMo-PRT: axial distance {a} must be finite and > 0")));
    }
    let mut points = Vec::with_capacity(2 * k * options.axial_replicates + options.centre_shapes);
    for _ in 0..options.axial_replicates {
        for i in 0..k {
            for s in [-a, a] {
                let mut p = vec![0.0; k];
                p[i] = s;
                points.push(p);
            }
        }
    }
    points.extend((0..options.centre_shapes).map(|_| vec![0.0; k]));
    Ok(points)
}

pub use faceage_formats::model::TRANSPARENT_REGION;

/// The mesh as light sees it: the triangles that block light (none with a transparent
/// vertex), and for each transparent vertex the opaque vertex whose transfer it takes
/// (the nearest on the mean face, so the same for every shape and the maps stay linear in
/// the bakes).
#[derive(Clone, Debug)]
pub struct LightMesh {
    occluders: Vec<[u32; 3]>,
    copies: Vec<(usize, usize)>,
}

impl LightMesh {
    pub fn new(mean: &[[f32; 3]], triangles: &[[u32; 3]], transparent: &[u32]) -> Result<Self, BuildError> {
        let nv = mean.len();
        let mut is_transparent = vec![false; nv];
        for &v in transparent {
            *is_transparent.get_mut(v as usize).ok_or_else(|| {
                BuildError::Invalid(format!("PRT: transparent vertex {v} is beyond the {nv} vertices"))
            })? = true;
        }
        let occluders: Vec<[u32; 3]> =
            triangles.iter().filter(|t| t.iter().all(|&v| !is_transparent[v as usize])).copied().collect();
        let mut opaque = vec![false; nv];
        for &v in occluders.iter().flatten() {
            opaque[v as usize] = true;
        }
        let sources: Vec<usize> = (0..nv).filter(|&v| opaque[v]).collect();
        let targets: Vec<usize> = (0..nv).filter(|&v| is_transparent[v]).collect();
        if !targets.is_empty() && sources.is_empty() {
            return Err(BuildError::Invalid("PRT: every triangle has a transparent vertex; nothing is opaque".into()));
        }
        let d2 = |a: [f32; 3], b: [f32; 3]| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
        let copies = targets
            .par_iter()
            .map(|&v| {
                let u = sources.iter().copied().min_by(|&a, &b| d2(mean[v], mean[a]).total_cmp(&d2(mean[v], mean[b])));
                (v, u.unwrap_or(v))
            })
            .collect();
        Ok(Self { occluders, copies })
    }

    /// The triangles that block light (all of them without transparent vertices).
    pub fn occluders(&self) -> &[[u32; 3]] {
        &self.occluders
    }

    /// Number of transparent vertices.
    pub fn transparent_count(&self) -> usize {
        self.copies.len()
    }

    /// Gives every transparent vertex its source's transfer.
    pub fn fill(&self, transfer: &mut [Transfer]) {
        for &(v, u) in &self.copies {
            if let (Some(&t), true) = (transfer.get(u), v < transfer.len()) {
                transfer[v] = t;
            }
        }
    }

    /// A full bake of `positions` as light sees them.
    pub fn bake(
        &self,
        positions: &[[f32; 3]],
        options: &BakeOptions,
        progress: Option<&ProgressBar>,
    ) -> Result<Vec<Transfer>, BuildError> {
        let mut t = bake_transfer(positions, &self.occluders, options, progress)?;
        self.fill(&mut t);
        Ok(t)
    }
}

/// The bake seed of training shape `index`.
fn shape_seed(options: &MomoOptions, index: usize) -> u64 {
    if options.common_random_numbers {
        options.bake.seed
    } else {
        key(options.bake.seed, index as u64, PURPOSE_SHAPE_SEED)
    }
}

/// Purpose tag of the per-shape bake seeds.
const PURPOSE_SHAPE_SEED: u64 = 0x5052_5453;

/// `mean + Σ c_i σ_i U_i` as positions.
pub fn shape_instance(shape: &LinearModel, coefficients: &[f32]) -> Result<Vec<[f32; 3]>, BuildError> {
    let dim = shape.dim as usize;
    if coefficients.len() > shape.std_dev.len() || shape.mean.len() != dim || !dim.is_multiple_of(3) {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: {} coefficients for a shape model of {} components and dimension {dim}",
            coefficients.len(),
            shape.std_dev.len()
        )));
    }
    if shape.components.len() < coefficients.len() * dim {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: the shape model has {} component values, {} coefficients need {}",
            shape.components.len(),
            coefficients.len(),
            coefficients.len() * dim
        )));
    }
    let weights: Vec<f32> = coefficients.iter().zip(&shape.std_dev).map(|(c, s)| c * s).collect();
    // Summed in place in the positions (one pass less than a flat copy regrouped after).
    let mut positions: Vec<[f32; 3]> = shape.mean.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    let x = positions.as_flattened_mut();
    // In parallel over vertex blocks; per value the sum runs in component order as before.
    x.par_chunks_mut(3 * 1024).enumerate().for_each(|(block, values)| {
        let offset = block * 3 * 1024;
        for (i, &w) in weights.iter().enumerate() {
            let row = &shape.components[i * dim + offset..i * dim + offset + values.len()];
            for (a, &u) in values.iter_mut().zip(row) {
                *a += w * u;
            }
        }
    });
    Ok(positions)
}

/// `mean + Σ α_i σ_i U_i + Σ β_j σ_j E_j` as positions: the shape instance plus the
/// expression deformation (the expression model's mean, zero by convention, included).
pub fn face_instance(
    shape: &LinearModel,
    expression: Option<&LinearModel>,
    shape_coefficients: &[f32],
    expression_coefficients: &[f32],
) -> Result<Vec<[f32; 3]>, BuildError> {
    let mut p = shape_instance(shape, shape_coefficients)?;
    if expression_coefficients.is_empty() {
        return Ok(p);
    }
    let e = expression.ok_or_else(|| {
        BuildError::Invalid("MoMo-PRT: expression coefficients for a model without expressions".into())
    })?;
    if e.dim != shape.dim {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: the expression model has dimension {}, the shape model {}",
            e.dim, shape.dim
        )));
    }
    for (a, d) in p.iter_mut().zip(shape_instance(e, expression_coefficients)?) {
        for k in 0..3 {
            a[k] += d[k];
        }
    }
    Ok(p)
}

/// Bakes the training shapes (resuming from checkpoints) and fits the per-vertex maps
/// of the neutral face (`options.expression_components` must be 0).
pub fn bake_momo_prt(
    shape: &LinearModel,
    triangles: &[[u32; 3]],
    options: &MomoOptions,
) -> Result<(MomoOutcome, MomoStats), BuildError> {
    bake_momo_prt_with_expression(shape, None, triangles, options)
}

/// Bakes the training faces on the corners of the ±extent hypercube of the first
/// `components` shape and `expression_components` expression coefficients (resuming
/// from checkpoints) and fits the per-vertex maps from `[1, α, β]`.
pub fn bake_momo_prt_with_expression(
    shape: &LinearModel,
    expression: Option<&LinearModel>,
    triangles: &[[u32; 3]],
    options: &MomoOptions,
) -> Result<(MomoOutcome, MomoStats), BuildError> {
    let ks = options.components;
    let ke = options.expression_components;
    if ks > shape.std_dev.len() {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: {ks} components requested, the shape model has {}",
            shape.std_dev.len()
        )));
    }
    let available = expression.map_or(0, |e| e.std_dev.len());
    if ke > available {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: {ke} expression components requested, the model has {available}"
        )));
    }
    let k = ks + ke;
    let mut thetas = training_coefficients(k, options.training_shapes, options.extent_sigma, options.bake.seed)?;
    if options.quadratic {
        // Appended after the corners, so the corners keep their indices, seeds and
        // checkpoints.
        thetas.extend(axial_and_centre_points(k, options)?);
    }
    let n = thetas.len();
    let nv = shape.dim as usize / 3;
    let cols = if options.quadratic { 1 + 2 * k } else { 1 + k };

    // Shared design matrix. The bakes are accumulated as Xᵀ T_i (per vertex and row), so
    // the least-squares maps of any subset S of the columns follow after the bake:
    // W_i,S = (X_Sᵀ X_S)⁻¹ (Xᵀ T_i)_S.
    let x = DMatrix::<f64>::from_fn(n, cols, |s, c| match c {
        0 => 1.0,
        c if c <= k => thetas[s][c - 1] as f64,
        c => (thetas[s][c - 1 - k] as f64).powi(2),
    });
    let singular = x.clone().singular_values();
    if singular.min() <= 1e-6 * singular.max() {
        return Err(BuildError::Invalid(format!(
            "MoMo-PRT: the {n} training shapes cannot determine maps of {cols} columns (the design is \
             singular{})",
            if options.quadratic {
                "; quadratic maps need axial points at another distance than the corners"
            } else {
                ""
            }
        )));
    }
    let gram = x.transpose() * &x;

    if let Some(dir) = &options.checkpoint {
        std::fs::create_dir_all(dir).map_err(|e| BuildError::io(dir, e))?;
    }
    let rays = options.bake.rays_per_vertex as u64;
    let bar = if options.progress { ProgressBar::new(n as u64 * nv as u64 * rays) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("MoMo-PRT bake {bar:30} {msg} {per_sec} rays, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    let mut stats = MomoStats::default();
    let mut acc = vec![0.0f64; nv * TRANSFER_LEN * cols];
    // Per vertex the largest band-0 transfer over the training bakes: √(4π)·t₀ is the
    // cosine-weighted share of escaped rays, exactly 0 when none escaped.
    let mut brightest = vec![0.0f32; nv];
    let light = LightMesh::new(&shape_instance(shape, &[])?, triangles, &options.transparent)?;
    for (s, theta) in thetas.iter().enumerate() {
        bar.set_message(format!("shape {}/{n}", s + 1));
        let positions = face_instance(shape, expression, &theta[..ks], &theta[ks..])?;
        let bake = BakeOptions { seed: shape_seed(options, s), ..options.bake.clone() };
        // Checkpoints hold the raw bake of the occluders; the copies are filled in after.
        let fp = checkpoint::fingerprint(&positions, light.occluders(), bake.rays_per_vertex, bake.seed);
        let path = options.checkpoint.as_ref().map(|d| checkpoint::shape_path(d, s));
        let cached = match &path {
            Some(p) => checkpoint::read(p, fp, nv)?,
            None => None,
        };
        let mut transfer: Vec<Transfer> = match cached {
            Some(t) => {
                stats.resumed += 1;
                bar.inc(nv as u64 * rays);
                t
            }
            None => {
                if options.stop_after.is_some_and(|m| stats.baked >= m) {
                    bar.abandon();
                    stats.seconds = start.elapsed().as_secs_f64();
                    return Ok((MomoOutcome::Interrupted { finished: s, total: n }, stats));
                }
                let t = bake_transfer(&positions, light.occluders(), &bake, Some(&bar))?;
                stats.baked += 1;
                stats.rays += nv as u64 * rays;
                if let Some(p) = &path {
                    checkpoint::write(p, fp, &t)?;
                }
                t
            }
        };
        light.fill(&mut transfer);
        brightest.par_iter_mut().zip(&transfer).for_each(|(b, t)| *b = b.max(t[0]));
        let w: Vec<f64> = (0..cols).map(|c| x[(s, c)]).collect();
        acc.par_chunks_mut(TRANSFER_LEN * cols).zip(transfer.par_iter()).for_each(|(a, t)| {
            for j in 0..TRANSFER_LEN {
                for c in 0..cols {
                    a[j * cols + c] += t[j] as f64 * w[c];
                }
            }
        });
    }
    bar.finish_and_clear();
    stats.seconds = start.elapsed().as_secs_f64();
    // Half a ray's worth of band 0: below it, no ray of any training bake escaped.
    let no_ray = 0.5 * super::bake::open_transfer([0.0, 0.0, 1.0])[0] / options.bake.rays_per_vertex.max(1) as f32;
    let dark: Vec<u32> = (0..nv as u32).filter(|&v| brightest[v as usize] < no_ray).collect();
    let lit_xt: Vec<f64> = acc
        .chunks_exact(TRANSFER_LEN * cols)
        .zip(&brightest)
        .filter(|(_, &b)| b >= no_ray)
        .flat_map(|(a, _)| a.iter().copied())
        .collect();
    let all: Vec<usize> = (0..cols).collect();
    let mut exact = solve_maps(&gram, &lit_xt, cols, &all)?;
    let squared = if options.quadratic { kept_squares(&exact, cols, k, options.min_curvature) } else { Vec::new() };
    let columns: Vec<usize> = (0..=k).chain(squared.iter().map(|&c| 1 + k + c as usize)).collect();
    if columns.len() < cols {
        exact = solve_maps(&gram, &lit_xt, cols, &columns)?;
    }
    let cols = columns.len();
    let maps = quantise_maps(&exact, cols).map_err(|e| BuildError::Invalid(format!("MoMo-PRT maps: {e}")))?;
    let model = PrtModel {
        bands: 3,
        vertex_count: nv as u32,
        shape_components: ks as u32,
        expression_components: ke as u32,
        squared,
        rays_per_vertex: options.bake.rays_per_vertex as u32,
        training_shapes: n as u32,
        extent_sigma: options.extent_sigma,
        seed: options.bake.seed,
        dark,
        maps,
    };
    stats.largest_map_value = exact.iter().fold(0.0, |m, v| m.max(v.abs()));
    stats.max_quantisation_error =
        exact.iter().zip(model.dequantised_maps()).fold(0.0, |m, (a, b)| m.max((a - b).abs()));
    Ok((MomoOutcome::Done(model), stats))
}

/// The least-squares maps of the columns `subset` of the design from the accumulated
/// `Xᵀ T_i` (`xt`: per lit vertex, `9 × cols` row-major): per vertex and row
/// `w = (X_Sᵀ X_S)⁻¹ (Xᵀ t)_S`, as f32 `9 × |S|` maps one vertex after the other.
fn solve_maps(gram: &DMatrix<f64>, xt: &[f64], cols: usize, subset: &[usize]) -> Result<Vec<f32>, BuildError> {
    let q = subset.len();
    let inverse = DMatrix::<f64>::from_fn(q, q, |a, b| gram[(subset[a], subset[b])])
        .try_inverse()
        .ok_or(BuildError::Numerical { stage: "MoMo-PRT regression", message: "singular design".into() })?;
    let mut maps = vec![0.0f32; xt.len() / cols * q];
    maps.par_chunks_mut(q).zip(xt.par_chunks(cols)).for_each(|(w, b)| {
        for (a, wa) in w.iter_mut().enumerate() {
            *wa = subset.iter().enumerate().map(|(c, &s)| inverse[(a, c)] * b[s]).sum::<f64>() as f32;
        }
    });
    Ok(maps)
}

/// The coefficients (ascending) whose square columns of the full quadratic `maps`
/// (`9 × cols` per vertex, squares after the `k` linear columns) have an RMS over the
/// vertices and rows of at least `min_curvature` times the largest one's: the squares
/// that bend the transfer visibly. Phantom (k = 10): four squares have RMS 0.0022–0.0083,
/// the other six 0.0003–0.0006.
fn kept_squares(maps: &[f32], cols: usize, k: usize, min_curvature: f32) -> Vec<u32> {
    let mut sum2 = vec![0.0f64; k];
    for row in maps.chunks_exact(cols) {
        for (s, &w) in sum2.iter_mut().zip(&row[1 + k..]) {
            *s += (w as f64).powi(2);
        }
    }
    let largest = sum2.iter().fold(0.0f64, |m, &s| m.max(s));
    (0..k as u32).filter(|&c| sum2[c as usize] >= (min_curvature as f64).powi(2) * largest).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::prt::bake::tests::grid;

    /// A plane with a groove whose depth and a bump whose height are shape modes.
    fn groove_model() -> (LinearModel, Vec<[u32; 3]>) {
        let (p, t) = grid(30, |_, _| 0.0);
        let groove = |x: f32, _y: f32| if x.abs() < 0.3 { -(1.0 - x.abs() / 0.3) } else { 0.0 };
        let bump = |x: f32, y: f32| (-((x - 0.5).powi(2) + (y - 0.4).powi(2)) / 0.05).exp();
        let tilt = |x: f32, y: f32| 0.3 * y * (1.0 - x * x);
        let modes: Vec<Vec<f32>> = [&groove as &dyn Fn(f32, f32) -> f32, &bump, &tilt]
            .iter()
            .map(|f| {
                let mut m: Vec<f32> = p.iter().flat_map(|q| [0.0, 0.0, f(q[0], q[1])]).collect();
                let l = m.iter().map(|v| v * v).sum::<f32>().sqrt();
                m.iter_mut().for_each(|v| *v /= l);
                m
            })
            .collect();
        // σ such that 2σ deepens the groove by ~0.3 and raises the bump by ~0.3.
        let std_dev: Vec<f32> =
            modes.iter().map(|m| 0.15 / m.iter().cloned().fold(0.0, |a: f32, v| a.max(v.abs()))).collect();
        let mean: Vec<f32> =
            p.iter().flat_map(|q| [q[0], q[1], 0.5 * groove(q[0], q[1]) + 0.3 * bump(q[0], q[1])]).collect();
        let dim = mean.len() as u32;
        (LinearModel { dim, mean, components: modes.concat(), std_dev }, t)
    }

    fn options(dir: Option<PathBuf>) -> MomoOptions {
        MomoOptions {
            components: 3,
            training_shapes: 8,
            bake: BakeOptions { rays_per_vertex: 64, seed: 4 },
            checkpoint: dir,
            progress: false,
            ..MomoOptions::default()
        }
    }

    /// A closed cube of half side `h` around the origin, faces wound outwards.
    fn cube(h: f32, first: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let p: Vec<[f32; 3]> = (0..8)
            .map(|i| {
                [if i & 1 == 0 { -h } else { h }, if i & 2 == 0 { -h } else { h }, if i & 4 == 0 { -h } else { h }]
            })
            .collect();
        let quads = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let t = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]].map(|tr| tr.map(|v| v + first)))
            .collect();
        (p, t)
    }

    #[test]
    fn enclosed_vertices_are_dark_and_have_no_maps() {
        // A small cube inside a large closed one: no ray from the small cube gets out.
        let (mut p, mut t) = cube(1.0, 0);
        let (inner, inner_t) = cube(0.2, 8);
        p.extend(inner);
        t.extend(inner_t);
        let mean: Vec<f32> = p.iter().flatten().copied().collect();
        // One mode that grows the inner cube a little (it stays enclosed).
        let mut mode: Vec<f32> = p.iter().enumerate().flat_map(|(v, q)| if v >= 8 { *q } else { [0.0; 3] }).collect();
        let l = mode.iter().map(|v| v * v).sum::<f32>().sqrt();
        mode.iter_mut().for_each(|v| *v /= l);
        let model = LinearModel { dim: mean.len() as u32, mean, components: mode, std_dev: vec![0.1] };
        let options = MomoOptions { components: 1, ..options(None) };
        let MomoOutcome::Done(prt) = bake_momo_prt(&model, &t, &options).unwrap().0 else { panic!("interrupted") };
        assert_eq!(prt.dark, (8..16).collect::<Vec<u32>>());
        assert!(prt.is_consistent());
        assert_eq!(prt.maps.blocks(), 1);
        let transfer = faceage::prt::transfer(&prt, &[0.5]).unwrap();
        assert!(transfer[8..].iter().all(|t| *t == [0.0; 9]));
        // The outer cube's corners face outwards into the open: lit.
        assert!(transfer[..8].iter().all(|t| t[0] > 0.1), "{:?}", &transfer[..8]);
    }

    #[test]
    fn transparent_meshes_block_no_light_and_copy_the_surface_below() {
        // A flat plane (open everywhere: its transfer is exactly the open one) under a
        // small transparent sheet 0.05 above its middle.
        let (mut p, mut t) = grid(16, |_, _| 0.0);
        let plane = p.len();
        let (sp, st) = grid(2, |_, _| 0.05);
        p.extend(sp.iter().map(|q| [0.2 * q[0], 0.2 * q[1], q[2]]));
        t.extend(st.iter().map(|tr| tr.map(|v| v + plane as u32)));
        let sheet: Vec<u32> = (plane as u32..p.len() as u32).collect();
        let o = BakeOptions { rays_per_vertex: 64, seed: 2 };
        let open = super::super::open_transfer([0.0, 0.0, 1.0]);
        let centre = (0..plane).min_by(|&a, &b| (p[a][0].hypot(p[a][1])).total_cmp(&p[b][0].hypot(p[b][1]))).unwrap();

        let light = LightMesh::new(&p, &t, &sheet).unwrap();
        assert_eq!(light.occluders().len(), t.len() - st.len());
        let tr = light.bake(&p, &o, None).unwrap();
        for (v, tv) in tr[..plane].iter().enumerate() {
            assert!(tv.iter().zip(&open).all(|(a, b)| (a - b).abs() < 1e-5), "plane vertex {v}: {tv:?}");
        }
        // The sheet's centre vertex sits right above the plane's centre and takes its transfer.
        let sheet_centre = plane + 4;
        assert!(p[sheet_centre][0].abs() < 1e-6 && p[sheet_centre][1].abs() < 1e-6);
        assert_eq!(tr[sheet_centre], tr[centre]);

        // Opaque, the sheet shades the plane below it: the control case the test can fail on.
        let opaque = LightMesh::new(&p, &t, &[]).unwrap().bake(&p, &o, None).unwrap();
        assert!(opaque[centre][0] < 0.5 * open[0], "{} vs open {}", opaque[centre][0], open[0]);
        assert!(LightMesh::new(&p, &t, &[p.len() as u32]).is_err());
    }

    #[test]
    fn corners_are_distinct_and_seeded() {
        let all = training_coefficients(3, 600, 2.0, 1).unwrap();
        assert_eq!(all.len(), 8);
        let some = training_coefficients(12, 100, 2.0, 1).unwrap();
        assert_eq!(some.len(), 100);
        let set: HashSet<Vec<u32>> = some.iter().map(|c| c.iter().map(|v| v.to_bits()).collect()).collect();
        assert_eq!(set.len(), 100);
        assert!(some.iter().flatten().all(|&v| v == 2.0 || v == -2.0));
        assert_eq!(some, training_coefficients(12, 100, 2.0, 1).unwrap());
        assert_ne!(some, training_coefficients(12, 100, 2.0, 2).unwrap());
        assert!(training_coefficients(5, 4, 2.0, 1).is_err());
    }

    #[test]
    fn interrupted_and_resumed_bake_equals_uninterrupted() {
        let (model, t) = groove_model();
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        let mut o = options(Some(a.path().to_path_buf()));
        o.stop_after = Some(3);
        let (first, stats) = bake_momo_prt(&model, &t, &o).unwrap();
        assert_eq!(first, MomoOutcome::Interrupted { finished: 3, total: 8 });
        assert_eq!(stats.baked, 3);
        o.stop_after = None;
        let (resumed, stats) = bake_momo_prt(&model, &t, &o).unwrap();
        assert_eq!((stats.resumed, stats.baked), (3, 5));
        let (fresh, _) = bake_momo_prt(&model, &t, &options(Some(b.path().to_path_buf()))).unwrap();
        let (MomoOutcome::Done(r), MomoOutcome::Done(f)) = (resumed, fresh) else { panic!("bake did not finish") };
        assert_eq!(r.maps, f.maps);
        assert_eq!(
            r.maps.scales.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            f.maps.scales.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(r, f);
        assert!(r.is_consistent());
        // Without checkpoints the result is the same too.
        let (plain, _) = bake_momo_prt(&model, &t, &options(None)).unwrap();
        assert_eq!(plain, MomoOutcome::Done(f));
    }

    #[test]
    fn momo_predicts_a_new_shape_better_than_the_local_model() {
        let (model, t) = groove_model();
        let (out, _) = bake_momo_prt(&model, &t, &options(None)).unwrap();
        let MomoOutcome::Done(prt) = out else { panic!("bake did not finish") };
        let theta = [1.3f32, -0.7, 0.9];
        let positions = shape_instance(&model, &theta).unwrap();
        let full = bake_transfer(&positions, &t, &BakeOptions { rays_per_vertex: 256, seed: 99 }, None).unwrap();
        let momo = faceage::prt::transfer(&prt, &theta).unwrap();
        let normals = faceage::render::vertex_normals(&positions, &t);
        let light = faceage::render::ShLight::directional([0.9, 0.0, 0.45], [1.0; 3]);
        let local: Vec<Transfer> = normals.iter().map(|&n| super::super::open_transfer(n)).collect();
        let s_full = faceage::prt::shade(&full, &light);
        let rms = |s: &[[f32; 3]]| {
            (s.iter().zip(&s_full).map(|(a, b)| (a[0] - b[0]).powi(2)).sum::<f32>() / s.len() as f32).sqrt()
        };
        let (e_momo, e_local) = (rms(&faceage::prt::shade(&momo, &light)), rms(&faceage::prt::shade(&local, &light)));
        eprintln!("groove model: RMS shading error MoMo-PRT {e_momo:.4}, local {e_local:.4}");
        assert!(e_momo < 0.5 * e_local, "MoMo {e_momo} vs local {e_local}");
    }

    #[test]
    fn quadratic_maps_separate_curvature_from_the_constant() {
        // ±2σ corners: far enough out that the transfer's curvature matters.
        let (model, t) = groove_model();
        let base =
            MomoOptions { extent_sigma: 2.0, bake: BakeOptions { rays_per_vertex: 128, seed: 4 }, ..options(None) };
        let quad = MomoOptions { quadratic: true, axial_sigma: 1.0, centre_shapes: 2, ..base.clone() };
        let bake = |o: &MomoOptions| match bake_momo_prt(&model, &t, o).unwrap().0 {
            MomoOutcome::Done(p) => p,
            _ => panic!("bake did not finish"),
        };
        let (linear, quadratic) = (bake(&base), bake(&quad));
        assert_eq!((quadratic.training_shapes, quadratic.map_columns()), (8 + 6 + 2, 7));
        let light = faceage::render::ShLight::ambient([1.0; 3]);
        for theta in [[0.0f32, 0.0, 0.0], [1.0, -0.5, 0.5]] {
            let positions = shape_instance(&model, &theta).unwrap();
            let truth = bake_transfer(&positions, &t, &BakeOptions { rays_per_vertex: 1024, seed: 77 }, None).unwrap();
            let s_truth = faceage::prt::shade(&truth, &light);
            let rms = |p: &PrtModel| {
                let s = faceage::prt::shade(&faceage::prt::transfer(p, &theta).unwrap(), &light);
                (s.iter().zip(&s_truth).map(|(a, b)| (a[0] - b[0]).powi(2)).sum::<f32>() / s.len() as f32).sqrt()
            };
            let (e_lin, e_quad) = (rms(&linear), rms(&quadratic));
            eprintln!("θ {theta:?}: ambient RMS linear {e_lin:.4}, quadratic {e_quad:.4}");
            assert!(e_quad < 0.7 * e_lin, "θ {theta:?}: quadratic {e_quad} vs linear {e_lin}");
        }
        // Without axial points every θ_i² column is the same: an error, not a silent fit.
        let corners_only = MomoOptions { axial_replicates: 0, centre_shapes: 1, ..quad };
        assert!(bake_momo_prt(&model, &t, &corners_only).is_err());
    }

    #[test]
    fn squares_that_barely_bend_the_transfer_are_dropped_and_the_rest_refitted() {
        // Two coefficients on a central composite design; transfers exactly
        // [1, θ1, θ2, θ1², θ2²] · w with a strong θ1² column, θ2² zero in one vertex and
        // tiny in the other.
        let design: Vec<[f64; 2]> = [[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]]
            .into_iter()
            .chain([[-1.5, 0.0], [1.5, 0.0], [0.0, -1.5], [0.0, 1.5], [0.0, 0.0], [0.0, 0.0]])
            .collect();
        let x = DMatrix::<f64>::from_fn(design.len(), 5, |s, c| match c {
            0 => 1.0,
            1 | 2 => design[s][c - 1],
            _ => design[s][c - 3].powi(2),
        });
        let truth = |v: usize, j: usize| [0.5 + 0.01 * j as f64, 0.03, -0.02 * v as f64, 0.04, 1e-3 * v as f64];
        let mut xt = Vec::new();
        for v in 0..2 {
            for j in 0..TRANSFER_LEN {
                let w = truth(v, j);
                let t: Vec<f64> = (0..design.len()).map(|s| (0..5).map(|c| x[(s, c)] * w[c]).sum()).collect();
                xt.extend((0..5).map(|c| (0..design.len()).map(|s| x[(s, c)] * t[s]).sum::<f64>()));
            }
        }
        let gram = x.transpose() * &x;
        let full = solve_maps(&gram, &xt, 5, &[0, 1, 2, 3, 4]).unwrap();
        for (n, w) in full.iter().enumerate() {
            let expected = truth(n / 45, n / 5 % 9)[n % 5] as f32;
            assert!((w - expected).abs() < 1e-6, "value {n}: {w} vs {expected}");
        }
        // θ2²'s RMS is 1/57 of θ1²'s: kept at a share of 1 %, dropped at 10 %.
        assert_eq!(kept_squares(&full, 5, 2, 0.01), vec![0, 1]);
        assert_eq!(kept_squares(&full, 5, 2, 0.1), vec![0]);
        // Refitted without θ2²: vertex 0 exactly, vertex 1's columns absorb its 1e-3.
        let kept = solve_maps(&gram, &xt, 5, &[0, 1, 2, 3]).unwrap();
        for (n, w) in kept.iter().enumerate() {
            let expected = truth(n / 36, n / 4 % 9)[n % 4] as f32;
            let tolerance = if n < 36 { 1e-6 } else { 2e-3 };
            assert!((w - expected).abs() < tolerance, "value {n}: {w} vs {expected}");
        }
        assert!((kept[36] - truth(1, 0)[0] as f32).abs() > 1e-5, "the refit moved the constant");
    }

    #[test]
    fn expression_columns_follow_the_shape_ones_and_predict_expressed_faces() {
        // The groove model's third mode (the tilt) becomes an expression.
        let (full, t) = groove_model();
        let dim = full.dim as usize;
        let shape = LinearModel {
            components: full.components[..2 * dim].to_vec(),
            std_dev: full.std_dev[..2].to_vec(),
            ..full.clone()
        };
        let expression = LinearModel {
            dim: full.dim,
            mean: vec![0.0; dim],
            components: full.components[2 * dim..].to_vec(),
            std_dev: vec![3.0 * full.std_dev[2]],
        };
        let o = MomoOptions { components: 2, expression_components: 1, ..options(None) };
        assert!(bake_momo_prt(&shape, &t, &o).is_err(), "expressions need an expression model");
        let (out, _) = bake_momo_prt_with_expression(&shape, Some(&expression), &t, &o).unwrap();
        let MomoOutcome::Done(prt) = out else { panic!("bake did not finish") };
        assert_eq!((prt.shape_components, prt.expression_components, prt.map_columns()), (2, 1, 4));
        let (alpha, beta) = ([0.8f32, -0.5], [1.6f32]);
        let positions = face_instance(&shape, Some(&expression), &alpha, &beta).unwrap();
        let truth = bake_transfer(&positions, &t, &BakeOptions { rays_per_vertex: 256, seed: 77 }, None).unwrap();
        let light = faceage::render::ShLight::directional([0.9, 0.0, 0.45], [1.0; 3]);
        let s_truth = faceage::prt::shade(&truth, &light);
        let rms = |tr: &[Transfer]| {
            let s = faceage::prt::shade(tr, &light);
            (s.iter().zip(&s_truth).map(|(a, b)| (a[0] - b[0]).powi(2)).sum::<f32>() / s.len() as f32).sqrt()
        };
        let with = rms(&faceage::prt::transfer_with_expression(&prt, &alpha, &beta).unwrap());
        let neutral = rms(&faceage::prt::transfer(&prt, &alpha).unwrap());
        eprintln!("expressed face: RMS with expression {with:.4}, neutral maps {neutral:.4}");
        assert!(with < 0.7 * neutral, "with expression {with} vs neutral {neutral}");
    }
}
