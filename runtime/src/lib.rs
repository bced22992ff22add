//! faceage runtime: load a model and age or rejuvenate the face in a portrait photo.

pub mod error;
pub mod fit;
pub mod model_space;
pub mod render;
pub mod shading;
pub mod warp;

pub use error::AgeError;
