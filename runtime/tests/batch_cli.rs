//! `faceage batch` against `faceage age`, and what `faceage age` writes, on the built-in
//! example model.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use faceage::output::{gif_comment, png_description, read_photo_file, write_png_with, PhotoExtras};
use faceage::{example_landmarks, example_model, write_png, LinearImage};
use faceage_formats::container::save_model;
use faceage_formats::landmarks::write_pts;

const SIZE: u32 = 192;

fn faceage() -> Command {
    Command::new(env!("CARGO_BIN_EXE_faceage"))
}

/// Runs `faceage batch` with `flags` before the model, manifest and output folder.
fn batch(flags: &[&str], model: &Path, manifest: &Path, out: &Path) -> Output {
    faceage()
        .arg("batch")
        .args(flags)
        .arg("--model")
        .arg(model)
        .arg("--manifest")
        .arg(manifest)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

/// A photo of the example face: a brightness ramp, so that the warp visibly moves it.
fn photo(shift: f32) -> LinearImage {
    let mut image = LinearImage::filled(SIZE, SIZE, [0.0; 3]);
    for (i, p) in image.pixels.iter_mut().enumerate() {
        let (x, y) = ((i as u32 % SIZE) as f32, (i as u32 / SIZE) as f32);
        let v = 0.1 + 0.6 * (0.5 + 0.5 * ((x + shift) * 0.21).sin() * (y * 0.17).cos());
        *p = [v, 0.8 * v, 0.6 * v];
    }
    image
}

/// The model file, two photos with landmarks and a file that is not a photo.
fn inputs(dir: &Path) -> PathBuf {
    let model = example_model();
    let model_path = dir.join("example.faceage");
    save_model(&model, &model_path).unwrap();
    let landmarks = example_landmarks(&model, SIZE);
    for (name, shift) in [("ann", 0.0), ("bob", 5.0)] {
        write_png(&dir.join(format!("{name}.png")), &photo(shift)).unwrap();
        write_pts(&dir.join(format!("{name}.pts")), &landmarks).unwrap();
    }
    std::fs::write(dir.join("broken.png"), b"not a png").unwrap();
    model_path
}

/// `faceage age` of `image` at 40 to the ages `to`, into `out` with its stages in
/// `out/stages`; panics with faceage's message when it fails.
fn age_with_stages(model: &Path, image: &Path, landmarks: &Path, to: &str, out: &Path) {
    let run = faceage()
        .args(["age", "--model"])
        .arg(model)
        .arg("--image")
        .arg(image)
        .arg("--landmarks")
        .arg(landmarks)
        .args(["--age", "40", "--to", to, "--out"])
        .arg(out)
        .arg("--stages")
        .arg(out.join("stages"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "gif"))
        .map(|p| (p.file_name().unwrap().to_string_lossy().to_string(), std::fs::read(&p).unwrap()))
        .collect();
    out.sort();
    out
}

#[test]
fn a_batch_writes_what_age_writes_reports_a_failed_photo_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let model = inputs(root);
    let manifest = root.join("photos.csv");
    std::fs::write(
        &manifest,
        "image,age,to,landmarks,name\nann.png,40,30 70,ann.pts\nbroken.png,40,70,ann.pts\nbob.png,35,50;60,bob.pts,robert\nann.png,40,70,,no_face\n",
    )
    .unwrap();
    let out = root.join("batch");
    let run = batch(&[], &model, &manifest, &out);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "a failed photo must fail the batch: {stderr}");
    assert!(stderr.contains("2 of 4 photos"), "{stderr}");
    assert!(stderr.contains("broken.png"), "{stderr}");

    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("batch.json")).unwrap()).unwrap();
    let status: Vec<(&str, &str)> = report["photos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["name"].as_str().unwrap(), p["status"].as_str().unwrap()))
        .collect();
    assert_eq!(status, [("ann", "done"), ("broken", "failed"), ("robert", "done"), ("no_face", "failed")]);
    assert!(report["photos"][1]["error"].as_str().unwrap().contains("broken.png"));
    // The photo without landmarks shows no face; the message names it, not only the problem.
    let no_face = report["photos"][3]["error"].as_str().unwrap();
    assert!(no_face.contains("ann.png"), "{no_face}");
    assert!(!out.join("broken").join("series.json").exists());

    // The batch's outputs are the bytes `faceage age` writes for the same photo.
    let single = root.join("single");
    let run = faceage()
        .args(["age", "--model"])
        .arg(&model)
        .arg("--image")
        .arg(root.join("bob.png"))
        .arg("--landmarks")
        .arg(root.join("bob.pts"))
        .args(["--age", "35", "--to", "50,60", "--out"])
        .arg(&single)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let (batch_files, single_files) = (files(&out.join("robert")), files(&single));
    assert_eq!(
        batch_files.iter().map(|f| f.0.as_str()).collect::<Vec<_>>(),
        ["age_050.png", "age_060.png", "contact_sheet.png", "series.gif"]
    );
    assert!(batch_files == single_files, "batch and age wrote different bytes");
    assert!(files(&out.join("ann")).iter().any(|f| f.0 == "age_070.png"));

    // Three photos at once: the same outcomes, in manifest order, and the same bytes.
    let parallel = root.join("parallel");
    let run = batch(&["--jobs", "3"], &model, &manifest, &parallel);
    assert!(!run.status.success());
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(parallel.join("batch.json")).unwrap()).unwrap();
    let status_of = |r: &serde_json::Value| -> Vec<String> {
        r["photos"].as_array().unwrap().iter().map(|p| format!("{} {}", p["name"], p["status"])).collect()
    };
    assert_eq!(status_of(&again), status_of(&report));
    for name in ["ann", "robert"] {
        assert!(files(&parallel.join(name)) == files(&out.join(name)), "{name}: other bytes with --jobs 3");
    }

    // Resuming leaves the finished photos alone and tries the failed one again.
    let before = std::fs::metadata(out.join("ann").join("age_070.png")).unwrap().modified().unwrap();
    let run = batch(&["--skip-done"], &model, &manifest, &out);
    assert!(!run.status.success());
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("batch.json")).unwrap()).unwrap();
    let status: Vec<&str> =
        report["photos"].as_array().unwrap().iter().map(|p| p["status"].as_str().unwrap()).collect();
    assert_eq!(status, ["skipped", "failed", "skipped", "failed"]);
    let after = std::fs::metadata(out.join("ann").join("age_070.png")).unwrap().modified().unwrap();
    assert_eq!(before, after);

    // A finished folder of other target ages is not this line's series.
    std::fs::write(&manifest, "ann.png,40,30 70 80,ann.pts\n").unwrap();
    let run = batch(&["--skip-done"], &model, &manifest, &out);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(out.join("ann").join("age_080.png").is_file());
}

