//! Gaussian blurs of one-channel images (zero outside the image): the direct separable
//! blur, and a low-pass that works on a reduced copy when σ spans many pixels (the faces
//! of 12-megapixel photos, where the direct blur cost seconds per target age), and the
//! blur weighted by a mask (`G*(w·v) / G*w`) that smooths values over a face only.

use rayon::prelude::*;

/// Separable Gaussian blur (σ in pixels or texels, ±3σ support, zero outside the image).
pub fn gaussian_blur(values: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    separable_blur(values, w, h, &normalised_taps(sigma))
}

/// [`gaussian_taps`] scaled to sum to 1.
fn normalised_taps(sigma: f32) -> Vec<f32> {
    let kernel = gaussian_taps(sigma);
    let sum: f32 = kernel.iter().sum();
    kernel.iter().map(|k| k / sum).collect()
}

/// [`gaussian_blur`] of the `C` channels `value(x, y)` of a `w × h` image, at the `needed`
/// pixels only (zero elsewhere), each channel to the bit: the same taps summed in the
/// same order. The rows are blurred only where a needed pixel's column reads them, so a
/// sparse set of pixels (the texels' reads of a large photo's face) costs a fraction.
pub(crate) fn gaussian_blur_at<const C: usize>(
    value: impl Fn(usize, usize) -> [f32; C] + Sync,
    w: usize,
    h: usize,
    sigma: f32,
    needed: &[bool],
) -> Vec<[f32; C]> {
    gaussian_blur_rows_at(value, w, h, 0..h, sigma, needed)
}

/// [`gaussian_blur_at`] for the image's rows `rows` only: `needed` and the result hold
/// those rows (`rows.len() × w`), and the values are those of the whole image's blur, to
/// the bit (the rows above and below are read as far as the kernel reaches). A large
/// image blurred a band of rows at a time keeps only a band's buffers.
pub(crate) fn gaussian_blur_rows_at<const C: usize>(
    value: impl Fn(usize, usize) -> [f32; C] + Sync,
    w: usize,
    h: usize,
    rows: std::ops::Range<usize>,
    sigma: f32,
    needed: &[bool],
) -> Vec<[f32; C]> {
    let kernel = normalised_taps(sigma);
    let radius = kernel.len() / 2;
    let rows = rows.start.min(h)..rows.end.min(h);
    // The row pass covers the band and the rows its column pass reads.
    let (top, bottom) = (rows.start.saturating_sub(radius), (rows.end + radius).min(h));
    let mut marked = vec![false; (bottom - top) * w];
    marked[(rows.start - top) * w..(rows.end - top) * w].copy_from_slice(&needed[..rows.len() * w]);
    let read = within_rows(&marked, w, bottom - top, radius);
    drop(marked);
    let mut tmp = vec![[0.0f32; C]; (bottom - top) * w];
    tmp.par_chunks_mut(w.max(1)).enumerate().for_each(|(row, out)| {
        let y = top + row;
        for (x, o) in out.iter_mut().enumerate().filter(|(x, _)| read[row * w + x]) {
            let first = radius.saturating_sub(x);
            let last = (w - 1 + radius - x).min(kernel.len() - 1);
            for (k, &kv) in kernel.iter().enumerate().take(last + 1).skip(first) {
                let v = value(x + k - radius, y);
                for c in 0..C {
                    o[c] += kv * v[c];
                }
            }
        }
    });
    let mut out = vec![[0.0f32; C]; rows.len() * w];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(row, out)| {
        let y = rows.start + row;
        for (x, o) in out.iter_mut().enumerate().filter(|(x, _)| needed[row * w + x]) {
            for (k, &kv) in kernel.iter().enumerate() {
                let yy = y as isize + k as isize - radius as isize;
                if yy >= 0 && (yy as usize) < h {
                    let v = tmp[(yy as usize - top) * w + x];
                    for c in 0..C {
                        o[c] += kv * v[c];
                    }
                }
            }
        }
    });
    out
}

