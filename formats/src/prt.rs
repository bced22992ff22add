//! The self-shadowing section of a model (MoMo-PRT, thesis ch. 4): per vertex, a
//! linear (optionally diagonal-quadratic) map from shape (and expression) coefficients
//! to the vertex's Lambertian SH transfer vector.
//!
//! The light is rotated into the model frame, so a Lambertian transfer is a 9-vector
//! per vertex (`t_j = ∫ V max(n·ω, 0) Y_j dω / π`, shading = `Σ_j t_j l_j`) rather than
//! a 9 × 9 matrix: ninefold smaller and exact for diffuse shadowing.
//!
//! The maps are stored as i16 with one f32 scale per (transfer row, map column), shared
//! by all vertices (`W_ijm ≈ q_ijm · s_jm`, `s_jm = max_i |W_ijm| / 32767`): half the
//! bytes of f32, and shading a shape reads every map once, so its speed is bound by memory
//! (ICT import, k = 6, quadratic: 7.07 → 3.54 MB, which fits the two cores' 2 MB L2
//! caches when each reads half). Per column, because the columns differ by orders of
//! magnitude (the constant against the squares' curvature); the error is at most half a
//! step, `s_jm / 2` (ICT import: largest |W| 0.326, largest error 5.0e-6; eval-prt's
//! shading errors moved by ~1e-8 of white, see `builder/src/prt/momo.rs`).
//!
//! The maps of [`MAP_BLOCK`] consecutive lit vertices are interleaved: column pair by
//! column pair, row by row, the block's vertices side by side and each vertex's two
//! values of the pair next to each other (the last pair of an odd column count padded
//! with zeros). The runtime then evaluates a block as `9 × pairs` integer pair
//! multiply-adds (AVX2 `vpmaddwd`: 8 vertices × 2 columns per instruction), reading memory
//! in order, with no sums across a vector (format 8; format 7 stored single columns and
//! needed a conversion and a float multiply-add per value).

use serde::{Deserialize, Serialize};

/// Number of SH coefficients of a transfer vector (3 bands).
pub const TRANSFER_LEN: usize = 9;

/// Largest magnitude of a quantised map value.
pub const QUANT_MAX: f32 = i16::MAX as f32;

/// Lit vertices whose maps are interleaved in `maps` (one AVX2 vector of f32).
pub const MAP_BLOCK: usize = 8;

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
    /// The maps also take every coefficient's square (after the linear columns): the
    /// transfer's curvature, which linear maps fold into their constant.
    pub quadratic: bool,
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
    /// Per vertex not in `dark`, in vertex order, a `9 × map_columns()` row-major map
    /// `W_i`, quantised (`W_ijm = q_ijm · map_scales[j · map_columns() + m]`): the
    /// transfer vector is `W_i · [1, α_1, …, α_k, β_1, …, β_m]` (linear), or
    /// `W_i · [1, α, β, α_1², …, α_k², β_1², …, β_m²]` (quadratic), shape α and
    /// expression β in standard deviations. Stored in blocks of [`MAP_BLOCK`] lit vertices
    /// (the last padded with zero maps), in column pairs within a block: `q_ijm` of lit
    /// vertex `i = MAP_BLOCK · b + l` is
    /// `maps[((b · pairs + m / 2) · 9 + j) · 2 MAP_BLOCK + 2 l + m % 2]` with
    /// `pairs = ⌈map_columns() / 2⌉` ([`PrtModel::map_index`]).
    #[serde(with = "crate::raw::i16s")]
    pub maps: Vec<i16>,
    /// `9 × map_columns()` row-major scales of the quantised maps, shared by all vertices.
    pub map_scales: Vec<f32>,
}

