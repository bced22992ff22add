//! The detail section of a model (thesis ch. 6–7, §8.2.1): what a Morphable Model
//! averages away — wrinkles, pigment spots — and the donors that carry real detail.

use serde::{Deserialize, Serialize};

use crate::image::LinearImage;
use crate::model::LinearModel;

/// Wrinkle propagation maps, the pigment-spot model and the donors. Each part is
/// optional so that builders can add them independently.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetailModel {
    /// Donor scans (age, delit texture, wrinkle detection).
    pub donors: Vec<Donor>,
    /// The parametric pigment-spot model (ch. 7).
    pub spots: Option<SpotModel>,
    /// The wrinkle detector and propagation maps (ch. 6).
    pub wrinkles: Option<WrinkleModel>,
}

/// How the contrast of a face's fine detail grows with age, measured on photos
/// (`faceage-build photos`; scan models have none): per luminance band of the face's skin
/// (cheeks, nose, chin, round the eyes, in the 68 landmarks' outline without eyes, brows
/// and mouth), the change per year of `ln(band energy / mean luminance²)` within subjects,
/// the same band's energy in the photo's surround (hair, background) held fixed so that a
/// sharper or blurrier print does not count. The runtime raises an aged face's bands to
/// the input's energy plus this trend where its other stages left them lower.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DetailContrast {
    /// σ of the finest band's Gaussian low-pass as a share of the distance between the eye
    /// centres; band `l` is the image low-passed at σ_{l−1} less at σ_l = σ_0 · 2^l (band 0:
    /// the image less its σ_0 low-pass).
    pub finest_sigma_share: f32,
    /// Per band, fine to coarse: the trend, per year.
    pub log_energy_per_year: Vec<f32>,
    /// Per band: the trend's standard error, per year.
    pub standard_error_per_year: Vec<f32>,
    /// Per band: the same trend in the photos' surround, per year (near zero when the
    /// trend is the face's and not the photographs').
    pub surround_per_year: Vec<f32>,
    /// Photos and subjects (with at least two photos) it was measured on.
    pub photos: u32,
    pub subjects: u32,
}

/// A scan kept as a source of real skin detail (thesis §5.1, §6.2.2): its texture's
/// fine pyramid levels are blended into a receiver, and its wrinkle detection says
/// where wrinkles may grow.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Donor {
    pub id: String,
    pub age: f32,
    /// Shape PCA coefficients in σ units, for choosing the donor nearest in model space.
    pub shape_coefficients: Vec<f32>,
    /// Texture PCA coefficients in σ units; empty without a texture model.
    pub texture_coefficients: Vec<f32>,
    /// The scan's UV texture, linear RGB, at the model's texture size.
    pub texture: LinearImage,
    /// Per texel of `texture`, how much of it is the donor's own skin, in [0, 1]: a photo
    /// donor sees part of its face, and the rest of `texture` is a smooth fill that carries
    /// no detail (transferring it would smooth the receiver). Empty: every texel is the
    /// donor's own (scan donors).
    #[serde(with = "crate::raw::f32s")]
    pub confidence: Vec<f32>,
    /// Wrinkle detection d(x) in [0, 1], one value per texel of `texture` (the detector's
    /// soft blending mask, or the scan's label mask when the model has no detector);
    /// empty when neither exists.
    #[serde(with = "crate::raw::f32s")]
    pub wrinkles: Vec<f32>,
    /// Where `wrinkles` came from: "detector", "labels" or "none".
    pub wrinkle_source: String,
}

/// The pigment-spot model (thesis §7.1–7.2): position density (PCA over per-scan
/// kernel densities), size histograms, colour given skin tone, count against age,
/// and a dictionary of exemplar spots.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotModel {
    /// Kernel fall-off σ of eq 7.1 (cm).
    pub sigma_cm: f32,
    /// Side of the density grid over UV space ([0, 1]², row 0 at v = 0).
    pub grid_size: u32,
    /// Surface area of each grid cell on the reference head (cm², `grid_size²`).
    pub cell_area_cm2: Vec<f32>,
    /// PCA over per-scan densities: eq 7.1 integrated over each grid cell, scaled to
    /// sum to the training mean count (the count itself is the count model's).
    pub density: LinearModel,
    pub size: SpotSizeModel,
    pub colour: SpotColourModel,
    pub count: SpotCountModel,
    pub exemplars: Vec<SpotExemplar>,
    /// Number of training scans.
    pub training_scans: u32,
    /// The texture-only spot detector (thresholds chosen on the training masks).
    pub detector: SpotDetector,
}

