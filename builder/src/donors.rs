//! Detail donors (thesis §5.1, §6.2.2, ch. 8): scans whose real skin detail the runtime
//! blends into a photo. Each keeps its age, its coordinates in model space (so the
//! runtime can pick the nearest face of suitable age), its linear UV texture and its
//! wrinkle detection d(x).

use faceage_formats::details::{Donor, WrinkleDetector};
use faceage_formats::image::resized_scalar;
use faceage_formats::scan::{load_mask, load_texture, ScanFolder};
use nalgebra::DMatrix;
use rayon::prelude::*;

use crate::prt::delight::{delit_texture, DelightOptions};
use crate::wrinkles::{blending_mask, detect_wrinkles};
use crate::BuildError;

/// Which scans become donors and at what resolution.
#[derive(Clone, Debug)]
pub struct DonorOptions {
    /// Number of donors, spread evenly over the age range (youngest and oldest included).
    pub count: usize,
    /// Side of the stored donor textures. Detail lives in the fine pyramid levels, so this
    /// is larger than the texture PCA's size; 512² keeps a model of six donors ≈ 40 MB.
    pub size: u32,
    /// Fall-off (texels at `size`) of the blending mask made from label masks when the
    /// model has no wrinkle detector.
    pub label_falloff: f32,
}

impl Default for DonorOptions {
    fn default() -> Self {
        Self { count: 6, size: 512, label_falloff: 1.5 }
    }
}

/// Indices of `count` scans spread over the age range: for each of `count` target ages
/// evenly spaced from the youngest to the oldest age, the not yet chosen scan nearest to it.
pub fn spread_over_age(ages: &[f32], count: usize) -> Vec<usize> {
    spread_over_age_by_quality(ages, &vec![1.0; ages.len()], &vec![false; ages.len()], count, 0.0)
}

/// Like [`spread_over_age`], but among the not yet chosen candidates within `window`
/// years of each target age (the nearest one when none is that close) the one of highest
/// `quality` wins (ties: nearer the target). Photos differ far more than scans in how much
/// skin they show; a donor whose forehead is under hair or whose face is turned away
/// gives little detail.
///
/// `flawed` candidates (a print lattice, glasses) lose to every clean one, and one is
/// not taken at all while a clean donor already chosen is within `window` years of its
/// age: that target age is left without a donor of its own, and the runtime takes the
/// clean one.
pub fn spread_over_age_by_quality(
    ages: &[f32],
    quality: &[f32],
    flawed: &[bool],
    count: usize,
    window: f32,
) -> Vec<usize> {
    let count = count.min(ages.len());
    if count == 0 || quality.len() != ages.len() || flawed.len() != ages.len() {
        return vec![];
    }
    let (lo, hi) = ages.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &a| (lo.min(a), hi.max(a)));
    let mut chosen: Vec<usize> = Vec::with_capacity(count);
    for k in 0..count {
        let target = if count == 1 { hi } else { lo + (hi - lo) * k as f32 / (count - 1) as f32 };
        let gap = |i: usize| (ages[i] - target).abs();
        let free: Vec<usize> = (0..ages.len()).filter(|i| !chosen.contains(i)).collect();
        let nearest = free.iter().map(|&i| gap(i)).fold(f32::INFINITY, f32::min);
        let best = free.into_iter().filter(|&i| gap(i) <= window.max(nearest)).max_by(|&a, &b| {
            flawed[b].cmp(&flawed[a]).then(quality[a].total_cmp(&quality[b])).then(gap(b).total_cmp(&gap(a)))
        });
        let clean_donor_near = |b: usize| chosen.iter().any(|&c| !flawed[c] && (ages[c] - ages[b]).abs() <= window);
        if let Some(best) = best.filter(|&b| !(flawed[b] && clean_donor_near(b))) {
            chosen.push(best);
        }
    }
    chosen
}

