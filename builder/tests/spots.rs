//! The pigment-spot model against the phantom's known spots: segmentation count,
//! count slope, mean density, and the proposed model beating the mean-density baseline.

use std::path::Path;
use std::sync::OnceLock;
use std::time::Instant;

use faceage_builder::fixture_folder::FixtureFolder;
use faceage_builder::phantom::fields::{purpose, stream};
use faceage_builder::phantom::population::{train_test_phantom, Generator};
use faceage_builder::phantom::spots::sample_spots;
use faceage_builder::spots::model::{extract_all, texture_map, ScanSpots, SpotCounter};
use faceage_builder::spots::{build_spot_model, eval_spots, SpotOptions};
use faceage_formats::details::SpotModel;
use faceage_formats::scan::ScanFolder;

const SEED: u64 = 17;
const TRAIN: usize = 60;
const TEST: usize = 20;
const TEXTURE: u32 = 256;

struct Fixture {
    _dir: FixtureFolder,
    train: ScanFolder,
    test: ScanFolder,
    model: SpotModel,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = FixtureFolder::new(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("spots")).expect("fixture folder");
        let t = Instant::now();
        let (train, test) = train_test_phantom(dir.path(), TRAIN, TEST, SEED, TEXTURE, 4).expect("phantom");
        eprintln!("phantom: {:.1} s", t.elapsed().as_secs_f64());
        let t = Instant::now();
        let model = build_spot_model(&train, &SpotOptions::default()).expect("spot model");
        eprintln!("spot model: {:.1} s", t.elapsed().as_secs_f64());
        Fixture { _dir: dir, train, test, model }
    })
}

/// The test scans' spots, counted with the model's single-spot areas.
fn counted_test_scans() -> Vec<ScanSpots> {
    let f = fixture();
    let map = texture_map(&f.test).expect("map");
    let counter = SpotCounter::from_pmf(&f.model.count.single_area_pmf);
    let mut found = extract_all(&f.test, &map, 0).expect("segment");
    found.iter_mut().for_each(|s| counter.apply(s));
    found
}

#[test]
fn segmentation_recovers_the_painted_spot_count() {
    let generator = Generator::new(SEED, TEXTURE, 20, 4).expect("generator");
    let found = counted_test_scans();
    let (mut painted, mut segments, mut counted) = (0usize, 0usize, 0.0f64);
    let mut painted_radius = 0.0f32;
    for (k, s) in found.iter().enumerate() {
        let index = (TRAIN + k) as u64;
        let subject = generator.subject(index, None);
        let truth = sample_spots(&generator.spots, subject.age, &mut stream(SEED, index, purpose::SPOTS));
        painted += truth.len();
        painted_radius += truth.iter().map(|t| t.radius_cm).sum::<f32>();
        segments += s.spots.len();
        counted += s.count;
        let merged = s.spots.iter().filter(|p| p.multiplicity > 1).count();
        eprintln!(
            "{} age {:.0}: painted {} segments {} (merged {merged}) counted {:.1}",
            s.id,
            subject.age,
            truth.len(),
            s.spots.len(),
            s.count
        );
        let r = s.count / truth.len().max(1) as f64;
        assert!(
            truth.len() < 20 || (0.85..=1.15).contains(&r),
            "scan {}: {:.1} for {} painted",
            s.id,
            s.count,
            truth.len()
        );
    }
    let ratio = counted / painted as f64;
    eprintln!("segments {segments}, counted {counted:.1} spots of {painted} painted ({ratio:.3})");
    assert!((0.95..=1.05).contains(&ratio), "counted/painted = {ratio}");
    // Masks are the half-strength discs: 0.8 × the painted radius.
    let singles: Vec<f32> =
        found.iter().flat_map(|s| s.spots.iter().filter(|p| p.multiplicity == 1).map(|p| p.radius_cm)).collect();
    let mean_r = singles.iter().sum::<f32>() / singles.len() as f32;
    let want = 0.8 * painted_radius / painted as f32;
    assert!((mean_r - want).abs() < 0.2 * want, "mean equivalent radius {mean_r} cm, want ≈ {want}");
}

fn report() -> &'static faceage_builder::spots::SpotEvalReport {
    static R: OnceLock<faceage_builder::spots::SpotEvalReport> = OnceLock::new();
    R.get_or_init(|| {
        let t = Instant::now();
        let report = eval_spots(&fixture().model, &fixture().test, 300, 3).expect("eval");
        eprintln!("eval: {:.1} s\n{}", t.elapsed().as_secs_f64(), serde_json::to_string_pretty(&report).unwrap());
        report
    })
}

