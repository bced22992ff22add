//! Phantom population → builder → runtime, checked against the generator's ground truth.
//!
//! One small population (120 scans, 64² textures) is generated once per test binary
//! and shared; the full-size runs are in scripts/demo.sh and the benchmarks.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use faceage::model_space::{age_step, instance, positions, project};
use faceage::{AgeOptions, Ager, CueScales};
use faceage_builder::build::{build_model, BuildOptions, BuildReport};
use faceage_builder::fixture_folder::FixtureFolder;
use faceage_builder::phantom::population::{generate, Generator, PhantomArgs};
use faceage_formats::container::{load_model, save_model};
use faceage_formats::model::Model;
use faceage_formats::scan::open_scan_folder;

const SEED: u64 = 7;
const COUNT: usize = 120;
const TEXTURE: u32 = 64;
const AO_RAYS: usize = 16;

struct Fixture {
    _dir: FixtureFolder,
    root: PathBuf,
    model: Model,
    report: BuildReport,
}

fn small_args(out: PathBuf, count: usize, seed: u64, portrait: u32) -> PhantomArgs {
    PhantomArgs {
        texture_size: TEXTURE,
        ao_rays: AO_RAYS,
        portrait_size: portrait,
        ..PhantomArgs::new(out, count, seed)
    }
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let dir =
            FixtureFolder::new(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("end_to_end")).expect("fixture folder");
        let root = dir.path().join("phantom");
        generate(&small_args(root.clone(), COUNT, SEED, 384)).expect("phantom generation");
        let folder = open_scan_folder(&root).expect("the phantom folder opens");
        let options = BuildOptions { texture_size: Some(TEXTURE), ..BuildOptions::default() };
        let (model, report) = build_model(&folder, &options).expect("build");
        Fixture { _dir: dir, root, model, report }
    })
}

#[test]
fn recovered_age_directions_match_the_truth() {
    let f = fixture();
    let truth = f.report.truth.as_ref().expect("the phantom folder has a truth file");
    eprintln!(
        "shape cosine {:.4}, texture cosine {:?}, shape LOO MAE {:.2} y, texture LOO MAE {:?}",
        truth.age_shape_cosine,
        truth.age_texture_cosine,
        f.report.age.shape.loo_mae_years,
        f.report.age.texture.as_ref().map(|t| t.loo_mae_years)
    );
    assert!(truth.age_shape_cosine >= 0.95, "shape age direction cosine {}", truth.age_shape_cosine);
    let texture_cosine = truth.age_texture_cosine.expect("texture truth");
    assert!(texture_cosine >= 0.95, "texture age direction cosine {texture_cosine}");
    assert!(f.report.age.shape.lambda_inside_range, "shape λ {} at the end of the sweep", f.report.age.shape.lambda);
    let texture = f.report.age.texture.as_ref().expect("texture regression");
    assert!(texture.lambda_inside_range, "texture λ {} at the end of the sweep", texture.lambda);
    // The recorded age differs from the biological one by N(0, 4 y): the LOO error
    // cannot be far below that, and a working regression is not far above it.
    assert!(f.report.age.shape.loo_mae_years > 1.0 && f.report.age.shape.loo_mae_years < 8.0);
}

#[test]
fn model_file_round_trip_of_a_built_model() {
    let f = fixture();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.fam");
    save_model(&f.model, &path).unwrap();
    assert_eq!(load_model(&path).unwrap(), f.model);
}

