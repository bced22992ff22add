//! The in-memory model: everything the runtime needs to age a face.
//!
//! Each top-level field is stored as one section of the model file (see
//! [`crate::container`]). Optional sections are `None` when the builder did not
//! produce them; later builders add new sections (PRT, wrinkles, spots, donors)
//! without changing the ones here.
//!
//! Conventions (shared by builder and runtime):
//! - Lengths are in the model's unit ([`ModelMeta::units`], "cm" for the phantom and ICT).
//! - Model space: x to the subject's left, y up, z out of the face towards the viewer.
//! - Colour is linear RGB in [0, 1].
//! - A linear model instance is `mean + Σ_i c_i · std_dev_i · component_i`, so the
//!   coefficients `c_i` are in units of standard deviations (eq 3.2: a_i d_i U_i).

use serde::{Deserialize, Serialize};

/// A complete faceage model.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Model {
    pub meta: ModelMeta,
    pub mesh: ReferenceMesh,
    /// Vertex positions, `dim = 3 × vertex_count`, laid out x0 y0 z0 x1 …
    pub shape: LinearModel,
    /// Expression deformations (mean is zero), same layout as `shape`.
    pub expression: Option<LinearModel>,
    /// UV texture in linear RGB.
    pub texture: Option<TextureModel>,
    /// Age directions in coefficient space.
    pub age: Option<AgeModel>,
    /// Self-shadowing (MoMo-PRT).
    pub prt: Option<crate::prt::PrtModel>,
    /// Wrinkle propagation, pigment spots, donors.
    pub details: Option<crate::details::DetailModel>,
    /// How the face's fine-detail contrast grows with age (photo models).
    pub detail_contrast: Option<crate::details::DetailContrast>,
}

/// Who made the model, from what, and in which unit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelMeta {
    /// e.g. "faceage-build 0.1.0".
    pub producer: String,
    /// Human-readable description of the source data (folder name, scan count).
    pub source: String,
    /// Length unit of every position in the model, e.g. "cm".
    pub units: String,
    /// Number of scans the statistics were built from.
    pub scan_count: u32,
    /// Seed of every random step of the build, if any.
    pub seed: Option<u64>,
}

/// The topology every face of the model shares.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReferenceMesh {
    pub vertex_count: u32,
    /// Triangles as vertex indices, counter-clockwise seen from outside.
    pub triangles: Vec<[u32; 3]>,
    /// Texture coordinates in [0, 1]², v = 0 at the top row of the texture image.
    pub uvs: Vec<[f32; 2]>,
    /// Per triangle, the indices into `uvs` of its three corners (same order as `triangles`).
    pub uv_triangles: Vec<[u32; 3]>,
    /// The 68 iBUG / Multi-PIE landmarks as vertex indices, in iBUG order.
    pub landmarks: Vec<u32>,
    /// Named vertex sets: at least "skin"; "eyes", "brows", "lips" where known.
    pub regions: Vec<Region>,
}

/// A named set of vertices.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Region {
    pub name: String,
    pub vertices: Vec<u32>,
}

/// The region of meshes that are drawn but let light through (the ICT import's eye
/// overlays): the PRT bake lets rays pass, and the runtime sees the skin behind them.
pub const TRANSPARENT_REGION: &str = "transparent";

impl ReferenceMesh {
    /// The vertices of the regions named `names` (none for names the mesh lacks).
    pub fn vertices_of(&self, names: &[&str]) -> Vec<u32> {
        self.regions
            .iter()
            .filter(|r| names.contains(&r.name.as_str()))
            .flat_map(|r| r.vertices.iter().copied())
            .collect()
    }

    /// The first of the regions named `preferred` (in that order) that the mesh has with
    /// any vertices.
    pub fn first_region(&self, preferred: &[&str]) -> Option<&Region> {
        preferred.iter().find_map(|name| self.regions.iter().find(|r| r.name == *name && !r.vertices.is_empty()))
    }

    /// The vertices of the [`TRANSPARENT_REGION`] (none if the mesh has no such region).
    pub fn transparent_vertices(&self) -> Vec<u32> {
        self.vertices_of(&[TRANSPARENT_REGION])
    }
}

/// A PCA model: mean, orthonormal components, standard deviations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LinearModel {
    /// Length of one instance vector.
    pub dim: u32,
    #[serde(with = "crate::raw::f32s")]
    pub mean: Vec<f32>,
    /// `std_dev.len()` rows of length `dim`, row-major; rows are orthonormal.
    #[serde(with = "crate::raw::f32s")]
    pub components: Vec<f32>,
    /// Standard deviation of the data along each component.
    pub std_dev: Vec<f32>,
}

/// A PCA model of UV textures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TextureModel {
    pub width: u32,
    pub height: u32,
    /// `dim = width × height × 3`, row-major texels, linear RGB.
    pub linear: LinearModel,
    /// `width × height` bytes, 1 where the UV layout covers the texel.
    pub coverage: Vec<u8>,
}

/// Age directions ω found by ridge regression (eq 3.3–3.6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgeModel {
    pub shape: AgeDirection,
    pub texture: Option<AgeDirection>,
}

/// One ridge regression of age on model coefficients.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgeDirection {
    /// ω in coefficient space: predicted age = `omega · c + intercept`.
    pub omega: Vec<f32>,
    pub intercept: f32,
    /// The regularisation chosen by leave-one-out mean absolute error.
    pub lambda: f64,
    /// Leave-one-out mean absolute error at `lambda`, in years.
    pub loo_mae: f64,
    /// The swept (λ, leave-one-out MAE) pairs.
    pub loo_curve: Vec<(f64, f64)>,
}
