//! Identity: how phantom faces differ from one another apart from age. Each mode is a
//! displacement of every vertex (cm for coefficient 1.0; subjects draw coefficients
//! from N(0, 1)) mixing a smooth random field over the head, global width / height /
//! depth scalings and feature-specific changes (eye spacing, nose length, width and
//! projection, lip fullness, mouth width, chin, jaw, brows, cheekbones).
//!
//! The modes are made orthogonal to the age direction (so that identity cannot explain
//! age) and to the six rigid motions, which Procrustes alignment removes from every
//! scan: a rigid component in a mode would be silently moved into another mode.

use super::fields::{purpose, standard_normal, stream, SmoothField};
use super::head::{bump, ReferenceHead};
use faceage::render::vertex_normals;

/// Identity deformation modes, each `3 × vertex_count` long (x0 y0 z0 x1 …).
#[derive(Clone, Debug, PartialEq)]
pub struct IdentityModes {
    pub modes: Vec<Vec<f32>>,
}

/// RMS vertex displacement (cm) of mode `k` at coefficient 1: the spectrum decays so
/// that the summed variation over many modes stays near 1 cm.
fn mode_rms(k: usize) -> f64 {
    0.28 / (1.0 + k as f64 / 3.0)
}

/// `count` identity modes for `head`, deterministic per `seed`, orthogonal (in the
/// plain vertex-space inner product) to every vector of `orthogonal_to` (each must be
/// `3 × vertex_count` long; others are ignored) and to the rigid motions.
pub fn identity_modes(head: &ReferenceHead, count: usize, seed: u64, orthogonal_to: &[&[f32]]) -> IdentityModes {
    let p = &head.positions;
    let n = p.len();
    let features = feature_fields(head);
    let mut constraints = rigid_motions(p);
    constraints
        .extend(orthogonal_to.iter().filter(|v| v.len() == 3 * n).map(|v| v.iter().map(|&x| x as f64).collect()));
    let basis = orthonormalise(constraints);

    let modes = (0..count)
        .map(|k| {
            let mut rng = stream(seed, k as u64, purpose::IDENTITY_MODES);
            let mut mode = vec![0.0f64; 3 * n];
            // Smooth random field over the whole head: broad and finer wavelengths.
            for (wavelength, amplitude) in [(15.0f32, 0.8f64), (7.0, 0.15)] {
                let fields: Vec<SmoothField> = (0..3).map(|_| SmoothField::random(&mut rng, wavelength, 24)).collect();
                for (v, q) in p.iter().enumerate() {
                    for c in 0..3 {
                        mode[3 * v + c] += amplitude * 0.25 * fields[c].eval(*q) as f64;
                    }
                }
            }
            // Feature changes, each with its own normal weight.
            for f in &features {
                let c = 1.5 * standard_normal(&mut rng) as f64;
                for (m, &x) in mode.iter_mut().zip(f) {
                    *m += c * x as f64;
                }
            }
            project_out(&mut mode, &basis);
            let rms = (mode.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
            let scale = if rms > 0.0 { mode_rms(k) / rms } else { 0.0 };
            mode.iter().map(|&x| (x * scale) as f32).collect()
        })
        .collect();
    IdentityModes { modes }
}

/// The six rigid motions in vertex space: three translations and three infinitesimal
/// rotations about the head's centroid.
pub(crate) fn rigid_motions(p: &[[f32; 3]]) -> Vec<Vec<f64>> {
    let n = p.len();
    let mut c = [0.0f64; 3];
    for q in p {
        for k in 0..3 {
            c[k] += q[k] as f64 / n as f64;
        }
    }
    let mut out = Vec::with_capacity(6);
    for axis in 0..3 {
        let mut t = vec![0.0f64; 3 * n];
        for v in 0..n {
            t[3 * v + axis] = 1.0;
        }
        out.push(t);
    }
    for axis in 0..3 {
        let mut r = vec![0.0f64; 3 * n];
        for (v, q) in p.iter().enumerate() {
            let d = [q[0] as f64 - c[0], q[1] as f64 - c[1], q[2] as f64 - c[2]];
            let mut w = [0.0f64; 3];
            w[axis] = 1.0;
            // w × d
            r[3 * v] = w[1] * d[2] - w[2] * d[1];
            r[3 * v + 1] = w[2] * d[0] - w[0] * d[2];
            r[3 * v + 2] = w[0] * d[1] - w[1] * d[0];
        }
        out.push(r);
    }
    out
}

/// Gram–Schmidt (twice, for accuracy) of `vectors`; drops near-dependent ones.
pub(crate) fn orthonormalise(vectors: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(vectors.len());
    for mut v in vectors {
        let before = dot(&v, &v).sqrt();
        project_out(&mut v, &basis);
        let len = dot(&v, &v).sqrt();
        if len > 1e-9 * before.max(1e-300) && len > 0.0 {
            v.iter_mut().for_each(|x| *x /= len);
            basis.push(v);
        }
    }
    basis
}

/// Removes from `v` its components along the orthonormal `basis` (two passes).
pub(crate) fn project_out(v: &mut [f64], basis: &[Vec<f64>]) {
    for _ in 0..2 {
        for b in basis {
            let d = dot(v, b);
            v.iter_mut().zip(b).for_each(|(x, y)| *x -= d * y);
        }
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Feature-specific displacement fields (cm, for a typical one-sigma change).
fn feature_fields(head: &ReferenceHead) -> Vec<Vec<f32>> {
    let p = &head.positions;
    let normals = vertex_normals(p, &head.mesh.triangles);
    // Facial features live on the front; their fields fade out towards the sides.
    let front: Vec<f32> = normals.iter().map(|n| ((n[2] - 0.1) / 0.5).clamp(0.0, 1.0)).collect();
    type Field = fn([f32; 3]) -> [f32; 3];
    let fields: [Field; 13] = [
        // Global width, height and depth.
        |q| [0.05 * q[0], 0.0, 0.0],
        |q| [0.0, 0.035 * q[1], 0.0],
        |q| [0.0, 0.0, 0.04 * q[2]],
        // Eye spacing.
        |q| [q[0].signum() * 0.25 * bump(q[0].abs(), q[1], 3.15, 0.0, 1.8, 1.4), 0.0, 0.0],
        // Nose length (the tip and the nose's base move down).
        |q| [0.0, -0.3 * bump(q[0], q[1], 0.0, -4.2, 1.6, 1.2), 0.0],
        // Nose projection.
        |q| [0.0, 0.0, 0.25 * bump(q[0], q[1], 0.0, -3.0, 1.0, 1.8)],
        // Nose width at the wings.
        |q| [0.12 * q[0] * bump(q[0], q[1], 0.0, -4.3, 2.0, 0.8), 0.0, 0.0],
        // Lip fullness.
        |q| [0.0, 0.0, 0.15 * bump(q[0], q[1], 0.0, -7.0, 2.2, 0.8)],
        // Mouth width.
        |q| [0.08 * q[0] * bump(q[0], q[1], 0.0, -7.0, 3.0, 1.0), 0.0, 0.0],
        // Chin projection and height.
        |q| [0.0, 0.0, 0.35 * bump(q[0], q[1], 0.0, -9.8, 2.0, 1.3)],
        |q| [0.0, -0.3 * bump(q[0], q[1], 0.0, -10.0, 2.5, 1.5), 0.0],
        // Jaw width.
        |q| [q[0].signum() * 0.4 * bump(q[0].abs(), q[1], 5.5, -7.5, 1.8, 2.0), 0.0, 0.0],
        // Brow ridge and cheekbone prominence.
        |q| {
            [
                0.0,
                0.0,
                0.2 * bump(q[0].abs(), q[1], 2.6, 1.7, 2.4, 0.7) + 0.2 * bump(q[0].abs(), q[1], 4.4, -1.6, 1.4, 1.0),
            ]
        },
    ];
    fields
        .iter()
        .enumerate()
        .map(|(k, f)| {
            let mut out = vec![0.0f32; 3 * p.len()];
            for (v, q) in p.iter().enumerate() {
                // Global scalings act on the whole head; the rest on the front only.
                let w = if k < 3 { 1.0 } else { front[v] };
                let d = f(*q);
                for c in 0..3 {
                    out[3 * v + c] = w * d[c];
                }
            }
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::phantom::head::reference_head;

    fn cos(a: &[f32], b: &[f64]) -> f64 {
        let a: Vec<f64> = a.iter().map(|&x| x as f64).collect();
        dot(&a, b) / (dot(&a, &a).sqrt() * dot(b, b).sqrt())
    }

    #[test]
    fn modes_are_orthogonal_to_rigid_motions_and_the_given_direction() {
        let head = reference_head();
        let n = head.positions.len();
        // A stand-in age direction: a smooth, partly rigid field.
        let age: Vec<f32> =
            (0..3 * n).map(|i| ((i / 3) as f32 * 0.001).sin() + if i % 3 == 1 { 0.5 } else { 0.0 }).collect();
        let modes = identity_modes(&head, 6, 7, &[&age]);
        assert_eq!(modes.modes.len(), 6);
        let mut against = rigid_motions(&head.positions);
        against.push(age.iter().map(|&x| x as f64).collect());
        for m in &modes.modes {
            assert_eq!(m.len(), 3 * n);
            for a in &against {
                let c = cos(m, a);
                assert!(c.abs() < 1e-4, "|cos| = {c}");
            }
        }
    }

    #[test]
    fn modes_have_realistic_magnitudes() {
        let head = reference_head();
        let modes = identity_modes(&head, 10, 3, &[]);
        for (k, m) in modes.modes.iter().enumerate() {
            let max = m.chunks(3).map(|d| (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()).fold(0.0f32, f32::max);
            assert!((0.1..3.0).contains(&max), "mode {k} moves a vertex by up to {max} cm");
        }
        let first = &modes.modes[0];
        let rms = (first.iter().map(|x| x * x).sum::<f32>() / head.positions.len() as f32).sqrt();
        assert!((rms - mode_rms(0) as f32).abs() < 1e-3, "rms {rms}");
    }

    #[test]
    fn modes_are_deterministic_per_seed() {
        let head = reference_head();
        let a = identity_modes(&head, 3, 11, &[]);
        let b = identity_modes(&head, 3, 11, &[]);
        let c = identity_modes(&head, 3, 12, &[]);
        let bits = |m: &IdentityModes| m.modes.iter().flatten().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
    }
}
