//! Photometric refinement after the landmark fit (thesis §3.3 and §4.2.4): with pose and
//! shape fixed by [`crate::fit::fit_landmarks`], the SH light and the texture (albedo) PCA
//! coefficients are fitted to the photo's pixels.
//!
//! Image model per visible face pixel: `observed = albedo(texel) ⊙ Σ_j t_j l_j`, with `t`
//! the pixel's transfer vector (MoMo-PRT `W_i [1, θ]` interpolated over the triangle when
//! the model has PRT maps and [`PhotoFitOptions::use_prt`], else the unshadowed transfer of
//! the interpolated normal) and `albedo = mean + Σ_k c_k σ_k u_k` (nearest texel of the UV
//! layout). Both are linear given the other, so the fit alternates two least-squares
//! solves: the light given the albedo (eq 4.8–4.9), then the coefficients given the light.
//! Light and normals are in the model frame, as elsewhere in the runtime.

use crate::error::AgeError;
use crate::extract::bounding_diagonal;
use crate::fit::LandmarkFit;
use crate::model_space::fitted_positions;
#[cfg(test)]
use crate::model_space::{instance, positions};
use crate::pixel_window::PixelWindow;
use crate::prt::{estimate_light_prt, local_transfer, transfer_with_expression, Transfer};
use crate::render::{rasterize_drawn, vertex_normals, Raster, ShLight};
use faceage_formats::image::LinearImage;
#[cfg(test)]
use faceage_formats::model::LinearModel;
use faceage_formats::model::Model;
use nalgebra::{DMatrix, DVector};

/// Neighbours this fraction of the face's on-screen size away must be covered and at a
/// similar depth: pixels at the silhouette mix face and background.
const SILHOUETTE_FRACTION: f32 = 0.015;
/// A depth difference to such a neighbour above this fraction of the shape's bounding-box
/// diagonal marks an occlusion edge (nose over cheek).
const DEPTH_EDGE: f32 = 0.05;
/// Fewer samples than this cannot determine 9 SH coefficients per channel robustly.
const MIN_SAMPLES: usize = 27;

/// Tuning of [`fit_photometric`].
#[derive(Clone, Debug, PartialEq)]
pub struct PhotoFitOptions {
    /// Texture PCA components to fit (clamped to what the model has). Default 40.
    pub texture_components: usize,
    /// Weight of `‖c‖²` (c in σ) against the mean squared RGB error per value over the
    /// samples: one σ costs as much as an RMS error of `√regularisation`. Being relative to
    /// the mean, it does not depend on the photo's resolution or `max_samples`. Default 1e-4.
    pub texture_regularisation: f32,
    /// Relative ridge of the light estimate (see [`crate::prt::estimate_light_prt`]).
    pub light_ridge: f32,
    /// Light/texture alternations. Default 4.
    pub iterations: usize,
    /// Shadow-aware fit with the model's MoMo-PRT maps (ignored when it has none).
    pub use_prt: bool,
    /// At most this many pixels are used (a lattice over the face, see `lattice_pixels`).
    /// Default 20 000.
    pub max_samples: usize,
}

impl Default for PhotoFitOptions {
    fn default() -> Self {
        Self {
            texture_components: 40,
            texture_regularisation: 1e-4,
            light_ridge: 1e-3,
            iterations: 4,
            use_prt: true,
            max_samples: 20_000,
        }
    }
}

/// The result of [`fit_photometric`].
#[derive(Clone, Debug, PartialEq)]
pub struct PhotoFit {
    /// Model-frame SH light.
    pub light: ShLight,
    /// Texture coefficients in σ (empty when the model has no texture model; the light then
    /// carries the mean skin colour, as albedo 1 is assumed).
    pub texture_coefficients: Vec<f32>,
    /// RMS RGB error of the model image over the samples (linear RGB).
    pub image_rms: f32,
    /// Pixels used.
    pub samples: usize,
    /// True when the MoMo-PRT transfer was used.
    pub self_shadowing: bool,
}

/// One visible face pixel.
struct Sample {
    transfer: Transfer,
    /// Offset of the texel's red value in the texture model vector (unused without one).
    texel: usize,
    observed: [f32; 3],
}

