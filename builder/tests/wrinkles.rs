//! The wrinkle model against the phantom's known wrinkles: detector F1 on held-out
//! scans, the propagation order of the true schedule, nested location maps, and bad
//! input named in the errors.

use std::path::Path;
use std::sync::OnceLock;
use std::time::Instant;

use faceage_builder::fixture_folder::FixtureFolder;
use faceage_builder::phantom::population::train_test_phantom;
use faceage_builder::phantom::wrinkles::wrinkle_schedule;
use faceage_builder::wrinkles::{
    build_wrinkles, detect_in, detect_wrinkles, evaluate_detector, region_grid, segment, segment_texture, texel_map,
    WrinkleBuild, WrinkleOptions,
};
use faceage_formats::scan::{load_texture, write_mask_png, ScanFolder};

const SEED: u64 = 23;
const TRAIN: usize = 60;
const TEST: usize = 15;
const TEXTURE: u32 = 256;

struct Fixture {
    _dir: FixtureFolder,
    train: ScanFolder,
    test: ScanFolder,
    build: WrinkleBuild,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = FixtureFolder::new(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("wrinkles")).expect("fixture folder");
        let t = Instant::now();
        let (train, test) = phantom(dir.path());
        eprintln!("phantom: {:.1} s", t.elapsed().as_secs_f64());
        let t = Instant::now();
        let build = build_wrinkles(&train, &WrinkleOptions::default()).expect("wrinkle model");
        eprintln!(
            "wrinkle model: {:.1} s (features {:.1}, train {:.1}, calibrate {:.1}, detect {:.1}); threshold {}, OOB F1 {:.3}",
            t.elapsed().as_secs_f64(),
            build.seconds[0],
            build.seconds[1],
            build.seconds[2],
            build.seconds[3],
            build.model.detector.threshold,
            build.model.detector.oob_f1
        );
        Fixture { _dir: dir, train, test, build }
    })
}

/// The train/held-out phantom; in `WRINKLE_PHANTOM` (reused when complete) if set, to
/// iterate on the detector without regenerating it.
fn phantom(temp: &std::path::Path) -> (ScanFolder, ScanFolder) {
    let dir = std::env::var_os("WRINKLE_PHANTOM").map(std::path::PathBuf::from);
    if let Some(dir) = &dir {
        if let Ok(all) = faceage_formats::scan::open_scan_folder(dir) {
            if all.scans.len() == TRAIN + TEST {
                let (mut train, mut test) = (all.clone(), all);
                train.scans.truncate(TRAIN);
                test.scans.drain(..TRAIN);
                return (train, test);
            }
        }
    }
    train_test_phantom(dir.as_deref().unwrap_or(temp), TRAIN, TEST, SEED, TEXTURE, 4).expect("phantom")
}

#[test]
fn detector_f1_on_held_out_scans() {
    let f = fixture();
    let t = Instant::now();
    let score = evaluate_detector(&f.build.model.detector, &f.test).expect("evaluate");
    eprintln!(
        "held-out ({} scans, {:.1} s): F1 {:.3}, precision {:.3}, recall {:.3} ({} wrinkle texels)",
        f.test.scans.len(),
        t.elapsed().as_secs_f64(),
        score.f1(),
        score.precision(),
        score.recall(),
        score.true_positives + score.false_negatives
    );
    assert!(score.true_positives + score.false_negatives > 1000, "too few wrinkle texels to judge");
    assert!(score.f1() >= 0.8, "held-out pixel F1 {:.3}", score.f1());
}

/// The early-exit segmentation the build and the evaluation use is the thresholded
/// full forest mean, texel for texel.
#[test]
fn early_exit_segmentation_equals_the_full_forest() {
    let f = fixture();
    let d = &f.build.model.detector;
    let mut oldest: Vec<_> = f.test.scans.iter().collect();
    oldest.sort_by(|a, b| b.age.total_cmp(&a.age));
    for record in oldest.into_iter().take(3) {
        let texture = load_texture(&f.test.path_of(&record.texture)).expect("texture");
        let full = segment(d, &detect_in(d, &texture, None).expect("detect"), None);
        let fast = segment_texture(d, &texture, None).expect("segment");
        assert!(full.contains(&1), "scan {}: nothing detected", record.id);
        let differ = full.iter().zip(&fast).filter(|(a, b)| a != b).count();
        assert_eq!(differ, 0, "scan {}: {differ} texels differ", record.id);
    }
}

