//! The per-texel filter bank the wrinkle forest sees (the Ilastik set, thesis §6.1.1):
//! at every scale σ, Gaussian smoothing, gradient magnitude, Laplacian of Gaussian,
//! Hessian eigenvalues and structure-tensor eigenvalues, plus the smoothed value
//! against a wide background (local contrast). All on the log-luminance, so that a
//! wrinkle's multiplicative darkening reads the same on every skin tone and under any
//! ambient occlusion.

use faceage_formats::image::LinearImage;
use rayon::prelude::*;

/// Features computed per scale, in order.
pub const PER_SCALE: [&str; 8] =
    ["gauss", "gradient", "log", "hessian_max", "hessian_min", "structure_max", "structure_min", "contrast"];

/// Feature-major planes: `planes[f][pixel]`.
#[derive(Clone, Debug)]
pub struct Features {
    pub width: usize,
    pub height: usize,
    pub planes: Vec<Vec<f32>>,
}

impl Features {
    /// The feature vector of one pixel.
    pub fn row(&self, pixel: usize, out: &mut [f32]) {
        for (o, p) in out.iter_mut().zip(&self.planes) {
            *o = p[pixel];
        }
    }
}

/// Names of the features for `scales`, in plane order.
pub fn feature_names(scales: &[f32]) -> Vec<String> {
    let mut names: Vec<String> =
        scales.iter().flat_map(|s| PER_SCALE.iter().map(move |n| format!("{n}@{s}"))).collect();
    names.extend(POSITION.iter().chain(&COLOUR).chain(&FINE).map(|s| s.to_string()));
    names
}

/// The texel's place in the UV layout, appended after the filters: scans share the
/// layout, so where a texel lies tells the forest which lines are plausible there.
pub const POSITION: [&str; 2] = ["u", "v"];

/// Chromaticity features appended last: wrinkle shadows darken all channels alike
/// (slightly bluish), pigment spots and stubble change the hue.
pub const COLOUR: [&str; 4] = ["red_green", "red_green_contrast", "blue_green", "blue_green_contrast"];

/// Unsmoothed per-texel features appended after [`COLOUR`]: the phantom's mask (and a
/// real annotator's) marks single texels darkened past a threshold, which every
/// Gaussian-smoothed filter blurs across the line's edge. `dark` is the texel's
/// log-luminance against a local median (robust to the line itself); `line_dark` and
/// `line_across` are that darkness averaged along the darkest and the perpendicular of
/// [`ANGLES`] short segments (a line stays dark along itself, pores do not; a spot is
/// dark both ways); `rb_dark` is ln(R/B) against its local median (wrinkle shadows are
/// bluish, pigment is brown).
pub const FINE: [&str; 4] = ["dark", "line_dark", "line_across", "rb_dark"];

/// Orientations of the [`FINE`] line averages.
pub const ANGLES: usize = 8;

/// Half length of the [`FINE`] line averages and σ of the [`COLOUR`] planes, per
/// texel of background scale (3 and 1 texels at the 256² phantom's background of 7):
/// like the median window they follow the background, so one stored scale sets them.
const LINE_HALF_PER_BACKGROUND: f32 = 3.0 / 7.0;
const COLOUR_SIGMA_PER_BACKGROUND: f32 = 1.0 / 7.0;

/// Number of features for `scales`.
pub fn feature_count(scales: &[f32]) -> usize {
    scales.len() * PER_SCALE.len() + POSITION.len() + COLOUR.len() + FINE.len()
}

/// Separable median (a row median of 2r+1, then a column median of 2r+1, clamped
/// borders): close to the (2r+1)² median and as robust to thin lines, at a fraction
/// of the cost.
pub fn median_filter(image: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let pass = |src: &[f32], stride: usize, step: usize, len: usize, lines: usize| -> Vec<f32> {
        let mut out = vec![0.0f32; w * h];
        let rows: Vec<Vec<f32>> = (0..lines)
            .into_par_iter()
            .map(|l| {
                let mut window = Vec::with_capacity(2 * r + 1);
                (0..len)
                    .map(|k| {
                        window.clear();
                        let (k0, k1) = (k.saturating_sub(r), (k + r + 1).min(len));
                        window.extend((k0..k1).map(|j| src[l * stride + j * step]));
                        let mid = window.len() / 2;
                        *window.select_nth_unstable_by(mid, f32::total_cmp).1
                    })
                    .collect()
            })
            .collect();
        for (l, row) in rows.iter().enumerate() {
            for (k, v) in row.iter().enumerate() {
                out[l * stride + k * step] = *v;
            }
        }
        out
    };
    let rows = pass(image, w, 1, w, h);
    pass(&rows, 1, w, h, w)
}

