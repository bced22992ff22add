//! faceage-build: turns a folder of registered face scans into a faceage model, and
//! generates the phantom population that serves as built-in default data.

pub mod align;
pub mod build;
pub mod commands;
pub mod contrast_trend;
pub mod donors;
pub mod error;
pub mod facial_hair;
pub mod figures;
pub mod fit_eval;
pub mod fixture_folder;
pub mod glasses;
pub mod ict;
pub mod pca;
pub mod phantom;
pub mod photos;
pub mod print_pattern;
pub mod prt;
pub mod ridge;
pub mod spots;
pub mod texel_trend;
pub mod wrinkles;

pub use error::BuildError;