/// A texel is a spot when its log brightness is `darkness` below the local median and
/// the σ²-normalised smaller Hessian eigenvalue of the smoothed log brightness
/// (σ = `sigma_texels`) exceeds `blob`. The windows are in texels of the texture size
/// the detector was trained at (`support` has that size); they come from lengths in cm,
/// so a finer texture gets proportionally wider windows.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotDetector {
    pub sigma_texels: f32,
    /// Half side of the local-median window (texels).
    pub median_half: u32,
    /// Half side of the window whose darkest texel is a texel's peak (texels); also the
    /// removal's dilation of a detection.
    pub peak_half: u32,
    pub darkness: f32,
    pub blob: f32,
    /// ... and its darkness is at least this fraction of the darkest within `peak_half`.
    pub relative: f32,
    /// ... and `ln R − ln B` above its local median is at least this times the darkness
    /// (pigment is brown; wrinkles and shadows are grey). Darkness, blob and colour are
    /// tested at the darkest texel within `peak_half`, the relative darkness at the texel.
    pub chroma: f32,
    /// Pooled pixel F1 on the training scans the thresholds were chosen on.
    pub training_f1: f32,
    /// Texels searched (texture-sized, 1 = within a few texels of some training scan's spot):
    /// eyes, brows and lips are dark blobs too but never carry spots.
    pub support: Vec<u8>,
}

/// Spot radius distribution: one normalised histogram per face, and a Gaussian over them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotSizeModel {
    /// Bin edges of the equivalent radius (cm), ascending; the last bin is open.
    pub bin_edges_cm: Vec<f32>,
    /// Mean histogram (fractions, sums to 1).
    pub mean: Vec<f32>,
    /// Covariance of the histograms, `bins × bins` row-major.
    pub covariance: Vec<f32>,
}

/// Spot colour given the local skin tone (linear RGB): `colour = A · tone + b + e`,
/// `e ~ N(0, residual_covariance)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotColourModel {
    /// Rows of A (3 × 3).
    pub a: [[f32; 3]; 3],
    pub b: [f32; 3],
    pub residual_covariance: [[f32; 3]; 3],
}

/// Expected spot count `slope · age + intercept` (at least 0), fitted to counts that
/// split merged segments by their area.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotCountModel {
    pub slope: f32,
    pub intercept: f32,
    /// Standard deviation of the training counts about the line.
    pub residual_sd: f32,
    /// Age range of the training scans.
    pub age_min: f32,
    pub age_max: f32,
    /// Distribution of the texel area of one spot's segment (index = texels), from the
    /// isolated segments of the training scans; counts merged segments.
    pub single_area_pmf: Vec<f32>,
}

/// One spot of a training scan, for synthesis by example.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpotExemplar {
    /// Barycentre in texture coordinates.
    pub uv: [f32; 2],
    /// Barycentre on the reference head (cm).
    pub position: [f32; 3],
    pub radius_cm: f32,
    /// Mean linear colour of the spot and median colour of the skin ring around it.
    pub colour: [f32; 3],
    pub tone: [f32; 3],
    /// Side of the square texture patch centred on the barycentre texel.
    pub patch_size: u32,
    /// `patch_size²` linear-RGB texels, row-major.
    pub patch: Vec<[f32; 3]>,
}

/// The wrinkle model (thesis §6.1–6.2): a per-texel random-forest detector and the
/// propagation maps of eq 6.1–6.4 computed from the detections of all scans.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleModel {
    pub detector: WrinkleDetector,
    pub propagation: WrinklePropagation,
    /// Number of scans the detector was trained on and the maps were averaged over.
    pub training_scans: u32,
}

