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
