//! `faceage landmarks` on FG-NET photos (../shared/data, read in place) against their
//! manual landmarks.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use faceage::{read_photo, write_png, LinearImage};
use faceage_formats::landmarks::{nme, read_fgnet_pts, read_ibug_pts};

const PREDICTOR: &str = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat";

/// FG-NET's folder, or None (with a note) when it or dlib's predictor is missing.
fn fgnet() -> Option<PathBuf> {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fgnet");
    if !data.is_dir() || !Path::new(PREDICTOR).exists() {
        eprintln!("skipping: FG-NET or {PREDICTOR} missing");
        return None;
    }
    Some(data)
}

fn landmarks(flags: &[&str], photos: &[&Path], out: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_faceage"))
        .arg("landmarks")
        .args(flags)
        .arg("--out")
        .arg(out)
        .args(photos)
        .output()
        .unwrap()
}

fn names_in(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    names.sort();
    names
}

#[test]
fn landmarks_are_written_per_photo_near_the_manual_ones_and_a_faceless_photo_is_named() {
    let Some(data) = fgnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    // A folder is read for its photos only.
    let extra = dir.path().join("extra");
    std::fs::create_dir(&extra).unwrap();
    write_png(&extra.join("blank.png"), &LinearImage::filled(200, 240, [0.3, 0.3, 0.3])).unwrap();
    std::fs::write(extra.join("notes.txt"), "not a photo").unwrap();
    let photos = ["003A35", "041A21"].map(|id| data.join(format!("images/{id}.JPG")));
    let out = dir.path().join("points");
    let run = landmarks(&["--preview"], &[&photos[0], &extra, &photos[1]], &out);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success(), "a photo without a face fails the run: {stderr}");
    assert!(
        stderr.contains("blank.png: no face found") && stderr.contains("1 of 3 photos have no landmarks"),
        "{stderr}"
    );
    assert!(stderr.contains("wrote the landmarks of 2 of 3 photos"), "{stderr}");
    // The faces' files, and nothing for the blank photo or half written.
    assert_eq!(names_in(&out), ["003A35.pts", "003A35_landmarks.png", "041A21.pts", "041A21_landmarks.png"]);
    for (photo, id) in photos.iter().zip(["003a35", "041a21"]) {
        let image = read_photo(photo).unwrap();
        let size = Some((image.width, image.height));
        let stem = photo.file_stem().unwrap().to_string_lossy().to_string();
        let found = read_ibug_pts(&out.join(format!("{stem}.pts")), size).unwrap();
        let manual = read_fgnet_pts(&data.join(format!("points/{id}.pts")), size).unwrap();
        // FG-NET's markup mapped onto iBUG's differs from dlib's by 0.04 on average.
        let error = nme(&found, &manual);
        assert!(error < 0.07, "{stem}: NME {error} against the manual landmarks");
        let preview = read_photo(&out.join(format!("{stem}_landmarks.png"))).unwrap();
        assert_eq!((preview.width, preview.height), (image.width, image.height));
        let changed = preview.pixels.iter().zip(&image.pixels).filter(|(a, b)| a != b).count();
        assert!(changed > 500 && changed < image.pixels.len() / 10, "{stem}: {changed} pixels drawn");
    }
}

#[test]
fn existing_landmarks_are_kept_unless_overwritten() {
    let Some(data) = fgnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let photo = data.join("images/041A21.JPG");
    let pts = dir.path().join("041A21.pts");
    let corrected = "version: 1\nn_points: 1\n{\n1 2\n}\n";
    std::fs::write(&pts, corrected).unwrap();
    let run = landmarks(&[], &[&photo], dir.path());
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(String::from_utf8_lossy(&run.stderr).contains("kept 1 existing"));
    assert_eq!(std::fs::read_to_string(&pts).unwrap(), corrected);
    let run = landmarks(&["--overwrite"], &[&photo], dir.path());
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert_eq!(read_ibug_pts(&pts, None).unwrap().len(), 68);
}

#[test]
fn photos_that_would_share_a_file_are_refused_before_any_is_read() {
    let Some(data) = fgnet() else { return };
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("041A21.png");
    write_png(&copy, &LinearImage::filled(64, 64, [0.5; 3])).unwrap();
    let out = dir.path().join("points");
    let run = landmarks(&[], &[&data.join("images/041A21.JPG"), &copy], &out);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("would both write 041A21.pts"), "{stderr}");
    assert!(!out.exists(), "nothing is written");
    let run = landmarks(&["--face-at", "10,10"], &[&data.join("images/041A21.JPG"), &copy], &out);
    assert!(String::from_utf8_lossy(&run.stderr).contains("--face-at names a pixel of one photo"));
    let run = landmarks(&["--predictor", "/nonexistent.dat"], &[&data.join("images/041A21.JPG")], &out);
    assert!(String::from_utf8_lossy(&run.stderr).contains("/nonexistent.dat: cannot read the dlib shape predictor"));
    assert!(!out.exists(), "nothing is written without the predictor");
}
