//! (in progress) Writes the phantom scan folder.
use crate::BuildError;

/// Options of `faceage-build phantom`.
#[derive(Debug, Clone, clap::Args)]
pub struct PhantomArgs {
    /// Number of subjects in the scan folder.
    #[arg(long, default_value_t = 150)]
    pub count: usize,
}

pub fn run(_args: &PhantomArgs) -> Result<(), BuildError> {
    Err(BuildError::Invalid("phantom generator not written yet".into()))
}
