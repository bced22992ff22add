//! Warping the photo by a whole-image displacement field.
//!
//! A [`DisplacementField`] is a forward map: what the original photo shows at pixel
//! `p` appears at `p + d(p)` in the result. Resampling needs the inverse, so for each
//! output pixel `q` the source point `p` with `p + d(p) = q` is found by the
//! fixed-point iteration `p ← q − d(p)` (it contracts while the field's gradient is
//! below 1, which a smooth age warp of a few pixels easily is), then the photo is
//! sampled at `p` with Keys' cubic convolution (Catmull–Rom, a = −½). Bilinear sampling
//! low-passes every pixel it moves by a fraction of a pixel: on 20 FG-NET test faces
//! aged by ±10 years with the warp and colour change only, the finest detail band
//! (σ 0.7–1.4 px at 60 px between the eyes) lost 0.03 of its log energy with bilinear
//! sampling and gains 0.015 with this kernel (the colour change's own). Keys' kernel
//! reproduces quadratics and keeps twice bilinear's share of pixel noise at a half-pixel
//! shift (see the tests). Positions here are pixel indices (pixel `(x, y)` at `(x, y)`).

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

use super::{DisplacementField, WarpError};
use crate::pixel_window::PixelWindow;

/// Fixed-point steps of the inverse map; the error shrinks by ~‖∇d‖ per step.
const INVERSE_ITERATIONS: usize = 5;

/// The photo with every point moved by `field` (forward semantics, see the module).
pub fn warp_image(image: &LinearImage, field: &DisplacementField) -> Result<LinearImage, WarpError> {
    field.check_size()?;
    let (w, h) = (image.width as usize, image.height as usize);
    if image.pixels.len() != w * h {
        return Err(WarpError::SizeMismatch {
            what: "image pixels",
            expected: w * h,
            found: image.pixels.len(),
            width: image.width,
            height: image.height,
        });
    }
    if image.width != field.width || image.height != field.height {
        return Err(WarpError::ImageSizeMismatch {
            image_width: image.width,
            image_height: image.height,
            width: field.width,
            height: field.height,
        });
    }
    field.check_finite((0, 0))?;
    Ok(warp_by(image, PixelWindow::whole(w, h), |x, y| sample_field(field, x, y)))
}

/// The photo with every point moved by the displacement `at(x, y)` (photo pixel
/// coordinates), which is zero beyond `pixels` (a window of the photo): those pixels are
/// copied. A large photo's warp reads its field from the warp grid through `at`, so the
/// field is never enlarged to every pixel.
pub(crate) fn warp_by(
    image: &LinearImage,
    pixels: PixelWindow,
    at: impl Fn(f32, f32) -> [f32; 2] + Sync,
) -> LinearImage {
    let w = image.width as usize;
    let mut out = image.pixels.clone();
    out.par_chunks_mut(w.max(1)).enumerate().skip(pixels.y0).take(pixels.h).for_each(|(y, row)| {
        for (x, out) in row.iter_mut().enumerate().skip(pixels.x0).take(pixels.w) {
            if let Some(p) = source_point([x as f32, y as f32], &at) {
                *out = sample_cubic(image, p[0], p[1]);
            }
        }
    });
    LinearImage { width: image.width, height: image.height, pixels: out }
}

/// [`warp_by`] of a photo with an alpha channel (`alpha`, one value per pixel): the alpha
/// moves with the colour, and the colour is resampled weighted by alpha, so that the
/// hidden colour of transparent pixels (often black) does not bleed into the edge of a
/// cut-out face as it moves. Where all of a sample's taps are transparent the colour is
/// the plain sample's.
pub(crate) fn warp_with_alpha_by(
    image: &LinearImage,
    alpha: &[f32],
    pixels: PixelWindow,
    at: impl Fn(f32, f32) -> [f32; 2] + Sync,
) -> (LinearImage, Vec<f32>) {
    let w = image.width as usize;
    let mut out = image.pixels.clone();
    let mut out_alpha = alpha.to_vec();
    out.par_chunks_mut(w.max(1))
        .zip(out_alpha.par_chunks_mut(w.max(1)))
        .enumerate()
        .skip(pixels.y0)
        .take(pixels.h)
        .for_each(|(y, (row, alpha_row))| {
            let columns = row.iter_mut().zip(alpha_row.iter_mut()).enumerate().skip(pixels.x0).take(pixels.w);
            for (x, (out, out_alpha)) in columns {
                if let Some(p) = source_point([x as f32, y as f32], &at) {
                    (*out, *out_alpha) = sample_cubic_with_alpha(image, alpha, p[0], p[1]);
                }
            }
        });
    (LinearImage { width: image.width, height: image.height, pixels: out }, out_alpha)
}

