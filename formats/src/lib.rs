//! Formats of faceage: the model file, the scan folder and the landmark files.
//!
//! - [`model`]: the in-memory model the builder writes and the runtime reads.
//! - [`container`]: the versioned, checksummed model file.
//! - [`image`]: the linear-RGB image type and the sRGB transfer functions.
//! - [`landmarks`]: readers of 68-point landmark files.
//! - [`manifest`]: the comma-separated photo lists of the builder and the runtime.
//! - [`prt`], [`details`]: the self-shadowing and detail sections of a model.
//! - [`summary`]: what a model file holds, for `faceage inspect`.
//! - [`truth`]: ground truth of the phantom population.
//! - [`scan`] (feature `scans`): readers of the scan folder.

pub mod container;
pub mod details;
pub mod image;
pub mod landmarks;
pub mod manifest;
pub mod model;
pub mod prt;
pub mod raw;
#[cfg(feature = "scans")]
pub mod scan;
pub mod summary;
pub mod truth;
