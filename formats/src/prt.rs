//! The self-shadowing section of a model (MoMo-PRT, thesis ch. 4): per vertex, a
//! linear (optionally diagonal-quadratic) map from shape (and expression) coefficients
//! to the vertex's Lambertian SH transfer vector.
//!
//! The light is rotated into the model frame, so a Lambertian transfer is a 9-vector
//! per vertex (`t_j = ∫ V max(n·ω, 0) Y_j dω / π`, shading = `Σ_j t_j l_j`) rather than
//! a 9 × 9 matrix: ninefold smaller and exact for diffuse shadowing.
//!
//! Shading a shape reads every map once, so its speed is bound by the bytes of the maps
//! ([`QuantisedMaps`]). Each value is an integer step of a scale shared by all vertices,
//! one per (transfer row, map column), because the columns differ by orders of magnitude
//! (the constant against the squares' curvature): `W_ijm ≈ u_ijm · s_jm`. The constant
//! column (the mean face's transfer) keeps 15 bits, `u` an i16. The coefficient columns
//! (slopes and curvatures, multiplied by coefficients of a few σ at most) keep 8 bits
//! relative to their block of [`MAP_BLOCK`] vertices: `u = q · 2^h` with `q` an i8 and a
//! shift `h ∈ 0..=8` per (block, column), so a block whose slope is small keeps its
//! precision where a shared 8-bit scale would leave it nothing. Both give exact integer
//! sums in the runtime (AVX2 `vpmaddwd`, 8 vertices × 2 columns per instruction).
//!
//! Phantom, k = 10, quadratic (21 columns, 25 346 vertices): 5.08 MB against 9.58 MB as i16
//! (format 7) and 19.16 MB as f32 (format 6).

use serde::{Deserialize, Serialize};

/// Number of SH coefficients of a transfer vector (3 bands).
pub const TRANSFER_LEN: usize = 9;

/// Largest magnitude of a quantised value `u` in either kind of column.
pub const QUANT_MAX: f32 = i16::MAX as f32;

/// Largest magnitude of an i8 value `q` of a coefficient column.
const Q8_MAX: f32 = i8::MAX as f32;

/// Largest shift `h` of a coefficient column (`127 · 2^8 = 32 512 ≤ 32 767`).
const MAX_SHIFT: u8 = 8;

/// Largest `u` of a coefficient column: `127 · 2^8`, so that its largest values still fit
/// an i8 at the largest shift.
const COEFFICIENT_MAX: f32 = Q8_MAX * (1u32 << MAX_SHIFT) as f32;

/// Lit vertices whose maps are interleaved (one AVX2 vector of 8 i32 or f32).
pub const MAP_BLOCK: usize = 8;

/// The quantised maps of the lit vertices, in blocks of [`MAP_BLOCK`] (the last padded
/// with zero maps). Block `b` holds, for lit vertices `i = MAP_BLOCK · b + l`:
/// - the constant column: `constants[(b · 9 + j) · 8 + l] = u_ij0` (i16);
/// - the coefficient columns `m = 1 … columns − 1`, as `pairs = ⌈(columns − 1) / 2⌉`
///   column pairs (a missing last column stored as zeros), each vertex's two values side
///   by side: with `c = m − 1`,
///   `coefficients[((b · pairs + c / 2) · 9 + j) · 16 + 2 l + c % 2] = q_ijm` (i8);
/// - `shifts[b · 2 pairs + c] = h`, so that `u_ijm = q_ijm · 2^h`.
///
/// [`QuantisedMaps::index`] gives these positions.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct QuantisedMaps {
    /// Columns of a map (the constant, the coefficients and, if quadratic, their squares).
    pub columns: u32,
    /// `9 × columns` row-major scales `s_jm`, shared by all vertices.
    pub scales: Vec<f32>,
    /// The constant column (i16).
    #[serde(with = "crate::raw::i16s")]
    pub constants: Vec<i16>,
    /// The coefficient columns (i8, in column pairs).
    #[serde(with = "crate::raw::i8s")]
    pub coefficients: Vec<i8>,
    /// Per block and coefficient column, the shift `h`.
    #[serde(with = "crate::raw::u8s")]
    pub shifts: Vec<u8>,
}

