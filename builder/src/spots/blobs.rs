//! Texture-only spot detector: a texel is a spot when its brightness is below the
//! local median by some margin and a Laplacian-of-Gaussian blob filter responds to a
//! dark blob there. Both thresholds are chosen on training scans' masks (best pixel F1).

use super::detect::median;
use crate::phantom::texels::TexelMap;
use faceage_formats::details::SpotDetector;
use faceage_formats::image::LinearImage;

/// Channel weights of the brightness: spots darken blue most.
const WEIGHTS: [f32; 3] = [0.25, 0.35, 0.4];
/// Half side of the local-median window (texels).
pub const MEDIAN_HALF: usize = 4;
/// Threshold candidates per feature in the search.
const STEPS: usize = 24;

/// Per texel: log brightness below the local median, and the scale-normalised LoG
/// of the log brightness (positive on dark blobs).
pub fn features(map: &TexelMap, tex: &LinearImage, sigma_texels: f32) -> (Vec<f32>, Vec<f32>) {
    let (w, h) = (tex.width as usize, tex.height as usize);
    let log: Vec<f32> = tex
        .pixels
        .iter()
        .map(|p| (WEIGHTS[0] * p[0] + WEIGHTS[1] * p[1] + WEIGHTS[2] * p[2]).max(1e-4).ln())
        .collect();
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
            let lap = smooth[i - 1] + smooth[i + 1] + smooth[i - w] + smooth[i + w] - 4.0 * smooth[i];
            blob[i] = s2 * lap;
        }
    }
    (dark, blob)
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
    let mut out = vec![0u8; dark.len()];
    for &i in &map.covered {
        let i = i as usize;
        out[i] = (dark[i] > detector.darkness && blob[i] > detector.blob) as u8;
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
pub fn train(map: &TexelMap, training: &[(LinearImage, Vec<u8>)], sigma_texels: f32) -> SpotDetector {
    let samples: Vec<(f32, f32, bool)> = training
        .iter()
        .flat_map(|(tex, mask)| {
            let (dark, blob) = features(map, tex, sigma_texels);
            map.covered.iter().map(move |&i| (dark[i as usize], blob[i as usize], mask[i as usize] != 0)).collect::<Vec<_>>()
        })
        .collect();
    let mut pos_dark: Vec<f32> = samples.iter().filter(|s| s.2).map(|s| s.0).collect();
    let mut pos_blob: Vec<f32> = samples.iter().filter(|s| s.2).map(|s| s.1).collect();
    let quantiles = |v: &mut Vec<f32>| -> Vec<f32> {
        v.sort_by(f32::total_cmp);
        if v.is_empty() {
            return vec![0.0];
        }
        (0..STEPS).map(|k| v[(k * (v.len() - 1)) / (STEPS - 1) * 3 / 4]).collect()
    };
    let (cand_dark, cand_blob) = (quantiles(&mut pos_dark), quantiles(&mut pos_blob));
    let mut best = (f64::NEG_INFINITY, 0.0f32, 0.0f32);
    for &td in &cand_dark {
        for &tb in &cand_blob {
            let mut c = [0u64; 3];
            for &(d, b, label) in &samples {
                match (d > td && b > tb, label) {
                    (true, true) => c[0] += 1,
                    (true, false) => c[1] += 1,
                    (false, true) => c[2] += 1,
                    _ => {}
                }
            }
            let score = f1(c);
            if score > best.0 {
                best = (score, td, tb);
            }
        }
    }
    SpotDetector { sigma_texels, darkness: best.1, blob: best.2, training_f1: best.0 as f32 }
}
