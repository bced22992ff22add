//! Wrinkle growth along the model's propagation maps (thesis §6.2.2, eq 6.4–6.6):
//! which of a donor's detected wrinkles a face has at a target age, and how wide.
//!
//! `w(α, x) = l(α, x) · s(α, α_donor)` (eq 6.5) says where and how strongly, the donor's
//! detection `d(x)` says where the donor really has wrinkles, and the growth operator `G`
//! widens the product with age: `b(α, x) = G(w(α, x) · d(x), α)` (eq 6.6). The blend of
//! eq 6.7 itself is the detail transfer's (`super::transfer`).

use faceage_formats::details::{WrinklePropagation, WrinkleWindow};
use rayon::prelude::*;

use crate::AgeError;

/// How wrinkles widen with age.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrowthOptions {
    /// Dilation radius added per decade above `reference_age` (texels).
    pub px_per_decade: f32,
    /// Age at which the donor's detections are taken at their detected width (years).
    pub reference_age: f32,
    /// Distance beyond the dilated wrinkle over which the mask fades to ~1 % (texels).
    pub falloff_px: f32,
}

impl Default for GrowthOptions {
    /// For a 256² texture (≈ 0.8 texel/mm over the face): one texel ≈ 1.25 mm of widening
    /// per decade after 30 leaves a 70-year-old's furrows ~1 cm wider in total, about
    /// what deep crow's feet and nasolabial folds gain; a 1.5 texel (≈ 2 mm) fall-off
    /// hides the texel staircase of the detection without smearing fine lines.
    fn default() -> Self {
        Self { px_per_decade: 1.0, reference_age: 30.0, falloff_px: 1.5 }
    }
}

/// Checks that every non-gap window holds a `grid_size²` location map.
fn check_propagation(prop: &WrinklePropagation) -> Result<usize, AgeError> {
    if prop.windows.is_empty() {
        return Err(AgeError::ModelLacks { what: "wrinkle propagation windows" });
    }
    let cells = (prop.grid_size as usize).pow(2);
    if cells == 0 {
        return Err(AgeError::Invalid("the wrinkle propagation grid has size 0".into()));
    }
    for w in prop.windows.iter().filter(|w| w.scan_count > 0) {
        if w.location.len() != cells {
            return Err(AgeError::Invalid(format!(
                "the wrinkle propagation window at age {} holds {} location cells, not {}² = {cells}",
                w.age,
                w.location.len(),
                prop.grid_size
            )));
        }
    }
    Ok(cells)
}

/// The running maximum of eq 6.5 on the grid at `age`, clamped to [0, 1].
///
/// `l(α)` is `c(α)` normalised by its own maximum, so it can drop at a point when another
/// region grows faster; a wrinkle that once appeared must not fade, so the weight at α is
/// the maximum over all window ages ≤ α. Gap windows carry no maps and are skipped. Between
/// two windows the weight is interpolated linearly in age (continuous for age series, and
/// still monotone because both ends are running maxima); outside the range it clamps.
fn grid_weight(prop: &WrinklePropagation, age: f32, donor_age: f32) -> Result<Vec<f32>, AgeError> {
    let cells = check_propagation(prop)?;
    let donor = prop.window(donor_age).filter(|d| d.scan_count > 0 && d.total > 0.0).ok_or_else(|| {
        AgeError::Invalid(format!(
            "the wrinkle propagation has no wrinkle strength at the donor's age {donor_age} \
             (its nearest window is a gap or has no detections), so eq 6.4 is undefined"
        ))
    })?;
    let mut windows: Vec<&WrinkleWindow> = prop.windows.iter().filter(|w| w.scan_count > 0).collect();
    windows.sort_by(|a, b| a.age.total_cmp(&b.age));
    let mut running = vec![0.0f32; cells];
    let mut previous: Option<(f32, Vec<f32>)> = None;
    for w in windows {
        let s = (w.total / donor.total) as f32;
        let s = if s.is_finite() { s.max(0.0) } else { 0.0 };
        for (r, &l) in running.iter_mut().zip(&w.location) {
            let v = (l * s).clamp(0.0, 1.0);
            if v > *r {
                *r = v;
            }
        }
        if w.age >= age {
            return Ok(match previous {
                Some((a0, before)) if w.age > a0 => {
                    let t = ((age - a0) / (w.age - a0)).clamp(0.0, 1.0);
                    before.iter().zip(&running).map(|(&b, &r)| b + t * (r - b)).collect()
                }
                _ => running,
            });
        }
        previous = Some((w.age, running.clone()));
    }
    Ok(running)
}