/// Random forest over a filter bank of the log-luminance of a UV texture.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleDetector {
    /// Texture size the detector was trained at (features are in texels).
    pub width: u32,
    pub height: u32,
    /// Gaussian scales of the filter bank (texels).
    pub scales: Vec<f32>,
    /// Scale of the background the local-contrast features are taken against (texels).
    pub background_scale: f32,
    /// Feature names in the order the trees index them.
    pub features: Vec<String>,
    pub trees: Vec<WrinkleTree>,
    /// Probability at or above which a texel is a wrinkle (best F1 on out-of-bag
    /// training pixels).
    pub threshold: f32,
    /// Segments smaller than this (texels, 8-connected) are dropped.
    pub min_segment: u32,
    /// Width of the blending mask's smooth fall-off outside a segment (texels).
    pub falloff: f32,
    /// Out-of-bag pixel F1 at `threshold` on the training scans.
    pub oob_f1: f32,
}

/// One decision tree, nodes in pre-order; node 0 is the root.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleTree {
    pub nodes: Vec<WrinkleNode>,
}

/// A split (`x[feature] <= value` goes to `left`, else `right`) or, when `feature` is
/// [`WrinkleNode::LEAF`], a leaf whose `value` is the wrinkle probability.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleNode {
    pub feature: u16,
    pub value: f32,
    pub left: u32,
    pub right: u32,
}

impl WrinkleNode {
    pub const LEAF: u16 = u16::MAX;
}

/// Moving averages μ(α) (eq 6.1), cumulative sums c(α) (eq 6.2) and location maps
/// l(α) (eq 6.3) of the wrinkle detections, on a `grid_size²` grid over UV space
/// (row 0 at v = 0). The strength s(α, α_donor) of eq 6.4 is [`WrinklePropagation::strength`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinklePropagation {
    pub grid_size: u32,
    /// Half width k of the age window (years).
    pub half_window: f32,
    /// One entry per window age α, ascending, evenly spaced.
    pub windows: Vec<WrinkleWindow>,
}

/// The maps at one window age α.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WrinkleWindow {
    pub age: f32,
    /// Scans with |age − α| ≤ k. Zero marks a gap: `mean` is empty and the window
    /// adds nothing to the cumulative sum.
    pub scan_count: u32,
    /// μ(α): mean detection (fraction of wrinkle texels per cell); empty in a gap.
    #[serde(with = "crate::raw::f32s")]
    pub mean: Vec<f32>,
    /// Σₓ μ(α, x), the numerator/denominator of eq 6.4 (0 in a gap).
    pub total: f64,
    /// c(α) = Σ_{a ≤ α} μ(a) over the window ages.
    #[serde(with = "crate::raw::f32s")]
    pub cumulative: Vec<f32>,
    /// l(α) = c(α) / maxₓ c(α, x) (all zero while c(α) is zero everywhere).
    #[serde(with = "crate::raw::f32s")]
    pub location: Vec<f32>,
}

impl WrinklePropagation {
    /// The window nearest to `age` (ages outside the range clamp to its ends).
    pub fn window(&self, age: f32) -> Option<&WrinkleWindow> {
        self.windows.iter().min_by(|a, b| (a.age - age).abs().total_cmp(&(b.age - age).abs()))
    }

    /// Eq 6.4: s(α, α_donor) = Σₓ μ(α, x) / Σₓ μ(α_donor, x) at the nearest windows;
    /// `None` when either window is a gap or the donor's total is zero.
    pub fn strength(&self, age: f32, donor_age: f32) -> Option<f32> {
        let (a, d) = (self.window(age)?, self.window(donor_age)?);
        if a.scan_count == 0 || d.scan_count == 0 || d.total <= 0.0 {
            return None;
        }
        Some((a.total / d.total) as f32)
    }

    /// Eq 6.5: w(α, x) = l(α, x) · s(α, α_donor), on the grid.
    pub fn weight(&self, age: f32, donor_age: f32) -> Option<Vec<f32>> {
        let s = self.strength(age, donor_age)?;
        Some(self.window(age)?.location.iter().map(|l| l * s).collect())
    }
}