/// The [`FINE`] planes of a linear texture whose log-luminance is `lum`; the median
/// window's radius (about 0.6 of it) and the line length follow the background scale.
pub fn fine_planes(texture: &LinearImage, lum: &[f32], background_scale: f32) -> Vec<Vec<f32>> {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let r = (0.6 * background_scale).round().max(1.0) as usize;
    let line_half = (LINE_HALF_PER_BACKGROUND * background_scale).round().max(1.0) as i64;
    let median = median_filter(lum, w, h, r);
    let dark: Vec<f32> = lum.iter().zip(&median).map(|(a, b)| a - b).collect();
    // Nearest-texel offsets of each orientation's segment.
    let offsets: Vec<Vec<(i64, i64)>> = (0..ANGLES)
        .map(|k| {
            let a = std::f32::consts::PI * k as f32 / ANGLES as f32;
            (-line_half..=line_half)
                .map(|t| ((t as f32 * a.cos()).round() as i64, (t as f32 * a.sin()).round() as i64))
                .collect()
        })
        .collect();
    let n = (2 * line_half + 1) as f32;
    let mut line_dark = vec![0.0f32; w * h];
    let mut line_across = vec![0.0f32; w * h];
    line_dark.par_chunks_mut(w).zip(line_across.par_chunks_mut(w)).enumerate().for_each(|(y, (rd, ra))| {
        let inside = y as i64 >= line_half && y as i64 + line_half < h as i64;
        for x in 0..w {
            let interior = inside && x as i64 >= line_half && x as i64 + line_half < w as i64;
            let mut means = [0.0f32; ANGLES];
            for (m, o) in means.iter_mut().zip(&offsets) {
                let mut sum = 0.0;
                for &(dx, dy) in o {
                    let (xx, yy) = if interior {
                        ((x as i64 + dx) as usize, (y as i64 + dy) as usize)
                    } else {
                        (
                            (x as i64 + dx).clamp(0, w as i64 - 1) as usize,
                            (y as i64 + dy).clamp(0, h as i64 - 1) as usize,
                        )
                    };
                    sum += dark[yy * w + xx];
                }
                *m = sum / n;
            }
            let k = (0..ANGLES).min_by(|&a, &b| means[a].total_cmp(&means[b])).unwrap_or(0);
            rd[x] = means[k];
            ra[x] = means[(k + ANGLES / 2) % ANGLES];
        }
    });
    let rb: Vec<f32> = texture.pixels.par_iter().map(|p| (p[0].max(1e-4) / p[2].max(1e-4)).ln()).collect();
    let rb_median = median_filter(&rb, w, h, r);
    let rb_dark = rb.iter().zip(&rb_median).map(|(a, b)| a - b).collect();
    vec![dark, line_dark, line_across, rb_dark]
}

/// The [`COLOUR`] planes of a linear texture: ln(R/G) and ln(B/G) smoothed at σ =
/// background / 7 (1 texel at 256²), and each against its background at `background_scale`.
pub fn colour_planes(texture: &LinearImage, background_scale: f32) -> Vec<Vec<f32>> {
    let (w, h) = (texture.width as usize, texture.height as usize);
    let ratio =
        |k: usize| -> Vec<f32> { texture.pixels.par_iter().map(|p| (p[k].max(1e-4) / p[1].max(1e-4)).ln()).collect() };
    let mut out = Vec::with_capacity(4);
    for k in [0, 2] {
        let r = ratio(k);
        let g = smooth(&r, w, h, (COLOUR_SIGMA_PER_BACKGROUND * background_scale).max(0.5));
        let b = smooth(&r, w, h, background_scale);
        let c = g.iter().zip(&b).map(|(a, b)| a - b).collect();
        out.extend([g, c]);
    }
    out
}

/// Natural log of the Rec. 709 luminance of a linear texture (floored at 1e-4).
pub fn log_luminance(texture: &LinearImage) -> Vec<f32> {
    texture.pixels.par_iter().map(|p| (0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]).max(1e-4).ln()).collect()
}

