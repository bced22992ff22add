//! Approximation quality and speed of MoMo-PRT (thesis §4.3.1–4.3.2, Fig 4.3, Table 4.1).
//!
//! Random faces at increasing Mahalanobis distance from the mean (a random direction in
//! the maps' shape and, optionally, expression components, scaled to the distance) are shaded three ways — local
//! (unshadowed normals), MoMo-PRT (`W_i [1, θ]`; timed as [`shade_momo`], straight from the
//! maps to the shading) and full PRT (a fresh ray-traced bake
//! of the instance) — under an ambient light and a strong side light with weak ambient.
//! The error reference is baked with more rays than the training (default 4×) and
//! another seed, so that its own Monte Carlo noise (reported, from two seeds) does not
//! dominate the error; the timed full bakes use the training rays.
//!
//! Error measure (§4.3.1: "pixel-wise RMS difference of RGB values, scaled relative to
//! the maximally possible value (white)"): a white face is rendered frontally, per pixel
//! the per-vertex shading is interpolated with the raster barycentrics, and the RMS over
//! covered pixels and the three channels of (model − full PRT) is divided by the
//! brightest shading an unoccluded white surface can have under that light (1 for the
//! ambient light). The same measure over all mesh vertices is reported as `per_vertex`.
//!
//! Full PRT here is the bake's view of light: the model's transparent meshes (ICT's eye
//! overlays) block nothing and are drawn, in the render and in the measure, with the
//! transfer of the opaque vertex below them ([`LightMesh`]); every triangle is rendered.

use super::bake::{bake_transfer, BakeOptions, Transfer};
use super::checkpoint;
use super::momo::{face_instance, shape_instance, LightMesh};
use crate::error::BuildError;
use crate::phantom::fields::stream;
use faceage::error::AgeError;
use faceage::prt::{local_transfer, shade, shade_momo, transfer_with_expression};
use faceage::render::{rasterize, vertex_normals, Camera, ShLight};
use faceage_formats::model::Model;
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Vector3;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A distance between two per-vertex shadings.
type ShadingDistance<'a> = dyn Fn(&[[f32; 3]], &[[f32; 3]]) -> f64 + 'a;

/// Purpose tag of the evaluation's random face directions.
const PURPOSE_EVAL: u64 = 0x5052_5445;
/// Mixed into the seed of the error reference.
const REFERENCE_SEED: u64 = 0x5245_4652;

/// Options of the evaluation.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Rays per vertex of the timed full-PRT bakes (the speed comparison is at the
    /// training rays).
    pub rays_per_vertex: usize,
    /// Rays per vertex of the error reference; `None`: 4 × `rays_per_vertex`. The bake is
    /// stratified, so its error falls faster than 1/√N where visibility has edges; with
    /// 4× the rays the reference's own noise is well below the error being measured.
    pub reference_rays: Option<usize>,
    /// Faces whose full bake at `rays_per_vertex` is timed (the first of each distance
    /// first); the others are only baked at the reference rays.
    pub timing_faces: usize,
    /// Random faces vary the expression coefficients the maps take too (if any).
    pub vary_expression: bool,
    /// Seed of the reference bakes (the model's bake seed gives common random numbers).
    pub seed: u64,
    pub faces_per_distance: usize,
    /// Mahalanobis distances from the mean (standard deviations).
    pub distances: Vec<f32>,
    /// Side of the square frontal render the pixel-wise error is measured on.
    pub image_size: u32,
    /// Timed repetitions of the local and MoMo-PRT shading per face.
    pub timing_repeats: usize,
    /// Folder keeping the untimed full bakes (references and noise floors, fingerprinted
    /// like the training checkpoints), so that evaluating several models against the
    /// same faces bakes the references once.
    pub reference_cache: Option<PathBuf>,
    pub progress: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            rays_per_vertex: 256,
            reference_rays: None,
            timing_faces: 7,
            vary_expression: true,
            seed: 1,
            faces_per_distance: 10,
            distances: (0..=6).map(|i| i as f32 * 0.5).collect(),
            image_size: 256,
            timing_repeats: 5,
            reference_cache: None,
            progress: true,
        }
    }
}

