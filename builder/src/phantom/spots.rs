//! Pigment spots of the phantom subjects (thesis ch. 7–8): the spot count grows
//! linearly with age (eq. 8.1 slope, ~1.59 spots per year) and spot positions follow a
//! known spatial density in UV space, concentrated on the sun-exposed parts of the face.

use super::fields::standard_normal;
use super::texels::{norm, sub, Anatomy, TexelMap};
use rand::Rng;
use rand_distr::{Distribution, Poisson};

/// Spots per year of age (thesis eq. 8.1).
pub const SPOT_COUNT_SLOPE: f32 = 1.59;
/// Expected count at age 0. The thesis' 143.11 counts every detected blemish; the
/// phantom starts (nearly) clear so that young subjects have few spots: the expected
/// count is zero at ~6 years.
pub const SPOT_COUNT_INTERCEPT: f32 = -10.0;

/// Per-subject variation of the spot pattern (people differ in where they have spots):
/// a subject's position density is `base × exp(Σ_k z_k φ_k − ½ s² φ_k²)`, renormalised,
/// with `z_k ~ N(0, s²)` drawn from the subject's spot stream, `s` = [`SPOT_MODE_SD`],
/// and the smooth modes φ_k ∈ [−1, 1] of [`SPOT_MODES`] over the spot-bearing face.
pub const SPOT_MODE_SD: f32 = 0.6;
/// The modes, in this order: left/right balance (`tanh(x / s_x)`), upper/lower face
/// (forehead vs cheeks, `tanh(y / s_y)`), centre vs sides (nose vs lateral cheeks,
/// `1 − (x / s_x)²` clamped), with x, y relative to the spot-weighted centre of the face
/// and s_x, s_y its spot-weighted spread.
pub const SPOT_MODES: [&str; 3] = ["left_right", "upper_lower", "centre_sides"];

/// The phantom's spot model: expected count `slope · age + intercept` (at least 0) and
/// the spatial density of positions in UV space.
#[derive(Clone, Debug, PartialEq)]
pub struct SpotModelTruth {
    pub slope: f32,
    pub intercept: f32,
    /// Side of the density grid over [0, 1]² (row-major, row 0 at v = 0).
    pub density_size: u32,
    /// Population mean of the subjects' position densities per grid cell (sums to 1):
    /// the expectation over the mode amplitudes, by Gauss–Hermite quadrature.
    pub density: Vec<f32>,
    /// The density before the per-subject modes (sums to 1).
    pub base: Vec<f32>,
    /// [`SPOT_MODES`] on the grid cells (zero outside the head).
    pub modes: Vec<Vec<f32>>,
    /// Standard deviation of each mode amplitude z_k.
    pub mode_sd: f32,
}

impl SpotModelTruth {
    /// Expected spot count at `age`.
    pub fn expected_count(&self, age: f32) -> f32 {
        (self.slope * age + self.intercept).max(0.0)
    }

    /// The (unnormalised) position density of a subject with mode amplitudes `z`.
    pub fn subject_density(&self, z: &[f32]) -> Vec<f64> {
        let s2 = (self.mode_sd as f64).powi(2);
        (0..self.base.len())
            .map(|c| {
                let e: f64 = self
                    .modes
                    .iter()
                    .zip(z)
                    .map(|(m, &zk)| {
                        let phi = m[c] as f64;
                        zk as f64 * phi - 0.5 * s2 * phi * phi
                    })
                    .sum();
                self.base[c].max(0.0) as f64 * e.exp()
            })
            .collect()
    }

    /// Draws a subject's mode amplitudes.
    pub fn sample_modes(&self, rng: &mut impl Rng) -> Vec<f32> {
        self.modes.iter().map(|_| self.mode_sd * standard_normal(rng)).collect()
    }
}

/// Relative spot density per unit of head area at a texel: cheeks, forehead, temples
/// (the crow's-feet region) and nose; a little elsewhere on the face; none on the eyes,
/// lips and brows.
fn spot_weight(a: &Anatomy, i: usize) -> f32 {
    let exclude = (1.0 - a.eyes[i]) * (1.0 - a.lips[i]) * (1.0 - a.brows[i]);
    let attract = 0.15 * a.face[i] + 1.0 * a.cheeks[i] + 0.8 * a.forehead[i] + 0.7 * a.crows_feet[i] + 0.8 * a.nose[i];
    (a.skin[i] * exclude.max(0.0) * attract).max(0.0)
}

