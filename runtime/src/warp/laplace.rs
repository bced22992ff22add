//! Discrete Laplace extension of the rendered warp field (eq 3.7).
//!
//! Pixels are *fixed* (known pixels keep their rendered value, the image border is 0;
//! on a known border pixel the border wins) or *free*. Every free pixel satisfies the
//! 5-point equation `4 u_i − Σ_{j ∈ N(i)} u_j = 0`. Moving fixed neighbours to the
//! right-hand side gives `A u = b` on the free pixels, A symmetric positive definite
//! (every free region touches the fixed border), which both solvers below solve.
//!
//! Multigrid is cell-centred: coarse cell `(I, J)` covers fine `(2I..2I+1, 2J..2J+1)`
//! (sizes `⌈w/2⌉ × ⌈h/2⌉`, so any image size works), it is fixed when ANY in-grid child
//! is fixed (so the coarse border is fixed and the coarse correction is 0 wherever a
//! fine fixed pixel would force it), the residual is restricted by summing the children
//! (the unscaled coarse stencil is 4× the fine one in h² units) and corrections are
//! prolongated bilinearly (9/16, 3/16, 3/16, 1/16); constant restriction with linear
//! prolongation keeps `m_R + m_P > 2`, the condition for level-independent convergence.
//! Values are stored in red-black layout (one array per colour, `index = x / 2`), so a
//! half-sweep writes one array while reading the other: rows run in parallel without
//! aliasing, and the inner loops are contiguous.

use std::time::Instant;

use rayon::prelude::*;

use super::{DisplacementField, LaplaceOptions, SolveStats, WarpError};

/// Gauss–Seidel sweeps before and after each coarse-grid correction.
const PRE_SMOOTH: usize = 2;
const POST_SMOOTH: usize = 2;
/// Sweeps that solve the coarsest level (at most 6 cells across: ρ ≲ 0.75 per sweep).
const COARSEST_SWEEPS: usize = 60;
/// A level is coarsened while both its sides exceed this.
const COARSEN_ABOVE: usize = 6;
/// About this many cells per rayon task, so coarse levels do not pay for splitting.
const CELLS_PER_TASK: usize = 16 * 1024;

/// Extends `field` from its `known` pixels over the whole grid with the image border
/// held at 0 (eq 3.7), by full multigrid followed by V(2,2)-cycles until the relative
/// residual of both channels is at most `options.tolerance`.
///
/// Values of `field` at unknown pixels are ignored. The returned field equals `field`
/// at known pixels (except on the image border, which is 0). Tolerances much below
/// ~1e-6 may be out of reach of the f32 result.
pub fn extend_warp_field(
    field: &DisplacementField,
    known: &[bool],
    options: &LaplaceOptions,
) -> Result<(DisplacementField, SolveStats), WarpError> {
    let clock = Instant::now();
    let problem = Problem::new(field, known)?;
    let hierarchy = Hierarchy::new(&problem);
    let (sx, sy) = rayon::join(
        || solve_channel_multigrid(&problem, &hierarchy, &problem.dirichlet[0], options),
        || solve_channel_multigrid(&problem, &hierarchy, &problem.dirichlet[1], options),
    );
    let out = DisplacementField { width: field.width, height: field.height, dx: sx.0, dy: sy.0 };
    finish(out, known, sx.1.max(sy.1), options.tolerance, clock)
}

/// Plain, unpreconditioned conjugate gradients on the same system (f64 vectors over the
/// pixel grid, free-pixel mask, one thread), one channel after the other, starting from
/// 0 on the free pixels and stopping on the recursively updated residual. The reference
/// for [`extend_warp_field`]; `cycles` in the stats is the larger per-channel iteration
/// count, and `max_iterations` applies to each channel.
pub fn conjugate_gradient_baseline(
    field: &DisplacementField,
    known: &[bool],
    tolerance: f32,
    max_iterations: u32,
) -> Result<(DisplacementField, SolveStats), WarpError> {
    let clock = Instant::now();
    let problem = Problem::new(field, known)?;
    let (dx, ix) = solve_channel_cg(&problem, &problem.dirichlet[0], tolerance, max_iterations);
    let (dy, iy) = solve_channel_cg(&problem, &problem.dirichlet[1], tolerance, max_iterations);
    let out = DisplacementField { width: field.width, height: field.height, dx, dy };
    finish(out, known, ix.max(iy), tolerance, clock)
}

/// `‖b − A u‖₂ / ‖b‖₂` of `field` as a solution of the problem its own known values
/// define (border taken as 0), the larger of the two channels; 0 when there is nothing
/// to solve, ∞ when `b = 0` but the field is not, NaN when the sizes do not match.
pub fn relative_residual(field: &DisplacementField, known: &[bool]) -> f32 {
    if field.check_size().is_err() || known.len() != field.len() {
        return f32::NAN;
    }
    let (w, h) = (field.width as usize, field.height as usize);
    let fixed = fixed_mask(known, w, h);
    let mut worst = 0.0f32;
    for channel in [&field.dx, &field.dy] {
        let mut values = channel.clone();
        zero_border(&mut values, w, h);
        let (r2, b2) = laplace_norms(&values, &fixed, w, h);
        let rel = if b2 > 0.0 {
            (r2.sqrt() / b2.sqrt()) as f32
        } else if r2 > 0.0 {
            f32::INFINITY
        } else {
            0.0
        };
        // NaN must not be hidden by `max`.
        if rel.is_nan() || rel > worst {
            worst = rel;
        }
    }
    worst
}

