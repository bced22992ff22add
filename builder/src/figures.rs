//! `faceage-build figures`: PNG figures of a model's detail section, to check the wrinkle
//! propagation and pigment-spot statistics by eye against the thesis' figures: μ(α) per
//! window age (Fig 6.3), c(α) (Fig 6.5), l(α), and the first spot-density component at
//! −2σ … +2σ (Fig 7.2). Each figure is normalised on its own; figures.json records the
//! value range, the tile labels and what was skipped. For models with a texture age
//! direction, `texture_age.png` shows the mean texture moved along it (the colour ageing
//! of §3.3.2), so that what the regression learned besides age — a moustache or glasses
//! that are more common among a data set's older photos — can be seen before it is used.

use std::path::{Path, PathBuf};

use faceage_formats::container::load_model;
use faceage_formats::details::{SpotModel, WrinklePropagation, WrinkleWindow};
use faceage_formats::image::{srgb_to_linear, LinearImage};
use faceage_formats::model::Model;
use serde::Serialize;

use crate::build::age_direction_in_data_space;
use crate::commands::write_json;
use crate::BuildError;

/// Options of `faceage-build figures`.
#[derive(Debug, Clone, clap::Args)]
pub struct FiguresArgs {
    /// The model to draw.
    pub model: PathBuf,
    /// Folder for the PNGs and figures.json (created when missing).
    #[arg(long)]
    pub out: PathBuf,
}

/// What [`write_figures`] wrote, also saved as `figures.json`.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FiguresReport {
    pub figures: Vec<FigureInfo>,
    /// Figures not drawn, each with the reason.
    pub skipped: Vec<String>,
}

/// One figure: tiles in reading order, at most ten per row.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FigureInfo {
    /// File name inside the output folder.
    pub file: String,
    pub title: String,
    /// One label per tile (window age or σ offset).
    pub tiles: Vec<String>,
    /// Labels of tiles drawn blue-grey: gap windows without scans.
    pub gaps: Vec<String>,
    /// Values mapped to the ends of the colour ramp (black → red → yellow → white).
    pub min: f32,
    pub max: f32,
    /// Side of one grid cell in pixels.
    pub cell_px: u32,
}

/// Which map of a window a strip shows.
type WindowField = fn(&WrinkleWindow) -> &[f32];

/// Pixels per grid cell so that a tile is at least this wide.
const TILE_PX: u32 = 128;
/// Tiles per row of a figure; longer series wrap, reading order left to right, top to bottom.
const COLUMNS: u32 = 10;
/// Pixels between tiles.
const SPACING: u32 = 2;
/// sRGB colour of the spacing and of gap tiles.
const BACKGROUND: [f32; 3] = [0.5, 0.5, 0.5];
const GAP: [f32; 3] = [0.25, 0.3, 0.45];

/// `faceage-build figures MODEL --out DIR`.
pub fn run(args: &FiguresArgs) -> Result<(), BuildError> {
    let model = load_model(&args.model)?;
    let report = write_figures(&model, &args.out).map_err(|e| match e {
        BuildError::Invalid(message) => BuildError::Invalid(format!("{}: {message}", args.model.display())),
        other => other,
    })?;
    for figure in &report.figures {
        eprintln!(
            "faceage-build: wrote {} ({}, {} tiles, range {:.4} … {:.4})",
            args.out.join(&figure.file).display(),
            figure.title,
            figure.tiles.len(),
            figure.min,
            figure.max
        );
    }
    for skipped in &report.skipped {
        eprintln!("faceage-build: skipped {skipped}");
    }
    Ok(())
}

