//! Skin detail transfer (thesis §5.1, eq 5.1–5.3): the fine Laplacian-pyramid bands of a
//! donor texture replace the receiver's, weighted per texel, so the receiver gains the
//! donor's wrinkles and pores but keeps its own colour and low-frequency shading.

use faceage_formats::details::Donor;
use faceage_formats::image::{luminance, LinearImage};
use faceage_formats::model::Model;
use rayon::prelude::*;

use super::pyramid::{collapse, gaussian_pyramid_scalar, laplacian_pyramid};
use crate::blur::gaussian_blur;
use crate::error::AgeError;
use crate::render::rasterize_uv;

/// Pyramid levels blended by the thesis ("only the five largest levels").
pub const DETAIL_LEVELS: usize = 5;

/// Regions that keep their own detail (identity): never receive the donor's.
pub const KEEP_REGIONS: [&str; 3] = ["eyes", "brows", "lips"];

/// Donors this many years past the suitable age limit still count as "suitable" (§5.1:
/// the donor's age should be close to the target).
const AGE_SLACK: f32 = 5.0;

/// Among suitable donors, those within this many years of the best-aged one compete on
/// model-space distance.
const AGE_BAND: f32 = 10.0;

/// q(α) of eq 5.2: `(α − α_r) / (α_d − α_r)`, the fraction of the donor's detail
/// amplitude to take at target age α, clamped to [0, 1]; 0 when the donor is as old as
/// the receiver (or any input is not finite).
pub fn transfer_amount(receiver_age: f32, donor_age: f32, target_age: f32) -> f32 {
    let q = (target_age - receiver_age) / (donor_age - receiver_age);
    if donor_age == receiver_age || !q.is_finite() {
        return 0.0;
    }
    q.clamp(0.0, 1.0)
}

/// Eq 5.3 with a per-texel weight `w(x) ∈ [0, 1]` (`q·m` for eq 5.1, `b(α, x)` for eq 6.7):
/// at each of the `fine_levels` finest Laplacian levels `P_l = Pr_l (1 − w_l) + Pd_l w_l`,
/// `w_l` being level `l` of the weight's Gaussian pyramid; the coarser levels and the
/// residual stay the receiver's. The donor is resampled bilinearly to the receiver's size.
///
/// Computed as `receiver + collapse(w_l · Lap(donor − receiver)_l)` (equal by linearity),
/// which builds one colour pyramid instead of two and leaves texels whose weight is 0
/// across the filter support bit-identical to the receiver.
pub fn blend_details(
    receiver: &LinearImage,
    donor: &LinearImage,
    weight: &[f32],
    fine_levels: usize,
) -> Result<LinearImage, AgeError> {
    blend_bands(receiver, donor, weight, fine_levels, BandChoice::All)
}

/// [`blend_details`] for ageing: a band value of the donor is only taken where it is
/// stronger (in luminance) than the receiver's at that texel and level, so ageing adds the
/// donor's wrinkles and pores but never replaces the receiver's own detail by a smoother
/// donor's (a blurred or lower-resolution photo would otherwise make the face look younger).
pub fn add_stronger_details(
    receiver: &LinearImage,
    donor: &LinearImage,
    weight: &[f32],
    fine_levels: usize,
) -> Result<LinearImage, AgeError> {
    blend_bands(receiver, donor, weight, fine_levels, BandChoice::Stronger)
}

/// [`blend_details`] for rejuvenation: a band value of the donor is only taken where it is
/// weaker (in luminance) than the receiver's, so rejuvenation smooths the receiver's
/// wrinkles towards the young donor's skin but never adds what the donor's photo shows
/// and the receiver's does not — on photo donors their own shadows and highlights, which
/// left dark patches and bright rims on FG-NET faces.
pub fn take_weaker_details(
    receiver: &LinearImage,
    donor: &LinearImage,
    weight: &[f32],
    fine_levels: usize,
) -> Result<LinearImage, AgeError> {
    blend_bands(receiver, donor, weight, fine_levels, BandChoice::Weaker)
}

/// Which of the donor's band values a blend takes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum BandChoice {
    All,
    /// Where the donor's band is stronger than the receiver's.
    Stronger,
    /// Where the donor's band is weaker than the receiver's.
    Weaker,
}

