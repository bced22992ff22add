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
            Some(tex) => components.extend(split_by_cores(tex, w, &texels)),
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

/// Splits a segment where overlapping spots merged: every darkest texel of its
/// 3×3 neighbourhood (3×3-smoothed brightness, within the segment) is a spot core,
/// and each texel goes to the nearest core. Single spots have one core.
fn split_by_cores(tex: &LinearImage, w: usize, texels: &[u32]) -> Vec<Vec<u32>> {
    if texels.len() < 6 {
        return vec![texels.to_vec()];
    }
    let h = tex.height as usize;
    let brightness = |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        let mut sum = 0.0f32;
        let mut n = 0.0f32;
        for dy in -1..=1i64 {
            for dx in -1..=1i64 {
                let (nx, ny) = (x + dx, y + dy);
                if nx >= 0 && ny >= 0 && (nx as usize) < w && (ny as usize) < h {
                    let p = tex.pixels[ny as usize * w + nx as usize];
                    sum += p[0] + p[1] + p[2];
                    n += 1.0;
                }
            }
        }
        sum / n
    };
    let values: Vec<f32> = texels.iter().map(|&t| brightness(t as usize)).collect();
    let xy = |t: u32| (((t as usize) % w) as i64, ((t as usize) / w) as i64);
    let cores: Vec<(i64, i64)> = (0..texels.len())
        .filter(|&a| {
            let (ax, ay) = xy(texels[a]);
            (0..texels.len()).all(|b| {
                let (bx, by) = xy(texels[b]);
                b == a
                    || (ax - bx).abs().max((ay - by).abs()) > 1
                    || values[a] < values[b]
                    || (values[a] == values[b] && a < b)
            })
        })
        .map(|a| xy(texels[a]))
        .collect();
    if cores.len() < 2 {
        return vec![texels.to_vec()];
    }
    let mut parts = vec![Vec::new(); cores.len()];
    for &t in texels {
        let (x, y) = xy(t);
        let k = (0..cores.len()).min_by_key(|&k| (cores[k].0 - x).pow(2) + (cores[k].1 - y).pow(2)).unwrap_or(0);
        parts[k].push(t);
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
