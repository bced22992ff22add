//! Pigment spots in UV space (thesis §7.1.2, §7.4.4, §8.2.1): how many spots an age
//! change adds, their synthesis by example (positions from the density model, sizes and
//! colours from the size and colour models, exemplar patches seamlessly cloned in log
//! space), and their removal (texture-only detector, push-pull fill).

use faceage_formats::details::{SpotDetector, SpotExemplar, SpotModel};
use faceage_formats::image::LinearImage;

use rayon::prelude::*;

use super::fill::push_pull_fill;
use super::skin::median;
use crate::error::AgeError;
use crate::model_space::instance;

// ---------------------------------------------------------------------------------
// Counts (§8.2.1)

/// Expected number of spots to add for an age change: `slope · (to − from)`, never
/// negative (rejuvenation adds none; existing spots are left alone, as in §8.2.1).
pub fn spots_to_add(model: &SpotModel, from_age: f32, to_age: f32) -> f64 {
    let n = model.count.slope as f64 * (to_age as f64 - from_age as f64);
    if n > 0.0 {
        n
    } else {
        0.0
    }
}

/// A Poisson draw with the given mean: Knuth's product of uniforms up to a mean of 30,
/// the rounded normal approximation above. Non-positive or NaN means give 0.
pub fn draw_count(mean: f64, rng: &mut SpotRng) -> usize {
    if mean.is_nan() || mean <= 0.0 {
        return 0;
    }
    if mean <= 30.0 {
        let limit = (-mean).exp();
        let (mut k, mut p) = (0usize, 1.0f64);
        loop {
            p *= rng.uniform();
            if p <= limit {
                return k;
            }
            k += 1;
        }
    }
    (mean + mean.sqrt() * rng.normal()).round().max(0.0) as usize
}

/// SplitMix64: a tiny seeded generator (the runtime has no `rand`); same seed, same stream.
#[derive(Clone, Debug)]
pub struct SpotRng {
    state: u64,
}

impl SpotRng {
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x5EED_5907_D1CE_0001 }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

// ---------------------------------------------------------------------------------
// Detector features (shared with the builder's detector training)

/// Channel weights of the detector's brightness: spots darken blue most.
pub const DETECTOR_WEIGHTS: [f32; 3] = [0.25, 0.35, 0.4];
/// Most samples per half side of the local-median window: a wider window (a finer
/// texture) takes its median over block means of the texels instead, so the cost per
/// texel stays that of a `2·DETECTOR_MEDIAN_SAMPLES + 1` window.
pub const DETECTOR_MEDIAN_SAMPLES: usize = 4;

fn is_covered(coverage: &[f32], i: usize) -> bool {
    coverage.get(i).is_some_and(|&c| c >= 0.5)
}

/// Per-texel features of the spot detector.
#[derive(Clone, Debug, PartialEq)]
pub struct SpotFeatures {
    /// Log brightness below the median of the covered texels in a
    /// `2·median_half + 1` window (0 off the layout).
    pub dark: Vec<f32>,
    /// σ²-normalised smaller Hessian eigenvalue of the Gaussian-smoothed log brightness
    /// (positive on dark blobs, about zero on dark lines).
    pub blob: Vec<f32>,
    /// `ln R − ln B` above its window median: pigment darkens blue most, while wrinkles,
    /// pores and shadows darken the channels alike.
    pub chroma: Vec<f32>,
}

/// Local medians of `values` over the covered texels of a `2·half + 1` window. Up to
/// [`DETECTOR_MEDIAN_SAMPLES`] it is the exact window median; beyond, the medians of
/// `s × s` block means (s = ⌈half / SAMPLES⌉) over `half / s` blocks are taken at the
/// block centres and interpolated bilinearly. A spot is a few blocks at most, so the
/// median still ignores it, at 1/s² of the exact cost.
fn local_medians(values: &[f32], coverage: &[f32], w: usize, h: usize, half: usize) -> Vec<f32> {
    let s = half.div_ceil(DETECTOR_MEDIAN_SAMPLES).max(1);
    let k = (half as f32 / s as f32).round() as usize;
    let (bw, bh) = (w.div_ceil(s), h.div_ceil(s));
    // Block means of the covered texels (NaN: none covered).
    let mut blocks = vec![f32::NAN; bw * bh];
    blocks.par_chunks_mut(bw.max(1)).enumerate().for_each(|(by, row)| {
        for (bx, b) in row.iter_mut().enumerate() {
            let (mut sum, mut n) = (0.0f32, 0usize);
            for y in by * s..((by + 1) * s).min(h) {
                for x in bx * s..((bx + 1) * s).min(w) {
                    let i = y * w + x;
                    if is_covered(coverage, i) {
                        sum += values[i];
                        n += 1;
                    }
                }
            }
            if n > 0 {
                *b = sum / n as f32;
            }
        }
    });
    let mut medians = vec![f32::NAN; bw * bh];
    // Rows are independent: the parallel result is the sequential one.
    medians.par_chunks_mut(bw.max(1)).enumerate().for_each_init(
        || Vec::with_capacity((2 * k + 1).pow(2)),
        |window, (by, row)| {
            for (bx, m) in row.iter_mut().enumerate() {
                if blocks[by * bw + bx].is_nan() {
                    continue;
                }
                window.clear();
                for yy in by.saturating_sub(k)..=(by + k).min(bh - 1) {
                    for xx in bx.saturating_sub(k)..=(bx + k).min(bw - 1) {
                        let v = blocks[yy * bw + xx];
                        if !v.is_nan() {
                            window.push(v);
                        }
                    }
                }
                *m = median(window);
            }
        },
    );
    if s == 1 {
        return medians;
    }
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        // Block centres are at (b + ½)·s − ½ texels.
        let fy = ((y as f32 + 0.5) / s as f32 - 0.5).max(0.0);
        let y0 = (fy.floor() as usize).min(bh - 1);
        let y1 = (y0 + 1).min(bh - 1);
        let ty = fy - y0 as f32;
        for (x, o) in row.iter_mut().enumerate() {
            let fx = ((x as f32 + 0.5) / s as f32 - 0.5).max(0.0);
            let x0 = (fx.floor() as usize).min(bw - 1);
            let x1 = (x0 + 1).min(bw - 1);
            let tx = fx - x0 as f32;
            let (mut acc, mut wsum) = (0.0f32, 0.0f32);
            for (bx, by, wt) in [
                (x0, y0, (1.0 - tx) * (1.0 - ty)),
                (x1, y0, tx * (1.0 - ty)),
                (x0, y1, (1.0 - tx) * ty),
                (x1, y1, tx * ty),
            ] {
                let m = medians[by * bw + bx];
                if !m.is_nan() && wt > 0.0 {
                    acc += wt * m;
                    wsum += wt;
                }
            }
            // A covered texel's own block is always valid.
            *o = if wsum > 0.0 { acc / wsum } else { medians[(y / s) * bw + x / s] };
        }
    });
    out
}

