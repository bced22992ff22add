//! Grey facial hair on a detail donor: stubble or a grey moustache on the chin and upper
//! lip. The skin test of `photos` leaves dark hair out, but grey stubble on a FG-NET photo
//! is about as bright as skin, and the detail transfer passed it on as dark dots: 025A23,
//! a woman, aged to 53 got donor 048A49's stubble on her chin and upper lip.
//!
//! Stubble shows in the colour. Skin round a clean mouth is as red as the cheeks or
//! redder; hairs over it make it greyer. On the 21 FG-NET donors (`photos` defaults) the
//! red share of the cheeks minus that of the beard zone (delit donor textures, [`greyness`])
//! is −0.039 … −0.001 for clean faces, dark moustaches included (the skin test already
//! leaves those out), and +0.011 … +0.024 for stubble and grey moustaches (048A49, 042A20,
//! 028A41, 028A46, 048A54, 006A67, 006A69). A donor whose beard zone is greyer than its
//! cheeks gives no detail there; a black-and-white donor cannot be told and is left as it
//! is.
//!
//! The same test runs on every training photo at the texture model's size, where the
//! values are within 0.01 of the donors' (028A41 0.014, 048A49 0.028, 018A34 −0.032): a
//! photo above the limit counts as unseen in its beard zone, so stubble enters neither
//! the texture model nor its age direction (108 of FG-NET's 290 adult photos).

use faceage::blur::gaussian_blur;
use faceage_formats::image::LinearImage;
use faceage_formats::model::Model;

/// Photos whose [`greyness`] exceeds this count as unseen in the beard zone, for the
/// texture model and as donors (a large value: no test). Between the clean FG-NET donors' largest greyness (−0.001) and the stubbled
/// ones' smallest (0.011).
pub const DEFAULT_LIMIT: f32 = 0.005;

/// Donors with less colour than this (`colour_share`, 0 black and white … 1 colour) are
/// not tested: their chroma says nothing of their hair.
pub const MIN_COLOUR_SHARE: f32 = 0.5;

/// The beard zone as iBUG-68 landmarks in order round it: mouth corner, along the nose's
/// base to the other mouth corner, then along the jaw under the chin. The lips lie inside;
/// the naso-labial folds lie outside, beside the mouth-corner–nose-wing edges.
const BEARD_ZONE: [usize; 14] = [48, 31, 32, 33, 34, 35, 54, 11, 10, 9, 8, 7, 6, 5];

/// The cheeks, the reference skin: from the jaw at eye height down to the mouth corner,
/// up past the nose wing to under the eye, shrunk towards their centre by
/// [`CHEEK_SHRINK`] so that neither the face's edge nor the nose's shadow counts.
const CHEEKS: [[usize; 9]; 2] = [[1, 2, 3, 4, 48, 31, 40, 41, 36], [15, 14, 13, 12, 54, 35, 47, 46, 45]];

/// The cheek polygons' scale about their vertex mean.
const CHEEK_SHRINK: f32 = 0.6;

/// Texels a zone needs (weighted) before its colour is trusted.
const MIN_ZONE_TEXELS: f32 = 50.0;

/// Width of the beard zone's soft edge, as a share of the texture side.
const EDGE_FRACTION: f32 = 0.01;

/// The beard zone and the cheeks of a `size × size` UV texture of `model`.
pub struct Zones {
    /// 1 inside the beard zone, falling to 0 over a few texels outside it.
    pub beard_soft: Vec<f32>,
    /// Texels inside the beard zone.
    pub beard: Vec<bool>,
    /// Texels inside either cheek.
    pub cheeks: Vec<bool>,
}

/// The zones, `None` when the model has no 68 landmarks with texture coordinates.
pub fn zones(model: &Model, size: u32) -> Option<Zones> {
    let uvs = landmark_uvs(model)?;
    let polygon = |ids: &[usize], scale: f32| -> Vec<[f32; 2]> {
        let points: Vec<[f32; 2]> = ids.iter().map(|&i| [uvs[i][0] * size as f32, uvs[i][1] * size as f32]).collect();
        let n = points.len() as f32;
        let centre = points.iter().fold([0.0, 0.0], |c, p| [c[0] + p[0] / n, c[1] + p[1] / n]);
        points
            .iter()
            .map(|p| [centre[0] + scale * (p[0] - centre[0]), centre[1] + scale * (p[1] - centre[1])])
            .collect()
    };
    let beard = polygon_mask(&polygon(&BEARD_ZONE, 1.0), size);
    let cheek = |ids: &[usize]| polygon_mask(&polygon(ids, CHEEK_SHRINK), size);
    let (left, right) = (cheek(&CHEEKS[0]), cheek(&CHEEKS[1]));
    let cheeks = left.iter().zip(&right).map(|(a, b)| *a || *b).collect();
    let hard: Vec<f32> = beard.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect();
    let sigma = (EDGE_FRACTION * size as f32).max(0.5);
    let blurred = gaussian_blur(&hard, size as usize, size as usize, sigma);
    let beard_soft = blurred.iter().zip(&hard).map(|(b, h)| h.max((2.0 * b).min(1.0))).collect();
    Some(Zones { beard_soft, beard, cheeks })
}