#[test]
fn model_recovers_the_density_and_fills_every_part() {
    let f = fixture();
    let report = report();
    let tr = report.truth.as_ref().expect("truth report");
    assert!(tr.density_correlation >= 0.9, "density correlation {}", tr.density_correlation);
    // The JSON keys the CLI reports.
    let json = serde_json::to_value(report).unwrap();
    for key in ["specificity", "generalization", "total"] {
        assert!(json["baseline"][key].is_number() && json["proposed"][key].is_number());
    }
    assert!(json["truth"]["count_slope"].is_number() && json["truth"]["density_correlation"].is_number());
    // Size, colour and exemplars are filled in and plausible.
    let m = &f.model;
    assert!((m.size.mean.iter().sum::<f32>() - 1.0).abs() < 1e-4);
    assert!(!m.exemplars.is_empty() && m.exemplars.iter().all(|e| e.patch.len() == 81));
    // Spots are darker than the skin around them.
    let darker = m.exemplars.iter().filter(|e| (0..3).all(|k| e.colour[k] < e.tone[k])).count();
    assert!(darker as f64 > 0.9 * m.exemplars.len() as f64, "{darker} of {} exemplars darker", m.exemplars.len());
}

#[test]
fn count_slope_and_proposed_beats_baseline() {
    let truth = fixture().train.truth.as_ref().expect("truth");
    let report = report();
    let tr = report.truth.as_ref().expect("truth report");
    assert!(tr.density_correlation >= 0.9, "density correlation {}", tr.density_correlation);
    let slope_err = (report.count_slope - truth.spot_count_slope).abs() / truth.spot_count_slope;
    assert!(slope_err < 0.10, "count slope {} vs truth {}", report.count_slope, truth.spot_count_slope);
    assert!(report.proposed.total < report.baseline.total, "{:?} vs {:?}", report.proposed, report.baseline);
}

/// Issue 4: the texture-only spot detector's pooled pixel F1 on the held-out scans.
#[test]
fn spot_detector_pixel_f1_on_held_out_scans() {
    use faceage_builder::spots::blobs;
    use faceage_builder::spots::model::load_labelled;
    let f = fixture();
    let map = texture_map(&f.test).expect("map");
    let mut c = [0u64; 3];
    for r in &f.test.scans {
        let (tex, mask) = load_labelled(&f.test, r, &map).expect("load");
        let k = blobs::confusion(&map, &blobs::detect(&map, &tex, &f.model.detector), &mask);
        c = [c[0] + k[0], c[1] + k[1], c[2] + k[2]];
    }
    let (precision, recall) = (c[0] as f64 / (c[0] + c[1]) as f64, c[0] as f64 / (c[0] + c[2]) as f64);
    let f1 = blobs::f1(c);
    eprintln!(
        "spot detector on {} held-out scans: precision {precision:.3} recall {recall:.3} F1 {f1:.3} (training F1 {:.3})",
        f.test.scans.len(),
        f.model.detector.training_f1
    );
    // The report's number is the same pooled F1.
    let reported = report().truth.as_ref().expect("truth report").spot_detector_f1;
    assert!((reported - f1).abs() < 1e-9, "report {reported} vs {f1}");
    assert!(f1 >= 0.8, "held-out spot pixel F1 {f1}");
}

#[test]
#[ignore = "diagnostic"]
fn diag_train_counts() {
    let f = fixture();
    let generator = Generator::new(SEED, TEXTURE, 20, 4).expect("generator");
    let map = texture_map(&f.train).expect("map");
    let mut found = extract_all(&f.train, &map, 0).expect("segment");
    let counter = SpotCounter::from_pmf(&f.model.count.single_area_pmf);
    found.iter_mut().for_each(|s| counter.apply(s));
    let mut rows = vec![];
    for (k, s) in found.iter().enumerate() {
        let subject = generator.subject(k as u64, None);
        let truth = sample_spots(&generator.spots, subject.age, &mut stream(SEED, k as u64, purpose::SPOTS));
        rows.push((s.age as f64, truth.len() as f64, s.count));
    }
    let fitl = |f: &dyn Fn(&(f64, f64, f64)) -> f64| {
        let n = rows.len() as f64;
        let ma = rows.iter().map(|r| r.0).sum::<f64>() / n;
        let mc = rows.iter().map(f).sum::<f64>() / n;
        let sac: f64 = rows.iter().map(|r| (r.0 - ma) * (f(r) - mc)).sum();
        let saa: f64 = rows.iter().map(|r| (r.0 - ma).powi(2)).sum();
        (sac / saa, mc - sac / saa * ma)
    };
    eprintln!("painted fit {:?}, counted fit {:?}", fitl(&|r| r.1), fitl(&|r| r.2));
    eprintln!("single-spot area pmf {:?}", f.model.count.single_area_pmf);
    for r in &rows {
        eprintln!("{:.1} {} {}", r.0, r.1, r.2);
    }
}

