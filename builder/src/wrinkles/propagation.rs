//! Wrinkle propagation maps (thesis §6.2.1, eq 6.1–6.4) from per-scan detection grids.
//!
//! Interpretation of the equations as implemented:
//! - eq 6.1: μ(α) is the mean of the detection grids of the n scans with
//!   |age − α| ≤ k; α runs over `first..=last` in `step`s. n = 0 is a gap: an error
//!   unless gaps are allowed, then a window with `scan_count = 0` and no mean.
//! - eq 6.2: c(α) = Σ μ(a) over the window ages a ≤ α (the sum "from 0" starts at the
//!   first window: μ is not defined below it); gaps add nothing.
//! - eq 6.3: l(α, x) = c(α, x) / maxₓ c(α, x), the maximum over the face at that age
//!   (the location map carries where, eq 6.4's strength carries how much). c only
//!   grows with α, so the support of l(α) is contained in that of every older l.
//! - eq 6.4: s(α, α_d) = Σₓ μ(α, x) / Σₓ μ(α_d, x), from the stored totals.

use faceage_formats::details::{WrinklePropagation, WrinkleWindow};

use crate::BuildError;

/// Ages of the propagation windows.
#[derive(Clone, Debug, PartialEq)]
pub struct WindowOptions {
    pub first: f32,
    pub last: f32,
    pub step: f32,
    /// k of eq 6.1 (years).
    pub half_window: f32,
    /// Keep going through windows without scans (reported as gaps) instead of failing.
    pub allow_gaps: bool,
}

impl Default for WindowOptions {
    fn default() -> Self {
        Self { first: 25.0, last: 70.0, step: 1.0, half_window: 5.0, allow_gaps: false }
    }
}

/// Box-averages a `w × h` map onto a `grid²` grid (cells of `w/grid × h/grid` texels,
/// rounded outwards at uneven divisions).
pub fn downsample(map: &[f32], w: usize, h: usize, grid: usize) -> Vec<f32> {
    let mut out = vec![0.0f32; grid * grid];
    for gy in 0..grid {
        let (y0, y1) = (gy * h / grid, ((gy + 1) * h).div_ceil(grid).min(h));
        for gx in 0..grid {
            let (x0, x1) = (gx * w / grid, ((gx + 1) * w).div_ceil(grid).min(w));
            let mut s = 0.0f64;
            for y in y0..y1 {
                s += map[y * w + x0..y * w + x1].iter().map(|&v| v as f64).sum::<f64>();
            }
            out[gy * grid + gx] = (s / ((y1 - y0) * (x1 - x0)).max(1) as f64) as f32;
        }
    }
    out
}

/// Eq 6.1–6.4 from per-scan `(age, detection grid)` pairs.
pub fn propagation(
    detections: &[(f32, Vec<f32>)],
    grid: usize,
    options: &WindowOptions,
) -> Result<WrinklePropagation, BuildError> {
    if !(options.step > 0.0 && options.last >= options.first && options.half_window >= 0.0) {
        return Err(BuildError::Invalid(format!("wrinkle windows: bad age range {options:?}")));
    }
    if let Some((age, d)) = detections.iter().find(|(_, d)| d.len() != grid * grid) {
        return Err(BuildError::Invalid(format!(
            "wrinkle windows: a detection grid of the scan aged {age} has {} cells, expected {}",
            d.len(),
            grid * grid
        )));
    }
    let count = ((options.last - options.first) / options.step).round() as usize + 1;
    let mut cumulative = vec![0.0f64; grid * grid];
    let mut windows = Vec::with_capacity(count);
    let mut gaps = Vec::new();
    for k in 0..count {
        let age = options.first + k as f32 * options.step;
        let members: Vec<&Vec<f32>> =
            detections.iter().filter(|(a, _)| (a - age).abs() <= options.half_window).map(|(_, d)| d).collect();
        let mean: Vec<f32> = if members.is_empty() {
            gaps.push(age);
            Vec::new()
        } else {
            let n = members.len() as f64;
            (0..grid * grid).map(|i| (members.iter().map(|d| d[i] as f64).sum::<f64>() / n) as f32).collect()
        };
        for (c, &m) in cumulative.iter_mut().zip(&mean) {
            *c += m as f64;
        }
        let max = cumulative.iter().copied().fold(0.0f64, f64::max);
        let location = cumulative.iter().map(|&c| if max > 0.0 { (c / max) as f32 } else { 0.0 }).collect();
        windows.push(WrinkleWindow {
            age,
            scan_count: members.len() as u32,
            total: mean.iter().map(|&m| m as f64).sum(),
            mean,
            cumulative: cumulative.iter().map(|&c| c as f32).collect(),
            location,
        });
    }
    if !gaps.is_empty() && !options.allow_gaps {
        return Err(BuildError::Invalid(format!(
            "wrinkle windows: no scan within ±{} years of age(s) {:?} (allow gaps to build anyway)",
            options.half_window, gaps
        )));
    }
    Ok(WrinklePropagation { grid_size: grid as u32, half_window: options.half_window, windows })
}