/// Mean errors at one distance (fractions of white).
#[derive(Clone, Debug, Default, Serialize)]
pub struct ErrorRow {
    pub distance: f32,
    pub faces: usize,
    pub ambient_momo: f64,
    pub shadow_momo: f64,
    pub ambient_local: f64,
    pub shadow_local: f64,
}

/// Mean errors of the faces within 2σ, one measure.
#[derive(Clone, Debug, Default, Serialize)]
pub struct ErrorSummary {
    pub rms_ambient_momo: f64,
    pub rms_shadow_momo: f64,
    pub rms_ambient_local: f64,
    pub rms_shadow_local: f64,
}

/// The report of `faceage-build eval-prt`.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub error_measure: String,
    pub lights: String,
    pub vertices: usize,
    pub triangles: usize,
    /// Vertices of transparent meshes (block no light, drawn with a copied transfer).
    pub transparent_vertices: usize,
    /// Vertices no training ray escaped from: no map, zero transfer (see `PrtModel::dark`).
    pub dark_vertices: usize,
    /// Bytes of the i16 maps and their scales (what shading a shape reads).
    pub map_bytes: usize,
    pub shape_components: usize,
    /// Expression components of the maps, and whether the random faces varied them.
    pub expression_components: usize,
    pub expression_varied: bool,
    pub training_shapes: usize,
    pub training_rays_per_vertex: usize,
    /// Rays of the timed full bakes.
    pub rays_per_vertex: usize,
    /// Rays of the error reference.
    pub reference_rays: usize,
    pub reference_seed: u64,
    pub threads: usize,
    /// Pixel-wise (frontal render) means over faces within 2σ.
    pub rms_ambient_momo: f64,
    pub rms_shadow_momo: f64,
    pub rms_ambient_local: f64,
    pub rms_shadow_local: f64,
    /// Pixel-wise per-distance curves (Fig 4.3).
    pub curves: Vec<ErrorRow>,
    /// The same over all mesh vertices.
    pub per_vertex: ErrorSummary,
    pub per_vertex_curves: Vec<ErrorRow>,
    /// Monte Carlo noise of the reference: two full PRTs of the mean face at the
    /// reference rays with different seeds, pixel-wise RMS of their difference (ambient,
    /// shadow). One reference's own error is this / √2.
    pub reference_noise_ambient: f64,
    pub reference_noise_shadow: f64,
    /// The same for two bakes at the training rays (the noise the maps average over).
    pub training_noise_ambient: f64,
    pub training_noise_shadow: f64,
    /// MoMo errors with one reference's noise removed in quadrature:
    /// `√(rms² − (noise/√2)²)`, an estimate of the error against converged PRT.
    pub rms_ambient_momo_vs_converged: f64,
    pub rms_shadow_momo_vs_converged: f64,
    /// Median seconds to draw one new shape and shade it (Table 4.1).
    pub seconds_local: f64,
    pub seconds_momo: f64,
    pub seconds_full: f64,
    pub speedup_momo_vs_full: f64,
    pub speedup_local_vs_full: f64,
    /// Median seconds of the MoMo-PRT shading alone (`shade_momo`: the maps need the
    /// coefficients, not the drawn shape), and its speed-up over the full bake; the
    /// figures above include drawing the shape, which a renderer does anyway.
    pub seconds_momo_shading_only: f64,
    pub speedup_momo_shading_only_vs_full: f64,
    /// Ray throughput of the timed bakes.
    pub rays_per_second: f64,
    pub total_seconds: f64,
}

