//! Ground truth written by the phantom generator next to a scan folder
//! (`truth/truth.bin`), so that the builder can report how well it recovered it.

use serde::{Deserialize, Serialize};

/// What the phantom generator knows and a real scan folder does not.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhantomTruth {
    pub seed: u64,
    /// Vertex displacement per year of age, `3 × vertex_count`, in the reference frame.
    pub age_shape_per_year: Vec<f32>,
    pub texture_width: u32,
    pub texture_height: u32,
    /// Linear-RGB change per year of age, `texture_width × texture_height × 3`.
    pub age_texture_per_year: Vec<f32>,
    /// Wrinkle regions in the order they appear with age.
    pub wrinkles: Vec<WrinkleTruth>,
    /// Expected spot count = `spot_count_slope × age + spot_count_intercept`.
    pub spot_count_slope: f32,
    pub spot_count_intercept: f32,
    /// Spatial spot density in UV space (sums to 1), `spot_density_size²` row-major.
    pub spot_density_size: u32,
    pub spot_density: Vec<f32>,
    /// Standard deviation (years) of each subject's biological age offset, shape and colour.
    pub biological_age_sd: f32,
}

/// One wrinkle region's schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleTruth {
    /// e.g. "crows_feet", "forehead", "nasolabial", "cheeks".
    pub region: String,
    /// Age at which the wrinkles of this region start to show.
    pub onset_age: f32,
    /// Depth (linear albedo darkening) gained per year after onset.
    pub depth_per_year: f32,
}
