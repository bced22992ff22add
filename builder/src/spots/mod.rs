//! The pigment-spot model (thesis ch. 7, §8.2.1): segmentation from spot masks, surface
//! densities and their PCA, size/colour/count models, exemplars, and the evaluation by
//! specificity and generalisation under the point-pattern distance of §7.3.2.

pub mod blobs;
pub mod density;
pub mod detect;
pub mod distance;
pub mod eval;
pub mod model;

pub use eval::{eval_spots, eval_spots_with, ModelScores, SpotEvalReport, SpotTruthReport};
pub use model::{build_spot_model, extract_scan_spots, fit_spot_model, ScanSpots, SpotOptions};
