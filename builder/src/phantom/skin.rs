//! Skin albedo of the phantom subjects, in linear RGB: a per-subject skin tone, regional
//! variation (redder cheeks and nose, darker eye surroundings, lips, brows, eyes), fine
//! pore and blotch noise, and a known linear colour change per year of age.
//!
//! All noise is evaluated on the texels' head positions in cm, so a subject looks the
//! same at every texture resolution.

use super::fields::{fbm3, hash_unit, mix64, value_noise3};
use super::texels::{norm, sub, Anatomy, TexelMap};
use rand::Rng;

/// The identity of one subject's skin.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinTone {
    /// Linear-RGB albedo of plain skin.
    pub base: [f32; 3],
    /// Key of the subject's noise fields (pores, blotches, brow hair, iris).
    pub noise_key: u64,
    /// Relative strength of large blotches (uneven redness and brightness).
    pub blotch: f32,
}

/// Linear albedo of the lightest and the darkest skin the phantom draws. The darkest is
/// kept above ~0.04 in blue so that decades of age colour never drive it negative.
const LIGHTEST_SKIN: [f32; 3] = [0.70, 0.44, 0.34];
const DARKEST_SKIN: [f32; 3] = [0.15, 0.070, 0.045];

/// The population's share of the light-to-dark melanin axis.
const MELANIN_RANGE: (f32, f32) = (0.1, 0.45);

/// Smallest albedo written (guards against negative colour at extreme ages).
pub const MIN_ALBEDO: f32 = 0.002;

/// A plausible skin tone: melanin interpolates (in log space) from light to dark skin,
/// with some independent redness and yellowness. Like a real scan database (the BFM
/// scans are mostly light skin), one population covers part of the range: across the
/// whole range the tone variance would swamp the age signal of 120 scans.
pub fn random_skin_tone(rng: &mut impl Rng, noise_key: u64) -> SkinTone {
    let melanin: f32 = MELANIN_RANGE.0 + (MELANIN_RANGE.1 - MELANIN_RANGE.0) * rng.random::<f32>();
    let redness: f32 = rng.random::<f32>() * 2.0 - 1.0;
    let yellowness: f32 = rng.random::<f32>() * 2.0 - 1.0;
    let mut base = [0.0f32; 3];
    for c in 0..3 {
        let (l, d) = (LIGHTEST_SKIN[c].ln(), DARKEST_SKIN[c].ln());
        base[c] = (l + (d - l) * melanin).exp();
    }
    base[0] *= 1.0 + 0.07 * redness;
    base[1] *= 1.0 - 0.03 * redness;
    base[2] *= 1.0 - 0.08 * yellowness;
    let blotch = 0.03 + 0.07 * rng.random::<f32>();
    SkinTone { base, noise_key, blotch }
}

/// Linear colour change per year of plain skin: slightly darker and more yellow (blue
/// drops fastest).
const SKIN_PER_YEAR: [f32; 3] = [-0.00060, -0.00080, -0.00110];
/// Lips get paler: less red.
const LIPS_PER_YEAR: [f32; 3] = [-0.0007, 0.0001, 0.0002];
/// Brows grey.
const BROWS_PER_YEAR: [f32; 3] = [0.0006, 0.0006, 0.0006];
/// The sclera yellows a little.
const EYES_PER_YEAR: [f32; 3] = [0.0, -0.0001, -0.0004];

/// Ground truth of the colour ageing: the linear-RGB change per year of age of every
/// texel. Built from the soft region weights only, so it is smooth; zero on uncovered
/// texels. Sun-exposed regions (cheeks, forehead, nose) change more.
pub fn age_colour_per_year(map: &TexelMap, anatomy: &Anatomy) -> Vec<[f32; 3]> {
    let mut out = vec![[0.0f32; 3]; map.len()];
    for &i in &map.covered {
        let i = i as usize;
        let exposure = 1.0 + 0.4 * anatomy.cheeks[i] + 0.3 * anatomy.forehead[i] + 0.3 * anatomy.nose[i];
        let mut a = SKIN_PER_YEAR.map(|v| v * exposure);
        a = lerp3(a, LIPS_PER_YEAR, anatomy.lips[i]);
        a = lerp3(a, BROWS_PER_YEAR, anatomy.brows[i]);
        a = lerp3(a, EYES_PER_YEAR, anatomy.eyes[i]);
        out[i] = a;
    }
    out
}

