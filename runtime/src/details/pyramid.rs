//! Gaussian and Laplacian pyramids (Burt & Adelson 1983), the frequency bands the detail
//! transfer of thesis §5.1 blends. Any size works, odd ones included: level `l + 1` is
//! `⌈w/2⌉ × ⌈h/2⌉` of level `l`, every level stores its own size, and borders mirror.
//!
//! REDUCE blurs with the 5-tap binomial [1, 4, 6, 4, 1]/16 and keeps the even samples;
//! EXPAND interpolates back with the same kernel (×2 per axis). A Laplacian level is
//! `G_l − EXPAND(G_{l+1})` and [`collapse`] adds the same EXPAND back, so it inverts
//! [`laplacian_pyramid`] up to float rounding whatever the filter's boundary rule is.

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

/// A single-channel image (masks, blending weights), row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct ScalarImage {
    pub width: u32,
    pub height: u32,
    pub values: Vec<f32>,
}

/// The Gaussian pyramid of `image`: entry 0 is the image itself, each next one REDUCE of
/// the previous. `levels` entries (at least 1), fewer when the image reaches 1×1 earlier.
pub fn gaussian_pyramid(image: &LinearImage, levels: usize) -> Vec<LinearImage> {
    gaussian(image.width as usize, image.height as usize, image.pixels.clone(), levels)
        .into_iter()
        .map(|p| LinearImage { width: p.w as u32, height: p.h as u32, pixels: p.data })
        .collect()
}

/// [`gaussian_pyramid`] of a per-texel scalar (`width × height` values), e.g. the
/// blending weight, whose level `l` has the size of the colour pyramids' level `l`.
pub fn gaussian_pyramid_scalar(values: &[f32], width: u32, height: u32, levels: usize) -> Vec<ScalarImage> {
    gaussian(width as usize, height as usize, values.to_vec(), levels)
        .into_iter()
        .map(|p| ScalarImage { width: p.w as u32, height: p.h as u32, values: p.data })
        .collect()
}

/// The Laplacian pyramid of `image`: entries `0..n−1` are the band-pass levels
/// `G_l − EXPAND(G_{l+1})` (finest first), the last entry is the coarsest Gaussian level
/// (the low-pass residual). `n = levels` (at least 1), fewer for small images.
pub fn laplacian_pyramid(image: &LinearImage, levels: usize) -> Vec<LinearImage> {
    let mut g = gaussian(image.width as usize, image.height as usize, image.pixels.clone(), levels);
    for l in 0..g.len().saturating_sub(1) {
        let (fine, coarse) = g.split_at_mut(l + 1);
        expand_into(&coarse[0], &mut fine[l], Op::Sub);
    }
    g.into_iter().map(|p| LinearImage { width: p.w as u32, height: p.h as u32, pixels: p.data }).collect()
}

/// Inverse of [`laplacian_pyramid`]: starting from the residual, EXPAND and add each finer
/// band. Levels must have the sizes the pyramid functions produce (`⌈w/2⌉ × ⌈h/2⌉` per
/// step); an empty slice gives an empty image.
pub fn collapse(levels: &[LinearImage]) -> LinearImage {
    let Some(last) = levels.last() else {
        return LinearImage { width: 0, height: 0, pixels: Vec::new() };
    };
    let mut current = Plane { w: last.width as usize, h: last.height as usize, data: last.pixels.clone() };
    for level in levels[..levels.len() - 1].iter().rev() {
        let mut next = Plane { w: level.width as usize, h: level.height as usize, data: level.pixels.clone() };
        expand_into(&current, &mut next, Op::Add);
        current = next;
    }
    LinearImage { width: current.w as u32, height: current.h as u32, pixels: current.data }
}

/// Images at least this many texels wide × high are filtered with rows in parallel.
const PARALLEL_TEXELS: usize = 256 * 256;

const KERNEL: [f32; 5] = [1.0 / 16.0, 4.0 / 16.0, 6.0 / 16.0, 4.0 / 16.0, 1.0 / 16.0];

/// What a pixel type needs for filtering: a zero and `self + other · s`.
pub(crate) trait Texel: Copy + Send + Sync {
    const ZERO: Self;
    fn add_scaled(self, other: Self, s: f32) -> Self;
    fn combine(self, other: Self, op: Op) -> Self;
}

impl Texel for f32 {
    const ZERO: Self = 0.0;
    #[inline]
    fn add_scaled(self, other: Self, s: f32) -> Self {
        self + other * s
    }
    #[inline]
    fn combine(self, other: Self, op: Op) -> Self {
        match op {
            Op::Add => self + other,
            Op::Sub => self - other,
        }
    }
}

