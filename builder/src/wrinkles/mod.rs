//! The wrinkle model (thesis §6.1–6.2): a per-texel random-forest wrinkle detector in
//! UV texture space trained on the scans' wrinkle masks, its segmentation and soft
//! blending mask, and the propagation maps of eq 6.1–6.4 from the detections of all
//! scans.

pub mod features;
pub mod forest;
pub mod propagation;

use std::path::Path;
use std::time::Instant;

use faceage_formats::details::{WrinkleDetector, WrinkleModel, WrinkleNode, WrinkleTree};
use faceage_formats::image::LinearImage;
use faceage_formats::scan::{load_mask, load_texture, ScanFolder, ScanRecord};
use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::index::sample;
use rand::SeedableRng;
use rand_pcg::Pcg64;
use rayon::prelude::*;

use crate::phantom::fields::mix64;
use crate::phantom::texels::{Anatomy, TexelMap};
use crate::BuildError;
pub use forest::ForestOptions;
pub use propagation::WindowOptions;

/// Texel size of the 256² phantom layout the defaults were tuned at (cm).
pub const TUNED_CM_PER_TEXEL: f32 = 0.1065;

/// Options of the wrinkle model. Lengths are on the head surface (cm), converted to
/// texels with the layout's median cm per texel at training time, so that the detector
/// sees the same lines at every texture resolution.
#[derive(Clone, Debug, PartialEq)]
pub struct WrinkleOptions {
    /// Filter-bank scales (cm).
    pub scales_cm: Vec<f32>,
    /// Background scale of the local-contrast features (cm).
    pub background_cm: f32,
    pub forest: ForestOptions,
    /// Per scan, at most this many wrinkle and this many non-wrinkle training texels.
    pub samples_per_class: usize,
    /// Per scan, uniformly drawn covered texels on which the out-of-bag trees choose
    /// the threshold (the real class balance, unlike the training samples).
    pub calibration_pixels: usize,
    /// Segments smaller than this (cm²) are dropped.
    pub min_segment_cm2: f32,
    /// Fall-off width of the blending mask outside a segment (cm).
    pub falloff_cm: f32,
    /// Side of the stored propagation grids.
    pub grid_size: u32,
    pub windows: WindowOptions,
}

impl Default for WrinkleOptions {
    fn default() -> Self {
        // The former texel values at 256²: scales 0.7, 1, 1.6, 3.5, background 7,
        // segments of 3 texels, fall-off 2 texels.
        let c = TUNED_CM_PER_TEXEL;
        Self {
            scales_cm: [0.7, 1.0, 1.6, 3.5].iter().map(|s| s * c).collect(),
            background_cm: 7.0 * c,
            forest: ForestOptions::default(),
            samples_per_class: 2500,
            calibration_pixels: 5000,
            min_segment_cm2: 3.0 * c * c,
            falloff_cm: 2.0 * c,
            grid_size: 128,
            windows: WindowOptions::default(),
        }
    }
}

/// The options' lengths in texels of a layout of `cm_per_texel`.
#[derive(Clone, Debug, PartialEq)]
pub struct TexelScales {
    pub scales: Vec<f32>,
    pub background_scale: f32,
    pub min_segment: u32,
    pub falloff: f32,
}

impl WrinkleOptions {
    /// Lengths in texels, rounded to 0.01 texel (the defaults give the former values
    /// exactly at 256²); an unusable `cm_per_texel` is an error.
    pub fn in_texels(&self, cm_per_texel: f32) -> Result<TexelScales, BuildError> {
        if !(cm_per_texel.is_finite() && cm_per_texel > 0.0) {
            return Err(BuildError::Invalid(format!("wrinkle model: bad texel size {cm_per_texel} cm")));
        }
        let texels = |cm: f32| ((cm / cm_per_texel) * 100.0).round() / 100.0;
        let area = self.min_segment_cm2 / (cm_per_texel * cm_per_texel);
        Ok(TexelScales {
            scales: self.scales_cm.iter().map(|&s| texels(s)).collect(),
            background_scale: texels(self.background_cm),
            min_segment: if area.is_finite() { area.round().max(0.0) as u32 } else { 0 },
            falloff: texels(self.falloff_cm),
        })
    }
}