/// Writes every figure the model's detail section allows into `dir`, plus `figures.json`.
/// Missing parts are listed in [`FiguresReport::skipped`]; a model with neither a wrinkle
/// nor a spot model is an error because there is nothing to draw.
pub fn write_figures(model: &Model, dir: &Path) -> Result<FiguresReport, BuildError> {
    let details = model.details.as_ref();
    let wrinkles = details.and_then(|d| d.wrinkles.as_ref());
    let spots = details.and_then(|d| d.spots.as_ref());
    let texture_age = texture_age_strip(model);
    let has_donors = details.is_some_and(|d| !d.donors.is_empty());
    if wrinkles.is_none() && spots.is_none() && texture_age.is_none() && !has_donors {
        return Err(BuildError::Invalid(
            "the model has neither a wrinkle model, a pigment-spot model nor a texture age direction, so there \
             are no figures (build it from scans with wrinkle or spot masks, or with textures and ages)"
                .into(),
        ));
    }
    std::fs::create_dir_all(dir).map_err(|e| BuildError::io(dir, e))?;
    let mut figures = Vec::new();
    let mut skipped = Vec::new();
    match wrinkles {
        Some(w) => {
            let prop = &w.propagation;
            let strips: [(&str, &str, WindowField); 3] = [
                ("wrinkle_mean.png", "moving average μ(α) of the wrinkle detections (eq 6.1, Fig 6.3)", |w| &w.mean),
                ("wrinkle_cumulative.png", "cumulative sum c(α) (eq 6.2, Fig 6.5)", |w| &w.cumulative),
                ("wrinkle_location.png", "location map l(α) = c(α) / max c(α) (eq 6.3)", |w| &w.location),
            ];
            for (file, title, field) in strips {
                figures.push(wrinkle_strip(prop, dir, file, title, field)?);
            }
        }
        None => skipped.push("the wrinkle figures (μ(α), c(α), l(α)): the model has no wrinkle model".to_string()),
    }
    match spots {
        Some(s) if !s.density.std_dev.is_empty() => figures.push(density_strip(s, dir)?),
        Some(_) => skipped.push("the spot-density figure: the density model has no components".to_string()),
        None => skipped.push("the spot-density figure (Fig 7.2): the model has no pigment-spot model".to_string()),
    }
    match texture_age {
        Some(tiles) => figures.push(write_texture_strip(
            dir,
            "texture_age.png",
            "mean texture along the texture age direction (§3.3.2)",
            tiles?,
        )?),
        None => skipped.push("the texture-age figure: the model has no texture age direction".to_string()),
    }
    let donors = details.map(|d| d.donors.as_slice()).unwrap_or_default();
    if donors.is_empty() {
        skipped.push("the donor figure: the model has no detail donors".to_string());
    } else {
        let tiles = donors.iter().map(|d| (format!("{} ({:.0} y)", d.id, d.age), d.texture.clone())).collect();
        figures.push(write_texture_strip(dir, "donors.png", "detail donors' textures (§5.1), by age", tiles)?);
    }
    let report = FiguresReport { figures, skipped };
    write_json(&dir.join("figures.json"), &report)?;
    Ok(report)
}

/// Years from the training mean age of the texture-age tiles.
const TEXTURE_AGE_OFFSETS: [f32; 5] = [-20.0, 0.0, 20.0, 40.0, 60.0];

/// The mean texture at each of [`TEXTURE_AGE_OFFSETS`] along the texture age direction
/// (label, texture); `None` without a texture model and age direction.
fn texture_age_strip(model: &Model) -> Option<Result<Vec<(String, LinearImage)>, BuildError>> {
    let texture = model.texture.as_ref()?;
    let direction = model.age.as_ref()?.texture.as_ref()?;
    let linear = &texture.linear;
    if direction.omega.len() > linear.std_dev.len()
        || linear.mean.len() != (texture.width * texture.height * 3) as usize
    {
        return Some(Err(BuildError::Invalid(format!(
            "texture age direction has {} coefficients for {} components, or the mean has {} values for {}×{}",
            direction.omega.len(),
            linear.std_dev.len(),
            linear.mean.len(),
            texture.width,
            texture.height
        ))));
    }
    let per_year = age_direction_in_data_space(linear, direction);
    let mean_coefficients = vec![0.0f32; direction.omega.len()];
    let mean_age = faceage::model_space::predicted_age(direction, &mean_coefficients);
    let tiles = TEXTURE_AGE_OFFSETS
        .iter()
        .map(|&years| {
            let pixels = linear
                .mean
                .chunks_exact(3)
                .zip(per_year.chunks_exact(3))
                .zip(&texture.coverage)
                .map(|((m, d), &c)| {
                    if c == 0 {
                        BACKGROUND.map(srgb_to_linear)
                    } else {
                        std::array::from_fn(|k| (m[k] as f64 + years as f64 * d[k]).max(0.0) as f32)
                    }
                })
                .collect();
            (format!("{:.0} y", mean_age + years), LinearImage { width: texture.width, height: texture.height, pixels })
        })
        .collect();
    Some(Ok(tiles))
}

