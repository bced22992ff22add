//! Delighting of scan textures (eq 4.7): scans are lit by ambient light, so their
//! textures carry the ambient shading of self-occlusion. Under ambient light the
//! rendering with shadowing is `R_s = a · s` and without `R_s̄ = a`, where
//! `s = t_0 / t_0,open = √(4π) t_0` is the ambient shading of the transfer; eq 4.7's
//! difference `I − (R_s − R_s̄)` with the albedo `a` the texture itself implies is the
//! division `I / s`, done in linear colour.

use super::bake::{bake_ambient, BakeOptions, Transfer};
use crate::error::BuildError;
use crate::phantom::fields::key;
use crate::phantom::texels::TexelMap;
use faceage_formats::image::LinearImage;
use faceage_formats::scan::{load_mesh, load_texture, ScanFolder};
use indicatif::ProgressBar;

/// Shading below this is treated as this (a fully occluded texel cannot be recovered;
/// dividing by ~0 would only amplify noise).
pub const MIN_SHADING: f32 = 0.05;

/// Default rays per vertex of the build's delighting: the ambient shading is smooth and
/// is averaged again by interpolation, so few rays suffice (see the build test's sweep).
pub const DEFAULT_DELIGHT_RAYS: usize = 64;
/// Purpose tag of the delighting's random streams (per scan).
const PURPOSE_DELIGHT: u64 = 0x4445_4c00;

/// How scan textures are delit.
#[derive(Clone, Debug, PartialEq)]
pub struct DelightOptions {
    pub rays_per_vertex: usize,
    pub seed: u64,
}

impl Default for DelightOptions {
    fn default() -> Self {
        Self { rays_per_vertex: DEFAULT_DELIGHT_RAYS, seed: 1 }
    }
}

/// Per vertex, the ambient shading of a mesh of the reference's topology, traced
/// against the mesh itself. Shading under ambient light is invariant to a similarity
/// transform, so the scan's own (unaligned) pose gives the same result as the aligned one.
/// `stream` separates the random directions of different meshes.
pub fn mesh_ambient_shading(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    options: &DelightOptions,
    stream: u64,
    progress: Option<&ProgressBar>,
) -> Result<Vec<f32>, BuildError> {
    let bake =
        BakeOptions { rays_per_vertex: options.rays_per_vertex, seed: key(options.seed, stream, PURPOSE_DELIGHT) };
    bake_ambient(positions, triangles, &bake, progress)
}

/// The reference's UV layout rasterized at `width × height` (texture space of the scans).
pub fn texel_map(folder: &ScanFolder, width: u32, height: u32) -> Result<TexelMap, BuildError> {
    TexelMap::new(&folder.reference.mesh, &folder.reference.positions, width, height)
}

/// Delights `texture` (in the reference's UV layout, `map` at its size) by per-vertex
/// ambient shading.
pub fn delight_by_vertex_shading(
    texture: &LinearImage,
    map: &TexelMap,
    per_vertex: &[f32],
) -> Result<LinearImage, BuildError> {
    if (map.width, map.height) != (texture.width, texture.height) {
        return Err(BuildError::Invalid(format!(
            "delighting: a {}×{} texel map for a {}×{} texture",
            map.width, map.height, texture.width, texture.height
        )));
    }
    let mut s = map.interpolate_scalar(per_vertex);
    map.pad(&mut s);
    delight(texture, &s)
}

/// Scan `scan_index`'s `texture` (as loaded, in the reference's UV layout) with the
/// ambient shading of the scan's own mesh divided out: what the build's texture PCA
/// sees, before resampling. `map` is used when it has the texture's size.
pub fn delight_scan(
    folder: &ScanFolder,
    scan_index: usize,
    texture: &LinearImage,
    options: &DelightOptions,
    map: Option<&TexelMap>,
    progress: Option<&ProgressBar>,
) -> Result<LinearImage, BuildError> {
    let scan = folder.scans.get(scan_index).ok_or_else(|| {
        BuildError::Invalid(format!("delighting: scan {scan_index} of a folder of {}", folder.scans.len()))
    })?;
    let mesh = &folder.reference.mesh;
    let positions = load_mesh(&folder.path_of(&scan.mesh), mesh.vertex_count as usize)?;
    let shading = mesh_ambient_shading(&positions, &mesh.triangles, options, scan_index as u64, progress)?;
    match map {
        Some(m) if (m.width, m.height) == (texture.width, texture.height) => {
            delight_by_vertex_shading(texture, m, &shading)
        }
        _ => delight_by_vertex_shading(texture, &texel_map(folder, texture.width, texture.height)?, &shading),
    }
}

