//! Scan folder: writers → reader round trip, and one test per kind of bad input.
#![cfg(feature = "scans")]

use std::path::{Path, PathBuf};

use faceage_formats::container::FormatError;
use faceage_formats::image::LinearImage;
use faceage_formats::model::{ReferenceMesh, Region};
use faceage_formats::scan::*;

const N: usize = 8; // grid of N × N vertices

fn grid() -> (ReferenceMesh, Vec<[f32; 3]>) {
    let idx = |i: usize, j: usize| (j * N + i) as u32;
    let mut triangles = Vec::new();
    for j in 0..N - 1 {
        for i in 0..N - 1 {
            triangles.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
            triangles.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
        }
    }
    let positions: Vec<[f32; 3]> =
        (0..N * N).map(|k| [(k % N) as f32 * 0.5 - 1.75, (k / N) as f32 * 0.5 - 1.75, 0.1 * (k % 3) as f32]).collect();
    let uvs = (0..N * N).map(|k| [(k % N) as f32 / (N - 1) as f32, (k / N) as f32 / (N - 1) as f32]).collect();
    let mesh = ReferenceMesh {
        vertex_count: (N * N) as u32,
        uv_triangles: triangles.clone(),
        triangles,
        uvs,
        landmarks: (0..68).map(|i| (i * 7 % (N * N)) as u32).collect(),
        regions: vec![
            Region { name: "skin".into(), vertices: (0..(N * N) as u32).collect() },
            Region { name: "eyes".into(), vertices: vec![9, 14] },
            Region { name: "brows".into(), vertices: vec![] },
        ],
    };
    (mesh, positions)
}

fn texture(w: u32, h: u32, seed: u32) -> LinearImage {
    let mut img = LinearImage::filled(w, h, [0.0; 3]);
    for y in 0..h {
        for x in 0..w {
            let v = ((x * 7 + y * 13 + seed * 29) % 97) as f32 / 96.0;
            img.set(x, y, [v, 1.0 - v, (v * v).min(1.0)]);
        }
    }
    img
}

fn rec(id: &str, age: f32, sex: Option<Sex>, tex_ext: &str, masks: bool) -> ScanRecord {
    ScanRecord {
        id: id.into(),
        age,
        sex,
        mesh: PathBuf::from(format!("meshes/{id}.ply")),
        texture: PathBuf::from(format!("textures/{id}.{tex_ext}")),
        wrinkle_mask: masks.then(|| PathBuf::from(format!("masks/{id}_wrinkles.png"))),
        spot_mask: masks.then(|| PathBuf::from(format!("masks/{id}_spots.png"))),
        // Two scans of one person (one subject name needs quoting).
        subject: masks.then(|| "ann, 1951".to_string()),
    }
}

fn scan_positions(base: &[[f32; 3]], s: usize) -> Vec<[f32; 3]> {
    base.iter().enumerate().map(|(k, p)| [p[0] * (1.0 + 0.01 * s as f32), p[1], p[2] + 0.001 * k as f32]).collect()
}

/// Writes a complete 3-scan folder and returns the records.
fn write_folder(root: &Path) -> Vec<ScanRecord> {
    let (mesh, positions) = grid();
    write_reference(root, &mesh, &positions, "cm").unwrap();
    let scans = vec![
        rec("s0001", 34.5, Some(Sex::Female), "png", true),
        rec("s0002", 71.0, Some(Sex::Male), "exr", false),
        rec("s 3, quoted", 0.25, None, "png", true),
    ];
    for (s, r) in scans.iter().enumerate() {
        write_ply_positions(&root.join(&r.mesh), &scan_positions(&positions, s)).unwrap();
        let tex = texture(16, 12, s as u32);
        if r.texture.extension().unwrap() == "exr" {
            write_texture_exr(&root.join(&r.texture), &tex).unwrap();
        } else {
            write_texture_png(&root.join(&r.texture), &tex).unwrap();
        }
        let mask: Vec<u8> = (0..16 * 12).map(|i| u8::from((i + s) % 5 == 0)).collect();
        for m in [&r.wrinkle_mask, &r.spot_mask].into_iter().flatten() {
            write_mask_png(&root.join(m), 16, 12, &mask).unwrap();
        }
    }
    write_manifest(root, &scans).unwrap();
    scans
}