/// One scan's detection on the propagation grid.
#[derive(Clone, Debug)]
pub struct ScanDetection {
    pub id: String,
    pub age: f32,
    /// Fraction of detected wrinkle texels per grid cell.
    pub grid: Vec<f32>,
}

/// The model and what went into it.
pub struct WrinkleBuild {
    pub model: WrinkleModel,
    pub detections: Vec<ScanDetection>,
    /// Seconds spent on features and sampling, training, calibration, detection.
    pub seconds: [f64; 4],
}

/// Pixel-level detection scores.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DetectorScore {
    pub true_positives: u64,
    pub false_positives: u64,
    pub false_negatives: u64,
}

impl DetectorScore {
    pub fn precision(&self) -> f64 {
        self.true_positives as f64 / (self.true_positives + self.false_positives).max(1) as f64
    }
    pub fn recall(&self) -> f64 {
        self.true_positives as f64 / (self.true_positives + self.false_negatives).max(1) as f64
    }
    pub fn f1(&self) -> f64 {
        let d = 2 * self.true_positives + self.false_positives + self.false_negatives;
        2.0 * self.true_positives as f64 / d.max(1) as f64
    }
    fn add(&mut self, o: &Self) {
        self.true_positives += o.true_positives;
        self.false_positives += o.false_positives;
        self.false_negatives += o.false_negatives;
    }
}

fn bar(len: usize, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len as u64);
    if let Ok(style) =
        ProgressStyle::with_template(&format!("wrinkles: {what} [{{bar:40}}] {{pos}}/{{len}} {{elapsed}}"))
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// The texel map of the folder's reference head at the first scan's texture size.
pub fn texel_map(folder: &ScanFolder) -> Result<TexelMap, BuildError> {
    let first =
        folder.scans.first().ok_or_else(|| BuildError::Invalid("wrinkle model: the scan folder is empty".into()))?;
    let tex = load_texture(&folder.path_of(&first.texture))?;
    TexelMap::new(&folder.reference.mesh, &folder.reference.positions, tex.width, tex.height)
}

/// A named region of the reference head (soft weights, see [`Anatomy`]) on a `grid²` grid.
pub fn region_grid(folder: &ScanFolder, map: &TexelMap, region: &str, grid: u32) -> Result<Vec<f32>, BuildError> {
    let anatomy = Anatomy::new(map, &folder.reference.mesh, &folder.reference.positions);
    let weights = match region {
        "crows_feet" => &anatomy.crows_feet,
        "forehead" => &anatomy.forehead,
        "nasolabial" => &anatomy.nasolabial,
        "cheeks" => &anatomy.cheeks,
        "jowls" => &anatomy.jowls,
        "face" => &anatomy.face,
        other => return Err(BuildError::Invalid(format!("wrinkle model: unknown region {other:?}"))),
    };
    Ok(propagation::downsample(weights, map.width as usize, map.height as usize, grid as usize))
}

/// A scan's texture and wrinkle mask, checked against the texel map's size.
fn load_scan(folder: &ScanFolder, record: &ScanRecord, map: &TexelMap) -> Result<(LinearImage, Vec<u8>), BuildError> {
    let texture_path = folder.path_of(&record.texture);
    let texture = load_texture(&texture_path)?;
    check_size(&texture_path, &texture, map.width, map.height)?;
    let mask_path = record.wrinkle_mask.as_ref().ok_or_else(|| {
        BuildError::Invalid(format!(
            "wrinkle model: scan {} ({}) has no wrinkle mask; every scan needs one",
            record.id,
            folder.root.display()
        ))
    })?;
    let mask = load_mask(&folder.path_of(mask_path), map.width, map.height)?;
    Ok((texture, mask))
}

fn check_size(path: &Path, texture: &LinearImage, width: u32, height: u32) -> Result<(), BuildError> {
    if (texture.width, texture.height) != (width, height) {
        return Err(BuildError::Invalid(format!(
            "{}: texture is {}×{}, expected {width}×{height}",
            path.display(),
            texture.width,
            texture.height
        )));
    }
    Ok(())
}