/// The detector's features of `texture` (blob scale `sigma_texels`, local-median window
/// half side `median_half`). `coverage[i] ≥ 0.5` marks texels on the layout; a short
/// mask counts as uncovered beyond its end.
pub fn spot_features(texture: &LinearImage, coverage: &[f32], sigma_texels: f32, median_half: usize) -> SpotFeatures {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let log: Vec<f32> = texture
        .pixels
        .iter()
        .map(|p| (DETECTOR_WEIGHTS[0] * p[0] + DETECTOR_WEIGHTS[1] * p[1] + DETECTOR_WEIGHTS[2] * p[2]).max(1e-4).ln())
        .collect();
    let hue: Vec<f32> = texture.pixels.iter().map(|p| p[0].max(1e-4).ln() - p[2].max(1e-4).ln()).collect();
    let median_log = local_medians(&log, coverage, w, h, median_half.max(1));
    let median_hue = local_medians(&hue, coverage, w, h, median_half.max(1));
    let mut dark = vec![0.0f32; w * h];
    let mut chroma = vec![0.0f32; w * h];
    for i in 0..w * h {
        if is_covered(coverage, i) {
            dark[i] = median_log[i] - log[i];
            chroma[i] = hue[i] - median_hue[i];
        }
    }
    let smooth = gaussian(&log, w, h, sigma_texels);
    let s2 = sigma_texels * sigma_texels;
    let mut blob = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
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
    SpotFeatures { dark, blob, chroma }
}

/// Per texel: the index of the darkest texel within `peak_half` (itself on ties) and
/// the texel's darkness and colour over that peak's (mean of the two; 0 when the peak
/// is not dark). The mask is the
/// half-strength disc of each spot, whatever the spot's strength: its extent is a
/// fraction of the spot's own peak, its evidence (darkness, blob, colour) the peak's.
pub fn spot_peaks(dark: &[f32], chroma: &[f32], w: usize, h: usize, peak_half: usize) -> (Vec<u32>, Vec<f32>) {
    let mut peaks = vec![0u32; w * h];
    let mut rel = vec![0.0f32; w * h];
    peaks.par_chunks_mut(w.max(1)).zip(rel.par_chunks_mut(w.max(1))).enumerate().for_each(|(y, (prow, rrow))| {
        for x in 0..w {
            let i = y * w + x;
            let mut best = i;
            for yy in y.saturating_sub(peak_half)..=(y + peak_half).min(h - 1) {
                for xx in x.saturating_sub(peak_half)..=(x + peak_half).min(w - 1) {
                    let j = yy * w + xx;
                    if dark[j] > dark[best] {
                        best = j;
                    }
                }
            }
            prow[x] = best as u32;
            // Linear contrast: the half-strength edge halves the brightness loss.
            let loss = |d: f32| 1.0 - (-d.max(0.0)).exp();
            let by_dark = if dark[best] > 0.0 { loss(dark[i]) / loss(dark[best]) } else { 0.0 };
            // Colour has no pore noise (pores are grey): average the two estimates.
            let by_colour = if chroma[best] > 0.0 { chroma[i].max(0.0) / chroma[best] } else { by_dark };
            rrow[x] = 0.5 * (by_dark + by_colour);
        }
    });
    (peaks, rel)
}

/// The detector's decision at one texel from its features.
pub fn spot_decision(f: &SpotFeatures, peaks: &[u32], rel: &[f32], i: usize, detector: &SpotDetector) -> bool {
    let p = peaks[i] as usize;
    rel[i] >= detector.relative
        && f.dark[p] > detector.darkness
        && f.blob[p] > detector.blob
        && f.chroma[p] >= detector.chroma * f.dark[p]
}

/// The detection of one texture with a model's detector (1 = spot; covered texels
/// within the detector's support only).
pub fn detect_spots(texture: &LinearImage, coverage: &[f32], detector: &SpotDetector) -> Vec<u8> {
    let f = spot_features(texture, coverage, detector.sigma_texels, detector.median_half as usize);
    let (w, h) = (texture.width as usize, texture.height as usize);
    let (peaks, rel) = spot_peaks(&f.dark, &f.chroma, w, h, detector.peak_half as usize);
    (0..f.dark.len())
        .map(|i| {
            let searched = is_covered(coverage, i) && detector.support.get(i).is_some_and(|&s| s != 0);
            (searched && spot_decision(&f, &peaks, &rel, i, detector)) as u8
        })
        .collect()
}

/// §7.4.4: detects the spots of `texture` with `detector`, grows each detection by
/// `detector.peak_half` texels (the rim the half-strength detection leaves out) and fills them by push-pull from the remaining covered
/// texels. Returns the cleaned texture (texels outside the filled region unchanged)
/// and the filled region (1 = replaced). `coverage[i] ≥ 0.5` marks texels on the layout.
pub fn remove_spots(
    texture: &LinearImage,
    coverage: &[f32],
    detector: &SpotDetector,
) -> Result<(LinearImage, Vec<u8>), AgeError> {
    let (w, h) = (texture.width as usize, texture.height as usize);
    if coverage.len() != w * h || detector.support.len() != w * h {
        return Err(AgeError::Invalid(format!(
            "spot removal: the {}×{} texture ({} texels) needs a coverage mask and a detector support of the \
             same size, got {} and {}",
            texture.width,
            texture.height,
            w * h,
            coverage.len(),
            detector.support.len()
        )));
    }
    let detection = detect_spots(texture, coverage, detector);
    let dilation = detector.peak_half as usize;
    let mut region = vec![0u8; w * h];
    for i in (0..w * h).filter(|&i| detection[i] != 0) {
        let (x, y) = (i % w, i / w);
        for yy in y.saturating_sub(dilation)..=(y + dilation).min(h - 1) {
            for xx in x.saturating_sub(dilation)..=(x + dilation).min(w - 1) {
                let j = yy * w + xx;
                region[j] = is_covered(coverage, j) as u8;
            }
        }
    }
    if region.iter().all(|&r| r == 0) {
        return Ok((texture.clone(), region));
    }
    // Off-layout texels hold padding: neither source nor target of the fill.
    let known: Vec<f32> =
        (0..w * h).map(|i| if region[i] == 0 && is_covered(coverage, i) { 1.0 } else { 0.0 }).collect();
    let filled = push_pull_fill(texture, &known)?;
    let mut out = texture.clone();
    for (i, p) in out.pixels.iter_mut().enumerate() {
        if region[i] != 0 {
            *p = filled.pixels[i];
        }
    }
    Ok((out, region))
}

