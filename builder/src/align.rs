//! Rigid generalised Procrustes alignment of registered meshes (§3.1: "the face scans
//! have to be aligned to a reference first").
//!
//! Every mesh is fitted with a rotation + translation (optionally a uniform scale) to a
//! target; the target starts as the reference and becomes the mean of the aligned
//! meshes, re-anchored to the reference after every iteration. The result therefore
//! lives in the reference's frame, so anything given in that frame (the phantom truth,
//! landmarks) stays valid without being transformed.

use crate::BuildError;
use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

/// How to align.
#[derive(Clone, Debug, PartialEq)]
pub struct AlignOptions {
    /// Generalised Procrustes iterations (fit all → mean → re-anchor the mean); the
    /// loop stops earlier once the mean moves less than `tolerance`.
    pub iterations: usize,
    /// RMS change of the mean (model units) below which iterating stops.
    pub tolerance: f64,
    /// Also fit a uniform scale. Off by default: scans are metric (cm) and face size is
    /// part of identity and of ageing, not a nuisance.
    pub allow_scale: bool,
}

impl Default for AlignOptions {
    fn default() -> Self {
        Self { iterations: 5, tolerance: 1e-6, allow_scale: false }
    }
}

/// `p ↦ scale · rotation · p + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidTransform {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
    pub scale: f64,
}

impl RigidTransform {
    pub fn identity() -> Self {
        Self { rotation: Matrix3::identity(), translation: Vector3::zeros(), scale: 1.0 }
    }

    #[inline]
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        let q = self.apply_f64(to_v(p));
        [q.x as f32, q.y as f32, q.z as f32]
    }

    #[inline]
    fn apply_f64(&self, p: Vector3<f64>) -> Vector3<f64> {
        self.rotation * p * self.scale + self.translation
    }
}

/// What the alignment did, for the build report.
#[derive(Clone, Debug, Serialize)]
pub struct AlignReport {
    /// Vertices used for the fit.
    pub fit_vertices: usize,
    pub iterations: usize,
    /// RMS change of the mean in the last iteration.
    pub last_mean_change: f64,
    /// RMS distance (over the fit vertices) of each aligned mesh to the final mean.
    pub mean_rms: f64,
    pub max_rms: f64,
    /// Index of the mesh with `max_rms`.
    pub max_rms_mesh: usize,
}

#[inline]
fn to_v(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// The vertices used for fitting: `fit`, or all when `None`. Errors on an index out of range.
fn fit_indices(fit: Option<&[u32]>, vertex_count: usize) -> Result<Vec<usize>, BuildError> {
    match fit {
        None => Ok((0..vertex_count).collect()),
        Some(indices) => indices
            .iter()
            .map(|&i| {
                let i = i as usize;
                if i < vertex_count {
                    Ok(i)
                } else {
                    Err(BuildError::Invalid(format!(
                        "alignment vertex index {i} is out of range (mesh has {vertex_count} vertices)"
                    )))
                }
            })
            .collect(),
    }
}

/// Least-squares similarity/rigid transform taking `source[fit]` onto `target[fit]`
/// (Kabsch / Umeyama via the SVD of the 3×3 cross-covariance, with the reflection guard).
pub fn fit_rigid(
    source: &[[f32; 3]],
    target: &[[f32; 3]],
    fit: Option<&[u32]>,
    allow_scale: bool,
) -> Result<RigidTransform, BuildError> {
    if source.len() != target.len() {
        return Err(BuildError::Invalid(format!(
            "alignment: meshes have {} and {} vertices",
            source.len(),
            target.len()
        )));
    }
    let idx = fit_indices(fit, source.len())?;
    let tgt: Vec<Vector3<f64>> = idx.iter().map(|&i| to_v(target[i])).collect();
    fit_rigid_f64(source, &idx, &tgt, allow_scale)
}

/// Core of [`fit_rigid`]; `target` holds the (f64) target positions of `idx`, in order.
fn fit_rigid_f64(
    source: &[[f32; 3]],
    idx: &[usize],
    target: &[Vector3<f64>],
    allow_scale: bool,
) -> Result<RigidTransform, BuildError> {
    if idx.len() < 3 {
        return Err(BuildError::Invalid(format!("alignment needs at least 3 vertices, got {}", idx.len())));
    }
    let m = idx.len() as f64;
    let cs = idx.iter().map(|&i| to_v(source[i])).sum::<Vector3<f64>>() / m;
    let ct = target.iter().sum::<Vector3<f64>>() / m;
    let mut h = Matrix3::zeros();
    let mut source_var = 0.0;
    for (&i, t) in idx.iter().zip(target) {
        let s = to_v(source[i]) - cs;
        h += s * (t - ct).transpose();
        source_var += s.norm_squared();
    }
    if (source_var.is_nan() || source_var <= 0.0) || !h.iter().all(|v| v.is_finite()) {
        return Err(BuildError::Numerical {
            stage: "alignment",
            message: "the fit vertices are degenerate (all equal or not finite)".into(),
        });
    }
    let svd = h.try_svd(true, true, 1e-14, 1000).ok_or_else(|| BuildError::Numerical {
        stage: "alignment",
        message: "SVD of the cross-covariance did not converge".into(),
    })?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(BuildError::Numerical { stage: "alignment", message: "SVD returned no vectors".into() });
    };
    // H = U S Vᵀ (S sorted descending), R = V D Uᵀ; D flips the axis of the smallest
    // singular value when det(V Uᵀ) < 0, which would otherwise be a reflection.
    let v = v_t.transpose();
    let d = if (v * u.transpose()).determinant() < 0.0 { -1.0 } else { 1.0 };
    let sign = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d));
    let rotation = v * sign * u.transpose();
    // Umeyama: scale = tr(D S) / Σ‖s − c‖², and tr(D S) = tr(R H).
    let scale = if allow_scale { (rotation * h).trace() / source_var } else { 1.0 };
    let translation = ct - rotation * cs * scale;
    Ok(RigidTransform { rotation, translation, scale })
}