fn features_of(texture: &LinearImage, scales: &[f32], background: f32) -> features::Features {
    let lum = features::log_luminance(texture);
    let mut f = features::feature_bank(&lum, texture.width as usize, texture.height as usize, scales, background);
    f.planes.extend(features::colour_planes(texture, background));
    f.planes.extend(features::fine_planes(texture, &lum, background));
    f
}

struct ScanSamples {
    rows: Vec<f32>,
    labels: Vec<u8>,
    calibration_rows: Vec<f32>,
    calibration_labels: Vec<u8>,
}

fn sample_scan(
    f: &features::Features,
    mask: &[u8],
    map: &TexelMap,
    options: &WrinkleOptions,
    index: usize,
) -> ScanSamples {
    let mut rng = Pcg64::seed_from_u64(mix64(options.forest.seed ^ mix64(0x5752_4B53 ^ index as u64)));
    let (pos, neg): (Vec<u32>, Vec<u32>) = map.covered.iter().partition(|&&i| mask[i as usize] == 1);
    let mut take = |from: &[u32], n: usize| -> Vec<u32> {
        if from.len() <= n {
            from.to_vec()
        } else {
            sample(&mut rng, from.len(), n).into_iter().map(|k| from[k]).collect()
        }
    };
    let nf = f.planes.len();
    let gather = |idx: &[u32], rows: &mut Vec<f32>, labels: &mut Vec<u8>| {
        let mut x = vec![0.0f32; nf];
        for &i in idx {
            f.row(i as usize, &mut x);
            rows.extend_from_slice(&x);
            labels.push(mask[i as usize]);
        }
    };
    let mut s = ScanSamples {
        rows: Vec::new(),
        labels: Vec::new(),
        calibration_rows: Vec::new(),
        calibration_labels: Vec::new(),
    };
    // Half the negatives from the darkest tenth (local contrast at the finest scale):
    // spots, pores and feature edges are what a wrinkle gets confused with.
    let mut dark = neg.clone();
    let contrast = &f.planes[features::PER_SCALE.len() - 1];
    dark.sort_by(|&a, &b| contrast[a as usize].total_cmp(&contrast[b as usize]));
    dark.truncate((neg.len() / 10).max(1).min(neg.len()));
    let half = options.samples_per_class / 2;
    let chosen: Vec<u32> = take(&pos, options.samples_per_class)
        .into_iter()
        .chain(take(&neg, options.samples_per_class - half))
        .chain(take(&dark, half))
        .collect();
    let calibration = take(&map.covered, options.calibration_pixels);
    gather(&chosen, &mut s.rows, &mut s.labels);
    gather(&calibration, &mut s.calibration_rows, &mut s.calibration_labels);
    s
}

/// Threshold with the best F1 on `(probability, label)` pairs, and that F1.
fn best_threshold(pairs: &[(f32, u8)]) -> (f32, f64) {
    let mut best = (0.5f32, -1.0f64);
    for k in 1..100 {
        let t = k as f32 / 100.0;
        let mut s = DetectorScore::default();
        for &(p, l) in pairs {
            match (p >= t, l == 1) {
                (true, true) => s.true_positives += 1,
                (true, false) => s.false_positives += 1,
                (false, true) => s.false_negatives += 1,
                _ => {}
            }
        }
        if s.f1() > best.1 {
            best = (t, s.f1());
        }
    }
    best
}

