//! Scan meshes: PLY (ascii or binary) and OBJ vertex positions.

use std::io::Write;
use std::path::Path;

use ply_rs::parser::Parser;
use ply_rs::ply::{DefaultElement, ElementDef, Encoding, Header, Property, PropertyType, ScalarType};

use super::reference::parse_obj;
use super::{create_parent, extension, read_bytes, scan_err};
use crate::container::{write_atomically, FormatError};

/// Loads the vertex positions of a scan mesh (`.ply` or `.obj`, by extension) and
/// checks that it has `expected_vertices` vertices, all finite.
///
/// OBJ is read by a small reader of `v` lines because tobj renumbers vertices in
/// order of first use by a face, which would break the correspondence with the reference.
pub fn load_mesh(path: &Path, expected_vertices: usize) -> Result<Vec<[f32; 3]>, FormatError> {
    let positions = match extension(path).as_str() {
        "ply" => load_ply(path, expected_vertices)?,
        "obj" => {
            let bytes = read_bytes(path)?;
            let text = std::str::from_utf8(&bytes).map_err(|_| scan_err(path, "OBJ file is not UTF-8 text"))?;
            let obj = parse_obj(text, path, false)?;
            check_count(path, obj.positions.len(), expected_vertices)?;
            obj.positions
        }
        other => return Err(scan_err(path, format!("unknown mesh extension \"{other}\" (expected .ply or .obj)"))),
    };
    if let Some(i) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(scan_err(path, format!("vertex {i} has a non-finite coordinate {:?}", positions[i])));
    }
    Ok(positions)
}

fn check_count(path: &Path, found: usize, expected: usize) -> Result<(), FormatError> {
    if found != expected {
        return Err(scan_err(
            path,
            format!("mesh has {found} vertices, expected {expected} (the reference vertex count)"),
        ));
    }
    Ok(())
}

fn scalar_size(t: &ScalarType) -> usize {
    match t {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// Size of one element when all its properties are scalars (no lists).
fn fixed_stride(e: &ElementDef) -> Option<usize> {
    e.properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(t) => Some(scalar_size(t)),
            PropertyType::List(..) => None,
        })
        .sum()
}

fn read_scalar(b: &[u8], t: &ScalarType, little: bool) -> f64 {
    macro_rules! get {
        ($ty:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            if little {
                <$ty>::from_le_bytes(a) as f64
            } else {
                <$ty>::from_be_bytes(a) as f64
            }
        }};
    }
    match t {
        ScalarType::Char => b[0] as i8 as f64,
        ScalarType::UChar => b[0] as f64,
        ScalarType::Short => get!(i16, 2),
        ScalarType::UShort => get!(u16, 2),
        ScalarType::Int => get!(i32, 4),
        ScalarType::UInt => get!(u32, 4),
        ScalarType::Float => get!(f32, 4),
        ScalarType::Double => get!(f64, 8),
    }
}

fn property_value(p: Option<&Property>) -> Option<f64> {
    Some(match p? {
        Property::Char(v) => *v as f64,
        Property::UChar(v) => *v as f64,
        Property::Short(v) => *v as f64,
        Property::UShort(v) => *v as f64,
        Property::Int(v) => *v as f64,
        Property::UInt(v) => *v as f64,
        Property::Float(v) => *v as f64,
        Property::Double(v) => *v,
        _ => return None,
    })
}