/// RMS distance over `idx` between `points` transformed by `t` and `target`.
fn rms_after(points: &[[f32; 3]], t: &RigidTransform, idx: &[usize], target: &[Vector3<f64>]) -> f64 {
    let sum: f64 = idx.iter().zip(target).map(|(&i, q)| (t.apply_f64(to_v(points[i])) - q).norm_squared()).sum();
    (sum / idx.len().max(1) as f64).sqrt()
}

/// Aligns every mesh in place to the reference frame by generalised Procrustes
/// analysis over the `fit` vertices (all when `None`) and returns the transforms.
///
/// The transforms are always fitted from the meshes as given (not composed across
/// iterations), so no rounding accumulates; the meshes are modified once at the end.
pub fn align_to_reference(
    meshes: &mut [Vec<[f32; 3]>],
    reference: &[[f32; 3]],
    fit: Option<&[u32]>,
    options: &AlignOptions,
) -> Result<(Vec<RigidTransform>, AlignReport), BuildError> {
    let nv = reference.len();
    if let Some(bad) = meshes.iter().position(|m| m.len() != nv) {
        return Err(BuildError::Invalid(format!(
            "alignment: mesh {bad} has {} vertices, the reference has {nv}",
            meshes[bad].len()
        )));
    }
    let idx = fit_indices(fit, nv)?;
    let reference_fit: Vec<Vector3<f64>> = idx.iter().map(|&i| to_v(reference[i])).collect();
    let mut target = reference_fit.clone();
    let mut iterations = 0;
    let mut last_change = f64::NAN;
    let fit_all = |target: &[Vector3<f64>]| -> Result<Vec<RigidTransform>, BuildError> {
        meshes.par_iter().map(|m| fit_rigid_f64(m, &idx, target, options.allow_scale)).collect()
    };
    if !meshes.is_empty() {
        for _ in 0..options.iterations {
            let transforms = fit_all(&target)?;
            // Mean of the aligned fit vertices (only those drive the next fit).
            let mut mean = vec![Vector3::zeros(); idx.len()];
            for (m, t) in meshes.iter().zip(&transforms) {
                for (acc, &i) in mean.iter_mut().zip(&idx) {
                    *acc += t.apply_f64(to_v(m[i]));
                }
            }
            let inv_n = 1.0 / meshes.len() as f64;
            let mean_f32: Vec<[f32; 3]> = mean
                .iter()
                .map(|p| {
                    let p = p * inv_n;
                    [p.x as f32, p.y as f32, p.z as f32]
                })
                .collect();
            // Re-anchor the mean to the reference so the frame cannot drift.
            let all: Vec<usize> = (0..idx.len()).collect();
            let anchor = fit_rigid_f64(&mean_f32, &all, &reference_fit, options.allow_scale)?;
            let new_target: Vec<Vector3<f64>> = mean_f32.iter().map(|&p| anchor.apply_f64(to_v(p))).collect();
            let change = (new_target.iter().zip(&target).map(|(a, b)| (a - b).norm_squared()).sum::<f64>()
                / idx.len() as f64)
                .sqrt();
            target = new_target;
            iterations += 1;
            last_change = change;
            if change < options.tolerance {
                break;
            }
        }
    }
    let transforms = fit_all(&target)?;
    let rms: Vec<f64> = meshes.iter().zip(&transforms).map(|(m, t)| rms_after(m, t, &idx, &target)).collect();
    meshes.par_iter_mut().zip(transforms.par_iter()).for_each(|(m, t)| {
        for p in m.iter_mut() {
            *p = t.apply(*p);
        }
    });
    let (max_rms_mesh, max_rms) =
        rms.iter().copied().enumerate().fold((0, 0.0), |best, (i, r)| if r > best.1 { (i, r) } else { best });
    let report = AlignReport {
        fit_vertices: idx.len(),
        iterations,
        last_mean_change: if last_change.is_finite() { last_change } else { 0.0 },
        mean_rms: rms.iter().sum::<f64>() / rms.len().max(1) as f64,
        max_rms,
        max_rms_mesh,
    };
    Ok((transforms, report))
}

