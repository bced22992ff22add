//! Robust per-texel statistics of photo textures: which texels of a photo show something
//! the other photos do not (a moustache, the frames of glasses), and the age trend of each
//! texel's colour as the median (L1) regression line, weighted by how well each photo
//! shows the texel.
//!
//! Why not the ridge direction alone: a direction fitted to the mean moves every texel
//! by the mean change, and in a photo collection the mean change carries what is merely
//! more common among older photos. On FG-NET (164 adult training photos) the texture age
//! direction grew a moustache and the frames of glasses (`faceage-build figures`,
//! `texture_age.png`) — worn by a minority at every age, but a growing one — and the
//! runtime painted them onto every aged face, women included. A median line follows the
//! majority of the photos at each age, so a feature that a minority shows does not move
//! it; skin tone, redness and the greying of brows, shared by most older faces, do.
//!
//! The trend is then expressed in the texture PCA (least squares in its orthonormal
//! basis), so the runtime ages along it exactly like along a ridge direction.

use faceage::details::skin::{colour_features, robust_centre_spread};
use faceage_formats::model::{AgeDirection, LinearModel};
use rayon::prelude::*;

use crate::BuildError;

/// Reweighting rounds of the L1 fit (iteratively reweighted least squares).
const IRLS_ROUNDS: usize = 12;
/// Residuals below this (linear albedo, or σ for shape coefficients) are not down-weighted
/// further: it keeps the reweighting finite and treats differences below noise as equal.
const RESIDUAL_FLOOR: f64 = 0.01;
/// A texel needs this much photo weight in total (in fully seen photos) for a trend.
const MIN_SUPPORT: f64 = 8.0;

/// One photo's texture (`3 × texels`, linear RGB) with per-texel confidence in [0, 1].
pub struct TexelSample<'a> {
    pub texture: &'a [f32],
    pub confidence: &'a [f32],
    pub age: f64,
}

/// Per texel and channel, the slope (albedo per year) of the confidence-weighted median
/// regression of colour on age; 0 where fewer than `MIN_SUPPORT` photos' worth of
/// weight sees the texel.
///
/// With `subjects` (a subject index per photo) the regression is within subjects: each
/// photo's age and colour are taken relative to its subject's (see
/// `within_subject_points`), so only how each person changes over the years counts, not
/// who the older photos show. Across photos, the older FG-NET photos show more men with
/// a moustache or stubble, and the trend darkens every aged upper lip; a woman's own photos
/// do not.
pub fn median_slopes(
    samples: &[TexelSample],
    texels: usize,
    subjects: Option<&[usize]>,
) -> Result<Vec<f32>, BuildError> {
    if let Some(bad) = samples.iter().position(|s| s.texture.len() != 3 * texels || s.confidence.len() != texels) {
        return Err(BuildError::Invalid(format!(
            "texel trend: photo {bad} has {} colour values and {} confidences for {texels} texels",
            samples[bad].texture.len(),
            samples[bad].confidence.len()
        )));
    }
    if subjects.is_some_and(|s| s.len() != samples.len()) {
        return Err(BuildError::Invalid(format!(
            "texel trend: {} subject indices for {} photos",
            subjects.map_or(0, <[usize]>::len),
            samples.len()
        )));
    }
    let mut slopes = vec![0.0f32; 3 * texels];
    slopes.par_chunks_mut(3).enumerate().for_each(|(t, out)| {
        for (k, o) in out.iter_mut().enumerate() {
            let points: Vec<(f64, f64, f64)> = samples
                .iter()
                .map(|s| (s.age, s.texture[3 * t + k] as f64, s.confidence[t].clamp(0.0, 1.0) as f64))
                .collect();
            let points = match subjects {
                Some(subjects) => within_subject_points(&points, subjects),
                None => points,
            };
            let points: Vec<(f64, f64, f64)> = points.into_iter().filter(|p| p.2 > 0.0).collect();
            if points.iter().map(|p| p.2).sum::<f64>() < MIN_SUPPORT {
                return;
            }
            *o = median_line(&points).map_or(0.0, |(_, slope)| slope as f32);
        }
    });
    Ok(slopes)
}

