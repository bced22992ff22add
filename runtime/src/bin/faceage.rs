//! `faceage`: age or rejuvenate the face in a portrait photo with a faceage model.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use faceage::details::receiver::{DetailMode, DetailOptions};
use faceage::details::skin::SkinOptions;
use faceage::output::write_gif;
use faceage::Components;
use faceage::{contact_sheet, load_model, read_photo, write_png, AgeError, AgeOptions, Ager};
use faceage_formats::container::{inspect, write_atomically};
use faceage_formats::landmarks::{check_inside, read_fgnet_pts, read_ibug_pts, write_pts};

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
    /// Print the header and sections of a model file.
    Inspect {
        /// The model file.
        model: PathBuf,
    },
}

#[derive(clap::Args)]
struct AgeArgs {
    /// The model file (from `faceage-build build`).
    #[arg(long)]
    model: PathBuf,
    /// The portrait photo (PNG or JPEG, sRGB).
    #[arg(long)]
    image: PathBuf,
    /// The photo's landmarks (pixels): iBUG 68-point .pts, FG-NET .pts (with
    /// `--landmark-format fgnet`) or Basel .tlms. Without it, the face is found and
    /// landmarked automatically (dlib's 68-point model; see the README for its licence).
    #[arg(long)]
    landmarks: Option<PathBuf>,
    /// Point order of a .pts landmark file.
    #[arg(long, value_enum, default_value_t = LandmarkFormat::Ibug)]
    landmark_format: LandmarkFormat,
    /// dlib's 68-point shape predictor, for automatic landmarks.
    #[arg(long, default_value = "/usr/share/dlib/shape_predictor_68_face_landmarks.dat")]
    predictor: PathBuf,
    /// Also write the landmarks used (given or automatic) as iBUG .pts into the output folder.
    #[arg(long)]
    save_landmarks: bool,
    /// The person's age in the photo, years.
    #[arg(long)]
    age: f32,
    /// Target ages, comma separated.
    #[arg(long, value_delimiter = ',', required = true)]
    to: Vec<f32>,
    /// Output folder: one PNG per target age, contact_sheet.png, series.gif (a preview, at most 1024 px), series.json.
    #[arg(long)]
    out: PathBuf,
    /// Do not change the shading.
    #[arg(long)]
    no_shading: bool,
    /// Do not change the skin colour.
    #[arg(long)]
    no_colour: bool,
    /// Shade with local normals even when the model has self-shadowing (MoMo-PRT).
    #[arg(long)]
    no_self_shadowing: bool,
    /// Skip the shape refinement on the image error after the landmark fit (by default
    /// done when the model has a texture model).
    #[arg(long)]
    no_refine: bool,
    /// Skin detail from a donor: auto = wrinkle growth when ageing, full detail transfer
    /// when rejuvenating (the combined model); off; transfer; wrinkles.
    #[arg(long, value_enum, default_value_t = Detail::Auto)]
    details: Detail,
    /// Do not add pigment spots when ageing.
    #[arg(long)]
    no_spots: bool,
    /// When rejuvenating, also remove the photo's detected pigment spots by push-pull
    /// filling (thesis §7.4.4; needs a spot model).
    #[arg(long)]
    remove_spots: bool,
    /// Change detail on the model's whole skin region, also where the photo or the donor
    /// shows hair, a beard or a hat instead of skin.
    #[arg(long)]
    no_skin_test: bool,
    /// Detail transfer as the thesis' eq 5.3: the donor's RGB bands replace the photo's,
    /// also where they are weaker (ageing) or stronger (rejuvenating). By default the
    /// donor's detail is a bounded luminance change, taken when ageing only where stronger
    /// than the photo's own and when rejuvenating only where weaker.
    #[arg(long)]
    thesis_detail: bool,
    /// When ageing, do not raise the contrast of the face's fine detail to the photo's own
    /// plus the model's age trend (photo models learn it; see `details::contrast`).
    #[arg(long)]
    no_detail_contrast: bool,
    /// The donor (its id in the model, e.g. `006A69`; an unknown id lists them) instead of
    /// the nearest face of suitable age.
    #[arg(long)]
    donor: Option<String>,
    /// Seed of the spot synthesis (same seed, same bytes).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Side of the UV texture the detail is synthesised in.
    #[arg(long, default_value_t = 512)]
    detail_size: u32,
    /// Also write the stages of the combined model at the oldest (or, rejuvenating only,
    /// youngest) target age into this folder: shape, colour, local shading, PRT shading,
    /// full detail, wrinkles, wrinkles + spots (thesis Fig 8.2).
    #[arg(long)]
    stages: Option<PathBuf>,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Detail {
    Auto,
    Off,
    Transfer,
    Wrinkles,
}

impl From<Detail> for DetailMode {
    fn from(d: Detail) -> Self {
        match d {
            Detail::Auto => DetailMode::Auto,
            Detail::Off => DetailMode::Off,
            Detail::Transfer => DetailMode::Transfer,
            Detail::Wrinkles => DetailMode::Wrinkles,
        }
    }
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum LandmarkFormat {
    Ibug,
    Fgnet,
}

/// The 68 iBUG landmarks of the photo: read from the file (any supported format) or
/// found automatically.
fn photo_landmarks(args: &AgeArgs, photo: &faceage::LinearImage) -> Result<Vec<[f32; 2]>, AgeError> {
    let size = Some((photo.width, photo.height));
    let Some(path) = &args.landmarks else {
        return automatic_landmarks(args, photo);
    };
    if path.extension().is_some_and(|e| e.eq_ignore_ascii_case("tlms")) {
        return Err(AgeError::Invalid(format!(
            "{}: Basel .tlms files name only some of the 68 iBUG points; convert them to a 68-point .pts first",
            path.display()
        )));
    }
    let points = match args.landmark_format {
        LandmarkFormat::Ibug => read_ibug_pts(path, size)?,
        LandmarkFormat::Fgnet => read_fgnet_pts(path, size)?,
    };
    check_inside(&points, photo.width, photo.height, path)?;
    Ok(points)
}

#[cfg(feature = "auto-landmarks")]
fn automatic_landmarks(args: &AgeArgs, photo: &faceage::LinearImage) -> Result<Vec<[f32; 2]>, AgeError> {
    let clock = Instant::now();
    let predictor = faceage::landmarking::ShapePredictor::load(&args.predictor)?;
    let points = faceage::landmarking::auto_landmarks(photo, &predictor)?;
    eprintln!("faceage: automatic landmarks in {:.2} s", clock.elapsed().as_secs_f64());
    Ok(points)
}

#[cfg(not(feature = "auto-landmarks"))]
fn automatic_landmarks(args: &AgeArgs, _photo: &faceage::LinearImage) -> Result<Vec<[f32; 2]>, AgeError> {
    Err(AgeError::Invalid(format!(
        "{}: no --landmarks given and this faceage was built without the auto-landmarks feature",
        args.image.display()
    )))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Age(args) => age(args),
        Command::Inspect { model } => inspect(model).map(|s| println!("{s:#?}")).map_err(AgeError::from),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("faceage: error: {err}");
            ExitCode::FAILURE
        }
    }
}