fn load_ply(path: &Path, expected: usize) -> Result<Vec<[f32; 3]>, FormatError> {
    let bytes = read_bytes(path)?;
    if !bytes.starts_with(b"ply") {
        return Err(scan_err(path, "not a PLY file (it does not start with \"ply\")"));
    }
    // ply-rs panics on integers that overflow u64 in the header; reject them first.
    let Some(end) = bytes.windows(10).position(|w| w == b"end_header") else {
        return Err(scan_err(path, "PLY header has no \"end_header\" line (truncated or not a PLY file)"));
    };
    let mut digits = 0;
    for &b in &bytes[..end] {
        digits = if b.is_ascii_digit() { digits + 1 } else { 0 };
        if digits > 18 {
            return Err(scan_err(path, "PLY header holds a number too large to be a count"));
        }
    }

    let parser = Parser::<DefaultElement>::new();
    let mut rest: &[u8] = &bytes;
    let header: Header =
        parser.read_header(&mut rest).map_err(|e| scan_err(path, format!("invalid PLY header: {e}")))?;
    let Some(vertex) = header.elements.get("vertex") else {
        return Err(scan_err(path, "PLY file has no \"vertex\" element"));
    };
    check_count(path, vertex.count, expected)?;
    for axis in ["x", "y", "z"] {
        match vertex.properties.get(axis).map(|p| &p.data_type) {
            Some(PropertyType::Scalar(_)) => {}
            Some(PropertyType::List(..)) => {
                return Err(scan_err(path, format!("vertex property \"{axis}\" is a list, expected a number")))
            }
            None => return Err(scan_err(path, format!("vertex element has no \"{axis}\" property"))),
        }
    }

    // Fast path: binary, and every element up to the vertices has fixed-size items.
    let little = match header.encoding {
        Encoding::BinaryLittleEndian => Some(true),
        Encoding::BinaryBigEndian => Some(false),
        Encoding::Ascii => None,
    };
    if let Some(little) = little {
        let mut skip = Some(0usize);
        for e in header.elements.values() {
            if e.name == "vertex" {
                break;
            }
            skip = skip.zip(fixed_stride(e)).and_then(|(s, stride)| s.checked_add(stride.checked_mul(e.count)?));
        }
        if let (Some(skip), Some(stride)) = (skip, fixed_stride(vertex)) {
            return read_fixed(path, rest, skip, stride, vertex, little);
        }
    }

    // General path: ply-rs reads the elements in file order up to the vertices.
    let mut out = Vec::with_capacity(expected);
    for e in header.elements.values() {
        let items = parser
            .read_payload_for_element(&mut rest, e, &header)
            .map_err(|err| scan_err(path, format!("cannot read PLY element \"{}\": {err}", e.name)))?;
        if e.name != "vertex" {
            continue;
        }
        for (i, item) in items.iter().enumerate() {
            let mut p = [0f32; 3];
            for (k, axis) in ["x", "y", "z"].iter().enumerate() {
                p[k] = property_value(item.get(*axis))
                    .ok_or_else(|| scan_err(path, format!("vertex {i} has no numeric \"{axis}\" value")))?
                    as f32;
            }
            out.push(p);
        }
        break;
    }
    check_count(path, out.len(), expected)?;
    Ok(out)
}

/// Reads x, y, z of `vertex.count` fixed-size items starting `skip` bytes into `data`.
fn read_fixed(
    path: &Path,
    data: &[u8],
    skip: usize,
    stride: usize,
    vertex: &ElementDef,
    little: bool,
) -> Result<Vec<[f32; 3]>, FormatError> {
    let mut offsets: [(usize, ScalarType); 3] = std::array::from_fn(|_| (0, ScalarType::Float));
    let mut offset = 0;
    for p in vertex.properties.values() {
        let PropertyType::Scalar(t) = &p.data_type else { continue };
        if let Some(k) = ["x", "y", "z"].iter().position(|a| *a == p.name) {
            offsets[k] = (offset, t.clone());
        }
        offset += scalar_size(t);
    }
    let need = vertex.count.checked_mul(stride).and_then(|n| n.checked_add(skip));
    let Some(block) = need.and_then(|end| data.get(skip..end)) else {
        return Err(scan_err(
            path,
            format!(
                "PLY file is truncated: the {} vertices need {} bytes of data, the file has {}",
                vertex.count,
                need.map_or("too many".to_string(), |n| n.to_string()),
                data.len()
            ),
        ));
    };
    let float_le = little && offsets.iter().enumerate().all(|(k, (o, t))| *o == 4 * k && *t == ScalarType::Float);
    let out = if float_le {
        // The layout `write_ply_positions` writes (and most tools): x y z f32 first.
        block
            .chunks_exact(stride)
            .map(|c| {
                let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
                [f(0), f(4), f(8)]
            })
            .collect()
    } else {
        block
            .chunks_exact(stride)
            .map(|c| offsets.clone().map(|(o, t)| read_scalar(&c[o..], &t, little) as f32))
            .collect()
    };
    Ok(out)
}

/// Writes `positions` as a binary little-endian PLY with only a vertex element
/// (`float x y z`), atomically. The bytes depend only on the positions.
pub fn write_ply_positions(path: &Path, positions: &[[f32; 3]]) -> Result<(), FormatError> {
    if let Some(i) = positions.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        return Err(scan_err(path, format!("vertex {i} has a non-finite coordinate {:?}", positions[i])));
    }
    let mut data = Vec::with_capacity(200 + 12 * positions.len());
    write!(
        data,
        "ply\nformat binary_little_endian 1.0\ncomment faceage scan mesh\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\nend_header\n",
        positions.len()
    )
    .map_err(|e| FormatError::io(path, e))?;
    for p in positions {
        for c in p {
            data.extend_from_slice(&c.to_le_bytes());
        }
    }
    create_parent(path)?;
    write_atomically(path, |w| w.write_all(&data))
}
