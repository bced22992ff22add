//! faceage-build: turns a folder of registered face scans into a faceage model, and
//! generates the phantom population that serves as built-in default data.

pub mod align;
pub mod build;
pub mod error;
pub mod pca;
pub mod phantom;
pub mod ridge;

pub use error::BuildError;
