//! Model file: round trip, and each kind of damage gets its own error variant.

use std::path::Path;

use faceage_formats::container::*;
use faceage_formats::model::*;
use faceage_formats::truth::PhantomTruth;

fn small_model() -> Model {
    let lin = |dim: usize, k: usize, s: f32| LinearModel {
        dim: dim as u32,
        mean: (0..dim).map(|i| i as f32 * 0.25 + s).collect(),
        components: (0..dim * k).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.1).collect(),
        std_dev: (0..k).map(|i| 2.0 / (i + 1) as f32).collect(),
    };
    Model {
        meta: ModelMeta {
            producer: "container test".into(),
            source: "hand made".into(),
            units: "cm".into(),
            scan_count: 3,
            seed: Some(11),
        },
        mesh: ReferenceMesh {
            vertex_count: 4,
            triangles: vec![[0, 1, 2], [0, 2, 3]],
            uvs: vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]],
            uv_triangles: vec![[0, 1, 2], [0, 2, 3]],
            landmarks: (0..68).map(|i| i % 4).collect(),
            regions: vec![Region { name: "skin".into(), vertices: vec![0, 1, 2, 3] }],
        },
        shape: lin(12, 2, 0.0),
        expression: None,
        texture: Some(TextureModel { width: 2, height: 2, linear: lin(12, 2, 0.5), coverage: vec![1, 1, 0, 1] }),
        age: Some(AgeModel {
            shape: AgeDirection {
                omega: vec![0.5, -0.25],
                intercept: 41.5,
                lambda: 0.01,
                loo_mae: 4.25,
                loo_curve: vec![(0.01, 4.25), (0.1, 5.0)],
            },
            texture: None,
        }),
        prt: None,
        details: None,
        detail_contrast: Some(faceage_formats::details::DetailContrast {
            finest_sigma_share: 0.0117,
            log_energy_per_year: vec![0.016, 0.026, 0.021, 0.013],
            standard_error_per_year: vec![0.006; 4],
            surround_per_year: vec![-0.002, 0.008, 0.005, -0.001],
            photos: 146,
            subjects: 26,
        }),
    }
}

fn saved(dir: &Path) -> (std::path::PathBuf, Vec<u8>) {
    let path = dir.join("m.fam");
    save_model(&small_model(), &path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    (path, bytes)
}

#[test]
fn model_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes) = saved(dir.path());
    assert_eq!(load_model(&path).unwrap(), small_model());
    assert_eq!(model_to_bytes(&small_model()).unwrap(), bytes, "save_model and model_to_bytes differ");
    let summary = inspect(&path).unwrap();
    assert_eq!(summary.kind, FileKind::Model);
    assert_eq!(summary.format_version, FORMAT_VERSION);
    assert_eq!(summary.file_bytes, bytes.len() as u64);
    let names: Vec<_> = summary.sections.iter().map(|s| s.name.as_str()).collect();
    assert_eq!(names, ["meta", "mesh", "shape", "texture", "age", "detail_contrast"]);
    // No temporary files are left next to the output.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    // A file written before the section existed reads as a model without it.
    let older = Model { detail_contrast: None, ..small_model() };
    let older_bytes = model_to_bytes(&older).unwrap();
    assert_eq!(load_model_from_bytes(&older_bytes, Path::new("older.fam")).unwrap(), older);
}

#[test]
fn other_format_version() {
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes) = saved(dir.path());
    bytes[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    match load_model(&path).unwrap_err() {
        FormatError::UnsupportedVersion { path: p, found, supported } => {
            assert_eq!((p.as_path(), found, supported), (path.as_path(), FORMAT_VERSION + 1, FORMAT_VERSION));
        }
        e => panic!("expected UnsupportedVersion, got {e:?}"),
    }
}

#[test]
fn bad_checksum() {
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes) = saved(dir.path());
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let e = load_model(&path).unwrap_err();
    assert!(matches!(&e, FormatError::ChecksumMismatch { stored, computed, .. } if stored != computed), "{e:?}");
    assert_eq!(e.path(), Some(path.as_path()));
    assert!(e.to_string().contains("damaged"), "{e}");
}

#[test]
fn damaged_header() {
    let dir = tempfile::tempdir().unwrap();
    let (path, mut bytes) = saved(dir.path());
    bytes[31] ^= 0x01; // inside the producer string
    std::fs::write(&path, &bytes).unwrap();
    let e = load_model(&path).unwrap_err();
    assert!(matches!(e, FormatError::CorruptHeader { .. }), "{e:?}");
}

#[test]
fn truncated_file() {
    let dir = tempfile::tempdir().unwrap();
    let (path, bytes) = saved(dir.path());
    for keep in [bytes.len() - 1, bytes.len() / 2, 20, 4] {
        std::fs::write(&path, &bytes[..keep]).unwrap();
        match load_model(&path).unwrap_err() {
            FormatError::Truncated { path: p, actual_bytes, .. } => {
                assert_eq!((p.as_path(), actual_bytes), (path.as_path(), keep as u64));
            }
            e => panic!("keeping {keep} bytes: expected Truncated, got {e:?}"),
        }
    }
}