/// Where a value of [`QuantisedMaps`] is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapIndex {
    /// Index in `constants`.
    Constant(usize),
    /// Index in `coefficients` and in `shifts`.
    Coefficient(usize, usize),
}

/// Quantises f32 maps (`9 × columns` row-major per lit vertex, one after the other) to
/// the layout of [`QuantisedMaps`]: the constant column to `u = round(w / s)` with
/// `s = max |w| / 32767` over the vertices; a coefficient column to `s = max |w| / 32512`,
/// then per block the smallest shift whose i8 holds the block's largest `u` of that
/// column, and `q = round(u / 2^h)`. A scale is 0 for an all-zero column. The error is at
/// most half a step: `s/2` in the constant, `2^h s / 2` in a coefficient column. An error
/// names a length that is not whole maps or a value that is not finite.
pub fn quantise_maps(maps: &[f32], columns: usize) -> Result<QuantisedMaps, String> {
    let len = TRANSFER_LEN * columns;
    if len == 0 || !maps.len().is_multiple_of(len) {
        return Err(format!("{} map values are not whole maps of 9 × {columns}", maps.len()));
    }
    if let Some(i) = maps.iter().position(|v| !v.is_finite()) {
        return Err(format!("map value {i} (vertex {}) is {}", i / len, maps[i]));
    }
    let mut scales = vec![0.0f32; len];
    for w in maps.chunks_exact(len) {
        for (s, v) in scales.iter_mut().zip(w) {
            *s = s.max(v.abs());
        }
    }
    for (n, s) in scales.iter_mut().enumerate() {
        *s /= if n % columns == 0 { QUANT_MAX } else { COEFFICIENT_MAX };
    }
    let inverse: Vec<f32> = scales.iter().map(|&s| if s > 0.0 { 1.0 / s } else { 0.0 }).collect();
    let lit = maps.len() / len;
    let blocks = lit.div_ceil(MAP_BLOCK);
    let (nc, nq, ns) = block_lens(columns);
    let mut out = QuantisedMaps {
        columns: columns as u32,
        scales,
        constants: vec![0; blocks * nc],
        coefficients: vec![0; blocks * nq],
        shifts: vec![0; blocks * ns],
    };
    let u = |i: usize, n: usize| maps[i * len + n] * inverse[n];
    for b in 0..blocks {
        let vertices = b * MAP_BLOCK..((b + 1) * MAP_BLOCK).min(lit);
        for j in 0..TRANSFER_LEN {
            for i in vertices.clone() {
                if let MapIndex::Constant(k) = out.index(i, j, 0) {
                    out.constants[k] = u(i, j * columns).round().clamp(-QUANT_MAX, QUANT_MAX) as i16;
                }
            }
        }
        for m in 1..columns {
            let largest = vertices
                .clone()
                .flat_map(|i| (0..TRANSFER_LEN).map(move |j| (i, j)))
                .fold(0.0f32, |a, (i, j)| a.max(u(i, j * columns + m).abs()));
            let shift =
                (0..=MAX_SHIFT).find(|&h| (largest / (1u32 << h) as f32).round() <= Q8_MAX).unwrap_or(MAX_SHIFT);
            let step = (1u32 << shift) as f32;
            for i in vertices.clone() {
                for j in 0..TRANSFER_LEN {
                    if let MapIndex::Coefficient(k, s) = out.index(i, j, m) {
                        out.coefficients[k] = (u(i, j * columns + m) / step).round().clamp(-Q8_MAX, Q8_MAX) as i8;
                        out.shifts[s] = shift;
                    }
                }
            }
        }
    }
    Ok(out)
}

