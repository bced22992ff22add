//! Times the multigrid warp-field extension against the plain CG baseline on a
//! 1024×1024 photo with a face-like known ellipse (~35% of the image) holding a smooth
//! field of a few pixels, both to relative residual 1e-5 (goal: ≥ 20× faster).
//!
//! `cargo run -p faceage --release --example laplace_bench`

use std::time::Instant;

use faceage::warp::{conjugate_gradient_baseline, extend_warp_field, DisplacementField, LaplaceOptions};

const SIZE: u32 = 1024;
const TOLERANCE: f32 = 1e-5;

fn main() {
    let (field, known) = face_case(SIZE, SIZE);
    let coverage = known.iter().filter(|&&k| k).count() as f64 / known.len() as f64;
    println!("{SIZE}×{SIZE}, known ellipse covers {:.1}% of the image", 100.0 * coverage);

    let options = LaplaceOptions { tolerance: TOLERANCE, max_cycles: 50 };
    let mut runs = Vec::new();
    for _ in 0..3 {
        let clock = Instant::now();
        let result = extend_warp_field(&field, &known, &options);
        let seconds = clock.elapsed().as_secs_f64();
        match result {
            Ok((out, stats)) => runs.push((seconds, out, stats)),
            Err(e) => {
                eprintln!("multigrid failed: {e}");
                std::process::exit(1);
            }
        }
    }
    runs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mg_seconds, mg_field, mg_stats) = &runs[1];
    let times: Vec<String> = runs.iter().map(|r| format!("{:.3}", r.0)).collect();
    println!(
        "multigrid: median {mg_seconds:.3} s of [{}] s, {} cycles, relative residual {:.3e}",
        times.join(", "),
        mg_stats.cycles,
        mg_stats.relative_residual
    );

    let clock = Instant::now();
    let (cg_field, cg_stats) = match conjugate_gradient_baseline(&field, &known, TOLERANCE, 100_000) {
        Ok(result) => result,
        Err(e) => {
            eprintln!("CG failed: {e}");
            std::process::exit(1);
        }
    };
    let cg_seconds = clock.elapsed().as_secs_f64();
    println!(
        "CG baseline: {cg_seconds:.3} s, {} iterations (per channel, max), relative residual {:.3e}",
        cg_stats.cycles, cg_stats.relative_residual
    );

    let max_diff = mg_field
        .dx
        .iter()
        .zip(&cg_field.dx)
        .chain(mg_field.dy.iter().zip(&cg_field.dy))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    let max_field = mg_field.dx.iter().chain(&mg_field.dy).map(|v| v.abs()).fold(0.0f32, f32::max);
    println!("max |multigrid − CG| = {max_diff:.2e} px (field up to {max_field:.2} px)");
    println!("speed-up: {:.1}× (goal ≥ 20×)", cg_seconds / mg_seconds);
}

/// A face-like ellipse (semi-axes 0.29 w × 0.38 h) holding a smooth field of a few
/// pixels, the kind of displacement a rendered age change gives.
fn face_case(w: u32, h: u32) -> (DisplacementField, Vec<bool>) {
    let mut field = DisplacementField::zeros(w, h);
    let mut known = vec![false; field.len()];
    let (cx, cy) = (w as f32 * 0.5, h as f32 * 0.48);
    let (ax, ay) = (w as f32 * 0.293, h as f32 * 0.38);
    for y in 0..h {
        for x in 0..w {
            let (u, v) = ((x as f32 - cx) / ax, (y as f32 - cy) / ay);
            if u * u + v * v <= 1.0 {
                let i = (y * w + x) as usize;
                known[i] = true;
                // Jowls sag and widen, the chin drops: a few pixels, smooth.
                field.dx[i] = 2.5 * u * (0.5 + v).max(0.0) + 0.4 * (3.0 * v).sin();
                field.dy[i] = 3.0 * (0.5 * (v + 1.0)).powi(2) - 0.8 * u * u;
            }
        }
    }
    (field, known)
}