fn scan_error(e: FormatError) -> (PathBuf, String) {
    match e {
        FormatError::Scan { path, problem } => (path, problem),
        other => panic!("expected FormatError::Scan, got {other:?}"),
    }
}

#[test]
fn round_trip_through_writers_and_reader() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let scans = write_folder(root);
    let folder = open_scan_folder(root).unwrap();
    let (mesh, positions) = grid();
    assert_eq!(folder.root, root);
    assert_eq!(folder.reference.mesh, mesh);
    assert_eq!(folder.reference.positions, positions);
    assert_eq!(folder.reference.units, "cm");
    assert_eq!(folder.scans, scans);
    assert!(folder.truth.is_none());

    for (s, r) in folder.scans.iter().enumerate() {
        let loaded = load_mesh(&folder.path_of(&r.mesh), N * N).unwrap();
        assert_eq!(loaded, scan_positions(&positions, s), "mesh of {}", r.id);
        let tex = load_texture(&folder.path_of(&r.texture)).unwrap();
        let want = texture(16, 12, s as u32);
        assert_eq!((tex.width, tex.height), (16, 12));
        let tol = if r.texture.extension().unwrap() == "exr" { 0.0 } else { 1e-4 };
        for (a, b) in tex.pixels.iter().zip(&want.pixels) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() <= tol, "{}: texel {a:?} vs {b:?}", r.id);
            }
        }
        if let Some(m) = &r.wrinkle_mask {
            let mask = load_mask(&folder.path_of(m), 16, 12).unwrap();
            let want: Vec<u8> = (0..16 * 12).map(|i| u8::from((i + s) % 5 == 0)).collect();
            assert_eq!(mask, want);
        }
    }
}

#[test]
fn writers_are_deterministic() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    write_folder(a.path());
    write_folder(b.path());
    for f in [
        "reference.json",
        "reference.obj",
        "scans.csv",
        "meshes/s0001.ply",
        "textures/s0001.png",
        "textures/s0002.exr",
        "masks/s0001_spots.png",
    ] {
        let (x, y) = (std::fs::read(a.path().join(f)).unwrap(), std::fs::read(b.path().join(f)).unwrap());
        assert!(x == y, "{f} differs between two writes of the same data");
    }
}

#[test]
fn truth_is_loaded_when_present() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let truth = faceage_formats::truth::PhantomTruth {
        seed: 42,
        age_shape_per_year: vec![0.5; 3 * N * N],
        texture_width: 2,
        texture_height: 2,
        age_texture_per_year: vec![0.25; 12],
        wrinkles: vec![],
        spot_count_slope: 0.3,
        spot_count_intercept: -2.0,
        spot_density_size: 1,
        spot_density: vec![1.0],
        biological_age_sd: 3.0,
    };
    std::fs::create_dir_all(dir.path().join("truth")).unwrap();
    faceage_formats::container::save_truth(&truth, &dir.path().join("truth/truth.bin")).unwrap();
    assert_eq!(open_scan_folder(dir.path()).unwrap().truth, Some(truth));
}

