//! One photo's age series: fit, age to each target, write the output folder.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::details::receiver::DetailMode;
use faceage::output::{contact_sheet_cell, read_photo_file, write_gif, write_png_with, Photo, PhotoExtras};
use faceage::{contact_sheet, AgeError, Ager, Components, LinearImage, Model};
use faceage_formats::container::write_atomically;
use faceage_formats::landmarks::write_pts;
use indicatif::ProgressBar;

use crate::settings::{Landmarker, Settings};

/// Name of the file written last into a series' folder: its presence means the series
/// is complete (`faceage batch --skip-done`).
pub const SUMMARY_FILE: &str = "series.json";

/// One photo to age.
pub struct PhotoJob {
    pub image: PathBuf,
    pub landmarks: Option<PathBuf>,
    /// Without landmarks: a pixel inside the face to landmark (else the largest face).
    pub face_at: Option<[f32; 2]>,
    /// The person's age in the photo.
    pub age: f32,
    pub to: Vec<f32>,
    pub out: PathBuf,
    /// Where to write the stages of the combined model (thesis Fig 8.2), if anywhere.
    pub stages: Option<PathBuf>,
}

/// A pixel `x,y` of `faceage age --face-at`.
pub fn parse_face_at(text: &str) -> Result<[f32; 2], String> {
    parse_point(text, &[','])
}

/// Two finite numbers separated by one of `separators` (and spaces), e.g. `412,230`.
pub fn parse_point(text: &str, separators: &[char]) -> Result<[f32; 2], String> {
    let numbers: Vec<&str> = text.split(|c| separators.contains(&c) || c == ' ').filter(|t| !t.is_empty()).collect();
    let parsed: Vec<f32> = numbers.iter().filter_map(|t| t.parse::<f32>().ok()).filter(|v| v.is_finite()).collect();
    match parsed[..] {
        [x, y] if numbers.len() == 2 => Ok([x, y]),
        _ => Err(format!("{text:?} is not a pixel x{}y (two numbers)", separators[0])),
    }
}

/// Refuses ages outside [`faceage::AGE_RANGE`] before any work is done.
pub fn check_ages(age: f32, to: &[f32]) -> Result<(), AgeError> {
    for &a in std::iter::once(&age).chain(to) {
        if !(a.is_finite() && faceage::AGE_RANGE.contains(&a)) {
            return Err(AgeError::AgeOutOfRange { age: a });
        }
    }
    if to.is_empty() {
        return Err(AgeError::Invalid("no target ages".into()));
    }
    Ok(())
}