/// Column pairs of the coefficient columns of `columns`-column maps.
pub fn coefficient_pairs(columns: usize) -> usize {
    columns.saturating_sub(1).div_ceil(2)
}

/// Per block of `columns`-column maps: the number of constants, coefficient values and
/// shifts it stores.
fn block_lens(columns: usize) -> (usize, usize, usize) {
    let pairs = coefficient_pairs(columns);
    (TRANSFER_LEN * MAP_BLOCK, TRANSFER_LEN * MAP_BLOCK * 2 * pairs, 2 * pairs)
}

impl QuantisedMaps {
    /// Where value (row j, column m) of lit vertex `i` is stored.
    pub fn index(&self, i: usize, j: usize, m: usize) -> MapIndex {
        let (b, l) = (i / MAP_BLOCK, i % MAP_BLOCK);
        if m == 0 {
            return MapIndex::Constant((b * TRANSFER_LEN + j) * MAP_BLOCK + l);
        }
        let pairs = coefficient_pairs(self.columns as usize);
        let c = m - 1;
        MapIndex::Coefficient(
            ((b * pairs + c / 2) * TRANSFER_LEN + j) * 2 * MAP_BLOCK + 2 * l + c % 2,
            b * 2 * pairs + c,
        )
    }

    /// The integer value `u_ijm` (`W_ijm ≈ u_ijm s_jm`) of lit vertex `i`, or `None` beyond
    /// the stored blocks.
    pub fn integer(&self, i: usize, j: usize, m: usize) -> Option<i32> {
        match self.index(i, j, m) {
            MapIndex::Constant(k) => self.constants.get(k).map(|&u| u as i32),
            MapIndex::Coefficient(k, s) => Some((*self.coefficients.get(k)? as i32) << *self.shifts.get(s)?),
        }
    }

    /// Number of blocks.
    pub fn blocks(&self) -> usize {
        self.constants.len() / block_lens(self.columns as usize).0
    }

    /// Block `b`'s constants, coefficients and shifts (see the layout above).
    pub fn block(&self, b: usize) -> (&[i16], &[i8], &[u8]) {
        let (nc, nq, ns) = block_lens(self.columns as usize);
        (
            &self.constants[b * nc..(b + 1) * nc],
            &self.coefficients[b * nq..(b + 1) * nq],
            &self.shifts[b * ns..(b + 1) * ns],
        )
    }

    /// Bytes of the values, shifts and scales in memory.
    pub fn bytes(&self) -> usize {
        self.constants.len() * size_of::<i16>()
            + self.coefficients.len()
            + self.shifts.len()
            + self.scales.len() * size_of::<f32>()
    }

    /// True if the arrays hold whole blocks for `lit` vertices of `columns`-column maps,
    /// every shift is at most 8 and the scales are finite and ≥ 0.
    pub fn is_consistent(&self, lit: usize, columns: usize) -> bool {
        let blocks = lit.div_ceil(MAP_BLOCK);
        let (nc, nq, ns) = block_lens(columns);
        self.columns as usize == columns
            && self.scales.len() == TRANSFER_LEN * columns
            && self.scales.iter().all(|s| s.is_finite() && *s >= 0.0)
            && self.constants.len() == blocks * nc
            && self.coefficients.len() == blocks * nq
            && self.shifts.len() == blocks * ns
            // A max rather than `all`: it vectorises, and this runs on every shading.
            && self.shifts.iter().fold(0, |m, &h| m.max(h)) <= MAX_SHIFT
    }
}