/// Separable Gaussian blur (clamped borders).
fn gaussian(image: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let kernel: Vec<f32> = (-r..=r).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let pass = |src: &[f32], horizontal: bool| {
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
            let y = y as i64;
            for (x, o) in row.iter_mut().enumerate() {
                let x = x as i64;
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
                *o = acc;
            }
        });
        out
    };
    pass(&pass(image, true), false)
}

// ---------------------------------------------------------------------------------
// Synthesis (§7.1.2)

/// Options of [`add_spots`].
#[derive(Clone, Debug, PartialEq)]
pub struct SpotSynthesis {
    pub seed: u64,
    /// How far (σ) the density coefficients are drawn; 0 = the mean density.
    pub density_sigma: f32,
    /// Exemplars are chosen among those within this distance (cm) on the reference head.
    pub ball_cm: f32,
}

impl Default for SpotSynthesis {
    fn default() -> Self {
        Self { seed: 0, density_sigma: 0.0, ball_cm: 2.0 }
    }
}

/// One synthesised spot.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedSpot {
    /// Centre in texel coordinates (texel centres at +0.5).
    pub texel: [f32; 2],
    pub radius_texels: f32,
    /// Target mean colour (linear RGB) from the colour model.
    pub colour: [f32; 3],
    /// Texels the cloning may have changed: `[x0, y0, x1, y1)`.
    pub region: [u32; 4],
}

/// Largest half side of a cloned patch (texels): patches stay ≤ 41².
const MAX_HALF: usize = 20;
/// Smallest spot radius drawn (texels).
const MIN_RADIUS_TEXELS: f32 = 0.5;
const LOG_FLOOR: f32 = 1e-5;
/// SOR stops when no log value moves more than this (1e-5 ≈ 0.001 % in linear).
const SWEEP_TOLERANCE: f32 = 1e-5;
const MAX_SWEEPS: usize = 2000;

/// An exemplar prepared for cloning: per-texel log contrast against its own tone.
struct Source {
    size: usize,
    /// `size²` × RGB: ln(patch) − ln(tone).
    contrast: Vec<[f32; 3]>,
    /// ln(colour) − ln(tone) per channel (the mean spot darkening).
    offset: [f32; 3],
    /// Spot radius measured in patch texels (half-darkness area).
    radius: f32,
}

fn luminance(p: [f32; 3]) -> f32 {
    DETECTOR_WEIGHTS[0] * p[0] + DETECTOR_WEIGHTS[1] * p[1] + DETECTOR_WEIGHTS[2] * p[2]
}

fn ln3(p: [f32; 3]) -> [f32; 3] {
    p.map(|c| c.max(LOG_FLOOR).ln())
}

impl Source {
    fn from_exemplar(e: &SpotExemplar) -> Option<Source> {
        let size = e.patch_size as usize;
        if size < 3 || e.patch.len() != size * size || e.patch.iter().flatten().any(|c| !c.is_finite()) {
            return None;
        }
        let tone = ln3(e.tone);
        let contrast: Vec<[f32; 3]> = e
            .patch
            .iter()
            .map(|&p| {
                let l = ln3(p);
                [l[0] - tone[0], l[1] - tone[1], l[2] - tone[2]]
            })
            .collect();
        let colour = ln3(e.colour);
        let offset = [colour[0] - tone[0], colour[1] - tone[1], colour[2] - tone[2]];
        // The patch is centred on the barycentre texel: its darkest texel near the
        // centre sets the half-darkness level whose area gives the radius.
        let base = luminance(e.tone).max(LOG_FLOOR).ln();
        let dark: Vec<f32> = e.patch.iter().map(|&p| base - luminance(p).max(LOG_FLOOR).ln()).collect();
        let c = size / 2;
        let mut peak = 0.0f32;
        for y in c - 1..=c + 1 {
            for x in c - 1..=c + 1 {
                peak = peak.max(dark[y * size + x]);
            }
        }
        let radius = if peak > 0.0 {
            let n = dark.iter().filter(|&&d| d >= 0.5 * peak).count();
            ((n as f32 / std::f32::consts::PI).sqrt()).max(MIN_RADIUS_TEXELS)
        } else {
            size as f32 / 4.0
        };
        Some(Source { size, contrast, offset, radius })
    }

    /// A Gaussian dark disc, for models whose exemplars carry no patches.
    fn synthetic() -> Source {
        let (size, sigma, depth) = (9usize, 1.5f32, 0.5f32);
        let c = (size / 2) as f32;
        let contrast: Vec<[f32; 3]> = (0..size * size)
            .map(|i| {
                let (x, y) = ((i % size) as f32 - c, (i / size) as f32 - c);
                let d = -depth * (-(x * x + y * y) / (2.0 * sigma * sigma)).exp();
                [d * 0.8, d * 0.9, d]
            })
            .collect();
        // Mean darkening over the half-depth disc (r ≤ σ·√(2 ln 2)) is about 0.72·depth.
        let mean = -0.72 * depth;
        Source { size, contrast, offset: [mean * 0.8, mean * 0.9, mean], radius: sigma * 1.18 }
    }

    /// Bilinear sample of the contrast at patch coordinates (clamped to the patch).
    fn sample(&self, u: f32, v: f32) -> [f32; 3] {
        let max = (self.size - 1) as f32;
        let (u, v) = (u.clamp(0.0, max), v.clamp(0.0, max));
        let (x0, y0) = (u.floor() as usize, v.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.size - 1), (y0 + 1).min(self.size - 1));
        let (tx, ty) = (u - x0 as f32, v - y0 as f32);
        let at = |x: usize, y: usize| self.contrast[y * self.size + x];
        let (a, b, c, d) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
        std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * tx;
            let bottom = c[k] + (d[k] - c[k]) * tx;
            top + (bottom - top) * ty
        })
    }
}

