//! `faceage-build phantom`: writes the phantom scan folder (the built-in default data).
//!
//! Every subject is a sample of a generative model whose ageing is known exactly:
//! shape = reference + identity + (biological age − 50)·(true shape change per year),
//! albedo = skin tone + (biological age − 50)·(true colour change per year) + wrinkles
//! on the known schedule + pigment spots from the known density, texture = albedo ·
//! ambient occlusion (a scan under ambient light). The biological age differs from
//! the recorded age by N(0, 4 years), as real faces do, so that leave-one-out errors
//! are realistic rather than zero. The truth file records all of it.

use std::path::{Path, PathBuf};
use std::time::Instant;

use faceage_formats::container::save_truth;
use faceage_formats::image::LinearImage;
use faceage_formats::scan::{
    open_scan_folder, write_manifest, write_mask_png, write_ply_positions, write_reference, write_texture_png,
    ScanFolder, ScanRecord, Sex,
};
use faceage_formats::truth::PhantomTruth;
use indicatif::{ProgressBar, ProgressStyle};
use rand::Rng;
use rayon::prelude::*;

use super::fields::{purpose, standard_normal, stream};
use super::head::{reference_head, ReferenceHead};
use super::identity::{identity_modes, IdentityModes};
use super::occlusion::ambient_occlusion;
use super::portrait::{render_portrait, PortraitOptions};
use super::shape_ageing::{age_shape_per_year, subject_shape, REFERENCE_AGE};
use super::skin::{age_colour_per_year, paint_albedo, random_skin_tone};
use super::spots::{paint_spots, sample_spots, spot_truth, SpotModelTruth};
use super::texels::{Anatomy, TexelMap};
use super::wrinkles::{paint_wrinkles, wrinkle_schedule};
use crate::BuildError;
use faceage_formats::truth::WrinkleTruth;

/// Youngest and oldest recorded ages.
pub const AGE_MIN: f32 = 18.0;
pub const AGE_MAX: f32 = 85.0;
/// Standard deviation of biological minus recorded age, years.
pub const BIOLOGICAL_AGE_SD: f32 = 4.0;
/// Side of the spot-density grid stored in the truth file.
const SPOT_DENSITY_SIZE: u32 = 64;

/// Options of `faceage-build phantom`.
#[derive(Debug, Clone, clap::Args)]
pub struct PhantomArgs {
    /// Number of subjects in the scan folder.
    #[arg(long, default_value_t = 150)]
    pub count: usize,
    /// Seed of every random step; the same seed writes byte-identical files.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder (a scan folder, plus demo/ with the portrait).
    #[arg(long, default_value = "out/phantom")]
    pub out: PathBuf,
    /// Side of the square UV textures.
    #[arg(long, default_value_t = 1024)]
    pub texture_size: u32,
    /// Number of identity deformation modes.
    #[arg(long, default_value_t = 20)]
    pub identity_modes: usize,
    /// Ambient-occlusion rays per vertex.
    #[arg(long, default_value_t = 64)]
    pub ao_rays: usize,
    /// Side of the square demo portrait (0: no portrait).
    #[arg(long, default_value_t = 1024)]
    pub portrait_size: u32,
}

impl PhantomArgs {
    /// The defaults, for programs and tests.
    pub fn new(out: PathBuf, count: usize, seed: u64) -> Self {
        Self { count, seed, out, texture_size: 1024, identity_modes: 20, ao_rays: 64, portrait_size: 1024 }
    }
}

/// Everything one seed's phantom population is made of, shared by all subjects.
pub struct Generator {
    pub seed: u64,
    pub head: ReferenceHead,
    pub identity: IdentityModes,
    pub age_shape_per_year: Vec<f32>,
    pub map: TexelMap,
    pub anatomy: Anatomy,
    pub age_colour_per_year: Vec<[f32; 3]>,
    pub wrinkles: Vec<WrinkleTruth>,
    pub spots: SpotModelTruth,
    pub ao_rays: usize,
}

/// One sampled subject.
#[derive(Clone, Debug)]
pub struct Subject {
    pub index: u64,
    pub age: f32,
    pub biological_age: f32,
    pub sex: Sex,
    pub identity: Vec<f32>,
    /// Vertex positions in the reference frame (before the scan's pose jitter).
    pub positions: Vec<[f32; 3]>,
}

impl Generator {
    /// Sets up the population of `seed` with textures of `texture_size`².
    pub fn new(seed: u64, texture_size: u32, identity_mode_count: usize, ao_rays: usize) -> Result<Self, BuildError> {
        let head = reference_head();
        let age_shape_per_year = age_shape_per_year(&head);
        let identity = identity_modes(&head, identity_mode_count, seed, &[&age_shape_per_year]);
        let map = TexelMap::new(&head.mesh, &head.positions, texture_size, texture_size)?;
        let anatomy = Anatomy::new(&map, &head.mesh, &head.positions);
        let age_colour_per_year = age_colour_per_year(&map, &anatomy);
        let spots = spot_truth(&map, &anatomy, SPOT_DENSITY_SIZE);
        Ok(Self {
            seed,
            head,
            identity,
            age_shape_per_year,
            map,
            anatomy,
            age_colour_per_year,
            wrinkles: wrinkle_schedule(),
            spots,
            ao_rays,
        })
    }