/// MoMo-PRT (eq 4.3–4.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrtModel {
    /// SH bands (3: 9 coefficients).
    pub bands: u32,
    /// Vertices of the reference mesh the maps belong to.
    pub vertex_count: u32,
    /// Number of leading shape coefficients the maps take.
    pub shape_components: u32,
    /// Number of leading expression coefficients the maps take after the shape ones
    /// (0: the maps know the neutral face only).
    pub expression_components: u32,
    /// Coefficients (indices into `[α, β]`, ascending) whose squares the maps also take,
    /// after the linear columns: the transfer's curvature, which linear maps fold into
    /// their constant. Empty: linear maps. The builder keeps the squares that bend the
    /// transfer most (phantom, k = 10: four of them carry most of the curvature).
    pub squared: Vec<u32>,
    /// Rays per vertex of the bake.
    pub rays_per_vertex: u32,
    /// Number of ray-traced training shapes.
    pub training_shapes: u32,
    /// Half edge of the training hypercube, in standard deviations (thesis: 2).
    pub extent_sigma: f32,
    /// Seed of the bake.
    pub seed: u64,
    /// Vertices (ascending) no ray of any training bake left: enclosed surfaces such as
    /// the ICT mouth socket, teeth and the backs of the eyeballs. Their transfer is 0 and
    /// they have no map, so shading a shape does not read memory for them.
    pub dark: Vec<u32>,
    /// Per vertex not in `dark`, in vertex order, a `9 × map_columns()` map `W_i`: the
    /// transfer vector is `W_i · [1, α_1, …, α_k, β_1, …, β_m]` (linear), or
    /// `W_i · [1, α, β, θ_{s_1}², …]` with `s = squared` and `θ = [α, β]`, shape α and
    /// expression β in standard deviations; quantised ([`QuantisedMaps`]).
    pub maps: QuantisedMaps,
}

impl PrtModel {
    /// Coefficients the maps take (shape, then expression).
    pub fn coefficients(&self) -> usize {
        self.shape_components as usize + self.expression_components as usize
    }

    /// Columns of one map: the constant, the coefficients and the squared ones.
    pub fn map_columns(&self) -> usize {
        1 + self.coefficients() + self.squared.len()
    }

    /// The map input `x = [1, α, β, θ_{s_1}², …]` (`θ = [α, β]`, `s = squared`) for shape
    /// coefficients α and expression coefficients β: missing trailing coefficients of either
    /// count as 0, extra ones are ignored, and so are squares of coefficients the maps do not
    /// take (an inconsistent section; see [`Self::is_consistent`]).
    pub fn map_inputs(&self, shape: &[f32], expression: &[f32]) -> Vec<f32> {
        let (ks, m) = (self.shape_components as usize, self.coefficients());
        let mut x = vec![0.0f32; self.map_columns()];
        x[0] = 1.0;
        for (a, &c) in x[1..1 + ks].iter_mut().zip(shape) {
            *a = c;
        }
        for (a, &c) in x[1 + ks..1 + m].iter_mut().zip(expression) {
            *a = c;
        }
        for (i, &c) in self.squared.iter().enumerate() {
            let c = c as usize;
            let value = if c < m { x[1 + c] } else { 0.0 };
            x[1 + m + i] = value * value;
        }
        x
    }

    /// Values per vertex (and scales in all).
    pub fn map_len(&self) -> usize {
        TRANSFER_LEN * self.map_columns()
    }

    /// Bytes of the maps in memory.
    pub fn map_bytes(&self) -> usize {
        self.maps.bytes()
    }

    /// Vertices not in `dark` (the ones with maps).
    pub fn lit_count(&self) -> usize {
        self.vertex_count as usize - self.dark.len().min(self.vertex_count as usize)
    }

    /// The maps as f32 (`u · s`), one row-major `9 × map_columns()` map per lit vertex
    /// after the other (the input layout of [`quantise_maps`]).
    pub fn dequantised_maps(&self) -> Vec<f32> {
        let (len, cols) = (self.map_len(), self.map_columns());
        let mut out = vec![0.0f32; self.lit_count() * len];
        for (i, w) in out.chunks_exact_mut(len).enumerate() {
            for (n, (v, s)) in w.iter_mut().zip(&self.maps.scales).enumerate() {
                if let Some(u) = self.maps.integer(i, n / cols, n % cols) {
                    *v = u as f32 * s;
                }
            }
        }
        out
    }