fn kernel(sigma: f32) -> Vec<f32> {
    let r = (3.0 * sigma).ceil().max(1.0) as i64;
    let mut k: Vec<f32> = (-r..=r).map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let s: f32 = k.iter().sum();
    k.iter_mut().for_each(|v| *v /= s);
    k
}

/// Separable Gaussian blur with clamped borders.
pub fn gaussian(image: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let k = kernel(sigma);
    let r = (k.len() / 2) as i64;
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src = &image[y * w..(y + 1) * w];
        for (x, o) in row.iter_mut().enumerate() {
            let mut acc = 0.0;
            for (j, kv) in k.iter().enumerate() {
                let xx = (x as i64 + j as i64 - r).clamp(0, w as i64 - 1) as usize;
                acc += kv * src[xx];
            }
            *o = acc;
        }
    });
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (j, kv) in k.iter().enumerate() {
            let yy = (y as i64 + j as i64 - r).clamp(0, h as i64 - 1) as usize;
            let src = &tmp[yy * w..(yy + 1) * w];
            for (o, s) in row.iter_mut().zip(src) {
                *o += kv * s;
            }
        }
    });
    out
}

/// Eigenvalues (larger, smaller) of the symmetric 2×2 matrix [[a, b], [b, c]].
fn eigen2(a: f32, b: f32, c: f32) -> (f32, f32) {
    let m = 0.5 * (a + c);
    let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    (m + d, m - d)
}

/// Scales at least this many texels are filtered on a 2× or 4× box-downsampled image
/// (σ stays ≥ this in coarse texels) and the planes upsampled bilinearly: at 1024² the
/// coarse scales are 4× wider, and a full-resolution Gaussian 4× slower.
pub const COARSE_MIN_SIGMA: f32 = 2.0;

/// Downsampling factor (1, 2 or 4) for a Gaussian of `sigma` texels.
pub fn coarse_factor(sigma: f32) -> usize {
    [4usize, 2].into_iter().find(|&f| sigma / f as f32 >= COARSE_MIN_SIGMA).unwrap_or(1)
}

/// Box average over f×f blocks (the last partial blocks average what they hold).
fn downsample(image: &[f32], w: usize, h: usize, f: usize) -> (Vec<f32>, usize, usize) {
    let (sw, sh) = (w.div_ceil(f), h.div_ceil(f));
    let out = (0..sw * sh)
        .into_par_iter()
        .map(|k| {
            let (cx, cy) = (k % sw, k / sw);
            let (x1, y1) = ((cx * f + f).min(w), (cy * f + f).min(h));
            let mut sum = 0.0f32;
            for y in cy * f..y1 {
                sum += image[y * w + cx * f..y * w + x1].iter().sum::<f32>();
            }
            sum / ((x1 - cx * f) * (y1 - cy * f)) as f32
        })
        .collect();
    (out, sw, sh)
}

/// Bilinear upsampling of a [`downsample`]d plane back to w×h (block centres at the
/// coarse texel centres, clamped borders).
fn upsample(coarse: &[f32], sw: usize, sh: usize, f: usize, w: usize, h: usize) -> Vec<f32> {
    let axis = |x: usize, n: usize| {
        let u = ((x as f32 + 0.5) / f as f32 - 0.5).max(0.0);
        let i = (u.floor() as usize).min(n - 1);
        (i, (i + 1).min(n - 1), u - i as f32)
    };
    let xs: Vec<(usize, usize, f32)> = (0..w).map(|x| axis(x, sw)).collect();
    let mut out = vec![0.0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (y0, y1, ty) = axis(y, sh);
        let (r0, r1) = (&coarse[y0 * sw..(y0 + 1) * sw], &coarse[y1 * sw..(y1 + 1) * sw]);
        for (o, &(x0, x1, tx)) in row.iter_mut().zip(&xs) {
            let a = r0[x0] + tx * (r0[x1] - r0[x0]);
            let b = r1[x0] + tx * (r1[x1] - r1[x0]);
            *o = a + ty * (b - a);
        }
    });
    out
}

/// σ on the f×-downsampled grid whose box average plus Gaussian matches σ at full size.
fn coarse_sigma(sigma: f32, f: usize) -> f32 {
    let box_var = (f * f - 1) as f32 / 12.0;
    (sigma * sigma - box_var).max(0.25).sqrt() / f as f32
}

