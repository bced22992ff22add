//! import-ict against the development copy of ICT-FaceKit in ../shared/data (never in
//! the repository). Tests print a message and pass when the folder is absent.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use faceage_builder::ict::{import_ict, run, ImportIctArgs, ImportIctOptions, ICT_LANDMARKS, ICT_VERTEX_COUNT};
use faceage_builder::pca::{project, reconstruct};
use faceage_builder::BuildError;
use faceage_formats::container::{load_model, FormatError};
use faceage_formats::model::{LinearModel, Model};
use faceage_formats::scan::load_mesh;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64;

fn data_dir() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/ict-facekit");
    if dir.join("FaceXModel").is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: ICT-FaceKit not found at {} (development data, see ../shared/data/README.md)",
            dir.display()
        );
        None
    }
}

fn facex(dir: &Path) -> PathBuf {
    dir.join("FaceXModel")
}

/// The full import, once per test binary.
fn model() -> Option<&'static Model> {
    static MODEL: OnceLock<Model> = OnceLock::new();
    let dir = data_dir()?;
    Some(MODEL.get_or_init(|| {
        let start = std::time::Instant::now();
        let m = import_ict(&dir, &ImportIctOptions::default()).expect("import ICT-FaceKit");
        eprintln!("import_ict: {:.2} s", start.elapsed().as_secs_f64());
        m
    }))
}

fn positions(m: &Model) -> Vec<[f32; 3]> {
    m.shape.mean.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn region<'a>(m: &'a Model, name: &str) -> &'a [u32] {
    &m.mesh.regions.iter().find(|r| r.name == name).unwrap_or_else(|| panic!("region {name}")).vertices
}

#[test]
fn mesh_topology_landmarks_and_uvs() {
    let (Some(m), Some(dir)) = (model(), data_dir()) else { return };
    assert_eq!(m.mesh.vertex_count as usize, ICT_VERTEX_COUNT);
    assert_eq!(m.shape.dim as usize, 3 * ICT_VERTEX_COUNT);
    // Independent count of the faces in the file: each n-gon gives n − 2 triangles.
    let text = std::fs::read_to_string(facex(&dir).join("generic_neutral_mesh.obj")).unwrap();
    let faces: Vec<usize> =
        text.lines().filter(|l| l.starts_with("f ")).map(|l| l.split_whitespace().count() - 1).collect();
    assert_eq!(faces.len(), 26_384, "README: 26,384 faces");
    assert_eq!(m.mesh.triangles.len(), faces.iter().map(|n| n - 2).sum::<usize>());
    assert!(m.mesh.triangles.iter().flatten().all(|&v| (v as usize) < ICT_VERTEX_COUNT));
    // Landmarks: 68, in range, and the same as FaceKit's own list.
    assert_eq!(m.mesh.landmarks.len(), 68);
    assert!(m.mesh.landmarks.iter().all(|&v| (v as usize) < ICT_VERTEX_COUNT));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(facex(&dir).join("vertex_indices.json")).unwrap()).unwrap();
    let theirs: Vec<u32> =
        json["idx_to_landmark_verts"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as u32).collect();
    assert_eq!(theirs, ICT_LANDMARKS);
    // UVs in [0, 1]², one UV triple per triangle, all indices valid.
    assert_eq!(m.mesh.uv_triangles.len(), m.mesh.triangles.len());
    assert!(m.mesh.uvs.iter().flatten().all(|&c| (0.0..=1.0).contains(&c)));
    assert!(m.mesh.uv_triangles.iter().flatten().all(|&i| (i as usize) < m.mesh.uvs.len()));
    // The packed layout does not overlap: the summed UV area of all triangles is at most 1.
    let area: f32 = m
        .mesh
        .uv_triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| m.mesh.uvs[i as usize]);
            0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])).abs()
        })
        .sum();
    assert!(area <= 1.0 && area > 0.3, "UV area {area}");
    eprintln!("{} triangles, {} uvs, uv area {area:.3}", m.mesh.triangles.len(), m.mesh.uvs.len());
}