    /// True if the maps (whole blocks) and scales have the sizes the header promises, the scales are
    /// finite and ≥ 0, `dark` lists distinct vertices in ascending order and `squared`
    /// distinct coefficients in ascending order.
    pub fn is_consistent(&self) -> bool {
        let ascending = self.dark.windows(2).all(|w| w[0] < w[1]);
        let in_range = self.dark.last().is_none_or(|&v| v < self.vertex_count);
        let squares_ascending = self.squared.windows(2).all(|w| w[0] < w[1]);
        let squares_in_range = self.squared.last().is_none_or(|&c| (c as usize) < self.coefficients());
        self.bands == 3
            && ascending
            && in_range
            && squares_ascending
            && squares_in_range
            && self.maps.is_consistent(self.lit_count(), self.map_columns())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_error_is_within_half_a_step_of_each_column_and_block() {
        // 203 maps of 9 × 4 (the last block padded; three coefficient columns, so the
        // second pair is half padding) from a seeded LCG: the constant, a slope three
        // orders of magnitude smaller that is tiny in the first block and large in the
        // others, a curvature and an all-zero column.
        let columns = 4;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let magnitude = [1.0f32, 3e-3, 1e-4, 0.0];
        let maps: Vec<f32> = (0..203 * 9 * columns)
            .map(|i| {
                let (vertex, m) = (i / 36, i % columns);
                let first_block = if m == 1 && vertex < 8 { 1e-3 } else { 1.0 };
                next() * magnitude[m] * first_block * (1 + i / 36 % 9) as f32
            })
            .collect();
        let q = quantise_maps(&maps, columns).unwrap();
        assert_eq!(
            (q.constants.len(), q.coefficients.len(), q.shifts.len(), q.scales.len()),
            (26 * 72, 26 * 288, 26 * 4, 36)
        );
        let prt = PrtModel {
            bands: 3,
            vertex_count: 203,
            shape_components: 3,
            expression_components: 0,
            squared: Vec::new(),
            rays_per_vertex: 1,
            training_shapes: 3,
            extent_sigma: 1.0,
            seed: 0,
            dark: Vec::new(),
            maps: q.clone(),
        };
        assert!(prt.is_consistent());
        assert_eq!(prt.map_bytes(), 26 * 72 * 2 + 26 * 288 + 26 * 4 + 36 * 4);
        // Vertex 202 is lane 2 of block 25, whose lanes 3 to 7 are padding; column 3 is
        // the first of block 25's second pair, whose other half is padding.
        assert_eq!(q.index(202, 4, 0), MapIndex::Constant((25 * 9 + 4) * 8 + 2));
        assert_eq!(q.index(202, 4, 3), MapIndex::Coefficient(((25 * 2 + 1) * 9 + 4) * 16 + 2 * 2, 25 * 4 + 2));
        for n in 0..36 {
            let (j, m) = (n / columns, n % columns);
            let at = |l: usize| q.integer(200 + l, j, m).unwrap();
            assert!((at(2) as f32 * q.scales[n] - maps[202 * 36 + n]).abs() <= q.scales[n] * 256.0);
            assert!((3..MAP_BLOCK).all(|l| at(l) == 0));
        }
        // Every stored value is a map value or padding: the indices cover each value once.
        let (mut constants, mut coefficients) = (vec![0u8; q.constants.len()], vec![0u8; q.coefficients.len()]);
        for i in 0..208 {
            for n in 0..36 {
                match q.index(i, n / columns, n % columns) {
                    MapIndex::Constant(k) => constants[k] += 1,
                    MapIndex::Coefficient(k, _) => coefficients[k] += 1,
                }
            }
        }
        assert!(constants.iter().all(|&c| c == 1));
        assert_eq!(coefficients.iter().filter(|&&c| c == 1).count(), 208 * 27);
        assert!(coefficients.iter().all(|&c| c <= 1));
        // Per value: at most half a step, the constant's step its column scale, a
        // coefficient's its block's 2^h times that. The small first block of the slope
        // keeps its own precision (shift 0), the others need larger shifts.
        let back = prt.dequantised_maps();
        assert_eq!(back.len(), maps.len());
        for (k, (a, b)) in maps.iter().zip(&back).enumerate() {
            let (i, n) = (k / 36, k % 36);
            let step = match q.index(i, n / columns, n % columns) {
                MapIndex::Constant(_) => q.scales[n],
                MapIndex::Coefficient(_, s) => q.scales[n] * (1u32 << q.shifts[s]) as f32,
            };
            assert!((a - b).abs() <= 0.501 * step + 1e-12, "vertex {i}, value {n}: {a} vs {b} (step {step})");
        }
        assert_eq!(q.shifts[0], 0, "the first block's small slope");
        assert!(q.shifts[4..].chunks(4).all(|s| s[0] >= 6), "{:?}", &q.shifts[4..12]);
        let slope_error = |v: std::ops::Range<usize>| {
            v.flat_map(|i| (0..9).map(move |j| i * 36 + j * 4 + 1))
                .fold(0.0f32, |e, k| e.max((maps[k] - back[k]).abs()))
        };
        assert!(slope_error(0..8) < slope_error(8..16) * 1e-2, "{} vs {}", slope_error(0..8), slope_error(8..16));
        // Scales: the constant's largest value is 32767 steps, a coefficient's 32512.
        for n in 0..36 {
            let largest = maps.iter().skip(n).step_by(36).fold(0.0f32, |m, v| m.max(v.abs()));
            let top = if n % columns == 0 { QUANT_MAX } else { COEFFICIENT_MAX };
            assert!((q.scales[n] * top - largest).abs() <= largest * 1e-6, "column {n}");
        }
        let mut bad = prt.clone();
        bad.maps.scales.pop();
        assert!(!bad.is_consistent());
        let mut bad = prt.clone();
        bad.maps.shifts[3] = 9;
        assert!(!bad.is_consistent());
        let mut bad = prt.clone();
        bad.maps.coefficients.pop();
        assert!(!bad.is_consistent());
        // A square of a coefficient the maps do not take, or squares out of order.
        let squared = |s: Vec<u32>| PrtModel { squared: s, shape_components: 2, ..prt.clone() };
        assert!(squared(vec![1]).is_consistent());
        assert!(!squared(vec![2]).is_consistent());
        let squared = |s: Vec<u32>| PrtModel { squared: s, shape_components: 1, ..prt.clone() };
        assert!(!squared(vec![0, 0]).is_consistent());
        // Inputs: [1, α, β, squares]; missing coefficients 0, extra ones ignored, a square of a
        // coefficient the maps do not take 0 rather than a panic.
        let inputs = PrtModel { shape_components: 2, expression_components: 1, squared: vec![0, 2], ..prt.clone() };
        assert_eq!(inputs.map_inputs(&[3.0, -2.0, 9.0], &[0.5]), vec![1.0, 3.0, -2.0, 0.5, 9.0, 0.25]);
        assert_eq!(inputs.map_inputs(&[3.0], &[]), vec![1.0, 3.0, 0.0, 0.0, 9.0, 0.0]);
        let outside = PrtModel { squared: vec![7], ..inputs };
        assert_eq!(outside.map_inputs(&[3.0, -2.0], &[0.5]), vec![1.0, 3.0, -2.0, 0.5, 0.0]);
        assert!(quantise_maps(&maps[1..], columns).is_err());
        assert!(quantise_maps(&[f32::INFINITY; 36], columns).is_err());
    }
}