/// One subject's albedo at `years_from_reference` years from the reference age:
/// skin tone with regional variation and noise, plus `years · age_colour_per_year`
/// (exactly, unless the result would fall below [`MIN_ALBEDO`] or above 1).
/// Uncovered texels are black; pad with [`TexelMap::pad`].
pub fn paint_albedo(
    map: &TexelMap,
    anatomy: &Anatomy,
    tone: &SkinTone,
    age_colour_per_year: &[[f32; 3]],
    years_from_reference: f32,
) -> Vec<[f32; 3]> {
    let key = tone.noise_key;
    let (k_blotch, k_pores, k_hair, k_iris) =
        (mix64(key ^ 0xB10C), mix64(key ^ 0x9035), mix64(key ^ 0x4A12), mix64(key ^ 0x1215));
    // Hair darker than the skin, darkest for dark skin; iris from brown to light.
    let lum = 0.3 * tone.base[0] + 0.6 * tone.base[1] + 0.1 * tone.base[2];
    let hair = [0.30, 0.19, 0.12].map(|v| v * (0.15 + 0.5 * lum));
    let iris_light = hash_unit(k_iris, 1, 2, 3) * (lum * 2.0).min(1.0);
    let iris = lerp3([0.06, 0.030, 0.014], [0.10, 0.14, 0.16], iris_light);
    let sclera = [0.60, 0.56, 0.52];
    let lip = [tone.base[0] * 0.95, tone.base[1] * 0.45, tone.base[2] * 0.5];

    let mut out = vec![[0.0f32; 3]; map.len()];
    for &i in &map.covered {
        let i = i as usize;
        let p = map.position[i];
        let mut c = tone.base;

        // Regional variation.
        let red = 0.07 * anatomy.cheeks[i] + 0.06 * anatomy.nose[i] + 0.03 * anatomy.jowls[i];
        c[0] *= 1.0 + red;
        c[1] *= 1.0 - 0.3 * red;
        c[2] *= 1.0 - 0.2 * red;
        let d_eye = anatomy.eye_centres.iter().map(|&e| norm(sub(p, e))).fold(f32::MAX, f32::min);
        let periorbital = 1.0 - 0.12 * (-(d_eye * d_eye) / (2.0 * 1.3 * 1.3)).exp();
        c = c.map(|v| v * periorbital);

        // Blotches (redder and darker patches) and pores.
        let b = fbm3(k_blotch, p, 1.5, 3) * tone.blotch * 2.0;
        c[0] *= 1.0 - 0.3 * b;
        c[1] *= 1.0 - b;
        c[2] *= 1.0 - 0.9 * b;
        // Cell ≥ 2 texels of a 1024² layout, so pores do not alias into streaks.
        let pore = 1.0 + 0.03 * value_noise3(k_pores, p, 0.12);
        c = c.map(|v| v * pore);

        if anatomy.lips[i] > 0.0 {
            let l = [lip[0] * pore, lip[1] * pore, lip[2] * pore];
            c = lerp3(c, l, anatomy.lips[i]);
        }
        if anatomy.brows[i] > 0.0 {
            // Hair strands: noise stretched along the brow (x), fine across it.
            let q = [p[0] * 0.15, p[1], p[2]];
            let strands = 0.5 + 0.5 * value_noise3(k_hair, q, 0.04);
            c = lerp3(c, hair, anatomy.brows[i] * (0.45 + 0.5 * strands));
        }
        if anatomy.eyes_sharp[i] > 0.0 {
            let e = eye_colour(p, anatomy, iris, sclera, k_iris);
            c = lerp3(c, e, anatomy.eyes_sharp[i]);
        }

        let a = age_colour_per_year[i];
        for k in 0..3 {
            c[k] = (c[k] + years_from_reference * a[k]).clamp(MIN_ALBEDO, 1.0);
        }
        out[i] = c;
    }
    out
}