#[test]
fn reads_foreign_obj_and_ply_layouts() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // Quad + pentagon with negative indices, normals, groups: fan-triangulated, vt flipped.
    let obj = "# hand written\nmtllib x.mtl\no head\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0.5 0\nv 2 2 0\n\
               vt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\nvt 0.5 0.25\nvn 0 0 1\ng g1\ns off\n\
               f 1/1/1 2/2/1 3/3/1 4/4/1\nf -5/-4 5/5 6/3 3/3 -3/-2\n";
    std::fs::write(root.join("reference.obj"), obj).unwrap();
    let lm: Vec<u32> = (0..68).map(|i| i % 6).collect();
    let json = format!(
        "{{\"format\":\"faceage-reference/1\",\"units\":\"mm\",\"landmarks_ibug68\":{lm:?},\
         \"regions\":{{\"skin\":[0,1,2,3],\"lips\":[4],\"eyes\":[5]}}}}"
    );
    std::fs::write(root.join("reference.json"), json).unwrap();
    std::fs::write(root.join("scans.csv"), "id,age,sex,mesh,texture\n").unwrap();
    let folder = open_scan_folder(root).unwrap();
    let m = &folder.reference.mesh;
    assert_eq!(m.vertex_count, 6);
    assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2], [1, 2, 3]]);
    assert_eq!(m.uv_triangles, vec![[0, 1, 2], [0, 2, 3], [1, 4, 2], [1, 2, 2], [1, 2, 3]]);
    assert_eq!(m.uvs[4], [0.5, 0.75]);
    assert_eq!(m.regions.iter().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["skin", "lips", "eyes"]);
    assert_eq!(folder.reference.units, "mm");
    assert!(folder.scans.is_empty());

    let want = [[0.5f32, -1.0, 2.0], [1.5, 2.25, -3.0], [0.0, 0.0, 1.0]];
    // ASCII with extra properties and a face list (ply-rs path).
    let ascii = "ply\nformat ascii 1.0\ncomment x\nelement vertex 3\nproperty double x\nproperty uchar red\n\
                 property double y\nproperty double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
                 0.5 255 -1 2\n1.5 0 2.25 -3\n0 7 0 1\n3 0 1 2\n";
    std::fs::write(root.join("a.ply"), ascii).unwrap();
    assert_eq!(load_mesh(&root.join("a.ply"), 3).unwrap(), want);
    // Big-endian doubles with a colour in between (fast path, general layout).
    let mut be = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\nproperty double x\nproperty uchar red\nproperty double y\nproperty double z\nend_header\n".to_vec();
    for p in want {
        be.extend_from_slice(&(p[0] as f64).to_be_bytes());
        be.push(9);
        be.extend_from_slice(&(p[1] as f64).to_be_bytes());
        be.extend_from_slice(&(p[2] as f64).to_be_bytes());
    }
    std::fs::write(root.join("b.PLY"), &be).unwrap();
    assert_eq!(load_mesh(&root.join("b.PLY"), 3).unwrap(), want);
    // OBJ scan mesh: file order kept even though faces use the vertices in another order.
    std::fs::write(root.join("c.obj"), "v 0.5 -1 2\nv 1.5 2.25 -3\nv 0 0 1\nf 3 2 1\n").unwrap();
    assert_eq!(load_mesh(&root.join("c.obj"), 3).unwrap(), want);
}

// ---------------------------------------------------------------------------
// Error cases: each names the file and the problem.
// ---------------------------------------------------------------------------

fn replace_in(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{from:?} not in {}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

#[test]
fn missing_listed_file() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    std::fs::remove_file(dir.path().join("meshes/s0002.ply")).unwrap();
    let (path, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert_eq!(path, dir.path().join("meshes/s0002.ply"));
    assert!(problem.contains("does not exist"), "{problem}");
    assert!(problem.contains("scans.csv line 3") && problem.contains("mesh") && problem.contains("s0002"), "{problem}");
}

#[test]
fn wrong_vertex_count() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let path = dir.path().join("meshes/s0001.ply");
    let (p, problem) = scan_error(load_mesh(&path, N * N + 1).unwrap_err());
    assert_eq!(p, path);
    assert!(problem.contains(&format!("has {} vertices, expected {}", N * N, N * N + 1)), "{problem}");
    let obj = dir.path().join("reference.obj");
    let (p, problem) = scan_error(load_mesh(&obj, 10).unwrap_err());
    assert_eq!(p, obj);
    assert!(problem.contains(&format!("has {} vertices, expected 10", N * N)), "{problem}");
}