/// Quantises f32 maps (`9 × columns` row-major per lit vertex, one after the other) to
/// i16 with one scale per (row, column) and interleaves them in blocks (the layout of
/// [`PrtModel::maps`]): `s = max |w| / 32767` over the vertices (0 for an all-zero
/// column), `q = round(w / s)`, so `|w − q s| ≤ s / 2`. Returns the values and the
/// `9 × columns` scales; an error names a length that is not whole maps or a value that
/// is not finite.
pub fn quantise_maps(maps: &[f32], columns: usize) -> Result<(Vec<i16>, Vec<f32>), String> {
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
    scales.iter_mut().for_each(|s| *s /= QUANT_MAX);
    let inverse: Vec<f32> = scales.iter().map(|&s| if s > 0.0 { 1.0 / s } else { 0.0 }).collect();
    let lit = maps.len() / len;
    let mut values = vec![0i16; lit.div_ceil(MAP_BLOCK) * MAP_BLOCK * TRANSFER_LEN * stored_columns(columns)];
    for (i, w) in maps.chunks_exact(len).enumerate() {
        for (n, (v, r)) in w.iter().zip(&inverse).enumerate() {
            values[block_index(columns, i, n)] = (v * r).round().clamp(-QUANT_MAX, QUANT_MAX) as i16;
        }
    }
    Ok((values, scales))
}

/// Columns of a map as stored: the columns rounded up to whole pairs.
fn stored_columns(columns: usize) -> usize {
    columns.div_ceil(2) * 2
}

/// Index in [`PrtModel::maps`] of value `n = j · columns + m` of lit vertex `i`'s map.
fn block_index(columns: usize, i: usize, n: usize) -> usize {
    let (j, m) = (n / columns, n % columns);
    let pairs = columns.div_ceil(2);
    ((i / MAP_BLOCK * pairs + m / 2) * TRANSFER_LEN + j) * 2 * MAP_BLOCK + i % MAP_BLOCK * 2 + m % 2
}

impl PrtModel {
    /// Coefficients the maps take (shape, then expression).
    pub fn coefficients(&self) -> usize {
        self.shape_components as usize + self.expression_components as usize
    }

    /// Columns of one map: the constant, the coefficients and, if quadratic, their
    /// squares.
    pub fn map_columns(&self) -> usize {
        1 + self.coefficients() * if self.quadratic { 2 } else { 1 }
    }

    /// Values per vertex (and scales in all).
    pub fn map_len(&self) -> usize {
        TRANSFER_LEN * self.map_columns()
    }

    /// Values per vertex in `maps`: [`PrtModel::map_len`] with the columns rounded up to
    /// whole pairs.
    pub fn stored_map_len(&self) -> usize {
        TRANSFER_LEN * stored_columns(self.map_columns())
    }

    /// Bytes of the maps and their scales in memory.
    pub fn map_bytes(&self) -> usize {
        self.maps.len() * size_of::<i16>() + self.map_scales.len() * size_of::<f32>()
    }

    /// Vertices not in `dark` (the ones with maps).
    pub fn lit_count(&self) -> usize {
        self.vertex_count as usize - self.dark.len().min(self.vertex_count as usize)
    }

    /// The maps as f32 (`q · s`), one row-major `9 × map_columns()` map per lit vertex
    /// after the other (the input layout of [`quantise_maps`]).
    pub fn dequantised_maps(&self) -> Vec<f32> {
        let len = self.map_len();
        let mut out = vec![0.0f32; self.lit_count() * len];
        for (i, w) in out.chunks_exact_mut(len).enumerate() {
            for (n, (v, s)) in w.iter_mut().zip(&self.map_scales).enumerate() {
                if let Some(&q) = self.maps.get(self.map_index(i, n / self.map_columns(), n % self.map_columns())) {
                    *v = q as f32 * s;
                }
            }
        }
        out
    }

    /// Index in `maps` of `q_ijm` of lit vertex `i` (row j, column m).
    pub fn map_index(&self, i: usize, j: usize, m: usize) -> usize {
        block_index(self.map_columns(), i, j * self.map_columns() + m)
    }