fn blend_bands(
    receiver: &LinearImage,
    donor: &LinearImage,
    weight: &[f32],
    fine_levels: usize,
    choice: BandChoice,
) -> Result<LinearImage, AgeError> {
    let Some(bands) = weighted_difference_bands(receiver, donor, weight, fine_levels, choice)? else {
        return Ok(receiver.clone());
    };
    let delta = collapse(&bands);
    let pixels =
        receiver.pixels.par_iter().zip(&delta.pixels).map(|(r, d)| [r[0] + d[0], r[1] + d[1], r[2] + d[2]]).collect();
    Ok(LinearImage { width: receiver.width, height: receiver.height, pixels })
}

/// `w_l · Lap(donor − receiver)_l` for the blended levels, zero for the coarser ones and
/// the residual; `None` when nothing is blended (empty image or no level). Zero also
/// where `choice` does not take the donor's band value.
fn weighted_difference_bands(
    receiver: &LinearImage,
    donor: &LinearImage,
    weight: &[f32],
    fine_levels: usize,
    choice: BandChoice,
) -> Result<Option<Vec<LinearImage>>, AgeError> {
    let (w, h) = (receiver.width, receiver.height);
    let n = w as usize * h as usize;
    if receiver.pixels.len() != n || donor.pixels.len() != donor.width as usize * donor.height as usize {
        return Err(AgeError::Invalid(format!(
            "detail transfer: receiver {}×{} has {} texels, donor {}×{} has {}",
            w,
            h,
            receiver.pixels.len(),
            donor.width,
            donor.height,
            donor.pixels.len()
        )));
    }
    if weight.len() != n {
        return Err(AgeError::Invalid(format!(
            "detail transfer: the weight has {} values but the {}×{} receiver texture has {} texels",
            weight.len(),
            w,
            h,
            n
        )));
    }
    if n == 0 || fine_levels == 0 {
        return Ok(None);
    }
    if donor.pixels.is_empty() {
        return Err(AgeError::Invalid(format!(
            "detail transfer: the donor texture is empty ({}×{})",
            donor.width, donor.height
        )));
    }
    let donor = resample_bilinear(donor, w, h);
    let difference = LinearImage {
        width: w,
        height: h,
        pixels: donor
            .pixels
            .par_iter()
            .zip(&receiver.pixels)
            .map(|(d, r)| [d[0] - r[0], d[1] - r[1], d[2] - r[2]])
            .collect(),
    };
    let mut bands = laplacian_pyramid(&difference, fine_levels + 1);
    let weights = gaussian_pyramid_scalar(weight, w, h, fine_levels + 1);
    let blended = (bands.len() - 1).min(fine_levels);
    if choice != BandChoice::All {
        let own = laplacian_pyramid(receiver, fine_levels + 1);
        for (band, own) in bands.iter_mut().zip(&own).take(blended) {
            band.pixels.par_iter_mut().zip(&own.pixels).for_each(|(d, r)| {
                // The donor's band value is the receiver's plus the difference.
                let donor_value = luminance([r[0] + d[0], r[1] + d[1], r[2] + d[2]]);
                let stronger = donor_value.abs() > luminance(*r).abs();
                if stronger != (choice == BandChoice::Stronger) {
                    *d = [0.0; 3];
                }
            });
        }
    }
    for (band, wl) in bands.iter_mut().zip(&weights).take(blended) {
        band.pixels.par_iter_mut().zip(&wl.values).for_each(|(p, &a)| {
            let a = a.clamp(0.0, 1.0);
            *p = [p[0] * a, p[1] * a, p[2] * a];
        });
    }
    // Coarser levels and the residual of the difference are dropped: the receiver's own.
    for band in &mut bands[blended..] {
        band.pixels.iter_mut().for_each(|p| *p = [0.0; 3]);
    }
    Ok(Some(bands))
}

/// Deepest darkening a detail transfer may cause (a luminance gain): deep wrinkles.
pub const MIN_DETAIL_GAIN: f32 = 0.5;
/// Strongest brightening when ageing: where the donor lacks a dark detail of the receiver.
pub const MAX_AGEING_BRIGHTENING: f32 = 1.15;
/// Strongest brightening when rejuvenating: the receiver's wrinkles and spots lift. At 2
/// a young donor's bright skin lifted the dark corners of FG-NET mouths into an orange
/// glow; 1.4 keeps the apparent rejuvenation (80 photos, −20…−5 years: MAE 5.64 → 5.60)
/// and brings the identity distance p50 from 0.364 to 0.342.
pub const MAX_REJUVENATING_BRIGHTENING: f32 = 1.4;