/// Ageing a held-out subject by +30 years in model space reproduces the generator's
/// own +30-year change of shape.
#[test]
fn thirty_years_in_model_space_match_the_generator() {
    let f = fixture();
    let generator = Generator::new(SEED, TEXTURE, 20, AO_RAYS).unwrap();
    let age = f.model.age.as_ref().unwrap();
    let rms = |a: &[[f32; 3]], b: &[[f32; 3]]| {
        let s: f64 = a.iter().zip(b).map(|(p, q)| (0..3).map(|i| ((p[i] - q[i]) as f64).powi(2)).sum::<f64>()).sum();
        (s / a.len() as f64).sqrt()
    };
    let mut worst: f64 = 0.0;
    for (k, start) in [25.0f32, 40.0, 50.0].into_iter().enumerate() {
        let index = 1_000_000 + k as u64;
        let young = generator.subject(index, Some(start));
        let old = generator.subject(index, Some(start + 30.0));
        let flat: Vec<f32> = young.positions.iter().flatten().copied().collect();
        let c = project(&f.model.shape, &flat);
        let step = age_step(&age.shape, 30.0);
        let aged: Vec<f32> = c.iter().zip(&step).map(|(a, b)| a + b).collect();
        let fitted = positions(&instance(&f.model.shape, &c));
        let predicted = positions(&instance(&f.model.shape, &aged));
        // Compare the change of shape: the model's +30 years against the generator's.
        let predicted_change: Vec<[f32; 3]> =
            fitted.iter().zip(&predicted).map(|(a, b)| [b[0] - a[0], b[1] - a[1], b[2] - a[2]]).collect();
        let true_change: Vec<[f32; 3]> =
            young.positions.iter().zip(&old.positions).map(|(a, b)| [b[0] - a[0], b[1] - a[1], b[2] - a[2]]).collect();
        let zero = vec![[0.0f32; 3]; true_change.len()];
        let error = rms(&predicted_change, &true_change);
        let change = rms(&true_change, &zero);
        eprintln!(
            "start {start}: +30 y change RMS error {error:.4} cm of a true change RMS {change:.4} cm; \
             model-space residual of the subject {:.4} cm",
            rms(&fitted, &young.positions)
        );
        worst = worst.max(error / change);
    }
    // Bound: 35% of the true change. The direction is estimated from 100 scans whose
    // identity varies far more than age does (cosine ≈ 0.95, i.e. ~30% of the length in
    // error) and the recorded ages are noisy by 4 years, which lengthens the step by
    // about var(noise)/var(age) ≈ 5%.
    assert!(worst < 0.35, "+30-year model-space ageing is off by {:.1}% of the true change", 100.0 * worst);
}

/// The phantom's demo portrait: photo, landmarks and the age it shows.
fn demo_inputs(root: &Path) -> (faceage::LinearImage, Vec<[f32; 2]>, f32) {
    let demo = root.join("demo");
    let meta: serde_json::Value = serde_json::from_slice(&std::fs::read(demo.join("portrait.json")).unwrap()).unwrap();
    let photo = faceage::read_photo(&demo.join("portrait.png")).unwrap();
    let landmarks = faceage::read_pts(&demo.join("portrait.pts")).unwrap();
    (photo, landmarks, meta["age"].as_f64().unwrap() as f32)
}

#[test]
fn the_demo_portrait_ages_and_the_current_age_is_the_identity() {
    let f = fixture();
    let (photo, landmarks, current) = demo_inputs(&f.root);
    let ager = Ager::new(&f.model, photo.clone(), &landmarks, current, AgeOptions::default()).unwrap();
    assert!(ager.fit().rms_px < 0.01 * photo.width as f32, "landmark fit rms {} px", ager.fit().rms_px);

    let same = ager.age_to(current).unwrap();
    let max_same = same.image.largest_difference(&photo);
    assert!(max_same < 1e-3, "ageing to the current age changed a pixel by {max_same}");

    let older = ager.age_to(current + 40.0).unwrap();
    assert!(
        older.stats.max_displacement_px > 0.5,
        "40 years moved the face only {} px",
        older.stats.max_displacement_px
    );
    let changed = older
        .image
        .pixels
        .iter()
        .zip(&photo.pixels)
        .filter(|(a, b)| (0..3).any(|k| (a[k] - b[k]).abs() > 0.01))
        .count();
    assert!(changed > 100, "only {changed} pixels changed");
    // The image border is the Laplace boundary: it must not move.
    let w = photo.width;
    for x in 0..w {
        assert_eq!(older.image.get(x, 0), photo.get(x, 0));
    }
}

#[test]
fn the_colour_cue_moves_the_skin_colour_as_far_as_its_scale_says() {
    let f = fixture();
    // The colour's step alone: no shape step (and so no shading change), no detail.
    let colour_change = |colour: f32| {
        let options = AgeOptions {
            cue_scales: CueScales { shape: 0.0, colour, detail_contrast: 1.0 },
            details: faceage::details::receiver::DetailMode::Off,
            spots: false,
            ..AgeOptions::default()
        };
        let (ager, photo, _, current) = demo_ager(f, options);
        let aged = ager.age_to(current + 30.0).unwrap();
        assert_eq!(aged.stats.max_displacement_px, 0.0);
        aged.image
            .pixels
            .iter()
            .zip(&photo.pixels)
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).sum::<f32>())
            .sum::<f32>()
    };
    let (none, one, two) = (colour_change(0.0), colour_change(1.0), colour_change(2.0));
    assert!(none < 1e-3 * one, "no colour step changed the photo by {none} against {one}");
    assert!(one > 1.0 && (two / one - 2.0).abs() < 0.2, "twice the step changed {} times as much", two / one);
}

