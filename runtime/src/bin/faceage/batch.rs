//! `faceage batch`: many photos from one manifest, with the model loaded once
//! (`data-specs/batch-manifest.md`).

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage::{load_model, AgeError};
use faceage_formats::manifest::{read_manifest_lines, ManifestLine};

use crate::series::{age_photo, check_ages, parse_point, progress_bar, write_json, PhotoJob, SUMMARY_FILE};
use crate::settings::{Landmarker, Settings};

#[derive(clap::Args)]
pub struct BatchArgs {
    /// The model file (from `faceage-build build` or `photos`).
    #[arg(long)]
    pub model: PathBuf,
    /// CSV of the photos, one per line: `image,age,to[,landmarks[,name[,face]]]`; `to`
    /// lists the target ages separated by spaces or semicolons; paths are relative to the
    /// manifest's folder; without landmarks the face is landmarked automatically, the
    /// largest or the one at the pixel `face` (`x y`) (see data-specs/batch-manifest.md).
    #[arg(long)]
    pub manifest: PathBuf,
    /// Output folder: one folder per photo (its `name`, else the image's file stem) holding
    /// what `faceage age` writes, and batch.json with every photo's outcome.
    #[arg(long)]
    pub out: PathBuf,
    /// Leave out photos whose folder already holds a finished series of the same target
    /// ages (series.json), e.g. to resume an interrupted batch.
    #[arg(long)]
    pub skip_done: bool,
    /// Also write each photo's stages of the combined model (thesis Fig 8.2) into its
    /// folder's `stages/`.
    #[arg(long)]
    pub stages: bool,
    /// Photos aged at once. Each photo's own work is parallel already, but much of a small
    /// photo's is not; more at once costs memory in proportion (about 1.6 GB per
    /// 24-megapixel photo). The outputs are the same bytes whatever the number.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: u16,
    #[command(flatten)]
    pub settings: Settings,
}

/// A photo of the manifest with the name of its output folder.
struct Entry {
    name: String,
    line: usize,
    job: PhotoJob,
}

/// Target ages of a manifest field: numbers separated by spaces or semicolons.
fn parse_targets(field: &str) -> Result<Vec<f32>, String> {
    field
        .split([' ', ';'])
        .filter(|t| !t.is_empty())
        .map(|t| t.parse::<f32>().map_err(|_| format!("target age {t:?} is not a number")))
        .collect()
}

/// Reads and checks the whole manifest before any photo is aged: every image and landmark
/// file must exist, every age lie in [`faceage::AGE_RANGE`] and every output name be unique.
fn read_entries(manifest: &Path, out: &Path, stages: bool) -> Result<Vec<Entry>, AgeError> {
    let base = manifest.parent().unwrap_or(Path::new("."));
    let lines = read_manifest_lines(manifest, "image")?;
    if lines.is_empty() {
        return Err(AgeError::Invalid(format!("{}: the manifest lists no photos", manifest.display())));
    }
    let mut names = HashSet::new();
    let mut entries = Vec::with_capacity(lines.len());
    for line in lines {
        let bad = |problem: String| -> AgeError { line.error(manifest, problem).into() };
        let (Some(image), Some(age), Some(to)) = (line.field(0), line.field(1), line.field(2)) else {
            return Err(bad("expected image,age,to[,landmarks[,name[,face]]]".into()));
        };
        let existing = |field: &str| -> Result<PathBuf, AgeError> {
            let path = base.join(field);
            if path.is_file() {
                Ok(path)
            } else {
                Err(bad(format!("{} does not exist", path.display())))
            }
        };
        let image = existing(image)?;
        let landmarks = line.field(3).map(existing).transpose()?;
        let age: f32 = age.parse().map_err(|_| bad(format!("age {age:?} is not a number")))?;
        let to = parse_targets(to).map_err(&bad)?;
        check_ages(age, &to).map_err(|e| bad(e.to_string()))?;
        let face_at = line.field(5).map(|f| parse_point(f, &[';'])).transpose().map_err(&bad)?;
        if face_at.is_some() && landmarks.is_some() {
            return Err(bad(
                "a face pixel picks the face for automatic landmarks; this line gives a landmark file".into()
            ));
        }
        let name = output_name(&line, &image).map_err(&bad)?;
        if !names.insert(name.clone()) {
            return Err(bad(format!("output name {name:?} is used by an earlier line; give each photo a name")));
        }
        let folder = out.join(&name);
        let stages = stages.then(|| folder.join("stages"));
        entries.push(Entry {
            line: line.line,
            job: PhotoJob { image, landmarks, face_at, age, to, out: folder, stages },
            name,
        });
    }
    Ok(entries)
}