    /// Subject `index` at its own age (`age = None`) or at a given recorded age with
    /// no biological offset (for held-out subjects whose age a test controls).
    pub fn subject(&self, index: u64, age: Option<f32>) -> Subject {
        let mut rng = stream(self.seed, index, purpose::SUBJECT);
        let drawn_age = rng.random_range(AGE_MIN..=AGE_MAX);
        let offset = BIOLOGICAL_AGE_SD * standard_normal(&mut rng);
        let sex = if rng.random_bool(0.5) { Sex::Female } else { Sex::Male };
        let identity: Vec<f32> = (0..self.identity.modes.len()).map(|_| standard_normal(&mut rng)).collect();
        let (age, biological_age) = match age {
            Some(a) => (a, a),
            None => (drawn_age, drawn_age + offset),
        };
        let positions = subject_shape(&self.head, &self.identity, &identity, &self.age_shape_per_year, biological_age);
        Subject { index, age, biological_age, sex, identity, positions }
    }

    /// The subject's scan texture (albedo · ambient occlusion) and its wrinkle and
    /// spot masks.
    pub fn texture(&self, subject: &Subject) -> Result<(LinearImage, Vec<u8>, Vec<u8>), BuildError> {
        let key = super::fields::key(self.seed, subject.index, purpose::SKIN_DETAIL);
        let mut rng = stream(self.seed, subject.index, purpose::SKIN_DETAIL);
        let tone = random_skin_tone(&mut rng, key);
        let years = subject.biological_age - REFERENCE_AGE;
        let mut albedo = paint_albedo(&self.map, &self.anatomy, &tone, &self.age_colour_per_year, years);
        let wrinkle_seed = super::fields::key(self.seed, subject.index, purpose::WRINKLES);
        let wrinkle_mask =
            paint_wrinkles(&self.map, &self.anatomy, &self.wrinkles, subject.biological_age, wrinkle_seed, &mut albedo);
        let mut spot_rng = stream(self.seed, subject.index, purpose::SPOTS);
        let spots = sample_spots(&self.spots, subject.age, &mut spot_rng);
        let spot_mask = paint_spots(&self.map, &spots, &mut albedo);
        let occlusion = self.occlusion(&subject.positions, subject.index)?;
        for (a, o) in albedo.iter_mut().zip(&occlusion) {
            *a = a.map(|v| v * o);
        }
        self.map.pad(&mut albedo);
        let size = self.map.width;
        Ok((LinearImage { width: size, height: self.map.height, pixels: albedo }, wrinkle_mask, spot_mask))
    }

    /// Per-texel ambient occlusion of a subject's shape.
    pub fn occlusion(&self, positions: &[[f32; 3]], index: u64) -> Result<Vec<f32>, BuildError> {
        let seed = super::fields::key(self.seed, index, purpose::OCCLUSION);
        let per_vertex = ambient_occlusion(positions, &self.head.mesh.triangles, self.ao_rays, seed)?;
        Ok(self.map.interpolate_scalar(&per_vertex))
    }

    /// The ground truth of this population.
    pub fn truth(&self) -> Result<PhantomTruth, BuildError> {
        // Scans carry ambient occlusion, so the true texture change per year is the
        // albedo change seen through the reference head's occlusion.
        let occlusion = self.occlusion(&self.head.positions, u64::MAX)?;
        let mut per_year: Vec<[f32; 3]> =
            self.age_colour_per_year.iter().zip(&occlusion).map(|(c, o)| c.map(|v| v * o)).collect();
        self.map.pad(&mut per_year);
        Ok(PhantomTruth {
            seed: self.seed,
            age_shape_per_year: self.age_shape_per_year.clone(),
            texture_width: self.map.width,
            texture_height: self.map.height,
            age_texture_per_year: per_year.into_iter().flatten().collect(),
            wrinkles: self.wrinkles.clone(),
            spot_count_slope: self.spots.slope,
            spot_count_intercept: self.spots.intercept,
            spot_density_size: self.spots.density_size,
            spot_density: self.spots.density.clone(),
            biological_age_sd: BIOLOGICAL_AGE_SD,
        })
    }
}