/// Sclera, iris and pupil by the frontal (x, y) distance from the nearer eye centre.
fn eye_colour(p: [f32; 3], anatomy: &Anatomy, iris: [f32; 3], sclera: [f32; 3], key: u64) -> [f32; 3] {
    let r = anatomy
        .eye_centres
        .iter()
        .map(|e| ((p[0] - e[0]).powi(2) + (p[1] - e[1]).powi(2)).sqrt())
        .fold(f32::MAX, f32::min);
    let smooth = |edge: f32, width: f32, x: f32| ((x - edge) / width + 0.5).clamp(0.0, 1.0);
    let fibres = 1.0 + 0.25 * value_noise3(key, p, 0.03);
    let iris = iris.map(|v| v * fibres);
    let pupil = [0.01, 0.01, 0.012];
    let c = lerp3(pupil, iris, smooth(0.2, 0.04, r));
    lerp3(c, sclera, smooth(0.55, 0.06, r))
}

#[inline]
fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

/// A small synthetic face for the tests of the painting modules: a height field with
/// a nose and eye sockets, planar UVs and regions assigned by position.
#[cfg(test)]
pub(crate) mod test_head {
    use super::super::texels::{Anatomy, TexelMap};
    use faceage_formats::model::{ReferenceMesh, Region};

    pub struct TestHead {
        pub mesh: ReferenceMesh,
        pub positions: Vec<[f32; 3]>,
    }

    const X: (f32, f32) = (-8.0, 8.0);
    const Y: (f32, f32) = (-11.0, 9.0);

    fn height(x: f32, y: f32) -> f32 {
        let e = 1.0 - (x / 9.5).powi(2) - (y / 13.0).powi(2);
        let mut z = 8.0 * e.max(0.0).sqrt();
        z += 2.0 * (-((x / 1.0).powi(2) + ((y + 0.5) / 2.5).powi(2))).exp();
        for s in [-1.0f32, 1.0] {
            z -= 0.6 * (-((x - 3.2 * s).powi(2) + (y - 3.0).powi(2)) / (1.5 * 1.5)).exp();
        }
        z
    }

    fn landmarks_2d() -> Vec<[f32; 2]> {
        use std::f32::consts::PI;
        let mut l = Vec::with_capacity(68);
        for k in 0..17 {
            let a = PI * k as f32 / 16.0;
            l.push([-7.0 * a.cos(), 1.0 - 9.5 * a.sin()]);
        }
        for s in [-1.0f32, 1.0] {
            for k in 0..5 {
                // Right brow runs outer→inner, left brow inner→outer.
                let t = if s < 0.0 { k as f32 } else { 4.0 - k as f32 };
                let x = s * (5.3 - t);
                l.push([x, 4.6 + 0.3 * (1.0 - ((x.abs() - 3.3) / 2.0).powi(2))]);
            }
        }
        for y in [3.0, 1.8, 0.6, -0.6] {
            l.push([0.0, y]);
        }
        for k in 0..5 {
            l.push([-1.2 + 0.6 * k as f32, -1.4]);
        }
        l.extend([[-4.5, 3.0], [-3.7, 3.4], [-2.7, 3.4], [-1.9, 3.0], [-2.7, 2.6], [-3.7, 2.6]]);
        l.extend([[1.9, 3.0], [2.7, 3.4], [3.7, 3.4], [4.5, 3.0], [3.7, 2.6], [2.7, 2.6]]);
        for k in 0..12 {
            let a = PI - 2.0 * PI * k as f32 / 12.0;
            l.push([2.5 * a.cos(), -5.0 + 0.8 * a.sin()]);
        }
        for k in 0..8 {
            let a = PI - 2.0 * PI * k as f32 / 8.0;
            l.push([1.8 * a.cos(), -5.0 + 0.3 * a.sin()]);
        }
        l
    }