/// Per pixel of a `w × h` grid: whether a `marked` pixel of its column lies within
/// `radius` rows.
fn within_rows(marked: &[bool], w: usize, h: usize, radius: usize) -> Vec<bool> {
    let mut near = vec![false; w * h];
    // Down the columns, then up: rows since the last marked pixel of each column.
    let mut sweep = |rows: &mut dyn Iterator<Item = usize>| {
        let mut since = vec![usize::MAX; w];
        for y in rows {
            let row = y * w..(y + 1) * w;
            for ((since, &marked), near) in since.iter_mut().zip(&marked[row.clone()]).zip(&mut near[row]) {
                *since = if marked { 0 } else { since.saturating_add(1) };
                *near |= *since <= radius;
            }
        }
    };
    sweep(&mut (0..h));
    sweep(&mut (0..h).rev());
    near
}

/// The unnormalised Gaussian taps `exp(−d² / 2σ²)` for `d` in ±⌈3σ⌉ (σ > 0).
pub(crate) fn gaussian_taps(sigma: f32) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as isize;
    (-radius..=radius).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect()
}

/// `values` convolved with `kernel` (odd length, centred) along rows, then along
/// columns; taps outside the image are left out. Each output sums its taps in kernel
/// order, so callers with the same kernel get the same bits whatever the image size.
pub(crate) fn separable_blur(values: &[f32], w: usize, h: usize, kernel: &[f32]) -> Vec<f32> {
    let radius = kernel.len() / 2;
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        let src = &values[y * w..(y + 1) * w];
        for (x, o) in row.iter_mut().enumerate() {
            // The taps that fall inside the row: no bounds test per tap.
            let first = radius.saturating_sub(x);
            let last = (w - 1 + radius - x).min(kernel.len() - 1);
            let mut acc = 0.0;
            for (k, &kv) in kernel.iter().enumerate().take(last + 1).skip(first) {
                acc += kv * src[x + k - radius];
            }
            *o = acc;
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        for (k, &kv) in kernel.iter().enumerate() {
            let yy = y as isize + k as isize - radius as isize;
            if yy >= 0 && (yy as usize) < h {
                let src = &tmp[yy as usize * w..(yy as usize + 1) * w];
                row.iter_mut().zip(src).for_each(|(o, &v)| *o += kv * v);
            }
        }
    });
    out
}

/// The block side of [`low_pass`]'s reduced copy for `sigma` (1: the direct blur), on
/// an image at least twice as large on each side.
pub(crate) fn low_pass_block(sigma: f32) -> usize {
    reduction_block(usize::MAX, usize::MAX, sigma).unwrap_or(1)
}

/// How far (pixels) the input reaches into [`low_pass`]'s value at a pixel: a window of
/// the image that starts a multiple of [`low_pass_block`] pixels from the image's edge and
/// holds a pixel this far from its own edges (or shares the image's) gives the pixel the
/// same value, to the bit.
pub(crate) fn low_pass_reach(sigma: f32) -> usize {
    let d = low_pass_block(sigma);
    if d == 1 {
        return (3.0 * sigma).ceil() as usize;
    }
    // The two block centres read, their blur's taps, and a block for partial ones.
    ((3.0 * reduced_sigma(sigma, d)).ceil() as usize + 2) * d + d
}

/// σ of the blur of the copy reduced by blocks of `d`, in blocks: block mean, blur and
/// bilinear enlargement together have variance σ².
fn reduced_sigma(sigma: f32, d: usize) -> f32 {
    let d2 = (d * d) as f32;
    (sigma * sigma - (d2 - 1.0) / 12.0 - d2 / 6.0).max(0.25).sqrt() / d as f32
}

/// σ (pixels) from which [`low_pass`] works on a reduced copy.
pub(crate) const DIRECT_SIGMA: f32 = 4.0;

/// The block side of [`low_pass`]'s reduced copy of a `w × h` image, `None` for the
/// direct blur.
fn reduction_block(w: usize, h: usize, sigma: f32) -> Option<usize> {
    let d = (sigma / 2.0).floor() as usize;
    (sigma >= DIRECT_SIGMA && d >= 2 && w / 2 >= d && h / 2 >= d).then_some(d)
}