/// Ages `job`'s photo with `model` (read from `model_path`) to each target age and writes
/// one PNG per target, `contact_sheet.png`, `series.gif` and, last, [`SUMMARY_FILE`];
/// `bar` advances by one per target age, by all of them when the photo fails. Returns the
/// summary.
pub fn age_photo(
    model: &Model,
    model_path: &Path,
    job: &PhotoJob,
    settings: &Settings,
    landmarker: &Landmarker,
    bar: &ProgressBar,
) -> Result<serde_json::Value, AgeError> {
    // Whatever returns early, the bar ends past all of this photo's target ages.
    let unfinished = UnfinishedTargets { bar, count: std::cell::Cell::new(job.to.len() as u64) };
    let started = Instant::now();
    check_ages(job.age, &job.to)?;
    // The outputs take the photo's ICC colour profile, so a viewer shows them in its
    // colours, its alpha channel (moved with the face) and its depth (8 or 16 bits).
    let Photo { image: photo, colour_profile, alpha, deep } = read_photo_file(&job.image)?;
    let profile = colour_profile.as_deref();
    let write_png = |path: &Path, image: &LinearImage, alpha: Option<&[f32]>, description: Option<&str>| {
        write_png_with(path, image, PhotoExtras { colour_profile: profile, alpha, deep, description })
    };
    let made = made_by(job, model_path);
    let about = about_photo(&job.image);
    let landmarking = Instant::now();
    let landmarks = landmarker.landmarks(&job.image, &photo, job.landmarks.as_deref(), job.face_at).map_err(&about)?;
    let found = match job.landmarks {
        Some(_) => String::new(),
        None => format!(" (found automatically in {:.2} s)", landmarking.elapsed().as_secs_f64()),
    };
    let ager = Ager::new(model, photo, &landmarks, job.age, settings.age_options(&job.to)).map_err(&about)?;
    let ager = match alpha {
        Some(alpha) => ager.with_alpha(alpha).map_err(&about)?,
        None => ager,
    };
    bar.suspend(|| {
        eprintln!(
            "faceage: {}: fitted {} landmarks{found}, rms {:.2} px, in {:.2} s",
            job.image.display(),
            landmarks.len(),
            ager.fit().rms_px,
            ager.fit_seconds
        )
    });
    std::fs::create_dir_all(&job.out)
        .map_err(|e| AgeError::Output { path: job.out.clone(), message: e.to_string() })?;
    if settings.save_landmarks {
        write_pts(&job.out.join("landmarks.pts"), &landmarks)?;
    }
    // Each aged image is written and let go: the contact sheet and the GIF keep reduced
    // copies only (a 24-megapixel series would hold 290 MB per target age).
    let mut sheet_cells = vec![(job.age, contact_sheet_cell(&shown(ager.photo(), ager.alpha()), SHEET_CELL_HEIGHT))];
    let mut previews = Vec::new();
    let mut report = Vec::new();
    for &target in &job.to {
        bar.set_message(format!("ageing {} to {target}", job.image.file_name().unwrap_or_default().to_string_lossy()));
        let aged = ager.age_to(target).map_err(&about)?;
        unfinished.done_one();
        let path = job.out.join(format!("age_{:03}.png", target.round() as i32));
        let description = format!("{made}, {}", age_change(job.age, target));
        write_png(&path, &aged.image, aged.alpha.as_deref(), Some(&description))?;
        bar.suspend(|| {
            eprintln!(
                "faceage: {} → {}: max warp {:.1} px, Laplace {} cycles {:.3} s, wrote {}",
                job.age,
                target,
                aged.stats.max_displacement_px,
                aged.stats.laplace.cycles,
                aged.stats.laplace.seconds,
                path.display()
            )
        });
        report.push(serde_json::json!({
            "target_age": target,
            "file": path.file_name().map(|f| f.to_string_lossy().to_string()),
            "max_displacement_px": aged.stats.max_displacement_px,
            "laplace_cycles": aged.stats.laplace.cycles,
            "laplace_seconds": aged.stats.laplace.seconds,
            "laplace_relative_residual": aged.stats.laplace.relative_residual,
            "render_seconds": aged.stats.render_seconds,
            "warp_seconds": aged.stats.warp_seconds,
            "shading_seconds": aged.stats.shading_seconds,
            "detail_seconds": aged.stats.detail_seconds,
            "hair_greying": aged.stats.hair_greying,
            "detail": {
                "method": aged.stats.detail.method,
                "donor": aged.stats.detail.donor,
                "donor_age": aged.stats.detail.donor_age,
                "mean_weight": aged.stats.detail.mean_weight,
                "spots_added": aged.stats.detail.spots_added,
                "spots_removed_texels": aged.stats.detail.spots_removed_texels,
                "contrast_gains": aged.stats.detail_contrast_gains,
            },
        }));
        let aged_image = shown(&aged.image, aged.alpha.as_deref());
        sheet_cells.push((target, contact_sheet_cell(&aged_image, SHEET_CELL_HEIGHT)));
        previews.push(preview(&aged_image));
    }
    if let Some(dir) = &job.stages {
        let has_wrinkle_model = model.details.as_ref().is_some_and(|d| d.wrinkles.is_some());
        bar.suspend(|| write_stages(&ager, job, dir, has_wrinkle_model, &made, &write_png))?;
    }
    let cells: Vec<(f32, &LinearImage)> = sheet_cells.iter().map(|(age, cell)| (*age, cell)).collect();
    let description = format!("{made}: the age series from {} years", job.age);
    let sheet = contact_sheet(&cells, SHEET_CELL_HEIGHT);
    write_png(&job.out.join("contact_sheet.png"), &sheet, None, Some(&description))?;
    // The GIF is a preview: a 12-megapixel frame would take seconds to quantise and
    // megabytes each, and the PNGs keep the full resolution.
    write_gif(&job.out.join("series.gif"), &previews.iter().collect::<Vec<_>>(), 700, Some(&description))?;
    let summary = serde_json::json!({
        "model": model_path,
        "image": job.image,
        "age": job.age,
        "fit_rms_px": ager.fit().rms_px,
        "fit_seconds": ager.fit_seconds,
        "predicted_age": ager.predicted_age(),
        "cue_scales": settings.cue_scales(),
        "series": report,
        "total_seconds": started.elapsed().as_secs_f64(),
    });
    write_json(&job.out.join(SUMMARY_FILE), &summary)?;
    Ok(summary)
}

