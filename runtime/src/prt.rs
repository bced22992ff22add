//! Rendering with MoMo-PRT (thesis ch. 4): per-vertex transfer vectors `t_i = W_i [1, θ]`
//! for given shape (and expression) coefficients θ, shadowed Lambertian shading `Σ_j t_ij l_j` under an SH
//! light in the model frame, rotation of a camera-frame light into the model frame, and
//! shadow-aware light estimation (eq 4.8–4.9).
//!
//! [`shade_momo`] goes from the maps straight to the shading, without transfer vectors
//! (what a renderer needs); the transfer functions serve the light estimation. Both
//! evaluate the maps' blocks of [`MAP_BLOCK`] vertices as exact integer sums (AVX2 pair
//! multiply-adds of the i16 constants and the shifted i8 coefficients with inputs quantised
//! per row, see `faceage_formats::prt`), then one float multiply per row. Phantom model
//! (k = 10, all squared, 25 346 vertices), one new face, `prt_bench shade`, same run: f32
//! maps 2.32 ms, fused 0.40 ms; format 7's i16 float multiply-adds 0.52–0.58 ms.
//!
//! Transfer vectors follow [`ShLight`]'s convention: an unoccluded vertex with normal n
//! has `t_j = LAMBERT_BAND_FACTORS[j] · Y_j(n)`, so `shade` equals [`ShLight::shade`].

use crate::error::AgeError;
use crate::render::{sh_basis, ShLight, LAMBERT_BAND_FACTORS, SH_COEFFICIENTS};
use faceage_formats::prt::{coefficient_pairs, PrtModel, MAP_BLOCK, QUANT_MAX, TRANSFER_LEN};
use nalgebra::{Matrix3, SMatrix, SVector};
use rayon::prelude::*;

type Mat9 = SMatrix<f64, 9, 9>;
type Vec9 = SVector<f64, 9>;

/// One vertex's transfer vector.
pub type Transfer = [f32; 9];

/// Vertices per parallel task of [`transfer_with_expression`] and [`shade_momo`].
const VERTICES_PER_TASK: usize = 512;

/// Per-vertex transfer for shape coefficients α (in standard deviations) of the
/// neutral face: `W_i [1, α, 0]`. Missing trailing coefficients count as 0;
/// coefficients beyond the maps' are ignored (the regression did not see them).
pub fn transfer(prt: &PrtModel, coefficients: &[f32]) -> Result<Vec<Transfer>, AgeError> {
    transfer_with_expression(prt, coefficients, &[])
}

/// Per-vertex transfer for shape coefficients α and expression coefficients β (both in
/// standard deviations): `W_i [1, α, β]`, plus the squares of the coefficients the maps
/// square (`prt.squared`). Missing trailing coefficients of either count
/// as 0, extra ones are ignored; a PRT section without expression columns gives the
/// neutral face's transfer whatever β is.
pub fn transfer_with_expression(prt: &PrtModel, shape: &[f32], expression: &[f32]) -> Result<Vec<Transfer>, AgeError> {
    let xs = quantised_inputs(prt, shape, expression)?;
    Ok(per_lit_block(prt, [0.0; 9], |block| {
        let t = block_transfer(block, &xs);
        std::array::from_fn(|l| std::array::from_fn(|j| t[j][l]))
    }))
}

/// Shading factor (multiply by albedo) of each vertex for shape coefficients α and
/// expression coefficients β under `light` (model frame): `shade(transfer_with_expression(…),
/// light)` without materialising the transfer vectors (what a renderer needs).
pub fn shade_momo(
    prt: &PrtModel,
    shape: &[f32],
    expression: &[f32],
    light: &ShLight,
) -> Result<Vec<[f32; 3]>, AgeError> {
    let xs = quantised_inputs(prt, shape, expression)?;
    Ok(per_lit_block(prt, [0.0; 3], |block| {
        let t = block_transfer(block, &xs);
        let mut s = [[0.0f32; MAP_BLOCK]; 3];
        for (tj, lj) in t.iter().zip(&light.coefficients) {
            for (sk, &lk) in s.iter_mut().zip(lj) {
                for (a, &b) in sk.iter_mut().zip(tj) {
                    *a += b * lk;
                }
            }
        }
        std::array::from_fn(|l| std::array::from_fn(|k| s[k][l]))
    }))
}

