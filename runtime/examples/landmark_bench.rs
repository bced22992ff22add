//! Automatic landmarks on FG-NET: detection and shape-prediction times, the
//! normalised mean error (NME: mean point error / outer-eye-corner distance) against
//! the manual FG-NET landmarks (mapped to iBUG order), and timing on a 1024² photo.
//!
//! `cargo run -p faceage --release --example landmark_bench -- [--data ../shared/data/fgnet]
//!  [--model /usr/share/dlib/shape_predictor_68_face_landmarks.dat] [--limit N] [--dump DIR]
//!  [--enlarge K] [--write-pts DIR]`
//!
//! `--write-pts DIR` writes the library's automatic landmarks of each photo as iBUG
//! `NAME.pts` (e.g. to build a photo model from them with `faceage-build photos --manifest`).
//!
//! The "NME auto" line is the re-boxed landmarks on the upright detector's box
//! (`landmarks_in_box`); the "auto_landmarks" line the library's whole search (turns
//! of the photo, levelled eyes), with the share of gross errors (NME > 0.1) for both.
//! Per number of predictor passes (the first on the detector's box, each further one on
//! the box `ShapePredictor::box_for` makes from the previous landmarks) it prints the NME
//! and two stability figures: the NME between the landmarks on the detector's box and on
//! boxes shifted by 5 % and scaled by 0.92 / 1.08, and (with `--enlarge K`) between the
//! landmarks of the photo and those of its K× bilinear enlargement divided by K.
//!
//! `--dump DIR` writes, per image, the grey image (`NAME.pgm`) and `NAME.json` with the
//! rustface box, the dlib-framed box and the Rust predictions on it (plus the
//! prediction on the box around the manual landmarks), for scripts/check_landmarks_vs_dlib.py.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::landmarking::{
    auto_landmarks_gray, detect_faces_gray, landmarks_in_box, FaceBox, GrayImage, ShapePredictor, DEFAULT_MODEL_PATH,
};
use faceage::read_photo;
use faceage_formats::landmarks::{nme, read_fgnet_pts, write_pts as write_pts_file};

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

/// NME over the 51 inner points 17–67 (FG-NET's jaw line is interpolated to iBUG's), with
/// the library measure: jaw points set to the truth add nothing, so rescale 68 → 51.
fn nme_inner(pred: &[[f32; 2]], truth: &[[f32; 2]]) -> f32 {
    let mut inner = pred.to_vec();
    inner[..17].copy_from_slice(&truth[..17]);
    nme(&inner, truth) * 68.0 / 51.0
}

/// Box around landmarks 17–67 (brows to chin area), square, like dlib's detector framing.
fn box_from_landmarks(p: &[[f32; 2]]) -> FaceBox {
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for q in p {
        x0 = x0.min(q[0]);
        y0 = y0.min(q[1]);
        x1 = x1.max(q[0]);
        y1 = y1.max(q[1]);
    }
    FaceBox { left: x0, top: y0, width: x1 - x0 + 1.0, height: y1 - y0 + 1.0, score: 0.0 }.rounded()
}

fn write_pgm(path: &Path, g: &GrayImage) -> std::io::Result<()> {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path)?);
    write!(f, "P5\n{} {}\n255\n", g.width, g.height)?;
    f.write_all(&g.pixels.iter().map(|&v| v as u8).collect::<Vec<u8>>())
}

fn json_points(p: &[[f32; 2]]) -> String {
    let items: Vec<String> = p.iter().map(|q| format!("[{},{}]", q[0], q[1])).collect();
    format!("[{}]", items.join(","))
}

fn json_box(b: &FaceBox) -> String {
    format!("[{},{},{},{}]", b.left, b.top, b.right(), b.bottom())
}

const PASSES: usize = 5;

/// Landmarks after 1, 2, … `PASSES` predictor passes starting from `start`.
fn by_passes(predictor: &ShapePredictor, gray: &GrayImage, start: &FaceBox) -> Vec<Vec<[f32; 2]>> {
    let mut out: Vec<Vec<[f32; 2]>> = vec![predictor.predict_parts(gray, start)];
    while out.len() < PASSES {
        let again = predictor.box_for(out.last().unwrap());
        out.push(predictor.predict_parts(gray, &again));
    }
    out
}

