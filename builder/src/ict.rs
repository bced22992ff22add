//! `faceage-build import-ict`: an ICT-FaceKit folder (ICT Face Model Light) → a faceage
//! shape model on real face geometry.
//!
//! - Mesh: the neutral mesh, quads and n-gons fan-split into triangles; the 68 iBUG
//!   landmark vertices and the vertex ranges of the ICT layout as regions.
//! - Shape: mean = neutral; the identity modes m_k = identity_k − neutral are sampled
//!   with standard-normal weights, so the shape covariance is Σ m_k m_kᵀ. Its thin SVD
//!   M = V Σ Uᵀ gives orthonormal components U with std devs σ (no centring, no n − 1).
//! - Expression: the same on expression_j − neutral, mean zero.
//!
//! UVs: ICT spreads its materials over UDIM tiles u ∈ [0, 7) and the eyeballs overlap the
//! face inside tile 0. The model wants one non-overlapping layout in [0, 1]², so every
//! (material, tile) group is packed into its own square slot: the largest group (the face)
//! gets the top-left 0.75 × 0.75, the next four a 0.25 cell each, the rest 0.125 cells.
//!
//! OBJ files are read by a small reader of `v`, `vt`, `f` and `usemtl` (tobj renumbers
//! vertices in order of first use, which would break the correspondence with the
//! identity meshes).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use faceage_formats::container::{save_model, FormatError};
use faceage_formats::model::{LinearModel, Model, ModelMeta, ReferenceMesh, Region};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::DMatrix;
use nalgebra_lapack::SymmetricEigen;
use rayon::prelude::*;

use crate::BuildError;
use faceage::polygon::inside_polygon;

/// The neutral mesh inside `FaceXModel/`.
pub const NEUTRAL_OBJ: &str = "generic_neutral_mesh.obj";
/// Vertex count of the ICT-FaceKit topology (the ranges and landmarks below refer to it).
pub const ICT_VERTEX_COUNT: usize = 26_719;
/// iBUG / Multi-PIE 68 landmarks as ICT vertex indices, in iBUG order.
pub const ICT_LANDMARKS: [u32; 68] = [
    1225, 1888, 1052, 367, 1719, 1722, 2199, 1447, 966, 3661, 4390, 3927, 3924, 2608, 3272, 4088, 3443, 268, 493, 1914,
    2044, 1401, 3615, 4240, 4114, 2734, 2509, 978, 4527, 4942, 4857, 1140, 2075, 1147, 4269, 3360, 1507, 1542, 1537,
    1528, 1518, 1511, 3742, 3751, 3756, 3721, 3725, 3732, 5708, 5695, 2081, 0, 4275, 6200, 6213, 6346, 6461, 5518,
    5957, 5841, 5702, 5711, 5533, 6216, 6207, 6470, 5517, 5966,
];
/// Named vertex ranges of the ICT layout, 0-based and inclusive.
pub const ICT_RANGES: [(&str, u32, u32); 10] = [
    ("skin", 0, 11247),
    ("face", 0, 9408),
    ("narrow_face", 0, 6705),
    ("head_neck", 9409, 11247),
    ("mouth_socket", 11248, 13293),
    ("eye_sockets", 13294, 14061),
    ("gums_tongue", 14062, 17038),
    ("teeth", 17039, 21450),
    ("eyes", 21451, 24590),
    ("eye_extras", 24591, 26718),
];
/// ICT's alpha-blended eye overlays (lacrimal fluid, eye blend, eye occlusion: the
/// vertices from the end of the eyeballs to the start of the eyelashes). They are drawn
/// over the eyeballs and lid margins but are not surfaces: the PRT bake lets light through
/// them (region [`crate::prt::momo::TRANSPARENT_REGION`]).
pub const ICT_TRANSPARENT: (u32, u32) = (24591, 25350);
/// Face vertices this close (cm) to the brow landmark polylines form "brows".
const BROW_RADIUS_CM: f32 = 0.6;
/// Face vertices inside the outer lip contour (seen from the front) and no deeper than
/// this (cm) behind the lip landmarks form "lips".
const LIP_DEPTH_CM: f32 = 1.0;
/// Components with σ below this fraction of the largest are numerically absent.
const RANK_TOLERANCE: f64 = 1e-6;

