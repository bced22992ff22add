//! `faceage landmarks`: the automatic 68 iBUG landmarks of many photos, written as `.pts`
//! files to check, correct by hand and give to `faceage age --landmarks` or to
//! `faceage-build photos` (data-specs/landmarks.md).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::{read_photo, write_png, AgeError, LinearImage};
use faceage_formats::landmarks::write_pts;
use rayon::prelude::*;

use crate::series::{about_photo, parse_face_at, progress_bar};
use crate::settings::{LandmarkFormat, Landmarker, DEFAULT_PREDICTOR};

#[derive(clap::Args)]
pub struct LandmarksArgs {
    /// Photos, or folders of photos (their .jpg, .jpeg, .png, .tif, .tiff, .webp and .bmp
    /// files, not their subfolders).
    #[arg(required = true)]
    pub photos: Vec<PathBuf>,
    /// Output folder: `<photo's file stem>.pts` per photo (68 iBUG points, pixels of the
    /// upright photo).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write `<stem>_landmarks.png`: the photo with its landmarks drawn, to check them.
    #[arg(long)]
    pub preview: bool,
    /// Replace `.pts` files already in the output folder (by default they are kept, so
    /// that landmarks corrected by hand survive a second run).
    #[arg(long)]
    pub overwrite: bool,
    /// Landmark the face at this pixel `X,Y` instead of the largest face (one photo only).
    #[arg(long, value_name = "X,Y", value_parser = parse_face_at)]
    pub face_at: Option<[f32; 2]>,
    /// dlib's 68-point shape predictor.
    #[arg(long, default_value = DEFAULT_PREDICTOR)]
    pub predictor: PathBuf,
}

/// Extensions of the photos taken from a folder (compared without case).
const PHOTO_EXTENSIONS: [&str; 7] = ["jpg", "jpeg", "png", "tif", "tiff", "webp", "bmp"];

/// What happened to one photo.
enum Outcome {
    Written,
    Kept,
    /// Reported as it happened.
    Failed,
}

pub fn landmarks(args: &LandmarksArgs) -> Result<(), AgeError> {
    let started = Instant::now();
    let photos = photo_files(&args.photos)?;
    if args.face_at.is_some() && photos.len() != 1 {
        return Err(AgeError::Invalid(format!(
            "--face-at names a pixel of one photo, but {} photos were given",
            photos.len()
        )));
    }
    let outputs = output_paths(&photos, &args.out)?;
    let landmarker = Landmarker::new(LandmarkFormat::Ibug, &args.predictor);
    landmarker.load_predictor()?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| AgeError::Output { path: args.out.clone(), message: e.to_string() })?;
    let bar = progress_bar(photos.len() as u64, "photos");
    bar.set_message("finding faces and landmarks");
    let outcomes: Vec<Outcome> = photos
        .par_iter()
        .zip(&outputs)
        .map(|(photo, pts)| {
            let outcome = if pts.exists() && !args.overwrite {
                Outcome::Kept
            } else {
                match landmark_one(&landmarker, photo, pts, args) {
                    Ok(()) => Outcome::Written,
                    Err(err) => {
                        bar.suspend(|| eprintln!("faceage: error: {err}"));
                        Outcome::Failed
                    }
                }
            };
            bar.inc(1);
            outcome
        })
        .collect();
    bar.finish_and_clear();
    let count = |f: fn(&Outcome) -> bool| outcomes.iter().filter(|o| f(o)).count();
    let (written, kept) = (count(|o| matches!(o, Outcome::Written)), count(|o| matches!(o, Outcome::Kept)));
    eprintln!(
        "faceage: wrote the landmarks of {written} of {} photos into {} in {:.1} s{}",
        photos.len(),
        args.out.display(),
        started.elapsed().as_secs_f64(),
        if kept > 0 { format!("; kept {kept} existing .pts files (--overwrite replaces them)") } else { String::new() }
    );
    let failed: Vec<String> = photos
        .iter()
        .zip(&outcomes)
        .filter(|(_, o)| matches!(o, Outcome::Failed))
        .map(|(p, _)| p.display().to_string())
        .collect();
    if failed.is_empty() {
        return Ok(());
    }
    Err(AgeError::Invalid(format!(
        "{} of {} photos have no landmarks: {}",
        failed.len(),
        photos.len(),
        failed.join(", ")
    )))
}

/// Landmarks `photo` and writes them to `pts` (and the preview beside it).
fn landmark_one(landmarker: &Landmarker, photo: &Path, pts: &Path, args: &LandmarksArgs) -> Result<(), AgeError> {
    let image = read_photo(photo)?;
    let points = landmarker.automatic(photo, &image, args.face_at).map_err(about_photo(photo))?;
    write_pts(pts, &points)?;
    if args.preview {
        write_png(&pts.with_file_name(preview_name(pts)), &with_landmarks_drawn(image, &points))?;
    }
    Ok(())
}