/// The two block centres (of `n`) between which [`low_pass`] enlarges pixel `x` from its
/// copy reduced by blocks of `d`, and the second one's weight. Pixel x lies at
/// (x + ½)/d − ½ = (2x + 1 − d) / 2d between the block centres: its whole and fractional
/// parts come from integers, so a window that starts whole blocks later reads the same
/// weights, to the bit.
fn enlargement_taps(x: usize, n: usize, d: usize) -> (usize, usize, f32) {
    let (num, den) = (2 * x as i64 + 1 - d as i64, 2 * d as i64);
    let i = num.div_euclid(den);
    if i < 0 {
        (0, 1.min(n - 1), 0.0)
    } else if i as usize >= n - 1 {
        (n - 1, n - 1, 0.0)
    } else {
        (i as usize, i as usize + 1, num.rem_euclid(den) as f32 / den as f32)
    }
}

/// A Gaussian low-pass of width `sigma` (pixels, zero outside): direct for small σ, else
/// on a copy reduced by block means of `d = ⌊σ / 2⌋` pixels, blurred so that the block
/// mean, the blur and the bilinear enlargement back together have variance σ². Near the
/// image's edge it departs from the direct blur (the enlargement clamps); callers that
/// divide by the low-pass of their weights cancel that.
pub(crate) fn low_pass(values: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let Some(d) = reduction_block(w, h, sigma) else {
        return gaussian_blur(values, w, h, sigma);
    };
    let (sw, sh) = (w.div_ceil(d), h.div_ceil(d));
    let mut small = vec![0.0f32; sw * sh];
    small.par_chunks_mut(sw).enumerate().for_each(|(sy, row)| {
        let rows = sy * d..((sy + 1) * d).min(h);
        for (sx, out) in row.iter_mut().enumerate() {
            let columns = sx * d..((sx + 1) * d).min(w);
            let sum: f32 =
                rows.clone().map(|y| values[y * w + columns.start..y * w + columns.end].iter().sum::<f32>()).sum();
            *out = sum / (rows.len() * columns.len()).max(1) as f32;
        }
    });
    let small = gaussian_blur(&small, sw, sh, reduced_sigma(sigma, d));
    // The columns' taps once, not per pixel (the enlargement is most of the low-pass).
    let columns: Vec<(usize, usize, f32)> = (0..w).map(|x| enlargement_taps(x, sw, d)).collect();
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (y0, y1, ty) = enlargement_taps(y, sh, d);
        for (o, &(x0, x1, tx)) in row.iter_mut().zip(&columns) {
            let top = small[y0 * sw + x0] * (1.0 - tx) + small[y0 * sw + x1] * tx;
            let bottom = small[y1 * sw + x0] * (1.0 - tx) + small[y1 * sw + x1] * tx;
            *o = top * (1.0 - ty) + bottom * ty;
        }
    });
    out
}

/// [`low_pass`] of 1 over a `w × h` image as two factors, along x and along y, whose
/// product is the low-pass at each pixel up to rounding: the low-pass of a constant is
/// separable, and a caller that divides by it keeps two lines instead of an image.
pub(crate) fn low_pass_of_ones(w: usize, h: usize, sigma: f32) -> (Vec<f32>, Vec<f32>) {
    if w == 0 || h == 0 {
        return (vec![0.0; w], vec![0.0; h]);
    }
    let block = reduction_block(w, h, sigma);
    // The direct blur's taps, or those of the reduced copy's blur (its block means of ones
    // are ones).
    let kernel = normalised_taps(block.map_or(sigma, |d| reduced_sigma(sigma, d)));
    let radius = kernel.len() / 2;
    // The taps of a line's blur that fall inside it, summed.
    let blurred_ones = |n: usize| -> Vec<f32> {
        (0..n)
            .map(|x| {
                let (first, last) = (radius.saturating_sub(x), (n - 1 + radius - x).min(kernel.len() - 1));
                kernel[first..=last].iter().sum()
            })
            .collect()
    };
    let line = |n: usize| -> Vec<f32> {
        match block {
            None => blurred_ones(n),
            Some(d) => {
                let small = blurred_ones(n.div_ceil(d));
                (0..n)
                    .map(|x| {
                        let (a, b, t) = enlargement_taps(x, small.len(), d);
                        small[a] * (1.0 - t) + small[b] * t
                    })
                    .collect()
            }
        }
    };
    (line(w), line(h))
}

