//! Detection of a print's surface pattern in a scanned photo: textured ("silk") paper and
//! halftone screens put a regular lattice of dots over the whole picture. Its fine
//! detail is then the paper's, not the skin's, and a donor made from it would paint the
//! lattice onto every face it ages (FG-NET holds several such scans).
//!
//! A lattice shows as isolated peaks in the power spectrum at periods of a few pixels;
//! skin detail, edges and noise spread their power smoothly over frequency. The measure
//! is the share of the band's power (periods 2.5–12 px) in bins that are a local maximum,
//! stand far above their ring's median and above the bins at the same angle 0.8× and
//! 1.25× as far out (an edge's streak falls off smoothly along the radius; a lattice peak
//! does not). JPEG's 8-px block grid is left out: its harmonics are the codec's, and a
//! blocky photo still shows skin.

use rustfft::num_complex::Complex;
use rustfft::FftPlanner;

/// Side (px) of the square patch measured, centred on the face.
pub const PATCH: usize = 128;
/// A peak must exceed its ring's median power this many times…
const RING_FACTOR: f64 = 50.0;
/// … and the bins at the same angle 0.8× and 1.25× as far out this many times.
const RADIAL_FACTOR: f64 = 4.0;
/// Photos whose lattice share exceeds this are not used as donors (FG-NET: the clearly
/// textured scans measure 0.10–0.25, clean ones below 0.09; see docs/measurement-log.md).
pub const DEFAULT_LIMIT: f32 = 0.09;

/// Share of the fine band's power in lattice peaks (0: none; see the module doc) of the
/// `PATCH`² patch of the luminance `luma` (row-major, `width × height`) centred on
/// `centre` (moved inside the image). `None` when the image is smaller than the patch or
/// the patch is flat.
pub fn lattice_share(luma: &[f32], width: usize, height: usize, centre: (f32, f32)) -> Option<f32> {
    let n = PATCH;
    if width < n || height < n || luma.len() != width * height {
        return None;
    }
    let start = |c: f32, size: usize| ((c.round() as i64 - n as i64 / 2).clamp(0, (size - n) as i64)) as usize;
    let (x0, y0) = (start(centre.0, width), start(centre.1, height));
    let mean = (0..n)
        .flat_map(|y| (0..n).map(move |x| (x, y)))
        .map(|(x, y)| luma[(y0 + y) * width + x0 + x] as f64)
        .sum::<f64>()
        / (n * n) as f64;
    let hann: Vec<f64> =
        (0..n).map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos()).collect();
    let mut grid: Vec<Complex<f64>> = (0..n * n)
        .map(|i| {
            let (x, y) = (i % n, i / n);
            Complex::new((luma[(y0 + y) * width + x0 + x] as f64 - mean) * hann[x] * hann[y], 0.0)
        })
        .collect();
    fft_2d(&mut grid, n);
    // Power with the zero frequency at (n/2, n/2).
    let half = n as i64 / 2;
    let power: Vec<f64> = (0..n * n)
        .map(|i| {
            let (fx, fy) = (i as i64 % n as i64 - half, i as i64 / n as i64 - half);
            grid[(fy.rem_euclid(n as i64) as usize) * n + fx.rem_euclid(n as i64) as usize].norm_sqr()
        })
        .collect();
    let at = |fx: i64, fy: i64| {
        power[((fy + half).clamp(0, n as i64 - 1) * n as i64 + (fx + half).clamp(0, n as i64 - 1)) as usize]
    };
    let radius = |fx: i64, fy: i64| ((fx * fx + fy * fy) as f64).sqrt();
    let (inner, outer) = (n as f64 / 12.0, n as f64 / 2.5);
    // Ring medians, by rounded radius.
    let rings = (outer.ceil() as usize) + 2;
    let mut by_ring: Vec<Vec<f64>> = vec![Vec::new(); rings];
    for fy in -half..half {
        for fx in -half..half {
            let r = radius(fx, fy).round() as usize;
            if r < rings {
                by_ring[r].push(at(fx, fy));
            }
        }
    }
    let median: Vec<f64> = by_ring
        .iter_mut()
        .map(|v| {
            v.sort_by(f64::total_cmp);
            v.get(v.len() / 2).copied().unwrap_or(0.0)
        })
        .collect();
    let block = n as i64 / 8;
    let (mut band, mut peaks) = (0.0f64, 0.0f64);
    for fy in -half..half {
        for fx in -half..half {
            let r = radius(fx, fy);
            if r < inner || r > outer {
                continue;
            }
            let p = at(fx, fy);
            band += p;
            let jpeg_grid = fx % block == 0 && fy % block == 0;
            let local_max = (-2..=2).all(|dy| (-2..=2).all(|dx| at(fx + dx, fy + dy) <= p));
            let along = |s: f64| at((fx as f64 * s).round() as i64, (fy as f64 * s).round() as i64);
            let isolated = p > RADIAL_FACTOR * along(0.8).max(along(1.25));
            let strong = p > RING_FACTOR * median[r.round() as usize].max(f64::MIN_POSITIVE);
            if !jpeg_grid && local_max && isolated && strong {
                peaks += p;
            }
        }
    }
    (band > 0.0).then(|| (peaks / band) as f32)
}

