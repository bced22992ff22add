//! Warping the photo by a whole-image displacement field.
//!
//! A [`DisplacementField`] is a forward map: what the original photo shows at pixel
//! `p` appears at `p + d(p)` in the result. Resampling needs the inverse, so for each
//! output pixel `q` the source point `p` with `p + d(p) = q` is found by the
//! fixed-point iteration `p ← q − d(p)` (it contracts while the field's gradient is
//! below 1, which a smooth age warp of a few pixels easily is), then the photo is
//! sampled bilinearly at `p`. Positions here are pixel indices (pixel `(x, y)` at
//! `(x, y)`); [`LinearImage::sample_bilinear`] puts pixel centres at `+0.5`.

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

use super::{DisplacementField, WarpError};

/// Fixed-point steps of the inverse map; the error shrinks by ~‖∇d‖ per step.
const INVERSE_ITERATIONS: usize = 5;

/// The photo with every point moved by `field` (forward semantics, see the module).
pub fn warp_image(image: &LinearImage, field: &DisplacementField) -> Result<LinearImage, WarpError> {
    field.check_size()?;
    if image.width != field.width || image.height != field.height {
        return Err(WarpError::ImageSizeMismatch {
            image_width: image.width,
            image_height: image.height,
            width: field.width,
            height: field.height,
        });
    }
    if image.pixels.len() != field.len() {
        return Err(WarpError::SizeMismatch {
            what: "image pixels",
            expected: field.len(),
            found: image.pixels.len(),
            width: field.width,
            height: field.height,
        });
    }
    let w = field.width as usize;
    for (i, (&dx, &dy)) in field.dx.iter().zip(&field.dy).enumerate() {
        for value in [dx, dy] {
            if !value.is_finite() {
                let (x, y) = ((i % w) as u32, (i / w) as u32);
                return Err(WarpError::NonFiniteValue { x, y, value });
            }
        }
    }
    if field.is_empty() {
        return Ok(image.clone());
    }
    let mut pixels = vec![[0.0f32; 3]; field.len()];
    pixels.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, out) in row.iter_mut().enumerate() {
            let q = [x as f32, y as f32];
            let mut p = q;
            for _ in 0..INVERSE_ITERATIONS {
                let d = sample_field(field, p[0], p[1]);
                p = [q[0] - d[0], q[1] - d[1]];
            }
            *out = image.sample_bilinear(p[0] + 0.5, p[1] + 0.5);
        }
    });
    Ok(LinearImage { width: image.width, height: image.height, pixels })
}

/// Bilinear sample of the field at index coordinates, clamped to the grid.
fn sample_field(field: &DisplacementField, x: f32, y: f32) -> [f32; 2] {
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
        // Bilinear sampling reproduces an affine image exactly.
        let (w, h) = (32u32, 24u32);
        let mut image = LinearImage::filled(w, h, [0.0; 3]);
        for y in 0..h {
            for x in 0..w {
                image.set(x, y, [x as f32 * 0.1, y as f32 * 0.2, 0.5]);
            }
        }
        let d = [1.25f32, -0.5f32];
        let out = warp_image(&image, &constant(w, h, d)).unwrap();
        for y in 1..h - 2 {
            for x in 2..w - 1 {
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