/// `(x, y, weight)` points relative to their subject (`subjects[i]` of point i): the
/// subject's weighted mean x and y are subtracted, and each weight `c` becomes
/// `c·(1 − c/S)` with `S` the subject's total weight: the share of the point the subject's
/// other points can compare with. A subject seen once adds nothing; two fully seen photos
/// add ½ each.
fn within_subject_points(points: &[(f64, f64, f64)], subjects: &[usize]) -> Vec<(f64, f64, f64)> {
    let count = subjects.iter().max().map_or(0, |m| m + 1);
    let mut sums = vec![(0.0f64, 0.0f64, 0.0f64); count];
    for (&(x, y, w), &s) in points.iter().zip(subjects) {
        let sum = &mut sums[s];
        *sum = (sum.0 + w, sum.1 + w * x, sum.2 + w * y);
    }
    points
        .iter()
        .zip(subjects)
        .map(|(&(x, y, w), &s)| {
            let (total, sx, sy) = sums[s];
            if total <= 0.0 {
                return (0.0, 0.0, 0.0);
            }
            (x - sx / total, y - sy / total, w * (1.0 - w / total))
        })
        .collect()
}

/// (intercept, slope) of the weighted L1 line through `(x, y, weight)` by iteratively
/// reweighted least squares; `None` when x does not vary.
fn median_line(points: &[(f64, f64, f64)]) -> Option<(f64, f64)> {
    let mut line = weighted_line(points.iter().map(|&(x, y, w)| (x, y, w)))?;
    for _ in 0..IRLS_ROUNDS {
        let (a, b) = line;
        let reweighted = points.iter().map(|&(x, y, w)| (x, y, w / (y - a - b * x).abs().max(RESIDUAL_FLOOR)));
        line = weighted_line(reweighted)?;
    }
    Some(line)
}

