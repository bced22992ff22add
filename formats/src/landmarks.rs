//! 68-point facial landmark files.
//!
//! The iBUG `.pts` format (see `data-specs/landmarks.md`):
//!
//! ```text
//! version: 1
//! n_points: 68
//! {
//! 123.5 201.25
//! … 68 lines "x y" in pixels, iBUG / Multi-PIE order …
//! }
//! ```
//!
//! Coordinates are pixels with the origin at the top-left corner of the image,
//! x to the right, y down. Other landmark formats (e.g. FG-NET) get their own
//! `read_*` function here and convert to the same `Vec<[f32; 2]>` in iBUG order.

use std::io::Write;
use std::path::Path;

use crate::container::{write_atomically, FormatError};

/// Number of points of the iBUG / Multi-PIE markup used throughout faceage.
pub const IBUG_POINT_COUNT: usize = 68;

fn err(path: &Path, problem: impl Into<String>) -> FormatError {
    FormatError::Landmarks { path: path.to_path_buf(), problem: problem.into() }
}

/// Reads an iBUG `.pts` file. Any `n_points` is accepted as long as the file holds
/// that many points; callers that need 68 check `len()` (the error then names the count).
pub fn read_pts(path: &Path) -> Result<Vec<[f32; 2]>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_pts(&text, path)
}

/// Parses the text of a `.pts` file; `path` only names it in errors.
pub fn parse_pts(text: &str, path: &Path) -> Result<Vec<[f32; 2]>, FormatError> {
    let mut n_points: Option<usize> = None;
    let mut points = Vec::new();
    let mut state = 0; // 0: header, 1: inside braces, 2: after closing brace
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() {
            continue;
        }
        match state {
            0 => {
                if line == "{" {
                    if n_points.is_none() {
                        return Err(err(path, format!("line {line_no}: \"{{\" before \"n_points:\"")));
                    }
                    state = 1;
                } else if let Some(rest) = line.strip_prefix("n_points:") {
                    let n = rest.trim().parse::<usize>().map_err(|_| {
                        err(path, format!("line {line_no}: n_points \"{}\" is not a count", rest.trim()))
                    })?;
                    n_points = Some(n);
                } else if line.starts_with("version:") {
                    // Only version 1 exists; the value is not needed to read the points.
                } else {
                    return Err(err(
                        path,
                        format!("line {line_no}: expected \"version:\", \"n_points:\" or \"{{\", found \"{line}\""),
                    ));
                }
            }
            1 => {
                if line == "}" {
                    state = 2;
                    continue;
                }
                let mut fields = line.split_whitespace();
                let mut coord = |name: &str| -> Result<f32, FormatError> {
                    let field = fields
                        .next()
                        .ok_or_else(|| err(path, format!("line {line_no}: missing {name} coordinate in \"{line}\"")))?;
                    field.parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                        err(path, format!("line {line_no}: {name} coordinate \"{field}\" is not a number"))
                    })
                };
                let x = coord("x")?;
                let y = coord("y")?;
                if fields.next().is_some() {
                    return Err(err(path, format!("line {line_no}: expected two numbers \"x y\", found \"{line}\"")));
                }
                points.push([x, y]);
            }
            _ => return Err(err(path, format!("line {line_no}: unexpected text after \"}}\": \"{line}\""))),
        }
    }
    let Some(n) = n_points else {
        return Err(err(path, "missing \"n_points:\" line"));
    };
    match state {
        0 => Err(err(path, "missing \"{\" before the points")),
        1 => Err(err(path, "missing \"}\" after the points")),
        _ if points.len() != n => {
            Err(err(path, format!("n_points says {n} but the file lists {} points", points.len())))
        }
        _ => Ok(points),
    }
}

/// Writes `points` as an iBUG `.pts` file, atomically.
pub fn write_pts(path: &Path, points: &[[f32; 2]]) -> Result<(), FormatError> {
    if let Some(i) = points.iter().position(|p| !p[0].is_finite() || !p[1].is_finite()) {
        return Err(err(path, format!("landmark {i} is not finite: {:?}", points[i])));
    }
    write_atomically(path, |w| {
        writeln!(w, "version: 1")?;
        writeln!(w, "n_points: {}", points.len())?;
        writeln!(w, "{{")?;
        for p in points {
            // `{}` on f32 prints the shortest text that reads back to the same value.
            writeln!(w, "{} {}", p[0], p[1])?;
        }
        writeln!(w, "}}")
    })
}

/// Checks that every landmark lies inside a `width × height` image (pixel
/// coordinates in `[0, width] × [0, height]`); the error names the first one outside
/// and `path` (the landmark file or the photo).
pub fn check_inside(points: &[[f32; 2]], width: u32, height: u32, path: &Path) -> Result<(), FormatError> {
    let (w, h) = (width as f32, height as f32);
    for (i, p) in points.iter().enumerate() {
        let inside = p[0].is_finite() && p[1].is_finite() && (0.0..=w).contains(&p[0]) && (0.0..=h).contains(&p[1]);
        if !inside {
            return Err(err(
                path,
                format!(
                    "landmark {} (index {i}) at ({}, {}) lies outside the {width}×{height} image",
                    i + 1,
                    p[0],
                    p[1]
                ),
            ));
        }
    }
    Ok(())
}