/// The spot model with its density sampled on a `density_size²` grid over UV space
/// (each texel weighted by its area on the head, so the density is per UV area).
pub fn spot_truth(map: &TexelMap, anatomy: &Anatomy, density_size: u32) -> SpotModelTruth {
    let size = density_size.max(1);
    let mut density = vec![0.0f64; (size * size) as usize];
    let (w, h) = (map.width as usize, map.height as usize);
    for &i in &map.covered {
        let i = i as usize;
        let (x, y) = (i % w, i / w);
        let cx = (x * size as usize / w).min(size as usize - 1);
        let cy = (y * size as usize / h).min(size as usize - 1);
        let area = (map.cm_per_texel[i] as f64).powi(2);
        density[cy * size as usize + cx] += spot_weight(anatomy, i) as f64 * area;
    }
    let mut total: f64 = density.iter().sum();
    if total <= 0.0 {
        // A head without the face regions: spread spots over the whole layout.
        for &i in &map.covered {
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            let cx = (x * size as usize / w).min(size as usize - 1);
            let cy = (y * size as usize / h).min(size as usize - 1);
            density[cy * size as usize + cx] += 1.0;
        }
        total = density.iter().sum();
    }
    let base: Vec<f32> = density.iter().map(|&d| (d / total) as f32).collect();
    let modes = spot_modes(map, anatomy, size);
    let mut truth = SpotModelTruth {
        slope: SPOT_COUNT_SLOPE,
        intercept: SPOT_COUNT_INTERCEPT,
        density_size: size,
        density: base.clone(),
        base,
        modes,
        mode_sd: SPOT_MODE_SD,
    };
    truth.density = population_mean(&truth);
    truth
}

/// [`SPOT_MODES`] per grid cell, from the spot-weighted mean head point of each cell.
fn spot_modes(map: &TexelMap, anatomy: &Anatomy, size: u32) -> Vec<Vec<f32>> {
    let s = size as usize;
    let (w, h) = (map.width as usize, map.height as usize);
    let mut sums = vec![[0.0f64; 3]; s * s];
    let (mut tw, mut mx, mut my, mut mxx, mut myy) = (0.0f64, 0.0, 0.0, 0.0, 0.0);
    for &i in &map.covered {
        let i = i as usize;
        let (x, y) = (i % w, i / w);
        let cell = (y * s / h).min(s - 1) * s + (x * s / w).min(s - 1);
        let p = map.position[i];
        // A little weight everywhere so that cells without spots still get a position.
        let wgt = (spot_weight(anatomy, i) as f64 + 1e-3) * (map.cm_per_texel[i] as f64).powi(2);
        sums[cell][0] += wgt * p[0] as f64;
        sums[cell][1] += wgt * p[1] as f64;
        sums[cell][2] += wgt;
        let sw = spot_weight(anatomy, i) as f64 * (map.cm_per_texel[i] as f64).powi(2);
        tw += sw;
        mx += sw * p[0] as f64;
        my += sw * p[1] as f64;
        mxx += sw * (p[0] as f64).powi(2);
        myy += sw * (p[1] as f64).powi(2);
    }
    if tw <= 0.0 {
        return vec![vec![0.0; s * s]; SPOT_MODES.len()];
    }
    let (mx, my) = (mx / tw, my / tw);
    let sx = (mxx / tw - mx * mx).max(1e-6).sqrt();
    let sy = (myy / tw - my * my).max(1e-6).sqrt();
    let mut modes = vec![vec![0.0f32; s * s]; SPOT_MODES.len()];
    for (c, sum) in sums.iter().enumerate() {
        if sum[2] <= 0.0 {
            continue;
        }
        let (u, v) = ((sum[0] / sum[2] - mx) / sx, (sum[1] / sum[2] - my) / sy);
        modes[0][c] = u.tanh() as f32;
        modes[1][c] = v.tanh() as f32;
        modes[2][c] = (1.0 - u * u).clamp(-1.0, 1.0) as f32;
    }
    modes
}

/// E_z[normalised subject density] by a 5-point Gauss–Hermite rule per mode.
fn population_mean(truth: &SpotModelTruth) -> Vec<f32> {
    const NODES: [f64; 5] = [-2.856970013872806, -1.355626179974266, 0.0, 1.355626179974266, 2.856970013872806];
    const WEIGHTS: [f64; 5] =
        [0.011257411327721, 0.222075922005613, 0.533333333333333, 0.222075922005613, 0.011257411327721];
    let k = truth.modes.len();
    let mut mean = vec![0.0f64; truth.base.len()];
    for point in 0..NODES.len().pow(k as u32) {
        let (mut rest, mut weight) = (point, 1.0f64);
        let mut z = Vec::with_capacity(k);
        for _ in 0..k {
            z.push(truth.mode_sd * NODES[rest % 5] as f32);
            weight *= WEIGHTS[rest % 5];
            rest /= 5;
        }
        let d = truth.subject_density(&z);
        let total: f64 = d.iter().sum();
        if total > 0.0 {
            for (m, v) in mean.iter_mut().zip(&d) {
                *m += weight * v / total;
            }
        }
    }
    let total: f64 = mean.iter().sum();
    mean.iter().map(|&m| (m / total.max(1e-300)) as f32).collect()
}