/// A small random pose, so that the builder's alignment has something to undo.
fn pose_jitter(positions: &[[f32; 3]], seed: u64, index: u64) -> Vec<[f32; 3]> {
    let mut rng = stream(seed, index, purpose::SHAPE_NOISE);
    let angle = |rng: &mut rand_pcg::Pcg64| (3.0f32 * standard_normal(rng)).to_radians();
    let (a, b, c) = (angle(&mut rng), angle(&mut rng), angle(&mut rng));
    let t = [0.5 * standard_normal(&mut rng), 0.5 * standard_normal(&mut rng), 0.5 * standard_normal(&mut rng)];
    let r = nalgebra::Rotation3::from_euler_angles(a, b, c);
    positions
        .iter()
        .map(|p| {
            let q = r * nalgebra::Vector3::new(p[0], p[1], p[2]);
            [q.x + t[0], q.y + t[1], q.z + t[2]]
        })
        .collect()
}

/// Writes the whole scan folder.
pub fn generate(args: &PhantomArgs) -> Result<(), BuildError> {
    let started = Instant::now();
    if args.count < 1 {
        return Err(BuildError::Invalid("--count must be at least 1".into()));
    }
    if args.texture_size < 16 {
        return Err(BuildError::Invalid(format!("--texture-size {} is too small (at least 16)", args.texture_size)));
    }
    let out = &args.out;
    for dir in ["meshes", "textures", "masks", "truth"] {
        create_dir(&out.join(dir))?;
    }
    eprintln!("phantom: setting up the reference head and the population model (seed {})", args.seed);
    let generator = Generator::new(args.seed, args.texture_size, args.identity_modes, args.ao_rays)?;
    write_reference(out, &generator.head.mesh, &generator.head.positions, "cm")?;

    let bar = ProgressBar::new(args.count as u64);
    if let Ok(style) = ProgressStyle::with_template("phantom: subjects [{bar:40}] {pos}/{len} {elapsed} (eta {eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    let records = (0..args.count as u64)
        .into_par_iter()
        .map(|index| {
            let record = write_subject(&generator, out, index);
            bar.inc(1);
            record
        })
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish_and_clear();
    write_manifest(out, &records)?;
    save_truth(&generator.truth()?, &out.join("truth").join("truth.bin"))?;

    if args.portrait_size > 0 {
        let demo = out.join("demo");
        create_dir(&demo)?;
        let options = PortraitOptions { size: args.portrait_size, ..PortraitOptions::default() };
        render_portrait(&generator, &demo, &options)?;
        eprintln!("phantom: wrote the demo portrait {}", demo.join("portrait.png").display());
    }
    eprintln!(
        "phantom: wrote {} subjects ({}² textures) to {} in {:.1} s",
        args.count,
        args.texture_size,
        out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn write_subject(generator: &Generator, out: &Path, index: u64) -> Result<ScanRecord, BuildError> {
    let subject = generator.subject(index, None);
    let id = format!("s{:04}", index + 1);
    let (texture, wrinkles, spots) = generator.texture(&subject)?;
    let record = ScanRecord {
        id: id.clone(),
        age: (subject.age * 10.0).round() / 10.0,
        sex: Some(subject.sex),
        mesh: PathBuf::from(format!("meshes/{id}.ply")),
        texture: PathBuf::from(format!("textures/{id}.png")),
        wrinkle_mask: Some(PathBuf::from(format!("masks/{id}_wrinkles.png"))),
        spot_mask: Some(PathBuf::from(format!("masks/{id}_spots.png"))),
        subject: None,
    };
    let posed = pose_jitter(&subject.positions, generator.seed, index);
    write_ply_positions(&out.join(&record.mesh), &posed)?;
    write_texture_png(&out.join(&record.texture), &texture)?;
    let (w, h) = (texture.width, texture.height);
    if let Some(p) = &record.wrinkle_mask {
        write_mask_png(&out.join(p), w, h, &wrinkles)?;
    }
    if let Some(p) = &record.spot_mask {
        write_mask_png(&out.join(p), w, h, &spots)?;
    }
    Ok(record)
}

/// Writes a small phantom folder of `train + test` subjects (no portrait) into `dir` and
/// opens it as two scan folders: the first `train` subjects and the held-out rest, the
/// split the detail models are trained and evaluated on.
pub fn train_test_phantom(
    dir: &Path,
    train: usize,
    test: usize,
    seed: u64,
    texture_size: u32,
    ao_rays: usize,
) -> Result<(ScanFolder, ScanFolder), BuildError> {
    let args = PhantomArgs {
        texture_size,
        ao_rays,
        portrait_size: 0,
        ..PhantomArgs::new(dir.to_path_buf(), train + test, seed)
    };
    generate(&args)?;
    let all = open_scan_folder(dir)?;
    let mut train_folder = all.clone();
    train_folder.scans.truncate(train);
    let mut test_folder = all;
    test_folder.scans.drain(..train);
    Ok((train_folder, test_folder))
}

fn create_dir(dir: &Path) -> Result<(), BuildError> {
    std::fs::create_dir_all(dir).map_err(|e| BuildError::io(dir, e))
}

/// `faceage-build phantom`.
pub fn run(args: &PhantomArgs) -> Result<(), BuildError> {
    generate(args)
}
