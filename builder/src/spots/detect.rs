//! Spot segmentation from label masks (thesis §7.2, "Density"): every 8-connected
//! segment of a scan's spot mask is one spot, with its barycentre, equivalent radius,
//! mean colour and the skin tone around it.

use crate::phantom::texels::TexelMap;
use faceage_formats::image::LinearImage;

/// One segmented spot.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectedSpot {
    /// Barycentre in texture coordinates ([0, 1]², v = 0 at the top).
    pub uv: [f32; 2],
    /// The reference-head point at the barycentre texel (cm).
    pub position: [f32; 3],
    /// Area on the head (cm²) and the radius of the disc of that area.
    pub area_cm2: f32,
    pub radius_cm: f32,
    /// Mean linear colour over the segment (zero without a texture).
    pub colour: [f32; 3],
    /// Median linear colour of the unlabelled skin in a ring around the segment.
    pub tone: [f32; 3],
    /// Texel count and the covered texel nearest to the barycentre.
    pub texels: u32,
    pub centre_texel: u32,
    /// Estimated number of spots merged into this segment (1 until counted, see
    /// [`super::model::SpotCounter`]).
    pub multiplicity: u32,
}

/// Segments `mask` (1 = spot, `map`-sized) into 8-connected components over the
/// covered texels. Colours come from `texture` when given (it must be `map`-sized).
pub fn segment(map: &TexelMap, mask: &[u8], texture: Option<&LinearImage>) -> Vec<DetectedSpot> {
    let (w, h) = (map.width as usize, map.height as usize);
    let inside = |i: usize| mask[i] != 0 && map.is_covered(i);
    let mut label = vec![u32::MAX; w * h];
    let mut components: Vec<Vec<u32>> = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if label[start] != u32::MAX || !inside(start) {
            continue;
        }
        let id = components.len() as u32;
        let mut texels = Vec::new();
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            texels.push(i as u32);
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            for dy in -1..=1i64 {
                for dx in -1..=1i64 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= w as i64 || ny >= h as i64 {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if label[j] == u32::MAX && inside(j) {
                        label[j] = id;
                        stack.push(j);
                    }
                }
            }
        }
        match texture {
            Some(tex) => components.extend(split_by_cores(map, tex, &texels)),
            None => components.push(texels),
        }
    }
    let mut fallback: Option<[f32; 3]> = None;
    components
        .iter()
        .map(|texels| {
            let n = texels.len() as f64;
            let (mut sx, mut sy, mut area) = (0.0f64, 0.0f64, 0.0f64);
            let mut colour = [0.0f64; 3];
            for &t in texels {
                let t = t as usize;
                sx += (t % w) as f64 + 0.5;
                sy += (t / w) as f64 + 0.5;
                area += (map.cm_per_texel[t] as f64).powi(2);
                if let Some(tex) = texture {
                    for (c, &v) in colour.iter_mut().zip(&tex.pixels[t]) {
                        *c += v as f64;
                    }
                }
            }
            let (cx, cy) = (sx / n, sy / n);
            let tx = (cx.floor() as usize).min(w - 1);
            let ty = (cy.floor() as usize).min(h - 1);
            let centre = map.nearest_covered[ty * w + tx];
            let tone = match texture {
                Some(tex) => ring_median(map, mask, tex, cx, cy, (n / std::f64::consts::PI).sqrt())
                    .unwrap_or_else(|| *fallback.get_or_insert_with(|| skin_median(map, mask, tex))),
                None => [0.0; 3],
            };
            DetectedSpot {
                uv: [(cx / w as f64) as f32, (cy / h as f64) as f32],
                position: map.position[centre as usize],
                area_cm2: area as f32,
                radius_cm: (area / std::f64::consts::PI).sqrt() as f32,
                colour: colour.map(|c| (c / n) as f32),
                tone,
                texels: texels.len() as u32,
                centre_texel: centre,
                multiplicity: 1,
            }
        })
        .collect()
}

/// Spot cores closer than this (cm) are one core, and the brightness is box-smoothed
/// over the same radius before the cores are found. A spot's flat centre (0.6 r, about
/// 1 mm) is several texels wide at 1024², where texture noise inside it made several
/// 3×3 minima: one spot read as ~1.6 segments. A radius in cm counts alike at every
/// resolution (≈ 1 texel, the former 3×3 rule, at 256²).
pub const CORE_RADIUS_CM: f32 = 0.1;
/// Largest core radius in texels (bounds the work on very fine textures).
const MAX_CORE_TEXELS: usize = 8;