/// Builds the detector and the propagation maps from every scan of `folder` (each needs
/// a wrinkle mask of its texture's size).
pub fn build_wrinkles(folder: &ScanFolder, options: &WrinkleOptions) -> Result<WrinkleBuild, BuildError> {
    if let Some(r) = folder.scans.iter().find(|r| r.wrinkle_mask.is_none()) {
        return Err(BuildError::Invalid(format!(
            "wrinkle model: scan {} ({}) has no wrinkle mask; every scan needs one",
            r.id,
            folder.root.display()
        )));
    }
    let ages: Vec<f32> = folder.scans.iter().map(|r| r.age).collect();
    let gaps = propagation::window_gaps(&ages, &options.windows);
    if !gaps.is_empty() && !options.windows.allow_gaps {
        return Err(BuildError::Invalid(format!(
            "wrinkle model: no scan within ±{} years of age(s) {gaps:?} (allow gaps to build anyway)",
            options.windows.half_window
        )));
    }
    let map = texel_map(folder)?;
    let cm_per_texel = map.median_cm_per_texel();
    let texels = options.in_texels(cm_per_texel)?;
    let bad = |s: f32| s.is_nan() || s < 0.05;
    if texels.scales.is_empty() || texels.scales.iter().any(|&s| bad(s)) || bad(texels.background_scale) {
        return Err(BuildError::Invalid(format!(
            "wrinkle model: bad filter scales {:?} cm, background {} cm ({:?} and {} texels of {cm_per_texel} cm)",
            options.scales_cm, options.background_cm, texels.scales, texels.background_scale
        )));
    }
    let grid = options.grid_size.min(map.width).min(map.height).max(1);
    let started = Instant::now();
    let progress = bar(folder.scans.len(), "features");
    let per_scan = folder
        .scans
        .par_iter()
        .enumerate()
        .map(|(k, record)| {
            let (texture, mask) = load_scan(folder, record, &map)?;
            let f = features_of(&texture, &texels.scales, texels.background_scale);
            progress.inc(1);
            Ok(sample_scan(&f, &mask, &map, options, k))
        })
        .collect::<Result<Vec<_>, BuildError>>()?;
    progress.finish_and_clear();
    let nf = features::feature_count(&texels.scales);
    let mut samples = forest::Samples { features: nf, rows: Vec::new(), labels: Vec::new(), groups: Vec::new() };
    for (g, s) in per_scan.iter().enumerate() {
        samples.rows.extend_from_slice(&s.rows);
        samples.labels.extend_from_slice(&s.labels);
        samples.groups.extend(std::iter::repeat_n(g as u32, s.labels.len()));
    }
    if !samples.labels.contains(&1) {
        return Err(BuildError::Invalid("wrinkle model: no scan's wrinkle mask marks any texel".into()));
    }
    let t_features = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let trained = forest::train(&samples, folder.scans.len(), &options.forest);
    let t_train = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let (trees, out_of_bag) = (&trained.trees, &trained.out_of_bag);
    let pairs: Vec<(f32, u8)> = per_scan
        .par_iter()
        .enumerate()
        .flat_map_iter(|(g, s)| {
            let oob = |t: usize| out_of_bag[t][g];
            s.calibration_rows
                .chunks(nf)
                .zip(&s.calibration_labels)
                .filter_map(|(x, &l)| forest::predict(trees, x, Some(&oob)).map(|p| (p, l)))
                .collect::<Vec<_>>()
        })
        .collect();
    if pairs.is_empty() {
        return Err(BuildError::Numerical {
            stage: "wrinkle threshold",
            message: "no training scan was out of bag for any tree (too few scans or trees)".into(),
        });
    }
    let (threshold, oob_f1) = best_threshold(&pairs);
    let t_calibrate = started.elapsed().as_secs_f64();
    drop(per_scan);

    let detector = WrinkleDetector {
        width: map.width,
        height: map.height,
        scales: texels.scales.clone(),
        background_scale: texels.background_scale,
        features: features::feature_names(&texels.scales),
        trees: trained.trees,
        threshold,
        min_segment: texels.min_segment,
        falloff: texels.falloff,
        oob_f1: oob_f1 as f32,
    };

    let started = Instant::now();
    let progress = bar(folder.scans.len(), "detecting");
    let coverage = coverage(&map);
    let detections = folder
        .scans
        .par_iter()
        .map(|record| {
            let path = folder.path_of(&record.texture);
            let texture = load_texture(&path)?;
            let seg = segment_texture(&detector, &texture, Some(&coverage))?;
            let d: Vec<f32> = seg.iter().map(|&s| s as f32).collect();
            progress.inc(1);
            let grid = propagation::downsample(&d, map.width as usize, map.height as usize, grid as usize);
            Ok(ScanDetection { id: record.id.clone(), age: record.age, grid })
        })
        .collect::<Result<Vec<_>, BuildError>>()?;
    progress.finish_and_clear();
    let t_detect = started.elapsed().as_secs_f64();

    let pairs: Vec<(f32, Vec<f32>)> = detections.iter().map(|d| (d.age, d.grid.clone())).collect();
    let propagation = propagation::propagation(&pairs, grid as usize, &options.windows)?;
    let gaps = propagation::gaps(&propagation);
    if !gaps.is_empty() {
        eprintln!(
            "wrinkles: no scan within ±{} years of ages {gaps:?}: those windows are gaps",
            options.windows.half_window
        );
    }
    let model = WrinkleModel { detector, propagation, training_scans: folder.scans.len() as u32 };
    Ok(WrinkleBuild { model, detections, seconds: [t_features, t_train, t_calibrate, t_detect] })
}