/// How much greyer than the cheeks the beard zone of `texture` is: the red share
/// `R / (R + G + B)` of the cheeks' mean colour minus that of the beard zone's, both over
/// the texels weighted by `weight` (the donor's confidence times the skin region).
/// `None` when a zone shows too little.
pub fn greyness(texture: &LinearImage, weight: &[f32], zones: &Zones) -> Option<f32> {
    let red_share = |zone: &[bool]| {
        let (mut sum, mut total) = ([0.0f64; 3], 0.0f32);
        for ((p, &w), _) in texture.pixels.iter().zip(weight).zip(zone).filter(|(_, &z)| z) {
            for k in 0..3 {
                sum[k] += (w * p[k]) as f64;
            }
            total += w;
        }
        let all = sum[0] + sum[1] + sum[2];
        (total >= MIN_ZONE_TEXELS && all > 0.0).then(|| (sum[0] / all) as f32)
    };
    Some(red_share(&zones.cheeks)? - red_share(&zones.beard)?)
}

/// UV position (0…1) of each of the model's 68 landmark vertices: the first texture
/// corner of a triangle that uses the vertex.
fn landmark_uvs(model: &Model) -> Option<Vec<[f32; 2]>> {
    let mesh = &model.mesh;
    if mesh.landmarks.len() != 68 {
        return None;
    }
    let mut uv_of_vertex: Vec<Option<[f32; 2]>> = vec![None; mesh.vertex_count as usize];
    for (t, uv_t) in mesh.triangles.iter().zip(&mesh.uv_triangles) {
        for (&v, &u) in t.iter().zip(uv_t) {
            if let (Some(slot @ None), Some(&uv)) = (uv_of_vertex.get_mut(v as usize), mesh.uvs.get(u as usize)) {
                *slot = Some(uv);
            }
        }
    }
    mesh.landmarks.iter().map(|&v| uv_of_vertex.get(v as usize).copied().flatten()).collect()
}

/// Texels of a `size × size` grid whose centre lies inside `polygon` (texel coordinates).
fn polygon_mask(polygon: &[[f32; 2]], size: u32) -> Vec<bool> {
    faceage::polygon::polygon_mask(polygon, size as usize, size as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_mask_fills_a_triangle() {
        let mask = polygon_mask(&[[0.0, 0.0], [8.2, 0.0], [0.0, 8.2]], 8);
        // The centre of texel (i, j) is (i + ½, j + ½): inside when i + j ≤ 7, which
        // 1 + 2 + … + 8 = 36 texels are.
        assert_eq!(mask.iter().filter(|&&m| m).count(), 36);
        assert!(mask[0] && !mask[63]);
    }

    fn zones_of(size: usize) -> Zones {
        // Left half cheeks, right half beard.
        let beard: Vec<bool> = (0..size * size).map(|i| i % size >= size / 2).collect();
        let cheeks = beard.iter().map(|b| !b).collect();
        Zones { beard_soft: beard.iter().map(|&b| if b { 1.0 } else { 0.0 }).collect(), beard, cheeks }
    }

    fn texture(size: usize, cheek: [f32; 3], beard: [f32; 3]) -> LinearImage {
        let pixels = (0..size * size).map(|i| if i % size >= size / 2 { beard } else { cheek }).collect();
        LinearImage { width: size as u32, height: size as u32, pixels }
    }

    #[test]
    fn a_grey_beard_zone_is_greyer_than_red_cheeks() {
        let (size, skin) = (16, [0.5, 0.3, 0.2]);
        let zones = zones_of(size);
        let weight = vec![1.0; size * size];
        // Grey hairs over half of the skin: the colour moves half way to grey.
        let stubbled = greyness(&texture(size, skin, [0.4, 0.33, 0.28]), &weight, &zones).unwrap();
        assert!(stubbled > DEFAULT_LIMIT, "stubble {stubbled}");
        // Clean skin round the mouth is redder than the cheeks.
        let clean = greyness(&texture(size, skin, [0.52, 0.28, 0.2]), &weight, &zones).unwrap();
        assert!(clean < 0.0, "clean {clean}");
        // Black and white: nothing to tell.
        let grey = greyness(&texture(size, [0.3; 3], [0.25; 3]), &weight, &zones).unwrap();
        assert!(grey.abs() < 1e-6);
    }

    #[test]
    fn greyness_needs_enough_seen_texels_in_each_zone() {
        let size = 16;
        let zones = zones_of(size);
        // Only the cheeks are seen.
        let weight: Vec<f32> = (0..size * size).map(|i| if i % size < size / 2 { 1.0 } else { 0.0 }).collect();
        assert_eq!(greyness(&texture(size, [0.5, 0.3, 0.2], [0.4, 0.33, 0.28]), &weight, &zones), None);
    }
}