/// Scan `scan_index`'s texture at its own resolution, delit as the build delights it
/// (for the donors).
pub fn delit_texture(
    folder: &ScanFolder,
    scan_index: usize,
    options: &DelightOptions,
) -> Result<LinearImage, BuildError> {
    let scan = folder.scans.get(scan_index).ok_or_else(|| {
        BuildError::Invalid(format!("delighting: scan {scan_index} of a folder of {}", folder.scans.len()))
    })?;
    let texture = load_texture(&folder.path_of(&scan.texture))?;
    delight_scan(folder, scan_index, &texture, options, None, None)
}

/// Per vertex, the shading under unit ambient light relative to an unoccluded vertex.
pub fn ambient_shading(transfer: &[Transfer]) -> Vec<f32> {
    let l0 = (4.0 * std::f32::consts::PI).sqrt();
    transfer.iter().map(|t| t[0] * l0).collect()
}

/// Per texel ambient shading (interpolated, padded like the textures are).
pub fn ambient_shading_texels(map: &TexelMap, transfer: &[Transfer]) -> Vec<f32> {
    let mut s = map.interpolate_scalar(&ambient_shading(transfer));
    map.pad(&mut s);
    s
}

/// Divides the ambient self-occlusion shading out of a linear-RGB texture.
pub fn delight(texture: &LinearImage, ambient_shading_per_texel: &[f32]) -> Result<LinearImage, BuildError> {
    if ambient_shading_per_texel.len() != texture.pixels.len() {
        return Err(BuildError::Invalid(format!(
            "delighting: {} shading values for a {}×{} texture",
            ambient_shading_per_texel.len(),
            texture.width,
            texture.height
        )));
    }
    let pixels = texture
        .pixels
        .iter()
        .zip(ambient_shading_per_texel)
        .map(|(p, &s)| {
            let s = if s.is_finite() { s.max(MIN_SHADING) } else { 1.0 };
            p.map(|v| v / s)
        })
        .collect();
    Ok(LinearImage { width: texture.width, height: texture.height, pixels })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::phantom::population::Generator;
    use crate::prt::bake::{bake_transfer, BakeOptions};

    fn correlation(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().map(|&v| v as f64).sum::<f64>() / n, b.iter().map(|&v| v as f64).sum::<f64>() / n);
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (&x, &y) in a.iter().zip(b) {
            let (x, y) = (x as f64 - ma, y as f64 - mb);
            sab += x * y;
            saa += x * x;
            sbb += y * y;
        }
        (sab / (saa * sbb).sqrt()) as f32
    }

    #[test]
    fn delighting_a_phantom_texture_removes_the_baked_in_occlusion() {
        let generator = Generator::new(5, 128, 4, 64).unwrap();
        let subject = generator.subject(2, None);
        let (texture, _, _) = generator.texture(&subject).unwrap();
        let true_ao = generator.occlusion(&subject.positions, subject.index).unwrap();
        let transfer = bake_transfer(
            &subject.positions,
            &generator.head.mesh.triangles,
            &BakeOptions { rays_per_vertex: 256, seed: 77 },
            None,
        )
        .unwrap();
        let delit = delight(&texture, &ambient_shading_texels(&generator.map, &transfer)).unwrap();
        let covered: Vec<usize> =
            generator.map.covered.iter().map(|&i| i as usize).filter(|&i| true_ao[i] > MIN_SHADING).collect();
        let lum = |p: [f32; 3]| 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2];
        let ao: Vec<f32> = covered.iter().map(|&i| true_ao[i]).collect();
        let tex: Vec<f32> = covered.iter().map(|&i| lum(texture.pixels[i])).collect();
        let del: Vec<f32> = covered.iter().map(|&i| lum(delit.pixels[i])).collect();
        let albedo: Vec<f32> = covered.iter().map(|&i| lum(texture.pixels[i]) / true_ao[i]).collect();
        // The residual of delighting relative to the true albedo.
        let residual: Vec<f32> = del.iter().zip(&albedo).map(|(d, a)| d / a).collect();
        let (c_tex, c_del, c_alb, c_res) =
            (correlation(&tex, &ao), correlation(&del, &ao), correlation(&albedo, &ao), correlation(&residual, &ao));
        eprintln!("corr with true AO: texture {c_tex:.3}, delit {c_del:.3}, albedo {c_alb:.3}, residual {c_res:.3}");
        assert!(c_tex - c_alb > 0.2, "the phantom texture should carry occlusion: {c_tex} vs albedo {c_alb}");
        assert!((c_del - c_alb).abs() < 0.05, "delit {c_del} vs albedo {c_alb}");
        assert!(c_res.abs() < 0.1, "residual correlation {c_res}");
    }

    #[test]
    fn delight_checks_sizes_and_floors() {
        let t = LinearImage::filled(2, 1, [0.5; 3]);
        assert!(delight(&t, &[1.0]).is_err());
        let d = delight(&t, &[0.5, 0.0]).unwrap();
        assert_eq!(d.pixels[0], [1.0; 3]);
        assert_eq!(d.pixels[1], [0.5 / MIN_SHADING; 3]);
    }
}
