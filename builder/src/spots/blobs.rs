//! Texture-only spot detector: a texel is a spot when its brightness is below the
//! local median by some margin and a Gaussian-scale blob filter (the LoG's smaller
//! Hessian eigenvalue) responds to a dark blob there, searched only near where training scans have spots. Both
//! thresholds are chosen on training scans' masks (best pixel F1).

use super::detect::median;
use crate::phantom::texels::TexelMap;
use faceage_formats::details::SpotDetector;
use faceage_formats::image::LinearImage;
use rayon::prelude::*;

/// Channel weights of the brightness: spots darken blue most.
const WEIGHTS: [f32; 3] = [0.25, 0.35, 0.4];
/// Half side of the local-median window (texels).
pub const MEDIAN_HALF: usize = 4;
/// Candidates of the relative-darkness threshold.
const RELATIVE: [f32; 4] = [0.0, 0.4, 0.5, 0.6];
/// Threshold candidates per feature in the search.
const STEPS: usize = 24;

/// Per texel: log brightness below the local median, and the scale-normalised blob
/// response of the Gaussian-smoothed log brightness (smaller Hessian eigenvalue,
/// positive on dark blobs, about zero on dark lines).
pub fn features(map: &TexelMap, tex: &LinearImage, sigma_texels: f32) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (tex.width as usize, tex.height as usize);
    let log: Vec<f32> =
        tex.pixels.iter().map(|p| (WEIGHTS[0] * p[0] + WEIGHTS[1] * p[1] + WEIGHTS[2] * p[2]).max(1e-4).ln()).collect();
    let mut dark = vec![0.0f32; w * h];
    let mut window = Vec::with_capacity((2 * MEDIAN_HALF + 1).pow(2));
    for &i in &map.covered {
        let i = i as usize;
        let (x, y) = (i % w, i / w);
        window.clear();
        for yy in y.saturating_sub(MEDIAN_HALF)..=(y + MEDIAN_HALF).min(h - 1) {
            for xx in x.saturating_sub(MEDIAN_HALF)..=(x + MEDIAN_HALF).min(w - 1) {
                let j = yy * w + xx;
                if map.is_covered(j) {
                    window.push(log[j]);
                }
            }
        }
        dark[i] = median(&mut window) - log[i];
    }
    let smooth = gaussian(&log, w, h, sigma_texels);
    let s2 = sigma_texels * sigma_texels;
    let mut blob = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w - 1 {
            let i = y * w + x;
            // The smaller Hessian eigenvalue: the LoG's blob response without the
            // half-strength answer to lines (wrinkles), whose along-line curvature is 0.
            let hxx = smooth[i - 1] + smooth[i + 1] - 2.0 * smooth[i];
            let hyy = smooth[i - w] + smooth[i + w] - 2.0 * smooth[i];
            let hxy = 0.25 * (smooth[i + w + 1] + smooth[i - w - 1] - smooth[i + w - 1] - smooth[i - w + 1]);
            let lambda_min = 0.5 * (hxx + hyy) - (0.25 * (hxx - hyy).powi(2) + hxy * hxy).sqrt();
            blob[i] = s2 * lambda_min;
        }
    }
    (dark, blob)
}

/// Half side of the window whose darkest texel a spot texel is compared with.
const PEAK_HALF: usize = 2;

/// Darkness over the largest darkness within `PEAK_HALF`: the mask is the half-strength
/// disc of each spot, whatever the spot's strength, so its rim fails a relative test.
pub fn relative(dark: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut peak = 0.0f32;
            for yy in y.saturating_sub(PEAK_HALF)..=(y + PEAK_HALF).min(h - 1) {
                for xx in x.saturating_sub(PEAK_HALF)..=(x + PEAK_HALF).min(w - 1) {
                    peak = peak.max(dark[yy * w + xx]);
                }
            }
            out[y * w + x] = if peak > 0.0 { dark[y * w + x] / peak } else { 0.0 };
        }
    }
    out
}

/// Separable Gaussian blur (clamped borders).
fn gaussian(image: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let kernel: Vec<f32> = (-r..=r).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let pass = |src: &[f32], horizontal: bool| {
        let mut out = vec![0.0f32; w * h];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let mut acc = 0.0;
                for (k, &c) in kernel.iter().enumerate() {
                    let d = k as i64 - r;
                    let (xx, yy) = if horizontal {
                        ((x + d).clamp(0, w as i64 - 1), y)
                    } else {
                        (x, (y + d).clamp(0, h as i64 - 1))
                    };
                    acc += c * src[yy as usize * w + xx as usize];
                }
                out[y as usize * w + x as usize] = acc;
            }
        }
        out
    };
    pass(&pass(image, true), false)
}

/// The detection of one texture (1 = spot, covered texels only).
pub fn detect(map: &TexelMap, tex: &LinearImage, detector: &SpotDetector) -> Vec<u8> {
    let (dark, blob) = features(map, tex, detector.sigma_texels);
    let rel = relative(&dark, tex.width as usize, tex.height as usize);
    let mut out = vec![0u8; dark.len()];
    for &i in &map.covered {
        let i = i as usize;
        let searched = detector.support.get(i).is_some_and(|&s| s != 0);
        out[i] =
            (searched && dark[i] > detector.darkness && blob[i] > detector.blob && rel[i] >= detector.relative) as u8;
    }
    out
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
