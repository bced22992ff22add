//! `faceage-build`: the model builder's command line.

use clap::{Parser, Subcommand};
use faceage_builder::{build, commands, figures, fit_eval, ict, phantom, photos};
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "faceage-build", version, about = "Build faceage models from registered face scans")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Generate the phantom population: a scan folder with known ground-truth ageing.
    Phantom(phantom::PhantomArgs),
    /// Build a model (shape/texture PCA, age directions) from a scan folder.
    Build(build::BuildArgs),
    /// Import an ICT-FaceKit folder as a shape model (neutral, identity and expression modes).
    ImportIct(ict::ImportIctArgs),
    /// Bake self-shadowing (MoMo-PRT) into a model.
    Prt(commands::PrtArgs),
    /// Specificity and generalisation of a model's pigment-spot model on held-out scans.
    EvalSpots(commands::EvalSpotsArgs),
    /// MoMo-PRT and local shading against full PRT on random faces (Fig 4.3, Table 4.1).
    EvalPrt(commands::EvalPrtArgs),
    /// Texture PCA and age directions from age-labelled photos fitted with a base shape model.
    Photos(photos::PhotosArgs),
    /// PNG figures of a model's detail section: wrinkle μ(α), c(α), l(α) and the first
    /// spot-density component at −2σ…+2σ (Figs 6.3, 6.5, 7.2).
    Figures(figures::FiguresArgs),
    /// Landmark + photometric fitting, local vs MoMo-PRT, on ray-traced synthetic renders (Table 4.2).
    FitEval(fit_eval::FitEvalArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Phantom(args) => phantom::run(args),
        Command::Build(args) => build::run(args),
        Command::ImportIct(args) => ict::run(args),
        Command::Prt(args) => commands::run_prt(args),
        Command::EvalSpots(args) => commands::run_eval_spots(args),
        Command::EvalPrt(args) => commands::run_eval_prt(args),
        Command::Figures(args) => figures::run(args),
        Command::FitEval(args) => fit_eval::run(args),
        Command::Photos(args) => photos::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("faceage-build: error: {err}");
            ExitCode::FAILURE
        }
    }
}