/// The photo's output folder name: the `name` field, else the image's file stem. It must
/// be a plain name, so that every output stays inside the batch's folder.
fn output_name(line: &ManifestLine, image: &Path) -> Result<String, String> {
    let name = match line.field(4) {
        Some(n) => n.to_string(),
        None => image.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default(),
    };
    let plain = !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\']);
    if plain {
        Ok(name)
    } else {
        Err(format!("output name {name:?} is not a plain folder name"))
    }
}

/// Whether `job`'s folder holds a finished series of its target ages: its
/// [`SUMMARY_FILE`], written last, lists the same targets.
fn finished(job: &PhotoJob) -> bool {
    let Ok(bytes) = std::fs::read(job.out.join(SUMMARY_FILE)) else { return false };
    let Ok(summary) = serde_json::from_slice::<serde_json::Value>(&bytes) else { return false };
    let targets: Option<Vec<f64>> =
        summary["series"].as_array().map(|series| series.iter().filter_map(|s| s["target_age"].as_f64()).collect());
    targets.is_some_and(|t| t.len() == job.to.len() && t.iter().zip(&job.to).all(|(a, &b)| *a == b as f64))
}

/// Ages every photo of the manifest; a photo that fails is reported in batch.json and
/// the others go on. Fails at the end when any photo failed.
pub fn batch(args: &BatchArgs) -> Result<(), AgeError> {
    let started = Instant::now();
    args.settings.cue_scales().check()?;
    let entries = read_entries(&args.manifest, &args.out, args.stages)?;
    let model = load_model(&args.model)?;
    let model_seconds = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out)
        .map_err(|e| AgeError::Output { path: args.out.clone(), message: e.to_string() })?;
    // Read once: the bar's length and the loop both need it.
    let done: Vec<bool> = entries.iter().map(|e| args.skip_done && finished(&e.job)).collect();
    let targets: usize = entries.iter().zip(&done).filter(|(_, &d)| !d).map(|(e, _)| e.job.to.len()).sum();
    let bar = progress_bar(targets as u64, "target ages");
    let landmarker = Landmarker::new(args.settings.landmark_format, &args.settings.predictor);
    let age_entry = |entry: &Entry, done: bool| -> serde_json::Value {
        let clock = Instant::now();
        let (status, error) = if done {
            ("skipped", None)
        } else {
            match age_photo(&model, &args.model, &entry.job, &args.settings, &landmarker, &bar) {
                Ok(_) => ("done", None),
                Err(e) => {
                    let message = e.to_string();
                    bar.suspend(|| eprintln!("faceage: {} (manifest line {}): {message}", entry.name, entry.line));
                    ("failed", Some(message))
                }
            }
        };
        serde_json::json!({
            "name": entry.name,
            "line": entry.line,
            "image": entry.job.image,
            "status": status,
            "error": error,
            "seconds": clock.elapsed().as_secs_f64(),
        })
    };
    let outcomes = in_order_on_workers(entries.len(), args.jobs as usize, |i| age_entry(&entries[i], done[i]));
    let failed = outcomes.iter().filter(|o| o["status"] == "failed").count();
    bar.finish_and_clear();
    let total = started.elapsed().as_secs_f64();
    let summary = serde_json::json!({
        "model": args.model,
        "manifest": args.manifest,
        "photos": outcomes,
        "failed": failed,
        "model_load_seconds": model_seconds,
        "total_seconds": total,
    });
    write_json(&args.out.join("batch.json"), &summary)?;
    eprintln!("faceage: {} photos in {total:.1} s, {failed} failed", entries.len());
    if failed > 0 {
        return Err(AgeError::Invalid(format!(
            "{failed} of {} photos of {} failed; see {}",
            entries.len(),
            args.manifest.display(),
            args.out.join("batch.json").display()
        )));
    }
    Ok(())
}

