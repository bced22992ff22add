//! Distance transforms on pixel masks, linear in the pixel count (a 12-megapixel photo's
//! masks are transformed in a fraction of a second, where growing a disc or eroding a
//! mask step by step costs the area of the disc or the width of the band per pixel).

use rayon::prelude::*;

/// Stands for "no seed in reach" before the square root; finite so the lower envelope's
/// intersections stay finite.
const FAR: f64 = 1e20;

/// Exact squared Euclidean distance (pixels²) from every pixel of the row-major `w × h`
/// grid to the nearest `seed` pixel (Felzenszwalb and Huttenlocher's lower envelope of
/// parabolas, rows then columns); about `1e20` where there is no seed at all.
pub fn squared_distance_to(seeds: &[bool], w: usize, h: usize) -> Vec<f64> {
    let mut d: Vec<f64> = seeds.iter().map(|&s| if s { 0.0 } else { FAR }).collect();
    if w == 0 || h == 0 {
        return d;
    }
    d.par_chunks_mut(w).for_each(|row| {
        let line = row.to_vec();
        lower_envelope(&line, row);
    });
    let columns: Vec<Vec<f64>> = (0..w)
        .into_par_iter()
        .map(|x| {
            let line: Vec<f64> = (0..h).map(|y| d[y * w + x]).collect();
            let mut out = vec![0.0; h];
            lower_envelope(&line, &mut out);
            out
        })
        .collect();
    for (x, column) in columns.iter().enumerate() {
        for (y, &v) in column.iter().enumerate() {
            d[y * w + x] = v;
        }
    }
    d
}

/// One-dimensional squared distance transform: `out[q] = min_p (q − p)² + f[p]`.
fn lower_envelope(f: &[f64], out: &mut [f64]) {
    let n = f.len();
    let mut vertex = vec![0usize; n];
    let mut boundary = vec![0.0f64; n + 1];
    let mut k = 0;
    boundary[0] = f64::NEG_INFINITY;
    boundary[1] = f64::INFINITY;
    let intersection = |q: usize, p: usize| {
        let (qf, pf) = (q as f64, p as f64);
        ((f[q] + qf * qf) - (f[p] + pf * pf)) / (2.0 * (qf - pf))
    };
    for q in 1..n {
        let mut s = intersection(q, vertex[k]);
        while s <= boundary[k] {
            k -= 1;
            s = intersection(q, vertex[k]);
        }
        k += 1;
        vertex[k] = q;
        boundary[k] = s;
        boundary[k + 1] = f64::INFINITY;
    }
    k = 0;
    for (q, value) in out.iter_mut().enumerate() {
        while boundary[k + 1] < q as f64 {
            k += 1;
        }
        let p = vertex[k];
        *value = (q as f64 - p as f64).powi(2) + f[p];
    }
}

/// City-block distance (pixels) from every `inside` pixel to the nearest pixel that is
/// not inside, the image's outside counting as not inside; 0 outside. This is the step
/// at which repeated erosion with the 4-neighbour cross removes the pixel, plus one.
pub fn city_block_depth(inside: &[bool], w: usize, h: usize) -> Vec<u32> {
    let mut d: Vec<u32> = inside.iter().map(|&c| if c { u32::MAX / 2 } else { 0 }).collect();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let left = if x > 0 { d[i - 1] } else { 0 };
            let up = if y > 0 { d[i - w] } else { 0 };
            d[i] = d[i].min(left + 1).min(up + 1);
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            let right = if x + 1 < w { d[i + 1] } else { 0 };
            let down = if y + 1 < h { d[i + w] } else { 0 };
            d[i] = d[i].min(right + 1).min(down + 1);
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pseudo-random mask, deterministic.
    fn mask(w: usize, h: usize, share: u32) -> Vec<bool> {
        let mut state = 12345u32;
        (0..w * h)
            .map(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (state >> 24) < share
            })
            .collect()
    }

    #[test]
    fn squared_distance_matches_brute_force() {
        let (w, h) = (37, 23);
        let seeds = mask(w, h, 6);
        let d = squared_distance_to(&seeds, w, h);
        for y in 0..h {
            for x in 0..w {
                let best = (0..w * h)
                    .filter(|&j| seeds[j])
                    .map(|j| ((j % w) as f64 - x as f64).powi(2) + ((j / w) as f64 - y as f64).powi(2))
                    .fold(f64::INFINITY, f64::min);
                assert_eq!(d[y * w + x], best, "at ({x}, {y})");
            }
        }
        assert!(squared_distance_to(&[false; 12], 4, 3).iter().all(|&v| v >= 1e19));
    }

    #[test]
    fn city_block_depth_is_the_erosion_step_plus_one() {
        let (w, h) = (31, 19);
        let mut inside = mask(w, h, 230);
        let depth = city_block_depth(&inside, w, h);
        for step in 1..=20u32 {
            for i in 0..w * h {
                assert_eq!(inside[i], depth[i] >= step, "step {step}, pixel {i}");
            }
            inside = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    inside[i]
                        && x > 0
                        && y > 0
                        && x + 1 < w
                        && y + 1 < h
                        && inside[i - 1]
                        && inside[i + 1]
                        && inside[i - w]
                        && inside[i + w]
                })
                .collect();
        }
    }
}