    fn region_of(x: f32, y: f32) -> Vec<&'static str> {
        let mut r = vec!["face"];
        let ax = x.abs();
        let ell = |cx: f32, cy: f32, rx: f32, ry: f32| ((ax - cx) / rx).powi(2) + ((y - cy) / ry).powi(2) < 1.0;
        let eye = ell(3.2, 3.0, 1.3, 0.55);
        if eye {
            r.push("eyes");
        } else {
            r.push("skin");
        }
        if (ax - 3.3).abs() < 2.0 && y > 4.3 && y < 5.1 {
            r.push("brows");
        }
        if ell(0.0, -5.0, 2.6, 0.85) && ax < 2.6 {
            r = vec!["face", "skin", "lips"];
        }
        if ax < 1.6 && y > -2.2 && y < 3.5 {
            r.push("nose");
        }
        if !eye && ax > 4.2 && ell(5.2, 3.0, 2.0, 1.8) {
            r.push("crows_feet");
        }
        if y > 5.4 && ax < 5.5 {
            r.push("forehead");
        }
        if ax > 1.5 && ax < 4.2 && y > -6.5 && y < -1.3 {
            r.push("nasolabial");
        }
        if ell(5.0, -1.2, 1.8, 2.0) && ax > 4.2 {
            r.push("cheeks");
        }
        if ell(5.0, -7.5, 2.0, 1.8) {
            r.push("jowls");
        }
        r
    }

    /// A grid of `(nx+1)×(ny+1)` vertices over the face.
    pub fn test_head(nx: u32, ny: u32) -> TestHead {
        let mut positions = Vec::new();
        let mut uvs = Vec::new();
        let names = [
            "skin",
            "face",
            "eyes",
            "brows",
            "lips",
            "nose",
            "crows_feet",
            "forehead",
            "nasolabial",
            "cheeks",
            "jowls",
        ];
        let mut regions: Vec<Region> = names.iter().map(|n| Region { name: n.to_string(), vertices: vec![] }).collect();
        for j in 0..=ny {
            for i in 0..=nx {
                let (u, v) = (i as f32 / nx as f32, j as f32 / ny as f32);
                let x = X.0 + (X.1 - X.0) * u;
                let y = Y.1 - (Y.1 - Y.0) * v;
                let idx = positions.len() as u32;
                positions.push([x, y, height(x, y)]);
                uvs.push([u, v]);
                for name in region_of(x, y) {
                    if let Some(r) = regions.iter_mut().find(|r| r.name == name) {
                        r.vertices.push(idx);
                    }
                }
            }
        }
        let w = nx + 1;
        let mut triangles = Vec::new();
        for j in 0..ny {
            for i in 0..nx {
                let a = j * w + i;
                let (b, c, d) = (a + 1, a + w, a + w + 1);
                // Rows run downwards in y: (a, c, b) is counter-clockwise seen from +z.
                triangles.push([a, c, b]);
                triangles.push([b, c, d]);
            }
        }
        let landmarks = landmarks_2d()
            .iter()
            .map(|t| {
                let i = ((t[0] - X.0) / (X.1 - X.0) * nx as f32).round() as u32;
                let j = ((Y.1 - t[1]) / (Y.1 - Y.0) * ny as f32).round() as u32;
                j * w + i
            })
            .collect();
        let mesh = ReferenceMesh {
            vertex_count: positions.len() as u32,
            uv_triangles: triangles.clone(),
            triangles,
            uvs,
            landmarks,
            regions,
        };
        TestHead { mesh, positions }
    }

    /// Texel map and anatomy of the phantom's reference head at `size × size`.
    pub fn reference_maps(size: u32) -> (TexelMap, Anatomy) {
        let h = super::super::head::reference_head();
        let map = TexelMap::new(&h.mesh, &h.positions, size, size).expect("reference head rasterizes");
        let anatomy = Anatomy::new(&map, &h.mesh, &h.positions);
        (map, anatomy)
    }

    /// Both heads: the synthetic one and the reference head.
    pub fn both_maps(size: u32) -> [(&'static str, TexelMap, Anatomy); 2] {
        let (a, b) = test_maps(size);
        let (c, d) = reference_maps(size);
        [("test head", a, b), ("reference head", c, d)]
    }

    /// Texel map and anatomy of the test head at `size × size`.
    pub fn test_maps(size: u32) -> (TexelMap, Anatomy) {
        let h = test_head(80, 100);
        let map = TexelMap::new(&h.mesh, &h.positions, size, size).expect("test head rasterizes");
        let anatomy = Anatomy::new(&map, &h.mesh, &h.positions);
        (map, anatomy)
    }
}