/// `work(0..count)` on `workers` threads, each taking the next index when done (each call
/// still has rayon's pool for its own parallel work); the results in index order.
fn in_order_on_workers<T: Send>(count: usize, workers: usize, work: impl Fn(usize) -> T + Sync) -> Vec<T> {
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new((0..count).map(|_| None).collect::<Vec<Option<T>>>());
    std::thread::scope(|scope| {
        for _ in 0..workers.clamp(1, count.max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if i >= count {
                    break;
                }
                let result = work(i);
                results.lock().unwrap_or_else(|poisoned| poisoned.into_inner())[i] = Some(result);
            });
        }
    });
    results.into_inner().unwrap_or_else(|poisoned| poisoned.into_inner()).into_iter().flatten().collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn workers_give_every_result_in_order() {
        for workers in [1, 2, 5, 40] {
            let results = in_order_on_workers(23, workers, |i| {
                std::thread::sleep(std::time::Duration::from_millis((i % 3) as u64));
                i * i
            });
            assert_eq!(results, (0..23).map(|i| i * i).collect::<Vec<_>>(), "{workers} workers");
        }
        assert!(in_order_on_workers(0, 3, |i| i).is_empty());
    }

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn a_manifest_gives_one_job_per_line_with_paths_beside_it() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "a.png", "");
        write(dir.path(), "a.pts", "");
        write(dir.path(), "b.jpg", "");
        let manifest = write(
            dir.path(),
            "m.csv",
            "image,age,to,landmarks,name,face\na.png,30,40 50;60,a.pts\nb.jpg,61.5,41,,bob,412.5 230\n",
        );
        let entries = read_entries(&manifest, Path::new("/out"), true).unwrap();
        assert_eq!(entries.len(), 2);
        let (a, b) = (&entries[0], &entries[1]);
        assert_eq!((a.name.as_str(), a.line, a.job.age), ("a", 2, 30.0));
        assert_eq!(a.job.to, [40.0, 50.0, 60.0]);
        assert_eq!(a.job.image, dir.path().join("a.png"));
        assert_eq!(a.job.landmarks.as_deref(), Some(dir.path().join("a.pts").as_path()));
        assert_eq!(a.job.out, Path::new("/out/a"));
        assert_eq!(a.job.stages.as_deref(), Some(Path::new("/out/a/stages")));
        assert_eq!((b.name.as_str(), b.job.landmarks.is_none(), b.job.to.as_slice()), ("bob", true, [41.0].as_slice()));
        assert_eq!((a.job.face_at, b.job.face_at), (None, Some([412.5, 230.0])));
    }

    #[test]
    fn a_bad_line_is_named_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        write(dir.path(), "a.png", "");
        let cases = [
            ("a.png,30\n", "line 1: expected image,age,to"),
            ("a.png,thirty,40\n", "line 1: age \"thirty\" is not a number"),
            ("a.png,30,40 fifty\n", "line 1: target age \"fifty\" is not a number"),
            ("a.png,30,140\n", "line 1: target age 140 is outside"),
            ("missing.png,30,40\n", "missing.png does not exist"),
            ("a.png,30,40,missing.pts\n", "missing.pts does not exist"),
            ("a.png,30,40\na.png,30,50\n", "line 2: output name \"a\" is used by an earlier line"),
            ("a.png,30,40,,../up\n", "line 1: output name \"../up\" is not a plain folder name"),
            ("image,age,to\n", "lists no photos"),
            ("a.png,30,40,,,12\n", "line 1: \"12\" is not a pixel x;y"),
            ("a.png,30,40,,,12 y\n", "line 1: \"12 y\" is not a pixel x;y"),
            ("a.png,30,40,a.png,,12 30\n", "line 1: a face pixel picks the face for automatic landmarks"),
        ];
        for (text, expected) in cases {
            let manifest = write(dir.path(), "m.csv", text);
            let err = read_entries(&manifest, Path::new("/out"), false).err().expect(text).to_string();
            assert!(err.contains(expected), "{text:?}: {err}");
            assert!(err.contains("m.csv"), "{text:?}: {err}");
        }
    }
}