/// [`build_wrinkles`], keeping only the model.
pub fn build_wrinkle_model(folder: &ScanFolder, options: &WrinkleOptions) -> Result<WrinkleModel, BuildError> {
    Ok(build_wrinkles(folder, options)?.model)
}

fn coverage(map: &TexelMap) -> Vec<bool> {
    let mut c = vec![false; map.len()];
    for &i in &map.covered {
        c[i as usize] = true;
    }
    c
}

/// The wrinkle probability of every texel of a linear texture (the detector's size).
pub fn detect(detector: &WrinkleDetector, texture: &LinearImage) -> Result<Vec<f32>, BuildError> {
    detect_in(detector, texture, None)
}

/// The detector's features of `texture`, checked against the detector.
fn checked_features(detector: &WrinkleDetector, texture: &LinearImage) -> Result<features::Features, BuildError> {
    if (texture.width, texture.height) != (detector.width, detector.height) {
        return Err(BuildError::Invalid(format!(
            "wrinkle detector: texture is {}×{} but the detector was trained at {}×{}",
            texture.width, texture.height, detector.width, detector.height
        )));
    }
    let f = features_of(texture, &detector.scales, detector.background_scale);
    if f.planes.len() != detector.features.len() {
        return Err(BuildError::Invalid(format!(
            "wrinkle detector: {} features computed, the detector has {}",
            f.planes.len(),
            detector.features.len()
        )));
    }
    Ok(f)
}

/// [`detect`] on the texels of `coverage` only (0 elsewhere).
pub fn detect_in(
    detector: &WrinkleDetector,
    texture: &LinearImage,
    coverage: Option<&[bool]>,
) -> Result<Vec<f32>, BuildError> {
    let f = checked_features(detector, texture)?;
    let n = f.width * f.height;
    Ok((0..n)
        .into_par_iter()
        .map_init(
            || vec![0.0f32; f.planes.len()],
            |x, i| {
                if coverage.is_some_and(|c| c.get(i) != Some(&true)) {
                    return 0.0;
                }
                f.row(i, x);
                forest::predict(&detector.trees, x, None).unwrap_or(0.0)
            },
        )
        .collect())
}

/// Whether the forest's mean probability at `x` reaches `threshold`, exactly as
/// `predict(trees, x, None) >= threshold`, but stopping once the trees left cannot change
/// the answer (leaf values lie in `leaf_range`). Most texels are clearly skin: at 1024²
/// the tree walks were about half of the wrinkle build, and this skips most of them.
fn reaches(trees: &[WrinkleTree], x: &[f32], threshold: f32, leaf_range: (f32, f32)) -> bool {
    let n = trees.len();
    if n == 0 {
        return false;
    }
    let target = threshold * n as f32;
    // Far above the rounding of a sum of ≤ n values in [0, 1].
    let margin = 1e-3 * n as f32;
    let mut sum = 0.0f32;
    for (m, tree) in trees.iter().enumerate() {
        sum += forest::predict_tree(tree, x);
        let rest = (n - m - 1) as f32;
        if sum + rest * leaf_range.0 >= target + margin {
            return true;
        }
        if sum + rest * leaf_range.1 < target - margin {
            return false;
        }
    }
    sum / n as f32 >= threshold
}