/// Fits light and texture coefficients to `photo` with the pose and shape of `fit`.
pub fn fit_photometric(
    model: &Model,
    photo: &LinearImage,
    fit: &LandmarkFit,
    options: &PhotoFitOptions,
) -> Result<PhotoFit, AgeError> {
    let camera = &fit.camera;
    let (w, h) = (photo.width, photo.height);
    if (w, h) != (camera.width, camera.height) || photo.pixels.len() != w as usize * h as usize {
        return Err(AgeError::Invalid(format!(
            "the photo is {w}×{h} pixels ({} values) but the landmark fit was made for {}×{}",
            photo.pixels.len(),
            camera.width,
            camera.height
        )));
    }
    let reg = options.texture_regularisation;
    if !(reg.is_finite() && reg >= 0.0) {
        return Err(AgeError::Invalid(format!("texture regularisation must be finite and ≥ 0, got {reg}")));
    }
    if options.max_samples < MIN_SAMPLES {
        return Err(AgeError::Invalid(format!(
            "the photometric fit needs max_samples ≥ {MIN_SAMPLES}, got {}",
            options.max_samples
        )));
    }
    let shape = fitted_positions(model, &fit.shape_coefficients, &fit.expression_coefficients);
    let mesh = &model.mesh;
    let triangles = &mesh.triangles;
    if triangles.iter().flatten().any(|&v| v as usize >= shape.len())
        || mesh.uv_triangles.len() != triangles.len()
        || mesh.uv_triangles.iter().flatten().any(|&v| v as usize >= mesh.uvs.len())
    {
        return Err(AgeError::Invalid("the mesh's triangles or UV triangles refer to missing vertices".into()));
    }
    let prt = if options.use_prt { model.prt.as_ref() } else { None };
    let vertex_transfer = match prt {
        Some(p) if p.vertex_count as usize != shape.len() => {
            return Err(AgeError::Invalid(format!(
                "the PRT section has {} vertices, the shape model {}",
                p.vertex_count,
                shape.len()
            )))
        }
        Some(p) => Some(transfer_with_expression(p, &fit.shape_coefficients, &fit.expression_coefficients)?),
        None => None,
    };
    let normals = vertex_normals(&shape, triangles);
    let raster = rasterize_drawn(&camera.project_all(&shape), triangles, w, h, true);

    let texture = model.texture.as_ref();
    let k = texture.map_or(0, |t| {
        let dim = t.linear.dim as usize;
        options
            .texture_components
            .min(t.linear.std_dev.len())
            .min(t.linear.components.len().checked_div(dim).unwrap_or(0))
    });
    if let Some(t) = texture {
        let texels = t.width as usize * t.height as usize;
        if t.linear.dim as usize != 3 * texels || t.linear.mean.len() != 3 * texels || t.coverage.len() != texels {
            return Err(AgeError::Invalid(format!(
                "the texture model ({}×{}) has dimension {}, mean {} and coverage {}",
                t.width,
                t.height,
                t.linear.dim,
                t.linear.mean.len(),
                t.coverage.len()
            )));
        }
    }

    let samples = collect_samples(model, photo, &raster, &shape, &normals, vertex_transfer.as_deref(), options);
    if samples.len() < MIN_SAMPLES {
        return Err(AgeError::Fit(format!(
            "the fitted face covers only {} usable pixels of the photo; too few for the photometric fit",
            samples.len()
        )));
    }
    let n = samples.len();

    // Albedo model at the samples, channel-major (value (s, ch) at ch·n + s, so a channel is
    // a contiguous block): mean (3n) and the σ-scaled basis stored transposed (k × 3n), so
    // scaling a sample's row and the products below run over contiguous memory.
    let (mean, basis_t) = match texture {
        Some(t) => {
            let dim = t.linear.dim as usize;
            let mean = DVector::from_fn(3 * n, |r, _| t.linear.mean[samples[r % n].texel + r / n] as f64);
            let mut basis_t = DMatrix::<f64>::zeros(k, 3 * n);
            for i in 0..k {
                let (row, sd) = (&t.linear.components[i * dim..(i + 1) * dim], t.linear.std_dev[i]);
                for ch in 0..3 {
                    for (s, x) in samples.iter().enumerate() {
                        basis_t[(i, ch * n + s)] = (row[x.texel + ch] * sd) as f64;
                    }
                }
            }
            (mean, basis_t)
        }
        None => (DVector::from_element(3 * n, 1.0), DMatrix::zeros(0, 3 * n)),
    };
    let observed = DVector::from_fn(3 * n, |r, _| samples[r % n].observed[r / n] as f64);
    let problem =
        Problem { transfers: DMatrix::from_fn(n, 9, |s, j| samples[s].transfer[j] as f64), mean, basis_t, observed };

    let mut c = DVector::<f64>::zeros(k);
    let estimate = |c: &DVector<f64>| -> Result<ShLight, AgeError> {
        let albedo = problem.albedo(c);
        let light_samples: Vec<_> = samples
            .iter()
            .enumerate()
            .map(|(s, x)| (x.transfer, std::array::from_fn(|ch| albedo[ch * n + s] as f32), x.observed))
            .collect();
        estimate_light_prt(&light_samples, options.light_ridge)
    };
    let inv = 1.0 / (3 * n) as f64;
    let mut light = estimate(&c)?;
    for _ in 0..options.iterations {
        if k == 0 {
            break;
        }
        let shading = problem.shading(&light);
        // observed − s ⊙ mean = (diag(s) B) c, regularised: (MᵀM/N + reg I) c = Mᵀ r / N.
        let m_t = problem.scaled_basis(&shading);
        let residual = &problem.observed - shading.component_mul(&problem.mean);
        let mut a = gram(&m_t) * inv;
        for i in 0..k {
            a[(i, i)] += reg as f64;
        }
        let b = &m_t * residual * inv;
        // Without regularisation the normal equations may be singular: fall back to SVD.
        c = match a.clone().cholesky() {
            Some(ch) => ch.solve(&b),
            None => {
                a.svd(true, true).solve(&b, 1e-12).map_err(|e| AgeError::Fit(format!("texture coefficients: {e}")))?
            }
        };
        light = estimate(&c)?;
    }
    if k > 0 && options.iterations > 0 {
        // The alternation crawls along the light–albedo correlation (a light gradient and
        // an albedo gradient look alike on a face): finish with joint Gauss–Newton steps.
        (light, c) = joint_refinement(&problem, light, c, reg as f64, options)?;
    }

    let shading = problem.shading(&light);
    let error = problem.albedo(&c).component_mul(&shading) - &problem.observed;
    let image_rms = (error.norm_squared() * inv).sqrt() as f32;
    let texture_coefficients: Vec<f32> = c.iter().map(|&v| v as f32).collect();
    if !(image_rms.is_finite() && texture_coefficients.iter().all(|v| v.is_finite())) {
        return Err(AgeError::Fit("the photometric fit diverged".into()));
    }
    Ok(PhotoFit { light, texture_coefficients, image_rms, samples: n, self_shadowing: vertex_transfer.is_some() })
}