/// `faceage-build import-ict DIR --out MODEL`.
#[derive(Debug, Clone, clap::Args)]
pub struct ImportIctArgs {
    /// The ICT-FaceKit folder (the one holding FaceXModel/, or FaceXModel/ itself).
    pub dir: PathBuf,
    /// Model file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Number of identity modes to import (identity000.obj, identity001.obj, …).
    #[arg(long, default_value_t = 30)]
    pub identities: usize,
    /// Do not import the expression meshes.
    #[arg(long)]
    pub no_expressions: bool,
}

/// What to import.
#[derive(Clone, Debug, PartialEq)]
pub struct ImportIctOptions {
    pub identities: usize,
    pub expressions: bool,
}

impl Default for ImportIctOptions {
    fn default() -> Self {
        Self { identities: 30, expressions: true }
    }
}

/// Imports and writes the model; prints a one-line summary.
pub fn run(args: &ImportIctArgs) -> Result<(), BuildError> {
    let options = ImportIctOptions { identities: args.identities, expressions: !args.no_expressions };
    let start = std::time::Instant::now();
    let model = import_with_progress(&args.dir, &options, true)?;
    save_model(&model, &args.out)?;
    println!(
        "{}: {} vertices, {} triangles, {} shape and {} expression components ({:.1} s)",
        args.out.display(),
        model.mesh.vertex_count,
        model.mesh.triangles.len(),
        model.shape.std_dev.len(),
        model.expression.as_ref().map_or(0, |e| e.std_dev.len()),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Reads an ICT-FaceKit folder into a model (shape, optional expression; no texture,
/// age, PRT or details).
pub fn import_ict(dir: &Path, options: &ImportIctOptions) -> Result<Model, BuildError> {
    import_with_progress(dir, options, false)
}

fn import_with_progress(dir: &Path, options: &ImportIctOptions, show: bool) -> Result<Model, BuildError> {
    let folder = model_folder(dir)?;
    let identity_paths = identity_files(&folder, options.identities)?;
    let expression_paths = if options.expressions { expression_files(&folder)? } else { Vec::new() };

    let bar = progress(show, 1 + identity_paths.len() + expression_paths.len());
    let neutral_path = folder.join(NEUTRAL_OBJ);
    let neutral = parse_obj(&read_text(&neutral_path)?, &neutral_path, true)?;
    bar.inc(1);
    if neutral.positions.len() != ICT_VERTEX_COUNT {
        return Err(scan_err(
            &neutral_path,
            format!(
                "has {} vertices; the ICT-FaceKit topology (vertex ranges, landmarks) has {ICT_VERTEX_COUNT}",
                neutral.positions.len()
            ),
        ));
    }
    let mean: Vec<f32> = neutral.positions.iter().flatten().copied().collect();

    // Both lists in one parallel pass: the files dominate the import time.
    let all: Vec<&PathBuf> = identity_paths.iter().chain(&expression_paths).collect();
    let mut modes: Vec<Vec<f64>> = all
        .par_iter()
        .map(|path| {
            let mode = read_mode(path, &neutral, &mean);
            bar.inc(1);
            mode
        })
        .collect::<Result<_, _>>()?;
    bar.finish_and_clear();
    let expression_modes = modes.split_off(identity_paths.len());

    let shape = span_model(mean.clone(), &modes, "ICT identity modes")?;
    let expression = if expression_modes.is_empty() {
        None
    } else {
        Some(span_model(vec![0.0; mean.len()], &expression_modes, "ICT expression modes")?)
    };

    let (uvs, uv_triangles) = pack_uvs(&neutral, &neutral_path)?;
    let regions = regions(&neutral.positions);
    let names: Vec<String> =
        expression_paths.iter().filter_map(|p| p.file_stem().map(|s| s.to_string_lossy().into_owned())).collect();
    Ok(Model {
        meta: ModelMeta {
            producer: "faceage-build import-ict".into(),
            source: format!(
                "ICT-FaceKit {}: neutral mesh, {} identity modes, {} expressions [{}]",
                folder.display(),
                identity_paths.len(),
                names.len(),
                names.join(", ")
            ),
            units: "cm".into(),
            scan_count: identity_paths.len() as u32,
            seed: None,
        },
        mesh: ReferenceMesh {
            vertex_count: ICT_VERTEX_COUNT as u32,
            triangles: neutral.triangles,
            uvs,
            uv_triangles,
            landmarks: ICT_LANDMARKS.to_vec(),
            regions,
        },
        shape,
        expression,
        texture: None,
        age: None,
        prt: None,
        details: None,
        detail_contrast: None,
    })
}

fn progress(show: bool, len: usize) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len as u64);
    if let Ok(style) = ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} {elapsed}") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_message("reading OBJ files");
    bar
}

