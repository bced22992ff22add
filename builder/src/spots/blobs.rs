//! Texture-only spot detector: a texel is a spot when it is at least a fraction of the
//! darkness of the darkest texel near it, and that peak is below the local median by some
//! margin, a Gaussian-scale blob filter (the smaller Hessian eigenvalue) responds to a
//! dark blob there and its colour is brown rather than grey; searched only near where
//! training scans have spots. The thresholds are chosen on training scans' masks (best
//! pooled pixel F1).

use crate::phantom::texels::TexelMap;
pub use faceage::details::spots::SpotFeatures;
use faceage::details::spots::{detect_spots, spot_features, spot_peaks};
use faceage_formats::details::SpotDetector;
use faceage_formats::image::LinearImage;
use rayon::prelude::*;

/// Candidates of the relative-darkness threshold (linear contrast: the mask's edge is
/// the half-strength one).
const RELATIVE: [f32; 5] = [0.3, 0.4, 0.45, 0.5, 0.6];
/// Candidates of the colour threshold; the first switches the test off.
const CHROMA: [f32; 6] = [-10.0, 0.0, 0.1, 0.2, 0.3, 0.4];
/// Threshold candidates per feature in the search.
const STEPS: usize = 24;
/// At most this many searched texels choose the thresholds.
const MAX_SEARCH_SAMPLES: usize = 500_000;

/// The map's covered texels as the runtime's coverage mask (1 = covered).
fn coverage(map: &TexelMap) -> Vec<f32> {
    let mut out = vec![0.0f32; map.width as usize * map.height as usize];
    for &i in &map.covered {
        out[i as usize] = 1.0;
    }
    out
}

/// Per texel features (see [`faceage::details::spots::spot_features`], the one
/// implementation the runtime's spot removal uses too).
pub fn features(map: &TexelMap, tex: &LinearImage, scales: &Scales) -> SpotFeatures {
    spot_features(tex, &coverage(map), scales.sigma_texels, scales.median_half as usize)
}

/// The darkest texel near each texel and the darkness relative to it.
pub fn peaks(f: &SpotFeatures, w: usize, h: usize, scales: &Scales) -> (Vec<u32>, Vec<f32>) {
    spot_peaks(&f.dark, &f.chroma, w, h, scales.peak_half as usize)
}

/// The detector's windows in cm. A spot (radius ≈ 0.1–0.3 cm) must fit well inside the
/// median window or the local median is the spot itself; at the phantom's 256² layout
/// (0.1065 cm per texel) these are the former fixed 4, 2 and 1 texels.
pub const MEDIAN_HALF_CM: f32 = 0.42;
pub const PEAK_HALF_CM: f32 = 0.21;
pub const SIGMA_CM: f32 = 0.1065;
/// Searched texels lie within this of a training scan's spot (cm).
pub const SUPPORT_CM: f32 = 0.21;

/// The detector's windows in texels of a layout of `cm_per_texel` (median over the
/// covered texels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scales {
    pub sigma_texels: f32,
    pub median_half: u32,
    pub peak_half: u32,
    pub support: u32,
}

impl Scales {
    pub fn new(cm_per_texel: f32) -> Self {
        let c = if cm_per_texel.is_finite() && cm_per_texel > 0.0 { cm_per_texel } else { SIGMA_CM };
        let texels = |cm: f32| ((cm / c).round() as u32).clamp(1, 64);
        Scales {
            sigma_texels: (SIGMA_CM / c).clamp(0.5, 16.0),
            median_half: texels(MEDIAN_HALF_CM),
            peak_half: texels(PEAK_HALF_CM),
            support: texels(SUPPORT_CM),
        }
    }

    /// The windows a trained detector uses.
    pub fn of(d: &SpotDetector) -> Self {
        Scales { sigma_texels: d.sigma_texels, median_half: d.median_half, peak_half: d.peak_half, support: 0 }
    }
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

/// One training texel: relative darkness, the peak's darkness, blob response and colour
/// over darkness, and the label.
type Sample = (f32, f32, f32, f32, bool);

/// Thresholds with the best pooled pixel F1 over `training` (texture, mask) pairs,
/// searched over quantiles of the peak features on the labelled texels.
pub fn train(map: &TexelMap, training: &[(LinearImage, Vec<u8>)], scales: &Scales, support: Vec<u8>) -> SpotDetector {
    let samples: Vec<Sample> = training
        .par_iter()
        .flat_map_iter(|(tex, mask)| {
            let f = features(map, tex, scales);
            let (peak, rel) = peaks(&f, tex.width as usize, tex.height as usize, scales);
            let support = &support;
            map.covered
                .iter()
                .map(|&i| i as usize)
                .filter(move |&i| support.get(i).is_some_and(|&s| s != 0))
                .map(move |i| {
                    let p = peak[i] as usize;
                    let ratio = if f.dark[p] > 0.0 { f.chroma[p] / f.dark[p] } else { f32::NEG_INFINITY };
                    (rel[i], f.dark[p], f.blob[p], ratio, mask[i] != 0)
                })
                .collect::<Vec<_>>()
        })
        .collect();
    let quantiles = |v: Vec<f32>| -> Vec<f32> {
        let mut v = v;
        v.sort_by(f32::total_cmp);
        if v.is_empty() {
            return vec![0.0];
        }
        (0..STEPS).map(|k| v[(k * (v.len() - 1)) / (STEPS - 1) * 3 / 4]).collect()
    };
    // The threshold search costs candidates × samples; at 1024² twelve scans give millions
    // of searched texels, and an evenly strided subset estimates the same F1.
    let stride = samples.len().div_ceil(MAX_SEARCH_SAMPLES).max(1);
    let samples: Vec<Sample> = samples.into_iter().step_by(stride).collect();
    let cand_dark = quantiles(samples.iter().filter(|s| s.4).map(|s| s.1).collect());
    let cand_blob = quantiles(samples.iter().filter(|s| s.4).map(|s| s.2).collect());
    // Texels the loosest candidate rejects are rejected by all: only their positives count.
    let loose = |s: &&Sample| s.0 >= RELATIVE[0] && s.1 > cand_dark[0] && s.2 > cand_blob[0] && s.3 >= CHROMA[0];
    let missed = samples.iter().filter(|s| s.4 && !loose(s)).count() as u64;
    let kept: Vec<Sample> = samples.iter().filter(loose).copied().collect();
    let candidates: Vec<(f32, f32, f32, f32)> = cand_dark
        .iter()
        .flat_map(|&td| {
            cand_blob.iter().flat_map(move |&tb| {
                RELATIVE.iter().flat_map(move |&tr| CHROMA.iter().map(move |&tc| (td, tb, tr, tc)))
            })
        })
        .collect();
    let best = candidates
        .par_iter()
        .map(|&(td, tb, tr, tc)| {
            let mut c = [0u64, 0, missed];
            for &(r, d, b, q, label) in &kept {
                match (r >= tr && d > td && b > tb && q >= tc, label) {
                    (true, true) => c[0] += 1,
                    (true, false) => c[1] += 1,
                    (false, true) => c[2] += 1,
                    _ => {}
                }
            }
            (f1(c), td, tb, tr, tc)
        })
        .reduce(|| (f64::NEG_INFINITY, 0.0, 0.0, 0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a });
    SpotDetector {
        sigma_texels: scales.sigma_texels,
        median_half: scales.median_half,
        peak_half: scales.peak_half,
        darkness: best.1,
        blob: best.2,
        relative: best.3,
        chroma: best.4,
        training_f1: best.0 as f32,
        support,
    }
}