/// Smallest spot radius (cm). The mask is the half-strength disc (0.8 r ≥ 1.1 mm), so
/// every spot covers at least one texel in each direction at the 256² phantom textures
/// (≈ 1.07 mm per texel): smaller spots would be single texels whose merges cannot be
/// told apart by area.
pub const SPOT_MIN_RADIUS_CM: f32 = 0.14;

/// One pigment spot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spot {
    /// Centre in texture coordinates ([0, 1]², v = 0 at the top).
    pub uv: [f32; 2],
    pub radius_cm: f32,
    /// Fraction of the albedo the spot's centre loses (per channel scaled to a brown).
    pub strength: f32,
}

/// A subject's spots at `age`: mode amplitudes first (their density, see
/// [`SPOT_MODE_SD`]), then count ~ Poisson(expected count), centres drawn from the
/// subject's density (uniform within a cell), radii 1.7 ± 0.4 mm (at least [`SPOT_MIN_RADIUS_CM`]).
pub fn sample_spots(truth: &SpotModelTruth, age: f32, rng: &mut impl Rng) -> Vec<Spot> {
    let z = truth.sample_modes(rng);
    let lambda = truth.expected_count(age) as f64;
    let count = match Poisson::new(lambda) {
        Ok(p) if lambda > 0.0 => p.sample(rng) as usize,
        _ => 0,
    };
    let size = truth.density_size as usize;
    let mut cdf = Vec::with_capacity(truth.base.len());
    let mut acc = 0.0f64;
    for d in truth.subject_density(&z) {
        acc += d;
        cdf.push(acc);
    }
    if count == 0 || acc <= 0.0 || size == 0 || cdf.len() != size * size {
        return Vec::new();
    }
    (0..count)
        .map(|_| {
            let u = rng.random::<f64>() * acc;
            let cell = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
            let (cx, cy) = (cell % size, cell / size);
            let uv = [(cx as f32 + rng.random::<f32>()) / size as f32, (cy as f32 + rng.random::<f32>()) / size as f32];
            let radius_cm = (0.17 + 0.04 * standard_normal(rng)).clamp(SPOT_MIN_RADIUS_CM, 0.35);
            let strength = 0.15 + 0.3 * rng.random::<f32>();
            Spot { uv, radius_cm, strength }
        })
        .collect()
}

/// Per-channel share of a spot's darkening: blue darkens most, so spots look brown.
const SPOT_TINT: [f32; 3] = [0.6, 0.8, 0.95];

/// Darkens `albedo` with soft-edged brown discs (radius measured on the head) and
/// returns the 0/1 mask of texels within the half-strength edge of some spot.
pub fn paint_spots(map: &TexelMap, spots: &[Spot], albedo: &mut [[f32; 3]]) -> Vec<u8> {
    let mut mask = vec![0u8; map.len()];
    let (w, h) = (map.width as i64, map.height as i64);
    for s in spots {
        let tx = ((s.uv[0] * w as f32).floor() as i64).clamp(0, w - 1);
        let ty = ((s.uv[1] * h as f32).floor() as i64).clamp(0, h - 1);
        let c = map.nearest_covered[(ty * w + tx) as usize] as usize;
        if !map.is_covered(c) {
            continue;
        }
        let (cx, cy) = ((c as i64) % w, (c as i64) / w);
        let centre = map.position[c];
        let r = s.radius_cm.max(1e-4);
        // Generous texel box: the layout may stretch texels anisotropically.
        let reach = ((2.0 * r / map.cm_per_texel[c].max(1e-6)).ceil() as i64 + 1).min(512);
        for y in (cy - reach).max(0)..=(cy + reach).min(h - 1) {
            for x in (cx - reach).max(0)..=(cx + reach).min(w - 1) {
                let i = (y * w + x) as usize;
                if !map.is_covered(i) {
                    continue;
                }
                let d = norm(sub(map.position[i], centre)) / r;
                if d >= 1.0 {
                    continue;
                }
                // Flat core, soft rim from 0.6 r to r.
                let t = ((1.0 - d) / 0.4).clamp(0.0, 1.0);
                let profile = t * t * (3.0 - 2.0 * t);
                let a = &mut albedo[i];
                for k in 0..3 {
                    a[k] *= 1.0 - s.strength * SPOT_TINT[k] * profile;
                }
                if profile >= 0.5 {
                    mask[i] = 1;
                }
            }
        }
    }
    mask
}

