//! iBUG .pts landmark files: round trip and errors.

use std::path::Path;

use faceage_formats::container::FormatError;
use faceage_formats::landmarks::*;

fn points() -> Vec<[f32; 2]> {
    (0..IBUG_POINT_COUNT).map(|i| [i as f32 * 3.3 + 0.1, 500.0 - i as f32 * 1.0 / 7.0]).collect()
}

fn problem(e: FormatError, path: &Path) -> String {
    match e {
        FormatError::Landmarks { path: p, problem } => {
            assert_eq!(p, path);
            problem
        }
        other => panic!("expected FormatError::Landmarks, got {other:?}"),
    }
}

#[test]
fn round_trip_is_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("face.pts");
    write_pts(&path, &points()).unwrap();
    assert_eq!(read_pts(&path).unwrap(), points());
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("version: 1\nn_points: 68\n{\n"), "{text}");
}

#[test]
fn reads_crlf_and_blank_lines() {
    let p = Path::new("x.pts");
    let got = parse_pts("version: 1\r\nn_points:  2\r\n\r\n{\r\n 1.5  2\r\n3 4e1\r\n}\r\n", p).unwrap();
    assert_eq!(got, vec![[1.5, 2.0], [3.0, 40.0]]);
}

#[test]
fn errors_name_the_line() {
    let p = Path::new("bad.pts");
    let count = problem(parse_pts("version: 1\nn_points: 3\n{\n1 2\n3 4\n}\n", p).unwrap_err(), p);
    assert!(count.contains("n_points says 3") && count.contains("lists 2 points"), "{count}");
    let nan = problem(parse_pts("n_points: 1\n{\n1 abc\n}\n", p).unwrap_err(), p);
    assert!(nan.contains("line 3") && nan.contains("y coordinate \"abc\""), "{nan}");
    let three = problem(parse_pts("n_points: 1\n{\n1 2 3\n}\n", p).unwrap_err(), p);
    assert!(three.contains("line 3") && three.contains("two numbers"), "{three}");
    let open = problem(parse_pts("n_points: 1\n{\n1 2\n", p).unwrap_err(), p);
    assert!(open.contains("missing \"}\""), "{open}");
    let header = problem(parse_pts("points: 1\n{\n1 2\n}\n", p).unwrap_err(), p);
    assert!(header.contains("line 1"), "{header}");
    let no_count = problem(parse_pts("{\n1 2\n}\n", p).unwrap_err(), p);
    assert!(no_count.contains("before \"n_points:\""), "{no_count}");
    let after = problem(parse_pts("n_points: 1\n{\n1 2\n}\nmore\n", p).unwrap_err(), p);
    assert!(after.contains("line 5") && after.contains("after"), "{after}");
}

#[test]
fn bad_files_and_points() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.pts");
    assert!(matches!(read_pts(&missing).unwrap_err(), FormatError::Io { path, .. } if path == missing));
    let path = dir.path().join("nan.pts");
    let e = write_pts(&path, &[[1.0, f32::INFINITY]]).unwrap_err();
    assert!(problem(e, &path).contains("landmark 0"));
    assert!(!path.exists(), "a failed write must leave no file");
}

#[test]
fn inside_check_names_the_landmark() {
    let p = Path::new("photo.png");
    let mut pts = points();
    check_inside(&pts, 640, 640, p).unwrap();
    pts[30] = [641.0, 10.0];
    let msg = problem(check_inside(&pts, 640, 640, p).unwrap_err(), p);
    assert!(msg.contains("landmark 31 (index 30)") && msg.contains("640×640"), "{msg}");
}

// ---------------------------------------------------------------------------------------
// FG-NET and Basel

fn fgnet_dir() -> Option<std::path::PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/fgnet/points");
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!("skipping: {} not found", dir.display());
        None
    }
}