/// Weighted least-squares line; `None` when the weighted x has no spread.
fn weighted_line(points: impl Iterator<Item = (f64, f64, f64)>) -> Option<(f64, f64)> {
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (x, y, w) in points {
        sw += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    if sw <= 0.0 {
        return None;
    }
    let (mx, my) = (sx / sw, sy / sw);
    let var = sxx / sw - mx * mx;
    if var <= 1e-12 * (1.0 + mx * mx) {
        return None;
    }
    let slope = (sxy / sw - mx * my) / var;
    Some((my - slope * mx, slope))
}

/// The age direction whose per-year step is the PCA projection of `per_year` (data
/// space, one model instance per year): `Δc = Σ⁻¹ Uᵀ d` in the model's σ units, stored as
/// `ω = Δc / |Δc|²` so that the runtime's step `α ω / |ω|²` (eq 3.3 with the thesis'
/// normalisation) is exactly `α Δc`. The intercept puts the training mean coefficients
/// (`mean_coefficients`) at `mean_age`. Fails when the trend has no component in the model.
pub fn direction_from_trend(
    model: &LinearModel,
    per_year: &[f32],
    mean_coefficients: &[f64],
    mean_age: f64,
) -> Result<AgeDirection, BuildError> {
    let dim = model.dim as usize;
    if per_year.len() != dim || mean_coefficients.len() != model.std_dev.len() {
        return Err(BuildError::Invalid(format!(
            "texel trend: {} trend values and {} mean coefficients for a {dim}-value model with {} components",
            per_year.len(),
            mean_coefficients.len(),
            model.std_dev.len()
        )));
    }
    let step: Vec<f64> = model
        .std_dev
        .iter()
        .enumerate()
        .map(|(i, &s)| {
            let row = &model.components[i * dim..(i + 1) * dim];
            row.iter().zip(per_year).map(|(&u, &d)| u as f64 * d as f64).sum::<f64>() / (s as f64).max(1e-12)
        })
        .collect();
    direction_from_step(&step, mean_coefficients, mean_age)
        .ok_or_else(|| BuildError::Invalid("texel trend: the age trend has no component in the texture model".into()))
}

/// The share of `per_year`'s length that lies in the model's span: |U Uᵀ d| / |d| for the
/// model's orthonormal components U. Below 1 the runtime's colour change is only the part
/// of the photos' trend that the photos' own variation spans; the rest is mostly the
/// per-texel noise of the median lines.
pub fn share_in_model(model: &LinearModel, per_year: &[f32]) -> f64 {
    let dim = model.dim as usize;
    let total: f64 = per_year.iter().map(|&d| (d as f64).powi(2)).sum();
    if total <= 0.0 || per_year.len() != dim {
        return 0.0;
    }
    let kept: f64 = model
        .components
        .chunks_exact(dim)
        .map(|row| row.iter().zip(per_year).map(|(&u, &d)| u as f64 * d as f64).sum::<f64>().powi(2))
        .sum();
    (kept / total).sqrt()
}

/// The age direction of the coefficients' own trend: per coefficient, the slope (σ per
/// year) of the median regression line of the coefficient on age over `rows` (one row of
/// coefficients per photo). Unlike the ridge direction (eq 3.4–3.6), which is the
/// shortest step that moves the *predicted* age by a year, this is the step the photos'
/// coefficients take on average per year: where the coefficients predict age poorly
/// (FG-NET's landmark shapes predict it worse than the mean age does), the ridge step
/// may follow whatever chance correlation the regression found, the trend still the
/// population's typical change. (On FG-NET the ridge step nevertheless aged faces more in
/// the eyes of the evaluation's age model; see `photos --shape-direction`.) `None` when the
/// ages do not vary or nothing trends.
///
/// With `subjects` (a subject index per row) the regression is within subjects, as in
/// [`median_slopes`].
pub fn coefficient_trend(rows: &[Vec<f64>], ages: &[f64], subjects: Option<&[usize]>) -> Option<AgeDirection> {
    let k = rows.first()?.len();
    if rows.len() != ages.len() || rows.iter().any(|r| r.len() != k) || subjects.is_some_and(|s| s.len() != rows.len())
    {
        return None;
    }
    let step: Vec<f64> = (0..k)
        .map(|j| {
            let points: Vec<(f64, f64, f64)> = rows.iter().zip(ages).map(|(r, &a)| (a, r[j], 1.0)).collect();
            let points = match subjects {
                Some(subjects) => within_subject_points(&points, subjects),
                None => points,
            };
            median_line(&points).map(|(_, slope)| slope)
        })
        .collect::<Option<_>>()?;
    let mean_coefficients: Vec<f64> =
        (0..k).map(|j| rows.iter().map(|r| r[j]).sum::<f64>() / rows.len() as f64).collect();
    let mean_age = ages.iter().sum::<f64>() / ages.len() as f64;
    direction_from_step(&step, &mean_coefficients, mean_age)
}

/// Stores a per-year step `Δc` as `ω = Δc / |Δc|²` (the runtime's step `α ω / |ω|²` is
/// then exactly `α Δc`), with the intercept putting `mean_coefficients` at `mean_age`;
/// `None` for a zero or non-finite step.
fn direction_from_step(step: &[f64], mean_coefficients: &[f64], mean_age: f64) -> Option<AgeDirection> {
    let norm2: f64 = step.iter().map(|s| s * s).sum();
    if !(norm2 > 0.0 && norm2.is_finite()) {
        return None;
    }
    let omega: Vec<f64> = step.iter().map(|s| s / norm2).collect();
    let at_mean: f64 = omega.iter().zip(mean_coefficients).map(|(w, c)| w * c).sum();
    Some(AgeDirection {
        omega: omega.iter().map(|&w| w as f32).collect(),
        intercept: (mean_age - at_mean) as f32,
        lambda: f64::NAN,
        loo_mae: f64::NAN,
        loo_curve: Vec::new(),
    })
}

/// Smallest robust spread (log units) of the population's normalised colour per texel:
/// luminance, ln(R/G), ln(B/G).
const MIN_TYPICAL_SPREAD: [f32; 3] = [0.1, 0.04, 0.04];

/// Per photo and texel, how typical its colour is of the population (1: typical, 0: an
/// outlier), from robust statistics over the photos that see the texel well.
///
/// Colours are compared after removing each photo's own median skin colour (over texels
/// where `reference`, e.g. skin region × confidence, is at least ½), so skin tone, exposure
/// and colour cast do not count. Per texel the population's median and robust spread
/// (1.4826 · MAD, floored at `MIN_TYPICAL_SPREAD`) of ln L, ln(R/G), ln(B/G) are taken
/// over photos with confidence ≥ ½; a photo's texel at robust distance d gets
/// `clamp(2 − d / tolerance, 0, 1)`. A moustache, a beard or the frames of glasses, which
/// most photos do not show at that place, fall out; ageing changes of the skin, a few
/// per cent per decade, do not.
pub fn typical_weights(
    samples: &[TexelSample],
    reference: &[Vec<f32>],
    texels: usize,
    tolerance: f32,
) -> Result<Vec<Vec<f32>>, BuildError> {
    if samples.len() != reference.len() || reference.iter().any(|r| r.len() != texels) {
        return Err(BuildError::Invalid(format!(
            "typical texels: {} photos but {} reference maps (each must have {texels} texels)",
            samples.len(),
            reference.len()
        )));
    }
    let features =
        |s: &TexelSample, t: usize| colour_features([s.texture[3 * t], s.texture[3 * t + 1], s.texture[3 * t + 2]]);
    // Each photo's own median skin colour.
    let centres: Vec<[f32; 3]> = samples
        .par_iter()
        .zip(reference)
        .map(|(s, r)| {
            let inside: Vec<[f32; 3]> = (0..texels).filter(|&t| r[t] >= 0.5).map(|t| features(s, t)).collect();
            robust_centre_spread(&inside, [0.0; 3]).0
        })
        .collect();
    let tolerance = tolerance.max(1e-3);
    let per_texel: Vec<Vec<f32>> = (0..texels)
        .into_par_iter()
        .map(|t| {
            let normalised: Vec<[f32; 3]> = samples
                .iter()
                .zip(&centres)
                .map(|(s, c)| {
                    let f = features(s, t);
                    std::array::from_fn(|k| f[k] - c[k])
                })
                .collect();
            let good: Vec<[f32; 3]> =
                (0..samples.len()).filter(|&i| samples[i].confidence[t] >= 0.5).map(|i| normalised[i]).collect();
            if good.len() < MIN_SUPPORT as usize {
                return vec![1.0; samples.len()];
            }
            let (centre, spread) = robust_centre_spread(&good, MIN_TYPICAL_SPREAD);
            normalised
                .iter()
                .map(|f| {
                    let d2: f32 = (0..3).map(|k| ((f[k] - centre[k]) / spread[k]).powi(2)).sum();
                    (2.0 - d2.sqrt() / tolerance).clamp(0.0, 1.0)
                })
                .collect()
        })
        .collect();
    // Transpose to per photo.
    Ok((0..samples.len()).map(|i| per_texel.iter().map(|w| w[i]).collect()).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 60 photos aged 20–79 of 4 texels; texel 0 darkens 0.002/year (20 % over the span); texel 1 is constant,
    /// but a third of the photos, more of them old, show a "moustache" there (−0.3);
    /// texel 2 is seen by 5 photos only; texel 3 has noise.
    fn photos() -> (Vec<Vec<f32>>, Vec<Vec<f32>>, Vec<f64>) {
        let mut state = 7u64;
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.02
        };
        let (mut textures, mut confidences, mut ages) = (vec![], vec![], vec![]);
        for i in 0..60 {
            let age = 20.0 + i as f64;
            let moustache = i % 3 == 0 && i > 15;
            let t0 = 0.6 - 0.002 * (age - 20.0) + noise();
            let t1 = if moustache { 0.25 } else { 0.55 } + noise();
            let t3 = 0.5 + 0.001 * age + 5.0 * noise();
            let tex = [t0, t1, 0.5, t3].iter().flat_map(|&v| [v as f32; 3]).collect();
            textures.push(tex);
            confidences.push(vec![1.0, 1.0, if i < 5 { 1.0 } else { 0.0 }, 1.0]);
            ages.push(age);
        }
        (textures, confidences, ages)
    }

    fn as_samples<'a>(textures: &'a [Vec<f32>], confidences: &'a [Vec<f32>], ages: &[f64]) -> Vec<TexelSample<'a>> {
        textures
            .iter()
            .zip(confidences)
            .zip(ages)
            .map(|((t, c), &age)| TexelSample { texture: t, confidence: c, age })
            .collect()
    }

    #[test]
    fn median_slopes_follow_the_majority_not_a_minority_feature() {
        let (textures, confidences, ages) = photos();
        let samples = as_samples(&textures, &confidences, &ages);
        let slopes = median_slopes(&samples, 4, None).unwrap();
        assert!((slopes[0] + 0.002).abs() < 0.0003, "true darkening −0.002/y, got {}", slopes[0]);
        // The mean trend of texel 1 is strongly negative (the minority grows with age).
        let mean_slope = {
            let xs: Vec<(f64, f64, f64)> = textures.iter().zip(&ages).map(|(t, &a)| (a, t[3] as f64, 1.0)).collect();
            weighted_line(xs.into_iter()).unwrap().1
        };
        assert!(mean_slope < -0.001, "the test's minority feature must bias the mean trend, got {mean_slope}");
        assert!(slopes[3].abs() < 0.0006, "median trend of the minority texel should be ~0, got {}", slopes[3]);
        assert_eq!(slopes[6], 0.0, "a texel seen by 5 photos has no trend");
        assert!((slopes[9] - 0.001).abs() < 0.001, "noisy texel: true 0.001/y, got {}", slopes[9]);
    }

    #[test]
    fn within_subjects_a_feature_of_the_older_subjects_does_not_trend() {
        // 20 subjects first photographed at 20, 22, …, 58, again 5 and 10 years later; each
        // person's texel 0 darkens 0.002/year. Texel 1 never changes within a person, but
        // the 12 subjects first seen at 36 or later wear a moustache there (−0.3): most
        // photos past 46 show one, so the median line across photos falls steeply.
        let (mut textures, mut confidences, mut ages, mut subjects) = (vec![], vec![], vec![], vec![]);
        for s in 0..20usize {
            let first = 20.0 + 2.0 * s as f64;
            let moustache = first >= 36.0;
            for later in [0.0, 5.0, 10.0] {
                let age = first + later;
                let t0 = 0.6 - 0.002 * (age - 20.0) + 0.01 * (s % 3) as f64;
                let t1 = if moustache { 0.25 } else { 0.55 };
                textures.push([t0, t1].iter().flat_map(|&v| [v as f32; 3]).collect::<Vec<f32>>());
                confidences.push(vec![1.0, 1.0]);
                ages.push(age);
                subjects.push(s);
            }
        }
        let samples = as_samples(&textures, &confidences, &ages);
        let across = median_slopes(&samples, 2, None).unwrap();
        assert!(across[3] < -0.003, "the test's moustache must tilt the line across photos, got {}", across[3]);
        let within = median_slopes(&samples, 2, Some(&subjects)).unwrap();
        assert!((within[0] + 0.002).abs() < 1e-4, "true darkening −0.002/y, got {}", within[0]);
        assert!(within[3].abs() < 1e-4, "no person's upper lip changes, got {}", within[3]);
        // The same for coefficient rows.
        let rows: Vec<Vec<f64>> = textures.iter().map(|t| vec![t[0] as f64, t[3] as f64]).collect();
        let step = |d: AgeDirection| faceage::model_space::age_step(&d, 1.0);
        let within = step(coefficient_trend(&rows, &ages, Some(&subjects)).unwrap());
        assert!((within[0] + 0.002).abs() < 1e-4 && within[1].abs() < 1e-4, "within subjects {within:?}");
        assert!(median_slopes(&samples, 2, Some(&subjects[1..])).is_err());
        // A subject seen once adds nothing.
        let single = median_slopes(&samples[..1], 2, Some(&[0])).unwrap();
        assert_eq!(single, vec![0.0; 6]);
    }

    #[test]
    fn a_minority_feature_is_atypical_but_ageing_skin_is_not() {
        let (textures, confidences, ages) = photos();
        let samples = as_samples(&textures, &confidences, &ages);
        // Each photo's own skin colour is taken from texel 2 (the same in every photo).
        let reference = vec![vec![0.0, 0.0, 1.0, 0.0]; samples.len()];
        let typical = typical_weights(&samples, &reference, 4, 1.5).unwrap();
        for (i, w) in typical.iter().enumerate() {
            let moustache = i % 3 == 0 && i > 15;
            if moustache {
                assert!(w[1] < 0.05, "photo {i}: the moustache texel has weight {}", w[1]);
            } else {
                assert!(w[1] > 0.95, "photo {i}: plain skin at texel 1 has weight {}", w[1]);
            }
            // Texel 0 darkens by 20 % over the 60 years: still skin.
            assert!(w[0] > 0.95, "photo {i}: ageing skin has weight {}", w[0]);
            assert_eq!(w[2], 1.0, "texel 2 is seen by too few photos to judge");
        }
    }

    #[test]
    fn direction_steps_along_the_projected_trend() {
        // Two orthonormal components in a 3-value space, σ = 2 and 0.5.
        let model = LinearModel {
            dim: 3,
            mean: vec![0.0; 3],
            components: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            std_dev: vec![2.0, 0.5],
        };
        let per_year = [0.02f32, -0.01, 0.5];
        let d = direction_from_trend(&model, &per_year, &[0.0, 0.0], 40.0).unwrap();
        let step = faceage::model_space::age_step(&d, 10.0);
        // 10 years: data change (0.2, −0.1) in σ units (0.1, −0.2); the third value is not in the model.
        assert!((step[0] - 0.1).abs() < 1e-6 && (step[1] + 0.2).abs() < 1e-6, "step {step:?}");
        assert!((faceage::model_space::predicted_age(&d, &[0.0, 0.0]) - 40.0).abs() < 1e-5);
        let zero = direction_from_trend(&model, &[0.0, 0.0, 1.0], &[0.0, 0.0], 40.0);
        assert!(zero.is_err());
        // |(0.02, −0.01, 0)| / |(0.02, −0.01, 0.5)|: the model keeps 4.5 % of that trend.
        let share = share_in_model(&model, &per_year);
        assert!((share - (0.0005f64 / 0.2505).sqrt()).abs() < 1e-6, "share {share}");
        assert_eq!(share_in_model(&model, &[0.0, 0.0, 1.0]), 0.0);
    }

    #[test]
    fn coefficient_trend_steps_by_the_median_slope_of_each_coefficient() {
        // 80 photos aged 20–59 of 3 coefficients: the first rises 0.05 σ/year, the second
        // falls 0.02 σ/year, the third does not trend; every fifth photo older than 35 is
        // far off in the second (a beard the landmarks read as shape), which would tilt a
        // least-squares line by 0.013 σ/year (0.13 per decade, above the 0.03 tolerance).
        let mut state = 11u64;
        let mut noise = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.2
        };
        let (mut rows, mut ages) = (Vec::new(), Vec::new());
        for i in 0..80 {
            let age = 20.0 + (i / 2) as f64;
            let outlier = i % 5 == 0 && age > 35.0;
            rows.push(vec![
                0.05 * (age - 40.0) + noise(),
                -0.02 * (age - 40.0) + noise() + if outlier { 2.0 } else { 0.0 },
                0.3 + noise(),
            ]);
            ages.push(age);
        }
        let d = coefficient_trend(&rows, &ages, None).unwrap();
        let step = faceage::model_space::age_step(&d, 10.0);
        let truth = [0.5, -0.2, 0.0];
        for (k, (s, t)) in step.iter().zip(truth).enumerate() {
            assert!((s - t).abs() < 0.03, "coefficient {k}: 10-year step {s} against {t} ({step:?})");
        }
        // The mean coefficients sit at the mean age.
        let mean: Vec<f32> = (0..3).map(|j| (rows.iter().map(|r| r[j]).sum::<f64>() / 80.0) as f32).collect();
        let mean_age = ages.iter().sum::<f64>() / 80.0;
        assert!((faceage::model_space::predicted_age(&d, &mean) as f64 - mean_age).abs() < 1e-3);
        // No age spread, no trend or mismatched rows: none.
        assert!(coefficient_trend(&rows, &[40.0; 80], None).is_none());
        assert!(coefficient_trend(&vec![vec![0.3, 0.3, 0.3]; 80], &ages, None).is_none());
        assert!(coefficient_trend(&rows[1..], &ages, None).is_none());
    }
}