/// The samples as matrices, channel-major (see [`fit_photometric`]).
struct Problem {
    /// Transfer vectors, n × 9.
    transfers: DMatrix<f64>,
    /// Mean albedo, 3n.
    mean: DVector<f64>,
    /// σ-scaled texture basis, transposed: k × 3n.
    basis_t: DMatrix<f64>,
    observed: DVector<f64>,
}

impl Problem {
    fn n(&self) -> usize {
        self.transfers.nrows()
    }

    fn albedo(&self, c: &DVector<f64>) -> DVector<f64> {
        if c.is_empty() {
            return self.mean.clone();
        }
        let mut albedo = self.mean.clone();
        albedo.gemv_tr(1.0, &self.basis_t, c, 1.0);
        albedo
    }

    /// Shading `Σ_j t_j l_j` per sample and channel (3n values).
    fn shading(&self, light: &ShLight) -> DVector<f64> {
        let n = self.n();
        let mut out = DVector::zeros(3 * n);
        for ch in 0..3 {
            let l = DVector::from_fn(9, |j, _| light.coefficients[j][ch] as f64);
            out.rows_mut(ch * n, n).gemv(1.0, &self.transfers, &l, 0.0);
        }
        out
    }

    /// `(diag(w) B)ᵀ`: every column of the transposed basis scaled by its row's weight.
    fn scaled_basis(&self, w: &DVector<f64>) -> DMatrix<f64> {
        let mut m = self.basis_t.clone();
        for (mut col, &s) in m.column_iter_mut().zip(w.iter()) {
            col *= s;
        }
        m
    }
}

/// `M Mᵀ` for a k × N matrix by the blocked matrix product: nalgebra's `tr_mul` is a loop
/// of dot products, several times slower at these sizes.
fn gram(m: &DMatrix<f64>) -> DMatrix<f64> {
    let (k, cols) = m.shape();
    // Mᵀ as a strided view of the same storage (element (r, i) at r·k + i).
    let m_tr = nalgebra::DMatrixView::from_slice_with_strides(m.as_slice(), cols, k, k, 1);
    m * m_tr
}

