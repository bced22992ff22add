//! How well the landmark fit explains a folder of iBUG landmark files, by landmark group
//! and by the fitted head turn: which points a model (or a landmark convention) fits worst.
//!
//! `cargo run --release -p faceage --example fit_residuals -- MODEL PTS_DIR [IMAGE_DIR]`
//!
//! Each `NAME.pts` in `PTS_DIR` is fitted on the photo `IMAGE_DIR/NAME.JPG` (only its size
//! is read; default `../shared/data/fgnet/images`). The photos are sorted by the fitted
//! |yaw| and cut into four equal groups; each line gives a group's mean |yaw|, its mean
//! landmark RMS and the RMS per landmark group, in pixels.

use std::path::{Path, PathBuf};

use faceage::fit::{fit_landmarks, FitOptions};
use faceage::model_space::fitted_positions;

const GROUPS: [(&str, std::ops::Range<usize>); 6] = [
    ("jaw", 0..17),
    ("brows", 17..27),
    ("nose", 27..36),
    ("eyes", 36..48),
    ("outer lip", 48..60),
    ("inner lip", 60..68),
];

/// One photo's fit: |yaw| in degrees, landmark RMS and RMS per group in pixels.
struct Residuals {
    yaw: f32,
    rms: f32,
    per_group: Vec<f32>,
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(model_path), Some(pts_dir)) = (args.first(), args.get(1)) else {
        return Err("usage: fit_residuals MODEL PTS_DIR [IMAGE_DIR]".into());
    };
    let images = PathBuf::from(args.get(2).map_or("../shared/data/fgnet/images", String::as_str));
    let model = faceage::load_model(Path::new(model_path))?;
    let mut rows: Vec<Residuals> = Vec::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(pts_dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "pts"))
        .collect();
    files.sort();
    for pts in files {
        let landmarks = faceage::read_pts(&pts)?;
        let stem = pts.file_stem().and_then(|s| s.to_str()).ok_or("file name not UTF-8")?;
        let photo = images.join(format!("{stem}.JPG"));
        let (w, h) = image::image_dimensions(&photo).map_err(|e| format!("{}: {e}", photo.display()))?;
        let fit = fit_landmarks(&model, &landmarks, w, h, &FitOptions::default())?;
        let positions = fitted_positions(&model, &fit.shape_coefficients, &fit.expression_coefficients);
        let projected: Vec<[f32; 3]> =
            model.mesh.landmarks.iter().map(|&v| fit.camera.project(positions[v as usize])).collect();
        let yaw = (-fit.camera.rotation[(2, 0)]).clamp(-1.0, 1.0).asin().to_degrees();
        let per_group: Vec<f32> = GROUPS
            .iter()
            .map(|(_, range)| {
                let sum: f32 = range
                    .clone()
                    .map(|i| (projected[i][0] - landmarks[i][0]).powi(2) + (projected[i][1] - landmarks[i][1]).powi(2))
                    .sum();
                (sum / range.len() as f32).sqrt()
            })
            .collect();
        rows.push(Residuals { yaw: yaw.abs(), rms: fit.rms_px, per_group });
    }
    if rows.is_empty() {
        return Err(format!("no .pts files in {pts_dir}").into());
    }
    rows.sort_by(|a, b| a.yaw.total_cmp(&b.yaw));
    for chunk in rows.chunks(rows.len().div_ceil(4)) {
        let n = chunk.len() as f32;
        let mean = |f: &dyn Fn(&Residuals) -> f32| chunk.iter().map(f).sum::<f32>() / n;
        let groups: Vec<String> = GROUPS
            .iter()
            .enumerate()
            .map(|(k, (name, _))| format!("{name} {:.2}", mean(&|r| r.per_group[k])))
            .collect();
        println!(
            "|yaw| {:5.1}°, {} photos: RMS {:.2} px; {}",
            mean(&|r| r.yaw),
            chunk.len(),
            mean(&|r| r.rms),
            groups.join(", ")
        );
    }
    Ok(())
}
