//! Save/load throughput of the model file.
//!
//! `cargo run --release -p faceage-formats --example load_bench [-- DIR]`
//!
//! Builds a ~110 MB model (shape 3×26719 with 100 components, texture 256×256×3
//! with 100 components), saves and loads it several times and prints the median
//! throughput, next to a plain `std::fs::read` of the same file as a baseline.

use std::path::PathBuf;
use std::time::Instant;

use faceage_formats::container::{load_model, save_model};
use faceage_formats::model::*;

/// Deterministic values in [-1, 1) (a 64-bit LCG), so the file has realistic entropy.
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

fn linear(dim: usize, k: usize, seed: u64) -> LinearModel {
    LinearModel {
        dim: dim as u32,
        mean: values(dim, seed),
        components: values(dim * k, seed + 1),
        std_dev: values(k, seed + 2),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let vertices = 26_719usize;
    let (tw, th) = (256usize, 256usize);
    let triangles: Vec<[u32; 3]> = (0..(2 * vertices - 4) as u32)
        .map(|i| [i % vertices as u32, (i + 1) % vertices as u32, (i + 2) % vertices as u32])
        .collect();
    let model = Model {
        meta: ModelMeta {
            producer: "load_bench".into(),
            source: "synthetic".into(),
            units: "cm".into(),
            scan_count: 200,
            seed: Some(7),
        },
        mesh: ReferenceMesh {
            vertex_count: vertices as u32,
            uv_triangles: triangles.clone(),
            triangles,
            uvs: values(2 * vertices, 3).chunks_exact(2).map(|c| [c[0], c[1]]).collect(),
            landmarks: (0..68).map(|i| i * 300).collect(),
            regions: vec![Region { name: "skin".into(), vertices: (0..vertices as u32).collect() }],
        },
        shape: linear(3 * vertices, 100, 10),
        expression: Some(linear(3 * vertices, 20, 20)),
        texture: Some(TextureModel {
            width: tw as u32,
            height: th as u32,
            linear: linear(tw * th * 3, 100, 30),
            coverage: vec![1; tw * th],
        }),
        age: Some(AgeModel {
            shape: AgeDirection {
                omega: values(100, 40),
                intercept: 40.0,
                lambda: 0.1,
                loo_mae: 5.0,
                loo_curve: vec![(0.1, 5.0), (1.0, 6.0)],
            },
            texture: None,
        }),
        prt: None,
        details: None,
        detail_contrast: None,
    };

    let dir = match std::env::args().nth(1) {
        Some(d) => PathBuf::from(d),
        None => std::env::temp_dir(),
    };
    let path = dir.join(format!("faceage_load_bench_{}.fam", std::process::id()));
    let runs = 5;

    let mut save = Vec::new();
    for _ in 0..runs {
        let t = Instant::now();
        save_model(&model, &path)?;
        save.push(t.elapsed().as_secs_f64());
    }
    let size = std::fs::metadata(&path)?.len() as f64;
    let mb = size / 1e6;

    let (mut load, mut read) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let t = Instant::now();
        let bytes = std::fs::read(&path)?;
        read.push(t.elapsed().as_secs_f64());
        drop(bytes);
        let t = Instant::now();
        let loaded = load_model(&path)?;
        load.push(t.elapsed().as_secs_f64());
        assert!(loaded == model, "loaded model differs from the saved one");
    }
    std::fs::remove_file(&path)?;

    let (save, load, read) = (median(save), median(load), median(read));
    println!("file size          : {mb:.1} MB ({size} bytes)");
    println!("save (median of {runs}) : {:.0} ms, {:.0} MB/s (includes fsync)", save * 1e3, mb / save);
    println!("load (median of {runs}) : {:.0} ms, {:.0} MB/s", load * 1e3, mb / load);
    println!("std::fs::read      : {:.0} ms, {:.0} MB/s (baseline)", read * 1e3, mb / read);
    println!("load / read        : {:.2} of the baseline throughput", read / load);
    Ok(())
}
