//! UV texture extraction from a fitted photo (thesis §3.3, "2D images as a source"): for
//! every texel of the model's UV layout, the point of the fitted shape it maps to is
//! projected into the photo and sampled there, with a weight that says how well the
//! photo sees it (visibility, foreshortening, distance from the silhouette).

use crate::blur::gaussian_blur_rows_at;
use crate::fit_photo::lattice_pixels;
use crate::render::{rasterize, rasterize_drawn, rasterize_uv, vertex_normals, Camera, Raster, ShLight, NO_TRIANGLE};
use crate::shading::estimate_light;
use crate::AgeError;
use faceage_formats::image::{BilinearTaps, LinearImage};
use faceage_formats::model::Model;
use rayon::prelude::*;

/// A texture seen in one photo.
#[derive(Clone, Debug)]
pub struct ExtractedTexture {
    /// `size × size` UV image in linear RGB (delit when a light was given); 0 where unseen.
    pub image: LinearImage,
    /// Per texel confidence in [0, 1]: 0 where hidden, off the layout or off the photo.
    pub weight: Vec<f32>,
}

/// Depth tolerance of the visibility test, as a fraction of the shape's bounding-box
/// diagonal: the z-buffer samples pixel centres, the texel point lies anywhere in the pixel.
const DEPTH_TOLERANCE: f32 = 0.01;
/// Width of the fade towards the silhouette and depth edges, as a fraction of the face's
/// on-screen size: photo colours there mix face and background (or nose and cheek).
const FADE_FRACTION: f32 = 0.03;
/// A depth jump between neighbouring pixels larger than this fraction of the diagonal is
/// an occlusion edge.
const DEPTH_EDGE: f32 = 0.03;
/// Shading below this fraction of the light's mean (per channel: a sepia print has little
/// blue everywhere) is too dark to divide out reliably.
const MIN_SHADING: f32 = 0.25;