fn preview_name(pts: &Path) -> String {
    format!("{}_landmarks.png", pts.file_stem().unwrap_or_default().to_string_lossy())
}

/// The photos named on the command line, folders replaced by their photos (sorted).
fn photo_files(named: &[PathBuf]) -> Result<Vec<PathBuf>, AgeError> {
    let mut photos = Vec::new();
    for path in named {
        if path.is_dir() {
            let listing = |e: std::io::Error| AgeError::Invalid(format!("{}: {e}", path.display()));
            let mut found: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(listing)?
                .map(|entry| entry.map(|e| e.path()).map_err(listing))
                .collect::<Result<Vec<_>, _>>()?
                .into_iter()
                .filter(|p| p.is_file() && is_photo_name(p))
                .collect();
            if found.is_empty() {
                return Err(AgeError::Invalid(format!("{}: the folder holds no photos", path.display())));
            }
            found.sort();
            photos.extend(found);
        } else if path.is_file() {
            photos.push(path.clone());
        } else {
            return Err(AgeError::Invalid(format!("{}: no such photo or folder", path.display())));
        }
    }
    Ok(photos)
}

fn is_photo_name(path: &Path) -> bool {
    path.extension().is_some_and(|e| PHOTO_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// `<out>/<stem>.pts` for each photo; refused when two photos share a stem, before any
/// photo is read.
fn output_paths(photos: &[PathBuf], out: &Path) -> Result<Vec<PathBuf>, AgeError> {
    let mut by_stem: HashMap<String, &Path> = HashMap::new();
    let mut paths = Vec::with_capacity(photos.len());
    for photo in photos {
        let stem = photo.file_stem().unwrap_or_default().to_string_lossy().to_string();
        if let Some(first) = by_stem.insert(stem.clone(), photo) {
            return Err(AgeError::Invalid(format!(
                "{} and {} would both write {stem}.pts; landmark them into separate folders",
                first.display(),
                photo.display()
            )));
        }
        paths.push(out.join(format!("{stem}.pts")));
    }
    Ok(paths)
}

/// The iBUG 68-point outlines drawn as lines: jaw, brows, nose bridge, nostrils; then the
/// closed ones: eyes and lips.
const OPEN_OUTLINES: [std::ops::Range<usize>; 5] = [0..17, 17..22, 22..27, 27..31, 31..36];
const CLOSED_OUTLINES: [std::ops::Range<usize>; 4] = [36..42, 42..48, 48..60, 60..68];

/// `image` with the landmarks' outlines in green and the points in red, their width in
/// proportion to the face (about 1 px for a face 200 px across).
fn with_landmarks_drawn(mut image: LinearImage, points: &[[f32; 2]]) -> LinearImage {
    let (lo, hi) = points.iter().fold(([f32::MAX; 2], [f32::MIN; 2]), |(lo, hi), p| {
        ([lo[0].min(p[0]), lo[1].min(p[1])], [hi[0].max(p[0]), hi[1].max(p[1])])
    });
    let radius = (0.005 * (hi[0] - lo[0]).max(hi[1] - lo[1])).max(0.6);
    if points.len() == 68 {
        let segments = OPEN_OUTLINES
            .iter()
            .flat_map(|r| r.clone().zip(r.clone().skip(1)))
            .chain(CLOSED_OUTLINES.iter().flat_map(|r| r.clone().zip(r.clone().skip(1).chain([r.start]))));
        for (a, b) in segments {
            let steps = (distance(points[a], points[b]) / (0.5 * radius)).ceil().max(1.0) as usize;
            for k in 0..=steps {
                let t = k as f32 / steps as f32;
                let p = [
                    points[a][0] + t * (points[b][0] - points[a][0]),
                    points[a][1] + t * (points[b][1] - points[a][1]),
                ];
                fill_disc(&mut image, p, radius, [0.0, 0.8, 0.0]);
            }
        }
    }
    for &p in points {
        fill_disc(&mut image, p, 2.0 * radius, [1.0, 0.0, 0.0]);
    }
    image
}

fn distance(a: [f32; 2], b: [f32; 2]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Paints the pixels whose centres lie within `radius` of `centre` (pixel i covers [i, i+1)).
fn fill_disc(image: &mut LinearImage, centre: [f32; 2], radius: f32, colour: [f32; 3]) {
    let (w, h) = (image.width as i64, image.height as i64);
    let span =
        |c: f32, n: i64| ((c - radius - 0.5).floor().max(0.0) as i64, ((c + radius - 0.5).ceil() as i64).min(n - 1));
    let ((x0, x1), (y0, y1)) = (span(centre[0], w), span(centre[1], h));
    for y in y0..=y1 {
        for x in x0..=x1 {
            if distance([x as f32 + 0.5, y as f32 + 0.5], centre) <= radius {
                image.pixels[(y * w + x) as usize] = colour;
            }
        }
    }
}
