//! The speed goals on 1024×1024 photos: automatic landmarks (goal ≤ 0.2 s) and the
//! fit with given landmarks, `fit_landmarks` + `fit_photometric` (goal ≤ 1 s), also with
//! the shape refinement (`refine_shape` then `fit_photometric` again).
//!
//! `cargo run --release -p faceage --example fit_bench -- --model MODEL.faceage
//!  [--data ../shared/data/fgnet] [--count 10] [--repeats 3] [--size 1024]
//!  [--portrait out/phantom/demo/portrait.png] [--predictor /usr/share/dlib/shape_predictor_68_face_landmarks.dat]`
//!
//! Photos: one adult photo (the youngest) of each of the first `--count` FG-NET test
//! subjects (odd ids), scaled to fit `--size` and padded to a square, with their manual
//! landmarks; or, with `--portrait`, that photo and its `.pts` file, `--count` times.
//! The machine may be busy, so the run also times baselines (the landmark fit alone and a
//! one-iteration photometric fit) and prints the fit relative to them.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::fit::{fit_landmarks, FitOptions};
use faceage::fit_photo::{fit_photometric, PhotoFitOptions};
use faceage::fit_refine::{refine_shape, RefineOptions};
use faceage::landmarking::{auto_landmarks_gray, GrayImage, ShapePredictor, DEFAULT_MODEL_PATH};
use faceage::read_photo;
use faceage_formats::image::LinearImage;
use faceage_formats::landmarks::{nme, read_fgnet_pts, read_pts};

const GOAL_LANDMARKS_S: f64 = 0.2;
const GOAL_FIT_S: f64 = 1.0;

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

fn fail(message: String) -> ! {
    eprintln!("fit_bench: {message}");
    std::process::exit(1)
}

struct Case {
    name: String,
    image: LinearImage,
    landmarks: Vec<[f32; 2]>,
}

/// Scales `image` to fit a `size × size` square (aspect kept), centred on black; the
/// landmarks follow.
fn letterbox(image: &LinearImage, landmarks: &[[f32; 2]], size: u32) -> (LinearImage, Vec<[f32; 2]>) {
    let scale = size as f32 / image.width.max(image.height) as f32;
    let rw = ((image.width as f32 * scale).round() as u32).clamp(1, size);
    let rh = ((image.height as f32 * scale).round() as u32).clamp(1, size);
    let scaled = image.resized(rw, rh);
    let (ox, oy) = ((size - rw) / 2, (size - rh) / 2);
    let mut out = LinearImage::filled(size, size, [0.0; 3]);
    for (y, row) in scaled.pixels.chunks_exact(rw as usize).enumerate() {
        let start = (y + oy as usize) * size as usize + ox as usize;
        out.pixels[start..start + rw as usize].copy_from_slice(row);
    }
    let (sx, sy) = (rw as f32 / image.width as f32, rh as f32 / image.height as f32);
    let moved = landmarks.iter().map(|p| [p[0] * sx + ox as f32, p[1] * sy + oy as f32]).collect();
    (out, moved)
}