/// Extracts the `size × size` UV texture of the fitted face (vertex positions `face`, e.g.
/// [`crate::model_space::fitted_positions`] of a [`crate::fit::LandmarkFit`], expression
/// included) seen through `camera` from `photo`.
/// With `light` (model-frame SH, as the runtime estimates it), colours are divided by the
/// fitted shading, so the texture is an albedo in the light's units.
pub fn extract_texture(
    model: &Model,
    photo: &LinearImage,
    camera: &Camera,
    face: &[[f32; 3]],
    size: u32,
    light: Option<&ShLight>,
) -> ExtractedTexture {
    let n_texels = size as usize * size as usize;
    let mut image = LinearImage { width: size, height: size, pixels: vec![[0.0; 3]; n_texels] };
    let mut weight = vec![0.0f32; n_texels];
    let mesh = &model.mesh;
    let shape = face;
    if size == 0 || photo.width == 0 || photo.height == 0 || shape.is_empty() {
        return ExtractedTexture { image, weight };
    }
    let triangles = &mesh.triangles;
    if triangles.iter().flatten().any(|&v| v as usize >= shape.len())
        || mesh.uv_triangles.len() != triangles.len()
        || mesh.uv_triangles.iter().flatten().any(|&v| v as usize >= mesh.uvs.len())
    {
        return ExtractedTexture { image, weight }; // inconsistent mesh: nothing is seen
    }
    let normals = vertex_normals(shape, triangles);
    let screen = camera.project_all(shape);
    let (w, h) = (photo.width, photo.height);
    // A pixel round what the triangles draw, so that its edges and their fade come out as
    // on the whole photo.
    let raster = rasterize_drawn(&screen, triangles, w, h, true);
    let diagonal = bounding_diagonal(shape);
    let tolerance = DEPTH_TOLERANCE * diagonal;
    let fade = edge_fade(&raster, DEPTH_EDGE * diagonal);
    let uv = rasterize_uv(&mesh.uvs, &mesh.uv_triangles, size, size);
    // Camera centre in model space: p_cam = R p + t = 0  ⇒  p = −Rᵀ t.
    let centre = -(camera.rotation.transpose() * camera.translation);
    let centre = [centre.x, centre.y, centre.z];
    // Mean shading over all normals is the band-0 term.
    let floor = light.map(|l| l.coefficients[0].map(|c| MIN_SHADING * 0.282_094_8 * c));

    // How the camera sees texel `i`'s surface point; None when it faces away or falls
    // off the photo.
    let view = |i: usize| -> Option<TexelView> {
        let t = uv.triangle[i];
        if t == NO_TRIANGLE {
            return None;
        }
        let corners = triangles[t as usize];
        let b = uv.bary[i];
        let mut p = [0.0f32; 3];
        let mut n = [0.0f32; 3];
        for (&c, &bc) in corners.iter().zip(&b) {
            for k in 0..3 {
                p[k] += bc * shape[c as usize][k];
                n[k] += bc * normals[c as usize][k];
            }
        }
        let n = normalize(n);
        let to_camera = normalize([centre[0] - p[0], centre[1] - p[1], centre[2] - p[2]]);
        let facing = n[0] * to_camera[0] + n[1] * to_camera[1] + n[2] * to_camera[2];
        let [x, y, z] = camera.project(p);
        let on_photo =
            x.is_finite() && y.is_finite() && z > 0.0 && x >= 0.0 && y >= 0.0 && x < w as f32 && y < h as f32;
        (facing > 0.0 && on_photo).then_some(TexelView { triangle: t, normal: n, facing, pixel: [x, y, z] })
    };
    let views: Vec<Option<TexelView>> = (0..n_texels).into_par_iter().map(view).collect();
    let source = Prefiltered::new(photo, &views, size as usize);

    image.pixels.par_chunks_mut(size as usize).zip(weight.par_chunks_mut(size as usize)).enumerate().for_each(
        |(row, (colours, weights))| {
            for (col, (colour, wt)) in colours.iter_mut().zip(weights.iter_mut()).enumerate() {
                let Some(TexelView { triangle: t, normal: n, facing, pixel: [x, y, z] }) =
                    views[row * size as usize + col]
                else {
                    continue;
                };
                // Off the raster nothing is drawn.
                let Some(pixel) = raster.pixel_index(x as u32, y as u32) else {
                    continue;
                };
                let seen =
                    raster.triangle[pixel] == t || (raster.covered(pixel) && raster.depth[pixel] + tolerance >= z);
                if !seen {
                    continue;
                }
                let mut c = source.sample(row * size as usize + col, x, y);
                if let (Some(light), Some(floor)) = (light, floor) {
                    let s = light.shade(n);
                    if s.iter().zip(&floor).any(|(&v, &f)| !(v > f && v > 0.0)) {
                        continue;
                    }
                    for k in 0..3 {
                        c[k] /= s[k];
                    }
                }
                *colour = c;
                *wt = facing * fade[pixel];
            }
        },
    );
    ExtractedTexture { image, weight }
}

/// How the camera sees a texel's surface point.
#[derive(Clone, Copy)]
struct TexelView {
    triangle: u32,
    normal: [f32; 3],
    /// Cosine between the normal and the direction to the camera (> 0).
    facing: f32,
    /// Pixel position and depth.
    pixel: [f32; 3],
}

/// Pixels per texel up to which the photo is read as it is (bilinear reads, a tent two
/// pixels wide). FG-NET's faces have 1.2–2.8 at 256² (median 1.9) and at most 1.2 at 512².
/// Prefiltering from 2 pixels on (a third of FG-NET's training photos at 256²) made the
/// photo model's outputs measure 0.18 ± 0.07 years of MAE worse on all 171 test photos
/// (a blur of the texture age direction in UV had measured worse too), so it starts where
/// aliasing is stronger than anything FG-NET has.
const PREFILTER_FROM_PX: f32 = 3.0;

/// Rows of the photo's face blurred at a time for [`Prefiltered`]: a band's buffers, not
/// the face's (on a 24-megapixel photo the whole face's took 490 MB).
const BLUR_BAND_ROWS: usize = 128;

/// The photo as the texels read it. Where one texel spans more than
/// [`PREFILTER_FROM_PX`] pixels (a 12-megapixel portrait has about 7 at 512²), point
/// reads would alias pores, noise and JPEG blocks into texel-sized speckle, so the face's
/// part of the photo is low-passed first: a Gaussian of σ = ½·√(f² − 9) px for f pixels
/// per texel (the median over the texels), which tends to half a texel.
enum Prefiltered<'a> {
    Photo(&'a LinearImage),
    /// The low-passed photo read bilinearly at each texel's pixel, by texel.
    Read(Vec<[f32; 3]>),
}

