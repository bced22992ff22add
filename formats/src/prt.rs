//! The self-shadowing section of a model (MoMo-PRT, thesis ch. 4): per vertex, a
//! linear map from shape coefficients to the vertex's Lambertian SH transfer.

use serde::{Deserialize, Serialize};

/// MoMo-PRT (eq 4.3–4.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PrtModel {
    /// SH bands (3: 9 coefficients).
    pub bands: u32,
    /// Number of leading shape coefficients the maps take.
    pub shape_components: u32,
    /// Rays per vertex of the bake.
    pub rays_per_vertex: u32,
    /// Number of ray-traced training shapes.
    pub training_shapes: u32,
    /// Per vertex, a `9 × (shape_components + 1)` row-major map `W_i`: the transfer
    /// vector is `W_i · [1, θ_1, …, θ_k]` (light rotated into the model frame).
    pub maps: Vec<f32>,
}
