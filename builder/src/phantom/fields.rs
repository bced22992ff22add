//! Seeded randomness for the phantom: per-purpose random streams, hash noise and
//! smooth random fields over 3D positions.
//!
//! Every random step of the phantom draws from a stream named by `(seed, index,
//! purpose)`, so that a subject's appearance depends only on the seed and its index,
//! never on which thread generated it or in which order.

use rand::Rng;
use rand::SeedableRng;
use rand_pcg::Pcg64;

/// Purposes of the random streams (the third part of a stream's name).
pub mod purpose {
    pub const SUBJECT: u64 = 1;
    pub const SHAPE_NOISE: u64 = 2;
    pub const OCCLUSION: u64 = 3;
    pub const SKIN_DETAIL: u64 = 4;
    pub const WRINKLES: u64 = 5;
    pub const SPOTS: u64 = 6;
    pub const IDENTITY_MODES: u64 = 7;
    pub const TEXTURE_MODES: u64 = 8;
    pub const ANATOMY: u64 = 9;
    pub const BACKGROUND: u64 = 10;
}

/// SplitMix64's finaliser: a strong 64-bit mixing function.
#[inline]
pub fn mix64(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// One 64-bit key from a seed and two further parts.
#[inline]
pub fn key(seed: u64, index: u64, purpose: u64) -> u64 {
    mix64(mix64(mix64(seed) ^ index) ^ purpose.wrapping_mul(0xD6E8_FEB8_6659_FD93))
}

/// The random stream `(seed, index, purpose)`.
pub fn stream(seed: u64, index: u64, purpose: u64) -> Pcg64 {
    Pcg64::seed_from_u64(key(seed, index, purpose))
}

/// A uniform value in [0, 1) from a key and three lattice coordinates.
#[inline]
pub fn hash_unit(key: u64, a: i64, b: i64, c: i64) -> f32 {
    let h = mix64(
        key ^ (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (c as u64).wrapping_mul(0x1656_67B1_9E37_79F9),
    );
    (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Value noise in [-1, 1] on a cubic lattice of spacing `cell` (smoothstep interpolation).
pub fn value_noise3(key: u64, p: [f32; 3], cell: f32) -> f32 {
    let q = [p[0] / cell, p[1] / cell, p[2] / cell];
    let base = q.map(|v| v.floor());
    let f = [q[0] - base[0], q[1] - base[1], q[2] - base[2]];
    let s = f.map(|t| t * t * (3.0 - 2.0 * t));
    let (x0, y0, z0) = (base[0] as i64, base[1] as i64, base[2] as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = if dx == 1 { s[0] } else { 1.0 - s[0] }
                    * if dy == 1 { s[1] } else { 1.0 - s[1] }
                    * if dz == 1 { s[2] } else { 1.0 - s[2] };
                acc += w * hash_unit(key, x0 + dx, y0 + dy, z0 + dz);
            }
        }
    }
    acc * 2.0 - 1.0
}

/// Fractal sum of `octaves` value-noise layers, halving the cell and the amplitude
/// each time; roughly in [-1, 1].
pub fn fbm3(key: u64, p: [f32; 3], cell: f32, octaves: u32) -> f32 {
    let (mut sum, mut norm, mut amp, mut c) = (0.0, 0.0, 1.0, cell);
    for o in 0..octaves {
        sum += amp * value_noise3(mix64(key ^ o as u64), p, c);
        norm += amp;
        amp *= 0.5;
        c *= 0.5;
    }
    sum / norm
}

/// A smooth random scalar field over 3D space: a sum of random plane waves (random
/// Fourier features) whose wavelengths scatter around `wavelength`. Its values have
/// zero mean and unit variance over space.
#[derive(Clone, Debug)]
pub struct SmoothField {
    waves: Vec<([f32; 3], f32)>,
    amplitude: f32,
}

impl SmoothField {
    pub fn random(rng: &mut impl Rng, wavelength: f32, waves: usize) -> Self {
        let waves: Vec<([f32; 3], f32)> = (0..waves.max(1))
            .map(|_| {
                let dir = random_unit_vector(rng);
                let lambda = wavelength * (0.7 + 0.6 * rng.random::<f32>());
                let k = std::f32::consts::TAU / lambda;
                let phase = rng.random::<f32>() * std::f32::consts::TAU;
                (dir.map(|d| d * k), phase)
            })
            .collect();
        let amplitude = (2.0 / waves.len() as f32).sqrt();
        Self { waves, amplitude }
    }

    #[inline]
    pub fn eval(&self, p: [f32; 3]) -> f32 {
        let s: f32 = self.waves.iter().map(|(k, phase)| (k[0] * p[0] + k[1] * p[1] + k[2] * p[2] + phase).cos()).sum();
        s * self.amplitude
    }
}

/// A direction uniformly distributed on the unit sphere.
pub fn random_unit_vector(rng: &mut impl Rng) -> [f32; 3] {
    let z = rng.random::<f32>() * 2.0 - 1.0;
    let phi = rng.random::<f32>() * std::f32::consts::TAU;
    let r = (1.0 - z * z).max(0.0).sqrt();
    [r * phi.cos(), r * phi.sin(), z]
}

/// A standard normal sample (Box–Muller; one value per call keeps streams simple).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    let u1 = rng.random::<f64>().max(1e-300);
    let u2 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}