/// The map inputs `[1, α, β]` (or `[1, α, β, α², β²]`), each premultiplied by its
/// (row, column) scale, `x'_jm = s_jm x_m`, and quantised for an exact integer dot
/// product with the maps' integer values `u`: `x'_jm ≈ r_j · xq_jm` with one scale `r_j`
/// per row.
struct QuantisedInputs {
    /// Per row j, `xq_j0` in the low half (the high half 0).
    constant: [i32; TRANSFER_LEN],
    /// Per coefficient column pair p and row j (the order of a block's values, `9 p + j`),
    /// the pair `(xq_{j,1+2p}, xq_{j,2+2p})` as one i32, the first in the low half.
    pairs: Vec<i32>,
    /// `r_j`.
    row_scales: [f32; TRANSFER_LEN],
}

/// Largest `Σ_m |xq_jm|` of a row with `columns` columns: with `|u| ≤ 32767` a row's
/// integer sum stays within i32 (`32767 · (budget + columns / 2) < 2^31`, the half being
/// the rounding), and so does each pair of products.
fn input_budget(columns: usize) -> f32 {
    (65536 - columns) as f32
}

/// The quantised map inputs (see [`QuantisedInputs`]). Each row's scale is the smallest
/// that keeps its integer sum within i32 and each input within i16, so the error of a
/// transfer value is at most `Σ_m |u_jm| r_j / 2`, about `max_m |x'_jm| / 65534` per
/// column: the size of the constant's own quantisation. Checks the section and the
/// coefficients.
fn quantised_inputs(prt: &PrtModel, shape: &[f32], expression: &[f32]) -> Result<QuantisedInputs, AgeError> {
    if !prt.is_consistent() {
        return Err(AgeError::Invalid(format!(
            "PRT section: {} constants, {} coefficient values, {} shifts and {} scales of {}-column maps for {} vertices ({} dark), header {} columns (bands {})",
            prt.maps.constants.len(),
            prt.maps.coefficients.len(),
            prt.maps.shifts.len(),
            prt.maps.scales.len(),
            prt.maps.columns,
            prt.vertex_count,
            prt.dark.len(),
            prt.map_columns(),
            prt.bands
        )));
    }
    if shape.iter().chain(expression).any(|c| !c.is_finite()) {
        return Err(AgeError::Invalid("PRT transfer: a shape or expression coefficient is not finite".into()));
    }
    let cols = prt.map_columns();
    let x = prt.map_inputs(shape, expression);
    let mut inputs = QuantisedInputs {
        constant: [0; TRANSFER_LEN],
        pairs: vec![0; coefficient_pairs(cols) * TRANSFER_LEN],
        row_scales: [0.0; TRANSFER_LEN],
    };
    for j in 0..TRANSFER_LEN {
        let scaled: Vec<f32> = (0..cols).map(|m| prt.maps.scales[j * cols + m] * x[m]).collect();
        let sum: f32 = scaled.iter().map(|v| v.abs()).sum();
        let largest = scaled.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        let scale = (sum / input_budget(cols)).max(largest / QUANT_MAX);
        if scale == 0.0 || !scale.is_finite() {
            // An all-zero row (or coefficients so large that the row overflows f32: its
            // transfer would not be finite either) contributes nothing.
            continue;
        }
        inputs.row_scales[j] = scale;
        let q = |v: f32| (v / scale).round().clamp(-QUANT_MAX, QUANT_MAX) as i16;
        inputs.constant[j] = q(scaled[0]) as u16 as i32;
        for (c, &v) in scaled[1..].iter().enumerate() {
            inputs.pairs[c / 2 * TRANSFER_LEN + j] |= if c % 2 == 0 { q(v) as u16 as i32 } else { (q(v) as i32) << 16 };
        }
    }
    Ok(inputs)
}

/// `f(block)` for every block of maps, its lanes written to the block's lit vertices;
/// dark vertices get `dark_value`. In parallel over chunks of vertices: a chunk's lit
/// vertices are a range of lit indices (`dark` is ascending), so it evaluates the blocks
/// that range overlaps (a block across two chunks is evaluated by both, each writing its
/// own lanes: at most 2 of a chunk's ~64 blocks).
fn per_lit_block<T, F>(prt: &PrtModel, dark_value: T, f: F) -> Vec<T>
where
    T: Copy + Send + Sync,
    F: Fn(Block) -> [T; MAP_BLOCK] + Sync,
{
    let dark = &prt.dark;
    let mut out = vec![dark_value; prt.vertex_count as usize];
    out.par_chunks_mut(VERTICES_PER_TASK).enumerate().for_each(|(c, slots)| {
        let first = c * VERTICES_PER_TASK;
        let d0 = dark.partition_point(|&v| (v as usize) < first);
        let d1 = dark.partition_point(|&v| (v as usize) < first + slots.len());
        let (l0, l1) = (first - d0, first + slots.len() - d1);
        let mut d = d0;
        let mut lit = slots.iter_mut().enumerate().filter_map(|(k, slot)| {
            if dark.get(d).is_some_and(|&v| v as usize == first + k) {
                d += 1;
                None
            } else {
                Some(slot)
            }
        });
        for b in l0 / MAP_BLOCK..l1.div_ceil(MAP_BLOCK) {
            let values = f(Block::of(prt, b));
            let lanes = l0.max(b * MAP_BLOCK) - b * MAP_BLOCK..l1.min((b + 1) * MAP_BLOCK) - b * MAP_BLOCK;
            // Values first: zip stops on them without taking another slot.
            for (value, slot) in values[lanes].iter().zip(lit.by_ref()) {
                *slot = *value;
            }
        }
    });
    out
}

