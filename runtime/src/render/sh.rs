//! Real spherical harmonics, bands 0–2, and Lambertian shading under an SH light.
//!
//! Convention (Ramamoorthi & Hanrahan): light coefficients are the projection of the
//! incoming radiance onto the basis; the Lambertian shading factor is
//! `Σ_j (A_l / π) · L_j · Y_j(n)`, so a uniform white environment (L_0 = √(4π)) shades
//! every normal by exactly 1 and the rendered colour equals the albedo.

use serde::{Deserialize, Serialize};

/// Number of SH coefficients of three bands.
pub const SH_COEFFICIENTS: usize = 9;

/// `A_l / π` for each of the nine coefficients (bands 0, 1, 2: 1, 2/3, 1/4).
pub const LAMBERT_BAND_FACTORS: [f32; 9] = [1.0, 2.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0, 0.25, 0.25, 0.25, 0.25, 0.25];

/// The nine real SH basis functions at unit direction `n`, ordered
/// Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22.
#[inline]
pub fn sh_basis(n: [f32; 3]) -> [f32; 9] {
    let [x, y, z] = n;
    [
        0.282_094_8,
        0.488_602_5 * y,
        0.488_602_5 * z,
        0.488_602_5 * x,
        1.092_548_4 * x * y,
        1.092_548_4 * y * z,
        0.315_391_57 * (3.0 * z * z - 1.0),
        1.092_548_4 * x * z,
        0.546_274_2 * (x * x - y * y),
    ]
}

/// RGB spherical-harmonics light, in the frame of the normals it shades.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ShLight {
    pub coefficients: [[f32; 3]; 9],
}

impl ShLight {
    /// Uniform radiance `intensity` from every direction: shades every normal by `intensity`.
    pub fn ambient(intensity: [f32; 3]) -> Self {
        let mut coefficients = [[0.0; 3]; 9];
        let l0 = (4.0 * std::f32::consts::PI).sqrt();
        coefficients[0] = intensity.map(|v| v * l0);
        Self { coefficients }
    }

    /// A distant light of irradiance `intensity` arriving from unit direction `towards_light`.
    pub fn directional(towards_light: [f32; 3], intensity: [f32; 3]) -> Self {
        let y = sh_basis(super::normalize(towards_light));
        let mut coefficients = [[0.0; 3]; 9];
        for (c, &yj) in coefficients.iter_mut().zip(y.iter()) {
            *c = intensity.map(|v| v * yj);
        }
        Self { coefficients }
    }

    /// The sum of two lights.
    pub fn add(&self, other: &ShLight) -> ShLight {
        let mut coefficients = self.coefficients;
        for (c, o) in coefficients.iter_mut().zip(other.coefficients.iter()) {
            for k in 0..3 {
                c[k] += o[k];
            }
        }
        ShLight { coefficients }
    }

    /// Lambertian shading factor (multiply by albedo) for unit normal `n`.
    #[inline]
    pub fn shade(&self, n: [f32; 3]) -> [f32; 3] {
        let y = sh_basis(n);
        let mut out = [0.0f32; 3];
        for j in 0..9 {
            let w = LAMBERT_BAND_FACTORS[j] * y[j];
            for (o, c) in out.iter_mut().zip(self.coefficients[j]) {
                *o += w * c;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ambient_light_shades_every_normal_by_its_intensity() {
        let light = ShLight::ambient([0.5, 1.0, 2.0]);
        for n in [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]] {
            let s = light.shade(n);
            assert!((s[0] - 0.5).abs() < 1e-5 && (s[1] - 1.0).abs() < 1e-5 && (s[2] - 2.0).abs() < 1e-5);
        }
    }

    #[test]
    fn directional_light_approximates_clamped_cosine() {
        // Three bands approximate max(cos, 0) with an error below about 0.1 of the peak.
        let light = ShLight::directional([0.0, 0.0, 1.0], [1.0; 3]);
        for deg in [0.0f32, 30.0, 60.0, 90.0, 120.0, 180.0] {
            let a = deg.to_radians();
            let s = light.shade([a.sin(), 0.0, a.cos()])[0];
            let expected = a.cos().max(0.0) / std::f32::consts::PI;
            assert!((s - expected).abs() < 0.1 / std::f32::consts::PI, "{deg}: {s} vs {expected}");
        }
    }
}
