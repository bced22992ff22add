//! `reference.json` + `reference.obj`: the reference topology, UVs, landmarks, regions.

use std::fmt;
use std::io::Write;
use std::path::Path;

use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer};

use super::{create_parent, read_bytes, scan_err, Reference, REFERENCE_JSON, REFERENCE_OBJ};
use crate::container::{write_atomically, FormatError};
use crate::landmarks::IBUG_POINT_COUNT;
use crate::model::{ReferenceMesh, Region};

/// Value of the `format` field of `reference.json`.
pub const REFERENCE_FORMAT: &str = "faceage-reference/1";

#[derive(Deserialize)]
struct ReferenceJson {
    format: String,
    #[serde(default = "default_mesh")]
    mesh: String,
    units: String,
    landmarks_ibug68: Vec<u32>,
    regions: OrderedRegions,
}

fn default_mesh() -> String {
    REFERENCE_OBJ.to_string()
}

/// The `regions` object in file order (serde_json's own map would sort the names).
struct OrderedRegions(Vec<Region>);

impl<'de> Deserialize<'de> for OrderedRegions {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedRegions;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object mapping region names to vertex index arrays")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
                let mut out: Vec<Region> = Vec::new();
                while let Some((name, vertices)) = map.next_entry::<String, Vec<u32>>()? {
                    if out.iter().any(|r| r.name == name) {
                        return Err(serde::de::Error::custom(format!("region \"{name}\" is listed twice")));
                    }
                    out.push(Region { name, vertices });
                }
                Ok(OrderedRegions(out))
            }
        }
        d.deserialize_map(V)
    }
}

/// Positions, UVs and triangles of an OBJ file.
pub(crate) struct Obj {
    pub positions: Vec<[f32; 3]>,
    /// As in the file (OBJ convention: v = 0 at the bottom of the image).
    pub texcoords: Vec<[f64; 2]>,
    pub triangles: Vec<[u32; 3]>,
    /// Per triangle, texcoord indices (empty when `faces` was false).
    pub uv_triangles: Vec<[u32; 3]>,
}

fn numbers<const N: usize>(
    fields: &mut std::str::SplitWhitespace,
    what: &str,
    line_no: usize,
    path: &Path,
) -> Result<[f64; N], FormatError> {
    let mut out = [0.0; N];
    for (k, o) in out.iter_mut().enumerate() {
        let f = fields
            .next()
            .ok_or_else(|| scan_err(path, format!("line {line_no}: {what} needs {N} numbers, found {k}")))?;
        *o = f
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| scan_err(path, format!("line {line_no}: {what} coordinate \"{f}\" is not a number")))?;
    }
    Ok(out)
}

/// Resolves a 1-based (or negative, relative) OBJ index against `count` items.
fn obj_index(text: &str, count: usize, what: &str, line_no: usize, path: &Path) -> Result<u32, FormatError> {
    let bad = || scan_err(path, format!("line {line_no}: {what} index \"{text}\" is not valid"));
    let i: i64 = text.parse().map_err(|_| bad())?;
    let resolved = if i > 0 { i - 1 } else { count as i64 + i };
    if i == 0 || resolved < 0 || resolved >= count as i64 {
        return Err(scan_err(
            path,
            format!("line {line_no}: {what} index {i} is out of range (the file has {count} so far)"),
        ));
    }
    u32::try_from(resolved).map_err(|_| bad())
}

/// Parses an OBJ file: `v` always; `vt` and `f` (fan-triangulated, every corner
/// needing a texture index) when `faces`. Other statements are ignored.
pub(crate) fn parse_obj(text: &str, path: &Path, faces: bool) -> Result<Obj, FormatError> {
    let mut obj = Obj { positions: Vec::new(), texcoords: Vec::new(), triangles: Vec::new(), uv_triangles: Vec::new() };
    let mut corners: Vec<(u32, u32)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let mut fields = line.split_whitespace();
        match fields.next() {
            Some("v") => {
                let [x, y, z] = numbers::<3>(&mut fields, "vertex", line_no, path)?;
                obj.positions.push([x as f32, y as f32, z as f32]);
            }
            Some("vt") if faces => {
                let [u, v] = numbers::<2>(&mut fields, "texture", line_no, path)?;
                obj.texcoords.push([u, v]);
            }
            Some("f") if faces => {
                corners.clear();
                for corner in fields {
                    let mut parts = corner.split('/');
                    let v = obj_index(parts.next().unwrap_or(""), obj.positions.len(), "vertex", line_no, path)?;
                    let t = match parts.next() {
                        Some(t) if !t.is_empty() => obj_index(t, obj.texcoords.len(), "texture", line_no, path)?,
                        _ => {
                            return Err(scan_err(
                                path,
                                format!("line {line_no}: face corner \"{corner}\" has no texture coordinate index"),
                            ))
                        }
                    };
                    corners.push((v, t));
                }
                if corners.len() < 3 {
                    return Err(scan_err(path, format!("line {line_no}: face has {} corners, needs 3", corners.len())));
                }
                for k in 1..corners.len() - 1 {
                    let (a, b, c) = (corners[0], corners[k], corners[k + 1]);
                    obj.triangles.push([a.0, b.0, c.0]);
                    obj.uv_triangles.push([a.1, b.1, c.1]);
                }
            }
            _ => {}
        }
    }
    Ok(obj)
}

