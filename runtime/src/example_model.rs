//! A tiny synthetic model for trying the API and for testing programs that embed
//! faceage without shipping a real model: a 16 cm wide face-like height field with an
//! "identity" component (width) and an "age" component (the lower half sags), and
//! the landmark pixels of a frontal photo of it.

use faceage_formats::model::{AgeDirection, AgeModel, LinearModel, Model, ModelMeta, ReferenceMesh, Region};

use crate::render::Camera;

/// Grid side of the example face (vertices per row).
const GRID: usize = 41;

/// The example model: 41×41 vertices, 2 shape components, an age direction along the
/// second one (+1 σ = +20 years).
pub fn example_model() -> Model {
    let mut mean = Vec::with_capacity(3 * GRID * GRID);
    let mut width = Vec::with_capacity(3 * GRID * GRID);
    let mut sag = Vec::with_capacity(3 * GRID * GRID);
    for row in 0..GRID {
        for col in 0..GRID {
            let x = (col as f32 / (GRID - 1) as f32 - 0.5) * 16.0;
            let y = (0.5 - row as f32 / (GRID - 1) as f32) * 20.0;
            let z = 6.0 * (-(x * x) / 60.0 - (y * y) / 110.0).exp()
                + 2.0 * (-(x * x) / 2.0 - (y + 1.0).powi(2) / 6.0).exp();
            mean.extend([x, y, z]);
            width.extend([x, 0.0, 0.0]);
            let lower = (-y / 10.0).clamp(0.0, 1.0);
            sag.extend([0.0, -lower * lower, -0.3 * lower]);
        }
    }
    let mut components = Vec::new();
    let mut std_dev = Vec::new();
    for v in [width, sag] {
        let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
        components.extend(v.iter().map(|a| a / norm));
        // One σ moves the face by ~0.5 cm at its most displaced vertex.
        std_dev.push(0.5 * norm / v.iter().fold(0.0f32, |m, a| m.max(a.abs())));
    }
    let mut triangles = Vec::new();
    for row in 0..GRID - 1 {
        for col in 0..GRID - 1 {
            let i = (row * GRID + col) as u32;
            let g = GRID as u32;
            triangles.push([i, i + g, i + 1]);
            triangles.push([i + 1, i + g, i + g + 1]);
        }
    }
    let uvs = (0..GRID * GRID)
        .map(|i| [(i % GRID) as f32 / (GRID - 1) as f32, (i / GRID) as f32 / (GRID - 1) as f32])
        .collect();
    // 68 landmarks spread over the inner face (not anatomical: the example has no anatomy).
    let landmarks = (0..68).map(|l| ((8 + (l / 9) * 3) * GRID + 8 + (l % 9) * 3) as u32).collect();
    let vertex_count = (GRID * GRID) as u32;
    Model {
        meta: ModelMeta {
            producer: format!("faceage {} example model", env!("CARGO_PKG_VERSION")),
            source: "synthetic".into(),
            units: "cm".into(),
            scan_count: 0,
            seed: None,
        },
        mesh: ReferenceMesh {
            vertex_count,
            uv_triangles: triangles.clone(),
            triangles,
            uvs,
            landmarks,
            regions: vec![Region { name: "skin".into(), vertices: (0..vertex_count).collect() }],
        },
        shape: LinearModel { dim: 3 * vertex_count, mean, components, std_dev },
        expression: None,
        texture: None,
        age: Some(AgeModel {
            shape: AgeDirection {
                omega: vec![0.0, 20.0],
                intercept: 40.0,
                lambda: 0.0,
                loo_mae: 0.0,
                loo_curve: vec![],
            },
            texture: None,
        }),
        prt: None,
        details: None,
        detail_contrast: None,
    }
}

/// The landmark pixels of the example model's mean face photographed frontally from
/// 60 cm on a `size × size` image.
pub fn example_landmarks(model: &Model, size: u32) -> Vec<[f32; 2]> {
    let camera = Camera::frontal(60.0, 2.0 * size as f32, size, size);
    model
        .mesh
        .landmarks
        .iter()
        .map(|&v| {
            let o = 3 * v as usize;
            let m = &model.shape.mean;
            let p = camera.project([m[o], m[o + 1], m[o + 2]]);
            [p[0], p[1]]
        })
        .collect()
}