fn finish(
    out: DisplacementField,
    known: &[bool],
    cycles: u32,
    tolerance: f32,
    clock: Instant,
) -> Result<(DisplacementField, SolveStats), WarpError> {
    let residual = relative_residual(&out, known);
    if residual.is_nan() || residual > tolerance {
        return Err(WarpError::NotConverged { cycles, relative_residual: residual, tolerance });
    }
    let stats = SolveStats { cycles, relative_residual: residual, seconds: clock.elapsed().as_secs_f64() };
    Ok((out, stats))
}

/// The validated problem: the fixed mask and per-channel Dirichlet data (fixed values,
/// 0 on the border and on free pixels).
struct Problem {
    w: usize,
    h: usize,
    fixed: Vec<bool>,
    dirichlet: [Vec<f32>; 2],
}

impl Problem {
    fn new(field: &DisplacementField, known: &[bool]) -> Result<Self, WarpError> {
        field.check_size()?;
        if known.len() != field.len() {
            return Err(WarpError::SizeMismatch {
                what: "known mask",
                expected: field.len(),
                found: known.len(),
                width: field.width,
                height: field.height,
            });
        }
        if !known.iter().any(|&k| k) {
            return Err(WarpError::NoKnownPixels);
        }
        let (w, h) = (field.width as usize, field.height as usize);
        for (i, &k) in known.iter().enumerate() {
            for value in [field.dx[i], field.dy[i]] {
                if k && !value.is_finite() {
                    let (x, y) = ((i % w) as u32, (i / w) as u32);
                    return Err(WarpError::NonFiniteValue { x, y, value });
                }
            }
        }
        let fixed = fixed_mask(known, w, h);
        let dirichlet = [&field.dx, &field.dy].map(|channel| {
            let mut values: Vec<f32> = channel.iter().zip(known).map(|(&v, &k)| if k { v } else { 0.0 }).collect();
            zero_border(&mut values, w, h);
            values
        });
        Ok(Self { w, h, fixed, dirichlet })
    }
}

fn is_border(x: usize, y: usize, w: usize, h: usize) -> bool {
    x == 0 || y == 0 || x + 1 == w || y + 1 == h
}

fn fixed_mask(known: &[bool], w: usize, h: usize) -> Vec<bool> {
    known.iter().enumerate().map(|(i, &k)| k || is_border(i % w, i / w, w, h)).collect()
}

fn zero_border(values: &mut [f32], w: usize, h: usize) {
    for (i, v) in values.iter_mut().enumerate() {
        if is_border(i % w, i / w, w, h) {
            *v = 0.0;
        }
    }
}

/// `(‖b − A u‖², ‖b‖²)` in f64 over the free pixels of a row-major grid whose fixed
/// pixels hold their Dirichlet values.
fn laplace_norms(values: &[f32], fixed: &[bool], w: usize, h: usize) -> (f64, f64) {
    if w < 3 || h < 3 {
        return (0.0, 0.0);
    }
    (1..h - 1)
        .into_par_iter()
        .map(|y| {
            let (mut r2, mut b2) = (0.0f64, 0.0f64);
            for x in 1..w - 1 {
                let i = y * w + x;
                if fixed[i] {
                    continue;
                }
                let (mut known_sum, mut free_sum) = (0.0f64, 0.0f64);
                for j in [i - 1, i + 1, i - w, i + w] {
                    if fixed[j] {
                        known_sum += values[j] as f64;
                    } else {
                        free_sum += values[j] as f64;
                    }
                }
                let r = known_sum + free_sum - 4.0 * values[i] as f64;
                r2 += r * r;
                b2 += known_sum * known_sum;
            }
            (r2, b2)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1))
}

// ---------------------------------------------------------------------------------
// Conjugate gradients