/// Smallest and largest leaf value of `trees`, and 0 (a walk off a broken tree).
fn leaf_range(trees: &[WrinkleTree]) -> (f32, f32) {
    let leaves = trees.iter().flat_map(|t| &t.nodes).filter(|n| n.feature == WrinkleNode::LEAF).map(|n| n.value);
    leaves.fold((0.0, 0.0), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// `segment(detector, &detect_in(detector, texture, coverage)?, coverage)` without the
/// probabilities: each texel's tree walk stops once the threshold decision is certain.
pub fn segment_texture(
    detector: &WrinkleDetector,
    texture: &LinearImage,
    coverage: Option<&[bool]>,
) -> Result<Vec<u8>, BuildError> {
    let f = checked_features(detector, texture)?;
    let range = leaf_range(&detector.trees);
    let mut seg: Vec<u8> = (0..f.width * f.height)
        .into_par_iter()
        .map_init(
            || vec![0.0f32; f.planes.len()],
            |x, i| {
                if coverage.is_some_and(|c| c.get(i) != Some(&true)) {
                    return 0;
                }
                f.row(i, x);
                u8::from(reaches(&detector.trees, x, detector.threshold, range))
            },
        )
        .collect();
    if detector.min_segment > 1 {
        remove_small(&mut seg, detector.width as usize, detector.height as usize, detector.min_segment as usize);
    }
    Ok(seg)
}

/// Thresholded probabilities (texels outside `coverage` are 0), without the segments
/// smaller than the detector's `min_segment`.
pub fn segment(detector: &WrinkleDetector, probability: &[f32], coverage: Option<&[bool]>) -> Vec<u8> {
    let mut seg: Vec<u8> = probability
        .iter()
        .enumerate()
        .map(|(i, &p)| u8::from(p >= detector.threshold && coverage.is_none_or(|c| c.get(i) == Some(&true))))
        .collect();
    if detector.min_segment > 1 {
        remove_small(&mut seg, detector.width as usize, detector.height as usize, detector.min_segment as usize);
    }
    seg
}

fn remove_small(seg: &mut [u8], w: usize, h: usize, min: usize) {
    let mut seen = vec![false; seg.len()];
    let mut stack = Vec::new();
    for start in 0..seg.len() {
        if seg[start] == 0 || seen[start] {
            continue;
        }
        let mut comp = Vec::new();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            comp.push(i);
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                        let j = ny as usize * w + nx as usize;
                        if seg[j] == 1 && !seen[j] {
                            seen[j] = true;
                            stack.push(j);
                        }
                    }
                }
            }
        }
        if comp.len() < min {
            comp.into_iter().for_each(|i| seg[i] = 0);
        }
    }
}

/// The soft blending mask of a segmentation (thesis Fig 6.2c): 1 on segments, falling
/// smoothly to 0 at `falloff` texels from them (chamfer distance, smoothstep).
pub fn blending_mask(seg: &[u8], width: u32, height: u32, falloff: f32) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let mut d: Vec<f32> = seg.iter().map(|&s| if s != 0 { 0.0 } else { f32::INFINITY }).collect();
    let diag = std::f32::consts::SQRT_2;
    let relax = |d: &mut [f32], x: usize, y: usize, nx: i64, ny: i64, c: f32| {
        if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
            let v = d[ny as usize * w + nx as usize] + c;
            if v < d[y * w + x] {
                d[y * w + x] = v;
            }
        }
    };
    for y in 0..h {
        for x in 0..w {
            let (xi, yi) = (x as i64, y as i64);
            relax(&mut d, x, y, xi - 1, yi, 1.0);
            relax(&mut d, x, y, xi, yi - 1, 1.0);
            relax(&mut d, x, y, xi - 1, yi - 1, diag);
            relax(&mut d, x, y, xi + 1, yi - 1, diag);
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let (xi, yi) = (x as i64, y as i64);
            relax(&mut d, x, y, xi + 1, yi, 1.0);
            relax(&mut d, x, y, xi, yi + 1, 1.0);
            relax(&mut d, x, y, xi + 1, yi + 1, diag);
            relax(&mut d, x, y, xi - 1, yi + 1, diag);
        }
    }
    d.iter()
        .map(|&d| {
            if falloff <= 0.0 {
                return if d == 0.0 { 1.0 } else { 0.0 };
            }
            let t = (d / falloff).clamp(0.0, 1.0);
            1.0 - t * t * (3.0 - 2.0 * t)
        })
        .collect()
}