#[test]
fn blending_mask_covers_the_segments_and_fades() {
    let f = fixture();
    let d = &f.build.model.detector;
    // The oldest held-out scan has the most wrinkles.
    let oldest = f.test.scans.iter().max_by(|a, b| a.age.total_cmp(&b.age)).expect("scan");
    let texture = load_texture(&f.test.path_of(&oldest.texture)).expect("texture");
    let det = detect_wrinkles(d, &texture, None).expect("detect");
    if let Ok(dir) = std::env::var("WRINKLE_DUMP") {
        let dir = std::path::Path::new(&dir);
        let (w, h) = (d.width, d.height);
        write_mask_png(&dir.join("seg.png"), w, h, &det.segmentation).expect("dump");
        let p: Vec<u8> = det.probability.iter().map(|&p| u8::from(p >= 0.5)).collect();
        write_mask_png(&dir.join("p50.png"), w, h, &p).expect("dump");
        std::fs::copy(f.test.path_of(&oldest.texture), dir.join("texture.png")).expect("dump");
        std::fs::copy(f.test.path_of(oldest.wrinkle_mask.as_ref().expect("mask")), dir.join("mask.png")).expect("dump");
        eprintln!("dumped age {}", oldest.age);
    }
    let on = det.segmentation.iter().filter(|&&s| s == 1).count();
    assert!(on > 100, "only {on} wrinkle texels at age {}", oldest.age);
    assert!(det.segmentation.iter().zip(&det.blend).all(|(&s, &b)| s == 0 || b == 1.0));
    let partial = det.blend.iter().filter(|&&b| b > 0.0 && b < 1.0).count();
    assert!(partial > on / 2, "fall-off ring of {partial} texels around {on}");
}

#[test]
fn propagation_follows_the_true_schedule() {
    let f = fixture();
    let p = &f.build.model.propagation;
    let map = texel_map(&f.train).expect("map");
    let mut half = Vec::new();
    for truth in wrinkle_schedule() {
        let w = region_grid(&f.train, &map, &truth.region, p.grid_size).expect("region");
        let a = faceage_builder::wrinkles::propagation::age_reaching(p, &w, 0.5);
        eprintln!("{}: onset {} → half of final cumulative at {a:?}", truth.region, truth.onset_age);
        half.push((truth.region.clone(), a));
    }
    let at = |name: &str| half.iter().find(|(n, _)| n == name).and_then(|(_, a)| *a).expect(name);
    assert!(at("crows_feet") < at("cheeks"), "crow's feet {} not before cheeks {}", at("crows_feet"), at("cheeks"));

    // The average detection grows with age (eq 6.4's strength below 1 before the donor).
    let s = |a: f32| p.strength(a, 70.0).expect("strength");
    eprintln!("s(30,70) {:.3}, s(45,70) {:.3}, s(60,70) {:.3}", s(30.0), s(45.0), s(60.0));
    assert!(s(30.0) < s(45.0) && s(45.0) < s(60.0) && s(60.0) < 1.0);
}

#[test]
fn location_maps_are_nested() {
    let p = &fixture().build.model.propagation;
    assert!(p.windows.iter().all(|w| w.scan_count > 0), "unexpected gaps");
    for pair in p.windows.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert!(a.cumulative.iter().zip(&b.cumulative).all(|(x, y)| y >= x), "c({}) > c({})", a.age, b.age);
        // Support of l(α) inside that of l(α + 1).
        assert!(a.location.iter().zip(&b.location).all(|(x, y)| *x == 0.0 || *y > 0.0), "l({}) ⊄ l({})", a.age, b.age);
        assert!(a.location.iter().copied().fold(0.0f32, f32::max) <= 1.0);
    }
    let last = p.windows.last().expect("windows");
    let max = last.location.iter().copied().fold(0.0f32, f32::max);
    assert!((max - 1.0).abs() < 1e-6);
}