/// `count` (≥ 1) tiles of `tile_w × tile_h` in rows of [`COLUMNS`], [`SPACING`] apart on the
/// background; `pixel(n, x, y)` is tile n's linear colour at (x, y).
fn tile_grid(count: u32, tile_w: u32, tile_h: u32, pixel: impl Fn(usize, u32, u32) -> [f32; 3]) -> LinearImage {
    let columns = count.clamp(1, COLUMNS);
    let rows = count.div_ceil(columns).max(1);
    let width = columns * tile_w + (columns - 1) * SPACING;
    let height = rows * tile_h + (rows - 1) * SPACING;
    let mut image = LinearImage::filled(width, height, BACKGROUND.map(srgb_to_linear));
    for n in 0..count {
        let (x0, y0) = ((n % columns) * (tile_w + SPACING), (n / columns) * (tile_h + SPACING));
        for y in 0..tile_h {
            for x in 0..tile_w {
                image.set(x0 + x, y0 + y, pixel(n as usize, x, y));
            }
        }
    }
    image
}

/// Texture tiles (all of one size) in rows of [`COLUMNS`], scaled together so that the
/// 99th percentile of all channels is white: albedo units display as colours.
fn write_texture_strip(
    dir: &Path,
    file: &str,
    title: &str,
    tiles: Vec<(String, LinearImage)>,
) -> Result<FigureInfo, BuildError> {
    let Some((_, first)) = tiles.first() else {
        return Err(BuildError::Invalid(format!("{title}: no tiles")));
    };
    let (w, h) = (first.width, first.height);
    if let Some((label, _)) =
        tiles.iter().find(|(_, t)| t.width != w || t.height != h || t.pixels.len() != (w * h) as usize)
    {
        return Err(BuildError::Invalid(format!("{title}: tile {label} is not {w}×{h}")));
    }
    let mut channels: Vec<f32> =
        tiles.iter().flat_map(|(_, t)| t.pixels.iter().flatten().copied()).filter(|v| v.is_finite()).collect();
    channels.sort_by(f32::total_cmp);
    let white = channels.get(channels.len() * 99 / 100).copied().unwrap_or(1.0).max(1e-6);
    let image = tile_grid(tiles.len() as u32, w, h, |n, x, y| {
        tiles[n].1.pixels[(y * w + x) as usize].map(|v| (v / white).clamp(0.0, 1.0))
    });
    faceage::output::write_png(&dir.join(file), &image).map_err(|e| BuildError::Invalid(e.to_string()))?;
    Ok(FigureInfo {
        file: file.to_string(),
        title: title.to_string(),
        tiles: tiles.into_iter().map(|(label, _)| label).collect(),
        gaps: Vec::new(),
        min: 0.0,
        max: white,
        cell_px: 1,
    })
}

/// One tile per window age; gap windows are drawn in the gap colour.
fn wrinkle_strip(
    prop: &WrinklePropagation,
    dir: &Path,
    file: &str,
    title: &str,
    field: WindowField,
) -> Result<FigureInfo, BuildError> {
    let grid = prop.grid_size;
    let cells = (grid as usize).pow(2);
    let mut tiles = Vec::new();
    let mut gaps = Vec::new();
    for w in &prop.windows {
        let label = format!("{}", w.age);
        let values = field(w);
        if w.scan_count == 0 || values.is_empty() {
            gaps.push(label.clone());
            tiles.push((label, None));
        } else if values.len() != cells {
            return Err(BuildError::Invalid(format!(
                "the wrinkle window at age {} holds {} values, not {grid}² = {cells}",
                w.age,
                values.len()
            )));
        } else {
            tiles.push((label, Some(values.to_vec())));
        }
    }
    write_strip(dir, file, title, grid, tiles, gaps)
}

