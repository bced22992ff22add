//! (in progress) `faceage-build build`.
use crate::BuildError;

/// Options of `faceage-build build`.
#[derive(Debug, Clone, clap::Args)]
pub struct BuildArgs {
    /// The scan folder.
    pub scans: std::path::PathBuf,
}

pub fn run(_args: &BuildArgs) -> Result<(), BuildError> {
    Err(BuildError::Invalid("build not written yet".into()))
}
