//! Push-pull hole filling (Gortler et al. 1996, thesis §7.4.4): unknown texels take
//! the colour of their known surroundings, smoothly, at every scale of the hole.

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

use crate::error::AgeError;

/// One pyramid level: colour (not premultiplied) and confidence in [0, 1].
struct Level {
    width: usize,
    height: usize,
    colour: Vec<[f32; 3]>,
    weight: Vec<f32>,
}

/// Fills `image` where `known` (per-texel confidence in [0, 1]) is below 1: pull builds
/// a pyramid of weighted 2×2 averages (weights summed and clamped to 1) down to 1×1,
/// push goes back up with `c = w·c_fine + (1 − w)·c_coarse`, the coarse level upsampled
/// bilinearly. Texels with `known = 1` come back bit-identical.
pub fn push_pull_fill(image: &LinearImage, known: &[f32]) -> Result<LinearImage, AgeError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if known.len() != w * h || image.pixels.len() != w * h {
        return Err(AgeError::Invalid(format!(
            "push-pull fill: the {}×{} image has {} texels but the confidence mask has {}",
            image.width,
            image.height,
            image.pixels.len(),
            known.len()
        )));
    }
    if w == 0 || h == 0 {
        return Ok(image.clone());
    }
    let weight: Vec<f32> = known.iter().map(|&k| if k.is_finite() { k.clamp(0.0, 1.0) } else { 0.0 }).collect();
    if weight.iter().all(|&k| k == 0.0) {
        return Err(AgeError::Invalid(format!(
            "push-pull fill: the {}×{} image has no known texel to fill from",
            image.width, image.height
        )));
    }
    let mut levels = vec![Level { width: w, height: h, colour: image.pixels.clone(), weight }];
    while levels.last().is_some_and(|l| l.width > 1 || l.height > 1) {
        let next = pull(levels.last().expect("non-empty"));
        levels.push(next);
    }
    // Push: each level, from the second coarsest up, is completed with the one below.
    for k in (0..levels.len() - 1).rev() {
        let (fine, coarse) = levels.split_at_mut(k + 1);
        push(&mut fine[k], &coarse[0]);
    }
    let top = levels.swap_remove(0);
    Ok(LinearImage { width: image.width, height: image.height, pixels: top.colour })
}

/// Weighted 2×2 average; the weight is the children's sum clamped to 1.
fn pull(fine: &Level) -> Level {
    let (width, height) = (fine.width.div_ceil(2), fine.height.div_ceil(2));
    let mut colour = vec![[0.0f32; 3]; width * height];
    let mut weight = vec![0.0f32; width * height];
    colour.par_chunks_mut(width).zip(weight.par_chunks_mut(width)).enumerate().for_each(|(y, (crow, wrow))| {
        for x in 0..width {
            let (mut sum, mut acc) = (0.0f32, [0.0f32; 3]);
            for yy in 2 * y..(2 * y + 2).min(fine.height) {
                for xx in 2 * x..(2 * x + 2).min(fine.width) {
                    let i = yy * fine.width + xx;
                    let wt = fine.weight[i];
                    if wt > 0.0 {
                        sum += wt;
                        for (a, &c) in acc.iter_mut().zip(&fine.colour[i]) {
                            *a += wt * c;
                        }
                    }
                }
            }
            if sum > 0.0 {
                crow[x] = acc.map(|a| a / sum);
            }
            wrow[x] = sum.min(1.0);
        }
    });
    Level { width, height, colour, weight }
}

