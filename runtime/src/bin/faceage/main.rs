//! `faceage`: age or rejuvenate the face in a portrait photo with a faceage model.

mod batch;
mod landmarks;
mod series;
mod settings;

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use faceage::{load_model, AgeError};
use faceage_formats::summary::{inspect_file, Inspection};

use crate::batch::{batch, BatchArgs};
use crate::landmarks::{landmarks, LandmarksArgs};
use crate::series::{age_photo, check_ages, parse_face_at, progress_bar, PhotoJob};
use crate::settings::{Landmarker, Settings};

#[derive(Parser)]
#[command(name = "faceage", version, about = "Age or rejuvenate the face in a portrait photo")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render the photo at one or more target ages.
    Age(AgeArgs),
    /// Age every photo of a CSV manifest, loading the model once.
    Batch(BatchArgs),
    /// Find the 68 landmarks of photos automatically and write them as .pts files, to
    /// check or correct before ageing or building a photo model (no model needed).
    Landmarks(LandmarksArgs),
    /// Print what a model file holds: its PCA models, age directions, self-shadowing,
    /// donors, wrinkle and spot models, and the cues `faceage age` changes with it.
    Inspect {
        /// The model file (or another faceage file, whose header is printed).
        model: PathBuf,
        /// Print it as JSON, for programs.
        #[arg(long)]
        json: bool,
    },
}

#[derive(clap::Args)]
struct AgeArgs {
    /// The model file (from `faceage-build build` or `photos`).
    #[arg(long)]
    model: PathBuf,
    /// The portrait photo (PNG, JPEG, TIFF, WebP or BMP; 8 or 16 bit, sRGB).
    #[arg(long)]
    image: PathBuf,
    /// The photo's landmarks (pixels): iBUG 68-point .pts, FG-NET .pts (with
    /// `--landmark-format fgnet`) or Basel .tlms. Without it, the face is found and
    /// landmarked automatically (dlib's 68-point model; see the README for its licence).
    #[arg(long)]
    landmarks: Option<PathBuf>,
    /// Without a landmark file, landmark the face at this pixel `X,Y` of the photo (a point
    /// inside the face) instead of the largest face: for a photo of several people.
    #[arg(long, value_name = "X,Y", value_parser = parse_face_at, conflicts_with = "landmarks")]
    face_at: Option<[f32; 2]>,
    /// The person's age in the photo, years.
    #[arg(long)]
    age: f32,
    /// Target ages, comma separated.
    #[arg(long, value_delimiter = ',', required = true)]
    to: Vec<f32>,
    /// Output folder: one PNG per target age, contact_sheet.png, series.gif (a preview, at most 1024 px), series.json.
    #[arg(long)]
    out: PathBuf,
    /// Also write the stages of the combined model at the oldest (or, rejuvenating only,
    /// youngest) target age into this folder: shape, colour, local shading, PRT shading,
    /// full detail, wrinkles, wrinkles + spots (thesis Fig 8.2).
    #[arg(long)]
    stages: Option<PathBuf>,
    #[command(flatten)]
    settings: Settings,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Age(args) => age(args),
        Command::Batch(args) => batch(args),
        Command::Landmarks(args) => landmarks(args),
        Command::Inspect { model, json } => inspect(model, *json),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("faceage: error: {err}");
            ExitCode::FAILURE
        }
    }
}

fn inspect(path: &std::path::Path, json: bool) -> Result<(), AgeError> {
    let text = match inspect_file(path)? {
        Inspection::Model(summary) if json => serde_json::to_string_pretty(&summary)
            .map_err(|e| AgeError::Output { path: "standard output".into(), message: e.to_string() })?,
        Inspection::Model(summary) => format!("{}\n{summary}", path.display()),
        Inspection::Other(file) => {
            let sections: Vec<&str> = file.sections.iter().map(|s| s.name.as_str()).collect();
            format!(
                "{}: {:?} file, format {}, sections: {}",
                path.display(),
                file.kind,
                file.format_version,
                sections.join(", ")
            )
        }
    };
    // A reader that stops early (`| head`) is no error.
    match writeln!(std::io::stdout().lock(), "{text}") {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => {
            Err(AgeError::Output { path: "standard output".into(), message: e.to_string() })
        }
        _ => Ok(()),
    }
}

fn age(args: &AgeArgs) -> Result<(), AgeError> {
    let started = Instant::now();
    check_ages(args.age, &args.to)?;
    args.settings.cue_scales().check()?;
    let model = load_model(&args.model)?;
    let job = PhotoJob {
        image: args.image.clone(),
        landmarks: args.landmarks.clone(),
        face_at: args.face_at,
        age: args.age,
        to: args.to.clone(),
        out: args.out.clone(),
        stages: args.stages.clone(),
    };
    let bar = progress_bar(args.to.len() as u64, "target ages");
    let landmarker = Landmarker::new(args.settings.landmark_format, &args.settings.predictor);
    age_photo(&model, &args.model, &job, &args.settings, &landmarker, &bar)?;
    bar.finish_and_clear();
    eprintln!("faceage: done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}