/// The core radius in texels for a segment of mean texel size `cm_per_texel`.
pub fn core_radius_texels(cm_per_texel: f32) -> usize {
    if cm_per_texel.is_nan() || cm_per_texel <= 0.0 {
        return 1;
    }
    ((CORE_RADIUS_CM / cm_per_texel).round() as usize).clamp(1, MAX_CORE_TEXELS)
}

/// Splits a segment where overlapping spots merged: every darkest texel within
/// [`CORE_RADIUS_CM`] (Chebyshev, in texels; brightness box-smoothed over the same
/// radius, darkest within the segment) is a spot core, and each texel goes to the
/// nearest core. Single spots have one core.
fn split_by_cores(map: &TexelMap, tex: &LinearImage, texels: &[u32]) -> Vec<Vec<u32>> {
    if texels.len() < 6 {
        return vec![texels.to_vec()];
    }
    let (w, h) = (tex.width as i64, tex.height as i64);
    let mean_cm = texels.iter().map(|&t| map.cm_per_texel[t as usize] as f64).sum::<f64>() / texels.len() as f64;
    let k = core_radius_texels(mean_cm as f32) as i64;
    let xy = |t: u32| ((t as i64) % w, (t as i64) / w);
    // The segment's bounding box, grown by k, as a local grid of smoothed brightness
    // (NaN outside the segment).
    let (mut x0, mut y0, mut x1, mut y1) = (i64::MAX, i64::MAX, i64::MIN, i64::MIN);
    for &t in texels {
        let (x, y) = xy(t);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    let bw = (x1 - x0 + 1) as usize;
    let local = |x: i64, y: i64| (y - y0) as usize * bw + (x - x0) as usize;
    let mut value = vec![f32::NAN; bw * (y1 - y0 + 1) as usize];
    for &t in texels {
        let (x, y) = xy(t);
        let (mut sum, mut n) = (0.0f32, 0.0f32);
        for ny in (y - k).max(0)..=(y + k).min(h - 1) {
            for nx in (x - k).max(0)..=(x + k).min(w - 1) {
                let p = tex.pixels[(ny * w + nx) as usize];
                sum += p[0] + p[1] + p[2];
                n += 1.0;
            }
        }
        value[local(x, y)] = sum / n;
    }
    let cores: Vec<(i64, i64)> = texels
        .iter()
        .filter_map(|&a| {
            let (ax, ay) = xy(a);
            let va = value[local(ax, ay)];
            for by in (ay - k).max(y0)..=(ay + k).min(y1) {
                for bx in (ax - k).max(x0)..=(ax + k).min(x1) {
                    let vb = value[local(bx, by)];
                    // Ties go to the earlier texel (row-major), so a flat core has one.
                    if (bx, by) != (ax, ay) && !vb.is_nan() && (vb < va || (vb == va && (by, bx) < (ay, ax))) {
                        return None;
                    }
                }
            }
            Some((ax, ay))
        })
        .collect();
    if cores.len() < 2 {
        return vec![texels.to_vec()];
    }
    let mut parts = vec![Vec::new(); cores.len()];
    for &t in texels {
        let (x, y) = xy(t);
        let c = (0..cores.len()).min_by_key(|&c| (cores[c].0 - x).pow(2) + (cores[c].1 - y).pow(2)).unwrap_or(0);
        parts[c].push(t);
    }
    parts.retain(|p| !p.is_empty());
    parts
}

/// Median colour of unlabelled covered texels between 1.5 and 4.5 texels beyond the
/// segment's equivalent texel radius (`None` when the ring has too few texels).
fn ring_median(map: &TexelMap, mask: &[u8], tex: &LinearImage, cx: f64, cy: f64, r: f64) -> Option<[f32; 3]> {
    let (w, h) = (map.width as i64, map.height as i64);
    let (r0, r1) = (r + 1.5, r + 4.5);
    let mut values: [Vec<f32>; 3] = Default::default();
    let reach = r1.ceil() as i64;
    let (ix, iy) = (cx.floor() as i64, cy.floor() as i64);
    for y in (iy - reach).max(0)..=(iy + reach).min(h - 1) {
        for x in (ix - reach).max(0)..=(ix + reach).min(w - 1) {
            let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
            let i = (y * w + x) as usize;
            if d < r0 || d > r1 || mask[i] != 0 || !map.is_covered(i) {
                continue;
            }
            for (list, &v) in values.iter_mut().zip(&tex.pixels[i]) {
                list.push(v);
            }
        }
    }
    if values[0].len() < 4 {
        return None;
    }
    Some([median(&mut values[0]), median(&mut values[1]), median(&mut values[2])])
}

/// Median colour of all unlabelled covered texels (the face's overall tone).
fn skin_median(map: &TexelMap, mask: &[u8], tex: &LinearImage) -> [f32; 3] {
    let mut values: [Vec<f32>; 3] = Default::default();
    for &i in &map.covered {
        let i = i as usize;
        if mask[i] == 0 {
            for (list, &v) in values.iter_mut().zip(&tex.pixels[i]) {
                list.push(v);
            }
        }
    }
    if values[0].is_empty() {
        return [0.0; 3];
    }
    [median(&mut values[0]), median(&mut values[1]), median(&mut values[2])]
}

pub(crate) fn median(v: &mut [f32]) -> f32 {
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    *m
}

/// A `size × size` patch of `tex` centred on texel `centre` (clamped at the borders).
pub fn patch(tex: &LinearImage, centre: u32, size: u32) -> Vec<[f32; 3]> {
    let (w, h) = (tex.width as i64, tex.height as i64);
    let (cx, cy) = (centre as i64 % w, centre as i64 / w);
    let half = size as i64 / 2;
    let mut out = Vec::with_capacity((size * size) as usize);
    for dy in 0..size as i64 {
        for dx in 0..size as i64 {
            let x = (cx - half + dx).clamp(0, w - 1);
            let y = (cy - half + dy).clamp(0, h - 1);
            out.push(tex.pixels[(y * w + x) as usize]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::phantom::population::Generator;
    use crate::phantom::skin::test_head::test_maps;
    use crate::phantom::spots::{paint_spots, sample_spots, Spot};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    /// Separated spots on a noisy skin: one segment each, at 256² and at 1024² (where
    /// a spot's flat centre spans several texels and noise makes local minima in it).
    #[test]
    fn one_segment_per_spot_at_every_resolution() {
        let mut spots = Vec::new();
        let mut rng = Pcg64::seed_from_u64(5);
        for gy in 0..5 {
            for gx in 0..8 {
                // The test head's uv of (x, y) cm is ((x + 8) / 16, (9 − y) / 20).
                let (x, y) = (-5.6 + 1.6 * gx as f32, 1.5 - 1.6 * gy as f32);
                let uv = [(x + 8.0) / 16.0, (9.0 - y) / 20.0];
                let radius_cm = 0.13 + 0.1 * rng.random::<f32>();
                spots.push(Spot { uv, radius_cm, strength: 0.15 + 0.3 * rng.random::<f32>() });
            }
        }
        for size in [256u32, 1024] {
            let (map, _) = test_maps(size);
            let mut albedo: Vec<[f32; 3]> =
                (0..map.len()).map(|_| [0.5 * (1.0 + 0.04 * (rng.random::<f32>() - 0.5)); 3]).collect();
            let mask = paint_spots(&map, &spots, &mut albedo);
            let tex = LinearImage { width: size, height: size, pixels: albedo };
            assert_eq!(segment(&map, &mask, None).len(), spots.len(), "{size}²: mask components");
            let found = segment(&map, &mask, Some(&tex));
            assert_eq!(found.len(), spots.len(), "{size}²: segments of {} separated spots", spots.len());
        }
    }

    /// Painted spots vs mask components vs segments, per resolution.
    #[test]
    #[ignore = "diagnostic; run with --ignored --nocapture"]
    fn diagnose_counts_by_resolution() {
        for size in [256u32, 1024] {
            let g = Generator::new(1, size, 20, 16).unwrap();
            let (mut painted, mut comps, mut segs, mut uncovered) = (0usize, 0usize, 0usize, 0usize);
            for index in 0..8u64 {
                let subject = g.subject(index, None);
                let mut rng =
                    crate::phantom::fields::stream(g.seed, subject.index, crate::phantom::fields::purpose::SPOTS);
                let spots = sample_spots(&g.spots, subject.age, &mut rng);
                let (tex, _, mask) = g.texture(&subject).unwrap();
                let c = segment(&g.map, &mask, None).len();
                let s = segment(&g.map, &mask, Some(&tex)).len();
                let gaps = (0..g.map.len()).filter(|&i| !g.map.is_covered(i)).count();
                uncovered = gaps;
                eprintln!(
                    "{size}: subject {index} age {:.1}: painted {} components {c} segments {s}",
                    subject.age,
                    spots.len()
                );
                painted += spots.len();
                comps += c;
                segs += s;
            }
            eprintln!("{size}: painted {painted} components {comps} segments {segs} (uncovered texels {uncovered})");
        }
    }
}
