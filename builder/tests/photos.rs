//! `faceage-build photos`: FG-NET names, subject split, and a small end-to-end run on the
//! real FG-NET + ICT data when present (skipped with a message otherwise).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use faceage_builder::photos::{
    build_from_photos, list_fgnet, parse_fgnet_name, split_by_subject, DirectionKind, LeftOut, PhotoEntry,
    PhotosOptions, SplitRule,
};
use faceage_formats::model::{AgeDirection, AgeModel};

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

#[test]
fn fgnet_names_give_subject_and_age() {
    assert_eq!(parse_fgnet_name("001A02.JPG"), Some((1, 2.0)));
    assert_eq!(parse_fgnet_name("001A43a.JPG"), Some((1, 43.0)));
    assert_eq!(parse_fgnet_name("069A61.jpg"), Some((69, 61.0)));
    assert_eq!(parse_fgnet_name("012a30b.pts"), Some((12, 30.0)));
    assert_eq!(parse_fgnet_name("README.md"), None);
    assert_eq!(parse_fgnet_name("A12.JPG"), None);
    assert_eq!(parse_fgnet_name("001A.JPG"), None);
    assert_eq!(parse_fgnet_name("001A4x5.JPG"), None);
}

#[test]
fn split_rule_parses_and_rejects() {
    assert_eq!(SplitRule::parse("4:0").unwrap(), Some(SplitRule { modulus: 4, remainder: 0 }));
    assert_eq!(SplitRule::parse("none").unwrap(), None);
    for bad in ["4", "0:0", "3:3", "x:1"] {
        assert!(SplitRule::parse(bad).is_err(), "{bad} accepted");
    }
}

fn entry(subject: &str, age: f32) -> PhotoEntry {
    PhotoEntry {
        image: format!("{subject}_{age}.png").into(),
        landmarks: "x.pts".into(),
        subject: subject.into(),
        subject_id: subject.parse().ok(),
        age,
    }
}

#[test]
fn subject_split_has_no_overlap() {
    let mut entries = Vec::new();
    for s in 1..=40u32 {
        for a in 0..(s % 3 + 1) {
            entries.push(entry(&format!("{s:03}"), 20.0 + a as f32));
        }
    }
    entries.push(entry("anna", 30.0));
    entries.push(entry("anna", 35.0));
    let rule = SplitRule::parse("4:0").unwrap();
    let (train, test) = split_by_subject(&entries, rule);
    assert_eq!(train.len() + test.len(), entries.len());
    let subjects = |ix: &[usize]| -> BTreeSet<String> { ix.iter().map(|&i| entries[i].subject.clone()).collect() };
    let (a, b) = (subjects(&train), subjects(&test));
    assert!(a.is_disjoint(&b), "subjects on both sides: {:?}", a.intersection(&b).collect::<Vec<_>>());
    // Numeric ids: exactly the multiples of 4 are test subjects.
    let expected: BTreeSet<String> = (1..=40u32).filter(|s| s % 4 == 0).map(|s| format!("{s:03}")).collect();
    let numeric_test: BTreeSet<String> = b.iter().filter(|s| s.parse::<u32>().is_ok()).cloned().collect();
    assert_eq!(numeric_test, expected);
    assert_eq!(split_by_subject(&entries, None).1.len(), 0);
}

#[test]
fn fgnet_listing_pairs_images_with_landmarks() {
    let fgnet = data().join("fgnet");
    if !fgnet.join("images").is_dir() {
        eprintln!("skipped: {} not found", fgnet.display());
        return;
    }
    let (entries, skipped) = list_fgnet(&fgnet.join("images"), &fgnet.join("points")).unwrap();
    assert_eq!(entries.len() + skipped.len(), std::fs::read_dir(fgnet.join("images")).unwrap().count());
    assert!(entries.len() >= 800, "only {} FG-NET photos paired", entries.len());
    let adults = entries.iter().filter(|e| e.age >= 18.0).count();
    assert_eq!(adults, 335, "the data README says 335 adult photos");
    let e = entries.iter().find(|e| e.image.ends_with("001A43a.JPG")).expect("001A43a.JPG listed");
    assert_eq!((e.subject_id, e.age), (Some(1), 43.0));
    assert!(e.landmarks.ends_with("001a43a.pts"));
}