#[test]
fn ages_outside_0_to_120_are_refused() {
    let f = fixture();
    let (photo, landmarks, current) = demo_inputs(&f.root);
    let ager = Ager::new(&f.model, photo, &landmarks, current, AgeOptions::default()).unwrap();
    for bad in [-1.0f32, 121.0, f32::NAN] {
        let err = ager.age_to(bad).unwrap_err().to_string();
        assert!(err.contains("outside 0–120"), "{err}");
    }
}

fn files_under(root: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.push((path.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&path).unwrap()));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn the_same_seed_writes_the_same_bytes_and_another_seed_other_faces() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (dir.path().join("a"), dir.path().join("b"), dir.path().join("c"));
    generate(&small_args(a.clone(), 3, 11, 128)).unwrap();
    generate(&small_args(b.clone(), 3, 11, 128)).unwrap();
    generate(&small_args(c.clone(), 3, 12, 128)).unwrap();
    let (fa, fb, fc) = (files_under(&a), files_under(&b), files_under(&c));
    assert!(fa.len() > 10);
    assert_eq!(fa, fb, "same seed, different files");
    let mesh = |files: &[(PathBuf, Vec<u8>)]| files.iter().find(|(p, _)| p.ends_with("s0001.ply")).unwrap().1.clone();
    assert_ne!(mesh(&fa), mesh(&fc), "another seed gave the same face");
}

/// The demo portrait's fit, shared by the combined-model tests.
fn demo_ager(f: &Fixture, options: AgeOptions) -> (Ager<'_>, faceage::LinearImage, Vec<[f32; 2]>, f32) {
    let (photo, landmarks, current) = demo_inputs(&f.root);
    let ager = Ager::new(&f.model, photo.clone(), &landmarks, current, options).unwrap();
    (ager, photo, landmarks, current)
}

/// Pixel indices farther than `margin` (fraction of the landmarks' box size) outside it.
fn far_from_face(landmarks: &[[f32; 2]], width: u32, height: u32, margin: f32) -> Vec<usize> {
    let (mut x0, mut y0, mut x1, mut y1) = (f32::MAX, f32::MAX, f32::MIN, f32::MIN);
    for p in landmarks {
        (x0, y0, x1, y1) = (x0.min(p[0]), y0.min(p[1]), x1.max(p[0]), y1.max(p[1]));
    }
    let pad = margin * (x1 - x0).max(y1 - y0);
    (0..(width * height) as usize)
        .filter(|&i| {
            let (x, y) = ((i as u32 % width) as f32, (i as u32 / width) as f32);
            x < x0 - pad || x > x1 + pad || y < y0 - pad || y > y1 + pad
        })
        .collect()
}

#[test]
fn the_combined_model_adds_detail_on_the_face_only_and_is_deterministic() {
    let f = fixture();
    let details = f.model.details.as_ref().expect("the phantom model has a details section");
    assert!(!details.donors.is_empty(), "the build kept no donors");
    assert!(details.spots.is_some(), "the build made no spot model");
    let (ager, photo, _, current) = demo_ager(f, AgeOptions::default());
    let target = current + 30.0;
    let full = ager.age_to(target).unwrap();
    let again = ager.age_to(target).unwrap();
    assert_eq!(full.image, again.image, "the same seed gave another image");
    assert!(full.stats.detail.donor.is_some(), "no donor was used: {:?}", full.stats.detail);
    let plain = faceage::Components {
        details: faceage::details::receiver::DetailMode::Off,
        spots: false,
        ..AgeOptions::default().components()
    };
    let model_space = ager.age_to_with(target, &plain).unwrap();
    let detail_change: Vec<f32> = full
        .image
        .pixels
        .iter()
        .zip(&model_space.image.pixels)
        .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max))
        .collect();
    let changed = detail_change.iter().filter(|&&d| d > 0.005).count();
    eprintln!("detail {:?}: {changed} pixels changed by > 0.005", full.stats.detail);
    assert!(changed > 200, "the detail changed only {changed} pixels");
    // Beyond the warp band around the rendered head neither the warp nor the detail
    // reaches: those pixels stay the photo's.
    let fit = ager.fit();
    let shape = positions(&instance(&f.model.shape, &fit.shape_coefficients));
    let raster = faceage::render::rasterize(
        &fit.camera.project_all(&shape),
        &f.model.mesh.triangles,
        photo.width,
        photo.height,
        true,
    );
    let head: Vec<[f32; 2]> = (0..photo.pixels.len())
        .filter(|&i| raster.covered(i))
        .map(|i| [(i as u32 % photo.width) as f32, (i as u32 / photo.width) as f32])
        .collect();
    let far = far_from_face(&head, photo.width, photo.height, AgeOptions::default().warp_band.1 + 0.02);
    assert!(far.len() > 1000);
    for &i in &far {
        assert_eq!(full.image.pixels[i], photo.pixels[i], "pixel {i} far from the face changed");
    }
}