#[test]
fn bad_masks_are_named_errors() {
    let f = fixture();
    let mut folder = f.train.clone();
    folder.scans.truncate(3);
    let options = WrinkleOptions {
        windows: faceage_builder::wrinkles::WindowOptions { allow_gaps: true, ..Default::default() },
        ..WrinkleOptions::default()
    };
    // A mask of the wrong size.
    let record = &folder.scans[1];
    let path = f.train.root.join("masks").join("wrong_size.png");
    write_mask_png(&path, 64, 64, &vec![0u8; 64 * 64]).expect("write");
    let mut bad = folder.clone();
    bad.scans[1].wrinkle_mask = Some("masks/wrong_size.png".into());
    let err = build_wrinkles(&bad, &options).err().expect("wrong size must fail").to_string();
    assert!(err.contains("wrong_size.png") && err.contains("64"), "{err}");
    // A scan without a mask.
    let mut bad = folder.clone();
    bad.scans[2].wrinkle_mask = None;
    let err = build_wrinkles(&bad, &options).err().expect("missing mask must fail").to_string();
    assert!(err.contains(&bad.scans[2].id), "{err}");
    assert!(!record.id.is_empty());
}

#[test]
fn an_empty_age_window_is_an_error() {
    let f = fixture();
    let mut folder = f.train.clone();
    folder.scans.retain(|s| !(40.0..=60.0).contains(&s.age));
    let err = build_wrinkles(&folder, &WrinkleOptions::default()).err().expect("gap must fail").to_string();
    assert!(err.contains("no scan within"), "{err}");
}

/// Dilation distance (8-neighbourhood, capped at `cap`) of every texel to the set.
fn distance_to(set: &[u8], w: usize, h: usize, cap: u8) -> Vec<u8> {
    let mut d: Vec<u8> = set.iter().map(|&s| if s == 1 { 0 } else { cap }).collect();
    for step in 1..cap {
        let prev = d.clone();
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if prev[i] < cap {
                    continue;
                }
                let near = (y.saturating_sub(1)..(y + 2).min(h))
                    .any(|yy| (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| prev[yy * w + xx] == step - 1));
                if near {
                    d[i] = step;
                }
            }
        }
    }
    d
}

/// Where the held-out errors lie: false positives by distance to the mask and by
/// region, misses by distance to the segmentation, by region and by age; and the best
/// threshold on held-out data against the calibrated one. Run with --ignored.
#[test]
#[ignore = "diagnostic"]
fn diagnose_detector() {
    use faceage_builder::phantom::texels::Anatomy;
    use faceage_builder::wrinkles::{detect_in, segment};
    let f = fixture();
    let d = &f.build.model.detector;
    let map = texel_map(&f.test).expect("map");
    let anatomy = Anatomy::new(&map, &f.test.reference.mesh, &f.test.reference.positions);
    let (w, h) = (map.width as usize, map.height as usize);
    let mut coverage = vec![false; map.len()];
    map.covered.iter().for_each(|&i| coverage[i as usize] = true);
    let regions: [(&str, &[f32]); 4] = [
        ("crows", &anatomy.crows_feet),
        ("forehead", &anatomy.forehead),
        ("naso", &anatomy.nasolabial),
        ("cheeks", &anatomy.cheeks),
    ];
    let region_of = |i: usize| {
        regions
            .iter()
            .enumerate()
            .filter(|(_, r)| r.1[i] > 0.2)
            .max_by(|a, b| a.1 .1[i].total_cmp(&b.1 .1[i]))
            .map_or(4, |(k, _)| k)
    };
    let (mut fp_dist, mut fn_dist) = ([0u64; 4], [0u64; 4]);
    let (mut fp_reg, mut fn_reg, mut tp_reg) = ([0u64; 5], [0u64; 5], [0u64; 5]);
    let mut pairs = Vec::new();
    for record in &f.test.scans {
        let texture = load_texture(&f.test.path_of(&record.texture)).expect("texture");
        let mask = faceage_formats::scan::load_mask(
            &f.test.path_of(record.wrinkle_mask.as_ref().expect("mask")),
            map.width,
            map.height,
        )
        .expect("mask");
        let p = detect_in(d, &texture, Some(&coverage)).expect("detect");
        let seg = segment(d, &p, Some(&coverage));
        let dm = distance_to(&mask, w, h, 3);
        let ds = distance_to(&seg, w, h, 3);
        let mut s = [0u64; 3];
        for &i in &map.covered {
            let i = i as usize;
            pairs.push((p[i], mask[i]));
            match (seg[i], mask[i]) {
                (1, 0) => {
                    fp_dist[dm[i] as usize] += 1;
                    fp_reg[region_of(i)] += 1;
                    s[1] += 1;
                }
                (0, 1) => {
                    fn_dist[ds[i] as usize] += 1;
                    fn_reg[region_of(i)] += 1;
                    s[2] += 1;
                }
                (1, 1) => {
                    tp_reg[region_of(i)] += 1;
                    s[0] += 1;
                }
                _ => {}
            }
        }
        eprintln!("age {:5.1}: tp {:5} fp {:5} fn {:5}", record.age, s[0], s[1], s[2]);
    }
    let (tp, fp, fneg) = (tp_reg.iter().sum::<u64>(), fp_reg.iter().sum::<u64>(), fn_reg.iter().sum::<u64>());
    eprintln!("segmented F1 {:.3}", 2.0 * tp as f64 / (2 * tp + fp + fneg).max(1) as f64);
    eprintln!("FP by distance to mask (1, 2, ≥3): {:?}", &fp_dist[1..]);
    eprintln!("FN by distance to segmentation (1, 2, ≥3): {:?}", &fn_dist[1..]);
    eprintln!("by region crows/forehead/naso/cheeks/other: tp {tp_reg:?} fp {fp_reg:?} fn {fn_reg:?}");
    let mut best = (0.0, 0.0);
    for k in 1..100 {
        let t = k as f32 / 100.0;
        let (mut tp, mut fp, mut fneg) = (0u64, 0u64, 0u64);
        for &(p, l) in &pairs {
            match (p >= t, l == 1) {
                (true, true) => tp += 1,
                (true, false) => fp += 1,
                (false, true) => fneg += 1,
                _ => {}
            }
        }
        let f1 = 2.0 * tp as f64 / (2 * tp + fp + fneg).max(1) as f64;
        if f1 > best.1 {
            best = (t, f1);
        }
    }
    eprintln!(
        "calibrated threshold {} ; best held-out threshold {} (texel F1 before segment filtering {:.3})",
        d.threshold, best.0, best.1
    );
}