#[test]
fn truncated_or_garbage_ply() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let path = dir.path().join("meshes/s0001.ply");
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    let (p, problem) = scan_error(load_mesh(&path, N * N).unwrap_err());
    assert_eq!(p, path);
    assert!(problem.contains("truncated"), "{problem}");
    std::fs::write(
        &path,
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999999999999999\nend_header\n",
    )
    .unwrap();
    assert!(scan_error(load_mesh(&path, N * N).unwrap_err()).1.contains("too large"));
    std::fs::write(&path, [0xffu8, 0, 1, 2, 3]).unwrap();
    assert!(scan_error(load_mesh(&path, N * N).unwrap_err()).1.contains("not a PLY file"));
    std::fs::write(&path, b"ply\nformat ascii 1.0\nelement vertex 64\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n").unwrap();
    let (_, problem) = scan_error(load_mesh(&path, N * N).unwrap_err());
    assert!(problem.contains("element \"vertex\""), "{problem}");
}

#[test]
fn unreadable_texture() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let path = dir.path().join("textures/s0001.png");
    std::fs::write(&path, b"this is not a png at all \x00\x01\x02").unwrap();
    let (p, problem) = scan_error(load_texture(&path).unwrap_err());
    assert_eq!(p, path);
    assert!(problem.contains("cannot decode PNG"), "{problem}");
    let exr = dir.path().join("textures/s0002.exr");
    std::fs::write(&exr, b"garbage").unwrap();
    let (p, problem) = scan_error(load_texture(&exr).unwrap_err());
    assert_eq!(p, exr);
    assert!(problem.contains("cannot decode EXR"), "{problem}");
}

#[test]
fn mask_size_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let path = dir.path().join("masks/s0001_spots.png");
    let (p, problem) = scan_error(load_mask(&path, 32, 12).unwrap_err());
    assert_eq!(p, path);
    assert!(problem.contains("mask is 16×12") && problem.contains("32×12"), "{problem}");
}