fn solve_channel_cg(problem: &Problem, dirichlet: &[f32], tolerance: f32, max_iterations: u32) -> (Vec<f32>, u32) {
    let (w, h) = (problem.w, problem.h);
    let n = w * h;
    if w < 3 || h < 3 {
        return (dirichlet.to_vec(), 0);
    }
    let free: Vec<f64> = problem.fixed.iter().map(|&f| if f { 0.0 } else { 1.0 }).collect();
    // b: the fixed neighbours of each free pixel.
    let mut r = vec![0.0f64; n];
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let i = y * w + x;
            if problem.fixed[i] {
                continue;
            }
            let mut sum = 0.0f64;
            for j in [i - 1, i + 1, i - w, i + w] {
                if problem.fixed[j] {
                    sum += dirichlet[j] as f64;
                }
            }
            r[i] = sum;
        }
    }
    let mut x = vec![0.0f64; n];
    let mut p = r.clone();
    let mut ap = vec![0.0f64; n];
    let mut rr: f64 = r.iter().map(|v| v * v).sum();
    let b_norm = rr.sqrt();
    let target = tolerance as f64 * b_norm;
    let mut iterations = 0u32;
    while rr.sqrt() > target && iterations < max_iterations {
        // ap = A p on the free pixels (p is 0 on fixed pixels), fused with p·Ap.
        let mut pap = 0.0f64;
        for yy in 1..h - 1 {
            let row = yy * w;
            for i in row + 1..row + w - 1 {
                let v = free[i] * (4.0 * p[i] - p[i - 1] - p[i + 1] - p[i - w] - p[i + w]);
                ap[i] = v;
                pap += p[i] * v;
            }
        }
        if pap <= 0.0 {
            break;
        }
        let alpha = rr / pap;
        let mut rr_new = 0.0f64;
        for i in 0..n {
            x[i] += alpha * p[i];
            r[i] -= alpha * ap[i];
            rr_new += r[i] * r[i];
        }
        let beta = rr_new / rr;
        for i in 0..n {
            p[i] = r[i] + beta * p[i];
        }
        rr = rr_new;
        iterations += 1;
    }
    let out = dirichlet.iter().zip(&problem.fixed).zip(&x).map(|((&d, &f), &v)| if f { d } else { v as f32 }).collect();
    (out, iterations)
}

// ---------------------------------------------------------------------------------
// Multigrid

/// One grid level's geometry and free mask (1 free, 0 fixed) in red-black layout:
/// cell `(x, y)` lives in colour `(x + y) & 1`, row `y`, index `x / 2`; entries with
/// `x ≥ w` are padding and fixed.
struct Level {
    w: usize,
    h: usize,
    /// Stored cells per row and colour, `⌈w / 2⌉`.
    s: usize,
    mask: [Vec<f32>; 2],
    /// Row-major fixed flags, for restricting the Dirichlet data in FMG.
    fixed: Vec<bool>,
}

struct Hierarchy {
    levels: Vec<Level>,
}

impl Hierarchy {
    fn new(problem: &Problem) -> Self {
        let mut levels = vec![Level::from_fixed(problem.w, problem.h, problem.fixed.clone())];
        loop {
            let last = &levels[levels.len() - 1];
            if last.w <= COARSEN_ABOVE || last.h <= COARSEN_ABOVE {
                break;
            }
            let coarse = last.coarsen();
            levels.push(coarse);
        }
        Self { levels }
    }
}

impl Level {
    fn from_fixed(w: usize, h: usize, fixed: Vec<bool>) -> Self {
        let s = w.div_ceil(2);
        let mut mask = [vec![0.0f32; s * h], vec![0.0f32; s * h]];
        for y in 0..h {
            for x in 0..w {
                if !fixed[y * w + x] {
                    mask[(x + y) & 1][y * s + x / 2] = 1.0;
                }
            }
        }
        Self { w, h, s, mask, fixed }
    }

    /// The next coarser level: a cell is fixed when any of its in-grid children is.
    fn coarsen(&self) -> Self {
        let (wc, hc) = (self.w.div_ceil(2), self.h.div_ceil(2));
        let mut fixed = vec![false; wc * hc];
        for y in 0..self.h {
            for x in 0..self.w {
                if self.fixed[y * self.w + x] {
                    fixed[(y / 2) * wc + x / 2] = true;
                }
            }
        }
        Self::from_fixed(wc, hc, fixed)
    }

    fn zeros(&self) -> [Vec<f32>; 2] {
        [vec![0.0; self.s * self.h], vec![0.0; self.s * self.h]]
    }

    fn rows_per_task(&self) -> usize {
        (CELLS_PER_TASK / self.s.max(1)).max(1)
    }

    /// Free-cell index range `[k0, k1)` of a row whose cells have x parity `par`:
    /// `x = 2k + par` with `1 ≤ x ≤ w − 2`.
    fn free_range(&self, par: usize) -> (usize, usize) {
        let k0 = 1 - par;
        let k1 = if self.w >= 2 + par { (self.w - 2 - par) / 2 + 1 } else { 0 };
        (k0, k1.max(k0))
    }

    fn pack(&self, plain: &[f32]) -> [Vec<f32>; 2] {
        let mut out = self.zeros();
        for y in 0..self.h {
            for x in 0..self.w {
                out[(x + y) & 1][y * self.s + x / 2] = plain[y * self.w + x];
            }
        }
        out
    }

    fn unpack(&self, colours: &[Vec<f32>; 2]) -> Vec<f32> {
        let (w, s) = (self.w, self.s);
        let mut plain = vec![0.0f32; w * self.h];
        plain.par_chunks_mut(w.max(1)).enumerate().with_min_len(self.rows_per_task()).for_each(|(y, row)| {
            for (x, v) in row.iter_mut().enumerate() {
                *v = colours[(x + y) & 1][y * s + x / 2];
            }
        });
        plain
    }