/// One block's stored maps (see [`faceage_formats::prt::QuantisedMaps`]).
#[derive(Clone, Copy)]
struct Block<'a> {
    constants: &'a [i16],
    coefficients: &'a [i8],
    shifts: &'a [u8],
}

impl<'a> Block<'a> {
    fn of(prt: &'a PrtModel, b: usize) -> Self {
        let (constants, coefficients, shifts) = prt.maps.block(b);
        Block { constants, coefficients, shifts }
    }
}

/// Per coefficient column pair, the pair `(2^h_even, 2^h_odd)` as one i32 (the
/// multipliers that turn the block's i8 values into `u`).
fn pair_multipliers(shifts: &[u8]) -> impl Iterator<Item = i32> + '_ {
    shifts.chunks_exact(2).map(|h| (1i32 << h[0]) | ((1i32 << h[1]) << 16))
}

/// The transfer of a block's [`MAP_BLOCK`] vertices, `t[j][lane]`, from its maps and the
/// quantised inputs: AVX2 pair multiply-adds when the CPU has them, else the same integer
/// sums lane by lane. The sums are exact, so both give the same bits.
fn block_transfer(block: Block, xs: &QuantisedInputs) -> [[f32; MAP_BLOCK]; TRANSFER_LEN] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        return unsafe { block_transfer_avx2(block, xs) };
    }
    block_transfer_portable(block, xs)
}

/// [`block_transfer`] with AVX2. Per row: the constant's 8 i16, widened to i32, times
/// `xq_j0` (`vpmaddwd` against a zero high half); per coefficient pair and row: 16 i8
/// widened to i16, times their `2^h` (`vpmullw`, at most 127 · 256, no overflow), then one
/// `vpmaddwd` (8 lanes × 2 columns, the pair's products summed in i32) and one add.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn block_transfer_avx2(block: Block, xs: &QuantisedInputs) -> [[f32; MAP_BLOCK]; TRANSFER_LEN] {
    use std::arch::x86_64::*;
    const PAIR_ROW: usize = 2 * MAP_BLOCK;
    let mut sums = [_mm256_setzero_si256(); TRANSFER_LEN];
    for ((sum, cj), &x) in sums.iter_mut().zip(block.constants.chunks_exact(MAP_BLOCK)).zip(&xs.constant) {
        // SAFETY: `cj` holds 8 i16 = 16 bytes; unaligned load.
        let values = _mm256_cvtepi16_epi32(unsafe { _mm_loadu_si128(cj.as_ptr() as *const __m128i) });
        *sum = _mm256_madd_epi16(values, _mm256_set1_epi32(x));
    }
    let pairs = block.coefficients.chunks_exact(TRANSFER_LEN * PAIR_ROW).zip(xs.pairs.chunks_exact(TRANSFER_LEN));
    for ((qp, xp), multiplier) in pairs.zip(pair_multipliers(block.shifts)) {
        let multiplier = _mm256_set1_epi32(multiplier);
        for ((sum, qj), &x) in sums.iter_mut().zip(qp.chunks_exact(PAIR_ROW)).zip(xp) {
            // SAFETY: `qj` holds 16 i8 = 16 bytes; unaligned load.
            let values = _mm256_cvtepi8_epi16(unsafe { _mm_loadu_si128(qj.as_ptr() as *const __m128i) });
            let values = _mm256_mullo_epi16(values, multiplier);
            *sum = _mm256_add_epi32(*sum, _mm256_madd_epi16(values, _mm256_set1_epi32(x)));
        }
    }
    let mut t = [[0.0f32; MAP_BLOCK]; TRANSFER_LEN];
    for ((tj, sum), &r) in t.iter_mut().zip(&sums).zip(&xs.row_scales) {
        let v = _mm256_mul_ps(_mm256_cvtepi32_ps(*sum), _mm256_set1_ps(r));
        // SAFETY: `tj` holds 8 f32 = 32 bytes; unaligned store.
        unsafe { _mm256_storeu_ps(tj.as_mut_ptr(), v) };
    }
    t
}

