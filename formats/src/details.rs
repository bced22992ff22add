//! The detail section of a model (thesis ch. 6–7, §8.2.1): what a Morphable Model
//! averages away — wrinkles, pigment spots — and the donors that carry real detail.

use serde::{Deserialize, Serialize};

/// Wrinkle propagation maps, the pigment-spot model and the donors.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetailModel {
    /// Donor scans (age, delit texture, wrinkle detection).
    pub donors: Vec<Donor>,
}

/// A scan kept as a source of real skin detail.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Donor {
    pub id: String,
    pub age: f32,
}