#[test]
fn fgnet_table_is_a_partition_of_unity() {
    for (i, weights) in FGNET_TO_IBUG.iter().enumerate() {
        let sum: f32 = weights.iter().map(|&(_, w)| w).sum();
        assert!((sum - 1.0).abs() < 1e-5, "iBUG {i}: weights sum to {sum}");
        assert!(weights.iter().all(|&(j, _)| j < FGNET_POINT_COUNT), "iBUG {i}");
    }
    // Pure one-to-one entries: corners and lip contour.
    for (ibug, fg) in [(0, 0), (8, 7), (16, 14), (36, 27), (39, 29), (42, 34), (45, 32), (30, 67), (48, 48), (54, 54)] {
        assert_eq!(FGNET_TO_IBUG[ibug], &[(fg, 1.0)], "iBUG {ibug}");
    }
    // An affine map of the FG-NET points maps the iBUG points the same way (weights sum to 1).
    let fg: [[f32; 2]; 68] = std::array::from_fn(|i| [i as f32, (i * i) as f32 * 0.1]);
    let moved: [[f32; 2]; 68] = std::array::from_fn(|i| [2.0 * fg[i][0] + 5.0, 2.0 * fg[i][1] - 3.0]);
    let (a, b) = (fgnet_to_ibug(&fg), fgnet_to_ibug(&moved));
    for i in 0..68 {
        assert!((b[i][0] - (2.0 * a[i][0] + 5.0)).abs() < 1e-3 && (b[i][1] - (2.0 * a[i][1] - 3.0)).abs() < 1e-3);
    }
}

/// On every FG-NET file, the mapped points have the iBUG layout: eye corners on the
/// eyes (outer corners outside the inner ones, both eyes above the nose tip and below
/// the brows), mouth corners below the nose tip, chin lowest, jaw 0 left of 16.
#[test]
fn fgnet_points_map_onto_the_ibug_layout() {
    let Some(dir) = fgnet_dir() else { return };
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("pts") {
            continue;
        }
        let raw = read_fgnet_pts(&path, None).unwrap();
        assert_eq!(raw.len(), 68);
        let name = path.display();
        // Face frame: x along the line from the right eye's centre to the left eye's, y
        // perpendicular (down), so tilted heads pass the same tests.
        let centre = |a: usize, b: usize| [(raw[a][0] + raw[b][0]) / 2.0, (raw[a][1] + raw[b][1]) / 2.0];
        let (er, el) = (centre(36, 39), centre(42, 45));
        let len = ((el[0] - er[0]).powi(2) + (el[1] - er[1]).powi(2)).sqrt();
        let (c, s) = ((el[0] - er[0]) / len, (el[1] - er[1]) / len);
        let p: Vec<[f32; 2]> = raw.iter().map(|q| [c * q[0] + s * q[1], -s * q[0] + c * q[1]]).collect();
        let x = |i: usize| p[i][0];
        let y = |i: usize| p[i][1];
        let iod = ((x(45) - x(36)).powi(2) + (y(45) - y(36)).powi(2)).sqrt();
        assert!(iod > 10.0, "{name}: inter-ocular distance {iod}");
        // Right eye (image left): outer corner 36 left of inner corner 39, both left of the left eye.
        assert!(x(36) < x(39) && x(39) < x(42) && x(42) < x(45), "{name}: eye corners out of order");
        assert!(x(0) < x(16), "{name}: jaw 0 not left of 16");
        for eye in [36, 39, 42, 45] {
            assert!(y(eye) < y(30), "{name}: eye corner {eye} not above the nose tip");
            // The lid points of the same eye lie close to the corners' line.
            assert!((y(eye) - y(30)).abs() < 1.5 * iod, "{name}: eye corner {eye} far from the nose");
        }
        for (upper, lower) in [(37, 41), (38, 40), (43, 47), (44, 46)] {
            assert!(y(upper) <= y(lower) + 0.05 * iod, "{name}: lid {upper} below {lower}");
        }
        for brow in 17..27 {
            assert!(y(brow) < y(30), "{name}: brow {brow} below the nose tip");
        }
        assert!(y(19) < y(37) && y(24) < y(44), "{name}: brows not above the eyes");
        for mouth in [51, 57] {
            assert!(y(mouth) > y(30), "{name}: mouth point {mouth} not below the nose tip");
        }
        // Mouth corners: one turned, tilted face (032a33) has a corner level with the tip.
        for corner in [48, 54] {
            assert!(y(corner) > y(30) - 0.1 * iod, "{name}: mouth corner {corner} above the nose tip");
        }
        assert!(x(48) < x(54) && y(51) < y(57), "{name}: mouth out of order");
        assert!(y(8) > y(57), "{name}: chin not below the lower lip");
        assert!(x(31) < x(33) && x(33) < x(35) && y(33) > y(30) - 0.05 * iod, "{name}: lower nose");
        count += 1;
    }
    assert!(count >= 800, "only {count} FG-NET files found in {}", dir.display());
}