fn scan_err(path: &Path, problem: impl Into<String>) -> BuildError {
    BuildError::Format(FormatError::Scan { path: path.to_path_buf(), problem: problem.into() })
}

/// `dir/FaceXModel` if present, else `dir` itself; it must hold the neutral mesh.
fn model_folder(dir: &Path) -> Result<PathBuf, BuildError> {
    let nested = dir.join("FaceXModel");
    let folder = if nested.is_dir() { nested } else { dir.to_path_buf() };
    std::fs::read_dir(&folder).map_err(|e| BuildError::io(&folder, e))?;
    if !folder.join(NEUTRAL_OBJ).is_file() {
        return Err(scan_err(
            &folder.join(NEUTRAL_OBJ),
            "missing: not an ICT-FaceKit folder (expected FaceXModel/generic_neutral_mesh.obj)",
        ));
    }
    Ok(folder)
}

fn identity_path(folder: &Path, k: usize) -> PathBuf {
    folder.join(format!("identity{k:03}.obj"))
}

fn identity_files(folder: &Path, count: usize) -> Result<Vec<PathBuf>, BuildError> {
    if count == 0 {
        return Err(BuildError::Invalid("import-ict: at least one identity mode is needed".into()));
    }
    let paths: Vec<PathBuf> = (0..count).map(|k| identity_path(folder, k)).collect();
    if let Some(missing) = paths.iter().position(|p| !p.is_file()) {
        let available = (0..).take_while(|&k| identity_path(folder, k).is_file()).count();
        return Err(scan_err(
            &paths[missing],
            format!("missing: asked for {count} identities, the folder has identity000.obj … for {available}"),
        ));
    }
    Ok(paths)
}

/// Every other `*.obj` of the folder is an expression mesh, sorted by name.
fn expression_files(folder: &Path) -> Result<Vec<PathBuf>, BuildError> {
    let entries = std::fs::read_dir(folder).map_err(|e| BuildError::io(folder, e))?;
    let mut paths = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| BuildError::io(folder, e))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let is_identity = name
            .strip_prefix("identity")
            .and_then(|r| r.strip_suffix(".obj"))
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()));
        if name.ends_with(".obj") && name != NEUTRAL_OBJ && !is_identity && path.is_file() {
            paths.push(path);
        }
    }
    paths.sort();
    Ok(paths)
}

fn read_text(path: &Path) -> Result<String, BuildError> {
    let bytes = std::fs::read(path).map_err(|e| BuildError::io(path, e))?;
    String::from_utf8(bytes).map_err(|_| scan_err(path, "OBJ file is not UTF-8 text"))
}

/// `mesh − neutral` in f64, after checking vertex count and face topology.
fn read_mode(path: &Path, neutral: &Obj, mean: &[f32]) -> Result<Vec<f64>, BuildError> {
    let obj = parse_obj(&read_text(path)?, path, false)?;
    if obj.positions.len() != neutral.positions.len() {
        return Err(scan_err(
            path,
            format!("has {} vertices, the neutral mesh has {}", obj.positions.len(), neutral.positions.len()),
        ));
    }
    if let Some(t) = (0..obj.triangles.len().max(neutral.triangles.len()))
        .find(|&t| obj.triangles.get(t) != neutral.triangles.get(t))
    {
        let problem = match obj.triangle_lines.get(t) {
            Some(line) => format!("line {line}: face differs from the neutral mesh's (not the ICT topology)"),
            None => format!("has {} triangles, the neutral mesh has {}", obj.triangles.len(), neutral.triangles.len()),
        };
        return Err(scan_err(path, problem));
    }
    Ok(obj.positions.iter().flatten().zip(mean).map(|(&p, &m)| p as f64 - m as f64).collect())
}

