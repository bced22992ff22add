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

/// The phantom's spot model: expected count `slope · age + intercept` (at least 0) and
/// the spatial density of positions in UV space.
#[derive(Clone, Debug, PartialEq)]
pub struct SpotModelTruth {
    pub slope: f32,
    pub intercept: f32,
    /// Side of the density grid over [0, 1]² (row-major, row 0 at v = 0).
    pub density_size: u32,
    /// Probability of each grid cell; sums to 1.
    pub density: Vec<f32>,
}

impl SpotModelTruth {
    /// Expected spot count at `age`.
    pub fn expected_count(&self, age: f32) -> f32 {
        (self.slope * age + self.intercept).max(0.0)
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
    SpotModelTruth {
        slope: SPOT_COUNT_SLOPE,
        intercept: SPOT_COUNT_INTERCEPT,
        density_size: size,
        density: density.iter().map(|&d| (d / total) as f32).collect(),
    }
}

/// One pigment spot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spot {
    /// Centre in texture coordinates ([0, 1]², v = 0 at the top).
    pub uv: [f32; 2],
    pub radius_cm: f32,
    /// Fraction of the albedo the spot's centre loses (per channel scaled to a brown).
    pub strength: f32,
}

/// A subject's spots at `age`: count ~ Poisson(expected count), centres drawn from the
/// density (uniform within a cell), sizes around 1.5 mm radius.
pub fn sample_spots(truth: &SpotModelTruth, age: f32, rng: &mut impl Rng) -> Vec<Spot> {
    let lambda = truth.expected_count(age) as f64;
    let count = match Poisson::new(lambda) {
        Ok(p) if lambda > 0.0 => p.sample(rng) as usize,
        _ => 0,
    };
    let size = truth.density_size as usize;
    let mut cdf = Vec::with_capacity(truth.density.len());
    let mut acc = 0.0f64;
    for &d in &truth.density {
        acc += d.max(0.0) as f64;
        cdf.push(acc);
    }
    if count == 0 || acc <= 0.0 || size == 0 {
        return Vec::new();
    }
    (0..count)
        .map(|_| {
            let u = rng.random::<f64>() * acc;
            let cell = cdf.partition_point(|&c| c <= u).min(cdf.len() - 1);
            let (cx, cy) = (cell % size, cell / size);
            let uv = [(cx as f32 + rng.random::<f32>()) / size as f32, (cy as f32 + rng.random::<f32>()) / size as f32];
            let radius_cm = (0.15 + 0.05 * standard_normal(rng)).clamp(0.05, 0.35);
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