/// Window ages that no scan of `ages` falls into (checked before any work is done).
pub fn window_gaps(ages: &[f32], options: &WindowOptions) -> Vec<f32> {
    let count = ((options.last - options.first) / options.step).round().max(0.0) as usize + 1;
    (0..count)
        .map(|k| options.first + k as f32 * options.step)
        .filter(|&a| !ages.iter().any(|s| (s - a).abs() <= options.half_window))
        .collect()
}

/// Ages of the windows without scans.
pub fn gaps(p: &WrinklePropagation) -> Vec<f32> {
    p.windows.iter().filter(|w| w.scan_count == 0).map(|w| w.age).collect()
}

/// The first window age at which the weighted cumulative sum Σₓ w(x)·c(α, x) reaches
/// `fraction` of its final value (`None` when it stays zero).
pub fn age_reaching(p: &WrinklePropagation, weights: &[f32], fraction: f64) -> Option<f32> {
    let weighted =
        |w: &WrinkleWindow| w.cumulative.iter().zip(weights).map(|(&c, &x)| c as f64 * x as f64).sum::<f64>();
    let last = weighted(p.windows.last()?);
    if last <= 0.0 {
        return None;
    }
    p.windows.iter().find(|w| weighted(w) >= fraction * last).map(|w| w.age)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cumulate_and_gaps_are_errors() {
        // One cell lights up at 40, another at 60.
        let det = |age: f32| {
            let v = vec![if age >= 40.0 { 1.0 } else { 0.0 }, if age >= 60.0 { 1.0 } else { 0.0 }, 0.0, 0.0];
            (age, v)
        };
        let scans: Vec<_> = (20..=75).map(|a| det(a as f32)).collect();
        let p = propagation(&scans, 2, &WindowOptions::default()).expect("maps");
        assert_eq!(p.windows.len(), 46);
        let w40 = p.windows.iter().find(|w| w.age == 40.0).expect("40");
        assert_eq!(w40.scan_count, 11);
        assert!((w40.mean[0] - 6.0 / 11.0).abs() < 1e-6);
        for pair in p.windows.windows(2) {
            assert!(pair[0].cumulative.iter().zip(&pair[1].cumulative).all(|(a, b)| b >= a));
        }
        let a0 = age_reaching(&p, &[1.0, 0.0, 0.0, 0.0], 0.5).expect("cell 0");
        let a1 = age_reaching(&p, &[0.0, 1.0, 0.0, 0.0], 0.5).expect("cell 1");
        assert!(a0 < a1, "{a0} {a1}");
        assert!(p.strength(30.0, 70.0).expect("s") < p.strength(50.0, 70.0).expect("s"));
        assert_eq!(p.strength(70.0, 70.0), Some(1.0));

        let sparse: Vec<_> = scans.into_iter().filter(|(a, _)| !(45.0..=60.0).contains(a)).collect();
        let err = propagation(&sparse, 2, &WindowOptions::default()).expect_err("gap");
        assert!(err.to_string().contains("52"), "{err}");
        let p = propagation(&sparse, 2, &WindowOptions { allow_gaps: true, ..Default::default() }).expect("gaps ok");
        assert_eq!(gaps(&p), vec![50.0, 51.0, 52.0, 53.0, 54.0, 55.0]);
        let ages: Vec<f32> = sparse.iter().map(|s| s.0).collect();
        assert_eq!(window_gaps(&ages, &WindowOptions::default()), gaps(&p));
        assert!(p.window(52.0).is_some_and(|w| w.mean.is_empty()));
        assert_eq!(p.strength(52.0, 70.0), None);
    }
}
