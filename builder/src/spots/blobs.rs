//! Texture-only spot detector: a texel is a spot when its brightness is below the
//! local median by some margin and a Gaussian-scale blob filter (the LoG's smaller
//! Hessian eigenvalue) responds to a dark blob there, searched only near where training scans have spots. Both
//! thresholds are chosen on training scans' masks (best pixel F1).

use crate::phantom::texels::TexelMap;
use faceage::details::spots::{detect_spots, spot_features, spot_relative_darkness};
use faceage_formats::details::SpotDetector;
use faceage_formats::image::LinearImage;
use rayon::prelude::*;

/// Half side of the local-median window (texels); the runtime computes the features.
pub const MEDIAN_HALF: usize = faceage::details::spots::DETECTOR_MEDIAN_HALF;
/// Candidates of the relative-darkness threshold.
const RELATIVE: [f32; 4] = [0.0, 0.4, 0.5, 0.6];
/// Threshold candidates per feature in the search.
const STEPS: usize = 24;

/// The map's covered texels as the runtime's coverage mask (1 = covered).
fn coverage(map: &TexelMap) -> Vec<f32> {
    let mut out = vec![0.0f32; map.width as usize * map.height as usize];
    for &i in &map.covered {
        out[i as usize] = 1.0;
    }
    out
}

/// Per texel: log brightness below the local median, and the scale-normalised blob
/// response (see [`faceage::details::spots::spot_features`], the one implementation
/// the runtime's spot removal uses too).
pub fn features(map: &TexelMap, tex: &LinearImage, sigma_texels: f32) -> (Vec<f32>, Vec<f32>) {
    spot_features(tex, &coverage(map), sigma_texels)
}

/// Darkness over the largest darkness within 2 texels.
pub fn relative(dark: &[f32], w: usize, h: usize) -> Vec<f32> {
    spot_relative_darkness(dark, w, h)
}

/// The detection of one texture (1 = spot, covered texels only).
pub fn detect(map: &TexelMap, tex: &LinearImage, detector: &SpotDetector) -> Vec<u8> {
    detect_spots(tex, &coverage(map), detector)
}

/// Texels within `reach` (Chebyshev) of a labelled texel of any of `masks`.
pub fn support(w: usize, h: usize, masks: &[Vec<u8>], reach: usize) -> Vec<u8> {
    let mut any = vec![0u8; w * h];
    for m in masks {
        for (a, &v) in any.iter_mut().zip(m) {
            *a |= (v != 0) as u8;
        }
    }
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            if any[y * w + x] == 0 {
                continue;
            }
            for yy in y.saturating_sub(reach)..=(y + reach).min(h - 1) {
                for xx in x.saturating_sub(reach)..=(x + reach).min(w - 1) {
                    out[yy * w + xx] = 1;
                }
            }
        }
    }
    out
}

/// True/false positives and false negatives of `detected` against `mask` over the
/// covered texels.
pub fn confusion(map: &TexelMap, detected: &[u8], mask: &[u8]) -> [u64; 3] {
    let mut c = [0u64; 3];
    for &i in &map.covered {
        let i = i as usize;
        match (detected[i] != 0, mask[i] != 0) {
            (true, true) => c[0] += 1,
            (true, false) => c[1] += 1,
            (false, true) => c[2] += 1,
            _ => {}
        }
    }
    c
}

pub fn f1(c: [u64; 3]) -> f64 {
    let denom = 2 * c[0] + c[1] + c[2];
    if denom == 0 {
        return f64::NAN;
    }
    2.0 * c[0] as f64 / denom as f64
}

/// Thresholds with the best pooled pixel F1 over `training` (texture, mask) pairs,
/// searched over quantiles of each feature on the labelled texels.
pub fn train(map: &TexelMap, training: &[(LinearImage, Vec<u8>)], sigma_texels: f32, support: Vec<u8>) -> SpotDetector {
    let samples: Vec<(f32, f32, f32, bool)> = training
        .iter()
        .flat_map(|(tex, mask)| {
            let (dark, blob) = features(map, tex, sigma_texels);
            let rel = relative(&dark, tex.width as usize, tex.height as usize);
            let support = &support;
            map.covered
                .iter()
                .map(|&i| i as usize)
                .filter(move |&i| support.get(i).is_some_and(|&s| s != 0))
                .map(move |i| (dark[i], blob[i], rel[i], mask[i] != 0))
                .collect::<Vec<_>>()
        })
        .collect();
    let mut pos_dark: Vec<f32> = samples.iter().filter(|s| s.3).map(|s| s.0).collect();
    let mut pos_blob: Vec<f32> = samples.iter().filter(|s| s.3).map(|s| s.1).collect();
    let quantiles = |v: &mut Vec<f32>| -> Vec<f32> {
        v.sort_by(f32::total_cmp);
        if v.is_empty() {
            return vec![0.0];
        }
        (0..STEPS).map(|k| v[(k * (v.len() - 1)) / (STEPS - 1) * 3 / 4]).collect()
    };
    let (cand_dark, cand_blob) = (quantiles(&mut pos_dark), quantiles(&mut pos_blob));
    let candidates: Vec<(f32, f32, f32)> = cand_dark
        .iter()
        .flat_map(|&td| cand_blob.iter().flat_map(move |&tb| RELATIVE.iter().map(move |&tr| (td, tb, tr))))
        .collect();
    let best = candidates
        .par_iter()
        .map(|&(td, tb, tr)| {
            let mut c = [0u64; 3];
            for &(d, b, r, label) in &samples {
                match (d > td && b > tb && r >= tr, label) {
                    (true, true) => c[0] += 1,
                    (true, false) => c[1] += 1,
                    (false, true) => c[2] += 1,
                    _ => {}
                }
            }
            (f1(c), td, tb, tr)
        })
        .reduce(|| (f64::NEG_INFINITY, 0.0, 0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    SpotDetector { sigma_texels, darkness: best.1, blob: best.2, relative: best.3, training_f1: best.0 as f32, support }
}