#[test]
#[ignore = "diagnostic: proposed-model scores against the number of density components"]
fn diag_components() {
    let f = fixture();
    for (fraction, rounds) in [(0.99, 3), (0.99, 0), (0.3, 0)] {
        let options =
            SpotOptions { variance_fraction: fraction, parallel_analysis_rounds: rounds, ..SpotOptions::default() };
        let model = build_spot_model(&f.train, &options).expect("model");
        let r = eval_spots(&model, &f.test, 100, 3).expect("eval");
        eprintln!(
            "variance {fraction}, parallel analysis {rounds}: {} components, proposed {:.1} + {:.1} = {:.1}, baseline {:.1}",
            model.density.std_dev.len(),
            r.proposed.specificity,
            r.proposed.generalization,
            r.proposed.total,
            r.baseline.total
        );
    }
}

#[test]
#[ignore = "diagnostic: texture-only detector"]
fn diag_detector() {
    use faceage_builder::spots::blobs;
    use faceage_builder::spots::model::load_labelled;
    let f = fixture();
    let d = &f.model.detector;
    eprintln!(
        "detector σ {} dark {} blob {} rel {} chroma {} train F1 {}",
        d.sigma_texels, d.darkness, d.blob, d.relative, d.chroma, d.training_f1
    );
    let map = texture_map(&f.test).expect("map");
    let (w, h) = (map.width as usize, map.height as usize);
    // FPs by Chebyshev distance to the mask; FNs by the peak darkness near them.
    let (mut fp_by, mut fn_by, mut fails) = ([0usize; 4], [0usize; 4], [0usize; 5]);
    for r in f.test.scans.iter() {
        let (tex, mask) = load_labelled(&f.test, r, &map).expect("load");
        let det = blobs::detect(&map, &tex, d);
        let feat = blobs::features(&map, &tex, &blobs::Scales::of(d));
        let (pk, rel) = blobs::peaks(&feat, w, h, &blobs::Scales::of(d));
        let dark = &feat.dark;
        let support = &d.support;
        for &i in &map.covered {
            let i = i as usize;
            let (x, y) = (i % w, i / w);
            let near = |reach: usize, m: &[u8]| {
                (y.saturating_sub(reach)..=(y + reach).min(h - 1))
                    .any(|yy| (x.saturating_sub(reach)..=(x + reach).min(w - 1)).any(|xx| m[yy * w + xx] != 0))
            };
            if det[i] != 0 && mask[i] == 0 {
                fp_by[if near(1, &mask) {
                    0
                } else if near(2, &mask) {
                    1
                } else if near(4, &mask) {
                    2
                } else {
                    3
                }] += 1;
            }
            if det[i] == 0 && mask[i] != 0 && support[i] != 0 {
                let p = pk[i] as usize;
                fails[0] += (rel[i] < d.relative) as usize;
                fails[1] += (feat.dark[p] <= d.darkness) as usize;
                fails[2] += (feat.blob[p] <= d.blob) as usize;
                fails[3] += (feat.chroma[p] < d.chroma * feat.dark[p]) as usize;
            }
            if det[i] == 0 && mask[i] != 0 && support[i] == 0 {
                fails[4] += 1;
            }
            if det[i] == 0 && mask[i] != 0 {
                let mut peak = 0.0f32;
                for yy in y.saturating_sub(2)..=(y + 2).min(h - 1) {
                    for xx in x.saturating_sub(2)..=(x + 2).min(w - 1) {
                        peak = peak.max(dark[yy * w + xx]);
                    }
                }
                fn_by[if peak < 0.1 {
                    0
                } else if peak < 0.2 {
                    1
                } else if peak < 0.3 {
                    2
                } else {
                    3
                }] += 1;
            }
        }
    }
    eprintln!("FP at mask distance 1, 2, 3–4, ≥5: {fp_by:?}; FN with peak darkness <0.1, <0.2, <0.3, ≥0.3: {fn_by:?}; FN failing relative, darkness, blob, colour, outside support: {fails:?}");
    let map = texture_map(&f.test).expect("map");
    for r in f.test.scans.iter().take(3) {
        let (tex, mask) = load_labelled(&f.test, r, &map).expect("load");
        let blobs::SpotFeatures { dark, blob, .. } = blobs::features(&map, &tex, &blobs::Scales::of(&f.model.detector));
        let stats = |sel: &dyn Fn(usize) -> bool, v: &[f32]| {
            let mut x: Vec<f32> = map.covered.iter().map(|&i| i as usize).filter(|&i| sel(i)).map(|i| v[i]).collect();
            x.sort_by(f32::total_cmp);
            let q = |p: f64| x[((x.len() - 1) as f64 * p) as usize];
            (x.len(), q(0.1), q(0.5), q(0.9), q(0.99))
        };
        eprintln!(
            "{}: dark spot {:?} skin {:?}; blob spot {:?} skin {:?}; {:?}",
            r.id,
            stats(&|i| mask[i] != 0, &dark),
            stats(&|i| mask[i] == 0, &dark),
            stats(&|i| mask[i] != 0, &blob),
            stats(&|i| mask[i] == 0, &blob),
            blobs::confusion(&map, &blobs::detect(&map, &tex, &f.model.detector), &mask)
        );
    }
}