/// The target ages of a photo not yet counted on the bar; counted when dropped.
struct UnfinishedTargets<'a> {
    bar: &'a ProgressBar,
    count: std::cell::Cell<u64>,
}

impl UnfinishedTargets<'_> {
    fn done_one(&self) {
        self.bar.inc(1);
        self.count.set(self.count.get().saturating_sub(1));
    }
}

impl Drop for UnfinishedTargets<'_> {
    fn drop(&mut self) {
        self.bar.inc(self.count.get());
    }
}

/// Names the photo in an error whose message does not say which file it is about (the
/// fit's and the face search's; in a batch, many photos share one model).
pub fn about_photo(image: &Path) -> impl Fn(AgeError) -> AgeError + '_ {
    move |err| {
        let named = |m: String| format!("{}: {m}", image.display());
        match err {
            AgeError::Fit(m) => AgeError::Fit(named(m)),
            AgeError::Invalid(m) if !m.contains(&*image.to_string_lossy()) => AgeError::Invalid(named(m)),
            other => other,
        }
    }
}

/// Height of the contact sheet's images, in pixels.
const SHEET_CELL_HEIGHT: u32 = 384;

/// Longer side of the GIF preview's frames, in pixels.
const PREVIEW_SIDE: u32 = 1024;

/// `image` as the contact sheet and the GIF show it: over the sheet's white where its
/// `alpha` channel makes it transparent.
fn shown<'a>(image: &'a LinearImage, alpha: Option<&[f32]>) -> std::borrow::Cow<'a, LinearImage> {
    match alpha {
        Some(alpha) => {
            let pixels = image.pixels.iter().zip(alpha).map(|(p, &a)| p.map(|v| a * v + (1.0 - a))).collect();
            std::borrow::Cow::Owned(LinearImage { width: image.width, height: image.height, pixels })
        }
        None => std::borrow::Cow::Borrowed(image),
    }
}

/// `image` reduced so that its longer side is at most [`PREVIEW_SIDE`].
fn preview(image: &LinearImage) -> LinearImage {
    let side = image.width.max(image.height);
    if side <= PREVIEW_SIDE {
        return image.clone();
    }
    let scale = PREVIEW_SIDE as f32 / side as f32;
    let size = |v: u32| ((v as f32 * scale).round() as u32).max(1);
    image.resized(size(image.width), size(image.height))
}

/// Writes one image, its alpha channel and a description (with the photo's colour profile).
type WritePng<'a> = dyn Fn(&Path, &LinearImage, Option<&[f32]>, Option<&str>) -> Result<(), AgeError> + 'a;

/// The start of the note every output of `job` carries in its PNG `Description`: a
/// synthetic image, which program made it, from which photo, with which model.
fn made_by(job: &PhotoJob, model_path: &Path) -> String {
    let name = |p: &Path| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().to_string());
    format!(
        "Synthetic image made by faceage {} from the photo {} with the model {} (settings in {SUMMARY_FILE})",
        env!("CARGO_PKG_VERSION"),
        name(&job.image),
        name(model_path)
    )
}

/// "aged from `from` to `to` years", or "rejuvenated …" for a younger target.
fn age_change(from: f32, to: f32) -> String {
    let change = if to >= from { "aged" } else { "rejuvenated" };
    format!("{change} from {from} to {to} years")
}