#[test]
fn orientation_and_regions_follow_the_model_conventions() {
    let Some(m) = model() else { return };
    let p = positions(m);
    let lm = |i: usize| p[m.mesh.landmarks[i] as usize];
    // x to the subject's left: iBUG 36 is the subject's right outer eye corner.
    assert!(lm(36)[0] < 0.0 && lm(45)[0] > 0.0, "eye corners {:?} {:?}", lm(36), lm(45));
    // y up, z towards the viewer: brows above the chin, nose tip in front of the eyes.
    assert!(lm(19)[1] > lm(8)[1]);
    assert!(lm(30)[2] > lm(36)[2] + 1.0);
    // Triangles counter-clockwise from outside: face triangles around the nose tip face +z.
    let tip = m.mesh.landmarks[30];
    let mut n = [0.0f32; 3];
    for t in m.mesh.triangles.iter().filter(|t| t.contains(&tip)) {
        let [a, b, c] = t.map(|i| p[i as usize]);
        let f = cross(sub(b, a), sub(c, a));
        n = [n[0] + f[0], n[1] + f[1], n[2] + f[2]];
    }
    assert!(n[2] > 0.0, "nose-tip normal {n:?}");
    // Regions: skin = face + head/neck; brows above the eyes, lips around the mouth.
    assert_eq!(region(m, "skin").len(), 11_248);
    assert_eq!(region(m, "eyes"), (21_451..=24_590).collect::<Vec<u32>>());
    let brows = region(m, "brows");
    let lips = region(m, "lips");
    eprintln!("brows {} vertices, lips {}", brows.len(), lips.len());
    assert!(brows.len() > 50 && lips.len() > 50);
    let eye_y = (lm(37)[1] + lm(44)[1]) * 0.5;
    assert!(brows.iter().all(|&v| p[v as usize][1] > eye_y));
    let (nose_y, chin_y) = (lm(33)[1], lm(8)[1]);
    assert!(lips.iter().all(|&v| p[v as usize][1] < nose_y && p[v as usize][1] > chin_y));
    assert!(lips.contains(&m.mesh.landmarks[62]) || lips.contains(&m.mesh.landmarks[51]));
}