/// Deepest darkening a rejuvenating detail transfer may cause. A young donor's weaker band
/// at the coarse levels flattens the photo's own light where the delighting left it: on
/// side-lit faces (045A32) the lit cheek fell to 0.6 of its brightness, a flat grey patch.
/// Young skin is smoother, not darker; at 0.9 rejuvenation measures the same (80 photos,
/// −20…−5 years: MAE 5.20 → 5.23) and the identity distance p50 falls from 0.274 to 0.249.
pub const MIN_REJUVENATING_GAIN: f32 = 0.9;

/// `before` scaled per texel by the luminance gain from `before` to `after`, clamped to
/// `[min_gain, max_gain]`: the change becomes grey (the receiver's colour is kept) and
/// bounded. Texels without light in `before` take `after`.
pub fn luminance_change(before: &LinearImage, after: &LinearImage, min_gain: f32, max_gain: f32) -> LinearImage {
    let pixels = before
        .pixels
        .par_iter()
        .zip(&after.pixels)
        .map(|(b, a)| {
            let l0 = luminance(*b);
            if l0 <= 1e-6 {
                return *a;
            }
            let gain = (luminance(*a) / l0).clamp(min_gain, max_gain);
            b.map(|c| c * gain)
        })
        .collect();
    LinearImage { width: before.width, height: before.height, pixels }
}

/// Bilinear resampling to `width × height` (identity when the size already matches).
fn resample_bilinear(image: &LinearImage, width: u32, height: u32) -> LinearImage {
    if image.width == width && image.height == height {
        return image.clone();
    }
    let sx = image.width as f32 / width as f32;
    let sy = image.height as f32 / height as f32;
    let pixels = (0..width as usize * height as usize)
        .into_par_iter()
        .map(|i| {
            let (x, y) = ((i % width as usize) as f32, (i / width as usize) as f32);
            image.sample_bilinear((x + 0.5) * sx, (y + 0.5) * sy)
        })
        .collect();
    LinearImage { width, height, pixels }
}

/// m(x) of eq 5.1 on a `width × height` texture: 1 on skin, 0 on the regions that keep
/// their own detail ([`KEEP_REGIONS`]: eyes, brows, lips) and outside the UV layout.
/// Region vertex indicators are interpolated over the UV triangles; the border is then
/// softened on the skin side only — `m = m_hard · (1 − min(1, 2·blur_σ(1 − m_hard)))`,
/// the blur running over layout texels only so that UV seams do not fade — so the kept
/// regions stay exactly 0 and the fall-off to 1 spans about 2σ of skin. A missing region
/// name excludes nothing; without a "skin" region every layout texel is skin.
pub fn feature_mask(model: &Model, width: u32, height: u32, soft_texels: f32) -> Vec<f32> {
    let mesh = &model.mesh;
    let vertices = mesh.vertex_count as usize;
    let region = |name: &str| mesh.regions.iter().find(|r| r.name == name);
    let mut per_vertex = match region("skin") {
        Some(skin) => {
            let mut v = vec![0.0f32; vertices];
            skin.vertices.iter().filter(|&&i| (i as usize) < vertices).for_each(|&i| v[i as usize] = 1.0);
            v
        }
        None => vec![1.0f32; vertices],
    };
    for name in KEEP_REGIONS {
        if let Some(r) = region(name) {
            r.vertices.iter().filter(|&&i| (i as usize) < vertices).for_each(|&i| per_vertex[i as usize] = 0.0);
        }
    }
    // Per UV corner: the value of the vertex that corner belongs to.
    let mut per_uv = vec![[0.0f32; 1]; mesh.uvs.len()];
    for (t, uv_t) in mesh.triangles.iter().zip(&mesh.uv_triangles) {
        for (&v, &u) in t.iter().zip(uv_t) {
            if let (Some(&value), Some(slot)) = (per_vertex.get(v as usize), per_uv.get_mut(u as usize)) {
                slot[0] = value;
            }
        }
    }
    let uv_triangles: Vec<[u32; 3]> =
        mesh.uv_triangles.iter().copied().filter(|t| t.iter().all(|&u| (u as usize) < mesh.uvs.len())).collect();
    let raster = rasterize_uv(&mesh.uvs, &uv_triangles, width, height);
    let n = width as usize * height as usize;
    let covered: Vec<f32> = (0..n).map(|i| if raster.covered(i) { 1.0 } else { 0.0 }).collect();
    let hard: Vec<f32> =
        (0..n).map(|i| raster.interpolate(i, &uv_triangles, &per_uv).map_or(0.0, |v| v[0].clamp(0.0, 1.0))).collect();
    if soft_texels <= 0.0 || !soft_texels.is_finite() {
        return hard;
    }
    let outside: Vec<f32> = hard.iter().zip(&covered).map(|(m, c)| c * (1.0 - m)).collect();
    let blurred_outside = gaussian_blur(&outside, width as usize, height as usize, soft_texels);
    let blurred_cover = gaussian_blur(&covered, width as usize, height as usize, soft_texels);
    (0..n)
        .map(|i| {
            if covered[i] == 0.0 || hard[i] == 0.0 {
                return 0.0;
            }
            let near = if blurred_cover[i] > 0.0 { blurred_outside[i] / blurred_cover[i] } else { 0.0 };
            hard[i] * (1.0 - (2.0 * near).min(1.0))
        })
        .collect()
}