    /// One red-black Gauss–Seidel sweep of `A u = f` on the free cells (black first
    /// when `reverse`, the adjoint sweep).
    fn smooth(&self, u: &mut [Vec<f32>; 2], f: &[Vec<f32>; 2], reverse: bool) {
        if self.w < 3 || self.h < 3 {
            return;
        }
        for c in if reverse { [1, 0] } else { [0, 1] } {
            let (fc, mc) = (&f[c], &self.mask[c]);
            let [u0, u1] = u;
            let (target, other) = if c == 0 { (u0, &*u1) } else { (u1, &*u0) };
            let s = self.s;
            target
                .par_chunks_mut(s)
                .zip(fc.par_chunks(s))
                .zip(mc.par_chunks(s))
                .enumerate()
                .with_min_len(self.rows_per_task())
                .for_each(|(y, ((row, frow), mrow))| {
                    if y == 0 || y + 1 >= self.h {
                        return;
                    }
                    let par = c ^ (y & 1);
                    let (k0, k1) = self.free_range(par);
                    let n = k1 - k0;
                    let up = &other[(y - 1) * s..y * s];
                    let mid = &other[y * s..(y + 1) * s];
                    let down = &other[(y + 1) * s..(y + 2) * s];
                    // Neighbours x − 1 and x + 1 of cell k0 sit at indices 0 and 1.
                    let left = &mid[..n];
                    let right = &mid[1..n + 1];
                    for (((((u, &fv), &m), &a), &b), (&l, &r)) in row[k0..k1]
                        .iter_mut()
                        .zip(&frow[k0..k1])
                        .zip(&mrow[k0..k1])
                        .zip(&up[k0..k1])
                        .zip(&down[k0..k1])
                        .zip(left.iter().zip(right))
                    {
                        let new = 0.25 * (fv + a + b + l + r);
                        *u = m * new + (1.0 - m) * *u;
                    }
                });
        }
    }

    /// `r = f − A u` on the free cells, 0 elsewhere.
    fn residual(&self, u: &[Vec<f32>; 2], f: &[Vec<f32>; 2], r: &mut [Vec<f32>; 2]) {
        let s = self.s;
        for (c, ((rc, fc), mc)) in r.iter_mut().zip(f).zip(&self.mask).enumerate() {
            let (own, other) = (&u[c], &u[1 - c]);
            rc.par_chunks_mut(s)
                .zip(fc.par_chunks(s))
                .zip(mc.par_chunks(s))
                .enumerate()
                .with_min_len(self.rows_per_task())
                .for_each(|(y, ((row, frow), mrow))| {
                    row.fill(0.0);
                    if y == 0 || y + 1 >= self.h || self.w < 3 {
                        return;
                    }
                    let par = c ^ (y & 1);
                    let (k0, k1) = self.free_range(par);
                    let n = k1 - k0;
                    let centre = &own[y * s..(y + 1) * s];
                    let up = &other[(y - 1) * s..y * s];
                    let mid = &other[y * s..(y + 1) * s];
                    let down = &other[(y + 1) * s..(y + 2) * s];
                    let (left, right) = (&mid[..n], &mid[1..n + 1]);
                    for (((((rv, &fv), &m), &uc), (&a, &b)), (&l, &rr)) in row[k0..k1]
                        .iter_mut()
                        .zip(&frow[k0..k1])
                        .zip(&mrow[k0..k1])
                        .zip(&centre[k0..k1])
                        .zip(up[k0..k1].iter().zip(&down[k0..k1]))
                        .zip(left.iter().zip(right))
                    {
                        *rv = m * (fv - 4.0 * uc + a + b + l + rr);
                    }
                });
        }
    }

    /// `‖f − A u‖²` in f64 (the convergence test on the finest level).
    fn residual_norm_sq(&self, u: &[Vec<f32>; 2], f: &[Vec<f32>; 2]) -> f64 {
        self.stencil_reduce(u, |c, i, centre, neighbours| {
            let r = f[c][i] as f64 - 4.0 * centre + neighbours;
            r * r
        })
    }

    /// Σ over free cells of `term(colour, index, u_i, Σ_{j ∈ N(i)} u_j)`, in f64.
    fn stencil_reduce<F>(&self, u: &[Vec<f32>; 2], term: F) -> f64
    where
        F: Fn(usize, usize, f64, f64) -> f64 + Sync,
    {
        if self.w < 3 || self.h < 3 {
            return 0.0;
        }
        let s = self.s;
        let rows = 2 * (self.h - 2);
        (0..rows)
            .into_par_iter()
            .with_min_len(self.rows_per_task())
            .map(|row| {
                let (c, y) = (row % 2, row / 2 + 1);
                let par = c ^ (y & 1);
                let (k0, k1) = self.free_range(par);
                let (own, other) = (&u[c], &u[1 - c]);
                let mut sum = 0.0f64;
                for k in k0..k1 {
                    let i = y * s + k;
                    if self.mask[c][i] == 0.0 {
                        continue;
                    }
                    let left = y * s + k + par - 1;
                    let neighbours =
                        other[i - s] as f64 + other[i + s] as f64 + other[left] as f64 + other[left + 1] as f64;
                    sum += term(c, i, own[i] as f64, neighbours);
                }
                sum
            })
            .sum()
    }