impl<'a> Prefiltered<'a> {
    fn new(photo: &'a LinearImage, views: &[Option<TexelView>], size: usize) -> Self {
        let at = |i: usize| views[i].map(|v| [v.pixel[0], v.pixel[1]]);
        let mut footprints: Vec<f32> = (0..views.len())
            .filter(|&i| i % size + 1 < size && i + size < views.len())
            .filter_map(|i| {
                let (a, right, down) = (at(i)?, at(i + 1)?, at(i + size)?);
                let (u, v) = ([right[0] - a[0], right[1] - a[1]], [down[0] - a[0], down[1] - a[1]]);
                Some((u[0] * v[1] - u[1] * v[0]).abs().sqrt())
            })
            .collect();
        if footprints.is_empty() {
            return Self::Photo(photo);
        }
        let middle = footprints.len() / 2;
        let footprint = *footprints.select_nth_unstable_by(middle, f32::total_cmp).1;
        if footprint <= PREFILTER_FROM_PX {
            return Self::Photo(photo);
        }
        let sigma = 0.5 * (footprint * footprint - PREFILTER_FROM_PX * PREFILTER_FROM_PX).sqrt();
        // The blur only where texels read, with its support around them.
        let margin = (3.0 * sigma).ceil() + 2.0;
        let (mut lo, mut hi) = ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]);
        for [x, y] in (0..views.len()).filter_map(at) {
            (lo, hi) = ([lo[0].min(x), lo[1].min(y)], [hi[0].max(x), hi[1].max(y)]);
        }
        let x0 = (lo[0] - margin).max(0.0) as u32;
        let y0 = (lo[1] - margin).max(0.0) as u32;
        let x1 = ((hi[0] + margin) as u32 + 1).min(photo.width);
        let y1 = ((hi[1] + margin) as u32 + 1).min(photo.height);
        let (cw, ch) = ((x1 - x0) as usize, (y1 - y0) as usize);
        let (left, top) = (x0 as usize, y0 as usize);
        let width = photo.width as usize;
        // The fourth channel, the blurred ones, normalises: a face at the photo's border
        // does not darken.
        let value = |x: usize, y: usize| {
            let [r, g, b] = photo.pixels[(top + y) * width + left + x];
            [r, g, b, 1.0]
        };
        // Each texel's bilinear read of the crop, grouped by the band of its upper row.
        let taps: Vec<Option<BilinearTaps>> = (0..views.len())
            .map(|i| at(i).map(|[x, y]| BilinearTaps::new(cw as u32, ch as u32, x - x0 as f32, y - y0 as f32)))
            .collect();
        let mut in_band: Vec<Vec<usize>> = vec![Vec::new(); ch.div_ceil(BLUR_BAND_ROWS)];
        for (i, t) in taps.iter().enumerate() {
            if let Some(t) = t {
                in_band[t.y0 as usize / BLUR_BAND_ROWS].push(i);
            }
        }
        // The blur is computed only at the pixels the reads take (the same bits as
        // blurring the whole crop, a fraction of the time), a band of rows at a time and
        // one row beyond it, where the band's lower taps may lie.
        let reads: Vec<Vec<(usize, [f32; 3])>> = in_band
            .par_iter()
            .enumerate()
            .filter(|(_, texels)| !texels.is_empty())
            .map(|(band, texels)| {
                let start = band * BLUR_BAND_ROWS;
                let rows = start..(start + BLUR_BAND_ROWS + 1).min(ch);
                let band_taps = || texels.iter().filter_map(|&i| Some((i, taps[i]?)));
                let mut needed = vec![false; rows.len() * cw];
                for (_, t) in band_taps() {
                    for (tx, ty) in [(t.x0, t.y0), (t.x1, t.y0), (t.x0, t.y1), (t.x1, t.y1)] {
                        needed[(ty as usize - start) * cw + tx as usize] = true;
                    }
                }
                let blurred = gaussian_blur_rows_at(value, cw, ch, rows, sigma, &needed);
                let pixel = |x: u32, y: u32| {
                    let [r, g, b, norm] = blurred[(y as usize - start) * cw + x as usize];
                    [r, g, b].map(|v| v / norm.max(1e-6))
                };
                band_taps()
                    .map(|(i, t)| {
                        (i, t.blend(pixel(t.x0, t.y0), pixel(t.x1, t.y0), pixel(t.x0, t.y1), pixel(t.x1, t.y1)))
                    })
                    .collect()
            })
            .collect();
        let mut samples = vec![[0.0f32; 3]; views.len()];
        for (i, colour) in reads.into_iter().flatten() {
            samples[i] = colour;
        }
        Self::Read(samples)
    }

    /// The colour texel `texel` reads at its pixel (`x`, `y`).
    fn sample(&self, texel: usize, x: f32, y: f32) -> [f32; 3] {
        match self {
            Self::Photo(photo) => photo.sample_bilinear(x, y),
            Self::Read(samples) => samples[texel],
        }
    }
}