/// Squared Euclidean distance over the leading coefficients both vectors have.
fn squared_distance(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Chooses the detail donor for a receiver of `receiver_age` aged (or rejuvenated) to
/// `target_age`, following the thesis's advice that the donor's age be close to the
/// target (§5.1) and its face similar (nearest in model space):
///
/// 1. Suitable ages: for ageing (`target_age ≥ receiver_age`) donors older than the
///    receiver with `age ≥ target_age − 5`; for rejuvenation donors younger than the
///    receiver with `age ≤ target_age + 5`.
/// 2. Prefer the age nearest the target: keep the suitable donors within 10 years of the
///    youngest suitable one (ageing) or the oldest (rejuvenation).
/// 3. Among those, the nearest in model space: Euclidean distance over the shared leading
///    shape coefficients plus, when `texture_coefficients` is given, the shared leading
///    texture coefficients (σ units); ties go to the age nearer the target.
///
/// When no donor is of suitable age, the one whose age is closest to the target (ties:
/// nearest in model space). `None` only for an empty list.
pub fn choose_donor<'a>(
    donors: &'a [Donor],
    shape_coefficients: &[f32],
    texture_coefficients: Option<&[f32]>,
    target_age: f32,
    receiver_age: f32,
) -> Option<&'a Donor> {
    let distance = |d: &Donor| {
        squared_distance(&d.shape_coefficients, shape_coefficients)
            + texture_coefficients.map_or(0.0, |t| squared_distance(&d.texture_coefficients, t))
    };
    let ageing = target_age >= receiver_age;
    let suitable: Vec<&Donor> = donors
        .iter()
        .filter(|d| {
            if ageing {
                d.age > receiver_age && d.age >= target_age - AGE_SLACK
            } else {
                d.age < receiver_age && d.age <= target_age + AGE_SLACK
            }
        })
        .collect();
    let age_gap = |d: &Donor| (d.age - target_age).abs();
    if suitable.is_empty() {
        return donors
            .iter()
            .min_by(|a, b| age_gap(a).total_cmp(&age_gap(b)).then(distance(a).total_cmp(&distance(b))));
    }
    let best_age = if ageing {
        suitable.iter().map(|d| d.age).fold(f32::INFINITY, f32::min)
    } else {
        suitable.iter().map(|d| d.age).fold(f32::NEG_INFINITY, f32::max)
    };
    suitable
        .into_iter()
        .filter(|d| (d.age - best_age).abs() <= AGE_BAND)
        .min_by(|a, b| distance(a).total_cmp(&distance(b)).then(age_gap(a).total_cmp(&age_gap(b))))
}

#[cfg(test)]
mod tests {
    use super::*;
    use faceage_formats::model::Region;

    use crate::details::pyramid::tests::noise;

