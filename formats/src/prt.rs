//! The self-shadowing section of a model (MoMo-PRT, thesis ch. 4): per vertex, a
//! linear map from shape (and expression) coefficients to the vertex's Lambertian SH
//! transfer vector.
//!
//! The light is rotated into the model frame, so a Lambertian transfer is a 9-vector
//! per vertex (`t_j = ∫ V max(n·ω, 0) Y_j dω / π`, shading = `Σ_j t_j l_j`) rather than
//! a 9 × 9 matrix: ninefold smaller and exact for diffuse shadowing.

use serde::{Deserialize, Serialize};

/// Number of SH coefficients of a transfer vector (3 bands).
pub const TRANSFER_LEN: usize = 9;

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
    /// Rays per vertex of the bake.
    pub rays_per_vertex: u32,
    /// Number of ray-traced training shapes.
    pub training_shapes: u32,
    /// Half edge of the training hypercube, in standard deviations (thesis: 2).
    pub extent_sigma: f32,
    /// Seed of the bake.
    pub seed: u64,
    /// Per vertex, a `9 × (1 + shape_components + expression_components)` row-major map
    /// `W_i`: the transfer vector is `W_i · [1, α_1, …, α_k, β_1, …, β_m]`, shape α and
    /// expression β in standard deviations.
    pub maps: Vec<f32>,
}

impl PrtModel {
    /// Columns of one map: the constant, the shape and the expression coefficients.
    pub fn map_columns(&self) -> usize {
        1 + self.shape_components as usize + self.expression_components as usize
    }

    /// Floats per vertex.
    pub fn map_len(&self) -> usize {
        TRANSFER_LEN * self.map_columns()
    }

    /// True if the maps have the size the header promises.
    pub fn is_consistent(&self) -> bool {
        self.bands == 3 && self.maps.len() == self.vertex_count as usize * self.map_len()
    }
}