    /// Coarse right-hand side `Pᵀ r`: the transpose of the bilinear prolongation,
    /// weights (1, 3, 3, 1)/4 per axis (they sum to 4, the h² ratio of the unscaled
    /// stencils), which keeps the V-cycle symmetric.
    fn restrict_into(&self, r: &[Vec<f32>; 2], coarse: &Level, fc: &mut [Vec<f32>; 2]) {
        let (s, sc, wc) = (self.s, coarse.s, coarse.w);
        let [f0, f1] = fc;
        f0.par_chunks_mut(sc).zip(f1.par_chunks_mut(sc)).enumerate().with_min_len(coarse.rows_per_task()).for_each(
            |(j, (row0, row1))| {
                let mut acc = vec![0.0f32; wc];
                for (dy, wy) in [(-1isize, 0.25f32), (0, 0.75), (1, 0.75), (2, 0.25)] {
                    let y = 2 * j as isize + dy;
                    if y < 0 || y >= self.h as isize {
                        continue;
                    }
                    let y = y as usize;
                    // Even x = 2k and odd x = 2k + 1 of this row, both at index k.
                    let even = &r[y & 1][y * s..(y + 1) * s];
                    let odd = &r[1 - (y & 1)][y * s..(y + 1) * s];
                    for (i, a) in acc.iter_mut().enumerate() {
                        let mut v = 0.75 * (even[i] + odd[i]);
                        if i > 0 {
                            v += 0.25 * odd[i - 1];
                        }
                        if i + 1 < s {
                            v += 0.25 * even[i + 1];
                        }
                        *a += wy * v;
                    }
                }
                let rows = [row0, row1];
                for (i, &a) in acc.iter().enumerate() {
                    let c = (i + j) & 1;
                    let k = j * sc + i / 2;
                    rows[c][i / 2] = coarse.mask[c][k] * a;
                }
            },
        );
    }

    /// Bilinear interpolation of the coarse row-major `plain` values onto the free
    /// cells: added to `u` (a correction) or replacing it (an FMG initial guess).
    fn prolongate(&self, coarse: &Level, plain: &[f32], u: &mut [Vec<f32>; 2], add: bool) {
        if self.w < 3 || self.h < 3 {
            return;
        }
        let (s, wc) = (self.s, coarse.w);
        for (c, (uc, mc)) in u.iter_mut().zip(&self.mask).enumerate() {
            uc.par_chunks_mut(s).zip(mc.par_chunks(s)).enumerate().with_min_len(self.rows_per_task()).for_each(
                |(y, (row, mrow))| {
                    if y == 0 || y + 1 >= self.h {
                        return;
                    }
                    let par = c ^ (y & 1);
                    let (k0, k1) = self.free_range(par);
                    let j = y / 2;
                    // Free rows have both coarse rows in range (see free_range).
                    let j2 = if y & 1 == 0 { j - 1 } else { j + 1 };
                    let near = &plain[j * wc..(j + 1) * wc];
                    let far = &plain[j2 * wc..(j2 + 1) * wc];
                    for k in k0..k1 {
                        // x = 2k + par: coarse column k, neighbour k − 1 or k + 1.
                        let k2 = k + 2 * par - 1;
                        let e = (9.0 * near[k] + 3.0 * (near[k2] + far[k]) + far[k2]) * 0.0625;
                        let m = mrow[k];
                        row[k] = if add { row[k] + m * e } else { m * e + (1.0 - m) * row[k] };
                    }
                },
            );
        }
    }
}

/// Per-level work arrays of one channel.
struct Work {
    u: [Vec<f32>; 2],
    f: [Vec<f32>; 2],
    r: [Vec<f32>; 2],
}

fn dot(a: &[Vec<f32>; 2], b: &[Vec<f32>; 2]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(a, b)| a.par_iter().zip(b).with_min_len(CELLS_PER_TASK).map(|(&x, &y)| x as f64 * y as f64).sum::<f64>())
        .sum()
}

fn v_cycle(levels: &[Level], work: &mut [Work], l: usize) {
    let level = &levels[l];
    if l + 1 == levels.len() {
        let Work { u, f, .. } = &mut work[l];
        for sweep in 0..COARSEST_SWEEPS {
            level.smooth(u, f, sweep % 2 == 1);
        }
        return;
    }
    let (fine, rest) = work.split_at_mut(l + 1);
    let fine = &mut fine[l];
    for _ in 0..PRE_SMOOTH {
        level.smooth(&mut fine.u, &fine.f, false);
    }
    level.residual(&fine.u, &fine.f, &mut fine.r);
    let coarse_level = &levels[l + 1];
    {
        let coarse = &mut rest[0];
        level.restrict_into(&fine.r, coarse_level, &mut coarse.f);
        for v in coarse.u.iter_mut() {
            v.fill(0.0);
        }
    }
    v_cycle(levels, work, l + 1);
    let (fine, rest) = work.split_at_mut(l + 1);
    let fine = &mut fine[l];
    let correction = coarse_level.unpack(&rest[0].u);
    level.prolongate(coarse_level, &correction, &mut fine.u, true);
    for _ in 0..POST_SMOOTH {
        level.smooth(&mut fine.u, &fine.f, true);
    }
}