#[test]
fn not_a_model_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("x.fam");
    let mut s = 12345u64;
    let random: Vec<u8> = (0..4096)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 56) as u8
        })
        .collect();
    let png = b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR\0\0\0\x01\0\0\0\x01\x08\x02\0\0\0\x90wS\xde".to_vec();
    for bytes in [random, png, Vec::new()] {
        std::fs::write(&path, &bytes).unwrap();
        let e = load_model(&path).unwrap_err();
        assert!(matches!(&e, FormatError::NotAModelFile { path: p } if p == &path), "{e:?}");
    }
    let missing = dir.path().join("missing.fam");
    let e = load_model(&missing).unwrap_err();
    assert!(matches!(&e, FormatError::Io { path: p, .. } if p == &missing), "{e:?}");
}

/// A minimal valid truth file's content.
fn small_truth() -> PhantomTruth {
    PhantomTruth {
        seed: 1,
        age_shape_per_year: vec![0.1; 12],
        texture_width: 1,
        texture_height: 1,
        age_texture_per_year: vec![0.0; 3],
        wrinkles: vec![],
        spot_count_slope: 0.0,
        spot_count_intercept: 0.0,
        spot_density_size: 1,
        spot_density: vec![1.0],
        biological_age_sd: 0.0,
    }
}

#[test]
fn wrong_kind() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("truth.bin");
    let truth = small_truth();
    save_truth(&truth, &path).unwrap();
    assert_eq!(load_truth(&path).unwrap(), truth);
    match load_model(&path).unwrap_err() {
        FormatError::WrongKind { expected, found, .. } => {
            assert_eq!((expected, found), (FileKind::Model, FileKind::Truth))
        }
        e => panic!("expected WrongKind, got {e:?}"),
    }
    let (model_path, _) = saved(dir.path());
    assert!(matches!(load_truth(&model_path).unwrap_err(), FormatError::WrongKind { expected: FileKind::Truth, .. }));
}

#[test]
fn truth_files_older_than_their_oldest_readable_version_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("truth.bin");
    let truth = small_truth();
    save_truth(&truth, &path).unwrap();
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[8..12].copy_from_slice(&(faceage_formats::container::OLDEST_TRUTH_VERSION - 1).to_le_bytes());
    std::fs::write(&path, &bytes).unwrap();
    assert!(matches!(load_truth(&path).unwrap_err(), FormatError::UnsupportedVersion { .. }));
}

fn summary_of(model: &Model) -> faceage_formats::summary::ModelSummary {
    use faceage_formats::summary::{inspect_file, Inspection};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.faceage");
    save_model(model, &path).unwrap();
    match inspect_file(&path).unwrap() {
        Inspection::Model(summary) => *summary,
        other => panic!("a model file inspected as {other:?}"),
    }
}

#[test]
fn inspect_summarises_what_a_model_holds_and_what_it_ages() {
    let model = small_model();
    let summary = summary_of(&model);
    assert_eq!((summary.shape.count, summary.shape.largest_std_dev, summary.shape.smallest_std_dev), (2, 2.0, 1.0));
    let texture = summary.texture.as_ref().expect("texture");
    assert_eq!((texture.width, texture.covered), (2, 0.75));
    let age = summary.age_shape.as_ref().expect("shape age");
    // λ 0.01 is the lowest of the sweep: the error curve has no minimum inside it.
    assert_eq!((age.lambda, age.left_out_mae_years, age.lambda_at_sweep_end), (Some(0.01), Some(4.25), true));
    // No texture direction: the colour does not age.
    assert_eq!(summary.ages_with, ["shape", "detail contrast"]);
    let text = summary.to_string();
    assert!(text.contains("ridge, λ 0.010 (at the sweep's end"), "{text}");
    assert!(text.contains("ages with:       shape, detail contrast"), "{text}");
    assert_eq!(summary.file_bytes, model_to_bytes(&model).unwrap().len() as u64);

    // A median trend stores no λ; with it the colour ages.
    let mut trend = small_model();
    let shape_age = trend.age.as_ref().unwrap().shape.clone();
    trend.age.as_mut().unwrap().texture =
        Some(AgeDirection { lambda: f64::NAN, loo_mae: f64::NAN, loo_curve: Vec::new(), ..shape_age });
    let summary = summary_of(&trend);
    let colour = summary.age_texture.as_ref().expect("colour age");
    assert_eq!((colour.lambda, colour.left_out_mae_years, colour.lambda_at_sweep_end), (None, None, false));
    assert_eq!(summary.ages_with, ["shape", "colour", "detail contrast"]);
    assert!(summary.to_string().contains("colour age:      median age trend, mean face aged 41.5"));

    // Without an age direction nothing ages, whatever else the model has.
    let mut ageless = small_model();
    ageless.age = None;
    let summary = summary_of(&ageless);
    assert!(summary.ages_with.is_empty());
    assert!(summary.to_string().contains("shape age:       none (the model cannot age)"));
}

#[test]
fn inspect_gives_the_header_of_other_faceage_files() {
    use faceage_formats::summary::{inspect_file, Inspection};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("truth.bin");
    save_truth(&small_truth(), &path).unwrap();
    match inspect_file(&path).unwrap() {
        Inspection::Other(file) => assert_eq!(file.kind, FileKind::Truth),
        other => panic!("a truth file inspected as {other:?}"),
    }
}