/// Removes from a per-vertex displacement field (`3 × N`, x0 y0 z0 x1 …) its least-squares
/// infinitesimal rigid motion at the shape `at` (ω × (p − c) + τ, plus a uniform scale
/// mode when `with_scale`), fitted over `fit` vertices and subtracted from all vertices.
///
/// This is what Procrustes alignment does to an age-dependent displacement to first
/// order: the rigid part of it is absorbed by each scan's pose, so an aligned model can
/// only ever recover the remainder. Used to express a ground-truth direction in the
/// aligned frame before comparing it with the recovered one.
pub fn remove_rigid_component(
    field: &[f32],
    at: &[[f32; 3]],
    fit: Option<&[u32]>,
    with_scale: bool,
) -> Result<Vec<f32>, BuildError> {
    let nv = at.len();
    if field.len() != 3 * nv {
        return Err(BuildError::Invalid(format!("displacement field has {} values, expected 3 × {nv}", field.len())));
    }
    let idx = fit_indices(fit, nv)?;
    if idx.is_empty() {
        return Ok(field.to_vec());
    }
    let c = idx.iter().map(|&i| to_v(at[i])).sum::<Vector3<f64>>() / idx.len() as f64;
    let params = if with_scale { 7 } else { 6 };
    // Per vertex, displacement = A_v θ with A_v = [ −[q]ₓ | I | q ], q = p − c.
    let design = |q: Vector3<f64>| -> DMatrix<f64> {
        let mut a = DMatrix::zeros(3, params);
        let skew = Matrix3::new(0.0, -q.z, q.y, q.z, 0.0, -q.x, -q.y, q.x, 0.0);
        a.view_mut((0, 0), (3, 3)).copy_from(&(-skew));
        a.view_mut((0, 3), (3, 3)).copy_from(&Matrix3::identity());
        if with_scale {
            a.view_mut((0, 6), (3, 1)).copy_from(&q);
        }
        a
    };
    let mut ata = DMatrix::zeros(params, params);
    let mut atb = DVector::zeros(params);
    for &i in &idx {
        let a = design(to_v(at[i]) - c);
        let f = Vector3::new(field[3 * i] as f64, field[3 * i + 1] as f64, field[3 * i + 2] as f64);
        ata += a.transpose() * &a;
        atb += a.transpose() * f;
    }
    // Pseudo-inverse solve: a flat or collinear fit set leaves some modes undetermined.
    let theta = ata
        .svd(true, true)
        .solve(&atb, 1e-12)
        .map_err(|e| BuildError::Numerical { stage: "rigid component", message: e.to_string() })?;
    let mut out = Vec::with_capacity(field.len());
    for (i, p) in at.iter().enumerate() {
        let motion = design(to_v(*p) - c) * &theta;
        for k in 0..3 {
            out.push((field[3 * i + k] as f64 - motion[k]) as f32);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};
    use rand_pcg::Pcg64;

    fn cloud(rng: &mut Pcg64, n: usize) -> Vec<[f32; 3]> {
        (0..n)
            .map(|_| {
                let v: [f64; 3] = [StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng)];
                // Face-sized (cm), anisotropic like a face.
                [(v[0] * 6.0) as f32, (v[1] * 8.0) as f32, (v[2] * 3.0) as f32]
            })
            .collect()
    }

    fn random_transform(rng: &mut Pcg64) -> RigidTransform {
        let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        let angle = rng.random_range(-3.0..3.0);
        let rotation = *Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle).matrix();
        let translation =
            Vector3::new(rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0), rng.random_range(-20.0..20.0));
        RigidTransform { rotation, translation, scale: 1.0 }
    }

    fn rms(a: &[[f32; 3]], b: &[[f32; 3]]) -> f64 {
        let s: f64 = a.iter().zip(b).map(|(p, q)| (to_v(*p) - to_v(*q)).norm_squared()).sum();
        (s / a.len() as f64).sqrt()
    }

    #[test]
    fn rotated_copy_is_aligned_back() {
        let mut rng = Pcg64::seed_from_u64(7);
        let reference = cloud(&mut rng, 500);
        for _ in 0..20 {
            let t = random_transform(&mut rng);
            let moved: Vec<[f32; 3]> = reference.iter().map(|&p| t.apply(p)).collect();
            let fit = fit_rigid(&moved, &reference, None, false).unwrap();
            let back: Vec<[f32; 3]> = moved.iter().map(|&p| fit.apply(p)).collect();
            assert!(rms(&back, &reference) < 1e-4, "rms {}", rms(&back, &reference));
            assert!((fit.rotation.determinant() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn mirrored_target_gives_a_rotation_not_a_reflection() {
        let mut rng = Pcg64::seed_from_u64(3);
        let source = cloud(&mut rng, 200);
        let mirrored: Vec<[f32; 3]> = source.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let fit = fit_rigid(&source, &mirrored, None, false).unwrap();
        assert!((fit.rotation.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn scale_is_recovered_when_allowed() {
        let mut rng = Pcg64::seed_from_u64(5);
        let reference = cloud(&mut rng, 300);
        let mut t = random_transform(&mut rng);
        t.scale = 1.3;
        let moved: Vec<[f32; 3]> = reference.iter().map(|&p| t.apply(p)).collect();
        let fit = fit_rigid(&moved, &reference, None, true).unwrap();
        assert!((fit.scale - 1.0 / 1.3).abs() < 1e-6);
        let back: Vec<[f32; 3]> = moved.iter().map(|&p| fit.apply(p)).collect();
        assert!(rms(&back, &reference) < 1e-4);
    }

    #[test]
    fn generalised_procrustes_aligns_a_population_to_the_reference_frame() {
        let mut rng = Pcg64::seed_from_u64(11);
        let reference = cloud(&mut rng, 400);
        let fit: Vec<u32> = (0..200).collect();
        // Shapes = reference + small non-rigid noise, each rigidly moved far away.
        let shapes: Vec<Vec<[f32; 3]>> = (0..30)
            .map(|_| {
                reference
                    .iter()
                    .map(|p| {
                        let e: [f32; 3] = [
                            0.05 * Distribution::<f64>::sample(&StandardNormal, &mut rng) as f32,
                            0.05 * Distribution::<f64>::sample(&StandardNormal, &mut rng) as f32,
                            0.05 * Distribution::<f64>::sample(&StandardNormal, &mut rng) as f32,
                        ];
                        [p[0] + e[0], p[1] + e[1], p[2] + e[2]]
                    })
                    .collect()
            })
            .collect();
        let mut moved: Vec<Vec<[f32; 3]>> = shapes
            .iter()
            .map(|s| {
                let t = random_transform(&mut rng);
                s.iter().map(|&p| t.apply(p)).collect()
            })
            .collect();
        let (_, report) = align_to_reference(&mut moved, &reference, Some(&fit), &AlignOptions::default()).unwrap();
        for (aligned, original) in moved.iter().zip(&shapes) {
            // Within noise level of the un-moved shape (residual poses are tiny).
            assert!(rms(aligned, original) < 0.02, "rms {}", rms(aligned, original));
        }
        assert!(report.mean_rms < 0.1);
    }

    #[test]
    fn rigid_component_is_removed_and_nonrigid_part_kept() {
        let mut rng = Pcg64::seed_from_u64(2);
        let at = cloud(&mut rng, 300);
        let t = random_transform(&mut rng);
        // A small rigid motion as a displacement field: R p + τ − p, scaled down.
        let small = RigidTransform {
            rotation: *Rotation3::from_scaled_axis(Vector3::new(1e-3, -2e-3, 5e-4)).matrix(),
            translation: t.translation * 1e-3,
            scale: 1.0,
        };
        let rigid: Vec<f32> = at
            .iter()
            .flat_map(|&p| {
                let q = small.apply(p);
                [q[0] - p[0], q[1] - p[1], q[2] - p[2]]
            })
            .collect();
        let left = remove_rigid_component(&rigid, &at, None, false).unwrap();
        let norm = |v: &[f32]| v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
        // First-order removal; the second-order rotation term is ~1e-6 of the field.
        assert!(norm(&left) < 1e-2 * norm(&rigid), "{} vs {}", norm(&left), norm(&rigid));
        // A field that only moves one vertex is mostly non-rigid.
        let mut bump = vec![0.0f32; 3 * at.len()];
        bump[3 * 17 + 2] = 1.0;
        let left = remove_rigid_component(&bump, &at, None, false).unwrap();
        assert!(norm(&left) > 0.95);
    }
}