/// Largest difference between a pixel's channels (0 for grey).
fn chroma(p: [f32; 3]) -> f32 {
    p[0].max(p[1]).max(p[2]) - p[0].min(p[1]).min(p[2])
}

#[test]
fn a_black_and_white_photo_ages_in_black_and_white() {
    let f = fixture();
    let (colour, landmarks, current) = demo_inputs(&f.root);
    let grey = faceage::LinearImage {
        pixels: colour.pixels.iter().map(|p| [0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]; 3]).collect(),
        ..colour.clone()
    };
    let target = current + 30.0;
    let aged_colour = Ager::new(&f.model, colour.clone(), &landmarks, current, AgeOptions::default()).unwrap();
    assert_eq!(aged_colour.colour_share(), 1.0, "the colour portrait counts as black and white");
    let aged_colour = aged_colour.age_to(target).unwrap();
    let aged_grey = Ager::new(&f.model, grey.clone(), &landmarks, current, AgeOptions::default()).unwrap();
    assert_eq!(aged_grey.colour_share(), 0.0, "the black-and-white portrait counts as colour");
    let aged_grey = aged_grey.age_to(target).unwrap();
    // The model's change tints a colour photo (so the test below can fail)…
    let tint = aged_colour
        .image
        .pixels
        .iter()
        .zip(&colour.pixels)
        .map(|(a, b)| {
            let (la, lb) = (a[0] + a[1] + a[2], b[0] + b[1] + b[2]);
            if la > 1e-3 && lb > 1e-3 {
                (0..3).map(|k| (a[k] / la - b[k] / lb).abs()).fold(0.0, f32::max)
            } else {
                0.0
            }
        })
        .fold(0.0, f32::max);
    assert!(tint > 0.01, "ageing changed no colour photo pixel's hue (largest {tint})");
    // …and leaves a black-and-white one grey, while it still ages it.
    let worst = aged_grey.image.pixels.iter().map(|&p| chroma(p)).fold(0.0, f32::max);
    assert!(worst < 1e-4, "the aged black-and-white photo has a pixel with chroma {worst}");
    let changed = aged_grey.image.pixels.iter().zip(&grey.pixels).filter(|(a, b)| (a[0] - b[0]).abs() > 0.01).count();
    assert!(changed > 200, "ageing changed only {changed} pixels of the black-and-white photo");
}

#[test]
fn the_shading_change_takes_the_skins_colour_not_the_lights() {
    let f = fixture();
    let (photo, landmarks, current) = demo_inputs(&f.root);
    // A warm copy: the light estimated from it differs by channel, its skin's colour
    // follows its shading as the photo's does.
    let warm = faceage::LinearImage {
        pixels: photo.pixels.iter().map(|p| [p[0] * 1.3, p[1], p[2] * 0.6]).collect(),
        ..photo.clone()
    };
    let off = faceage::details::receiver::DetailMode::Off;
    let warp_only = faceage::Components {
        shading: false,
        colour: false,
        details: off,
        spots: false,
        ..AgeOptions::default().components()
    };
    let shaded = faceage::Components { shading: true, ..warp_only };
    let target = current + 40.0;
    // Per pixel, the shading's gain and its tint (red and blue gain over green).
    let gains = |image: faceage::LinearImage| -> Vec<Option<[f32; 3]>> {
        let ager = Ager::new(&f.model, image, &landmarks, current, AgeOptions::default()).unwrap();
        let (a, b) = (ager.age_to_with(target, &warp_only).unwrap(), ager.age_to_with(target, &shaded).unwrap());
        a.image
            .pixels
            .iter()
            .zip(&b.image.pixels)
            .map(|(w, s)| (w.iter().all(|&c| c >= 0.02)).then(|| std::array::from_fn(|k| s[k] / w[k])))
            .collect()
    };
    let (neutral, warm) = (gains(photo), gains(warm));
    let mut darkened = 0;
    for (n, w) in neutral.iter().zip(&warm) {
        let (Some(n), Some(w)) = (n, w) else { continue };
        darkened += usize::from(w[1] < 0.97);
        // A per-channel light ratio would tint the warm photo's change (the green cheeks
        // of an earlier version); the skin's own shadow colour is the same in both.
        for k in [0, 2] {
            let (tint_n, tint_w) = (n[k] / n[1], w[k] / w[1]);
            assert!(
                (tint_n - tint_w).abs() < 2e-3,
                "channel {k}: tint {tint_w} on the warm photo, {tint_n} on the photo"
            );
        }
    }
    assert!(darkened > 100, "the shading darkened only {darkened} pixels");
}