/// Completes `fine` with the (already completed) `coarse` level.
fn push(fine: &mut Level, coarse: &Level) {
    let width = fine.width;
    let weight = &fine.weight;
    fine.colour.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        // Fine texel centre (x + 0.5) sits at coarse coordinate (x + 0.5) / 2.
        let fy = ((y as f32 + 0.5) * 0.5 - 0.5).clamp(0.0, (coarse.height - 1) as f32);
        let y0 = fy.floor() as usize;
        let y1 = (y0 + 1).min(coarse.height - 1);
        let ty = fy - y0 as f32;
        for (x, c) in row.iter_mut().enumerate() {
            let wt = weight[y * width + x];
            if wt >= 1.0 {
                continue;
            }
            let fx = ((x as f32 + 0.5) * 0.5 - 0.5).clamp(0.0, (coarse.width - 1) as f32);
            let x0 = fx.floor() as usize;
            let x1 = (x0 + 1).min(coarse.width - 1);
            let tx = fx - x0 as f32;
            let at = |xx: usize, yy: usize| coarse.colour[yy * coarse.width + xx];
            let (a, b, p, q) = (at(x0, y0), at(x1, y0), at(x0, y1), at(x1, y1));
            for k in 0..3 {
                let top = a[k] + (b[k] - a[k]) * tx;
                let bottom = p[k] + (q[k] - p[k]) * tx;
                let up = top + (bottom - top) * ty;
                c[k] = wt * c[k] + (1.0 - wt) * up;
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w × h` image from `f(x, y)` with a square hole and a disc hole unknown.
    fn with_holes(w: u32, h: u32, f: impl Fn(f32, f32) -> [f32; 3]) -> (LinearImage, Vec<f32>, LinearImage) {
        let mut truth = LinearImage::filled(w, h, [0.0; 3]);
        let mut known = vec![1.0f32; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                truth.set(x, y, f(x as f32, y as f32));
                let square = (10..22).contains(&x) && (30..45).contains(&y);
                let disc = (x as f32 - 45.0).powi(2) + (y as f32 - 15.0).powi(2) < 36.0;
                if square || disc {
                    known[(y * w + x) as usize] = 0.0;
                }
            }
        }
        let mut damaged = truth.clone();
        for (p, &k) in damaged.pixels.iter_mut().zip(&known) {
            if k == 0.0 {
                *p = [5.0, -3.0, 9.0];
            }
        }
        (damaged, known, truth)
    }

    fn max_error(a: &LinearImage, b: &LinearImage) -> f32 {
        a.pixels.iter().zip(&b.pixels).flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).abs())).fold(0.0, f32::max)
    }

    #[test]
    fn constant_image_is_refilled_and_known_texels_are_untouched() {
        let (damaged, known, truth) = with_holes(64, 57, |_, _| [0.6, 0.45, 0.3]);
        let filled = push_pull_fill(&damaged, &known).expect("fill");
        assert!(max_error(&filled, &truth) < 1e-5, "error {}", max_error(&filled, &truth));
        for ((p, q), &k) in filled.pixels.iter().zip(&damaged.pixels).zip(&known) {
            if k == 1.0 {
                assert_eq!(p, q);
            }
        }
    }

    #[test]
    fn linear_ramp_is_refilled_within_a_small_error() {
        let ramp = |x: f32, y: f32| [0.2 + 0.005 * x, 0.3 + 0.004 * y, 0.5 - 0.002 * x + 0.003 * y];
        let (damaged, known, truth) = with_holes(64, 64, ramp);
        let filled = push_pull_fill(&damaged, &known).expect("fill");
        // Hole widths ≤ 15 texels, gradient ≤ 0.005 per texel: a fill that ignored the
        // surroundings would be off by the damage value (several units).
        let err = max_error(&filled, &truth);
        assert!(err < 0.02, "ramp error {err}");
        for ((p, q), &k) in filled.pixels.iter().zip(&damaged.pixels).zip(&known) {
            if k == 1.0 {
                assert_eq!(p, q);
            }
        }
    }

    #[test]
    fn size_mismatch_and_empty_masks_are_errors() {
        let image = LinearImage::filled(4, 3, [0.5; 3]);
        let err = push_pull_fill(&image, &[1.0; 5]).expect_err("mismatch");
        assert!(err.to_string().contains("4×3") && err.to_string().contains('5'), "{err}");
        assert!(push_pull_fill(&image, &[0.0; 12]).is_err());
    }
}