/// Separable Gaussian smoothing weighted by a mask: `G*(w·v) / G*w` where `w > 0`,
/// values elsewhere untouched. The normaliser is computed once for all channels.
pub(crate) struct MaskedBlur<'a> {
    weight: &'a [f32],
    /// `G*w` on `bounds`.
    norm: Vec<f32>,
    sigma: f32,
    /// The unnormalised kernel of the direct blur (its sum cancels in `G*(w·v) / G*w`);
    /// empty when the low-pass blurs instead.
    kernel: Vec<f32>,
    width: usize,
    /// The rectangle (`x0, y0, x1, y1`, exclusive ends) of the pixels with weight > 0,
    /// grown by the kernel's radius: the blur is zero outside it, so it is computed only
    /// there (the face is a small part of a large photo).
    bounds: (usize, usize, usize, usize),
}

impl<'a> MaskedBlur<'a> {
    /// How far (pixels) the blur reaches: the `bounds` grow by this much.
    pub(crate) fn radius(sigma: f32) -> usize {
        if sigma > 0.0 {
            (3.0 * sigma).ceil() as usize
        } else {
            0
        }
    }

    pub(crate) fn new(weight: &'a [f32], width: usize, height: usize, sigma: f32) -> Self {
        let radius = Self::radius(sigma);
        // The direct blur's taps; from DIRECT_SIGMA on the low-pass makes its own.
        let kernel = if sigma > 0.0 && sigma < DIRECT_SIGMA { gaussian_taps(sigma) } else { Vec::new() };
        let (mut x0, mut y0, mut x1, mut y1) = (width, height, 0, 0);
        for (i, _) in weight.iter().enumerate().filter(|(_, &w)| w > 0.0) {
            let (x, y) = (i % width.max(1), i / width.max(1));
            (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
        }
        let bounds = if x0 < x1 {
            (x0.saturating_sub(radius), y0.saturating_sub(radius), (x1 + radius).min(width), (y1 + radius).min(height))
        } else {
            (0, 0, 0, 0)
        };
        let mut blur = Self { weight, norm: Vec::new(), sigma, kernel, width, bounds };
        if sigma > 0.0 {
            blur.norm = blur.convolve(|i| weight[i]);
        }
        blur
    }

    pub(crate) fn apply(&self, values: &mut [f32]) {
        if self.norm.is_empty() {
            return;
        }
        let smoothed = self.convolve(|i| values[i] * self.weight[i]);
        let (x0, y0, x1, _) = self.bounds;
        for (j, (s, n)) in smoothed.iter().zip(&self.norm).enumerate() {
            let i = (y0 + j / (x1 - x0)) * self.width + x0 + j % (x1 - x0);
            if self.weight[i] > 0.0 && *n > 0.0 {
                values[i] = s / n;
            }
        }
    }

    /// The blur of `values` on the whole image (zero outside `bounds`).
    pub(crate) fn convolve_full(&self, values: &[f32]) -> Vec<f32> {
        self.on_whole_image(&self.convolve(|i| values[i]), values.len())
    }

    /// `G*w` on the whole image.
    pub(crate) fn norm_full(&self) -> Vec<f32> {
        self.on_whole_image(&self.norm, self.weight.len())
    }

    /// Values on `bounds` placed into an image of `len` pixels, zero elsewhere.
    fn on_whole_image(&self, on_bounds: &[f32], len: usize) -> Vec<f32> {
        let mut full = vec![0.0f32; len];
        let (x0, y0, x1, _) = self.bounds;
        for (j, &v) in on_bounds.iter().enumerate() {
            full[(y0 + j / (x1 - x0)) * self.width + x0 + j % (x1 - x0)] = v;
        }
        full
    }

    /// The blur of `value(i)` (pixel index of the full image) on `bounds`: the direct
    /// separable blur for small σ (every FG-NET face), the reduced low-pass from
    /// [`DIRECT_SIGMA`] on (large photos, where the direct blur of the change ratios took
    /// seconds per target age). Both are linear with non-negative weights, so `G*(w·v) /
    /// G*w` stays a weighted mean of `v`.
    fn convolve(&self, value: impl Fn(usize) -> f32 + Sync) -> Vec<f32> {
        let (x0, y0, x1, y1) = self.bounds;
        let (w, h) = (x1 - x0, y1 - y0);
        let values: Vec<f32> = (0..w * h).map(|j| value((y0 + j / w) * self.width + x0 + j % w)).collect();
        if self.sigma >= DIRECT_SIGMA {
            low_pass(&values, w, h, self.sigma)
        } else {
            separable_blur(&values, w, h, &self.kernel)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth pattern plus deterministic noise: what a face's coarse bands see.
    fn pattern(w: usize, h: usize) -> Vec<f32> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        (0..w * h)
            .map(|i| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                let noise = (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
                0.5 + 0.2 * noise + 0.2 * ((i % w) as f32 / 23.0).sin() * ((i / w) as f32 / 31.0).cos()
            })
            .collect()
    }

    /// The per-tap bounds test the row pass replaced, as the reference.
    fn blur_tested_per_tap(values: &[f32], w: usize, h: usize, kernel: &[f32]) -> Vec<f32> {
        let radius = (kernel.len() / 2) as isize;
        let pass = |values: &[f32], horizontal: bool| -> Vec<f32> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as isize, (i / w) as isize);
                    let mut acc = 0.0;
                    for (k, &g) in kernel.iter().enumerate() {
                        let off = k as isize - radius;
                        let (xx, yy) = if horizontal { (x + off, y) } else { (x, y + off) };
                        if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                            acc += g * values[yy as usize * w + xx as usize];
                        }
                    }
                    acc
                })
                .collect()
        };
        pass(&pass(values, true), false)
    }

    #[test]
    fn the_separable_blur_matches_the_per_tap_test_to_the_bit() {
        // Images narrower than the kernel too, where both ends of a row cut it.
        for (w, h, taps) in [(40usize, 30usize, 7usize), (5, 9, 13), (1, 4, 3), (23, 1, 9)] {
            let values = pattern(w, h);
            let kernel: Vec<f32> = (0..taps).map(|k| 1.0 + (k as f32 * 0.37).sin()).collect();
            assert_eq!(separable_blur(&values, w, h, &kernel), blur_tested_per_tap(&values, w, h, &kernel), "{w}×{h}");
        }
    }

    #[test]
    fn the_blur_at_some_pixels_is_the_whole_blur_there_to_the_bit() {
        let (w, h, sigma) = (97, 61, 3.3);
        let values = pattern(w, h);
        let whole = gaussian_blur(&values, w, h, sigma);
        let ones = gaussian_blur(&vec![1.0; w * h], w, h, sigma);
        // Scattered pixels, the image's corners and a pixel beside each edge.
        let needed: Vec<bool> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                (x * 7 + y * 13) % 29 == 0 || ((x == 0 || x + 1 == w) && (y == 0 || y + 1 == h)) || (x, y) == (1, 30)
            })
            .collect();
        let at = gaussian_blur_at(|x, y| [values[y * w + x], 1.0], w, h, sigma, &needed);
        let mut checked = 0;
        for i in 0..w * h {
            let expected = if needed[i] { [whole[i], ones[i]] } else { [0.0; 2] };
            assert_eq!(at[i].map(f32::to_bits), expected.map(f32::to_bits), "pixel ({}, {})", i % w, i / w);
            checked += usize::from(needed[i]);
        }
        assert!(checked > 150, "{checked} pixels");
        // Band by band (bands of 1, 10 and 25 rows, the last one partial), the same bits.
        for band in [1usize, 10, 25] {
            for start in (0..h).step_by(band) {
                let rows = start..(start + band).min(h);
                let part = &needed[rows.start * w..rows.end * w];
                let at_rows = gaussian_blur_rows_at(|x, y| [values[y * w + x], 1.0], w, h, rows.clone(), sigma, part);
                for (j, value) in at_rows.iter().enumerate() {
                    let i = rows.start * w + j;
                    assert_eq!(value.map(f32::to_bits), at[i].map(f32::to_bits), "band {band}, pixel {i}");
                }
            }
        }
    }

    #[test]
    fn the_reduced_low_pass_follows_the_direct_one() {
        let (w, h) = (300, 260);
        let values = pattern(w, h);
        for sigma in [6.0f32, 11.0, 22.0] {
            let direct = gaussian_blur(&values, w, h, sigma);
            let fast = low_pass(&values, w, h, sigma);
            // Away from the edges, where zero padding and clamping differ.
            let pad = (3.0 * sigma) as usize;
            let (mut err, mut energy) = (0.0f64, 0.0f64);
            let mean = values.iter().sum::<f32>() / values.len() as f32;
            for y in pad..h - pad {
                for x in pad..w - pad {
                    let i = y * w + x;
                    err += ((fast[i] - direct[i]) as f64).powi(2);
                    energy += ((direct[i] - mean) as f64).powi(2);
                }
            }
            assert!(err < 0.01 * energy, "σ {sigma}: error {err} against {energy}");
        }
        // Below DIRECT_SIGMA it is the direct blur.
        assert_eq!(low_pass(&values, w, h, 3.0), gaussian_blur(&values, w, h, 3.0));
    }

    #[test]
    fn the_low_pass_of_ones_is_the_product_of_its_factors() {
        // Direct and reduced, partial blocks at the far edges, and a window too small to
        // reduce along one side.
        for (w, h, sigma) in [(97, 61, 3.0f32), (131, 77, 6.0), (203, 150, 11.5), (300, 19, 22.0), (1, 5, 2.0)] {
            let ones = vec![1.0f32; w * h];
            let whole = low_pass(&ones, w, h, sigma);
            let (along_x, along_y) = low_pass_of_ones(w, h, sigma);
            for (i, &v) in whole.iter().enumerate() {
                let product = along_x[i % w] * along_y[i / w];
                assert!((product - v).abs() <= 1e-6 * v, "{w}×{h}, σ {sigma}, pixel {i}: {product} against {v}");
            }
            // The edges lose what the blur takes outside the image.
            assert!(along_x[0] < 0.9 && along_y[0] < 0.9, "{w}×{h}, σ {sigma}: {} {}", along_x[0], along_y[0]);
        }
    }

    #[test]
    fn a_window_whole_blocks_in_low_passes_its_inside_to_the_bit() {
        let (w, h) = (420, 380);
        let values = pattern(w, h);
        for sigma in [3.0f32, 6.0, 11.0, 22.0] {
            let whole = low_pass(&values, w, h, sigma);
            let (d, reach) = (low_pass_block(sigma), low_pass_reach(sigma));
            // A window from (3d, 5d) to 17 px short of the right edge and down to the bottom.
            let (x0, y0) = (3 * d, 5 * d);
            let (ww, wh) = (w - x0 - 17, h - y0);
            let part: Vec<f32> = (0..ww * wh).map(|j| values[(y0 + j / ww) * w + x0 + j % ww]).collect();
            let low = low_pass(&part, ww, wh, sigma);
            let mut compared = 0;
            for y in reach..wh {
                for x in reach..ww - reach {
                    let (a, b) = (low[y * ww + x], whole[(y0 + y) * w + x0 + x]);
                    assert_eq!(a.to_bits(), b.to_bits(), "σ {sigma}: ({x}, {y}) {a} against {b}");
                    compared += 1;
                }
            }
            assert!(compared > 10_000, "σ {sigma}: {compared} pixels compared");
            // One pixel further out, the window's edge shows (the reach is not too large
            // by more than a block).
            let edge_differs = (0..wh).any(|y| {
                let x = reach.saturating_sub(d + 1);
                low[y * ww + x].to_bits() != whole[(y0 + y) * w + x0 + x].to_bits()
            });
            assert!(edge_differs, "σ {sigma}: nothing differs {} px from the edge", reach.saturating_sub(d + 1));
        }
    }

    #[test]
    fn masked_blur_on_the_face_rectangle_equals_the_whole_image_blur() {
        // A weight patch away from the borders, and values everywhere: the blur computed
        // on the patch's rectangle must equal G*(w·v) / G*w computed over the whole image.
        let (w, h, sigma) = (60usize, 40usize, 2.5f32);
        let weight: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if (20..35).contains(&x) && (12..30).contains(&y) {
                    0.5 + 0.5 * ((x * 7 + y * 3) % 5) as f32 / 4.0
                } else {
                    0.0
                }
            })
            .collect();
        let values: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 11) as f32 / 10.0).collect();
        let mut blurred = values.clone();
        let blur = MaskedBlur::new(&weight, w, h, sigma);
        blur.apply(&mut blurred);
        let radius = (3.0 * sigma).ceil() as i64;
        let g = |d: i64| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp();
        let norm = blur.norm_full();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let (mut num, mut den) = (0.0f32, 0.0f32);
                for dy in -radius..=radius {
                    for dx in -radius..=radius {
                        let (xx, yy) = (x + dx, y + dy);
                        if xx >= 0 && yy >= 0 && xx < w as i64 && yy < h as i64 {
                            let j = yy as usize * w + xx as usize;
                            num += g(dx) * g(dy) * weight[j] * values[j];
                            den += g(dx) * g(dy) * weight[j];
                        }
                    }
                }
                let i = y as usize * w + x as usize;
                assert!((norm[i] - den).abs() < 1e-4, "norm at ({x}, {y}): {} vs {den}", norm[i]);
                let expected = if weight[i] > 0.0 { num / den } else { values[i] };
                assert!((blurred[i] - expected).abs() < 1e-4, "at ({x}, {y}): {} vs {expected}", blurred[i]);
            }
        }
    }

    #[test]
    fn a_wide_masked_blur_on_the_reduced_copy_follows_the_direct_one() {
        // σ of a 12-megapixel face's change smoothing: the reduced low-pass, which must
        // stay a weighted mean of the values and near the direct G*(w·v) / G*w.
        let (w, h, sigma) = (220usize, 170usize, 9.0f32);
        assert!(sigma >= DIRECT_SIGMA);
        let inside = |x: usize, y: usize| (60..160).contains(&x) && (40..130).contains(&y);
        let weight: Vec<f32> = (0..w * h)
            .map(|i| if inside(i % w, i / w) { 0.4 + 0.6 * ((i / w) as f32 / h as f32) } else { 0.0 })
            .collect();
        let values: Vec<f32> = (0..w * h)
            .map(|i| 1.0 + 0.3 * ((i % w) as f32 / 17.0).sin() + 0.1 * ((i * 37) % 11) as f32 / 10.0)
            .collect();
        let mut blurred = values.clone();
        MaskedBlur::new(&weight, w, h, sigma).apply(&mut blurred);
        let weighted: Vec<f32> = values.iter().zip(&weight).map(|(v, g)| v * g).collect();
        let (num, den) = (gaussian_blur(&weighted, w, h, sigma), gaussian_blur(&weight, w, h, sigma));
        let (lo, hi) = values.iter().fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let mut worst = 0.0f32;
        for i in (0..w * h).filter(|&i| weight[i] > 0.0) {
            assert!(blurred[i] >= lo - 1e-4 && blurred[i] <= hi + 1e-4, "outside the values' range at {i}");
            worst = worst.max((blurred[i] - num[i] / den[i]).abs());
        }
        assert!(worst < 0.01, "largest departure from the direct blur {worst}");
        // Outside the weight the values are left alone.
        assert_eq!(blurred[0], values[0]);
    }
}