/// The point of the photo that the displacement `at` moves to the output pixel `q`
/// (see the module), or `None` where nothing moves and the pixel keeps the photo's value:
/// the same value the kernel gives at an integer position, without its 16 taps.
fn source_point(q: [f32; 2], at: &impl Fn(f32, f32) -> [f32; 2]) -> Option<[f32; 2]> {
    // Where the field is zero the first step is a fixed point: all of the photo beyond
    // the warp band.
    let mut d = at(q[0], q[1]);
    if d == [0.0; 2] {
        return None;
    }
    let mut p = q;
    for step in 0..INVERSE_ITERATIONS {
        if step > 0 {
            d = at(p[0], p[1]);
        }
        let next = [q[0] - d[0], q[1] - d[1]];
        // At a fixed point the remaining steps give it again.
        if next == p {
            break;
        }
        p = next;
    }
    (p != q).then_some(p)
}

/// Keys' cubic convolution weight (a = −½) at offset `t` from a tap.
fn keys_weight(t: f32) -> f32 {
    const A: f32 = -0.5;
    let t = t.abs();
    if t <= 1.0 {
        ((A + 2.0) * t - (A + 3.0)) * t * t + 1.0
    } else if t < 2.0 {
        ((A * t - 5.0 * A) * t + 8.0 * A) * t - 4.0 * A
    } else {
        0.0
    }
}

/// The four taps' indices (clamped to `0..n`, the edge pixel repeated) and weights of a
/// cubic sample at index coordinate `x`.
fn cubic_taps(x: f32, n: usize) -> ([usize; 4], [f32; 4]) {
    let base = x.floor();
    let t = x - base;
    let last = n as i64 - 1;
    let index = |k: i64| (base as i64 + k).clamp(0, last) as usize;
    (
        [index(-1), index(0), index(1), index(2)],
        [keys_weight(t + 1.0), keys_weight(t), keys_weight(1.0 - t), keys_weight(2.0 - t)],
    )
}

/// Cubic sample of the image at index coordinates, the edge pixels repeated beyond the
/// image, kept within the range of its 16 taps: the kernel's ring next to a hard edge
/// would otherwise make light negative beside a dark one.
fn sample_cubic(image: &LinearImage, x: f32, y: f32) -> [f32; 3] {
    let (w, h) = (image.width as usize, image.height as usize);
    let (xs, wx) = cubic_taps(x, w);
    let (ys, wy) = cubic_taps(y, h);
    let mut out = [0.0f32; 3];
    let mut low = [f32::INFINITY; 3];
    let mut high = [f32::NEG_INFINITY; 3];
    for (&row, &wr) in ys.iter().zip(&wy) {
        let mut line = [0.0f32; 3];
        for (&col, &wc) in xs.iter().zip(&wx) {
            let p = image.pixels[row * w + col];
            for k in 0..3 {
                line[k] += wc * p[k];
                low[k] = low[k].min(p[k]);
                high[k] = high[k].max(p[k]);
            }
        }
        for k in 0..3 {
            out[k] += wr * line[k];
        }
    }
    std::array::from_fn(|k| out[k].clamp(low[k], high[k]))
}

