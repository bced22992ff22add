//! Lambertian spherical-harmonics light estimation (3 bands) and shading images.
//!
//! Uses the [`ShLight`] convention: shading = `Σ_j (A_l/π) · L_j · Y_j(n)`
//! ([`crate::render::LAMBERT_BAND_FACTORS`]), so an estimated light can be passed straight to
//! [`ShLight::shade`].

use crate::error::AgeError;
use crate::prt::{estimate_light_prt, local_transfer};
use crate::render::ShLight;
use rayon::prelude::*;

/// Estimates the RGB light from `(normal, albedo, observed)` samples by per-channel least
/// squares of `observed ≈ albedo · Σ_j L_j · A_j · Y_j(n)`.
///
/// `ridge` is relative: `ridge · trace/9` is added to the diagonal of the normal equations
/// (divided by the sample count), so its effect depends on neither the number of samples
/// nor the albedo scale. It pulls
/// coefficients of bands the normals do not excite (e.g. a narrow cone of normals) towards
/// zero. Normals are normalised; zero or non-finite samples are an error.
pub fn estimate_light(samples: &[([f32; 3], [f32; 3], [f32; 3])], ridge: f32) -> Result<ShLight, AgeError> {
    if samples.is_empty() {
        return Err(AgeError::Invalid("light estimation needs at least one sample".into()));
    }
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(AgeError::Invalid(format!("light estimation ridge must be finite and ≥ 0, got {ridge}")));
    }
    for (i, (n, a, o)) in samples.iter().enumerate() {
        let len2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2];
        let finite = n.iter().chain(a).chain(o).all(|v| v.is_finite());
        if !finite || len2 <= 0.0 {
            return Err(AgeError::Invalid(format!(
                "light sample {i} has a zero or non-finite normal, albedo or colour"
            )));
        }
    }

    // An unshadowed vertex's transfer is A_j · Y_j(n): the same least squares as the
    // shadow-aware estimate of eq 4.8–4.9.
    let transfer_samples: Vec<_> = samples
        .par_iter()
        .map(|(n, albedo, observed)| {
            let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
            let unit = [n[0] / len, n[1] / len, n[2] / len];
            (local_transfer(&[unit])[0], *albedo, *observed)
        })
        .collect();
    estimate_light_prt(&transfer_samples, ridge)
}

/// The shading factor (multiply by albedo) of each normal under `light`.
pub fn render_shading(light: &ShLight, normals: &[[f32; 3]]) -> Vec<[f32; 3]> {
    normals.par_iter().map(|&n| light.shade(n)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Rng(u64);
    impl Rng {
        fn uniform(&mut self) -> f32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) as f32
        }
    }

    #[test]
    fn recovers_a_known_light_from_hemisphere_samples() {
        let truth = ShLight::ambient([0.4, 0.35, 0.3])
            .add(&ShLight::directional([0.3, 0.5, 0.8], [2.0, 1.8, 1.5]))
            .add(&ShLight::directional([-0.7, -0.1, 0.4], [0.3, 0.6, 0.9]));
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        let samples: Vec<_> = (0..5000)
            .map(|_| {
                // Uniform over the hemisphere facing +z (the camera side of a face).
                let z = rng.uniform();
                let phi = rng.uniform() * std::f32::consts::TAU;
                let r = (1.0 - z * z).sqrt();
                let n = [r * phi.cos(), r * phi.sin(), z];
                let albedo = [0.2 + 0.7 * rng.uniform(), 0.2 + 0.6 * rng.uniform(), 0.1 + 0.5 * rng.uniform()];
                let s = truth.shade(n);
                (n, albedo, [albedo[0] * s[0], albedo[1] * s[1], albedo[2] * s[2]])
            })
            .collect();
        let light = estimate_light(&samples, 1e-6).unwrap();
        for j in 0..9 {
            for k in 0..3 {
                let (e, t) = (light.coefficients[j][k], truth.coefficients[j][k]);
                assert!((e - t).abs() < 1e-3, "L[{j}][{k}] = {e}, truth {t}");
            }
        }
        let normals: Vec<_> = samples.iter().map(|s| s.0).collect();
        let shading = render_shading(&light, &normals);
        for (s, n) in shading.iter().zip(&normals) {
            let t = truth.shade(*n);
            assert!((0..3).all(|k| (s[k] - t[k]).abs() < 1e-3));
        }
    }

    #[test]
    fn rejects_bad_input() {
        assert!(estimate_light(&[], 0.1).is_err());
        assert!(estimate_light(&[([0.0; 3], [1.0; 3], [1.0; 3])], 0.1).is_err());
        assert!(estimate_light(&[([0.0, 0.0, 1.0], [f32::NAN; 3], [1.0; 3])], 0.1).is_err());
        // One normal cannot determine nine coefficients without a ridge.
        assert!(estimate_light(&[([0.0, 0.0, 1.0], [1.0; 3], [1.0; 3]); 10], 0.0).is_err());
        assert!(estimate_light(&[([0.0, 0.0, 1.0], [1.0; 3], [1.0; 3]); 10], 0.01).is_ok());
    }
}