/// Positions, UVs (as in the file) and fan-split faces of an OBJ file.
struct Obj {
    positions: Vec<[f32; 3]>,
    texcoords: Vec<[f32; 2]>,
    triangles: Vec<[u32; 3]>,
    /// Empty unless texture indices were read.
    uv_triangles: Vec<[u32; 3]>,
    /// 1-based line of each triangle's face statement.
    triangle_lines: Vec<u32>,
    /// Index into `materials` per triangle (`usemtl`; 0 = none given).
    triangle_material: Vec<u16>,
    materials: Vec<String>,
}

fn numbers<const N: usize>(
    fields: &mut std::str::SplitAsciiWhitespace,
    what: &str,
    line: usize,
    path: &Path,
) -> Result<[f32; N], BuildError> {
    let mut out = [0.0; N];
    for (k, o) in out.iter_mut().enumerate() {
        let f =
            fields.next().ok_or_else(|| scan_err(path, format!("line {line}: {what} needs {N} numbers, found {k}")))?;
        *o =
            f.parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                scan_err(path, format!("line {line}: {what} coordinate \"{f}\" is not a finite number"))
            })?;
    }
    Ok(out)
}

/// A 1-based (or negative, relative) OBJ index resolved against `count` items.
fn obj_index(text: &str, count: usize, what: &str, line: usize, path: &Path) -> Result<u32, BuildError> {
    let i: i64 =
        text.parse().map_err(|_| scan_err(path, format!("line {line}: {what} index \"{text}\" is not valid")))?;
    let resolved = if i > 0 { i - 1 } else { count as i64 + i };
    if i == 0 || resolved < 0 || resolved >= count as i64 {
        return Err(scan_err(
            path,
            format!("line {line}: {what} index {i} is out of range (the file has {count} so far)"),
        ));
    }
    Ok(resolved as u32)
}

/// Parses `v`, `vt`, `f` and `usemtl`; with `uvs` every face corner needs a texture index.
fn parse_obj(text: &str, path: &Path, uvs: bool) -> Result<Obj, BuildError> {
    let mut obj = Obj {
        positions: Vec::with_capacity(ICT_VERTEX_COUNT),
        texcoords: Vec::new(),
        triangles: Vec::with_capacity(2 * ICT_VERTEX_COUNT),
        uv_triangles: Vec::new(),
        triangle_lines: Vec::with_capacity(2 * ICT_VERTEX_COUNT),
        triangle_material: Vec::new(),
        materials: vec![String::new()],
    };
    let mut material = 0u16;
    let mut corners: Vec<(u32, u32)> = Vec::with_capacity(8);
    for (i, text_line) in text.lines().enumerate() {
        let line = i + 1;
        let mut fields = text_line.split_ascii_whitespace();
        match fields.next() {
            Some("v") => {
                let p = numbers::<3>(&mut fields, "vertex", line, path)?;
                obj.positions.push(p);
            }
            Some("vt") if uvs => {
                let t = numbers::<2>(&mut fields, "texture", line, path)?;
                obj.texcoords.push(t);
            }
            Some("usemtl") if uvs => {
                let name = fields.next().unwrap_or("").to_string();
                material = match obj.materials.iter().position(|m| *m == name) {
                    Some(m) => m as u16,
                    None => {
                        obj.materials.push(name);
                        (obj.materials.len() - 1) as u16
                    }
                };
            }
            Some("f") => {
                corners.clear();
                for corner in fields {
                    let mut parts = corner.split('/');
                    let v = obj_index(parts.next().unwrap_or(""), obj.positions.len(), "vertex", line, path)?;
                    let t = match (uvs, parts.next()) {
                        (false, _) => 0,
                        (true, Some(t)) if !t.is_empty() => obj_index(t, obj.texcoords.len(), "texture", line, path)?,
                        (true, _) => {
                            return Err(scan_err(
                                path,
                                format!("line {line}: face corner \"{corner}\" has no texture coordinate index"),
                            ))
                        }
                    };
                    corners.push((v, t));
                }
                if corners.len() < 3 {
                    return Err(scan_err(path, format!("line {line}: face has {} corners, needs 3", corners.len())));
                }
                for k in 1..corners.len() - 1 {
                    let (a, b, c) = (corners[0], corners[k], corners[k + 1]);
                    obj.triangles.push([a.0, b.0, c.0]);
                    obj.triangle_lines.push(line as u32);
                    if uvs {
                        obj.uv_triangles.push([a.1, b.1, c.1]);
                        obj.triangle_material.push(material);
                    }
                }
            }
            _ => {}
        }
    }
    Ok(obj)
}