/// [`block_transfer`] without SIMD intrinsics: `t_j = r_j Σ_m u_jm xq_jm` per lane in i32.
fn block_transfer_portable(block: Block, xs: &QuantisedInputs) -> [[f32; MAP_BLOCK]; TRANSFER_LEN] {
    let mut sums = [[0i32; MAP_BLOCK]; TRANSFER_LEN];
    for ((sum, cj), &x) in sums.iter_mut().zip(block.constants.chunks_exact(MAP_BLOCK)).zip(&xs.constant) {
        for (s, &u) in sum.iter_mut().zip(cj) {
            *s = u as i32 * (x as i16 as i32);
        }
    }
    let pairs = block.coefficients.chunks_exact(TRANSFER_LEN * 2 * MAP_BLOCK).zip(xs.pairs.chunks_exact(TRANSFER_LEN));
    for ((qp, xp), h) in pairs.zip(block.shifts.chunks_exact(2)) {
        for ((sum, qj), &x) in sums.iter_mut().zip(qp.chunks_exact(2 * MAP_BLOCK)).zip(xp) {
            let (first, second) = (x as i16 as i32, x >> 16);
            for (s, v) in sum.iter_mut().zip(qj.chunks_exact(2)) {
                *s += ((v[0] as i32) << h[0]) * first + ((v[1] as i32) << h[1]) * second;
            }
        }
    }
    std::array::from_fn(|j| std::array::from_fn(|l| sums[j][l] as f32 * xs.row_scales[j]))
}

/// The unshadowed (local) transfer of unit normals: what [`ShLight::shade`] uses.
pub fn local_transfer(normals: &[[f32; 3]]) -> Vec<Transfer> {
    normals
        .iter()
        .map(|&n| {
            let y = sh_basis(n);
            std::array::from_fn(|j| LAMBERT_BAND_FACTORS[j] * y[j])
        })
        .collect()
}

/// Shading factor (multiply by albedo) of each vertex under `light` (model frame).
pub fn shade(transfer: &[Transfer], light: &ShLight) -> Vec<[f32; 3]> {
    transfer
        .par_iter()
        .map(|t| {
            let mut s = [0.0f32; 3];
            for (tj, lj) in t.iter().zip(&light.coefficients).take(TRANSFER_LEN) {
                for (sk, lk) in s.iter_mut().zip(lj) {
                    *sk += tj * lk;
                }
            }
            s
        })
        .collect()
}

/// The light of the model frame, given the light in the camera frame and the camera
/// rotation `R` (`p_cam = R p_model`): `L_model(ω) = L_cam(R ω)`, so
/// `l_model = M l_cam` with `Y(Rᵀ ω) = M Y(ω)`. M is found exactly (band-limited) by
/// least squares over a fixed set of directions.
pub fn light_to_model_frame(light: &ShLight, rotation: &Matrix3<f32>) -> ShLight {
    let rt = rotation.transpose();
    let mut btb = Mat9::zeros();
    let mut btc = Mat9::zeros();
    let count = 64;
    for s in 0..count {
        // Fibonacci sphere: well spread, so the 9 × 9 system is well conditioned.
        let z = 1.0 - (2.0 * s as f32 + 1.0) / count as f32;
        let r = (1.0 - z * z).max(0.0).sqrt();
        let phi = s as f32 * 2.399_963;
        let w = nalgebra::Vector3::new(r * phi.cos(), r * phi.sin(), z);
        let wr = rt * w;
        let b = Vec9::from_iterator(sh_basis([w.x, w.y, w.z]).iter().map(|&v| v as f64));
        let c = Vec9::from_iterator(sh_basis([wr.x, wr.y, wr.z]).iter().map(|&v| v as f64));
        btb += b * b.transpose();
        btc += b * c.transpose();
    }
    // B Mᵀ = C  ⇒  Mᵀ = (BᵀB)⁻¹ BᵀC.
    let mt = btb.cholesky().map(|ch| ch.solve(&btc)).unwrap_or_else(Mat9::identity);
    let coefficients: [[f32; 3]; SH_COEFFICIENTS] = std::array::from_fn(|j| {
        std::array::from_fn(|k| (0..9).map(|i| mt[(i, j)] * light.coefficients[i][k] as f64).sum::<f64>() as f32)
    });
    ShLight { coefficients }
}