#[cfg(test)]
mod tests {
    use super::test_head::{both_maps, reference_maps, test_maps};
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64;

    fn mid_tone() -> SkinTone {
        let mut rng = Pcg64::seed_from_u64(7);
        random_skin_tone(&mut rng, 99)
    }

    #[test]
    fn age_colour_is_linear_in_years() {
        let (map, anatomy) = test_maps(128);
        let age = age_colour_per_year(&map, &anatomy);
        let tone = mid_tone();
        let a = paint_albedo(&map, &anatomy, &tone, &age, -10.0);
        let b = paint_albedo(&map, &anatomy, &tone, &age, 25.0);
        let mut worst = 0.0f32;
        let mut changed = 0;
        for &i in &map.covered {
            let i = i as usize;
            for c in 0..3 {
                let rate = (b[i][c] - a[i][c]) / 35.0;
                worst = worst.max((rate - age[i][c]).abs());
                if age[i][c].abs() > 1e-4 {
                    changed += 1;
                }
            }
        }
        assert!(worst < 2e-6, "per-year difference deviates from the truth by {worst}");
        assert!(changed > map.covered.len(), "age colour is (nearly) zero");
        // Skin gets darker and yellower, lips paler.
        let skin = map.covered.iter().map(|&i| i as usize).find(|&i| anatomy.cheeks[i] > 0.9).unwrap();
        assert!(age[skin][2] < age[skin][0] && age[skin][0] < 0.0);
        let lip = map.covered.iter().map(|&i| i as usize).find(|&i| anatomy.lips[i] > 0.99).unwrap();
        assert!(age[lip][0] < 0.0 && age[lip][1] > 0.0);
    }

    #[test]
    fn age_colour_is_zero_off_the_layout_and_smooth() {
        let (map, anatomy) = test_maps(128);
        let age = age_colour_per_year(&map, &anatomy);
        for (i, a) in age.iter().enumerate() {
            if !map.is_covered(i) {
                assert_eq!(*a, [0.0; 3]);
            }
        }
        // Neighbouring texels differ by far less than the field's range.
        let w = map.width as usize;
        let mut max_step = 0.0f32;
        for &i in &map.covered {
            let i = i as usize;
            if i % w + 1 < w && map.is_covered(i + 1) {
                for (a, b) in age[i].iter().zip(&age[i + 1]) {
                    max_step = max_step.max((a - b).abs());
                }
            }
        }
        let range = age.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
        assert!(max_step < 0.35 * range, "age colour steps by {max_step} between texels (range {range})");
    }

    #[test]
    fn skin_tones_are_plausible() {
        let mut rng = Pcg64::seed_from_u64(1);
        for k in 0..200 {
            let t = random_skin_tone(&mut rng, k);
            assert!(t.base[0] > t.base[1] && t.base[1] > t.base[2], "{t:?}");
            assert!(t.base[0] < 0.8 && t.base[2] > 0.03, "{t:?}");
        }
    }