/// [`gaussian`], on a downsampled image for wide σ (see [`COARSE_MIN_SIGMA`]).
pub fn smooth(image: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    let f = coarse_factor(sigma);
    if f == 1 {
        return gaussian(image, w, h, sigma);
    }
    let (small, sw, sh) = downsample(image, w, h, f);
    upsample(&gaussian(&small, sw, sh, coarse_sigma(sigma, f)), sw, sh, f, w, h)
}

/// The per-scale planes but the contrast (first seven of [`PER_SCALE`]) at `sigma`.
fn scale_planes(image: &[f32], w: usize, h: usize, sigma: f32) -> Vec<Vec<f32>> {
    let at = |x: i64, y: i64| (x.clamp(0, w as i64 - 1) as usize, y.clamp(0, h as i64 - 1) as usize);
    let g = gaussian(image, w, h, sigma);
    // Derivatives by central differences of the smoothed image; scale-normalised
    // (σ, σ²) so that the forest sees comparable ranges across scales (and the values
    // do not depend on the grid they were computed on).
    let n = w * h;
    let mut gx = vec![0.0f32; n];
    let mut gy = vec![0.0f32; n];
    let mut hessian = vec![(0.0f32, 0.0f32, 0.0f32); n];
    gx.par_chunks_mut(w).zip(gy.par_chunks_mut(w)).zip(hessian.par_chunks_mut(w)).enumerate().for_each(
        |(y, ((rx, ry), rh))| {
            for x in 0..w {
                let v = |dx: i64, dy: i64| {
                    let (xx, yy) = at(x as i64 + dx, y as i64 + dy);
                    g[yy * w + xx]
                };
                let c = v(0, 0);
                rx[x] = 0.5 * (v(1, 0) - v(-1, 0)) * sigma;
                ry[x] = 0.5 * (v(0, 1) - v(0, -1)) * sigma;
                let s2 = sigma * sigma;
                let hxx = (v(1, 0) - 2.0 * c + v(-1, 0)) * s2;
                let hyy = (v(0, 1) - 2.0 * c + v(0, -1)) * s2;
                let hxy = 0.25 * (v(1, 1) - v(1, -1) - v(-1, 1) + v(-1, -1)) * s2;
                rh[x] = (hxx, hxy, hyy);
            }
        },
    );
    let jxx = gaussian(&gx.iter().map(|v| v * v).collect::<Vec<_>>(), w, h, sigma);
    let jxy = gaussian(&gx.iter().zip(&gy).map(|(a, b)| a * b).collect::<Vec<_>>(), w, h, sigma);
    let jyy = gaussian(&gy.iter().map(|v| v * v).collect::<Vec<_>>(), w, h, sigma);
    let gradient: Vec<f32> = gx.iter().zip(&gy).map(|(a, b)| (a * a + b * b).sqrt()).collect();
    let log: Vec<f32> = hessian.iter().map(|h| h.0 + h.2).collect();
    let (hmax, hmin): (Vec<f32>, Vec<f32>) = hessian.iter().map(|h| eigen2(h.0, h.1, h.2)).unzip();
    let (smax, smin): (Vec<f32>, Vec<f32>) =
        (0..n).map(|i| eigen2(jxx[i], jxy[i], jyy[i])).map(|(a, b)| (a.sqrt(), b.max(0.0).sqrt())).unzip();
    vec![g, gradient, log, hmax, hmin, smax, smin]
}