/// Checks that `mesh` and `positions` agree; `path` names the file in errors.
fn check_reference(mesh: &ReferenceMesh, positions: &[[f32; 3]], path: &Path) -> Result<(), FormatError> {
    check_geometry(mesh, positions, path)?;
    check_annotations(mesh, path)
}

/// Positions, triangles and UVs (what `reference.obj` holds).
fn check_geometry(mesh: &ReferenceMesh, positions: &[[f32; 3]], path: &Path) -> Result<(), FormatError> {
    let n = mesh.vertex_count as usize;
    if positions.len() != n {
        return Err(scan_err(path, format!("{} positions for {n} vertices", positions.len())));
    }
    if let Some(i) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(scan_err(path, format!("vertex {i} has a non-finite coordinate")));
    }
    if mesh.triangles.is_empty() {
        return Err(scan_err(path, "the reference mesh has no faces"));
    }
    if mesh.uv_triangles.len() != mesh.triangles.len() {
        return Err(scan_err(
            path,
            format!("{} UV triangles for {} triangles", mesh.uv_triangles.len(), mesh.triangles.len()),
        ));
    }
    if let Some(t) = mesh.triangles.iter().position(|t| t.iter().any(|&v| v as usize >= n)) {
        return Err(scan_err(path, format!("triangle {t} refers to a vertex beyond the {n} vertices")));
    }
    let nuv = mesh.uvs.len();
    if let Some(t) = mesh.uv_triangles.iter().position(|t| t.iter().any(|&v| v as usize >= nuv)) {
        return Err(scan_err(path, format!("UV triangle {t} refers to a UV beyond the {nuv} UVs")));
    }
    if let Some(i) = mesh.uvs.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(scan_err(path, format!("UV {i} is not finite")));
    }
    Ok(())
}

/// Landmarks and regions (what `reference.json` holds).
fn check_annotations(mesh: &ReferenceMesh, path: &Path) -> Result<(), FormatError> {
    let n = mesh.vertex_count as usize;
    if mesh.landmarks.len() != IBUG_POINT_COUNT {
        return Err(scan_err(
            path,
            format!(
                "landmarks_ibug68 lists {} vertices, expected {IBUG_POINT_COUNT} (iBUG 68-point order)",
                mesh.landmarks.len()
            ),
        ));
    }
    if let Some(i) = mesh.landmarks.iter().position(|&v| v as usize >= n) {
        return Err(scan_err(
            path,
            format!("landmark {} (index {i}) is vertex {}, beyond the {n} vertices", i + 1, mesh.landmarks[i]),
        ));
    }
    for r in &mesh.regions {
        if let Some(&v) = r.vertices.iter().find(|&&v| v as usize >= n) {
            return Err(scan_err(path, format!("region \"{}\" lists vertex {v}, beyond the {n} vertices", r.name)));
        }
    }
    if !mesh.regions.iter().any(|r| r.name == "skin") {
        return Err(scan_err(path, "regions lack \"skin\" (the vertices of the face surface)"));
    }
    Ok(())
}