/// Row-major Dirichlet data of the next coarser level: each fixed coarse cell takes
/// the mean of its fixed children.
fn restrict_dirichlet(fine: &Level, coarse: &Level, values: &[f32]) -> Vec<f32> {
    let mut sum = vec![0.0f32; coarse.w * coarse.h];
    let mut count = vec![0u32; coarse.w * coarse.h];
    for y in 0..fine.h {
        for x in 0..fine.w {
            let i = y * fine.w + x;
            if fine.fixed[i] {
                let ci = (y / 2) * coarse.w + x / 2;
                sum[ci] += values[i];
                count[ci] += 1;
            }
        }
    }
    sum.iter().zip(&count).map(|(&s, &n)| if n > 0 { s / n as f32 } else { 0.0 }).collect()
}

fn solve_channel_multigrid(
    problem: &Problem,
    hierarchy: &Hierarchy,
    dirichlet: &[f32],
    options: &LaplaceOptions,
) -> (Vec<f32>, u32) {
    let levels = &hierarchy.levels;
    let finest = &levels[0];
    let (_, b2) = laplace_norms(dirichlet, &problem.fixed, problem.w, problem.h);
    if b2 == 0.0 || options.max_cycles == 0 {
        // b = 0: the free pixels are 0, which `dirichlet` already holds.
        return (dirichlet.to_vec(), 0);
    }
    let target2 = (options.tolerance as f64).powi(2) * b2;

    // Each level starts from its own Dirichlet data (f = 0: the full problem), which
    // the full-multigrid pass below needs; V-cycles later overwrite coarse levels.
    let mut work: Vec<Work> = Vec::with_capacity(levels.len());
    let mut data = dirichlet.to_vec();
    for (l, level) in levels.iter().enumerate() {
        if l > 0 {
            data = restrict_dirichlet(&levels[l - 1], level, &data);
        }
        work.push(Work { u: level.pack(&data), f: level.zeros(), r: level.zeros() });
    }

    // FMG: solve the coarsest problem, then interpolate up and V-cycle each level.
    let coarsest = levels.len() - 1;
    {
        let Work { u, f, .. } = &mut work[coarsest];
        for sweep in 0..COARSEST_SWEEPS {
            levels[coarsest].smooth(u, f, sweep % 2 == 1);
        }
    }
    for l in (0..coarsest).rev() {
        // Level l still holds its packed data: only coarser levels were touched so far.
        let coarse_solution = levels[l + 1].unpack(&work[l + 1].u);
        levels[l].prolongate(&levels[l + 1], &coarse_solution, &mut work[l].u, false);
        v_cycle(levels, &mut work, l);
    }

    // V-cycle-preconditioned CG from the FMG result. The coarse levels place the
    // boundary up to half a coarse cell off, which leaves a few smooth error modes
    // that plain V-cycles reduce only by ~0.5 per cycle; the Krylov step removes
    // them. The V-cycle is symmetric (R = Pᵀ, adjoint post-smoothing, near-exact
    // coarsest solve), so it is a valid CG preconditioner.
    let zero = finest.zeros();
    let mut x = std::mem::take(&mut work[0].u);
    let mut r = finest.zeros();
    finest.residual(&x, &zero, &mut r);
    let mut p = finest.zeros();
    let mut q = finest.zeros();
    let mut rz_old = 0.0f64;
    let mut cycles = 1u32;
    while cycles < options.max_cycles && finest.residual_norm_sq(&x, &zero) > target2 {
        // z = M r: one V-cycle on A z = r from z = 0.
        work[0].f.clone_from(&r);
        work[0].u = finest.zeros();
        v_cycle(levels, &mut work, 0);
        let z = &work[0].u;
        let rz = dot(&r, z);
        let beta = if rz_old > 0.0 { (rz / rz_old) as f32 } else { 0.0 };
        for (pc, zc) in p.iter_mut().zip(z) {
            pc.par_iter_mut().zip(zc).with_min_len(CELLS_PER_TASK).for_each(|(p, &z)| {
                *p = z + beta * *p;
            });
        }
        // q = −A p (the residual of p for a zero right-hand side).
        finest.residual(&p, &zero, &mut q);
        let pap = -dot(&p, &q);
        if pap <= 0.0 {
            break;
        }
        let alpha = (rz / pap) as f32;
        for c in 0..2 {
            x[c].par_iter_mut().zip(&p[c]).zip(r[c].par_iter_mut().zip(&q[c])).with_min_len(CELLS_PER_TASK).for_each(
                |((x, &p), (r, &q))| {
                    *x += alpha * p;
                    *r += alpha * q;
                },
            );
        }
        rz_old = rz;
        cycles += 1;
    }
    (finest.unpack(&x), cycles)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A face-like known ellipse holding a smooth field of a few pixels; unknown
    /// pixels hold garbage, which must be ignored.
    fn ellipse_case(w: u32, h: u32) -> (DisplacementField, Vec<bool>) {
        let mut field = DisplacementField::zeros(w, h);
        let mut known = vec![false; field.len()];
        let (cx, cy) = (w as f32 * 0.5, h as f32 * 0.45);
        let (ax, ay) = (w as f32 * 0.3, h as f32 * 0.35);
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let (u, v) = ((x as f32 - cx) / ax, (y as f32 - cy) / ay);
                if u * u + v * v <= 1.0 {
                    known[i] = true;
                    field.dx[i] = 3.0 * (1.3 * u).sin() + 0.5 * v;
                    field.dy[i] = -2.0 * (1.0 - v * v) + 1.5 * u * v;
                } else {
                    field.dx[i] = 1e3;
                    field.dy[i] = -7e2;
                }
            }
        }
        (field, known)
    }

    /// Independent f64 residual of the 5-point problem (border 0, known fixed).
    fn naive_relative_residual(values: &[f32], reference: &[f32], known: &[bool], w: usize, h: usize) -> f64 {
        let border = |x: usize, y: usize| x == 0 || y == 0 || x == w - 1 || y == h - 1;
        let value = |x: usize, y: usize| -> f64 {
            if border(x, y) {
                0.0
            } else if known[y * w + x] {
                reference[y * w + x] as f64
            } else {
                values[y * w + x] as f64
            }
        };
        let (mut r2, mut b2) = (0.0, 0.0);
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                if known[y * w + x] {
                    continue;
                }
                let nb = [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)];
                let r: f64 = nb.iter().map(|&(a, b)| value(a, b)).sum::<f64>() - 4.0 * value(x, y);
                let b: f64 =
                    nb.iter().filter(|&&(a, b)| border(a, b) || known[b * w + a]).map(|&(a, b)| value(a, b)).sum();
                r2 += r * r;
                b2 += b * b;
            }
        }
        (r2 / b2).sqrt()
    }

    fn options(tolerance: f32) -> LaplaceOptions {
        LaplaceOptions { tolerance, max_cycles: 30 }
    }

    #[test]
    fn border_is_zero_and_known_pixels_are_kept() {
        let (mut field, mut known) = ellipse_case(97, 131);
        // A known pixel on the border: the border must still win.
        known[50] = true;
        field.dx[50] = 5.0;
        field.dy[50] = -5.0;
        let (out, _) = extend_warp_field(&field, &known, &options(1e-5)).unwrap();
        let (w, h) = (97usize, 131usize);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x == 0 || y == 0 || x == w - 1 || y == h - 1 {
                    assert_eq!((out.dx[i], out.dy[i]), (0.0, 0.0), "border pixel ({x}, {y})");
                } else if known[i] {
                    assert_eq!((out.dx[i], out.dy[i]), (field.dx[i], field.dy[i]), "known ({x}, {y})");
                } else {
                    assert!(out.dx[i].abs() < 4.0 && out.dy[i].abs() < 4.0, "garbage leaked at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn residual_meets_tolerance_and_multigrid_is_fast() {
        let (field, known) = ellipse_case(97, 131);
        for tolerance in [1e-4, 3e-6] {
            let (out, stats) = extend_warp_field(&field, &known, &options(tolerance)).unwrap();
            assert!(stats.relative_residual <= tolerance);
            assert_eq!(stats.relative_residual, relative_residual(&out, &known));
            for (values, reference) in [(&out.dx, &field.dx), (&out.dy, &field.dy)] {
                let naive = naive_relative_residual(values, reference, &known, 97, 131);
                assert!(naive <= tolerance as f64 * 1.001, "naive residual {naive:e}");
            }
            // Plain Gauss–Seidel would need thousands of sweeps; multigrid a handful.
            assert!(stats.cycles <= 10, "{} cycles for {tolerance:e}", stats.cycles);
        }
        // A zero-field start would have residual 1 by definition.
        let mut zero = field.clone();
        for (i, _) in known.iter().enumerate().filter(|(_, &k)| !k) {
            zero.dx[i] = 0.0;
            zero.dy[i] = 0.0;
        }
        zero_border(&mut zero.dx, 97, 131);
        zero_border(&mut zero.dy, 97, 131);
        assert!((relative_residual(&zero, &known) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn multigrid_and_cg_agree() {
        let (field, known) = ellipse_case(97, 131);
        // 1e-5: a few times above the f32 rounding floor of the residual (~1e-6 here).
        let (mg, mg_stats) = extend_warp_field(&field, &known, &options(1e-5)).unwrap();
        let (cg, cg_stats) = conjugate_gradient_baseline(&field, &known, 1e-5, 10_000).unwrap();
        assert!(cg_stats.relative_residual <= 1e-5);
        assert!(cg_stats.cycles > mg_stats.cycles);
        let diff =
            mg.dx.iter().zip(&cg.dx).chain(mg.dy.iter().zip(&cg.dy)).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(diff < 2e-3, "max |multigrid − CG| = {diff} px");
        // And the field really spreads out: halfway between face and border it is
        // neither the face value nor 0.
        let probe = 65 * 97 + 8;
        assert!(mg.dx[probe].abs() > 1e-2, "dx at probe {}", mg.dx[probe]);
    }

    #[test]
    fn harmonic_function_inside_a_ring_is_reproduced() {
        // x² − y² and xy are discrete-harmonic for the 5-point stencil, so inside a
        // closed ring holding them the discrete solution is exactly the function.
        let (w, h) = (101u32, 89u32);
        let (cx, cy) = (47.0f32, 41.0f32);
        let harmonic = |x: f32, y: f32| {
            let (a, b) = (x - cx, y - cy);
            [0.002 * (a * a - b * b) + 0.01 * a * b + 1.0, 0.004 * a * b - 0.03 * b + 0.5]
        };
        let mut field = DisplacementField::zeros(w, h);
        let mut known = vec![false; field.len()];
        let mut inside = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let r = ((x as f32 - cx).powi(2) + (y as f32 - cy).powi(2)).sqrt();
                if (30.0..=33.0).contains(&r) {
                    known[i] = true;
                    [field.dx[i], field.dy[i]] = harmonic(x as f32, y as f32);
                } else if r < 30.0 {
                    inside.push((x, y, i));
                }
            }
        }
        for solve in 0..2 {
            let (out, _) = if solve == 0 {
                extend_warp_field(&field, &known, &options(3e-6)).unwrap()
            } else {
                conjugate_gradient_baseline(&field, &known, 3e-6, 10_000).unwrap()
            };
            let mut worst = 0.0f32;
            for &(x, y, i) in &inside {
                let [ex, ey] = harmonic(x as f32, y as f32);
                worst = worst.max((out.dx[i] - ex).abs()).max((out.dy[i] - ey).abs());
            }
            assert!(worst < 1e-4, "solver {solve}: interior error {worst}");
        }
    }

    #[test]
    fn odd_and_tiny_sizes_work() {
        for (w, h) in [(1, 1), (2, 5), (3, 3), (5, 7), (7, 6), (33, 9), (130, 17)] {
            let mut field = DisplacementField::zeros(w, h);
            let mut known = vec![false; field.len()];
            let centre = ((h / 2) * w + w / 2) as usize;
            known[centre] = true;
            field.dx[centre] = 1.0;
            field.dy[centre] = -2.0;
            let (mg, stats) = extend_warp_field(&field, &known, &options(1e-6)).unwrap();
            assert!(stats.relative_residual <= 1e-6, "{w}×{h}");
            let (cg, _) = conjugate_gradient_baseline(&field, &known, 1e-6, 10_000).unwrap();
            for (a, b) in mg.dx.iter().zip(&cg.dx).chain(mg.dy.iter().zip(&cg.dy)) {
                assert!((a - b).abs() < 1e-4, "{w}×{h}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn invalid_input_is_reported() {
        let (mut field, known) = ellipse_case(20, 30);
        let opts = options(1e-5);
        assert!(matches!(
            extend_warp_field(&field, &known[1..], &opts),
            Err(WarpError::SizeMismatch { what: "known mask", expected: 600, found: 599, .. })
        ));
        let mut short = field.clone();
        short.dy.pop();
        assert!(matches!(
            conjugate_gradient_baseline(&short, &known, 1e-5, 100),
            Err(WarpError::SizeMismatch { what: "dy", .. })
        ));
        assert_eq!(extend_warp_field(&field, &vec![false; 600], &opts), Err(WarpError::NoKnownPixels));
        let i = known.iter().position(|&k| k).unwrap();
        field.dy[i] = f32::NAN;
        match extend_warp_field(&field, &known, &opts) {
            Err(WarpError::NonFiniteValue { x, y, value }) => {
                assert_eq!((x as usize, y as usize), (i % 20, i / 20));
                assert!(value.is_nan());
            }
            other => panic!("expected NonFiniteValue, got {other:?}"),
        }
        assert!(relative_residual(&field, &known[1..]).is_nan());
    }

    #[test]
    fn too_few_cycles_is_not_converged() {
        let (field, known) = ellipse_case(97, 131);
        let opts = LaplaceOptions { tolerance: 1e-7, max_cycles: 1 };
        match extend_warp_field(&field, &known, &opts) {
            Err(WarpError::NotConverged { cycles: 1, relative_residual, .. }) => {
                assert!(relative_residual > 1e-7 && relative_residual < 1.0)
            }
            other => panic!("expected NotConverged, got {other:?}"),
        }
        assert!(matches!(
            conjugate_gradient_baseline(&field, &known, 1e-6, 5),
            Err(WarpError::NotConverged { cycles: 5, .. })
        ));
    }
}