/// Eq 6.5 on the texture: `w(α, x) = l(α, x) · s(α, α_donor)`, as a running maximum over
/// the window ages ≤ α (see `grid_weight`), bilinearly upsampled from the grid (row 0
/// at v = 0) to `width × height` texels, in [0, 1].
pub fn wrinkle_weight(
    prop: &WrinklePropagation,
    target_age: f32,
    donor_age: f32,
    width: u32,
    height: u32,
) -> Result<Vec<f32>, AgeError> {
    if width == 0 || height == 0 {
        return Err(AgeError::Invalid(format!("cannot upsample wrinkle weights to a {width}×{height} texture")));
    }
    let grid = grid_weight(prop, target_age, donor_age)?;
    Ok(upsample(&grid, prop.grid_size as usize, width as usize, height as usize))
}

/// Bilinear upsampling of a `g × g` grid whose cell centres sit at (i + ½)/g.
fn upsample(grid: &[f32], g: usize, width: usize, height: usize) -> Vec<f32> {
    let taps = |n: usize, x: usize| {
        let p = ((x as f32 + 0.5) * g as f32 / n as f32 - 0.5).clamp(0.0, (g - 1) as f32);
        let i = (p.floor() as usize).min(g - 1);
        (i, (i + 1).min(g - 1), p - i as f32)
    };
    let columns: Vec<(usize, usize, f32)> = (0..width).map(|x| taps(width, x)).collect();
    let mut out = vec![0.0f32; width * height];
    out.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        let (y0, y1, ty) = taps(height, y);
        for (o, &(x0, x1, tx)) in row.iter_mut().zip(&columns) {
            let top = grid[y0 * g + x0] + tx * (grid[y0 * g + x1] - grid[y0 * g + x0]);
            let bottom = grid[y1 * g + x0] + tx * (grid[y1 * g + x1] - grid[y1 * g + x0]);
            *o = (top + ty * (bottom - top)).clamp(0.0, 1.0);
        }
    });
    out
}

/// The growth operator G: grey-level dilation of `mask` by a disk of `radius_px`, then a
/// smooth fall-off that reaches ~1 % `falloff_px` beyond the disk. Together this is
/// `max_y mask(y) · k(|x − y|)` with `k(d) = exp(−max(0, d − r)² / 2σ²)`, σ = falloff/3:
/// the flat disk followed by a Gaussian-weighted dilation, which factorises exactly into
/// a row and a column pass. Monotone in the radius and (pointwise) in the mask; values
/// are clamped to [0, 1]. A mask shorter than `width × height` reads as 0 past its end.
pub fn grow(mask: &[f32], width: u32, height: u32, radius_px: f32, falloff_px: f32) -> Vec<f32> {
    let (w, h) = (width as usize, height as usize);
    let n = w * h;
    let mut input: Vec<f32> = mask.iter().take(n).map(|&v| if v.is_nan() { 0.0 } else { v.clamp(0.0, 1.0) }).collect();
    input.resize(n, 0.0);
    if n == 0 {
        return input;
    }
    let disk = dilate_disk(&input, w, h, radius_px);
    if falloff_px.is_nan() || falloff_px <= 0.0 {
        return disk;
    }
    gaussian_dilate(&disk, w, h, falloff_px / 3.0, falloff_px.ceil() as usize)
}