#[test]
fn a_bad_manifest_is_refused_before_the_model_is_read() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    inputs(root);
    let manifest = root.join("photos.csv");
    std::fs::write(&manifest, "ann.png,40,70,ann.pts\nann.png,forty,70\n").unwrap();
    let run = batch(&[], Path::new("/nonexistent.faceage"), &manifest, &root.join("out"));
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains("photos.csv: line 2: age \"forty\" is not a number"), "{stderr}");
    assert!(!root.join("out").exists(), "nothing may be written for a bad manifest");
}

#[test]
fn the_outputs_take_the_photos_colour_profile() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let model = inputs(root);
    // ann.png again, with an ICC profile (its bytes as a file stores them).
    let profile: Vec<u8> = (0..3000u32).map(|i| (i % 253) as u8).collect();
    let tagged = root.join("ann_p3.png");
    write_png_with(&tagged, &photo(0.0), PhotoExtras { colour_profile: Some(&profile), ..PhotoExtras::default() })
        .unwrap();
    for (image, out) in [(&tagged, root.join("tagged")), (&root.join("ann.png"), root.join("plain"))] {
        age_with_stages(&model, image, &root.join("ann.pts"), "30,70", &out);
    }
    let pngs = ["age_030.png", "age_070.png", "contact_sheet.png", "stages/0_input.png", "stages/stages.png"];
    for name in pngs {
        let (tagged, plain) = (root.join("tagged").join(name), root.join("plain").join(name));
        let (tagged, plain) = (read_photo_file(&tagged).unwrap(), read_photo_file(&plain).unwrap());
        assert!(tagged.colour_profile.as_ref() == Some(&profile), "{name} lost the photo's profile");
        assert_eq!(plain.colour_profile, None, "{name}: a photo without a profile got one");
        assert!(tagged.image == plain.image, "{name}: the profile changed the pixels");
    }
    // Every made image says it is synthetic, and how it was made; the input's copy does not.
    let note = |name: &str| png_description(&std::fs::read(root.join("plain").join(name)).unwrap());
    let aged = note("age_070.png").expect("the aged photo has no description");
    assert!(aged.starts_with("Synthetic image made by faceage"), "{aged}");
    assert!(aged.contains("from the photo ann.png") && aged.contains("aged from 40 to 70 years"), "{aged}");
    let younger = note("age_030.png").unwrap_or_default();
    assert!(younger.ends_with("rejuvenated from 40 to 30 years"), "{younger}");
    for name in ["contact_sheet.png", "stages/5_full_detail.png", "stages/stages.png"] {
        assert!(note(name).is_some_and(|n| n.starts_with("Synthetic image")), "{name}");
    }
    assert_eq!(note("stages/0_input.png"), None);
    let gif_note = gif_comment(&std::fs::read(root.join("plain").join("series.gif")).unwrap());
    assert_eq!(gif_note, note("contact_sheet.png"), "the GIF preview does not say what the contact sheet says");
}