/// Runs the evaluation on a model with a PRT section.
pub fn eval_prt(model: &Model, options: &EvalOptions) -> Result<EvalReport, BuildError> {
    let clock = Instant::now();
    let prt = model
        .prt
        .as_ref()
        .ok_or_else(|| BuildError::Invalid("eval-prt: the model has no PRT section (run `prt` first)".into()))?;
    if !prt.is_consistent() || prt.vertex_count as usize * 3 != model.shape.dim as usize {
        return Err(BuildError::Invalid(format!(
            "eval-prt: the PRT section ({} vertices, {} map bytes) does not fit the shape model ({} vertices)",
            prt.vertex_count,
            prt.map_bytes(),
            model.shape.dim / 3
        )));
    }
    if options.faces_per_distance == 0 || options.distances.is_empty() || options.rays_per_vertex == 0 {
        return Err(BuildError::Invalid("eval-prt needs faces, distances and rays".into()));
    }
    let ks = prt.shape_components as usize;
    let ke = if options.vary_expression { prt.expression_components as usize } else { 0 };
    let k = ks + ke;
    let expression = model.expression.as_ref();
    let triangles = &model.mesh.triangles;
    let reference_rays = options.reference_rays.unwrap_or(4 * options.rays_per_vertex);
    if reference_rays == 0 {
        return Err(BuildError::Invalid("eval-prt needs reference rays".into()));
    }
    let bake = BakeOptions { rays_per_vertex: options.rays_per_vertex, seed: options.seed };
    // Another seed than the bakes': the reference must not share their Monte Carlo error.
    let reference = BakeOptions { rays_per_vertex: reference_rays, seed: options.seed ^ REFERENCE_SEED };
    let lights = [ShLight::ambient([1.0; 3]), side_light()];
    let whites = lights.map(|l| white(&l));

    let mean = shape_instance(&model.shape, &[])?;
    // Full PRT as the bake sees light: transparent meshes are drawn (and measured) with
    // their sources' transfer but block nothing.
    let light = LightMesh::new(&mean, triangles, &model.mesh.transparent_vertices())?;
    let camera = framing_camera(&mean, options.image_size, 0.0);
    let nv = mean.len();
    let total_faces = options.faces_per_distance * options.distances.len();
    let timed = options.timing_faces.clamp(1, total_faces);
    let work = (total_faces + 2) * reference_rays + (timed + 2) * options.rays_per_vertex;
    let bar = if options.progress { ProgressBar::new((nv * work) as u64) } else { ProgressBar::hidden() };
    bar.set_style(
        ProgressStyle::with_template("eval-prt {bar:30} {msg} {per_sec} rays, ETA {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );

    // Noise floors: the mean face baked twice with different seeds, at the reference
    // rays and at the bake's rays.
    let cache = options.reference_cache.as_deref();
    if let Some(dir) = cache {
        std::fs::create_dir_all(dir).map_err(|e| BuildError::io(dir, e))?;
    }
    let noise = |o: &BakeOptions, name: &str| -> Result<(f64, f64), BuildError> {
        let a = cached_bake(&mean, &light, o, cache, &format!("{name}-a"), &bar)?;
        let b_options = BakeOptions { seed: o.seed ^ 0x9e37, ..o.clone() };
        let b = cached_bake(&mean, &light, &b_options, cache, &format!("{name}-b"), &bar)?;
        let e =
            |l: usize| pixel_rms(&camera, &mean, triangles, &shade(&a, &lights[l]), &shade(&b, &lights[l])) / whites[l];
        Ok((e(0), e(1)))
    };
    bar.set_message("noise floor");
    let (noise_ambient, noise_shadow) = noise(&reference, "noise-reference")?;
    let (train_noise_ambient, train_noise_shadow) = noise(&bake, "noise-training")?;

    // Timed faces: the first face of every distance, then the second, …
    let is_timed = |di: usize, f: usize| f * options.distances.len() + di < timed;
    let mut curves = Vec::new();
    let mut vertex_curves = Vec::new();
    let (mut t_local, mut t_momo, mut t_full) = (Vec::new(), Vec::new(), Vec::new());
    let mut t_momo_shading = Vec::new();
    let (mut rays, mut bake_seconds) = (0u64, 0.0f64);
    for (di, &distance) in options.distances.iter().enumerate() {
        let mut row = ErrorRow { distance, ..ErrorRow::default() };
        let mut vrow = row.clone();
        for f in 0..options.faces_per_distance {
            bar.set_message(format!("{distance}σ face {}/{}", f + 1, options.faces_per_distance));
            let theta = random_direction(k, options.seed, (di * options.faces_per_distance + f) as u64, distance);

            let (alpha, beta) = theta.split_at(ks);
            // Full PRT at the bake's rays, timed: draw the shape, ray trace it, shade it.
            if is_timed(di, f) {
                let start = Instant::now();
                let positions = face_instance(&model.shape, expression, alpha, beta)?;
                let full = light.bake(&positions, &bake, Some(&bar))?;
                let full_shading = shade(&full, &lights[1]);
                let seconds = start.elapsed().as_secs_f64();
                std::hint::black_box(full_shading);
                t_full.push(seconds);
                bake_seconds += seconds;
                rays += nv as u64 * options.rays_per_vertex as u64;
            }
            let positions = face_instance(&model.shape, expression, alpha, beta)?;
            let full = cached_bake(&positions, &light, &reference, cache, &format!("face-{di}-{f}"), &bar)?;

            let momo_error = |e: AgeError| BuildError::Invalid(format!("eval-prt: {e}"));
            let momo = transfer_with_expression(prt, alpha, beta).map_err(momo_error)?;
            let mut local = Vec::new();
            for _ in 0..options.timing_repeats.max(1) {
                // What a renderer does: draw the shape, shade it from the maps (the shape is
                // not needed for the shading, but a renderer needs it to draw).
                let start = Instant::now();
                let p = face_instance(&model.shape, expression, alpha, beta)?;
                let drawn = Instant::now();
                let s = shade_momo(prt, alpha, beta, &lights[1]).map_err(momo_error)?;
                t_momo.push(start.elapsed().as_secs_f64());
                t_momo_shading.push(drawn.elapsed().as_secs_f64());
                std::hint::black_box((p, s));

                let start = Instant::now();
                let p = face_instance(&model.shape, expression, alpha, beta)?;
                local = local_transfer(&vertex_normals(&p, triangles));
                let s = shade(&local, &lights[1]);
                t_local.push(start.elapsed().as_secs_f64());
                std::hint::black_box(s);
            }

            let errors = |measure: &ShadingDistance| -> [f64; 4] {
                let mut out = [0.0; 4];
                for (l, light) in lights.iter().enumerate() {
                    let reference = shade(&full, light);
                    out[l * 2] = measure(&shade(&momo, light), &reference) / whites[l];
                    out[l * 2 + 1] = measure(&shade(&local, light), &reference) / whites[l];
                }
                out
            };
            let e = errors(&|a, b| pixel_rms(&camera, &positions, triangles, a, b));
            accumulate(&mut row, e);
            let valid: Vec<bool> = vertex_normals(&positions, triangles)
                .iter()
                .map(|n| n[0] * n[0] + n[1] * n[1] + n[2] * n[2] > 0.25)
                .collect();
            let ev = errors(&|a, b| vertex_rms(&valid, a, b));
            accumulate(&mut vrow, ev);
        }
        finish(&mut row);
        finish(&mut vrow);
        curves.push(row);
        vertex_curves.push(vrow);
    }
    bar.finish_and_clear();

    let summary = summarise(&curves);
    let per_vertex = summarise(&vertex_curves);
    let (s_local, s_momo, s_full) = (median(&mut t_local), median(&mut t_momo), median(&mut t_full));
    let s_momo_shading = median(&mut t_momo_shading);
    Ok(EvalReport {
        error_measure: "pixel-wise RMS of RGB shading differences against full PRT on a frontal render of a \
                        white face, divided by the brightest unoccluded white shading of the light"
            .into(),
        lights: "ambient: uniform radiance 1 (white 1); shadow: unit-power directional light from \
                 (0.85, 0.2, 0.5) (subject's left, slightly above; 0.338 on the facing normal) plus \
                 ambient 0.1 (white 0.438)"
            .into(),
        vertices: nv,
        triangles: triangles.len(),
        transparent_vertices: light.transparent_count(),
        dark_vertices: prt.dark.len(),
        map_bytes: prt.map_bytes(),
        shape_components: ks,
        expression_components: prt.expression_components as usize,
        expression_varied: ke > 0,
        training_shapes: prt.training_shapes as usize,
        training_rays_per_vertex: prt.rays_per_vertex as usize,
        rays_per_vertex: options.rays_per_vertex,
        reference_rays,
        reference_seed: reference.seed,
        threads: rayon::current_num_threads(),
        rms_ambient_momo: summary.rms_ambient_momo,
        rms_shadow_momo: summary.rms_shadow_momo,
        rms_ambient_local: summary.rms_ambient_local,
        rms_shadow_local: summary.rms_shadow_local,
        curves,
        per_vertex,
        per_vertex_curves: vertex_curves,
        reference_noise_ambient: noise_ambient,
        reference_noise_shadow: noise_shadow,
        training_noise_ambient: train_noise_ambient,
        training_noise_shadow: train_noise_shadow,
        rms_ambient_momo_vs_converged: in_quadrature(summary.rms_ambient_momo, noise_ambient),
        rms_shadow_momo_vs_converged: in_quadrature(summary.rms_shadow_momo, noise_shadow),
        seconds_local: s_local,
        seconds_momo: s_momo,
        seconds_full: s_full,
        speedup_momo_vs_full: s_full / s_momo.max(1e-12),
        speedup_local_vs_full: s_full / s_local.max(1e-12),
        seconds_momo_shading_only: s_momo_shading,
        speedup_momo_shading_only_vs_full: s_full / s_momo_shading.max(1e-12),
        rays_per_second: rays as f64 / bake_seconds.max(1e-12),
        total_seconds: clock.elapsed().as_secs_f64(),
    })
}

/// A full bake, read from the cache folder if a file of that name matches it (same
/// shape, occluders, rays and seed), baked and stored otherwise.
fn cached_bake(
    positions: &[[f32; 3]],
    light: &LightMesh,
    options: &BakeOptions,
    cache: Option<&Path>,
    name: &str,
    bar: &ProgressBar,
) -> Result<Vec<Transfer>, BuildError> {
    let Some(dir) = cache else {
        return light.bake(positions, options, Some(bar));
    };
    let path = dir.join(format!("{name}.prtck"));
    let fp = checkpoint::fingerprint(positions, light.occluders(), options.rays_per_vertex, options.seed);
    let mut t = match checkpoint::read(&path, fp, positions.len())? {
        Some(t) => {
            bar.inc((positions.len() * options.rays_per_vertex) as u64);
            t
        }
        None => {
            let t = bake_transfer(positions, light.occluders(), options, Some(bar))?;
            checkpoint::write(&path, fp, &t)?;
            t
        }
    };
    light.fill(&mut t);
    Ok(t)
}

/// The strong side light with weak ambient fill.
pub fn side_light() -> ShLight {
    ShLight::directional([0.85, 0.2, 0.5], [1.0; 3]).add(&ShLight::ambient([0.1; 3]))
}

/// The brightest shading an unoccluded white surface gets under `light` (its "white").
pub fn white(light: &ShLight) -> f64 {
    let count = 4096;
    let mut best = 0.0f32;
    for s in 0..count {
        let z = 1.0 - (2.0 * s as f32 + 1.0) / count as f32;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = s as f32 * 2.399_963;
        let c = light.shade([r * phi.cos(), r * phi.sin(), z]);
        best = best.max((c[0] + c[1] + c[2]) / 3.0);
    }
    best.max(1e-6) as f64
}

/// θ (standard deviations) with `|θ| = distance` along a seeded random direction.
pub fn random_direction(k: usize, seed: u64, index: u64, distance: f32) -> Vec<f32> {
    let mut rng = stream(seed, index, PURPOSE_EVAL);
    let g: Vec<f64> = (0..k).map(|_| StandardNormal.sample(&mut rng)).collect();
    let n = g.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
    g.iter().map(|v| (v / n * distance as f64) as f32).collect()
}

/// A camera in front of the face, turned by `yaw` (radians) about the model's vertical
/// axis, framing the mesh's x–y extent in the middle 80 % of a `size²` image (near parts
/// sit up to half the depth closer: that is the margin).
pub fn framing_camera(positions: &[[f32; 3]], size: u32, yaw: f32) -> Camera {
    let (mut lo, mut hi) = ([f32::MAX; 3], [f32::MIN; 3]);
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]).max(1e-3);
    let distance = 4.0 * extent;
    let focal = 0.8 * size as f32 * distance / extent;
    let mut camera = Camera::frontal(distance, focal, size, size);
    camera.rotation *= nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), yaw).matrix();
    let centre = Vector3::new((lo[0] + hi[0]) * 0.5, (lo[1] + hi[1]) * 0.5, hi[2]);
    camera.translation = Vector3::new(0.0, 0.0, distance) - camera.rotation * centre;
    camera
}