/// [`sample_cubic`] of the colour weighted by `alpha` (the premultiplied colour's sample
/// over the alpha's), and the alpha's own sample, each kept within its taps' range.
fn sample_cubic_with_alpha(image: &LinearImage, alpha: &[f32], x: f32, y: f32) -> ([f32; 3], f32) {
    let (w, h) = (image.width as usize, image.height as usize);
    let (xs, wx) = cubic_taps(x, w);
    let (ys, wy) = cubic_taps(y, h);
    let (mut premultiplied, mut weight) = ([0.0f32; 3], 0.0f32);
    let (mut low, mut high) = ([f32::INFINITY; 4], [f32::NEG_INFINITY; 4]);
    for (&row, &wr) in ys.iter().zip(&wy) {
        for (&col, &wc) in xs.iter().zip(&wx) {
            let (p, a) = (image.pixels[row * w + col], alpha[row * w + col]);
            let tap = [p[0], p[1], p[2], a];
            for k in 0..4 {
                low[k] = low[k].min(tap[k]);
                high[k] = high[k].max(tap[k]);
            }
            for k in 0..3 {
                premultiplied[k] += wr * wc * a * p[k];
            }
            weight += wr * wc * a;
        }
    }
    let sampled_alpha = weight.clamp(low[3], high[3]);
    // Below a 256th of opacity the weighted colour is mostly rounding: the plain sample.
    let colour = if weight > 1.0 / 256.0 {
        std::array::from_fn(|k| (premultiplied[k] / weight).clamp(low[k], high[k]))
    } else {
        sample_cubic(image, x, y)
    };
    (colour, sampled_alpha)
}