/// Estimates the model-frame SH light of a fitted photo assuming albedo 1 (the light then
/// carries the mean skin colour and exposure, so delighting also white-balances), from the
/// pixels of the "face" region (or "skin", or the whole mesh when neither exists);
/// `face` are the fitted face's vertex positions.
pub fn estimate_photo_light(
    model: &Model,
    photo: &LinearImage,
    camera: &Camera,
    face: &[[f32; 3]],
) -> Result<ShLight, AgeError> {
    let shape = face;
    let triangles = &model.mesh.triangles;
    if triangles.iter().flatten().any(|&v| v as usize >= shape.len()) {
        return Err(AgeError::Invalid("the mesh's triangles refer to vertices the shape model lacks".into()));
    }
    let normals = vertex_normals(shape, triangles);
    let screen = camera.project_all(shape);
    let raster = rasterize(&screen, triangles, photo.width, photo.height, true);
    let region = ["face", "skin"].iter().find_map(|name| model.mesh.regions.iter().find(|r| r.name == *name));
    let mut inside = vec![[region.is_none() as u8 as f32]; shape.len()];
    if let Some(region) = region {
        for &v in &region.vertices {
            if let Some(x) = inside.get_mut(v as usize) {
                *x = [1.0];
            }
        }
    }
    let covered: Vec<usize> = (0..raster.triangle.len()).filter(|&i| raster.covered(i)).collect();
    // A lattice, as in the fits: a stride in raster order re-picks every sample when one
    // pixel joins the face.
    let mut samples = Vec::new();
    for i in lattice_pixels(&raster, &covered, 20_000) {
        let (Some([m]), Some(n)) =
            (raster.interpolate(i, triangles, &inside), raster.interpolate(i, triangles, &normals))
        else {
            continue;
        };
        let n = normalize(n);
        if m < 0.99 || n == [0.0; 3] {
            continue;
        }
        samples.push((n, [1.0; 3], photo.pixels[i]));
    }
    if samples.len() < 27 {
        return Err(AgeError::Fit(format!(
            "the fitted face covers only {} pixels of the photo; too few to estimate the light",
            samples.len()
        )));
    }
    estimate_light(&samples, 1e-3)
}

/// Per pixel of the raster, 0 at the silhouette and at depth edges rising to 1 over
/// [`FADE_FRACTION`] of the face's on-screen size (city-block distance, two passes).
fn edge_fade(raster: &Raster, depth_edge: f32) -> Vec<f32> {
    let (w, h) = (raster.width as usize, raster.height as usize);
    let mut distance = vec![f32::INFINITY; w * h];
    let (mut x0, mut x1, mut y0, mut y1) = (w, 0, h, 0);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !raster.covered(i) {
                distance[i] = 0.0;
                continue;
            }
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            let d = raster.depth[i];
            let edge = x == 0
                || y == 0
                || x + 1 == w
                || y + 1 == h
                || [i - 1, i + 1, i - w, i + w]
                    .iter()
                    .any(|&j| !raster.covered(j) || (raster.depth[j] - d).abs() > depth_edge);
            if edge {
                distance[i] = 0.0;
            }
        }
    }
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if x > 0 {
                distance[i] = distance[i].min(distance[i - 1] + 1.0);
            }
            if y > 0 {
                distance[i] = distance[i].min(distance[i - w] + 1.0);
            }
        }
    }
    for y in (0..h).rev() {
        for x in (0..w).rev() {
            let i = y * w + x;
            if x + 1 < w {
                distance[i] = distance[i].min(distance[i + 1] + 1.0);
            }
            if y + 1 < h {
                distance[i] = distance[i].min(distance[i + w] + 1.0);
            }
        }
    }
    let extent = if x1 >= x0 { (x1 - x0).max(y1 - y0) as f32 } else { 0.0 };
    let width = (FADE_FRACTION * extent).max(1.0);
    distance.iter().map(|&d| (d / width).min(1.0)).collect()
}