/// Flat dilation by the digital disk {dx² + dy² ≤ r²}, written as the union of the
/// rectangles |dx| ≤ h(k), |dy| ≤ k with h(k) = ⌊√(r² − k²)⌋: a vertical running maximum
/// grown one row at a time, and for each k whose rectangle is not inside the next one a
/// horizontal running maximum of it. O(pixels · r) with contiguous row operations only.
fn dilate_disk(input: &[f32], w: usize, h: usize, radius: f32) -> Vec<f32> {
    if radius.is_nan() || radius < 1.0 {
        return input.to_vec();
    }
    let r = (radius.floor() as usize).min(w.max(h));
    let r2 = radius * radius;
    let spans: Vec<usize> = (0..=r).map(|k| (r2 - (k * k) as f32).max(0.0).sqrt().floor() as usize).collect();
    let mut vertical = input.to_vec();
    let mut out = vec![0.0f32; w * h];
    for k in 0..=r {
        if k > 0 {
            // vertical(y) = max(input[y − k ..= y + k]) from the previous k.
            vertical.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
                for sy in [y.checked_sub(k), Some(y + k).filter(|&s| s < h)].into_iter().flatten() {
                    for (v, &m) in row.iter_mut().zip(&input[sy * w..(sy + 1) * w]) {
                        *v = v.max(m);
                    }
                }
            });
        }
        if k < r && spans[k + 1] == spans[k] {
            continue;
        }
        out.par_chunks_mut(w).zip(vertical.par_chunks(w)).for_each_init(
            || (vec![0.0f32; w], Scratch::default()),
            |(filtered, scratch), (row, source)| {
                running_max(source, spans[k], filtered, scratch);
                for (o, &f) in row.iter_mut().zip(filtered.iter()) {
                    *o = o.max(f);
                }
            },
        );
    }
    out
}

#[derive(Default)]
struct Scratch {
    padded: Vec<f32>,
    forward: Vec<f32>,
    backward: Vec<f32>,
}

/// `out[x] = max(row[x − k ..= x + k])` (outside counts as 0) by van Herk / Gil-Werman:
/// block-wise prefix and suffix maxima, three comparisons per texel whatever `k`.
fn running_max(row: &[f32], k: usize, out: &mut [f32], scratch: &mut Scratch) {
    if k == 0 {
        out.copy_from_slice(row);
        return;
    }
    let block = 2 * k + 1;
    let Scratch { padded, forward, backward } = scratch;
    padded.clear();
    padded.resize(k, 0.0);
    padded.extend_from_slice(row);
    padded.resize(row.len() + 2 * k, 0.0);
    forward.clear();
    forward.extend_from_slice(padded);
    backward.clear();
    backward.extend_from_slice(padded);
    for chunk in forward.chunks_mut(block) {
        for i in 1..chunk.len() {
            chunk[i] = chunk[i].max(chunk[i - 1]);
        }
    }
    for chunk in backward.chunks_mut(block) {
        for i in (0..chunk.len() - 1).rev() {
            chunk[i] = chunk[i].max(chunk[i + 1]);
        }
    }
    // The window of out[x] is padded[x ..= x + 2k]: the suffix of one block and the prefix of the next.
    for ((o, &b), &f) in out.iter_mut().zip(backward.iter()).zip(&forward[2 * k..]) {
        *o = b.max(f);
    }
}

