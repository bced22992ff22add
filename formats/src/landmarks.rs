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
    Ok(parse_pts_lines(text, path)?.into_iter().map(|(p, _)| p).collect())
}

/// Like [`parse_pts`], but each point comes with its 1-based line number.
fn parse_pts_lines(text: &str, path: &Path) -> Result<Vec<([f32; 2], usize)>, FormatError> {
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
                points.push(([x, y], line_no));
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

/// Checks a parsed point list against the expected count and the image size; errors
/// name the file and the line of the offending point.
fn check_lines(
    points: &[([f32; 2], usize)],
    expected: usize,
    image: Option<(u32, u32)>,
    path: &Path,
) -> Result<(), FormatError> {
    if points.len() != expected {
        return Err(err(path, format!("expected {expected} points, the file has {}", points.len())));
    }
    if let Some((width, height)) = image {
        let (w, h) = (width as f32, height as f32);
        for (i, (p, line)) in points.iter().enumerate() {
            if !((0.0..=w).contains(&p[0]) && (0.0..=h).contains(&p[1])) {
                return Err(err(
                    path,
                    format!(
                        "line {line}: landmark {} at ({}, {}) lies outside the {width}×{height} image",
                        i + 1,
                        p[0],
                        p[1]
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// Reads a 68-point iBUG `.pts` file, checking the count and, when `image` is
/// `Some((width, height))`, that every point lies inside the image.
pub fn read_ibug_pts(path: &Path, image: Option<(u32, u32)>) -> Result<Vec<[f32; 2]>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    let points = parse_pts_lines(&text, path)?;
    check_lines(&points, IBUG_POINT_COUNT, image, path)?;
    Ok(points.into_iter().map(|(p, _)| p).collect())
}

// ---------------------------------------------------------------------------------------
// FG-NET

/// Number of points of the FG-NET markup.
pub const FGNET_POINT_COUNT: usize = 68;

/// FG-NET's 68-point markup (image left = subject's right):
/// 0–14 jaw from the image-left ear level over the chin (7) to the image-right side;
/// 15–20 image-right brow (outer end, two upper, inner end, two lower points);
/// 21–26 image-left brow (outer end, two upper, inner end, two lower);
/// 27–30 image-left eye (outer corner, upper lid, inner corner, lower lid), 31 its pupil;
/// 32–35 image-right eye (outer corner, upper lid, inner corner, lower lid), 36 its pupil;
/// 37–47 nose (37/45 top of the nose sides, 39/43 alar wings, 40/42 lower wing ends,
/// 41 subnasale, 46/47 nostrils), 67 nose tip; 48–59 outer lip contour in iBUG order;
/// 60–62 inner lower lip (left to right), 63–65 inner upper lip (right to left), 66
/// mouth centre.
///
/// Each iBUG point is a weighted sum of FG-NET points, `(fgnet index, weight)`,
/// weights summing to 1. The jaw has 17 iBUG points for 15 FG-NET ones, so it is
/// resampled along the FG-NET polyline; eyelid points at 1/3 and 2/3 of the lid come
/// from the parabola through the corners and the lid's middle point. The two markups
/// place some points differently: iBUG's brow points follow the brow's upper edge
/// (FG-NET marks the outline), its nose bridge starts at the nasion, its points 32 and 34
/// lie on the nose's lower edge (FG-NET marks the nostrils), its inner-lip corners lie
/// near the outer ones and its inner-lip side points nearer the middle. Those weights
/// were chosen against dlib's 68-point predictor on FG-NET's photos: on 816 photos, the 17
/// points' mean distance to the predictor's fell from 0.057 to 0.030 of the
/// outer-eye-corner distance.
pub const FGNET_TO_IBUG: [&[(usize, f32)]; IBUG_POINT_COUNT] = [
    // jaw 0–16: iBUG k samples FG-NET at 7k/8 (left half) and symmetrically
    &[(0, 1.0)],
    &[(0, 0.125), (1, 0.875)],
    &[(1, 0.25), (2, 0.75)],
    &[(2, 0.375), (3, 0.625)],
    &[(3, 0.5), (4, 0.5)],
    &[(4, 0.625), (5, 0.375)],
    &[(5, 0.75), (6, 0.25)],
    &[(6, 0.875), (7, 0.125)],
    &[(7, 1.0)],
    &[(7, 0.125), (8, 0.875)],
    &[(8, 0.25), (9, 0.75)],
    &[(9, 0.375), (10, 0.625)],
    &[(10, 0.5), (11, 0.5)],
    &[(11, 0.625), (12, 0.375)],
    &[(12, 0.75), (13, 0.25)],
    &[(13, 0.875), (14, 0.125)],
    &[(14, 1.0)],
    // subject's right brow 17–21 (image left): outer end → inner end at 1/4, 1/2, 3/4 of
    // the brow's upper edge (the polyline through FG-NET 22 and 23)
    &[(21, 1.0)],
    &[(21, 0.25), (22, 0.75)],
    &[(22, 0.5), (23, 0.5)],
    &[(23, 0.75), (24, 0.25)],
    &[(24, 1.0)],
    // subject's left brow 22–26 (image right): inner end → outer end, upper edge
    &[(18, 1.0)],
    &[(18, 0.25), (17, 0.75)],
    &[(17, 0.5), (16, 0.5)],
    &[(16, 0.75), (15, 0.25)],
    &[(15, 1.0)],
    // nose bridge 27–30: from the nasion (between the tops of the nose sides and the inner
    // brow ends) down to the tip
    &[(37, 0.3), (45, 0.3), (24, 0.2), (18, 0.2)],
    &[(37, 0.2), (45, 0.2), (24, 0.4 / 3.0), (18, 0.4 / 3.0), (67, 1.0 / 3.0)],
    &[(37, 0.1), (45, 0.1), (24, 0.2 / 3.0), (18, 0.2 / 3.0), (67, 2.0 / 3.0)],
    &[(67, 1.0)],
    // lower nose 31–35: alar bases, the lower edge between them and the subnasale
    &[(40, 1.0)],
    &[(40, 0.5), (41, 0.5)],
    &[(41, 1.0)],
    &[(42, 0.5), (41, 0.5)],
    &[(42, 1.0)],
    // subject's right eye 36–41: outer corner, upper lid, inner corner, lower lid
    &[(27, 1.0)],
    &[(27, 2.0 / 9.0), (28, 8.0 / 9.0), (29, -1.0 / 9.0)],
    &[(27, -1.0 / 9.0), (28, 8.0 / 9.0), (29, 2.0 / 9.0)],
    &[(29, 1.0)],
    &[(27, -1.0 / 9.0), (30, 8.0 / 9.0), (29, 2.0 / 9.0)],
    &[(27, 2.0 / 9.0), (30, 8.0 / 9.0), (29, -1.0 / 9.0)],
    // subject's left eye 42–47: inner corner, upper lid, outer corner, lower lid
    &[(34, 1.0)],
    &[(34, 2.0 / 9.0), (33, 8.0 / 9.0), (32, -1.0 / 9.0)],
    &[(34, -1.0 / 9.0), (33, 8.0 / 9.0), (32, 2.0 / 9.0)],
    &[(32, 1.0)],
    &[(34, -1.0 / 9.0), (35, 8.0 / 9.0), (32, 2.0 / 9.0)],
    &[(34, 2.0 / 9.0), (35, 8.0 / 9.0), (32, -1.0 / 9.0)],
    // outer lips 48–59: same order in both markups
    &[(48, 1.0)],
    &[(49, 1.0)],
    &[(50, 1.0)],
    &[(51, 1.0)],
    &[(52, 1.0)],
    &[(53, 1.0)],
    &[(54, 1.0)],
    &[(55, 1.0)],
    &[(56, 1.0)],
    &[(57, 1.0)],
    &[(58, 1.0)],
    &[(59, 1.0)],
    // inner lips 60–67: corner, upper lip left → right, corner, lower lip right → left;
    // iBUG's corners lie near the outer corners, its side points nearer the middle
    &[(48, 0.75), (60, 0.125), (65, 0.125)],
    &[(65, 0.6), (64, 0.4)],
    &[(64, 1.0)],
    &[(63, 0.6), (64, 0.4)],
    &[(54, 0.75), (62, 0.125), (63, 0.125)],
    &[(62, 0.6), (61, 0.4)],
    &[(61, 1.0)],
    &[(60, 0.6), (61, 0.4)],
];

/// Maps 68 FG-NET points to the 68 iBUG points with [`FGNET_TO_IBUG`].
pub fn fgnet_to_ibug(fgnet: &[[f32; 2]; FGNET_POINT_COUNT]) -> [[f32; 2]; IBUG_POINT_COUNT] {
    let mut out = [[0.0f32; 2]; IBUG_POINT_COUNT];
    for (o, weights) in out.iter_mut().zip(FGNET_TO_IBUG.iter()) {
        for &(j, w) in weights.iter() {
            o[0] += w * fgnet[j][0];
            o[1] += w * fgnet[j][1];
        }
    }
    out
}

/// Normalised mean error of `predicted` against `truth` (both iBUG order): the mean point
/// distance divided by the inter-ocular distance, outer eye corners 36–45 of `truth` (the
/// 300-W convention). NaN when the lists differ in length, hold fewer than 46 points or
/// the eye corners coincide, so a bad pair cannot pass for a good score.
///
/// ```
/// let truth: Vec<[f32; 2]> = (0..68).map(|i| [i as f32, 0.0]).collect();
/// let moved: Vec<[f32; 2]> = truth.iter().map(|p| [p[0], p[1] + 0.9]).collect();
/// assert!((faceage_formats::landmarks::nme(&moved, &truth) - 0.1).abs() < 1e-6); // 0.9 / 9
/// assert!(faceage_formats::landmarks::nme(&moved[..40], &truth[..40]).is_nan());
/// ```
pub fn nme(predicted: &[[f32; 2]], truth: &[[f32; 2]]) -> f32 {
    let d = |a: [f32; 2], b: [f32; 2]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    if predicted.len() != truth.len() || truth.len() < 46 {
        return f32::NAN;
    }
    let iod = d(truth[36], truth[45]);
    if iod <= 0.0 {
        return f32::NAN;
    }
    predicted.iter().zip(truth).map(|(&a, &b)| d(a, b)).sum::<f32>() / truth.len() as f32 / iod
}

/// Reads an FG-NET `.pts` file (same text format as iBUG, FG-NET point order) and
/// returns the 68 points in iBUG order. With `image = Some((width, height))` every
/// FG-NET point must lie inside the image (the error names the line).
pub fn read_fgnet_pts(path: &Path, image: Option<(u32, u32)>) -> Result<Vec<[f32; 2]>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_fgnet_pts(&text, path, image)
}

/// Parses the text of an FG-NET `.pts` file; see [`read_fgnet_pts`].
pub fn parse_fgnet_pts(text: &str, path: &Path, image: Option<(u32, u32)>) -> Result<Vec<[f32; 2]>, FormatError> {
    let points = parse_pts_lines(text, path)?;
    check_lines(&points, FGNET_POINT_COUNT, image, path)?;
    let mut fgnet = [[0.0f32; 2]; FGNET_POINT_COUNT];
    for (f, (p, _)) in fgnet.iter_mut().zip(points) {
        *f = p;
    }
    Ok(fgnet_to_ibug(&fgnet).to_vec())
}

// ---------------------------------------------------------------------------------------
// Basel .tlms

/// One line of a Basel `.tlms` landmark file: `name visible x y`.
#[derive(Clone, Debug, PartialEq)]
pub struct TlmsPoint {
    pub name: String,
    pub visible: bool,
    pub point: [f32; 2],
    /// 1-based line number in the file (for error messages).
    pub line: usize,
}

/// Basel landmark names (Basel Face Model / scalismo-faces convention; `right` is the
/// subject's right, i.e. image left) that have an iBUG counterpart. Basel names
/// without one (ears, eyebrow bends, pupils, …) are read but not mapped.
pub const BASEL_TO_IBUG: &[(&str, usize)] = &[
    ("center.chin.tip", 8),
    ("right.eyebrow.inner_lower", 21),
    ("left.eyebrow.inner_lower", 22),
    ("center.nose.tip", 30),
    ("right.nose.wing.tip", 31),
    ("center.nose.attachement_to_philtrum", 33),
    ("center.nose.attachment_to_philtrum", 33),
    ("left.nose.wing.tip", 35),
    ("right.eye.corner_outer", 36),
    ("right.eye.corner_inner", 39),
    ("left.eye.corner_inner", 42),
    ("left.eye.corner_outer", 45),
    ("right.lips.corner", 48),
    ("center.lips.upper.outer", 51),
    ("left.lips.corner", 54),
    ("center.lips.lower.outer", 57),
    ("center.lips.upper.inner", 62),
    ("center.lips.lower.inner", 66),
];

/// Reads a Basel `.tlms` file: one `name visible x y` line per landmark (visible is
/// 0 or 1, x/y in pixels). With `image = Some((width, height))`, visible points must
/// lie inside the image.
pub fn read_tlms(path: &Path, image: Option<(u32, u32)>) -> Result<Vec<TlmsPoint>, FormatError> {
    let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
    parse_tlms(&text, path, image)
}

/// Parses the text of a `.tlms` file; see [`read_tlms`].
pub fn parse_tlms(text: &str, path: &Path, image: Option<(u32, u32)>) -> Result<Vec<TlmsPoint>, FormatError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let trimmed = raw.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = trimmed.split_whitespace().collect();
        if fields.len() != 4 {
            return Err(err(path, format!("line {line}: expected \"name visible x y\", found \"{trimmed}\"")));
        }
        let visible = match fields[1] {
            "1" => true,
            "0" => false,
            v => return Err(err(path, format!("line {line}: visible flag \"{v}\" is not 0 or 1"))),
        };
        let coord =
            |k: usize, name: &str| -> Result<f32, FormatError> {
                fields[k].parse::<f32>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                    err(path, format!("line {line}: {name} coordinate \"{}\" is not a number", fields[k]))
                })
            };
        let point = [coord(2, "x")?, coord(3, "y")?];
        if let (true, Some((w, h))) = (visible, image) {
            if !((0.0..=w as f32).contains(&point[0]) && (0.0..=h as f32).contains(&point[1])) {
                return Err(err(
                    path,
                    format!(
                        "line {line}: landmark \"{}\" at ({}, {}) lies outside the {w}×{h} image",
                        fields[0], point[0], point[1]
                    ),
                ));
            }
        }
        out.push(TlmsPoint { name: fields[0].to_string(), visible, point, line });
    }
    if out.is_empty() {
        return Err(err(path, "no landmarks in the file"));
    }
    Ok(out)
}

/// The visible Basel points that have an iBUG counterpart, as `(iBUG index, point)`
/// sorted by index (see [`BASEL_TO_IBUG`]).
pub fn tlms_to_ibug(points: &[TlmsPoint]) -> Vec<(usize, [f32; 2])> {
    let mut out: Vec<(usize, [f32; 2])> = points
        .iter()
        .filter(|p| p.visible)
        .filter_map(|p| BASEL_TO_IBUG.iter().find(|(n, _)| *n == p.name).map(|&(_, i)| (i, p.point)))
        .collect();
    out.sort_by_key(|&(i, _)| i);
    out.dedup_by_key(|&mut (i, _)| i);
    out
}