fn manifest_error(from: &str, to: &str) -> (PathBuf, String, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let csv = dir.path().join("scans.csv");
    replace_in(&csv, from, to);
    let (p, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    (p, problem, csv)
}

#[test]
fn age_not_a_number() {
    let (p, problem, csv) = manifest_error(",71,", ",seventy,");
    assert_eq!(p, csv);
    assert!(
        problem.contains("line 3") && problem.contains("age \"seventy\"") && problem.contains("not a number"),
        "{problem}"
    );
}

#[test]
fn age_out_of_range() {
    let (p, problem, csv) = manifest_error(",71,", ",130,");
    assert_eq!(p, csv);
    assert!(problem.contains("line 3") && problem.contains("age 130") && problem.contains("[0, 120]"), "{problem}");
    let (_, problem, _) = manifest_error(",34.5,", ",-1,");
    assert!(problem.contains("line 2") && problem.contains("age -1"), "{problem}");
}

#[test]
fn duplicate_id() {
    let (p, problem, csv) = manifest_error("s0002,", "s0001,");
    assert_eq!(p, csv);
    assert!(
        problem.contains("line 3") && problem.contains("duplicate id \"s0001\"") && problem.contains("line 2"),
        "{problem}"
    );
}

#[test]
fn bad_sex() {
    let (p, problem, csv) = manifest_error(",F,", ",X,");
    assert_eq!(p, csv);
    assert!(problem.contains("line 2") && problem.contains("sex \"X\""), "{problem}");
}

#[test]
fn missing_column_or_header() {
    let (p, problem, csv) = manifest_error("id,age,sex,", "id,sex,");
    assert_eq!(p, csv);
    assert!(problem.contains("line 1") && problem.contains("lacks column \"age\""), "{problem}");
    // No header row at all: the first data row is read as a header and rejected.
    let (p, problem, csv) = manifest_error("id,age,sex,mesh,texture,wrinkle_mask,spot_mask,subject\n", "");
    assert_eq!(p, csv);
    assert!(problem.contains("line 1") && problem.contains("unknown column \"s0001\""), "{problem}");
    // A row with a field missing.
    let (_, problem, _) = manifest_error(",71,M,", ",71,");
    assert!(problem.contains("line 3") && problem.contains("7 fields") && problem.contains("8 columns"), "{problem}");
}

#[test]
fn bad_landmark_count() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let json = dir.path().join("reference.json");
    replace_in(&json, "\"landmarks_ibug68\": [0,", "\"landmarks_ibug68\": [");
    let (p, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert_eq!(p, json);
    assert!(problem.contains("lists 67 vertices, expected 68"), "{problem}");
}

#[test]
fn landmark_or_region_out_of_range() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let json = dir.path().join("reference.json");
    replace_in(&json, "\"landmarks_ibug68\": [0,", "\"landmarks_ibug68\": [640,");
    let (p, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert_eq!(p, json);
    assert!(problem.contains("landmark 1") && problem.contains("vertex 640"), "{problem}");
    replace_in(&json, "\"landmarks_ibug68\": [640,", "\"landmarks_ibug68\": [0,");
    replace_in(&json, "\"eyes\": [9,", "\"eyes\": [99,");
    let (_, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert!(problem.contains("region \"eyes\"") && problem.contains("vertex 99"), "{problem}");
}

#[test]
fn bad_reference_obj() {
    let dir = tempfile::tempdir().unwrap();
    write_folder(dir.path());
    let obj = dir.path().join("reference.obj");
    replace_in(&obj, "f 1/1 ", "f 1 ");
    let (p, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert_eq!(p, obj);
    assert!(problem.contains("no texture coordinate"), "{problem}");
    let lines = 2 + N * N * 2 + 1; // comments, v, vt, then the first face
    assert!(problem.contains(&format!("line {lines}:")), "{problem}");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nvt 0 0\nf 1/1 2/1 3/1\n").unwrap();
    let (_, problem) = scan_error(open_scan_folder(dir.path()).unwrap_err());
    assert!(problem.contains("line 4") && problem.contains("vertex index 3 is out of range"), "{problem}");
}

#[test]
fn writers_reject_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.ply");
    assert!(scan_error(write_ply_positions(&p, &[[0.0, f32::NAN, 0.0]]).unwrap_err()).1.contains("vertex 0"));
    assert!(!p.exists());
    let img = LinearImage { width: 2, height: 2, pixels: vec![[0.0; 3]; 3] };
    assert!(write_texture_png(&dir.path().join("t.png"), &img).is_err());
    assert!(write_mask_png(&dir.path().join("m.png"), 2, 2, &[1, 0, 1]).is_err());
    let scans = vec![rec("a", 10.0, None, "png", false), rec("a", 20.0, None, "png", false)];
    assert!(scan_error(write_manifest(dir.path(), &scans).unwrap_err()).1.contains("duplicate scan id \"a\""));
    let (mut mesh, positions) = grid();
    mesh.landmarks.pop();
    assert!(scan_error(write_reference(dir.path(), &mesh, &positions, "cm").unwrap_err()).1.contains("67"));
}

/// Throughput of the binary PLY fast path (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn ply_load_speed() {
    let dir = tempfile::tempdir().unwrap();
    let n = 20_000;
    let positions: Vec<[f32; 3]> = (0..n).map(|i| [i as f32, (i * 3) as f32 * 0.5, -(i as f32)]).collect();
    let paths: Vec<_> = (0..150).map(|s| dir.path().join(format!("meshes/s{s}.ply"))).collect();
    for p in &paths {
        write_ply_positions(p, &positions).unwrap();
    }
    let ascii = dir.path().join("a.ply");
    let mut text = format!(
        "ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n"
    );
    for p in &positions {
        text.push_str(&format!("{} {} {}\n", p[0], p[1], p[2]));
    }
    std::fs::write(&ascii, text).unwrap();
    let t = std::time::Instant::now();
    for p in &paths {
        assert_eq!(load_mesh(p, n).unwrap().len(), n);
    }
    let binary = t.elapsed().as_secs_f64() / paths.len() as f64;
    let t = std::time::Instant::now();
    assert_eq!(load_mesh(&ascii, n).unwrap(), positions);
    let ascii = t.elapsed().as_secs_f64();
    println!("binary PLY, {n} vertices: {:.3} ms per file; ascii (ply-rs): {:.1} ms", binary * 1e3, ascii * 1e3);
}