/// Pixel-wise RMS over the frontal render of `positions` of the difference of two
/// per-vertex shadings (interpolated with the raster barycentrics).
pub fn pixel_rms(
    camera: &Camera,
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    a: &[[f32; 3]],
    b: &[[f32; 3]],
) -> f64 {
    let screen = camera.project_all(positions);
    let raster = rasterize(&screen, triangles, camera.width, camera.height, true);
    let diff: Vec<[f32; 3]> = a.iter().zip(b).map(|(x, y)| [x[0] - y[0], x[1] - y[1], x[2] - y[2]]).collect();
    let (mut sum, mut count) = (0.0f64, 0usize);
    for i in 0..raster.triangle.len() {
        if let Some(d) = raster.interpolate(i, triangles, &diff) {
            sum += d.iter().map(|v| (*v as f64).powi(2)).sum::<f64>();
            count += 3;
        }
    }
    (sum / count.max(1) as f64).sqrt()
}

/// RMS over the vertices marked valid of the difference of two shadings.
fn vertex_rms(valid: &[bool], a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
    let (mut sum, mut count) = (0.0f64, 0usize);
    for ((x, y), &ok) in a.iter().zip(b).zip(valid) {
        if ok {
            sum += (0..3).map(|k| ((x[k] - y[k]) as f64).powi(2)).sum::<f64>();
            count += 3;
        }
    }
    (sum / count.max(1) as f64).sqrt()
}