/// A small real run: ICT shape, adult FG-NET photos of a few subjects, 64² textures.
#[test]
fn fgnet_build_runs_and_holds_out_test_subjects() {
    let fgnet = data().join("fgnet");
    let ict = data().join("ict-facekit");
    if !fgnet.join("images").is_dir() || !ict.is_dir() {
        eprintln!("skipped: FG-NET or ICT data not found under {}", data().display());
        return;
    }
    let base = faceage_builder::ict::import_ict(&ict, &Default::default()).unwrap();
    let (entries, _) = list_fgnet(&fgnet.join("images"), &fgnet.join("points")).unwrap();
    let few: Vec<PhotoEntry> = entries.into_iter().filter(|e| e.subject_id.is_some_and(|s| s <= 12)).collect();
    let options = PhotosOptions {
        min_age: 18.0,
        split: SplitRule::parse("4:0").unwrap(),
        texture_size: 64,
        texture_variance: 0.98,
        delight: true,
        skin_test: Some(Default::default()),
        fgnet_landmarks: true,
        region: Some("narrow_face".into()),
        donors: 3,
        donor_size: 96,
        texture_direction: DirectionKind::SubjectTrend,
        shape_direction: DirectionKind::Ridge,
        lambda_left_out: LeftOut::Subject,
        typical_tolerance: Some(3.0),
        grey_chroma_unseen: true,
        print_lattice_limit: faceage_builder::print_pattern::DEFAULT_LIMIT,
        glasses_limit: faceage_builder::glasses::DEFAULT_LIMIT,
        facial_hair_limit: faceage_builder::facial_hair::DEFAULT_LIMIT,
        progress: false,
    };
    let (model, report) = build_from_photos(&base, &few, &options).unwrap();
    let test: BTreeSet<&str> = report.test_subjects.iter().map(String::as_str).collect();
    assert!(test.iter().all(|s| ["004", "008", "012"].contains(s)), "test subjects {test:?}");
    assert!(!test.is_empty());
    for p in &report.photos {
        assert_eq!(p.test, test.contains(p.subject.as_str()), "{}", p.image);
        assert!(p.age >= 18.0);
    }
    assert_eq!(report.training_photos + report.test_photos, report.photos.len());
    assert_eq!(model.meta.scan_count as usize, report.training_photos);
    assert!(report.median_rms_px < 10.0, "median landmark rms {} px", report.median_rms_px);
    // 006A28 is a scan of textured paper (its dot lattice is plain to see), 001A29 is not;
    // no donor is a printed photo.
    let lattice = |name: &str| report.photos.iter().find(|p| p.image.ends_with(name)).and_then(|p| p.print_lattice);
    let limit = faceage_builder::print_pattern::DEFAULT_LIMIT;
    assert!(lattice("006A28.JPG").is_some_and(|l| l > limit), "006A28: {:?}", lattice("006A28.JPG"));
    assert!(lattice("001A29.JPG").is_some_and(|l| l < limit), "001A29: {:?}", lattice("001A29.JPG"));
    for d in &model.details.as_ref().expect("donors").donors {
        let l = lattice(&format!("{}.JPG", d.id));
        assert!(l.is_some_and(|l| l <= limit), "donor {} has a print lattice share {l:?}", d.id);
    }
    // 004A62 and 001A43a wear glasses with metal frames, 006A69 and 001A29 wear none; no
    // donor wears glasses while a training photo without them is near its age.
    let glasses = |name: &str| report.photos.iter().find(|p| p.image.ends_with(name)).and_then(|p| p.glasses);
    let limit = faceage_builder::glasses::DEFAULT_LIMIT;
    for name in ["004A62.JPG", "001A43a.JPG"] {
        assert!(glasses(name).is_some_and(|g| g > limit), "{name}: {:?}", glasses(name));
    }
    for name in ["006A69.JPG", "001A29.JPG"] {
        assert!(glasses(name).is_some_and(|g| g < limit), "{name}: {:?}", glasses(name));
    }
    for d in &model.details.as_ref().expect("donors").donors {
        let g = glasses(&format!("{}.JPG", d.id));
        assert!(g.is_some_and(|g| g <= limit), "donor {} wears glasses: {g:?}", d.id);
    }
    let texture = model.texture.as_ref().unwrap();
    assert_eq!((texture.width, texture.linear.dim), (64, 64 * 64 * 3));
    let age = model.age.as_ref().unwrap();
    assert_eq!(age.shape.omega.len(), model.shape.std_dev.len());
    assert_eq!(age.texture.as_ref().unwrap().omega.len(), texture.linear.std_dev.len());
    assert!(report.test_mae_texture_years.is_some_and(f64::is_finite));
    assert_eq!(report.region, "narrow_face");
    // Donors: training photos only, spread from the youngest to the oldest training age
    // (each end within the 4-year window in which the photo showing most skin wins).
    let donors = &model.details.as_ref().expect("donors kept").donors;
    assert_eq!(donors.len(), 3);
    let train_ages: Vec<f32> = report.photos.iter().filter(|p| !p.test).map(|p| p.age).collect();
    let youngest = train_ages.iter().copied().fold(f32::INFINITY, f32::min);
    let oldest = train_ages.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    assert!(donors.iter().any(|d| d.age - youngest <= 4.0) && donors.iter().any(|d| oldest - d.age <= 4.0));
    for d in donors {
        let photo = report.photos.iter().find(|p| p.image.contains(&d.id)).expect("donor is a kept photo");
        assert!(!photo.test, "test photo {} became a donor", d.id);
        // Extracted again at the donor size, not the texture model's 64².
        assert_eq!((d.texture.width, d.texture.height), (96, 96));
        assert_eq!(d.confidence.len(), 96 * 96);
        assert!(d.confidence.iter().all(|c| (0.0..=1.0).contains(c)));
        assert!(d.confidence.iter().filter(|&&c| c > 0.5).count() > 96 * 96 / 20, "donor {} shows no skin", d.id);
        assert_eq!(d.texture_coefficients.len(), texture.linear.std_dev.len());
        // A donor greyer round the mouth than on its cheeks gives nothing there.
        let record = report.donors.iter().find(|r| r.id == d.id).expect("donor in the report");
        let limit = faceage_builder::facial_hair::DEFAULT_LIMIT;
        assert_eq!(record.beard_zone_dropped, record.grey_facial_hair.is_some_and(|g| g > limit), "{}", d.id);
        if record.beard_zone_dropped {
            let zones = faceage_builder::facial_hair::zones(&base, 96).expect("zones");
            assert!(zones.beard.iter().zip(&d.confidence).all(|(b, c)| !*b || *c == 0.0), "{}", d.id);
        }
    }
    assert_eq!(report.donors.len(), donors.len());
    // The fine-detail contrast's trend: measured on training photos of subjects seen at
    // least twice, without prints or glasses, one value per band.
    let contrast = model.detail_contrast.as_ref().expect("a contrast trend");
    assert_eq!(report.detail_contrast.as_ref(), Some(contrast));
    let clean_training = report
        .photos
        .iter()
        .filter(|p| !p.test)
        .filter(|p| p.print_lattice.is_none_or(|l| l <= faceage_builder::print_pattern::DEFAULT_LIMIT))
        .filter(|p| p.glasses.is_none_or(|g| g <= faceage_builder::glasses::DEFAULT_LIMIT))
        .count();
    assert!(
        contrast.photos > 0 && contrast.photos as usize <= clean_training,
        "{} of {clean_training}",
        contrast.photos
    );
    assert!(contrast.subjects >= 2 && contrast.subjects as usize <= contrast.photos as usize / 2);
    assert_eq!(contrast.log_energy_per_year.len(), faceage::details::contrast::CONTRAST_BANDS);
    assert!(contrast.log_energy_per_year.iter().chain(&contrast.standard_error_per_year).all(|v| v.is_finite()));
    // The mean texture is skin-like: delit by an albedo-1 light, its face texels sit near 1.
    let face: Vec<f32> =
        texture.linear.mean.chunks_exact(3).zip(&texture.coverage).filter(|(_, &c)| c > 0).map(|(m, _)| m[0]).collect();
    let median = {
        let mut f = face.clone();
        f.sort_by(f32::total_cmp);
        f[f.len() / 2]
    };
    assert!((0.5..2.0).contains(&median), "median delit red of the mean texture {median}");

    // The base's own shape age direction, when asked for and the base has one (here one
    // made up along the second shape component); refused where it cannot be.
    let refused =
        build_from_photos(&base, &few, &PhotosOptions { shape_direction: DirectionKind::Base, ..options.clone() });
    assert!(refused.err().is_some_and(|e| e.to_string().contains("has no age direction")));
    let texture_base = PhotosOptions { texture_direction: DirectionKind::Base, ..options.clone() };
    assert!(build_from_photos(&base, &few, &texture_base).err().is_some_and(|e| e.to_string().contains("its own")));
    let mut aged_base = base.clone();
    let mut omega = vec![0.0f32; base.shape.std_dev.len()];
    omega[1] = 0.25;
    aged_base.age = Some(AgeModel {
        shape: AgeDirection { omega: omega.clone(), intercept: 30.0, ..age.shape.clone() },
        texture: None,
    });
    let from_base = PhotosOptions { shape_direction: DirectionKind::Base, donors: 0, ..options.clone() };
    let (model, report) = build_from_photos(&aged_base, &few, &from_base).unwrap();
    assert_eq!(model.age.as_ref().unwrap().shape.omega, omega);
    assert_eq!(report.shape_direction, DirectionKind::Base);
    assert!(model.age.as_ref().unwrap().texture.is_some());
}