    /// A smooth image (period ≈ the image size) plus fine noise of amplitude `fine`.
    fn textured(w: u32, h: u32, phase: f32, fine: f32, seed: u64) -> LinearImage {
        let n = noise(seed, (w * h * 3) as usize);
        let pixels = (0..(w * h) as usize)
            .map(|i| {
                let (x, y) = ((i % w as usize) as f32 / w as f32, (i / w as usize) as f32 / h as f32);
                let base = 0.5 + 0.2 * (std::f32::consts::TAU * x + phase).sin() * (std::f32::consts::PI * y).cos();
                std::array::from_fn(|k| base + 0.05 * k as f32 + fine * (n[3 * i + k] - 0.5))
            })
            .collect();
        LinearImage { width: w, height: h, pixels }
    }

    fn level_rms(a: &LinearImage, b: &LinearImage) -> f32 {
        let s: f32 = a.pixels.iter().zip(&b.pixels).flat_map(|(p, q)| (0..3).map(move |k| (p[k] - q[k]).powi(2))).sum();
        (s / (3 * a.pixels.len()) as f32).sqrt()
    }

    #[test]
    fn blended_pyramid_is_eq_5_3_level_by_level() {
        let (w, h) = (97, 64);
        let receiver = textured(w, h, 0.0, 0.1, 1);
        let donor = textured(w, h, 2.0, 0.3, 2);
        // A weight varying across the image (a ramp), so w_l differs per level.
        let weight: Vec<f32> = (0..w * h).map(|i| (i % w) as f32 / (w - 1) as f32).collect();
        let fine = 3;
        let delta = weighted_difference_bands(&receiver, &donor, &weight, fine, BandChoice::All).unwrap().unwrap();
        let (pr, pd) = (laplacian_pyramid(&receiver, fine + 1), laplacian_pyramid(&donor, fine + 1));
        let wl = gaussian_pyramid_scalar(&weight, w, h, fine + 1);
        assert_eq!(delta.len(), fine + 1);
        for l in 0..=fine {
            for i in 0..pr[l].pixels.len() {
                let a = if l < fine { wl[l].values[i] } else { 0.0 };
                for k in 0..3 {
                    let expected = pr[l].pixels[i][k] * (1.0 - a) + pd[l].pixels[i][k] * a;
                    let got = pr[l].pixels[i][k] + delta[l].pixels[i][k];
                    assert!((got - expected).abs() < 1e-5, "level {l} texel {i}: {got} vs {expected}");
                }
            }
        }
        // And the result is that pyramid collapsed.
        let blended: Vec<LinearImage> = pr
            .iter()
            .zip(&delta)
            .map(|(r, d)| LinearImage {
                width: r.width,
                height: r.height,
                pixels: r.pixels.iter().zip(&d.pixels).map(|(a, b)| std::array::from_fn(|k| a[k] + b[k])).collect(),
            })
            .collect();
        let result = blend_details(&receiver, &donor, &weight, fine).unwrap();
        let err = result
            .pixels
            .iter()
            .zip(&collapse(&blended).pixels)
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0, f32::max);
        assert!(err < 1e-5, "{err}");
    }

    #[test]
    fn ageing_takes_only_the_donors_stronger_detail() {
        let (w, h) = (128, 128);
        let full = vec![1.0; (w * h) as usize];
        let grainy = textured(w, h, 0.0, 0.2, 1);
        let smooth_donor = textured(w, h, 1.0, 0.0, 2);
        let fine_rms =
            |image: &LinearImage| level_rms(&laplacian_pyramid(image, 2)[0], &LinearImage::filled(w, h, [0.0; 3]));
        // A smooth donor leaves a grainy receiver as it is; eq 5.3 would smooth it.
        let kept = add_stronger_details(&grainy, &smooth_donor, &full, DETAIL_LEVELS).unwrap();
        let replaced = blend_details(&grainy, &smooth_donor, &full, DETAIL_LEVELS).unwrap();
        assert!(fine_rms(&kept) > 0.95 * fine_rms(&grainy), "{} vs {}", fine_rms(&kept), fine_rms(&grainy));
        assert!(fine_rms(&replaced) < 0.2 * fine_rms(&grainy), "{}", fine_rms(&replaced));
        // A grainier donor still gives its detail: the finest level ends near the donor's.
        let grainier = textured(w, h, 1.0, 0.6, 3);
        let aged = add_stronger_details(&grainy, &grainier, &full, DETAIL_LEVELS).unwrap();
        assert!(fine_rms(&aged) > 0.7 * fine_rms(&grainier), "{} vs {}", fine_rms(&aged), fine_rms(&grainier));
    }

    #[test]
    fn rejuvenation_takes_only_the_donors_weaker_detail() {
        let (w, h) = (128, 128);
        let full = vec![1.0; (w * h) as usize];
        let grainy = textured(w, h, 0.0, 0.2, 1);
        let fine_rms =
            |image: &LinearImage| level_rms(&laplacian_pyramid(image, 2)[0], &LinearImage::filled(w, h, [0.0; 3]));
        // A smooth donor smooths a grainy receiver, as eq 5.3 does.
        let smooth_donor = textured(w, h, 1.0, 0.0, 2);
        let smoothed = take_weaker_details(&grainy, &smooth_donor, &full, DETAIL_LEVELS).unwrap();
        assert!(fine_rms(&smoothed) < 0.2 * fine_rms(&grainy), "{} vs {}", fine_rms(&smoothed), fine_rms(&grainy));
        // A grainier donor gives little of its stronger detail (the choice is made on
        // luminance, so single channels of weaker-luminance values still add some grain);
        // eq 5.3 takes it all, three times the receiver's.
        let grainier = textured(w, h, 1.0, 0.6, 3);
        let kept = take_weaker_details(&grainy, &grainier, &full, DETAIL_LEVELS).unwrap();
        let replaced = blend_details(&grainy, &grainier, &full, DETAIL_LEVELS).unwrap();
        assert!(fine_rms(&kept) < 1.5 * fine_rms(&grainy), "{} vs {}", fine_rms(&kept), fine_rms(&grainy));
        assert!(fine_rms(&replaced) > 2.0 * fine_rms(&grainy), "{}", fine_rms(&replaced));
    }

    #[test]
    fn full_weight_takes_the_donors_fine_levels_and_keeps_the_receivers_coarse_ones() {
        let (w, h) = (512, 512);
        let receiver = textured(w, h, 0.0, 0.1, 1);
        let donor = textured(w, h, 2.0, 0.3, 2);
        let result = blend_details(&receiver, &donor, &vec![1.0; (w * h) as usize], DETAIL_LEVELS).unwrap();
        let depth = DETAIL_LEVELS + 3;
        let (pr, pd, p) =
            (laplacian_pyramid(&receiver, depth), laplacian_pyramid(&donor, depth), laplacian_pyramid(&result, depth));
        for l in 0..depth {
            let (to_r, to_d, r_vs_d) = (level_rms(&p[l], &pr[l]), level_rms(&p[l], &pd[l]), level_rms(&pr[l], &pd[l]));
            // The pyramid is overcomplete and neighbouring bands overlap in frequency, so the
            // result's own pyramid equals the blended one (exact, test above) only away from
            // the split between levels 4 and 5; the two levels next to it still lean the
            // right way and level 4 itself is a mix (measured: 0.6 of the gap to either).
            let (wanted, other) = if l < DETAIL_LEVELS { (to_d, to_r) } else { (to_r, to_d) };
            if l + 2 < DETAIL_LEVELS || l > DETAIL_LEVELS {
                assert!(wanted < 0.1 * r_vs_d, "level {l}: {wanted} off, donor–receiver {r_vs_d}");
            } else if l + 1 != DETAIL_LEVELS {
                assert!(wanted < 0.5 * other, "level {l}: {wanted} off, {other} from the other");
            }
        }
    }

    #[test]
    fn zero_weight_leaves_the_receiver_unchanged() {
        let (w, h) = (97, 64);
        let receiver = textured(w, h, 0.0, 0.1, 3);
        let donor = textured(w, h, 1.0, 0.3, 4);
        let same = blend_details(&receiver, &donor, &vec![0.0; (w * h) as usize], DETAIL_LEVELS).unwrap();
        assert_eq!(same, receiver);
        // Weight 0 on the left half: texels far from the edge (> 2^levels·2) stay exact,
        // those on the right change.
        let weight: Vec<f32> = (0..w * h).map(|i| if i % w < 48 { 0.0 } else { 1.0 }).collect();
        let mixed = blend_details(&receiver, &donor, &weight, 3).unwrap();
        for y in 0..h {
            for x in 0..20 {
                assert_eq!(mixed.get(x, y), receiver.get(x, y), "({x}, {y})");
            }
        }
        let changed = (80..w).filter(|&x| mixed.get(x, 30) != receiver.get(x, 30)).count();
        assert!(changed > 10);
    }

    #[test]
    fn donor_of_another_size_is_resampled_and_bad_weights_are_rejected() {
        let receiver = textured(64, 64, 0.0, 0.1, 5);
        let donor = textured(128, 128, 0.0, 0.1, 6);
        let out = blend_details(&receiver, &donor, &vec![0.5; 64 * 64], DETAIL_LEVELS).unwrap();
        assert_eq!((out.width, out.height), (64, 64));
        let err = blend_details(&receiver, &donor, &[0.5; 10], DETAIL_LEVELS).unwrap_err().to_string();
        assert!(err.contains("10") && err.contains("64×64"), "{err}");
    }

    #[test]
    fn transfer_amount_is_eq_5_2_clamped() {
        assert_eq!(transfer_amount(30.0, 70.0, 30.0), 0.0);
        assert_eq!(transfer_amount(30.0, 70.0, 70.0), 1.0);
        assert!((transfer_amount(30.0, 70.0, 40.0) - 0.25).abs() < 1e-6);
        assert_eq!(transfer_amount(30.0, 70.0, 90.0), 1.0);
        assert_eq!(transfer_amount(30.0, 70.0, 20.0), 0.0);
        // Rejuvenation: a 10-year-old donor for a 50-year-old going to 30.
        assert!((transfer_amount(50.0, 10.0, 30.0) - 0.5).abs() < 1e-6);
        assert_eq!(transfer_amount(40.0, 40.0, 60.0), 0.0);
    }

    fn donor(id: &str, age: f32, shape: &[f32], texture: &[f32]) -> Donor {
        Donor {
            id: id.into(),
            age,
            shape_coefficients: shape.to_vec(),
            texture_coefficients: texture.to_vec(),
            texture: LinearImage::filled(1, 1, [0.5; 3]),
            confidence: Vec::new(),
            wrinkles: Vec::new(),
            wrinkle_source: "none".into(),
        }
    }

    #[test]
    fn choose_donor_takes_the_nearest_of_suitable_age() {
        let donors = vec![
            donor("young-near", 25.0, &[0.0, 0.0], &[0.0]),
            donor("old-far", 68.0, &[3.0, 3.0], &[2.0]),
            donor("old-near", 72.0, &[0.5, 0.0], &[0.1]),
            donor("older-nearest", 85.0, &[0.0, 0.0], &[0.0]),
            donor("mid", 50.0, &[0.1, 0.0], &[0.0]),
        ];
        let me = [0.0, 0.0, 1.0];
        let pick = |target, receiver, tex: Option<&[f32]>| {
            choose_donor(&donors, &me, tex, target, receiver).unwrap().id.clone()
        };
        // Ageing 30 → 70: suitable ≥ 65, band 68–78: old-near is nearest (85 is too old).
        assert_eq!(pick(70.0, 30.0, Some(&[0.0])), "old-near");
        assert_eq!(pick(70.0, 30.0, None), "old-near");
        // Texture coefficients count when given (over the shared leading ones).
        let pair =
            [donor("shape-near", 70.0, &[0.5, 0.0], &[3.0, 9.0]), donor("texture-near", 72.0, &[1.0, 0.0], &[0.0])];
        assert_eq!(choose_donor(&pair, &me, None, 70.0, 30.0).unwrap().id, "shape-near");
        assert_eq!(choose_donor(&pair, &me, Some(&[0.0]), 70.0, 30.0).unwrap().id, "texture-near");
        // Rejuvenating 60 → 30: suitable ≤ 35 and younger than 60: young-near.
        assert_eq!(pick(30.0, 60.0, None), "young-near");
        // Ageing to 95: nobody ≥ 90, so the age nearest the target.
        assert_eq!(pick(95.0, 30.0, None), "older-nearest");
        // Rejuvenating 25 → 10: nobody younger than 25, nearest age to 10.
        assert_eq!(pick(10.0, 25.0, None), "young-near");
        assert!(choose_donor(&[], &me, None, 50.0, 30.0).is_none());
        // Model space decides within the band: move the query next to old-far.
        assert_eq!(choose_donor(&donors, &[3.0, 3.0], Some(&[2.0]), 70.0, 30.0).unwrap().id, "old-far");
    }

    /// The example model (41×41 grid, UV = grid position) with an "eyes" region of the
    /// vertices in a disc and an optional "skin" region.
    fn grid_model(with_skin: bool) -> Model {
        let mut model = crate::example_model();
        let g = 41usize; // example model grid side
        let eyes: Vec<u32> = (0..g * g)
            .filter(|i| {
                let (x, y) = ((i % g) as f32, (i / g) as f32);
                (x - 12.0).powi(2) + (y - 14.0).powi(2) <= 16.0
            })
            .map(|i| i as u32)
            .collect();
        model.mesh.regions.push(Region { name: "eyes".into(), vertices: eyes });
        if !with_skin {
            model.mesh.regions.retain(|r| r.name != "skin");
        }
        model
    }

    #[test]
    fn feature_mask_is_zero_on_the_eyes_and_one_on_far_skin() {
        for with_skin in [true, false] {
            let model = grid_model(with_skin);
            let (w, h) = (160u32, 160u32);
            let mask = feature_mask(&model, w, h, 3.0);
            // Eye centre: grid (12, 14) → texel (12/40·160, 14/40·160) = (48, 56).
            assert_eq!(mask[56 * w as usize + 48], 0.0);
            for (x, y) in [(120usize, 120usize), (20, 130), (130, 20)] {
                assert!((mask[y * w as usize + x] - 1.0).abs() < 1e-6, "({x}, {y}): {}", mask[y * w as usize + x]);
            }
            // Soft: some texel between the eye edge (radius 4 grid = 16 texels) and far skin is in (0, 1).
            let ramp: Vec<f32> = (64..90).map(|x| mask[56 * w as usize + x]).collect();
            assert!(ramp.iter().any(|&v| v > 0.05 && v < 0.95), "{ramp:?}");
            assert!(ramp.windows(2).all(|p| p[1] >= p[0] - 1e-6), "{ramp:?}");
            assert!(mask.iter().all(|&v| (0.0..=1.0).contains(&v)));
        }
        // The example face covers the whole UV square; a larger texture still has no texel outside.
        let model = crate::example_model();
        assert!(feature_mask(&model, 64, 64, 2.0).iter().all(|&v| (v - 1.0).abs() < 1e-6));
    }

    #[test]
    fn feature_mask_outside_the_layout_and_in_unknown_regions() {
        let mut model = crate::example_model();
        // Shrink the layout into the top-left quarter of UV space.
        model.mesh.uvs.iter_mut().for_each(|uv| *uv = [uv[0] * 0.5, uv[1] * 0.5]);
        model.mesh.regions.push(Region { name: "nose".into(), vertices: (0..41 * 41).collect() });
        let mask = feature_mask(&model, 64, 64, 2.0);
        assert_eq!(mask[50 * 64 + 50], 0.0); // outside the layout
        assert!((mask[16 * 64 + 16] - 1.0).abs() < 1e-6); // the nose is not excluded
                                                          // No fade at the layout's edge (a UV seam): the texel next to the border is skin.
        assert!((mask[16 * 64 + 30] - 1.0).abs() < 1e-6, "{}", mask[16 * 64 + 30]);
    }

    #[test]
    #[ignore = "timing: cargo test --release -p faceage --lib details::transfer -- --ignored --nocapture"]
    fn time_1024_blend() {
        let receiver = textured(1024, 1024, 0.0, 0.1, 7);
        let donor = textured(1024, 1024, 1.0, 0.3, 8);
        let weight = vec![0.7; 1024 * 1024];
        let _ = blend_details(&receiver, &donor, &weight, DETAIL_LEVELS).unwrap();
        let start = std::time::Instant::now();
        let runs = 5;
        for _ in 0..runs {
            std::hint::black_box(blend_details(&receiver, &donor, &weight, DETAIL_LEVELS).unwrap());
        }
        let blend = start.elapsed().as_secs_f64() * 1000.0 / runs as f64;
        let start = std::time::Instant::now();
        for _ in 0..runs {
            std::hint::black_box(collapse(&laplacian_pyramid(&receiver, 6)));
        }
        let pyr = start.elapsed().as_secs_f64() * 1000.0 / runs as f64;
        println!("1024² 6-level pyramid build + collapse: {pyr:.1} ms; blend_details (5 levels): {blend:.1} ms");
    }
}