/// In-place 2D FFT of an `n × n` row-major grid (rows, then columns).
fn fft_2d(grid: &mut [Complex<f64>], n: usize) {
    let fft = FftPlanner::new().plan_fft_forward(n);
    for row in grid.chunks_exact_mut(n) {
        fft.process(row);
    }
    let mut column = vec![Complex::new(0.0, 0.0); n];
    for x in 0..n {
        for (y, c) in column.iter_mut().enumerate() {
            *c = grid[y * n + x];
        }
        fft.process(&mut column);
        for (y, c) in column.iter().enumerate() {
            grid[y * n + x] = *c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Smooth "skin": low-pass noise plus a soft blob and a blurred edge (a nostril, a
    /// lip line), 200 × 180 px.
    fn skin(seed: u64) -> (Vec<f32>, usize, usize) {
        let (w, h) = (200usize, 180usize);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let noise: Vec<f32> = (0..w * h).map(|_| rng.random_range(-1.0f32..1.0)).collect();
        let blur = |v: &[f32]| -> Vec<f32> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = ((i % w) as i64, (i / w) as i64);
                    let mut s = 0.0;
                    for d in -1..=1 {
                        for e in -1..=1 {
                            s += v
                                [((y + d).clamp(0, h as i64 - 1) * w as i64 + (x + e).clamp(0, w as i64 - 1)) as usize];
                        }
                    }
                    s / 9.0
                })
                .collect()
        };
        let fine = blur(&blur(&noise));
        let luma = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let blob = (-((x - 90.0).powi(2) + (y - 80.0).powi(2)) / 200.0).exp();
                let edge = 1.0 / (1.0 + (-(y - 120.0 + 0.2 * x) / 1.5).exp());
                0.5 + 0.2 * blob - 0.15 * edge + 0.03 * fine[i]
            })
            .collect();
        (luma, w, h)
    }

    /// Adds a hexagonal dot lattice of period `period` px and amplitude `amplitude`.
    fn with_lattice(luma: &[f32], w: usize, period: f32, amplitude: f32) -> Vec<f32> {
        let k = 2.0 * std::f32::consts::PI / period;
        luma.iter()
            .enumerate()
            .map(|(i, &v)| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                let dots: f32 = (0..3)
                    .map(|a| {
                        let t = a as f32 * std::f32::consts::PI / 3.0 + 0.3;
                        (k * (x * t.cos() + y * t.sin())).cos()
                    })
                    .sum();
                v + amplitude * dots / 3.0
            })
            .collect()
    }

    #[test]
    fn a_print_lattice_is_found_and_skin_detail_is_not() {
        for seed in 1..4 {
            let (luma, w, h) = skin(seed);
            let clean = lattice_share(&luma, w, h, (100.0, 90.0)).unwrap();
            assert!(clean < 0.02, "seed {seed}: clean skin scores {clean}");
            for period in [3.0, 5.0, 9.0] {
                let printed = with_lattice(&luma, w, period, 0.02);
                let s = lattice_share(&printed, w, h, (100.0, 90.0)).unwrap();
                assert!(s > 2.0 * DEFAULT_LIMIT, "seed {seed}, period {period}: lattice scores {s}");
            }
        }
    }

    #[test]
    fn a_jpeg_block_grid_is_not_a_print_lattice() {
        let (luma, w, h) = skin(7);
        // An 8-px block pattern aligned with the patch (the codec's grid).
        let (x0, y0) = (100 - PATCH / 2, 90 - PATCH / 2);
        let blocky: Vec<f32> = luma
            .iter()
            .enumerate()
            .map(|(i, &v)| {
                let (x, y) = (i % w, i / w);
                let edge = (x + 8 - x0 % 8) % 8 == 0 || (y + 8 - y0 % 8) % 8 == 0;
                v + if edge { 0.01 } else { 0.0 }
            })
            .collect();
        let s = lattice_share(&blocky, w, h, (100.0, 90.0)).unwrap();
        assert!(s < DEFAULT_LIMIT, "block grid scores {s}");
    }

    #[test]
    fn small_or_flat_images_have_no_measure() {
        assert_eq!(lattice_share(&[0.5; 100 * 100], 100, 100, (50.0, 50.0)), None);
        assert_eq!(lattice_share(&[0.5; 150 * 150], 150, 150, (75.0, 75.0)), None);
    }
}