#[test]
fn a_cut_out_photo_keeps_its_alpha_moved_with_the_face() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let model = inputs(root);
    // ann.png with an alpha channel of sharp stripes, so that the warp's fraction of a pixel
    // on this small face shows.
    let alpha: Vec<f32> =
        (0..SIZE * SIZE).map(|i| if ((i % SIZE) / 3).is_multiple_of(2) { 1.0 } else { 0.2 }).collect();
    let cut_out = root.join("ann_cut.png");
    write_png_with(&cut_out, &photo(0.0), PhotoExtras { alpha: Some(&alpha), ..PhotoExtras::default() }).unwrap();
    let out = root.join("cut");
    age_with_stages(&model, &cut_out, &root.join("ann.pts"), "70", &out);
    let read = |name: &str| read_photo_file(&out.join(name)).unwrap();
    let stored = read_photo_file(&cut_out).unwrap().alpha.unwrap();
    let aged = read("age_070.png").alpha.expect("the aged photo lost its alpha");
    let changed = aged.iter().zip(&stored).filter(|(a, b)| (*a - *b).abs() > 0.02).count();
    let largest = aged.iter().zip(&stored).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
    assert!(changed > 50, "the alpha moved on {changed} pixels only (largest change {largest})");
    // The corners lie beyond the warp: their alpha is the photo's.
    for i in [0, SIZE as usize - 1, (SIZE * SIZE) as usize - 1] {
        assert_eq!(aged[i], stored[i], "pixel {i}");
    }
    assert_eq!(read("stages/0_input.png").alpha.as_ref(), Some(&stored));
    assert!(read("stages/5_full_detail.png").alpha.is_some(), "a stage lost the alpha");
    // The sheets show the photos over white, without alpha.
    assert_eq!(read("contact_sheet.png").alpha, None);
    assert_eq!(read("stages/stages.png").alpha, None);
}