/// `max_y input(y) · exp(−|x − y|² / 2σ²)` over |x − y|∞ ≤ `reach`: the Gaussian
/// factorises, so a row pass then a column pass give the 2-D result exactly.
fn gaussian_dilate(input: &[f32], w: usize, h: usize, sigma: f32, reach: usize) -> Vec<f32> {
    let weights: Vec<f32> = (0..=reach).map(|d| (-((d * d) as f32) / (2.0 * sigma * sigma)).exp()).collect();
    let mut rows = vec![0.0f32; w * h];
    rows.par_chunks_mut(w).zip(input.par_chunks(w)).for_each_init(Vec::new, |padded, (out, src)| {
        padded.clear();
        padded.resize(reach, 0.0);
        padded.extend_from_slice(src);
        padded.resize(w + 2 * reach, 0.0);
        out.copy_from_slice(src);
        for (d, &k) in weights.iter().enumerate().skip(1) {
            let (left, right) = (&padded[reach - d..], &padded[reach + d..]);
            for ((o, &a), &b) in out.iter_mut().zip(left).zip(right) {
                *o = o.max(a.max(b) * k);
            }
        }
    });
    // The column pass combines whole rows, so it stays contiguous too.
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        out.copy_from_slice(&rows[y * w..(y + 1) * w]);
        for (d, &k) in weights.iter().enumerate().skip(1) {
            for sy in [y.checked_sub(d), Some(y + d).filter(|&s| s < h)].into_iter().flatten() {
                for (o, &v) in out.iter_mut().zip(&rows[sy * w..(sy + 1) * w]) {
                    *o = o.max(v * k);
                }
            }
        }
        for v in out.iter_mut() {
            *v = v.clamp(0.0, 1.0);
        }
    });
    out
}