/// The youngest adult photo of each FG-NET test subject (odd id), by subject.
fn fgnet_test_photos(data: &Path, count: usize) -> Vec<(PathBuf, PathBuf)> {
    let mut names: Vec<String> = std::fs::read_dir(data.join("images"))
        .unwrap_or_else(|e| fail(format!("{}: {e}", data.join("images").display())))
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.to_ascii_lowercase().ends_with(".jpg"))
        .collect();
    names.sort();
    let mut chosen: Vec<(PathBuf, PathBuf)> = Vec::new();
    let mut last_subject = None;
    for name in names {
        let stem = &name[..name.len() - 4];
        let (Some(subject), Some(age)) =
            (stem.get(..3).and_then(|s| s.parse::<u32>().ok()), stem.get(4..6).and_then(|s| s.parse::<u32>().ok()))
        else {
            continue;
        };
        let pts = data.join("points").join(format!("{}.pts", stem.replacen('A', "a", 1)));
        if subject % 2 == 0 || age < 18 || last_subject == Some(subject) || !pts.exists() {
            continue;
        }
        last_subject = Some(subject);
        chosen.push((data.join("images").join(&name), pts));
        if chosen.len() == count {
            break;
        }
    }
    chosen
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let Some(model_path) = arg(&args, "--model") else {
        fail("usage: fit_bench --model MODEL.faceage [--data DIR] [--count N] [--repeats R] [--size PX] [--portrait PNG] [--predictor DAT]".into())
    };
    let data = PathBuf::from(arg(&args, "--data").unwrap_or_else(|| "../shared/data/fgnet".into()));
    let count: usize = arg(&args, "--count").and_then(|s| s.parse().ok()).unwrap_or(10).max(1);
    let repeats: usize = arg(&args, "--repeats").and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    let size: u32 = arg(&args, "--size").and_then(|s| s.parse().ok()).unwrap_or(1024).max(64);
    let predictor_path = arg(&args, "--predictor").unwrap_or_else(|| DEFAULT_MODEL_PATH.into());

    let t = Instant::now();
    let model = faceage_formats::container::load_model(Path::new(&model_path)).unwrap_or_else(|e| fail(e.to_string()));
    println!(
        "model {model_path}: {} vertices, {} shape / {} texture components, PRT {}; loaded in {:.2} s",
        model.mesh.vertex_count,
        model.shape.std_dev.len(),
        model.texture.as_ref().map_or(0, |t| t.linear.std_dev.len()),
        if model.prt.is_some() { "yes" } else { "no" },
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let predictor = ShapePredictor::load(&predictor_path).unwrap_or_else(|e| fail(e.to_string()));
    println!("shape predictor {predictor_path} loaded in {:.2} s", t.elapsed().as_secs_f64());

    let cases: Vec<Case> = match arg(&args, "--portrait") {
        Some(png) => {
            let png = PathBuf::from(png);
            let image = read_photo(&png).unwrap_or_else(|e| fail(e.to_string()));
            let pts = png.with_extension("pts");
            let landmarks = read_pts(&pts).unwrap_or_else(|e| fail(e.to_string()));
            let (image, landmarks) = letterbox(&image, &landmarks, size);
            let name = png.file_stem().map_or("portrait".into(), |s| s.to_string_lossy().to_string());
            (0..count)
                .map(|i| Case { name: format!("{name}#{i}"), image: image.clone(), landmarks: landmarks.clone() })
                .collect()
        }
        None => fgnet_test_photos(&data, count)
            .into_iter()
            .map(|(photo, pts)| {
                let image = read_photo(&photo).unwrap_or_else(|e| fail(e.to_string()));
                let manual =
                    read_fgnet_pts(&pts, Some((image.width, image.height))).unwrap_or_else(|e| fail(e.to_string()));
                let (image, landmarks) = letterbox(&image, &manual, size);
                let name = photo.file_stem().map_or(String::new(), |s| s.to_string_lossy().to_string());
                Case { name, image, landmarks }
            })
            .collect(),
    };
    if cases.is_empty() {
        fail(format!("no FG-NET test photos under {}", data.display()));
    }
    println!(
        "{} photos at {size}×{size}, {repeats} timed runs each, {} threads",
        cases.len(),
        rayon::current_num_threads()
    );

    let fit_options = FitOptions::default();
    let photo_options = PhotoFitOptions::default();
    let one_iteration = PhotoFitOptions { iterations: 1, ..photo_options.clone() };
    // Warm-up: thread pool, page faults, caches.
    if let Ok(lf) = fit_landmarks(&model, &cases[0].landmarks, size, size, &fit_options) {
        let _ = fit_photometric(&model, &cases[0].image, &lf, &photo_options);
    }

    let refine_options = RefineOptions::default();
    let (mut t_auto, mut t_lm, mut t_fit, mut t_one) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut t_refined = Vec::new();
    let (mut nmes, mut missed) = (Vec::new(), 0usize);
    for case in &cases {
        let mut auto_found = None;
        for _ in 0..repeats {
            let t = Instant::now();
            let auto = auto_landmarks_gray(&GrayImage::from_linear(&case.image), &predictor);
            t_auto.push(t.elapsed().as_secs_f64());
            auto_found = Some(auto.ok());
        }
        match auto_found.flatten() {
            Some(auto) => nmes.push(nme(&auto, &case.landmarks) as f64),
            None => missed += 1,
        }

        let (mut rms, mut refined_rms) = ((0.0, 0.0), (0.0, 0.0));
        for _ in 0..repeats {
            let t = Instant::now();
            fit_landmarks(&model, &case.landmarks, size, size, &fit_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            t_lm.push(t.elapsed().as_secs_f64());

            let t = Instant::now();
            let lf = fit_landmarks(&model, &case.landmarks, size, size, &fit_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            let pf = fit_photometric(&model, &case.image, &lf, &photo_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            t_fit.push(t.elapsed().as_secs_f64());
            rms = (lf.rms_px, pf.image_rms);

            // Whole fit with the shape refinement (and the photometric fit again after it).
            let t = Instant::now();
            let lf = fit_landmarks(&model, &case.landmarks, size, size, &fit_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            let pf = fit_photometric(&model, &case.image, &lf, &photo_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            let refined = refine_shape(&model, &case.image, &case.landmarks, &lf, &pf, &fit_options, &refine_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            let pf2 = fit_photometric(&model, &case.image, &refined.fit, &photo_options)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            t_refined.push(t.elapsed().as_secs_f64());
            refined_rms = (refined.fit.rms_px, pf2.image_rms);

            let t = Instant::now();
            let _ = fit_photometric(&model, &case.image, &lf, &one_iteration)
                .unwrap_or_else(|e| fail(format!("{}: {e}", case.name)));
            t_one.push(t.elapsed().as_secs_f64());
        }
        println!(
            "  {}: landmark rms {:.2} px, image rms {:.4}; refined: landmark rms {:.2} px, image rms {:.4}",
            case.name, rms.0, rms.1, refined_rms.0, refined_rms.1
        );
    }

    let (auto, lm, fit, one) = (median(&t_auto), median(&t_lm), median(&t_fit), median(&t_one));
    println!(
        "automatic landmarks: median {:.1} ms = {:.2} × goal {:.0} ms (face missed in {missed} of {} photos, NME {:.4})",
        1e3 * auto,
        auto / GOAL_LANDMARKS_S,
        1e3 * GOAL_LANDMARKS_S,
        cases.len(),
        median(&nmes)
    );
    println!(
        "fit (fit_landmarks + fit_photometric, {} iterations): median {:.1} ms = {:.2} × goal {:.0} ms",
        photo_options.iterations,
        1e3 * fit,
        fit / GOAL_FIT_S,
        1e3 * GOAL_FIT_S
    );
    let refined = median(&t_refined);
    println!(
        "fit + shape refinement + photometric fit again: median {:.1} ms = {:.2} × goal {:.0} ms",
        1e3 * refined,
        refined / GOAL_FIT_S,
        1e3 * GOAL_FIT_S
    );
    println!(
        "baselines in this run: landmark fit alone {:.1} ms (fit = {:.2} × it), one-iteration photometric fit {:.1} ms (fit = {:.2} × it)",
        1e3 * lm,
        fit / lm,
        1e3 * one,
        fit / one
    );
}