/// The donors of `folder`: scans at `indices`, with their rows of the shape and texture
/// PCA coefficient matrices (n × k, σ units) and, when given, the wrinkle detector run on
/// their textures and the delighting of eq 4.7 (as the texture PCA saw them).
pub fn build_donors(
    folder: &ScanFolder,
    indices: &[usize],
    shape_coefficients: &DMatrix<f64>,
    texture_coefficients: Option<&DMatrix<f64>>,
    detector: Option<&WrinkleDetector>,
    delight: Option<&DelightOptions>,
    options: &DonorOptions,
) -> Result<Vec<Donor>, BuildError> {
    if options.size == 0 {
        return Err(BuildError::Invalid("donor texture size must be at least 1".into()));
    }
    let row = |m: &DMatrix<f64>, i: usize| m.row(i).iter().map(|&v| v as f32).collect::<Vec<f32>>();
    indices
        .par_iter()
        .map(|&i| {
            let record = folder.scans.get(i).ok_or_else(|| {
                BuildError::Invalid(format!("donor index {i} outside the {} scans", folder.scans.len()))
            })?;
            let full = match delight {
                Some(d) => delit_texture(folder, i, d)?,
                None => load_texture(&folder.path_of(&record.texture))?,
            };
            let (wrinkles, wrinkle_source) = match (detector, &record.wrinkle_mask) {
                (Some(detector), _) => {
                    let at_detector = full.resized(detector.width, detector.height);
                    let detection = detect_wrinkles(detector, &at_detector, None)?;
                    (resize_scalar(&detection.blend, detector.width, detector.height, options.size), "detector")
                }
                (None, Some(mask_path)) => {
                    let mask = load_mask(&folder.path_of(mask_path), full.width, full.height)?;
                    let scale = options.size as f32 / full.width.max(1) as f32;
                    let blend = blending_mask(&mask, full.width, full.height, options.label_falloff / scale.min(1.0));
                    (resize_scalar(&blend, full.width, full.height, options.size), "labels")
                }
                (None, None) => (vec![], "none"),
            };
            Ok(Donor {
                id: record.id.clone(),
                age: record.age,
                shape_coefficients: row(shape_coefficients, i),
                texture_coefficients: texture_coefficients.map(|m| row(m, i)).unwrap_or_default(),
                texture: full.resized(options.size, options.size),
                confidence: vec![],
                wrinkles,
                wrinkle_source: wrinkle_source.into(),
            })
        })
        .collect()
}

/// A per-texel scalar map resampled to `size²`, kept in [0, 1].
fn resize_scalar(values: &[f32], width: u32, height: u32, size: u32) -> Vec<f32> {
    resized_scalar(values, width, height, size, size).into_iter().map(|v| v.clamp(0.0, 1.0)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn donors_spread_from_youngest_to_oldest() {
        let ages = [40.0, 20.0, 75.0, 33.0, 61.0, 50.0, 22.0];
        let chosen = spread_over_age(&ages, 3);
        assert_eq!(chosen.len(), 3);
        assert_eq!(chosen[0], 1, "youngest first");
        assert_eq!(chosen[2], 2, "oldest last");
        assert!((ages[chosen[1]] - 47.5).abs() <= 3.0, "middle donor near the middle age: {}", ages[chosen[1]]);
        let all = spread_over_age(&ages, 20);
        let mut sorted = all.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), ages.len(), "asking for more donors than scans takes each scan once");
    }
    #[test]
    fn quality_picks_the_best_candidate_near_each_target_age() {
        // Two candidates near each of the targets 20, 40, 60: the better one must win,
        // and without a window the nearest wins as before.
        let ages = [20.0, 21.0, 39.0, 41.0, 59.0, 60.0];
        let quality = [0.2, 0.9, 0.8, 0.1, 0.3, 0.7];
        let clean = [false; 6];
        let mut chosen = spread_over_age_by_quality(&ages, &quality, &clean, 3, 2.5);
        chosen.sort();
        assert_eq!(chosen, vec![1, 2, 5]);
        let mut nearest = spread_over_age_by_quality(&ages, &quality, &clean, 3, 0.0);
        nearest.sort();
        assert_eq!(nearest, vec![0, 2, 5]);
    }

    #[test]
    fn flawed_candidates_lose_and_are_skipped_near_a_clean_donor() {
        // Targets 20, 30, 40 (window 3): the flawed 21 has the best quality near 20 but
        // loses to the clean 20.
        let ages = [20.0, 21.0, 24.0, 40.0];
        let quality = [0.2, 0.9, 0.3, 0.5];
        let mut chosen = spread_over_age_by_quality(&ages, &quality, &[false, true, false, false], 3, 3.0);
        chosen.sort();
        assert_eq!(chosen, vec![0, 2, 3]);
        // Targets 20, 30, 40: the flawed 25 is the only candidate near 30 and no clean
        // donor is within 3 years of it, so it is taken.
        let chosen = spread_over_age_by_quality(&[20.0, 25.0, 40.0], &[0.5; 3], &[false, true, false], 3, 3.0);
        assert!(chosen.contains(&1), "{chosen:?}");
        // Five targets from 20 to 30: the flawed 21 is never taken, being a year from the
        // clean donor 20; those targets share 20 and 30.
        let mut chosen =
            spread_over_age_by_quality(&[20.0, 21.0, 30.0], &[0.5, 0.9, 0.5], &[false, true, false], 5, 3.0);
        chosen.sort();
        assert_eq!(chosen, vec![0, 2]);
    }
}