/// Diagnostic (run with `--ignored`, `PHOTO=004A30`): fit, light and extraction of one
/// FG-NET photo; writes the weighted delit texture to /tmp/photos_tex_PHOTO.png.
#[test]
#[ignore]
fn inspect_one_photo() {
    use faceage::extract::{estimate_photo_light, extract_texture};
    let name = std::env::var("PHOTO").unwrap_or("004A30".into());
    let fgnet = data().join("fgnet");
    let base = faceage_builder::ict::import_ict(&data().join("ict-facekit"), &Default::default()).unwrap();
    let photo = faceage::read_photo(&fgnet.join(format!("images/{name}.JPG"))).unwrap();
    let lm = faceage_formats::landmarks::read_fgnet_pts(
        &fgnet.join(format!("points/{}.pts", name.to_lowercase())),
        Some((photo.width, photo.height)),
    )
    .unwrap();
    let fit = faceage::fit::fit_landmarks(
        &base,
        &lm,
        photo.width,
        photo.height,
        &faceage::fit::FitOptions { shape_components: 30, ..Default::default() },
    )
    .unwrap();
    eprintln!("rms {} camera {:?} det {}", fit.rms_px, fit.camera, fit.camera.rotation.determinant());
    let face = faceage::model_space::fitted_positions(&base, &fit.shape_coefficients, &fit.expression_coefficients);
    let light = estimate_photo_light(&base, &photo, &fit.camera, &face).unwrap();
    eprintln!("light {:?} shade front {:?}", light.coefficients, light.shade([0.0, 0.0, 1.0]));
    let t = extract_texture(&base, &photo, &fit.camera, &face, 256, None);
    eprintln!("unlit seen {}", t.weight.iter().filter(|&&w| w > 0.0).count());
    let t = extract_texture(&base, &photo, &fit.camera, &face, 256, Some(&light));
    eprintln!("lit seen {}", t.weight.iter().filter(|&&w| w > 0.0).count());
    let mut img = t.image.clone();
    for (p, w) in img.pixels.iter_mut().zip(&t.weight) {
        *p = p.map(|v| (v * 0.5 * w.min(1.0)).min(1.0));
    }
    faceage::write_png(Path::new(&format!("/tmp/photos_tex_{name}.png")), &img).unwrap();
}

#[test]
fn manifest_rows_become_entries() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("photos.csv");
    std::fs::write(&csv, "image,age,landmarks,subject\na.png,34.5,a.pts,17\nb.png,50,b.pts\n").unwrap();
    let e = faceage_builder::photos::read_manifest(&csv, Path::new("/img"), Path::new("/lm")).unwrap();
    assert_eq!(e.len(), 2);
    assert_eq!((e[0].age, e[0].subject_id, e[0].image.clone()), (34.5, Some(17), PathBuf::from("/img/a.png")));
    assert_eq!((e[1].subject.as_str(), e[1].landmarks.clone()), ("b.png", PathBuf::from("/lm/b.pts")));
    std::fs::write(&csv, "a.png,old,a.pts\n").unwrap();
    let err = faceage_builder::photos::read_manifest(&csv, Path::new("."), Path::new(".")).unwrap_err();
    assert!(err.to_string().contains("line 1"), "{err}");
}