impl Texel for [f32; 3] {
    const ZERO: Self = [0.0; 3];
    #[inline]
    fn add_scaled(self, other: Self, s: f32) -> Self {
        [self[0] + other[0] * s, self[1] + other[1] * s, self[2] + other[2] * s]
    }
    #[inline]
    fn combine(self, other: Self, op: Op) -> Self {
        match op {
            Op::Add => [self[0] + other[0], self[1] + other[1], self[2] + other[2]],
            Op::Sub => [self[0] - other[0], self[1] - other[1], self[2] - other[2]],
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub(crate) enum Op {
    Add,
    Sub,
}

/// One pyramid level of any texel type.
pub(crate) struct Plane<T> {
    pub w: usize,
    pub h: usize,
    pub data: Vec<T>,
}

fn gaussian<T: Texel>(w: usize, h: usize, data: Vec<T>, levels: usize) -> Vec<Plane<T>> {
    let mut out = vec![Plane { w, h, data }];
    while out.len() < levels.max(1) {
        let last = &out[out.len() - 1];
        if last.w <= 1 && last.h <= 1 {
            break;
        }
        let next = reduce(last);
        out.push(next);
    }
    out
}

/// Mirror an index into `0..n` without repeating the edge sample (…2 1 | 0 1 2 … n−1 | n−2 …).
#[inline]
fn mirror(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let last = n as isize - 1;
    let mut i = i;
    if i < 0 {
        i = -i;
    }
    if i > last {
        i = 2 * last - i;
    }
    i.clamp(0, last) as usize
}

/// Source indices of the 5 REDUCE taps for each output sample of an axis of length `n`.
fn reduce_taps(n: usize) -> Vec<[usize; 5]> {
    (0..n.div_ceil(2)).map(|i| std::array::from_fn(|k| mirror(2 * i as isize + k as isize - 2, n))).collect()
}

/// EXPAND taps (coarse index, weight) for each sample of a fine axis of length `n`
/// over a coarse axis of length `nc`: even samples (1, 6, 1)/8, odd ones (1, 1)/2.
fn expand_taps(n: usize, nc: usize) -> Vec<[(usize, f32); 3]> {
    (0..n)
        .map(|x| {
            let i = (x / 2) as isize;
            if x % 2 == 0 {
                [(mirror(i - 1, nc), 0.125), (mirror(i, nc), 0.75), (mirror(i + 1, nc), 0.125)]
            } else {
                [(mirror(i, nc), 0.5), (mirror(i + 1, nc), 0.5), (0, 0.0)]
            }
        })
        .collect()
}

/// Runs `f(row_index, row)` over the rows of `data`, in parallel for large images.
fn for_rows<T: Send>(data: &mut [T], w: usize, f: impl Fn(usize, &mut [T]) + Sync + Send) {
    if w == 0 {
        return;
    }
    if data.len() >= PARALLEL_TEXELS {
        data.par_chunks_mut(w).enumerate().for_each(|(y, row)| f(y, row));
    } else {
        data.chunks_mut(w).enumerate().for_each(|(y, row)| f(y, row));
    }
}

fn reduce<T: Texel>(src: &Plane<T>) -> Plane<T> {
    let (w, h) = (src.w, src.h);
    let (w2, h2) = (w.div_ceil(2), h.div_ceil(2));
    let (tx, ty) = (reduce_taps(w), reduce_taps(h));
    // Horizontal pass: w2 × h.
    let mut tmp = vec![T::ZERO; w2 * h];
    for_rows(&mut tmp, w2, |y, row| {
        let s = &src.data[y * w..(y + 1) * w];
        for (o, taps) in row.iter_mut().zip(&tx) {
            let mut acc = T::ZERO;
            for (&k, &i) in KERNEL.iter().zip(taps) {
                acc = acc.add_scaled(s[i], k);
            }
            *o = acc;
        }
    });
    // Vertical pass: w2 × h2.
    let mut out = vec![T::ZERO; w2 * h2];
    for_rows(&mut out, w2, |y, row| {
        for (&k, &r) in KERNEL.iter().zip(&ty[y]) {
            let s = &tmp[r * w2..(r + 1) * w2];
            for (o, &v) in row.iter_mut().zip(s) {
                *o = o.add_scaled(v, k);
            }
        }
    });
    Plane { w: w2, h: h2, data: out }
}

/// `target op= EXPAND(coarse)`, EXPAND producing `target`'s size.
pub(crate) fn expand_into<T: Texel>(coarse: &Plane<T>, target: &mut Plane<T>, op: Op) {
    let (w, h, wc) = (target.w, target.h, coarse.w);
    let (tx, ty) = (expand_taps(w, wc), expand_taps(h, coarse.h));
    // Horizontal pass: w × hc.
    let mut tmp = vec![T::ZERO; w * coarse.h];
    for_rows(&mut tmp, w, |y, row| {
        let s = &coarse.data[y * wc..(y + 1) * wc];
        for (o, taps) in row.iter_mut().zip(&tx) {
            let mut acc = T::ZERO;
            for &(i, k) in taps {
                acc = acc.add_scaled(s[i], k);
            }
            *o = acc;
        }
    });
    // Vertical pass, combined into the target row by row.
    for_rows(&mut target.data, w, |y, row| {
        let taps = &ty[y];
        let rows: [&[T]; 3] = std::array::from_fn(|k| &tmp[taps[k].0 * w..(taps[k].0 + 1) * w]);
        for (x, o) in row.iter_mut().enumerate() {
            let v = T::ZERO
                .add_scaled(rows[0][x], taps[0].1)
                .add_scaled(rows[1][x], taps[1].1)
                .add_scaled(rows[2][x], taps[2].1);
            *o = o.combine(v, op);
        }
    });
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Deterministic uniform [0, 1) values (xorshift), no RNG crate in the runtime.
    pub(crate) fn noise(seed: u64, n: usize) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    fn random_image(w: u32, h: u32, seed: u64) -> LinearImage {
        let v = noise(seed, (w * h * 3) as usize);
        LinearImage { width: w, height: h, pixels: v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect() }
    }

    #[test]
    fn collapse_inverts_laplacian_for_odd_and_even_sizes() {
        for (w, h, levels) in [(97, 64, 6), (128, 128, 6), (1, 7, 4), (3, 2, 10), (255, 33, 8)] {
            let image = random_image(w, h, w as u64 * 1000 + h as u64);
            let pyramid = laplacian_pyramid(&image, levels);
            let back = collapse(&pyramid);
            let err = image.largest_difference(&back);
            assert!(err < 1e-5, "{w}×{h}: max error {err}");
            // Sizes halve rounding up; the pyramid stops at 1×1.
            let mut size = (w, h);
            for level in &pyramid {
                assert_eq!((level.width, level.height), size);
                size = (size.0.div_ceil(2), size.1.div_ceil(2));
            }
        }
        assert_eq!(laplacian_pyramid(&random_image(3, 2, 1), 10).len(), 3); // 3×2, 2×1, 1×1
    }

    #[test]
    fn laplacian_bands_of_a_constant_are_zero_and_gaussian_keeps_it() {
        let image = LinearImage::filled(45, 30, [0.25, 0.5, 0.75]);
        let lap = laplacian_pyramid(&image, 5);
        for band in &lap[..4] {
            assert!(band.pixels.iter().all(|p| p.iter().all(|v| v.abs() < 1e-6)));
        }
        assert!(lap[4].pixels.iter().all(|p| (p[1] - 0.5).abs() < 1e-6));
        let weights = gaussian_pyramid_scalar(&vec![1.0; 45 * 30], 45, 30, 5);
        // Binomial weights are dyadic, so a weight of exactly 1 stays exactly 1.
        assert!(weights.iter().all(|l| l.values.iter().all(|&v| v == 1.0)));
    }

    #[test]
    fn gaussian_levels_are_low_pass() {
        // A checkerboard (Nyquist) vanishes after one REDUCE except near mirrored borders.
        let (w, h) = (64u32, 64u32);
        let values: Vec<f32> = (0..w * h).map(|i| ((i % w + i / w) % 2) as f32).collect();
        let g = gaussian_pyramid_scalar(&values, w, h, 2);
        let interior: Vec<f32> =
            (2..30).flat_map(|y| (2..30).map(move |x| (x, y))).map(|(x, y)| g[1].values[y * 32 + x]).collect();
        assert!(interior.iter().all(|v| (v - 0.5).abs() < 1e-6), "{:?}", &interior[..4]);
        let img = random_image(50, 40, 9);
        let gp = gaussian_pyramid(&img, 3);
        let var = |im: &LinearImage| {
            let m = im.pixels.iter().map(|p| p[0]).sum::<f32>() / im.pixels.len() as f32;
            im.pixels.iter().map(|p| (p[0] - m).powi(2)).sum::<f32>() / im.pixels.len() as f32
        };
        assert!(var(&gp[1]) < 0.5 * var(&gp[0]) && var(&gp[2]) < 0.5 * var(&gp[1]));
    }
}