/// Damped Gauss–Newton on light and texture coefficients together, minimising
/// `‖albedo ⊙ shading − observed‖² / N + reg ‖c‖² + ridge Σ_ch ‖l_ch‖²` (the ridge relative
/// to the light's normal equations at the start, as in the light estimate).
///
/// The Jacobian is never formed: its light block has 9 non-zeros per row (`albedo · t`,
/// one channel) and its texture block is `diag(shading) B`, so JᵀJ is assembled from
/// per-channel 9 × 9 and 9 × k products and the weighted Gram matrix of the basis.
fn joint_refinement(
    problem: &Problem,
    light: ShLight,
    c: DVector<f64>,
    reg: f64,
    options: &PhotoFitOptions,
) -> Result<(ShLight, DVector<f64>), AgeError> {
    const STEPS: usize = 10;
    let (n, k) = (problem.n(), problem.basis_t.nrows());
    let p = 27 + k;
    let inv = 1.0 / (3 * n) as f64;
    let to_light = |x: &DVector<f64>| ShLight {
        coefficients: std::array::from_fn(|j| std::array::from_fn(|ch| x[9 * ch + j] as f32)),
    };
    let mut x = DVector::from_fn(p, |i, _| if i < 27 { light.coefficients[i % 9][i / 9] as f64 } else { c[i - 27] });
    let albedo_of = |x: &DVector<f64>| problem.albedo(&x.rows(27, k).into_owned());
    // Fixed damping weights: the light ridge per channel, the texture prior.
    let mut prior = DVector::from_element(p, reg);
    {
        let albedo = albedo_of(&x);
        let t2: Vec<f64> = problem.transfers.row_iter().map(|t| t.norm_squared()).collect();
        for ch in 0..3 {
            let trace: f64 = (0..n).map(|s| albedo[ch * n + s] * albedo[ch * n + s] * t2[s]).sum::<f64>() * inv;
            for j in 0..9 {
                prior[9 * ch + j] = options.light_ridge as f64 * trace / 9.0;
            }
        }
    }
    let evaluate = |x: &DVector<f64>| -> (DVector<f64>, DVector<f64>, f64) {
        let albedo = albedo_of(x);
        let shading = problem.shading(&to_light(x));
        let residual = albedo.component_mul(&shading) - &problem.observed;
        let cost = residual.norm_squared() * inv + x.component_mul(&prior).dot(x);
        (albedo, shading, cost)
    };
    let (mut albedo, mut shading, mut cost) = evaluate(&x);
    let mut mu = 1e-6;
    for _ in 0..STEPS {
        let residual = albedo.component_mul(&shading) - &problem.observed;
        let m_t = problem.scaled_basis(&shading);
        let mut jtj = DMatrix::<f64>::zeros(p, p);
        let mut gradient = DVector::<f64>::zeros(p);
        jtj.view_mut((27, 27), (k, k)).copy_from(&gram(&m_t));
        gradient.rows_mut(27, k).gemv(1.0, &m_t, &residual, 0.0);
        for ch in 0..3 {
            // Light block of this channel's rows: diag(albedo_ch) T.
            let mut l = problem.transfers.clone();
            for mut col in l.column_iter_mut() {
                col.component_mul_assign(&albedo.rows(ch * n, n));
            }
            let o = 9 * ch;
            jtj.view_mut((o, o), (9, 9)).copy_from(&l.tr_mul(&l));
            let cross = m_t.columns(ch * n, n) * &l; // k × 9
            jtj.view_mut((27, o), (k, 9)).copy_from(&cross);
            jtj.view_mut((o, 27), (9, k)).copy_from(&cross.transpose());
            gradient.rows_mut(o, 9).copy_from(&l.tr_mul(&residual.rows(ch * n, n)));
        }
        jtj *= inv;
        gradient = gradient * inv + prior.component_mul(&x);
        let mut improved = false;
        for _ in 0..8 {
            let mut a = jtj.clone();
            for i in 0..p {
                a[(i, i)] += prior[i] + mu * jtj[(i, i)].max(1e-12);
            }
            let Some(step) = a.cholesky().map(|ch| ch.solve(&gradient)) else {
                mu *= 10.0;
                continue;
            };
            let candidate = &x - step;
            let (ca, cs, cc) = evaluate(&candidate);
            if cc.is_finite() && cc <= cost {
                let done = cost - cc <= 1e-12 * cost;
                (x, albedo, shading, cost) = (candidate, ca, cs, cc);
                mu = (mu * 0.1).max(1e-9);
                improved = !done;
                break;
            }
            mu *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !cost.is_finite() {
        return Err(AgeError::Fit("the joint light and texture refinement diverged".into()));
    }
    Ok((to_light(&x), x.rows(27, k).into_owned()))
}

/// Per triangle, whether the fits sample it: all three corners in the region the model
/// ages ("ageing", else "face", else "skin"; every triangle when the mesh names none).
/// The ageing region is what the landmarks constrain; ICT's "face" also holds the ears and
/// the neck, which hair, a beard or a collar often cover and a crop often cuts.
pub(crate) fn sampled_triangles(model: &Model) -> Vec<bool> {
    let mesh = &model.mesh;
    let Some(region) = mesh.first_region(&["ageing", "face", "skin"]) else { return vec![true; mesh.triangles.len()] };
    let mut inside = vec![false; mesh.vertex_count as usize];
    for &v in &region.vertices {
        if let Some(x) = inside.get_mut(v as usize) {
            *x = true;
        }
    }
    mesh.triangles.iter().map(|t| t.iter().all(|&v| inside.get(v as usize).copied().unwrap_or(false))).collect()
}

/// The raster's pixels that show a sampled triangle ([`sampled_triangles`]), in raster
/// order.
pub(crate) fn sampled_pixels(raster: &Raster, sampled: &[bool]) -> Vec<usize> {
    (0..raster.triangle.len())
        .filter(|&i| raster.covered(i) && sampled.get(raster.triangle[i] as usize).copied().unwrap_or(false))
        .collect()
}

/// About `wanted` of the raster's `pixels` (e.g. [`sampled_pixels`]): those on the
/// lattice of `sx × sy` pixels with the smallest `sx · sy ≥ pixels / wanted` (`sy` is
/// `sx` or `sx + 1`), its corner at the top-left of the pixels' box.
///
/// The fits sample these. A lattice keeps its pixels when the face moves a little, and
/// moves with the face when the photo is cropped or padded. Every n-th pixel in raster
/// order, as before, picked another set whenever one pixel joined or left the region,
/// so a nudge of the landmarks by 0.001 px changed the fits.
pub(crate) fn lattice_pixels(raster: &Raster, pixels: &[usize], wanted: usize) -> Vec<usize> {
    // The smallest cell of 1 × 1, 1 × 2, 2 × 2, 2 × 3, 3 × 3, … pixels holding `share` of them.
    let share = pixels.len() as f64 / wanted.max(1) as f64;
    let (mut sx, mut sy) = (1usize, 1usize);
    while ((sx * sy) as f64) < share {
        if sy == sx {
            sy += 1;
        } else {
            sx += 1;
        }
    }
    let window = raster.window();
    let Some(PixelWindow { x0, y0, .. }) = pixels_box(raster, pixels) else { return Vec::new() };
    pixels
        .iter()
        .copied()
        .filter(|&i| {
            let (x, y) = window.pixel(i);
            (x - x0) % sx == 0 && (y - y0) % sy == 0
        })
        .collect()
}

/// The photo's smallest window holding `pixels` (indices of the raster's window), if any.
fn pixels_box(raster: &Raster, pixels: &[usize]) -> Option<PixelWindow> {
    let window = raster.window();
    let (mut x0, mut x1, mut y0, mut y1) = (usize::MAX, 0, usize::MAX, 0);
    for &i in pixels {
        let (x, y) = window.pixel(i);
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    (!pixels.is_empty()).then(|| PixelWindow { x0, y0, w: x1 - x0 + 1, h: y1 - y0 + 1 })
}

/// Visible face pixels away from silhouettes and depth edges, on a lattice ([`lattice_pixels`]).
fn collect_samples(
    model: &Model,
    photo: &LinearImage,
    raster: &Raster,
    shape: &[[f32; 3]],
    normals: &[[f32; 3]],
    vertex_transfer: Option<&[Transfer]>,
    options: &PhotoFitOptions,
) -> Vec<Sample> {
    let mesh = &model.mesh;
    // The raster may cover a window of the photo only (its box round the face).
    let (w, h) = (photo.width as usize, photo.height as usize);
    let window = raster.window();
    let covered = sampled_pixels(raster, &sampled_triangles(model));
    let extent = pixels_box(raster, &covered).map_or(0, |b| b.w.max(b.h) - 1);
    let margin = ((SILHOUETTE_FRACTION * extent as f32).round() as usize).max(1);
    let depth_edge = DEPTH_EDGE * bounding_diagonal(shape);
    let texture = model.texture.as_ref();
    let picked = lattice_pixels(raster, &covered, options.max_samples);

    let mut samples = Vec::with_capacity(picked.len());
    for &i in &picked {
        let (x, y) = window.pixel(i);
        if x < margin || y < margin || x + margin >= w || y + margin >= h {
            continue;
        }
        let d = raster.depth[i];
        // A neighbour beyond the raster's window is empty.
        let near_edge = [(-1isize, 0isize), (1, 0), (0, -1), (0, 1), (-1, -1), (1, 1), (-1, 1), (1, -1)]
            .iter()
            .map(|&(dx, dy)| {
                let at = |p: usize, d: isize| (p as isize + d * margin as isize) as u32;
                raster.pixel_index(at(x, dx), at(y, dy))
            })
            .any(|j| j.is_none_or(|j| !raster.covered(j) || (raster.depth[j] - d).abs() > depth_edge));
        if near_edge {
            continue;
        }
        let transfer = match vertex_transfer {
            Some(t) => match raster.interpolate(i, &mesh.triangles, t) {
                Some(t) => t,
                None => continue,
            },
            None => {
                let Some(n) = raster.interpolate(i, &mesh.triangles, normals) else { continue };
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                if len.is_nan() || len <= 0.0 {
                    continue;
                }
                local_transfer(&[n.map(|v| v / len)])[0]
            }
        };
        let texel = match texture {
            Some(t) => {
                let Some(uv) = raster.interpolate(i, &mesh.uv_triangles, &mesh.uvs) else { continue };
                let col = ((uv[0] * t.width as f32) as usize).min(t.width as usize - 1);
                let row = ((uv[1].max(0.0) * t.height as f32) as usize).min(t.height as usize - 1);
                let texel = row * t.width as usize + col;
                if t.coverage[texel] == 0 {
                    continue;
                }
                3 * texel
            }
            None => 0,
        };
        let observed = photo.pixels[raster.image_index(i, photo.width)];
        if !observed.iter().all(|v| v.is_finite()) {
            continue;
        }
        samples.push(Sample { transfer, texel, observed });
    }
    samples
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example_model;
    use crate::fit::{fit_landmarks, FitOptions};
    use crate::render::{rasterize, Camera};
    use faceage_formats::model::TextureModel;
    use faceage_formats::prt::PrtModel;

    const SIZE: u32 = 256;
    const TEX: u32 = 32;

    /// A texture model of three smooth zero-mean patterns (orthonormalised) over a skin tone.
    fn with_texture(mut model: Model) -> Model {
        let texels = (TEX * TEX) as usize;
        let pattern = |f: &dyn Fn(f32, f32) -> [f32; 3]| -> Vec<f32> {
            (0..texels)
                .flat_map(|i| {
                    let (u, v) = ((i % TEX as usize) as f32 / TEX as f32, (i / TEX as usize) as f32 / TEX as f32);
                    f(u, v)
                })
                .collect()
        };
        let mut rows = [
            pattern(&|u, _| [u - 0.5, 0.3 * (u - 0.5), 0.0]),
            pattern(&|_, v| [0.2 * (v - 0.5), v - 0.5, 0.5 * (v - 0.5)]),
            pattern(&|u, v| [0.0, 0.3 * (6.0 * u).sin(), (5.0 * v).cos() * (3.0 * u).sin()]),
        ];
        for i in 0..rows.len() {
            // Zero mean per channel, then Gram–Schmidt.
            for ch in 0..3 {
                let m = rows[i].iter().skip(ch).step_by(3).sum::<f32>() / texels as f32;
                rows[i].iter_mut().skip(ch).step_by(3).for_each(|x| *x -= m);
            }
            for j in 0..i {
                let d: f32 = rows[i].iter().zip(&rows[j]).map(|(a, b)| a * b).sum();
                let prev = rows[j].clone();
                rows[i].iter_mut().zip(&prev).for_each(|(a, b)| *a -= d * b);
            }
            let n = rows[i].iter().map(|a| a * a).sum::<f32>().sqrt();
            rows[i].iter_mut().for_each(|a| *a /= n);
        }
        // σ so that 1σ changes a texel by ~0.05–0.1.
        let std_dev = vec![2.0, 1.5, 1.5];
        let mean = (0..texels).flat_map(|_| [0.55f32, 0.4, 0.32]).collect();
        model.texture = Some(TextureModel {
            width: TEX,
            height: TEX,
            linear: LinearModel { dim: 3 * texels as u32, mean, components: rows.concat(), std_dev },
            coverage: vec![1; texels],
        });
        model
    }

    /// A PRT section whose transfer at the mean face is the local one darkened by a
    /// Gaussian "occlusion" below the centre, independent of the shape coefficients.
    fn with_prt(mut model: Model) -> Model {
        let shape = positions(&model.shape.mean);
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        let local = local_transfer(&normals);
        let mut maps = vec![0.0f32; shape.len() * 27];
        for (v, p) in shape.iter().enumerate() {
            let occlusion = 1.0 - 0.6 * (-(p[0] * p[0] + (p[1] + 3.0).powi(2)) / 8.0).exp();
            for j in 0..9 {
                // Occlusion removes more of the higher bands: not just a scaled local transfer.
                let f = if j == 0 { occlusion } else { occlusion * occlusion };
                maps[v * 27 + j * 3] = f * local[v][j];
            }
        }
        let quantised = faceage_formats::prt::quantise_maps(&maps, 3).unwrap();
        model.prt = Some(PrtModel {
            bands: 3,
            vertex_count: shape.len() as u32,
            shape_components: 2,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 1,
            training_shapes: 4,
            extent_sigma: 2.0,
            seed: 0,
            dark: Vec::new(),
            maps: quantised,
        });
        model
    }

    fn camera() -> Camera {
        let mut c = Camera::frontal(60.0, 2.0 * SIZE as f32, SIZE, SIZE);
        c.rotation = nalgebra::Rotation3::from_euler_angles(0.05, 0.15, 0.0).matrix() * c.rotation;
        c
    }

    fn light() -> ShLight {
        ShLight::ambient([0.35, 0.33, 0.3]).add(&ShLight::directional([0.6, 0.3, 0.75], [1.6, 1.5, 1.4]))
    }

    /// Renders the model at shape `shape_c`, texture `tex_c`, under `light`, with the
    /// PRT transfer when `shadowed`.
    fn render(model: &Model, shape_c: &[f32], tex_c: &[f32], light: &ShLight, shadowed: bool) -> LinearImage {
        let cam = camera();
        let shape = positions(&instance(&model.shape, shape_c));
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        let t = model.texture.as_ref().unwrap();
        let albedo = instance(&t.linear, tex_c);
        let prt = shadowed.then(|| crate::prt::transfer(model.prt.as_ref().unwrap(), shape_c).unwrap());
        let raster = rasterize(&cam.project_all(&shape), &model.mesh.triangles, SIZE, SIZE, true);
        let mut image = LinearImage::filled(SIZE, SIZE, [0.1, 0.6, 0.1]);
        for i in 0..image.pixels.len() {
            let Some(uv) = raster.interpolate(i, &model.mesh.uv_triangles, &model.mesh.uvs) else { continue };
            let s = match &prt {
                Some(p) => {
                    let tr = raster.interpolate(i, &model.mesh.triangles, p).unwrap();
                    std::array::from_fn(|k| (0..9).map(|j| tr[j] * light.coefficients[j][k]).sum::<f32>())
                }
                None => {
                    let n = raster.interpolate(i, &model.mesh.triangles, &normals).unwrap();
                    let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                    light.shade(n.map(|v| v / l))
                }
            };
            let col = ((uv[0] * TEX as f32) as usize).min(TEX as usize - 1);
            let row = ((uv[1] * TEX as f32) as usize).min(TEX as usize - 1);
            let o = 3 * (row * TEX as usize + col);
            image.pixels[i] = std::array::from_fn(|k| albedo[o + k] * s[k]);
        }
        image
    }

    fn landmark_fit(model: &Model, shape_c: &[f32]) -> LandmarkFit {
        let shape = positions(&instance(&model.shape, shape_c));
        let cam = camera();
        let lm: Vec<[f32; 2]> = model
            .mesh
            .landmarks
            .iter()
            .map(|&v| {
                let p = cam.project(shape[v as usize]);
                [p[0], p[1]]
            })
            .collect();
        let options = FitOptions { regularisation: 1e-6, iterations: 30, ..FitOptions::default() };
        fit_landmarks(model, &lm, SIZE, SIZE, &options).unwrap()
    }

    /// RMS shading difference over the normals of the face, relative to the RMS true
    /// shading. Coefficients themselves are not all observable: a face shows one hemisphere
    /// of normals, on which e.g. Y₀₀, Y₁₀ and Y₂₀ are nearly collinear.
    fn light_error(model: &Model, fitted: &ShLight, truth: &ShLight) -> f32 {
        let shape = positions(&model.shape.mean);
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        let (mut diff, mut norm) = (0.0f32, 0.0f32);
        for &n in &normals {
            let (a, b) = (fitted.shade(n), truth.shade(n));
            diff += (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
            norm += b.iter().map(|v| v * v).sum::<f32>();
        }
        (diff / norm).sqrt()
    }

    #[test]
    fn recovers_light_and_texture_of_a_rendered_face() {
        let model = with_texture(example_model());
        let (shape_c, tex_c) = ([0.6f32, -0.4], [0.8f32, -1.2, 0.5]);
        let photo = render(&model, &shape_c, &tex_c, &light(), false);
        let fit = landmark_fit(&model, &shape_c);
        let options = PhotoFitOptions { use_prt: false, texture_regularisation: 1e-7, ..PhotoFitOptions::default() };
        let result = fit_photometric(&model, &photo, &fit, &options).unwrap();
        let e = light_error(&model, &result.light, &light());
        eprintln!(
            "light error {e:.4}, texture {:?}, image rms {:.5}, {} samples",
            result.texture_coefficients, result.image_rms, result.samples
        );
        assert!(!result.self_shadowing);
        assert!(e < 0.01, "light error {e}");
        assert_eq!(result.texture_coefficients.len(), 3);
        for (f, t) in result.texture_coefficients.iter().zip(&tex_c) {
            assert!((f - t).abs() < 0.1, "texture {:?} vs {tex_c:?}", result.texture_coefficients);
        }
        assert!(result.image_rms < 0.01, "image rms {}", result.image_rms);
        // Deterministic.
        assert_eq!(fit_photometric(&model, &photo, &fit, &options).unwrap(), result);
        // Strong regularisation pulls the coefficients towards 0.
        let strong = PhotoFitOptions { texture_regularisation: 10.0, ..options.clone() };
        let shrunk = fit_photometric(&model, &photo, &fit, &strong).unwrap();
        let norm = |c: &[f32]| c.iter().map(|v| v * v).sum::<f32>();
        assert!(norm(&shrunk.texture_coefficients) < 0.1 * norm(&result.texture_coefficients));
    }

    #[test]
    fn shadow_aware_fit_beats_the_local_one_on_a_self_shadowed_render() {
        let model = with_prt(with_texture(example_model()));
        let tex_c = [-0.5f32, 0.9, 1.1];
        let photo = render(&model, &[], &tex_c, &light(), true);
        let fit = landmark_fit(&model, &[]);
        let base = PhotoFitOptions { texture_regularisation: 1e-7, ..PhotoFitOptions::default() };
        let prt = fit_photometric(&model, &photo, &fit, &base).unwrap();
        let local = fit_photometric(&model, &photo, &fit, &PhotoFitOptions { use_prt: false, ..base }).unwrap();
        let (e_prt, e_local) = (light_error(&model, &prt.light, &light()), light_error(&model, &local.light, &light()));
        eprintln!(
            "light error PRT {e_prt:.4} local {e_local:.4}; image rms PRT {:.5} local {:.5}",
            prt.image_rms, local.image_rms
        );
        assert!(prt.self_shadowing && !local.self_shadowing);
        assert!(e_prt < 0.01, "PRT light error {e_prt}");
        assert!(e_prt < 0.5 * e_local, "PRT {e_prt} vs local {e_local}");
        assert!(prt.image_rms < local.image_rms);
        for (f, t) in prt.texture_coefficients.iter().zip(&tex_c) {
            assert!((f - t).abs() < 0.1, "texture {:?} vs {tex_c:?}", prt.texture_coefficients);
        }
    }

    #[test]
    fn without_texture_model_only_the_light_is_fitted_and_samples_are_capped() {
        let textured = with_texture(example_model());
        let photo = render(&textured, &[], &[0.0; 3], &light(), false);
        let model = example_model();
        let fit = landmark_fit(&model, &[]);
        let options = PhotoFitOptions { max_samples: 500, use_prt: false, ..PhotoFitOptions::default() };
        let result = fit_photometric(&model, &photo, &fit, &options).unwrap();
        assert!(result.texture_coefficients.is_empty());
        assert!(result.samples <= 500 && result.samples > 100, "{} samples", result.samples);
        // Albedo 1: the light carries the mean skin tone, red > green > blue.
        let l0 = result.light.coefficients[0];
        assert!(l0[0] > l0[1] && l0[1] > l0[2], "{l0:?}");
    }

    #[test]
    fn the_lattice_keeps_its_pixels_as_the_face_moves_a_little_and_moves_with_a_crop() {
        use crate::render::rasterize_in;
        // A quad of 2 triangles, about 60 × 50 px, drawn at `(dx, dy)` into a window of a
        // photo: its pixel count, and the photo pixels of the lattice of about `wanted`.
        let drawn = |dx: f32, dy: f32, window: PixelWindow, wanted: usize| {
            let corners = [[10.3, 12.7], [70.1, 11.9], [69.6, 62.2], [9.8, 61.5]];
            let screen: Vec<[f32; 3]> = corners.iter().map(|p| [p[0] + dx, p[1] + dy, 5.0]).collect();
            let raster = rasterize_in(&screen, &[[0, 1, 2], [0, 2, 3]], window, false);
            let all = sampled_pixels(&raster, &[true, true]);
            let picked = lattice_pixels(&raster, &all, wanted);
            (all.len(), picked.iter().map(|&i| raster.window().pixel(i)).collect::<Vec<_>>())
        };
        let whole = PixelWindow::whole(200, 150);
        let (count, picked) = drawn(0.0, 0.0, whole, 700);
        assert!(picked.len() <= 700 && picked.len() >= 350, "{} of {count}", picked.len());
        // A nudge of a thousandth of a pixel leaves the lattice as it was.
        assert_eq!(drawn(0.001, 0.001, whole, 700).1, picked);
        // Drawn 37, 21 px further (a padded photo) into another window: the same pixels, moved.
        let moved: Vec<(usize, usize)> = picked.iter().map(|&(x, y)| (x + 37, y + 21)).collect();
        assert_eq!(drawn(37.0, 21.0, PixelWindow { x0: 30, y0: 20, w: 120, h: 100 }, 700).1, moved);
        // Wanting as many as there are: all of them.
        assert_eq!(drawn(0.0, 0.0, whole, count).1.len(), count);
    }

    #[test]
    fn rejects_a_photo_of_the_wrong_size_and_bad_options() {
        let model = with_texture(example_model());
        let fit = landmark_fit(&model, &[]);
        let small = LinearImage::filled(SIZE / 2, SIZE, [0.5; 3]);
        let err = fit_photometric(&model, &small, &fit, &PhotoFitOptions::default()).unwrap_err();
        assert!(err.to_string().contains("128×256"), "{err}");
        let photo = render(&model, &[], &[0.0; 3], &light(), false);
        let bad = PhotoFitOptions { texture_regularisation: f32::NAN, ..PhotoFitOptions::default() };
        assert!(fit_photometric(&model, &photo, &fit, &bad).is_err());
        let few = PhotoFitOptions { max_samples: 3, ..PhotoFitOptions::default() };
        assert!(fit_photometric(&model, &photo, &fit, &few).is_err());
        // A camera looking away sees no face.
        let mut away = fit.clone();
        away.camera.translation.z = -100.0;
        assert!(matches!(fit_photometric(&model, &photo, &away, &PhotoFitOptions::default()), Err(AgeError::Fit(_))));
    }
}