/// Orthonormal basis of the span of `modes` with the singular values as std devs, so that
/// mean + Σ c_i σ_i U_i with c ~ N(0, I) has the distribution of mean + Σ a_k m_k, a ~ N(0, I).
fn span_model(mean: Vec<f32>, modes: &[Vec<f64>], stage: &'static str) -> Result<LinearModel, BuildError> {
    let k = modes.len();
    let dim = mean.len();
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let pairs: Vec<(usize, usize)> = (0..k).flat_map(|i| (i..k).map(move |j| (i, j))).collect();
    let dots: Vec<f64> = pairs.par_iter().map(|&(i, j)| dot(&modes[i], &modes[j])).collect();
    let mut gram = DMatrix::<f64>::zeros(k, k);
    for (&(i, j), &d) in pairs.iter().zip(&dots) {
        gram[(i, j)] = d;
        gram[(j, i)] = d;
    }
    if !gram.iter().all(|v| v.is_finite()) {
        return Err(BuildError::Numerical { stage, message: "Gram matrix has non-finite entries".into() });
    }
    let eig = SymmetricEigen::try_new(gram)
        .ok_or_else(|| BuildError::Numerical { stage, message: "eigendecomposition did not converge".into() })?;
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let largest = eig.eigenvalues[order[0]].max(0.0).sqrt();
    let kept: Vec<(usize, f64)> = order
        .iter()
        .map(|&i| (i, eig.eigenvalues[i].max(0.0).sqrt()))
        .filter(|&(_, s)| s > RANK_TOLERANCE * largest && s > 0.0)
        .collect();
    if kept.is_empty() {
        return Err(BuildError::Invalid(format!("{stage}: every mode is zero (the meshes equal the neutral mesh)")));
    }
    // U_r = Σ_k V_kr m_k / σ_r.
    let rows: Vec<Vec<f32>> = kept
        .par_iter()
        .map(|&(r, sigma)| {
            let mut u = vec![0.0f64; dim];
            for (m, mode) in modes.iter().enumerate() {
                let w = eig.eigenvectors[(m, r)] / sigma;
                u.iter_mut().zip(mode).for_each(|(o, x)| *o += w * x);
            }
            u.into_iter().map(|x| x as f32).collect()
        })
        .collect();
    Ok(LinearModel {
        dim: dim as u32,
        mean,
        components: rows.concat(),
        std_dev: kept.iter().map(|&(_, s)| s as f32).collect(),
    })
}

/// UVs and per-triangle UV indices.
type UvLayout = (Vec<[f32; 2]>, Vec<[u32; 3]>);

