//! Readers and writers of the scan folder (contract: `data-specs/scan-folder.md`).
//!
//! A scan folder holds registered scans: every mesh has the vertices of the
//! reference topology in the same order and every texture uses its UV layout.
//! [`open_scan_folder`] reads and checks the small files (reference, manifest)
//! and that every listed file exists; meshes and textures are loaded one at a time
//! with [`load_mesh`], [`load_texture`] and [`load_mask`] so that a folder of
//! hundreds of scans never has to fit in memory at once.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::container::{load_truth, FormatError};
use crate::model::ReferenceMesh;
use crate::truth::PhantomTruth;

mod manifest;
mod mesh;
mod reference;
mod texture;

pub use manifest::{read_manifest, write_manifest, MANIFEST_COLUMNS};
pub use mesh::{load_mesh, write_ply_positions};
pub use reference::{read_reference, write_reference, REFERENCE_FORMAT};
pub use texture::{load_mask, load_texture, write_mask_png, write_texture_exr, write_texture_png};

/// File names inside a scan folder.
pub const REFERENCE_JSON: &str = "reference.json";
pub const REFERENCE_OBJ: &str = "reference.obj";
pub const MANIFEST_CSV: &str = "scans.csv";
pub const TRUTH_BIN: &str = "truth/truth.bin";

/// Highest age accepted in the manifest, in years.
pub const MAX_AGE: f32 = 120.0;

/// An opened and checked scan folder.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanFolder {
    pub root: PathBuf,
    pub reference: Reference,
    pub scans: Vec<ScanRecord>,
    /// Phantom ground truth (`truth/truth.bin`), when the folder was generated.
    pub truth: Option<PhantomTruth>,
}

/// The reference topology and its rest shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    pub mesh: ReferenceMesh,
    /// Rest positions of the reference vertices (from `reference.obj`), in `units`.
    pub positions: Vec<[f32; 3]>,
    /// Length unit of every position in the folder, e.g. "cm".
    pub units: String,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Sex {
    Female,
    Male,
}

/// One row of `scans.csv`. Paths are relative to the folder root, as written in
/// the manifest; [`ScanFolder::path_of`] resolves them.
#[derive(Clone, Debug, PartialEq)]
pub struct ScanRecord {
    pub id: String,
    pub age: f32,
    pub sex: Option<Sex>,
    pub mesh: PathBuf,
    pub texture: PathBuf,
    pub wrinkle_mask: Option<PathBuf>,
    pub spot_mask: Option<PathBuf>,
    /// Who the scan shows, when one person was scanned at several ages (`None`: a person of
    /// their own). The builder's λ search leaves out all scans of one subject at a time.
    pub subject: Option<String>,
}

impl ScanFolder {
    /// The path of a folder-relative `relative` path (e.g. a [`ScanRecord`] field).
    pub fn path_of(&self, relative: &Path) -> PathBuf {
        self.root.join(relative)
    }
}

/// Opens the scan folder at `root`: reads `reference.json` + `reference.obj` and
/// `scans.csv`, checks them (ids unique, ages in [0, 120], sex F/M/empty, 68
/// landmarks and region vertices in range, every listed file exists) and loads
/// `truth/truth.bin` when present. Meshes and textures are not decoded here.
pub fn open_scan_folder(root: &Path) -> Result<ScanFolder, FormatError> {
    if !root.is_dir() {
        return Err(scan_err(root, "scan folder does not exist or is not a directory"));
    }
    let reference = read_reference(root)?;
    let scans = read_manifest(root)?;
    let truth_path = root.join(TRUTH_BIN);
    let truth = if truth_path.exists() { Some(load_truth(&truth_path)?) } else { None };
    Ok(ScanFolder { root: root.to_path_buf(), reference, scans, truth })
}

/// A [`FormatError::Scan`] about `path`.
pub(crate) fn scan_err(path: &Path, problem: impl Into<String>) -> FormatError {
    FormatError::Scan { path: path.to_path_buf(), problem: problem.into() }
}

/// Lower-case extension of `path` ("" when it has none).
pub(crate) fn extension(path: &Path) -> String {
    path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase()
}

/// Reads a whole file, naming it on failure.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>, FormatError> {
    std::fs::read(path).map_err(|e| FormatError::io(path, e))
}

/// Creates the parent directory of `path` if needed (writers create `meshes/` etc.).
pub(crate) fn create_parent(path: &Path) -> Result<(), FormatError> {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => std::fs::create_dir_all(p).map_err(|e| FormatError::io(p, e)),
        _ => Ok(()),
    }
}