/// Side lengths of the points' axis-aligned bounding box (−∞ for no points).
pub(crate) fn bounding_sides(points: &[[f32; 3]]) -> [f32; 3] {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    std::array::from_fn(|k| hi[k] - lo[k])
}

/// Length of the diagonal of the points' axis-aligned bounding box.
pub(crate) fn bounding_diagonal(points: &[[f32; 3]]) -> f32 {
    let [x, y, z] = bounding_sides(points);
    (x * x + y * y + z * z).sqrt()
}

fn normalize(v: [f32; 3]) -> [f32; 3] {
    let len = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if len > 0.0 && len.is_finite() {
        [v[0] / len, v[1] / len, v[2] / len]
    } else {
        [0.0; 3]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::example_model;
    use crate::model_space::{instance, positions};

    fn mean_face(model: &Model) -> Vec<[f32; 3]> {
        positions(&instance(&model.shape, &[]))
    }

    /// A smooth known texture of the UV square.
    fn truth(u: f32, v: f32) -> [f32; 3] {
        [0.3 + 0.4 * u, 0.2 + 0.5 * v, 0.5 + 0.3 * (6.0 * u).sin() * (4.0 * v).cos()]
    }

    /// Renders the example model with texture `truth` under `light` seen by `camera`.
    fn render(model: &Model, camera: &Camera, light: &ShLight) -> LinearImage {
        let (w, h) = (camera.width, camera.height);
        let shape = positions(&instance(&model.shape, &[]));
        let normals = vertex_normals(&shape, &model.mesh.triangles);
        let raster = rasterize(&camera.project_all(&shape), &model.mesh.triangles, w, h, true);
        let mut image = LinearImage::filled(w, h, [0.05, 0.9, 0.05]);
        for i in 0..image.pixels.len() {
            let (Some(uv), Some(n)) = (
                raster.interpolate(i, &model.mesh.uv_triangles, &model.mesh.uvs),
                raster.interpolate(i, &model.mesh.triangles, &normals),
            ) else {
                continue;
            };
            let t = truth(uv[0], uv[1]);
            let s = light.shade(normalize(n));
            image.pixels[i] = [t[0] * s[0], t[1] * s[1], t[2] * s[2]];
        }
        image
    }

    #[test]
    fn extracting_a_rendered_face_returns_its_texture_where_seen() {
        let model = example_model();
        let camera = Camera::frontal(60.0, 500.0, 256, 256);
        let light = ShLight::ambient([0.5, 0.45, 0.4]).add(&ShLight::directional([0.3, 0.4, 1.0], [0.3, 0.3, 0.3]));
        let photo = render(&model, &camera, &light);
        let size = 64;
        let tex = extract_texture(&model, &photo, &camera, &mean_face(&model), size, Some(&light));
        let mut seen = 0;
        let mut worst = 0.0f32;
        for (i, (&wt, c)) in tex.weight.iter().zip(&tex.image.pixels).enumerate() {
            if wt < 0.5 {
                continue;
            }
            seen += 1;
            let (u, v) =
                (((i as u32 % size) as f32 + 0.5) / size as f32, ((i as u32 / size) as f32 + 0.5) / size as f32);
            let t = truth(u, v);
            for k in 0..3 {
                worst = worst.max((c[k] - t[k]).abs());
            }
        }
        assert!(seen > (size * size / 2) as usize, "only {seen} texels seen well");
        assert!(worst < 0.03, "extracted texture differs from the truth by up to {worst}");
        // Without delighting the texture carries the shading instead.
        let lit = extract_texture(&model, &photo, &camera, &mean_face(&model), size, None);
        let i = (size * size / 2 + size / 2) as usize;
        let (u, v) = ((size / 2) as f32 + 0.5, (size / 2) as f32 + 0.5);
        let t = truth(u / size as f32, v / size as f32);
        assert!((lit.image.pixels[i][0] - t[0]).abs() > 0.05, "the shading did not matter");
    }

    #[test]
    fn texels_spanning_many_pixels_average_them() {
        // A 1024² photo read into a 32² texture (about 9 pixels per texel) with strong
        // per-pixel noise: point reads would pass the noise through almost whole; the
        // prefilter averages it out and leaves the smooth texture.
        let model = example_model();
        let camera = Camera::frontal(60.0, 2000.0, 1024, 1024);
        let light = ShLight::ambient([1.0; 3]);
        let mut photo = render(&model, &camera, &light);
        let noise = 0.1f32;
        let mut state = 7u32;
        for p in &mut photo.pixels {
            for v in p.iter_mut() {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                // Uniform in ±√3·noise: standard deviation `noise`.
                *v += noise * 3f32.sqrt() * (2.0 * (state >> 8) as f32 / (1u32 << 24) as f32 - 1.0);
            }
        }
        let size = 32;
        let tex = extract_texture(&model, &photo, &camera, &mean_face(&model), size, Some(&light));
        let (mut sum, mut count) = (0.0f32, 0);
        for (i, (&wt, c)) in tex.weight.iter().zip(&tex.image.pixels).enumerate() {
            if wt < 0.5 {
                continue;
            }
            let (u, v) =
                (((i as u32 % size) as f32 + 0.5) / size as f32, ((i as u32 / size) as f32 + 0.5) / size as f32);
            let t = truth(u, v);
            sum += (0..3).map(|k| (c[k] - t[k]).powi(2)).sum::<f32>();
            count += 3;
        }
        assert!(count > 3 * (size * size / 2) as usize, "only {} texels seen well", count / 3);
        let rms = (sum / count as f32).sqrt();
        eprintln!("texture error {rms:.4} against per-pixel noise {noise}");
        assert!(rms < 0.25 * noise, "texture error {rms} against per-pixel noise {noise}");
    }

    #[test]
    fn texels_facing_away_or_hidden_get_no_weight() {
        let model = example_model();
        // Seen from 70° to the subject's left: the right half of the face is hidden
        // behind the central bump or faces away.
        let mut camera = Camera::frontal(60.0, 500.0, 256, 256);
        let a = 70f32.to_radians();
        let yaw = nalgebra::Matrix3::new(a.cos(), 0.0, -a.sin(), 0.0, 1.0, 0.0, a.sin(), 0.0, a.cos());
        camera.rotation *= yaw;
        let light = ShLight::ambient([1.0; 3]);
        let photo = render(&model, &camera, &light);
        let size = 64;
        let tex = extract_texture(&model, &photo, &camera, &mean_face(&model), size, Some(&light));
        let frontal =
            extract_texture(&model, &photo, &Camera::frontal(60.0, 500.0, 256, 256), &mean_face(&model), size, None);
        let seen = |t: &ExtractedTexture, left: bool| -> f32 {
            (0..size * size).filter(|i| ((i % size) < size / 2) == left).map(|i| t.weight[i as usize]).sum::<f32>()
        };
        // u grows with model x (the subject's left); the camera is on the +x side.
        let (left, right) = (seen(&tex, false), seen(&tex, true));
        assert!(left > 4.0 * right, "subject's left seen {left}, right {right}: occlusion not handled");
        assert!(seen(&frontal, true) > 0.0);
        // Every weighted texel also got the rendered texture, within tolerance.
        for (i, (&wt, c)) in tex.weight.iter().zip(&tex.image.pixels).enumerate() {
            if wt > 0.3 {
                let (u, v) =
                    (((i as u32 % size) as f32 + 0.5) / size as f32, ((i as u32 / size) as f32 + 0.5) / size as f32);
                let t = truth(u, v);
                assert!((c[1] - t[1]).abs() < 0.06, "texel {i}: {c:?} vs {t:?}");
            }
        }
    }
}