    fn region_mean(map: &TexelMap, img: &[[f32; 3]], w: &[f32]) -> [f32; 3] {
        let (mut s, mut n) = ([0.0f32; 3], 0.0);
        for &i in &map.covered {
            let i = i as usize;
            if w[i] > 0.6 {
                for c in 0..3 {
                    s[c] += img[i][c];
                }
                n += 1.0;
            }
        }
        assert!(n > 10.0, "region too small");
        s.map(|v| v / n)
    }

    #[test]
    fn regions_have_their_colours() {
        let tone = mid_tone();
        for (name, map, anatomy) in both_maps(256) {
            let img = paint_albedo(&map, &anatomy, &tone, &age_colour_per_year(&map, &anatomy), 0.0);
            let forehead = region_mean(&map, &img, &anatomy.forehead);
            let lips = region_mean(&map, &img, &anatomy.lips);
            let brows = region_mean(&map, &img, &anatomy.brows);
            let cheeks = region_mean(&map, &img, &anatomy.cheeks);
            let eyes = region_mean(&map, &img, &anatomy.eyes_sharp);
            let red = |c: [f32; 3]| c[0] / c[1];
            assert!(red(lips) > red(forehead) * 1.3, "{name}: lips {lips:?} forehead {forehead:?}");
            assert!(red(cheeks) > red(forehead), "{name}: cheeks {cheeks:?}");
            assert!(brows[1] < forehead[1] * 0.7, "{name}: brows {brows:?}");
            assert!(red(eyes) < red(forehead), "{name}: eyes {eyes:?}");
            // Resolution independence: the same tone looks the same at another size.
            let (map2, anatomy2) = if name == "test head" { test_maps(128) } else { reference_maps(128) };
            let img2 = paint_albedo(&map2, &anatomy2, &tone, &age_colour_per_year(&map2, &anatomy2), 0.0);
            let f2 = region_mean(&map2, &img2, &anatomy2.forehead);
            for c in 0..3 {
                assert!((f2[c] - forehead[c]).abs() < 0.02 * forehead[c], "{name}: {f2:?} vs {forehead:?}");
            }
        }
    }

    /// Writes sRGB previews of a few subjects to /tmp for eyeballing.
    #[test]
    #[ignore = "writes preview images; run with --ignored"]
    fn preview_subjects() {
        use super::super::spots::{paint_spots, sample_spots, spot_truth};
        use super::super::wrinkles::{paint_wrinkles, wrinkle_schedule};
        let (map, anatomy) = reference_maps(1024);
        let age_rate = age_colour_per_year(&map, &anatomy);
        let truth = spot_truth(&map, &anatomy, 64);
        let mut rng = Pcg64::seed_from_u64(11);
        for (k, age) in [25.0f32, 45.0, 65.0, 85.0].into_iter().enumerate() {
            let tone = random_skin_tone(&mut rng, k as u64);
            let mut img = paint_albedo(&map, &anatomy, &tone, &age_rate, age - 45.0);
            paint_wrinkles(&map, &anatomy, &wrinkle_schedule(), age, k as u64, &mut img);
            let spots = sample_spots(&truth, age, &mut rng);
            paint_spots(&map, &spots, &mut img);
            map.pad(&mut img);
            let bytes: Vec<u8> = img
                .iter()
                .flat_map(|c| c.map(|v| (faceage_formats::image::linear_to_srgb(v) * 255.0).round() as u8))
                .collect();
            let path = format!("/tmp/phantom_preview_{k}_age{age}.png");
            image::save_buffer(&path, &bytes, map.width, map.height, image::ExtendedColorType::Rgb8).unwrap();
        }
    }

    #[test]
    fn painting_is_deterministic() {
        let (map, anatomy) = test_maps(128);
        let age = age_colour_per_year(&map, &anatomy);
        let a = paint_albedo(&map, &anatomy, &mid_tone(), &age, 3.0);
        let b = paint_albedo(&map, &anatomy, &mid_tone(), &age, 3.0);
        assert_eq!(a, b);
        let mut other = mid_tone();
        other.noise_key ^= 1;
        assert_ne!(a, paint_albedo(&map, &anatomy, &other, &age, 3.0));
    }
}
