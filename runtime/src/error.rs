//! The runtime's error type: each message says what is wrong and with which file.

use std::path::PathBuf;

/// Everything that can stop ageing a photo.
#[derive(Debug, thiserror::Error)]
pub enum AgeError {
    #[error(transparent)]
    Format(#[from] faceage_formats::container::FormatError),
    #[error("{}: cannot read the photo: {message}", path.display())]
    Photo { path: PathBuf, message: String },
    #[error("{}: cannot write: {message}", path.display())]
    Output { path: PathBuf, message: String },
    #[error("target age {age} is outside 0–120 years")]
    AgeOutOfRange { age: f32 },
    #[error("the model has no {what}; rebuild it with a builder that produces it")]
    ModelLacks { what: &'static str },
    #[error("fit failed: {0}")]
    Fit(String),
    #[error(transparent)]
    Warp(#[from] crate::warp::WarpError),
    #[error("invalid input: {0}")]
    Invalid(String),
}