/// The stages of the combined model at one target age (thesis Fig 8.2): each adds one
/// part to the previous one.
/// Without a wrinkle model the wrinkle stages are skipped.
fn write_stages(
    ager: &Ager,
    job: &PhotoJob,
    dir: &Path,
    has_wrinkle_model: bool,
    made: &str,
    write_png: &WritePng,
) -> Result<(), AgeError> {
    let older =
        job.to.iter().copied().filter(|&t| t > job.age).fold(None, |m: Option<f32>, t| Some(m.map_or(t, |m| m.max(t))));
    let target = older.or_else(|| job.to.iter().copied().reduce(f32::min)).unwrap_or(job.age);
    std::fs::create_dir_all(dir).map_err(|e| AgeError::Output { path: dir.to_path_buf(), message: e.to_string() })?;
    let off = Components {
        shading: false,
        self_shadowing: false,
        colour: false,
        details: DetailMode::Off,
        spots: false,
        detail_contrast: false,
        grey_hair: false,
    };
    let colour = Components { colour: true, ..off };
    let local = Components { shading: true, ..colour };
    let prt = Components { self_shadowing: true, ..local };
    let stages = [
        ("1_shape", off),
        ("2_colour", colour),
        ("3_local_shading", local),
        ("4_prt_shading", prt),
        ("5_full_detail", Components { details: DetailMode::Transfer, detail_contrast: true, ..prt }),
        ("6_wrinkles", Components { details: DetailMode::Wrinkles, detail_contrast: true, ..prt }),
        ("7_wrinkles_spots", Components { details: DetailMode::Wrinkles, spots: true, detail_contrast: true, ..prt }),
    ];
    // The input unchanged: no note.
    write_png(&dir.join("0_input.png"), ager.photo(), ager.alpha(), None)?;
    let mut images = Vec::new();
    let mut last = prt;
    // The last stage changes the hair on top of the last one rendered (the hair is not
    // part of the thesis' figure).
    let hair = ager.changes_hair().then_some(("8_hair", None));
    let stages = stages.into_iter().map(|(name, parts)| (name, Some(parts))).chain(hair);
    for (name, parts) in stages {
        let parts = parts.unwrap_or(Components { grey_hair: true, ..last });
        if parts.details == DetailMode::Wrinkles && !has_wrinkle_model {
            eprintln!("faceage: stage {name} skipped: the model has no wrinkle model");
            continue;
        }
        last = parts;
        let clock = Instant::now();
        let aged = ager.age_to_with(target, &parts)?;
        let path = dir.join(format!("{name}.png"));
        let description = format!("{made}, stage {name}: {}", age_change(job.age, target));
        write_png(&path, &aged.image, aged.alpha.as_deref(), Some(&description))?;
        eprintln!(
            "faceage: stage {name} at {target}: {:.2} s, wrote {}",
            clock.elapsed().as_secs_f64(),
            path.display()
        );
        images.push(match &aged.alpha {
            Some(alpha) => shown(&aged.image, Some(alpha)).into_owned(),
            None => aged.image,
        });
    }
    let input = shown(ager.photo(), ager.alpha());
    let cells: Vec<(f32, &LinearImage)> =
        std::iter::once(&*input).chain(&images).enumerate().map(|(k, im)| (k as f32, im)).collect();
    let description = format!("{made}: the stages, {}", age_change(job.age, target));
    write_png(&dir.join("stages.png"), &contact_sheet(&cells, 384), None, Some(&description))?;
    Ok(())
}

/// Writes `value` as pretty JSON, atomically.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), AgeError> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| AgeError::Invalid(e.to_string()))?;
    write_atomically(path, |w| std::io::Write::write_all(w, &bytes))
        .map_err(|e| AgeError::Output { path: path.to_path_buf(), message: e.to_string() })
}

/// A progress bar over `len` steps of `unit`.
pub fn progress_bar(len: u64, unit: &str) -> ProgressBar {
    let bar = ProgressBar::new(len).with_message("ageing");
    bar.set_style(
        indicatif::ProgressStyle::with_template(&format!("{{msg}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{elapsed}}"))
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_face_pixel_is_two_finite_numbers() {
        assert_eq!(parse_face_at("412,230.5"), Ok([412.0, 230.5]));
        assert_eq!(parse_face_at(" 412 , 230 "), Ok([412.0, 230.0]));
        assert_eq!(parse_point("1;2", &[';']), Ok([1.0, 2.0]));
        for bad in ["412", "1,2,3", "x,2", "1,inf", "", "1;2"] {
            assert!(parse_face_at(bad).is_err(), "{bad:?} was taken");
        }
    }
}