fn age(args: &AgeArgs) -> Result<(), AgeError> {
    let started = Instant::now();
    for &a in std::iter::once(&args.age).chain(&args.to) {
        if !(a.is_finite() && faceage::AGE_RANGE.contains(&a)) {
            return Err(AgeError::AgeOutOfRange { age: a });
        }
    }
    let model = load_model(&args.model)?;
    let photo = read_photo(&args.image)?;
    let landmarks = photo_landmarks(args, &photo)?;
    let options = AgeOptions {
        refine: faceage::fit_refine::RefineOptions {
            enabled: !args.no_refine,
            ..faceage::fit_refine::RefineOptions::default()
        },
        shading: !args.no_shading,
        colour: !args.no_colour,
        self_shadowing: !args.no_self_shadowing,
        details: args.details.into(),
        spots: !args.no_spots,
        detail_contrast: !args.no_detail_contrast,
        detail: DetailOptions {
            texture_size: args.detail_size,
            seed: args.seed,
            donor: args.donor.clone(),
            remove_spots: args.remove_spots,
            skin: (!args.no_skin_test).then(SkinOptions::default),
            luminance_only: !args.thesis_detail,
            one_way_detail: !args.thesis_detail,
            series: Some((
                args.to.iter().copied().fold(f32::INFINITY, f32::min),
                args.to.iter().copied().fold(f32::NEG_INFINITY, f32::max),
            )),
            ..DetailOptions::default()
        },
        ..AgeOptions::default()
    };
    let original = photo.clone();
    let ager = Ager::new(&model, photo, &landmarks, args.age, options)?;
    eprintln!(
        "faceage: fitted {} landmarks, rms {:.2} px, in {:.2} s",
        landmarks.len(),
        ager.fit().rms_px,
        ager.fit_seconds
    );
    std::fs::create_dir_all(&args.out)
        .map_err(|e| AgeError::Output { path: args.out.clone(), message: e.to_string() })?;
    if args.save_landmarks {
        write_pts(&args.out.join("landmarks.pts"), &landmarks)?;
    }
    let mut series = Vec::new();
    let mut report = Vec::new();
    let bar = indicatif::ProgressBar::new(args.to.len() as u64).with_message("ageing");
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} target ages, {elapsed}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for &target in &args.to {
        bar.set_message(format!("ageing to {target}"));
        let aged = ager.age_to(target)?;
        bar.inc(1);
        let path = args.out.join(format!("age_{:03}.png", target.round() as i32));
        write_png(&path, &aged.image)?;
        eprintln!(
            "faceage: {} → {}: max warp {:.1} px, Laplace {} cycles {:.3} s, wrote {}",
            args.age,
            target,
            aged.stats.max_displacement_px,
            aged.stats.laplace.cycles,
            aged.stats.laplace.seconds,
            path.display()
        );
        report.push(serde_json::json!({
            "target_age": target,
            "file": path.file_name().map(|f| f.to_string_lossy().to_string()),
            "max_displacement_px": aged.stats.max_displacement_px,
            "laplace_cycles": aged.stats.laplace.cycles,
            "laplace_seconds": aged.stats.laplace.seconds,
            "laplace_relative_residual": aged.stats.laplace.relative_residual,
            "render_seconds": aged.stats.render_seconds,
            "warp_seconds": aged.stats.warp_seconds,
            "shading_seconds": aged.stats.shading_seconds,
            "detail_seconds": aged.stats.detail_seconds,
            "detail": {
                "method": aged.stats.detail.method,
                "donor": aged.stats.detail.donor,
                "donor_age": aged.stats.detail.donor_age,
                "mean_weight": aged.stats.detail.mean_weight,
                "spots_added": aged.stats.detail.spots_added,
                "spots_removed_texels": aged.stats.detail.spots_removed_texels,
                "contrast_gains": aged.stats.detail_contrast_gains,
            },
        }));
        series.push(aged);
    }
    bar.finish_and_clear();
    if let Some(dir) = &args.stages {
        let has_wrinkle_model = model.details.as_ref().is_some_and(|d| d.wrinkles.is_some());
        write_stages(&ager, &original, args, dir, has_wrinkle_model)?;
    }
    let mut cells = vec![(args.age, &original)];
    cells.extend(series.iter().map(|a| (a.target_age, &a.image)));
    write_png(&args.out.join("contact_sheet.png"), &contact_sheet(&cells, 384))?;
    // The GIF is a preview: a 12-megapixel frame would take seconds to quantise and
    // megabytes each, and the PNGs keep the full resolution.
    let previews: Vec<faceage::LinearImage> = series.iter().map(|a| preview(&a.image)).collect();
    write_gif(&args.out.join("series.gif"), &previews.iter().collect::<Vec<_>>(), 700)?;
    let summary = serde_json::json!({
        "model": args.model,
        "image": args.image,
        "age": args.age,
        "fit_rms_px": ager.fit().rms_px,
        "fit_seconds": ager.fit_seconds,
        "predicted_age": ager.predicted_age(),
        "series": report,
        "total_seconds": started.elapsed().as_secs_f64(),
    });
    write_json(&args.out.join("series.json"), &summary)?;
    eprintln!("faceage: done in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

/// Longer side of the GIF preview's frames, in pixels.
const PREVIEW_SIDE: u32 = 1024;

/// `image` reduced so that its longer side is at most [`PREVIEW_SIDE`].
fn preview(image: &faceage::LinearImage) -> faceage::LinearImage {
    let side = image.width.max(image.height);
    if side <= PREVIEW_SIDE {
        return image.clone();
    }
    let scale = PREVIEW_SIDE as f32 / side as f32;
    let size = |v: u32| ((v as f32 * scale).round() as u32).max(1);
    image.resized(size(image.width), size(image.height))
}

/// The stages of the combined model at one target age (thesis Fig 8.2): each adds one
/// part to the previous one.
/// Without a wrinkle model the wrinkle stages are skipped.
fn write_stages(
    ager: &Ager,
    original: &faceage::LinearImage,
    args: &AgeArgs,
    dir: &Path,
    has_wrinkle_model: bool,
) -> Result<(), AgeError> {
    let older = args
        .to
        .iter()
        .copied()
        .filter(|&t| t > args.age)
        .fold(None, |m: Option<f32>, t| Some(m.map_or(t, |m| m.max(t))));
    let target = older.or_else(|| args.to.iter().copied().reduce(f32::min)).unwrap_or(args.age);
    std::fs::create_dir_all(dir).map_err(|e| AgeError::Output { path: dir.to_path_buf(), message: e.to_string() })?;
    let off = Components {
        shading: false,
        self_shadowing: false,
        colour: false,
        details: DetailMode::Off,
        spots: false,
        detail_contrast: false,
    };
    let colour = Components { colour: true, ..off };
    let local = Components { shading: true, ..colour };
    let prt = Components { self_shadowing: true, ..local };
    let stages = [
        ("1_shape", off),
        ("2_colour", colour),
        ("3_local_shading", local),
        ("4_prt_shading", prt),
        ("5_full_detail", Components { details: DetailMode::Transfer, detail_contrast: true, ..prt }),
        ("6_wrinkles", Components { details: DetailMode::Wrinkles, detail_contrast: true, ..prt }),
        ("7_wrinkles_spots", Components { details: DetailMode::Wrinkles, spots: true, detail_contrast: true, ..prt }),
    ];
    write_png(&dir.join("0_input.png"), original)?;
    let mut images = vec![original.clone()];
    for (name, parts) in stages {
        if parts.details == DetailMode::Wrinkles && !has_wrinkle_model {
            eprintln!("faceage: stage {name} skipped: the model has no wrinkle model");
            continue;
        }
        let clock = Instant::now();
        let aged = ager.age_to_with(target, &parts)?;
        let path = dir.join(format!("{name}.png"));
        write_png(&path, &aged.image)?;
        eprintln!(
            "faceage: stage {name} at {target}: {:.2} s, wrote {}",
            clock.elapsed().as_secs_f64(),
            path.display()
        );
        images.push(aged.image);
    }
    let cells: Vec<(f32, &faceage::LinearImage)> = images.iter().enumerate().map(|(k, im)| (k as f32, im)).collect();
    write_png(&dir.join("stages.png"), &contact_sheet(&cells, 384))?;
    Ok(())
}

fn write_json(path: &Path, value: &serde_json::Value) -> Result<(), AgeError> {
    let bytes = serde_json::to_vec_pretty(value).map_err(|e| AgeError::Invalid(e.to_string()))?;
    write_atomically(path, |w| std::io::Write::write_all(w, &bytes))
        .map_err(|e| AgeError::Output { path: path.to_path_buf(), message: e.to_string() })
}