/// The wrinkle model alone on a prepared train/test pair of scan folders (e.g. the
/// 1024² phantom split): `WRINKLE_TRAIN=… WRINKLE_TEST=… cargo test --release
/// --test wrinkles -- --ignored --nocapture folders`. Prints stage seconds and F1.
#[test]
#[ignore = "measurement on external folders"]
fn held_out_f1_on_folders() {
    let (Some(train), Some(test)) = (std::env::var_os("WRINKLE_TRAIN"), std::env::var_os("WRINKLE_TEST")) else {
        eprintln!("set WRINKLE_TRAIN and WRINKLE_TEST");
        return;
    };
    let train = faceage_formats::scan::open_scan_folder(std::path::Path::new(&train)).expect("train folder");
    let test = faceage_formats::scan::open_scan_folder(std::path::Path::new(&test)).expect("test folder");
    let map = texel_map(&train).expect("map");
    let t = Instant::now();
    let build = build_wrinkles(&train, &WrinkleOptions::default()).expect("wrinkle model");
    let d = &build.model.detector;
    eprintln!(
        "{}² ({:.4} cm/texel): scales {:?}, background {}, min segment {}, falloff {}",
        map.width,
        map.median_cm_per_texel(),
        d.scales,
        d.background_scale,
        d.min_segment,
        d.falloff
    );
    eprintln!(
        "build {:.1} s (features {:.1}, train {:.1}, calibrate {:.1}, detect {:.1}); threshold {}, OOB F1 {:.3}",
        t.elapsed().as_secs_f64(),
        build.seconds[0],
        build.seconds[1],
        build.seconds[2],
        build.seconds[3],
        d.threshold,
        d.oob_f1
    );
    let t = Instant::now();
    let score = evaluate_detector(d, &test).expect("evaluate");
    eprintln!(
        "held-out {} scans ({:.1} s): F1 {:.3}, precision {:.3}, recall {:.3}",
        test.scans.len(),
        t.elapsed().as_secs_f64(),
        score.f1(),
        score.precision(),
        score.recall()
    );
}