/// Lower-triangular `L` with `L Lᵀ = a` for a symmetric positive semi-definite `a`
/// (`n × n`, row-major); directions of zero variance get a zero column.
fn cholesky_psd(a: &[f64], n: usize) -> Vec<f64> {
    let mut l = vec![0.0f64; n * n];
    for j in 0..n {
        let d = a[j * n + j] - (0..j).map(|k| l[j * n + k] * l[j * n + k]).sum::<f64>();
        if d.is_nan() || d <= 1e-12 {
            continue;
        }
        let d = d.sqrt();
        l[j * n + j] = d;
        for i in j + 1..n {
            let s = a[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>();
            l[i * n + j] = s / d;
        }
    }
    l
}

/// `L z` for a standard normal `z`.
fn correlated_normal(l: &[f64], n: usize, rng: &mut SpotRng) -> Vec<f64> {
    let z: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    (0..n).map(|i| (0..=i).map(|k| l[i * n + k] * z[k]).sum()).collect()
}

/// Index `i` with `cumulative[i − 1] ≤ u·total < cumulative[i]`.
fn pick(cumulative: &[f64], rng: &mut SpotRng) -> usize {
    let total = cumulative.last().copied().unwrap_or(0.0);
    let u = rng.uniform() * total;
    cumulative.partition_point(|&c| c <= u).min(cumulative.len().saturating_sub(1))
}

fn cumulative(weights: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut acc = 0.0;
    weights
        .map(|w| {
            acc += if w > 0.0 && w.is_finite() { w } else { 0.0 };
            acc
        })
        .collect()
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn finite3(p: [f32; 3]) -> bool {
    p.iter().all(|c| c.is_finite())
}

/// Mean 3D distance (cm) from texel `i` to its valid 4-neighbours; `None` when none is.
fn local_cm_per_texel(positions: &[[f32; 3]], w: usize, h: usize, i: usize) -> Option<f32> {
    let p = positions[i];
    if !finite3(p) {
        return None;
    }
    let (x, y) = (i % w, i / w);
    let mut neighbours = Vec::with_capacity(4);
    if x > 0 {
        neighbours.push(i - 1);
    }
    if x + 1 < w {
        neighbours.push(i + 1);
    }
    if y > 0 {
        neighbours.push(i - w);
    }
    if y + 1 < h {
        neighbours.push(i + w);
    }
    let d: Vec<f32> =
        neighbours.into_iter().filter(|&j| finite3(positions[j])).map(|j| distance(p, positions[j])).collect();
    (!d.is_empty()).then(|| d.iter().sum::<f32>() / d.len() as f32).filter(|&s| s > 0.0)
}

/// Pigment spots by example (§7.1.2) into `texture`: `count` centres drawn i.i.d. from
/// the density model (mean, or drawn `density_sigma` σ far) times the fraction of each
/// grid cell with `skin ≥ 0.5`, uniform over the skin texels of the drawn cell (the
/// inhomogeneous Poisson process given its count); radii from one histogram drawn from
/// the size model; target colours from the colour model given the ring-median skin
/// tone; the exemplar with the nearest radius within `ball_cm` on the reference head
/// (`reference_positions`, one per texel, non-finite off the layout), its log contrast
/// rescaled to the target darkening and cloned by Poisson image editing of the log
/// texture over the skin texels of its patch. Texels outside the returned regions, and
/// texels with `skin < 0.5`, are unchanged.
pub fn add_spots(
    texture: &mut LinearImage,
    skin: &[f32],
    model: &SpotModel,
    reference_positions: &[[f32; 3]],
    count: usize,
    options: &SpotSynthesis,
) -> Result<Vec<PlacedSpot>, AgeError> {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let n = w * h;
    if skin.len() != n || reference_positions.len() != n || texture.pixels.len() != n {
        return Err(AgeError::Invalid(format!(
            "spot synthesis: the {}×{} texture ({} texels) needs a skin weight and a reference position per \
             texel, got {} and {}",
            texture.width,
            texture.height,
            n,
            skin.len(),
            reference_positions.len()
        )));
    }
    let g = model.grid_size as usize;
    if g == 0 || model.density.dim as usize != g * g {
        return Err(AgeError::Invalid(format!(
            "spot model: density has dimension {} but the grid is {g}×{g}",
            model.density.dim
        )));
    }
    let bins = model.size.mean.len().min(model.size.bin_edges_cm.len());
    if bins == 0 || model.size.covariance.len() < model.size.mean.len().pow(2) {
        return Err(AgeError::Invalid(format!(
            "spot model: size model has {} bins, {} edges and {} covariance entries",
            model.size.mean.len(),
            model.size.bin_edges_cm.len(),
            model.size.covariance.len()
        )));
    }
    if count == 0 {
        return Ok(Vec::new());
    }
    let mut rng = SpotRng::new(options.seed);

    // Skin texels grouped by grid cell (counting sort keeps row-major order per cell).
    let cell_of = |i: usize| ((i / w) * g / h).min(g - 1) * g + ((i % w) * g / w).min(g - 1);
    let mut cell_texels = vec![0usize; g * g];
    let mut cell_skin = vec![0usize; g * g];
    for (i, &s) in skin.iter().enumerate() {
        let c = cell_of(i);
        cell_texels[c] += 1;
        cell_skin[c] += (s >= 0.5) as usize;
    }
    let total_skin: usize = cell_skin.iter().sum();
    if total_skin == 0 {
        return Err(AgeError::Invalid(format!(
            "spot synthesis: no texel of the {}×{} texture has skin weight ≥ 0.5",
            texture.width, texture.height
        )));
    }
    let mut start = vec![0usize; g * g + 1];
    for c in 0..g * g {
        start[c + 1] = start[c] + cell_skin[c];
    }
    let mut sorted = vec![0u32; total_skin];
    let mut fill = start.clone();
    for i in (0..n).filter(|&i| skin[i] >= 0.5) {
        let c = cell_of(i);
        sorted[fill[c]] = i as u32;
        fill[c] += 1;
    }

    // Density per cell, clipped at 0, times skin availability.
    let coefficients: Vec<f32> = if options.density_sigma > 0.0 {
        (0..model.density.std_dev.len()).map(|_| options.density_sigma * rng.normal() as f32).collect()
    } else {
        Vec::new()
    };
    let density = instance(&model.density, &coefficients);
    let availability = |c: usize| cell_skin[c] as f64 / cell_texels[c].max(1) as f64;
    let mut cells = cumulative((0..g * g).map(|c| density[c].max(0.0) as f64 * availability(c)));
    if cells.last().copied().unwrap_or(0.0) <= 0.0 {
        // No density where there is skin: spots anywhere on the skin.
        cells = cumulative((0..g * g).map(|c| cell_skin[c] as f64));
    }

    // One size histogram for the face (§7.1.1), drawn from the Gaussian.
    let nb = model.size.mean.len();
    let cov: Vec<f64> = model.size.covariance[..nb * nb].iter().map(|&c| c as f64).collect();
    let l = cholesky_psd(&cov, nb);
    let noise = correlated_normal(&l, nb, &mut rng);
    let mut hist: Vec<f64> = (0..bins).map(|b| (model.size.mean[b] as f64 + noise[b]).max(0.0)).collect();
    if hist.iter().sum::<f64>() <= 0.0 {
        hist = (0..bins).map(|b| (model.size.mean[b] as f64).max(0.0)).collect();
    }
    if hist.iter().sum::<f64>() <= 0.0 {
        hist = vec![1.0; bins];
    }
    let hist = cumulative(hist.into_iter());

    let colour_model = &model.colour;
    let residual: Vec<f64> = colour_model.residual_covariance.iter().flatten().map(|&c| c as f64).collect();
    let colour_l = cholesky_psd(&residual, 3);

    let sources: Vec<(usize, Source)> =
        model.exemplars.iter().enumerate().filter_map(|(k, e)| Source::from_exemplar(e).map(|s| (k, s))).collect();
    let synthetic = Source::synthetic();

    // Texel size fallback where the neighbourhood is off the layout.
    let stride = (total_skin / 4096).max(1);
    let mut scales: Vec<f32> = sorted
        .iter()
        .step_by(stride)
        .filter_map(|&i| local_cm_per_texel(reference_positions, w, h, i as usize))
        .collect();
    let fallback_scale = if scales.is_empty() { 0.1 } else { median(&mut scales) };

    let mut placed = Vec::with_capacity(count);
    let mut log_texture: Vec<[f32; 3]> = texture.pixels.iter().map(|&p| ln3(p)).collect();
    for _ in 0..count {
        let c = pick(&cells, &mut rng);
        let members = &sorted[start[c]..start[c + 1]];
        let i = members[(rng.uniform() * members.len() as f64) as usize % members.len()] as usize;
        let centre = [(i % w) as f32 + rng.uniform() as f32, (i / w) as f32 + rng.uniform() as f32];

        let b = pick(&hist, &mut rng);
        let lo = model.size.bin_edges_cm[b].max(0.0);
        let hi = model.size.bin_edges_cm.get(b + 1).copied().filter(|_| b + 1 < bins).unwrap_or(1.5 * lo);
        let radius_cm = lo + rng.uniform() as f32 * (hi - lo).max(0.0);
        let scale = local_cm_per_texel(reference_positions, w, h, i).unwrap_or(fallback_scale);
        let radius_texels = (radius_cm / scale).max(MIN_RADIUS_TEXELS);

        let tone = ring_median(texture, skin, centre, radius_texels);
        let e = correlated_normal(&colour_l, 3, &mut rng);
        let target: [f32; 3] = std::array::from_fn(|k| {
            let a = colour_model.a[k];
            let v = a[0] * tone[0] + a[1] * tone[1] + a[2] * tone[2] + colour_model.b[k] + e[k] as f32;
            v.max(LOG_FLOOR)
        });

        let position = reference_positions[i];
        let source = choose(&sources, &model.exemplars, position, radius_cm, options.ball_cm).unwrap_or(&synthetic);
        let (region, radius_texels) =
            clone_spot(texture, &mut log_texture, skin, source, centre, radius_texels, tone, target);
        placed.push(PlacedSpot { texel: centre, radius_texels, colour: target, region });
    }
    Ok(placed)
}

/// Median colour of the skin texels between 1.5 and 4.5 texels beyond `radius`
/// (the builder's tone ring); wider rings, then the centre texel, when too few.
fn ring_median(texture: &LinearImage, skin: &[f32], centre: [f32; 2], radius: f32) -> [f32; 3] {
    let (w, h) = (texture.width as i64, texture.height as i64);
    for (r0, r1) in [(radius + 1.5, radius + 4.5), (radius + 1.5, radius + 12.0)] {
        let mut values: [Vec<f32>; 3] = Default::default();
        let reach = r1.ceil() as i64;
        let (ix, iy) = (centre[0].floor() as i64, centre[1].floor() as i64);
        for y in (iy - reach).max(0)..=(iy + reach).min(h - 1) {
            for x in (ix - reach).max(0)..=(ix + reach).min(w - 1) {
                let d = ((x as f32 + 0.5 - centre[0]).powi(2) + (y as f32 + 0.5 - centre[1]).powi(2)).sqrt();
                let i = (y * w + x) as usize;
                if d < r0 || d > r1 || skin[i] < 0.5 {
                    continue;
                }
                for (list, &v) in values.iter_mut().zip(&texture.pixels[i]) {
                    list.push(v);
                }
            }
        }
        if values[0].len() >= 4 {
            return [median(&mut values[0]), median(&mut values[1]), median(&mut values[2])];
        }
    }
    let (x, y) = ((centre[0] as i64).clamp(0, w - 1), (centre[1] as i64).clamp(0, h - 1));
    texture.pixels[(y * w + x) as usize]
}

/// The exemplar with the nearest radius among those within `ball_cm` of `position`,
/// else the nearest in position (any, when `position` is off the layout).
fn choose<'a>(
    sources: &'a [(usize, Source)],
    exemplars: &[SpotExemplar],
    position: [f32; 3],
    radius_cm: f32,
    ball_cm: f32,
) -> Option<&'a Source> {
    let by_radius = |a: &&(usize, Source)| (exemplars[a.0].radius_cm - radius_cm).abs();
    if finite3(position) {
        let within = sources
            .iter()
            .filter(|(k, _)| distance(exemplars[*k].position, position) <= ball_cm)
            .min_by(|a, b| by_radius(a).total_cmp(&by_radius(b)));
        if let Some((_, s)) = within {
            return Some(s);
        }
        let d = |a: &&(usize, Source)| {
            let d = distance(exemplars[a.0].position, position);
            if d.is_finite() {
                d
            } else {
                f32::INFINITY
            }
        };
        return sources.iter().min_by(|a, b| d(a).total_cmp(&d(b))).map(|(_, s)| s);
    }
    sources.iter().min_by(|a, b| by_radius(a).total_cmp(&by_radius(b))).map(|(_, s)| s)
}