/// Gaussian low-pass of one channel (σ in pixels), clamped borders.
fn low_pass(image: &faceage::LinearImage, sigma: f32) -> Vec<[f32; 3]> {
    let (w, h) = (image.width as i64, image.height as i64);
    let r = (3.0 * sigma).ceil() as i64;
    let kernel: Vec<f32> = (-r..=r).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = kernel.iter().sum();
    let pass = |src: &[[f32; 3]], dx: i64, dy: i64| -> Vec<[f32; 3]> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let mut acc = [0.0f32; 3];
                for (k, g) in kernel.iter().enumerate() {
                    let o = k as i64 - r;
                    let (xx, yy) = ((x + o * dx).clamp(0, w - 1), (y + o * dy).clamp(0, h - 1));
                    let p = src[(yy * w + xx) as usize];
                    for c in 0..3 {
                        acc[c] += g / total * p[c];
                    }
                }
                acc
            })
            .collect()
    };
    pass(&pass(&image.pixels, 1, 0), 0, 1)
}

#[test]
fn a_rejuvenated_then_re_aged_face_stays_close_in_the_low_frequencies() {
    let f = fixture();
    let (ager, photo, landmarks, current) = demo_ager(f, AgeOptions::default());
    let younger_age = (current - 20.0).max(1.0);
    let younger = ager.age_to(younger_age).unwrap();
    assert!(younger.stats.detail.donor.is_some(), "rejuvenation used no donor: {:?}", younger.stats.detail);
    let back = Ager::new(&f.model, younger.image.clone(), &landmarks, younger_age, AgeOptions::default())
        .unwrap()
        .age_to(current)
        .unwrap();
    let (lp_photo, lp_young, lp_back) =
        (low_pass(&photo, 6.0), low_pass(&younger.image, 6.0), low_pass(&back.image, 6.0));
    // Over the face (the landmarks' box): the round trip must undo most of the low-frequency change.
    let face: Vec<usize> = {
        let outside = far_from_face(&landmarks, photo.width, photo.height, 0.0);
        let mut inside = vec![true; photo.pixels.len()];
        outside.iter().for_each(|&i| inside[i] = false);
        (0..photo.pixels.len()).filter(|&i| inside[i]).collect()
    };
    let mean_diff = |a: &[[f32; 3]], b: &[[f32; 3]]| {
        face.iter().map(|&i| (0..3).map(|k| (a[i][k] - b[i][k]).abs()).sum::<f32>() / 3.0).sum::<f32>()
            / face.len() as f32
    };
    let (change, residual) = (mean_diff(&lp_photo, &lp_young), mean_diff(&lp_photo, &lp_back));
    eprintln!("low-pass change by rejuvenation {change:.4}, after re-ageing {residual:.4}");
    assert!(change > 0.002, "rejuvenating 20 years changed the low frequencies by only {change}");
    assert!(residual < 0.5 * change, "re-ageing left {residual} of a {change} low-frequency change");
}