#[test]
fn fgnet_errors_name_file_and_line() {
    let p = Path::new("001a02.pts");
    let body: String = (0..68).map(|i| format!("{} {}\n", 10 + i, 20 + i)).collect();
    let text = format!("version: 1\nn_points: 68\n{{\n{body}}}\n");
    assert_eq!(parse_fgnet_pts(&text, p, Some((100, 100))).unwrap().len(), 68);
    // x = 10 + i stays below 78: a 78-pixel-wide image holds it.
    assert!(parse_fgnet_pts(&text, p, Some((78, 100))).is_ok());
    let msg = problem(parse_fgnet_pts(&text, p, Some((100, 80))).unwrap_err(), p);
    // y = 20 + i > 80 first at i = 61, on line 4 + 61.
    assert!(msg.contains("line 65") && msg.contains("landmark 62") && msg.contains("100×80"), "{msg}");
    let short: String = (0..67).map(|i| format!("{i} {i}\n")).collect();
    let msg = problem(parse_fgnet_pts(&format!("n_points: 67\n{{\n{short}}}\n"), p, None).unwrap_err(), p);
    assert!(msg.contains("expected 68 points") && msg.contains("67"), "{msg}");
    let bad = text.replace("30 40\n", "30 x40\n");
    let msg = problem(parse_fgnet_pts(&bad, p, None).unwrap_err(), p);
    assert!(msg.contains("line 24") && msg.contains("not a number"), "{msg}");
}

#[test]
fn ibug_checked_reader() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("face.pts");
    write_pts(&path, &points()).unwrap();
    assert_eq!(read_ibug_pts(&path, Some((1000, 1000))).unwrap(), points());
    let msg = problem(read_ibug_pts(&path, Some((100, 1000))).unwrap_err(), &path);
    // x = 3.3 i + 0.1 > 100 first at i = 31, line 4 + 31.
    assert!(msg.contains("line 35") && msg.contains("landmark 32"), "{msg}");
    write_pts(&path, &points()[..60]).unwrap();
    let msg = problem(read_ibug_pts(&path, None).unwrap_err(), &path);
    assert!(msg.contains("expected 68 points") && msg.contains("60"), "{msg}");
}

#[test]
fn tlms_reads_and_maps_named_points() {
    let p = Path::new("face.tlms");
    let text = "center.nose.tip 1 100.5 120\nright.eye.corner_outer 1 60 80\nleft.eye.corner_outer 0 140 80\n\
                left.eye.corner_inner 1 115 81\nright.ear.lobe 1 10 100\n";
    let pts = parse_tlms(text, p, Some((200, 200))).unwrap();
    assert_eq!(pts.len(), 5);
    assert_eq!(pts[0], TlmsPoint { name: "center.nose.tip".into(), visible: true, point: [100.5, 120.0], line: 1 });
    // Invisible and unmapped points are dropped; the rest is sorted by iBUG index.
    assert_eq!(tlms_to_ibug(&pts), vec![(30, [100.5, 120.0]), (36, [60.0, 80.0]), (42, [115.0, 81.0])]);
    let msg = problem(parse_tlms(text, p, Some((110, 200))).unwrap_err(), p);
    assert!(msg.contains("line 4") && msg.contains("left.eye.corner_inner") && msg.contains("outside"), "{msg}");
    let msg = problem(parse_tlms("a 1 2\n", p, None).unwrap_err(), p);
    assert!(msg.contains("line 1") && msg.contains("name visible x y"), "{msg}");
    let msg = problem(parse_tlms("a 1 2 y\n", p, None).unwrap_err(), p);
    assert!(msg.contains("y coordinate \"y\""), "{msg}");
    let msg = problem(parse_tlms("\na 2 2 3\n", p, None).unwrap_err(), p);
    assert!(msg.contains("line 2") && msg.contains("visible flag"), "{msg}");
    assert!(problem(parse_tlms("\n", p, None).unwrap_err(), p).contains("no landmarks"));
}