/// Bilinear sample of the field at index coordinates, clamped to the grid.
pub(crate) fn sample_field(field: &DisplacementField, x: f32, y: f32) -> [f32; 2] {
    let (w, h) = (field.width as usize, field.height as usize);
    let fx = x.clamp(0.0, (w - 1) as f32);
    let fy = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (fx - x0 as f32, fy - y0 as f32);
    let lerp2 = |c: &[f32]| {
        let top = c[y0 * w + x0] + (c[y0 * w + x1] - c[y0 * w + x0]) * tx;
        let bottom = c[y1 * w + x0] + (c[y1 * w + x1] - c[y1 * w + x0]) * tx;
        top + (bottom - top) * ty
    };
    [lerp2(&field.dx), lerp2(&field.dy)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(w: u32, h: u32) -> LinearImage {
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = (x as f32, y as f32);
                image.set(x, y, [(0.3 * fx).sin() * (0.2 * fy).cos(), fx / w as f32, (fx * fy) % 7.0]);
            }
        }
        image
    }

    fn constant(w: u32, h: u32, d: [f32; 2]) -> DisplacementField {
        let n = (w * h) as usize;
        DisplacementField { width: w, height: h, dx: vec![d[0]; n], dy: vec![d[1]; n] }
    }

    #[test]
    fn a_cut_out_keeps_its_colour_at_its_moving_edge() {
        // An opaque disc of one colour on transparent black, moved by 0.4 px: weighted by
        // alpha, every visible pixel keeps the disc's colour; sampled plainly, the edge
        // would take the hidden black.
        let (w, h) = (40u32, 40u32);
        let skin = [0.8, 0.5, 0.4];
        let inside = |i: usize| (((i % 40) as f32 - 20.0).hypot((i / 40) as f32 - 20.0) < 10.0) as u8 as f32;
        let image =
            LinearImage { width: w, height: h, pixels: (0..1600).map(|i| skin.map(|v| v * inside(i))).collect() };
        let alpha: Vec<f32> = (0..1600).map(inside).collect();
        let shift = |_: f32, _: f32| [0.4, 0.0];
        let (moved, moved_alpha) = warp_with_alpha_by(&image, &alpha, PixelWindow::whole(40, 40), shift);
        let plain = warp_by(&image, PixelWindow::whole(40, 40), shift);
        let alpha_image = LinearImage { width: w, height: h, pixels: alpha.iter().map(|&a| [a; 3]).collect() };
        let plain_alpha = warp_by(&alpha_image, PixelWindow::whole(40, 40), shift);
        let (mut edge_pixels, mut darkest_plain) = (0, 1.0f32);
        for (i, &a) in moved_alpha.iter().enumerate() {
            assert!((a - plain_alpha.pixels[i][0]).abs() < 1e-5, "pixel {i}: alpha {a}");
            if a > 0.05 {
                let colour = moved.pixels[i];
                assert!(colour.iter().zip(&skin).all(|(c, s)| (c - s).abs() < 1e-5), "pixel {i}: {colour:?}");
                if a < 0.95 {
                    edge_pixels += 1;
                    darkest_plain = darkest_plain.min(plain.pixels[i][0] / skin[0]);
                }
            }
        }
        assert!(edge_pixels > 10, "{edge_pixels} edge pixels");
        assert!(darkest_plain < 0.8, "the plain warp kept the edge at {darkest_plain} of the colour");
        // Opaque everywhere, the weighted warp is the plain one.
        let pattern = pattern(30, 20);
        let (opaque, _) = warp_with_alpha_by(&pattern, &[1.0; 600], PixelWindow::whole(30, 20), shift);
        let plain = warp_by(&pattern, PixelWindow::whole(30, 20), shift);
        for (a, b) in opaque.pixels.iter().zip(&plain.pixels) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-5, "{a:?} against {b:?}");
            }
        }
    }

    #[test]
    fn zero_field_is_identity() {
        let image = pattern(37, 23);
        let out = warp_image(&image, &DisplacementField::zeros(37, 23)).unwrap();
        assert_eq!(out, image);
    }

    #[test]
    fn integer_shift_moves_the_image() {
        let image = pattern(40, 30);
        let out = warp_image(&image, &constant(40, 30, [3.0, -2.0])).unwrap();
        for y in 0..28 {
            for x in 3..40 {
                // What was at (x − 3, y + 2) is now at (x, y).
                assert_eq!(out.get(x, y), image.get(x - 3, y + 2), "({x}, {y})");
            }
        }
        assert_ne!(out, image);
    }

    #[test]
    fn fractional_shift_of_a_ramp_is_exact() {
        // Keys' kernel reproduces an affine (indeed a quadratic) image exactly.
        let (w, h) = (32u32, 24u32);
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                image.set(x, y, [x as f32 * 0.1, y as f32 * 0.2, 0.5]);
            }
        }
        let d = [1.25f32, -0.5f32];
        let out = warp_image(&image, &constant(w, h, d)).unwrap();
        // Away from the edges, where the kernel's taps repeat the edge pixel.
        for y in 1..h - 3 {
            for x in 3..w - 1 {
                let p = out.get(x, y);
                assert!((p[0] - (x as f32 - d[0]) * 0.1).abs() < 1e-5, "x at ({x}, {y}): {}", p[0]);
                assert!((p[1] - (y as f32 - d[1]) * 0.2).abs() < 1e-5, "y at ({x}, {y}): {}", p[1]);
            }
        }
    }

    #[test]
    fn varying_field_is_inverted() {
        // d(p) = s (p − c) scales about c: the source of q is c + (q − c) / (1 + s).
        let (w, h) = (64u32, 48u32);
        let (s, c) = (0.08f32, [30.0f32, 20.0f32]);
        let mut field = DisplacementField::zeros(w, h);
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                field.dx[i] = s * (x as f32 - c[0]);
                field.dy[i] = s * (y as f32 - c[1]);
                image.set(x, y, [x as f32, y as f32, 0.0]);
            }
        }
        let out = warp_image(&image, &field).unwrap();
        for y in 5..h - 5 {
            for x in 5..w - 5 {
                let p = out.get(x, y);
                let ex = c[0] + (x as f32 - c[0]) / (1.0 + s);
                let ey = c[1] + (y as f32 - c[1]) / (1.0 + s);
                assert!((p[0] - ex).abs() < 1e-3 && (p[1] - ey).abs() < 1e-3, "({x}, {y}): {p:?}");
            }
        }
    }

    #[test]
    fn stopping_at_a_fixed_point_gives_every_iterations_bits() {
        // A field that moves the middle and is zero around it: both kinds of pixel.
        let (w, h) = (50u32, 40u32);
        let image = pattern(w, h);
        let mut field = DisplacementField::zeros(w, h);
        for y in 10..30u32 {
            for x in 12..38u32 {
                let i = (y * w + x) as usize;
                let (fx, fy) = (x as f32 - 25.0, y as f32 - 20.0);
                (field.dx[i], field.dy[i]) = (0.6 * (0.3 * fy).sin() + 0.05 * fx, 0.4 * (0.2 * fx).cos() - 0.03 * fy);
            }
        }
        let out = warp_image(&image, &field).unwrap();
        let mut moved = 0;
        for y in 0..h {
            for x in 0..w {
                let q = [x as f32, y as f32];
                let mut p = q;
                for _ in 0..INVERSE_ITERATIONS {
                    let d = sample_field(&field, p[0], p[1]);
                    p = [q[0] - d[0], q[1] - d[1]];
                }
                let expected = if p == q { image.get(x, y) } else { sample_cubic(&image, p[0], p[1]) };
                assert_eq!(out.get(x, y).map(f32::to_bits), expected.map(f32::to_bits), "({x}, {y})");
                moved += (p != q) as usize;
            }
        }
        assert!(moved > 400, "{moved} pixels moved");
    }

    #[test]
    fn fractional_shift_of_a_quadratic_is_exact() {
        let (w, h) = (30u32, 20u32);
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        let f = |x: f32, y: f32| 0.01 * x * x + 0.02 * x * y + 0.03 * y * y + 1.0;
        for y in 0..h {
            for x in 0..w {
                image.set(x, y, [f(x as f32, y as f32); 3]);
            }
        }
        let d = [0.4f32, -0.7f32];
        let out = warp_image(&image, &constant(w, h, d)).unwrap();
        for y in 2..h - 3 {
            for x in 3..w - 2 {
                let expected = f(x as f32 - d[0], y as f32 - d[1]);
                assert!(
                    (out.get(x, y)[0] - expected).abs() < 1e-4,
                    "({x}, {y}): {} against {expected}",
                    out.get(x, y)[0]
                );
            }
        }
    }

    /// Energy of the finest detail (the image less its 3 × 3 box mean) inside a margin.
    fn fine_energy(image: &LinearImage, margin: u32) -> f64 {
        let mut sum = 0.0;
        for y in margin..image.height - margin {
            for x in margin..image.width - margin {
                let mut mean = 0.0;
                for (dx, dy) in (-1i32..=1).flat_map(|a| (-1i32..=1).map(move |b| (a, b))) {
                    mean += image.get((x as i32 + dx) as u32, (y as i32 + dy) as u32)[0] / 9.0;
                }
                sum += ((image.get(x, y)[0] - mean) as f64).powi(2);
            }
        }
        sum
    }

    #[test]
    fn a_half_pixel_shift_keeps_twice_the_finest_detail_bilinear_sampling_keeps() {
        // Pixel noise (the skin's pores at FG-NET's resolution) shifted by half a pixel both
        // ways, the worst case of any resampling: bilinear averaging of 2 × 2 pixels keeps
        // 0.13 of its energy above the 3 × 3 mean, the cubic kernel 0.26.
        let (w, h) = (64u32, 64u32);
        let mut state = 12345u64;
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                image.set(x, y, [0.5 + ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2; 3]);
            }
        }
        let out = warp_image(&image, &constant(w, h, [0.5, 0.5])).unwrap();
        let kept = fine_energy(&out, 4) / fine_energy(&image, 4);
        let mut bilinear = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                bilinear.set(x, y, image.sample_bilinear(x as f32, y as f32));
            }
        }
        let kept_bilinear = fine_energy(&bilinear, 4) / fine_energy(&image, 4);
        assert!(kept_bilinear < 0.15, "bilinear kept {kept_bilinear:.3}");
        assert!(kept > 0.22 && kept > 1.8 * kept_bilinear, "cubic kept {kept:.3}, bilinear {kept_bilinear:.3}");
    }

    #[test]
    fn dark_edges_do_not_ring_below_zero() {
        let (w, h) = (16u32, 8u32);
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 8..w {
                image.set(x, y, [1.0; 3]);
            }
        }
        let out = warp_image(&image, &constant(w, h, [0.3, 0.0])).unwrap();
        assert!(out.pixels.iter().all(|p| p.iter().all(|&v| (0.0..=1.0).contains(&v))));
        // The edge moved by 0.3 px: the pixel beside it takes 0.3 of the bright side's light
        // (a little more: the kernel is steeper than a linear ramp).
        let beside = out.get(8, 3)[0];
        assert!((0.6..0.8).contains(&beside), "{beside}");
    }

    #[test]
    fn mismatched_input_is_reported() {
        let image = pattern(6, 4);
        assert!(matches!(
            warp_image(&image, &DisplacementField::zeros(4, 6)),
            Err(WarpError::ImageSizeMismatch { image_width: 6, image_height: 4, .. })
        ));
        let mut field = DisplacementField::zeros(6, 4);
        field.dx[7] = f32::INFINITY;
        assert!(matches!(warp_image(&image, &field), Err(WarpError::NonFiniteValue { x: 1, y: 1, .. })));
        let empty = LinearImage { width: 0, height: 0, pixels: vec![] };
        assert_eq!(warp_image(&empty, &DisplacementField::zeros(0, 0)).unwrap(), empty);
    }
}
