//! Instances of linear models and age moves in coefficient space (thesis eq 3.2–3.6).
//!
//! Coefficients are in units of standard deviations: `x = mean + Σ_i c_i · std_dev_i · U_i`.
//! These functions never panic on inconsistent lengths: the usable component count is
//! the smallest of `std_dev.len()`, `components.len() / dim` and the coefficient count;
//! missing coefficients count as zero and surplus ones are ignored.

use faceage_formats::model::{AgeDirection, LinearModel, Model};
use rayon::prelude::*;

/// Output entries per rayon task in [`instance`]; small models stay single-threaded.
const CHUNK: usize = 16 * 1024;

/// Number of components the model really holds.
fn component_count(model: &LinearModel) -> usize {
    let dim = model.dim as usize;
    if dim == 0 {
        return 0;
    }
    model.std_dev.len().min(model.components.len() / dim)
}

/// `mean + Σ c_i · std_dev_i · U_i` (eq 3.2). Fewer coefficients than components leaves
/// the rest at zero.
pub fn instance(model: &LinearModel, coefficients: &[f32]) -> Vec<f32> {
    let dim = model.dim as usize;
    let k = component_count(model).min(coefficients.len());
    let weights: Vec<(usize, f32)> =
        (0..k).map(|i| (i, coefficients[i] * model.std_dev[i])).filter(|&(_, w)| w != 0.0).collect();
    let mut out: Vec<f32> = model.mean.iter().copied().take(dim).collect();
    out.resize(dim, 0.0);
    let fill = |start: usize, chunk: &mut [f32]| {
        for &(i, w) in &weights {
            let row = &model.components[i * dim + start..i * dim + start + chunk.len()];
            for (o, &u) in chunk.iter_mut().zip(row) {
                *o += w * u;
            }
        }
    };
    if dim <= CHUNK {
        fill(0, &mut out);
    } else {
        out.par_chunks_mut(CHUNK).enumerate().for_each(|(n, chunk)| fill(n * CHUNK, chunk));
    }
    out
}

/// Least-squares coefficients of `x`: `c_i = U_i · (x − mean) / std_dev_i`, exact because
/// the components are orthonormal. Components with zero deviation get coefficient 0.
pub fn project(model: &LinearModel, x: &[f32]) -> Vec<f32> {
    let dim = (model.dim as usize).min(x.len()).min(model.mean.len());
    let full = model.dim as usize;
    let centred: Vec<f32> = x[..dim].iter().zip(&model.mean[..dim]).map(|(a, m)| a - m).collect();
    (0..component_count(model))
        .into_par_iter()
        .map(|i| {
            let row = &model.components[i * full..i * full + dim];
            let dot: f64 = row.iter().zip(&centred).map(|(&u, &d)| u as f64 * d as f64).sum();
            let s = model.std_dev[i];
            if s > 0.0 {
                (dot / s as f64) as f32
            } else {
                0.0
            }
        })
        .collect()
}

/// Splits a flat `x0 y0 z0 x1 …` vector into points (a trailing partial point is dropped).
pub fn positions(flat: &[f32]) -> Vec<[f32; 3]> {
    flat.chunks_exact(3).map(|p| [p[0], p[1], p[2]]).collect()
}

/// Vertex positions of the fitted face: shape instance plus, when the model has an
/// expression model, the expression deformation (its mean is zero but is added anyway).
/// An empty `expression` gives the neutral face.
pub fn fitted_positions(model: &Model, shape: &[f32], expression: &[f32]) -> Vec<[f32; 3]> {
    let mut flat = instance(&model.shape, shape);
    if let Some(e) = model.expression.as_ref().filter(|e| !expression.is_empty() && e.dim == model.shape.dim) {
        for (x, d) in flat.iter_mut().zip(instance(e, expression)) {
            *x += d;
        }
    }
    positions(&flat)
}

/// Predicted age `ω · c + intercept`.
pub fn predicted_age(direction: &AgeDirection, coefficients: &[f32]) -> f32 {
    let dot: f64 = direction.omega.iter().zip(coefficients).map(|(&w, &c)| w as f64 * c as f64).sum();
    (dot + direction.intercept as f64) as f32
}