/// The detector's dlib-framed box moved by fractions of its size and scaled about its centre.
fn perturbed(b: &FaceBox, dx: f32, dy: f32, scale: f32) -> FaceBox {
    let (cx, cy) = (b.left + b.width * (0.5 + dx), b.top + b.height * (0.5 + dy));
    let (w, h) = (b.width * scale, b.height * scale);
    FaceBox { left: cx - w / 2.0, top: cy - h / 2.0, width: w, height: h, score: 0.0 }.rounded()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(arg(&args, "--data").unwrap_or_else(|| "../shared/data/fgnet".into()));
    let model_path = arg(&args, "--model").unwrap_or_else(|| DEFAULT_MODEL_PATH.into());
    let limit: usize = arg(&args, "--limit").and_then(|s| s.parse().ok()).unwrap_or(usize::MAX);
    let dump = arg(&args, "--dump").map(PathBuf::from);
    let enlarge: Option<u32> = arg(&args, "--enlarge").and_then(|s| s.parse().ok());
    let write_pts = arg(&args, "--write-pts").map(PathBuf::from);
    if let Some(d) = &write_pts {
        std::fs::create_dir_all(d).expect("create the landmark folder");
    }
    if let Some(d) = &dump {
        std::fs::create_dir_all(d).expect("create the dump folder");
    }

    let t = Instant::now();
    let predictor = match ShapePredictor::load(&model_path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    println!("loaded {model_path} ({} parts) in {:.2} s", predictor.num_parts(), t.elapsed().as_secs_f64());

    let mut names: Vec<PathBuf> = std::fs::read_dir(data.join("images"))
        .expect("FG-NET images folder")
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("jpg")))
        .collect();
    names.sort();
    names.truncate(limit);

    let (mut t_detect, mut t_predict, mut n_found) = (0.0f64, 0.0f64, 0usize);
    let (mut nme_auto, mut nme_auto_inner, mut nme_box, mut n_nme) = (Vec::new(), Vec::new(), Vec::new(), 0usize);
    let (mut nme_library, mut t_library) = (Vec::new(), 0.0f64);
    let mut passes_nme = vec![Vec::new(); PASSES];
    let mut passes_box_shift = vec![Vec::new(); PASSES];
    let mut passes_enlarged = vec![Vec::new(); PASSES];
    for path in &names {
        let stem = path.file_stem().unwrap().to_string_lossy().to_string();
        let pts_path = data.join("points").join(format!("{}.pts", stem.replacen('A', "a", 1)));
        let image = read_photo(path).expect("read the photo");
        let gray = GrayImage::from_linear(&image);
        let truth = read_fgnet_pts(&pts_path, None).expect("FG-NET landmarks");
        let t = Instant::now();
        let faces = detect_faces_gray(&gray).expect("detector");
        t_detect += t.elapsed().as_secs_f64();
        let manual_box = box_from_landmarks(&truth[17..]);
        let on_manual_box = predictor.predict_parts(&gray, &manual_box);
        nme_box.push(nme_inner(&on_manual_box, &truth));
        let t = Instant::now();
        if let Ok(found) = auto_landmarks_gray(&gray, &predictor) {
            t_library += t.elapsed().as_secs_f64();
            nme_library.push(nme(&found, &truth));
            if let Some(d) = &write_pts {
                write_pts_file(&d.join(format!("{stem}.pts")), &found).expect("write the landmarks");
            }
        }
        let largest = faces.iter().max_by(|a, b| a.area().total_cmp(&b.area())).copied();
        let mut json =
            format!("{{\"manual_box\":{},\"on_manual_box\":{}", json_box(&manual_box), json_points(&on_manual_box));
        if let Some(face) = largest {
            n_found += 1;
            let framed = face.dlib_like();
            let t = Instant::now();
            let pred = landmarks_in_box(&gray, &predictor, &framed);
            t_predict += t.elapsed().as_secs_f64();
            n_nme += 1;
            nme_auto.push(nme(&pred, &truth));
            nme_auto_inner.push(nme_inner(&pred, &truth));
            let passes = by_passes(&predictor, &gray, &framed);
            for (k, p) in passes.iter().enumerate() {
                passes_nme[k].push(nme(p, &truth));
            }
            for (dx, dy, scale) in [
                (0.05, 0.0, 1.0),
                (-0.05, 0.0, 1.0),
                (0.0, 0.05, 1.0),
                (0.0, -0.05, 1.0),
                (0.0, 0.0, 0.92),
                (0.0, 0.0, 1.08),
            ] {
                let moved = by_passes(&predictor, &gray, &perturbed(&framed, dx, dy, scale));
                for k in 0..PASSES {
                    passes_box_shift[k].push(nme(&moved[k], &passes[k]));
                }
            }
            if let Some(factor) = enlarge {
                let big = GrayImage::from_linear(&image.resized(image.width * factor, image.height * factor));
                let big_faces = detect_faces_gray(&big).expect("detector");
                if let Some(big_face) = big_faces.iter().max_by(|a, b| a.area().total_cmp(&b.area())) {
                    let big_passes = by_passes(&predictor, &big, &big_face.dlib_like());
                    for k in 0..PASSES {
                        // Pixel centres: x_small = (x_big + 0.5) / K − 0.5.
                        let f = factor as f32;
                        let back: Vec<[f32; 2]> =
                            big_passes[k].iter().map(|q| [(q[0] + 0.5) / f - 0.5, (q[1] + 0.5) / f - 0.5]).collect();
                        passes_enlarged[k].push(nme(&back, &passes[k]));
                    }
                }
            }
            json += &format!(
                ",\"seeta_box\":{},\"box\":{},\"points\":{}",
                json_box(&face),
                json_box(&framed),
                json_points(&pred)
            );
        }
        json += "}\n";
        if let Some(d) = &dump {
            write_pgm(&d.join(format!("{stem}.pgm")), &gray).expect("write pgm");
            std::fs::write(d.join(format!("{stem}.json")), json).expect("write json");
        }
    }
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len().max(1) as f32;
    let median = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
    };
    let n = names.len();
    println!("FG-NET: {n} images, face found in {n_found} ({:.1}%)", 100.0 * n_found as f64 / n.max(1) as f64);
    println!(
        "mean time per image: detection {:.1} ms, prediction {:.2} ms (images ~400×500)",
        1e3 * t_detect / n.max(1) as f64,
        1e3 * t_predict / n_found.max(1) as f64
    );
    println!(
        "NME auto (68 pts) mean {:.4} median {:.4}; inner 51 pts mean {:.4} median {:.4} over {n_nme} faces",
        mean(&nme_auto),
        median(&mut nme_auto.clone()),
        mean(&nme_auto_inner),
        median(&mut nme_auto_inner.clone())
    );
    let gross = |v: &[f32]| v.iter().filter(|&&e| e > 0.1).count();
    println!(
        "auto_landmarks (turns, level eyes): found in {}, NME mean {:.4} median {:.4}, > 0.1 in {} \
         (detector box: {}), {:.1} ms per image",
        nme_library.len(),
        mean(&nme_library),
        median(&mut nme_library.clone()),
        gross(&nme_library),
        gross(&nme_auto),
        1e3 * t_library / nme_library.len().max(1) as f64
    );
    println!(
        "NME on the box around the manual landmarks (inner 51 pts): mean {:.4} median {:.4}",
        mean(&nme_box),
        median(&mut nme_box.clone())
    );

    let p90 = |v: &mut Vec<f32>| {
        v.sort_by(f32::total_cmp);
        v.get(v.len() * 9 / 10).copied().unwrap_or(f32::NAN)
    };
    for k in 0..PASSES {
        println!(
            "{} pass(es): NME mean {:.4} median {:.4}; moved box vs detector box mean {:.4} p90 {:.4}{}",
            k + 1,
            mean(&passes_nme[k]),
            median(&mut passes_nme[k].clone()),
            mean(&passes_box_shift[k]),
            p90(&mut passes_box_shift[k].clone()),
            if passes_enlarged[k].is_empty() {
                String::new()
            } else {
                format!(
                    "; {}× enlargement vs photo mean {:.4} p90 {:.4} over {}",
                    enlarge.unwrap_or(1),
                    mean(&passes_enlarged[k]),
                    p90(&mut passes_enlarged[k].clone()),
                    passes_enlarged[k].len()
                )
            }
        );
    }

    // 1024² timing: an FG-NET photo scaled up to 1024×1024.
    if let Some(first) = names.first() {
        let big = read_photo(first).expect("photo").resized(1024, 1024);
        let runs = 5;
        let (mut td, mut tp, mut tg, mut tl) = (0.0, 0.0, 0.0, 0.0);
        for _ in 0..runs {
            let t = Instant::now();
            let gray = GrayImage::from_linear(&big);
            tg += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let faces = detect_faces_gray(&gray).expect("detector");
            td += t.elapsed().as_secs_f64();
            let t = Instant::now();
            if let Some(f) = faces.first() {
                let _ = landmarks_in_box(&gray, &predictor, &f.dlib_like());
            }
            tp += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let _ = auto_landmarks_gray(&gray, &predictor);
            tl += t.elapsed().as_secs_f64();
        }
        let r = runs as f64;
        println!(
            "1024×1024: grey conversion {:.1} ms, detection {:.1} ms, prediction {:.2} ms, total {:.1} ms; \
             auto_landmarks {:.1} ms (goal 200 ms)",
            1e3 * tg / r,
            1e3 * td / r,
            1e3 * tp / r,
            1e3 * (tg + td + tp) / r,
            1e3 * tl / r
        );
    }
}