    /// True if the maps (whole blocks) and scales have the sizes the header promises, the scales are
    /// finite and ≥ 0, and `dark` lists distinct vertices in ascending order.
    pub fn is_consistent(&self) -> bool {
        let ascending = self.dark.windows(2).all(|w| w[0] < w[1]);
        let in_range = self.dark.last().is_none_or(|&v| v < self.vertex_count);
        let blocks = self.lit_count().div_ceil(MAP_BLOCK);
        let scales =
            self.map_scales.len() == self.map_len() && self.map_scales.iter().all(|s| s.is_finite() && *s >= 0.0);
        self.bands == 3
            && ascending
            && in_range
            && scales
            && self.maps.len() == blocks * MAP_BLOCK * self.stored_map_len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantisation_error_is_within_half_a_step_of_each_column() {
        // 203 maps of 9 × 3 (the last block padded) whose columns differ by orders of magnitude (as constant,
        // slope and curvature do), from a seeded LCG; one column all zero.
        let columns = 3;
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
        };
        let magnitude = [1.0f32, 3e-3, 0.0];
        let maps: Vec<f32> =
            (0..203 * 9 * columns).map(|i| next() * magnitude[i % columns] * (1 + i / 27 % 9) as f32).collect();
        let (q, scales) = quantise_maps(&maps, columns).unwrap();
        // Three columns are stored as two pairs: 36 values per vertex.
        assert_eq!((q.len(), scales.len()), (208 * 36, 27));
        let prt = PrtModel {
            bands: 3,
            vertex_count: 203,
            shape_components: 1,
            expression_components: 0,
            quadratic: true,
            rays_per_vertex: 1,
            training_shapes: 3,
            extent_sigma: 1.0,
            seed: 0,
            dark: Vec::new(),
            maps: q,
            map_scales: scales.clone(),
        };
        assert!(prt.is_consistent());
        assert_eq!(prt.map_bytes(), 208 * 36 * 2 + 27 * 4);
        let back = prt.dequantised_maps();
        assert_eq!(back.len(), maps.len());
        // Vertex 202 is lane 2 of block 25, whose lanes 3 to 7 are padding; column 2 is
        // the first of block 25's second pair, whose other half is padding.
        for n in 0..27 {
            let (j, m) = (n / 3, n % 3);
            assert_eq!(prt.map_index(202, j, m), ((25 * 2 + m / 2) * 9 + j) * 2 * MAP_BLOCK + 2 * 2 + m % 2);
            let at = |l: usize| prt.maps[prt.map_index(200 + l, j, m)];
            assert!((at(2) as f32 * scales[n] - maps[202 * 27 + n]).abs() <= scales[n]);
            assert!((3..MAP_BLOCK).all(|l| at(l) == 0));
            assert_eq!(prt.maps[prt.map_index(202, j, 2) + 1], 0);
        }
        // Every stored value is a map value or padding: the indices cover each value once.
        let mut seen = vec![0u8; prt.maps.len()];
        for i in 0..208 {
            for n in 0..27 {
                seen[block_index(3, i, n)] += 1;
            }
        }
        assert_eq!(seen.iter().filter(|&&c| c == 1).count(), 208 * 27);
        assert!(seen.iter().all(|&c| c <= 1));
        // Per (row, column): the error is at most half a step of that column's own scale,
        // which is 1/65534 of the column's largest value (a scale shared by all columns
        // would leave the small column almost nothing).
        let mut worst = [0.0f32; 27];
        for (i, (a, b)) in maps.iter().zip(&back).enumerate() {
            worst[i % 27] = worst[i % 27].max((a - b).abs());
        }
        for (c, (&e, &s)) in worst.iter().zip(&scales).enumerate() {
            let largest = maps.iter().skip(c).step_by(27).fold(0.0f32, |m, v| m.max(v.abs()));
            assert!((s * QUANT_MAX - largest).abs() <= largest * 1e-6, "column {c}: scale {s} vs max {largest}");
            assert!(e <= 0.51 * s, "column {c}: error {e} above half a step {s}");
            if largest > 0.0 {
                assert!(e > 0.0 && e < largest * 1e-4, "column {c}: error {e} of {largest}");
            } else {
                assert_eq!((s, e), (0.0, 0.0));
            }
        }
        let mut bad = prt.clone();
        bad.map_scales.pop();
        assert!(!bad.is_consistent());
        bad.map_scales = vec![f32::NAN; 27];
        assert!(!bad.is_consistent());
        assert!(quantise_maps(&maps[1..], columns).is_err());
        assert!(quantise_maps(&[f32::INFINITY; 27], columns).is_err());
    }
}
