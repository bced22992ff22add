//! The detail section of a model (thesis ch. 6–7, §8.2.1): what a Morphable Model
//! averages away — wrinkles, pigment spots — and the donors that carry real detail.

use serde::{Deserialize, Serialize};

use crate::model::LinearModel;

/// Wrinkle propagation maps, the pigment-spot model and the donors. Each part is
/// optional so that builders can add them independently.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetailModel {
    /// Donor scans (age, delit texture, wrinkle detection).
    pub donors: Vec<Donor>,
    /// The parametric pigment-spot model (ch. 7).
    pub spots: Option<SpotModel>,
}

/// A scan kept as a source of real skin detail.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Donor {
    pub id: String,
    pub age: f32,
}

/// The pigment-spot model (thesis §7.1–7.2): position density (PCA over per-scan
/// kernel densities), size histograms, colour given skin tone, count against age,
/// and a dictionary of exemplar spots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotModel {
    /// Kernel fall-off σ of eq 7.1 (cm).
    pub sigma_cm: f32,
    /// Side of the density grid over UV space ([0, 1]², row 0 at v = 0).
    pub grid_size: u32,
    /// Surface area of each grid cell on the reference head (cm², `grid_size²`).
    pub cell_area_cm2: Vec<f32>,
    /// PCA over per-scan densities. Each density is the expected number of spots
    /// per grid cell (eq 7.1 integrated over the cell), so it sums to the scan's count.
    pub density: LinearModel,
    pub size: SpotSizeModel,
    pub colour: SpotColourModel,
    pub count: SpotCountModel,
    pub exemplars: Vec<SpotExemplar>,
    /// Number of training scans.
    pub training_scans: u32,
}

/// Spot radius distribution: one normalised histogram per face, and a Gaussian over them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotSizeModel {
    /// Bin edges of the equivalent radius (cm), ascending; the last bin is open.
    pub bin_edges_cm: Vec<f32>,
    /// Mean histogram (fractions, sums to 1).
    pub mean: Vec<f32>,
    /// Covariance of the histograms, `bins × bins` row-major.
    pub covariance: Vec<f32>,
}

/// Spot colour given the local skin tone (linear RGB): `colour = A · tone + b + e`,
/// `e ~ N(0, residual_covariance)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotColourModel {
    /// Rows of A (3 × 3).
    pub a: [[f32; 3]; 3],
    pub b: [f32; 3],
    pub residual_covariance: [[f32; 3]; 3],
}

/// Expected spot count `slope · age + intercept` (at least 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotCountModel {
    pub slope: f32,
    pub intercept: f32,
    /// Standard deviation of the training counts about the line.
    pub residual_sd: f32,
    /// Age range of the training scans.
    pub age_min: f32,
    pub age_max: f32,
}

/// One spot of a training scan, for synthesis by example.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotExemplar {
    /// Barycentre in texture coordinates.
    pub uv: [f32; 2],
    /// Barycentre on the reference head (cm).
    pub position: [f32; 3],
    pub radius_cm: f32,
    /// Mean linear colour of the spot and median colour of the skin ring around it.
    pub colour: [f32; 3],
    pub tone: [f32; 3],
    /// Side of the square texture patch centred on the barycentre texel.
    pub patch_size: u32,
    /// `patch_size²` linear-RGB texels, row-major.
    pub patch: Vec<[f32; 3]>,
}
