//! What a model file holds, in a few readable lines: for `faceage inspect`, so that whoever
//! built a model from their own scans or photos can see what the runtime will do with it
//! (which cues it can age, from how many scans, how well its age directions fit) without
//! reading the build report.

use std::fmt;
use std::path::Path;

use serde::Serialize;

use crate::container::{inspect_bytes, load_model_from_bytes, FileKind, FileSummary, FormatError, SectionInfo};
use crate::model::{AgeDirection, LinearModel, Model};

/// What `faceage inspect` found in a file.
#[derive(Clone, Debug, PartialEq)]
pub enum Inspection {
    /// A model, summarised.
    Model(Box<ModelSummary>),
    /// Another faceage file (a phantom's truth): its header.
    Other(FileSummary),
}

/// Reads a faceage file once, verifies its checksum and summarises it.
pub fn inspect_file(path: &Path) -> Result<Inspection, FormatError> {
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(path, e))?;
    let file = inspect_bytes(&bytes, path)?;
    if file.kind != FileKind::Model {
        return Ok(Inspection::Other(file));
    }
    let model = load_model_from_bytes(&bytes, path)?;
    Ok(Inspection::Model(Box::new(ModelSummary::new(&model, &file))))
}

/// A model's contents, summarised (serialises as `faceage inspect --json` prints it).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelSummary {
    pub format_version: u32,
    pub file_bytes: u64,
    pub producer: String,
    pub source: String,
    pub units: String,
    pub scan_count: u32,
    pub seed: Option<u64>,
    pub vertices: u32,
    pub triangles: usize,
    pub landmarks: usize,
    pub regions: Vec<String>,
    pub shape: Components,
    pub expression: Option<Components>,
    pub texture: Option<TextureSummary>,
    pub age_shape: Option<AgeFit>,
    pub age_texture: Option<AgeFit>,
    pub self_shadowing: Option<SelfShadowing>,
    pub donors: Vec<DonorSummary>,
    /// Scans the wrinkle detector was trained on; `None`: no wrinkle model.
    pub wrinkle_training_scans: Option<u32>,
    /// Scans the pigment-spot model was built from; `None`: no spot model.
    pub spot_training_scans: Option<u32>,
    pub detail_contrast: Option<ContrastTrend>,
    /// What `faceage age` changes with this model, by its option names.
    pub ages_with: Vec<&'static str>,
    pub sections: Vec<SectionInfo>,
}

/// A PCA model's size.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Components {
    pub count: usize,
    /// Standard deviation along the first and the last component, in the model's units.
    pub largest_std_dev: f32,
    pub smallest_std_dev: f32,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TextureSummary {
    pub width: u32,
    pub height: u32,
    pub components: Components,
    /// Share of the texels the UV layout covers.
    pub covered: f32,
}