/// Clones `source`, scaled to `radius_texels` and recoloured to darken `tone` into
/// `target`, at `centre`: Poisson image editing of the log texture (Δf = Δg inside the
/// patch's skin texels, f fixed on the rest) by SOR. Returns the patch region and the
/// radius actually used (the patch is capped at `MAX_HALF`).
#[allow(clippy::too_many_arguments)]
fn clone_spot(
    texture: &mut LinearImage,
    log_texture: &mut [[f32; 3]],
    skin: &[f32],
    source: &Source,
    centre: [f32; 2],
    radius_texels: f32,
    tone: [f32; 3],
    target: [f32; 3],
) -> ([u32; 4], f32) {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let mut s = radius_texels / source.radius;
    let mut half = (s * source.size as f32 * 0.5).ceil() as usize;
    if half > MAX_HALF {
        half = MAX_HALF;
        s = MAX_HALF as f32 / (source.size as f32 * 0.5);
    }
    let half = half.max(2);
    let (tl, gl) = (ln3(tone), ln3(target));
    // Per-channel gain of the exemplar's log contrast: its mean darkening becomes the
    // target's; channels the exemplar barely darkens follow its luminance contrast.
    let lum_offset = (source.offset.iter().sum::<f32>() / 3.0).min(-1e-3);
    let gains: [(f32, bool); 3] = std::array::from_fn(|k| {
        let want = gl[k] - tl[k];
        if source.offset[k] < -0.01 {
            ((want / source.offset[k]).clamp(0.0, 8.0), false)
        } else {
            ((want / lum_offset).clamp(-8.0, 8.0), true)
        }
    });

    let (cx, cy) = (centre[0].floor() as i64, centre[1].floor() as i64);
    let (x0, y0) = ((cx - half as i64).max(0) as usize, (cy - half as i64).max(0) as usize);
    let (x1, y1) = (((cx + half as i64 + 1).min(w as i64)) as usize, ((cy + half as i64 + 1).min(h as i64)) as usize);
    let region = [x0 as u32, y0 as u32, x1 as u32, y1 as u32];
    if x0 >= x1 || y0 >= y1 {
        return (region, s * source.radius);
    }
    let (rw, rh) = (x1 - x0, y1 - y0);
    let c = (source.size / 2) as f32;
    // Guidance g over the whole square; unknowns on its interior skin texels.
    let mut guide = vec![[0.0f32; 3]; rw * rh];
    let mut inside = vec![false; rw * rh];
    for y in y0..y1 {
        for x in x0..x1 {
            let j = (y - y0) * rw + (x - x0);
            let (dx, dy) = (x as f32 + 0.5 - centre[0], y as f32 + 0.5 - centre[1]);
            let q = source.sample(c + dx / s, c + dy / s);
            let lum = (q[0] + q[1] + q[2]) / 3.0;
            guide[j] = std::array::from_fn(|k| if gains[k].1 { lum * gains[k].0 } else { q[k] * gains[k].0 });
            let interior = (x as i64 - cx).unsigned_abs() < half as u64 && (y as i64 - cy).unsigned_abs() < half as u64;
            inside[j] = interior && skin[y * w + x] >= 0.5;
        }
    }
    let unknowns: Vec<usize> = (0..rw * rh).filter(|&j| inside[j]).collect();
    if unknowns.is_empty() {
        return (region, s * source.radius);
    }
    let mut f: Vec<[f32; 3]> = (0..rw * rh)
        .map(|j| {
            let i = (y0 + j / rw) * w + x0 + j % rw;
            let base = log_texture[i];
            if inside[j] {
                std::array::from_fn(|k| base[k] + guide[j][k])
            } else {
                base
            }
        })
        .collect();
    let side = rw.max(rh) as f32;
    let omega = 2.0 / (1.0 + (std::f32::consts::PI / (side + 1.0)).sin());
    // Per unknown: its in-image neighbours (off-image ones dropped: Neumann) and the
    // guidance divergence Σ_q (g_j − g_q).
    let stencil: Vec<(usize, [usize; 4], usize, [f32; 3])> = unknowns
        .iter()
        .map(|&j| {
            let (lx, ly) = (j % rw, j / rw);
            let mut neighbours = [j; 4];
            let mut count = 0;
            for (ok, q) in
                [(lx > 0, j.wrapping_sub(1)), (lx + 1 < rw, j + 1), (ly > 0, j.wrapping_sub(rw)), (ly + 1 < rh, j + rw)]
            {
                if ok {
                    neighbours[count] = q;
                    count += 1;
                }
            }
            let div = std::array::from_fn(|k| neighbours[..count].iter().map(|&q| guide[j][k] - guide[q][k]).sum());
            (j, neighbours, count, div)
        })
        .filter(|s| s.2 > 0)
        .collect();
    for _ in 0..MAX_SWEEPS {
        let mut change = 0.0f32;
        for &(j, neighbours, count, div) in &stencil {
            for k in 0..3 {
                let sum: f32 = neighbours[..count].iter().map(|&q| f[q][k]).sum();
                let delta = omega * ((sum + div[k]) / count as f32 - f[j][k]);
                f[j][k] += delta;
                change = change.max(delta.abs());
            }
        }
        if change < SWEEP_TOLERANCE {
            break;
        }
    }
    for &j in &unknowns {
        let i = (y0 + j / rw) * w + x0 + j % rw;
        log_texture[i] = f[j];
        texture.pixels[i] = f[j].map(f32::exp);
    }
    (region, s * source.radius)
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::details::{SpotColourModel, SpotCountModel, SpotSizeModel};
    use faceage_formats::model::LinearModel;

    const TONE: [f32; 3] = [0.6, 0.45, 0.35];
    const CM_PER_TEXEL: f32 = 0.05;

    /// A 9×9 exemplar: a Gaussian darkening (σ = 1.5 texels) of `TONE`.
    fn exemplar(position: [f32; 3], depth: f32) -> SpotExemplar {
        let size = 9usize;
        let profile = |i: usize| {
            let (x, y) = ((i % size) as f32 - 4.0, (i / size) as f32 - 4.0);
            (-(x * x + y * y) / (2.0 * 1.5 * 1.5)).exp()
        };
        let patch: Vec<[f32; 3]> = (0..size * size)
            .map(|i| std::array::from_fn(|k| TONE[k] * (-depth * profile(i) * [0.8, 0.9, 1.0][k]).exp()))
            .collect();
        let spot: Vec<usize> = (0..size * size).filter(|&i| profile(i) >= 0.5).collect();
        let colour = std::array::from_fn(|k| spot.iter().map(|&i| patch[i][k]).sum::<f32>() / spot.len() as f32);
        SpotExemplar {
            uv: [0.5, 0.5],
            position,
            radius_cm: (spot.len() as f32 / std::f32::consts::PI).sqrt() * CM_PER_TEXEL,
            colour,
            tone: TONE,
            patch_size: size as u32,
            patch,
        }
    }

    fn model(grid: u32, density: Vec<f32>) -> SpotModel {
        let cells = (grid * grid) as usize;
        assert_eq!(density.len(), cells);
        SpotModel {
            sigma_cm: 0.5,
            grid_size: grid,
            cell_area_cm2: vec![1.0; cells],
            density: LinearModel { dim: cells as u32, mean: density, components: Vec::new(), std_dev: Vec::new() },
            size: SpotSizeModel {
                bin_edges_cm: vec![0.05, 0.1, 0.15],
                mean: vec![0.3, 0.5, 0.2],
                covariance: vec![0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.01],
            },
            colour: SpotColourModel {
                a: [[0.7, 0.0, 0.0], [0.0, 0.65, 0.0], [0.0, 0.0, 0.6]],
                b: [0.0; 3],
                residual_covariance: [[1e-6, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e-6]],
            },
            count: SpotCountModel {
                slope: 1.5,
                intercept: 100.0,
                residual_sd: 10.0,
                age_min: 20.0,
                age_max: 80.0,
                single_area_pmf: Vec::new(),
            },
            exemplars: vec![exemplar([1.0, 1.0, 0.0], 0.5), exemplar([3.0, 3.0, 0.0], 0.7)],
            training_scans: 10,
            detector: SpotDetector {
                sigma_texels: 1.5,
                median_half: 4,
                peak_half: 2,
                darkness: 0.05,
                blob: 0.01,
                relative: 0.0,
                // The test blobs are grey: no colour test.
                chroma: -1.0,
                training_f1: 1.0,
                support: Vec::new(),
            },
        }
    }

    /// A flat head (0.05 cm per texel) and a texture with a gentle ramp; skin is off
    /// in a left band and an "eye" disc.
    fn scene(w: u32, h: u32) -> (LinearImage, Vec<f32>, Vec<[f32; 3]>) {
        let mut tex = LinearImage::filled(w, h, TONE);
        let mut skin = vec![1.0f32; (w * h) as usize];
        let mut positions = vec![[0.0f32; 3]; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                tex.pixels[i] = TONE.map(|c| c * (1.0 + 0.001 * x as f32 - 0.0005 * y as f32));
                positions[i] = [x as f32 * CM_PER_TEXEL, y as f32 * CM_PER_TEXEL, 0.0];
                let eye = (x as f32 - 60.0).powi(2) + (y as f32 - 30.0).powi(2) < 64.0;
                if x < 24 || eye {
                    skin[i] = 0.0;
                }
            }
        }
        (tex, skin, positions)
    }

    fn options(seed: u64) -> SpotSynthesis {
        SpotSynthesis { seed, ..SpotSynthesis::default() }
    }

    #[test]
    fn exact_count_only_on_skin_and_non_skin_untouched() {
        let (mut tex, skin, positions) = scene(96, 96);
        let before = tex.clone();
        let m = model(4, vec![1.0; 16]);
        let placed = add_spots(&mut tex, &skin, &m, &positions, 150, &options(3)).expect("spots");
        assert_eq!(placed.len(), 150);
        for p in &placed {
            let i = p.texel[1].floor() as usize * 96 + p.texel[0].floor() as usize;
            assert!(skin[i] >= 0.5, "spot at {:?} on skin {}", p.texel, skin[i]);
        }
        for (i, &s) in skin.iter().enumerate() {
            if s < 0.5 {
                assert_eq!(tex.pixels[i], before.pixels[i], "non-skin texel {i} changed");
            }
        }
        assert_ne!(tex, before);
        let mut none = vec![0.0f32; skin.len()];
        assert!(add_spots(&mut tex, &none, &m, &positions, 5, &options(3)).is_err());
        none.truncate(10);
        assert!(add_spots(&mut tex, &none, &m, &positions, 5, &options(3)).is_err());
    }

    #[test]
    fn mean_count_follows_the_slope() {
        let m = model(2, vec![1.0; 4]);
        assert_eq!(spots_to_add(&m, 50.0, 30.0), 0.0);
        for (from, to) in [(30.0f32, 70.0f32), (40.0, 42.0)] {
            let mean = spots_to_add(&m, from, to);
            assert!((mean - 1.5 * (to - from) as f64).abs() < 1e-9);
            let trials = 2000;
            let mut rng = SpotRng::new(11);
            let draws: Vec<f64> = (0..trials).map(|_| draw_count(mean, &mut rng) as f64).collect();
            let avg = draws.iter().sum::<f64>() / trials as f64;
            let var = draws.iter().map(|d| (d - avg).powi(2)).sum::<f64>() / (trials - 1) as f64;
            let sd_of_mean = (mean / trials as f64).sqrt();
            assert!((avg - mean).abs() < 3.0 * sd_of_mean, "mean {avg} vs {mean}");
            // Poisson: variance = mean (the sample variance's SD is about mean·√(2/n)).
            assert!((var - mean).abs() < 4.0 * mean * (2.0 / trials as f64).sqrt() + 0.1, "variance {var} vs {mean}");
        }
    }

    #[test]
    fn density_decides_the_cells() {
        let (tex, skin, positions) = scene(96, 96);
        // All mass in cell (col 2, row 1): texels x ∈ [48, 72), y ∈ [24, 48).
        let mut d = vec![0.0f32; 16];
        d[4 + 2] = 10.0;
        let placed = add_spots(&mut tex.clone(), &skin, &model(4, d), &positions, 40, &options(5)).expect("spots");
        assert!(placed.iter().all(|p| (48.0..72.0).contains(&p.texel[0]) && (24.0..48.0).contains(&p.texel[1])));
        // 3 : 1 between two fully skin cells, (col 3, row 3) and (col 1, row 2).
        let mut d = vec![0.0f32; 16];
        d[12 + 3] = 3.0;
        d[8 + 1] = 1.0;
        let m = model(4, d);
        let n = 400;
        let placed = add_spots(&mut tex.clone(), &skin, &m, &positions, n, &options(6)).expect("spots");
        let first = placed.iter().filter(|p| p.texel[0] >= 72.0 && p.texel[1] >= 72.0).count();
        let second =
            placed.iter().filter(|p| (24.0..48.0).contains(&p.texel[0]) && (48.0..72.0).contains(&p.texel[1])).count();
        assert_eq!(first + second, n);
        let sd = (n as f64 * 0.75 * 0.25).sqrt();
        assert!((first as f64 - 0.75 * n as f64).abs() < 3.0 * sd, "{first} of {n} in the heavy cell");
    }

    #[test]
    fn same_seed_same_texture() {
        let (tex, skin, positions) = scene(96, 96);
        let m = model(4, vec![1.0; 16]);
        let run = |seed: u64, sigma: f32| {
            let mut t = tex.clone();
            let opts = SpotSynthesis { seed, density_sigma: sigma, ..SpotSynthesis::default() };
            let placed = add_spots(&mut t, &skin, &m, &positions, 30, &opts).expect("spots");
            (t, placed)
        };
        assert_eq!(run(9, 0.0), run(9, 0.0));
        assert_eq!(run(9, 1.0), run(9, 1.0));
        assert_ne!(run(9, 0.0).0, run(10, 0.0).0);
    }

    #[test]
    fn a_cloned_spot_darkens_its_centre_and_stays_in_its_patch() {
        let (mut tex, skin, positions) = scene(96, 96);
        let before = tex.clone();
        let mut d = vec![0.0f32; 16];
        d[8 + 2] = 1.0;
        let placed = add_spots(&mut tex, &skin, &model(4, d), &positions, 1, &options(2)).expect("spot");
        let p = &placed[0];
        let [x0, y0, x1, y1] = p.region;
        assert!(x1 - x0 <= 41 && y1 - y0 <= 41);
        for y in 0..96u32 {
            for x in 0..96u32 {
                if !(x0..x1).contains(&x) || !(y0..y1).contains(&y) {
                    assert_eq!(tex.get(x, y), before.get(x, y), "texel ({x}, {y}) outside {:?} changed", p.region);
                }
            }
        }
        let (cx, cy) = (p.texel[0] as u32, p.texel[1] as u32);
        let (now, was) = (tex.get(cx, cy), before.get(cx, cy));
        // Target darkening is A = diag(0.7, 0.65, 0.6) of the tone; the centre is at
        // least as dark as the spot's mean.
        for k in 0..3 {
            let ratio = now[k] / was[k];
            assert!(ratio < p.colour[k] / was[k] * 1.05 && ratio > 0.2, "channel {k}: ratio {ratio}, {p:?}");
        }
        // The patch border is the receiver's, and the ring around the spot is skin.
        let ring = before.get(x0, cy);
        assert_eq!(tex.get(x0, cy), ring);
    }

    /// Dark Gaussian blobs (σ = 1.5 texels, darkening `depth`) on a ramp.
    fn blobs(w: u32, h: u32, centres: &[(f32, f32)], depth: f32) -> (LinearImage, LinearImage) {
        let mut clean = LinearImage::filled(w, h, TONE);
        for y in 0..h {
            for x in 0..w {
                clean.set(x, y, TONE.map(|c| c * (1.0 + 0.003 * x as f32 - 0.002 * y as f32)));
            }
        }
        let mut spotted = clean.clone();
        for (i, p) in spotted.pixels.iter_mut().enumerate() {
            let (x, y) = ((i as u32 % w) as f32 + 0.5, (i as u32 / w) as f32 + 0.5);
            let g: f32 = centres.iter().map(|&(cx, cy)| (-((x - cx).powi(2) + (y - cy).powi(2)) / 4.5).exp()).sum();
            *p = p.map(|c| c * (1.0 - depth * g.min(1.0)));
        }
        (clean, spotted)
    }

    #[test]
    fn remove_spots_restores_the_skin() {
        let (w, h) = (80u32, 72u32);
        let centres = [(12.5, 14.5), (40.0, 20.0), (60.5, 50.5), (25.0, 55.0), (66.0, 12.0)];
        let (clean, spotted) = blobs(w, h, &centres, 0.45);
        let coverage = vec![1.0f32; (w * h) as usize];
        let mut detector = model(2, vec![0.0; 4]).detector;
        detector.support = vec![1; (w * h) as usize];
        let (cleaned, region) = remove_spots(&spotted, &coverage, &detector).expect("removal");
        let err = |a: &LinearImage| {
            a.pixels
                .iter()
                .zip(&clean.pixels)
                .map(|(p, q)| (0..3).map(|k| (p[k] / q[k] - 1.0).abs()).fold(0.0, f32::max))
                .fold(0.0, f32::max)
        };
        assert!(err(&spotted) > 0.4);
        assert!(err(&cleaned) < 0.03, "relative error after removal {}", err(&cleaned));
        for &(cx, cy) in &centres {
            assert_eq!(region[cy as usize * w as usize + cx as usize], 1);
        }
        // No spots, nothing filled; texels outside the region are untouched.
        let (same, none) = remove_spots(&clean, &coverage, &detector).expect("removal");
        assert!(none.iter().all(|&r| r == 0) && same == clean);
        for (i, &r) in region.iter().enumerate() {
            if r == 0 {
                assert_eq!(cleaned.pixels[i], spotted.pixels[i]);
            }
        }
        assert!(remove_spots(&spotted, &coverage[1..], &detector).is_err());
    }

    #[test]
    fn synthesised_spots_are_found_by_the_detector_and_removed() {
        let (mut tex, skin, positions) = scene(96, 96);
        let before = tex.clone();
        let m = model(4, vec![1.0; 16]);
        let placed = add_spots(&mut tex, &skin, &m, &positions, 12, &options(21)).expect("spots");
        let mut detector = m.detector.clone();
        detector.support = skin.iter().map(|&s| (s >= 0.5) as u8).collect();
        let (cleaned, region) = remove_spots(&tex, &skin, &detector).expect("removal");
        let found = placed.iter().filter(|p| region[p.texel[1] as usize * 96 + p.texel[0] as usize] != 0).count();
        assert!(found * 10 >= placed.len() * 9, "{found} of {} spots detected", placed.len());
        let err = |a: &LinearImage| {
            a.pixels.iter().zip(&before.pixels).map(|(p, q)| (p[2] / q[2] - 1.0).abs()).fold(0.0f32, f32::max)
        };
        assert!(err(&tex) > 0.2, "spots darken blue by {}", err(&tex));
        assert!(err(&cleaned) < 0.5 * err(&tex), "after removal {} (before {})", err(&cleaned), err(&tex));
    }

    /// Timing: `cargo test -p faceage --release --lib details::spots::tests::timing -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing"]
    fn timing() {
        let (w, h) = (1024u32, 1024u32);
        let (_, spotted) = blobs(w, h, &[(100.0, 100.0), (500.0, 700.0)], 0.4);
        let mut tex = spotted.clone();
        let skin = vec![1.0f32; (w * h) as usize];
        let positions: Vec<[f32; 3]> =
            (0..w * h).map(|i| [(i % w) as f32 * 0.02, (i / w) as f32 * 0.02, 0.0]).collect();
        let m = model(16, vec![1.0; 256]);
        let t = std::time::Instant::now();
        let placed = add_spots(&mut tex, &skin, &m, &positions, 100, &options(1)).expect("spots");
        eprintln!("add_spots 1024², {} spots: {:?}", placed.len(), t.elapsed());
        // The 1024² windows (median half 16 over 4×4 block means) against the 256² ones.
        for (median_half, sigma) in [(4usize, 1.0f32), (16, 4.0)] {
            let t = std::time::Instant::now();
            let f = spot_features(&tex, &skin, sigma, median_half);
            eprintln!("spot_features 1024², median half {median_half}: {:?} ({})", t.elapsed(), f.dark.len());
        }
        let mut detector = m.detector.clone();
        detector.support = vec![1; (w * h) as usize];
        let t = std::time::Instant::now();
        let (_, region) = remove_spots(&tex, &skin, &detector).expect("removal");
        eprintln!(
            "remove_spots 1024²: {:?}, {} texels filled",
            t.elapsed(),
            region.iter().filter(|&&r| r != 0).count()
        );
    }
}