/// The filter bank of a log-luminance image at `scales` (texels).
pub fn feature_bank(image: &[f32], w: usize, h: usize, scales: &[f32], background_scale: f32) -> Features {
    let background = smooth(image, w, h, background_scale);
    let mut planes = Vec::with_capacity(scales.len() * PER_SCALE.len());
    for &sigma in scales {
        let f = coarse_factor(sigma);
        let mut p = if f == 1 {
            scale_planes(image, w, h, sigma)
        } else {
            let (small, sw, sh) = downsample(image, w, h, f);
            let p = scale_planes(&small, sw, sh, coarse_sigma(sigma, f));
            p.iter().map(|q| upsample(q, sw, sh, f, w, h)).collect()
        };
        let contrast: Vec<f32> = p[0].iter().zip(&background).map(|(a, b)| a - b).collect();
        p.push(contrast);
        planes.extend(p);
    }
    planes.push((0..w * h).map(|i| ((i % w) as f32 + 0.5) / w as f32).collect());
    planes.push((0..w * h).map(|i| ((i / w) as f32 + 0.5) / h as f32).collect());
    Features { width: w, height: h, planes }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_keeps_constants_and_mass() {
        let (w, h) = (40, 30);
        let flat = vec![2.5f32; w * h];
        assert!(gaussian(&flat, w, h, 1.6).iter().all(|v| (v - 2.5).abs() < 1e-5));
        let mut dot = vec![0.0f32; w * h];
        dot[15 * w + 20] = 1.0;
        let g = gaussian(&dot, w, h, 1.0);
        let sum: f32 = g.iter().sum();
        assert!((sum - 1.0).abs() < 1e-4, "{sum}");
        assert!(g[15 * w + 20] > g[15 * w + 21] && g[15 * w + 21] > g[15 * w + 22]);
    }

    #[test]
    fn coarse_smoothing_matches_the_full_gaussian() {
        let (w, h) = (96, 80);
        // A dark line on a ramp, with texel noise: what the wide scales see.
        let img: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.01 * x - if (x - 0.5 * y - 30.0).abs() < 2.0 { 1.0 } else { 0.0 }
                    + 0.1 * ((i * 7919 % 13) as f32 / 13.0)
            })
            .collect();
        for sigma in [4.0f32, 9.0] {
            assert!(coarse_factor(sigma) > 1);
            let (full, fast) = (gaussian(&img, w, h, sigma), smooth(&img, w, h, sigma));
            let interior = (0..w * h).filter(|i| (i % w) > 12 && (i % w) < w - 12 && i / w > 12 && i / w < h - 12);
            let err = interior.map(|i| (full[i] - fast[i]).abs()).fold(0.0f32, f32::max);
            assert!(err < 0.01, "σ {sigma}: max error {err}");
        }
        assert_eq!(coarse_factor(1.6), 1);
    }

    #[test]
    fn a_dark_line_has_one_large_hessian_eigenvalue() {
        let (w, h) = (32, 32);
        // A dark vertical line at x = 16.
        let img: Vec<f32> = (0..w * h).map(|i| if i % w == 16 { -1.0 } else { 0.0 }).collect();
        let f = feature_bank(&img, w, h, &[1.0], 4.0);
        let p = 16 * w + 16;
        let (hmax, hmin) = (f.planes[3][p], f.planes[4][p]);
        assert!(hmax > 0.1 && hmin.abs() < 0.1 * hmax, "{hmax} {hmin}");
        assert!(f.planes[7][p] < 0.0, "line darker than its background");
        assert_eq!(f.planes.len() + COLOUR.len() + FINE.len(), feature_names(&[1.0]).len());
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    #[test]
    #[ignore = "timing"]
    fn fine_planes_time() {
        let (w, h) = (1024usize, 1024usize);
        let pixels: Vec<[f32; 3]> =
            (0..w * h).map(|i| [0.3 + 0.01 * ((i * 7919) % 13) as f32, 0.25, 0.2 + 0.001 * (i % 17) as f32]).collect();
        let t = LinearImage { width: w as u32, height: h as u32, pixels };
        let s = std::time::Instant::now();
        let lum = log_luminance(&t);
        // The default scales in texels at 1024² (4× those at 256²).
        let bank = feature_bank(&lum, w, h, &[2.8, 4.0, 6.4, 14.0], 28.0);
        let c = colour_planes(&t, 28.0);
        eprintln!("bank+colour {:.2} s", s.elapsed().as_secs_f64());
        for sigma in [4.0f32, 6.4, 14.0, 28.0] {
            let s = std::time::Instant::now();
            let a = gaussian(&lum, w, h, sigma);
            let t_full = s.elapsed().as_secs_f64();
            let s = std::time::Instant::now();
            let b = smooth(&lum, w, h, sigma);
            eprintln!("σ {sigma}: full {t_full:.3} s, coarse {:.3} s", s.elapsed().as_secs_f64());
            assert_eq!(a.len(), b.len());
        }
        let s = std::time::Instant::now();
        let m = median_filter(&lum, w, h, 17);
        eprintln!("median {:.2} s", s.elapsed().as_secs_f64());
        let s = std::time::Instant::now();
        let f = fine_planes(&t, &lum, 28.0);
        eprintln!("fine {:.2} s", s.elapsed().as_secs_f64());
        assert!(bank.planes.len() + c.len() + f.len() > m.len() / w / h);
    }
}
