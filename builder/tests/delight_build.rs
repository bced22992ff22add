//! Delighting in the build (eq 4.7) against the phantom's known ambient occlusion: the
//! scan textures are albedo × occlusion, so after dividing out the traced shading the
//! textures' log-luminance should no longer follow the true occlusion.

use std::path::Path;
use std::sync::OnceLock;
use std::time::Instant;

use faceage_builder::build::{build_model, BuildOptions};
use faceage_builder::fixture_folder::FixtureFolder;
use faceage_builder::phantom::population::{train_test_phantom, Generator};
use faceage_builder::prt::delight::MIN_SHADING;
use faceage_builder::prt::{delit_texture, DelightOptions};
use faceage_formats::image::LinearImage;
use faceage_formats::scan::{load_texture, ScanFolder};

const SEED: u64 = 23;
const SCANS: usize = 30;
const TEXTURE: u32 = 64;
const AO_RAYS: usize = 64;
/// Identity modes of `train_test_phantom` (PhantomArgs::new's default).
const IDENTITY_MODES: usize = 20;

struct Fixture {
    _dir: FixtureFolder,
    folder: ScanFolder,
    generator: Generator,
    /// Per scan, the generator's per-texel ambient occlusion (what the texture carries).
    true_ao: Vec<Vec<f32>>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir =
            FixtureFolder::new(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("delight_build")).expect("fixture folder");
        let (folder, _) = train_test_phantom(dir.path(), SCANS, 0, SEED, TEXTURE, AO_RAYS).expect("phantom");
        let generator = Generator::new(SEED, TEXTURE, IDENTITY_MODES, AO_RAYS).expect("generator");
        let true_ao = (0..SCANS as u64)
            .map(|i| {
                let subject = generator.subject(i, None);
                generator.occlusion(&subject.positions, i).expect("occlusion")
            })
            .collect();
        Fixture { _dir: dir, folder, generator, true_ao }
    })
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        let (x, y) = (x - ma, y - mb);
        sab += x * y;
        saa += x * x;
        sbb += y * y;
    }
    sab / (saa * sbb).sqrt()
}

fn log_lum(p: [f32; 3]) -> f64 {
    ((0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2]) as f64).max(1e-4).ln()
}

/// Correlations with log true AO, pooled over the scans' covered texels: of the scan
/// textures, of the delit textures, of the true albedo (texture / true AO: what is left
/// for a perfect delighting), and of the delighting's residual log(true AO / traced shading).
struct Correlations {
    texture: f64,
    delit: f64,
    albedo: f64,
    residual: f64,
}

fn correlations(f: &Fixture, delit: &[LinearImage]) -> Correlations {
    let (mut ao, mut tex, mut del, mut alb, mut res) = (vec![], vec![], vec![], vec![], vec![]);
    for (i, scan) in f.folder.scans.iter().enumerate() {
        let texture = load_texture(&f.folder.path_of(&scan.texture)).expect("texture");
        for &t in &f.generator.map.covered {
            let t = t as usize;
            let a = f.true_ao[i][t];
            // Fully occluded texels hold no albedo to recover (and are clamped).
            if a <= 2.0 * MIN_SHADING {
                continue;
            }
            let la = (a as f64).ln();
            ao.push(la);
            tex.push(log_lum(texture.pixels[t]));
            del.push(log_lum(delit[i].pixels[t]));
            alb.push(log_lum(texture.pixels[t]) - la);
            // log(delit) − log(albedo) = log(true AO) − log(traced shading).
            res.push(log_lum(delit[i].pixels[t]) - log_lum(texture.pixels[t]) + la);
        }
    }
    Correlations {
        texture: correlation(&tex, &ao),
        delit: correlation(&del, &ao),
        albedo: correlation(&alb, &ao),
        residual: correlation(&res, &ao),
    }
}

fn delit_all(f: &Fixture, options: &DelightOptions) -> Vec<LinearImage> {
    (0..SCANS).map(|i| delit_texture(&f.folder, i, options).expect("delit texture")).collect()
}

#[test]
fn delighting_removes_the_baked_in_occlusion_from_the_scan_textures() {
    let f = fixture();
    let clock = Instant::now();
    let delit = delit_all(f, &DelightOptions::default());
    let seconds = clock.elapsed().as_secs_f64();
    let c = correlations(f, &delit);
    eprintln!(
        "log-luminance vs log true AO ({SCANS} scans, {TEXTURE}²): texture {:.3}, delit {:.3}, true albedo {:.3}; \
         residual {:.3} (delighting {seconds:.1} s)",
        c.texture, c.delit, c.albedo, c.residual
    );
    // The phantom textures do carry the occlusion ...
    assert!(c.texture - c.albedo > 0.2, "texture {:.3} vs albedo {:.3}", c.texture, c.albedo);
    // ... and after delighting what follows the occlusion is the albedo's own share.
    assert!(c.texture - c.delit > 0.2, "texture {:.3} vs delit {:.3}", c.texture, c.delit);
    assert!((c.delit - c.albedo).abs() < 0.05, "delit {:.3} vs albedo {:.3}", c.delit, c.albedo);
    // Before delighting the residual is log(true AO) itself (correlation 1).
    assert!(c.residual.abs() < 0.15, "residual correlation {:.3}", c.residual);
}

#[test]
fn build_with_and_without_delighting() {
    let f = fixture();
    let mut cosines = vec![];
    for delight in [None, Some(DelightOptions::default())] {
        let options = BuildOptions { delight: delight.clone(), donors: None, spots: None, ..BuildOptions::default() };
        let options = BuildOptions { texture_size: Some(TEXTURE), ..options };
        let clock = Instant::now();
        let (model, report) = build_model(&f.folder, &options).expect("build");
        let seconds = clock.elapsed().as_secs_f64();
        let cosine = report.truth.as_ref().and_then(|t| t.age_texture_cosine).expect("truth texture cosine");
        let stage = report.stages.iter().find(|s| s.stage.contains("textures")).map_or(0.0, |s| s.seconds);
        eprintln!(
            "build, delighting {}: texture age cosine {cosine:.4}, texture stage {stage:.2} s, build {seconds:.1} s, \
             {} texture components",
            if delight.is_some() { "on " } else { "off" },
            model.texture.as_ref().map_or(0, |t| t.linear.std_dev.len())
        );
        assert!(cosine > 0.5, "texture age direction lost: cosine {cosine}");
        cosines.push(cosine);
    }
}

#[test]
#[ignore = "sweep of the delighting's rays; run with --ignored --nocapture"]
fn delighting_rays_sweep() {
    let f = fixture();
    for rays in [8, 16, 32, 64, 128, 256] {
        let clock = Instant::now();
        let delit = delit_all(f, &DelightOptions { rays_per_vertex: rays, seed: 1 });
        let seconds = clock.elapsed().as_secs_f64();
        let c = correlations(f, &delit);
        eprintln!(
            "{rays:>4} rays: delit {:.3} (albedo {:.3}), residual {:.3}, {seconds:.1} s for {SCANS} scans",
            c.delit, c.albedo, c.residual
        );
    }
}
