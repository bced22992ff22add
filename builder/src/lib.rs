//! faceage-build: turns a folder of registered face scans into a faceage model, and
//! generates the phantom population that serves as built-in default data.

pub mod error;
pub mod phantom;
pub mod build;

pub use error::BuildError;