fn accumulate(row: &mut ErrorRow, e: [f64; 4]) {
    row.faces += 1;
    row.ambient_momo += e[0];
    row.ambient_local += e[1];
    row.shadow_momo += e[2];
    row.shadow_local += e[3];
}

fn finish(row: &mut ErrorRow) {
    let n = row.faces.max(1) as f64;
    row.ambient_momo /= n;
    row.ambient_local /= n;
    row.shadow_momo /= n;
    row.shadow_local /= n;
}

/// Face-weighted means of the rows within 2σ.
fn summarise(rows: &[ErrorRow]) -> ErrorSummary {
    let mut s = ErrorSummary::default();
    let mut faces = 0usize;
    for r in rows.iter().filter(|r| r.distance <= 2.0 + 1e-6) {
        let n = r.faces as f64;
        s.rms_ambient_momo += r.ambient_momo * n;
        s.rms_shadow_momo += r.shadow_momo * n;
        s.rms_ambient_local += r.ambient_local * n;
        s.rms_shadow_local += r.shadow_local * n;
        faces += r.faces;
    }
    let n = faces.max(1) as f64;
    s.rms_ambient_momo /= n;
    s.rms_shadow_momo /= n;
    s.rms_ambient_local /= n;
    s.rms_shadow_local /= n;
    s
}

/// `√(rms² − (noise/√2)²)`: the error left once one reference's noise is removed.
fn in_quadrature(rms: f64, noise: f64) -> f64 {
    (rms * rms - noise * noise / 2.0).max(0.0).sqrt()
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_directions_have_the_requested_norm_and_are_seeded() {
        let a = random_direction(6, 1, 3, 1.5);
        let n = a.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((n - 1.5).abs() < 1e-5);
        assert_eq!(a, random_direction(6, 1, 3, 1.5));
        assert_ne!(a, random_direction(6, 1, 4, 1.5));
        assert!(random_direction(4, 1, 0, 0.0).iter().all(|&v| v == 0.0));
    }

    #[test]
    fn white_of_the_lights() {
        assert!((white(&ShLight::ambient([1.0; 3])) - 1.0).abs() < 1e-4);
        let w = white(&side_light());
        // A unit-power directional light shades the normal facing it by Σ_l A_l (2l + 1)
        // / 4π = (1 + 2 + 1.25) / 4π ≈ 0.338 (3 bands), plus 0.1 ambient.
        assert!((w - (4.25 / (4.0 * std::f64::consts::PI) + 0.1)).abs() < 1e-3, "{w}");
    }
}