/// Shadow-aware light estimation (eq 4.8–4.9): per channel least squares of
/// `observed ≈ albedo · Σ_j t_j l_j` over `(transfer, albedo, observed)` samples. The
/// ridge is relative to the mean diagonal of the normal equations, as in
/// [`crate::shading::estimate_light`].
pub fn estimate_light_prt(samples: &[(Transfer, [f32; 3], [f32; 3])], ridge: f32) -> Result<ShLight, AgeError> {
    if samples.is_empty() {
        return Err(AgeError::Invalid("light estimation needs at least one sample".into()));
    }
    if !(ridge.is_finite() && ridge >= 0.0) {
        return Err(AgeError::Invalid(format!("light estimation ridge must be finite and ≥ 0, got {ridge}")));
    }
    if let Some(i) = samples.iter().position(|(t, a, o)| !t.iter().chain(a).chain(o).all(|v| v.is_finite())) {
        return Err(AgeError::Invalid(format!("light sample {i} has a non-finite transfer, albedo or colour")));
    }
    let zero = || ([Mat9::zeros(); 3], [Vec9::zeros(); 3]);
    let (ata, atb) = samples
        .par_iter()
        .fold(zero, |(mut ata, mut atb), (t, albedo, observed)| {
            let basis = Vec9::from_iterator(t.iter().map(|&v| v as f64));
            let outer = basis * basis.transpose();
            for k in 0..3 {
                let a = albedo[k] as f64;
                ata[k] += outer * (a * a);
                atb[k] += basis * (a * observed[k] as f64);
            }
            (ata, atb)
        })
        .reduce(zero, |(mut a1, mut b1), (a2, b2)| {
            for k in 0..3 {
                a1[k] += a2[k];
                b1[k] += b2[k];
            }
            (a1, b1)
        });
    let inv_n = 1.0 / samples.len() as f64;
    let mut coefficients = [[0.0f32; 3]; SH_COEFFICIENTS];
    for k in 0..3 {
        let mut m = ata[k] * inv_n;
        let scale = m.trace() / 9.0;
        for j in 0..9 {
            m[(j, j)] += ridge as f64 * scale;
        }
        let eig = m.symmetric_eigenvalues();
        let (lo, hi) = (eig.min(), eig.max());
        let singular = || {
            AgeError::Fit(format!(
                "shadow-aware light estimation is singular in channel {k} (the transfers do not \
                 excite every SH band); use a ridge > 0"
            ))
        };
        if !(hi > 0.0 && lo > hi * 1e-10) {
            return Err(singular());
        }
        let l = m.cholesky().ok_or_else(singular)?.solve(&(atb[k] * inv_n));
        for j in 0..9 {
            coefficients[j][k] = l[j] as f32;
        }
    }
    Ok(ShLight { coefficients })
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::prt::{quantise_maps, QuantisedMaps};
    use nalgebra::Rotation3;

    fn normalize(a: [f32; 3]) -> [f32; 3] {
        let l = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
        a.map(|v| v / l)
    }

    /// Transfer by quadrature of a vertex with normal n whose visibility is a cut: open
    /// where `ω · axis > cut` (a wall or a fold on one side).
    fn shadowed_transfer(n: [f32; 3], axis: [f32; 3], cut: f32) -> Transfer {
        let m = 120;
        let mut t = [0.0f64; 9];
        for a in 0..m {
            for b in 0..2 * m {
                let theta = (a as f64 + 0.5) / m as f64 * std::f64::consts::PI;
                let phi = (b as f64 + 0.5) / (2 * m) as f64 * std::f64::consts::TAU;
                let w = [(theta.sin() * phi.cos()) as f32, (theta.sin() * phi.sin()) as f32, theta.cos() as f32];
                let c = (w[0] * n[0] + w[1] * n[1] + w[2] * n[2]).max(0.0);
                let open = w[0] * axis[0] + w[1] * axis[1] + w[2] * axis[2] > cut;
                if c <= 0.0 || !open {
                    continue;
                }
                let dw = theta.sin() * (std::f64::consts::PI / m as f64) * (std::f64::consts::TAU / (2 * m) as f64);
                let y = sh_basis(w);
                for j in 0..9 {
                    t[j] += (c * y[j]) as f64 * dw / std::f64::consts::PI;
                }
            }
        }
        t.map(|v| v as f32)
    }

    #[test]
    fn rotating_the_light_into_the_model_frame_matches_rotated_normals() {
        let r = Rotation3::from_euler_angles(0.3f32, -0.8, 1.1);
        let light_cam = ShLight::directional([0.2, 0.7, 0.6], [1.0, 0.8, 0.5]).add(&ShLight::ambient([0.1; 3]));
        let light_model = light_to_model_frame(&light_cam, r.matrix());
        for n in [[0.0, 0.0, 1.0], normalize([0.5, -0.3, 0.4]), normalize([-0.9, 0.1, -0.2])] {
            let n_cam = r * nalgebra::Vector3::from(n);
            let a = light_cam.shade([n_cam.x, n_cam.y, n_cam.z]);
            let b = shade(&local_transfer(&[n]), &light_model)[0];
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-4, "{n:?}: {a:?} vs {b:?}");
            }
        }
        // The identity leaves it alone; a real rotation changes it.
        let same = light_to_model_frame(&light_cam, &Matrix3::identity());
        assert!(same
            .coefficients
            .iter()
            .flatten()
            .zip(light_cam.coefficients.iter().flatten())
            .all(|(a, b)| (a - b).abs() < 1e-5));
        assert!((light_model.coefficients[1][0] - light_cam.coefficients[1][0]).abs() > 1e-2);
    }

    /// `template` with f32 `maps` quantised.
    fn quantised(template: &PrtModel, maps: &[f32]) -> PrtModel {
        PrtModel { maps: quantise_maps(maps, template.map_columns()).unwrap(), ..template.clone() }
    }

    /// Equal up to the quantisation of integer maps of at most ~90: coefficient columns
    /// keep 8 bits per block (steps of up to ~0.7 here); a swapped column would be off by
    /// whole units times a coefficient.
    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() <= 1e-2 * b.abs().max(1.0)
    }

    #[test]
    fn transfer_evaluates_the_linear_maps() {
        let template = PrtModel {
            bands: 3,
            vertex_count: 2,
            shape_components: 2,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 1,
            training_shapes: 4,
            extent_sigma: 2.0,
            seed: 1,
            dark: Vec::new(),
            maps: QuantisedMaps::default(),
        };
        let counting: Vec<f32> = (0..90).map(|i| i as f32).collect();
        let prt = quantised(&template, &counting[..54]);
        let t = transfer(&prt, &[2.0, -1.0]).unwrap();
        // Vertex 1, row 4: w = [39, 40, 41] · [1, 2, −1] = 78.
        assert!(close(t[1][4], 39.0 + 80.0 - 41.0), "{}", t[1][4]);
        assert!(close(transfer(&prt, &[]).unwrap()[0][2], 6.0));
        let mut bad = prt.clone();
        bad.maps.coefficients.pop();
        assert!(transfer(&bad, &[0.0]).is_err());
        let mut bad = prt.clone();
        bad.maps.scales.pop();
        assert!(transfer(&bad, &[0.0]).is_err());
        // Expression columns follow the shape ones; `transfer` leaves them at 0.
        let with_expression =
            quantised(&PrtModel { shape_components: 1, expression_components: 1, ..template.clone() }, &counting[..54]);
        let t = transfer_with_expression(&with_expression, &[2.0, 7.0], &[-1.0]).unwrap();
        assert!(close(t[1][4], 39.0 + 80.0 - 41.0));
        assert!(close(transfer(&with_expression, &[2.0]).unwrap()[1][4], 39.0 + 80.0));
        // Both squared: [1, α, β, α², β²] with 1 + 2 + 2 = 5 columns; 90 values.
        let quadratic_template =
            PrtModel { shape_components: 1, expression_components: 1, squared: vec![0, 1], ..template.clone() };
        let quadratic = quantised(&quadratic_template, &counting);
        let t = transfer_with_expression(&quadratic, &[2.0], &[-3.0]).unwrap();
        // Vertex 1, row 4: w = [65, 66, 67, 68, 69] · [1, 2, −3, 4, 9].
        assert!(close(t[1][4], 65.0 + 132.0 - 201.0 + 272.0 + 621.0), "{}", t[1][4]);
        assert!(transfer(&PrtModel { maps: prt.maps.clone(), ..quadratic }, &[1.0]).is_err());
        // Only β squared: [1, α, β, β²], 4 columns; vertex 1, row 4: [52, 53, 54, 55] · [1, 2, −3, 9].
        let beta_squared = quantised(&PrtModel { squared: vec![1], ..quadratic_template.clone() }, &counting[..72]);
        let t = transfer_with_expression(&beta_squared, &[2.0], &[-3.0]).unwrap();
        assert!(close(t[1][4], 52.0 + 106.0 - 162.0 + 495.0), "{}", t[1][4]);
        // A dark vertex has no map and zero transfer; the maps belong to the others in order.
        let with_dark = PrtModel { vertex_count: 3, dark: vec![1], ..prt.clone() };
        let t = transfer(&with_dark, &[2.0, -1.0]).unwrap();
        assert_eq!(t.len(), 3);
        assert_eq!(t[1], [0.0; 9]);
        assert!(close(t[2][4], 39.0 + 80.0 - 41.0));
        assert!(transfer(&PrtModel { dark: vec![2, 1], ..with_dark.clone() }, &[]).is_err());
        assert!(transfer(&PrtModel { dark: vec![3], ..with_dark }, &[]).is_err());
        // Without expression columns β is ignored.
        assert_eq!(
            transfer_with_expression(&prt, &[2.0, -1.0], &[5.0]).unwrap(),
            transfer(&prt, &[2.0, -1.0]).unwrap()
        );
    }

    #[test]
    fn fused_shading_equals_transfer_then_shade() {
        // 1,500 vertices (three parallel chunks), every seventh dark, maps of 2 + 1
        // coefficients with the first and the third squared (6 columns, 54 values: not a
        // whole number of lanes), seeded values.
        let nv = 1500u32;
        let dark: Vec<u32> = (0..nv).filter(|v| v % 7 == 3).collect();
        let template = PrtModel {
            bands: 3,
            vertex_count: nv,
            shape_components: 2,
            expression_components: 1,
            squared: vec![0, 2],
            rays_per_vertex: 1,
            training_shapes: 16,
            extent_sigma: 1.0,
            seed: 1,
            dark: dark.clone(),
            maps: QuantisedMaps::default(),
        };
        let mut state = 7u64;
        let maps: Vec<f32> = (0..(nv as usize - dark.len()) * template.map_len())
            .map(|i| {
                state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5) / (1 + i % 7) as f32
            })
            .collect();
        let prt = quantised(&template, &maps);
        let light = ShLight::directional(normalize([0.3, -0.5, 0.8]), [1.0, 0.7, 0.4]).add(&ShLight::ambient([0.2; 3]));
        let (alpha, beta) = ([0.7f32, -1.3], [0.4f32]);
        let fused = shade_momo(&prt, &alpha, &beta, &light).unwrap();
        let transfer = transfer_with_expression(&prt, &alpha, &beta).unwrap();
        let two_step = shade(&transfer, &light);
        // The transfer is each lit vertex's own dequantised map times [1, α, β, α_1², β²].
        let x = [1.0, alpha[0], alpha[1], beta[0], alpha[0] * alpha[0], beta[0] * beta[0]];
        let plain = prt.dequantised_maps();
        let lit: Vec<usize> = (0..nv as usize).filter(|v| v % 7 != 3).collect();
        // Up to the inputs' quantisation: per row a step r_j (the documented rule), at most
        // half a step per unit of Σ_m |u_jm|.
        let step: Vec<f32> = (0..9)
            .map(|j| {
                let scaled: Vec<f32> = (0..6).map(|m| prt.maps.scales[j * 6 + m] * x[m]).collect();
                let sum: f32 = scaled.iter().map(|v| v.abs()).sum();
                (sum / (65536.0 - 6.0)).max(scaled.iter().fold(0.0f32, |a, v| a.max(v.abs())) / 32767.0)
            })
            .collect();
        let mut worst_relative = 0.0f32;
        for (i, (w, &v)) in plain.chunks_exact(54).zip(&lit).enumerate() {
            for j in 0..9 {
                let expected: f32 = (0..6).map(|m| w[j * 6 + m] * x[m]).sum();
                let q: f32 = (0..6).map(|m| prt.maps.integer(i, j, m).unwrap().unsigned_abs() as f32).sum();
                let bound = q * step[j] / 2.0 + 1e-6 * expected.abs().max(1e-3);
                let error = (transfer[v][j] - expected).abs();
                worst_relative = worst_relative.max(error / bound);
                assert!(error <= bound, "vertex {v}, row {j}: {} vs {expected} (bound {bound})", transfer[v][j]);
            }
        }
        // The bound is not slack: some value comes within a factor 10 of it.
        assert!(worst_relative > 0.1, "{worst_relative}");
        assert_eq!(fused.len(), nv as usize);
        let largest = two_step.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(largest > 0.1, "{largest}");
        for (v, (a, b)) in fused.iter().zip(&two_step).enumerate() {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= 1e-5 * largest, "vertex {v}, channel {k}: {} vs {}", a[k], b[k]);
            }
        }
        assert!(dark.iter().all(|&v| fused[v as usize] == [0.0; 3]));
        // Another light or other coefficients change the result: the comparison has teeth.
        let other = shade_momo(&prt, &[0.7, -1.2], &beta, &light).unwrap();
        assert!(other.iter().zip(&fused).any(|(a, b)| (a[0] - b[0]).abs() > 1e-3 * largest));
        assert!(shade_momo(&prt, &[f32::NAN], &[], &light).is_err());
    }

    #[test]
    fn integer_kernels_agree_with_exact_sums_at_the_extremes() {
        // Maps at ±32767 in every column (the quantised extremes) and inputs whose scaled
        // values are all equal, so every row uses its whole i32 budget: both kernels must
        // give the i64 sum times the row scale, bit for bit with each other.
        let template = PrtModel {
            bands: 3,
            vertex_count: 16,
            shape_components: 12,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 1,
            training_shapes: 13,
            extent_sigma: 1.0,
            seed: 1,
            dark: Vec::new(),
            maps: QuantisedMaps::default(),
        };
        // Vertex 0 all positive (its sums reach the budget), the others mixed.
        let len = template.map_len();
        let sign = |i: usize| if i >= len && (i * 7 + i / 13).is_multiple_of(3) { -1.0 } else { 1.0 };
        let maps: Vec<f32> = (0..16 * len).map(|i| sign(i) * (1 + i % 13) as f32).collect();
        let prt = quantised(&template, &maps);
        // The constants at ±32767, the coefficients at ±127 · 2^8.
        for i in 0..16 {
            for j in 0..9 {
                assert_eq!(prt.maps.integer(i, j, 0).unwrap().abs(), 32767);
                assert!((1..13).all(|m| prt.maps.integer(i, j, m).unwrap().abs() == 32512));
            }
        }
        // x_m = 1 / (32767 s_0m), so x'_0m = 1 / 32767 for every column (the constant's
        // scale is 1 / 32767 too).
        let shape: Vec<f32> = (1..13).map(|m| 1.0 / (prt.maps.scales[m] * 32767.0)).collect();
        let xs = quantised_inputs(&prt, &shape, &[]).unwrap();
        for b in 0..2 {
            let block = Block::of(&prt, b);
            let portable = block_transfer_portable(block, &xs);
            assert_eq!(block_transfer(block, &xs), portable);
            for (j, row) in portable.iter().enumerate() {
                for (l, &t) in row.iter().enumerate() {
                    let exact: i64 = (0..13)
                        .map(|m| {
                            let x = match m {
                                0 => xs.constant[j] as i16 as i64,
                                m if m % 2 == 1 => xs.pairs[(m - 1) / 2 * 9 + j] as i16 as i64,
                                m => (xs.pairs[(m - 1) / 2 * 9 + j] >> 16) as i64,
                            };
                            prt.maps.integer(8 * b + l, j, m).unwrap() as i64 * x
                        })
                        .sum();
                    if b == 0 && l == 0 {
                        assert!(exact > 2_000_000_000, "row {j}: {exact} should fill the budget");
                    }
                    assert_eq!(t, exact as f32 * xs.row_scales[j], "block {b}, row {j}, lane {l}");
                }
            }
        }
    }

    #[test]
    fn shadow_aware_estimation_recovers_light_better_than_local() {
        // Vertices over a sphere of normals, a third of them shadowed by a fold.
        let truth = ShLight::directional(normalize([0.8, 0.3, 0.5]), [2.0, 1.6, 1.2]).add(&ShLight::ambient([0.3; 3]));
        let mut samples_prt = Vec::new();
        let mut samples_local = Vec::new();
        let count = 300;
        for s in 0..count {
            let z = 1.0 - (2.0 * s as f32 + 1.0) / count as f32;
            let r = (1.0 - z * z).sqrt();
            let phi = s as f32 * 2.399_963;
            let n = [r * phi.cos(), r * phi.sin(), z];
            let t = if s % 3 == 0 {
                shadowed_transfer(n, normalize([-1.0, 0.2, 0.3]), -0.2)
            } else {
                local_transfer(&[n])[0]
            };
            let albedo = [0.6 + 0.2 * (s % 5) as f32 / 5.0, 0.5, 0.4];
            let sh = shade(&[t], &truth)[0];
            let observed = [albedo[0] * sh[0], albedo[1] * sh[1], albedo[2] * sh[2]];
            samples_prt.push((t, albedo, observed));
            samples_local.push((local_transfer(&[n])[0], albedo, observed));
        }
        // Compare lights by their shading of a sphere of normals (as Barron & Malik).
        let err = |l: &ShLight| {
            let mut e = 0.0;
            for s in 0..200 {
                let z = 1.0 - (2.0 * s as f32 + 1.0) / 200.0;
                let r = (1.0 - z * z).sqrt();
                let n = [r * (s as f32 * 2.4).cos(), r * (s as f32 * 2.4).sin(), z];
                let (a, b) = (l.shade(n), truth.shade(n));
                e += (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>();
            }
            (e / 600.0).sqrt()
        };
        let e_prt = err(&estimate_light_prt(&samples_prt, 0.0).unwrap());
        let e_local = err(&estimate_light_prt(&samples_local, 0.0).unwrap());
        assert!(e_prt < 1e-3, "PRT light error {e_prt}");
        assert!(e_local > 10.0 * e_prt && e_local > 0.02, "local {e_local} vs PRT {e_prt}");
        assert!(estimate_light_prt(&[], 0.0).is_err());
    }
}