/// Fig 7.2: mean + kσ·U₁ of the density PCA for k = −2 … +2.
fn density_strip(spots: &SpotModel, dir: &Path) -> Result<FigureInfo, BuildError> {
    let grid = spots.grid_size;
    let cells = (grid as usize).pow(2);
    let density = &spots.density;
    if density.dim as usize != cells || density.mean.len() != cells || density.components.len() < cells {
        return Err(BuildError::Invalid(format!(
            "the spot density model has dimension {} (mean {}, components {}) but the grid has {grid}² = {cells} cells",
            density.dim,
            density.mean.len(),
            density.components.len()
        )));
    }
    let tiles = [-2.0f32, -1.0, 0.0, 1.0, 2.0]
        .iter()
        .map(|&k| (format!("{k:+}σ"), Some(faceage::model_space::instance(density, &[k]))))
        .collect();
    write_strip(
        dir,
        "spot_density_pc1.png",
        "spot position density, mean + kσ·first component (Fig 7.2)",
        grid,
        tiles,
        Vec::new(),
    )
}

/// Lays the tiles out left to right, normalised together over [min(0, lowest), highest].
fn write_strip(
    dir: &Path,
    file: &str,
    title: &str,
    grid: u32,
    tiles: Vec<(String, Option<Vec<f32>>)>,
    gaps: Vec<String>,
) -> Result<FigureInfo, BuildError> {
    if grid == 0 || tiles.is_empty() {
        return Err(BuildError::Invalid(format!("{title}: nothing to draw (grid {grid}, {} tiles)", tiles.len())));
    }
    let values = tiles.iter().filter_map(|(_, t)| t.as_ref()).flatten().copied().filter(|v| v.is_finite());
    let (min, max) = values.fold((0.0f32, f32::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let max = if max.is_finite() { max } else { 0.0 };
    let span = if max > min { max - min } else { 1.0 };
    let cell_px = TILE_PX.div_ceil(grid).max(1);
    let side = grid * cell_px;
    let image = tile_grid(tiles.len() as u32, side, side, |n, x, y| {
        let colour = match &tiles[n].1 {
            Some(v) => {
                let value = v[((y / cell_px) * grid + x / cell_px) as usize];
                ramp(if value.is_finite() { (value - min) / span } else { 0.0 })
            }
            None => GAP,
        };
        colour.map(srgb_to_linear)
    });
    let path = dir.join(file);
    faceage::output::write_png(&path, &image).map_err(|e| BuildError::Invalid(e.to_string()))?;
    Ok(FigureInfo {
        file: file.to_string(),
        title: title.to_string(),
        tiles: tiles.into_iter().map(|(label, _)| label).collect(),
        gaps,
        min,
        max,
        cell_px,
    })
}

/// Black → red → yellow → white in sRGB, for t in [0, 1].
fn ramp(t: f32) -> [f32; 3] {
    let t = t.clamp(0.0, 1.0) * 3.0;
    [t.min(1.0), (t - 1.0).clamp(0.0, 1.0), (t - 2.0).clamp(0.0, 1.0)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::details::*;
    use faceage_formats::model::LinearModel;

    fn propagation() -> WrinklePropagation {
        let grid = 4usize;
        let mut cumulative = vec![0.0f32; 16];
        let windows = [20.0f32, 30.0, 40.0]
            .iter()
            .map(|&age| {
                if age == 30.0 {
                    return WrinkleWindow {
                        age,
                        scan_count: 0,
                        mean: Vec::new(),
                        total: 0.0,
                        cumulative: cumulative.clone(),
                        location: vec![0.0; 16],
                    };
                }
                // One cell (row 1, column 2) carries the wrinkles, more at 40.
                let mut mean = vec![0.0f32; grid * grid];
                mean[grid + 2] = age / 100.0;
                for (c, m) in cumulative.iter_mut().zip(&mean) {
                    *c += m;
                }
                let top = cumulative.iter().cloned().fold(0.0, f32::max);
                WrinkleWindow {
                    age,
                    scan_count: 3,
                    total: mean.iter().map(|&m| m as f64).sum(),
                    location: cumulative.iter().map(|c| c / top).collect(),
                    cumulative: cumulative.clone(),
                    mean,
                }
            })
            .collect();
        WrinklePropagation { grid_size: grid as u32, half_window: 5.0, windows }
    }

    fn wrinkle_model() -> WrinkleModel {
        WrinkleModel {
            detector: WrinkleDetector {
                width: 16,
                height: 16,
                scales: vec![1.0],
                background_scale: 4.0,
                features: Vec::new(),
                trees: Vec::new(),
                threshold: 0.5,
                min_segment: 1,
                falloff: 1.0,
                oob_f1: 0.0,
            },
            propagation: propagation(),
            training_scans: 6,
        }
    }

    /// A 3×3 density grid whose first component moves mass from the left to the right column.
    fn spot_model() -> SpotModel {
        let s = 1.0 / 6f32.sqrt();
        let component = vec![-s, 0.0, s, -s, 0.0, s, -s, 0.0, s];
        SpotModel {
            sigma_cm: 0.5,
            grid_size: 3,
            cell_area_cm2: vec![1.0; 9],
            density: LinearModel { dim: 9, mean: vec![1.0; 9], components: component, std_dev: vec![1.5] },
            size: SpotSizeModel { bin_edges_cm: vec![0.0, 0.1], mean: vec![0.5, 0.5], covariance: vec![0.0; 4] },
            colour: SpotColourModel {
                a: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                b: [0.0; 3],
                residual_covariance: [[0.0; 3]; 3],
            },
            count: SpotCountModel {
                slope: 1.0,
                intercept: 0.0,
                residual_sd: 1.0,
                age_min: 20.0,
                age_max: 70.0,
                single_area_pmf: vec![0.0, 1.0],
            },
            exemplars: Vec::new(),
            training_scans: 6,
            detector: SpotDetector {
                sigma_texels: 1.0,
                median_half: 4,
                peak_half: 2,
                darkness: 0.1,
                blob: 0.1,
                relative: 0.5,
                chroma: 0.0,
                training_f1: 0.0,
                support: Vec::new(),
            },
        }
    }

    fn model(wrinkles: Option<WrinkleModel>, spots: Option<SpotModel>) -> Model {
        let mut model = faceage::example_model::example_model();
        model.details = Some(DetailModel { donors: Vec::new(), spots, wrinkles });
        model
    }

    fn pixel(dir: &Path, file: &str, x: u32, y: u32) -> [u8; 3] {
        image::open(dir.join(file)).unwrap().to_rgb8().get_pixel(x, y).0
    }

    #[test]
    fn draws_every_figure_with_its_range() {
        let dir = tempfile::tempdir().unwrap();
        let report = write_figures(&model(Some(wrinkle_model()), Some(spot_model())), dir.path()).unwrap();
        // This model has no texture model or donors.
        assert_eq!(report.skipped.len(), 2, "{:?}", report.skipped);
        assert_eq!(report.figures.len(), 4);
        let mean = &report.figures[0];
        assert_eq!((mean.min, mean.max), (0.0, 0.4));
        assert_eq!(mean.tiles, ["20", "30", "40"]);
        assert_eq!(mean.gaps, ["30"]);
        let cumulative = &report.figures[1];
        assert!((cumulative.max - 0.6).abs() < 1e-6);
        // The strip is three 128-px tiles; at 40 the wrinkle cell (row 1, column 2) is the
        // brightest value (white), every other cell is zero (black), the gap tile is blue-grey.
        let cell = mean.cell_px;
        assert_eq!(cell, 32);
        let tile = |n: u32| n * (4 * cell + SPACING);
        let strip = image::open(dir.path().join("wrinkle_mean.png")).unwrap();
        assert_eq!((strip.width(), strip.height()), (3 * 128 + 2 * SPACING, 128));
        assert_eq!(pixel(dir.path(), "wrinkle_mean.png", tile(2) + 2 * cell + 5, cell + 5), [255, 255, 255]);
        assert_eq!(pixel(dir.path(), "wrinkle_mean.png", tile(2) + 5, 5), [0, 0, 0]);
        let gap = pixel(dir.path(), "wrinkle_mean.png", tile(1) + 5, 5);
        assert!(gap[2] > gap[0], "gap tile {gap:?}");
        // At 20 the same cell holds half the maximum: the ramp's red-to-yellow middle.
        let half = pixel(dir.path(), "wrinkle_mean.png", tile(0) + 2 * cell + 5, cell + 5);
        assert!(half[0] == 255 && half[1] > 60 && half[1] < 200 && half[2] == 0, "{half:?}");

        // Density: mean 1 ± kσ·(±1/√6); at +2σ the right column is highest, the left lowest.
        let density = &report.figures[3];
        assert_eq!(density.tiles, ["-2σ", "-1σ", "+0σ", "+1σ", "+2σ"]);
        let extreme = 2.0 * 1.5 / 6f32.sqrt();
        assert!((density.max - (1.0 + extreme)).abs() < 1e-5, "{density:?}");
        assert!((density.min - (1.0 - extreme)).abs() < 1e-5, "{density:?}");
        let cell = density.cell_px;
        let tile = |n: u32| n * (3 * cell + SPACING);
        let right = pixel(dir.path(), "spot_density_pc1.png", tile(4) + 2 * cell + 3, 3);
        let left = pixel(dir.path(), "spot_density_pc1.png", tile(4) + 3, 3);
        assert_eq!(right, [255, 255, 255]);
        assert_eq!(left, [0, 0, 0]);
        assert_eq!(pixel(dir.path(), "spot_density_pc1.png", tile(0) + 3, 3), [255, 255, 255]);

        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("figures.json")).unwrap()).unwrap();
        assert_eq!(json["figures"][3]["file"], "spot_density_pc1.png");
    }

    #[test]
    fn missing_parts_are_skipped_or_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let report = write_figures(&model(Some(wrinkle_model()), None), dir.path()).unwrap();
        assert_eq!(report.figures.len(), 3);
        assert!(report.skipped[0].contains("pigment-spot"), "{:?}", report.skipped);
        assert!(!dir.path().join("spot_density_pc1.png").exists());

        let report = write_figures(&model(None, Some(spot_model())), dir.path()).unwrap();
        assert_eq!(report.figures.len(), 1);
        assert!(report.skipped[0].contains("wrinkle"), "{:?}", report.skipped);

        let empty = tempfile::tempdir().unwrap();
        let err = write_figures(&model(None, None), &empty.path().join("figs")).unwrap_err();
        assert!(err.to_string().contains("neither a wrinkle model, a pigment-spot model nor a texture age"), "{err}");
        assert!(!empty.path().join("figs").exists());
    }

    #[test]
    fn texture_age_tiles_follow_the_age_direction() {
        use faceage_formats::model::{AgeDirection, LinearModel, TextureModel};
        let mut model = model(None, None);
        // Two texels; the one component brightens the red of texel 0 (σ = 0.1).
        model.texture = Some(TextureModel {
            width: 2,
            height: 1,
            linear: LinearModel {
                dim: 6,
                mean: vec![0.4; 6],
                components: vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                std_dev: vec![0.1],
            },
            coverage: vec![1, 1],
        });
        // ω = 20: one year is Δc = 1/20 σ, i.e. +0.005 red.
        let direction =
            AgeDirection { omega: vec![20.0], intercept: 35.0, lambda: 1.0, loo_mae: 1.0, loo_curve: Vec::new() };
        model.age.as_mut().unwrap().texture = Some(direction);
        let dir = tempfile::tempdir().unwrap();
        let report = write_figures(&model, dir.path()).unwrap();
        let figure = report.figures.iter().find(|f| f.file == "texture_age.png").expect("texture-age figure");
        assert_eq!(figure.tiles, ["15 y", "35 y", "55 y", "75 y", "95 y"]);
        let reds: Vec<u8> = (0..5).map(|n| pixel(dir.path(), "texture_age.png", n * (2 + SPACING), 0)[0]).collect();
        assert!(reds.windows(2).all(|w| w[1] > w[0]), "red of texel 0 should rise with age: {reds:?}");
        let others: Vec<u8> =
            (0..5).map(|n| pixel(dir.path(), "texture_age.png", n * (2 + SPACING) + 1, 0)[0]).collect();
        assert!(others.windows(2).all(|w| w[1] == w[0]), "texel 1 does not age: {others:?}");
    }

    /// `FACEAGE_FIGURES_MODEL=m.faceage FACEAGE_FIGURES_OUT=dir cargo test -p faceage-builder --lib
    /// figures_of_a_built_model -- --ignored --nocapture`
    #[test]
    #[ignore]
    fn figures_of_a_built_model() {
        let (Ok(model), Ok(out)) = (std::env::var("FACEAGE_FIGURES_MODEL"), std::env::var("FACEAGE_FIGURES_OUT"))
        else {
            return;
        };
        run(&FiguresArgs { model: model.into(), out: out.into() }).unwrap();
    }
}