/// The minimal-norm coefficient change that changes the predicted age by `years`:
/// `years · ω / ‖ω‖²` (the normalisation q of eq 3.5–3.6). Zero when ω is zero.
pub fn age_step(direction: &AgeDirection, years: f32) -> Vec<f32> {
    let norm2: f64 = direction.omega.iter().map(|&w| w as f64 * w as f64).sum();
    if norm2 <= 0.0 || !norm2.is_finite() {
        return vec![0.0; direction.omega.len()];
    }
    let scale = years as f64 / norm2;
    direction.omega.iter().map(|&w| (w as f64 * scale) as f32).collect()
}

/// `c + age_step(to − from)`; the result is as long as the longer of `c` and ω.
pub fn age_coefficients(direction: &AgeDirection, coefficients: &[f32], from_age: f32, to_age: f32) -> Vec<f32> {
    let step = age_step(direction, to_age - from_age);
    let mut out = coefficients.to_vec();
    if out.len() < step.len() {
        out.resize(step.len(), 0.0);
    }
    for (o, s) in out.iter_mut().zip(&step) {
        *o += s;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Orthonormal rows by Gram–Schmidt on deterministic pseudo-random vectors.
    fn model(dim: usize, k: usize) -> LinearModel {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let mut rows: Vec<Vec<f64>> = Vec::new();
        for _ in 0..k {
            let mut v: Vec<f64> = (0..dim).map(|_| next()).collect();
            for r in &rows {
                let d: f64 = v.iter().zip(r).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(r).for_each(|(a, b)| *a -= d * b);
            }
            let n = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            v.iter_mut().for_each(|a| *a /= n);
            rows.push(v);
        }
        LinearModel {
            dim: dim as u32,
            mean: (0..dim).map(|_| next() as f32).collect(),
            components: rows.iter().flatten().map(|&a| a as f32).collect(),
            std_dev: (0..k).map(|i| 2.0 / (i + 1) as f32).collect(),
        }
    }

    #[test]
    fn instance_and_project_round_trip() {
        // Large enough to take the parallel path.
        let m = model(3 * 12_000, 6);
        let c = [0.7, -1.3, 2.0, 0.0, -0.4, 1.1];
        let x = instance(&m, &c);
        assert_eq!(x.len(), m.dim as usize);
        let back = project(&m, &x);
        for (a, b) in c.iter().zip(&back) {
            assert!((a - b).abs() < 1e-3, "{a} vs {b}");
        }
        // Fewer coefficients: the rest are zero.
        let x2 = instance(&m, &c[..2]);
        let back2 = project(&m, &x2);
        assert!((back2[1] - c[1]).abs() < 1e-3 && back2[2].abs() < 1e-3 && back2[5].abs() < 1e-3);
        // The instance differs from the mean by exactly the weighted components.
        let dx: f64 = x2.iter().zip(&m.mean).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>().sqrt();
        let expected = ((c[0] * m.std_dev[0]).powi(2) + (c[1] * m.std_dev[1]).powi(2)).sqrt();
        assert!((dx as f32 - expected).abs() < 1e-3, "{dx} vs {expected}");
        assert_eq!(positions(&x).len(), 12_000);
        assert_eq!(positions(&x)[1], [x[3], x[4], x[5]]);
    }

    #[test]
    fn age_step_changes_prediction_by_exactly_the_years_along_omega() {
        let direction = AgeDirection {
            omega: vec![0.8, -2.5, 0.1, 3.0],
            intercept: 41.0,
            lambda: 1.0,
            loo_mae: 5.0,
            loo_curve: vec![],
        };
        let c = [0.3, -0.2, 1.5, 0.9];
        let before = predicted_age(&direction, &c);
        for years in [-20.0f32, 5.0, 37.5] {
            let step = age_step(&direction, years);
            // Parallel to ω: step × ‖ω‖² / years reproduces ω.
            let n2: f32 = direction.omega.iter().map(|w| w * w).sum();
            for (s, w) in step.iter().zip(&direction.omega) {
                assert!((s * n2 / years - w).abs() < 1e-4);
            }
            let aged = age_coefficients(&direction, &c, before, before + years);
            let after = predicted_age(&direction, &aged);
            assert!((after - before - years).abs() < 1e-3, "{years}: {before} → {after}");
        }
        let zero = AgeDirection { omega: vec![0.0; 3], ..direction };
        assert_eq!(age_step(&zero, 10.0), vec![0.0; 3]);
    }
}
