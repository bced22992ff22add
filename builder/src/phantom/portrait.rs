//! The demo input: a held-out phantom subject photographed as a portrait — perspective
//! camera, a key light and ambient light, a textured background — with its 68
//! landmarks and true age, so that `faceage age` has something to work on out of the box.

use std::path::Path;

use faceage::render::{rasterize, vertex_normals, Camera, ShLight};
use faceage::write_png;
use faceage_formats::container::write_atomically;
use faceage_formats::image::LinearImage;
use faceage_formats::landmarks::write_pts;
use nalgebra::{Rotation3, Vector3};
use rayon::prelude::*;

use super::fields::{fbm3, key, purpose};
use super::population::Generator;
use crate::BuildError;

/// Index of the held-out portrait subject: outside every population's range.
pub const PORTRAIT_SUBJECT: u64 = u64::MAX - 1;

/// How the portrait is taken.
#[derive(Clone, Debug)]
pub struct PortraitOptions {
    /// Side of the square photo, pixels.
    pub size: u32,
    /// True age of the subject.
    pub age: f32,
    /// Head turn to the camera's left (degrees) and nod down.
    pub yaw_degrees: f32,
    pub pitch_degrees: f32,
    /// Camera distance from the head centre, cm (a portrait lens at 1 m).
    pub distance_cm: f32,
}

impl Default for PortraitOptions {
    fn default() -> Self {
        Self { size: 1024, age: 35.0, yaw_degrees: 12.0, pitch_degrees: 4.0, distance_cm: 100.0 }
    }
}

/// The camera of the portrait: the head fills about 60% of the frame height.
pub fn portrait_camera(options: &PortraitOptions) -> Camera {
    let size = options.size;
    let head_height_cm = 24.0;
    let focal = 0.6 * size as f32 * options.distance_cm / head_height_cm;
    let mut camera = Camera::frontal(options.distance_cm, focal, size, size);
    let turn = Rotation3::from_euler_angles(options.pitch_degrees.to_radians(), options.yaw_degrees.to_radians(), 0.0);
    camera.rotation *= turn.matrix();
    camera.translation = Vector3::new(0.0, 0.0, options.distance_cm);
    camera
}

/// Renders the held-out subject and writes `portrait.png`, `portrait.pts` and
/// `portrait.json` (true age, seed, subject index) into `dir`.
pub fn render_portrait(generator: &Generator, dir: &Path, options: &PortraitOptions) -> Result<(), BuildError> {
    let subject = generator.subject(PORTRAIT_SUBJECT, Some(options.age));
    let (texture, _, _) = generator.texture(&subject)?;
    let camera = portrait_camera(options);
    let image = render(generator, &subject.positions, &texture, &camera);
    let landmarks: Vec<[f32; 2]> = generator
        .head
        .mesh
        .landmarks
        .iter()
        .map(|&v| {
            let p = camera.project(subject.positions[v as usize]);
            [p[0], p[1]]
        })
        .collect();
    write_png(&dir.join("portrait.png"), &image).map_err(|e| BuildError::Invalid(e.to_string()))?;
    write_pts(&dir.join("portrait.pts"), &landmarks)?;
    let json = serde_json::json!({
        "age": options.age,
        "seed": generator.seed,
        "subject": PORTRAIT_SUBJECT,
        "image": "portrait.png",
        "landmarks": "portrait.pts",
        "yaw_degrees": options.yaw_degrees,
        "pitch_degrees": options.pitch_degrees,
    });
    let bytes = serde_json::to_vec_pretty(&json).map_err(|e| BuildError::Invalid(e.to_string()))?;
    write_atomically(&dir.join("portrait.json"), |w| std::io::Write::write_all(w, &bytes))?;
    Ok(())
}

/// Lambertian render of the textured head over a soft background.
pub fn render(generator: &Generator, positions: &[[f32; 3]], texture: &LinearImage, camera: &Camera) -> LinearImage {
    let mesh = &generator.head.mesh;
    let (w, h) = (camera.width, camera.height);
    let screen = camera.project_all(positions);
    let raster = rasterize(&screen, &mesh.triangles, w, h, true);
    let normals = vertex_normals(positions, &mesh.triangles);
    // Key light from the upper left of the camera, plus sky-like ambient. The texture
    // already carries ambient occlusion, as a scan under ambient light would.
    let light = ShLight::directional([0.45, 0.5, 0.75], [2.2, 2.1, 2.0]).add(&ShLight::ambient([0.3, 0.31, 0.33]));
    let background_key = key(generator.seed, PORTRAIT_SUBJECT, purpose::BACKGROUND);
    let mut image = LinearImage::filled(w, h, [0.0; 3]);
    image.pixels.par_chunks_mut(w as usize).enumerate().for_each(|(y, row)| {
        for (x, pixel) in row.iter_mut().enumerate() {
            let i = y * w as usize + x;
            *pixel = match raster.interpolate(i, &mesh.triangles, &normals) {
                Some(n) => {
                    let uv = uv_at(mesh, &raster, i);
                    let albedo = texture.sample_bilinear(uv[0] * texture.width as f32, uv[1] * texture.height as f32);
                    let s = light.shade(unit(n));
                    [albedo[0] * s[0], albedo[1] * s[1], albedo[2] * s[2]]
                }
                None => {
                    let (u, v) = (x as f32 / w as f32, y as f32 / h as f32);
                    let n = fbm3(background_key, [u * 10.0, v * 10.0, 0.0], 1.0, 4);
                    let base = 0.16 + 0.1 * v + 0.02 * n;
                    [base * 0.85, base * 0.95, base * 1.1]
                }
            };
        }
    });
    image
}

fn uv_at(mesh: &faceage_formats::model::ReferenceMesh, raster: &faceage::render::Raster, i: usize) -> [f32; 2] {
    let t = raster.triangle[i] as usize;
    let w = raster.bary[i];
    let mut uv = [0.0f32; 2];
    for (c, wc) in mesh.uv_triangles[t].iter().zip(w) {
        let p = mesh.uvs[*c as usize];
        uv[0] += wc * p[0];
        uv[1] += wc * p[1];
    }
    uv
}

fn unit(v: [f32; 3]) -> [f32; 3] {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt().max(1e-12);
    [v[0] / n, v[1] / n, v[2] / n]
}