#[test]
fn ageing_raises_the_fine_detail_contrast_to_the_models_trend() {
    use faceage::details::contrast::{measure, CONTRAST_BANDS, FINEST_SIGMA_SHARE};
    let f = fixture();
    // The phantom model has no contrast trend (it is measured on photos); give it one.
    let per_year = [0.02f32, 0.015, 0.0, 0.0];
    let mut model = f.model.clone();
    model.detail_contrast = Some(faceage_formats::details::DetailContrast {
        finest_sigma_share: FINEST_SIGMA_SHARE,
        log_energy_per_year: per_year.to_vec(),
        standard_error_per_year: vec![0.0; CONTRAST_BANDS],
        surround_per_year: vec![0.0; CONTRAST_BANDS],
        photos: 0,
        subjects: 0,
    });
    let (photo, landmarks, current) = demo_inputs(&f.root);
    let ager = Ager::new(&model, photo.clone(), &landmarks, current, AgeOptions::default()).unwrap();
    let years = 20.0;
    let raised = ager.age_to(current + years).unwrap();
    let without = faceage::Components { detail_contrast: false, ..AgeOptions::default().components() };
    let plain = ager.age_to_with(current + years, &without).unwrap();
    assert!(plain.stats.detail_contrast_gains.is_empty());
    assert_eq!(raised.stats.detail_contrast_gains.len(), CONTRAST_BANDS);
    let before = measure(&photo, &landmarks).expect("the portrait's face is measurable").face;
    let after = measure(&raised.image, &landmarks).unwrap().face;
    let other_stages = measure(&plain.image, &landmarks).unwrap().face;
    eprintln!("band energies: photo {before:?}, aged {other_stages:?}, raised {after:?}");
    for band in 0..2 {
        let target = before[band] + per_year[band] * years;
        // Raised to the trend (the landmarks here are the photo's, not the aged face's).
        assert!(after[band] > target - 0.05, "band {band}: {} against the trend's {target}", after[band]);
        assert!(after[band] > other_stages[band] + 0.02 || other_stages[band] > target, "band {band} not raised");
    }
    // Rejuvenation does not raise it, and nothing changes far from the face.
    let younger = ager.age_to(current - 10.0).unwrap();
    assert!(younger.stats.detail_contrast_gains.is_empty());
    for i in far_from_face(&landmarks, photo.width, photo.height, 0.6) {
        assert_eq!(raised.image.pixels[i], plain.image.pixels[i], "pixel {i} far from the face changed");
    }
}

#[test]
fn aged_brows_change_brightness_and_keep_their_hue() {
    let f = fixture();
    let options = AgeOptions {
        cue_scales: CueScales { shape: 0.0, colour: 1.0, detail_contrast: 1.0 },
        details: faceage::details::receiver::DetailMode::Off,
        spots: false,
        ..AgeOptions::default()
    };
    let (ager, photo, landmarks, current) = demo_ager(f, options);
    let aged = ager.age_to(current + 40.0).unwrap();
    let w = photo.width as usize;
    // How far a pixel's change departs from a change of brightness: the spread of the
    // channels' log ratios.
    let tint = |i: usize| {
        let logs: Vec<f32> =
            (0..3).map(|k| (aged.image.pixels[i][k].max(1e-4) / photo.pixels[i][k].max(1e-4)).ln()).collect();
        let mean = logs.iter().sum::<f32>() / 3.0;
        logs.iter().map(|l| (l - mean).abs()).fold(0.0f32, f32::max)
    };
    // Mean tint of the pixels within 1 px of the polyline through landmarks `ids`, or of
    // the segment's points pushed `down` eye distances below it.
    let along = |ids: std::ops::Range<usize>, down: f32| {
        let eyes = (landmarks[36][0] - landmarks[45][0]).abs();
        let (mut sum, mut n) = (0.0f32, 0usize);
        for pair in ids.collect::<Vec<_>>().windows(2) {
            let (a, b) = (landmarks[pair[0]], landmarks[pair[1]]);
            for s in 0..=20 {
                let t = s as f32 / 20.0;
                let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]) + down * eyes);
                let i = y.round() as usize * w + x.round() as usize;
                sum += tint(i);
                n += 1;
            }
        }
        sum / n as f32
    };
    // The brows, and the skin a tenth of the eye distance below them (the lids).
    let (brows, lids) = (along(17..22, 0.0) + along(22..27, 0.0), along(17..22, 0.1) + along(22..27, 0.1));
    eprintln!("tint: brows {brows:.5}, lids {lids:.5}");
    // The lids' skin darkens in the photo's shadow colour (and keeps the model's tint where
    // its brightness hardly changes); the brows change brightness only.
    assert!(lids > 0.01, "the lids took no tint ({lids}): the test cannot tell");
    assert!(brows < 0.1 * lids, "the brows took a tint of {brows} against the lids' {lids}");
}