/// Packs every (material, UDIM tile) group into its own square of [0, 1]² (v = 0 at
/// the top). Returns the new UVs and per-triangle UV indices.
fn pack_uvs(obj: &Obj, path: &Path) -> Result<UvLayout, BuildError> {
    let tile_of = |t: &[u32; 3]| {
        let u = t.iter().map(|&i| obj.texcoords[i as usize][0]).sum::<f32>() / 3.0;
        u.floor() as i32
    };
    // Groups by triangle count (descending), ties by first appearance.
    let mut groups: Vec<((u16, i32), usize, usize)> = Vec::new();
    for (t, (uvt, &m)) in obj.uv_triangles.iter().zip(&obj.triangle_material).enumerate() {
        let key = (m, tile_of(uvt));
        match groups.iter_mut().find(|g| g.0 == key) {
            Some(g) => g.1 += 1,
            None => groups.push((key, 1, t)),
        }
    }
    groups.sort_by(|a, b| b.1.cmp(&a.1).then(a.2.cmp(&b.2)));
    let mut slots: Vec<([f32; 2], f32)> = vec![([0.0, 0.0], 0.75)];
    slots.extend((0..4).map(|r| ([0.75, 0.25 * r as f32], 0.25)));
    for cell in 0..3 {
        for q in 0..4 {
            slots.push(([0.25 * cell as f32 + 0.125 * (q % 2) as f32, 0.75 + 0.125 * (q / 2) as f32], 0.125));
        }
    }
    if groups.len() > slots.len() {
        return Err(scan_err(
            path,
            format!("{} (material, UV tile) groups, at most {} can be packed", groups.len(), slots.len()),
        ));
    }
    let slot_of: HashMap<(u16, i32), usize> = groups.iter().enumerate().map(|(s, g)| (g.0, s)).collect();
    let mut uvs = Vec::with_capacity(obj.texcoords.len());
    let mut index: HashMap<(u32, usize), u32> = HashMap::new();
    let mut uv_triangles = Vec::with_capacity(obj.uv_triangles.len());
    for (uvt, &m) in obj.uv_triangles.iter().zip(&obj.triangle_material) {
        let tile = tile_of(uvt);
        let slot = slot_of[&(m, tile)];
        let (origin, size) = slots[slot];
        let mut out = [0u32; 3];
        for (o, &i) in out.iter_mut().zip(uvt) {
            *o = *index.entry((i, slot)).or_insert_with(|| {
                let [u, v] = obj.texcoords[i as usize];
                let local = [(u - tile as f32).clamp(0.0, 1.0), (1.0 - v).clamp(0.0, 1.0)];
                uvs.push([origin[0] + size * local[0], origin[1] + size * local[1]]);
                (uvs.len() - 1) as u32
            });
        }
        uv_triangles.push(out);
    }
    Ok((uvs, uv_triangles))
}

/// The ICT ranges plus "brows" and "lips" approximated around their landmarks, and
/// "ageing" (= "narrow_face"), the part of the head the runtime changes: ICT's "face"
/// also holds the ears and the neck, which a photo's landmarks do not constrain.
fn regions(positions: &[[f32; 3]]) -> Vec<Region> {
    let mut regions: Vec<Region> = ICT_RANGES
        .iter()
        .map(|&(name, first, last)| Region { name: name.into(), vertices: (first..=last).collect() })
        .collect();
    let (_, face_first, face_last) = ICT_RANGES[1];
    let face = face_first..=face_last;
    let lm = |i: usize| positions[ICT_LANDMARKS[i] as usize];
    let brow_segments: Vec<([f32; 3], [f32; 3])> = (17..21).chain(22..26).map(|i| (lm(i), lm(i + 1))).collect();
    let brows = face
        .clone()
        .filter(|&v| brow_segments.iter().any(|&(a, b)| segment_distance(positions[v as usize], a, b) < BROW_RADIUS_CM))
        .collect();
    let lip: Vec<[f32; 3]> = (48..60).map(lm).collect();
    let front = lip.iter().map(|p| p[2]).fold(f32::INFINITY, f32::min) - LIP_DEPTH_CM;
    let lips = face
        .filter(|&v| {
            let p = positions[v as usize];
            p[2] >= front && inside_polygon([p[0], p[1]], &lip)
        })
        .collect();
    regions.push(Region { name: "brows".into(), vertices: brows });
    regions.push(Region { name: "lips".into(), vertices: lips });
    let (_, narrow_first, narrow_last) = ICT_RANGES[2];
    regions.push(Region { name: "ageing".into(), vertices: (narrow_first..=narrow_last).collect() });
    let (first, last) = ICT_TRANSPARENT;
    regions.push(Region { name: crate::prt::momo::TRANSPARENT_REGION.into(), vertices: (first..=last).collect() });
    regions
}

fn segment_distance(p: [f32; 3], a: [f32; 3], b: [f32; 3]) -> f32 {
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    let len2 = ab.iter().map(|x| x * x).sum::<f32>().max(1e-12);
    let t = (ab.iter().zip(&ap).map(|(x, y)| x * y).sum::<f32>() / len2).clamp(0.0, 1.0);
    (0..3).map(|i| (ap[i] - t * ab[i]).powi(2)).sum::<f32>().sqrt()
}
