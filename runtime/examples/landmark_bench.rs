//! Automatic landmarks on FG-NET: detection and shape-prediction times, the
//! normalised mean error (NME: mean point error / outer-eye-corner distance) against
//! the manual FG-NET landmarks (mapped to iBUG order), and timing on a 1024² photo.
//!
//! `cargo run -p faceage --release --example landmark_bench -- [--data ../shared/data/fgnet]
//!  [--model /usr/share/dlib/shape_predictor_68_face_landmarks.dat] [--limit N] [--dump DIR]`
//!
//! `--dump DIR` writes, per image, the grey image (`NAME.pgm`) and `NAME.json` with the
//! rustface box, the dlib-framed box and the Rust predictions on it (plus the
//! prediction on the box around the manual landmarks), for scripts/check_landmarks_vs_dlib.py.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::landmarking::{detect_faces_gray, FaceBox, GrayImage, ShapePredictor, DEFAULT_MODEL_PATH};
use faceage::read_photo;
use faceage_formats::landmarks::{nme, read_fgnet_pts};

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

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let data = PathBuf::from(arg(&args, "--data").unwrap_or_else(|| "../shared/data/fgnet".into()));
    let model_path = arg(&args, "--model").unwrap_or_else(|| DEFAULT_MODEL_PATH.into());
    let limit: usize = arg(&args, "--limit").and_then(|s| s.parse().ok()).unwrap_or(usize::MAX);
    let dump = arg(&args, "--dump").map(PathBuf::from);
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
        let largest = faces.iter().max_by(|a, b| a.area().total_cmp(&b.area())).copied();
        let mut json =
            format!("{{\"manual_box\":{},\"on_manual_box\":{}", json_box(&manual_box), json_points(&on_manual_box));
        if let Some(face) = largest {
            n_found += 1;
            let framed = face.dlib_like();
            let t = Instant::now();
            let pred = predictor.predict_parts(&gray, &framed);
            t_predict += t.elapsed().as_secs_f64();
            n_nme += 1;
            nme_auto.push(nme(&pred, &truth));
            nme_auto_inner.push(nme_inner(&pred, &truth));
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
    println!(
        "NME on the box around the manual landmarks (inner 51 pts): mean {:.4} median {:.4}",
        mean(&nme_box),
        median(&mut nme_box.clone())
    );

    // 1024² timing: an FG-NET photo scaled up to 1024×1024.
    if let Some(first) = names.first() {
        let big = read_photo(first).expect("photo").resized(1024, 1024);
        let runs = 5;
        let (mut td, mut tp, mut tg) = (0.0, 0.0, 0.0);
        for _ in 0..runs {
            let t = Instant::now();
            let gray = GrayImage::from_linear(&big);
            tg += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let faces = detect_faces_gray(&gray).expect("detector");
            td += t.elapsed().as_secs_f64();
            let t = Instant::now();
            if let Some(f) = faces.first() {
                let _ = predictor.predict_parts(&gray, &f.dlib_like());
            }
            tp += t.elapsed().as_secs_f64();
        }
        let r = runs as f64;
        println!(
            "1024×1024: grey conversion {:.1} ms, detection {:.1} ms, prediction {:.2} ms, total {:.1} ms (goal 200 ms)",
            1e3 * tg / r,
            1e3 * td / r,
            1e3 * tp / r,
            1e3 * (tg + td + tp) / r
        );
    }
}