/// One age direction: a ridge regression (thesis eq 3.3–3.6) or a median age trend.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AgeFit {
    /// The ridge's λ; `None` for a median trend (`faceage-build photos --*-direction trend`).
    pub lambda: Option<f64>,
    /// The ridge's age error on left-out scans or people, in years.
    pub left_out_mae_years: Option<f64>,
    /// The age the direction gives the mean face.
    pub mean_face_age: f32,
    /// Whether λ lies at an end of the sweep: then the error curve had no minimum inside it.
    pub lambda_at_sweep_end: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SelfShadowing {
    pub bands: u32,
    pub shape_components: u32,
    pub expression_components: u32,
    pub training_shapes: u32,
    pub rays_per_vertex: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DonorSummary {
    pub id: String,
    pub age: f32,
    pub has_wrinkle_detection: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ContrastTrend {
    pub bands: usize,
    pub photos: u32,
    pub subjects: u32,
}

impl ModelSummary {
    /// Summarises `model`, read from the file that `file` describes.
    pub fn new(model: &Model, file: &FileSummary) -> Self {
        let details = model.details.as_ref();
        let donors: Vec<DonorSummary> = details
            .map(|d| {
                d.donors
                    .iter()
                    .map(|donor| DonorSummary {
                        id: donor.id.clone(),
                        age: donor.age,
                        has_wrinkle_detection: !donor.wrinkles.is_empty(),
                    })
                    .collect()
            })
            .unwrap_or_default();
        let wrinkle_training_scans = details.and_then(|d| d.wrinkles.as_ref()).map(|w| w.training_scans);
        let spot_training_scans = details.and_then(|d| d.spots.as_ref()).map(|s| s.training_scans);
        let age = model.age.as_ref();
        let ages_with = ageing_cues(model);
        Self {
            format_version: file.format_version,
            file_bytes: file.file_bytes,
            producer: model.meta.producer.clone(),
            source: model.meta.source.clone(),
            units: model.meta.units.clone(),
            scan_count: model.meta.scan_count,
            seed: model.meta.seed,
            vertices: model.mesh.vertex_count,
            triangles: model.mesh.triangles.len(),
            landmarks: model.mesh.landmarks.len(),
            regions: model.mesh.regions.iter().map(|r| r.name.clone()).collect(),
            shape: Components::of(&model.shape),
            expression: model.expression.as_ref().map(Components::of),
            texture: model.texture.as_ref().map(|t| TextureSummary {
                width: t.width,
                height: t.height,
                components: Components::of(&t.linear),
                covered: t.coverage.iter().filter(|&&c| c != 0).count() as f32 / t.coverage.len().max(1) as f32,
            }),
            age_shape: age.map(|a| AgeFit::of(&a.shape)),
            age_texture: age.and_then(|a| a.texture.as_ref()).map(AgeFit::of),
            self_shadowing: model.prt.as_ref().map(|p| SelfShadowing {
                bands: p.bands,
                shape_components: p.shape_components,
                expression_components: p.expression_components,
                training_shapes: p.training_shapes,
                rays_per_vertex: p.rays_per_vertex,
            }),
            donors,
            wrinkle_training_scans,
            spot_training_scans,
            detail_contrast: model.detail_contrast.as_ref().map(|c| ContrastTrend {
                bands: c.log_energy_per_year.len(),
                photos: c.photos,
                subjects: c.subjects,
            }),
            ages_with,
            sections: file.sections.clone(),
        }
    }
}

/// What `faceage age` changes with `model`, by its option names ("shape", "colour",
/// "self-shadowing", "donor detail", "wrinkles", "spots", "detail contrast").
pub fn ageing_cues(model: &Model) -> Vec<&'static str> {
    let details = model.details.as_ref();
    let donors = details.map_or(&[][..], |d| &d.donors[..]);
    // Without an age direction nothing moves: no cue changes.
    let Some(age) = &model.age else { return Vec::new() };
    let mut cues = vec!["shape"];
    if age.texture.is_some() && model.texture.is_some() {
        cues.push("colour");
    }
    if model.prt.is_some() {
        cues.push("self-shadowing");
    }
    if !donors.is_empty() {
        cues.push("donor detail");
    }
    if details.is_some_and(|d| d.wrinkles.is_some()) && donors.iter().any(|d| !d.wrinkles.is_empty()) {
        cues.push("wrinkles");
    }
    if details.is_some_and(|d| d.spots.is_some()) {
        cues.push("spots");
    }
    if model.detail_contrast.is_some() {
        cues.push("detail contrast");
    }
    cues
}

impl Components {
    fn of(linear: &LinearModel) -> Self {
        let first = linear.std_dev.first().copied().unwrap_or(0.0);
        let last = linear.std_dev.last().copied().unwrap_or(0.0);
        Self { count: linear.std_dev.len(), largest_std_dev: first, smallest_std_dev: last }
    }
}

impl AgeFit {
    fn of(direction: &AgeDirection) -> Self {
        // A trend stores no λ (NaN).
        let ridge = direction.lambda.is_finite();
        let lambdas = direction.loo_curve.iter().map(|&(lambda, _)| lambda);
        let (lowest, highest) = lambdas.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), l| (lo.min(l), hi.max(l)));
        Self {
            lambda: ridge.then_some(direction.lambda),
            left_out_mae_years: (ridge && direction.loo_mae.is_finite()).then_some(direction.loo_mae),
            mean_face_age: direction.intercept,
            lambda_at_sweep_end: ridge
                && !direction.loo_curve.is_empty()
                && (direction.lambda <= lowest || direction.lambda >= highest),
        }
    }
}

/// Bytes in B, kB, MB or GB (powers of 1000), as a person reads a file size.
fn size(bytes: u64) -> String {
    match bytes {
        b if b < 1_000 => format!("{b} B"),
        b if b < 1_000_000 => format!("{:.1} kB", b as f64 / 1e3),
        b if b < 1_000_000_000 => format!("{:.1} MB", b as f64 / 1e6),
        b => format!("{:.2} GB", b as f64 / 1e9),
    }
}

