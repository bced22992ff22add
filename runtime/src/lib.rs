//! faceage runtime: load a model and age or rejuvenate the face in a portrait photo
//! (thesis ch. 3: fit, move along the age direction, warp, shade, colour).
//!
//! The public API is small: [`load_model`], [`read_photo`], [`Ager`] (fit once, then
//! [`Ager::age_to`] any number of ages), [`write_png`] and [`contact_sheet`]. The
//! modules below are public for programs that want a single stage (the renderer, the
//! warp-field solver, the landmark fit).

pub mod ageing;
pub mod error;
pub mod fit;
pub mod model_space;
pub mod output;
pub mod render;
pub mod shading;
pub mod warp;

pub use ageing::{AgeOptions, AgeStats, AgedPhoto, Ager, AGE_RANGE};
pub use error::AgeError;
pub use faceage_formats::container::load_model;
pub use faceage_formats::image::LinearImage;
pub use faceage_formats::landmarks::read_pts;
pub use faceage_formats::model::Model;
pub use output::{contact_sheet, read_photo, write_png};