#[cfg(test)]
mod tests {
    use super::super::skin::test_head::{both_maps, test_maps};
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    #[test]
    fn density_sums_to_one_and_avoids_eyes_lips_brows() {
        for (_, map, anatomy) in both_maps(256) {
            check_density(&map, &anatomy);
        }
    }

    fn check_density(map: &TexelMap, anatomy: &Anatomy) {
        // One cell per texel, so that every texel's own weight is visible.
        let n = map.width as usize;
        let t = spot_truth(map, anatomy, map.width);
        assert_eq!(t.density.len(), n * n);
        let sum: f32 = t.density.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4, "density sums to {sum}");
        let mean = 1.0 / (n * n) as f32;
        let (mut n_excl, mut n_cheek) = (0, 0);
        for i in 0..map.len() {
            if !map.is_covered(i) {
                assert_eq!(t.density[i], 0.0);
                continue;
            }
            if anatomy.eyes[i].max(anatomy.lips[i]).max(anatomy.brows[i]) > 0.999 {
                assert!(t.density[i] < 0.01 * mean, "texel {i} in an excluded region has {}", t.density[i]);
                n_excl += 1;
            }
            if anatomy.cheeks[i] > 0.99 {
                assert!(t.density[i] > mean, "cheek texel {i} has {} ≤ mean {mean}", t.density[i]);
                n_cheek += 1;
            }
        }
        assert!(n_excl > 0 && n_cheek > 0);
        // Coarser grids are block sums of the fine one.
        let coarse = spot_truth(map, anatomy, 16);
        let block = n / 16;
        let c = 5 * 16 + 9;
        let sum_fine: f32 =
            (0..block * block).map(|k| t.density[(5 * block + k / block) * n + 9 * block + k % block]).sum();
        assert!((coarse.density[c] - sum_fine).abs() < 1e-5);
    }

    #[test]
    fn mean_count_matches_the_linear_model() {
        let (map, anatomy) = test_maps(128);
        let t = spot_truth(&map, &anatomy, 16);
        let mut rng = Pcg64::seed_from_u64(42);
        let n = 2000;
        let total: usize = (0..n).map(|_| sample_spots(&t, 60.0, &mut rng).len()).sum();
        let mean = total as f64 / n as f64;
        let want = (SPOT_COUNT_SLOPE * 60.0 + SPOT_COUNT_INTERCEPT) as f64;
        let se = (want / n as f64).sqrt();
        assert!((mean - want).abs() < 3.0 * se, "mean {mean}, want {want} ± {se}");
        assert!(sample_spots(&t, 2.0, &mut rng).is_empty());
    }

    #[test]
    fn positions_follow_the_density() {
        let (map, anatomy) = test_maps(128);
        let t = spot_truth(&map, &anatomy, 16);
        let mut rng = Pcg64::seed_from_u64(3);
        let mut hist = vec![0.0f64; 16 * 16];
        for _ in 0..300 {
            for s in sample_spots(&t, 70.0, &mut rng) {
                let (x, y) = ((s.uv[0] * 16.0) as usize, (s.uv[1] * 16.0) as usize);
                hist[y.min(15) * 16 + x.min(15)] += 1.0;
            }
        }
        let d: Vec<f64> = t.density.iter().map(|&v| v as f64).collect();
        let r = correlation(&hist, &d);
        assert!(r > 0.9, "histogram–density correlation {r}");
    }

    #[test]
    fn subjects_differ_along_the_modes() {
        let (map, anatomy) = test_maps(128);
        let t = spot_truth(&map, &anatomy, 16);
        assert_eq!(t.modes.len(), SPOT_MODES.len());
        // Per subject: its amplitude z_k (redrawn from the same stream) against the mean
        // φ_k over its spots' cells; a fixed-density control has no such spread.
        let mut fixed = t.clone();
        fixed.mode_sd = 0.0;
        for (k, mode) in t.modes.iter().enumerate() {
            let (mut zs, mut means, mut control) = (vec![], vec![], vec![]);
            for subject in 0..200u64 {
                let mean_phi = |truth: &SpotModelTruth| {
                    let spots = sample_spots(truth, 70.0, &mut Pcg64::seed_from_u64(subject));
                    let cell =
                        |s: &Spot| ((s.uv[1] * 16.0) as usize).min(15) * 16 + ((s.uv[0] * 16.0) as usize).min(15);
                    spots.iter().map(|s| mode[cell(s)] as f64).sum::<f64>() / spots.len().max(1) as f64
                };
                zs.push(t.sample_modes(&mut Pcg64::seed_from_u64(subject))[k] as f64);
                means.push(mean_phi(&t));
                control.push(mean_phi(&fixed));
            }
            let r = correlation(&zs, &means);
            let sd = |v: &[f64]| {
                let m = v.iter().sum::<f64>() / v.len() as f64;
                (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
            };
            let (sd_modes, sd_fixed) = (sd(&means), sd(&control));
            assert!(r > 0.6, "mode {}: amplitude–pattern correlation {r}", SPOT_MODES[k]);
            assert!(sd_modes > 1.5 * sd_fixed, "mode {}: spread {sd_modes} vs fixed {sd_fixed}", SPOT_MODES[k]);
        }
    }

    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in a.iter().zip(b) {
            sab += (x - ma) * (y - mb);
            saa += (x - ma).powi(2);
            sbb += (y - mb).powi(2);
        }
        sab / (saa * sbb).sqrt()
    }

    #[test]
    fn spots_darken_discs_of_their_radius() {
        let (map, _) = test_maps(512);
        // A spot on the cheek of the test head: uv of (x, y) = (5, -1.2) cm.
        let uv = [(5.0 + 8.0) / 16.0, (9.0 + 1.2) / 20.0];
        let spot = Spot { uv, radius_cm: 0.3, strength: 0.4 };
        let mut albedo = vec![[0.5f32; 3]; map.len()];
        let mask = paint_spots(&map, &[spot], &mut albedo);
        let area: f32 =
            mask.iter().enumerate().filter(|(_, &m)| m == 1).map(|(i, _)| map.cm_per_texel[i].powi(2)).sum();
        // Half-strength edge at d = 0.8 r.
        let want = std::f32::consts::PI * (0.8f32 * 0.3).powi(2);
        assert!((area - want).abs() < 0.15 * want, "spot area {area} cm², want {want}");
        let darkest = albedo.iter().fold([1.0f32; 3], |m, c| [m[0].min(c[0]), m[1].min(c[1]), m[2].min(c[2])]);
        assert!(darkest[2] < darkest[1] && darkest[1] < darkest[0], "not brown: {darkest:?}");
        assert!((darkest[2] - 0.5 * (1.0 - 0.4 * SPOT_TINT[2])).abs() < 1e-3);
    }

    #[test]
    fn deterministic() {
        let (map, anatomy) = test_maps(128);
        let t = spot_truth(&map, &anatomy, 16);
        let a = sample_spots(&t, 50.0, &mut Pcg64::seed_from_u64(9));
        let b = sample_spots(&t, 50.0, &mut Pcg64::seed_from_u64(9));
        assert_eq!(a, b);
        let mut x = vec![[0.5f32; 3]; map.len()];
        let mut y = x.clone();
        assert_eq!(paint_spots(&map, &a, &mut x), paint_spots(&map, &b, &mut y));
        assert_eq!(x, y);
    }

    #[test]
    #[ignore = "timing; run with --ignored --nocapture"]
    fn timing_one_subject_1024() {
        use super::super::skin::{age_colour_per_year, paint_albedo, random_skin_tone};
        use super::super::wrinkles::{paint_wrinkles, wrinkle_schedule};
        let (map, anatomy) = test_maps(1024);
        let age = age_colour_per_year(&map, &anatomy);
        let truth = spot_truth(&map, &anatomy, 64);
        let schedule = wrinkle_schedule();
        let mut rng = Pcg64::seed_from_u64(1);
        let tone = random_skin_tone(&mut rng, 5);
        let start = std::time::Instant::now();
        let mut albedo = paint_albedo(&map, &anatomy, &tone, &age, 30.0);
        let t_albedo = start.elapsed();
        let wm = paint_wrinkles(&map, &anatomy, &schedule, 75.0, 8, &mut albedo);
        let t_wrinkles = start.elapsed();
        let spots = sample_spots(&truth, 75.0, &mut rng);
        let sm = paint_spots(&map, &spots, &mut albedo);
        let t_all = start.elapsed();
        eprintln!(
            "1024² ({} covered texels): albedo {:.3} s, +wrinkles {:.3} s, +{} spots {:.3} s; masks {} / {}",
            map.covered.len(),
            t_albedo.as_secs_f64(),
            t_wrinkles.as_secs_f64(),
            spots.len(),
            t_all.as_secs_f64(),
            wm.iter().map(|&m| m as usize).sum::<usize>(),
            sm.iter().map(|&m| m as usize).sum::<usize>()
        );
    }
}