fn orthonormality(l: &LinearModel) -> f64 {
    let dim = l.dim as usize;
    let k = l.std_dev.len();
    let mut worst: f64 = 0.0;
    for i in 0..k {
        for j in i..k {
            let d: f64 = l.components[i * dim..(i + 1) * dim]
                .iter()
                .zip(&l.components[j * dim..(j + 1) * dim])
                .map(|(&a, &b)| a as f64 * b as f64)
                .sum();
            worst = worst.max((d - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    worst
}

#[test]
fn components_are_orthonormal_with_singular_value_std_devs() {
    let Some(m) = model() else { return };
    assert_eq!(m.shape.std_dev.len(), 30);
    let e = m.expression.as_ref().expect("expression model");
    assert_eq!(e.std_dev.len(), 12);
    assert!(e.mean.iter().all(|&x| x == 0.0));
    for l in [&m.shape, e] {
        let err = orthonormality(l);
        assert!(err < 1e-4, "max |U Uᵀ − I| = {err}");
        assert!(l.std_dev.windows(2).all(|w| w[0] >= w[1]) && l.std_dev.iter().all(|&s| s > 0.0));
    }
    eprintln!("shape σ: {:?}", &m.shape.std_dev[..5]);
}

fn load_ict(path: &Path) -> Vec<f32> {
    load_mesh(path, ICT_VERTEX_COUNT).unwrap().into_iter().flatten().collect()
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

#[test]
fn the_model_spans_exactly_the_identity_and_expression_modes() {
    let (Some(m), Some(dir)) = (model(), data_dir()) else { return };
    let folder = facex(&dir);
    let neutral = load_ict(&folder.join("generic_neutral_mesh.obj"));
    assert_eq!(m.shape.mean, neutral);
    // Every identity mesh projects and reconstructs within 1e-3 cm.
    let mut modes = Vec::new();
    for k in 0..30 {
        let mesh = load_ict(&folder.join(format!("identity{k:03}.obj")));
        let back = reconstruct(&m.shape, &project(&m.shape, &mesh));
        let err = max_abs_diff(&back, &mesh);
        assert!(err < 1e-3, "identity {k}: reconstruction error {err} cm");
        modes.push(mesh.iter().zip(&neutral).map(|(x, n)| (x - n) as f64).collect::<Vec<f64>>());
    }
    // A random identity neutral + Σ a_k m_k, a ~ N(0, I), is an instance with coefficients
    // c = Vᵀ a: same length as a (σ are the singular values), and it reconstructs exactly.
    let mut rng = Pcg64::seed_from_u64(7);
    for _ in 0..3 {
        let a: Vec<f64> = (0..30).map(|_| StandardNormal.sample(&mut rng)).collect();
        let x: Vec<f32> = (0..neutral.len())
            .map(|d| (neutral[d] as f64 + a.iter().zip(&modes).map(|(ak, mk)| ak * mk[d]).sum::<f64>()) as f32)
            .collect();
        let c = project(&m.shape, &x);
        let (na, nc) = (a.iter().map(|v| v * v).sum::<f64>().sqrt(), c.iter().map(|v| v * v).sum::<f64>().sqrt());
        assert!((na - nc).abs() < 1e-3 * na, "|a| = {na}, |c| = {nc}");
        let err = max_abs_diff(&reconstruct(&m.shape, &c), &x);
        assert!(err < 1e-3, "random identity: reconstruction error {err} cm");
    }
    // Total variance: Σ σ_i² = Σ_k |m_k|².
    let trace: f64 = modes.iter().flatten().map(|v| v * v).sum();
    let sum_sq: f64 = m.shape.std_dev.iter().map(|&s| (s as f64).powi(2)).sum();
    assert!((trace - sum_sq).abs() < 1e-4 * trace, "{trace} vs {sum_sq}");
    // Expressions: mesh − neutral lies in the expression span.
    let e = m.expression.as_ref().unwrap();
    let smile: Vec<f32> = load_ict(&folder.join("mouthSmile_L.obj")).iter().zip(&neutral).map(|(x, n)| x - n).collect();
    let err = max_abs_diff(&reconstruct(e, &project(e, &smile)), &smile);
    assert!(err < 1e-3, "mouthSmile_L: reconstruction error {err} cm");
}

#[test]
fn run_writes_a_model_file_that_loads_back() {
    let (Some(m), Some(dir)) = (model(), data_dir()) else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("ict.model");
    let args = ImportIctArgs { dir, out: out.clone(), identities: 30, no_expressions: false };
    let start = std::time::Instant::now();
    run(&args).unwrap();
    eprintln!("run (import + save): {:.2} s", start.elapsed().as_secs_f64());
    let back = load_model(&out).unwrap();
    assert_eq!(&back, m);
    assert_eq!(back.meta.units, "cm");
}

/// A temp copy of the folder layout: neutral + `identities` identity meshes, as symlinks.
fn temp_folder(dir: &Path, identities: usize) -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("FaceXModel");
    std::fs::create_dir(&out).unwrap();
    let mut names = vec!["generic_neutral_mesh.obj".to_string()];
    names.extend((0..identities).map(|k| format!("identity{k:03}.obj")));
    for name in names {
        std::os::unix::fs::symlink(facex(dir).join(&name), out.join(&name)).unwrap();
    }
    tmp
}

fn scan_problem(err: BuildError) -> (PathBuf, String) {
    match err {
        BuildError::Format(FormatError::Scan { path, problem }) => (path, problem),
        other => panic!("expected a scan error, got {other}"),
    }
}

fn import_two(folder: &Path) -> Result<Model, BuildError> {
    import_ict(folder, &ImportIctOptions { identities: 2, expressions: false })
}

#[test]
fn broken_obj_files_give_line_numbered_errors() {
    let Some(dir) = data_dir() else { return };
    let text = std::fs::read_to_string(facex(&dir).join("identity001.obj")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let v_lines: Vec<usize> = (0..lines.len()).filter(|&i| lines[i].starts_with("v ")).collect();

    // Truncated in the middle of a vertex line.
    let tmp = temp_folder(&dir, 1);
    let cut = v_lines[1000];
    let mut truncated = lines[..cut].join("\n");
    truncated.push('\n');
    truncated.push_str(&lines[cut][..lines[cut].rfind(' ').unwrap()]);
    let broken = tmp.path().join("FaceXModel/identity001.obj");
    std::fs::write(&broken, truncated).unwrap();
    let (path, problem) = scan_problem(import_two(tmp.path()).unwrap_err());
    assert_eq!(path, broken);
    assert!(problem.contains(&format!("line {}:", cut + 1)) && problem.contains("needs 3 numbers"), "{problem}");

    // A garbled coordinate.
    let row = v_lines[20_000];
    let mut garbled: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    garbled[row] = "v 1.5 2.x5 0.25".into();
    std::fs::write(&broken, garbled.join("\n")).unwrap();
    let (path, problem) = scan_problem(import_two(tmp.path()).unwrap_err());
    assert_eq!(path, broken);
    assert!(problem.contains(&format!("line {}:", row + 1)) && problem.contains("2.x5"), "{problem}");

    // A face that points past the vertices.
    let face = lines.iter().position(|l| l.starts_with("f ")).unwrap();
    garbled = lines.iter().map(|l| l.to_string()).collect();
    garbled[face] = "f 1/1 2/2 99999/3".into();
    std::fs::write(&broken, garbled.join("\n")).unwrap();
    let (_, problem) = scan_problem(import_two(tmp.path()).unwrap_err());
    assert!(problem.contains(&format!("line {}:", face + 1)) && problem.contains("99999"), "{problem}");
}

#[test]
fn wrong_vertex_count_and_missing_identities_are_named() {
    let Some(dir) = data_dir() else { return };
    let tmp = temp_folder(&dir, 1);
    let extra = tmp.path().join("FaceXModel/identity001.obj");
    let mut text = std::fs::read_to_string(facex(&dir).join("identity001.obj")).unwrap();
    text.push_str("v 0 0 0\n");
    std::fs::write(&extra, text).unwrap();
    let (path, problem) = scan_problem(import_two(tmp.path()).unwrap_err());
    assert_eq!(path, extra);
    assert!(problem.contains("26720 vertices") && problem.contains("26719"), "{problem}");

    // Three identities asked for, two present.
    let tmp = temp_folder(&dir, 2);
    let err = import_ict(tmp.path(), &ImportIctOptions { identities: 3, expressions: false }).unwrap_err();
    let (path, problem) = scan_problem(err);
    assert!(path.ends_with("identity002.obj"), "{}", path.display());
    assert!(problem.contains("asked for 3") && problem.contains("for 2"), "{problem}");

    // An unreadable folder.
    let nowhere = tmp.path().join("does-not-exist");
    match import_two(&nowhere).unwrap_err() {
        BuildError::Io { path, .. } => assert_eq!(path, nowhere),
        other => panic!("expected an I/O error, got {other}"),
    }
}

/// Throwaway visual check: `cargo test -p faceage-builder --test ict_import -- --ignored`
/// writes /tmp/ict.png, a frontal Lambertian render of the ICT mean head.
#[test]
#[ignore]
fn render_the_mean_head() {
    use faceage::render::{rasterize, vertex_normals, Camera, ShLight};
    use faceage_formats::image::LinearImage;
    let Some(m) = model() else { return };
    let p = positions(m);
    let size = 512u32;
    let distance = 100.0;
    let mut camera = Camera::frontal(distance, 0.6 * size as f32 * distance / 30.0, size, size);
    // Centre on the landmarks' bounding box.
    let lm: Vec<[f32; 3]> = m.mesh.landmarks.iter().map(|&v| p[v as usize]).collect();
    let cy = lm.iter().map(|q| q[1]).sum::<f32>() / lm.len() as f32;
    camera.translation = nalgebra::Vector3::new(0.0, cy, distance);
    // Skin and eyes only (the mouth interior, eye occlusion meshes and lashes would cover them).
    let shown: std::collections::HashSet<u32> = region(m, "skin").iter().chain(region(m, "eyes")).copied().collect();
    let triangles: Vec<[u32; 3]> =
        m.mesh.triangles.iter().filter(|t| t.iter().all(|v| shown.contains(v))).copied().collect();
    let screen = camera.project_all(&p);
    let raster = rasterize(&screen, &triangles, size, size, true);
    let normals = vertex_normals(&p, &triangles);
    // Tint brows blue and lips red to check the landmark-based regions.
    let mut tint = vec![[0.6f32, 0.45, 0.38]; p.len()];
    region(m, "brows").iter().for_each(|&v| tint[v as usize] = [0.2, 0.3, 0.8]);
    region(m, "lips").iter().for_each(|&v| tint[v as usize] = [0.8, 0.15, 0.15]);
    let light = ShLight::directional([0.45, 0.5, 0.75], [2.0, 1.9, 1.8]).add(&ShLight::ambient([0.3, 0.3, 0.32]));
    let mut image = LinearImage::filled(size, size, [0.05, 0.05, 0.08]);
    for i in 0..image.pixels.len() {
        if let Some(n) = raster.interpolate(i, &triangles, &normals) {
            let l = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt().max(1e-12);
            let s = light.shade([n[0] / l, n[1] / l, n[2] / l]);
            let c = raster.interpolate(i, &triangles, &tint).unwrap_or([0.5; 3]);
            image.pixels[i] = [c[0] * s[0], c[1] * s[1], c[2] * s[2]];
        }
    }
    for q in &lm {
        let s = camera.project(*q);
        let (x, y) = (s[0] as i32, s[1] as i32);
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            let (px, py) = (x + dx, y + dy);
            if px >= 0 && py >= 0 && (px as u32) < size && (py as u32) < size {
                image.pixels[(py as u32 * size + px as u32) as usize] = [0.0, 1.0, 0.0];
            }
        }
    }
    faceage::write_png(Path::new("/tmp/ict.png"), &image).unwrap();
}

/// The beard zone of `facial_hair` lies on the ICT layout where a face has one: below the
/// cheeks and between them, clear of both.
#[test]
fn facial_hair_zones_sit_on_the_ict_layout() {
    let Some(m) = model() else { return };
    let size = 256;
    let zones = faceage_builder::facial_hair::zones(m, size).expect("ICT has 68 landmarks with UVs");
    let centre = |mask: &[bool], keep: &dyn Fn(usize) -> bool| {
        let texels: Vec<usize> = (0..mask.len()).filter(|&i| mask[i] && keep(i)).collect();
        let n = texels.len() as f32;
        let c = texels.iter().fold([0.0, 0.0], |c, &i| [c[0] + (i % 256) as f32 / n, c[1] + (i / 256) as f32 / n]);
        (texels.len(), c)
    };
    let (beard_texels, beard) = centre(&zones.beard, &|_| true);
    let (left_texels, left) = centre(&zones.cheeks, &|i| ((i % 256) as f32) < beard[0]);
    let (right_texels, right) = centre(&zones.cheeks, &|i| ((i % 256) as f32) >= beard[0]);
    assert!(
        beard_texels > 500 && left_texels > 200 && right_texels > 200,
        "{beard_texels} {left_texels} {right_texels}"
    );
    assert!(zones.beard.iter().zip(&zones.cheeks).all(|(b, c)| !(*b && *c)), "the zones overlap");
    assert!(beard[1] > left[1] + 10.0 && beard[1] > right[1] + 10.0, "beard {beard:?} cheeks {left:?} {right:?}");
    assert!(left[0] < beard[0] - 20.0 && right[0] > beard[0] + 20.0, "beard {beard:?} cheeks {left:?} {right:?}");
    assert!(zones.beard_soft.iter().zip(&zones.beard).all(|(s, b)| !*b || *s == 1.0));
}