impl fmt::Display for Components {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} components (σ of the first {:.3}, of the last {:.3})",
            self.count, self.largest_std_dev, self.smallest_std_dev
        )
    }
}

impl fmt::Display for AgeFit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.lambda {
            Some(lambda) => {
                write!(f, "ridge, λ {lambda:.3}")?;
                if self.lambda_at_sweep_end {
                    write!(f, " (at the sweep's end: the error has no minimum inside it)")?;
                }
                if let Some(mae) = self.left_out_mae_years {
                    write!(f, ", left-out error {mae:.2} years")?;
                }
            }
            None => write!(f, "median age trend")?,
        }
        write!(f, ", mean face aged {:.1}", self.mean_face_age)
    }
}

impl fmt::Display for ModelSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // Each part the model lacks reads "none".
        let or_none = |text: Option<String>| text.unwrap_or_else(|| "none".to_string());
        let list = |items: Vec<String>| or_none((!items.is_empty()).then(|| items.join(", ")));
        let seed = self.seed.map_or_else(|| "no seed".to_string(), |s| format!("seed {s}"));
        let donors = (!self.donors.is_empty()).then(|| {
            let (youngest, oldest) = self
                .donors
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| (lo.min(d.age), hi.max(d.age)));
            let detected = self.donors.iter().filter(|d| d.has_wrinkle_detection).count();
            format!("{} aged {youngest:.0}–{oldest:.0} ({detected} with wrinkle detections)", self.donors.len())
        });
        let rows = [
            ("file", format!("format {}, {}, checksum verified", self.format_version, size(self.file_bytes))),
            ("made by", self.producer.clone()),
            ("from", format!("{} ({} scans, {seed}; lengths in {})", self.source, self.scan_count, self.units)),
            (
                "mesh",
                format!(
                    "{} vertices, {} triangles, {} landmarks, regions: {}",
                    self.vertices,
                    self.triangles,
                    self.landmarks,
                    list(self.regions.clone())
                ),
            ),
            ("shape", self.shape.to_string()),
            ("expression", or_none(self.expression.as_ref().map(|e| e.to_string()))),
            (
                "texture",
                or_none(self.texture.as_ref().map(|t| {
                    format!("{}×{}, {}, {:.0} % of texels covered", t.width, t.height, t.components, 100.0 * t.covered)
                })),
            ),
            (
                "shape age",
                self.age_shape.as_ref().map_or_else(|| "none (the model cannot age)".to_string(), |a| a.to_string()),
            ),
            ("colour age", or_none(self.age_texture.as_ref().map(|a| a.to_string()))),
            (
                "self-shadowing",
                or_none(self.self_shadowing.as_ref().map(|p| {
                    format!(
                        "{} SH bands, maps of {} shape + {} expression coefficients, from {} ray-traced shapes ({} rays per vertex)",
                        p.bands, p.shape_components, p.expression_components, p.training_shapes, p.rays_per_vertex
                    )
                })),
            ),
            ("donors", or_none(donors)),
            (
                "wrinkles",
                or_none(self.wrinkle_training_scans.map(|n| format!("detector and propagation maps from {n} scans"))),
            ),
            ("pigment spots", or_none(self.spot_training_scans.map(|n| format!("model from {n} scans")))),
            (
                "detail contrast",
                or_none(self.detail_contrast.as_ref().map(|c| {
                    format!("age trend of {} bands from {} photos of {} subjects", c.bands, c.photos, c.subjects)
                })),
            ),
            ("ages with", list(self.ages_with.iter().map(|c| c.to_string()).collect())),
            ("sections", list(self.sections.iter().map(|s| format!("{} {}", s.name, size(s.length))).collect())),
        ];
        for (k, (label, text)) in rows.iter().enumerate() {
            let end = if k + 1 < rows.len() { "\n" } else { "" };
            write!(f, "{:<17}{text}{end}", format!("{label}:"))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::size;

    #[test]
    fn sizes_read_as_a_person_writes_them() {
        assert_eq!(size(315), "315 B");
        assert_eq!(size(1_323_614), "1.3 MB");
        assert_eq!(size(218_846_428), "218.8 MB");
        assert_eq!(size(2_500_000_000), "2.50 GB");
    }
}