/// Reads `root/reference.json` and the OBJ it names, and checks them.
pub fn read_reference(root: &Path) -> Result<Reference, FormatError> {
    let json_path = root.join(REFERENCE_JSON);
    let bytes = read_bytes(&json_path)?;
    let json: ReferenceJson = serde_json::from_slice(&bytes)
        .map_err(|e| scan_err(&json_path, format!("invalid reference description: {e}")))?;
    if json.format != REFERENCE_FORMAT {
        return Err(scan_err(
            &json_path,
            format!("format \"{}\" is not supported (this build reads \"{REFERENCE_FORMAT}\")", json.format),
        ));
    }
    if json.units.trim().is_empty() {
        return Err(scan_err(&json_path, "units is empty (expected e.g. \"cm\")"));
    }
    let obj_path = root.join(&json.mesh);
    let text = String::from_utf8(read_bytes(&obj_path)?).map_err(|_| scan_err(&obj_path, "not UTF-8 text"))?;
    let obj = parse_obj(&text, &obj_path, true)?;
    let vertex_count = u32::try_from(obj.positions.len()).map_err(|_| scan_err(&obj_path, "too many vertices"))?;
    let mesh = ReferenceMesh {
        vertex_count,
        triangles: obj.triangles,
        // OBJ puts v = 0 at the bottom of the image; the model puts it at the top row.
        uvs: obj.texcoords.iter().map(|t| [t[0] as f32, (1.0 - t[1]) as f32]).collect(),
        uv_triangles: obj.uv_triangles,
        landmarks: json.landmarks_ibug68,
        regions: json.regions.0,
    };
    // Geometry problems are in the OBJ, landmark and region problems in the JSON.
    check_geometry(&mesh, &obj.positions, &obj_path)?;
    check_annotations(&mesh, &json_path)?;
    Ok(Reference { mesh, positions: obj.positions, units: json.units })
}

/// Writes `root/reference.json` and `root/reference.obj` atomically (the folder is
/// created if needed). The same checks as the reader's run first.
pub fn write_reference(
    root: &Path,
    mesh: &ReferenceMesh,
    positions: &[[f32; 3]],
    units: &str,
) -> Result<(), FormatError> {
    let json_path = root.join(REFERENCE_JSON);
    let obj_path = root.join(REFERENCE_OBJ);
    check_reference(mesh, positions, &json_path)?;
    if units.trim().is_empty() {
        return Err(scan_err(&json_path, "units is empty (expected e.g. \"cm\")"));
    }
    create_parent(&json_path)?;

    write_atomically(&obj_path, |w| {
        writeln!(w, "# faceage reference mesh: {} vertices, {} triangles", positions.len(), mesh.triangles.len())?;
        writeln!(w, "# vt uses the OBJ convention (v = 0 at the bottom of the texture)")?;
        for p in positions {
            writeln!(w, "v {} {} {}", p[0], p[1], p[2])?;
        }
        for uv in &mesh.uvs {
            // In f64, 1 - v is exact for v in [2^-29, 1], so the reader recovers v bit for bit.
            writeln!(w, "vt {} {}", uv[0], 1.0 - uv[1] as f64)?;
        }
        for (t, u) in mesh.triangles.iter().zip(&mesh.uv_triangles) {
            writeln!(w, "f {}/{} {}/{} {}/{}", t[0] + 1, u[0] + 1, t[1] + 1, u[1] + 1, t[2] + 1, u[2] + 1)?;
        }
        Ok(())
    })?;

    let json_err = |e: serde_json::Error| scan_err(&json_path, e.to_string());
    let mut text = String::from("{\n");
    text.push_str(&format!("  \"format\": {},\n", serde_json::to_string(REFERENCE_FORMAT).map_err(json_err)?));
    text.push_str(&format!("  \"mesh\": {},\n", serde_json::to_string(REFERENCE_OBJ).map_err(json_err)?));
    text.push_str(&format!("  \"units\": {},\n", serde_json::to_string(units).map_err(json_err)?));
    text.push_str(&format!("  \"landmarks_ibug68\": {},\n", serde_json::to_string(&mesh.landmarks).map_err(json_err)?));
    text.push_str("  \"regions\": {");
    for (i, r) in mesh.regions.iter().enumerate() {
        if mesh.regions[..i].iter().any(|q| q.name == r.name) {
            return Err(scan_err(&json_path, format!("region \"{}\" is listed twice", r.name)));
        }
        text.push_str(if i == 0 { "\n" } else { ",\n" });
        text.push_str(&format!(
            "    {}: {}",
            serde_json::to_string(&r.name).map_err(json_err)?,
            serde_json::to_string(&r.vertices).map_err(json_err)?
        ));
    }
    text.push_str("\n  }\n}\n");
    write_atomically(&json_path, |w| w.write_all(text.as_bytes()))
}