/// Eq 6.6: the blending mask `b(α, x) = G(w(α, x) · d(x), α)` for a donor aged `donor_age`
/// with detection `detection` (`width × height` texels), in [0, 1]. The dilation radius is
/// `px_per_decade · max(0, α − reference_age) / 10`. Target ages above the donor's clamp
/// to the donor's age for `w`: the donor has only the wrinkles it has.
pub fn blend_mask(
    prop: &WrinklePropagation,
    detection: &[f32],
    width: u32,
    height: u32,
    target_age: f32,
    donor_age: f32,
    options: &GrowthOptions,
) -> Result<Vec<f32>, AgeError> {
    let texels = width as usize * height as usize;
    if detection.len() != texels || texels == 0 {
        return Err(AgeError::Invalid(format!(
            "the donor's wrinkle detection holds {} values but the texture is {width}×{height} = {texels} texels",
            detection.len()
        )));
    }
    if !target_age.is_finite() || !donor_age.is_finite() {
        return Err(AgeError::Invalid(format!("wrinkle growth needs finite ages, not {target_age} and {donor_age}")));
    }
    let weight = wrinkle_weight(prop, target_age.min(donor_age), donor_age, width, height)?;
    let product: Vec<f32> = weight.iter().zip(detection).map(|(&w, &d)| w * d.clamp(0.0, 1.0)).collect();
    let radius = options.px_per_decade.max(0.0) * (target_age - options.reference_age).max(0.0) / 10.0;
    Ok(grow(&product, width, height, radius, options.falloff_px))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GRID: usize = 8;

    /// Builds windows from per-age mean maps the way the builder does (eq 6.1–6.3).
    fn propagation(ages: &[f32], means: &[Option<Vec<f32>>]) -> WrinklePropagation {
        let mut cumulative = vec![0.0f32; GRID * GRID];
        let windows = ages
            .iter()
            .zip(means)
            .map(|(&age, mean)| {
                let (scan_count, mean) = match mean {
                    Some(m) => (5, m.clone()),
                    None => (0, Vec::new()),
                };
                for (c, m) in cumulative.iter_mut().zip(&mean) {
                    *c += m;
                }
                let max = cumulative.iter().cloned().fold(0.0f32, f32::max);
                let location = cumulative.iter().map(|&c| if max > 0.0 { c / max } else { 0.0 }).collect();
                WrinkleWindow {
                    age,
                    scan_count,
                    total: mean.iter().map(|&m| m as f64).sum(),
                    mean,
                    cumulative: cumulative.clone(),
                    location,
                }
            })
            .collect();
        WrinklePropagation { grid_size: GRID as u32, half_window: 2.5, windows }
    }

    /// Region A: grid cells (1..3, 1..3), crow's feet; region B: (5..7, 5..7), cheek.
    fn in_a(i: usize) -> bool {
        (1..3).contains(&(i / GRID)) && (1..3).contains(&(i % GRID))
    }
    fn in_b(i: usize) -> bool {
        (5..7).contains(&(i / GRID)) && (5..7).contains(&(i % GRID))
    }

    fn ages() -> Vec<f32> {
        (0..=10).map(|i| 20.0 + 5.0 * i as f32).collect()
    }

    /// A gains detections from 30, B from 50; both grow with age.
    fn two_regions() -> WrinklePropagation {
        let ages = ages();
        let means: Vec<Option<Vec<f32>>> = ages
            .iter()
            .map(|&a| {
                Some(
                    (0..GRID * GRID)
                        .map(|i| {
                            if in_a(i) && a >= 30.0 {
                                0.02 * (a - 25.0)
                            } else if in_b(i) && a >= 50.0 {
                                0.03 * (a - 45.0)
                            } else {
                                0.0
                            }
                        })
                        .collect(),
                )
            })
            .collect();
        propagation(&ages, &means)
    }

    const SIZE: u32 = 64;

    /// Texels whose grid cell lies in a region (8 texels per cell), away from its border.
    fn texels(region: fn(usize) -> bool) -> Vec<usize> {
        let s = SIZE as usize;
        let cell = s / GRID;
        (0..s * s)
            .filter(|&t| {
                let (x, y) = (t % s, t / s);
                let core = |c: usize| (2..cell - 2).contains(&(c % cell));
                region((y / cell) * GRID + x / cell) && core(x) && core(y)
            })
            .collect()
    }

    fn full_detection() -> Vec<f32> {
        vec![1.0; (SIZE * SIZE) as usize]
    }

    #[test]
    fn regions_appear_in_order() {
        let prop = two_regions();
        let options = GrowthOptions::default();
        let (a, b) = (texels(in_a), texels(in_b));
        let at40 = blend_mask(&prop, &full_detection(), SIZE, SIZE, 40.0, 70.0, &options).unwrap();
        assert!(a.iter().all(|&t| at40[t] > 0.0), "crow's feet missing at 40");
        assert!(b.iter().all(|&t| at40[t] == 0.0), "cheek wrinkles already at 40");
        let at60 = blend_mask(&prop, &full_detection(), SIZE, SIZE, 60.0, 70.0, &options).unwrap();
        assert!(a.iter().all(|&t| at60[t] > 0.0));
        assert!(b.iter().all(|&t| at60[t] > 0.0), "cheek wrinkles missing at 60");
        assert!(at60.iter().all(|v| (0.0..=1.0).contains(v)));
    }

    fn assert_contained(prop: &WrinklePropagation, detection: &[f32]) {
        let options = GrowthOptions::default();
        let masks: Vec<Vec<f32>> = (0..=9)
            .map(|i| blend_mask(prop, detection, SIZE, SIZE, 25.0 + 5.0 * i as f32, 65.0, &options).unwrap())
            .collect();
        for (i, young) in masks.iter().enumerate() {
            for old in &masks[i + 1..] {
                for (t, (y, o)) in young.iter().zip(old).enumerate() {
                    assert!(y <= o, "mask shrinks at texel {t}: {y} > {o}");
                }
            }
        }
    }

    #[test]
    fn older_masks_contain_younger_ones() {
        // Sparse detection lines so that the growth operator matters.
        let s = SIZE as usize;
        let detection: Vec<f32> =
            (0..s * s).map(|t| if (t / s).is_multiple_of(6) || t % s == 17 { 1.0 } else { 0.0 }).collect();
        assert_contained(&two_regions(), &detection);
    }

    #[test]
    fn containment_survives_a_dip_in_location() {
        // Region A has all its wrinkles by 30, B grows huge later: l(α) in A drops from 1
        // to a small fraction, which a plain eq 6.5 would turn into fading crow's feet.
        let ages = ages();
        let means: Vec<Option<Vec<f32>>> = ages
            .iter()
            .map(|&a| {
                Some(
                    (0..GRID * GRID)
                        .map(|i| {
                            if in_a(i) && a == 30.0 {
                                0.5
                            } else if in_b(i) && a >= 45.0 {
                                0.5 * (a - 40.0)
                            } else {
                                0.0
                            }
                        })
                        .collect(),
                )
            })
            .collect();
        let prop = propagation(&ages, &means);
        let a_cell = (0..GRID * GRID).find(|&i| in_a(i)).unwrap();
        let l = |age: f32| prop.window(age).unwrap().location[a_cell];
        assert!(l(70.0) < 0.5 * l(30.0), "the test propagation must dip: {} → {}", l(30.0), l(70.0));
        assert_contained(&prop, &full_detection());
        // A gap window is skipped, not read as zero.
        let mut gapped = means.clone();
        gapped[5] = None;
        assert_contained(&propagation(&ages, &gapped), &full_detection());
    }

    #[test]
    fn gap_windows_are_skipped() {
        let ages = ages();
        let prop = two_regions();
        let mut gapped = prop.clone();
        let w = &mut gapped.windows[5]; // age 45
        w.scan_count = 0;
        w.mean.clear();
        w.total = 0.0;
        let at45 = wrinkle_weight(&gapped, 45.0, 70.0, SIZE, SIZE).unwrap();
        let at40 = wrinkle_weight(&prop, 40.0, 70.0, SIZE, SIZE).unwrap();
        let t = texels(in_a)[0];
        assert!(at45[t] >= at40[t] && at45[t] > 0.0, "gap at {} read as zero", ages[5]);
    }

    #[test]
    fn donor_window_gap_is_an_error() {
        let mut prop = two_regions();
        let w = &mut prop.windows[10];
        w.scan_count = 0;
        w.total = 0.0;
        let err = wrinkle_weight(&prop, 40.0, 70.0, SIZE, SIZE).unwrap_err();
        assert!(err.to_string().contains("donor"), "{err}");
        let none = two_regions();
        let err = wrinkle_weight(&none, 40.0, 20.0, SIZE, SIZE).unwrap_err();
        assert!(err.to_string().contains("20"), "{err}");
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let prop = two_regions();
        let err = blend_mask(&prop, &[0.0; 10], SIZE, SIZE, 40.0, 70.0, &GrowthOptions::default()).unwrap_err();
        let text = err.to_string();
        assert!(text.contains("10") && text.contains("4096"), "{text}");
        let mut bad = prop.clone();
        bad.windows[3].location.pop();
        assert!(wrinkle_weight(&bad, 40.0, 70.0, SIZE, SIZE).is_err());
        let empty = WrinklePropagation { grid_size: 8, half_window: 2.5, windows: Vec::new() };
        assert!(matches!(wrinkle_weight(&empty, 40.0, 70.0, SIZE, SIZE), Err(AgeError::ModelLacks { .. })));
    }

    #[test]
    fn a_pixel_grows_to_a_disk() {
        let (w, h) = (101u32, 91u32);
        let mut mask = vec![0.0f32; (w * h) as usize];
        mask[(45 * w + 50) as usize] = 1.0;
        for radius in [3.0f32, 7.5, 20.0] {
            let grown = grow(&mask, w, h, radius, 0.0);
            let area = grown.iter().filter(|&&v| v >= 0.5).count() as f32;
            let disk = std::f32::consts::PI * radius * radius;
            assert!((area / disk - 1.0).abs() < 0.2, "radius {radius}: area {area} vs {disk}");
            // Pixels beyond the radius stay untouched.
            let far = grown.iter().enumerate().filter(|&(i, &v)| {
                let (x, y) = ((i as u32 % w) as f32 - 50.0, (i as u32 / w) as f32 - 45.0);
                v > 0.0 && (x * x + y * y).sqrt() > radius + 0.01
            });
            assert_eq!(far.count(), 0, "radius {radius}");
            // With a fall-off the flat core is the same disk and the fringe fades.
            let soft = grow(&mask, w, h, radius, 3.0);
            let core = soft.iter().filter(|&&v| v >= 1.0).count() as f32;
            assert_eq!(core, area);
            let d = radius.floor() as u32 + 2;
            let fringe = soft[(45 * w + 50 + d) as usize];
            assert!(fringe > 0.0 && fringe < 1.0, "fringe {fringe}");
            assert_eq!(soft[(45 * w + 50 + d + 3) as usize], 0.0);
        }
    }

    #[test]
    fn grow_is_monotone() {
        let (w, h) = (40u32, 30u32);
        let mask: Vec<f32> =
            (0..w * h).map(|i| ((i * 7919) % 13) as f32 / 40.0).map(|v| v * (v > 0.2) as u8 as f32).collect();
        let more: Vec<f32> =
            mask.iter().enumerate().map(|(i, &v)| if i % 5 == 0 { (v + 0.3).min(1.0) } else { v }).collect();
        let mut previous = grow(&mask, w, h, 0.0, 1.5);
        for radius in [0.5f32, 1.0, 1.5, 2.2, 3.0, 4.7, 8.0] {
            let g = grow(&mask, w, h, radius, 1.5);
            assert!(previous.iter().zip(&g).all(|(a, b)| a <= b), "not monotone in radius at {radius}");
            let g_more = grow(&more, w, h, radius, 1.5);
            assert!(g.iter().zip(&g_more).all(|(a, b)| a <= b), "not monotone in the mask at {radius}");
            assert!(mask.iter().zip(&g).all(|(m, v)| m <= v), "dilation lost mass at {radius}");
            previous = g;
        }
    }

    #[test]
    fn running_max_matches_brute_force() {
        let row: Vec<f32> = (0..37).map(|i| ((i * 31) % 17) as f32).collect();
        let mut scratch = Scratch::default();
        for k in 0..12usize {
            let mut out = vec![0.0; row.len()];
            running_max(&row, k, &mut out, &mut scratch);
            for (x, &o) in out.iter().enumerate() {
                let lo = x.saturating_sub(k);
                let hi = (x + k).min(row.len() - 1);
                let want = row[lo..=hi].iter().cloned().fold(0.0f32, f32::max);
                assert_eq!(o, want, "k {k} x {x}");
            }
        }
    }

    /// `cargo test -p faceage --release --lib grow_timing -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn grow_timing() {
        let n = 1024u32;
        let mask: Vec<f32> = (0..n * n)
            .map(|i| if (i / n).is_multiple_of(37) || (i % n).is_multiple_of(53) { 0.8 } else { 0.0 })
            .collect();
        let time = |f: &dyn Fn() -> Vec<f32>| {
            let best = (0..5)
                .map(|_| {
                    let start = std::time::Instant::now();
                    std::hint::black_box(f());
                    start.elapsed().as_secs_f64() * 1e3
                })
                .fold(f64::INFINITY, f64::min);
            format!("{best:.1} ms")
        };
        for (radius, falloff) in [(4.0f32, 1.5f32), (4.0, 6.0), (16.0, 6.0)] {
            eprintln!(
                "grow 1024² radius {radius} falloff {falloff}: {} (disk {}, fall-off {})",
                time(&|| grow(&mask, n, n, radius, falloff)),
                time(&|| dilate_disk(&mask, n as usize, n as usize, radius)),
                time(&|| gaussian_dilate(&mask, n as usize, n as usize, falloff / 3.0, falloff.ceil() as usize)),
            );
        }
    }
}