/// Probability, segmentation and blending mask of one texture.
pub struct Detection {
    pub probability: Vec<f32>,
    pub segmentation: Vec<u8>,
    pub blend: Vec<f32>,
}

/// [`detect`], [`segment`] and [`blending_mask`] in one.
pub fn detect_wrinkles(
    detector: &WrinkleDetector,
    texture: &LinearImage,
    coverage: Option<&[bool]>,
) -> Result<Detection, BuildError> {
    let probability = detect_in(detector, texture, coverage)?;
    let segmentation = segment(detector, &probability, coverage);
    let blend = blending_mask(&segmentation, detector.width, detector.height, detector.falloff);
    Ok(Detection { probability, segmentation, blend })
}

/// Pixel scores of the detector against the wrinkle masks of `folder`'s scans, over the
/// texels the reference head covers.
pub fn evaluate_detector(detector: &WrinkleDetector, folder: &ScanFolder) -> Result<DetectorScore, BuildError> {
    let map = TexelMap::new(&folder.reference.mesh, &folder.reference.positions, detector.width, detector.height)?;
    let coverage = coverage(&map);
    let scores = folder
        .scans
        .par_iter()
        .map(|record| {
            let (texture, mask) = load_scan(folder, record, &map)?;
            let seg = segment_texture(detector, &texture, Some(&coverage))?;
            let mut s = DetectorScore::default();
            for &i in &map.covered {
                match (seg[i as usize] == 1, mask[i as usize] == 1) {
                    (true, true) => s.true_positives += 1,
                    (true, false) => s.false_positives += 1,
                    (false, true) => s.false_negatives += 1,
                    _ => {}
                }
            }
            Ok(s)
        })
        .collect::<Result<Vec<_>, BuildError>>()?;
    let mut total = DetectorScore::default();
    scores.iter().for_each(|s| total.add(s));
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blending_mask_falls_off_smoothly() {
        let (w, h) = (21u32, 5u32);
        let mut seg = vec![0u8; 105];
        seg[2 * 21 + 10] = 1;
        let b = blending_mask(&seg, w, h, 3.0);
        let row: Vec<f32> = (0..21).map(|x| b[2 * 21 + x]).collect();
        assert_eq!(row[10], 1.0);
        assert!(row[11] < 1.0 && row[11] > row[12] && row[12] > row[13] && row[13] == 0.0, "{row:?}");
        assert!((row[9] - row[11]).abs() < 1e-6);
    }

    #[test]
    fn lengths_convert_to_texels_of_the_layout() {
        let o = WrinkleOptions::default();
        let at256 = o.in_texels(TUNED_CM_PER_TEXEL).expect("256²");
        assert_eq!(at256.scales, vec![0.7, 1.0, 1.6, 3.5]);
        assert_eq!((at256.background_scale, at256.min_segment, at256.falloff), (7.0, 3, 2.0));
        let at1024 = o.in_texels(TUNED_CM_PER_TEXEL / 4.0).expect("1024²");
        assert_eq!(at1024.scales, vec![2.8, 4.0, 6.4, 14.0]);
        assert_eq!((at1024.background_scale, at1024.min_segment, at1024.falloff), (28.0, 48, 8.0));
        assert!(o.in_texels(0.0).is_err() && o.in_texels(f32::NAN).is_err());
    }

    #[test]
    fn small_segments_are_removed() {
        let mut seg = vec![0u8; 100];
        seg[11] = 1;
        for x in 3..8 {
            seg[50 + x] = 1;
        }
        remove_small(&mut seg, 10, 10, 3);
        assert_eq!(seg[11], 0);
        assert_eq!(seg.iter().filter(|&&s| s == 1).count(), 5);
    }
}
